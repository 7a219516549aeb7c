//! `cascade top`: a terminal monitor of a running flight, in the manner of PX4's `uorb top`.
//! Per stage: its rate, the latency of its last output and the percentiles since `top` started,
//! overruns, dropped and rejected inputs, its lifecycle state; the plant's failsafe.
//!
//! It only reads: every channel through a polled iceoryx2 subscriber (no listener, so no
//! publisher ever spends a wake-up on it) and the heartbeats, drained a few times a second.
//! A stage's latency is its output's `publish − scheduled`: for the plant, how late its tick
//! published; for the others, the time from their input's publication to their output's.

use anyhow::{Context, Result, bail};
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use protocol::Channel;
use protocol::{
    ActuatorCommand, AttitudeSetpoint, Header, Heartbeat, PlantSample, StageId, StateEstimate,
    flags, lifecycle,
};
use runtime::transport::iceoryx2::Inbox;
use std::collections::BTreeSet;
use std::fmt::Write;
use std::time::{Duration, Instant};

/// The domains of the flights running on this machine (their heartbeat services).
pub fn running_domains() -> Result<Vec<String>> {
    let mut found = BTreeSet::new();
    ipc::Service::list(iceoryx2::config::Config::global_config(), |s| {
        let name = s.static_details.name().to_string();
        if let Some(d) = name
            .strip_prefix("cascade/")
            .and_then(|r| r.strip_suffix(&format!("/{}", Channel::Heartbeat.path())))
        {
            found.insert(d.to_string());
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("cannot list the iceoryx2 services: {e:?}"))?;
    Ok(found.into_iter().collect())
}

/// One stage's row.
struct Row {
    id: StageId,
    beat: Option<Heartbeat>,
    /// The heartbeat `rate_window` ago: (when, cycles).
    before: Option<(Instant, u64)>,
    rate_hz: f64,
    last_us: Option<f64>,
    hist: Histogram<u64>,
}

impl Row {
    fn new(id: StageId) -> Self {
        Row {
            id,
            beat: None,
            before: None,
            rate_hz: 0.0,
            last_us: None,
            hist: Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid bounds"),
        }
    }

    fn output(&mut self, h: &Header) {
        if h.flags & flags::EVALUATION != 0 || h.scheduled_time_ns == 0 {
            return;
        }
        let ns = h.publish_time_ns.saturating_sub(h.scheduled_time_ns).max(1);
        let _ = self.hist.record(ns);
        self.last_us = Some(ns as f64 * 1e-3);
    }
}

fn state_name(s: u32) -> &'static str {
    match s {
        lifecycle::READY => "ready",
        lifecycle::RUNNING => "running",
        lifecycle::DONE => "done",
        lifecycle::FAILED => "FAILED",
        _ => "?",
    }
}

/// `cascade top`: monitors the flight in `domain` (or the only one running), refreshing
/// `hz` times a second, for `frames` refreshes (or until the flight ends).
pub fn top(domain: Option<&str>, hz: f64, frames: Option<u64>) -> Result<()> {
    let domain = match domain {
        Some(d) => d.to_string(),
        None => {
            let ds = running_domains()?;
            match ds.as_slice() {
                [] => bail!("no flight is running on this machine (no cascade heartbeat service)"),
                [d] => d.clone(),
                _ => bail!(
                    "{} flights are running: pick one with --domain ({})",
                    ds.len(),
                    ds.join(", ")
                ),
            }
        }
    };
    if !(0.5..=50.0).contains(&hz) {
        bail!("--hz {hz}: allowed range [0.5, 50] refreshes per second");
    }
    let node = NodeBuilder::new()
        .name(&"cascade-top".try_into()?)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("cannot create the iceoryx2 node: {e:?}"))?;
    let beats: Inbox<Heartbeat> =
        Inbox::open_with(&node, &domain, Channel::Heartbeat, false).context("the heartbeats")?;
    let truth: Inbox<PlantSample> = Inbox::open_with(&node, &domain, Channel::Truth, false)?;
    let states: Inbox<StateEstimate> = Inbox::open_with(&node, &domain, Channel::State, false)?;
    let setpoints: Inbox<AttitudeSetpoint> =
        Inbox::open_with(&node, &domain, Channel::Setpoint, false)?;
    let commands: Inbox<ActuatorCommand> =
        Inbox::open_with(&node, &domain, Channel::Command, false)?;
    let mut rows: Vec<Row> = StageId::PROCESSES.iter().map(|&id| Row::new(id)).collect();
    let row = |rows: &mut Vec<Row>, id: StageId| -> usize {
        rows.iter().position(|r| r.id == id).unwrap_or_else(|| {
            rows.push(Row::new(id));
            rows.len() - 1
        })
    };
    let (plant, est, outer, inner) = (
        row(&mut rows, StageId::Plant),
        row(&mut rows, StageId::Estimator),
        row(&mut rows, StageId::OuterLoop),
        row(&mut rows, StageId::InnerLoop),
    );
    let period = Duration::from_secs_f64(1.0 / hz);
    let tty = std::io::IsTerminal::is_terminal(&std::io::stdout());
    let (started, mut last_beat) = (Instant::now(), Instant::now());
    let mut latest: Option<PlantSample> = None;
    let mut frame = 0u64;
    loop {
        if node.wait(period).is_err() {
            return Ok(()); // Ctrl-C
        }
        let now = Instant::now();
        while let Some(h) = beats.next()? {
            last_beat = now;
            let i = match StageId::from_wire(h.header.stage) {
                Some(id) => row(&mut rows, id),
                None => continue,
            };
            let r = &mut rows[i];
            match r.before {
                Some((t, c)) if now.duration_since(t) >= Duration::from_secs(1) => {
                    r.rate_hz =
                        (h.cycles.saturating_sub(c)) as f64 / now.duration_since(t).as_secs_f64();
                    r.before = Some((now, h.cycles));
                }
                None => r.before = Some((now, h.cycles)),
                _ => {}
            }
            r.beat = Some(h);
        }
        while let Some(s) = truth.next()? {
            rows[plant].output(&s.header);
            latest = Some(s);
        }
        while let Some(s) = states.next()? {
            rows[est].output(&s.header);
        }
        while let Some(s) = setpoints.next()? {
            rows[outer].output(&s.header);
        }
        while let Some(s) = commands.next()? {
            rows[inner].output(&s.header);
        }
        let text = render(&domain, started.elapsed(), &rows, latest.as_ref());
        if tty {
            print!("\x1b[2J\x1b[H{text}");
        } else {
            println!("{text}");
        }
        frame += 1;
        let ended = rows
            .iter()
            .filter_map(|r| r.beat)
            .all(|h| h.state >= lifecycle::DONE);
        let silent = now.duration_since(last_beat) > Duration::from_secs(2);
        if frames.is_some_and(|n| frame >= n) || (frame > 1 && (ended || silent)) {
            if ended || silent {
                println!("the flight in {domain} ended");
            }
            return Ok(());
        }
    }
}

fn render(domain: &str, up: Duration, rows: &[Row], truth: Option<&PlantSample>) -> String {
    let mut s = String::new();
    let t = truth.map_or(f64::NAN, |p| p.header.t);
    let fs = truth.is_some_and(|p| p.header.flags & flags::FAILSAFE != 0);
    let _ = writeln!(
        s,
        "cascade top — flight {domain}, t = {t:.2} s, watched {:.0} s; failsafe: {}",
        up.as_secs_f64(),
        if fs { "ENGAGED" } else { "off" }
    );
    let _ = writeln!(
        s,
        "{:<11} {:>7} {:>9} | {:>8} {:>8} {:>8} {:>8} | {:>8} {:>7} {:>8}  state",
        "stage",
        "pid",
        "rate Hz",
        "last us",
        "p50 us",
        "p99 us",
        "max us",
        "overruns",
        "dropped",
        "rejected",
    );
    for r in rows {
        let Some(h) = r.beat else {
            let _ = writeln!(s, "{:<11} (no heartbeat yet)", r.id.name());
            continue;
        };
        let pct = |q: f64| {
            if r.hist.is_empty() {
                "-".to_string()
            } else {
                format!("{:.1}", r.hist.value_at_quantile(q) as f64 * 1e-3)
            }
        };
        let _ = writeln!(
            s,
            "{:<11} {:>7} {:>9.1} | {:>8} {:>8} {:>8} {:>8} | {:>8} {:>7} {:>8}  {}",
            r.id.name(),
            h.pid,
            r.rate_hz,
            r.last_us.map_or("-".into(), |v| format!("{v:.1}")),
            pct(0.5),
            pct(0.99),
            if r.hist.is_empty() {
                "-".into()
            } else {
                format!("{:.1}", r.hist.max() as f64 * 1e-3)
            },
            h.overruns,
            h.dropped,
            h.rejected.iter().sum::<u64>(),
            state_name(h.state)
        );
    }
    s
}
