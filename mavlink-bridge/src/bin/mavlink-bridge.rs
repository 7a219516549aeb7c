//! The MAVLink bridge stage: takes plant-sim's place for a PX4 vehicle on a UDP link. Every
//! control period it publishes the autopilot's pose as the truth sample (run the estimator in
//! ground-truth mode: the autopilot's EKF is the estimate), and sends the outer loop's newest
//! setpoint as SET_ATTITUDE_TARGET after the offboard handshake; the vehicle's own attitude
//! loop replaces our inner loop. On link loss its samples are flagged FAILSAFE and it stops
//! sending setpoints: PX4's offboard-loss failsafe (COM_OF_LOSS_T) flies the vehicle.
//!
//! ```toml
//! [stages.plant]
//! executable = "target/release/mavlink-bridge"
//! args = ["--listen", "0.0.0.0:14540"]
//! [estimator]
//! kind = "truth"
//! ```

use anyhow::{Context, Result, bail};
use cascade::pipeline::{StageArgs, load_config};
use clap::Parser;
use mavlink::MavHeader;
use mavlink_bridge::messages::{self, Target, Vehicle};
use mavlink_bridge::offboard::{Offboard, Phase, Timing};
use mavlink_bridge::setpoint::{ThrustMap, attitude_target, state_estimate};
use nalgebra::Vector3;
use protocol::services::Channel;
use protocol::validate::Gate;
use protocol::{AttitudeSetpoint, PlantSample, SensorSample, StageId, flags, lifecycle};
use runtime::clock::{monotonic_ns, sleep_until_ns};
use runtime::transport::{Iceoryx2, Publish, Subscribe, Transport, Wake};
use runtime::{StageProcess, process};
use std::net::{SocketAddr, UdpSocket};

#[derive(Parser)]
#[command(about = "MAVLink bridge stage: a PX4 vehicle in plant-sim's place")]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    /// UDP address to listen on for the vehicle (PX4 SITL's offboard link: 0.0.0.0:14540).
    #[arg(long, default_value = "0.0.0.0:14540")]
    listen: SocketAddr,
    /// The vehicle's system id.
    #[arg(long, default_value_t = 1)]
    target_system: u8,
    /// Normalised thrust that hovers (PX4's MPC_THR_HOVER).
    #[arg(long, default_value_t = 0.5)]
    hover_throttle: f64,
    /// The link is lost after this long without a vehicle heartbeat, ms.
    #[arg(long, default_value_t = 1500)]
    link_timeout_ms: u64,
}

/// Our MAVLink identity: an onboard computer.
const OUR_SYSTEM: u8 = 1;
const OUR_COMPONENT: u8 = 191;

fn main() -> Result<()> {
    let args = Args::parse();
    let a = &args.stage;
    if a.lockstep {
        bail!("the MAVLink bridge flies a real vehicle: it cannot run in lock-step");
    }
    if !(0.0..1.0).contains(&args.hover_throttle) || args.hover_throttle == 0.0 {
        bail!(
            "--hover-throttle {}: allowed range (0, 1)",
            args.hover_throttle
        );
    }
    let cfg = load_config(&a.config, a.duration)?;
    let id = StageId::Plant;
    let mut p = StageProcess::new(id, &a.domain, &process::options_for(&cfg, id, false))?;
    let wake = match cfg.pipeline.wake {
        config::WakeChoice::Doorbell => Wake::Doorbell,
        config::WakeChoice::Event => Wake::Event,
    };
    let x = Iceoryx2::new(p.node.clone(), &a.domain, wake)?;
    let mut truth = x.publisher::<PlantSample>(Channel::Truth)?;
    let mut sensors = x.publisher::<SensorSample>(Channel::Sensors)?;
    let setpoints = x.subscriber::<AttitudeSetpoint>(Channel::Setpoint, "plant-sim", false)?;
    let sock = UdpSocket::bind(args.listen)
        .with_context(|| format!("--listen {}: cannot bind", args.listen))?;
    sock.set_nonblocking(true)?;
    let params = cfg.vehicle_params();
    let thrust = ThrustMap {
        hover_n: params.mass * params.g,
        hover_normalised: args.hover_throttle,
    };
    let to = Target {
        system: args.target_system,
        component: 1,
    };
    let mut link = Offboard::new(Timing {
        link_timeout_ms: args.link_timeout_ms,
        ..Timing::default()
    });
    let mut vehicle = Vehicle::default();
    let mut peer: Option<SocketAddr> = None;
    let (mut gate, limits) = (Gate::new(), cfg.limits());
    let mut newest: Option<AttitudeSetpoint> = None;
    let mut seq = 0u8;
    let mut buf = [0u8; 2048];
    let mut frame = [0u8; mavlink::MAX_FRAME_SIZE];
    let period = (1e9 / cfg.controller.rate_hz).round() as u64;
    let last = cfg.cycles();
    let start = monotonic_ns();
    let mut euler = Vector3::zeros();
    let mut reported = Phase::WaitVehicle;
    p.beat(lifecycle::READY);
    let mut last_beat = start;
    for k in 0..=last {
        let tick = start + k * period;
        sleep_until_ns(tick);
        let now_ms = (monotonic_ns() - start) / 1_000_000;
        // the vehicle's messages since the last tick
        let mut heard = None;
        while let Ok((n, from)) = sock.recv_from(&mut buf) {
            peer.get_or_insert(from);
            messages::for_each(&buf[..n], |msg| heard = vehicle.take(msg).or(heard));
        }
        while let Some(sp) = setpoints.try_next()? {
            if p.stats.admit(&mut gate, &sp, &limits, monotonic_ns()) {
                newest = Some(sp);
            }
        }
        let actions = link.tick(now_ms, heard);
        if link.phase != reported {
            eprintln!(
                "mavlink-bridge: t = {:.3} s: {:?}",
                k as f64 / cfg.controller.rate_hz,
                link.phase
            );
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
            if let (true, Some(sp)) = (actions.setpoint, newest) {
                send(&messages::set_attitude_target(
                    &attitude_target(&sp, &thrust),
                    to,
                    now_ms as u32,
                ));
            }
            if actions.set_offboard {
                send(&messages::set_offboard(to));
            }
            if actions.arm {
                send(&messages::arm(to));
            }
        }
        // the pose as this cycle's sample
        if let Some(pose) = vehicle.pose() {
            let t = k as f64 / cfg.controller.rate_hz;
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
            p.stats.cycles += 1;
        }
        if tick - last_beat >= runtime::HEARTBEAT_PERIOD.as_nanos() as u64 {
            last_beat = tick;
            p.beat(lifecycle::RUNNING);
            if p.signalled() {
                break;
            }
        }
    }
    Ok(())
}
