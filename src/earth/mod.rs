//! WGS84 Earth model: radii of curvature, normal gravity, Earth and transport
//! rates, geodetic/ECEF/ENU conversions, and the contract's attitude convention.
//! Pure functions of numbers. Sources: NIMA TR8350.2 (WGS84), Groves
//! "Principles of GNSS, Inertial and Multisensor Integrated Navigation" 2nd ed.
//! (chapter 2), Titterton & Weston "Strapdown Inertial Navigation Technology".

pub mod attitude;

use nalgebra::{Matrix3, Vector3};

/// Semi-major axis a, m (TR8350.2 table 3.1).
pub const A_M: f64 = 6_378_137.0;
/// Flattening f (TR8350.2 table 3.1).
pub const F: f64 = 1.0 / 298.257_223_563;
/// First eccentricity squared e^2 = f (2 - f).
pub const E2: f64 = F * (2.0 - F);
/// Semi-minor axis b = a (1 - f), m.
pub const B_M: f64 = A_M * (1.0 - F);
/// Earth rotation rate Omega, rad/s (TR8350.2 table 3.1).
pub const OMEGA_IE_RAD_S: f64 = 7.292_115e-5;
/// Earth gravitational constant GM, m^3/s^2 (TR8350.2 table 3.1).
pub const GM_M3_S2: f64 = 3.986_004_418e14;
/// Normal gravity at the equator, m/s^2 (TR8350.2 table 3.4).
pub const GAMMA_E_M_S2: f64 = 9.780_325_335_9;
/// Normal gravity at the poles, m/s^2 (TR8350.2 table 3.4).
pub const GAMMA_P_M_S2: f64 = 9.832_184_937_8;
/// Somigliana constant k = b gamma_p / (a gamma_e) - 1 (TR8350.2 eq. 4-1).
pub const SOMIGLIANA_K: f64 = 0.001_931_852_652_41;
/// m = Omega^2 a^2 b / GM (TR8350.2 table 3.4).
pub const M_GRAV: f64 = 0.003_449_786_506_84;

/// Geodetic position: latitude and longitude in rad, ellipsoidal height in m.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Geodetic {
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub height_m: f64,
}

impl Geodetic {
    pub fn from_deg(lat_deg: f64, lon_deg: f64, height_m: f64) -> Self {
        Self {
            lat_rad: lat_deg.to_radians(),
            lon_rad: lon_deg.to_radians(),
            height_m,
        }
    }
}

/// Meridian radius of curvature M(phi), m (Groves eq. 2.105).
pub fn meridian_radius_m(lat_rad: f64) -> f64 {
    let s = lat_rad.sin();
    A_M * (1.0 - E2) / (1.0 - E2 * s * s).powf(1.5)
}

/// Prime-vertical (transverse) radius of curvature N(phi), m (Groves eq. 2.106).
pub fn prime_vertical_radius_m(lat_rad: f64) -> f64 {
    let s = lat_rad.sin();
    A_M / (1.0 - E2 * s * s).sqrt()
}

/// Normal gravity magnitude on the ellipsoid, Somigliana (TR8350.2 eq. 4-1), m/s^2.
pub fn somigliana_m_s2(lat_rad: f64) -> f64 {
    let s2 = lat_rad.sin().powi(2);
    GAMMA_E_M_S2 * (1.0 + SOMIGLIANA_K * s2) / (1.0 - E2 * s2).sqrt()
}

/// Normal gravity magnitude at height h above the ellipsoid, second order in h
/// (TR8350.2 eq. 4-3), m/s^2.
pub fn normal_gravity_m_s2(lat_rad: f64, height_m: f64) -> f64 {
    let s2 = lat_rad.sin().powi(2);
    let h = height_m;
    somigliana_m_s2(lat_rad)
        * (1.0 - 2.0 / A_M * (1.0 + F + M_GRAV - 2.0 * F * s2) * h + 3.0 * h * h / (A_M * A_M))
}

/// Normal gravity vector in local ENU, m/s^2: down along the ellipsoid normal
/// plus the small north component that appears with height
/// (Groves eq. 2.140 style: g_N = -8.08e-9 h sin 2phi).
pub fn gravity_enu_m_s2(lat_rad: f64, height_m: f64) -> Vector3<f64> {
    Vector3::new(
        0.0,
        -8.08e-9 * height_m * (2.0 * lat_rad).sin(),
        -normal_gravity_m_s2(lat_rad, height_m),
    )
}

/// Earth rate resolved in ENU, rad/s: (0, Omega cos phi, Omega sin phi).
pub fn earth_rate_enu_rad_s(lat_rad: f64) -> Vector3<f64> {
    Vector3::new(
        0.0,
        OMEGA_IE_RAD_S * lat_rad.cos(),
        OMEGA_IE_RAD_S * lat_rad.sin(),
    )
}

/// Transport rate omega_en of the ENU frame over the Earth, rad/s
/// (Titterton & Weston eq. 3.72 in ENU form).
pub fn transport_rate_enu_rad_s(pos: &Geodetic, v_enu_m_s: &Vector3<f64>) -> Vector3<f64> {
    let rm = meridian_radius_m(pos.lat_rad) + pos.height_m;
    let rn = prime_vertical_radius_m(pos.lat_rad) + pos.height_m;
    Vector3::new(
        -v_enu_m_s.y / rm,
        v_enu_m_s.x / rn,
        v_enu_m_s.x * pos.lat_rad.tan() / rn,
    )
}

/// Time derivative of geodetic position for an ENU velocity (Groves eq. 2.111):
/// (dlat/dt rad/s, dlon/dt rad/s, dh/dt m/s).
pub fn geodetic_rate(pos: &Geodetic, v_enu_m_s: &Vector3<f64>) -> Vector3<f64> {
    let rm = meridian_radius_m(pos.lat_rad) + pos.height_m;
    let rn = prime_vertical_radius_m(pos.lat_rad) + pos.height_m;
    Vector3::new(
        v_enu_m_s.y / rm,
        v_enu_m_s.x / (rn * pos.lat_rad.cos()),
        v_enu_m_s.z,
    )
}

/// Geodetic to ECEF, m (Groves eq. 2.112).
pub fn geodetic_to_ecef(pos: &Geodetic) -> Vector3<f64> {
    let n = prime_vertical_radius_m(pos.lat_rad);
    let (sl, cl) = pos.lat_rad.sin_cos();
    let (so, co) = pos.lon_rad.sin_cos();
    Vector3::new(
        (n + pos.height_m) * cl * co,
        (n + pos.height_m) * cl * so,
        (n * (1.0 - E2) + pos.height_m) * sl,
    )
}

/// ECEF to geodetic by fixed-point iteration on latitude (Groves eq. 2.113
/// iterated to convergence; sub-millimetre after 3 steps, we run 6).
pub fn ecef_to_geodetic(r_m: &Vector3<f64>) -> Geodetic {
    let p = (r_m.x * r_m.x + r_m.y * r_m.y).sqrt();
    let lon_rad = r_m.y.atan2(r_m.x);
    let mut lat_rad = r_m.z.atan2(p * (1.0 - E2));
    let mut height_m = 0.0;
    for _ in 0..6 {
        let n = prime_vertical_radius_m(lat_rad);
        let (sl, cl) = lat_rad.sin_cos();
        height_m = if cl.abs() > 1e-3 {
            p / cl - n
        } else {
            r_m.z / sl - n * (1.0 - E2)
        };
        lat_rad = r_m.z.atan2(p * (1.0 - E2 * n / (n + height_m)));
    }
    Geodetic {
        lat_rad,
        lon_rad,
        height_m,
    }
}

/// Rotation from ECEF to the local ENU frame at `pos` (Groves eq. 2.150, ENU rows).
pub fn ecef_to_enu_matrix(pos: &Geodetic) -> Matrix3<f64> {
    let (sl, cl) = pos.lat_rad.sin_cos();
    let (so, co) = pos.lon_rad.sin_cos();
    Matrix3::new(-so, co, 0.0, -sl * co, -sl * so, cl, cl * co, cl * so, sl)
}

/// ENU coordinates (m) of `pos` relative to `origin` (exact, through ECEF).
pub fn enu_from(origin: &Geodetic, pos: &Geodetic) -> Vector3<f64> {
    ecef_to_enu_matrix(origin) * (geodetic_to_ecef(pos) - geodetic_to_ecef(origin))
}

/// Geodetic position of the point at ENU offset `enu_m` from `origin` (exact, through ECEF).
pub fn geodetic_at_enu(origin: &Geodetic, enu_m: &Vector3<f64>) -> Geodetic {
    let r = geodetic_to_ecef(origin) + ecef_to_enu_matrix(origin).transpose() * enu_m;
    ecef_to_geodetic(&r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_gravity_matches_published_values() {
        // TR8350.2 table 3.4 gives gamma_e and gamma_p to 1e-10 m/s^2; the
        // closed form must reproduce them to rounding.
        assert!((somigliana_m_s2(0.0) - GAMMA_E_M_S2).abs() < 1e-9);
        assert!((somigliana_m_s2(std::f64::consts::FRAC_PI_2) - GAMMA_P_M_S2).abs() < 1e-9);
        // Free-air gradient near the surface is about -3.086e-6 s^-2.
        let g0 = normal_gravity_m_s2(0.9, 0.0);
        let g1 = normal_gravity_m_s2(0.9, 100.0);
        assert!(((g1 - g0) / 100.0 + 3.086e-6).abs() < 0.01e-6);
    }

    #[test]
    fn radii_at_equator_and_pole() {
        // M(0) = a (1 - e^2), N(0) = a, M(90) = N(90) = a^2 / b (ellipsoid geometry).
        assert!((meridian_radius_m(0.0) - A_M * (1.0 - E2)).abs() < 1e-6);
        assert!((prime_vertical_radius_m(0.0) - A_M).abs() < 1e-9);
        let pole = std::f64::consts::FRAC_PI_2;
        assert!((meridian_radius_m(pole) - A_M * A_M / B_M).abs() < 1e-3);
        assert!((prime_vertical_radius_m(pole) - A_M * A_M / B_M).abs() < 1e-3);
    }

    #[test]
    fn ecef_round_trip() {
        // Sub-micrometre round trip: the iteration converges far below any use.
        for &(lat, lon, h) in &[
            (52.0, 48.0, 100.0),
            (-33.9, 151.2, -20.0),
            (89.9, 10.0, 5000.0),
        ] {
            let g = Geodetic::from_deg(lat, lon, h);
            let back = ecef_to_geodetic(&geodetic_to_ecef(&g));
            assert!((back.lat_rad - g.lat_rad).abs() < 1e-13);
            assert!((back.lon_rad - g.lon_rad).abs() < 1e-13);
            assert!((back.height_m - g.height_m).abs() < 1e-6);
        }
    }

    #[test]
    fn enu_offsets_round_trip_and_scale() {
        let o = Geodetic::from_deg(52.0, 48.0, 100.0);
        let d = Vector3::new(1234.5, -987.25, 12.0);
        let p = geodetic_at_enu(&o, &d);
        assert!((enu_from(&o, &p) - d).norm() < 1e-6);
        // 1 m north is 1/M radians of latitude, to first order (error ~ d^2/R).
        let n = geodetic_at_enu(&o, &Vector3::new(0.0, 1.0, 0.0));
        let dlat = (n.lat_rad - o.lat_rad) * (meridian_radius_m(o.lat_rad) + o.height_m);
        assert!((dlat - 1.0).abs() < 1e-6);
    }
}
