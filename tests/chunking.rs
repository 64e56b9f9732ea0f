//! Chunk-independence (issue 7 item 6): the navigation output does not depend
//! on how the input is chunked and compressed, nor on the batch size and the
//! channel capacities of the stage graphs. A property test over such
//! settings on the shipped fixture, through the library's `process`.
use std::path::{Path, PathBuf};

use pignav::io::{
    Compression, CopyStats, IndexedMessages, McapReader, McapWriter, Order, WriterOptions,
};
use pignav::pipeline::process::{ProcessOptions, process};
use proptest::prelude::*;

const NAV_TOPICS: [&str; 8] = [
    "/nav/smoothed",
    "/nav/fix",
    "/nav/pose",
    "/nav/markers",
    "/nav/separation",
    "/nav/innovations",
    "/nav/curvature",
    "/nav/events",
];

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/demo")
        .join(name)
}

/// The fixture re-written with another chunk size and compression.
fn rechunk(dst: &Path, chunk_size: u64, compression: Compression) {
    let mut r = McapReader::open(&fixture("run.mcap")).unwrap();
    let opts = WriterOptions {
        chunk_size,
        compression,
        ..WriterOptions::default()
    };
    let mut w = McapWriter::create_with(dst, opts).unwrap();
    let mut stats = CopyStats::default();
    while let Some(rec) = r.next_record().unwrap() {
        stats.copy_record(&mut w, rec, "rechunk").unwrap();
    }
    w.finish().unwrap();
}

/// (topic, log time, payload) of every /nav/* message, in file order per topic.
type NavMessages = Vec<(String, u64, Vec<u8>)>;

fn nav_messages(out: &Path) -> NavMessages {
    let mut all = vec![];
    for topic in NAV_TOPICS {
        for m in IndexedMessages::open(out, &[topic], None, Order::Forward).unwrap() {
            let m = m.unwrap();
            all.push((topic.to_string(), m.log_time_ns, m.data));
        }
    }
    all
}

fn run(
    input: &Path,
    out: &Path,
    batch: usize,
    channel_capacity: usize,
) -> Vec<(String, u64, Vec<u8>)> {
    let opts = ProcessOptions {
        quiet: true,
        force: true,
        batch,
        channel_capacity,
        ..ProcessOptions::default()
    };
    process(input, &fixture("markers.csv"), Some(out), &opts).unwrap();
    nav_messages(out)
}

fn reference() -> &'static NavMessages {
    static REF: std::sync::OnceLock<(tempfile::TempDir, NavMessages)> = std::sync::OnceLock::new();
    &REF.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("ref.mcap");
        let d = ProcessOptions::default();
        let msgs = run(&fixture("run.mcap"), &out, d.batch, d.channel_capacity);
        (tmp, msgs)
    })
    .1
}

proptest! {
    // Each case processes the 2 km fixture (a few seconds): six cases cover
    // the three compressions and chunks from 16 KiB (one chunk per ~0.1 s of
    // IMU data) to 16 MiB (the whole file in two chunks).
    #![proptest_config(ProptestConfig { cases: 6, ..ProptestConfig::default() })]
    #[test]
    fn nav_output_is_independent_of_chunking_batching_and_channel_capacity(
        chunk_kib in prop::sample::select(vec![16u64, 100, 1024, 4096, 16384]),
        compression in prop::sample::select(vec![Compression::Zstd, Compression::Lz4, Compression::None]),
        batch in prop::sample::select(vec![1usize, 7, 256, 1024, 5000]),
        channel_capacity in prop::sample::select(vec![1usize, 2, 16, 64]),
    ) {
        let tmp = tempfile::tempdir().unwrap();
        let input = tmp.path().join("run.mcap");
        rechunk(&input, chunk_kib << 10, compression);
        let got = run(&input, &tmp.path().join("out.mcap"), batch, channel_capacity);
        let want = reference();
        prop_assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(want) {
            // Byte-identical payloads at the same times, topic by topic.
            prop_assert!(g == w, "{} at t={} ns differs", g.0, g.1);
        }
    }
}
