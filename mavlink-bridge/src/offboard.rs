//! The offboard handshake with a PX4 vehicle, and the link-loss failsafe, as a pure state
//! machine: fed the time and what the vehicle's HEARTBEAT says, it tells the bridge what to
//! send. PX4 accepts offboard mode only while setpoints already stream (faster than 2 Hz), so
//! the bridge streams first, then asks for the mode, then arms; ArduPilot's GUIDED works the
//! same way with another mode number.

/// PX4's custom main mode OFFBOARD (bits 16–23 of `custom_mode`).
pub const PX4_MAIN_MODE_OFFBOARD: u32 = 6;
/// ArduCopter's flight mode GUIDED_NOGPS (`custom_mode` itself): attitude and thrust from
/// outside, no position estimate needed.
pub const ARDUCOPTER_MODE_GUIDED_NOGPS: u32 = 20;
/// ArduCopter's flight mode GUIDED: position targets for its own position controller (needs
/// its EKF's position).
pub const ARDUCOPTER_MODE_GUIDED: u32 = 4;

/// Which autopilot flies the vehicle (from its HEARTBEAT): their flight modes, parameters and
/// simulators' ground truth differ; the handshake is the same.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Autopilot {
    /// PX4 (MAV_AUTOPILOT_PX4): OFFBOARD mode.
    #[default]
    Px4,
    /// ArduPilot (MAV_AUTOPILOT_ARDUPILOTMEGA), ArduCopter: GUIDED_NOGPS mode.
    ArduPilot,
}

impl Autopilot {
    /// The custom mode in which the vehicle flies our setpoints — attitude targets, or
    /// `position_targets` — as MAV_CMD_DO_SET_MODE's second parameter names it: PX4's main
    /// mode (OFFBOARD takes both), ArduCopter's mode number (GUIDED_NOGPS, or GUIDED).
    pub fn setpoint_mode(self, position_targets: bool) -> u32 {
        match (self, position_targets) {
            (Self::Px4, _) => PX4_MAIN_MODE_OFFBOARD,
            (Self::ArduPilot, false) => ARDUCOPTER_MODE_GUIDED_NOGPS,
            (Self::ArduPilot, true) => ARDUCOPTER_MODE_GUIDED,
        }
    }
}
/// `base_mode` bit: custom mode enabled.
pub const MODE_FLAG_CUSTOM_MODE_ENABLED: u8 = 1;
/// `base_mode` bit: armed.
pub const MODE_FLAG_SAFETY_ARMED: u8 = 128;

/// What the vehicle's latest HEARTBEAT says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct VehicleStatus {
    /// In the mode that flies our setpoints: PX4's OFFBOARD, ArduCopter's GUIDED_NOGPS.
    pub offboard: bool,
    /// Armed.
    pub armed: bool,
}

impl VehicleStatus {
    /// From a PX4 HEARTBEAT's `base_mode` and `custom_mode`.
    pub fn from_px4(base_mode: u8, custom_mode: u32) -> Self {
        Self {
            offboard: base_mode & MODE_FLAG_CUSTOM_MODE_ENABLED != 0
                && (custom_mode >> 16) & 0xff == PX4_MAIN_MODE_OFFBOARD,
            armed: base_mode & MODE_FLAG_SAFETY_ARMED != 0,
        }
    }

    /// From an ArduCopter HEARTBEAT's `base_mode` and `custom_mode` (the mode number itself),
    /// for a flight of attitude targets or of `position_targets`.
    pub fn from_ardupilot(base_mode: u8, custom_mode: u32, position_targets: bool) -> Self {
        Self {
            offboard: base_mode & MODE_FLAG_CUSTOM_MODE_ENABLED != 0
                && custom_mode == Autopilot::ArduPilot.setpoint_mode(position_targets),
            armed: base_mode & MODE_FLAG_SAFETY_ARMED != 0,
        }
    }

    /// From the HEARTBEAT of `autopilot`, for a flight of attitude targets or of
    /// `position_targets`.
    pub fn from_heartbeat(
        autopilot: Autopilot,
        base_mode: u8,
        custom_mode: u32,
        position_targets: bool,
    ) -> Self {
        match autopilot {
            Autopilot::Px4 => Self::from_px4(base_mode, custom_mode),
            Autopilot::ArduPilot => Self::from_ardupilot(base_mode, custom_mode, position_targets),
        }
    }
}

/// Where the handshake is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// No heartbeat from the vehicle yet.
    WaitVehicle,
    /// Streaming setpoints since this time, before asking for offboard.
    Streaming {
        /// Since, ms.
        since_ms: u64,
    },
    /// Asked for offboard mode; waiting for the vehicle to report it.
    RequestOffboard,
    /// In offboard; asked to arm.
    RequestArm,
    /// Offboard and armed: our setpoints fly the vehicle.
    Flying,
    /// The vehicle's heartbeats stopped, or it left offboard or disarmed while flying: latched;
    /// the autopilot's own failsafe (PX4's COM_OF_LOSS_T) flies it, the bridge flags its samples.
    Lost,
}

/// What to send this tick.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Actions {
    /// Our own HEARTBEAT (every `heartbeat_period_ms`).
    pub heartbeat: bool,
    /// The attitude target (every tick while streaming or flying).
    pub setpoint: bool,
    /// A MAV_CMD_DO_SET_MODE to offboard (every `retry_ms` until it took).
    pub set_offboard: bool,
    /// A MAV_CMD_COMPONENT_ARM_DISARM(1) (every `retry_ms` until armed).
    pub arm: bool,
}

/// Timing of the handshake, ms.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Timing {
    /// Our heartbeat period.
    pub heartbeat_period_ms: u64,
    /// Stream setpoints this long before asking for offboard.
    pub stream_before_ms: u64,
    /// Repeat a request this often until it takes.
    pub retry_ms: u64,
    /// The link is lost after this long without a vehicle heartbeat.
    pub link_timeout_ms: u64,
}

impl Default for Timing {
    fn default() -> Self {
        Self {
            heartbeat_period_ms: 1000,
            stream_before_ms: 1000,
            retry_ms: 500,
            link_timeout_ms: 1500,
        }
    }
}

/// The handshake.
#[derive(Clone, Copy, Debug)]
pub struct Offboard {
    /// Where it is.
    pub phase: Phase,
    /// Whether the bridge may start streaming once the vehicle is heard (true by default; the
    /// bridge holds it false until it has read the vehicle's parameters it needs and has a
    /// setpoint to send, so that the streaming time counts setpoints really sent).
    pub ready: bool,
    timing: Timing,
    last_vehicle_ms: Option<u64>,
    last_heartbeat_ms: Option<u64>,
    last_request_ms: Option<u64>,
}

impl Offboard {
    /// A handshake that has heard nothing yet.
    pub fn new(timing: Timing) -> Self {
        Self {
            phase: Phase::WaitVehicle,
            ready: true,
            timing,
            last_vehicle_ms: None,
            last_heartbeat_ms: None,
            last_request_ms: None,
        }
    }

    /// At time `now_ms`, with the status of a vehicle HEARTBEAT received since the last call
    /// (if any): what to send.
    pub fn tick(&mut self, now_ms: u64, heard: Option<VehicleStatus>) -> Actions {
        let t = self.timing;
        if heard.is_some() {
            self.last_vehicle_ms = Some(now_ms);
        }
        let silent = self
            .last_vehicle_ms
            .is_some_and(|l| now_ms.saturating_sub(l) > t.link_timeout_ms);
        let status = heard;
        let due = |last: Option<u64>, period: u64| last.is_none_or(|l| now_ms >= l + period);
        let mut a = Actions {
            heartbeat: due(self.last_heartbeat_ms, t.heartbeat_period_ms),
            ..Default::default()
        };
        if a.heartbeat {
            self.last_heartbeat_ms = Some(now_ms);
        }
        self.phase = match self.phase {
            Phase::Lost => Phase::Lost,
            _ if silent => Phase::Lost,
            Phase::WaitVehicle if self.ready && self.last_vehicle_ms.is_some() => {
                Phase::Streaming { since_ms: now_ms }
            }
            Phase::Streaming { since_ms } if now_ms >= since_ms + t.stream_before_ms => {
                Phase::RequestOffboard
            }
            Phase::RequestOffboard if status.is_some_and(|s| s.offboard) => Phase::RequestArm,
            Phase::RequestArm if status.is_some_and(|s| s.offboard && s.armed) => Phase::Flying,
            Phase::Flying if status.is_some_and(|s| !(s.offboard && s.armed)) => Phase::Lost,
            p => p,
        };
        let request = due(self.last_request_ms, t.retry_ms);
        match self.phase {
            Phase::WaitVehicle | Phase::Lost => {}
            Phase::Streaming { .. } | Phase::Flying => a.setpoint = true,
            Phase::RequestOffboard => {
                a.setpoint = true;
                a.set_offboard = request;
            }
            Phase::RequestArm => {
                a.setpoint = true;
                a.arm = request;
            }
        }
        if a.set_offboard || a.arm {
            self.last_request_ms = Some(now_ms);
        }
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OFF: VehicleStatus = VehicleStatus {
        offboard: false,
        armed: false,
    };

    #[test]
    fn px4_heartbeats_decode_the_mode_and_arming() {
        let offboard = PX4_MAIN_MODE_OFFBOARD << 16;
        assert_eq!(
            VehicleStatus::from_px4(
                MODE_FLAG_CUSTOM_MODE_ENABLED | MODE_FLAG_SAFETY_ARMED,
                offboard
            ),
            VehicleStatus {
                offboard: true,
                armed: true
            }
        );
        // position mode (main mode 3), disarmed
        assert_eq!(
            VehicleStatus::from_px4(MODE_FLAG_CUSTOM_MODE_ENABLED, 3 << 16),
            OFF
        );
    }

    #[test]
    fn ardupilot_heartbeats_decode_guided_nogps_and_arming() {
        let armed = MODE_FLAG_CUSTOM_MODE_ENABLED | MODE_FLAG_SAFETY_ARMED;
        // ArduCopter's HEARTBEAT carries the mode number DO_SET_MODE asks for
        let guided_nogps = Autopilot::ArduPilot.setpoint_mode(false);
        assert_eq!(guided_nogps, 20);
        assert_eq!(
            VehicleStatus::from_heartbeat(Autopilot::ArduPilot, armed, guided_nogps, false),
            VehicleStatus {
                offboard: true,
                armed: true
            }
        );
        // STABILIZE (0) and GUIDED (4) are not GUIDED_NOGPS; PX4's OFFBOARD bits mean nothing
        for mode in [0, 4, PX4_MAIN_MODE_OFFBOARD << 16] {
            assert!(
                !VehicleStatus::from_ardupilot(armed, mode, false).offboard,
                "{mode}"
            );
        }
        // position targets fly in GUIDED
        assert_eq!(Autopilot::ArduPilot.setpoint_mode(true), 4);
        assert!(VehicleStatus::from_ardupilot(armed, 4, true).offboard);
        // PX4's carries its main mode in bits 16–23, OFFBOARD for both kinds
        let px4 = Autopilot::Px4.setpoint_mode(false);
        assert_eq!(px4, Autopilot::Px4.setpoint_mode(true));
        assert!(VehicleStatus::from_heartbeat(Autopilot::Px4, armed, px4 << 16, false).offboard);
    }

    #[test]
    fn streams_then_asks_for_offboard_then_arms_then_flies() {
        let mut h = Offboard::new(Timing::default());
        assert!(!h.tick(0, None).setpoint);
        assert_eq!(h.phase, Phase::WaitVehicle);
        h.tick(100, Some(OFF));
        assert_eq!(h.phase, Phase::Streaming { since_ms: 100 });
        // streaming for a second before the first request
        for ms in (110..1100).step_by(10) {
            let a = h.tick(ms, if ms % 500 == 0 { Some(OFF) } else { None });
            assert!(a.setpoint && !a.set_offboard, "{ms}");
        }
        let a = h.tick(1100, Some(OFF));
        assert!(a.set_offboard && h.phase == Phase::RequestOffboard);
        // repeated every 500 ms until the vehicle reports offboard
        assert!(!h.tick(1200, None).set_offboard);
        assert!(h.tick(1600, Some(OFF)).set_offboard);
        let on = VehicleStatus {
            offboard: true,
            armed: false,
        };
        let a = h.tick(1700, Some(on));
        assert!(
            h.phase == Phase::RequestArm && !a.arm,
            "the retry period holds"
        );
        assert!(h.tick(2100, Some(on)).arm);
        h.tick(
            2200,
            Some(VehicleStatus {
                offboard: true,
                armed: true,
            }),
        );
        assert_eq!(h.phase, Phase::Flying);
        assert!(h.tick(2210, None).setpoint);
    }

    #[test]
    fn nothing_streams_until_the_bridge_is_ready() {
        let mut h = Offboard::new(Timing::default());
        h.ready = false;
        h.tick(100, Some(OFF));
        assert!(!h.tick(200, Some(OFF)).setpoint);
        assert_eq!(h.phase, Phase::WaitVehicle);
        h.ready = true;
        assert!(h.tick(300, None).setpoint);
        assert_eq!(h.phase, Phase::Streaming { since_ms: 300 });
    }

    #[test]
    fn a_silent_vehicle_or_a_mode_change_while_flying_is_a_latched_loss() {
        let fly = VehicleStatus {
            offboard: true,
            armed: true,
        };
        let mut h = Offboard::new(Timing::default());
        h.phase = Phase::Flying;
        h.tick(0, Some(fly));
        h.tick(1500, None);
        assert_eq!(
            h.phase,
            Phase::Flying,
            "1.5 s is the limit, not yet past it"
        );
        let a = h.tick(1501, None);
        assert!(h.phase == Phase::Lost && !a.setpoint);
        // a heartbeat again does not take it back: the pilot or the autopilot decides
        h.tick(1600, Some(fly));
        assert_eq!(h.phase, Phase::Lost);
        let mut h = Offboard::new(Timing::default());
        h.phase = Phase::Flying;
        h.tick(
            0,
            Some(VehicleStatus {
                offboard: false,
                armed: true,
            }),
        );
        assert_eq!(h.phase, Phase::Lost);
    }
}
