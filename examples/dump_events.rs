//! Prints /nav/events and /nav/markers of an output file (a debugging aid).
use pignav::io::{IndexedMessages, Order};
fn main() -> anyhow::Result<()> {
    let p = std::path::PathBuf::from(std::env::args().nth(1).expect("OUT.mcap"));
    for m in IndexedMessages::open(&p, &["/nav/events"], None, Order::Forward)? {
        let l: foxglove::messages::Log = m?.decode()?;
        println!("event L{} {}", l.level, l.message);
    }
    for m in IndexedMessages::open(&p, &["/nav/markers"], None, Order::Forward)? {
        let r: pignav::msg::MarkerResidual = m?.decode()?;
        let v = r.residual_enu_m.unwrap_or_default();
        println!(
            "{} {} used={} res=({:.2},{:.2},{:.2}) {:.0} m: {}",
            r.marker_id, r.kind, r.used, v.x, v.y, v.z, r.distance_m, r.reason
        );
    }
    Ok(())
}
