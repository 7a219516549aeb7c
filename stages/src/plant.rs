//! The plant process (or a replay of a recording in its place): the periodic source of the
//! flight, lock-step or on an absolute clock.

use anyhow::{Context, Result, bail};
use config::{EstimatorKind, FlightConfig};
use protocol::Channel;
use protocol::flags;
use protocol::record::Cycle;
use protocol::validate::{Gate, Reject};
use protocol::{ActuatorCommand, PlantSample, Sample, SensorSample};
use runtime::clock::Clock;
use runtime::inject::{Fault, FaultKind, Outlet};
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
pub(crate) fn load_replay(path: &Path, cfg: &FlightConfig) -> Result<Vec<Cycle>> {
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
pub(crate) fn plant<X: Transport>(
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
