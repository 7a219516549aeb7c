//! The MAVLink 2 messages of the bridge (common dialect, through the `mavlink` crate): what it
//! sends — HEARTBEAT, SET_ATTITUDE_TARGET or SET_POSITION_TARGET_LOCAL_NED, the offboard,
//! arming and message-interval COMMAND_LONGs, TIMESYNC, PARAM_REQUEST_READ, ODOMETRY (an
//! external pose for the autopilot's estimator) — and what it takes
//! from the vehicle — HEARTBEAT, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, ATTITUDE_TARGET,
//! TIMESYNC, PARAM_VALUE, COMMAND_ACK.

use crate::offboard::{Autopilot, VehicleStatus};
use crate::setpoint::{AttitudeTarget, PoseNed, PositionTarget};
use mavlink::MavHeader;
use mavlink::common::{
    ATTITUDE_QUATERNION_DATA, ATTITUDE_TARGET_DATA, AttitudeTargetTypemask, COMMAND_LONG_DATA,
    HEARTBEAT_DATA, HIL_STATE_QUATERNION_DATA, LOCAL_POSITION_NED_DATA, MavAutopilot, MavCmd,
    MavEstimatorType, MavFrame, MavMessage, MavModeFlag, MavResult, MavState, MavType,
    ODOMETRY_DATA, PARAM_REQUEST_READ_DATA, PositionTargetTypemask, SET_ATTITUDE_TARGET_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA, SIM_STATE_DATA, TIMESYNC_DATA,
};
use mavlink::peek_reader::PeekReader;
use mavlink::types::CharArray;

/// MAVLink version the heartbeat announces.
const MAVLINK_VERSION: u8 = 3;

/// The vehicle's system and component ids.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Target {
    /// System id (PX4 SITL: 1).
    pub system: u8,
    /// Component id (the autopilot: 1).
    pub component: u8,
}

/// Our HEARTBEAT: an onboard controller, not an autopilot.
pub fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: MAVLINK_VERSION,
    })
}

/// The body-rate fields of SET_ATTITUDE_TARGET, all ignored: PX4 reads a rate it is not told
/// to ignore as a rate setpoint of its own (`offboard_control_mode.body_rate`), which then
/// competes with its attitude controller instead of feeding it forward. Its multicopter
/// attitude controller takes no roll/pitch rate feed-forward from offboard, so none is sent.
pub const IGNORE_BODY_RATES: AttitudeTargetTypemask =
    AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
        .union(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
        .union(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE);

/// SET_ATTITUDE_TARGET of `t`: attitude and thrust, the body rates ignored
/// ([`IGNORE_BODY_RATES`]).
pub fn set_attitude_target(t: &AttitudeTarget, to: Target, time_boot_ms: u32) -> MavMessage {
    MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms,
        q: t.q,
        body_roll_rate: 0.0,
        body_pitch_rate: 0.0,
        body_yaw_rate: 0.0,
        thrust: t.thrust,
        // used only with ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET, which is not set
        thrust_body: [0.0; 3],
        target_system: to.system,
        target_component: to.component,
        type_mask: IGNORE_BODY_RATES,
    })
}

/// SET_POSITION_TARGET_LOCAL_NED of `t`: position, velocity and acceleration feed-forward
/// and yaw, in the local NED frame; the yaw rate ignored. What a PX4 user flies a path with:
/// PX4's own position controller then closes the loop.
pub fn set_position_target(t: &PositionTarget, to: Target, time_boot_ms: u32) -> MavMessage {
    let f = |v: f64| v as f32;
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        x: f(t.position[0]),
        y: f(t.position[1]),
        z: f(t.position[2]),
        vx: f(t.velocity[0]),
        vy: f(t.velocity[1]),
        vz: f(t.velocity[2]),
        afx: f(t.acceleration[0]),
        afy: f(t.acceleration[1]),
        afz: f(t.acceleration[2]),
        yaw: f(t.yaw),
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        target_system: to.system,
        target_component: to.component,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

/// MAV_CMD_SET_MESSAGE_INTERVAL: stream message `id` every `interval_us`.
pub fn set_message_interval(to: Target, id: u32, interval_us: f32) -> MavMessage {
    command(
        to,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [id as f32, interval_us],
    )
}

/// A TIMESYNC request to `to` stamped with our clock (ns): the vehicle answers with its own
/// clock in `tc1` and our stamp echoed in `ts1`.
pub fn timesync_request(our_ns: i64, to: Target) -> MavMessage {
    MavMessage::TIMESYNC(TIMESYNC_DATA {
        tc1: 0,
        ts1: our_ns,
        target_system: to.system,
        target_component: to.component,
    })
}

/// Our answer to the TIMESYNC request `their_ts1` of `to`, stamped with our clock (ns): how
/// PX4 learns our clock, and so maps the stamps of the poses we send (ODOMETRY) to its own.
pub fn timesync_reply(our_ns: i64, their_ts1: i64, to: Target) -> MavMessage {
    MavMessage::TIMESYNC(TIMESYNC_DATA {
        tc1: our_ns,
        ts1: their_ts1,
        target_system: to.system,
        target_component: to.component,
    })
}

/// The standard deviations an external pose is sent with (ODOMETRY's covariance diagonal).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseNoise {
    /// Of each position axis, m.
    pub position_m: f64,
    /// Of each velocity axis, m/s.
    pub velocity_m_s: f64,
    /// Of roll, pitch and yaw, rad.
    pub attitude_rad: f64,
}

/// Where the diagonal of a 6 × 6 covariance sits in ODOMETRY's row-major upper triangle
/// (21 floats: row 0 holds 6, row 1 holds 5, …).
const UPPER_TRIANGLE_DIAGONAL: [usize; 6] = [0, 6, 11, 15, 18, 20];

/// ODOMETRY of an external pose `p` (position and velocity in the local NED frame, attitude
/// body FRD → NED, body rates), measured at `time_usec` on our clock: PX4 maps the time to its
/// own by its TIMESYNC with us (`Timesync::sync_stamp`), so the estimator fuses the pose at
/// the instant it was taken. Marked MAV_ESTIMATOR_TYPE_VISION: PX4 routes that type to
/// `vehicle_visual_odometry`, which EKF2 fuses; MAV_ESTIMATOR_TYPE_MOCAP goes to
/// `vehicle_mocap_odometry`, which EKF2 does not read. The covariance carries `noise` on its
/// diagonal; the body rates' variances are unknown (NaN: PX4's EKF2 does not fuse them).
pub fn odometry(p: &PoseNed, time_usec: u64, noise: &PoseNoise, reset_counter: u8) -> MavMessage {
    let f = |v: f64| v as f32;
    let mut pose_covariance = [0.0f32; 21];
    let mut velocity_covariance = [0.0f32; 21];
    for (k, &i) in UPPER_TRIANGLE_DIAGONAL.iter().enumerate() {
        pose_covariance[i] = f(if k < 3 {
            noise.position_m.powi(2)
        } else {
            noise.attitude_rad.powi(2)
        });
        velocity_covariance[i] = if k < 3 {
            f(noise.velocity_m_s.powi(2))
        } else {
            f32::NAN
        };
    }
    MavMessage::ODOMETRY(ODOMETRY_DATA {
        time_usec,
        x: f(p.position[0]),
        y: f(p.position[1]),
        z: f(p.position[2]),
        q: p.q.map(f),
        vx: f(p.velocity[0]),
        vy: f(p.velocity[1]),
        vz: f(p.velocity[2]),
        rollspeed: f(p.body_rates[0]),
        pitchspeed: f(p.body_rates[1]),
        yawspeed: f(p.body_rates[2]),
        pose_covariance,
        velocity_covariance,
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        reset_counter,
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_VISION,
        quality: 100,
    })
}

/// PARAM_REQUEST_READ of parameter `name` (at most 16 characters).
pub fn param_request_read(to: Target, name: &str) -> MavMessage {
    let mut id = [0u8; 16];
    let n = name.len().min(16);
    id[..n].copy_from_slice(&name.as_bytes()[..n]);
    MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: to.system,
        target_component: to.component,
        param_id: CharArray::new(id),
    })
}

fn command(to: Target, command: MavCmd, params: [f32; 2]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: params[0],
        param2: params[1],
        param3: 0.0,
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
        command,
        target_system: to.system,
        target_component: to.component,
        confirmation: 0,
    })
}

/// MAV_CMD_DO_SET_MODE to the mode of `autopilot` that flies our setpoints, attitude targets
/// or `position_targets` (custom mode enabled; PX4's OFFBOARD, main mode 6; ArduCopter's
/// GUIDED_NOGPS, mode 20, or GUIDED, 4).
pub fn set_offboard(to: Target, autopilot: Autopilot, position_targets: bool) -> MavMessage {
    command(
        to,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
            autopilot.setpoint_mode(position_targets) as f32,
        ],
    )
}

/// MAV_CMD_NAV_TAKEOFF to `alt_m` above the take-off point: how ArduCopter leaves the ground
/// in GUIDED (position targets sent on the ground are not a take-off).
pub fn takeoff(to: Target, alt_m: f32) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param7: alt_m,
        command: MavCmd::MAV_CMD_NAV_TAKEOFF,
        target_system: to.system,
        target_component: to.component,
        ..Default::default()
    })
}

/// MAV_CMD_COMPONENT_ARM_DISARM(arm).
pub fn arm(to: Target) -> MavMessage {
    command(to, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0])
}

/// One MAVLink 2 frame of `msg` from `header`.
pub fn encode(header: MavHeader, msg: &MavMessage) -> Vec<u8> {
    let mut out = Vec::with_capacity(mavlink::MAX_FRAME_SIZE);
    mavlink::write_v2_msg(&mut out, header, msg).expect("writing to a Vec cannot fail");
    out
}

/// `msg` from `header` as one MAVLink 2 frame in `buf`; its length (no allocation).
pub fn encode_into(
    header: MavHeader,
    msg: &MavMessage,
    buf: &mut [u8; mavlink::MAX_FRAME_SIZE],
) -> usize {
    let mut w: &mut [u8] = buf;
    mavlink::write_v2_msg(&mut w, header, msg).expect("a frame fits MAX_FRAME_SIZE")
}

/// Calls `f` with every MAVLink 2 message of `bytes` (a datagram may hold several), skipping
/// what does not parse; no allocation.
pub fn for_each(bytes: &[u8], mut f: impl FnMut(&MavMessage)) {
    for_each_with_header(bytes, |_, m| f(m));
}

/// [`for_each`] with each message's header (who sent it).
pub fn for_each_with_header(bytes: &[u8], mut f: impl FnMut(&MavHeader, &MavMessage)) {
    let mut r = PeekReader::new(bytes);
    loop {
        match mavlink::read_v2_msg::<MavMessage, _>(&mut r) {
            Ok((h, m)) => f(&h, &m),
            Err(mavlink::error::MessageReadError::Io(_)) => return,
            // a bad frame: the reader has moved past its start byte, try the next one
            Err(_) => {}
        }
    }
}

/// The first MAVLink 2 frame in `bytes`.
pub fn decode(bytes: &[u8]) -> Result<(MavHeader, MavMessage), String> {
    let mut r = PeekReader::new(bytes);
    mavlink::read_v2_msg(&mut r).map_err(|e| format!("not a MAVLink 2 frame: {e}"))
}

/// What one vehicle message told us, beyond the pose (which [`Vehicle`] keeps).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Heard {
    /// The vehicle's HEARTBEAT.
    Status(VehicleStatus),
    /// An answer to our TIMESYNC request: the vehicle's clock `tc1` (ns) at our stamp `ts1`.
    TimesyncReply {
        /// The vehicle's clock, ns.
        tc1: i64,
        /// Our stamp, echoed, ns.
        ts1: i64,
    },
    /// The vehicle asks us for a TIMESYNC answer to its stamp (ns).
    TimesyncRequest {
        /// Its stamp, ns.
        ts1: i64,
    },
    /// A parameter's value: its name (NUL-padded) and value.
    Param {
        /// Name.
        id: [u8; 16],
        /// Value.
        value: f32,
    },
    /// A COMMAND_ACK: the command and whether it was accepted (duplicates arrive: PX4 may ACK
    /// one DO_SET_MODE twice).
    Ack {
        /// MAV_CMD number.
        command: u32,
        /// MAV_RESULT number (0: accepted).
        result: u32,
    },
    /// Something else: the pose (kept in [`Vehicle`]) or a message we do not use.
    Other,
}

/// MAV_RESULT_ACCEPTED.
pub const RESULT_ACCEPTED: u32 = MavResult::MAV_RESULT_ACCEPTED as u32;

/// The vehicle's state, assembled from its messages.
#[derive(Clone, Debug, Default)]
pub struct Vehicle {
    attitude: Option<ATTITUDE_QUATERNION_DATA>,
    position: Option<LOCAL_POSITION_NED_DATA>,
    /// The newest ATTITUDE_TARGET: the attitude setpoint PX4 actually flies.
    pub attitude_target: Option<ATTITUDE_TARGET_DATA>,
    /// The newest simulator's ground truth (PX4 SITL streams HIL_STATE_QUATERNION, ArduPilot
    /// SITL SIM_STATE, on request; a real vehicle has none).
    pub ground_truth: Option<GroundTruth>,
    /// How many of each pose message arrived: ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
    /// ATTITUDE_TARGET, the ground truth.
    pub counts: [u64; 4],
    /// The autopilot of the heartbeats heard.
    pub autopilot: Option<Autopilot>,
    /// Whether the flight sends position targets (ArduCopter flies them in GUIDED, attitude
    /// targets in GUIDED_NOGPS: the mode its heartbeat must show).
    pub position_targets: bool,
}

impl Vehicle {
    /// A vehicle that nothing has been heard of, for a flight of attitude targets or of
    /// `position_targets`.
    pub fn flying(position_targets: bool) -> Self {
        Self {
            position_targets,
            ..Self::default()
        }
    }

    /// Takes one message.
    pub fn take(&mut self, msg: &MavMessage) -> Heard {
        match msg {
            MavMessage::HEARTBEAT(h) if h.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID => {
                // ArduPilot by its own id; any other autopilot speaks PX4's modes
                let autopilot = if h.autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA {
                    Autopilot::ArduPilot
                } else {
                    Autopilot::Px4
                };
                self.autopilot = Some(autopilot);
                Heard::Status(VehicleStatus::from_heartbeat(
                    autopilot,
                    h.base_mode.bits(),
                    h.custom_mode,
                    self.position_targets,
                ))
            }
            MavMessage::ATTITUDE_QUATERNION(a) => {
                self.attitude = Some(a.clone());
                self.counts[0] += 1;
                Heard::Other
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                self.position = Some(p.clone());
                self.counts[1] += 1;
                Heard::Other
            }
            MavMessage::ATTITUDE_TARGET(t) => {
                self.attitude_target = Some(t.clone());
                self.counts[2] += 1;
                Heard::Other
            }
            MavMessage::HIL_STATE_QUATERNION(h) => {
                self.ground_truth = Some(GroundTruth::from_hil_state(h));
                self.counts[3] += 1;
                Heard::Other
            }
            MavMessage::SIM_STATE(s) => {
                self.ground_truth = Some(GroundTruth::from_sim_state(s));
                self.counts[3] += 1;
                Heard::Other
            }
            MavMessage::TIMESYNC(t) if t.tc1 == 0 => Heard::TimesyncRequest { ts1: t.ts1 },
            MavMessage::TIMESYNC(t) => Heard::TimesyncReply {
                tc1: t.tc1,
                ts1: t.ts1,
            },
            MavMessage::PARAM_VALUE(p) => {
                let mut id = [0u8; 16];
                id.copy_from_slice(&p.param_id[..]);
                Heard::Param {
                    id,
                    value: p.param_value,
                }
            }
            MavMessage::COMMAND_ACK(a) => Heard::Ack {
                command: a.command as u32,
                result: a.result as u32,
            },
            _ => Heard::Other,
        }
    }

    /// The simulator's ground truth as a pose: position (NED, m) from the geodetic fix
    /// relative to `origin` (latitude, longitude in degrees, altitude in m), velocity, attitude
    /// and body rates. Neither simulator stamps it (PX4 SITL sends HIL_STATE_QUATERNION with
    /// time_usec = 0; SIM_STATE has no time), so both times are 0: its age is not known (a few
    /// ms: it is sent as soon as the simulator computes it).
    pub fn ground_truth_pose(&self, origin: [f64; 3]) -> Option<PoseNed> {
        let g = self.ground_truth.as_ref()?;
        Some(PoseNed {
            position: crate::setpoint::ned_of_geodetic(origin, g.geodetic),
            velocity: g.velocity,
            q: g.q.map(f64::from),
            body_rates: g.body_rates,
            attitude_time_boot_ms: 0,
            position_time_boot_ms: 0,
        })
    }

    /// The pose, once both attitude and position arrived.
    pub fn pose(&self) -> Option<PoseNed> {
        let (a, p) = (self.attitude.as_ref()?, self.position.as_ref()?);
        let f = f64::from;
        Some(PoseNed {
            position: [f(p.x), f(p.y), f(p.z)],
            velocity: [f(p.vx), f(p.vy), f(p.vz)],
            q: [f(a.q1), f(a.q2), f(a.q3), f(a.q4)],
            body_rates: [f(a.rollspeed), f(a.pitchspeed), f(a.yawspeed)],
            attitude_time_boot_ms: a.time_boot_ms,
            position_time_boot_ms: p.time_boot_ms,
        })
    }
}

/// A simulator's ground truth, from either autopilot's SITL message.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundTruth {
    /// Latitude and longitude, degrees; altitude, m.
    pub geodetic: [f64; 3],
    /// Attitude, body FRD → world NED (w, x, y, z), as sent.
    pub q: [f32; 4],
    /// Velocity, NED, m/s.
    pub velocity: [f64; 3],
    /// Body rates, FRD, rad/s.
    pub body_rates: [f64; 3],
}

impl GroundTruth {
    /// From PX4 SITL's HIL_STATE_QUATERNION: position in degE7 and mm, velocity in cm/s.
    pub fn from_hil_state(h: &HIL_STATE_QUATERNION_DATA) -> Self {
        let (i, f) = (|v: i32| f64::from(v), |v: f32| f64::from(v));
        Self {
            geodetic: [i(h.lat) * 1e-7, i(h.lon) * 1e-7, i(h.alt) * 1e-3],
            q: h.attitude_quaternion,
            velocity: [h.vx, h.vy, h.vz].map(|v| f64::from(v) * 1e-2),
            body_rates: [f(h.rollspeed), f(h.pitchspeed), f(h.yawspeed)],
        }
    }

    /// From ArduPilot SITL's SIM_STATE: latitude and longitude from its degE7 integers (its
    /// float `lat`/`lon` carry degE7 too, not the degrees the message's definition says),
    /// altitude in m, velocity in m/s, the quaternion w first.
    pub fn from_sim_state(s: &SIM_STATE_DATA) -> Self {
        let (i, f) = (|v: i32| f64::from(v), |v: f32| f64::from(v));
        Self {
            geodetic: [i(s.lat_int) * 1e-7, i(s.lon_int) * 1e-7, f(s.alt)],
            q: [s.q1, s.q2, s.q3, s.q4],
            velocity: [f(s.vn), f(s.ve), f(s.vd)],
            body_rates: [f(s.xgyro), f(s.ygyro), f(s.zgyro)],
        }
    }
}

/// True when a NUL-padded parameter id is `name`.
pub fn param_is(id: &[u8; 16], name: &str) -> bool {
    let n = id.iter().position(|&b| b == 0).unwrap_or(16);
    &id[..n] == name.as_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::offboard::PX4_MAIN_MODE_OFFBOARD;

    const PX4: Target = Target {
        system: 1,
        component: 1,
    };
    const US: MavHeader = MavHeader {
        system_id: 255,
        component_id: 191,
        sequence: 7,
    };

    #[test]
    fn an_attitude_target_survives_the_wire_exactly() {
        let t = AttitudeTarget {
            q: [0.9, 0.1, -0.3, 0.2],
            thrust: 0.61,
        };
        let bytes = encode(US, &set_attitude_target(&t, PX4, 1234));
        assert_eq!(bytes[0], mavlink::MAV_STX_V2);
        let (h, m) = decode(&bytes).unwrap();
        assert_eq!(h, US);
        let MavMessage::SET_ATTITUDE_TARGET(d) = m else {
            panic!("{m:?}")
        };
        assert_eq!(d.q, t.q);
        assert_eq!((d.thrust, d.time_boot_ms, d.target_system), (0.61, 1234, 1));
        // attitude and thrust used, every body rate ignored (bits 1, 2, 3 of the mask)
        assert_eq!(d.type_mask.bits(), 0b111);
        // a corrupted frame fails its checksum
        let mut bad = bytes.clone();
        bad[12] ^= 0xff;
        assert!(decode(&bad).is_err());
    }

    #[test]
    fn an_external_pose_goes_out_as_vision_odometry_with_its_variances_where_px4_reads_them() {
        let p = PoseNed {
            position: [1.5, -2.0, -0.75],
            velocity: [0.5, 0.25, -0.125],
            q: [0.8, 0.0, 0.6, 0.0],
            body_rates: [0.1, -0.2, 0.3],
            attitude_time_boot_ms: 0,
            position_time_boot_ms: 0,
        };
        let noise = PoseNoise {
            position_m: 0.01,
            velocity_m_s: 0.05,
            attitude_rad: 0.02,
        };
        let bytes = encode(US, &odometry(&p, 123_456_789, &noise, 3));
        let (_, m) = decode(&bytes).unwrap();
        let MavMessage::ODOMETRY(d) = m else {
            panic!("{m:?}")
        };
        assert_eq!(d.time_usec, 123_456_789);
        assert_eq!([d.x, d.y, d.z], [1.5, -2.0, -0.75]);
        assert_eq!([d.vx, d.vy, d.vz], [0.5, 0.25, -0.125]);
        assert_eq!(d.q, [0.8, 0.0, 0.6, 0.0]);
        assert_eq!([d.rollspeed, d.pitchspeed, d.yawspeed], [0.1, -0.2, 0.3]);
        // PX4's mavlink_receiver: LOCAL_NED pose and velocity taken as given; VISION (not
        // MOCAP) is what reaches EKF2
        assert_eq!(d.frame_id, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!(d.child_frame_id, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!(
            d.estimator_type,
            MavEstimatorType::MAV_ESTIMATOR_TYPE_VISION
        );
        assert_eq!((d.reset_counter, d.quality), (3, 100));
        // the indices PX4 reads the variances from (x, y, z, roll, pitch, yaw)
        let var = |v: f64| (v * v) as f32;
        for i in [0, 6, 11] {
            assert_eq!(d.pose_covariance[i], var(0.01));
            assert_eq!(d.velocity_covariance[i], var(0.05));
        }
        for i in [15, 18, 20] {
            assert_eq!(d.pose_covariance[i], var(0.02));
            assert!(d.velocity_covariance[i].is_nan());
        }
        // off the diagonal: no correlation claimed
        let diagonal = [0, 6, 11, 15, 18, 20];
        for i in (0..21).filter(|i| !diagonal.contains(i)) {
            assert_eq!((d.pose_covariance[i], d.velocity_covariance[i]), (0.0, 0.0));
        }
    }

    #[test]
    fn the_vehicles_messages_assemble_its_pose_and_status() {
        let vehicle = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        let mut v = Vehicle::default();
        let att = MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
            q1: 1.0,
            rollspeed: 0.25,
            ..Default::default()
        });
        let pos = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            x: 1.0,
            y: 2.0,
            z: -3.0,
            vz: -0.5,
            ..Default::default()
        });
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: PX4_MAIN_MODE_OFFBOARD << 16,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        assert_eq!(
            v.take(&decode(&encode(vehicle, &att)).unwrap().1),
            Heard::Other
        );
        assert!(v.pose().is_none(), "no position yet");
        v.take(&decode(&encode(vehicle, &pos)).unwrap().1);
        let Heard::Status(status) = v.take(&decode(&encode(vehicle, &hb)).unwrap().1) else {
            panic!("a heartbeat is a status")
        };
        assert!(status.offboard && status.armed);
        let p = v.pose().unwrap();
        assert_eq!(p.position, [1.0, 2.0, -3.0]);
        assert_eq!((p.velocity[2], p.q[0], p.body_rates[0]), (-0.5, 1.0, 0.25));
        // our own heartbeat is not the vehicle's
        assert_eq!(v.take(&heartbeat()), Heard::Other);
        assert_eq!(v.counts, [1, 1, 0, 0]);
    }

    #[test]
    fn a_datagram_of_several_frames_gives_each_and_skips_a_bad_one() {
        let mut buf = [0u8; mavlink::MAX_FRAME_SIZE];
        let mut datagram = Vec::new();
        for m in [heartbeat(), arm(PX4), heartbeat()] {
            let n = encode_into(US, &m, &mut buf);
            datagram.extend_from_slice(&buf[..n]);
        }
        let first = encode(US, &heartbeat()).len();
        datagram[first + 12] ^= 0xff; // corrupt the second frame
        let mut names = Vec::new();
        for_each(&datagram, |m| names.push(mavlink::Message::message_name(m)));
        assert_eq!(names, ["HEARTBEAT", "HEARTBEAT"]);
    }

    #[test]
    fn timesync_parameters_and_acks_are_told_apart() {
        let mut v = Vehicle::default();
        let round = |m: &MavMessage| decode(&encode(US, m)).unwrap().1;
        assert_eq!(
            v.take(&round(&timesync_request(77, PX4))),
            Heard::TimesyncRequest { ts1: 77 }
        );
        assert_eq!(
            v.take(&round(&timesync_reply(5, 77, PX4))),
            Heard::TimesyncReply { tc1: 5, ts1: 77 }
        );
        let MavMessage::PARAM_REQUEST_READ(r) = round(&param_request_read(PX4, "MPC_THR_HOVER"))
        else {
            panic!()
        };
        assert_eq!((r.param_index, r.target_system), (-1, 1));
        let mut id = [0u8; 16];
        id.copy_from_slice(&r.param_id[..]);
        assert!(param_is(&id, "MPC_THR_HOVER") && !param_is(&id, "MPC_THR_HOV"));
        let MavMessage::COMMAND_LONG(c) = round(&set_message_interval(PX4, 31, 4000.0)) else {
            panic!()
        };
        assert_eq!(
            (c.command, c.param1, c.param2),
            (MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 31.0, 4000.0)
        );
    }

    #[test]
    fn a_position_target_carries_position_velocity_acceleration_and_yaw() {
        let t = PositionTarget {
            position: [1.0, 2.0, -3.0],
            velocity: [0.5, 0.0, -0.25],
            acceleration: [0.0, 1.0, 0.0],
            yaw: 0.3,
        };
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) =
            decode(&encode(US, &set_position_target(&t, PX4, 9)))
                .unwrap()
                .1
        else {
            panic!()
        };
        assert_eq!(
            (d.x, d.y, d.z, d.vx, d.vz, d.afy, d.yaw),
            (1.0, 2.0, -3.0, 0.5, -0.25, 1.0, 0.3)
        );
        assert_eq!(d.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        // everything used but the yaw rate (and no force setpoint)
        assert_eq!(
            d.type_mask,
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        );
    }

    #[test]
    fn the_commands_carry_px4s_offboard_mode_and_arming() {
        let mode = |a| match decode(&encode(US, &set_offboard(PX4, a, false))).unwrap().1 {
            MavMessage::COMMAND_LONG(c) => (c.command, c.param1, c.param2),
            m => panic!("{m:?}"),
        };
        let set_mode = MavCmd::MAV_CMD_DO_SET_MODE;
        assert_eq!(mode(Autopilot::Px4), (set_mode, 1.0, 6.0));
        assert_eq!(mode(Autopilot::ArduPilot), (set_mode, 1.0, 20.0));
        let MavMessage::COMMAND_LONG(c) = decode(&encode(US, &arm(PX4))).unwrap().1 else {
            panic!()
        };
        assert_eq!(
            (c.command, c.param1),
            (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        );
    }

    #[test]
    fn the_ground_truth_is_a_pose_relative_to_its_first_fix() {
        let origin = [47.397742, 8.545594, 488.0];
        let h = HIL_STATE_QUATERNION_DATA {
            // 1e-5 degrees of latitude north, 2e-5 of longitude east, 0.5 m above
            lat: 473_977_520,
            lon: 85_456_140,
            alt: 488_500,
            vx: 123,
            vy: -45,
            vz: 6,
            attitude_quaternion: [0.9, 0.1, -0.3, 0.2],
            rollspeed: 0.5,
            pitchspeed: -0.25,
            yawspeed: 0.125,
            ..Default::default()
        };
        let mut v = Vehicle::default();
        assert_eq!(v.ground_truth_pose(origin), None, "nothing heard yet");
        v.take(&MavMessage::HIL_STATE_QUATERNION(h));
        let p = v.ground_truth_pose(origin).unwrap();
        let r = crate::setpoint::EARTH_RADIUS_M;
        let north = 1e-5_f64.to_radians() * r;
        let east = 2e-5_f64.to_radians() * r * origin[0].to_radians().cos();
        for (got, want) in p.position.iter().zip([north, east, -0.5]) {
            // degE7 and mm on the wire: a centimetre at most
            assert!((got - want).abs() < 0.01, "{:?}", p.position);
        }
        assert_eq!(p.velocity, [1.23, -0.45, 0.06]);
        assert_eq!(p.q, [0.9, 0.1, -0.3, 0.2].map(|x: f32| f64::from(x)));
        assert_eq!(p.body_rates, [0.5, -0.25, 0.125]);
    }

    #[test]
    fn ardupilots_sim_state_is_the_same_ground_truth() {
        let origin = [-35.363261, 149.165230, 584.0];
        let s = SIM_STATE_DATA {
            q1: 0.9,
            q2: 0.1,
            q3: -0.3,
            q4: 0.2,
            xgyro: 0.5,
            ygyro: -0.25,
            zgyro: 0.125,
            // as ArduPilot sends it: the float lat/lon in degE7 as well
            lat: -353_632_510.0,
            lon: 1_491_652_500.0,
            alt: 586.5,
            vn: 1.25,
            ve: -0.5,
            vd: 0.0625,
            // 1e-5 degrees north, 2e-5 east of the origin
            lat_int: -353_632_510,
            lon_int: 1_491_652_500,
            ..Default::default()
        };
        let mut v = Vehicle::default();
        v.take(&MavMessage::SIM_STATE(s));
        assert_eq!(v.counts[3], 1);
        let p = v.ground_truth_pose(origin).unwrap();
        let r = crate::setpoint::EARTH_RADIUS_M;
        let north = 1e-5_f64.to_radians() * r;
        let east = 2e-5_f64.to_radians() * r * origin[0].to_radians().cos();
        for (got, want) in p.position.iter().zip([north, east, -2.5]) {
            assert!((got - want).abs() < 0.01, "{:?}", p.position);
        }
        assert_eq!(p.velocity, [1.25, -0.5, 0.0625]);
        assert_eq!(p.q, [0.9, 0.1, -0.3, 0.2].map(|x: f32| f64::from(x)));
        assert_eq!(p.body_rates, [0.5, -0.25, 0.125]);
    }

    #[test]
    fn an_ardupilot_heartbeat_names_its_autopilot_and_its_guided_nogps() {
        let mut v = Vehicle::default();
        let hb = |autopilot, custom_mode| {
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot,
                base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            })
        };
        let Heard::Status(s) = v.take(&hb(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, 20)) else {
            panic!()
        };
        assert_eq!(v.autopilot, Some(Autopilot::ArduPilot));
        assert!(s.offboard && s.armed);
        let Heard::Status(s) = v.take(&hb(MavAutopilot::MAV_AUTOPILOT_PX4, 20)) else {
            panic!()
        };
        assert_eq!(v.autopilot, Some(Autopilot::Px4));
        assert!(!s.offboard, "20 is no PX4 main mode in bits 16-23");
    }
}
