//! The stage processes of the real-time pipeline, run as `cascade stage <name>` (or by any
//! executable the config names in their place). Each is a thin loop over a pure stage library;
//! the transport is iceoryx2 shared memory through `protocol::services`.
//!
//! Lock-step: the plant publishes sample k and steps only when the command of cycle k has
//! arrived — deterministic, and equal to `cascade simulate` bit for bit. Real time: the plant
//! ticks on an absolute clock, publishes sample k at tick k and integrates period k with the
//! newest command at that tick (the command of cycle k−1: a one-cycle delay, as on hardware).

use crate::sim::{FlightLog, Record};
use crate::summary::{Percentiles, summarize};
use anyhow::{Context, Result, bail};
use config::FlightConfig;
use protocol::flags;
use protocol::services::{Channel, Inbox, Outbox};
use protocol::{
    ActuatorCommand, AttitudeSetpoint, PlantSample, Sample, Stage, StageId, StateAndSetpoint,
    StateEstimate,
};
use runtime::clock::{monotonic_ns, sleep_until_ns};
use runtime::{Exit, Flow, ProcessOptions, RuntimeError, StageProcess, Stats};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Arguments every stage process takes (a replacement executable gets the same).
#[derive(clap::Args, Clone, Debug)]
pub struct StageArgs {
    /// Flight configuration.
    #[arg(long)]
    pub config: PathBuf,
    /// Service domain of this flight.
    #[arg(long)]
    pub domain: String,
    /// Lock-step instead of real time.
    #[arg(long)]
    pub lockstep: bool,
    /// Override the flight duration, s.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Output folder (logger).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Loads the config with the duration override applied.
pub fn load_config(path: &Path, duration: Option<f64>) -> Result<FlightConfig> {
    let mut cfg = FlightConfig::load(path)?;
    if let Some(d) = duration {
        cfg.simulation.duration_s = d;
        let [w0, w1] = cfg.summary.window_s;
        cfg.summary.window_s = if w0 < d { [w0, w1.min(d)] } else { [0.0, d] };
        cfg.summary.limits_after_s = cfg.summary.limits_after_s.min(d);
        cfg.validate().context("--duration")?;
    }
    Ok(cfg)
}

/// Refuses configs the pipeline cannot fly as configured.
pub fn check_flyable(cfg: &FlightConfig, lockstep: bool) -> Result<()> {
    if cfg.controller.continuous && !lockstep {
        bail!(
            "config field `controller.continuous` = true: evaluating the controller inside every RK4 stage cannot run in real time; fly it with --lockstep, or set it to false"
        );
    }
    Ok(())
}

fn is_evaluation<T: Sample>(s: &T) -> bool {
    s.header().flags & flags::EVALUATION != 0
}

fn options(cfg: &FlightConfig, id: StageId) -> ProcessOptions {
    let p = cfg.stages.of(id);
    ProcessOptions {
        core: p.core,
        fifo_priority: p.fifo_priority,
        mlockall: p.mlockall,
    }
}

/// Runs stage `id` until its last cycle or a signal.
pub fn run_stage(id: StageId, args: &StageArgs) -> Result<()> {
    let cfg = load_config(&args.config, args.duration)?;
    check_flyable(&cfg, args.lockstep)?;
    let mut p = StageProcess::new(id, &args.domain, &options(&cfg, id))?;
    let exit = match id {
        StageId::Plant => plant(&mut p, &cfg, args.lockstep)?,
        StageId::Estimator => pipe(
            &mut p,
            &cfg,
            cfg.build().estimator,
            Channel::Plant,
            Channel::State,
        )?,
        StageId::OuterLoop => pipe(
            &mut p,
            &cfg,
            cfg.build().outer,
            Channel::State,
            Channel::Setpoint,
        )?,
        StageId::InnerLoop => inner(&mut p, &cfg)?,
        StageId::Logger => logger(&mut p, &cfg, args)?,
        other => bail!("{} is not a stage process", other.name()),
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

fn stamp<T: Sample>(mut s: T) -> T {
    s.header_mut().publish_time_ns = monotonic_ns();
    s
}

fn step_done(stats: &mut Stats, t0: u64, cycle: u64, last: u64) -> Flow {
    stats.cycles += 1;
    stats.max_step_ns = stats.max_step_ns.max(monotonic_ns().saturating_sub(t0));
    if cycle >= last {
        Flow::Done
    } else {
        Flow::Continue
    }
}

/// A one-input stage: every input sample gives one output sample.
fn pipe<S>(
    p: &mut StageProcess,
    cfg: &FlightConfig,
    mut stage: S,
    input: Channel,
    output: Channel,
) -> Result<Exit>
where
    S: Stage,
    S::Input: Sample + protocol::services::Payload,
    S::Output: protocol::services::Payload,
{
    let inbox: Inbox<S::Input> = p.inbox(input)?;
    let outbox: Outbox<S::Output> = p.outbox(output)?;
    let last = cfg.cycles();
    let mut seq = None;
    stage.start();
    let exit = p.run_on(&inbox, |stats, s| {
        if is_evaluation(s) {
            let mut o = stage.evaluate(s);
            o.header_mut().flags |= flags::EVALUATION;
            outbox.send(&stamp(o))?;
            return Ok(Flow::Continue);
        }
        let t0 = monotonic_ns();
        stats.track_sequence(&mut seq, s.header().sequence);
        outbox.send(&stamp(stage.step(s)))?;
        Ok(step_done(stats, t0, s.header().cycle, last))
    })?;
    stage.stop();
    Ok(exit)
}

/// The inner loop: triggered by the setpoint of cycle k, paired with the estimate of cycle k.
fn inner(p: &mut StageProcess, cfg: &FlightConfig) -> Result<Exit> {
    let setpoints: Inbox<AttitudeSetpoint> = p.inbox(Channel::Setpoint)?;
    let states: Inbox<StateEstimate> = p.inbox(Channel::State)?;
    let outbox: Outbox<ActuatorCommand> = p.outbox(Channel::Command)?;
    let mut stage = cfg.build().inner;
    let last = cfg.cycles();
    let (mut seq, mut state_seq) = (None, None);
    let mut state: Option<StateEstimate> = None;
    stage.start();
    let exit = p.run_on(&setpoints, |stats, sp| {
        if is_evaluation(sp) {
            // lock-step: the newest estimate is the one this evaluation was made from
            states.drain_events();
            while let Some(s) = states.next()? {
                state = Some(s);
            }
            let st = state.unwrap_or_default();
            outbox.send(&stamp(Stage::evaluate(
                &stage,
                &StateAndSetpoint {
                    state: st,
                    setpoint: *sp,
                },
            )))?;
            return Ok(Flow::Continue);
        }
        let t0 = monotonic_ns();
        stats.track_sequence(&mut seq, sp.header.sequence);
        // the estimate of this cycle was published before the outer loop ran on it
        states.drain_events();
        while state.is_none_or(|s| s.header.cycle < sp.header.cycle) {
            match states.next()? {
                Some(s) => {
                    if !is_evaluation(&s) {
                        stats.track_sequence(&mut state_seq, s.header.sequence);
                    }
                    state = Some(s);
                }
                None => break,
            }
        }
        let Some(st) = state else {
            stats.dropped += 1;
            return Ok(Flow::Continue);
        };
        if st.header.cycle != sp.header.cycle {
            stats.dropped += 1;
        }
        outbox.send(&stamp(Stage::step(
            &mut stage,
            &StateAndSetpoint {
                state: st,
                setpoint: *sp,
            },
        )))?;
        Ok(step_done(stats, t0, sp.header.cycle, last))
    })?;
    stage.stop();
    Ok(exit)
}

fn publish(
    out: &Outbox<PlantSample>,
    sched: &plant_sim::Schedule,
    plant: &plant_sim::Plant,
    k: u64,
) -> Result<(), RuntimeError> {
    let mut s = sched.sample(plant, k);
    let now = monotonic_ns();
    s.header.publish_time_ns = now;
    s.header.source_time_ns = now;
    out.send(&s)?;
    Ok(())
}

/// Sends `s` as an evaluation and waits for the stages' answer.
fn evaluate_remote(
    out: &Outbox<PlantSample>,
    commands: &Inbox<ActuatorCommand>,
    s: &PlantSample,
) -> Result<ActuatorCommand> {
    let mut s = *s;
    s.header.flags |= flags::EVALUATION;
    out.send(&stamp(s))?;
    let until = monotonic_ns() + 10_000_000_000;
    loop {
        while let Some(c) = commands.next()? {
            if is_evaluation(&c) {
                return Ok(c);
            }
        }
        if monotonic_ns() > until {
            bail!("no answer to an evaluation within 10 s: is the inner loop running?");
        }
        let _ = commands
            .listener
            .timed_wait(|_| {}, Duration::from_millis(5));
    }
}

/// Waits up to `timeout` for the command of `cycle`.
fn await_command(
    p: &StageProcess,
    inbox: &Inbox<ActuatorCommand>,
    cycle: u64,
    timeout: Duration,
) -> Result<ActuatorCommand> {
    let until = monotonic_ns() + timeout.as_nanos() as u64;
    loop {
        while let Some(c) = inbox.next()? {
            if c.header.cycle == cycle {
                return Ok(c);
            }
        }
        if p.signalled() {
            bail!("stopped by signal while waiting for the first command");
        }
        if monotonic_ns() > until {
            bail!("no command for cycle {cycle} within {timeout:?}: is the inner loop running?");
        }
        let _ = inbox.listener.timed_wait(|_| {}, Duration::from_millis(5));
    }
}

/// The plant: the cycle's clock.
fn plant(p: &mut StageProcess, cfg: &FlightConfig, lockstep: bool) -> Result<Exit> {
    let out: Outbox<PlantSample> = p.outbox(Channel::Plant)?;
    let commands: Inbox<ActuatorCommand> = p.inbox(Channel::Command)?;
    let mut plant = cfg.build().plant;
    let sched = cfg.schedule();
    let last = cfg.cycles();
    p.beat(protocol::lifecycle::READY);
    publish(&out, &sched, &plant, 0)?;
    let continuous = cfg.controller.continuous;
    if lockstep {
        let mut k = 0u64;
        let mut seq = None;
        return Ok(p.run_on(&commands, |stats, cmd| {
            let t0 = monotonic_ns();
            stats.track_sequence(&mut seq, cmd.header.sequence);
            if cmd.header.cycle != k {
                stats.dropped += 1;
                return Ok(Flow::Continue);
            }
            if k == last {
                return Ok(step_done(stats, t0, k, last));
            }
            if continuous {
                // the controller inside every RK4 stage, one round trip per evaluation
                let mut failure = None;
                for _ in 0..sched.substeps {
                    plant.advance(sched.step_s(), k, &mut |s| match evaluate_remote(
                        &out, &commands, s,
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
            publish(&out, &sched, &plant, k)?;
            Ok(step_done(stats, t0, k - 1, last))
        })?);
    }
    let mut latest = await_command(p, &commands, 0, Duration::from_secs(10))?;
    let period = (1e9 / cfg.controller.rate_hz).round() as u64;
    let start = monotonic_ns();
    let mut seq = Some(latest.header.sequence);
    let mut last_beat = start;
    for k in 0..last {
        let t0 = monotonic_ns();
        sched.hold(&mut plant, k, &latest);
        let deadline = start + (k + 1) * period;
        let done = monotonic_ns();
        p.stats.max_step_ns = p.stats.max_step_ns.max(done - t0);
        if done > deadline {
            p.stats.overruns += 1;
        }
        sleep_until_ns(deadline);
        commands.drain_events();
        while let Some(c) = commands.next()? {
            p.stats.track_sequence(&mut seq, c.header.sequence);
            latest = c;
        }
        // the command of cycle k should be here by tick k + 1
        if latest.header.cycle < k {
            p.stats.overruns += 1;
        }
        publish(&out, &sched, &plant, k + 1)?;
        p.stats.cycles += 1;
        if deadline - last_beat >= runtime::HEARTBEAT_PERIOD.as_nanos() as u64 {
            last_beat = deadline;
            p.beat(protocol::lifecycle::RUNNING);
            if p.signalled() {
                return Ok(Exit::Signal);
            }
        }
    }
    Ok(Exit::Done)
}

/// End-to-end and per-channel statistics of a pipeline flight (in `summary.json`).
#[derive(Clone, Debug, Default, Serialize)]
pub struct PipelineStats {
    /// "lockstep" or "realtime".
    pub mode: String,
    /// Cycles with all four samples logged.
    pub cycles_logged: usize,
    /// Cycles expected.
    pub cycles_expected: usize,
    /// Sequence gaps seen by the logger per channel (plant, state, setpoint, command).
    pub gaps: [u64; 4],
    /// Sensor→actuator latency: command publish time − plant sample publish time, ns.
    pub latency_ns: Percentiles,
    /// Hops: plant→estimate, estimate→setpoint, setpoint→command publish times, ns.
    pub hop_latency_ns: [Percentiles; 3],
    /// Per-stage process statistics (filled by the supervisor).
    pub stages: Vec<serde_json::Value>,
}

const ALL: u8 = 0b1111;

/// The logger's bookkeeping: which of the four samples each cycle has, and sequence gaps.
struct Book {
    have: Vec<u8>,
    complete: usize,
    seqs: [Option<u64>; 4],
    gaps: [u64; 4],
}

impl Book {
    /// Takes every pending sample of channel `ch` (0..4), handing cycle-indexed ones to `put`.
    fn drain<T: Sample + protocol::services::Payload>(
        &mut self,
        inbox: &Inbox<T>,
        ch: usize,
        mut put: impl FnMut(usize, T),
    ) -> Result<(), RuntimeError> {
        inbox.drain_events();
        while let Some(s) = inbox.next()? {
            if is_evaluation(&s) {
                continue;
            }
            let mut gaps = Stats::default();
            gaps.track_sequence(&mut self.seqs[ch], s.header().sequence);
            self.gaps[ch] += gaps.dropped;
            let i = s.header().cycle as usize;
            if i < self.have.len() && self.have[i] & (1 << ch) == 0 {
                self.have[i] |= 1 << ch;
                if self.have[i] == ALL {
                    self.complete += 1;
                }
                put(i, s);
            }
        }
        Ok(())
    }
}

/// The logger: records every channel, writes `log.csv`, `summary.json` and the plots.
fn logger(p: &mut StageProcess, cfg: &FlightConfig, args: &StageArgs) -> Result<Exit> {
    let out_dir = args.out.clone().context("the logger needs --out DIR")?;
    let plants: Inbox<PlantSample> = p.inbox(Channel::Plant)?;
    let states: Inbox<StateEstimate> = p.inbox(Channel::State)?;
    let setpoints: Inbox<AttitudeSetpoint> = p.inbox(Channel::Setpoint)?;
    let commands: Inbox<ActuatorCommand> = p.inbox(Channel::Command)?;
    let n = cfg.cycles() as usize + 1;
    let mut records = vec![Record::default(); n];
    let mut book = Book {
        have: vec![0u8; n],
        complete: 0,
        seqs: [None; 4],
        gaps: [0; 4],
    };
    let listeners = [
        &plants.listener,
        &states.listener,
        &setpoints.listener,
        &commands.listener,
    ];
    let exit = p.run_on_wake(&listeners, |stats| {
        book.drain(&plants, 0, |i, s| records[i].plant = s)?;
        book.drain(&states, 1, |i, s| records[i].estimate = s)?;
        book.drain(&setpoints, 2, |i, s| records[i].setpoint = s)?;
        book.drain(&commands, 3, |i, s| records[i].command = s)?;
        let complete = book.complete;
        stats.cycles = complete as u64;
        Ok(if complete == n {
            Flow::Done
        } else {
            Flow::Continue
        })
    })?;
    // outputs are written after the flight: the loop itself does no I/O
    let (have, gap_counts) = (book.have, book.gaps);
    let kept: Vec<Record> = records
        .into_iter()
        .zip(&have)
        .filter(|(_, h)| **h == ALL)
        .map(|(mut r, _)| {
            r.compute_ns = r
                .command
                .header
                .publish_time_ns
                .saturating_sub(r.plant.header.publish_time_ns);
            r
        })
        .collect();
    let hop = |f: &dyn Fn(&Record) -> (u64, u64)| {
        Percentiles::of(
            kept.iter()
                .map(|r| {
                    let (a, b) = f(r);
                    b.saturating_sub(a)
                })
                .collect(),
        )
    };
    let stats = PipelineStats {
        mode: if args.lockstep {
            "lockstep"
        } else {
            "realtime"
        }
        .into(),
        cycles_logged: kept.len(),
        cycles_expected: n,
        gaps: gap_counts,
        latency_ns: Percentiles::of(kept.iter().map(|r| r.compute_ns).collect()),
        hop_latency_ns: [
            hop(&|r| {
                (
                    r.plant.header.publish_time_ns,
                    r.estimate.header.publish_time_ns,
                )
            }),
            hop(&|r| {
                (
                    r.estimate.header.publish_time_ns,
                    r.setpoint.header.publish_time_ns,
                )
            }),
            hop(&|r| {
                (
                    r.setpoint.header.publish_time_ns,
                    r.command.header.publish_time_ns,
                )
            }),
        ],
        stages: Vec::new(),
    };
    let log = FlightLog {
        records: kept,
        rotors: cfg.rotor_count(),
    };
    write_outputs(&out_dir, cfg, &log, &stats)?;
    Ok(exit)
}

/// `summary.json` of a pipeline flight: the tracking summary plus the pipeline's statistics.
#[derive(Serialize)]
struct FlySummary<'a> {
    #[serde(flatten)]
    tracking: &'a crate::summary::Summary,
    pipeline: &'a PipelineStats,
}

fn write_outputs(
    dir: &Path,
    cfg: &FlightConfig,
    log: &FlightLog,
    stats: &PipelineStats,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let f = std::fs::File::create(dir.join("log.csv"))
        .with_context(|| format!("cannot write {}/log.csv", dir.display()))?;
    crate::csv::write(log, f)?;
    let case = "flight";
    let mut tracking = summarize(case, cfg, log);
    tracking.timing = "sensor->actuator latency (multi-process)";
    println!("{tracking}");
    std::fs::write(
        dir.join("summary.json"),
        serde_json::to_string_pretty(&FlySummary {
            tracking: &tracking,
            pipeline: stats,
        })? + "\n",
    )?;
    if !log.records.is_empty() {
        crate::plot::write_all(log, dir, case)
            .map_err(|e| anyhow::anyhow!("plotting failed: {e}"))?;
    }
    Ok(())
}
