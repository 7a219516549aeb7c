//! PD gain pairs of the designed error dynamics ë = −K_p e − K_v ė ((20) and (21)).

use nalgebra::{Complex, Matrix3, Matrix6};

/// Iteration cap of the Schur decomposition (nalgebra's default has none and can spin forever).
const SCHUR_MAX_ITERATIONS: usize = 100_000;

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

    /// True when K_p and K_v are both diagonal (decoupled axes).
    pub fn is_diagonal(&self) -> bool {
        (0..3).all(|i| (0..3).all(|j| i == j || (self.kp[(i, j)] == 0.0 && self.kv[(i, j)] == 0.0)))
    }

    /// Closed-loop poles of (25): per axis the roots of s² + k_v s + k_p for diagonal gains
    /// (exact), else the eigenvalues of the closed-loop matrix. `None` if they cannot be
    /// computed (non-finite gains, or no convergence of the Schur iteration).
    pub fn poles(&self) -> Option<Vec<Complex<f64>>> {
        if !self.kp.iter().chain(self.kv.iter()).all(|x| x.is_finite()) {
            return None;
        }
        if self.is_diagonal() {
            let mut p = Vec::with_capacity(6);
            for i in 0..3 {
                let (kp, kv) = (self.kp[(i, i)], self.kv[(i, i)]);
                let disc = kv * kv - 4.0 * kp;
                if disc >= 0.0 {
                    // cancellation-free form of (−k_v ± √disc)/2
                    let q = -0.5 * (kv + kv.signum() * disc.sqrt());
                    let other = if q != 0.0 { kp / q } else { -kv };
                    p.push(Complex::new(q, 0.0));
                    p.push(Complex::new(other, 0.0));
                } else {
                    let im = 0.5 * (-disc).sqrt();
                    p.push(Complex::new(-0.5 * kv, im));
                    p.push(Complex::new(-0.5 * kv, -im));
                }
            }
            return Some(p);
        }
        nalgebra::Schur::try_new(self.closed_loop(), f64::EPSILON, SCHUR_MAX_ITERATIONS)
            .map(|s| s.complex_eigenvalues().iter().copied().collect())
    }

    /// Largest real part of the closed-loop poles (negative when the loop is stable; NaN when
    /// the poles cannot be computed).
    pub fn spectral_abscissa(&self) -> f64 {
        self.poles().map_or(f64::NAN, |p| {
            p.iter().map(|l| l.re).fold(f64::NEG_INFINITY, f64::max)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn diagonal_poles_are_the_roots_of_each_axis() {
        for (kp, kv) in [
            (20.0, 10.0),
            (80.0, 40.0),
            (15.0, 5.0),
            (1e8, 3.0),
            (4.0, 4.0),
        ] {
            let g = PdGains::diagonal([kp; 3], [kv; 3]);
            for p in g.poles().unwrap() {
                let r = p * p + p * kv + Complex::new(kp, 0.0);
                assert!(
                    r.norm() <= 1e-9 * (kp + kv * p.norm() + p.norm_sqr()),
                    "{kp} {kv}: {p}"
                );
            }
        }
    }

    #[test]
    fn full_gains_poles_match_the_characteristic_polynomial() {
        let g = PdGains {
            kp: Matrix3::new(20.0, 5.0, 0.0, -3.0, 15.0, 1.0, 0.0, 2.0, 30.0),
            kv: Matrix3::new(9.0, 0.0, 1.0, 0.0, 8.0, 0.0, 0.5, 0.0, 12.0),
        };
        let p = g.poles().unwrap();
        assert_eq!(p.len(), 6);
        for s in p {
            // det(s² I + K_v s + K_p) = 0
            let m = nalgebra::Matrix3::<Complex<f64>>::from_fn(|i, j| {
                let d = if i == j {
                    s * s
                } else {
                    Complex::new(0.0, 0.0)
                };
                d + s * g.kv[(i, j)] + Complex::new(g.kp[(i, j)], 0.0)
            });
            assert!(
                m.determinant().norm() < 1e-8 * (1.0 + s.norm().powi(6)),
                "{s}"
            );
        }
        assert!(
            PdGains::diagonal([f64::NAN; 3], [1.0; 3])
                .spectral_abscissa()
                .is_nan()
        );
    }
}
