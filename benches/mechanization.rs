//! Throughput of the strapdown mechanization: `Strapdown::forward`,
//! `step_backward` and `EarthCache::backward` over a pre-generated buffer of
//! realistic increments (a tool moving at about 3 m/s with small rotations,
//! 200 Hz).
//!
//! Run with `cargo bench --bench mechanization`; criterion reports the
//! throughput in samples (elements) per second.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::Vector3;
use pignav::earth::{earth_rate_enu_rad_s, gravity_enu_m_s2};
use pignav::ins::{EarthCache, ImuIncrement, NavState, Strapdown, step_backward};

mod common;

const N: usize = 100_000;
const DT_S: f64 = 0.005;
const DT_NS: u64 = 5_000_000;

fn start_state() -> NavState {
    common::moving_state(-0.02)
}

/// Increments of a body moving at ~3 m/s: the Earth rate and gravity
/// resolved in the start attitude, plus small oscillating rotations
/// (~0.01–0.05 rad/s) and accelerations (~0.05 m/s²).
fn samples() -> Vec<ImuIncrement> {
    let s0 = start_state();
    let cnb = s0.att.inverse();
    let w_ie_b = cnb * earth_rate_enu_rad_s(s0.pos.lat_rad);
    let f_b = cnb * -gravity_enu_m_s2(s0.pos.lat_rad, s0.pos.height_m);
    (1..=N as u64)
        .map(|k| {
            let t = k as f64 * DT_S;
            let w = w_ie_b
                + Vector3::new(
                    0.01 * (0.9 * t).sin(),
                    0.02 * (0.35 * t).cos(),
                    0.05 * (0.1 * t).sin(),
                );
            let f = f_b
                + Vector3::new(
                    0.05 * (0.2 * t).sin(),
                    0.03 * (0.5 * t).cos(),
                    0.02 * (1.3 * t).sin(),
                );
            ImuIncrement {
                t_ns: k * DT_NS,
                dt_s: DT_S,
                dtheta_rad: w * DT_S,
                dv_m_s: f * DT_S,
            }
        })
        .collect()
}

fn mechanization(c: &mut Criterion) {
    let buf = samples();
    let start = start_state();
    let mut g = c.benchmark_group("mechanization");
    g.throughput(Throughput::Elements(N as u64));
    g.sample_size(20);
    g.measurement_time(Duration::from_secs(8));

    g.bench_function("strapdown_forward_100k", |b| {
        b.iter(|| {
            let mut sd = Strapdown::new(black_box(start));
            for smp in black_box(&buf) {
                sd.forward(smp);
            }
            black_box(sd.state)
        })
    });

    // The end state of the forward run, to integrate back from.
    let mut sd = Strapdown::new(start);
    for smp in &buf {
        sd.forward(smp);
    }
    let end = sd.state;
    g.bench_function("step_backward_100k", |b| {
        b.iter(|| {
            let mut s = black_box(end);
            let buf = black_box(&buf);
            for k in (0..buf.len()).rev() {
                s = step_backward(&s, k.checked_sub(1).map(|j| &buf[j]), &buf[k]);
            }
            black_box(s)
        })
    });
    // The Kalman filter's backward mechanization: the Earth terms kept
    // between steps (`EarthCache`), as `Strapdown` keeps them forward.
    g.bench_function("earthcache_backward_100k", |b| {
        b.iter(|| {
            let mut cache = EarthCache::default();
            let mut s = black_box(end);
            let buf = black_box(&buf);
            for k in (0..buf.len()).rev() {
                s = cache.backward(&s, k.checked_sub(1).map(|j| &buf[j]), &buf[k]);
            }
            black_box(s)
        })
    });
    g.finish();
}

criterion_group!(benches, mechanization);
criterion_main!(benches);
