//! The stage processes of the real-time pipeline, run as `cascade stage <name>` (or by any
//! executable the config names in their place): [`run_stage`] opens the configured transport
//! and [`run_stage_on`] puts the stage's pure library inside its shell — the runtime's
//! one-input loop for the estimator and the outer loop (`pipe`), and one file each for the
//! others: [`crate::plant`], [`crate::inner`], [`crate::logger`], [`crate::fanout`],
//! [`crate::vision`] (camera and vision) and [`crate::outer`] (references from a ground station).
//!
//! Lock-step: the plant publishes sample k and steps only when the command of cycle k has
//! arrived — deterministic, and equal to `cascade simulate` bit for bit. Real time: the plant
//! ticks on an absolute clock, publishes sample k at tick k and integrates period k with the
//! newest command at that tick (the command of cycle k−1: a one-cycle delay, as on hardware).

use anyhow::{Context, Result, bail};
use config::{EstimatorKind, FlightConfig, TransportChoice, WaitChoice};
use estimator::Estimator;
use protocol::Channel;
use protocol::validate::Checked;
use protocol::{PlantSample, Sample, SensorSample, Stage, StageId};
use runtime::Payload;
use runtime::inject::{Fault, Plain};
use runtime::stage::{OneInput, run_one_input};
use runtime::transport::frames::{self};
use runtime::transport::{Iceoryx2, SocketKind, Sockets, Transport, WaitPolicy};
use runtime::{Exit, StageProcess};
use std::path::Path;

pub use runtime::StageArgs;

use crate::fanout::fanout;
use crate::inner::inner;
use crate::logger::logger;
use crate::outer::Retargeting;
use crate::plant::{load_replay, plant};
use crate::vision::{camera, vision};

/// Loads the config with the duration override applied.
pub fn load_config(path: &Path, duration: Option<f64>) -> Result<FlightConfig> {
    Ok(FlightConfig::load_for_flight(path, duration)?)
}

/// Refuses configs the pipeline cannot fly as configured.
pub fn check_flyable(cfg: &FlightConfig, lockstep: bool) -> Result<()> {
    if lockstep && cfg.until_stopped() {
        bail!(
            "config field `simulation.duration_s` = inf (until stopped): a lock-step flight runs as fast as it can and needs a set duration; set it, or pass --duration S"
        );
    }
    if cfg.controller.continuous && !lockstep {
        bail!(
            "config field `controller.continuous` = true: evaluating the controller inside every RK4 stage cannot run in real time; fly it with --lockstep, or set it to false"
        );
    }
    Ok(())
}

/// How event-driven stages wait (always blocking in lock-step, where inputs come at once).
pub fn wait_policy(cfg: &FlightConfig, lockstep: bool) -> WaitPolicy {
    let pl = &cfg.pipeline;
    match pl.wait {
        WaitChoice::Spin if !lockstep => WaitPolicy::Spin {
            period_ns: (1e9 / cfg.controller.rate_hz).round() as u64,
            lead_ns: (pl.spin_lead_us * 1e3) as u64,
            budget_ns: (pl.spin_budget_us * 1e3) as u64,
        },
        _ => WaitPolicy::Block,
    }
}

/// Runs stage `id` until its last cycle or a signal.
pub fn run_stage(id: StageId, args: &StageArgs) -> Result<()> {
    let cfg = load_config(&args.config, args.duration)?;
    check_flyable(&cfg, args.lockstep)?;
    let mut p = StageProcess::new(id, &args.domain, &cfg.process_options(id, args.lockstep))?;
    let fanout = cfg.pipeline.fanout;
    let frames = match cfg.pipeline.transport {
        // the config refuses frames over Zenoh
        TransportChoice::Iceoryx2 | TransportChoice::Zenoh => frames::Kind::Iceoryx2,
        TransportChoice::Uds => frames::Kind::Unix,
        TransportChoice::Udp => frames::Kind::Udp,
    };
    let exit = match (id, cfg.pipeline.transport) {
        (StageId::Camera, _) => camera(&mut p, &cfg, args, frames)?,
        (StageId::Vision, _) => vision(&mut p, &cfg, args, frames)?,
        (StageId::Bridge, _) => {
            let s = crate::net::bridge_settings(&cfg)
                .context("the bridge runs only with a [telemetry.zenoh] section")?;
            network::bridge::run(&mut p, &s)?
        }
        (_, TransportChoice::Zenoh) => {
            let x = network::Zenoh::open(&args.domain, &crate::net::stage_link(&cfg))?;
            // every stage may be elsewhere: its heartbeats go to the supervisor's router too
            p.mirror_heartbeats(x.heartbeat_mirror(id)?);
            run_stage_on(&mut p, &x, id, &cfg, args)?
        }
        (_, TransportChoice::Iceoryx2) if !cfg.remote_stages().is_empty() => {
            let shm = Iceoryx2::new(p.node.clone(), &args.domain, cfg.wake())?;
            let net = network::Zenoh::open(&args.domain, &crate::net::stage_link(&cfg))?;
            let x = network::transport::Split::new(shm, net, id, cfg.remote_stages());
            if cfg.remote_stages().contains(&id) {
                // supervised from another host: its heartbeats go to the router too
                p.mirror_heartbeats(x.net().heartbeat_mirror(id)?);
            }
            run_stage_on(&mut p, &x, id, &cfg, args)?
        }
        (_, TransportChoice::Iceoryx2) => {
            let x = Iceoryx2::new(p.node.clone(), &args.domain, cfg.wake())?;
            run_stage_on(&mut p, &x, id, &cfg, args)?
        }
        (_, TransportChoice::Uds) => {
            let x = Sockets::new(SocketKind::Unix, &args.domain, fanout)?;
            run_stage_on(&mut p, &x, id, &cfg, args)?
        }
        (_, TransportChoice::Udp) => {
            let x = Sockets::new(SocketKind::Udp, &args.domain, fanout)?;
            run_stage_on(&mut p, &x, id, &cfg, args)?
        }
    };
    if exit == Exit::Signal {
        eprintln!(
            "{}: stopped by signal after {} cycles",
            id.name(),
            p.stats.cycles
        );
    }
    Ok(())
}

/// Runs stage `id` as the process `p` on transport `x` (the pipeline's, or
/// [`runtime::transport::Memory`] in a test, on the process's clock) until its last cycle or a
/// signal.
pub fn run_stage_on<X: Transport>(
    p: &mut StageProcess,
    x: &X,
    id: StageId,
    cfg: &FlightConfig,
    args: &StageArgs,
) -> Result<Exit> {
    let wait = wait_policy(cfg, args.lockstep);
    let b = cfg.build();
    let f = &args.inject;
    Ok(match id {
        StageId::Plant => {
            let replay = match &args.replay {
                Some(path) => Some(load_replay(path, cfg)?),
                None => None,
            };
            plant(p, x, cfg, f, replay, args.lockstep)?
        }
        StageId::Estimator => match b.estimator {
            Estimator::Truth(e) => pipe(p, x, wait, cfg, f, e, Channel::Truth, Channel::State)?,
            Estimator::Eskf(e) => pipe(p, x, wait, cfg, f, *e, Channel::Sensors, Channel::State)?,
        },
        StageId::OuterLoop => match crate::net::envelope(cfg) {
            // a bridge may send references: the outer loop checks for one every cycle
            Some(envelope) => {
                let inbox = runtime::transport::iceoryx2::Inbox::open_with(
                    &p.node,
                    &p.domain,
                    Channel::Reference,
                    false,
                )?;
                let stage = Retargeting::new(b.outer, inbox, envelope);
                pipe(p, x, wait, cfg, f, stage, Channel::State, Channel::Setpoint)?
            }
            None => pipe(
                p,
                x,
                wait,
                cfg,
                f,
                b.outer,
                Channel::State,
                Channel::Setpoint,
            )?,
        },
        StageId::InnerLoop if cfg.estimator.kind == EstimatorKind::Truth => {
            inner::<X, PlantSample>(p, x, wait, cfg, f, args.lockstep, Channel::Truth)?
        }
        StageId::InnerLoop => {
            inner::<X, SensorSample>(p, x, wait, cfg, f, args.lockstep, Channel::Sensors)?
        }
        StageId::Logger => logger(p, x, cfg, args)?,
        StageId::Fanout => fanout(p, x, cfg)?,
        other => bail!("{} is not a stage process", other.name()),
    })
}

/// A one-input stage on [`runtime::stage::run_one_input`], with the config's limits, last
/// cycle and wait policy.
#[allow(clippy::too_many_arguments)]
fn pipe<S, X: Transport>(
    p: &mut StageProcess,
    x: &X,
    wait: WaitPolicy,
    cfg: &FlightConfig,
    faults: &[Fault],
    stage: S,
    input: Channel,
    output: Channel,
) -> Result<Exit>
where
    S: Stage,
    S::Input: Sample + Payload + Checked,
    S::Output: Payload + Plain + Checked,
{
    let wiring = OneInput {
        input,
        output,
        wait,
        limits: cfg.limits(),
        last_cycle: cfg.cycles(),
        faults,
    };
    Ok(run_one_input(p, x, &wiring, stage)?)
}
