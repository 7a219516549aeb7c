//! The plant process (or a replay of a recording in its place): the periodic source of the
//! flight, lock-step or on an absolute clock.

use crate::pipeline::StageArgs;
use anyhow::{Context, Result, bail};
use config::{EstimatorKind, FlightConfig};
use protocol::Channel;
use protocol::flags;
use protocol::record::Cycle;
use protocol::validate::{Gate, Limits, Reject};
use protocol::{ActuatorCommand, PlantSample, Sample, SensorSample};
use runtime::clock::Clock;
use runtime::inject::{Fault, FaultKind, Outlet};
use runtime::source::{Schedule, Source, run_source};
use runtime::stage::{is_evaluation, stamp, step_done};
use runtime::transport::{Publish, Subscribe, Transport, WaitPolicy};
use runtime::{Exit, Flow, RuntimeError, StageProcess, Stats};
use std::path::Path;
use std::time::Duration;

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

/// The simulated vehicle, what it publishes and how it takes commands.
struct Sim<S, T> {
    out: PlantOut<S, T>,
    plant: plant_sim::Plant,
    sensors: plant_sim::Sensors,
    sched: plant_sim::Schedule,
    gate: Gate,
    seq: Option<u64>,
    limits: Limits,
    last: u64,
    clock: Clock,
}

/// What the real-time plant flies on: the newest command, and the watchdog's failsafe.
struct Flying {
    latest: ActuatorCommand,
    watchdog: plant_sim::watchdog::Watchdog,
    engaged: Option<plant_sim::watchdog::Engaged>,
    failsafe: config::FailsafeLaw,
    rate: f64,
    start_ns: u64,
    period_ns: u64,
}

impl Flying {
    /// Flying from `now_ns` on the first command, `latest`, the watchdog already asked.
    fn new(cfg: &FlightConfig, latest: ActuatorCommand, now_ns: u64) -> Self {
        let mut watchdog = cfg.watchdog();
        let engaged = watchdog.check(0, &latest);
        Self {
            latest,
            watchdog,
            engaged,
            failsafe: cfg.failsafe_law(),
            rate: cfg.controller.rate_hz,
            start_ns: now_ns,
            period_ns: (1e9 / cfg.controller.rate_hz).round() as u64,
        }
    }
}

/// The plant's runner: the simulator (or the replay of `--replay`) on transport `x`.
pub(crate) fn run<X: Transport>(
    p: &mut StageProcess,
    x: &X,
    cfg: &FlightConfig,
    args: &StageArgs,
) -> Result<Exit> {
    let replay = match &args.replay {
        Some(path) => Some(load_replay(path, cfg)?),
        None => None,
    };
    plant(p, x, cfg, &args.inject, replay, args.lockstep)
}

/// The plant: the cycle's clock — the runtime's command-woken loop in lock-step, its periodic
/// source loop ([`runtime::source::run_source`]) in real time.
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
    let out = PlantOut {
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
    let woken = protocol::topology::woken(Channel::Command, p.id, lockstep);
    let commands: X::Rx<ActuatorCommand> = x.subscriber(Channel::Command, p.id.name(), woken)?;
    let b = cfg.build();
    let mut sim = Sim {
        out,
        plant: b.plant,
        sensors: b.sensors,
        sched: cfg.schedule(),
        gate: Gate::new(),
        seq: None,
        limits,
        last: cfg.cycles(),
        clock: p.clock.clone(),
    };
    p.beat(protocol::lifecycle::READY);
    let now = sim.clock.now_ns();
    sim.publish(0, (now, now))?;
    if lockstep {
        let mut k = 0u64;
        return Ok(p.run_on(&commands, WaitPolicy::Block, |stats, cmd, wake| {
            sim.on_command(stats, cmd, wake, &mut k, &commands, continuous)
        })?);
    }
    // real time: after the first, commands are read at each tick, never waited for
    let latest = await_command(p, &commands, 0, Duration::from_secs(10))?;
    sim.seq = Some(latest.header.sequence);
    let fl = Flying::new(cfg, latest, sim.clock.now_ns());
    sim.fly_period(&mut p.stats, 0, &fl);
    let schedule = Schedule {
        start_ns: fl.start_ns,
        period_ns: fl.period_ns,
        ticks: 1..=sim.last,
        // a simulator's time advances by every period, late ones back to back
        late: runtime::Late::CatchUp,
    };
    let mut source = RealTime {
        sim: &mut sim,
        fl,
        commands,
    };
    Ok(run_source(p, &schedule, &mut source)?)
}

/// The real-time plant as the runtime's periodic source: each tick integrates a period on the
/// newest command and publishes the next samples.
struct RealTime<'s, S, T, R> {
    sim: &'s mut Sim<S, T>,
    fl: Flying,
    commands: R,
}

impl<S, T, R> Source for RealTime<'_, S, T, R>
where
    S: Publish<SensorSample>,
    T: Publish<PlantSample>,
    R: Subscribe<ActuatorCommand>,
{
    type Error = RuntimeError;

    fn tick(&mut self, stats: &mut Stats, t: runtime::Tick) -> Result<Flow, RuntimeError> {
        self.sim.on_tick(stats, t, &mut self.fl, &self.commands)
    }
}

impl<S: Publish<SensorSample>, T: Publish<PlantSample>> Sim<S, T> {
    /// Publishes the samples of cycle `k`.
    fn publish(&mut self, k: u64, (due_ns, wake_ns): (u64, u64)) -> Result<(), RuntimeError> {
        self.out.publish(
            &self.sched,
            &mut self.plant,
            &mut self.sensors,
            k,
            (due_ns, wake_ns),
        )
    }

    /// Lock-step: the command of cycle `k` steps the plant by a period (or, continuous, by
    /// its substeps with an evaluation round trip at each RK4 stage), then sample k + 1 goes
    /// out; a command of another cycle is dropped.
    fn on_command<R: Subscribe<ActuatorCommand>>(
        &mut self,
        stats: &mut Stats,
        cmd: &ActuatorCommand,
        wake: u64,
        k: &mut u64,
        commands: &R,
        continuous: bool,
    ) -> Result<Flow, RuntimeError> {
        if !stats.admit(&mut self.gate, cmd, &self.limits, wake) {
            return Ok(Flow::Continue);
        }
        stats.track_sequence(&mut self.seq, cmd.header.sequence);
        if cmd.header.cycle != *k {
            stats.dropped += 1;
            return Ok(Flow::Continue);
        }
        if *k == self.last {
            return Ok(step_done(stats, wake, *k, self.last, &self.clock));
        }
        if continuous {
            self.advance_evaluated(*k, commands)?;
        } else {
            self.sched.hold(&mut self.plant, *k, cmd);
        }
        *k += 1;
        let now = self.clock.now_ns();
        self.publish(*k, (cmd.header.publish_time_ns, now))?;
        Ok(step_done(stats, wake, *k - 1, self.last, &self.clock))
    }

    /// Period `k` with the controller inside every RK4 stage, one round trip per evaluation.
    fn advance_evaluated<R: Subscribe<ActuatorCommand>>(
        &mut self,
        k: u64,
        commands: &R,
    ) -> Result<(), RuntimeError> {
        let Sim {
            plant,
            out,
            sched,
            clock,
            ..
        } = self;
        let mut failure = None;
        for _ in 0..sched.substeps {
            plant.advance(sched.step_s(), k, &mut |s| match evaluate_remote(
                &mut out.truth,
                commands,
                s,
                clock,
            ) {
                Ok(c) => c,
                Err(e) => {
                    failure.get_or_insert(e);
                    ActuatorCommand::default()
                }
            });
        }
        match failure {
            Some(e) => Err(RuntimeError(format!("plant-sim: {e}"))),
            None => Ok(()),
        }
    }

    /// Real time: flies period `k` on the newest command — never one older than the
    /// deadline, flagged or not finite: the failsafe then — and books its compute against
    /// tick k + 1.
    fn fly_period(&mut self, stats: &mut Stats, k: u64, fl: &Flying) {
        let t0 = self.clock.now_ns();
        match fl.engaged {
            None => self.sched.hold(&mut self.plant, k, &fl.latest),
            Some(e) => {
                let since = (k - e.cycle) as f64 / fl.rate;
                let c = fl
                    .failsafe
                    .command(&self.sched.sample(&self.plant, k), since);
                self.sched.hold(&mut self.plant, k, &c);
            }
        }
        let done = self.clock.now_ns();
        stats.max_step_ns = stats.max_step_ns.max(done - t0);
        if done > fl.start_ns + (k + 1) * fl.period_ns {
            stats.overruns += 1;
        }
    }

    /// Real time, tick j (the end of period j − 1): the newest admitted command, the
    /// watchdog's verdict, sample j, then period j flown.
    fn on_tick<R: Subscribe<ActuatorCommand>>(
        &mut self,
        stats: &mut Stats,
        t: runtime::Tick,
        fl: &mut Flying,
        commands: &R,
    ) -> Result<Flow, RuntimeError> {
        let (j, wake) = (t.k, t.wake_ns);
        let k = j - 1;
        while let Some(c) = commands.try_next()? {
            // a command for a cycle not yet sensed is a lie
            if c.header.cycle > k {
                stats.rejected[Reject::Future as usize] += 1;
                continue;
            }
            if stats.admit(&mut self.gate, &c, &self.limits, wake) {
                stats.track_sequence(&mut self.seq, c.header.sequence);
                fl.latest = c;
            }
        }
        // the command of cycle k should be here by tick k + 1 (the failsafe needs none)
        if fl.latest.header.cycle < k && fl.engaged.is_none() {
            stats.overruns += 1;
        }
        // decided before sample j goes out, so it is flagged when period j is not flown on a
        // command
        let was = fl.engaged;
        fl.engaged = fl.watchdog.check(j, &fl.latest);
        if was.is_some() && fl.engaged.is_none() {
            self.out.flags &= !flags::FAILSAFE;
            eprintln!(
                "plant-sim: failsafe released at t = {:.3} s (fresh commands for failsafe.release_after_s)",
                j as f64 / fl.rate
            );
        }
        if let Some(e) = fl.engaged
            && e.cycle == j
        {
            self.out.flags |= flags::FAILSAFE;
            eprintln!(
                "plant-sim: failsafe at t = {:.3} s ({}; last command of cycle {})",
                e.cycle as f64 / fl.rate,
                e.reason.name(),
                fl.latest.header.cycle
            );
        }
        self.publish(j, (t.deadline_ns, wake))?;
        stats.cycles += 1;
        if j < self.last {
            self.fly_period(stats, j, fl);
        }
        Ok(Flow::Continue)
    }
}
