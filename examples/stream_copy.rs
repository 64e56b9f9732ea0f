//! Streaming benchmark of the foundation (BENCHMARKS.md): copies an MCAP file
//! through the pipeline's read and write stages, as `process` will.
//! `cargo run --release --example stream_copy -- IN.mcap OUT.mcap`
use std::path::PathBuf;

use pignav::pipeline::Graph;
use pignav::pipeline::mcap_stages::{McapCopySink, McapRecordSource};

fn main() -> anyhow::Result<()> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let [input, output] = args.as_slice() else {
        anyhow::bail!("usage: stream_copy IN.mcap OUT.mcap");
    };
    pignav::io::ensure_distinct(input, output)?;
    let t0 = std::time::Instant::now();
    let mut g = Graph::new(8);
    let port = g.source("read", McapRecordSource::open(input)?);
    let (messages, stats) = g.finish("write", port, McapCopySink::create(output, input)?)?;
    println!(
        "copied {messages} messages in {:.2} s",
        t0.elapsed().as_secs_f64()
    );
    for s in stats {
        println!(
            "  {:<6} busy {:>7.2} s, blocked on send {:>7.2} s",
            s.name,
            s.busy.as_secs_f64(),
            s.blocked_on_send.as_secs_f64()
        );
    }
    Ok(())
}
