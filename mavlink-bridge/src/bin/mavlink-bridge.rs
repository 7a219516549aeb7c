//! The MAVLink bridge stage: takes plant-sim's place for a PX4 vehicle on a UDP link. Every
//! control period it publishes the vehicle's pose as the truth sample (run the estimator in
//! ground-truth mode: the pose is the estimate) — the autopilot's EKF estimate brought to now by
//! its measured age (`--pose estimate`), or in PX4 SITL the simulator's ground truth, the
//! stand-in for motion capture (`--pose sim-truth`) — and sends either the outer loop's newest
//! setpoint as SET_ATTITUDE_TARGET (`--setpoint attitude`: our cascade flies, PX4's attitude
//! loop replaces our inner loop) or our reference
//! as SET_POSITION_TARGET_LOCAL_NED (`--setpoint position`: PX4's own position controller flies
//! the same path, the baseline). On link loss its samples are flagged FAILSAFE and it stops
//! sending setpoints: PX4's offboard-loss failsafe (COM_OF_LOSS_T) flies the vehicle.
//!
//! Before it streams it reads the vehicle's MPC_THR_HOVER (and SIH_MASS, on PX4's simulator)
//! and refuses a config that contradicts them; it asks for the pose messages at
//! `--pose-rate-hz` and keeps the vehicle's clock on ours by TIMESYNC. At the end it writes
//! `mavlink-bridge.json` into the flight's folder: handshake times, the pose rates and ages
//! achieved, the clock offset, and how PX4's attitude setpoint and attitude followed ours.
//!
//! ```toml
//! [stages.plant]
//! executable = "target/release/mavlink-bridge"
//! args = ["--listen", "127.0.0.1:14540"]
//! [estimator]
//! kind = "truth"
//! ```

use anyhow::{Context, Result, bail};
use clap::{Parser, ValueEnum};
use mavlink::MavHeader;
use mavlink::common::MavCmd;
use mavlink_bridge::frames::ned_enu;
use mavlink_bridge::messages::{self, Heard, RESULT_ACCEPTED, Target, Vehicle, param_is};
use mavlink_bridge::offboard::{Offboard, Phase, Timing};
use mavlink_bridge::setpoint::{
    AttitudeLead, PoseNed, ThrustMap, attitude_target_led, ned_of_geodetic, position_target,
    state_estimate,
};
use mavlink_bridge::timesync::TimeSync;
use nalgebra::Vector3;
use protocol::Channel;
use protocol::validate::Gate;
use protocol::{AttitudeSetpoint, PlantSample, SensorSample, StageId, flags, lifecycle};
use runtime::clock::monotonic_ns;
use runtime::transport::{Iceoryx2, Publish, Subscribe, Transport};
use runtime::{Flow, StageArgs, StageProcess};
use serde_json::json;
use std::net::{SocketAddr, UdpSocket};

/// What the bridge sends the vehicle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum SetpointKind {
    /// Our outer loop's attitude and thrust (SET_ATTITUDE_TARGET): our cascade flies.
    Attitude,
    /// Our reference's position, velocity and acceleration (SET_POSITION_TARGET_LOCAL_NED):
    /// PX4's own position controller flies the same path.
    Position,
}

/// What the bridge publishes as the vehicle's pose.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum PoseSource {
    /// The autopilot's estimate (ATTITUDE_QUATERNION, LOCAL_POSITION_NED): what a real
    /// vehicle gives.
    Estimate,
    /// A simulator's ground truth (HIL_STATE_QUATERNION, PX4 SITL only): the stand-in for a
    /// motion-capture system, which gives a companion computer the pose without the
    /// autopilot's GPS-grade estimate in between. PX4 still flies its own attitude estimate.
    SimTruth,
}

#[derive(Parser)]
#[command(about = "MAVLink bridge stage: a PX4 vehicle in plant-sim's place")]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    /// UDP address to listen on for the vehicle (PX4 SITL instance N sends its offboard link
    /// to 127.0.0.1:14540+N).
    #[arg(long, default_value = "127.0.0.1:14540")]
    listen: SocketAddr,
    /// The vehicle's system id (default: that of the first autopilot heartbeat heard; PX4
    /// SITL instance N is system N + 1).
    #[arg(long)]
    target_system: Option<u8>,
    /// What to fly the vehicle with.
    #[arg(long, value_enum, default_value_t = SetpointKind::Attitude)]
    setpoint: SetpointKind,
    /// Where the pose comes from.
    #[arg(long, value_enum, default_value_t = PoseSource::Estimate)]
    pose: PoseSource,
    /// Normalised thrust that hovers. Read from the vehicle (MPC_THR_HOVER); given here, it
    /// must agree with the vehicle's, or the bridge refuses to fly.
    #[arg(long)]
    hover_throttle: Option<f64>,
    /// Rate to ask for ATTITUDE_QUATERNION, LOCAL_POSITION_NED and ATTITUDE_TARGET at, Hz.
    #[arg(long, default_value_t = 250.0)]
    pose_rate_hz: f64,
    /// Publish the pose as the vehicle measured it, without bringing it to now by its age.
    #[arg(long)]
    no_age_compensation: bool,
    /// Lead ξ_d by the inverse of PX4's attitude gains (MC_ROLL_P, MC_PITCH_P, MC_YAW_P): the
    /// body-rate feed-forward in the one form PX4 applies (see `AttitudeLead`). Off by
    /// default: on SIH it did not lower the tracking error (see docs/px4.md).
    #[arg(long)]
    attitude_lead: bool,
    /// Positions as the vehicle reports them (its local NED origin) instead of relative to
    /// where it stood when the bridge first heard it (the path's origin).
    #[arg(long)]
    vehicle_origin: bool,
    /// The link is lost after this long without a vehicle heartbeat, ms.
    #[arg(long, default_value_t = 1500)]
    link_timeout_ms: u64,
    /// Give up when the vehicle has not answered the parameter read after this long, ms.
    #[arg(long, default_value_t = 5000)]
    param_timeout_ms: u64,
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

/// The vehicle's parameters the bridge reads, in this order (indices below): the hover
/// throttle (required), the simulated mass and drag (PX4's SIH only), the attitude gains
/// (required for the attitude lead).
const PARAMS: [&str; 6] = [
    "MPC_THR_HOVER",
    "SIH_MASS",
    "SIH_KDV",
    "MC_ROLL_P",
    "MC_PITCH_P",
    "MC_YAW_P",
];
const HOVER: usize = 0;
const MASS: usize = 1;
const DRAG: usize = 2;
const GAINS: std::ops::Range<usize> = 3..6;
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
    /// The values of [`PARAMS`] as the vehicle answered them.
    params: [Option<f64>; PARAMS.len()],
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
    last_truth: Option<([i32; 3], [f32; 4])>,
    flying_from_ms: Option<u64>,
    /// CLOCK_MONOTONIC of the last setpoint sent, ns.
    last_setpoint_ns: Option<u64>,
    flying_until_ms: u64,
    counts_at_flying: [u64; 4],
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

fn main() -> Result<()> {
    let args = Args::parse();
    let a = &args.stage;
    if a.lockstep {
        bail!("the MAVLink bridge flies a real vehicle: it cannot run in lock-step");
    }
    if let Some(h) = args.hover_throttle
        && !(h > 0.0 && h < 1.0)
    {
        bail!("--hover-throttle {h}: allowed range (0, 1)");
    }
    if !(args.pose_rate_hz > 0.0 && args.pose_rate_hz <= 1000.0) {
        bail!(
            "--pose-rate-hz {}: allowed range (0, 1000]",
            args.pose_rate_hz
        );
    }
    let cfg = config::FlightConfig::load_for_flight(&a.config, a.duration)?;
    let id = StageId::Plant;
    let mut p = StageProcess::new(id, &a.domain, &cfg.process_options(id, false))?;
    let x = Iceoryx2::new(p.node.clone(), &a.domain, cfg.wake())?;
    let mut truth = x.publisher::<PlantSample>(Channel::Truth)?;
    let mut sensors = x.publisher::<SensorSample>(Channel::Sensors)?;
    let setpoints = x.subscriber::<AttitudeSetpoint>(Channel::Setpoint, "plant-sim", false)?;
    let sock = UdpSocket::bind(args.listen)
        .with_context(|| format!("--listen {}: cannot bind", args.listen))?;
    sock.set_nonblocking(true)?;
    let params = cfg.vehicle_params();
    let trajectory = cfg.trajectory.build();
    let yaw = cfg.trajectory.yaw_rad();
    let mut to = Target {
        system: args.target_system.unwrap_or(0),
        component: 1,
    };
    let mut link = Offboard::new(Timing {
        link_timeout_ms: args.link_timeout_ms,
        ..Timing::default()
    });
    // nothing streams before the hover throttle is known
    link.ready = false;
    let mut thrust: Option<ThrustMap> = None;
    let mut vehicle = Vehicle::default();
    let mut sync = TimeSync::default();
    let mut report = Report::default();
    let mut peer: Option<SocketAddr> = None;
    let (mut gate, limits) = (Gate::new(), cfg.limits());
    let mut newest: Option<AttitudeSetpoint> = None;
    let mut last_sent_q: Option<[f32; 4]> = None;
    let mut seq = 0u8;
    let mut buf = [0u8; 2048];
    let mut frame = [0u8; mavlink::MAX_FRAME_SIZE];
    let period = (1e9 / cfg.controller.rate_hz).round() as u64;
    let rate = cfg.controller.rate_hz;
    let last = cfg.cycles();
    let start = monotonic_ns();
    let mut euler = Vector3::zeros();
    let mut reported = Phase::WaitVehicle;
    let (mut last_request_ms, mut first_heard_ms) = (None::<u64>, None::<u64>);
    let mut interval_requests = 0;
    let mut timesync_reply: Option<i64> = None;
    let mut last_target_ms = 0u32;
    let mut lead = AttitudeLead::default();
    // the vehicle's local NED position of the path's origin
    let mut origin = [0.0; 3];
    p.beat(lifecycle::READY);
    // the runtime's periodic loop: absolute ticks, beats, the end on a signal
    let on_tick = |stats: &mut runtime::Stats, t: runtime::Tick| -> Result<Flow> {
        let (k, tick, now_ns) = (t.k, t.deadline_ns, t.wake_ns);
        let now_ms = (now_ns - start) / 1_000_000;
        // the vehicle's messages since the last tick
        let mut heard = None;
        while let Ok((n, from)) = sock.recv_from(&mut buf) {
            peer.get_or_insert(from);
            messages::for_each_with_header(&buf[..n], |h, msg| match vehicle.take(msg) {
                Heard::Status(s) => {
                    // the vehicle: the first autopilot heard, unless named
                    if args.target_system.is_none() && to.system == 0 {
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
                Heard::TimesyncRequest { ts1 } => timesync_reply = Some(ts1),
                Heard::Param { id, value } => {
                    if let Some(i) = PARAMS.iter().position(|n| param_is(&id, n)) {
                        report.params[i] = Some(f64::from(value));
                    }
                }
                Heard::Ack { command, result } => {
                    let t = now_ms as f64 / 1e3;
                    if report
                        .acks
                        .iter()
                        .any(|&(c, r, _)| (c, r) == (command, result))
                    {
                        report.duplicate_acks += 1;
                    } else {
                        if result != RESULT_ACCEPTED {
                            eprintln!(
                                "mavlink-bridge: t = {t:.3} s: the vehicle refused command {command} (MAV_RESULT {result})"
                            );
                        }
                        report.acks.push((command, result, t));
                    }
                }
                _ => {}
            });
        }
        if heard.is_some() {
            first_heard_ms.get_or_insert(now_ms);
        }
        while let Some(sp) = setpoints.try_next()? {
            if stats.admit(&mut gate, &sp, &limits, monotonic_ns()) {
                newest = Some(sp);
            }
        }
        // the vehicle's parameters, checked against the config before anything streams
        let needed = |i: usize| i == HOVER || (args.attitude_lead && GAINS.contains(&i));
        let known = (0..PARAMS.len()).all(|i| !needed(i) || report.params[i].is_some());
        if thrust.is_none()
            && known
            && let Some(h) = report.params[HOVER]
        {
            if let Some(given) = args.hover_throttle
                && (given - h).abs() > HOVER_TOLERANCE
            {
                bail!(
                    "--hover-throttle {given} contradicts the vehicle's {} {h:.3} (allowed difference {HOVER_TOLERANCE}): drop the flag to use the vehicle's value, or set the parameter",
                    PARAMS[HOVER]
                );
            }
            if let Some(m) = report.params[MASS]
                && (m - params.mass).abs() > MASS_TOLERANCE * m
            {
                bail!(
                    "vehicle.mass_kg = {} in {}, but the vehicle's {} is {m:.3} kg (allowed difference {:.0} %): the outer loop's thrust in newtons would be mapped wrongly",
                    params.mass,
                    a.config.display(),
                    PARAMS[MASS],
                    MASS_TOLERANCE * 100.0
                );
            }
            if let Some(c) = report.params[DRAG]
                && (c - params.linear_drag).abs() > DRAG_TOLERANCE
            {
                bail!(
                    "vehicle.linear_drag_n_s_m = {} in {}, but the vehicle's {} is {c:.3} N s/m (allowed difference {DRAG_TOLERANCE}): the law would not model the drag the vehicle flies with",
                    params.linear_drag,
                    a.config.display(),
                    PARAMS[DRAG]
                );
            }
            eprintln!("mavlink-bridge: the vehicle's {} is {h:.3}", PARAMS[HOVER]);
            if args.attitude_lead {
                let [r, p, y] = [GAINS.start, GAINS.start + 1, GAINS.start + 2]
                    .map(|i| report.params[i].unwrap_or(0.0));
                lead = AttitudeLead::from_gains(r, p, y);
                eprintln!(
                    "mavlink-bridge: attitude lead {:.3}/{:.3}/{:.3} s (1 / MC_ROLL_P, MC_PITCH_P, MC_YAW_P)",
                    lead.seconds[0], lead.seconds[1], lead.seconds[2]
                );
            }
            thrust = Some(ThrustMap {
                hover_n: params.mass * params.g,
                hover_normalised: h,
            });
        }
        // nothing streams before the pose flown on is heard, and the stream's clock (PX4 takes
        // offboard only after setpoints have streamed) starts with the first setpoint there is
        // to send: an attitude setpoint from the outer loop, or the bridge's own trajectory
        let posed = args.pose == PoseSource::Estimate || vehicle.ground_truth.is_some();
        let something_to_send = args.setpoint == SetpointKind::Position || newest.is_some();
        link.ready = thrust.is_some() && posed && something_to_send;
        if !posed
            && let Some(t0) = first_heard_ms
            && now_ms > t0 + args.param_timeout_ms
        {
            bail!(
                "--pose sim-truth: the vehicle sent no HIL_STATE_QUATERNION within {} ms (--param-timeout-ms): only a simulator (PX4 SITL) sends its ground truth; fly a real vehicle with --pose estimate",
                args.param_timeout_ms
            );
        }
        if thrust.is_none()
            && let Some(t0) = first_heard_ms
            && now_ms > t0 + args.param_timeout_ms
        {
            let missing: Vec<&str> = (0..PARAMS.len())
                .filter(|&i| needed(i) && report.params[i].is_none())
                .map(|i| PARAMS[i])
                .collect();
            bail!(
                "the vehicle did not answer the read of {} within {} ms (--param-timeout-ms)",
                missing.join(", "),
                args.param_timeout_ms
            );
        }
        let actions = link.tick(now_ms, heard);
        if link.phase != reported {
            let t = k as f64 / rate;
            eprintln!("mavlink-bridge: t = {t:.3} s: {:?}", link.phase);
            let name = match link.phase {
                Phase::Streaming { .. } => "streaming",
                Phase::RequestOffboard => "request_offboard",
                Phase::RequestArm => "offboard",
                Phase::Flying => "flying",
                Phase::Lost => "lost",
                Phase::WaitVehicle => "wait_vehicle",
            };
            report.phase_s.push((name.to_string(), t));
            if link.phase == Phase::Flying {
                report.flying_from_ms = Some(now_ms);
                report.counts_at_flying = vehicle.counts;
            }
            reported = link.phase;
        }
        if let Some(to_addr) = peer {
            let mut send = |m: &mavlink::common::MavMessage| {
                let h = MavHeader {
                    system_id: OUR_SYSTEM,
                    component_id: OUR_COMPONENT,
                    sequence: seq,
                };
                seq = seq.wrapping_add(1);
                let n = messages::encode_into(h, m, &mut frame);
                // a lost datagram is a late setpoint: the handshake and PX4's timeouts cover it
                let _ = sock.send_to(&frame[..n], to_addr);
            };
            if actions.heartbeat {
                send(&messages::heartbeat());
            }
            if let Some(ts1) = timesync_reply.take() {
                send(&messages::timesync_reply(monotonic_ns() as i64, ts1));
            }
            let request_due = last_request_ms.is_none_or(|l| now_ms >= l + REQUEST_PERIOD_MS);
            if request_due && first_heard_ms.is_some() {
                last_request_ms = Some(now_ms);
                send(&messages::timesync_request(monotonic_ns() as i64));
                if thrust.is_none() {
                    for name in PARAMS {
                        send(&messages::param_request_read(to, name));
                    }
                }
                if interval_requests < INTERVAL_REQUESTS {
                    interval_requests += 1;
                    let us = (1e6 / args.pose_rate_hz) as f32;
                    for id in [
                        ATTITUDE_QUATERNION,
                        LOCAL_POSITION_NED,
                        ATTITUDE_TARGET,
                        HIL_STATE_QUATERNION,
                    ] {
                        send(&messages::set_message_interval(to, id, us));
                    }
                }
            }
            if actions.setpoint {
                match (args.setpoint, newest, thrust) {
                    (SetpointKind::Attitude, Some(sp), Some(map)) => {
                        let target = attitude_target_led(&sp, &map, &lead);
                        last_sent_q = Some(target.q);
                        send(&messages::set_attitude_target(&target, to, now_ms as u32));
                        report.last_setpoint_ns = Some(now_ns);
                    }
                    (SetpointKind::Position, _, Some(_)) => {
                        let r = trajectory.sample(k as f64 / rate, yaw);
                        let mut target = position_target(&[r.pos[0], r.pos[1], r.pos[2]], r.yaw[0]);
                        for (p, o) in target.position.iter_mut().zip(origin) {
                            *p += o;
                        }
                        send(&messages::set_position_target(&target, to, now_ms as u32));
                        report.last_setpoint_ns = Some(now_ns);
                    }
                    _ => {}
                }
            }
            if actions.set_offboard {
                send(&messages::set_offboard(to));
            }
            if actions.arm {
                send(&messages::arm(to));
            }
        }
        // how PX4 follows: its attitude setpoint against ours, its attitude against its setpoint
        if link.phase == Phase::Flying
            && let (Some(target), Some(pose)) = (&vehicle.attitude_target, vehicle.pose())
            && target.time_boot_ms != last_target_ms
        {
            last_target_ms = target.time_boot_ms;
            if let Some(ours) = last_sent_q.filter(|_| args.setpoint == SetpointKind::Attitude) {
                report.target_vs_ours_deg.add(angle_deg(&target.q, &ours));
            }
            let q = pose.q.map(|x| x as f32);
            report.attitude_vs_target_deg.add(angle_deg(&q, &target.q));
            report.tilt_deg.add(tilt_deg(&pose.q));
            report.flying_until_ms = now_ms;
        }
        // a simulator's ground truth: where the vehicle really is against the reference
        // PX4 stamps this stream with time_usec = 0 and may send a sample again (a vehicle at
        // rest): a new sample is one that changed, timed at its arrival on our clock (its age,
        // a few ms, is not known; at this path's 0.8 m/s that is a bias of about a centimetre)
        if let Some(h) = &vehicle.ground_truth
            && report.last_truth != Some(([h.lat, h.lon, h.alt], h.attitude_quaternion))
        {
            report.last_truth = Some(([h.lat, h.lon, h.alt], h.attitude_quaternion));
            let geo = messages::ground_truth_geodetic(h);
            let origin = *report.truth_origin.get_or_insert(geo);
            let t = (now_ns - start) as f64 * 1e-9;
            let [w0, w1] = cfg.summary.window_s;
            if (w0..=w1).contains(&t) {
                let truth = ned_enu(&Vector3::from(ned_of_geodetic(origin, geo)));
                let r = trajectory.sample(t, yaw);
                report.truth_error_m.add((r.pos[0] - truth).norm());
                let q = h.attitude_quaternion.map(f64::from);
                report.truth_tilt_deg.add(tilt_deg(&q));
            }
        }
        // the pose as this cycle's sample, brought to now by its age
        let pose = match args.pose {
            PoseSource::Estimate => vehicle.pose(),
            PoseSource::SimTruth => report
                .truth_origin
                .and_then(|o| vehicle.ground_truth_pose(o)),
        };
        if let Some(mut measured) = pose {
            // the path's origin: where the vehicle stood when first heard
            if !args.vehicle_origin && report.origin_ned.is_none() {
                report.origin_ned = Some(measured.position);
                origin = measured.position;
            }
            for (p, o) in measured.position.iter_mut().zip(origin) {
                *p -= o;
            }
            // the ground truth carries no time: its age is not known
            let timed = args.pose == PoseSource::Estimate;
            let age = |time_boot_ms: u32| {
                sync.to_ours(i64::from(time_boot_ms) * 1_000_000)
                    .filter(|_| timed)
                    .map(|t| (now_ns as i64 - t) as f64 * 1e-9)
            };
            let (pos_age, att_age) = (
                age(measured.position_time_boot_ms),
                age(measured.attitude_time_boot_ms),
            );
            if link.phase == Phase::Flying {
                pos_age.inspect(|&s| report.position_age_ms.add(s * 1e3));
                att_age.inspect(|&s| report.attitude_age_ms.add(s * 1e3));
            }
            let usable = |a: Option<f64>| {
                a.filter(|a| (0.0..=MAX_COMPENSATED_AGE_S).contains(a))
                    .unwrap_or(0.0)
            };
            let pose: PoseNed = if args.no_age_compensation {
                measured
            } else {
                measured.predicted(usable(pos_age), usable(att_age))
            };
            let t = k as f64 / rate;
            let e = state_estimate(&pose, k, t, &euler);
            euler = Vector3::from(e.euler);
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
            s.header.sequence = k;
            s.header.stage = id.wire();
            (s.header.scheduled_time_ns, s.header.wake_time_ns) = (tick, now);
            if link.phase == Phase::Lost {
                s.header.flags |= flags::FAILSAFE;
            }
            let mut m = SensorSample {
                header: s.header,
                ..Default::default()
            };
            (s.header.publish_time_ns, s.header.source_time_ns) = (now, now);
            (m.header.publish_time_ns, m.header.source_time_ns) = (now, now);
            sensors.send(&m)?;
            truth.send(&s)?;
            stats.cycles += 1;
        }
        Ok(Flow::Continue)
    };
    // after a stall the vehicle gets the newest setpoint, never a burst of old ones
    p.run_ticks(start, period, 0..=last, runtime::Late::Skip, on_tick)?;
    if let Some(out) = &a.out {
        write_report(out, &args, &report, &vehicle, &sync)?;
    }
    Ok(())
}

fn write_report(
    out: &std::path::Path,
    args: &Args,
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
        "setpoint": format!("{:?}", args.setpoint).to_lowercase(),
        "phases_s": r.phase_s.iter().map(|(n, t)| json!({ "phase": n, "t": t })).collect::<Vec<_>>(),
        "vehicle": {
            "hover_throttle": r.params[HOVER],
            "mass_kg": r.params[MASS],
            "linear_drag_n_s_m": r.params[DRAG],
            "parameters": PARAMS.iter().zip(r.params).map(|(n, v)| (n.to_string(), json!(v))).collect::<serde_json::Map<_, _>>(),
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
        },
        "age_compensation": !args.no_age_compensation,
        "position_age_ms": r.position_age_ms.json(),
        "attitude_age_ms": r.attitude_age_ms.json(),
        "px4_target_vs_ours_deg": r.target_vs_ours_deg.json(),
        "attitude_vs_px4_target_deg": r.attitude_vs_target_deg.json(),
        "tilt_deg": r.tilt_deg.json(),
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
    ]
    .into_iter()
    .find(|m| *m as u32 == c)
    .map(|m| format!("{m:?}"))
}
