//! Textbook covariance-form Kalman filter, the reference for the U-D tests.
//!
//! Time update P = Φ P Φᵀ + G Q Gᵀ; measurement update in the Joseph
//! stabilized form P = (I − K H) P (I − K H)ᵀ + K R Kᵀ (Bucy & Joseph
//! 1968; Grewal & Andrews ch. 6). P is symmetrized after every step.

use nalgebra::{RowSVector, SMatrix, SVector};

#[derive(Clone, Copy, Debug)]
pub struct JosephFilter<const N: usize> {
    pub p: SMatrix<f64, N, N>,
}

impl<const N: usize> JosephFilter<N> {
    pub fn new(p: SMatrix<f64, N, N>) -> Self {
        Self { p }
    }

    fn symmetrize(&mut self) {
        self.p = (self.p + self.p.transpose()) * 0.5;
    }

    /// P = Φ P Φᵀ + G diag(q) Gᵀ
    pub fn time_update_g<const M: usize>(
        &mut self,
        phi: &SMatrix<f64, N, N>,
        g: &SMatrix<f64, N, M>,
        q_diag: &SVector<f64, M>,
    ) {
        let q = SMatrix::<f64, M, M>::from_diagonal(q_diag);
        self.p = phi * self.p * phi.transpose() + g * q * g.transpose();
        self.symmetrize();
    }

    /// P = Φ P Φᵀ + diag(q)
    pub fn time_update(&mut self, phi: &SMatrix<f64, N, N>, q_diag: &SVector<f64, N>) {
        self.time_update_g(phi, &SMatrix::<f64, N, N>::identity(), q_diag);
    }

    /// Scalar update; returns (K, s).
    pub fn measurement_update(&mut self, h: &RowSVector<f64, N>, r: f64) -> (SVector<f64, N>, f64) {
        let pht = self.p * h.transpose();
        // s = h P hᵀ + r, K = P hᵀ / s
        let s = (h * pht)[0] + r;
        let k = pht / s;
        let a = SMatrix::<f64, N, N>::identity() - k * h;
        // Joseph form
        self.p = a * self.p * a.transpose() + k * k.transpose() * r;
        self.symmetrize();
        (k, s)
    }

    /// Batch vector update with a full R; returns K (N×M).
    pub fn batch_update<const M: usize>(
        &mut self,
        h: &SMatrix<f64, M, N>,
        r: &SMatrix<f64, M, M>,
    ) -> SMatrix<f64, N, M> {
        let pht = self.p * h.transpose();
        let s = h * pht + r;
        let s_inv = s.try_inverse().expect("test problem has an invertible S");
        let k = pht * s_inv;
        let a = SMatrix::<f64, N, N>::identity() - k * h;
        self.p = a * self.p * a.transpose() + k * r * k.transpose();
        self.symmetrize();
        k
    }
}
