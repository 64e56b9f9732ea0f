use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use prost::Message as _;

use super::*;
use crate::msg::{ImuSample, NavState, Vector3};
use foxglove::messages::Log;

fn nav(t: u64) -> NavState {
    NavState {
        timestamp_ns: t,
        latitude_deg: 52.0 + t as f64 * 1e-12,
        longitude_deg: 4.0,
        height_m: -1.5,
        distance_m: t as f64 * 1e-9,
        velocity_enu: Some(Vector3 {
            x: 1.0,
            y: 0.5,
            z: 0.0,
        }),
        ..Default::default()
    }
}

fn imu(t: u64) -> ImuSample {
    ImuSample {
        timestamp_ns: t,
        interval_ns: 5_000_000,
        delta_angle: Some(Vector3 {
            x: 1e-5,
            y: -2e-5,
            z: (t % 7) as f64 * 1e-6,
        }),
        delta_velocity: Some(Vector3 {
            x: 0.01,
            y: 0.0,
            z: 0.049,
        }),
        temperature_c: 21.5,
    }
}

fn log(t: u64) -> Log {
    Log {
        message: format!("event at {t}"),
        name: "pignav".into(),
        ..Default::default()
    }
}

fn run_meta() -> BTreeMap<String, String> {
    [
        ("odometer.meters_per_tick", "0.003"),
        ("odometer.wheels", "3"),
        ("imu.rate_hz", "200"),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect()
}

/// Writes /imu every 5 ms, /nav/smoothed every 100 ms (offset 1 ns so times
/// are distinct), /nav/events every second; a metadata record and an
/// attachment in between.
fn write_sample(path: &Path, n_imu: u64, opts: WriterOptions) -> anyhow::Result<()> {
    let mut w = McapWriter::create_with(path, opts)?;
    let imu_ch = w.channel::<ImuSample>("/imu")?;
    let nav_ch = w.channel::<NavState>("/nav/smoothed")?;
    let log_ch = w.channel::<Log>("/nav/events")?;
    w.write_metadata("pignav.run", &run_meta())?;
    for i in 0..n_imu {
        let t = 1_000_000_000 + i * 5_000_000;
        w.write(&imu_ch, t, &imu(t))?;
        if i % 20 == 0 {
            w.write(&nav_ch, t + 1, &nav(t + 1))?;
        }
        if i % 200 == 0 {
            w.write(&log_ch, t + 2, &log(t + 2))?;
        }
        if i == n_imu / 2 {
            w.write_attachment(t, 42, "calibration.json", "application/json", b"{\"k\":1}")?;
        }
    }
    w.finish()
}

fn small_chunks() -> WriterOptions {
    WriterOptions {
        chunk_size: 8 << 10,
        ..Default::default()
    }
}

fn all_records(path: &Path) -> anyhow::Result<Vec<Record>> {
    let mut r = McapReader::open(path)?;
    let mut out = Vec::new();
    while let Some(rec) = r.next_record()? {
        out.push(rec);
    }
    Ok(out)
}

fn forward_messages(path: &Path) -> Vec<RawMessage> {
    McapReader::open(path)
        .unwrap()
        .collect::<anyhow::Result<Vec<_>>>()
        .unwrap()
}

fn indexed(
    path: &Path,
    topics: &[&str],
    range: Option<(u64, u64)>,
    order: Order,
) -> Vec<RawMessage> {
    IndexedMessages::open(path, topics, range, order)
        .unwrap()
        .collect::<anyhow::Result<Vec<_>>>()
        .unwrap()
}

fn tmpdir() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

#[test]
fn roundtrip_forward_summary_metadata() {
    let dir = tmpdir();
    let path = dir.path().join("run.mcap");
    {
        let mut w = McapWriter::create(&path).unwrap();
        let nav_ch = w.channel::<NavState>("/nav/smoothed").unwrap();
        let log_ch = w.channel::<Log>("/nav/events").unwrap();
        // Same type and topic again: same channel; same schema for another topic.
        assert_eq!(w.channel::<NavState>("/nav/smoothed").unwrap(), nav_ch);
        let fwd_ch = w.channel::<NavState>("/nav/forward").unwrap();
        w.write_metadata("pignav.run", &run_meta()).unwrap();
        w.write(&nav_ch, 100, &nav(100)).unwrap();
        w.write(&log_ch, 150, &log(150)).unwrap();
        w.write(&fwd_ch, 160, &nav(160)).unwrap();
        w.write_attachment(5, 6, "notes.txt", "text/plain", b"hello")
            .unwrap();
        w.write(&nav_ch, 200, &nav(200)).unwrap();
        w.finish().unwrap();
    }
    let recs = all_records(&path).unwrap();
    let kinds: Vec<&str> = recs
        .iter()
        .map(|r| match r {
            Record::Schema(_) => "S",
            Record::Channel(_) => "C",
            Record::Message(_) => "M",
            Record::Metadata { .. } => "D",
            Record::Attachment { .. } => "A",
        })
        .collect();
    // NavState schema, 2 NavState channels share it; Log has its own schema.
    assert_eq!(kinds.iter().filter(|k| **k == "S").count(), 2);
    assert_eq!(kinds.iter().filter(|k| **k == "C").count(), 3);
    let msgs: Vec<&RawMessage> = recs
        .iter()
        .filter_map(|r| match r {
            Record::Message(m) => Some(m),
            _ => None,
        })
        .collect();
    assert_eq!(msgs.len(), 4);
    assert_eq!(msgs[0].topic(), "/nav/smoothed");
    assert_eq!(msgs[0].data, nav(100).encode_to_vec());
    assert_eq!(msgs[0].decode::<NavState>().unwrap(), nav(100));
    assert_eq!(msgs[1].decode::<Log>().unwrap(), log(150));
    assert_eq!(msgs[2].topic(), "/nav/forward");
    assert_eq!(msgs[3].log_time_ns, 200);
    assert_eq!(msgs[3].sequence, 1, "sequence counts per channel");
    for m in &msgs {
        assert_eq!(m.log_time_ns, m.publish_time_ns);
        let s = m.channel.schema.as_ref().unwrap();
        assert_eq!(s.encoding, "protobuf");
        assert_eq!(m.channel.message_encoding, "protobuf");
    }
    assert_eq!(
        msgs[0].channel.schema.as_ref().unwrap().name,
        "pignav.v1.NavState"
    );
    assert_eq!(
        msgs[1].channel.schema.as_ref().unwrap().name,
        "foxglove.Log"
    );
    // Order: metadata before the first message, attachment between 160 and 200.
    let pos = |k: &str| kinds.iter().position(|x| *x == k).unwrap();
    assert!(pos("D") < pos("M"));
    assert!(
        matches!(&recs[recs.len() - 2], Record::Attachment { name, data, .. } if name == "notes.txt" && data == b"hello")
    );
    assert!(
        recs.iter()
            .any(|r| matches!(r, Record::Metadata { name, metadata } if name == "pignav.run" && *metadata == run_meta()))
    );

    let s = read_summary(&path).unwrap();
    assert!(s.has_statistics);
    assert_eq!(s.message_count, 4);
    assert_eq!(s.message_count_by_topic["/nav/smoothed"], 2);
    assert_eq!(s.message_count_by_topic["/nav/events"], 1);
    assert_eq!(s.message_count_by_topic["/nav/forward"], 1);
    assert_eq!(s.message_start_time_ns, 100);
    assert_eq!(s.message_end_time_ns, 200);
    assert!(s.chunk_count >= 1);
    assert_eq!(s.channels.len(), 3);
    assert_eq!(s.schemas.len(), 2);
    assert_eq!(s.metadata_indexes.len(), 1);
    assert_eq!(s.attachment_indexes.len(), 1);
    assert_eq!(s.attachment_indexes[0].name, "notes.txt");
    assert_eq!(s.attachment_indexes[0].data_size, 5);
    assert_eq!(s.channels_on("/nav/events").count(), 1);

    assert_eq!(
        read_metadata(&path, "pignav.run").unwrap(),
        Some(run_meta())
    );
    assert_eq!(read_metadata(&path, "nope").unwrap(), None);

    // The header library string is fixed.
    let bytes = std::fs::read(&path).unwrap();
    let lib = format!("pignav {}", env!("CARGO_PKG_VERSION"));
    assert!(bytes.windows(lib.len()).any(|w| w == lib.as_bytes()));
}

#[test]
fn reverse_and_ranges_over_many_chunks() {
    let dir = tmpdir();
    let path = dir.path().join("many.mcap");
    write_sample(&path, 6000, small_chunks()).unwrap();
    let s = read_summary(&path).unwrap();
    assert!(s.chunk_count >= 10, "{} chunks", s.chunk_count);
    let fwd = forward_messages(&path);
    assert_eq!(fwd.len() as u64, s.message_count);
    assert_eq!(fwd.len(), 6000 + 300 + 30);
    assert!(fwd.windows(2).all(|w| w[0].log_time_ns < w[1].log_time_ns));

    let ifwd = indexed(&path, &[], None, Order::Forward);
    assert_eq!(ifwd, fwd);
    let mut rev = indexed(&path, &[], None, Order::Reverse);
    rev.reverse();
    assert_eq!(rev, fwd);

    // [start, end) on both orders.
    let (start, end) = (fwd[1234].log_time_ns, fwd[4321].log_time_ns);
    let expect: Vec<_> = fwd
        .iter()
        .filter(|m| m.log_time_ns >= start && m.log_time_ns < end)
        .cloned()
        .collect();
    assert_eq!(expect.len(), 4321 - 1234);
    assert_eq!(
        indexed(&path, &[], Some((start, end)), Order::Forward),
        expect
    );
    let mut r = indexed(&path, &[], Some((start, end)), Order::Reverse);
    r.reverse();
    assert_eq!(r, expect);
    assert!(indexed(&path, &[], Some((start, start)), Order::Forward).is_empty());
    assert!(IndexedMessages::open(&path, &[], Some((end, start)), Order::Forward).is_err());

    // Topic filters.
    let nav_fwd: Vec<_> = fwd
        .iter()
        .filter(|m| m.topic() == "/nav/smoothed")
        .cloned()
        .collect();
    assert_eq!(nav_fwd.len(), 300);
    let mut nav_rev = indexed(&path, &["/nav/smoothed"], None, Order::Reverse);
    nav_rev.reverse();
    assert_eq!(nav_rev, nav_fwd);
    let two = indexed(
        &path,
        &["/nav/smoothed", "/nav/events"],
        Some((start, end)),
        Order::Forward,
    );
    let expect2: Vec<_> = expect
        .iter()
        .filter(|m| m.topic() != "/imu")
        .cloned()
        .collect();
    assert_eq!(two, expect2);
    assert!(indexed(&path, &["/no/such/topic"], None, Order::Reverse).is_empty());
}

#[test]
fn equal_times_reverse_is_exact_reversal() {
    let dir = tmpdir();
    let path = dir.path().join("eq.mcap");
    let mut w = McapWriter::create_with(&path, small_chunks()).unwrap();
    let a = w.channel::<ImuSample>("/imu").unwrap();
    let b = w.channel::<NavState>("/nav/smoothed").unwrap();
    for i in 0..3000u64 {
        let t = i / 10; // ten messages per time stamp, spanning chunk edges
        w.write(&a, t, &imu(i)).unwrap();
        w.write(&b, t, &nav(i)).unwrap();
    }
    w.finish().unwrap();
    let fwd = indexed(&path, &[], None, Order::Forward);
    assert_eq!(fwd, forward_messages(&path));
    let mut rev = indexed(&path, &[], None, Order::Reverse);
    rev.reverse();
    assert_eq!(rev, fwd);
}

#[test]
fn copy_all_is_unchanged_and_deterministic() {
    let dir = tmpdir();
    let input = dir.path().join("in.mcap");
    write_sample(&input, 3000, small_chunks()).unwrap();
    let input_bytes = std::fs::read(&input).unwrap();

    let copy_to = |name: &str| -> PathBuf {
        let out = dir.path().join(name);
        let mut w = McapWriter::create_with(&out, small_chunks()).unwrap();
        let stats = copy_all(&input, &mut w).unwrap();
        assert_eq!(stats.messages, 3000 + 150 + 15);
        assert_eq!(stats.channels, 3);
        assert_eq!(stats.schemas, 3);
        assert_eq!(stats.metadata, 1);
        assert_eq!(stats.attachments, 1);
        w.finish().unwrap();
        out
    };
    let out1 = copy_to("out1.mcap");
    let out2 = copy_to("out2.mcap");
    assert_eq!(
        std::fs::read(&input).unwrap(),
        input_bytes,
        "input untouched"
    );
    assert_eq!(
        std::fs::read(&out1).unwrap(),
        std::fs::read(&out2).unwrap(),
        "same writes, same bytes"
    );
    // Decoded records are identical, ids included (kept when free).
    assert_eq!(all_records(&out1).unwrap(), all_records(&input).unwrap());
    let (si, so) = (read_summary(&input).unwrap(), read_summary(&out1).unwrap());
    assert_eq!(si.channels, so.channels);
    assert_eq!(si.message_count_by_topic, so.message_count_by_topic);
    assert_eq!(
        read_metadata(&out1, "pignav.run").unwrap(),
        Some(run_meta())
    );

    // Writing the same content twice from scratch is byte-identical too.
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    write_sample(&a, 500, WriterOptions::default()).unwrap();
    write_sample(&b, 500, WriterOptions::default()).unwrap();
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());

    // Copy with extra channels added afterwards, as `process` does.
    let out3 = dir.path().join("out3.mcap");
    let mut w = McapWriter::create(&out3).unwrap();
    let mut seen = 0u64;
    copy_all_with(&input, &mut w, |m| {
        seen += 1;
        assert!(!m.data.is_empty());
        Ok(())
    })
    .unwrap();
    let fix = w.channel::<NavState>("/nav/forward").unwrap();
    assert!(!si.channels.contains_key(&fix.0) || si.channels[&fix.0].topic == "/nav/forward");
    w.write(&fix, 1, &nav(1)).unwrap();
    w.finish().unwrap();
    assert_eq!(seen, 3165);
    let s3 = read_summary(&out3).unwrap();
    assert_eq!(s3.message_count, 3166);
    assert_eq!(s3.schemas.len(), 3, "NavState schema reused");

    // The callback can stop the copy; the error names topic and time.
    let out4 = dir.path().join("out4.mcap");
    let mut w = McapWriter::create(&out4).unwrap();
    let err = copy_all_with(&input, &mut w, |m| {
        if m.topic() == "/nav/events" && m.log_time_ns > 2_000_000_000 {
            anyhow::bail!("stop here")
        }
        Ok(())
    })
    .unwrap_err();
    let msg = format!("{err:#}");
    assert!(
        msg.contains("in.mcap")
            && msg.contains("/nav/events")
            && msg.contains("t=")
            && msg.contains("stop here"),
        "{msg}"
    );
    drop(w);
    assert!(!out4.exists());
}

#[test]
fn temp_file_and_rename() {
    let dir = tmpdir();
    let path = dir.path().join("out.mcap");
    let w = McapWriter::create(&path).unwrap();
    let tmp = w.temp_path().to_path_buf();
    assert_eq!(tmp.parent(), path.parent());
    assert!(tmp.exists());
    assert!(!path.exists());
    drop(w);
    assert!(!tmp.exists(), "temp removed on drop");
    assert!(!path.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);

    let mut w = McapWriter::create(&path).unwrap();
    let ch = w.channel::<NavState>("/nav/smoothed").unwrap();
    w.write(&ch, 1, &nav(1)).unwrap();
    assert!(!path.exists(), "final path absent before finish");
    w.finish().unwrap();
    assert!(path.exists());
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec![std::ffi::OsString::from("out.mcap")]);
}

#[test]
fn ensure_distinct_paths() {
    let dir = tmpdir();
    let a = dir.path().join("a.mcap");
    std::fs::write(&a, b"x").unwrap();
    let sub = dir.path().join("sub");
    std::fs::create_dir(&sub).unwrap();
    let same = sub.join("..").join(".").join("a.mcap");
    assert!(ensure_distinct(&a, &same).is_err());
    let link = dir.path().join("link.mcap");
    std::os::unix::fs::symlink(&a, &link).unwrap();
    assert!(ensure_distinct(&a, &link).is_err());
    let hard = dir.path().join("hard.mcap");
    std::fs::hard_link(&a, &hard).unwrap();
    assert!(ensure_distinct(&hard, &a).is_err());
    assert!(ensure_distinct(&a, &dir.path().join("b.mcap")).is_ok());
    assert!(ensure_distinct(&a, &sub.join("a.mcap")).is_ok());
    assert!(ensure_distinct(&dir.path().join("missing.mcap"), &a).is_err());
}

fn expect_err(r: anyhow::Result<impl std::fmt::Debug>, needles: &[&str]) -> String {
    let e = format!("{:#}", r.expect_err("expected an error"));
    eprintln!("error: {e}");
    for n in needles {
        assert!(e.contains(n), "{n:?} not in: {e}");
    }
    e
}

#[test]
fn malformed_inputs_are_errors() {
    let dir = tmpdir();
    let missing = dir.path().join("missing.mcap");
    expect_err(McapReader::open(&missing).map(|_| ()), &["missing.mcap"]);
    expect_err(read_summary(&missing), &["missing.mcap"]);
    expect_err(
        IndexedMessages::open(&missing, &[], None, Order::Forward).map(|_| ()),
        &["missing.mcap"],
    );

    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    expect_err(all_records(&empty), &["empty.mcap", "not an MCAP file"]);
    expect_err(read_summary(&empty), &["empty.mcap"]);
    expect_err(read_metadata(&empty, "x"), &["empty.mcap"]);

    let random = dir.path().join("random.mcap");
    let mut x = 0x1234_5678_9abc_def0u64;
    let bytes: Vec<u8> = (0..100_000)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect();
    std::fs::write(&random, &bytes).unwrap();
    expect_err(all_records(&random), &["random.mcap", "not an MCAP file"]);
    expect_err(read_summary(&random), &["random.mcap"]);
    // Random bytes behind a valid magic.
    let mut with_magic = mcap::MAGIC.to_vec();
    with_magic.extend_from_slice(&bytes);
    std::fs::write(&random, &with_magic).unwrap();
    expect_err(all_records(&random), &["random.mcap"]);
    expect_err(read_summary(&random), &["random.mcap"]);
}

#[test]
fn truncated_file_yields_complete_chunks_then_error() {
    let dir = tmpdir();
    let full = dir.path().join("full.mcap");
    write_sample(&full, 6000, small_chunks()).unwrap();
    let summary = read_summary(&full).unwrap();
    let bytes = std::fs::read(&full).unwrap();
    let all = forward_messages(&full);
    let cut = bytes.len() / 2;
    let chunks = &summary.inner.chunk_indexes;
    // Chunks entirely before the cut; our chunks are written in time order.
    let complete_end = chunks
        .iter()
        .filter(|c| c.chunk_start_offset + c.chunk_length <= cut as u64)
        .map(|c| c.message_end_time)
        .max()
        .unwrap();
    let expect = all.iter().filter(|m| m.log_time_ns <= complete_end).count();
    assert!(expect > 100 && expect < all.len());

    let trunc = dir.path().join("trunc.mcap");
    std::fs::write(&trunc, &bytes[..cut]).unwrap();
    let mut r = McapReader::open(&trunc).unwrap();
    let mut got = Vec::new();
    let err = loop {
        match r.next_message() {
            Ok(Some(m)) => got.push(m),
            Ok(None) => panic!("truncated file read to the end"),
            Err(e) => break format!("{e:#}"),
        }
    };
    assert_eq!(got.len(), expect);
    assert_eq!(got[..], all[..expect]);
    eprintln!("error: {err}");
    assert!(
        err.contains("trunc.mcap") && err.contains("truncated") && err.contains("t="),
        "{err}"
    );
    // Later calls keep failing instead of pretending the file ended.
    assert!(r.next_message().is_err());
    expect_err(read_summary(&trunc), &["trunc.mcap", "truncated"]);
    expect_err(
        IndexedMessages::open(&trunc, &[], None, Order::Reverse).map(|_| ()),
        &["trunc.mcap"],
    );
}

#[test]
fn corrupted_chunk_is_detected() {
    let dir = tmpdir();
    let full = dir.path().join("full.mcap");
    write_sample(&full, 2000, small_chunks()).unwrap();
    let summary = read_summary(&full).unwrap();
    let mut bytes = std::fs::read(&full).unwrap();
    let c = &summary.inner.chunk_indexes[3];
    let at = (c.compressed_data_offset().unwrap() + c.compressed_size / 2) as usize;
    bytes[at] ^= 0x40;
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    expect_err(all_records(&bad), &["bad.mcap"]);
    // The indexed reader does not check chunk CRCs, but a flipped byte in
    // zstd data still fails decompression or yields different bytes.
    let r: anyhow::Result<Vec<_>> = IndexedMessages::open(&bad, &[], None, Order::Reverse)
        .unwrap()
        .collect();
    if let Ok(msgs) = r {
        let mut msgs = msgs;
        msgs.reverse();
        assert_ne!(msgs, forward_messages(&full));
    }
}

/// Messages of a recovering read of `path` (it never errors on damage).
fn recovered_messages(path: &Path) -> Vec<RawMessage> {
    let mut r = super::RecoveringReader::open(path).unwrap();
    let mut out = Vec::new();
    while let Some(rec) = r.next_record().unwrap() {
        if let Record::Message(m) = rec {
            out.push(m);
        }
    }
    out
}

/// A file cut at any byte: the recovering reader yields exactly the messages
/// of the chunks that are complete before the cut, the scanned index reads
/// them by time (both directions), and `recover` writes them as an intact file.
#[test]
fn truncation_at_any_byte_recovers_exactly_the_complete_chunks() {
    let dir = tmpdir();
    let full = dir.path().join("full.mcap");
    write_sample(
        &full,
        600,
        WriterOptions {
            chunk_size: 2 << 10,
            ..Default::default()
        },
    )
    .unwrap();
    let summary = read_summary(&full).unwrap();
    let bytes = std::fs::read(&full).unwrap();
    let all = forward_messages(&full);
    let chunks = summary.chunks();
    assert!(chunks.len() > 5);
    let cut_path = dir.path().join("cut.mcap");
    let rec_path = dir.path().join("rec.mcap");
    let data_end = chunks.last().unwrap().offset + chunks.last().unwrap().length;
    let mut cuts: Vec<usize> = (9..bytes.len()).step_by(37).collect();
    cuts.extend(chunks.iter().map(|c| (c.offset + c.length) as usize));
    cuts.push(bytes.len());
    for cut in cuts {
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        let end = chunks
            .iter()
            .filter(|c| c.offset + c.length <= cut as u64)
            .map(|c| c.end_ns)
            .max();
        let expect: Vec<RawMessage> = all
            .iter()
            .filter(|m| end.is_some_and(|e| m.log_time_ns <= e))
            .cloned()
            .collect();
        let got = recovered_messages(&cut_path);
        assert_eq!(got, expect, "cut at {cut}");
        let sc = super::scan(&cut_path).unwrap();
        if (cut as u64) < data_end {
            assert!(sc.lost_data(), "cut at {cut}");
        }
        if cut == bytes.len() {
            assert!(sc.damage.is_empty(), "{:?}", sc.damage);
        }
        if let Some(e) = end {
            assert_eq!(sc.summary.message_end_time_ns, e);
        }
        let mut rev: Vec<RawMessage> =
            IndexedMessages::open_with_summary(&cut_path, &sc.summary, &[], None, Order::Reverse)
                .unwrap()
                .collect::<anyhow::Result<_>>()
                .unwrap();
        rev.reverse();
        let key = |m: &RawMessage| (m.log_time_ns, m.channel.topic.clone(), m.data.clone());
        assert_eq!(
            rev.iter().map(key).collect::<Vec<_>>(),
            expect.iter().map(key).collect::<Vec<_>>(),
            "cut at {cut}"
        );
        if cut % 5 == 0 {
            let r = super::recover(&cut_path, &rec_path, true).unwrap();
            assert_eq!(r.stats.messages, expect.len() as u64);
            assert_eq!(
                forward_messages(&rec_path)
                    .iter()
                    .map(key)
                    .collect::<Vec<_>>(),
                expect.iter().map(key).collect::<Vec<_>>()
            );
            assert!(read_summary(&rec_path).is_ok());
        }
    }
}

/// A chunk with a flipped byte is skipped with its time range; every other
/// message survives, in order, also by indexed reading.
#[test]
fn corrupt_chunk_is_skipped_and_everything_else_survives() {
    let dir = tmpdir();
    let full = dir.path().join("full.mcap");
    write_sample(&full, 2000, small_chunks()).unwrap();
    let summary = read_summary(&full).unwrap();
    let mut bytes = std::fs::read(&full).unwrap();
    let c = summary.chunks()[3];
    bytes[(c.offset + c.length / 2) as usize] ^= 0x40;
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let sc = super::scan(&bad).unwrap();
    match &sc.damage[..] {
        [
            super::Damage::CorruptChunk {
                offset,
                start_ns,
                end_ns,
                ..
            },
        ] => {
            assert_eq!(
                (*offset, *start_ns, *end_ns),
                (c.offset, c.start_ns, c.end_ns)
            );
            let text = sc.damage[0].describe(&bad);
            assert!(
                text.contains("bad.mcap")
                    && text.contains(&format!("from t={start_ns} ns to t={end_ns} ns")),
                "{text}"
            );
        }
        other => panic!("{other:?}"),
    }
    let expect: Vec<RawMessage> = forward_messages(&full)
        .into_iter()
        .filter(|m| !(c.start_ns..=c.end_ns).contains(&m.log_time_ns))
        .collect();
    assert_eq!(recovered_messages(&bad), expect);
    let fwd: Vec<RawMessage> =
        IndexedMessages::open_with_summary(&bad, &sc.summary, &["/imu"], None, Order::Forward)
            .unwrap()
            .collect::<anyhow::Result<_>>()
            .unwrap();
    let imu: Vec<&RawMessage> = expect.iter().filter(|m| m.topic() == "/imu").collect();
    assert_eq!(fwd.len(), imu.len());
    assert!(fwd.iter().zip(&imu).all(|(a, b)| a.data == b.data));
}

/// Cuts and byte flips anywhere never panic.
#[test]
fn no_panic_on_damage_anywhere() {
    let dir = tmpdir();
    let full = dir.path().join("full.mcap");
    write_sample(
        &full,
        300,
        WriterOptions {
            chunk_size: 2 << 10,
            ..Default::default()
        },
    )
    .unwrap();
    let bytes = std::fs::read(&full).unwrap();
    let p = dir.path().join("d.mcap");
    let exercise = |data: &[u8]| {
        std::fs::write(&p, data).unwrap();
        let _ = all_records(&p);
        let _ = read_summary(&p);
        let _ = read_metadata(&p, "pignav.run");
        if let Ok(it) = IndexedMessages::open(&p, &[], None, Order::Reverse) {
            let _: Vec<_> = it.collect();
        }
        if let Ok(sc) = super::scan(&p) {
            let it = IndexedMessages::open_with_summary(&p, &sc.summary, &[], None, Order::Reverse)
                .unwrap();
            let _: Vec<_> = it.collect();
        }
    };
    for cut in (0..bytes.len()).step_by(101) {
        exercise(&bytes[..cut]);
    }
    for at in (0..bytes.len()).step_by(89) {
        let mut b = bytes.clone();
        b[at] ^= 0xff;
        exercise(&b);
    }
}

/// Writes a sample (and a copy of it) for `tools/mcap_check.py`:
/// `PIGNAV_IO_SAMPLE=/tmp/s.mcap cargo test --lib io::tests::write_check_sample -- --ignored`
#[test]
#[ignore]
fn write_check_sample() {
    let path = std::env::var_os("PIGNAV_IO_SAMPLE")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR")).join("target/io-check-sample.mcap")
        });
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).unwrap();
    }
    write_sample(&path, 20_000, small_chunks()).unwrap();
    // And a copy of it with an extra channel, as `process` writes.
    let copy = path.with_extension("copy.mcap");
    let mut w = McapWriter::create(&copy).unwrap();
    copy_all(&path, &mut w).unwrap();
    let ch = w.channel::<NavState>("/nav/forward").unwrap();
    w.write(&ch, 5, &nav(5)).unwrap();
    w.finish().unwrap();
}

fn vm_hwm_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines()
        .find(|l| l.starts_with("VmHWM:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// Peak RSS stays bounded while writing, reading forward, reading in reverse
/// and copying a large file (default ~500 MB; `PIGNAV_IO_BIG_MSGS` sets the
/// message count). Run alone so the process high-water mark is this test's:
/// `cargo test --lib io::tests::big_file_bounded_memory -- --ignored --nocapture`
#[test]
#[ignore]
fn big_file_bounded_memory() {
    let n: u64 = std::env::var("PIGNAV_IO_BIG_MSGS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2_000_000);
    let dir = tmpdir();
    let path = dir.path().join("big.mcap");
    let start_kib = vm_hwm_kib().unwrap_or(0);
    let channel = Arc::new(ChannelInfo {
        id: 1,
        topic: "/imu".into(),
        message_encoding: "protobuf".into(),
        metadata: BTreeMap::new(),
        schema: Some(Arc::new(SchemaInfo {
            id: 1,
            name: "pignav.v1.ImuSample".into(),
            encoding: "protobuf".into(),
            data: Arc::from(crate::msg::PIGNAV_DESCRIPTOR_SET),
        })),
    });
    let mut x = 0x9e37_79b9_7f4a_7c15u64;
    let t0 = std::time::Instant::now();
    {
        let mut w = McapWriter::create(&path).unwrap();
        let ch = w.add_raw_channel(&channel).unwrap();
        let mut msg = RawMessage {
            channel: channel.clone(),
            sequence: 0,
            log_time_ns: 0,
            publish_time_ns: 0,
            data: vec![0; 200],
        };
        for i in 0..n {
            // Incompressible payload, so the file is as large as it looks.
            for b in msg.data.chunks_mut(8) {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                b.copy_from_slice(&x.to_le_bytes()[..b.len()]);
            }
            msg.sequence = i as u32;
            msg.log_time_ns = i * 1000;
            msg.publish_time_ns = i * 1000;
            w.write_raw(&ch, &msg).unwrap();
        }
        w.finish().unwrap();
    }
    let size = std::fs::metadata(&path).unwrap().len();
    let after_write = vm_hwm_kib().unwrap_or(0);
    let t1 = std::time::Instant::now();
    let mut count = 0u64;
    let mut last = None;
    for m in McapReader::open(&path).unwrap() {
        let m = m.unwrap();
        assert!(last.is_none_or(|t| t < m.log_time_ns));
        last = Some(m.log_time_ns);
        count += 1;
    }
    assert_eq!(count, n);
    let after_fwd = vm_hwm_kib().unwrap_or(0);
    let t2 = std::time::Instant::now();
    let mut count = 0u64;
    let mut last = None;
    for m in IndexedMessages::open(&path, &[], None, Order::Reverse).unwrap() {
        let m = m.unwrap();
        assert!(last.is_none_or(|t| t > m.log_time_ns));
        last = Some(m.log_time_ns);
        count += 1;
    }
    assert_eq!(count, n);
    let after_rev = vm_hwm_kib().unwrap_or(0);
    let t3 = std::time::Instant::now();
    let out = dir.path().join("copy.mcap");
    let mut w = McapWriter::create(&out).unwrap();
    assert_eq!(copy_all(&path, &mut w).unwrap().messages, n);
    w.finish().unwrap();
    let after_copy = vm_hwm_kib().unwrap_or(0);
    let t4 = std::time::Instant::now();
    eprintln!(
        "big file: {n} messages, {} MB; peak RSS KiB: start {start_kib}, after write {after_write}, \
         forward {after_fwd}, reverse {after_rev}, copy {after_copy}; seconds: write {:.1}, \
         forward {:.1}, reverse {:.1}, copy {:.1}",
        size >> 20,
        (t1 - t0).as_secs_f64(),
        (t2 - t1).as_secs_f64(),
        (t3 - t2).as_secs_f64(),
        (t4 - t3).as_secs_f64()
    );
    assert!(
        after_copy < start_kib + 100 * 1024,
        "peak RSS grew by {} KiB",
        after_copy - start_kib
    );
}

/// Channels registered before the copy take the low ids; copied channels
/// and schemas get other ids but identical content.
#[test]
fn copy_after_own_channels_remaps_ids() {
    let dir = tmpdir();
    let input = dir.path().join("in.mcap");
    write_sample(&input, 1000, small_chunks()).unwrap();
    let out = dir.path().join("out.mcap");
    let mut w = McapWriter::create(&out).unwrap();
    let own = w.channel::<Log>("/own").unwrap(); // schema 1, channel 1: taken
    let stats = copy_all(&input, &mut w).unwrap();
    assert!(stats.channel_map.values().all(|c| *c != own));
    w.write(&own, 7, &log(7)).unwrap();
    w.finish().unwrap();

    let strip = |m: &RawMessage| {
        let c = &m.channel;
        let s = c.schema.as_ref().unwrap();
        (
            c.topic.clone(),
            c.message_encoding.clone(),
            s.name.clone(),
            s.data.clone(),
            m.sequence,
            m.log_time_ns,
            m.publish_time_ns,
            m.data.clone(),
        )
    };
    let a: Vec<_> = forward_messages(&input).iter().map(strip).collect();
    let b: Vec<_> = forward_messages(&out)
        .iter()
        .filter(|m| m.topic() != "/own")
        .map(strip)
        .collect();
    assert_eq!(a, b);
    let s = read_summary(&out).unwrap();
    assert_eq!(s.message_count_by_topic["/own"], 1);
    // The Log schema is shared between /own and the copied /nav/events.
    assert_eq!(s.schemas.len(), 3);
}

/// The copy of `process` (`copy_recovering`) keeps an input's compressed
/// chunks byte for byte, re-compresses uncompressed ones, and gives a file
/// that the mcap crate reads with every CRC checked: the same records as the
/// input, then what was written after the copy.
#[test]
fn copy_recovering_keeps_compressed_chunks_as_they_are() {
    let dir = tmpdir();
    for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
        let input = dir.path().join(format!("in-{compression:?}.mcap"));
        let opts = WriterOptions {
            compression,
            ..small_chunks()
        };
        write_sample(&input, 3000, opts).unwrap();
        let copy_to = |name: &str| -> PathBuf {
            let out = dir.path().join(name);
            let mut w = McapWriter::create_with(&out, small_chunks()).unwrap();
            let cancel = std::sync::atomic::AtomicBool::new(false);
            let (stats, scan) = copy_recovering(&input, &mut w, &cancel).unwrap();
            assert!(scan.damage.is_empty(), "{:?}", scan.damage);
            assert_eq!(stats.messages, 3000 + 150 + 15);
            assert_eq!((stats.channels, stats.schemas), (3, 3));
            // A channel of our own after the copy, as `process` adds /nav/*.
            let ch = w.channel::<Log>("/nav/extra").unwrap();
            for t in 0..5u64 {
                w.write(&ch, 2_000_000_000 + t, &log(t)).unwrap();
            }
            w.finish().unwrap();
            out
        };
        let out = copy_to("out1.mcap");
        assert_eq!(
            std::fs::read(&out).unwrap(),
            std::fs::read(copy_to("out2.mcap")).unwrap(),
            "{compression:?}: deterministic"
        );
        let got = all_records(&out).unwrap();
        let want = all_records(&input).unwrap();
        assert_eq!(got[..want.len()], want[..], "{compression:?}");
        // A channel and 5 messages (the Log schema is the input's own).
        assert_eq!(got.len(), want.len() + 1 + 5);
        // The input's chunks, as they are (compressed), or re-compressed.
        let (si, so) = (read_summary(&input).unwrap(), read_summary(&out).unwrap());
        let (ib, ob) = (std::fs::read(&input).unwrap(), std::fs::read(&out).unwrap());
        let bytes =
            |b: &[u8], c: &ChunkInfo| b[c.offset as usize..(c.offset + c.length) as usize].to_vec();
        let same = si
            .chunks()
            .iter()
            .zip(so.chunks())
            .filter(|(a, b)| bytes(&ib, a) == bytes(&ob, b))
            .count();
        let expect = if compression == Compression::None {
            0
        } else {
            si.chunks().len()
        };
        assert_eq!(same, expect, "{compression:?}: chunks copied as they are");
        // Every chunk of the output is compressed (contract: zstd or lz4).
        for c in &so.inner.chunk_indexes {
            assert!(
                ["zstd", "lz4"].contains(&c.compression.as_str()),
                "{}",
                c.compression
            );
        }
        // The mcap crate, CRCs checked: linear reading and the summary.
        let n = mcap::MessageStream::new(&ob).unwrap().count();
        assert_eq!(n, 3000 + 150 + 15 + 5);
        assert!(mcap::MessageStream::new(&ob).unwrap().all(|m| m.is_ok()));
        let summary = mcap::Summary::read(&ob).unwrap().unwrap();
        assert_eq!(summary.stats.unwrap().message_count, n as u64);
        // Indexed reading in time order gives every message.
        assert_eq!(indexed(&out, &[], None, Order::Forward).len(), n);
    }
}
