//! The read and write stages: an MCAP passes through the graph unchanged.
mod common;

use common::small_run;
use pignav::io::{McapReader, Record};
use pignav::pipeline::Graph;
use pignav::pipeline::mcap_stages::{McapCopySink, McapRecordSource};

/// Every record of a file, as comparable tuples (channel by topic, not id).
fn records(path: &std::path::Path) -> Vec<String> {
    let mut r = McapReader::open(path).unwrap();
    let mut v = Vec::new();
    while let Some(rec) = r.next_record().unwrap() {
        v.push(match rec {
            Record::Schema(_) | Record::Channel(_) => continue,
            Record::Message(m) => format!(
                "msg {} {} {} {} {:?} {:?}",
                m.channel.topic,
                m.sequence,
                m.log_time_ns,
                m.publish_time_ns,
                m.data,
                m.channel
                    .schema
                    .as_ref()
                    .map(|s| (&s.name, &s.encoding, s.data.len()))
            ),
            Record::Metadata { name, metadata } => format!("meta {name} {metadata:?}"),
            Record::Attachment { name, data, .. } => format!("att {name} {data:?}"),
        });
    }
    v
}

#[test]
fn an_mcap_passes_through_unchanged() {
    let input = small_run().join("run.mcap");
    let tmp = tempfile::tempdir().unwrap();
    let output = tmp.path().join("copy.mcap");
    for capacity in [1, 16] {
        let mut g = Graph::new(capacity);
        let port = g.source("read", McapRecordSource::open(&input).unwrap());
        let (n, stats) = g
            .finish(
                "write",
                port,
                McapCopySink::create(&output, &input).unwrap(),
            )
            .unwrap();
        assert!(n > 100_000);
        assert_eq!(stats.len(), 2);
        assert_eq!(records(&input), records(&output));
    }
}

#[test]
fn a_failing_stage_stops_the_graph_with_its_message() {
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("bad.mcap");
    std::fs::write(&bad, b"this is not an mcap file at all").unwrap();
    let output = tmp.path().join("out.mcap");
    // Either the reader refuses the file when it opens it, or the read stage fails
    // on its first record and stops the graph; both must name the file.
    let msg = match McapRecordSource::open(&bad) {
        Err(e) => format!("{e:#}"),
        Ok(src) => {
            let mut g = Graph::new(4);
            let port = g.source("read", src);
            let err = g
                .finish("write", port, McapCopySink::create(&output, &bad).unwrap())
                .unwrap_err();
            let msg = format!("{err:#}");
            assert!(msg.contains("stage `read`"), "{msg}");
            msg
        }
    };
    assert!(msg.contains("bad.mcap"), "{msg}");
    assert!(!output.exists(), "no partial output under the final name");
}
