//! The MAVLink 2 messages of the bridge (common dialect, through the `mavlink` crate): what it
//! sends — HEARTBEAT, SET_ATTITUDE_TARGET, the offboard and arming COMMAND_LONGs — and what it
//! takes from the vehicle — HEARTBEAT, ATTITUDE_QUATERNION, LOCAL_POSITION_NED.

use crate::offboard::{PX4_MAIN_MODE_OFFBOARD, VehicleStatus};
use crate::setpoint::{AttitudeTarget, PoseNed};
use mavlink::MavHeader;
use mavlink::common::{
    ATTITUDE_QUATERNION_DATA, AttitudeTargetTypemask, COMMAND_LONG_DATA, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA, MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavState, MavType,
    SET_ATTITUDE_TARGET_DATA,
};
use mavlink::peek_reader::PeekReader;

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

/// SET_ATTITUDE_TARGET of `t`: attitude, body rates and thrust all used.
pub fn set_attitude_target(t: &AttitudeTarget, to: Target, time_boot_ms: u32) -> MavMessage {
    MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms,
        q: t.q,
        body_roll_rate: t.body_rates[0],
        body_pitch_rate: t.body_rates[1],
        body_yaw_rate: t.body_rates[2],
        thrust: t.thrust,
        target_system: to.system,
        target_component: to.component,
        type_mask: AttitudeTargetTypemask::empty(),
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

/// MAV_CMD_DO_SET_MODE to PX4's OFFBOARD (custom mode enabled, main mode 6).
pub fn set_offboard(to: Target) -> MavMessage {
    command(
        to,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
            PX4_MAIN_MODE_OFFBOARD as f32,
        ],
    )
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
    let mut r = PeekReader::new(bytes);
    loop {
        match mavlink::read_v2_msg::<MavMessage, _>(&mut r) {
            Ok((_, m)) => f(&m),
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

/// The vehicle's state, assembled from its messages.
#[derive(Clone, Debug, Default)]
pub struct Vehicle {
    attitude: Option<ATTITUDE_QUATERNION_DATA>,
    position: Option<LOCAL_POSITION_NED_DATA>,
}

impl Vehicle {
    /// Takes one message; returns the status if it was the vehicle's HEARTBEAT.
    pub fn take(&mut self, msg: &MavMessage) -> Option<VehicleStatus> {
        match msg {
            MavMessage::HEARTBEAT(h) if h.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID => {
                Some(VehicleStatus::from_px4(h.base_mode.bits(), h.custom_mode))
            }
            MavMessage::ATTITUDE_QUATERNION(a) => {
                self.attitude = Some(a.clone());
                None
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                self.position = Some(p.clone());
                None
            }
            _ => None,
        }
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
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
            body_rates: [0.01, -0.02, 0.5],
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
        assert_eq!(
            [d.body_roll_rate, d.body_pitch_rate, d.body_yaw_rate],
            t.body_rates
        );
        assert_eq!((d.thrust, d.time_boot_ms, d.target_system), (0.61, 1234, 1));
        assert!(
            d.type_mask.is_empty(),
            "attitude, rates and thrust all used"
        );
        // a corrupted frame fails its checksum
        let mut bad = bytes.clone();
        bad[12] ^= 0xff;
        assert!(decode(&bad).is_err());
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
        assert_eq!(v.take(&decode(&encode(vehicle, &att)).unwrap().1), None);
        assert!(v.pose().is_none(), "no position yet");
        v.take(&decode(&encode(vehicle, &pos)).unwrap().1);
        let status = v.take(&decode(&encode(vehicle, &hb)).unwrap().1).unwrap();
        assert!(status.offboard && status.armed);
        let p = v.pose().unwrap();
        assert_eq!(p.position, [1.0, 2.0, -3.0]);
        assert_eq!((p.velocity[2], p.q[0], p.body_rates[0]), (-0.5, 1.0, 0.25));
        // our own heartbeat is not the vehicle's
        assert_eq!(v.take(&heartbeat()), None);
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
    fn the_commands_carry_px4s_offboard_mode_and_arming() {
        let MavMessage::COMMAND_LONG(c) = decode(&encode(US, &set_offboard(PX4))).unwrap().1 else {
            panic!()
        };
        assert_eq!(c.command, MavCmd::MAV_CMD_DO_SET_MODE);
        assert_eq!((c.param1, c.param2), (1.0, 6.0));
        let MavMessage::COMMAND_LONG(c) = decode(&encode(US, &arm(PX4))).unwrap().1 else {
            panic!()
        };
        assert_eq!(
            (c.command, c.param1),
            (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        );
    }
}
