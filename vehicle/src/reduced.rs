//! The paper's reduced plants: translational dynamics η̈ = f(ξ, u₁) of (12)/(28) and (39), and
//! the Lagrangian rotational dynamics (10). With the input change (11) the rotational part
//! becomes ξ̈ = τ̃.

use crate::jet::Real;
use crate::kinematics::{coriolis_matrix, inertia_matrix, mat_vec, rotation_rows, thrust_axis};
use nalgebra::Vector3;

/// Quadrotor (12)/(28): η̈ = (u/m) b₃(ξ) − g e₃, thrust u along body z.
pub fn quadrotor_accel<T: Real>(mass: f64, g: f64, xi: [T; 3], u: T) -> [T; 3] {
    let b3 = thrust_axis(xi);
    let k = u / T::constant(mass);
    [b3[0] * k, b3[1] * k, b3[2] * k - T::constant(g)]
}

/// Octorotor (39): m η̈ = R(ξ) (u_x, u_y, u_z) − m g e₃, body force U = (u_x, u_y, u_z).
pub fn octorotor_accel<T: Real>(mass: f64, g: f64, xi: [T; 3], force_body: [T; 3]) -> [T; 3] {
    let f = mat_vec(&rotation_rows(xi), force_body, false);
    let m = T::constant(mass);
    [f[0] / m, f[1] / m, f[2] / m - T::constant(g)]
}

/// Rotational dynamics (10): ξ̈ = J⁻¹ (τ − C(ξ, ξ̇) ξ̇) for generalised moments τ.
/// Returns `None` where J is singular (cos θ = 0).
pub fn lagrangian_euler_accel(
    inertia: &[f64; 3],
    xi: &Vector3<f64>,
    xi_dot: &Vector3<f64>,
    tau: &Vector3<f64>,
) -> Option<Vector3<f64>> {
    let j = inertia_matrix(inertia, xi);
    let c = coriolis_matrix(inertia, xi, xi_dot);
    j.lu().solve(&(tau - c * xi_dot))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::M100_INERTIA;

    #[test]
    fn torque_free_lagrangian_body_conserves_energy() {
        // RK4 on (10) with τ = 0: T = ½ ξ̇ᵀ J ξ̇ stays constant (to integration error).
        let mut xi = Vector3::new(0.1, 0.3, -0.2);
        let mut xd = Vector3::new(1.5, -2.0, 3.0);
        let energy = |xi: &Vector3<f64>, xd: &Vector3<f64>| {
            0.5 * xd.dot(&(inertia_matrix(&M100_INERTIA, xi) * xd))
        };
        let e0 = energy(&xi, &xd);
        let f = |xi: &Vector3<f64>, xd: &Vector3<f64>| {
            lagrangian_euler_accel(&M100_INERTIA, xi, xd, &Vector3::zeros()).unwrap()
        };
        let h = 1e-4;
        for _ in 0..10_000 {
            let (k1x, k1v) = (xd, f(&xi, &xd));
            let (k2x, k2v) = (
                xd + k1v * (h / 2.0),
                f(&(xi + k1x * (h / 2.0)), &(xd + k1v * (h / 2.0))),
            );
            let (k3x, k3v) = (
                xd + k2v * (h / 2.0),
                f(&(xi + k2x * (h / 2.0)), &(xd + k2v * (h / 2.0))),
            );
            let (k4x, k4v) = (xd + k3v * h, f(&(xi + k3x * h), &(xd + k3v * h)));
            xi += (k1x + 2.0 * k2x + 2.0 * k3x + k4x) * (h / 6.0);
            xd += (k1v + 2.0 * k2v + 2.0 * k3v + k4v) * (h / 6.0);
        }
        let e1 = energy(&xi, &xd);
        assert!(((e1 - e0) / e0).abs() < 1e-9, "{e0} -> {e1}");
    }
}
