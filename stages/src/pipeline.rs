//! The stage processes of the real-time pipeline, run as `cascade stage <name>` (or by any
//! executable the config names in their place): [`run_stage`] opens the configured transport
//! and [`run_stage_on`] runs the stage's runner from [`Runners::TABLE`], which puts its pure
//! library inside its shell — the runtime's one-input loop for the estimator and the outer loop
//! (`pipe`), and one file each for the others: [`crate::plant`], [`crate::inner`],
//! [`crate::logger`], [`crate::fanout`], [`crate::vision`] (camera and vision), [`crate::net`]
//! (the Zenoh bridge) and [`crate::outer`] (references from a ground station).
//!
//! Lock-step: the plant publishes sample k and steps only when the command of cycle k has
//! arrived — deterministic, and equal to `cascade simulate` bit for bit. Real time: the plant
//! ticks on an absolute clock, publishes sample k at tick k and integrates period k with the
//! newest command at that tick (the command of cycle k−1: a one-cycle delay, as on hardware).

use anyhow::{Result, bail};
use config::{FlightConfig, TransportChoice, WaitChoice};
use estimator::Estimator;
use protocol::Channel;
use protocol::validate::Checked;
use protocol::{ReferenceCommand, Sample, Stage, StageId};
use runtime::Payload;
use runtime::inject::Plain;
use runtime::stage::{OneInput, run_one_input};
use runtime::transport::frames::{self};
use runtime::transport::{Iceoryx2, SocketKind, Sockets, Transport, WaitPolicy};
use runtime::{Exit, StageProcess};
use std::path::Path;

pub use runtime::StageArgs;

use crate::outer::Retargeting;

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

/// How a stage's process runs: the registry's runner column ([`Runners::TABLE`]).
pub enum Runner<X> {
    /// Every channel through the flight's transport `X`.
    OnTransport(fn(&mut StageProcess, &X, &FlightConfig, &StageArgs) -> Result<Exit>),
    /// I/O of its own, opened from the config (the bench's frames beside the data channels).
    OwnIo(fn(&mut StageProcess, &FlightConfig, &StageArgs) -> Result<Exit>),
}

impl<X> Clone for Runner<X> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<X> Copy for Runner<X> {}

/// The runners of the stage processes, beside the registry (`protocol::stages::STAGES`, which
/// says when each starts and what it reads and publishes): a new stage process is its file and
/// one line here. A test checks that every stage the supervisor can start has one.
pub struct Runners<X>(std::marker::PhantomData<X>);

impl<X: Transport + 'static> Runners<X> {
    /// Stage id → runner.
    pub const TABLE: [(StageId, Runner<X>); 9] = [
        (StageId::Plant, Runner::OnTransport(crate::plant::run::<X>)),
        (StageId::Estimator, Runner::OnTransport(estimator::<X>)),
        (StageId::OuterLoop, Runner::OnTransport(outer_loop::<X>)),
        (
            StageId::InnerLoop,
            Runner::OnTransport(crate::inner::run::<X>),
        ),
        (
            StageId::Logger,
            Runner::OnTransport(crate::logger::run::<X>),
        ),
        (
            StageId::Fanout,
            Runner::OnTransport(crate::fanout::run::<X>),
        ),
        (StageId::Bridge, Runner::OnTransport(crate::net::run::<X>)),
        (StageId::Camera, Runner::OwnIo(crate::vision::camera)),
        (StageId::Vision, Runner::OwnIo(crate::vision::vision)),
    ];

    /// The runner of `id`, if it is a stage process.
    pub fn of(id: StageId) -> Option<Runner<X>> {
        Self::TABLE
            .into_iter()
            .find(|(s, _)| *s == id)
            .map(|(_, r)| r)
    }
}

/// Runs stage `id` until its last cycle or a signal, on the transport the config names.
pub fn run_stage(id: StageId, args: &StageArgs) -> Result<()> {
    let cfg = load_config(&args.config, args.duration)?;
    check_flyable(&cfg, args.lockstep)?;
    let mut p = StageProcess::new(id, &args.domain, &cfg.process_options(id, args.lockstep))?;
    let p = &mut p;
    // the transports, one line each: a new one is its file in `runtime` (or `network`) and
    // its config value
    let exit = match (Runners::<Iceoryx2>::of(id), cfg.pipeline.transport) {
        (None, _) => match id.info().start {
            protocol::stages::Start::External(_) => bail!(
                "{} has no built-in runner: the supervisor starts the executable `[stages.{}]` names",
                id.name(),
                id.info().key
            ),
            _ => bail!("{} is not a stage process", id.name()),
        },
        (Some(Runner::OwnIo(run)), _) => run(p, &cfg, args)?,
        (_, TransportChoice::Zenoh) => {
            let x = network::Zenoh::open(&args.domain, &crate::net::stage_link(&cfg))?;
            run_stage_on(p, &x, id, &cfg, args)?
        }
        (_, TransportChoice::Iceoryx2) if !cfg.remote_stages().is_empty() => {
            let shm = Iceoryx2::new(p.node.clone(), &args.domain, cfg.wake())?;
            let net = network::Zenoh::open(&args.domain, &crate::net::stage_link(&cfg))?;
            let x = network::transport::Split::new(shm, net, id, cfg.remote_stages());
            run_stage_on(p, &x, id, &cfg, args)?
        }
        (_, TransportChoice::Iceoryx2) => {
            let x = Iceoryx2::new(p.node.clone(), &args.domain, cfg.wake())?;
            run_stage_on(p, &x, id, &cfg, args)?
        }
        (_, TransportChoice::Uds) => {
            let x = Sockets::new(SocketKind::Unix, &args.domain, cfg.pipeline.fanout)?;
            run_stage_on(p, &x, id, &cfg, args)?
        }
        (_, TransportChoice::Udp) => {
            let x = Sockets::new(SocketKind::Udp, &args.domain, cfg.pipeline.fanout)?;
            run_stage_on(p, &x, id, &cfg, args)?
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

/// The bench's frames go on the flight's transport kind (the config refuses them over Zenoh).
pub(crate) fn frames_kind(cfg: &FlightConfig) -> frames::Kind {
    match cfg.pipeline.transport {
        TransportChoice::Iceoryx2 | TransportChoice::Zenoh => frames::Kind::Iceoryx2,
        TransportChoice::Uds => frames::Kind::Unix,
        TransportChoice::Udp => frames::Kind::Udp,
    }
}

/// Runs stage `id` as the process `p` on transport `x` (the pipeline's, or
/// [`runtime::transport::Memory`] in a test, on the process's clock) until its last cycle or a
/// signal: its runner from [`Runners::TABLE`], its heartbeats also where `x` sends them
/// ([`Transport::heartbeats`]).
pub fn run_stage_on<X: Transport + 'static>(
    p: &mut StageProcess,
    x: &X,
    id: StageId,
    cfg: &FlightConfig,
    args: &StageArgs,
) -> Result<Exit> {
    if let Some(mirror) = x.heartbeats(id)? {
        p.mirror_heartbeats(mirror);
    }
    match Runners::<X>::of(id) {
        Some(Runner::OnTransport(run)) => run(p, x, cfg, args),
        Some(Runner::OwnIo(run)) => run(p, cfg, args),
        None => bail!("{} is not a stage process", id.name()),
    }
}

/// The estimator: the filter on the sensors, or the truth passed through.
fn estimator<X: Transport>(
    p: &mut StageProcess,
    x: &X,
    cfg: &FlightConfig,
    args: &StageArgs,
) -> Result<Exit> {
    match cfg.build().estimator {
        Estimator::Truth(e) => pipe(p, x, cfg, args, e, Channel::Truth, Channel::State),
        Estimator::Eskf(e) => pipe(p, x, cfg, args, *e, Channel::Sensors, Channel::State),
    }
}

/// The outer loop, taking references from a bridge when the config has an envelope.
fn outer_loop<X: Transport>(
    p: &mut StageProcess,
    x: &X,
    cfg: &FlightConfig,
    args: &StageArgs,
) -> Result<Exit> {
    let outer = cfg.build().outer;
    let (input, output) = (Channel::State, Channel::Setpoint);
    match crate::net::envelope(cfg) {
        // a bridge may send references: the outer loop checks for one every cycle
        Some(envelope) => {
            let inbox = x.subscriber::<ReferenceCommand>(
                Channel::Reference,
                StageId::OuterLoop.name(),
                false,
            )?;
            let stage = Retargeting::new(outer, inbox, envelope);
            pipe(p, x, cfg, args, stage, input, output)
        }
        None => pipe(p, x, cfg, args, outer, input, output),
    }
}

/// A one-input stage on [`runtime::stage::run_one_input`], with the config's limits, last
/// cycle and wait policy, and the faults of `--inject`.
fn pipe<S, X: Transport>(
    p: &mut StageProcess,
    x: &X,
    cfg: &FlightConfig,
    args: &StageArgs,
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
        wait: wait_policy(cfg, args.lockstep),
        limits: cfg.limits(),
        last_cycle: cfg.cycles(),
        faults: &args.inject,
    };
    Ok(run_one_input(p, x, &wiring, stage)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use runtime::transport::Memory;

    #[test]
    fn every_stage_the_supervisor_can_start_has_one_runner() {
        // a stage without a built-in runner is started from its own executable
        let startable: Vec<StageId> = protocol::stages::start_order(|_| true)
            .into_iter()
            .filter(|id| !matches!(id.info().start, protocol::stages::Start::External(_)))
            .collect();
        for id in &startable {
            assert!(
                Runners::<Memory>::of(*id).is_some(),
                "{} has no runner",
                id.name()
            );
        }
        for (i, (id, _)) in Runners::<Memory>::TABLE.iter().enumerate() {
            assert!(startable.contains(id), "{} is never started", id.name());
            assert!(
                Runners::<Memory>::TABLE[i + 1..]
                    .iter()
                    .all(|(o, _)| o != id),
                "{} has two runners",
                id.name()
            );
        }
        assert!(Runners::<Memory>::of(StageId::Supervisor).is_none());
    }
}
