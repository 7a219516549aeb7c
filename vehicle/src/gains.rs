//! PD gain pairs of the designed error dynamics ë = −K_p e − K_v ė ((20) and (21)).

use nalgebra::{Matrix3, Matrix6};

/// Proportional and derivative gain matrices (full 3 × 3: Remark 2 allows non-diagonal gains).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PdGains {
    /// K_p.
    pub kp: Matrix3<f64>,
    /// K_v.
    pub kv: Matrix3<f64>,
}

impl PdGains {
    /// Diagonal gains.
    pub fn diagonal(kp: [f64; 3], kv: [f64; 3]) -> Self {
        Self {
            kp: Matrix3::from_diagonal(&kp.into()),
            kv: Matrix3::from_diagonal(&kv.into()),
        }
    }

    /// Closed-loop matrix of (25): d/dt [e; ė] = [[0, I], [−K_p, −K_v]] [e; ė].
    pub fn closed_loop(&self) -> Matrix6<f64> {
        let mut a = Matrix6::zeros();
        a.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&Matrix3::identity());
        a.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-self.kp));
        a.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-self.kv));
        a
    }

    /// Largest real part of the closed-loop poles (negative when the loop is stable).
    pub fn spectral_abscissa(&self) -> f64 {
        self.closed_loop()
            .complex_eigenvalues()
            .iter()
            .map(|l| l.re)
            .fold(f64::NEG_INFINITY, f64::max)
    }
}
