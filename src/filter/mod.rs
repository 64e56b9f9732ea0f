//! Error-state Kalman filter numerics: the U-D factorized covariance.
//!
//! P = U D Uᵀ with U unit upper triangular and D diagonal (Bierman 1977,
//! "Factorization Methods for Discrete Sequential Estimation"). Working on the
//! factors instead of P keeps P symmetric and positive (semi)definite by
//! construction and roughly doubles the usable precision, which the long,
//! closed-loop forward and backward runs of the smoother need.
//!
//! - Time update P⁺ = Φ P Φᵀ + G Q Gᵀ with Q diagonal: Thornton's modified
//!   weighted Gram–Schmidt (Thornton 1976; Bierman 1977 §VI.4; Grewal &
//!   Andrews §6.6), [`UdCovariance::time_update`] / [`UdCovariance::time_update_g`].
//! - Scalar measurement z = h x + v, Var(v) = r: Bierman's update (Bierman
//!   1977 §V.3), [`UdCovariance::measurement_update`], returning the gain K and
//!   the innovation variance s; the caller applies x̂ += K y.
//! - Vector measurements: independent components as sequential scalars
//!   ([`UdCovariance::update_vector`]); a full R is whitened first
//!   ([`decorrelate`], [`UdCovariance::update_vector_correlated`]).
//! - Resets: [`UdCovariance::set_variances`] (backward filter start),
//!   [`UdCovariance::scale_covariance`], [`UdCovariance::reset_state`]
//!   (closed-loop feedback: x̂ ← 0, U and D kept).
//!
//! Pure math, fixed-size nalgebra types, no allocation, no I/O.
//!
//! Cost at N = 18 (test profile, opt-level 2, one core of a shared, loaded
//! 2-core machine; ignored test `filter::tests::perf_n18`): Thornton time
//! update ≈ 7–10 µs (G = I) and ≈ 5–9 µs (G 18×6), Bierman scalar update
//! ≈ 0.2–0.3 µs, against ≈ 10–17 µs for one textbook time + Joseph scalar
//! update. A 10 h run at 10 Hz with a 3-component update per step thus costs
//! ≈ 3–4 s of filter arithmetic.

pub mod ekf;
pub mod model;
pub mod ud;

pub use ud::{ScalarUpdate, UdCovariance, UdError, decorrelate};

#[cfg(test)]
mod reference;
#[cfg(test)]
mod tests;
