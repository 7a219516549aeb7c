//! Frames. MAVLink: world NED (x north, y east, z down), body FRD (x forward, y right, z
//! down). Ours (the paper's, z up): world ENU (x east, y north, z up) and body FLU (x forward,
//! y left, z up) — the ROS REP 103 convention, so a vehicle facing north has ψ = π/2.
//! Both maps are rotations (det +1) and their own inverses.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// World NED → ENU (and back: the map is its own inverse): (x, y, z) → (y, x, −z).
pub fn ned_enu(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.y, v.x, -v.z)
}

/// Body FRD → FLU (and back): (x, y, z) → (x, −y, −z).
pub fn frd_flu(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, -v.y, -v.z)
}

/// The rotation of [`ned_enu`].
fn r_ned_enu() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 1.0, 0.0, //
        1.0, 0.0, 0.0, //
        0.0, 0.0, -1.0,
    ))
}

/// The rotation of [`frd_flu`].
fn r_frd_flu() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)))
}

/// An attitude body FRD → world NED (MAVLink's `q`) as body FLU → world ENU (ours), and back:
/// R_enu_flu = R_enu_ned · R_ned_frd · R_frd_flu (the outer maps are their own inverses).
pub fn attitude_ned_frd_to_enu_flu(q: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let r = r_ned_enu() * q.to_rotation_matrix() * r_frd_flu();
    UnitQuaternion::from_rotation_matrix(&r)
}

/// The inverse of [`attitude_ned_frd_to_enu_flu`] (the same expression).
pub fn attitude_enu_flu_to_ned_frd(q: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    attitude_ned_frd_to_enu_flu(q)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;
    use vehicle::kinematics::euler_of;

    fn close(a: &Vector3<f64>, b: &Vector3<f64>) -> bool {
        (a - b).norm() < 1e-12
    }

    #[test]
    fn the_maps_are_rotations_and_their_own_inverses() {
        for r in [r_ned_enu(), r_frd_flu()] {
            assert!((r.matrix().determinant() - 1.0).abs() < 1e-15);
        }
        let v = Vector3::new(1.5, -2.0, 0.25);
        assert_eq!(ned_enu(&ned_enu(&v)), v);
        assert_eq!(frd_flu(&frd_flu(&v)), v);
        // 10 m above the origin: z down −10 is z up +10; north is our y
        assert_eq!(
            ned_enu(&Vector3::new(3.0, 4.0, -10.0)),
            Vector3::new(4.0, 3.0, 10.0)
        );
    }

    #[test]
    fn attitudes_round_trip_and_map_vectors_consistently() {
        for (r, p, y) in [
            (0.1, -0.2, 0.3),
            (0.0, 0.0, 0.0),
            (-1.0, 0.7, 3.0),
            (2.5, -1.2, -2.0),
        ] {
            let q_ned = UnitQuaternion::from_euler_angles(r, p, y);
            let q_enu = attitude_ned_frd_to_enu_flu(&q_ned);
            assert!(attitude_enu_flu_to_ned_frd(&q_enu).angle_to(&q_ned) < 1e-12);
            // a body vector maps to the same physical world vector in both conventions
            let b_frd = Vector3::new(0.3, -0.4, 1.2);
            let w_ned = q_ned * b_frd;
            assert!(close(&ned_enu(&w_ned), &(q_enu * frd_flu(&b_frd))));
        }
    }

    #[test]
    fn level_facing_north_is_our_yaw_of_a_quarter_turn() {
        let q = attitude_ned_frd_to_enu_flu(&UnitQuaternion::identity());
        let xi = euler_of(&q.to_rotation_matrix().into_inner(), &Vector3::zeros());
        assert!(close(&xi, &Vector3::new(FRAC_PI_2, 0.0, 0.0)), "{xi}");
        // nose up (NED pitch +) is nose up here too (our θ about body y = left: negative)
        let up = UnitQuaternion::from_euler_angles(0.0, 0.2, 0.0);
        let q = attitude_ned_frd_to_enu_flu(&up);
        let nose = q * Vector3::x();
        assert!(nose.z > 0.19, "{nose}");
    }
}
