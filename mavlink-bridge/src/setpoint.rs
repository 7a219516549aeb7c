//! Our samples in MAVLink's terms and back: the outer loop's [`AttitudeSetpoint`] as an
//! attitude target (SET_ATTITUDE_TARGET: quaternion NED→FRD, FRD body rates, normalised
//! thrust), and the autopilot's pose (ATTITUDE_QUATERNION + LOCAL_POSITION_NED) as our
//! [`StateEstimate`]. Plain numbers in, plain numbers out: the message structs are the bridge
//! process's business.

use crate::frames::{attitude_enu_flu_to_ned_frd, attitude_ned_frd_to_enu_flu, frd_flu, ned_enu};
use nalgebra::{UnitQuaternion, Vector3};
use protocol::{AttitudeSetpoint, Header, StageId, StateEstimate};
use vehicle::kinematics::{euler_of, euler_rate_matrix, quaternion_array};

/// How our thrust (N) maps to the autopilot's normalised thrust: linear through the hover
/// point (PX4's MPC_THR_HOVER, ArduPilot's MOT_THST_HOVER), clamped to [0, 1].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThrustMap {
    /// Hover thrust m g, N.
    pub hover_n: f64,
    /// Normalised thrust that hovers, in (0, 1).
    pub hover_normalised: f64,
}

impl ThrustMap {
    /// u (N) → normalised thrust.
    pub fn normalise(&self, u: f64) -> f64 {
        (u / self.hover_n * self.hover_normalised).clamp(0.0, 1.0)
    }
}

/// An attitude target in MAVLink's frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttitudeTarget {
    /// Attitude body FRD → world NED (w, x, y, z).
    pub q: [f32; 4],
    /// Body rates about FRD (roll, pitch, yaw), rad/s: the feed-forward of ξ̇_d.
    pub body_rates: [f32; 3],
    /// Normalised collective thrust, [0, 1].
    pub thrust: f32,
}

/// The attitude target of setpoint `sp`.
pub fn attitude_target(sp: &AttitudeSetpoint, thrust: &ThrustMap) -> AttitudeTarget {
    let [psi, theta, phi] = sp.xi_d;
    let q_enu = UnitQuaternion::from_euler_angles(phi, theta, psi);
    let q = attitude_enu_flu_to_ned_frd(&q_enu);
    let xi = Vector3::from(sp.xi_d);
    let omega_flu = euler_rate_matrix(&xi) * Vector3::from(sp.xi_d_dot);
    let w = frd_flu(&omega_flu);
    AttitudeTarget {
        q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        body_rates: [w.x as f32, w.y as f32, w.z as f32],
        thrust: thrust.normalise(sp.thrust) as f32,
    }
}

/// The autopilot's pose, as MAVLink reports it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseNed {
    /// LOCAL_POSITION_NED x, y, z, m.
    pub position: [f64; 3],
    /// LOCAL_POSITION_NED vx, vy, vz, m/s.
    pub velocity: [f64; 3],
    /// ATTITUDE_QUATERNION q1..q4 (w, x, y, z), body FRD → world NED.
    pub q: [f64; 4],
    /// ATTITUDE_QUATERNION rollspeed, pitchspeed, yawspeed, rad/s (FRD).
    pub body_rates: [f64; 3],
}

/// Our estimate of cycle `cycle` at flight time `t` from the autopilot's pose; `near` is the
/// previous Euler angles (unwrapping).
pub fn state_estimate(pose: &PoseNed, cycle: u64, t: f64, near: &Vector3<f64>) -> StateEstimate {
    let q = attitude_ned_frd_to_enu_flu(&vehicle::kinematics::quaternion(&pose.q));
    let xi = euler_of(&q.to_rotation_matrix().into_inner(), near);
    let omega = frd_flu(&Vector3::from(pose.body_rates));
    let xi_dot = euler_rate_matrix(&xi)
        .lu()
        .solve(&omega)
        .unwrap_or_else(Vector3::zeros);
    StateEstimate {
        header: Header {
            cycle,
            t,
            stage: StageId::Estimator.wire(),
            ..Default::default()
        },
        position: ned_enu(&Vector3::from(pose.position)).into(),
        velocity: ned_enu(&Vector3::from(pose.velocity)).into(),
        euler: xi.into(),
        euler_rates: xi_dot.into(),
        quaternion: quaternion_array(&q),
        ..Default::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MAP: ThrustMap = ThrustMap {
        hover_n: 2.335 * 9.81,
        hover_normalised: 0.5,
    };

    #[test]
    fn a_setpoint_and_the_pose_it_asks_for_agree() {
        // the target the outer loop asks for, read back as the autopilot would report it
        let sp = AttitudeSetpoint {
            xi_d: [0.4, 0.1, -0.2],
            xi_d_dot: [0.05, -0.3, 0.2],
            thrust: 1.2 * MAP.hover_n,
            ..Default::default()
        };
        let target = attitude_target(&sp, &MAP);
        let pose = PoseNed {
            position: [1.0, 2.0, -3.0],
            velocity: [0.1, 0.2, -0.3],
            q: target.q.map(f64::from),
            body_rates: target.body_rates.map(f64::from),
        };
        let e = state_estimate(&pose, 7, 0.007, &Vector3::zeros());
        for i in 0..3 {
            assert!((e.euler[i] - sp.xi_d[i]).abs() < 1e-6, "{:?}", e.euler);
            assert!(
                (e.euler_rates[i] - sp.xi_d_dot[i]).abs() < 1e-6,
                "{:?}",
                e.euler_rates
            );
        }
        assert_eq!(e.position, [2.0, 1.0, 3.0]);
        assert_eq!(e.velocity, [0.2, 0.1, 0.3]);
        assert!((target.thrust - 0.6).abs() < 1e-6);
    }

    #[test]
    fn thrust_is_linear_through_hover_and_clamped() {
        assert_eq!(MAP.normalise(MAP.hover_n), 0.5);
        assert_eq!(MAP.normalise(-1.0), 0.0);
        assert_eq!(MAP.normalise(10.0 * MAP.hover_n), 1.0);
    }
}
