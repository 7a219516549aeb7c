//! The stage processes' own loops — the inner loop's and the real-time plant's, exactly as
//! `cascade stage …` runs them — on the in-memory transport and a manual clock: their inputs
//! are a scripted timeline, their outputs are read back, and every watchdog, level-hold,
//! stale-input, restart-resync and validation rule is checked to the cycle, with no sleep
//! and no second process. (The multi-process flights of faults.rs are the end-to-end check.)

use config::FlightConfig;
use protocol::Channel;
use protocol::validate::Reject;
use protocol::{
    ActuatorCommand, AttitudeSetpoint, Header, PlantSample, SensorSample, StageId, StateEstimate,
    flags,
};
use runtime::clock::Clock;
use runtime::transport::{Memory, Transport};
use runtime::{ProcessOptions, StageProcess, Stats};
use stages::pipeline::{StageArgs, load_config, run_stage_on};
use std::path::{Path, PathBuf};

/// Control period of the default config, ns.
const P: u64 = 1_000_000;
/// Flight time zero on the manual clock (any time: nothing depends on it).
const T0: u64 = 5_000_000_000;
/// When in its cycle each stage's output is published, ns after the tick.
const STATE_AT: u64 = 20_000;
const SETPOINT_AT: u64 = 40_000;
const COMMAND_AT: u64 = 60_000;

/// The default config with `extra` appended, flown for `duration` s.
fn config(name: &str, extra: &str, duration: f64) -> (FlightConfig, PathBuf) {
    let dir = std::env::temp_dir().join(format!("cascade-shells-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let text = std::fs::read_to_string(root.join("configs/default.toml")).unwrap();
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text + extra).unwrap();
    (load_config(&path, Some(duration)).unwrap(), path)
}

fn args(path: &Path, name: &str) -> StageArgs {
    StageArgs {
        config: path.to_path_buf(),
        domain: domain(name),
        lockstep: false,
        duration: None,
        ..Default::default()
    }
}

fn domain(name: &str) -> String {
    format!("shells{}{name}", std::process::id())
}

fn header(cycle: u64, sequence: u64, at: u64) -> Header {
    Header {
        cycle,
        sequence,
        t: cycle as f64 * 1e-3,
        publish_time_ns: at,
        source_time_ns: T0 + cycle * P,
        ..Default::default()
    }
}

/// The plant's sample of cycle `k` (the inner loop's clock), published at its tick.
fn tick(k: u64) -> (u64, SensorSample) {
    let at = T0 + k * P;
    let s = SensorSample {
        header: header(k, k, at),
        ..Default::default()
    };
    (at, s)
}

/// A level estimate at the hover point of cycle `k`, published `STATE_AT` after its tick.
fn estimate(k: u64, sequence: u64) -> (u64, StateEstimate) {
    let at = T0 + k * P + STATE_AT;
    let s = StateEstimate {
        header: header(k, sequence, at),
        position: [5.0, 0.0, 2.0],
        quaternion: [1.0, 0.0, 0.0, 0.0],
        ..Default::default()
    };
    (at, s)
}

/// A hover setpoint of cycle `k` (thrust m g), published `SETPOINT_AT` after its tick.
fn setpoint(cfg: &FlightConfig, k: u64, sequence: u64) -> (u64, AttitudeSetpoint) {
    let at = T0 + k * P + SETPOINT_AT;
    let mg = cfg.vehicle.mass_kg * cfg.vehicle.gravity_m_s2;
    let s = AttitudeSetpoint {
        header: header(k, sequence, at),
        thrust: mg,
        force_body: [0.0, 0.0, mg],
        position_d: [5.0, 0.0, 2.0],
        ..Default::default()
    };
    (at, s)
}

/// Runs the inner loop's process loop on `m` until its work is done; its counters.
fn run_inner(m: &Memory, cfg: &FlightConfig, path: &Path, name: &str) -> Stats {
    let a = args(path, name);
    let mut p = StageProcess::new(StageId::InnerLoop, &a.domain, &ProcessOptions::default())
        .unwrap()
        .with_clock(m.clock().clone());
    let exit = run_stage_on(&mut p, m, StageId::InnerLoop, cfg, &a).unwrap();
    assert_eq!(exit, runtime::Exit::Done);
    p.stats
}

fn commands(m: &Memory) -> Vec<(u64, ActuatorCommand)> {
    m.published_at::<ActuatorCommand>(Channel::Command).unwrap()
}

fn is(c: &ActuatorCommand, bit: u32) -> bool {
    c.header.flags & bit != 0
}

/// What the inner loop's hold flies on estimate `s`, `since_s` into the hold (the failsafe
/// law's closed form, flagged stale).
fn hold(cfg: &FlightConfig, s: &StateEstimate, since_s: f64) -> ActuatorCommand {
    cfg.failsafe_law().hold(s, since_s)
}

fn same_physics(a: &ActuatorCommand, b: &ActuatorCommand) -> bool {
    (a.tau_tilde, a.tau, a.rotor_speeds) == (b.tau_tilde, b.tau, b.rotor_speeds)
}

/// Scripts the inner loop's three inputs: plant ticks for cycles 0..=last, estimates while
/// `state(k)` gives one, setpoints while `sp(k)` gives one.
fn script(
    m: &Memory,
    last: u64,
    mut state: impl FnMut(u64) -> Option<(u64, StateEstimate)>,
    mut sp: impl FnMut(u64) -> Option<(u64, AttitudeSetpoint)>,
) {
    let mut ticks = m.publisher::<SensorSample>(Channel::Sensors).unwrap();
    let mut states = m.publisher::<StateEstimate>(Channel::State).unwrap();
    let mut setpoints = m.publisher::<AttitudeSetpoint>(Channel::Setpoint).unwrap();
    for k in 0..=last {
        let (t, s) = tick(k);
        ticks.send_at(t, &s);
        if let Some((t, s)) = state(k) {
            states.send_at(t, &s);
        }
        if let Some((t, s)) = sp(k) {
            setpoints.send_at(t, &s);
        }
    }
}

#[test]
fn setpoints_that_stop_give_the_level_hold_exactly_one_deadline_later_and_no_failsafe() {
    let (cfg, path) = config("hold", "", 1.0);
    let m = Memory::with_clock(Clock::manual(T0));
    let stop = 400; // the outer loop dies after the setpoint of cycle 399
    script(
        &m,
        cfg.cycles(),
        |k| Some(estimate(k, k)),
        |k| (k < stop).then(|| setpoint(&cfg, k, k)),
    );
    let stats = run_inner(&m, &cfg, &path, "hold");
    let out = commands(&m);
    let deadline = (cfg.failsafe.setpoint_timeout_s * cfg.controller.rate_hz).round() as u64;
    // one command per setpoint, published with it, flagged nothing
    for (k, (t, c)) in out.iter().take(stop as usize).enumerate() {
        assert_eq!(
            (c.header.cycle, *t),
            (k as u64, T0 + k as u64 * P + SETPOINT_AT)
        );
        assert_eq!(c.header.flags, 0, "cycle {k}");
    }
    // then nothing until the setpoint is one deadline late: the hold, every cycle, to the end
    let holds = &out[stop as usize..];
    let first = stop - 1 + deadline + 1;
    assert_eq!(
        holds[0].1.header.cycle, first,
        "the hold begins at cycle {first}"
    );
    for (j, (_, c)) in holds.iter().enumerate() {
        let k = first + j as u64;
        assert_eq!(c.header.cycle, k, "one hold command per plant cycle");
        assert!(
            is(c, flags::STALE_INPUT) && !is(c, flags::FAILSAFE),
            "cycle {k}"
        );
        let want = hold(&cfg, &estimate(k, k).1, j as f64 / cfg.controller.rate_hz);
        assert!(same_physics(c, &want), "cycle {k}: {c:?} vs {want:?}");
    }
    assert_eq!(
        holds.last().unwrap().1.header.cycle,
        cfg.cycles(),
        "to the last cycle"
    );
    assert_eq!(stats.rejected, [0; protocol::validate::REJECT_REASONS]);
    std::fs::remove_file(path).ok();
}

#[test]
fn an_estimate_that_goes_stale_flags_the_commands_failsafe_one_deadline_later() {
    let (cfg, path) = config("stale", "", 0.5);
    let m = Memory::with_clock(Clock::manual(T0));
    let from = 200; // the estimator dead-reckons from cycle 200 on: its estimates are flagged
    script(
        &m,
        cfg.cycles(),
        |k| {
            let (t, mut s) = estimate(k, k);
            if k >= from {
                s.header.flags |= flags::STALE_INPUT;
            }
            Some((t, s))
        },
        // the outer loop passes the flag on (the one-input loop's rule)
        |k| {
            let (t, mut s) = setpoint(&cfg, k, k);
            if k >= from {
                s.header.flags |= flags::STALE_INPUT;
            }
            Some((t, s))
        },
    );
    run_inner(&m, &cfg, &path, "stale");
    let deadline = (cfg.failsafe.estimate_timeout_s * cfg.controller.rate_hz).round() as u64;
    for (_, c) in commands(&m) {
        let k = c.header.cycle;
        // a stale input gives a stale output at once; the failsafe request once the newest
        // fresh estimate (cycle from − 1) is more than the deadline old
        assert_eq!(is(&c, flags::STALE_INPUT), k >= from, "cycle {k}");
        assert_eq!(
            is(&c, flags::FAILSAFE),
            k > from - 1 + deadline,
            "cycle {k}"
        );
    }
    std::fs::remove_file(path).ok();
}

#[test]
fn a_stalled_plant_trips_no_deadline_however_long_it_stalls() {
    let (cfg, path) = config("stall", "", 0.5);
    let m = Memory::with_clock(Clock::manual(T0));
    // the whole pipeline stalls for 300 ms at cycle 100 (the simulator descheduled): every
    // sample from then on comes 300 ms late
    let late = |k: u64, t: u64| if k >= 100 { t + 300 * P } else { t };
    let mut ticks = m.publisher::<SensorSample>(Channel::Sensors).unwrap();
    let mut states = m.publisher::<StateEstimate>(Channel::State).unwrap();
    let mut setpoints = m.publisher::<AttitudeSetpoint>(Channel::Setpoint).unwrap();
    for k in 0..=cfg.cycles() {
        let (t, mut s) = tick(k);
        s.header.publish_time_ns = late(k, t);
        ticks.send_at(late(k, t), &s);
        let (t, mut s) = estimate(k, k);
        s.header.publish_time_ns = late(k, t);
        states.send_at(late(k, t), &s);
        let (t, mut s) = setpoint(&cfg, k, k);
        s.header.publish_time_ns = late(k, t);
        setpoints.send_at(late(k, t), &s);
    }
    run_inner(&m, &cfg, &path, "stall");
    let out = commands(&m);
    assert_eq!(
        out.len() as u64,
        cfg.cycles() + 1,
        "one command per cycle, no hold"
    );
    assert!(out.iter().all(|(_, c)| c.header.flags == 0));
    std::fs::remove_file(path).ok();
}

#[test]
fn bad_setpoints_are_rejected_counted_and_never_flown() {
    let (cfg, path) = config("reject", "", 0.2);
    let m = Memory::with_clock(Clock::manual(T0));
    let (nan, repeated, future) = (50, 60, 70);
    script(
        &m,
        cfg.cycles(),
        |k| Some(estimate(k, k)),
        |k| {
            let (t, mut s) = setpoint(&cfg, k, k);
            match k {
                _ if k == nan => s.xi_d[0] = f64::NAN,
                // the sequence and cycle of the one before: a repeat
                _ if k == repeated => (s.header.cycle, s.header.sequence) = (k - 1, k - 1),
                // published, it says, a second from now
                _ if k == future => s.header.publish_time_ns = t + 1_000_000_000,
                _ => {}
            }
            Some((t, s))
        },
    );
    let stats = run_inner(&m, &cfg, &path, "reject");
    let cycles: Vec<u64> = commands(&m).iter().map(|(_, c)| c.header.cycle).collect();
    let want: Vec<u64> = (0..=cfg.cycles())
        .filter(|k| ![nan, repeated, future].contains(k))
        .collect();
    assert_eq!(
        cycles, want,
        "a rejected setpoint gives no command (nor a hold)"
    );
    assert_eq!(stats.rejected[Reject::NonFinite as usize], 1);
    assert_eq!(stats.rejected[Reject::Repeated as usize], 1);
    assert_eq!(stats.rejected[Reject::Future as usize], 1);
    std::fs::remove_file(path).ok();
}

#[test]
fn a_rejected_estimate_is_counted_and_the_command_pairs_with_the_one_before() {
    // the runtime's gate on the paired input: the bad estimate of cycle 50 is never flown; the
    // setpoint of cycle 50 pairs with the estimate of cycle 49, flagged STALE_INPUT
    let (cfg, path) = config("reject-state", "", 0.2);
    let m = Memory::with_clock(Clock::manual(T0));
    let bad = 50;
    script(
        &m,
        cfg.cycles(),
        |k| {
            let (t, mut s) = estimate(k, k);
            if k == bad {
                s.position[0] = f64::NAN;
            }
            Some((t, s))
        },
        |k| Some(setpoint(&cfg, k, k)),
    );
    let stats = run_inner(&m, &cfg, &path, "reject-state");
    let out = commands(&m);
    assert_eq!(
        out.len() as u64,
        cfg.cycles() + 1,
        "one command per setpoint"
    );
    assert_eq!(stats.rejected[Reject::NonFinite as usize], 1);
    for (_, c) in &out {
        let k = c.header.cycle;
        assert_eq!(
            is(c, flags::STALE_INPUT),
            k == bad,
            "cycle {k}: stale only where its estimate was refused"
        );
        assert!(c.tau.iter().all(|x| x.is_finite()), "cycle {k}");
    }
    // and the sequence it admits skips it, as for every gated input
    assert_eq!(stats.dropped, 1);
    std::fs::remove_file(path).ok();
}

#[test]
fn a_restarted_outer_loop_is_resynchronised_and_ends_the_hold() {
    let (cfg, path) = config("restart", "", 0.5);
    let m = Memory::with_clock(Clock::manual(T0));
    // setpoints of cycles 0..100, none for 100 ms, then a new process numbering from 0 again
    let (down, up) = (100, 200);
    script(
        &m,
        cfg.cycles(),
        |k| Some(estimate(k, k)),
        |k| match k {
            _ if k < down => Some(setpoint(&cfg, k, k)),
            _ if k >= up => Some(setpoint(&cfg, k, k - up)),
            _ => None,
        },
    );
    let stats = run_inner(&m, &cfg, &path, "restart");
    let deadline = (cfg.failsafe.setpoint_timeout_s * cfg.controller.rate_hz).round() as u64;
    for (_, c) in commands(&m) {
        let k = c.header.cycle;
        let holding = (down + deadline..up).contains(&k);
        assert_eq!(is(&c, flags::STALE_INPUT), holding, "cycle {k}");
        assert!(!is(&c, flags::FAILSAFE), "cycle {k}");
    }
    assert_eq!(
        stats.rejected,
        [0; protocol::validate::REJECT_REASONS],
        "a restart is no repeat"
    );
    std::fs::remove_file(path).ok();
}

/// Runs the real-time plant's process loop on `m` to the flight's end: what it published.
fn run_plant(m: &Memory, cfg: &FlightConfig, path: &Path, name: &str) -> (Stats, Vec<PlantSample>) {
    let a = args(path, name);
    let mut p = StageProcess::new(StageId::Plant, &a.domain, &ProcessOptions::default())
        .unwrap()
        .with_clock(m.clock().clone());
    let exit = run_stage_on(&mut p, m, StageId::Plant, cfg, &a).unwrap();
    assert_eq!(exit, runtime::Exit::Done);
    (p.stats, m.published::<PlantSample>(Channel::Truth).unwrap())
}

/// A command for cycle `k` (the hover of the failsafe law), published `COMMAND_AT` after the
/// plant's tick `k`; the first at `T0`, which is when the plant's clock starts: it ticks from
/// the first command on.
fn command(cfg: &FlightConfig, k: u64, sequence: u64) -> (u64, ActuatorCommand) {
    let at = if k == 0 { T0 } else { T0 + k * P + COMMAND_AT };
    let mut c = cfg.failsafe_law().hold(&estimate(k, k).1, 0.0);
    c.header = header(k, sequence, at);
    (at, c)
}

/// The first cycle whose sample says the plant flies its failsafe, if any.
fn failsafe_from(samples: &[PlantSample]) -> Option<u64> {
    samples
        .iter()
        .find(|s| s.header.flags & flags::FAILSAFE != 0)
        .map(|s| s.header.cycle)
}

#[test]
fn commands_that_stop_engage_the_plants_failsafe_exactly_past_the_deadline() {
    let (cfg, path) = config("watchdog", "", 0.5);
    let m = Memory::with_clock(Clock::manual(T0));
    let stop = 150; // the last command is that of cycle 149
    let mut tx = m.publisher::<ActuatorCommand>(Channel::Command).unwrap();
    for k in 0..stop {
        let (t, c) = command(&cfg, k, k);
        tx.send_at(t, &c);
    }
    let (stats, samples) = run_plant(&m, &cfg, &path, "watchdog");
    assert_eq!(
        samples.len() as u64,
        cfg.cycles() + 1,
        "every cycle published"
    );
    let deadline = cfg.command_timeout_ticks();
    // sample k + 1 is flagged when period k + 1 is not flown on a command: the newest is
    // that of cycle stop − 1, too old once it is more than the deadline behind
    assert_eq!(failsafe_from(&samples), Some(stop + deadline));
    assert!(
        samples[(stop + deadline) as usize..]
            .iter()
            .all(|s| s.header.flags & flags::FAILSAFE != 0),
        "latched to the end"
    );
    // every tick whose command had not come is an overrun until the failsafe took over
    assert_eq!(stats.overruns, deadline);
    std::fs::remove_file(path).ok();
}

#[test]
fn a_released_failsafe_hands_back_after_exactly_the_release_time_of_good_commands() {
    let (cfg, path) = config("release", "\n[failsafe]\nrelease_after_s = 0.1\n", 0.6);
    let m = Memory::with_clock(Clock::manual(T0));
    let (down, up) = (100, 250);
    let mut tx = m.publisher::<ActuatorCommand>(Channel::Command).unwrap();
    for k in (0..down).chain(up..=cfg.cycles()) {
        let (t, c) = command(&cfg, k, k);
        tx.send_at(t, &c);
    }
    let (_, samples) = run_plant(&m, &cfg, &path, "release");
    let engaged = down + cfg.command_timeout_ticks();
    let flagged: Vec<bool> = samples
        .iter()
        .map(|s| s.header.flags & flags::FAILSAFE != 0)
        .collect();
    // good again from tick up + 1 (the command of cycle up is read at tick up + 1); released
    // once 100 ticks of them have passed: sample up + 1 + 100 is the first flown on commands
    let released = up + 1 + (0.1 * cfg.controller.rate_hz) as u64;
    for (k, f) in flagged.iter().enumerate() {
        let k = k as u64;
        assert_eq!(*f, (engaged..released).contains(&k), "cycle {k}");
    }
    std::fs::remove_file(path).ok();
}

#[test]
fn a_command_from_the_future_or_not_finite_is_rejected_and_never_flown() {
    let (cfg, path) = config("plant-reject", "", 0.3);
    let m = Memory::with_clock(Clock::manual(T0));
    let mut tx = m.publisher::<ActuatorCommand>(Channel::Command).unwrap();
    for k in 0..=cfg.cycles() {
        let (t, mut c) = command(&cfg, k, k);
        if k == 100 {
            c.header.cycle = k + 5; // a cycle not sensed yet
        }
        if k == 200 {
            c.rotor_speeds[0] = f64::NAN;
        }
        tx.send_at(t, &c);
    }
    let (stats, samples) = run_plant(&m, &cfg, &path, "plant-reject");
    assert_eq!(stats.rejected[Reject::Future as usize], 1);
    assert_eq!(stats.rejected[Reject::NonFinite as usize], 1);
    // each took one tick's command away: a late tick, far from the deadline
    assert_eq!(failsafe_from(&samples), None);
    assert_eq!(stats.overruns, 2);
    std::fs::remove_file(path).ok();
}

#[test]
fn an_estimator_that_stops_gives_the_hold_and_the_failsafe_request_together() {
    let (cfg, path) = config("estimator-stop", "", 0.3);
    let m = Memory::with_clock(Clock::manual(T0));
    // estimates (and so setpoints) end after cycle 99; the plant ticks on
    let stop = 100;
    script(
        &m,
        cfg.cycles(),
        |k| (k < stop).then(|| estimate(k, k)),
        |k| (k < stop).then(|| setpoint(&cfg, k, k)),
    );
    run_inner(&m, &cfg, &path, "estimator-stop");
    let out = commands(&m);
    let deadline = (cfg.failsafe.setpoint_timeout_s * cfg.controller.rate_hz).round() as u64;
    let holds: Vec<&ActuatorCommand> = out.iter().skip(stop as usize).map(|(_, c)| c).collect();
    // both deadlines are 20 ms: the first hold is already a failsafe request
    assert!(!holds.is_empty());
    assert!(
        holds
            .iter()
            .all(|c| is(c, flags::STALE_INPUT) && is(c, flags::FAILSAFE))
    );
    let first_at = out[stop as usize].0;
    assert_eq!(first_at, T0 + (stop - 1 + deadline + 1) * P + SETPOINT_AT);
    // the plant answers the request at the next tick
    let samples = plant_on(&out, "estimator-stop-plant", 0.3);
    assert_eq!(failsafe_from(&samples), Some(stop + deadline + 1));
    std::fs::remove_file(path).ok();
}

/// The plant flown on the commands `out` of an inner loop that ran on the same time line.
fn plant_on(out: &[(u64, ActuatorCommand)], name: &str, duration: f64) -> Vec<PlantSample> {
    let (cfg, path) = config(name, "", duration);
    let m = Memory::with_clock(Clock::manual(T0));
    let mut tx = m.publisher::<ActuatorCommand>(Channel::Command).unwrap();
    for (k, (t, c)) in out.iter().enumerate() {
        tx.send_at(
            if k == 0 {
                T0
            } else {
                t + COMMAND_AT - SETPOINT_AT
            },
            c,
        );
    }
    let (_, samples) = run_plant(&m, &cfg, &path, name);
    std::fs::remove_file(path).ok();
    samples
}

#[test]
fn an_injected_delay_of_the_commands_trips_the_plants_watchdog_at_its_deadline() {
    let (cfg, path) = config("delay", "", 0.4);
    let m = Memory::with_clock(Clock::manual(T0));
    script(
        &m,
        cfg.cycles(),
        |k| Some(estimate(k, k)),
        |k| Some(setpoint(&cfg, k, k)),
    );
    // the inner loop's outlet holds its commands of [0.1, 0.2) s back by 80 ms
    let mut a = args(&path, "delay");
    a.inject = vec!["delay:inner-loop@0.1+0.1,0.08".parse().unwrap()];
    let mut p = StageProcess::new(StageId::InnerLoop, &a.domain, &ProcessOptions::default())
        .unwrap()
        .with_clock(m.clock().clone());
    run_stage_on(&mut p, &m, StageId::InnerLoop, &cfg, &a).unwrap();
    let out = commands(&m);
    for (t, c) in &out {
        let k = c.header.cycle;
        let on_time = T0 + k * P + SETPOINT_AT;
        let late = if (100..200).contains(&k) { 80 * P } else { 0 };
        // after the window the queue drains first, in order: nothing overtakes
        assert!(*t >= on_time + late, "cycle {k} published at {t}");
    }
    let cycles: Vec<u64> = out.iter().map(|(_, c)| c.header.cycle).collect();
    assert!(cycles.windows(2).all(|w| w[0] < w[1]), "in order");
    // the newest command at tick 150 is that of cycle 99: 51 ticks old, the deadline is 50
    let samples = plant_on(&out, "delay-plant", 0.4);
    assert_eq!(
        failsafe_from(&samples),
        Some(100 + cfg.command_timeout_ticks())
    );
    std::fs::remove_file(path).ok();
}

#[test]
fn garbage_setpoints_from_the_outer_loop_are_rejected_by_the_inner_loop_and_never_flown() {
    let (cfg, path) = config("garbage", "", 0.3);
    let m = Memory::with_clock(Clock::manual(T0));
    // the estimates and the plant's clock; the outer loop's process makes the setpoints
    script(&m, cfg.cycles(), |k| Some(estimate(k, k)), |_| None);
    let mut a = args(&path, "garbage-outer");
    a.inject = vec!["garbage:outer-loop@0.15+0.01".parse().unwrap()];
    let mut outer = StageProcess::new(StageId::OuterLoop, &a.domain, &ProcessOptions::default())
        .unwrap()
        .with_clock(m.clock().clone());
    run_stage_on(&mut outer, &m, StageId::OuterLoop, &cfg, &a).unwrap();
    let setpoints = m.published::<AttitudeSetpoint>(Channel::Setpoint).unwrap();
    assert_eq!(
        setpoints.len() as u64,
        cfg.cycles() + 1,
        "one setpoint per estimate"
    );
    // rewind: the inner loop runs on the same time line
    let m2 = Memory::with_clock(Clock::manual(T0));
    script(
        &m2,
        cfg.cycles(),
        |k| Some(estimate(k, k)),
        |k| {
            let s = setpoints[k as usize];
            Some((T0 + k * P + SETPOINT_AT, s))
        },
    );
    let stats = run_inner(&m2, &cfg, &path, "garbage-inner");
    let garbage = 150..160;
    assert_eq!(
        stats.rejected.iter().sum::<u64>(),
        10,
        "{:?}",
        stats.rejected
    );
    let out = commands(&m2);
    let cycles: Vec<u64> = out.iter().map(|(_, c)| c.header.cycle).collect();
    let want: Vec<u64> = (0..=cfg.cycles())
        .filter(|k| !garbage.contains(k))
        .collect();
    assert_eq!(
        cycles, want,
        "10 missing cycles are no hold (the deadline is 20)"
    );
    assert!(out.iter().all(|(_, c)| {
        c.tau_tilde
            .iter()
            .chain(&c.rotor_speeds)
            .all(|x| x.is_finite())
    }));
    std::fs::remove_file(path).ok();
}
