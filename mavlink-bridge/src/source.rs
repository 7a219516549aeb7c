//! The MAVLink bridge as a source: it takes plant-sim's place for a PX4 or ArduCopter vehicle
//! on a UDP link (the autopilot known by its heartbeat: PX4's OFFBOARD, or ArduCopter's
//! GUIDED_NOGPS for attitude targets and GUIDED for position targets; each one's parameters).
//! Every control period it publishes the vehicle's pose as the truth sample (run the estimator
//! in ground-truth mode: the pose is the estimate) — the autopilot's EKF estimate brought to
//! now by its measured age (`--pose estimate`), or in PX4 SITL the simulator's ground truth,
//! the stand-in for motion capture (`--pose sim-truth`) — and sends either the outer loop's
//! newest setpoint as SET_ATTITUDE_TARGET (`--setpoint attitude`: our cascade flies, PX4's
//! attitude loop replaces our inner loop) or our reference as SET_POSITION_TARGET_LOCAL_NED
//! (`--setpoint position`: PX4's own position controller flies the same path, the baseline).
//! On link loss its samples are flagged FAILSAFE and it stops sending setpoints: PX4's
//! offboard-loss failsafe (COM_OF_LOSS_T) flies the vehicle.
//!
//! With `--vision sim-truth` it also forwards the simulator's truth to the autopilot's
//! estimator as external vision (ODOMETRY): the motion-capture → EKF2 link of a lab.
//!
//! Before it streams it reads the vehicle's hover throttle (MPC_THR_HOVER; MOT_THST_HOVER), on
//! PX4's simulator SIH_MASS and SIH_KDV, on ArduCopter what its thrust means (GUID_OPTIONS,
//! ATC_ANGLE_BOOST), and refuses a config or a vehicle setting that contradicts them; it asks for the pose messages at
//! `--pose-rate-hz` and keeps the vehicle's clock on ours by TIMESYNC. At the end it writes
//! `mavlink-bridge.json` into the flight's folder: handshake times, the pose rates and ages
//! achieved, the clock offset, and how PX4's attitude setpoint and attitude followed ours.
//!
//! The runtime owns the loop ([`runtime::source::run_source`]): the absolute ticks, the late
//! ones skipped (after a stall the vehicle gets the newest setpoint, never a burst of old
//! ones), the heartbeats, the end. [`Bridge::tick`] is one period: hear, check, send, follow,
//! publish, each a method below.

use crate::frames::ned_enu;
use crate::messages::{self, Heard, RESULT_ACCEPTED, Target, Vehicle, param_is};
use crate::offboard::{Actions, Autopilot, Offboard, Phase, Timing, VehicleStatus};
use crate::setpoint::{
    AttitudeLead, PoseNed, ThrustMap, attitude_target_led, ned_of_geodetic, position_target,
    state_estimate,
};
use crate::timesync::TimeSync;
use anyhow::{Context, Result, bail};
use clap::ValueEnum;
use config::FlightConfig;
use mavlink::MavHeader;
use mavlink::common::MavCmd;
use nalgebra::Vector3;
use protocol::validate::{Gate, Limits};
use protocol::{AttitudeSetpoint, Channel, PlantSample, SensorSample, StageId, flags, lifecycle};
use runtime::clock::monotonic_ns;
use runtime::source::{Schedule, Source, run_source};
use runtime::transport::{Publish, Subscribe, Transport};
use runtime::{Exit, Flow, StageProcess, Stats, Tick};
use serde_json::json;
use std::net::{SocketAddr, UdpSocket};
use std::path::Path;

/// What the bridge sends the vehicle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SetpointKind {
    /// Our outer loop's attitude and thrust (SET_ATTITUDE_TARGET): our cascade flies.
    Attitude,
    /// Our reference's position, velocity and acceleration (SET_POSITION_TARGET_LOCAL_NED):
    /// PX4's own position controller flies the same path.
    Position,
}

/// What the bridge publishes as the vehicle's pose.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum PoseSource {
    /// The autopilot's estimate (ATTITUDE_QUATERNION, LOCAL_POSITION_NED): what a real
    /// vehicle gives.
    Estimate,
    /// A simulator's ground truth (HIL_STATE_QUATERNION, PX4 SITL only): the stand-in for a
    /// motion-capture system, which gives a companion computer the pose without the
    /// autopilot's GPS-grade estimate in between. PX4 still flies its own attitude estimate.
    SimTruth,
}

/// What the bridge forwards to the vehicle's estimator as external vision.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum VisionSource {
    /// Nothing: the vehicle's estimator runs on its own sensors.
    Off,
    /// A simulator's ground truth (HIL_STATE_QUATERNION, PX4 SITL), standing in for a
    /// motion-capture system: the lab's mocap → autopilot EKF2 link.
    SimTruth,
}

/// The bridge's own options (the stage's common ones are `runtime::StageArgs`).
#[derive(clap::Args, Clone, Debug)]
pub struct Options {
    /// UDP address to listen on for the vehicle (PX4 SITL instance N sends its offboard link
    /// to 127.0.0.1:14540+N).
    #[arg(long, default_value = "127.0.0.1:14540")]
    pub listen: SocketAddr,
    /// The vehicle's system id (default: that of the first autopilot heartbeat heard; PX4
    /// SITL instance N is system N + 1).
    #[arg(long)]
    pub target_system: Option<u8>,
    /// What to fly the vehicle with.
    #[arg(long, value_enum, default_value_t = SetpointKind::Attitude)]
    pub setpoint: SetpointKind,
    /// Where the pose comes from.
    #[arg(long, value_enum, default_value_t = PoseSource::Estimate)]
    pub pose: PoseSource,
    /// Normalised thrust that hovers. Read from the vehicle (MPC_THR_HOVER); given here, it
    /// must agree with the vehicle's, or the bridge refuses to fly.
    #[arg(long)]
    pub hover_throttle: Option<f64>,
    /// Rate to ask for ATTITUDE_QUATERNION, LOCAL_POSITION_NED and ATTITUDE_TARGET at, Hz.
    #[arg(long, default_value_t = 250.0)]
    pub pose_rate_hz: f64,
    /// Publish the pose as the vehicle measured it, without bringing it to now by its age.
    #[arg(long)]
    pub no_age_compensation: bool,
    /// Lead ξ_d by the inverse of PX4's attitude gains (MC_ROLL_P, MC_PITCH_P, MC_YAW_P): the
    /// body-rate feed-forward in the one form PX4 applies (see `AttitudeLead`). Off by
    /// default: on SIH it did not lower the tracking error (see docs/px4.md).
    #[arg(long)]
    pub attitude_lead: bool,
    /// Positions as the vehicle reports them (its local NED origin) instead of relative to
    /// where it stood when the bridge first heard it (the path's origin).
    #[arg(long)]
    pub vehicle_origin: bool,
    /// The link is lost after this long without a vehicle heartbeat, ms.
    #[arg(long, default_value_t = 1500)]
    pub link_timeout_ms: u64,
    /// Give up when the vehicle has not answered the parameter read after this long, ms.
    #[arg(long, default_value_t = 5000)]
    pub param_timeout_ms: u64,
    /// Forward a pose to the vehicle's estimator as external vision: ODOMETRY at
    /// `--vision-rate-hz`, stamped on our clock, which PX4 maps to its own by TIMESYNC. PX4
    /// must be booted with EKF2 on vision (docs/px4.md). `sim-truth`: SIH's ground truth as
    /// the motion capture.
    #[arg(long, value_enum, default_value_t = VisionSource::Off)]
    pub vision: VisionSource,
    /// Rate of the forwarded pose, Hz (PX4's EKF2 buffers at most one external-vision sample
    /// per filter update, 10 ms).
    #[arg(long, default_value_t = 100.0)]
    pub vision_rate_hz: f64,
    /// Standard deviation the forwarded position is sent with, m (EKF2 takes the larger of it
    /// and its EKF2_EVP_NOISE, whose own minimum is 0.01).
    #[arg(long, default_value_t = 0.01)]
    pub vision_position_std_m: f64,
    /// Standard deviation the forwarded velocity is sent with, m/s (EKF2: EKF2_EVV_NOISE).
    #[arg(long, default_value_t = 0.05)]
    pub vision_velocity_std_m_s: f64,
    /// Standard deviation the forwarded attitude is sent with, rad (EKF2: EKF2_EVA_NOISE,
    /// whose own minimum is 0.05).
    #[arg(long, default_value_t = 0.05)]
    pub vision_attitude_std_rad: f64,
}

impl Options {
    /// Refuses options out of their range, naming the flag, the value and the range.
    pub fn check(&self) -> Result<()> {
        if let Some(h) = self.hover_throttle
            && !(h > 0.0 && h < 1.0)
        {
            bail!("--hover-throttle {h}: allowed range (0, 1)");
        }
        if !(self.pose_rate_hz > 0.0 && self.pose_rate_hz <= 1000.0) {
            bail!(
                "--pose-rate-hz {}: allowed range (0, 1000]",
                self.pose_rate_hz
            );
        }
        if !(self.vision_rate_hz > 0.0 && self.vision_rate_hz <= 1000.0) {
            bail!(
                "--vision-rate-hz {}: allowed range (0, 1000]",
                self.vision_rate_hz
            );
        }
        for (flag, v, max) in [
            ("--vision-position-std-m", self.vision_position_std_m, 1.0),
            (
                "--vision-velocity-std-m-s",
                self.vision_velocity_std_m_s,
                10.0,
            ),
            (
                "--vision-attitude-std-rad",
                self.vision_attitude_std_rad,
                1.0,
            ),
        ] {
            if !(v > 0.0 && v <= max) {
                bail!("{flag} {v}: allowed range (0, {max}]");
            }
        }
        Ok(())
    }

    /// The standard deviations the forwarded pose is sent with.
    fn vision_noise(&self) -> messages::PoseNoise {
        messages::PoseNoise {
            position_m: self.vision_position_std_m,
            velocity_m_s: self.vision_velocity_std_m_s,
            attitude_rad: self.vision_attitude_std_rad,
        }
    }

    /// Whether the flight needs a simulator's ground truth (to fly on, or to forward).
    fn needs_truth(&self) -> bool {
        self.pose == PoseSource::SimTruth || self.vision == VisionSource::SimTruth
    }
}

/// Our MAVLink identity: an onboard computer.
const OUR_SYSTEM: u8 = 1;
const OUR_COMPONENT: u8 = 191;
/// The hover throttle given on the command line and the vehicle's may differ by this much.
const HOVER_TOLERANCE: f64 = 0.02;
/// The config's mass and the simulated vehicle's (SIH_MASS) may differ by this fraction.
const MASS_TOLERANCE: f64 = 0.02;
/// Parameter reads, message-interval requests and TIMESYNC requests are repeated this often.
const REQUEST_PERIOD_MS: u64 = 250;
/// How often the message intervals are asked for (the command is idempotent; ACKs may be
/// lost or duplicated, so it is simply sent a few times).
const INTERVAL_REQUESTS: u32 = 3;
/// A TIMESYNC answer later than this is not an answer to a recent request.
const MAX_TIMESYNC_RTT_NS: i64 = 100_000_000;
/// A pose older than this is not brought forward (a stale stream is not extrapolated).
const MAX_COMPENSATED_AGE_S: f64 = 0.1;

/// MAVLink message ids asked for.
const ATTITUDE_QUATERNION: u32 = 31;
const LOCAL_POSITION_NED: u32 = 32;
const ATTITUDE_TARGET: u32 = 83;
/// A simulator's ground truth (PX4 SITL: SIH's), for the report only.
const HIL_STATE_QUATERNION: u32 = 115;
/// The vehicle's own TIMESYNC requests, which we answer.
const TIMESYNC: u32 = 111;
/// The rate the vehicle is asked to send its TIMESYNC requests at when a pose is forwarded:
/// PX4 maps a forwarded pose's stamp by its clock offset only once 500 answers have tuned its
/// filter (`Timesync::CONVERGENCE_WINDOW`; before, it stamps the pose at its arrival), which
/// at its default 10 Hz takes 50 s, at this rate 5 s.
const VEHICLE_TIMESYNC_HZ: f64 = 100.0;

/// ArduPilot SITL's ground truth (SIM_STATE).
const SIM_STATE: u32 = 108;
/// ArduCopter's take-off (position targets in GUIDED) begins when the reference is this high, m.
const TAKEOFF_START_M: f64 = 0.05;
/// ... to the altitude the reference reaches this much later, s; position targets wait as long.
const TAKEOFF_LOOKAHEAD_S: f64 = 4.0;

/// How many parameter roles there are: the indices below.
const ROLES: usize = 8;
/// The vehicle's parameters the bridge reads, by role (indices below), for each autopilot:
/// the hover throttle (required), the simulated mass and drag (PX4's SIH only), the attitude
/// gains (required for the attitude lead), and ArduCopter's two settings that decide what its
/// SET_ATTITUDE_TARGET thrust means (required there).
const PX4_PARAMS: [Option<&str>; ROLES] = [
    Some("MPC_THR_HOVER"),
    Some("SIH_MASS"),
    Some("SIH_KDV"),
    Some("MC_ROLL_P"),
    Some("MC_PITCH_P"),
    Some("MC_YAW_P"),
    None,
    None,
];
const ARDUPILOT_PARAMS: [Option<&str>; ROLES] = [
    Some("MOT_THST_HOVER"),
    None,
    None,
    Some("ATC_ANG_RLL_P"),
    Some("ATC_ANG_PIT_P"),
    Some("ATC_ANG_YAW_P"),
    Some("GUID_OPTIONS"),
    Some("ATC_ANGLE_BOOST"),
];
const HOVER: usize = 0;
const MASS: usize = 1;
const DRAG: usize = 2;
const GAINS: std::ops::Range<usize> = 3..6;
/// GUID_OPTIONS: its bit 3 makes SET_ATTITUDE_TARGET's thrust a thrust; without it ArduCopter
/// reads it as a climb rate (0.5 = hold altitude).
const THRUST_OPTION: usize = 6;
const GUID_OPTIONS_THRUST_AS_THRUST: u32 = 1 << 3;
/// ATC_ANGLE_BOOST: when on, ArduCopter divides the thrust by the cosine of the tilt, which
/// our law's thrust (the whole vector's magnitude) already is.
const ANGLE_BOOST: usize = 7;

/// The parameter names of `autopilot`'s roles.
fn params_of(autopilot: Autopilot) -> &'static [Option<&'static str>; ROLES] {
    match autopilot {
        Autopilot::Px4 => &PX4_PARAMS,
        Autopilot::ArduPilot => &ARDUPILOT_PARAMS,
    }
}
/// The config's linear drag and the simulated vehicle's (SIH_KDV) may differ by this, N·s/m.
const DRAG_TOLERANCE: f64 = 0.05;

/// Running statistics of one quantity, allocation-free.
#[derive(Clone, Copy, Debug, Default)]
struct Stat {
    n: u64,
    sum: f64,
    sum_sq: f64,
    max: f64,
}

impl Stat {
    fn add(&mut self, x: f64) {
        self.n += 1;
        self.sum += x;
        self.sum_sq += x * x;
        self.max = self.max.max(x);
    }
    fn json(&self) -> serde_json::Value {
        let n = self.n.max(1) as f64;
        json!({ "n": self.n, "mean": self.sum / n, "rms": (self.sum_sq / n).sqrt(), "max": self.max })
    }
}

/// What the flight showed of the link, for the report.
#[derive(Default)]
struct Report {
    phase_s: Vec<(String, f64)>,
    /// The values of the parameter roles as the vehicle answered them.
    params: [Option<f64>; ROLES],
    origin_ned: Option<[f64; 3]>,
    acks: Vec<(u32, u32, f64)>,
    duplicate_acks: u64,
    position_age_ms: Stat,
    attitude_age_ms: Stat,
    /// PX4's attitude setpoint (ATTITUDE_TARGET) against the newest we sent, deg.
    target_vs_ours_deg: Stat,
    /// The vehicle's attitude against PX4's attitude setpoint, deg.
    attitude_vs_target_deg: Stat,
    /// The vehicle's tilt, deg.
    tilt_deg: Stat,
    /// Against a simulator's ground truth (HIL_STATE_QUATERNION), over the config's summary
    /// window: the distance from the reference, m, and the tilt, deg.
    truth_error_m: Stat,
    truth_tilt_deg: Stat,
    truth_origin: Option<[f64; 3]>,
    /// The last ground-truth sample taken (PX4 repeats it at the stream rate).
    last_truth: Option<([f64; 3], [f32; 4])>,
    flying_from_ms: Option<u64>,
    /// CLOCK_MONOTONIC of the last setpoint sent, ns.
    last_setpoint_ns: Option<u64>,
    flying_until_ms: u64,
    counts_at_flying: [u64; 4],
    /// PX4's thrust setpoint (ATTITUDE_TARGET.thrust, normalised) while flying: ours relayed,
    /// or its own position controller's.
    thrust_normalised: Stat,
    /// The vehicle's TIMESYNC requests we answered (how it maps our clock to its own).
    timesync_answered: u64,
    /// External-vision samples forwarded: in all, and while flying.
    vision_sent: u64,
    vision_sent_flying: u64,
    /// The vehicle's estimate (brought to the sample's time by its age) against the
    /// external-vision sample forwarded, m: how closely its estimator follows the pose given.
    estimate_vs_vision_m: Stat,
}

impl Report {
    /// A COMMAND_ACK at `now_ms`: kept once per (command, result), a refusal said.
    fn ack(&mut self, command: u32, result: u32, now_ms: u64) {
        let t = now_ms as f64 / 1e3;
        if self
            .acks
            .iter()
            .any(|&(c, r, _)| (c, r) == (command, result))
        {
            self.duplicate_acks += 1;
            return;
        }
        if result != RESULT_ACCEPTED {
            eprintln!(
                "mavlink-bridge: t = {t:.3} s: the vehicle refused command {command} (MAV_RESULT {result})"
            );
        }
        self.acks.push((command, result, t));
    }
}

fn angle_deg(a: &[f32; 4], b: &[f32; 4]) -> f64 {
    let q = |x: &[f32; 4]| vehicle::kinematics::quaternion(&x.map(f64::from));
    q(a).angle_to(&q(b)).to_degrees()
}

fn tilt_deg(q_ned_frd: &[f64; 4]) -> f64 {
    // body z (down) against world z (down)
    let q = vehicle::kinematics::quaternion(q_ned_frd);
    (q * Vector3::z()).z.clamp(-1.0, 1.0).acos().to_degrees()
}

/// The bridge between the flight's transport `X` and one vehicle: what it keeps across ticks.
pub struct Bridge<'a, X: Transport> {
    o: &'a Options,
    cfg: &'a FlightConfig,
    /// The config file, for the messages that name it.
    config_path: &'a Path,
    truth: X::Tx<PlantSample>,
    sensors: X::Tx<SensorSample>,
    setpoints: X::Rx<AttitudeSetpoint>,
    sock: UdpSocket,
    params: vehicle::params::VehicleParams,
    trajectory: outer_loop::trajectory::Trajectory,
    yaw: f64,
    to: Target,
    link: Offboard,
    thrust: Option<ThrustMap>,
    vehicle: Vehicle,
    sync: TimeSync,
    report: Report,
    peer: Option<SocketAddr>,
    gate: Gate,
    limits: Limits,
    newest: Option<AttitudeSetpoint>,
    last_sent_q: Option<[f32; 4]>,
    seq: u8,
    buf: [u8; 2048],
    frame: [u8; mavlink::MAX_FRAME_SIZE],
    /// CLOCK_MONOTONIC at tick 0, ns.
    start: u64,
    euler: Vector3<f64>,
    reported: Phase,
    last_request_ms: Option<u64>,
    first_heard_ms: Option<u64>,
    interval_requests: u32,
    timesync_reply: Option<i64>,
    last_target_ms: u32,
    lead: AttitudeLead,
    /// The vehicle's local NED position of the path's origin.
    origin: [f64; 3],
    /// CLOCK_MONOTONIC slot of the next external-vision sample, ns.
    next_vision_ns: Option<u64>,
    /// How many ground-truth messages had come when the last was forwarded.
    truths_forwarded: u64,
    /// When MAV_CMD_NAV_TAKEOFF was last sent (ArduCopter, position targets), ms.
    last_takeoff_ms: Option<u64>,
}

impl<'a, X: Transport> Bridge<'a, X> {
    /// The bridge of `o` on `x`, its UDP socket bound, nothing sent yet.
    pub fn open(
        x: &X,
        o: &'a Options,
        cfg: &'a FlightConfig,
        config_path: &'a Path,
        start: u64,
    ) -> Result<Self> {
        let consumer = StageId::Plant.name();
        let sock = UdpSocket::bind(o.listen)
            .with_context(|| format!("--listen {}: cannot bind", o.listen))?;
        sock.set_nonblocking(true)?;
        let mut link = Offboard::new(Timing {
            link_timeout_ms: o.link_timeout_ms,
            ..Timing::default()
        });
        // nothing streams before the hover throttle is known
        link.ready = false;
        Ok(Self {
            o,
            cfg,
            config_path,
            truth: x.publisher(Channel::Truth)?,
            sensors: x.publisher(Channel::Sensors)?,
            setpoints: x.subscriber(Channel::Setpoint, consumer, false)?,
            sock,
            params: cfg.vehicle_params(),
            trajectory: cfg.trajectory.build(),
            yaw: cfg.trajectory.yaw_rad(),
            to: Target {
                system: o.target_system.unwrap_or(0),
                component: 1,
            },
            link,
            thrust: None,
            vehicle: Vehicle::flying(o.setpoint == SetpointKind::Position),
            sync: TimeSync::default(),
            report: Report::default(),
            peer: None,
            gate: Gate::new(),
            limits: cfg.limits(),
            newest: None,
            last_sent_q: None,
            seq: 0,
            buf: [0; 2048],
            frame: [0; mavlink::MAX_FRAME_SIZE],
            start,
            euler: Vector3::zeros(),
            reported: Phase::WaitVehicle,
            last_request_ms: None,
            first_heard_ms: None,
            interval_requests: 0,
            timesync_reply: None,
            last_target_ms: 0,
            lead: AttitudeLead::default(),
            origin: [0.0; 3],
            next_vision_ns: None,
            truths_forwarded: 0,
            last_takeoff_ms: None,
        })
    }

    /// The vehicle's messages since the last tick; the vehicle's status if it was heard.
    fn hear(&mut self, now_ms: u64) -> Option<VehicleStatus> {
        let mut heard = None;
        while let Ok((n, from)) = self.sock.recv_from(&mut self.buf) {
            self.peer.get_or_insert(from);
            let (vehicle, to, sync, report) = (
                &mut self.vehicle,
                &mut self.to,
                &mut self.sync,
                &mut self.report,
            );
            let named = self.o.target_system.is_some();
            let reply = &mut self.timesync_reply;
            let names = params_of(vehicle.autopilot.unwrap_or_default());
            messages::for_each_with_header(&self.buf[..n], |h, msg| match vehicle.take(msg) {
                Heard::Status(s) => {
                    // the vehicle: the first autopilot heard, unless named
                    if !named && to.system == 0 {
                        to.system = h.system_id;
                        eprintln!("mavlink-bridge: flying system {}", h.system_id);
                    }
                    if h.system_id == to.system {
                        heard = Some(s);
                    }
                }
                Heard::TimesyncReply { tc1, ts1 } => {
                    sync.take(tc1, ts1, monotonic_ns() as i64, MAX_TIMESYNC_RTT_NS);
                }
                Heard::TimesyncRequest { ts1 } => *reply = Some(ts1),
                Heard::Param { id, value } => {
                    if let Some(i) = names
                        .iter()
                        .position(|n| n.is_some_and(|n| param_is(&id, n)))
                    {
                        report.params[i] = Some(f64::from(value));
                    }
                }
                Heard::Ack { command, result } => report.ack(command, result, now_ms),
                _ => {}
            });
        }
        if heard.is_some() {
            self.first_heard_ms.get_or_insert(now_ms);
        }
        heard
    }

    /// Whether the vehicle's parameter `i` must be read before anything streams.
    fn needed(&self, i: usize) -> bool {
        let ardupilot = self.autopilot() == Autopilot::ArduPilot;
        i == HOVER
            || (self.o.attitude_lead && GAINS.contains(&i))
            || (ardupilot && self.o.setpoint == SetpointKind::Attitude && i >= THRUST_OPTION)
    }

    /// The autopilot heard (PX4 until one is).
    fn autopilot(&self) -> Autopilot {
        self.vehicle.autopilot.unwrap_or_default()
    }

    /// The name of parameter role `i` on this vehicle's autopilot.
    fn param_name(&self, i: usize) -> &'static str {
        params_of(self.autopilot())[i].unwrap_or("?")
    }

    /// The vehicle's parameters, checked against the config once all are known: the thrust
    /// map (and the attitude lead) from them, or an error naming what contradicts.
    fn check_vehicle(&mut self) -> Result<()> {
        let known = (0..ROLES).all(|i| !self.needed(i) || self.report.params[i].is_some());
        let (Some(h), true, None) = (self.report.params[HOVER], known, self.thrust) else {
            return Ok(());
        };
        let (params, config) = (&self.params, self.config_path.display());
        if let Some(given) = self.o.hover_throttle
            && (given - h).abs() > HOVER_TOLERANCE
        {
            bail!(
                "--hover-throttle {given} contradicts the vehicle's {} {h:.3} (allowed difference {HOVER_TOLERANCE}): drop the flag to use the vehicle's value, or set the parameter",
                self.param_name(HOVER)
            );
        }
        if self.needed(THRUST_OPTION) {
            let options = self.report.params[THRUST_OPTION].unwrap_or(0.0) as u32;
            if options & GUID_OPTIONS_THRUST_AS_THRUST == 0 {
                bail!(
                    "the vehicle's GUID_OPTIONS is {options}: bit 3 ({GUID_OPTIONS_THRUST_AS_THRUST}) must be set, or ArduCopter reads SET_ATTITUDE_TARGET's thrust as a climb rate (set GUID_OPTIONS {}, e.g. AP_PARAM_GUID_OPTIONS={} at boot)",
                    options | GUID_OPTIONS_THRUST_AS_THRUST,
                    options | GUID_OPTIONS_THRUST_AS_THRUST
                );
            }
            let boost = self.report.params[ANGLE_BOOST].unwrap_or(0.0);
            if boost != 0.0 {
                bail!(
                    "the vehicle's ATC_ANGLE_BOOST is {boost}: ArduCopter would divide our thrust by the cosine of the tilt, and it is already the whole thrust (set ATC_ANGLE_BOOST 0, e.g. AP_PARAM_ATC_ANGLE_BOOST=0 at boot)"
                );
            }
        }
        if let Some(m) = self.report.params[MASS]
            && (m - params.mass).abs() > MASS_TOLERANCE * m
        {
            bail!(
                "vehicle.mass_kg = {} in {config}, but the vehicle's {} is {m:.3} kg (allowed difference {:.0} %): the outer loop's thrust in newtons would be mapped wrongly",
                params.mass,
                self.param_name(MASS),
                MASS_TOLERANCE * 100.0
            );
        }
        if let Some(c) = self.report.params[DRAG]
            && (c - params.linear_drag).abs() > DRAG_TOLERANCE
        {
            bail!(
                "vehicle.linear_drag_n_s_m = {} in {config}, but the vehicle's {} is {c:.3} N s/m (allowed difference {DRAG_TOLERANCE}): the law would not model the drag the vehicle flies with",
                params.linear_drag,
                self.param_name(DRAG)
            );
        }
        eprintln!(
            "mavlink-bridge: the vehicle's {} is {h:.3}",
            self.param_name(HOVER)
        );
        if self.o.attitude_lead {
            let [r, p, y] = [GAINS.start, GAINS.start + 1, GAINS.start + 2]
                .map(|i| self.report.params[i].unwrap_or(0.0));
            self.lead = AttitudeLead::from_gains(r, p, y);
            let s = self.lead.seconds;
            eprintln!(
                "mavlink-bridge: attitude lead {:.3}/{:.3}/{:.3} s (1 / {}, {}, {})",
                s[0],
                s[1],
                s[2],
                self.param_name(GAINS.start),
                self.param_name(GAINS.start + 1),
                self.param_name(GAINS.start + 2)
            );
        }
        self.thrust = Some(ThrustMap {
            hover_n: params.mass * params.g,
            hover_normalised: h,
        });
        Ok(())
    }

    /// Whether the link may stream, or an error when the vehicle has not given what the
    /// flight needs within `--param-timeout-ms`. Nothing streams before the pose flown on is
    /// heard, and the stream's clock (PX4 takes offboard only after setpoints have streamed)
    /// starts with the first setpoint there is to send: an attitude setpoint from the outer
    /// loop, or the bridge's own trajectory.
    fn ready(&self, now_ms: u64) -> Result<bool> {
        let o = self.o;
        let posed = !o.needs_truth() || self.vehicle.ground_truth.is_some();
        let something_to_send = o.setpoint == SetpointKind::Position || self.newest.is_some();
        let late = self
            .first_heard_ms
            .is_some_and(|t0| now_ms > t0 + o.param_timeout_ms);
        if !posed && late {
            let flag = if o.pose == PoseSource::SimTruth {
                "--pose sim-truth"
            } else {
                "--vision sim-truth"
            };
            bail!(
                "{flag}: the vehicle sent no ground truth (HIL_STATE_QUATERNION, SIM_STATE) within {} ms (--param-timeout-ms): only a simulator (PX4 SITL, ArduPilot SITL) sends one; fly a real vehicle with --pose estimate and forward its motion capture instead",
                o.param_timeout_ms
            );
        }
        if self.thrust.is_none() && late {
            let missing: Vec<&str> = (0..ROLES)
                .filter(|&i| self.needed(i) && self.report.params[i].is_none())
                .map(|i| self.param_name(i))
                .collect();
            bail!(
                "the vehicle did not answer the read of {} within {} ms (--param-timeout-ms)",
                missing.join(", "),
                o.param_timeout_ms
            );
        }
        Ok(self.thrust.is_some() && posed && something_to_send)
    }

    /// A change of the handshake's phase, said and reported.
    fn note_phase(&mut self, k: u64, now_ms: u64) {
        if self.link.phase == self.reported {
            return;
        }
        let t = k as f64 / self.cfg.controller.rate_hz;
        eprintln!("mavlink-bridge: t = {t:.3} s: {:?}", self.link.phase);
        let name = match self.link.phase {
            Phase::Streaming { .. } => "streaming",
            Phase::RequestOffboard => "request_offboard",
            Phase::RequestArm => "offboard",
            Phase::Flying => "flying",
            Phase::Lost => "lost",
            Phase::WaitVehicle => "wait_vehicle",
        };
        self.report.phase_s.push((name.to_string(), t));
        if self.link.phase == Phase::Flying {
            self.report.flying_from_ms = Some(now_ms);
            self.report.counts_at_flying = self.vehicle.counts;
        }
        self.reported = self.link.phase;
    }

    /// Sends `m` to the vehicle (a lost datagram is a late setpoint: the handshake and PX4's
    /// timeouts cover it).
    fn send(&mut self, m: &mavlink::common::MavMessage) {
        let Some(to_addr) = self.peer else { return };
        let h = MavHeader {
            system_id: OUR_SYSTEM,
            component_id: OUR_COMPONENT,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let n = messages::encode_into(h, m, &mut self.frame);
        let _ = self.sock.send_to(&self.frame[..n], to_addr);
    }

    /// What this tick sends: the handshake's `actions`, the periodic requests, the setpoint.
    fn talk(&mut self, actions: Actions, k: u64, now_ms: u64, now_ns: u64) {
        if self.peer.is_none() {
            return;
        }
        let to = self.to;
        if actions.heartbeat {
            self.send(&messages::heartbeat());
        }
        if let Some(ts1) = self.timesync_reply.take() {
            self.send(&messages::timesync_reply(monotonic_ns() as i64, ts1, to));
            self.report.timesync_answered += 1;
        }
        let due = self
            .last_request_ms
            .is_none_or(|l| now_ms >= l + REQUEST_PERIOD_MS);
        if due && self.first_heard_ms.is_some() {
            self.request(now_ms);
        }
        if actions.setpoint {
            self.send_setpoint(k, now_ms, now_ns);
        }
        if actions.set_offboard {
            let position = self.o.setpoint == SetpointKind::Position;
            self.send(&messages::set_offboard(to, self.autopilot(), position));
        }
        if actions.arm {
            self.send(&messages::arm(to));
        }
    }

    /// The periodic requests: TIMESYNC, the parameters until known, the message intervals.
    fn request(&mut self, now_ms: u64) {
        let to = self.to;
        self.last_request_ms = Some(now_ms);
        self.send(&messages::timesync_request(monotonic_ns() as i64, to));
        if self.thrust.is_none() {
            for name in params_of(self.autopilot()).iter().flatten() {
                self.send(&messages::param_request_read(to, name));
            }
        }
        if self.interval_requests < INTERVAL_REQUESTS {
            self.interval_requests += 1;
            let us = (1e6 / self.o.pose_rate_hz) as f32;
            let truth = match self.autopilot() {
                Autopilot::Px4 => HIL_STATE_QUATERNION,
                Autopilot::ArduPilot => SIM_STATE,
            };
            for id in [
                ATTITUDE_QUATERNION,
                LOCAL_POSITION_NED,
                ATTITUDE_TARGET,
                truth,
            ] {
                self.send(&messages::set_message_interval(to, id, us));
            }
            if self.o.vision != VisionSource::Off {
                let us = (1e6 / VEHICLE_TIMESYNC_HZ) as f32;
                self.send(&messages::set_message_interval(to, TIMESYNC, us));
            }
        }
    }

    /// The setpoint of tick `k`: our outer loop's attitude, or our reference's position.
    fn send_setpoint(&mut self, k: u64, now_ms: u64, now_ns: u64) {
        let to = self.to;
        match (self.o.setpoint, self.newest, self.thrust) {
            (SetpointKind::Attitude, Some(sp), Some(map)) => {
                let target = attitude_target_led(&sp, &map, &self.lead);
                self.last_sent_q = Some(target.q);
                self.send(&messages::set_attitude_target(&target, to, now_ms as u32));
            }
            (SetpointKind::Position, _, Some(_)) => {
                let t = k as f64 / self.cfg.controller.rate_hz;
                if self.autopilot() == Autopilot::ArduPilot && self.ardupilot_takeoff(t, now_ms) {
                    return;
                }
                let r = self.trajectory.sample(t, self.yaw);
                let mut target = position_target(&[r.pos[0], r.pos[1], r.pos[2]], r.yaw[0]);
                for (p, o) in target.position.iter_mut().zip(self.origin) {
                    *p += o;
                }
                self.send(&messages::set_position_target(&target, to, now_ms as u32));
            }
            _ => return,
        }
        self.report.last_setpoint_ns = Some(now_ns);
    }

    /// ArduCopter in GUIDED leaves the ground only by MAV_CMD_NAV_TAKEOFF: once flying and the
    /// reference at `t` rises, it is asked (until accepted) for the altitude the reference
    /// reaches `TAKEOFF_LOOKAHEAD_S` later, and position targets wait that long (one sent on
    /// the ground ends the take-off there). True while they wait.
    fn ardupilot_takeoff(&mut self, t: f64, now_ms: u64) -> bool {
        if self.link.phase != Phase::Flying {
            return false;
        }
        let accepted_s = self
            .report
            .acks
            .iter()
            .find(|&&(c, r, _)| c == MavCmd::MAV_CMD_NAV_TAKEOFF as u32 && r == RESULT_ACCEPTED)
            .map(|a| a.2);
        if let Some(at) = accepted_s {
            return (now_ms as f64) * 1e-3 < at + TAKEOFF_LOOKAHEAD_S;
        }
        if self.trajectory.sample(t, self.yaw).pos[0].z < TAKEOFF_START_M {
            return false;
        }
        if self
            .last_takeoff_ms
            .is_none_or(|l| now_ms >= l + REQUEST_PERIOD_MS)
        {
            self.last_takeoff_ms = Some(now_ms);
            let alt = self
                .trajectory
                .sample(t + TAKEOFF_LOOKAHEAD_S, self.yaw)
                .pos[0]
                .z;
            self.send(&messages::takeoff(self.to, alt as f32));
        }
        true
    }

    /// How PX4 follows: its attitude setpoint against ours, its attitude against its setpoint;
    /// and, from a simulator's ground truth, where the vehicle really is against the reference.
    fn follow(&mut self, now_ms: u64, now_ns: u64) {
        let r = &mut self.report;
        if self.link.phase == Phase::Flying
            && let (Some(target), Some(pose)) = (&self.vehicle.attitude_target, self.vehicle.pose())
            && target.time_boot_ms != self.last_target_ms
        {
            self.last_target_ms = target.time_boot_ms;
            if let Some(ours) = self
                .last_sent_q
                .filter(|_| self.o.setpoint == SetpointKind::Attitude)
            {
                r.target_vs_ours_deg.add(angle_deg(&target.q, &ours));
            }
            let q = pose.q.map(|x| x as f32);
            r.attitude_vs_target_deg.add(angle_deg(&q, &target.q));
            r.thrust_normalised.add(f64::from(target.thrust));
            r.tilt_deg.add(tilt_deg(&pose.q));
            r.flying_until_ms = now_ms;
        }
        // PX4 stamps this stream with time_usec = 0 and may send a sample again (a vehicle at
        // rest): a new sample is one that changed, timed at its arrival on our clock (its age,
        // a few ms, is not known; at this path's 0.8 m/s that is a bias of about a centimetre)
        if let Some(h) = &self.vehicle.ground_truth
            && r.last_truth != Some((h.geodetic, h.q))
        {
            r.last_truth = Some((h.geodetic, h.q));
            let geo = h.geodetic;
            let origin = *r.truth_origin.get_or_insert(geo);
            let t = (now_ns - self.start) as f64 * 1e-9;
            let [w0, w1] = self.cfg.summary.window_s;
            if (w0..=w1).contains(&t) {
                let truth = ned_enu(&Vector3::from(ned_of_geodetic(origin, geo)));
                let reference = self.trajectory.sample(t, self.yaw);
                r.truth_error_m.add((reference.pos[0] - truth).norm());
                r.truth_tilt_deg.add(tilt_deg(&h.q.map(f64::from)));
            }
        }
        // a motion-capture system streams at rest too: each HIL_STATE_QUATERNION that came
        // (changed or not) may be forwarded, none twice, so a stalled stream is not repeated
        let truths = self.vehicle.counts[3];
        if self.o.vision == VisionSource::SimTruth && truths > self.truths_forwarded {
            self.forward_vision(now_ns, truths);
        }
    }

    /// Forwards the newest ground truth (the `truths`-th message) to the vehicle's estimator
    /// as external vision (ODOMETRY, relative to where the vehicle first was), at
    /// `--vision-rate-hz` on average, stamped with this tick on our clock, within a control
    /// period of its arrival (HIL_STATE_QUATERNION carries no time: its transport age, a few
    /// ms, is the stamp's error). After a gap the next sample goes out at once, never a burst.
    fn forward_vision(&mut self, now_ns: u64, truths: u64) {
        let period_ns = (1e9 / self.o.vision_rate_hz) as u64;
        match self.next_vision_ns {
            Some(slot) if now_ns < slot => return,
            Some(slot) if now_ns < slot + period_ns => self.next_vision_ns = Some(slot + period_ns),
            _ => self.next_vision_ns = Some(now_ns + period_ns),
        }
        let Some(origin) = self.report.truth_origin else {
            return;
        };
        let Some(vision) = self.vehicle.ground_truth_pose(origin) else {
            return;
        };
        self.truths_forwarded = truths;
        self.send(&messages::odometry(
            &vision,
            now_ns / 1_000,
            &self.o.vision_noise(),
            0,
        ));
        let r = &mut self.report;
        r.vision_sent += 1;
        if self.link.phase != Phase::Flying {
            return;
        }
        r.vision_sent_flying += 1;
        // the estimate at the sample's time: brought forward by its age on our clock
        if let Some(estimate) = self.vehicle.pose() {
            let age = self
                .sync
                .to_ours(i64::from(estimate.position_time_boot_ms) * 1_000_000)
                .map(|t| (now_ns as i64 - t) as f64 * 1e-9)
                .filter(|a| (0.0..=MAX_COMPENSATED_AGE_S).contains(a))
                .unwrap_or(0.0);
            let e = estimate.predicted(age, 0.0);
            let d = Vector3::from(e.position) - Vector3::from(vision.position);
            r.estimate_vs_vision_m.add(d.norm());
        }
    }

    /// The pose to publish this tick, relative to the path's origin and brought to now by its
    /// age (unless `--no-age-compensation`); `None` before one is heard.
    fn pose_now(&mut self, now_ns: u64) -> Option<PoseNed> {
        let mut measured = match self.o.pose {
            PoseSource::Estimate => self.vehicle.pose(),
            PoseSource::SimTruth => self
                .report
                .truth_origin
                .and_then(|o| self.vehicle.ground_truth_pose(o)),
        }?;
        // the path's origin: where the vehicle stood when first heard
        if !self.o.vehicle_origin && self.report.origin_ned.is_none() {
            self.report.origin_ned = Some(measured.position);
            self.origin = measured.position;
        }
        for (p, o) in measured.position.iter_mut().zip(self.origin) {
            *p -= o;
        }
        // the ground truth carries no time: its age is not known
        let timed = self.o.pose == PoseSource::Estimate;
        let sync = &self.sync;
        let age = |time_boot_ms: u32| {
            sync.to_ours(i64::from(time_boot_ms) * 1_000_000)
                .filter(|_| timed)
                .map(|t| (now_ns as i64 - t) as f64 * 1e-9)
        };
        let pos_age = age(measured.position_time_boot_ms);
        let att_age = age(measured.attitude_time_boot_ms);
        if self.link.phase == Phase::Flying {
            pos_age.inspect(|&s| self.report.position_age_ms.add(s * 1e3));
            att_age.inspect(|&s| self.report.attitude_age_ms.add(s * 1e3));
        }
        let usable = |a: Option<f64>| {
            a.filter(|a| (0.0..=MAX_COMPENSATED_AGE_S).contains(a))
                .unwrap_or(0.0)
        };
        Some(if self.o.no_age_compensation {
            measured
        } else {
            measured.predicted(usable(pos_age), usable(att_age))
        })
    }

    /// Publishes `pose` as tick `t`'s truth (and an empty sensor sample of the same cycle).
    fn publish(&mut self, stats: &mut Stats, t: Tick, pose: &PoseNed) -> Result<()> {
        let rate = self.cfg.controller.rate_hz;
        let e = state_estimate(pose, t.k, t.k as f64 / rate, &self.euler);
        self.euler = Vector3::from(e.euler);
        let now = monotonic_ns();
        let mut s = PlantSample {
            header: e.header,
            position: e.position,
            velocity: e.velocity,
            euler: e.euler,
            euler_rates: e.euler_rates,
            quaternion: e.quaternion,
            ..Default::default()
        };
        s.header.sequence = t.k;
        s.header.stage = StageId::Plant.wire();
        (s.header.scheduled_time_ns, s.header.wake_time_ns) = (t.deadline_ns, now);
        if self.link.phase == Phase::Lost {
            s.header.flags |= flags::FAILSAFE;
        }
        let mut m = SensorSample {
            header: s.header,
            ..Default::default()
        };
        (s.header.publish_time_ns, s.header.source_time_ns) = (now, now);
        (m.header.publish_time_ns, m.header.source_time_ns) = (now, now);
        self.sensors.send(&m)?;
        self.truth.send(&s)?;
        stats.cycles += 1;
        Ok(())
    }

    /// Writes the report (`mavlink-bridge.json`) into `out`.
    pub fn write_report(&self, out: &Path) -> Result<()> {
        write_report(out, self.o, &self.report, &self.vehicle, &self.sync)
    }
}

impl<X: Transport> Source for Bridge<'_, X> {
    type Error = anyhow::Error;

    fn tick(&mut self, stats: &mut Stats, t: Tick) -> Result<Flow> {
        let now_ns = t.wake_ns;
        let now_ms = (now_ns - self.start) / 1_000_000;
        let heard = self.hear(now_ms);
        while let Some(sp) = self.setpoints.try_next()? {
            if stats.admit(&mut self.gate, &sp, &self.limits, monotonic_ns()) {
                self.newest = Some(sp);
            }
        }
        self.check_vehicle()?;
        self.link.ready = self.ready(now_ms)?;
        let actions = self.link.tick(now_ms, heard);
        self.note_phase(t.k, now_ms);
        self.talk(actions, t.k, now_ms, now_ns);
        self.follow(now_ms, now_ns);
        if let Some(pose) = self.pose_now(now_ns) {
            self.publish(stats, t, &pose)?;
        }
        Ok(Flow::Continue)
    }
}

/// Runs the bridge of `o` as the process `p` on transport `x` for the flight of `cfg` (read
/// from `config_path`), and writes its report into `out`.
pub fn run<X: Transport>(
    p: &mut StageProcess,
    x: &X,
    o: &Options,
    cfg: &FlightConfig,
    config_path: &Path,
    out: Option<&Path>,
) -> Result<Exit> {
    o.check()?;
    let start = monotonic_ns();
    let mut bridge = Bridge::open(x, o, cfg, config_path, start)?;
    p.beat(lifecycle::READY);
    let schedule = Schedule {
        start_ns: start,
        period_ns: (1e9 / cfg.controller.rate_hz).round() as u64,
        ticks: 0..=cfg.cycles(),
        // after a stall the vehicle gets the newest setpoint, never a burst of old ones
        late: runtime::Late::Skip,
    };
    let exit = run_source(p, &schedule, &mut bridge)?;
    if let Some(out) = out {
        bridge.write_report(out)?;
    }
    Ok(exit)
}

fn write_report(
    out: &std::path::Path,
    args: &Options,
    r: &Report,
    vehicle: &Vehicle,
    sync: &TimeSync,
) -> Result<()> {
    let flying_s = r
        .flying_from_ms
        .map(|f| r.flying_until_ms.saturating_sub(f) as f64 / 1e3)
        .unwrap_or(0.0);
    let rate = |i: usize| {
        if flying_s > 0.0 {
            (vehicle.counts[i] - r.counts_at_flying[i]) as f64 / flying_s
        } else {
            0.0
        }
    };
    let best = sync.best();
    let command_name = |c: u32| mav_cmd_name(c).unwrap_or_else(|| format!("{c}"));
    let report = json!({
        "autopilot": format!("{:?}", vehicle.autopilot.unwrap_or_default()).to_lowercase(),
        "setpoint": format!("{:?}", args.setpoint).to_lowercase(),
        "phases_s": r.phase_s.iter().map(|(n, t)| json!({ "phase": n, "t": t })).collect::<Vec<_>>(),
        "vehicle": {
            "hover_throttle": r.params[HOVER],
            "mass_kg": r.params[MASS],
            "linear_drag_n_s_m": r.params[DRAG],
            "parameters": params_of(vehicle.autopilot.unwrap_or_default()).iter().zip(r.params).filter_map(|(n, v)| Some((n.as_ref()?.to_string(), json!(v)))).collect::<serde_json::Map<_, _>>(),
        },
        "attitude_lead": args.attitude_lead,
        "origin_ned_m": r.origin_ned,
        "acks": r.acks.iter().map(|&(c, res, t)| json!({ "command": command_name(c), "result": res, "t": t })).collect::<Vec<_>>(),
        "duplicate_acks": r.duplicate_acks,
        "pose_rate_hz_requested": args.pose_rate_hz,
        "pose_rate_hz_achieved": {
            "attitude_quaternion": rate(0),
            "local_position_ned": rate(1),
            "attitude_target": rate(2),
        },
        "flying_s": flying_s,
        "last_setpoint_monotonic_ns": r.last_setpoint_ns,
        "timesync": {
            "samples": sync.samples,
            "offset_ns": best.map(|b| b.offset_ns),
            "best_rtt_us": best.map(|b| b.rtt_ns as f64 / 1e3),
            "vehicle_requests_answered": r.timesync_answered,
        },
        "age_compensation": !args.no_age_compensation,
        "position_age_ms": r.position_age_ms.json(),
        "attitude_age_ms": r.attitude_age_ms.json(),
        "px4_target_vs_ours_deg": r.target_vs_ours_deg.json(),
        "attitude_vs_px4_target_deg": r.attitude_vs_target_deg.json(),
        "tilt_deg": r.tilt_deg.json(),
        "px4_thrust_normalised": r.thrust_normalised.json(),
        "vision": {
            "source": format!("{:?}", args.vision).to_lowercase(),
            "rate_hz_requested": args.vision_rate_hz,
            "sent": r.vision_sent,
            "rate_hz_achieved": if flying_s > 0.0 { r.vision_sent_flying as f64 / flying_s } else { 0.0 },
            "std": {
                "position_m": args.vision_position_std_m,
                "velocity_m_s": args.vision_velocity_std_m_s,
                "attitude_rad": args.vision_attitude_std_rad,
            },
            "estimate_vs_vision_m": r.estimate_vs_vision_m.json(),
        },
        "ground_truth": {
            "messages": vehicle.counts[3],
            "error_m": r.truth_error_m.json(),
            "tilt_deg": r.truth_tilt_deg.json(),
        },
    });
    let path = out.join("mavlink-bridge.json");
    std::fs::create_dir_all(out)?;
    std::fs::write(&path, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// The MAV_CMD name of a command number, for the report.
fn mav_cmd_name(c: u32) -> Option<String> {
    [
        MavCmd::MAV_CMD_DO_SET_MODE,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        MavCmd::MAV_CMD_NAV_TAKEOFF,
    ]
    .into_iter()
    .find(|m| *m as u32 == c)
    .map(|m| format!("{m:?}"))
}
