use pignav::earth::{Geodetic, enu_from};
use pignav::io::{IndexedMessages, Order};
use pignav::msg::NavState;
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let sol: Vec<NavState> =
        IndexedMessages::open(a[1].as_ref(), &["/nav/smoothed"], None, Order::Forward)
            .unwrap()
            .map(|m| m.unwrap().decode().unwrap())
            .collect();
    let tru: Vec<NavState> =
        IndexedMessages::open(a[2].as_ref(), &["/truth/nav"], None, Order::Forward)
            .unwrap()
            .map(|m| m.unwrap().decode().unwrap())
            .collect();
    let mut j = 0;
    for (i, s) in sol.iter().enumerate() {
        while j + 1 < tru.len() && tru[j + 1].timestamp_ns <= s.timestamp_ns {
            j += 1;
        }
        if tru[j].timestamp_ns != s.timestamp_ns {
            continue;
        }
        if i % 300 != 0 {
            continue;
        }
        let t = &tru[j];
        let d = enu_from(
            &Geodetic::from_deg(t.latitude_deg, t.longitude_deg, t.height_m),
            &Geodetic::from_deg(s.latitude_deg, s.longitude_deg, s.height_m),
        );
        let v = s.velocity_enu.unwrap();
        let vt = t.velocity_enu.unwrap();
        println!(
            "t={:7.1} dist={:7.1} dE={:8.4} dN={:8.4} dU={:8.4} dvE={:9.2e} dvN={:9.2e} dvU={:9.2e} dhead={:9.2e} dpitch={:9.2e} droll={:9.2e} pitch={:6.1}",
            s.timestamp_ns as f64 * 1e-9,
            t.distance_m,
            d.x,
            d.y,
            d.z,
            v.x - vt.x,
            v.y - vt.y,
            v.z - vt.z,
            s.heading_deg - t.heading_deg,
            s.pitch_deg - t.pitch_deg,
            s.roll_deg - t.roll_deg,
            t.pitch_deg
        );
    }
}
