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

/// An attitude target in MAVLink's frames. No body rates: PX4 would fly them as a competing
/// rate setpoint, not as feed-forward (see `messages::IGNORE_BODY_RATES`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttitudeTarget {
    /// Attitude body FRD → world NED (w, x, y, z).
    pub q: [f32; 4],
    /// Normalised collective thrust, [0, 1].
    pub thrust: f32,
}

/// The attitude target of setpoint `sp`.
pub fn attitude_target(sp: &AttitudeSetpoint, thrust: &ThrustMap) -> AttitudeTarget {
    attitude_target_led(sp, thrust, &AttitudeLead::default())
}

/// How far ahead of ξ_d the attitude target is put, per body axis, s: the inverse of the
/// autopilot's attitude gains. PX4's multicopter attitude controller is a proportional law,
/// ω_sp = K ⊙ e(q_sp, q) (MC_ROLL_P, MC_PITCH_P, MC_YAW_P), followed by a fast rate loop. A
/// target ahead of the desired attitude by δ = K⁻¹ ⊙ ω_d (body frame) makes it command
/// ω_sp = ω_d exactly while the vehicle is on the desired attitude: the body-rate feed-forward
/// ω_d = W_n ξ̇_d of our exact law, in the one form PX4 applies. Without it, the attitude
/// trails ξ_d by about 1/K (0.15 s at PX4's default 6.5), which the position loop then sees.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AttitudeLead {
    /// 1/K per FRD body axis (roll, pitch, yaw), s; zero: no lead.
    pub seconds: [f64; 3],
}

impl AttitudeLead {
    /// The lead for PX4's attitude gains (MC_ROLL_P, MC_PITCH_P, MC_YAW_P), 1/s.
    pub fn from_gains(roll: f64, pitch: f64, yaw: f64) -> Self {
        let inv = |k: f64| if k > 0.0 { 1.0 / k } else { 0.0 };
        Self {
            seconds: [inv(roll), inv(pitch), inv(yaw)],
        }
    }
}

/// The attitude target of setpoint `sp`, put ahead of ξ_d by `lead` (see [`AttitudeLead`]).
pub fn attitude_target_led(
    sp: &AttitudeSetpoint,
    thrust: &ThrustMap,
    lead: &AttitudeLead,
) -> AttitudeTarget {
    let [psi, theta, phi] = sp.xi_d;
    let q_enu = UnitQuaternion::from_euler_angles(phi, theta, psi);
    let mut q = attitude_enu_flu_to_ned_frd(&q_enu);
    if lead.seconds.iter().any(|&s| s != 0.0) {
        let xi = Vector3::from(sp.xi_d);
        let omega = frd_flu(&(euler_rate_matrix(&xi) * Vector3::from(sp.xi_d_dot)));
        let delta = omega.component_mul(&Vector3::from(lead.seconds));
        // a body-frame rotation composes on the right
        q *= UnitQuaternion::from_scaled_axis(delta);
    }
    AttitudeTarget {
        q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        thrust: thrust.normalise(sp.thrust) as f32,
    }
}

/// A position target for the autopilot's own position controller, local NED.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PositionTarget {
    /// Position, m.
    pub position: [f64; 3],
    /// Velocity feed-forward, m/s.
    pub velocity: [f64; 3],
    /// Acceleration feed-forward, m/s².
    pub acceleration: [f64; 3],
    /// Yaw, rad (from north, clockwise).
    pub yaw: f64,
}

/// The position target of our reference: η_d, η̇_d, η̈_d (world ENU) and ψ_d (from east,
/// counter-clockwise) in MAVLink's local NED.
pub fn position_target(pos: &[Vector3<f64>; 3], psi: f64) -> PositionTarget {
    PositionTarget {
        position: ned_enu(&pos[0]).into(),
        velocity: ned_enu(&pos[1]).into(),
        acceleration: ned_enu(&pos[2]).into(),
        yaw: yaw_enu_ned(psi),
    }
}

/// WGS-84 equatorial radius, m (the local tangent plane's scale; over a flight's few hundred
/// metres the flat-earth error is far below a centimetre).
pub const EARTH_RADIUS_M: f64 = 6_378_137.0;

/// A geodetic point (lat, lon in degrees, altitude in m) in the local NED tangent plane at
/// `origin`, m.
pub fn ned_of_geodetic(origin: [f64; 3], point: [f64; 3]) -> [f64; 3] {
    let (lat0, lon0) = (origin[0].to_radians(), origin[1].to_radians());
    let (lat, lon) = (point[0].to_radians(), point[1].to_radians());
    [
        (lat - lat0) * EARTH_RADIUS_M,
        (lon - lon0) * EARTH_RADIUS_M * lat0.cos(),
        origin[2] - point[2],
    ]
}

/// A heading from east counter-clockwise (ENU ψ) as one from north clockwise (NED yaw), and
/// back (the map is its own inverse), wrapped to (−π, π].
pub fn yaw_enu_ned(psi: f64) -> f64 {
    let y = std::f64::consts::FRAC_PI_2 - psi;
    y.sin().atan2(y.cos())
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
    /// The vehicle's clock when the attitude was measured, ms since its boot.
    pub attitude_time_boot_ms: u32,
    /// The vehicle's clock when the position was estimated, ms since its boot.
    pub position_time_boot_ms: u32,
}

impl PoseNed {
    /// The pose brought forward at constant velocity and body rates, the position by
    /// `dt_position` and the attitude by `dt_attitude` seconds: how a pose that old is brought
    /// to now.
    pub fn predicted(&self, dt_position: f64, dt_attitude: f64) -> Self {
        let mut p = *self;
        for i in 0..3 {
            p.position[i] += self.velocity[i] * dt_position;
        }
        let q = vehicle::kinematics::quaternion(&self.q);
        let dq = UnitQuaternion::from_scaled_axis(Vector3::from(self.body_rates) * dt_attitude);
        // body rates: the rotation composes on the body side
        p.q = vehicle::kinematics::quaternion_array(&(q * dq));
        p
    }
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
        // the body rates ξ̇_d means, as the autopilot would report them flying it
        let xi = Vector3::from(sp.xi_d);
        let w = frd_flu(&(euler_rate_matrix(&xi) * Vector3::from(sp.xi_d_dot)));
        let pose = PoseNed {
            position: [1.0, 2.0, -3.0],
            velocity: [0.1, 0.2, -0.3],
            q: target.q.map(f64::from),
            body_rates: w.into(),
            attitude_time_boot_ms: 0,
            position_time_boot_ms: 0,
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
    fn a_position_target_is_our_reference_in_ned() {
        let pos = [
            Vector3::new(1.0, 2.0, 3.0),
            Vector3::new(0.1, 0.2, 0.3),
            Vector3::new(-1.0, 0.5, 2.0),
        ];
        // facing north (ψ = π/2) is NED yaw 0; facing east (ψ = 0) is NED yaw π/2
        let t = position_target(&pos, std::f64::consts::FRAC_PI_2);
        assert_eq!(t.position, [2.0, 1.0, -3.0]);
        assert_eq!(t.velocity, [0.2, 0.1, -0.3]);
        assert_eq!(t.acceleration, [0.5, -1.0, -2.0]);
        assert!(t.yaw.abs() < 1e-15);
        assert!((yaw_enu_ned(0.0) - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
        assert!((yaw_enu_ned(yaw_enu_ned(2.5)) - 2.5).abs() < 1e-12);
    }

    #[test]
    fn a_pose_predicted_forward_moves_with_its_velocity_and_rates() {
        let pose = PoseNed {
            position: [1.0, 0.0, -2.0],
            velocity: [2.0, -1.0, 0.5],
            q: [1.0, 0.0, 0.0, 0.0],
            body_rates: [0.0, 0.0, 1.0],
            attitude_time_boot_ms: 0,
            position_time_boot_ms: 0,
        };
        let p = pose.predicted(0.1, 0.1);
        assert!((p.position[0] - 1.2).abs() < 1e-12 && (p.position[2] + 1.95).abs() < 1e-12);
        // 0.1 rad of yaw about body z
        let q = vehicle::kinematics::quaternion(&p.q);
        assert!((q.angle() - 0.1).abs() < 1e-12 && (q.axis().unwrap().z - 1.0).abs() < 1e-12);
    }

    #[test]
    fn the_lead_makes_a_proportional_attitude_law_command_the_desired_rate() {
        // PX4's law ω_sp = K ⊙ rotation vector of q⁻¹ q_sp, evaluated on the desired attitude
        let sp = AttitudeSetpoint {
            xi_d: [1.2, 0.15, -0.1],
            xi_d_dot: [0.3, -0.4, 0.8],
            thrust: MAP.hover_n,
            ..Default::default()
        };
        let k = [6.5, 6.5, 2.8];
        let lead = AttitudeLead::from_gains(k[0], k[1], k[2]);
        let q = |t: &AttitudeTarget| vehicle::kinematics::quaternion(&t.q.map(f64::from));
        let on = q(&attitude_target(&sp, &MAP));
        let led = q(&attitude_target_led(&sp, &MAP, &lead));
        let e = (on.inverse() * led).scaled_axis();
        let omega_sp = Vector3::new(k[0] * e.x, k[1] * e.y, k[2] * e.z);
        let xi = Vector3::from(sp.xi_d);
        let omega_d = frd_flu(&(euler_rate_matrix(&xi) * Vector3::from(sp.xi_d_dot)));
        // f32 on the wire
        assert!(
            (omega_sp - omega_d).norm() < 1e-5 * (1.0 + omega_d.norm()),
            "{omega_sp} vs {omega_d}"
        );
        // no lead: the plain target
        assert_eq!(
            attitude_target_led(&sp, &MAP, &AttitudeLead::default()),
            attitude_target(&sp, &MAP)
        );
    }

    #[test]
    fn a_geodetic_offset_is_its_ned_distance() {
        // 1e-5 degrees of latitude is 1.113 m north anywhere; of longitude, cos(lat) of that
        let o = [47.3977, 8.5456, 489.4];
        let p = ned_of_geodetic(o, [47.3977 + 1e-5, 8.5456 + 1e-5, 491.4]);
        let m = 1e-5f64.to_radians() * EARTH_RADIUS_M;
        assert!((p[0] - m).abs() < 1e-9 && (p[1] - m * 47.3977f64.to_radians().cos()).abs() < 1e-9);
        assert_eq!(p[2], -2.0, "2 m up is 2 m less down");
    }

    #[test]
    fn thrust_is_linear_through_hover_and_clamped() {
        assert_eq!(MAP.normalise(MAP.hover_n), 0.5);
        assert_eq!(MAP.normalise(-1.0), 0.0);
        assert_eq!(MAP.normalise(10.0 * MAP.hover_n), 1.0);
    }
}
