//! The contract's attitude convention (contract §1): body FLU, navigation ENU;
//! heading of body x clockwise from north, pitch of body x above the horizon,
//! roll about body x positive right side down. `C_b^n` columns are the body
//! axes resolved in ENU.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// Heading, pitch, roll in rad.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Euler {
    pub heading_rad: f64,
    pub pitch_rad: f64,
    pub roll_rad: f64,
}

/// Body-to-ENU direction cosine matrix from heading, pitch, roll.
/// x = (sin h cos p, cos h cos p, sin p); y0 = (-cos h, sin h, 0) (left, level);
/// z0 = x × y0; roll turns (y0, z0) about x: y = cos r y0 + sin r z0.
pub fn dcm_from_euler(e: &Euler) -> Matrix3<f64> {
    let (sh, ch) = e.heading_rad.sin_cos();
    let (sp, cp) = e.pitch_rad.sin_cos();
    let (sr, cr) = e.roll_rad.sin_cos();
    let x = Vector3::new(sh * cp, ch * cp, sp);
    let y0 = Vector3::new(-ch, sh, 0.0);
    let z0 = Vector3::new(-sp * sh, -sp * ch, cp);
    let y = y0 * cr + z0 * sr;
    let z = -y0 * sr + z0 * cr;
    Matrix3::from_columns(&[x, y, z])
}

/// Heading in [0, 2pi), pitch in [-pi/2, pi/2], roll in (-pi, pi] from a
/// body-to-ENU DCM. At pitch ±90° heading and roll are not separable; the
/// split is then arbitrary (heading kept from the y axis, roll 0).
pub fn euler_from_dcm(c: &Matrix3<f64>) -> Euler {
    let pitch_rad = c[(2, 0)].clamp(-1.0, 1.0).asin();
    let horiz = (c[(0, 0)].powi(2) + c[(1, 0)].powi(2)).sqrt();
    let (heading_rad, roll_rad) = if horiz > 1e-9 {
        (c[(0, 0)].atan2(c[(1, 0)]), c[(2, 1)].atan2(c[(2, 2)]))
    } else {
        // y axis is horizontal when roll = 0: y = (-cos h, sin h, 0).
        (c[(0, 1)].atan2(-c[(1, 1)]), 0.0)
    };
    let mut h = heading_rad.rem_euclid(std::f64::consts::TAU);
    if h >= std::f64::consts::TAU {
        h = 0.0;
    }
    let mut r = roll_rad;
    if r <= -std::f64::consts::PI {
        r += std::f64::consts::TAU;
    }
    Euler {
        heading_rad: h,
        pitch_rad,
        roll_rad: r,
    }
}

/// Body-to-ENU quaternion from a DCM.
pub fn quat_from_dcm(c: &Matrix3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*c))
}

/// Body-to-ENU quaternion from heading, pitch, roll.
pub fn quat_from_euler(e: &Euler) -> UnitQuaternion<f64> {
    quat_from_dcm(&dcm_from_euler(e))
}

/// An angle difference wrapped to [−π, π), rad.
pub fn wrap_pi(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_match_the_contract() {
        // Heading 90° (east), pitch 0, roll 0: x -> East, y (left) -> North, z -> Up.
        let c = dcm_from_euler(&Euler {
            heading_rad: 90f64.to_radians(),
            pitch_rad: 0.0,
            roll_rad: 0.0,
        });
        assert!((c.column(0) - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-15);
        assert!((c.column(1) - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-15);
        // Roll +30° (right side down): left axis y rises.
        let c = dcm_from_euler(&Euler {
            heading_rad: 0.0,
            pitch_rad: 0.0,
            roll_rad: 30f64.to_radians(),
        });
        assert!(c[(2, 1)] > 0.49);
        // Pitch +10° (nose up): x has positive Up component.
        let c = dcm_from_euler(&Euler {
            heading_rad: 0.0,
            pitch_rad: 10f64.to_radians(),
            roll_rad: 0.0,
        });
        assert!((c[(2, 0)] - 10f64.to_radians().sin()).abs() < 1e-15);
    }

    #[test]
    fn euler_round_trip_and_orthonormal() {
        for &(h, p, r) in &[
            (0.0, 0.0, 0.0),
            (359.0, 45.0, -179.0),
            (123.0, -89.0, 10.0),
            (10.0, 5.0, 180.0),
        ] {
            let e = Euler {
                heading_rad: f64::to_radians(h),
                pitch_rad: f64::to_radians(p),
                roll_rad: f64::to_radians(r),
            };
            let c = dcm_from_euler(&e);
            assert!((c.transpose() * c - Matrix3::identity()).norm() < 1e-14);
            assert!((c.determinant() - 1.0).abs() < 1e-14);
            let b = euler_from_dcm(&c);
            assert!((dcm_from_euler(&b) - c).norm() < 1e-12);
            let q = quat_from_euler(&e);
            assert!((q.to_rotation_matrix().matrix() - c).norm() < 1e-12);
        }
    }
}
