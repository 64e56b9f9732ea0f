//! Merging the forward and backward solutions (mission brief, "Smoothing"):
//! the full navigation parameters of the two closed-loop filters, weighted
//! by their covariances. Pure math.

use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3};

use crate::earth::{enu_from, geodetic_at_enu};
use crate::ins::NavState;

/// Covariance of the navigation errors (δr ENU m, δv m/s, φ rad).
pub type Cov9 = SMatrix<f64, 9, 9>;

/// Covariance-weighted merge of a forward and a backward solution (the
/// two-filter smoother, Fraser & Potter 1969): K = P_f (P_f + P_b)⁻¹,
/// x_s = x_f ⊕ K (x_b ⊖ x_f), P_s = P_f − K P_f. Attitude differences are
/// rotation vectors in the model's phi-angle convention (no Euler angles, so
/// pitch ±90° needs no special case).
pub fn merge(f: &NavState, pf: &Cov9, b: &NavState, pb: &Cov9) -> Option<(NavState, Cov9)> {
    let mut d = SVector::<f64, 9>::zeros();
    d.fixed_rows_mut::<3>(0)
        .copy_from(&enu_from(&f.pos, &b.pos));
    d.fixed_rows_mut::<3>(3)
        .copy_from(&(b.vel_enu_m_s - f.vel_enu_m_s));
    // φ_b − φ_f = −log(C_b C_fᵀ) since C_est = (I − [φ×]) C_true.
    d.fixed_rows_mut::<3>(6)
        .copy_from(&-(b.att * f.att.inverse()).scaled_axis());
    let k = pf * (pf + pb).try_inverse()?;
    let kd = k * d;
    let ps = pf - k * pf;
    let ps = 0.5 * (ps + ps.transpose());
    Some((
        NavState {
            t_ns: f.t_ns,
            pos: geodetic_at_enu(&f.pos, &Vector3::new(kd[0], kd[1], kd[2])),
            vel_enu_m_s: f.vel_enu_m_s + Vector3::new(kd[3], kd[4], kd[5]),
            att: UnitQuaternion::from_scaled_axis(-Vector3::new(kd[6], kd[7], kd[8])) * f.att,
        },
        ps,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::Geodetic;
    use crate::earth::attitude::{Euler, quat_from_euler};

    fn state(pitch_deg: f64, east_m: f64) -> NavState {
        let o = Geodetic::from_deg(52.0, 48.0, 100.0);
        NavState {
            t_ns: 7,
            pos: geodetic_at_enu(&o, &Vector3::new(east_m, 0.0, 0.0)),
            vel_enu_m_s: Vector3::new(0.0, 0.0, 3.0),
            att: quat_from_euler(&Euler {
                heading_rad: 1.0,
                pitch_rad: pitch_deg.to_radians(),
                roll_rad: 0.3,
            }),
        }
    }

    #[test]
    fn equal_covariances_give_the_midpoint_even_at_vertical_pitch() {
        // Pitch 90 deg (the U-shaped crossing): Euler angles degenerate, the merge
        // of two attitudes 0.2 deg apart must still land halfway, with no NaN.
        let f = state(90.0, 0.0);
        let mut b = state(90.0, 2.0);
        b.att =
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.2f64.to_radians(), 0.0)) * f.att;
        let p = Cov9::identity() * 0.01;
        let (s, ps) = merge(&f, &p, &b, &p).unwrap();
        let d = enu_from(&f.pos, &s.pos);
        assert!((d.x - 1.0).abs() < 1e-6 && d.y.abs() < 1e-6, "{d:?}");
        let half = f.att.rotation_to(&s.att).angle().to_degrees();
        assert!((half - 0.1).abs() < 1e-6, "{half}");
        // Two independent equal estimates halve the variance.
        assert!((ps[(0, 0)] - 0.005).abs() < 1e-12);
        assert!(s.att.quaternion().coords.iter().all(|x| x.is_finite()));
    }

    #[test]
    fn the_more_certain_solution_wins() {
        let f = state(10.0, 0.0);
        let b = state(10.0, 1.0);
        let (s, _) = merge(
            &f,
            &(Cov9::identity() * 1e-6),
            &b,
            &(Cov9::identity() * 1.0),
        )
        .unwrap();
        assert!(enu_from(&f.pos, &s.pos).norm() < 1e-5);
    }
}
