//! The bridge process against a MAVLink endpoint that speaks the protocol: a fake PX4 in this
//! test (UDP, MAVLink 2, heartbeats with mode and arming, pose at 50 Hz, DO_SET_MODE and
//! ARM_DISARM honoured) and the rest of the pipeline played by this test over iceoryx2.
//! Limits, honestly: the fake vehicle does not fly — its pose is constant, it does not check
//! PX4's setpoint-rate rule beyond counting, and nothing here is PX4's own code; it proves the
//! handshake, the message contents, the frames and the link-loss failsafe, not a flight.

use mavlink::MavHeader;
use mavlink::common::{
    ATTITUDE_QUATERNION_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, MavAutopilot, MavCmd,
    MavMessage, MavModeFlag, MavState, MavType,
};
use mavlink_bridge::messages;
use protocol::services::Channel;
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

#[test]
fn the_bridge_hands_shakes_streams_our_setpoints_and_flags_a_lost_link() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let config = format!("{root}/configs/lmi-designed.toml");
    let domain = format!("mavtest{}", std::process::id());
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
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let seen = Arc::new(Mutex::new(Seen::default()));
    let t0 = Instant::now();
    let cut_heartbeats_at = 2.0;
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
    assert!(status.success(), "{err}");
    let s = seen.lock().unwrap();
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
    let (_, q, thrust) = s.targets[s.targets.len() / 2];
    assert!(
        (q[0] - 1.0).abs() < 1e-6 && q[1..].iter().all(|v| v.abs() < 1e-6),
        "{q:?}"
    );
    assert!((thrust - 0.5).abs() < 1e-6, "{thrust}");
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
