//! The bridge process against a MAVLink endpoint that speaks the protocol: a fake PX4 in this
//! test (UDP, MAVLink 2, heartbeats with mode and arming, pose at 50 Hz, DO_SET_MODE and
//! ARM_DISARM honoured and each ACKed twice, PARAM_VALUE answers, TIMESYNC answers) and the
//! rest of the pipeline played by this test over iceoryx2. It is kept for what the real PX4
//! (cascade/tests/px4_sitl.rs) cannot be made to do on demand: stop its heartbeats mid-flight,
//! report a hover throttle or a mass that contradicts the config. Nothing here is PX4's own
//! code and the fake does not fly; it proves the handshake, the message contents, the frames,
//! the parameter checks and the link-loss failsafe, not a flight.

use mavlink::MavHeader;
use mavlink::common::{
    ATTITUDE_QUATERNION_DATA, COMMAND_ACK_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavParamType, MavResult, MavState, MavType,
    PARAM_VALUE_DATA, TIMESYNC_DATA,
};
use mavlink_bridge::messages;
use protocol::Channel;
use protocol::{AttitudeSetpoint, Header, PlantSample, StageId, flags};
use runtime::transport::{Iceoryx2, Publish, Subscribe, Transport, Wake};
use std::net::UdpSocket;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Default, Debug)]
struct Seen {
    offboard_at: Option<f64>,
    armed_at: Option<f64>,
    first_target_at: Option<f64>,
    targets: Vec<(f64, [f32; 4], f32)>,
}

/// The fake vehicle's parameters: MPC_THR_HOVER and SIH_MASS.
#[derive(Clone, Copy)]
struct FakeParams {
    hover: f32,
    mass: f32,
}

fn param_value(name: &str, value: f32) -> MavMessage {
    let mut id = [0u8; 16];
    id[..name.len()].copy_from_slice(name.as_bytes());
    MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_value: value,
        param_count: 1,
        param_index: 0,
        param_id: id.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

fn ack(command: MavCmd) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result: MavResult::MAV_RESULT_ACCEPTED,
        ..Default::default()
    })
}

/// The fake vehicle's answers to one of the bridge's messages at time `t` (its clock: ms
/// since t0, as PX4 counts from its boot).
fn answers(m: &MavMessage, t: f64, params: FakeParams) -> Vec<MavMessage> {
    match m {
        MavMessage::PARAM_REQUEST_READ(r) => {
            let mut id = [0u8; 16];
            id.copy_from_slice(&r.param_id[..]);
            if messages::param_is(&id, "MPC_THR_HOVER") {
                vec![param_value("MPC_THR_HOVER", params.hover)]
            } else if messages::param_is(&id, "SIH_MASS") {
                vec![param_value("SIH_MASS", params.mass)]
            } else if let Some((n, v)) =
                [("MC_ROLL_P", 6.5), ("MC_PITCH_P", 6.5), ("MC_YAW_P", 2.8)]
                    .into_iter()
                    .find(|(n, _)| messages::param_is(&id, n))
            {
                vec![param_value(n, v)]
            } else {
                vec![]
            }
        }
        MavMessage::TIMESYNC(s) if s.tc1 == 0 => vec![MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: (t * 1e9) as i64 + 1,
            ts1: s.ts1,
            ..Default::default()
        })],
        // PX4 may ACK a DO_SET_MODE twice
        MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_DO_SET_MODE => {
            vec![ack(c.command), ack(c.command)]
        }
        MavMessage::COMMAND_LONG(c) => vec![ack(c.command)],
        _ => vec![],
    }
}

/// Runs the bridge (with `extra` arguments) against a fake vehicle that answers with `params`
/// and sends heartbeats for `heartbeats_s`; returns its exit status, its stderr, what the
/// fake saw and the truth samples.
fn run(
    params: FakeParams,
    heartbeats_s: f64,
    extra: &[&str],
) -> (std::process::ExitStatus, String, Seen, Vec<PlantSample>) {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    // gains given as numbers: the bridge alone builds without the LMI solver (the supervisor
    // hands its stages the resolved config)
    let config = format!("{root}/configs/default.toml");
    // one domain per run: the tests of this file run side by side
    static RUNS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let run = RUNS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let domain = format!("mavtest{}x{run}", std::process::id());
    let vehicle = UdpSocket::bind("127.0.0.1:0").unwrap();
    vehicle
        .set_read_timeout(Some(Duration::from_millis(5)))
        .unwrap();
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let bridge_addr = format!("127.0.0.1:{port}");
    // the rest of the pipeline: reads the truth channel, answers with hover setpoints
    let opts = runtime::ProcessOptions::default();
    let me = runtime::StageProcess::new(StageId::OuterLoop, &domain, &opts).unwrap();
    let x = Iceoryx2::new(me.node.clone(), &domain, Wake::Doorbell).unwrap();
    let truth = x
        .subscriber::<PlantSample>(Channel::Truth, "estimator", false)
        .unwrap();
    let mut setpoints = x.publisher::<AttitudeSetpoint>(Channel::Setpoint).unwrap();
    let mut bridge = std::process::Command::new(env!("CARGO_BIN_EXE_mavlink-bridge"))
        .args(["--config", &config, "--domain", &domain, "--duration", "3"])
        .args(["--listen", &bridge_addr, "--link-timeout-ms", "300"])
        .args(extra)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let seen = Arc::new(Mutex::new(Seen::default()));
    let t0 = Instant::now();
    let cut_heartbeats_at = heartbeats_s;
    // the fake PX4
    let fake = {
        let seen = seen.clone();
        std::thread::spawn(move || {
            let (mut offboard, mut armed) = (false, false);
            let mut next = 0.0;
            let h = MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: 0,
            };
            let mut buf = [0u8; 2048];
            while t0.elapsed().as_secs_f64() < 3.6 {
                let t = t0.elapsed().as_secs_f64();
                if t >= next {
                    next += 0.02;
                    let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
                    if armed {
                        base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
                    }
                    let mut out = vec![
                        MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                            q1: 1.0,
                            ..Default::default()
                        }),
                        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                            x: 1.0,
                            y: 2.0,
                            z: -3.0,
                            ..Default::default()
                        }),
                    ];
                    if t < cut_heartbeats_at {
                        out.push(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                            custom_mode: if offboard { 6 << 16 } else { 3 << 16 },
                            mavtype: MavType::MAV_TYPE_QUADROTOR,
                            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                            base_mode: base,
                            system_status: MavState::MAV_STATE_ACTIVE,
                            mavlink_version: 3,
                        }));
                    }
                    for m in out {
                        let _ = vehicle.send_to(&messages::encode(h, &m), &bridge_addr);
                    }
                }
                if let Ok((n, _)) = vehicle.recv_from(&mut buf) {
                    let mut s = seen.lock().unwrap();
                    messages::for_each(&buf[..n], |m| {
                        for a in answers(m, t, params) {
                            let _ = vehicle.send_to(&messages::encode(h, &a), &bridge_addr);
                        }
                    });
                    messages::for_each(&buf[..n], |m| match m {
                        MavMessage::COMMAND_LONG(c)
                            // PX4 takes offboard only while setpoints stream
                            if c.command == MavCmd::MAV_CMD_DO_SET_MODE
                                && c.param2 == 6.0
                                && s.first_target_at.is_some_and(|f| t - f > 0.5) =>
                        {
                            offboard = true;
                            s.offboard_at.get_or_insert(t);
                        }
                        MavMessage::COMMAND_LONG(c)
                            if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM && offboard =>
                        {
                            armed = c.param1 == 1.0;
                            s.armed_at.get_or_insert(t);
                        }
                        MavMessage::SET_ATTITUDE_TARGET(a) => {
                            s.first_target_at.get_or_insert(t);
                            s.targets.push((t, a.q, a.thrust));
                        }
                        _ => {}
                    });
                }
            }
        })
    };
    // the pipeline side: one hover setpoint per truth sample
    let mut samples: Vec<PlantSample> = Vec::new();
    let mut sequence = 0;
    while bridge.try_wait().unwrap().is_none() && t0.elapsed() < Duration::from_secs(10) {
        while let Some(s) = truth.try_next().unwrap() {
            samples.push(s);
            let sp = AttitudeSetpoint {
                header: Header {
                    sequence,
                    cycle: s.header.cycle,
                    t: s.header.t,
                    publish_time_ns: runtime::clock::monotonic_ns(),
                    stage: StageId::OuterLoop.wire(),
                    ..Default::default()
                },
                xi_d: s.euler,
                thrust: 2.335 * 9.81,
                force_body: [0.0, 0.0, 2.335 * 9.81],
                ..Default::default()
            };
            sequence += 1;
            setpoints.send(&sp).unwrap();
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let status = bridge.wait().unwrap();
    fake.join().unwrap();
    let mut err = String::new();
    use std::io::Read;
    bridge
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    let s = std::mem::take(&mut *seen.lock().unwrap());
    (status, err, s, samples)
}

const AGREEING: FakeParams = FakeParams {
    hover: 0.4,
    mass: 2.335,
};

#[test]
fn the_bridge_hands_shakes_streams_our_setpoints_and_flags_a_lost_link() {
    // PX4's own local frame (no path origin), so the frames of the pose are checked as sent
    let (status, err, s, samples) = run(AGREEING, 2.0, &["--vehicle-origin"]);
    let cut_heartbeats_at = 2.0;
    assert!(status.success(), "{err}");
    // the handshake: setpoints first, offboard after them, armed after offboard, flying
    let (first, off, arm) = (
        s.first_target_at.expect("setpoints streamed"),
        s.offboard_at.expect("offboard requested"),
        s.armed_at.expect("arming requested"),
    );
    eprintln!(
        "handshake: first setpoint {first:.3} s, offboard {off:.3} s, armed {arm:.3} s; {} targets, last at {:.3} s",
        s.targets.len(),
        s.targets.last().unwrap().0
    );
    assert!(off >= first + 0.9 && arm > off, "{s:?}");
    assert!(err.contains("Flying") && err.contains("Lost"), "{err}");
    // our hover setpoint as the vehicle reads it: level, facing north, the hover throttle
    // the vehicle reported (0.4, not the 0.5 of PX4's default)
    let (_, q, thrust) = s.targets[s.targets.len() / 2];
    assert!(
        (q[0] - 1.0).abs() < 1e-6 && q[1..].iter().all(|v| v.abs() < 1e-6),
        "{q:?}"
    );
    assert!((thrust - 0.4).abs() < 1e-6, "{thrust}");
    assert!(err.contains("MPC_THR_HOVER is 0.400"), "{err}");
    // no setpoint after the link was lost (heartbeats cut at 2 s, timeout 0.3 s)
    let last_target = s.targets.last().unwrap().0;
    assert!(
        last_target < cut_heartbeats_at + 0.4,
        "setpoints until {last_target} s"
    );
    // the truth samples: the pose in our frames, FAILSAFE once the link was lost
    let p = samples.last().unwrap();
    assert_eq!(p.position, [2.0, 1.0, 3.0]);
    assert!((p.euler[0] - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
    assert!(p.header.has(flags::FAILSAFE));
    assert!(!samples[samples.len() / 4].header.has(flags::FAILSAFE));
}

#[test]
fn a_hover_throttle_or_a_mass_that_contradicts_the_vehicle_is_refused() {
    let (status, err, s, _) = run(AGREEING, 3.0, &["--hover-throttle", "0.6"]);
    assert!(!status.success());
    assert!(
        err.contains("--hover-throttle 0.6 contradicts the vehicle's MPC_THR_HOVER 0.400"),
        "{err}"
    );
    assert!(s.targets.is_empty(), "nothing flew");
    let heavy = FakeParams {
        hover: 0.4,
        mass: 1.0,
    };
    let (status, err, s, _) = run(heavy, 3.0, &[]);
    assert!(!status.success());
    assert!(
        err.contains("vehicle.mass_kg = 2.335") && err.contains("SIH_MASS is 1.000 kg"),
        "{err}"
    );
    assert!(s.targets.is_empty(), "nothing flew");
}

#[test]
fn flying_on_a_simulators_truth_is_refused_where_the_vehicle_sends_none() {
    // a real vehicle (like this fake) sends no HIL_STATE_QUATERNION
    let (status, err, s, samples) = run(
        AGREEING,
        3.0,
        &["--pose", "sim-truth", "--param-timeout-ms", "1000"],
    );
    assert!(!status.success());
    assert!(
        err.contains("--pose sim-truth: the vehicle sent no ground truth (HIL_STATE_QUATERNION, SIM_STATE) within 1000 ms"),
        "{err}"
    );
    assert!(s.targets.is_empty(), "nothing flew");
    assert!(samples.is_empty(), "no pose was published");
}

#[test]
fn forwarding_a_simulators_truth_as_vision_is_refused_where_the_vehicle_sends_none() {
    let (status, err, s, _) = run(
        AGREEING,
        3.0,
        &["--vision", "sim-truth", "--param-timeout-ms", "1000"],
    );
    assert!(!status.success());
    assert!(
        err.contains("--vision sim-truth: the vehicle sent no ground truth (HIL_STATE_QUATERNION, SIM_STATE) within 1000 ms"),
        "{err}"
    );
    // (the pose flown on, the vehicle's estimate, was real and published meanwhile)
    assert!(s.targets.is_empty(), "nothing flew");
}
