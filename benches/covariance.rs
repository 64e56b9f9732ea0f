//! Cost of one covariance time step of the error model (N states, 27) (issue 7:
//! the filter stages bound `process`): the dynamics matrix F, the transition
//! Φ = I + FΔt + ½(FΔt)², Thornton's time update of U-D factors, and the 9×9
//! navigation block of P that the merge and the output need.
//!
//! Run with `cargo bench --bench covariance`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Vector3;
use pignav::filter::UdCovariance;
use pignav::filter::model::{
    self, Linearization, N, SensorClass, StateMat, StateVec, initial_variances,
};

mod common;

fn linearization() -> Linearization {
    // Rolled well away from level, so every roll-dependent term is non-zero.
    let s = common::moving_state(1.2);
    let f_b = s.att.inverse() * Vector3::new(0.01, 0.02, 9.81);
    Linearization::at(&s, &f_b)
}

/// A covariance as the filter holds it in motion: the initial one after a
/// few hundred steps with correlations built up.
fn warmed(class: &SensorClass, lin: &Linearization) -> UdCovariance<N> {
    let p0: StateVec = initial_variances(
        class,
        Vector3::new(0.1, 0.1, 0.15),
        0.01,
        Vector3::new(1e-4, 1e-4, 1e-3),
    );
    let mut p = UdCovariance::from_diagonal(&p0).expect("positive variances");
    let f: StateMat = model::dynamics(lin, class);
    let phi = model::transition(&f, 0.1);
    let q = model::process_noise::<N>(class, 0.1);
    for _ in 0..300 {
        p.time_update(&phi, &q).expect("finite");
    }
    p
}

fn covariance(c: &mut Criterion) {
    let class = SensorClass::default();
    let lin = linearization();
    let f: StateMat = model::dynamics(&lin, &class);
    let phi = model::transition(&f, 0.1);
    let q = model::process_noise::<N>(&class, 0.1);
    let p = warmed(&class, &lin);
    let mut g = c.benchmark_group("covariance");
    g.bench_function(format!("dynamics_{N}"), |b| {
        b.iter(|| model::dynamics::<N>(black_box(&lin), black_box(&class)))
    });
    g.bench_function(format!("transition_{N}"), |b| {
        b.iter(|| model::transition(black_box(&f), black_box(0.1)))
    });
    g.bench_function(format!("time_update_{N}"), |b| {
        b.iter(|| {
            let mut p = black_box(p);
            p.time_update(black_box(&phi), black_box(&q))
                .expect("finite");
            p
        })
    });
    g.bench_function(format!("full_covariance_{N}"), |b| {
        b.iter(|| black_box(&p).covariance())
    });
    g.bench_function(format!("nav_block_9_of_{N}"), |b| {
        b.iter(|| black_box(&p).leading_covariance::<9>())
    });
    g.finish();
}

criterion_group!(benches, covariance);
criterion_main!(benches);
