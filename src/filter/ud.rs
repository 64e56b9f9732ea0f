//! U-D factorized covariance P = U D Uᵀ (U unit upper triangular, D diagonal)
//! with Thornton's time update and Bierman's scalar measurement update.
//!
//! Everything is fixed size (`SMatrix`/`SVector` on the stack): no allocation.

use nalgebra::{RowSVector, SMatrix, SVector};

/// Why an update was refused. On any error the factors are left unchanged.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum UdError {
    /// A scalar measurement noise variance r that is not finite and > 0.
    #[error("measurement noise variance must be finite and > 0, got {0}")]
    BadMeasurementVariance(f64),
    /// s = h P hᵀ + r came out non-finite (non-finite h or factors).
    #[error("innovation variance is not finite and > 0: {0}")]
    BadInnovationVariance(f64),
    /// A process noise variance that is negative or not finite.
    #[error("process noise variance must be finite and >= 0, got {0}")]
    BadProcessNoise(f64),
    /// Φ U D Uᵀ Φᵀ + G Q Gᵀ came out non-finite (non-finite Φ or G).
    #[error("time update produced a non-finite covariance")]
    NonFiniteTimeUpdate,
    /// A full measurement noise covariance R without a Cholesky factor.
    #[error("measurement noise covariance R is not positive definite")]
    RNotPositiveDefinite,
    /// A state index ≥ N.
    #[error("state index {index} out of range for {n} states")]
    IndexOutOfRange { index: usize, n: usize },
    /// A variance to set that is not finite and > 0.
    #[error("variance must be finite and > 0, got {0}")]
    BadVariance(f64),
    /// `indices` and `values` of different lengths.
    #[error("{indices} indices but {values} values")]
    LengthMismatch { indices: usize, values: usize },
    /// Refactoring after a modification failed (only if the factors were
    /// already numerically singular).
    #[error("covariance is not positive definite")]
    NotPositiveDefinite,
}

/// Result of one scalar measurement update (Bierman 1977 §V.3).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScalarUpdate<const N: usize> {
    /// Kalman gain K = P⁻ hᵀ / s; the caller applies x̂ += K y.
    pub k: SVector<f64, N>,
    /// Innovation variance s = h P⁻ hᵀ + r (before the update).
    pub s: f64,
}

/// Covariance P = U D Uᵀ of an N-state filter (Bierman 1977 ch. III).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UdCovariance<const N: usize> {
    /// Unit upper triangular factor.
    u: SMatrix<f64, N, N>,
    /// Diagonal factor, every entry ≥ 0 (> 0 for a positive definite P).
    d: SVector<f64, N>,
}

impl<const N: usize> UdCovariance<N> {
    /// Diagonal P (U = I, D = variances). None unless every variance is finite and > 0.
    pub fn from_diagonal(variances: &SVector<f64, N>) -> Option<Self> {
        if variances.iter().all(|v| v.is_finite() && *v > 0.0) {
            Some(Self {
                u: SMatrix::identity(),
                d: *variances,
            })
        } else {
            None
        }
    }

    /// U-D decomposition P = U D Uᵀ (Bierman 1977 ch. III, backward
    /// column sweep). Reads only the upper triangle of `p`. None if P is not
    /// (numerically) positive definite or not finite.
    pub fn from_covariance(p: &SMatrix<f64, N, N>) -> Option<Self> {
        let mut a = *p;
        let mut u = SMatrix::<f64, N, N>::identity();
        let mut d = SVector::<f64, N>::zeros();
        for j in (0..N).rev() {
            let dj = a[(j, j)];
            if !(dj.is_finite() && dj > 0.0) {
                return None;
            }
            d[j] = dj;
            for i in 0..j {
                // u_ij = P_ij / d_j
                u[(i, j)] = a[(i, j)] / dj;
            }
            for k in 0..j {
                // P_ik -= u_ij d_j u_kj for i ≤ k < j (upper triangle only)
                let ukj_dj = u[(k, j)] * dj;
                for i in 0..=k {
                    a[(i, k)] -= u[(i, j)] * ukj_dj;
                }
            }
        }
        if u.iter().all(|x| x.is_finite()) {
            Some(Self { u, d })
        } else {
            None
        }
    }

    /// From given factors. None unless `u` is exactly unit upper triangular
    /// and `d` is finite and ≥ 0.
    pub fn from_factors(u: &SMatrix<f64, N, N>, d: &SVector<f64, N>) -> Option<Self> {
        let mut ok = d.iter().all(|v| v.is_finite() && *v >= 0.0);
        for j in 0..N {
            for i in 0..N {
                let x = u[(i, j)];
                ok &= match i.cmp(&j) {
                    std::cmp::Ordering::Less => x.is_finite(),
                    std::cmp::Ordering::Equal => x == 1.0,
                    std::cmp::Ordering::Greater => x == 0.0,
                };
            }
        }
        ok.then_some(Self { u: *u, d: *d })
    }

    /// The unit upper triangular factor U.
    pub fn u(&self) -> &SMatrix<f64, N, N> {
        &self.u
    }

    /// The diagonal factor D (as a vector).
    pub fn d(&self) -> &SVector<f64, N> {
        &self.d
    }

    /// Reconstructs P = U D Uᵀ, exactly symmetric (upper triangle mirrored).
    pub fn covariance(&self) -> SMatrix<f64, N, N> {
        self.leading_covariance::<N>()
    }

    /// The leading K×K block of P (the first K states), exactly symmetric,
    /// in O(K² N) without forming P: P_ik = Σ_{j ≥ k} u_ij d_j u_kj, i ≤ k < K.
    pub fn leading_covariance<const K: usize>(&self) -> SMatrix<f64, K, K> {
        const { assert!(K <= N, "the block is larger than the state") };
        self.selected_covariance(&std::array::from_fn(|i| i))
    }

    /// The K×K block of P of the states `idx` (ascending), exactly
    /// symmetric, in O(K² N): P_ab = Σ_{j ≥ max(a, b)} u_aj d_j u_bj.
    pub fn selected_covariance<const K: usize>(&self, idx: &[usize; K]) -> SMatrix<f64, K, K> {
        let mut p = SMatrix::<f64, K, K>::zeros();
        for r in 0..K {
            for c in 0..=r {
                let (a, b) = (idx[c], idx[r]);
                let mut s = 0.0;
                for j in a.max(b)..N {
                    s += self.u[(a, j)] * self.d[j] * self.u[(b, j)];
                }
                p[(r, c)] = s;
                p[(c, r)] = s;
            }
        }
        p
    }

    /// f = Uᵀ hᵀ: f_j = h_j + Σ_{i<j} u_ij h_i (U is unit upper
    /// triangular), summed over the non-zero h_i only: a measurement row
    /// touches a few states (the odometer's: velocity, attitude, scale and
    /// misalignment), so this is a fraction of the dense product's N² terms.
    fn ut_h(&self, h: &RowSVector<f64, N>) -> SVector<f64, N> {
        let mut nz = [0usize; N];
        let mut m = 0;
        for i in 0..N {
            if h[i] != 0.0 {
                nz[m] = i;
                m += 1;
            }
        }
        let u = self.u.as_slice();
        SVector::from_fn(|j, _| {
            let col = &u[j * N..j * N + j];
            let mut s = h[j];
            for &i in nz[..m].iter().take_while(|&&i| i < j) {
                s += col[i] * h[i];
            }
            s
        })
    }

    /// H P Hᵀ for M rows H, as (H U) D (H U)ᵀ without forming P (O(M N²)),
    /// each row of H U as (Uᵀ hᵀ)ᵀ.
    pub fn projected_covariance<const M: usize>(
        &self,
        h: &SMatrix<f64, M, N>,
    ) -> SMatrix<f64, M, M> {
        let mut a = SMatrix::<f64, M, N>::zeros();
        for r in 0..M {
            a.set_row(r, &self.ut_h(&h.row(r).into_owned()).transpose());
        }
        let ad = SMatrix::<f64, M, N>::from_fn(|r, c| a[(r, c)] * self.d[c]);
        ad * a.transpose()
    }

    /// Diagonal of P, P_ii = Σ_{j ≥ i} u_ij² d_j, in O(N²) without forming P.
    pub fn diagonal_variances(&self) -> SVector<f64, N> {
        SVector::from_fn(|i, _| self.variance(i))
    }

    /// One diagonal element P_ii = Σ_{j ≥ i} u_ij² d_j, in O(N).
    pub fn variance(&self, i: usize) -> f64 {
        (i..N).map(|j| self.u[(i, j)].powi(2) * self.d[j]).sum()
    }

    /// Innovation variance s = h P hᵀ + r = Σ d_j f_j² + r with f = Uᵀ hᵀ,
    /// without updating (for chi-square gating of y²/s).
    pub fn innovation_variance(&self, h: &RowSVector<f64, N>, r: f64) -> f64 {
        let f = self.ut_h(h);
        r + f.dot(&f.component_mul(&self.d))
    }

    /// Thornton's time update with G = I: U⁺D⁺U⁺ᵀ = Φ U D Uᵀ Φᵀ + diag(q).
    /// See [`Self::time_update_g`].
    pub fn time_update(
        &mut self,
        phi: &SMatrix<f64, N, N>,
        q_diag: &SVector<f64, N>,
    ) -> Result<(), UdError> {
        check_q(q_diag)?;
        // W's G block starts as I and stays upper triangular under MWGS (row j
        // only receives multiples of rows k > j): `true` skips its zeros.
        self.mwgs(phi, SMatrix::<f64, N, N>::identity(), q_diag, true)
    }

    /// Thornton's time update (Thornton 1976; Bierman 1977 §VI.4; Grewal &
    /// Andrews §6.6): U⁺D⁺U⁺ᵀ = Φ U D Uᵀ Φᵀ + G diag(q) Gᵀ by the modified
    /// weighted Gram–Schmidt (MWGS) orthogonalization of the rows of
    /// W = [Φ U | G] with weights D̃ = diag(D, q).
    ///
    /// `q_diag` must be finite and ≥ 0. A row whose weighted norm is exactly
    /// zero (singular P⁺, only possible with q = 0 on a singular Φ) gives
    /// d⁺_j = 0 and an identity column j in U⁺, which is still a valid
    /// factorization of the (semidefinite) result.
    pub fn time_update_g<const M: usize>(
        &mut self,
        phi: &SMatrix<f64, N, N>,
        g: &SMatrix<f64, N, M>,
        q_diag: &SVector<f64, M>,
    ) -> Result<(), UdError> {
        check_q(q_diag)?;
        self.mwgs(phi, g.transpose(), q_diag, false)
    }

    /// MWGS core of the time update on W = [Φ U | G], with `gt` = Gᵀ. If
    /// `g_upper`, row j of G is zero before column j (G = I), and the G-block
    /// products start at column j.
    fn mwgs<const M: usize>(
        &mut self,
        phi: &SMatrix<f64, N, N>,
        gt: SMatrix<f64, M, N>,
        q_diag: &SVector<f64, M>,
        g_upper: bool,
    ) -> Result<(), UdError> {
        // Rows of W stored as columns (contiguous in column-major storage):
        // wa = (Φ U)ᵀ, wb = Gᵀ. Column i of wa is Σ_k Φ_ik (row k of U)ᵀ; row
        // k of U is zero before k, and Φ's zeros (most of a transition
        // matrix's entries) are skipped.
        let ut = self.u.transpose();
        let mut wa = SMatrix::<f64, N, N>::zeros();
        for i in 0..N {
            for k in 0..N {
                let a = phi[(i, k)];
                if a != 0.0 {
                    let src = &ut.as_slice()[k * N + k..(k + 1) * N];
                    let dst = &mut wa.as_mut_slice()[i * N + k..(i + 1) * N];
                    for (x, y) in dst.iter_mut().zip(src) {
                        *x += a * y;
                    }
                }
            }
        }
        // Only the rows of G with q_k > 0 carry weight in D̃; the others never
        // enter a weighted product and are left out (most states have none:
        // the position and the random constants). wb holds the m kept rows.
        let mut rows = [0usize; M];
        let mut m = 0;
        for k in 0..M {
            if q_diag[k] > 0.0 {
                rows[m] = k;
                m += 1;
            }
        }
        let mut wb = SMatrix::<f64, M, N>::zeros();
        let mut q = SVector::<f64, M>::zeros();
        for (p, &k) in rows[..m].iter().enumerate() {
            q[p] = q_diag[k];
            for j in 0..N {
                wb[(p, j)] = gt[(k, j)];
            }
        }
        // First non-zero entry of each row of Φ U (column of wa): rows of
        // states with a diagonal Φ row (the sensor errors' random constants
        // and Gauss–Markov parts) are zero before their own index, and stay
        // so, since row j only receives multiples of rows k > j, each zero
        // before its own start. The products skip those zeros.
        let mut lo_a = [N; N];
        for (i, lo) in lo_a.iter_mut().enumerate() {
            let col = &wa.as_slice()[i * N..(i + 1) * N];
            *lo = col.iter().position(|&x| x != 0.0).unwrap_or(N);
        }
        let mut u = SMatrix::<f64, N, N>::identity();
        let mut d = SVector::<f64, N>::zeros();
        for j in (0..N).rev() {
            // With G = I, column j of wb is zero in the rows of G before j.
            let lo = if g_upper {
                rows[..m].partition_point(|&k| k < j)
            } else {
                0
            };
            // c = D̃ w_j, d⁺_j = w_jᵀ D̃ w_j (Bierman 1977 §VI.4, MWGS)
            let ca: SVector<f64, N> = wa.column(j).component_mul(&self.d);
            let mut cb = SVector::<f64, M>::zeros();
            for p in lo..m {
                cb[p] = wb[(p, j)] * q[p];
            }
            let la = lo_a[j];
            let dj = dot_range(&wa, j, &ca, la, N) + dot_range(&wb, j, &cb, lo, m);
            if !dj.is_finite() {
                return Err(UdError::NonFiniteTimeUpdate);
            }
            d[j] = dj;
            if dj == 0.0 {
                // D̃ w_j = 0: w_j is weightless, nothing to remove from the other rows.
                continue;
            }
            let inv_dj = 1.0 / dj;
            for i in 0..j {
                // u⁺_ij = w_iᵀ D̃ w_j / d⁺_j ; w_i ← w_i − u⁺_ij w_j
                let uij = (dot_range(&wa, i, &ca, la, N) + dot_range(&wb, i, &cb, lo, m)) * inv_dj;
                u[(i, j)] = uij;
                axpy_column(&mut wa, i, j, -uij, la, N);
                lo_a[i] = lo_a[i].min(la);
                axpy_column(&mut wb, i, j, -uij, lo, m);
            }
        }
        if !u.iter().all(|x| x.is_finite()) {
            return Err(UdError::NonFiniteTimeUpdate);
        }
        self.u = u;
        self.d = d;
        Ok(())
    }

    /// Bierman's scalar measurement update (Bierman 1977 §V.3) for
    /// z = h x + v, Var(v) = r. Updates U and D to the posterior and returns
    /// the gain K and the innovation variance s = h P⁻ hᵀ + r; the caller
    /// applies x̂ += K y with its innovation y = z − h x̂.
    ///
    /// Refused (factors unchanged) if r is not finite and > 0 (a perfect
    /// measurement r = 0 is not supported: it would zero a d_j and divide by
    /// α = 0 later on), or if s comes out non-finite.
    pub fn measurement_update(
        &mut self,
        h: &RowSVector<f64, N>,
        r: f64,
    ) -> Result<ScalarUpdate<N>, UdError> {
        if !(r.is_finite() && r > 0.0) {
            return Err(UdError::BadMeasurementVariance(r));
        }
        // f = Uᵀ hᵀ, v = D f (Bierman 1977 §V.3)
        let f = self.ut_h(h);
        let v = f.component_mul(&self.d);
        let s = r + f.dot(&v);
        if !(s.is_finite() && s > 0.0) {
            return Err(UdError::BadInnovationVariance(s));
        }
        // α_j = r + Σ_{i ≤ j} v_i f_i > 0 since r > 0, d ≥ 0.
        let mut b = SVector::<f64, N>::zeros();
        let mut alpha = r;
        for j in 0..N {
            let alpha_prev = alpha;
            alpha += v[j] * f[j];
            // λ_j = −f_j / α_{j−1}; d_j ← d_j α_{j−1} / α_j
            let lambda = -f[j] / alpha_prev;
            self.d[j] *= alpha_prev / alpha;
            for i in 0..j {
                // u_ij ← u_ij + b_i λ_j ; b_i ← b_i + v_j u_ij(old)
                let uij = self.u[(i, j)];
                self.u[(i, j)] = uij + b[i] * lambda;
                b[i] += v[j] * uij;
            }
            b[j] = v[j];
        }
        // K = b / α_N, s = α_N
        Ok(ScalarUpdate {
            k: b / alpha,
            s: alpha,
        })
    }

    /// Scalar update that also applies x̂ += K y; returns the update.
    pub fn update_scalar(
        &mut self,
        x: &mut SVector<f64, N>,
        h: &RowSVector<f64, N>,
        r: f64,
        y: f64,
    ) -> Result<ScalarUpdate<N>, UdError> {
        let up = self.measurement_update(h, r)?;
        *x += up.k * y;
        Ok(up)
    }

    /// Vector measurement z = H x + v with independent components
    /// (R = diag(r_diag)) processed as M sequential scalar updates.
    ///
    /// `y` is the innovation z − H x̂ computed at the x̂ passed in. Each scalar
    /// sees the state already corrected by the earlier ones, so its innovation
    /// is re-formed as y_i − h_i Δx, where Δx is the change of x̂ so far; the
    /// result equals the batch update with R diagonal. Returns the sequential
    /// innovation variances s_i (each conditioned on components < i).
    /// Transactional: on error neither `self` nor `x` is modified.
    pub fn update_vector<const M: usize>(
        &mut self,
        x: &mut SVector<f64, N>,
        h: &SMatrix<f64, M, N>,
        r_diag: &SVector<f64, M>,
        y: &SVector<f64, M>,
    ) -> Result<SVector<f64, M>, UdError> {
        let mut ud = *self;
        let mut dx = SVector::<f64, N>::zeros();
        let mut s = SVector::<f64, M>::zeros();
        for i in 0..M {
            let hi = h.row(i).into_owned();
            let up = ud.measurement_update(&hi, r_diag[i])?;
            // y_i − h_i Δx: innovation against the partly corrected state
            let yi = y[i] - (hi * dx)[0];
            dx += up.k * yi;
            s[i] = up.s;
        }
        *self = ud;
        *x += dx;
        Ok(s)
    }

    /// Vector measurement with a full (correlated) R: decorrelates with
    /// [`decorrelate`] (R = L Lᵀ, H̄ = L⁻¹H, ȳ = L⁻¹y, R̄ = I; prewhitening,
    /// Grewal & Andrews ch. 6) and then runs [`Self::update_vector`].
    /// Returns the sequential innovation variances of the whitened components.
    pub fn update_vector_correlated<const M: usize>(
        &mut self,
        x: &mut SVector<f64, N>,
        h: &SMatrix<f64, M, N>,
        r: &SMatrix<f64, M, M>,
        y: &SVector<f64, M>,
    ) -> Result<SVector<f64, M>, UdError> {
        let (h_bar, y_bar) = decorrelate(h, r, y)?;
        self.update_vector(x, &h_bar, &SVector::<f64, M>::repeat(1.0), &y_bar)
    }

    /// Sets the variances of the states in `indices` to `values` and zeroes
    /// their cross-covariances with every other state (e.g. the backward
    /// filter's start: "no prior information" on those states). Other entries
    /// of P are unchanged.
    ///
    /// Done by reconstruct–modify–refactor (O(N³), meant for rare resets, not
    /// the hot path): the result is positive definite whenever P was, since
    /// it is block diagonal in a principal submatrix of P and the new
    /// positive variances. Duplicate indices: the last value wins.
    /// On error the factors are unchanged.
    pub fn set_variances(&mut self, indices: &[usize], values: &[f64]) -> Result<(), UdError> {
        if indices.len() != values.len() {
            return Err(UdError::LengthMismatch {
                indices: indices.len(),
                values: values.len(),
            });
        }
        if let Some(&index) = indices.iter().find(|&&i| i >= N) {
            return Err(UdError::IndexOutOfRange { index, n: N });
        }
        if let Some(v) = values.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
            return Err(UdError::BadVariance(*v));
        }
        let mut p = self.covariance();
        for (&i, &v) in indices.iter().zip(values) {
            p.row_mut(i).fill(0.0);
            p.column_mut(i).fill(0.0);
            p[(i, i)] = v;
        }
        *self = Self::from_covariance(&p).ok_or(UdError::NotPositiveDefinite)?;
        Ok(())
    }

    /// Multiplies P by `factor` (> 0, finite): D ← factor D (e.g. to inflate
    /// a covariance handed from the forward to the backward filter).
    pub fn scale_covariance(&mut self, factor: f64) -> Result<(), UdError> {
        if !(factor.is_finite() && factor > 0.0) {
            return Err(UdError::BadVariance(factor));
        }
        self.d *= factor;
        Ok(())
    }

    /// Closed-loop feedback reset: after the error-state estimate x̂ has been
    /// fed back into the navigation solution, x̂ is zeroed. U and D are kept:
    /// the reset Jacobian of an ESKF with a small-angle attitude reset is
    /// I + O(δθ̂) (Solà 2017, "Quaternion kinematics for the error-state
    /// Kalman filter", section "ESKF reset"), so P is unchanged to first order.
    pub fn reset_state(&self, x: &mut SVector<f64, N>) {
        x.fill(0.0);
    }
}

/// Whitens a measurement with a full noise covariance R (prewhitening):
/// with the Cholesky factor R = L Lᵀ, returns H̄ = L⁻¹ H and ȳ = L⁻¹ y, whose
/// noise covariance is I, so the components can be processed as independent
/// scalars with r = 1. Reads only the lower triangle of R.
pub fn decorrelate<const M: usize, const N: usize>(
    h: &SMatrix<f64, M, N>,
    r: &SMatrix<f64, M, M>,
    y: &SVector<f64, M>,
) -> Result<(SMatrix<f64, M, N>, SVector<f64, M>), UdError> {
    let l = r.cholesky().ok_or(UdError::RNotPositiveDefinite)?.l();
    let h_bar = l
        .solve_lower_triangular(h)
        .ok_or(UdError::RNotPositiveDefinite)?;
    let y_bar = l
        .solve_lower_triangular(y)
        .ok_or(UdError::RNotPositiveDefinite)?;
    Ok((h_bar, y_bar))
}

/// Process noise variances must be finite and ≥ 0.
fn check_q<const M: usize>(q_diag: &SVector<f64, M>) -> Result<(), UdError> {
    match q_diag.iter().find(|q| !(q.is_finite() && **q >= 0.0)) {
        Some(q) => Err(UdError::BadProcessNoise(*q)),
        None => Ok(()),
    }
}

/// Σ_{k ≥ lo} w_ki c_k (column i of a column-major matrix).
#[inline]
fn dot_range<const R: usize, const C: usize>(
    w: &SMatrix<f64, R, C>,
    i: usize,
    c: &SVector<f64, R>,
    lo: usize,
    hi: usize,
) -> f64 {
    let wi = &w.as_slice()[i * R + lo..i * R + hi];
    let ci = &c.as_slice()[lo..hi];
    // Four partial sums: a single running sum is bound by the add latency.
    let mut acc = [0.0; 4];
    let (wc, wr) = wi.split_at(wi.len() / 4 * 4);
    let (cc, cr) = ci.split_at(wc.len());
    for (a, b) in wc.chunks_exact(4).zip(cc.chunks_exact(4)) {
        for l in 0..4 {
            acc[l] += a[l] * b[l];
        }
    }
    let tail: f64 = wr.iter().zip(cr).map(|(a, b)| a * b).sum();
    (acc[0] + acc[2]) + (acc[1] + acc[3]) + tail
}

/// w_ki ← w_ki + a w_kj for lo ≤ k < hi, on columns i < j of a column-major matrix.
#[inline]
fn axpy_column<const R: usize, const C: usize>(
    w: &mut SMatrix<f64, R, C>,
    i: usize,
    j: usize,
    a: f64,
    lo: usize,
    hi: usize,
) {
    debug_assert!(i < j);
    let (left, right) = w.as_mut_slice().split_at_mut(j * R);
    let wi = &mut left[i * R + lo..i * R + hi];
    let wj = &right[lo..hi];
    for (x, y) in wi.iter_mut().zip(wj) {
        *x += a * y;
    }
}
