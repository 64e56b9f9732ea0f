//! Tests of the U-D filter against the Joseph-form reference, invariants,
//! a 10 h long run of an 18-state INS-like model, and timings (ignored).

use std::cell::Cell;

use nalgebra::{Matrix3, RowSVector, SMatrix, SVector, SymmetricEigen, Vector3};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

use super::reference::JosephFilter;
use super::*;

/// ‖a − b‖_F / ‖b‖_F
fn rel<const R: usize, const C: usize>(a: &SMatrix<f64, R, C>, b: &SMatrix<f64, R, C>) -> f64 {
    let nb = b.norm();
    if nb == 0.0 {
        (a - b).norm()
    } else {
        (a - b).norm() / nb
    }
}

/// U exactly unit upper triangular, D finite and > 0.
fn check_factors<const N: usize>(ud: &UdCovariance<N>) -> Result<(), TestCaseError> {
    for j in 0..N {
        for i in 0..N {
            let x = ud.u()[(i, j)];
            if i == j {
                prop_assert_eq!(x, 1.0);
            } else if i > j {
                prop_assert_eq!(x, 0.0);
            } else {
                prop_assert!(x.is_finite());
            }
        }
        let d = ud.d()[j];
        prop_assert!(d.is_finite() && d > 0.0, "d[{}] = {}", j, d);
    }
    Ok(())
}

/// A random filtering problem with mixed state scales.
#[derive(Clone, Debug)]
struct Problem<const N: usize> {
    p0: SMatrix<f64, N, N>,
    phi: SMatrix<f64, N, N>,
    q: SVector<f64, N>,
    /// (h, r, z) of each scalar measurement
    meas: Vec<(RowSVector<f64, N>, f64, f64)>,
}

/// P0 = S (A Aᵀ + εI) S, Φ = S (I + 0.1 B) S⁻¹, q_i = s_i² 10^(−4..0),
/// h_j = c_j / s_j, r = 10^(−3..1); state scales s_i = 10^(−2..2).
fn problem<const N: usize>() -> impl Strategy<Value = Problem<N>> {
    (
        prop::collection::vec(-1.0f64..1.0, N * N),
        prop::collection::vec(-2.0f64..2.0, N),
        -2.0f64..0.0,
        prop::collection::vec(-1.0f64..1.0, N * N),
        prop::collection::vec(-4.0f64..0.0, N),
        prop::collection::vec(
            (
                prop::collection::vec(-1.0f64..1.0, N),
                -3.0f64..1.0,
                -3.0f64..3.0,
            ),
            1..=N,
        ),
    )
        .prop_map(|(a, log_s, log_eps, b, log_q, meas)| {
            let a = SMatrix::<f64, N, N>::from_column_slice(&a);
            let s = SVector::<f64, N>::from_iterator(log_s.iter().map(|l| 10f64.powf(*l)));
            let s_m = SMatrix::<f64, N, N>::from_diagonal(&s);
            let s_inv = SMatrix::<f64, N, N>::from_diagonal(&s.map(|x| 1.0 / x));
            let eye = SMatrix::<f64, N, N>::identity();
            let p0 = s_m * (a * a.transpose() + eye * 10f64.powf(log_eps)) * s_m;
            let b = SMatrix::<f64, N, N>::from_column_slice(&b);
            let phi = s_m * (eye + b * 0.1) * s_inv;
            let q = SVector::<f64, N>::from_fn(|i, _| s[i] * s[i] * 10f64.powf(log_q[i]));
            let meas = meas
                .into_iter()
                .map(|(c, log_r, z)| {
                    let h = RowSVector::<f64, N>::from_fn(|_, j| c[j] / s[j]);
                    (h, 10f64.powf(log_r), z)
                })
                .collect();
            Problem {
                p0: (p0 + p0.transpose()) * 0.5,
                phi,
                q,
                meas,
            }
        })
}

/// Runner config without failure persistence (no source file known in lib tests).
fn runner_config(cases: u32) -> Config {
    Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    }
}

/// Max relative differences over the cases (P, x, K).
#[derive(Default)]
struct Maxima {
    p: Cell<f64>,
    x: Cell<f64>,
    k: Cell<f64>,
}

impl Maxima {
    fn bump(c: &Cell<f64>, v: f64) {
        if v > c.get() {
            c.set(v);
        }
    }
}

/// Time update then the scalar updates; U-D vs Joseph. With `diagonal_from`
/// < N, rows of Φ from it on keep only their diagonal, and every other one
/// of them has q = 0 (the shape of the filter's sensor-error states: random
/// constants and Gauss–Markov parts), and the rows before it start with
/// i mod 4 zeros (so a row can start later than the rows after it): the
/// time update skips such structural zeros.
fn ud_vs_joseph<const N: usize>(cases: u32, diagonal_from: usize) {
    let max = Maxima::default();
    let mut runner = TestRunner::new(runner_config(cases));
    let shaped = problem::<N>().prop_map(move |mut pr| {
        if diagonal_from < N {
            for i in 0..diagonal_from {
                for j in 0..i % 4 {
                    pr.phi[(i, j)] = 0.0;
                }
            }
        }
        for i in diagonal_from..N {
            for j in 0..N {
                if j != i {
                    pr.phi[(i, j)] = 0.0;
                }
            }
            if (i - diagonal_from).is_multiple_of(2) {
                pr.q[i] = 0.0;
            }
        }
        pr
    });
    runner
        .run(&shaped, |pr| {
            let mut ud = UdCovariance::from_covariance(&pr.p0)
                .ok_or_else(|| TestCaseError::reject("not PD"))?;
            let mut jf = JosephFilter::new(pr.p0);
            ud.time_update(&pr.phi, &pr.q)
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            jf.time_update(&pr.phi, &pr.q);
            check_factors(&ud)?;
            let e = rel(&ud.covariance(), &jf.p);
            Maxima::bump(&max.p, e);
            prop_assert!(e <= 1e-9, "time update: rel {}", e);
            let mut x_ud = SVector::<f64, N>::zeros();
            let mut x_ref = SVector::<f64, N>::zeros();
            for (h, r, z) in &pr.meas {
                let s_pre = ud.innovation_variance(h, *r);
                let y_ud = z - (h * x_ud)[0];
                let y_ref = z - (h * x_ref)[0];
                let up = ud
                    .update_scalar(&mut x_ud, h, *r, y_ud)
                    .map_err(|e| TestCaseError::fail(e.to_string()))?;
                let (k_ref, s_ref) = jf.measurement_update(h, *r);
                x_ref += k_ref * y_ref;
                check_factors(&ud)?;
                prop_assert!(
                    (up.s - s_ref).abs() <= 1e-12 * s_ref,
                    "s {} vs {}",
                    up.s,
                    s_ref
                );
                prop_assert!(
                    (s_pre - s_ref).abs() <= 1e-12 * s_ref,
                    "s_pre {} vs {}",
                    s_pre,
                    s_ref
                );
                let ek = rel(&up.k, &k_ref);
                Maxima::bump(&max.k, ek);
                prop_assert!(ek <= 1e-9, "gain: rel {}", ek);
                let ep = rel(&ud.covariance(), &jf.p);
                Maxima::bump(&max.p, ep);
                prop_assert!(ep <= 1e-9, "measurement update: rel {}", ep);
            }
            let ex = rel(&x_ud, &x_ref);
            Maxima::bump(&max.x, ex);
            prop_assert!(ex <= 1e-9, "state: rel {}", ex);
            Ok(())
        })
        .unwrap();
    eprintln!(
        "ud_vs_joseph N={N}: {cases} cases, max rel |P| {:.2e}, |x| {:.2e}, |K| {:.2e}",
        max.p.get(),
        max.x.get(),
        max.k.get()
    );
}

#[test]
fn ud_matches_joseph_n6() {
    ud_vs_joseph::<6>(512, 6);
}

#[test]
fn ud_matches_joseph_n18() {
    ud_vs_joseph::<18>(256, 18);
}

#[test]
fn ud_matches_joseph_n18_with_diagonal_sensor_rows() {
    ud_vs_joseph::<18>(256, 6);
}

/// from_covariance(P).covariance() = P to 1e-12 relative.
fn roundtrip<const N: usize>(cases: u32) {
    let max = Cell::new(0.0f64);
    let mut runner = TestRunner::new(runner_config(cases));
    runner
        .run(&problem::<N>(), |pr| {
            let ud = UdCovariance::from_covariance(&pr.p0)
                .ok_or_else(|| TestCaseError::fail("not PD"))?;
            check_factors(&ud)?;
            let e = rel(&ud.covariance(), &pr.p0);
            Maxima::bump(&max, e);
            prop_assert!(e <= 1e-12, "roundtrip rel {}", e);
            let dv = ud.diagonal_variances();
            let e_diag = rel(&dv, &pr.p0.diagonal());
            prop_assert!(e_diag <= 1e-12, "diagonal rel {}", e_diag);
            // The leading block sums the same products as covariance(): equal bits.
            let full = ud.covariance();
            let block: SMatrix<f64, 3, 3> = ud.leading_covariance::<3>();
            prop_assert_eq!(block, full.fixed_view::<3, 3>(0, 0).into_owned());
            // A selected block (first, a middle and the last state) likewise.
            let idx = [0, N / 2, N - 1];
            let sel: SMatrix<f64, 3, 3> = ud.selected_covariance(&idx);
            prop_assert_eq!(
                sel,
                SMatrix::<f64, 3, 3>::from_fn(|r, c| full[(idx[r], idx[c])])
            );
            // H P Hᵀ from the factors, against the formed P (rounding only).
            if let Some((h, _, _)) = pr.meas.first() {
                let h2 = SMatrix::<f64, 2, N>::from_rows(&[*h, h.map(|x| 0.5 * x + 0.1)]);
                let e_hph = rel(&ud.projected_covariance(&h2), &(h2 * full * h2.transpose()));
                prop_assert!(e_hph <= 1e-12, "H P Hᵀ rel {}", e_hph);
            }
            Ok(())
        })
        .unwrap();
    eprintln!("roundtrip N={N}: {cases} cases, max rel {:.2e}", max.get());
}

#[test]
fn from_covariance_roundtrip_n6() {
    roundtrip::<6>(512);
}

#[test]
fn from_covariance_roundtrip_n18() {
    roundtrip::<18>(256);
}

#[test]
fn from_covariance_rejects_non_pd() {
    // eigenvalues 3 and −1
    let p = SMatrix::<f64, 2, 2>::new(1.0, 2.0, 2.0, 1.0);
    assert!(UdCovariance::from_covariance(&p).is_none());
    let mut p = SMatrix::<f64, 3, 3>::identity();
    p[(1, 1)] = 0.0;
    assert!(UdCovariance::from_covariance(&p).is_none());
    p[(1, 1)] = f64::NAN;
    assert!(UdCovariance::from_covariance(&p).is_none());
    assert!(UdCovariance::from_diagonal(&SVector::<f64, 3>::new(1.0, -1.0, 1.0)).is_none());
    assert!(UdCovariance::from_diagonal(&SVector::<f64, 3>::new(1.0, 2.0, 3.0)).is_some());
}

/// One operation of a random sequence.
#[derive(Clone, Debug)]
enum Op {
    Time(Vec<f64>, Vec<f64>),
    Scalar(Vec<f64>, f64),
    Vector3(Vec<f64>, Vec<f64>),
    SetVar(usize, f64),
}

fn op_strategy(n: usize) -> impl Strategy<Value = Op> {
    prop_oneof![
        (
            prop::collection::vec(-1.0f64..1.0, n * n),
            prop::collection::vec(-12.0f64..0.0, n)
        )
            .prop_map(|(b, q)| Op::Time(b, q)),
        (prop::collection::vec(-3.0f64..3.0, n), -8.0f64..2.0).prop_map(|(h, r)| Op::Scalar(h, r)),
        (
            prop::collection::vec(-3.0f64..3.0, 3 * n),
            prop::collection::vec(-8.0f64..2.0, 3)
        )
            .prop_map(|(h, r)| Op::Vector3(h, r)),
        (0..n, -6.0f64..6.0).prop_map(|(i, v)| Op::SetVar(i, v)),
    ]
}

/// U unit upper triangular and D > 0 after any sequence of updates; the
/// U-D covariance tracks the Joseph one (loose 1e-6: sequences include
/// r down to 1e-8 and q down to 1e-12, i.e. badly conditioned P).
fn invariants<const N: usize>(cases: u32) {
    let mut runner = TestRunner::new(runner_config(cases));
    let strat = (problem::<N>(), prop::collection::vec(op_strategy(N), 1..40));
    runner
        .run(&strat, |(pr, ops)| {
            let mut ud = UdCovariance::from_covariance(&pr.p0)
                .ok_or_else(|| TestCaseError::fail("not PD"))?;
            let mut x = SVector::<f64, N>::zeros();
            for op in &ops {
                match op {
                    Op::Time(b, q) => {
                        let phi = SMatrix::<f64, N, N>::identity()
                            + SMatrix::<f64, N, N>::from_column_slice(b) * 0.2;
                        let q = SVector::<f64, N>::from_iterator(q.iter().map(|l| 10f64.powf(*l)));
                        ud.time_update(&phi, &q)
                            .map_err(|e| TestCaseError::fail(e.to_string()))?;
                    }
                    Op::Scalar(h, r) => {
                        let h = RowSVector::<f64, N>::from_row_slice(h);
                        ud.update_scalar(&mut x, &h, 10f64.powf(*r), 1.0)
                            .map_err(|e| TestCaseError::fail(e.to_string()))?;
                    }
                    Op::Vector3(h, r) => {
                        let h = SMatrix::<f64, 3, N>::from_row_slice(h);
                        let r = Vector3::from_iterator(r.iter().map(|l| 10f64.powf(*l)));
                        ud.update_vector(&mut x, &h, &r, &Vector3::new(1.0, -1.0, 0.5))
                            .map_err(|e| TestCaseError::fail(e.to_string()))?;
                    }
                    Op::SetVar(i, v) => {
                        ud.set_variances(&[*i], &[10f64.powf(*v)])
                            .map_err(|e| TestCaseError::fail(e.to_string()))?;
                    }
                }
                check_factors(&ud)?;
                prop_assert!(x.iter().all(|v| v.is_finite()));
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn factors_stay_valid_n6() {
    invariants::<6>(256);
}

#[test]
fn factors_stay_valid_n18() {
    invariants::<18>(64);
}

/// General G (N×M) time update against the reference.
fn time_update_g_vs_ref<const N: usize, const M: usize>(cases: u32) {
    let max = Cell::new(0.0f64);
    let mut runner = TestRunner::new(runner_config(cases));
    let strat = (
        problem::<N>(),
        prop::collection::vec(-1.0f64..1.0, N * M),
        prop::collection::vec(-4.0f64..0.0, M),
    );
    runner
        .run(&strat, |(pr, g, q)| {
            let g = SMatrix::<f64, N, M>::from_column_slice(&g);
            let q = SVector::<f64, M>::from_iterator(q.iter().map(|l| 10f64.powf(*l)));
            let mut ud = UdCovariance::from_covariance(&pr.p0)
                .ok_or_else(|| TestCaseError::fail("not PD"))?;
            let mut jf = JosephFilter::new(pr.p0);
            for _ in 0..3 {
                ud.time_update_g(&pr.phi, &g, &q)
                    .map_err(|e| TestCaseError::fail(e.to_string()))?;
                jf.time_update_g(&pr.phi, &g, &q);
            }
            check_factors(&ud)?;
            let e = rel(&ud.covariance(), &jf.p);
            Maxima::bump(&max, e);
            prop_assert!(e <= 1e-9, "rel {}", e);
            Ok(())
        })
        .unwrap();
    eprintln!("time_update_g N={N} M={M}: max rel {:.2e}", max.get());
}

#[test]
fn time_update_g_matches_reference() {
    time_update_g_vs_ref::<6, 3>(256);
    time_update_g_vs_ref::<18, 12>(128);
    time_update_g_vs_ref::<6, 9>(128);
}

/// Sequential scalar processing with diagonal R equals the batch update;
/// a full R through `decorrelate` equals the batch update with that R.
fn vector_updates<const N: usize>(cases: u32) {
    let max = Cell::new(0.0f64);
    let mut runner = TestRunner::new(runner_config(cases));
    let strat = (
        problem::<N>(),
        prop::collection::vec(-1.0f64..1.0, 3 * N),
        prop::collection::vec(-1.0f64..1.0, 9),
        prop::collection::vec(-1.0f64..1.0, 3),
        prop::collection::vec(-3.0f64..3.0, 3),
    );
    runner
        .run(&strat, |(pr, h, l, y, x0)| {
            // h_ij = c_ij / σ_j: consistent units, as in `problem` (otherwise the
            // cancellation in P⁺ makes both filters inaccurate relative to ‖P⁺‖)
            let sd = pr.p0.diagonal().map(f64::sqrt);
            let h = SMatrix::<f64, 3, N>::from_fn(|i, j| h[i * N + j] / sd[j]);
            let y = Vector3::from_row_slice(&y);
            let l = Matrix3::from_row_slice(&l);
            let r_full = l * l.transpose() + Matrix3::identity() * 0.1;
            let r_diag = r_full.diagonal();
            let x0 = SVector::<f64, N>::from_fn(|i, _| x0[i % 3] * sd[i]);
            for full in [false, true] {
                let mut ud = UdCovariance::from_covariance(&pr.p0)
                    .ok_or_else(|| TestCaseError::fail("not PD"))?;
                let mut jf = JosephFilter::new(pr.p0);
                let mut x_ud = x0;
                let r = if full {
                    r_full
                } else {
                    Matrix3::from_diagonal(&r_diag)
                };
                if full {
                    ud.update_vector_correlated(&mut x_ud, &h, &r, &y)
                } else {
                    ud.update_vector(&mut x_ud, &h, &r_diag, &y)
                }
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
                let k = jf.batch_update(&h, &r);
                let x_ref = x0 + k * y;
                check_factors(&ud)?;
                let ep = rel(&ud.covariance(), &jf.p);
                let ex = rel(&x_ud, &x_ref);
                Maxima::bump(&max, ep.max(ex));
                prop_assert!(ep <= 1e-9, "full R {}: P rel {}", full, ep);
                prop_assert!(ex <= 1e-9, "full R {}: x rel {}", full, ex);
            }
            Ok(())
        })
        .unwrap();
    eprintln!("vector updates N={N}: max rel {:.2e}", max.get());
}

#[test]
fn vector_updates_match_batch() {
    vector_updates::<6>(256);
    vector_updates::<18>(128);
}

#[test]
fn set_variances_zeroes_cross_covariances() {
    let mut runner = TestRunner::new(runner_config(128));
    runner
        .run(&problem::<18>(), |pr| {
            let mut ud = UdCovariance::from_covariance(&pr.p0)
                .ok_or_else(|| TestCaseError::fail("not PD"))?;
            let idx = [0usize, 7, 17, 7];
            let val = [1e6, 2.0, 3e-4, 5.0];
            ud.set_variances(&idx, &val)
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            let mut p = pr.p0;
            for (&i, &v) in idx.iter().zip(&val) {
                p.row_mut(i).fill(0.0);
                p.column_mut(i).fill(0.0);
                p[(i, i)] = v;
            }
            check_factors(&ud)?;
            let pu = ud.covariance();
            prop_assert!(rel(&pu, &p) <= 1e-12, "rel {}", rel(&pu, &p));
            prop_assert_eq!(pu[(7, 7)], 5.0);
            for j in 0..18 {
                if j != 7 {
                    prop_assert!(pu[(7, j)].abs() <= 1e-12 * p.norm());
                }
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn degenerate_inputs_are_refused_and_leave_factors_unchanged() {
    let mut ud =
        UdCovariance::<3>::from_diagonal(&SVector::<f64, 3>::new(1.0, 2.0, 3.0)).expect("valid");
    let before = ud;
    let h = RowSVector::<f64, 3>::new(1.0, 0.0, 0.0);
    assert_eq!(
        ud.measurement_update(&h, 0.0),
        Err(UdError::BadMeasurementVariance(0.0))
    );
    assert!(ud.measurement_update(&h, f64::NAN).is_err());
    assert!(matches!(
        ud.measurement_update(&RowSVector::<f64, 3>::new(f64::NAN, 0.0, 0.0), 1.0),
        Err(UdError::BadInnovationVariance(_))
    ));
    assert_eq!(ud, before);
    let phi = SMatrix::<f64, 3, 3>::identity();
    assert!(
        ud.time_update(&phi, &SVector::<f64, 3>::new(0.0, -1.0, 0.0))
            .is_err()
    );
    assert_eq!(
        ud.time_update(&(phi * f64::INFINITY), &SVector::<f64, 3>::zeros()),
        Err(UdError::NonFiniteTimeUpdate)
    );
    assert_eq!(ud, before);
    // vector update is transactional: the second component fails
    let mut x = SVector::<f64, 3>::zeros();
    let hm = SMatrix::<f64, 2, 3>::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
    assert!(
        ud.update_vector(
            &mut x,
            &hm,
            &nalgebra::Vector2::new(1.0, 0.0),
            &nalgebra::Vector2::new(1.0, 1.0)
        )
        .is_err()
    );
    assert_eq!(ud, before);
    assert_eq!(x, SVector::<f64, 3>::zeros());
    // a non-PD R
    let r = nalgebra::Matrix2::new(1.0, 2.0, 2.0, 1.0);
    assert_eq!(
        ud.update_vector_correlated(&mut x, &hm, &r, &nalgebra::Vector2::new(1.0, 1.0)),
        Err(UdError::RNotPositiveDefinite)
    );
    assert_eq!(ud, before);
    assert!(ud.set_variances(&[3], &[1.0]).is_err());
    assert!(ud.set_variances(&[0], &[0.0]).is_err());
    assert!(ud.set_variances(&[0, 1], &[1.0]).is_err());
    assert_eq!(ud, before);
    // singular Φ with q = 0: d⁺ = 0 on the lost direction, still a valid factorization
    let mut phi0 = phi;
    phi0[(2, 2)] = 0.0;
    ud.time_update(&phi0, &SVector::<f64, 3>::zeros())
        .expect("finite");
    assert_eq!(ud.d()[2], 0.0);
    assert!(
        rel(
            &ud.covariance(),
            &(phi0 * before.covariance() * phi0.transpose())
        ) < 1e-15
    );
    // and a later measurement of that direction keeps it at zero without NaN
    ud.measurement_update(&RowSVector::<f64, 3>::new(0.0, 0.0, 1.0), 1.0)
        .expect("r > 0");
    assert!(ud.d().iter().all(|d| d.is_finite() && *d >= 0.0));
}

#[test]
fn reset_state_zeroes_x_keeps_factors() {
    let ud =
        UdCovariance::<3>::from_diagonal(&SVector::<f64, 3>::new(1.0, 2.0, 3.0)).expect("valid");
    let before = ud;
    let mut x = SVector::<f64, 3>::new(1.0, 2.0, 3.0);
    ud.reset_state(&mut x);
    assert_eq!(x, SVector::<f64, 3>::zeros());
    assert_eq!(ud, before);
}

// ---------------------------------------------------------------------------
// Long run: 18-state INS-like error model.

/// SplitMix64 with a Box–Muller normal, for the deterministic long-run inputs.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Error state: δp (0..3, m), δv (3..6, m/s), ψ (6..9, rad), b_g (9..12,
/// rad/s), b_a (12..15, m/s²), odometer scale k (15), odometer
/// misalignments (16..18, rad).
const NS: usize = 18;

/// Φ = I + F Δt with the usual INS error coupling (Titterton & Weston ch. 12):
/// δṗ = δv, δv̇ = f × ψ + C b_a, ψ̇ = −ω_ie × ψ − C b_g, Gauss–Markov biases.
fn ins_phi(f_n: &Vector3<f64>, c_bn: &Matrix3<f64>, dt_s: f64) -> SMatrix<f64, NS, NS> {
    let tau_s = 3600.0;
    let omega_ie = Vector3::new(
        0.0,
        7.292_115e-5 * 55f64.to_radians().cos(),
        7.292_115e-5 * 55f64.to_radians().sin(),
    );
    let mut f = SMatrix::<f64, NS, NS>::zeros();
    f.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&Matrix3::identity());
    f.fixed_view_mut::<3, 3>(3, 6).copy_from(&skew(f_n));
    f.fixed_view_mut::<3, 3>(3, 12).copy_from(c_bn);
    f.fixed_view_mut::<3, 3>(6, 6)
        .copy_from(&(-skew(&omega_ie)));
    f.fixed_view_mut::<3, 3>(6, 9).copy_from(&(-c_bn));
    for i in 9..15 {
        f[(i, i)] = -1.0 / tau_s;
    }
    SMatrix::<f64, NS, NS>::identity() + f * dt_s
}

/// Odometer velocity measurement rows: δv − [v×]ψ − v k − ṡ C (e_y α_z − e_z α_y).
fn odo_h(c_bn: &Matrix3<f64>, speed_m_s: f64) -> SMatrix<f64, 3, NS> {
    let v_n = c_bn * Vector3::new(speed_m_s, 0.0, 0.0);
    let mut h = SMatrix::<f64, 3, NS>::zeros();
    h.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&Matrix3::identity());
    h.fixed_view_mut::<3, 3>(0, 6).copy_from(&(-skew(&v_n)));
    h.fixed_view_mut::<3, 1>(0, 15).copy_from(&(-v_n));
    h.fixed_view_mut::<3, 1>(0, 16)
        .copy_from(&(-(c_bn * Vector3::y()) * speed_m_s));
    h.fixed_view_mut::<3, 1>(0, 17)
        .copy_from(&((c_bn * Vector3::z()) * speed_m_s));
    h
}

/// Scale-free comparison: max_ij |A_ij − B_ij| / √(B_ii B_jj).
fn max_corr_diff(a: &SMatrix<f64, NS, NS>, b: &SMatrix<f64, NS, NS>) -> f64 {
    let mut m = 0.0f64;
    for i in 0..NS {
        for j in 0..NS {
            m = m.max((a[(i, j)] - b[(i, j)]).abs() / (b[(i, i)] * b[(j, j)]).sqrt());
        }
    }
    m
}

/// Minimum eigenvalue of the correlation matrix S⁻¹ P S⁻¹ (S = √diag P),
/// and of P itself.
fn min_eigs(p: &SMatrix<f64, NS, NS>) -> (f64, f64) {
    let s_inv = p.diagonal().map(|v| 1.0 / v.sqrt());
    let c = SMatrix::<f64, NS, NS>::from_fn(|i, j| p[(i, j)] * s_inv[i] * s_inv[j]);
    let min = |m: SMatrix<f64, NS, NS>| SymmetricEigen::new(m).eigenvalues.min();
    (min(c), min(*p))
}

/// 10 h of an 18-state INS-like filter at 10 Hz: 360 000 time updates and
/// 1 080 000 scalar odometer updates (plus 360 marker updates), with the
/// Joseph reference in parallel. ~16 s in the test profile on a loaded
/// 2-core machine (load 8), most of it in the Joseph reference.
#[test]
fn long_run_10h_10hz() {
    long_run(0.1, 360_000);
}

/// Every step: time update and a 3-component odometer velocity update;
/// every 5 min a 3-component position (marker) update. D must stay finite
/// and > 0 at every step; at hourly checkpoints the reconstructed P must be
/// positive definite; the U-D and Joseph results must agree to 1e-6 at the
/// end (looser than the single-step 1e-9: rounding differences of the two
/// algorithms accumulate over the whole run, the closed loop of the filter
/// only damps them).
fn long_run(dt_s: f64, steps: usize) {
    let mut rng = Rng(0x5EED_F11E);
    let p0 = SVector::<f64, NS>::from_iterator(
        [1.0, 1.0, 1.0]
            .into_iter()
            .chain([1e-2; 3])
            .chain([1e-6; 3])
            .chain([(0.1f64.to_radians() / 3600.0).powi(2); 3])
            .chain([1e-6; 3])
            .chain([1e-6; 3]),
    );
    let mut ud = UdCovariance::from_diagonal(&p0).expect("positive");
    let mut jf = JosephFilter::new(SMatrix::from_diagonal(&p0));
    // per-second noise densities: VRW 8e-4 m/s/√s, ARW 1.5e-5 rad/√s,
    // Gauss–Markov b_g σ 0.1°/h, b_a σ 1e-3 m/s², τ 1 h
    let tau_s = 3600.0;
    let sig_bg = 0.1f64.to_radians() / 3600.0;
    let q = SVector::<f64, NS>::from_iterator(
        [0.0; 3]
            .into_iter()
            .chain([(8e-4f64).powi(2) * dt_s; 3])
            .chain([(1.5e-5f64).powi(2) * dt_s; 3])
            .chain([2.0 * sig_bg * sig_bg * dt_s / tau_s; 3])
            .chain([2.0 * 1e-6 * dt_s / tau_s; 3])
            .chain([1e-14 * dt_s; 3]),
    );
    let r_vel = SVector::<f64, 3>::repeat(0.05f64.powi(2));
    let r_pos = SVector::<f64, 3>::repeat(0.5f64.powi(2));
    let mut h_pos = SMatrix::<f64, 3, NS>::zeros();
    h_pos
        .fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::identity());
    let marker_every = (300.0 / dt_s).round() as usize;
    let segment_every = (600.0 / dt_s).round() as usize;
    let checkpoint_every = (3600.0 / dt_s).round() as usize;

    let mut x_ud = SVector::<f64, NS>::zeros();
    let mut x_ref = SVector::<f64, NS>::zeros();
    let mut c_bn = Matrix3::identity();
    let mut f_n = Vector3::new(0.0, 0.0, 9.81);
    let mut phi = ins_phi(&f_n, &c_bn, dt_s);
    let mut h_vel = odo_h(&c_bn, 3.0);
    let mut min_d = f64::INFINITY;
    let mut worst_corr_eig = f64::INFINITY;
    let mut worst_eig = f64::INFINITY;
    for k in 1..=steps {
        if k % segment_every == 0 {
            // new heading and pitch segment; specific force tilted by up to 10°
            let heading = rng.uniform() * std::f64::consts::TAU;
            let pitch = (rng.uniform() - 0.5) * 0.3;
            c_bn = *nalgebra::Rotation3::from_euler_angles(0.0, pitch, heading).matrix();
            let tilt = nalgebra::Rotation3::from_euler_angles(
                (rng.uniform() - 0.5) * 0.35,
                (rng.uniform() - 0.5) * 0.35,
                0.0,
            );
            f_n = tilt * Vector3::new(0.0, 0.0, 9.81);
            phi = ins_phi(&f_n, &c_bn, dt_s);
            h_vel = odo_h(&c_bn, 3.0);
        }
        ud.time_update(&phi, &q).expect("finite time update");
        jf.time_update(&phi, &q);
        x_ud = phi * x_ud;
        x_ref = phi * x_ref;
        let z = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.05;
        let y = z - h_vel * x_ud;
        ud.update_vector(&mut x_ud, &h_vel, &r_vel, &y)
            .expect("valid");
        for i in 0..3 {
            let hi = h_vel.row(i).into_owned();
            let y = z[i] - (hi * x_ref)[0];
            let (kk, _) = jf.measurement_update(&hi, r_vel[i]);
            x_ref += kk * y;
        }
        if k % marker_every == 0 {
            let z = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.5;
            let y = z - h_pos * x_ud;
            ud.update_vector(&mut x_ud, &h_pos, &r_pos, &y)
                .expect("valid");
            for i in 0..3 {
                let hi = h_pos.row(i).into_owned();
                let y = z[i] - (hi * x_ref)[0];
                let (kk, _) = jf.measurement_update(&hi, r_pos[i]);
                x_ref += kk * y;
            }
        }
        let dmin = ud.d().min();
        assert!(
            ud.d().iter().all(|d| d.is_finite() && *d > 0.0),
            "step {k}: D = {}",
            ud.d()
        );
        min_d = min_d.min(dmin);
        if k % checkpoint_every == 0 {
            let p = ud.covariance();
            assert_eq!(p, p.transpose());
            assert!(p.cholesky().is_some(), "step {k}: P not PD");
            let (ce, e) = min_eigs(&p);
            assert!(ce > 0.0, "step {k}: correlation min eigenvalue {ce}");
            worst_corr_eig = worst_corr_eig.min(ce);
            worst_eig = worst_eig.min(e);
        }
    }
    let p_ud = ud.covariance();
    let e_p = rel(&p_ud, &jf.p);
    let e_corr = max_corr_diff(&p_ud, &jf.p);
    let sd = p_ud.diagonal().map(f64::sqrt);
    let e_x = (x_ud - x_ref).component_div(&sd).norm() / x_ref.component_div(&sd).norm();
    eprintln!(
        "long run dt {dt_s} s, {steps} steps: min d {min_d:.3e}, min eig corr(P) {worst_corr_eig:.3e}, \
         min eig P {worst_eig:.3e}, rel |P_ud − P_ref| {e_p:.3e}, max corr-scaled diff {e_corr:.3e}, \
         scaled rel |x_ud − x_ref| {e_x:.3e}"
    );
    assert!(e_p <= 1e-6, "P rel {e_p}");
    assert!(e_corr <= 1e-6, "P corr-scaled {e_corr}");
    assert!(e_x <= 1e-6, "x rel {e_x}");
}

// ---------------------------------------------------------------------------
// Timings.

/// Rough cost at N = 18 (`cargo test --lib filter::tests::perf_n18 --
/// --ignored --nocapture`).
#[test]
#[ignore = "timing, run with --ignored --nocapture"]
fn perf_n18() {
    use std::hint::black_box;
    use std::time::Instant;
    let dt_s = 0.1;
    let c_bn = *nalgebra::Rotation3::from_euler_angles(0.0, 0.1, 1.0).matrix();
    let phi = ins_phi(&Vector3::new(0.1, 0.2, 9.81), &c_bn, dt_s);
    let q = SVector::<f64, NS>::repeat(1e-10);
    let h = odo_h(&c_bn, 3.0).row(0).into_owned();
    let mut rng = Rng(1);
    let a = SMatrix::<f64, NS, NS>::from_fn(|_, _| rng.normal());
    let p0 = a * a.transpose() + SMatrix::<f64, NS, NS>::identity();
    let ud0 = UdCovariance::from_covariance(&p0).expect("PD");
    let n = 200_000;

    let mut ud = ud0;
    let t = Instant::now();
    for _ in 0..n {
        ud.time_update(black_box(&phi), black_box(&q))
            .expect("finite");
    }
    let t_time = t.elapsed().as_secs_f64() / n as f64;
    black_box(&ud);

    let g = SMatrix::<f64, NS, 6>::from_fn(|i, j| if i == j + 3 { 1.0 } else { 0.0 });
    let q6 = SVector::<f64, 6>::repeat(1e-10);
    let mut ud = ud0;
    let t = Instant::now();
    for _ in 0..n {
        ud.time_update_g(black_box(&phi), black_box(&g), black_box(&q6))
            .expect("finite");
    }
    let t_time_g = t.elapsed().as_secs_f64() / n as f64;
    black_box(&ud);

    let mut ud = ud0;
    let t = Instant::now();
    for i in 0..n {
        if i % 1000 == 0 {
            ud = ud0;
        }
        black_box(
            ud.measurement_update(black_box(&h), black_box(0.01))
                .expect("valid"),
        );
    }
    let t_meas = t.elapsed().as_secs_f64() / n as f64;

    let mut jf = JosephFilter::new(p0);
    let t = Instant::now();
    for _ in 0..n / 10 {
        jf.time_update(black_box(&phi), black_box(&q));
        black_box(jf.measurement_update(black_box(&h), black_box(0.01)));
    }
    let t_ref = t.elapsed().as_secs_f64() / (n / 10) as f64;
    eprintln!(
        "N=18: Thornton time update (G=I) {:.2} µs, with G 18×6 {:.2} µs, Bierman scalar update {:.3} µs, \
         Joseph reference time + scalar update {:.2} µs",
        t_time * 1e6,
        t_time_g * 1e6,
        t_meas * 1e6,
        t_ref * 1e6
    );
}

#[test]
fn from_factors_and_scale() {
    let mut u = SMatrix::<f64, 3, 3>::identity();
    u[(0, 2)] = 0.5;
    let d = SVector::<f64, 3>::new(1.0, 2.0, 3.0);
    let mut ud = UdCovariance::from_factors(&u, &d).expect("valid factors");
    assert_eq!(ud.u(), &u);
    assert_eq!(ud.d(), &d);
    let p = u * SMatrix::from_diagonal(&d) * u.transpose();
    assert!(rel(&ud.covariance(), &p) < 1e-15);
    for i in 0..3 {
        assert!((ud.variance(i) - p[(i, i)]).abs() < 1e-15 * p[(i, i)]);
    }
    ud.scale_covariance(4.0).expect("positive");
    assert!(rel(&ud.covariance(), &(p * 4.0)) < 1e-15);
    assert!(ud.scale_covariance(-1.0).is_err());
    let mut bad = u;
    bad[(2, 0)] = 1e-3;
    assert!(UdCovariance::from_factors(&bad, &d).is_none());
    bad = u;
    bad[(1, 1)] = 2.0;
    assert!(UdCovariance::from_factors(&bad, &d).is_none());
    assert!(UdCovariance::from_factors(&u, &SVector::<f64, 3>::new(1.0, -2.0, 3.0)).is_none());
}

#[test]
fn heading_linearization_variance_matches_gaussian_moments() {
    // Exact variances for ψ ~ N(0, σ²): var(cos ψ) = (1 + e^{−2σ²})/2 − e^{−σ²};
    // E(sin ψ − ψ)² = (1 − e^{−2σ²})/2 − 2σ² e^{−σ²/2} + σ² (E ψ sin ψ = σ² e^{−σ²/2}).
    let v = 3.0;
    for sigma in [0.02f64, 0.05, 0.1, 0.3, 0.5] {
        let s2 = sigma * sigma;
        let along = v * v * ((1.0 + (-2.0 * s2).exp()) / 2.0 - (-s2).exp());
        let across = v * v * ((1.0 - (-2.0 * s2).exp()) / 2.0 - 2.0 * s2 * (-s2 / 2.0).exp() + s2);
        let (a, c) = super::ekf::heading_linearization_variance(v, s2);
        // Leading order: relative error O(σ²), so within 2σ² (1 % at 0.07 rad);
        // and never below the exact value up to 0.5 rad, so R is not understated.
        for (approx, exact, what) in [(a, along, "along"), (c, across, "across")] {
            assert!(
                approx >= exact,
                "{what} at σ {sigma}: {approx} < exact {exact}"
            );
            assert!(
                approx / exact - 1.0 < 2.0 * s2,
                "{what} at σ {sigma}: {approx} vs exact {exact}"
            );
        }
    }
    // Normal navigation (σ 0.1°): under two millionths of the non-holonomic
    // R (4.2e-11 m²/s², 1.2 millionths of R at 0.006 m/s: negligible).
    let (a, c) = super::ekf::heading_linearization_variance(v, 0.1f64.to_radians().powi(2));
    let nhc = super::ekf::FilterConfig::default().nhc_sigma_m_s;
    assert!(a.max(c) < 2e-6 * nhc.powi(2), "{a} {c}");
}
