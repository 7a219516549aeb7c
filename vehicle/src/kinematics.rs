//! Attitude kinematics of the paper: R (8), W_n and J (4), and the Coriolis matrix C of (10)
//! derived from J by Christoffel symbols (the printed (48) is misprinted; see NOTES.md).
//!
//! ξ = (ψ, θ, φ) throughout; (47)–(48) in the paper are written in (φ, θ, ψ) order.

use crate::jet::Real;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// R(ξ) of (8) as rows, generic so the outer loop can evaluate it on jets.
pub fn rotation_rows<T: Real>(xi: [T; 3]) -> [[T; 3]; 3] {
    let [psi, theta, phi] = xi;
    let (sps, cps) = (psi.sin(), psi.cos());
    let (sth, cth) = (theta.sin(), theta.cos());
    let (sph, cph) = (phi.sin(), phi.cos());
    [
        [
            cth * cps,
            sph * sth * cps - sps * cph,
            sps * sph + sth * cph * cps,
        ],
        [
            sps * cth,
            sph * sth * sps + cph * cps,
            sth * sps * cph - sph * cps,
        ],
        [-sth, sph * cth, cph * cth],
    ]
}

/// R(ξ) of (8): body to world, Z-Y-X Euler angles ξ = (ψ, θ, φ).
pub fn rotation(xi: &Vector3<f64>) -> Matrix3<f64> {
    let r = rotation_rows([xi[0], xi[1], xi[2]]);
    Matrix3::from_fn(|i, j| r[i][j])
}

/// b₃(ξ), the third column of R (8): the thrust direction in the world frame.
pub fn thrust_axis<T: Real>(xi: [T; 3]) -> [T; 3] {
    let r = rotation_rows(xi);
    [r[0][2], r[1][2], r[2][2]]
}

/// Rᵀ v and R v on generic scalars.
pub fn mat_vec<T: Real>(m: &[[T; 3]; 3], v: [T; 3], transpose: bool) -> [T; 3] {
    let at = |i: usize, j: usize| if transpose { m[j][i] } else { m[i][j] };
    [0, 1, 2].map(|i| at(i, 0) * v[0] + at(i, 1) * v[1] + at(i, 2) * v[2])
}

/// The unit quaternion of a wire sample's `[w, x, y, z]` (normalised).
pub fn quaternion(q: &[f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
}

/// The `[w, x, y, z]` of a unit quaternion, as samples carry it.
pub fn quaternion_array(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

/// ZYX Euler angles (ψ, θ, φ) of R, with ψ and φ taken nearest to `near` (unwrapped: continuous
/// in time when `near` is the previous value).
pub fn euler_of(r: &Matrix3<f64>, near: &Vector3<f64>) -> Vector3<f64> {
    let theta = (-r[(2, 0)]).atan2(r[(2, 1)].hypot(r[(2, 2)]));
    let phi = r[(2, 1)].atan2(r[(2, 2)]);
    let psi = r[(1, 0)].atan2(r[(0, 0)]);
    let unwrap =
        |a: f64, n: f64| a + ((n - a) / std::f64::consts::TAU).round() * std::f64::consts::TAU;
    Vector3::new(unwrap(psi, near[0]), theta, unwrap(phi, near[2]))
}

/// W_n(ξ) of (4) as rows, generic: on jets (ξ, ξ̇, ξ̈) it gives W_n, Ẇ_n and Ẅ_n exactly,
/// which the motor-level inner loop needs to carry the attitude error one derivative further.
pub fn euler_rate_rows<T: Real>(xi: [T; 3]) -> [[T; 3]; 3] {
    let (sth, cth) = (xi[1].sin(), xi[1].cos());
    let (sph, cph) = (xi[2].sin(), xi[2].cos());
    let (zero, one) = (T::constant(0.0), T::constant(1.0));
    [
        [-sth, zero, one],
        [sph * cth, cph, zero],
        [cph * cth, -sph, zero],
    ]
}

/// W_n(ξ) of (4): body angular velocity ω = W_n ξ̇.
pub fn euler_rate_matrix(xi: &Vector3<f64>) -> Matrix3<f64> {
    let (sth, cth) = xi[1].sin_cos();
    let (sph, cph) = xi[2].sin_cos();
    Matrix3::new(-sth, 0.0, 1.0, sph * cth, cph, 0.0, cph * cth, -sph, 0.0)
}

/// ∂W_n/∂ξ_i for i = ψ, θ, φ (W_n does not depend on ψ).
pub fn euler_rate_matrix_partials(xi: &Vector3<f64>) -> [Matrix3<f64>; 3] {
    let (sth, cth) = xi[1].sin_cos();
    let (sph, cph) = xi[2].sin_cos();
    let d_theta = Matrix3::new(-cth, 0.0, 0.0, -sph * sth, 0.0, 0.0, -cph * sth, 0.0, 0.0);
    let d_phi = Matrix3::new(0.0, 0.0, 0.0, cph * cth, -sph, 0.0, -sph * cth, -cph, 0.0);
    [Matrix3::zeros(), d_theta, d_phi]
}

/// J(ξ) = W_nᵀ 𝓘 W_n of (4) (equal to (47) after reordering).
pub fn inertia_matrix(inertia: &[f64; 3], xi: &Vector3<f64>) -> Matrix3<f64> {
    let w = euler_rate_matrix(xi);
    w.transpose() * Matrix3::from_diagonal(&Vector3::from(*inertia)) * w
}

/// ∂J/∂ξ_i.
fn inertia_partials(inertia: &[f64; 3], xi: &Vector3<f64>) -> [Matrix3<f64>; 3] {
    let i = Matrix3::from_diagonal(&Vector3::from(*inertia));
    let w = euler_rate_matrix(xi);
    euler_rate_matrix_partials(xi).map(|dw| {
        let a = dw.transpose() * i * w;
        a + a.transpose()
    })
}

/// J̇ = Σ_i ∂J/∂ξ_i ξ̇_i.
pub fn inertia_matrix_dot(
    inertia: &[f64; 3],
    xi: &Vector3<f64>,
    xi_dot: &Vector3<f64>,
) -> Matrix3<f64> {
    let dj = inertia_partials(inertia, xi);
    dj[0] * xi_dot[0] + dj[1] * xi_dot[1] + dj[2] * xi_dot[2]
}

/// Coriolis matrix C(ξ, ξ̇) of (10) by Christoffel symbols of the first kind:
/// C_kj = Σ_i ½ (∂J_kj/∂ξ_i + ∂J_ki/∂ξ_j − ∂J_ij/∂ξ_k) ξ̇_i,
/// so that J ξ̈ + C ξ̇ is the Euler–Lagrange rotational dynamics of (5)–(6) and J̇ − 2C is skew.
pub fn coriolis_matrix(
    inertia: &[f64; 3],
    xi: &Vector3<f64>,
    xi_dot: &Vector3<f64>,
) -> Matrix3<f64> {
    let dj = inertia_partials(inertia, xi);
    Matrix3::from_fn(|k, j| {
        (0..3)
            .map(|i| 0.5 * (dj[i][(k, j)] + dj[j][(k, i)] - dj[k][(i, j)]) * xi_dot[i])
            .sum()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::M100_INERTIA;

    fn samples() -> Vec<(Vector3<f64>, Vector3<f64>)> {
        // deterministic pseudo-random states, incl. large angles
        let mut s = 0x2545F4914F6CDD1Du64;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        (0..200)
            .map(|_| {
                (
                    Vector3::new(3.0 * next(), 1.4 * next(), 3.0 * next()),
                    Vector3::new(5.0 * next(), 5.0 * next(), 5.0 * next()),
                )
            })
            .collect()
    }

    #[test]
    fn rotation_is_orthonormal_and_b3_is_its_third_column() {
        for (xi, _) in samples() {
            let r = rotation(&xi);
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-14);
            assert!((r.determinant() - 1.0).abs() < 1e-14);
            let b3 = thrust_axis([xi[0], xi[1], xi[2]]);
            assert!((Vector3::from(b3) - r.column(2)).norm() < 1e-15);
        }
    }

    #[test]
    fn w_n_maps_euler_rates_to_body_rates() {
        // R^T Ṙ = [ω]×, with Ṙ by central differences along ξ + t ξ̇.
        for (xi, xi_dot) in samples() {
            let h = 1e-6;
            let r_dot = (rotation(&(xi + xi_dot * h)) - rotation(&(xi - xi_dot * h))) / (2.0 * h);
            let skew = rotation(&xi).transpose() * r_dot;
            let omega = Vector3::new(skew[(2, 1)], skew[(0, 2)], skew[(1, 0)]);
            assert!((omega - euler_rate_matrix(&xi) * xi_dot).norm() < 1e-7 * (1.0 + omega.norm()));
        }
    }

    #[test]
    fn w_n_on_jets_gives_its_first_and_second_time_derivatives() {
        // along ξ(t) = ξ + ξ̇ t + a t²/2: W_n on jets against central differences of W_n(ξ(t))
        for (k, (xi, xi_dot)) in samples().into_iter().enumerate() {
            let a = Vector3::new(1.0, -2.0, 0.5) * (k as f64 * 0.37).sin();
            let path = |t: f64| xi + xi_dot * t + a * (t * t / 2.0);
            let jets = crate::jet::jet3(xi.into(), xi_dot.into(), a.into());
            let w = euler_rate_rows(jets);
            let h = 1e-4;
            let (wp, w0, wm) = (
                euler_rate_matrix(&path(h)),
                euler_rate_matrix(&xi),
                euler_rate_matrix(&path(-h)),
            );
            let scale = 1.0 + xi_dot.norm_squared() + a.norm();
            for i in 0..3 {
                for j in 0..3 {
                    assert_eq!(w[i][j].v, w0[(i, j)]);
                    let d = (wp[(i, j)] - wm[(i, j)]) / (2.0 * h);
                    let dd = (wp[(i, j)] - 2.0 * w0[(i, j)] + wm[(i, j)]) / (h * h);
                    assert!((w[i][j].d - d).abs() < 1e-6 * scale, "Ẇ {i}{j}");
                    assert!((w[i][j].dd - dd).abs() < 1e-4 * scale, "Ẅ {i}{j}");
                }
            }
        }
    }

    #[test]
    fn inertia_matches_printed_47() {
        // (47) in (φ, θ, ψ) order, reordered to (ψ, θ, φ).
        let [ixx, iyy, izz] = M100_INERTIA;
        for (xi, _) in samples() {
            let (sth, cth) = xi[1].sin_cos();
            let (sph, cph) = xi[2].sin_cos();
            let mn1 = cth * cph * sph * (iyy - izz);
            let mn3 = ixx * sth * sth + iyy * cth * cth * sph * sph + izz * cth * cth * cph * cph;
            let printed_phi_theta_psi = Matrix3::new(
                ixx,
                0.0,
                -ixx * sth,
                0.0,
                iyy * cph * cph + izz * sph * sph,
                mn1,
                -ixx * sth,
                mn1,
                mn3,
            );
            let p = Matrix3::new(0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0);
            let printed = p * printed_phi_theta_psi * p;
            assert!((inertia_matrix(&M100_INERTIA, &xi) - printed).norm() < 1e-15);
        }
    }

    #[test]
    fn j_dot_minus_two_c_is_skew_symmetric() {
        for (xi, xi_dot) in samples() {
            let n = inertia_matrix_dot(&M100_INERTIA, &xi, &xi_dot)
                - 2.0 * coriolis_matrix(&M100_INERTIA, &xi, &xi_dot);
            assert!((n + n.transpose()).norm() < 1e-15, "{n}");
        }
    }

    #[test]
    fn j_dot_matches_finite_differences() {
        for (xi, xi_dot) in samples() {
            let h = 1e-6;
            let fd = (inertia_matrix(&M100_INERTIA, &(xi + xi_dot * h))
                - inertia_matrix(&M100_INERTIA, &(xi - xi_dot * h)))
                / (2.0 * h);
            assert!((fd - inertia_matrix_dot(&M100_INERTIA, &xi, &xi_dot)).norm() < 1e-9);
        }
    }
}
