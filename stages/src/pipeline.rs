//! The stage processes of the real-time pipeline, run as `cascade stage <name>` (or by any
//! executable the config names in their place). Each is a thin loop over a pure stage library;
//! the transport is iceoryx2 shared memory through `protocol::services`.
//!
//! Lock-step: the plant publishes sample k and steps only when the command of cycle k has
//! arrived — deterministic, and equal to `cascade simulate` bit for bit. Real time: the plant
//! ticks on an absolute clock, publishes sample k at tick k and integrates period k with the
//! newest command at that tick (the command of cycle k−1: a one-cycle delay, as on hardware).

use crate::watch::InnerWatch;
use anyhow::{Context, Result, bail};
use config::{EstimatorKind, FlightConfig, TransportChoice, WaitChoice};
use estimator::Estimator;
use protocol::Channel;
use protocol::flags;
use protocol::record::Cycle;
use protocol::validate::{Checked, Gate, Limits, Reject};
use protocol::{
    ActuatorCommand, AttitudeSetpoint, PlantSample, Sample, SensorSample, Stage, StageId,
    StateAndSetpoint, StateEstimate,
};
use runtime::Payload;
use runtime::clock::Clock;
use runtime::inject::{Fault, FaultKind, Outlet, Plain};
use runtime::stage::{OneInput, is_evaluation, run_one_input, stamp, step_done};
use runtime::transport::frames::{self, FrameRx, FrameTx};
use runtime::transport::{
    Iceoryx2, Publish, SocketKind, Sockets, Subscribe, Transport, WaitPolicy,
};
use runtime::{Exit, Flow, Idle, RuntimeError, StageProcess, Stats, Tick};
use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

pub use runtime::StageArgs;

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
                let stage = Retargeting {
                    outer: b.outer,
                    inbox,
                    envelope,
                    taken: 0,
                    refused: 0,
                };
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

/// The outer loop with references from outside: before each step it takes the oldest
/// reference the bridge passed, if any (a polled shared-memory read, no wake-up; one a cycle, so
/// that its setpoint's flags answer for exactly one), checks it against the envelope again (the
/// bridge is another process) and retargets from that cycle on if a transfer to it keeps inside
/// the envelope ([`outer_loop::OuterLoop::retarget`]). The setpoint of that cycle says which
/// (`REFERENCE_TAKEN` or `REFERENCE_REFUSED`): the bridge counts its answers from them.
struct Retargeting {
    outer: outer_loop::OuterLoop,
    inbox: runtime::transport::iceoryx2::Inbox<protocol::ReferenceCommand>,
    envelope: network::bridge::Envelope,
    taken: u64,
    refused: u64,
}

impl Retargeting {
    /// The verdict on `r` at flight time `t`: a flag for the setpoint.
    fn take(&mut self, t: f64, r: &protocol::ReferenceCommand) -> u32 {
        let planned = network::bridge::admit(&self.envelope, r)
            .ok()
            .filter(|_| t.is_finite())
            .and_then(|r| {
                let goal = r.position.into();
                let plan = self
                    .outer
                    .retarget(t, goal, r.yaw, r.speed_m_s, &self.envelope);
                plan.ok()
            });
        if planned.is_some() {
            self.taken += 1;
            protocol::flags::REFERENCE_TAKEN
        } else {
            self.refused += 1;
            protocol::flags::REFERENCE_REFUSED
        }
    }
}

impl Stage for Retargeting {
    type Input = StateEstimate;
    type Output = AttitudeSetpoint;

    fn step(&mut self, input: &StateEstimate) -> AttitudeSetpoint {
        let verdict = match self.inbox.next() {
            Ok(Some(r)) => self.take(input.header.t, &r),
            _ => 0,
        };
        let mut out = self.outer.step(input);
        out.header.flags |= verdict;
        out
    }

    fn evaluate(&self, input: &StateEstimate) -> AttitudeSetpoint {
        self.outer.evaluate(input)
    }

    fn stop(&mut self) {
        if self.taken + self.refused > 0 {
            eprintln!(
                "outer-loop: references from the bridge: {} flown, {} refused",
                self.taken, self.refused
            );
        }
    }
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

/// The inner loop: triggered by the setpoint of cycle k, paired with the estimate of cycle k
/// (polled: the estimator does not wake the inner loop). Without a valid setpoint for
/// `failsafe.setpoint_timeout_s` it holds level at hover thrust on its estimate; without a
/// fresh estimate for `failsafe.estimate_timeout_s` it flags its commands
/// [`flags::FAILSAFE`], which the actuator side answers with its failsafe. The plant's clock
/// is read from `clock`, the estimator's input (of type `C`).
#[allow(clippy::too_many_arguments)]
fn inner<X: Transport, C: Payload + Checked>(
    p: &mut StageProcess,
    x: &X,
    wait: WaitPolicy,
    cfg: &FlightConfig,
    faults: &[Fault],
    lockstep: bool,
    clock: Channel,
) -> Result<Exit> {
    let me = p.id.name();
    let woken = |c| protocol::topology::woken(c, p.id, lockstep);
    let setpoints: X::Rx<AttitudeSetpoint> =
        x.subscriber(Channel::Setpoint, me, woken(Channel::Setpoint))?;
    let states: X::Rx<StateEstimate> = x.subscriber(Channel::State, me, woken(Channel::State))?;
    let ticks: X::Rx<C> = x.subscriber(clock, me, woken(clock))?;
    let limits = cfg.limits();
    let clock = p.clock.clone();
    let mut tx =
        Outlet::new(x.publisher(Channel::Command)?, p.id, faults, limits).with_clock(clock.clone());
    let mut stage = cfg.build().inner;
    let law = cfg.failsafe_law();
    let last = cfg.cycles();
    let rate = cfg.controller.rate_hz;
    let ticks_of = |ns: u64| (ns as f64 * 1e-9 * rate).round() as u64;
    let (mut seq, mut gate) = (None, Gate::new());
    let watch = std::cell::RefCell::new(InnerWatch::new(
        (!lockstep).then(|| {
            let (sp, est) = cfg.inner_loop_timeouts_ns();
            (ticks_of(sp), ticks_of(est))
        }),
        rate,
    ));
    let stage = std::cell::RefCell::new(&mut stage);
    let tx = std::cell::RefCell::new(&mut tx);
    let catch_up = |w: &mut InnerWatch, stats: &mut Stats, now: u64| -> Result<(), RuntimeError> {
        while let Some(c) = ticks.try_next()? {
            w.tick(stats, &c, &limits, now);
        }
        Ok(())
    };
    // the hold when the setpoints stop: checked while waiting, and on a rejected setpoint;
    // it ends the stage's work at the plant's last cycle, as a setpoint of that cycle would
    let fallback = |stats: &mut Stats, now: u64| -> Result<Flow, RuntimeError> {
        let mut w = watch.borrow_mut();
        catch_up(&mut w, stats, now)?;
        while let Some(s) = states.try_next()? {
            w.take(stats, &s, &limits, now);
        }
        if let Some(c) = w.hold(&law) {
            let c = stage.borrow_mut().number(c);
            let input_ns = c.header.publish_time_ns;
            tx.borrow_mut().send(&stamp(c, input_ns, now, &clock))?;
            if w.plant_cycle() >= last {
                return Ok(Flow::Done);
            }
        }
        Ok(Flow::Continue)
    };
    stage.borrow_mut().start();
    let on_setpoint = |stats: &mut Stats, sp: &AttitudeSetpoint, wake: u64| {
        let input_ns = sp.header.publish_time_ns;
        if !stats.admit(&mut gate, sp, &limits, wake) {
            return fallback(stats, wake);
        }
        let mut w = watch.borrow_mut();
        if is_evaluation(sp) {
            catch_up(&mut w, stats, wake)?;
            // lock-step: the newest estimate is the one this evaluation was made from
            while let Some(s) = states.try_next()? {
                w.take(stats, &s, &limits, wake);
            }
            let both = StateAndSetpoint {
                state: w.state.unwrap_or_default(),
                setpoint: *sp,
            };
            let c = Stage::evaluate(&**stage.borrow(), &both);
            tx.borrow_mut().send(&stamp(c, input_ns, wake, &clock))?;
            return Ok(Flow::Continue);
        }
        stats.track_sequence(&mut seq, sp.header.sequence);
        w.setpoint_at(sp.header.cycle);
        // the estimate of this cycle was published before the outer loop ran on it
        while w.state.is_none_or(|s| s.header.cycle < sp.header.cycle) {
            match states.try_next()? {
                Some(s) => {
                    w.take(stats, &s, &limits, wake);
                }
                None => break,
            }
        }
        let Some(st) = w.state else {
            stats.dropped += 1;
            return Ok(Flow::Continue);
        };
        let both = StateAndSetpoint {
            state: st,
            setpoint: *sp,
        };
        let mut c = Stage::step(&mut **stage.borrow_mut(), &both);
        if st.header.cycle != sp.header.cycle || sp.header.has(flags::STALE_INPUT) {
            c.header.flags |= flags::STALE_INPUT;
        }
        // at the setpoint's cycle: a backlog of this stage's own is no stale estimate
        if w.estimate_stale(sp.header.cycle) {
            c.header.flags |= flags::FAILSAFE;
        }
        tx.borrow_mut().send(&stamp(c, input_ns, wake, &clock))?;
        // the plant's clock only times the deadlines: read after the command is out, a cold
        // shared-memory read less between setpoint and command
        catch_up(&mut w, stats, wake)?;
        Ok(step_done(stats, wake, sp.header.cycle, last, &clock))
    };
    // quiet for half the setpoint deadline, then every period: the hold starts within a period
    // of the deadline, and no wait of a flowing cycle times out where its setpoint is due
    let period_ns = (1e9 / rate).round() as u64;
    let idle = (!lockstep).then(|| Idle {
        after_ns: (cfg.inner_loop_timeouts_ns().0 / 2).max(period_ns),
        every_ns: period_ns,
    });
    let exit = p.run_on_or_idle(&setpoints, wait, idle, on_setpoint, fallback)?;
    stage.borrow_mut().stop();
    Ok(exit)
}

/// The plant's two outputs: the sensor sample and the ground truth.
struct PlantOut<S, T> {
    sensors: S,
    truth: T,
    /// The estimator reads the truth (ground-truth mode), not the sensors.
    truth_feeds_estimator: bool,
    /// Status bits set on both samples ([`flags::FAILSAFE`] while the failsafe flies).
    flags: u32,
    /// Injected sensor freezes, with the sample frozen at while one is active.
    freezes: Vec<(Fault, Option<SensorSample>)>,
    /// A recording to publish instead of the simulation, indexed by cycle.
    replay: Option<Vec<Cycle>>,
    clock: Clock,
}

/// The cycles of the recording at `path`, indexed by cycle, covering the flight of `cfg`.
fn load_replay(path: &Path, cfg: &FlightConfig) -> Result<Vec<Cycle>> {
    let bytes = std::fs::read(path)
        .with_context(|| format!("--replay {}: cannot read it", path.display()))?;
    let cycles = protocol::record::read(&bytes)
        .map_err(|e| anyhow::anyhow!("--replay {}: {e}", path.display()))?;
    let n = cfg.cycles() as usize + 1;
    let mut by_cycle = vec![None; n];
    for c in cycles {
        if let Some(slot) = by_cycle.get_mut(c.truth.header.cycle as usize) {
            *slot = Some(c);
        }
    }
    by_cycle
        .into_iter()
        .enumerate()
        .map(|(k, c)| {
            c.with_context(|| {
                format!(
                    "--replay {}: cycle {k} is not in the recording (it must cover the {n} cycles of this flight; shorten it with --duration)",
                    path.display()
                )
            })
        })
        .collect()
}

/// A stuck sensor: its values repeat those of `held` (the stamps go on).
fn freeze(kind: FaultKind, held: &SensorSample, s: &mut SensorSample) {
    match kind {
        FaultKind::FreezeImu => (s.gyro, s.accel) = (held.gyro, held.accel),
        FaultKind::FreezeFix => {
            (s.fix_position, s.fix_quaternion) = (held.fix_position, held.fix_quaternion)
        }
        _ => {}
    }
}

impl<S: Publish<SensorSample>, T: Publish<PlantSample>> PlantOut<S, T> {
    /// Measures and publishes cycle `k`, due at `scheduled_ns`, started at `wake_ns`. The
    /// estimator's input goes last, so whatever it sets off finds the other already published
    /// (a lock-step logger woken by the cycle's command has every sample of the cycle).
    fn publish(
        &mut self,
        sched: &plant_sim::Schedule,
        plant: &mut plant_sim::Plant,
        sensors: &mut plant_sim::Sensors,
        k: u64,
        (scheduled_ns, wake_ns): (u64, u64),
    ) -> Result<(), RuntimeError> {
        let (mut truth, mut measured) = match &self.replay {
            Some(r) => (r[k as usize].truth, r[k as usize].sensors),
            None => sched.sense(plant, sensors, k),
        };
        for (f, held) in &mut self.freezes {
            if !f.active(measured.header.t) {
                *held = None;
                continue;
            }
            // a fix freezes at the first one delivered, the IMU at once
            if held.is_none()
                && (f.kind != FaultKind::FreezeFix || measured.has(protocol::sensor::POSITION))
            {
                *held = Some(measured);
            }
            if let Some(h) = held {
                freeze(f.kind, h, &mut measured);
            }
        }
        for h in [&mut truth.header, &mut measured.header] {
            h.scheduled_time_ns = scheduled_ns;
            h.wake_time_ns = wake_ns;
            h.flags |= self.flags;
        }
        let c = &self.clock;
        if self.truth_feeds_estimator {
            self.sensors.send(&stamp_source(measured, c))?;
            self.truth.send(&stamp_source(truth, c))
        } else {
            self.truth.send(&stamp_source(truth, c))?;
            self.sensors.send(&stamp_source(measured, c))
        }
    }
}

/// Stamps a plant sample's publish time, which is also the source time of all it sets off.
fn stamp_source<T: Sample>(mut s: T, clock: &Clock) -> T {
    let h = s.header_mut();
    let now = clock.now_ns();
    (h.publish_time_ns, h.source_time_ns) = (now, now);
    s
}

/// Sends `s` as an evaluation and waits for the stages' answer.
fn evaluate_remote<P: Publish<PlantSample>, R: Subscribe<ActuatorCommand>>(
    tx: &mut P,
    commands: &R,
    s: &PlantSample,
    clock: &Clock,
) -> Result<ActuatorCommand> {
    let mut s = *s;
    s.header.flags |= flags::EVALUATION;
    let now = clock.now_ns();
    tx.send(&stamp(s, now, now, clock))?;
    let until = now + 10_000_000_000;
    loop {
        while let Some(c) = commands.wait(Duration::from_millis(5))? {
            if is_evaluation(&c) {
                return Ok(c);
            }
        }
        if clock.now_ns() > until {
            bail!("no answer to an evaluation within 10 s: is the inner loop running?");
        }
    }
}

/// Waits up to `timeout` for the command of `cycle`.
fn await_command<R: Subscribe<ActuatorCommand>>(
    p: &StageProcess,
    rx: &R,
    cycle: u64,
    timeout: Duration,
) -> Result<ActuatorCommand> {
    let until = p.clock.now_ns() + timeout.as_nanos() as u64;
    loop {
        while let Some(c) = rx.wait(Duration::from_millis(5))? {
            if c.header.cycle == cycle {
                return Ok(c);
            }
        }
        if p.signalled() {
            bail!("stopped by signal while waiting for the first command");
        }
        if p.clock.now_ns() > until {
            bail!("no command for cycle {cycle} within {timeout:?}: is the inner loop running?");
        }
    }
}

/// The plant: the cycle's clock.
fn plant<X: Transport>(
    p: &mut StageProcess,
    x: &X,
    cfg: &FlightConfig,
    faults: &[Fault],
    replay: Option<Vec<Cycle>>,
    lockstep: bool,
) -> Result<Exit> {
    let limits = cfg.limits();
    let truth_in = cfg.estimator.kind == EstimatorKind::Truth;
    // a replay publishes recorded cycles: no evaluation round trips (they change no stage)
    let continuous = cfg.controller.continuous && replay.is_none();
    // the faults hit what the estimator reads; the logger's other channel stays true
    let (f_sensors, f_truth) = if truth_in {
        (&[][..], faults)
    } else {
        (faults, &[][..])
    };
    let mut out = PlantOut {
        sensors: Outlet::new(x.publisher(Channel::Sensors)?, p.id, f_sensors, limits)
            .with_clock(p.clock.clone()),
        truth: Outlet::new(x.publisher(Channel::Truth)?, p.id, f_truth, limits)
            .with_clock(p.clock.clone()),
        truth_feeds_estimator: truth_in,
        flags: 0,
        freezes: faults
            .iter()
            .filter(|f| matches!(f.kind, FaultKind::FreezeImu | FaultKind::FreezeFix))
            .map(|f| (f.clone(), None))
            .collect(),
        replay,
        clock: p.clock.clone(),
    };
    let clock = p.clock.clone();
    let mut gate = Gate::new();
    let woken = protocol::topology::woken(Channel::Command, p.id, lockstep);
    let commands: X::Rx<ActuatorCommand> = x.subscriber(Channel::Command, p.id.name(), woken)?;
    let b = cfg.build();
    let (mut plant, mut sensors) = (b.plant, b.sensors);
    let sched = cfg.schedule();
    let last = cfg.cycles();
    p.beat(protocol::lifecycle::READY);
    let now = clock.now_ns();
    out.publish(&sched, &mut plant, &mut sensors, 0, (now, now))?;
    if lockstep {
        let mut k = 0u64;
        let mut seq = None;
        return Ok(p.run_on(&commands, WaitPolicy::Block, |stats, cmd, wake| {
            if !stats.admit(&mut gate, cmd, &limits, wake) {
                return Ok(Flow::Continue);
            }
            stats.track_sequence(&mut seq, cmd.header.sequence);
            if cmd.header.cycle != k {
                stats.dropped += 1;
                return Ok(Flow::Continue);
            }
            if k == last {
                return Ok(step_done(stats, wake, k, last, &clock));
            }
            if continuous {
                // the controller inside every RK4 stage, one round trip per evaluation
                let mut failure = None;
                for _ in 0..sched.substeps {
                    plant.advance(sched.step_s(), k, &mut |s| match evaluate_remote(
                        &mut out.truth,
                        &commands,
                        s,
                        &clock,
                    ) {
                        Ok(c) => c,
                        Err(e) => {
                            failure.get_or_insert(e);
                            ActuatorCommand::default()
                        }
                    });
                }
                if let Some(e) = failure {
                    return Err(RuntimeError(format!("plant-sim: {e}")));
                }
            } else {
                sched.hold(&mut plant, k, cmd);
            }
            k += 1;
            let now = clock.now_ns();
            let due = cmd.header.publish_time_ns;
            out.publish(&sched, &mut plant, &mut sensors, k, (due, now))?;
            Ok(step_done(stats, wake, k - 1, last, &clock))
        })?);
    }
    // real time: after the first, commands are read at each tick, never waited for
    let mut latest = await_command(p, &commands, 0, Duration::from_secs(10))?;
    let period = (1e9 / cfg.controller.rate_hz).round() as u64;
    let start = clock.now_ns();
    let mut seq = Some(latest.header.sequence);
    let mut watchdog = cfg.watchdog();
    let failsafe = cfg.failsafe_law();
    let rate = cfg.controller.rate_hz;
    // flies period k on the newest command — never one older than the deadline, flagged or
    // not finite: the failsafe then — and books its compute against tick k + 1
    let fly_period = |stats: &mut Stats,
                      plant: &mut plant_sim::Plant,
                      k: u64,
                      latest: &ActuatorCommand,
                      engaged: Option<plant_sim::watchdog::Engaged>| {
        let t0 = clock.now_ns();
        match engaged {
            None => sched.hold(plant, k, latest),
            Some(e) => {
                let since = (k - e.cycle) as f64 / rate;
                let c = failsafe.command(&sched.sample(plant, k), since);
                sched.hold(plant, k, &c);
            }
        }
        let done = clock.now_ns();
        stats.max_step_ns = stats.max_step_ns.max(done - t0);
        if done > start + (k + 1) * period {
            stats.overruns += 1;
        }
    };
    let mut engaged = watchdog.check(0, &latest);
    fly_period(&mut p.stats, &mut plant, 0, &latest, engaged);
    let on_tick = |stats: &mut Stats, t: runtime::Tick| -> Result<Flow, RuntimeError> {
        // tick j ends period k = j − 1
        let (j, wake) = (t.k, t.wake_ns);
        let k = j - 1;
        while let Some(c) = commands.try_next()? {
            // a command for a cycle not yet sensed is a lie
            if c.header.cycle > k {
                stats.rejected[Reject::Future as usize] += 1;
                continue;
            }
            if stats.admit(&mut gate, &c, &limits, wake) {
                stats.track_sequence(&mut seq, c.header.sequence);
                latest = c;
            }
        }
        // the command of cycle k should be here by tick k + 1 (the failsafe needs none)
        if latest.header.cycle < k && engaged.is_none() {
            stats.overruns += 1;
        }
        // decided before sample j goes out, so it is flagged when period j is not flown on a
        // command
        let was = engaged;
        engaged = watchdog.check(j, &latest);
        if was.is_some() && engaged.is_none() {
            out.flags &= !flags::FAILSAFE;
            eprintln!(
                "plant-sim: failsafe released at t = {:.3} s (fresh commands for failsafe.release_after_s)",
                j as f64 / rate
            );
        }
        if let Some(e) = engaged
            && e.cycle == j
        {
            out.flags |= flags::FAILSAFE;
            eprintln!(
                "plant-sim: failsafe at t = {:.3} s ({}; last command of cycle {})",
                e.cycle as f64 / rate,
                e.reason.name(),
                latest.header.cycle
            );
        }
        out.publish(&sched, &mut plant, &mut sensors, j, (t.deadline_ns, wake))?;
        stats.cycles += 1;
        if j < last {
            fly_period(stats, &mut plant, j, &latest, engaged);
        }
        Ok(Flow::Continue)
    };
    Ok(p.run_ticks(start, period, 1..=last, runtime::Late::CatchUp, on_tick)?)
}

/// The camera frames of a flight: `pipeline.payload_rate_hz` for as long as its control
/// cycles last.
fn frame_count(cfg: &FlightConfig) -> u64 {
    (cfg.cycles() as f64 / cfg.controller.rate_hz * cfg.pipeline.payload_rate_hz).floor() as u64
}

/// Where the vision process writes its frames' times.
pub const FRAMES_CSV: &str = "frames.csv";

/// The bench's camera: a frame of `pipeline.payload_bytes` every `1 / payload_rate_hz`, written
/// in place and sent on the flight's transport ([`frames`]).
fn camera(
    p: &mut StageProcess,
    cfg: &FlightConfig,
    args: &StageArgs,
    kind: frames::Kind,
) -> Result<Exit> {
    let bytes = cfg.pipeline.payload_bytes;
    let mut tx = FrameTx::open(kind, &p.node, &args.domain, bytes)?;
    let period = (1e9 / cfg.pipeline.payload_rate_hz).round() as u64;
    let last = frame_count(cfg);
    // the vision process subscribed before this one started; its socket may still be binding
    let start = p.clock.now_ns() + period;
    let on_tick = |stats: &mut Stats, _tick: Tick| -> Result<Flow, RuntimeError> {
        if tx.send(bytes)? {
            stats.cycles += 1;
        } else {
            stats.dropped += 1;
        }
        Ok(Flow::Continue)
    };
    Ok(p.run_ticks(start, period, 0..=last, runtime::Late::Skip, on_tick)?)
}

/// The bench's vision front-end: woken by each camera frame, takes it (header and last word:
/// the image stays where it is), and at the end writes every frame's times to
/// [`FRAMES_CSV`] in the flight's folder.
fn vision(
    p: &mut StageProcess,
    cfg: &FlightConfig,
    args: &StageArgs,
    kind: frames::Kind,
) -> Result<Exit> {
    let mut rx = FrameRx::open(kind, &p.node, &args.domain, cfg.pipeline.payload_bytes)?;
    let last = frame_count(cfg);
    let mut taken: Vec<frames::Taken> = Vec::with_capacity(last as usize + 1);
    // the camera's last frame, or two seconds past the flight's end if frames stopped coming
    let flight_ns = (cfg.cycles() as f64 / cfg.controller.rate_hz * 1e9) as u64;
    let give_up = p.clock.now_ns() + flight_ns + 2_000_000_000;
    let beat_ns = runtime::HEARTBEAT_PERIOD.as_nanos() as u64;
    let mut next_beat = p.clock.now_ns() + beat_ns;
    p.beat(protocol::lifecycle::READY);
    let mut seq = None;
    let exit = loop {
        if let Some(t) = rx.take(runtime::HEARTBEAT_PERIOD)? {
            p.stats.track_sequence(&mut seq, t.header.sequence);
            p.stats.cycles += 1;
            if taken.len() < taken.capacity() {
                taken.push(t);
            }
            if t.header.sequence >= last {
                break Exit::Done;
            }
        }
        let now = p.clock.now_ns();
        if now >= give_up {
            break Exit::Done;
        }
        if now >= next_beat {
            next_beat = now + beat_ns;
            p.beat(protocol::lifecycle::RUNNING);
            if p.signalled() {
                break Exit::Signal;
            }
        }
    };
    if let Some(out) = &args.out {
        let path = out.join(FRAMES_CSV);
        let mut w = std::io::BufWriter::new(
            std::fs::File::create(&path)
                .with_context(|| format!("cannot write {}", path.display()))?,
        );
        writeln!(
            w,
            "sequence,bytes,publish_ns,wake_ns,taken_ns,prev_send_ns,intact"
        )?;
        for t in &taken {
            let h = &t.header;
            writeln!(
                w,
                "{},{},{},{},{},{},{}",
                h.sequence,
                t.len,
                h.publish_ns,
                t.wake_ns,
                t.taken_ns,
                h.prev_send_ns,
                t.intact as u8
            )?;
        }
        w.flush()?;
    }
    Ok(exit)
}

/// Extra subscribers on the state channel (the bench's fan-out), each read every millisecond
/// as a monitor or a telemetry link would.
fn fanout<X: Transport>(p: &mut StageProcess, x: &X, cfg: &FlightConfig) -> Result<Exit> {
    let subs: Vec<X::Rx<StateEstimate>> = (0..cfg.pipeline.fanout)
        .map(|i| x.subscriber(Channel::State, &format!("fanout-{i}"), false))
        .collect::<Result<_, _>>()?;
    let last = cfg.cycles();
    let mut seqs = vec![None; subs.len()];
    let mut newest = vec![0u64; subs.len()];
    Ok(p.run_every(Duration::from_millis(1), |stats| {
        for ((rx, seq), top) in subs.iter().zip(&mut seqs).zip(&mut newest) {
            while let Some(s) = rx.try_next()? {
                if !is_evaluation(&s) {
                    stats.track_sequence(seq, s.header.sequence);
                    *top = s.header.cycle;
                }
            }
        }
        stats.cycles = newest.iter().copied().min().unwrap_or(0);
        Ok(if newest.iter().all(|&c| c >= last) {
            Flow::Done
        } else {
            Flow::Continue
        })
    })?)
}

/// The logger's bookkeeping, bounded: which samples the cycles of a sliding window have (to
/// know when the flight's last cycle is complete), sequence gaps and invalid samples. The
/// record itself is the recording; nothing here grows with the flight.
struct Book {
    /// (cycle, present bits) per slot `cycle % WINDOW`.
    window: Vec<(u64, u8)>,
    complete: u64,
    last_cycle: u64,
    seqs: [Option<u64>; CHANNELS],
    gaps: [u64; CHANNELS],
    invalid: [u64; CHANNELS],
    /// Samples booked per channel.
    seen: [u64; CHANNELS],
    /// Whether a channel's silence was said.
    silent_said: [bool; CHANNELS],
    limits: Limits,
}

/// A recorded channel that has delivered nothing while the plant's truth delivered this many
/// samples is said to be missing (its subscription delivers nothing: a recording must never
/// lack a channel silently).
const SILENT_AFTER: u64 = 500;

/// Cycles the logger's window spans (samples of a cycle arrive within a few cycles of each
/// other; one older than this still goes into the recording, it only cannot complete a cycle).
const WINDOW: usize = 1 << 13;

/// Channels the logger records by cycle, from the graph.
pub const CHANNELS: usize = protocol::topology::RECORDED_COUNT;
const ALL: u8 = protocol::topology::ALL_PRESENT;

impl Book {
    fn new(cfg: &FlightConfig) -> Self {
        Book {
            window: vec![(u64::MAX, 0); WINDOW],
            complete: 0,
            last_cycle: cfg.cycles(),
            seqs: [None; CHANNELS],
            gaps: [0; CHANNELS],
            invalid: [0; CHANNELS],
            seen: [0; CHANNELS],
            silent_said: [false; CHANNELS],
            limits: cfg.limits(),
        }
    }

    /// Books sample `s` of channel `ch`, unless it is a valid evaluation (not a cycle: neither
    /// booked nor recorded; a corrupt sample is whatever its flags say). `Err`: skip it;
    /// `Ok(what)`: record it, and say `what` if anything.
    fn take<T: Checked>(&mut self, ch: Channel, s: &T) -> Result<Option<String>, ()> {
        let checked = s.check_values(&self.limits);
        if checked.is_ok() && is_evaluation(s) {
            return Err(());
        }
        let i = protocol::topology::recorded_index(ch);
        self.seen[i] += 1;
        let mut said = None;
        if let Err(e) = checked {
            self.invalid[i] += 1;
            said = Some(format!(
                "invalid sample on {} (cycle {}): {}",
                recorder::topic(ch),
                s.header().cycle,
                e.name()
            ));
        } else {
            let mut gaps = Stats::default();
            gaps.track_sequence(&mut self.seqs[i], s.header().sequence);
            if gaps.dropped > 0 {
                said = Some(format!(
                    "{} sample(s) missing on {} before sequence {}",
                    gaps.dropped,
                    recorder::topic(ch),
                    s.header().sequence
                ));
            }
            self.gaps[i] = self.gaps[i].saturating_add(gaps.dropped);
        }
        let c = s.header().cycle;
        if c > self.last_cycle {
            return Ok(said);
        }
        let slot = &mut self.window[c as usize % WINDOW];
        if slot.0 != c {
            if slot.0 != u64::MAX && slot.0 > c {
                return Ok(said); // older than the window
            }
            *slot = (c, 0);
        }
        if slot.1 & (1 << i) == 0 {
            slot.1 |= 1 << i;
            if slot.1 == ALL {
                self.complete += 1;
            }
        }
        Ok(said)
    }

    /// The recorded channels that have delivered nothing while the truth delivered `after`
    /// samples (at least one), each said once.
    fn silent(&mut self, after: u64) -> Vec<String> {
        let truth = self.seen[protocol::topology::recorded_index(Channel::Truth)];
        let mut out = Vec::new();
        for (i, ch) in protocol::topology::RECORDED.iter().enumerate() {
            if truth >= after.max(1) && self.seen[i] == 0 && !self.silent_said[i] {
                self.silent_said[i] = true;
                out.push(format!(
                    "no sample of {} has arrived in {truth} cycles: the recording lacks that channel",
                    recorder::topic(*ch)
                ));
            }
        }
        out
    }

    /// Whether the flight's last cycle has its true state.
    fn saw_last(&self) -> bool {
        let slot = self.window[self.last_cycle as usize % WINDOW];
        slot.0 == self.last_cycle
            && slot.1 & protocol::topology::present_bit(protocol::Channel::Truth) != 0
    }
}

/// What the logger says about the stages from their heartbeats: a start, a restart (a new
/// pid), a failure, new rejections.
#[derive(Default)]
struct Stages {
    last: std::collections::HashMap<u32, protocol::Heartbeat>,
}

impl Stages {
    fn take(&mut self, h: &protocol::Heartbeat, say: &mut impl FnMut(&str, String)) {
        let name = StageId::from_wire(h.header.stage).map_or("?", |s| s.name());
        let before = self.last.insert(h.header.stage, *h);
        match before {
            None => say(name, format!("{name} started (pid {})", h.pid)),
            Some(b) if b.pid != h.pid => say(name, format!("{name} restarted (pid {})", h.pid)),
            Some(b) => {
                if h.state == protocol::lifecycle::FAILED && b.state != h.state {
                    say(name, format!("{name} failed"));
                }
                for r in Reject::ALL {
                    let (n, was) = (h.rejected[r as usize], b.rejected[r as usize]);
                    if n > was {
                        say(
                            name,
                            format!(
                                "{name} rejected {} input sample(s): {} (total {n})",
                                n - was,
                                r.name()
                            ),
                        );
                    }
                }
            }
        }
    }
}

/// The logger's peak resident memory, KiB (VmHWM), if the kernel says.
fn peak_rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// After a signal the logger takes what still arrives until nothing has for this long.
const DRAIN_QUIET: Duration = Duration::from_millis(100);
/// … and for this long at most.
const DRAIN_AT_MOST: Duration = Duration::from_secs(2);

/// The logger: streams every sample of every channel, the heartbeats and its events to the
/// flight's recording (`recorder`) as they arrive. log.csv, the summary and the plots are
/// derived from the recording afterwards (`cascade export`, which the supervisor runs).
fn logger<X: Transport>(
    p: &mut StageProcess,
    x: &X,
    cfg: &FlightConfig,
    args: &StageArgs,
) -> Result<Exit> {
    let out_dir = args.out.clone().context("the logger needs --out DIR")?;
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("cannot create {}", out_dir.display()))?;
    let me = p.id.name();
    let woken = |c| protocol::topology::woken(c, p.id, args.lockstep);
    let plants: X::Rx<PlantSample> = x.subscriber(Channel::Truth, me, woken(Channel::Truth))?;
    let sensors: X::Rx<SensorSample> =
        x.subscriber(Channel::Sensors, me, woken(Channel::Sensors))?;
    let states: X::Rx<StateEstimate> = x.subscriber(Channel::State, me, woken(Channel::State))?;
    let setpoints: X::Rx<AttitudeSetpoint> =
        x.subscriber(Channel::Setpoint, me, woken(Channel::Setpoint))?;
    // lock-step: woken by each command, the last sample of a cycle or an evaluation
    let commands: X::Rx<ActuatorCommand> =
        x.subscriber(Channel::Command, me, woken(Channel::Command))?;
    // the stages' heartbeats (over iceoryx2 whatever the data transport), polled
    let heartbeats: runtime::transport::iceoryx2::Inbox<protocol::Heartbeat> =
        runtime::transport::iceoryx2::Inbox::open_with(
            &p.node,
            &p.domain,
            Channel::Heartbeat,
            false,
        )?;
    // the references a ground station sent that the bridge passed (iceoryx2 too), polled
    let references: runtime::transport::iceoryx2::Inbox<protocol::ReferenceCommand> =
        runtime::transport::iceoryx2::Inbox::open_with(
            &p.node,
            &p.domain,
            Channel::Reference,
            false,
        )?;
    let mut book = Book::new(cfg);
    let clock = p.clock.clone();
    let flight = recorder::Flight {
        config_toml: cfg.resolved_toml(),
        mode: if args.lockstep {
            "lockstep"
        } else {
            "realtime"
        },
        last_cycle: book.last_cycle,
        rate_hz: cfg.controller.rate_hz,
        injections: args.flight_faults.iter().map(|f| f.to_string()).collect(),
    };
    // a recording that cannot start or stops (a full disk) is said once; the vehicle flies on
    // and the logger goes on reading, so no stage ever waits on it
    // the live view is fed what the recorder is (and goes on when the disk is full)
    let (live, mut feed) = match args.live.map(crate::live::Live::start).transpose() {
        Ok(Some((l, f))) => (Some(l), Some(f)),
        Ok(None) => (None, None),
        Err(e) => bail!("{e}"),
    };
    if let Some(l) = &live {
        eprintln!(
            "logger: live view for Foxglove on ws://127.0.0.1:{} (Open connection → Foxglove WebSocket; Foxglove Studio 1.x: ws://127.0.0.1:{})",
            l.port(),
            l.v1_port()
        );
    }
    let started =
        recorder::Recorder::start(&out_dir, flight, clock.now_ns()).map(|r| match feed.take() {
            Some(mut f) => r.with_tee(Box::new(move |topic, t_ns, data| f.send(topic, t_ns, data))),
            None => r,
        });
    let mut rec = match started {
        Ok(r) => {
            eprintln!(
                "logger: recording to {}",
                r.path().map_or(String::new(), |p| p.display().to_string())
            );
            Some(r)
        }
        Err(e) => {
            eprintln!("logger: {e}; the vehicle flies on without a record");
            None
        }
    };
    let mut stages = Stages::default();
    // after the plant's last sample, what is still missing gets this long to arrive (a stage
    // that failed or skipped a cycle never sends it)
    let grace_ns = 200_000_000;
    let mut last_truth_ns: Option<u64> = None;
    let mut failsafe = false;
    // `commands`: whether to drain the commands too (in lock-step they wake the loop, which
    // takes them itself)
    let mut step = |book: &mut Book,
                    rec: &mut Option<recorder::Recorder>,
                    stats: &mut Stats,
                    commands_too: bool| {
        let say = |rec: &mut Option<recorder::Recorder>, source: &str, what: String| {
            eprintln!("logger: {what}");
            if let Some(r) = rec.as_mut() {
                r.event(source, &what);
            }
        };
        macro_rules! drain {
            ($rx:expr, $ch:expr) => {
                while let Some(s) = $rx.try_next()? {
                    match book.take($ch, &s) {
                        Err(()) => continue,
                        Ok(Some(what)) => say(rec, me, what),
                        Ok(None) => {}
                    }
                    if $ch == Channel::Truth {
                        let fs = s.header().flags & flags::FAILSAFE != 0;
                        if fs != failsafe {
                            failsafe = fs;
                            let what = if fs {
                                format!("the plant flies its failsafe (cycle {})", s.header().cycle)
                            } else {
                                format!("the plant's failsafe ended (cycle {})", s.header().cycle)
                            };
                            say(rec, "plant-sim", what);
                        }
                    }
                    if let Some(r) = rec.as_mut() {
                        r.record($ch, &s);
                    }
                }
            };
        }
        drain!(plants, Channel::Truth);
        drain!(sensors, Channel::Sensors);
        drain!(states, Channel::State);
        drain!(setpoints, Channel::Setpoint);
        if commands_too {
            drain!(commands, Channel::Command);
        }
        for what in book.silent(SILENT_AFTER) {
            say(rec, me, what);
        }
        while let Some(h) = heartbeats.next()? {
            stages.take(&h, &mut |source, what| say(rec, source, what));
            if let Some(r) = rec.as_mut() {
                r.record(Channel::Heartbeat, &h);
            }
        }
        while let Some(c) = references.next()? {
            if let Some(r) = rec.as_mut() {
                r.record(Channel::Reference, &c);
            }
        }
        if let Some(r) = rec.as_mut()
            && let Err(e) = r.tick(clock.now_ns())
        {
            eprintln!("logger: {e}; the vehicle flies on");
        }
        stats.cycles = book.complete;
        if book.saw_last() {
            last_truth_ns.get_or_insert_with(|| clock.now_ns());
        }
        let done = book.complete > book.last_cycle
            || last_truth_ns.is_some_and(|t| clock.now_ns() > t + grace_ns);
        Ok::<_, RuntimeError>(if done { Flow::Done } else { Flow::Continue })
    };
    let exit = if args.lockstep {
        // lock-step runs as fast as it can (continuous-time configs send dozens of evaluations
        // per cycle): drain at every command, or the buffers overflow between polls
        p.run_on(&commands, WaitPolicy::Block, |stats, c, _| {
            if let Ok(what) = book.take(Channel::Command, c) {
                if let Some(w) = what {
                    eprintln!("logger: {w}");
                }
                if let Some(r) = rec.as_mut() {
                    r.record(Channel::Command, c);
                }
            }
            step(&mut book, &mut rec, stats, false)
        })?
    } else {
        // real time: polled, never woken per sample; a wake-up per sample would cost the
        // control stages more than anything else in their cycle
        let poll = Duration::from_secs_f64(cfg.pipeline.logger_poll_ms * 1e-3);
        p.run_every(poll, |stats| step(&mut book, &mut rec, stats, true))?
    };
    if exit == Exit::Signal {
        // stopped by a signal: what the stages published before they stopped is still in the
        // buffers, and a stage signalled with it may still be finishing its cycle; take all
        // of it, until nothing new has come for a while
        let poll = Duration::from_secs_f64(cfg.pipeline.logger_poll_ms * 1e-3);
        let mut stats = Stats::default();
        let (since, mut quiet_since) = (Instant::now(), Instant::now());
        let mut seen = rec.as_ref().map_or(0, |r| r.samples);
        while since.elapsed() < DRAIN_AT_MOST && quiet_since.elapsed() < DRAIN_QUIET {
            step(&mut book, &mut rec, &mut stats, true)?;
            let now = rec.as_ref().map_or(0, |r| r.samples);
            if now != seen {
                (seen, quiet_since) = (now, Instant::now());
            }
            std::thread::sleep(poll);
        }
    }
    // a channel that never delivered is said before the file closes, however short the flight
    for what in book.silent(1) {
        eprintln!("logger: {what}");
        if let Some(r) = rec.as_mut() {
            r.event(me, &what);
        }
    }
    // the view sends what is queued and stops; what it could not take is said
    let live_dropped = live.map(|l| l.finish());
    if let Some(n) = live_dropped.filter(|&n| n > 0) {
        eprintln!(
            "logger: the live view dropped {n} messages (its queue was full); the recording has them"
        );
    }
    let Some(mut r) = rec else {
        return Ok(exit);
    };
    if let Some(e) = r.take_stopped() {
        eprintln!("logger: {e}; the vehicle flies on");
    }
    let samples = r.samples;
    let mut end = std::collections::BTreeMap::from([
        ("cycles_complete".to_string(), book.complete.to_string()),
        // per recorded channel, in graph order: a channel short of the truth's is visible
        ("samples".to_string(), format!("{:?}", book.seen)),
        ("gaps".to_string(), format!("{:?}", book.gaps)),
        ("invalid".to_string(), format!("{:?}", book.invalid)),
        (
            "ended".to_string(),
            match exit {
                Exit::Done => "the flight's last cycle",
                _ => "a signal",
            }
            .to_string(),
        ),
    ]);
    if let Some(kib) = peak_rss_kib() {
        end.insert("logger_peak_rss_kib".into(), kib.to_string());
    }
    if let Some(n) = live_dropped {
        end.insert("live_view_dropped".into(), n.to_string());
    }
    match r.finish(&end) {
        Ok(files) => eprintln!(
            "logger: recorded {samples} samples ({} complete cycles) in {}",
            book.complete,
            files
                .iter()
                .map(|f| f.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
        Err(e) => eprintln!("logger: {e}"),
    }
    Ok(exit)
}
