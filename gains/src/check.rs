//! Independent checks of a loop's gains, needing no solver: the closed-loop poles, the
//! eigenvalues of Theorem 1's LMIs at a given X, the H∞ norm by frequency sweep, and the input
//! bound certified by an invariant ellipsoid.

use nalgebra::{Complex, Matrix3, Matrix3x6, Matrix6, Matrix6x3, SymmetricEigen};
use vehicle::PdGains;

/// K = [−K_p, −K_v] of (24).
pub fn feedback(g: &PdGains) -> Matrix3x6<f64> {
    let mut k = Matrix3x6::zeros();
    k.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-g.kp));
    k.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-g.kv));
    k
}

/// Closed-loop poles of (25), sorted by real part (rightmost first).
/// Empty when they cannot be computed (see [`PdGains::poles`]).
pub fn poles(g: &PdGains) -> Vec<Complex<f64>> {
    let mut p = g.poles().unwrap_or_default();
    p.sort_by(|a, b| b.re.total_cmp(&a.re).then(b.im.total_cmp(&a.im)));
    p
}

/// Eigenvalues of a symmetric matrix, ascending.
pub fn sym_eigs(m: &Matrix6<f64>) -> Vec<f64> {
    let sym = (m + m.transpose()) * 0.5;
    let mut e: Vec<f64> = SymmetricEigen::new(sym)
        .eigenvalues
        .iter()
        .copied()
        .collect();
    e.sort_by(f64::total_cmp);
    e
}

/// Theorem 1's third/fourth LMI at X: A X + B M + (*) with M = K X (23).
pub fn theorem1_lmi(g: &PdGains, x: &Matrix6<f64>) -> Matrix6<f64> {
    let a = g.closed_loop();
    a * x + x * a.transpose()
}

/// The result of checking a certificate X for gains.
#[derive(Clone, Debug, PartialEq)]
pub struct Verification {
    /// Eigenvalues of X, ascending (all > 0 for a certificate).
    pub x_eigs: Vec<f64>,
    /// Eigenvalues of A X + B M + (*), ascending (all < 0 for a certificate).
    pub lmi_eigs: Vec<f64>,
    /// X > 0 and the LMI < 0.
    pub certified: bool,
}

/// Checks whether X certifies the gains by Theorem 1.
pub fn verify(g: &PdGains, x: &Matrix6<f64>) -> Verification {
    let x_eigs = sym_eigs(x);
    let lmi_eigs = sym_eigs(&theorem1_lmi(g, x));
    let symmetric = (x - x.transpose()).norm() <= 1e-12 * (1.0 + x.norm());
    let certified = symmetric && x_eigs[0] > 0.0 && lmi_eigs[5] < 0.0;
    Verification {
        x_eigs,
        lmi_eigs,
        certified,
    }
}

/// H∞ norm from an acceleration disturbance (entering like u, B = [0; I]) to the error e
/// (C = [I, 0]): max over ω of σ_max(C (jω I − A_cl)⁻¹ B), by a log sweep refined around the
/// peak. Returns (γ, ω at the peak); infinite for an unstable loop.
pub fn hinf_norm(g: &PdGains) -> (f64, f64) {
    let a = g.closed_loop();
    let abscissa = g.spectral_abscissa();
    if abscissa.is_nan() || abscissa >= 0.0 {
        return (f64::INFINITY, 0.0);
    }
    let gain = |w: f64| -> f64 {
        let jw_minus_a = Matrix6::<Complex<f64>>::from_fn(|i, j| {
            let d = if i == j {
                Complex::new(0.0, w)
            } else {
                Complex::new(0.0, 0.0)
            };
            d - Complex::new(a[(i, j)], 0.0)
        });
        let b = Matrix6x3::<Complex<f64>>::from_fn(|i, j| {
            Complex::new(if i == j + 3 { 1.0 } else { 0.0 }, 0.0)
        });
        let x = jw_minus_a
            .lu()
            .solve(&b)
            .expect("jωI − A is invertible for a stable A");
        let gz: Matrix3<Complex<f64>> = x.fixed_rows::<3>(0).into();
        gz.singular_values().max()
    };
    let (lo, hi, n) = (-4.0f64, 5.0f64, 3000);
    let grid: Vec<f64> = (0..=n)
        .map(|i| 10f64.powf(lo + (hi - lo) * i as f64 / n as f64))
        .collect();
    let mut best = (gain(0.0), 0.0);
    let mut best_i = 0;
    for (i, &w) in grid.iter().enumerate() {
        let v = gain(w);
        if v > best.0 {
            best = (v, w);
            best_i = i;
        }
    }
    if best.1 > 0.0 {
        // golden-section search between the neighbours of the best grid point
        let (mut l, mut r) = (grid[best_i.saturating_sub(1)], grid[(best_i + 1).min(n)]);
        let phi = 0.5 * (5f64.sqrt() - 1.0);
        for _ in 0..80 {
            let (m1, m2) = (r - phi * (r - l), l + phi * (r - l));
            if gain(m1) > gain(m2) {
                r = m2;
            } else {
                l = m1;
            }
        }
        let w = 0.5 * (l + r);
        let v = gain(w);
        if v > best.0 {
            best = (v, w);
        }
    }
    best
}

/// Largest ‖u‖ = ‖K e‖ over the ellipsoid {eᵀ X⁻¹ e ≤ 1}: √λ_max(K X Kᵀ).
pub fn ellipsoid_input_bound(g: &PdGains, x: &Matrix6<f64>) -> f64 {
    let k = feedback(g);
    let kxk: Matrix3<f64> = k * x * k.transpose();
    SymmetricEigen::new((kxk + kxk.transpose()) * 0.5)
        .eigenvalues
        .max()
        .max(0.0)
        .sqrt()
}

/// Radius of the largest ball inside the ellipsoid {eᵀ X⁻¹ e ≤ 1}: √λ_min(X).
pub fn ellipsoid_inner_radius(x: &Matrix6<f64>) -> f64 {
    sym_eigs(x)[0].max(0.0).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's X₁ of (38) for K_pη = diag(20, 20, 30), K_vη = diag(10, 10, 28).
    #[allow(clippy::approx_constant)] // −0.4342 is the paper's printed entry, not log₁₀ e
    pub fn paper_x1_38() -> Matrix6<f64> {
        let (a, b, c) = (0.2639, -0.4342, 0.9186);
        let (d, e, f) = (0.4827, -0.4972, 0.5507);
        Matrix6::new(
            a, 0., 0., b, 0., 0., //
            0., a, 0., 0., b, 0., //
            0., 0., d, 0., 0., e, //
            b, 0., 0., c, 0., 0., //
            0., b, 0., 0., c, 0., //
            0., 0., e, 0., 0., f,
        )
    }

    #[test]
    fn second_order_hinf_norm_matches_closed_form() {
        // per axis G(s) = 1/(s² + kv s + kp); peak 1/(kv √(kp − kv²/4)) when kv² < 2 kp, else 1/kp
        for (kp, kv) in [(20.0, 2.0), (20.0, 10.0), (4.0, 1.0), (80.0, 40.0)] {
            let g = PdGains::diagonal([kp; 3], [kv; 3]);
            let truth: f64 = if kv * kv < 2.0 * kp {
                1.0 / (kv * (kp - kv * kv / 4.0).sqrt())
            } else {
                1.0 / kp
            };
            let (gamma, _) = hinf_norm(&g);
            assert!(
                (gamma - truth).abs() < 1e-9 * truth,
                "kp {kp} kv {kv}: {gamma} vs {truth}"
            );
        }
    }

    #[test]
    fn paper_x1_certifies_its_gains_and_not_others() {
        let g = PdGains::diagonal([20.0, 20.0, 30.0], [10.0, 10.0, 28.0]);
        let v = verify(&g, &paper_x1_38());
        assert!(v.certified, "{v:?}");
        // a destabilised loop cannot be certified by any X
        let bad = PdGains::diagonal([20.0, 20.0, 30.0], [10.0, -1.0, 28.0]);
        assert!(!verify(&bad, &paper_x1_38()).certified);
    }

    #[test]
    fn ellipsoid_bound_is_the_max_over_the_ellipsoid() {
        let g = PdGains::diagonal([20.0, 20.0, 30.0], [10.0, 10.0, 28.0]);
        let x = paper_x1_38();
        let bound = ellipsoid_input_bound(&g, &x);
        // sample the ellipsoid boundary e = X^{1/2} z, ‖z‖ = 1
        let se = SymmetricEigen::new(x);
        let sqrt_x = se.eigenvectors
            * Matrix6::from_diagonal(&se.eigenvalues.map(f64::sqrt))
            * se.eigenvectors.transpose();
        let mut s = 3u64;
        let mut max = 0.0f64;
        for _ in 0..20000 {
            let z = nalgebra::Vector6::from_fn(|_, _| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            })
            .normalize();
            max = max.max((feedback(&g) * sqrt_x * z).norm());
        }
        assert!(
            max <= bound * (1.0 + 1e-12) && max > 0.97 * bound,
            "{max} vs {bound}"
        );
    }
}
