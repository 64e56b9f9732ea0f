//! Prints, as one JSON object, the mean truth heading, pitch and roll (deg)
//! of `/truth/nav` over [T0, T1] (s): the reference of `tools/bench_align.py`
//! for the attitude at rest in the launch trap (a benchmark aid).
//! `cargo run --release --example truth_attitude -- TRUTH.mcap T0_S T1_S`
use pignav::io::{IndexedMessages, Order};
fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    anyhow::ensure!(a.len() == 4, "usage: truth_attitude TRUTH.mcap T0_S T1_S");
    let (t0, t1): (f64, f64) = (a[2].parse()?, a[3].parse()?);
    let range = Some(((t0 * 1e9) as u64, (t1 * 1e9) as u64));
    let (mut n, mut h, mut p, mut r) = (0.0, 0.0, 0.0, 0.0);
    let mut h_ref = None;
    for m in IndexedMessages::open(
        std::path::Path::new(&a[1]),
        &["/truth/nav"],
        range,
        Order::Forward,
    )? {
        let s: pignav::msg::NavState = m?.decode()?;
        // Heading averaged as a wrapped difference from the first sample.
        let h0 = *h_ref.get_or_insert(s.heading_deg);
        h += (s.heading_deg - h0 + 180.0).rem_euclid(360.0) - 180.0;
        p += s.pitch_deg;
        r += s.roll_deg;
        n += 1.0;
    }
    anyhow::ensure!(n > 0.0, "{}: no /truth/nav samples in [{t0}, {t1}] s", a[1]);
    let h0 = h_ref.unwrap_or(0.0);
    println!(
        "{{\"samples\":{n},\"heading_deg\":{},\"pitch_deg\":{},\"roll_deg\":{}}}",
        (h0 + h / n).rem_euclid(360.0),
        p / n,
        r / n
    );
    Ok(())
}
