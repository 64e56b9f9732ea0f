//! Strapdown inertial navigation in the local ENU frame, forward and backward
//! in time. Attitude is a unit quaternion (no Euler singularity at pitch ±90°).
//!
//! One step integrates one IMU sample (raw increments Δθ = ∫ω_ib^b dt and
//! Δv = ∫f^b dt over [t_{k-1}, t_k]):
//! - body rotation vector with the two-sample coning correction
//!   φ_k = Δθ_k + (1/12) Δθ_{k-1} × Δθ_k (Titterton & Weston eq. 11.27; Savage 1998);
//! - specific-force velocity increment with rotation and two-sample sculling
//!   corrections Δv_k + ½ Δθ_k × Δv_k + (1/12)(Δθ_{k-1} × Δv_k + Δv_{k-1} × Δθ_k)
//!   (Savage 1998 eq. 25 in its two-sample form), plus the third-order
//!   rotation term (1/6) Δθ_k × (Δθ_k × Δv_k) (exact for a constant rate);
//! - nav-frame rotation ζ = (ω_ie + ω_en) Δt at mid-interval,
//!   Δv^n = (I − ½[ζ×]) C_b^n(k−1) Δv^b plus (g − (2ω_ie + ω_en) × v) Δt (Groves eq. 5.53);
//! - position by the mid-interval velocity and radii (second order);
//! - the mid-interval quantities by one predictor–corrector pass.
//!
//! The backward step inverts the forward one for the same two samples, so a
//! forward-then-backward run returns to its start to rounding. The vertical
//! channel is free (undamped), as the mission brief asks.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use crate::earth::{self, Geodetic};

/// One IMU sample: raw increments over `dt_s` ending at `t_ns`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ImuIncrement {
    pub t_ns: u64,
    pub dt_s: f64,
    pub dtheta_rad: Vector3<f64>,
    pub dv_m_s: Vector3<f64>,
}

/// Navigation state: geodetic position, ENU velocity, body-to-ENU attitude.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NavState {
    pub t_ns: u64,
    pub pos: Geodetic,
    pub vel_enu_m_s: Vector3<f64>,
    pub att: UnitQuaternion<f64>,
}

impl NavState {
    pub fn dcm(&self) -> Matrix3<f64> {
        *self.att.to_rotation_matrix().matrix()
    }
}

/// Coning-corrected body rotation vector and rotation/sculling-corrected
/// velocity increment of sample `cur`, using the sample before it.
#[inline(always)]
pub fn compensate(prev: Option<&ImuIncrement>, cur: &ImuIncrement) -> (Vector3<f64>, Vector3<f64>) {
    let (a, v) = (cur.dtheta_rad, cur.dv_m_s);
    let mut phi = a;
    // Rotation compensation to third order: for a constant rate and body-fixed
    // specific force, ∫C(t) f dt = Δv + ½Δθ×Δv + (1/6)Δθ×(Δθ×Δv) exactly to
    // O(Δθ³); the third-order term matters in 3 D elbows at speed (ω ≈ 2 rad/s).
    // Constant reciprocals (multiplications, not divisions; 1 ulp of a tiny term).
    let mut dv = v + 0.5 * a.cross(&v) + a.cross(&a.cross(&v)) * (1.0 / 6.0);
    if let Some(p) = prev {
        phi += p.dtheta_rad.cross(&a) * (1.0 / 12.0);
        dv += (p.dtheta_rad.cross(&v) + p.dv_m_s.cross(&a)) * (1.0 / 12.0);
    }
    (phi, dv)
}

/// Rotation vector → unit quaternion. For the small angles of one IMU
/// interval (|v| < 1e-3 rad) a series is used: the first omitted terms are
/// |v|⁶/46080 and |v|⁶/645120, below 1e-22, so it equals
/// `UnitQuaternion::from_scaled_axis` to rounding without sqrt, sin or cos.
#[inline(always)]
fn rot(v: Vector3<f64>) -> UnitQuaternion<f64> {
    let t2 = v.norm_squared();
    if t2 < 1e-6 {
        // cos(θ/2) = 1 − θ²/8 + θ⁴/384; sin(θ/2)/θ = 1/2 − θ²/48 + θ⁴/3840.
        let w = 1.0 - t2 * (1.0 / 8.0 - t2 * (1.0 / 384.0));
        let k = 0.5 - t2 * (1.0 / 48.0 - t2 * (1.0 / 3840.0));
        UnitQuaternion::new_unchecked(Quaternion::new(w, k * v.x, k * v.y, k * v.z))
    } else {
        rot_cold(v)
    }
}

#[cold]
#[inline(never)]
fn rot_cold(v: Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(v)
}

/// Renormalizes a quaternion that is unit to within rounding of a few
/// products: q (3 − |q|²)/2, the first-order Newton step for 1/|q|, whose
/// error is O((|q|² − 1)²) ≈ 1e-32, so no sqrt or division per step.
#[inline(always)]
fn renormalize(q: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let q = q.into_inner();
    let n2 = q.norm_squared();
    if (n2 - 1.0).abs() < 1e-8 {
        UnitQuaternion::new_unchecked(q * (1.5 - 0.5 * n2))
    } else {
        normalize_cold(q)
    }
}

#[cold]
#[inline(never)]
fn normalize_cold(q: Quaternion<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::new_normalize(q)
}

/// The position-dependent Earth terms at one position; the same formulas as
/// `crate::earth` (WGS84 radii, Somigliana gravity with the height terms,
/// Earth rate). The east components of the Earth rate and of gravity are
/// zero and not stored.
#[derive(Clone, Copy, Debug)]
struct EarthAt {
    /// Earth rate, north and up: Ω cos φ, Ω sin φ.
    w_n: f64,
    w_u: f64,
    /// Gravity, north and up.
    g_n: f64,
    g_u: f64,
    /// 1/(M + h).
    inv_rm: f64,
    /// 1/(N + h).
    inv_rn: f64,
    /// tan φ/(N + h).
    tan_inv_rn: f64,
    /// 1/((N + h) cos φ).
    inv_rn_cos: f64,
}

impl EarthAt {
    /// self + a d + b e, field by field.
    #[inline(always)]
    fn lin(&self, a: f64, d: &EarthAt, b: f64, e: &EarthAt) -> EarthAt {
        EarthAt {
            w_n: self.w_n + a * d.w_n + b * e.w_n,
            w_u: self.w_u + a * d.w_u + b * e.w_u,
            g_n: self.g_n + a * d.g_n + b * e.g_n,
            g_u: self.g_u + a * d.g_u + b * e.g_u,
            inv_rm: self.inv_rm + a * d.inv_rm + b * e.inv_rm,
            inv_rn: self.inv_rn + a * d.inv_rn + b * e.inv_rn,
            tan_inv_rn: self.tan_inv_rn + a * d.tan_inv_rn + b * e.tan_inv_rn,
            inv_rn_cos: self.inv_rn_cos + a * d.inv_rn_cos + b * e.inv_rn_cos,
        }
    }

    /// ω_en for the velocity `vel`.
    #[inline(always)]
    fn w_en(&self, vel: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(
            -vel.y * self.inv_rm,
            vel.x * self.inv_rn,
            vel.x * self.tan_inv_rn,
        )
    }

    /// ζ = (ω_ie + ω_en) Δt and g − (2ω_ie + ω_en) × v for the mid velocity `vel`.
    #[inline(always)]
    fn rates(&self, vel: &Vector3<f64>, dt_s: f64) -> (Vector3<f64>, Vector3<f64>) {
        let w_en = self.w_en(vel);
        let zeta = Vector3::new(w_en.x, self.w_n + w_en.y, self.w_u + w_en.z) * dt_s;
        let c = Vector3::new(w_en.x, 2.0 * self.w_n + w_en.y, 2.0 * self.w_u + w_en.z).cross(vel);
        (zeta, Vector3::new(-c.x, self.g_n - c.y, self.g_u - c.z))
    }

    /// Geodetic position change over `dt_s` at mid velocity `vel` (Groves eq. 2.111).
    #[inline(always)]
    fn pos_increment(&self, vel: &Vector3<f64>, dt_s: f64) -> Vector3<f64> {
        Vector3::new(vel.y * self.inv_rm, vel.x * self.inv_rn_cos, vel.z) * dt_s
    }
}

/// Largest height change for the first-order update of the Earth terms:
/// the neglected second-order terms are below (Δh/R)² ≈ 6e-15 relative.
const LIN_MAX_DH_M: f64 = 0.5;
/// Largest latitude change (times 1 + |tan φ|) for the first-order update
/// (0.6 m at mid latitudes, some 30 IMU intervals at 3 m/s and 200 Hz): the
/// neglected terms are below Δφ²(1 + 2 tan²φ)/2 ≤ 1e-14 relative, ~1e-17
/// for the change over one interval.
const LIN_MAX_DLAT_RAD: f64 = 1e-7;

/// The Earth terms at an anchor position and their partial derivatives in
/// latitude and height, for the terms at nearby positions by a first-order
/// update (a few multiply–adds instead of a sin/cos, a sqrt and three
/// divisions). Within one IMU interval the position changes by ~1e-9 rad
/// and a few mm, so the neglected second-order terms are ~1e-17 relative,
/// below the rounding of the terms themselves (1e-16).
#[derive(Clone, Copy, Debug)]
struct EarthLin {
    lat_rad: f64,
    height_m: f64,
    /// 1 + |tan φ|, scaling the latitude range of the update.
    tan1: f64,
    at: EarthAt,
    d_lat: EarthAt,
    d_h: EarthAt,
}

impl EarthLin {
    #[inline(always)]
    fn new(lat_rad: f64, height_m: f64) -> Self {
        let (sin, cos) = lat_rad.sin_cos();
        Self::from_sin_cos(lat_rad, height_m, sin, cos)
    }

    /// As `new`, with sin φ and cos φ given.
    #[inline(always)]
    fn from_sin_cos(lat_rad: f64, height_m: f64, sin: f64, cos: f64) -> Self {
        use crate::earth::{A_M, E2, F, GAMMA_E_M_S2, M_GRAV, OMEGA_IE_RAD_S, SOMIGLIANA_K};
        let s2 = sin * sin;
        let sc = sin * cos;
        let h = height_m;
        // r = 1/√(1 − e² sin²φ): N = a r, M = a (1 − e²) r³.
        let r = 1.0 / (1.0 - E2 * s2).sqrt();
        let r2 = r * r;
        let n = A_M * r;
        let m = A_M * (1.0 - E2) * (r * r2);
        let rn = n + h;
        let rm = m + h;
        let gamma = GAMMA_E_M_S2 * (1.0 + SOMIGLIANA_K * s2) * r;
        let hc = 1.0 + F + M_GRAV - 2.0 * F * s2;
        let hf = 1.0 - 2.0 / A_M * hc * h + h * h * (3.0 / (A_M * A_M));
        // The three reciprocals from one division.
        let rm_cos = rm * cos;
        let inv = 1.0 / (rn * rm_cos);
        let inv_rn = inv * rm_cos;
        let inv_rn_cos = inv * rm;
        let inv_rm = inv * (rn * cos);
        let at = EarthAt {
            w_n: OMEGA_IE_RAD_S * cos,
            w_u: OMEGA_IE_RAD_S * sin,
            g_n: -8.08e-9 * h * (2.0 * sc),
            g_u: -(gamma * hf),
            inv_rm,
            inv_rn,
            tan_inv_rn: sin * inv_rn_cos,
            inv_rn_cos,
        };
        // ∂/∂φ: dr/dφ = e² sinφ cosφ r³, so dN/dφ = N e² sc r², dM/dφ = 3 M e² sc r².
        let inv_c = inv_rn_cos * rn;
        let tan = sin * inv_c;
        let d_inv_rn = -(inv_rn * inv_rn) * (n * E2 * sc * r2);
        let d_inv_rm = -(inv_rm * inv_rm) * (3.0 * m * E2 * sc * r2);
        let d_inv_rn_cos = d_inv_rn * inv_c + inv_rn_cos * tan;
        let d_gamma =
            GAMMA_E_M_S2 * sc * r * (2.0 * SOMIGLIANA_K + (1.0 + SOMIGLIANA_K * s2) * E2 * r2);
        let d_hf = 8.0 * F / A_M * sc * h;
        let d_lat = EarthAt {
            w_n: -OMEGA_IE_RAD_S * sin,
            w_u: OMEGA_IE_RAD_S * cos,
            g_n: -8.08e-9 * h * (2.0 * (cos * cos - s2)),
            g_u: -(d_gamma * hf + gamma * d_hf),
            inv_rm: d_inv_rm,
            inv_rn: d_inv_rn,
            tan_inv_rn: cos * inv_rn_cos + sin * d_inv_rn_cos,
            inv_rn_cos: d_inv_rn_cos,
        };
        // ∂/∂h.
        let dh_inv_rn_cos = -inv_rn * inv_rn_cos;
        let d_h = EarthAt {
            w_n: 0.0,
            w_u: 0.0,
            g_n: -8.08e-9 * (2.0 * sc),
            g_u: gamma * (2.0 / A_M * hc - h * (6.0 / (A_M * A_M))),
            inv_rm: -(inv_rm * inv_rm),
            inv_rn: -(inv_rn * inv_rn),
            tan_inv_rn: sin * dh_inv_rn_cos,
            inv_rn_cos: dh_inv_rn_cos,
        };
        Self {
            lat_rad,
            height_m,
            tan1: 1.0 + tan.abs(),
            at,
            d_lat,
            d_h,
        }
    }

    /// Whether (`lat_rad`, `height_m`) is within `frac` of the range of the
    /// first-order update (false for the NaN anchor of "none").
    #[inline(always)]
    fn within(&self, lat_rad: f64, height_m: f64, frac: f64) -> bool {
        (lat_rad - self.lat_rad).abs() * self.tan1 <= frac * LIN_MAX_DLAT_RAD
            && (height_m - self.height_m).abs() <= frac * LIN_MAX_DH_M
    }

    /// The terms at (`lat_rad`, `height_m`) by the first-order update, if
    /// within its range.
    #[inline(always)]
    fn eval(&self, lat_rad: f64, height_m: f64) -> Option<EarthAt> {
        let dl = lat_rad - self.lat_rad;
        let dh = height_m - self.height_m;
        if dl.abs() * self.tan1 <= LIN_MAX_DLAT_RAD && dh.abs() <= LIN_MAX_DH_M {
            Some(self.at.lin(dl, &self.d_lat, dh, &self.d_h))
        } else {
            None
        }
    }

    /// The terms at (`lat_rad`, `height_m`): the first-order update within
    /// its range, else evaluated directly.
    #[inline(always)]
    fn near(&self, lat_rad: f64, height_m: f64) -> EarthAt {
        match self.eval(lat_rad, height_m) {
            Some(e) => e,
            None => earth_at_cold(lat_rad, height_m),
        }
    }
}

#[cold]
#[inline(never)]
fn earth_at_cold(lat_rad: f64, height_m: f64) -> EarthAt {
    EarthLin::new(lat_rad, height_m).at
}

/// (I − ½[ζ×]) u.
#[inline(always)]
fn rotate_half_back(zeta: &Vector3<f64>, u: &Vector3<f64>) -> Vector3<f64> {
    u - 0.5 * zeta.cross(u)
}

/// The forward step with the Earth terms at the start and mid positions
/// from `lin` (a first-order update from an anchor near the start).
///
/// Predictor: velocity with the start terms and the start velocity, then
/// position with the mid velocity; corrector: velocity and position with
/// the terms at the predicted mid position and the predicted mid velocity.
#[inline(always)]
fn forward_with(
    s: &NavState,
    prev: Option<&ImuIncrement>,
    cur: &ImuIncrement,
    lin: &EarthLin,
) -> NavState {
    let (phi, dv_b) = compensate(prev, cur);
    let dt = cur.dt_s;
    let v0 = s.vel_enu_m_s;
    // C_b^n(k−1) Δv^b, the same in both passes.
    let u = s.att * dv_b;
    // The anchor's terms as they are: the anchor is within 0.3 m of the
    // start, which moves the predicted mid velocity by < 1e-8 m/s.
    let e0 = lin.at;
    // Predictor: the mid velocity with the start terms (the frame rotation
    // ½ ζ × u would move it by 5e-9 m/s: left out).
    let (_, accel) = e0.rates(&v0, dt);
    let mid_p = v0 + 0.5 * (u + accel * dt);
    let r = e0.pos_increment(&mid_p, dt);
    // Corrector at the predicted mid position. The nav-frame rotation over
    // the step, (ω_ie + ω_en) Δt, takes the predicted mid velocity: it
    // differs from the corrected one by ~1e-8 m/s (ζ by 1e-17 rad), and this
    // keeps the attitude update off the corrector's chain.
    let e = lin.near(
        0.5 * (s.pos.lat_rad + (s.pos.lat_rad + r.x)),
        0.5 * (s.pos.height_m + (s.pos.height_m + r.z)),
    );
    let (zeta, accel) = e.rates(&mid_p, dt);
    let vel = v0 + rotate_half_back(&zeta, &u) + accel * dt;
    let mid_vel = 0.5 * (v0 + vel);
    let r = e.pos_increment(&mid_vel, dt);
    NavState {
        t_ns: cur.t_ns,
        pos: Geodetic {
            lat_rad: s.pos.lat_rad + r.x,
            lon_rad: s.pos.lon_rad + r.y,
            height_m: s.pos.height_m + r.z,
        },
        vel_enu_m_s: vel,
        // In this order, which `step_backward` undoes in the mirrored one.
        att: renormalize(rot(-zeta) * s.att * rot(phi)),
    }
}

/// Forward step: state at t_{k−1} and sample k (with sample k−1 for the
/// coning/sculling terms) → state at t_k.
///
/// The Earth terms are evaluated once, at the start position (one sin/cos,
/// one sqrt, three divisions), with their derivatives in latitude and
/// height; the corrector's terms at the mid position come from them by a
/// first-order update exact to rounding (see `EarthLin`).
pub fn step_forward(s: &NavState, prev: Option<&ImuIncrement>, cur: &ImuIncrement) -> NavState {
    let lin = EarthLin::new(s.pos.lat_rad, s.pos.height_m);
    forward_with(s, prev, cur, &lin)
}

/// Backward step: state at t_k and sample k (with sample k−1, as the forward
/// step used it) → state at t_{k−1}. The inverse of `step_forward`, with the
/// same Earth-term formulas and the same first-order update for the terms
/// at the mid position (here from the end position).
pub fn step_backward(s: &NavState, prev: Option<&ImuIncrement>, cur: &ImuIncrement) -> NavState {
    let lin = EarthLin::new(s.pos.lat_rad, s.pos.height_m);
    backward_with(s, prev, cur, &lin)
}

/// The backward step with the Earth terms from `lin` (an anchor near the
/// end position `s`): a fixed-point iteration on the start state so that
/// the forward equations map it onto `s`, the first pass with the anchor's
/// terms as they are, the others with those at the mid position. Only the
/// start's position and velocity feed the next pass, so the attitude is
/// formed once, from the last pass's ζ.
#[inline(always)]
fn backward_with(
    s: &NavState,
    prev: Option<&ImuIncrement>,
    cur: &ImuIncrement,
    lin: &EarthLin,
) -> NavState {
    let (phi, dv_b) = compensate(prev, cur);
    let dt = cur.dt_s;
    let t_prev = cur.t_ns.saturating_sub((dt * 1e9).round() as u64);
    // C_b^n(k) with the body rotation undone, the same in every pass, and
    // the velocity increment resolved with it.
    let att_b = s.att * rot(-phi);
    let u_b = att_b * dv_b;
    let mut pos = s.pos;
    let mut vel0 = s.vel_enu_m_s;
    let mut zeta = Vector3::zeros();
    for it in 0..PASSES + 1 {
        let e = if it == 0 {
            lin.at
        } else {
            lin.near(
                0.5 * (s.pos.lat_rad + pos.lat_rad),
                0.5 * (s.pos.height_m + pos.height_m),
            )
        };
        let mid_vel = 0.5 * (vel0 + s.vel_enu_m_s);
        let accel;
        (zeta, accel) = e.rates(&mid_vel, dt);
        // (I − ½[ζ×]) C(ζ) u_b, C(ζ) = rot(ζ) the frame rotation: to
        // second order u_b + ½ ζ × u_b, the omitted terms O(|ζ|³) below
        // 1e-18 relative for |ζ| < 1e-6 (ζ ≈ 4e-7 rad at 200 Hz);
        // evaluated in full for longer steps.
        let dv_n = if zeta.norm_squared() < 1e-12 {
            u_b + 0.5 * zeta.cross(&u_b)
        } else {
            rotate_half_back(&zeta, &(rot(zeta) * u_b))
        };
        vel0 = s.vel_enu_m_s - dv_n - accel * dt;
        let r = e.pos_increment(&mid_vel, dt);
        pos = Geodetic {
            lat_rad: s.pos.lat_rad - r.x,
            lon_rad: s.pos.lon_rad - r.y,
            height_m: s.pos.height_m - r.z,
        };
    }
    NavState {
        t_ns: t_prev,
        pos,
        vel_enu_m_s: vel0,
        att: renormalize(rot(zeta) * att_b),
    }
}

/// Number of predictor–corrector passes of the forward step (the backward
/// step iterates once more).
const PASSES: usize = 2;

/// sin and cos of `base + d` from those of `base`, for |d| < 1e-4 rad
/// (640 m): the angle-addition formulas with the series of sin d and cos d,
/// whose first omitted terms (d⁵/120, d⁶/720) are below 1e-22, so exact to
/// rounding without a call to `sin_cos`.
#[inline(always)]
fn sin_cos_add(sin: f64, cos: f64, d: f64) -> (f64, f64) {
    let d2 = d * d;
    let sd = d - d * d2 * (1.0 / 6.0);
    // 1 − cos d.
    let omc = d2 * (0.5 - d2 * (1.0 / 24.0));
    (sin - (sin * omc - cos * sd), cos - (cos * omc + sin * sd))
}

/// Largest distance of the latitude from the one of the exact sin/cos
/// before `Strapdown` re-evaluates them.
const SIN_COS_ADD_MAX_RAD: f64 = 1e-4;

/// The Earth terms of the recent steps, kept between steps: the terms and
/// their derivatives at an anchor position, every step's terms (start and
/// mid position) taken from them by the first-order update (`EarthLin`, a
/// few multiply–adds). The anchor, with its sqrt and divisions, is renewed
/// only when the step's known end of the interval (the start forward, the
/// end backward) has used half its range, and its sin/cos come by angle
/// addition from an exact `sin_cos` at most 1e-4 rad (640 m) away. The steps
/// equal `step_forward` and `step_backward` to rounding (~1e-16 relative in
/// the Earth terms); a state changed between steps (a filter's correction)
/// is simply the next step's start.
#[derive(Clone, Debug)]
pub struct EarthCache {
    /// Anchor of the Earth terms (latitude NaN: none).
    earth: EarthLin,
    /// A latitude with its exact sin and cos (NaN: none).
    sin_cos_base: (f64, f64, f64),
}

impl Default for EarthCache {
    fn default() -> Self {
        let mut earth = EarthLin::new(0.0, 0.0);
        earth.lat_rad = f64::NAN;
        Self {
            earth,
            sin_cos_base: (f64::NAN, f64::NAN, f64::NAN),
        }
    }
}

impl EarthCache {
    /// The anchor at (`lat_rad`, `height_m`): its sin/cos by angle addition
    /// from an exact `sin_cos` at most 1e-4 rad (640 m) away, else a new base.
    #[cold]
    #[inline(never)]
    fn rebase(&mut self, lat_rad: f64, height_m: f64) -> EarthLin {
        let (lat_b, sin_b, cos_b) = self.sin_cos_base;
        let d = lat_rad - lat_b;
        let (sin, cos) = if d.abs() < SIN_COS_ADD_MAX_RAD {
            sin_cos_add(sin_b, cos_b, d)
        } else {
            let (sin, cos) = lat_rad.sin_cos();
            self.sin_cos_base = (lat_rad, sin, cos);
            (sin, cos)
        };
        EarthLin::from_sin_cos(lat_rad, height_m, sin, cos)
    }

    /// The anchor for a step whose known end is at `s`: a new one once `s`
    /// has used half the anchor's range, so that the step's mid position
    /// (< 2 cm away) is inside it too; every 20 steps or so at 3 m/s
    /// northward, rarely otherwise.
    #[inline(always)]
    fn anchor(&mut self, s: &NavState) -> EarthLin {
        let (lat, h) = (s.pos.lat_rad, s.pos.height_m);
        if !self.earth.within(lat, h, 0.5) {
            self.earth = self.rebase(lat, h);
        }
        self.earth
    }

    /// `step_forward` on the cached terms.
    #[inline]
    pub fn forward(
        &mut self,
        s: &NavState,
        prev: Option<&ImuIncrement>,
        cur: &ImuIncrement,
    ) -> NavState {
        self.step::<false>(s, prev, cur)
    }

    /// `step_backward` on the cached terms.
    #[inline]
    pub fn backward(
        &mut self,
        s: &NavState,
        prev: Option<&ImuIncrement>,
        cur: &ImuIncrement,
    ) -> NavState {
        self.step::<true>(s, prev, cur)
    }

    #[inline]
    fn step<const BACKWARD: bool>(
        &mut self,
        s: &NavState,
        prev: Option<&ImuIncrement>,
        cur: &ImuIncrement,
    ) -> NavState {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU has AVX, checked just above.
            return unsafe { self.step_avx::<BACKWARD>(s, prev, cur) };
        }
        self.step_impl::<BACKWARD>(s, prev, cur)
    }

    /// `step_impl` compiled with the AVX (VEX) encodings: three-operand
    /// instructions, so none of the register copies of the two-operand SSE2
    /// forms. The same IEEE operations in the same order, so the same
    /// results to the bit (no fused multiply–add: Rust does not contract).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    fn step_avx<const BACKWARD: bool>(
        &mut self,
        s: &NavState,
        prev: Option<&ImuIncrement>,
        cur: &ImuIncrement,
    ) -> NavState {
        self.step_impl::<BACKWARD>(s, prev, cur)
    }

    #[inline(always)]
    fn step_impl<const BACKWARD: bool>(
        &mut self,
        s: &NavState,
        prev: Option<&ImuIncrement>,
        cur: &ImuIncrement,
    ) -> NavState {
        let lin = self.anchor(s);
        if BACKWARD {
            backward_with(s, prev, cur, &lin)
        } else {
            forward_with(s, prev, cur, &lin)
        }
    }
}

/// Runs the mechanization over a stream of samples, remembering the previous
/// one for the coning and sculling terms, on an [`EarthCache`].
#[derive(Clone, Debug)]
pub struct Strapdown {
    pub state: NavState,
    prev: Option<ImuIncrement>,
    /// Path length integrated from |v| (trapezoid), m.
    pub distance_m: f64,
    earth: EarthCache,
    /// A velocity and its norm.
    speed: (Vector3<f64>, f64),
}

impl Strapdown {
    pub fn new(state: NavState) -> Self {
        Self {
            state,
            prev: None,
            distance_m: 0.0,
            earth: EarthCache::default(),
            speed: (state.vel_enu_m_s, state.vel_enu_m_s.norm()),
        }
    }

    /// Integrates one sample forward in time.
    #[inline]
    pub fn forward(&mut self, cur: &ImuIncrement) {
        let s = self.state;
        // |v| at the start: the one computed at the end of the previous step
        // unless the state was changed since.
        let v0 = if s.vel_enu_m_s == self.speed.0 {
            self.speed.1
        } else {
            s.vel_enu_m_s.norm()
        };
        self.state = self.earth.forward(&s, self.prev.as_ref(), cur);
        let v1 = self.state.vel_enu_m_s.norm();
        self.speed = (self.state.vel_enu_m_s, v1);
        self.distance_m += 0.5 * (v0 + v1) * cur.dt_s;
        self.prev = Some(*cur);
    }
}

/// Angle of the rotation between two attitudes, rad.
pub fn attitude_difference_rad(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.rotation_to(b).angle()
}

/// Horizontal and vertical distance between two positions, m (ENU at `a`).
pub fn position_difference_m(a: &Geodetic, b: &Geodetic) -> (f64, f64) {
    let d = earth::enu_from(a, b);
    (d.x.hypot(d.y), d.z.abs())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::attitude::{Euler, quat_from_euler};
    use crate::earth::{earth_rate_enu_rad_s, gravity_enu_m_s2};

    /// Exact increments of a body at rest on the Earth (perfect IMU).
    fn stationary_sample(
        att: &UnitQuaternion<f64>,
        pos: &Geodetic,
        t_ns: u64,
        dt_s: f64,
    ) -> ImuIncrement {
        let cnb = att.inverse();
        ImuIncrement {
            t_ns,
            dt_s,
            dtheta_rad: cnb * earth_rate_enu_rad_s(pos.lat_rad) * dt_s,
            dv_m_s: cnb * -gravity_enu_m_s2(pos.lat_rad, pos.height_m) * dt_s,
        }
    }

    #[test]
    fn a_stationary_error_free_imu_stays_put_for_an_hour() {
        // Issue: within 0.01 m and 1e-6 deg after 1 h at 52 N.
        let pos = Geodetic::from_deg(52.0, 48.0, 100.0);
        let att = quat_from_euler(&Euler {
            heading_rad: 0.7,
            pitch_rad: 0.05,
            roll_rad: -0.1,
        });
        let start = NavState {
            t_ns: 0,
            pos,
            vel_enu_m_s: Vector3::zeros(),
            att,
        };
        let mut sd = Strapdown::new(start);
        let dt = 0.005;
        for k in 1..=(3600 * 200) {
            let smp = stationary_sample(&att, &pos, k * 5_000_000, dt);
            sd.forward(&smp);
        }
        let (h, v) = position_difference_m(&pos, &sd.state.pos);
        assert!(
            h < 0.01 && v < 0.01,
            "drift {h} m horizontal, {v} m vertical"
        );
        let da = attitude_difference_rad(&att, &sd.state.att).to_degrees();
        assert!(da < 1e-6, "attitude drift {da} deg");
    }

    #[test]
    fn forward_then_backward_returns_to_start() {
        // Rotating, accelerating samples (not a consistent trajectory: the
        // inversion property holds for any increments).
        let start = NavState {
            t_ns: 0,
            pos: Geodetic::from_deg(52.0, 48.0, 100.0),
            vel_enu_m_s: Vector3::new(1.0, 2.0, 0.1),
            att: quat_from_euler(&Euler {
                heading_rad: 1.0,
                pitch_rad: 1.5,
                roll_rad: 3.0,
            }),
        };
        let samples: Vec<ImuIncrement> = (1..=20_000u64)
            .map(|k| {
                let t = k as f64 * 0.005;
                ImuIncrement {
                    t_ns: k * 5_000_000,
                    dt_s: 0.005,
                    dtheta_rad: Vector3::new((0.3 * t).sin(), 0.2 * (0.7 * t).cos(), 0.1) * 0.005,
                    dv_m_s: Vector3::new(0.1 * (0.2 * t).sin(), 0.05, 9.81) * 0.005,
                }
            })
            .collect();
        let mut s = start;
        for k in 0..samples.len() {
            s = step_forward(&s, k.checked_sub(1).map(|j| &samples[j]), &samples[k]);
        }
        for k in (0..samples.len()).rev() {
            s = step_backward(&s, k.checked_sub(1).map(|j| &samples[j]), &samples[k]);
        }
        let (h, v) = position_difference_m(&start.pos, &s.pos);
        assert!(h < 1e-6 && v < 1e-6, "{h} {v}");
        assert!((s.vel_enu_m_s - start.vel_enu_m_s).norm() < 1e-9);
        assert!(attitude_difference_rad(&start.att, &s.att) < 1e-10);
        assert_eq!(s.t_ns, 0);
    }

    fn earth_fields(e: &EarthAt) -> [f64; 8] {
        [
            e.w_n,
            e.w_u,
            e.g_n,
            e.g_u,
            e.inv_rm,
            e.inv_rn,
            e.tan_inv_rn,
            e.inv_rn_cos,
        ]
    }

    #[test]
    fn first_order_earth_terms_match_direct_evaluation_to_rounding() {
        // Also checks the direct terms against `crate::earth`.
        for &(lat_deg, h) in &[(0.0, 0.0), (52.0, 100.0), (-33.0, -400.0), (70.0, 2500.0)] {
            let lat = f64::to_radians(lat_deg);
            let a = EarthLin::new(lat, h);
            let g = gravity_enu_m_s2(lat, h);
            let w = earth_rate_enu_rad_s(lat);
            assert!((a.at.g_u - g.z).abs() < 1e-14 && (a.at.g_n - g.y).abs() < 1e-14);
            assert!((a.at.w_n - w.y).abs() < 1e-19 && (a.at.w_u - w.z).abs() < 1e-19);
            // One to two IMU intervals (a few mm), and the update's range
            // (1e-7 rad / (1 + |tan φ|), 0.5 m). The bound: a few ulp of
            // rounding in the direct evaluation plus the neglected second
            // order, Δφ²(1 + 2 tan²φ)/2 + (Δh/R)².
            let t = a.tan1 - 1.0;
            for &(dl, dh) in &[
                (3e-9 / a.tan1, 0.004),
                (-2e-9 / a.tan1, -0.015),
                (0.0, 0.03),
                (-0.99e-7 / a.tan1, -0.49),
                (0.99e-7 / a.tan1, 0.0),
            ] {
                let tol = 1e-15 + dl * dl * (1.0 + 2.0 * t * t) + 2.0 * (dh / 6.3e6) * (dh / 6.3e6);
                let lin = earth_fields(&a.eval(lat + dl, h + dh).unwrap());
                let direct = earth_fields(&EarthLin::new(lat + dl, h + dh).at);
                for (i, (x, y)) in lin.iter().zip(direct.iter()).enumerate() {
                    // Relative to the size of the term (g_n and tan φ/(N + h)
                    // vanish at h = 0 and at the equator).
                    let f = earth_fields(&a.at);
                    let scale = [f[0].hypot(f[1]), f[0].hypot(f[1]), -f[3], -f[3]][..]
                        .get(i)
                        .copied()
                        .unwrap_or(f[5])
                        .max(f[i].abs());
                    assert!(
                        (x - y).abs() <= tol * scale,
                        "field {i} at {lat_deg} deg, step {dl:e} rad {dh} m: {x} vs {y} ({:e} relative)",
                        (x - y).abs() / scale
                    );
                }
            }
            assert!(a.eval(lat + 1.01e-7 / a.tan1, h).is_none() && a.eval(lat, h + 0.51).is_none());
        }
    }

    /// A tool moving north-east at 3 m/s, slightly pitched and rolled.
    fn moving_state(t_ns: u64) -> NavState {
        NavState {
            t_ns,
            pos: Geodetic::from_deg(52.0, 48.0, 100.0),
            vel_enu_m_s: Vector3::new(1.0, 2.8, 0.3),
            att: quat_from_euler(&Euler {
                heading_rad: 0.35,
                pitch_rad: 0.1,
                roll_rad: -0.02,
            }),
        }
    }

    /// 100 s of 200 Hz increments of a gentle turn with a varying rate and
    /// specific force.
    fn gentle_turn_samples() -> Vec<ImuIncrement> {
        (1..=20_000u64)
            .map(|k| {
                let t = k as f64 * 0.005;
                ImuIncrement {
                    t_ns: k * 5_000_000,
                    dt_s: 0.005,
                    dtheta_rad: Vector3::new(0.01 * (0.9 * t).sin(), 0.02, 0.05) * 0.005,
                    dv_m_s: Vector3::new(0.05 * (0.2 * t).sin(), 0.03, 9.81) * 0.005,
                }
            })
            .collect()
    }

    #[test]
    fn strapdown_equals_step_forward_to_rounding() {
        // `Strapdown::forward` takes its Earth terms from those of the
        // previous step; `step_forward` evaluates them at the start.
        let start = moving_state(0);
        let samples = gentle_turn_samples();
        let mut sd = Strapdown::new(start);
        let mut s = start;
        let mut max_dp = 0.0f64;
        for k in 0..samples.len() {
            sd.forward(&samples[k]);
            s = step_forward(&s, k.checked_sub(1).map(|j| &samples[j]), &samples[k]);
            let (h, v) = position_difference_m(&s.pos, &sd.state.pos);
            max_dp = max_dp.max(h).max(v);
        }
        assert!(max_dp < 1e-8, "{max_dp} m");
        assert!((s.vel_enu_m_s - sd.state.vel_enu_m_s).norm() < 1e-11);
        assert!(attitude_difference_rad(&s.att, &sd.state.att) < 1e-13);
        // The portable code path gives the same bits as the dispatched one,
        // in both directions of time.
        let (mut plain, mut fast) = (EarthCache::default(), EarthCache::default());
        let (mut a, mut b) = (start, start);
        for k in 0..2000usize {
            let p = k.checked_sub(1).map(|j| &samples[j]);
            a = plain.step_impl::<false>(&a, p, &samples[k]);
            b = fast.forward(&b, p, &samples[k]);
        }
        assert_eq!(a, b);
        for k in (0..2000usize).rev() {
            let p = k.checked_sub(1).map(|j| &samples[j]);
            a = plain.step_impl::<true>(&a, p, &samples[k]);
            b = fast.backward(&b, p, &samples[k]);
        }
        assert_eq!(a, b);
        // An external change of the state (a filter correction) is picked up.
        sd.state.pos.lat_rad += 1e-5;
        s = sd.state;
        sd.forward(&samples[0]);
        s = step_forward(&s, Some(&samples[samples.len() - 1]), &samples[0]);
        assert_eq!(s, sd.state);
    }

    #[test]
    fn cached_backward_step_equals_step_backward_to_rounding() {
        // As `strapdown_equals_step_forward_to_rounding`, in reverse time
        // from the end of a northward run (the anchor renewed every ~20
        // steps): the same bounds, the first-order Earth terms being exact
        // to ~1e-16 relative.
        let end = moving_state(100_000_000_000);
        let samples = gentle_turn_samples();
        let mut cache = EarthCache::default();
        let (mut a, mut s) = (end, end);
        let mut max_dp = 0.0f64;
        for k in (0..samples.len()).rev() {
            let p = k.checked_sub(1).map(|j| &samples[j]);
            a = cache.backward(&a, p, &samples[k]);
            s = step_backward(&s, p, &samples[k]);
            let (h, v) = position_difference_m(&s.pos, &a.pos);
            max_dp = max_dp.max(h).max(v);
        }
        assert!(max_dp < 1e-8, "{max_dp} m");
        assert!((s.vel_enu_m_s - a.vel_enu_m_s).norm() < 1e-11);
        assert!(attitude_difference_rad(&s.att, &a.att) < 1e-13);
        assert_eq!(a.t_ns, s.t_ns);
    }

    #[test]
    fn coning_term_matches_linear_rate_rotation_vector() {
        // For ω = a + b t the exact rotation vector over [0, h] is
        // Δθ + (h³/12) a × b (Bortz to second order); the two-sample form is exact for it.
        let (a, b, h) = (
            Vector3::new(0.3, -0.2, 0.1),
            Vector3::new(0.5, 0.4, -0.7),
            0.01,
        );
        let dth = |t0: f64| a * h + b * (h * h / 2.0 + t0 * h);
        let prev = ImuIncrement {
            dtheta_rad: dth(-h),
            ..Default::default()
        };
        let cur = ImuIncrement {
            dtheta_rad: dth(0.0),
            ..Default::default()
        };
        let (phi, _) = compensate(Some(&prev), &cur);
        let exact = dth(0.0) + a.cross(&b) * h.powi(3) / 12.0;
        assert!((phi - exact).norm() < 1e-15);
    }
}
