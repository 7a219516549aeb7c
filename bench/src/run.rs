//! One bench run: for each rate, the real multi-process pipeline once per variant (each a
//! `cascade fly` of the user's config with `[pipeline]` overridden), then the floors, all
//! reduced to hdrhistograms and counters.

use crate::floor::{self, ns_histogram};
use crate::timing::{self, CycleTiming};
use config::{FifoChoice, FlightConfig, Placement, TransportChoice, WaitChoice, WakeChoice};
use hdrhistogram::Histogram;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// How the pipeline of one variant runs.
#[derive(Clone, Debug, PartialEq)]
pub struct Variant {
    /// Label in the table.
    pub name: String,
    /// `pipeline.transport`.
    pub transport: TransportChoice,
    /// `pipeline.wake`.
    pub wake: WakeChoice,
    /// `pipeline.placement`.
    pub placement: Placement,
    /// `pipeline.fifo`.
    pub fifo: FifoChoice,
    /// `pipeline.wait`.
    pub wait: WaitChoice,
    /// `pipeline.fanout`.
    pub fanout: usize,
    /// `pipeline.payload_bytes` (0: no camera).
    pub payload_bytes: usize,
    /// `pipeline.payload_rate_hz`.
    pub payload_rate_hz: f64,
    /// The outer loop as a remote stage over Zenoh (`[stages.outer_loop] remote`).
    pub remote_outer: Option<RemoteOuter>,
}

/// Where a remote outer loop runs.
#[derive(Clone, Debug, PartialEq)]
pub struct RemoteOuter {
    /// The router's endpoint (`[pipeline.zenoh] listen`).
    pub router: String,
    /// Across two network namespaces: the flight runs in the first, the outer loop in the
    /// second (both exist for the whole run: the caller's).
    pub netns: Option<(String, String)>,
}

fn snake<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

impl Variant {
    /// The settings as `key=value` words (for the table and the JSON).
    pub fn settings(&self) -> String {
        let remote = match &self.remote_outer {
            None => String::new(),
            Some(RemoteOuter { netns: None, .. }) => " remote=outer-loop".into(),
            Some(RemoteOuter { netns: Some(_), .. }) => " remote=outer-loop@netns".into(),
        };
        format!(
            "{} wake={} {} fifo={} wait={} fanout={}{remote}",
            snake(&self.transport),
            snake(&self.wake),
            snake(&self.placement),
            snake(&self.fifo),
            snake(&self.wait),
            self.fanout
        )
    }
}

/// What the bench was asked.
#[derive(Clone, Debug)]
pub struct Plan {
    /// The `cascade` executable (runs `fly`).
    pub exe: PathBuf,
    /// The flight config the variants start from.
    pub config: PathBuf,
    /// Rates to run, Hz.
    pub rates: Vec<f64>,
    /// Flight length per variant, s.
    pub duration_s: f64,
    /// Cycles per variant instead of `duration_s` (the same at every rate).
    pub cycles: Option<u64>,
    /// Deadline for the overrun count, µs (default: one period).
    pub deadline_us: Option<f64>,
    /// Pipeline variants; the first is the reference of every ratio.
    pub variants: Vec<Variant>,
    /// Run the timer and compute floors.
    pub floors: bool,
    /// Folder for the flights' outputs and scratch files.
    pub out: PathBuf,
}

/// Counters of one pipeline flight.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Counters {
    /// Cycles flown.
    pub cycles: u64,
    /// Cycles with all four samples at the logger.
    pub cycles_logged: u64,
    /// Samples lost: sequence gaps at the logger plus stage inputs dropped.
    pub lost: u64,
    /// Cycles whose sensor→actuator latency exceeded the deadline.
    pub overruns: u64,
    /// Ticks at which the plant had no command of the previous cycle (late command).
    pub late_commands: u64,
}

/// A named latency distribution, ns.
pub struct Metric {
    /// e.g. "sensor->actuator".
    pub name: String,
    /// Values, ns.
    pub hist: Histogram<u64>,
}

/// The outcome of one variant or floor at one rate.
pub struct Outcome {
    /// Row label.
    pub name: String,
    /// "pipeline", "timer floor", "hop floor", "cyclictest" or "compute floor".
    pub kind: &'static str,
    /// Settings or command line.
    pub settings: String,
    /// Distributions, the headline first.
    pub metrics: Vec<Metric>,
    /// Pipeline counters.
    pub counters: Option<Counters>,
    /// Why it could not run (the other results still stand).
    pub error: Option<String>,
}

/// All outcomes at one rate.
pub struct RateResult {
    /// Hz.
    pub rate_hz: f64,
    /// Cycles per pipeline flight.
    pub cycles: u64,
    /// Deadline, ns.
    pub deadline_ns: u64,
    /// Variants first (reference first), then floors.
    pub outcomes: Vec<Outcome>,
}

/// Histograms of a flight's per-cycle timestamps.
pub fn analyze(rows: &[CycleTiming], period_ns: u64, deadline_ns: u64) -> (Vec<Metric>, u64) {
    let mut e2e = ns_histogram();
    let mut hops = [ns_histogram(), ns_histogram(), ns_histogram()];
    let mut compute: [Histogram<u64>; 4] = std::array::from_fn(|_| ns_histogram());
    let mut wake: [Histogram<u64>; 4] = std::array::from_fn(|_| ns_histogram());
    let mut tick = ns_histogram();
    let mut overruns = 0;
    // cycle 0 is published before the clock starts: not a tick
    let mut prev_wake: Option<u64> = None;
    for r in rows.iter().filter(|r| r.cycle > 0) {
        let l = r.end_to_end_ns();
        e2e.saturating_record(l.max(1));
        if l > deadline_ns {
            overruns += 1;
        }
        for (i, h) in hops.iter_mut().enumerate() {
            h.saturating_record(r.hop_ns(i).max(1));
        }
        for i in 0..4 {
            compute[i].saturating_record(r.stages[i].compute_ns().max(1));
            wake[i].saturating_record(r.stages[i].wake_latency_ns().max(1));
        }
        let w = r.stages[0].wake_ns;
        if let Some(p) = prev_wake {
            tick.saturating_record(w.saturating_sub(p).abs_diff(period_ns).max(1));
        }
        prev_wake = Some(w);
    }
    let mut m = vec![Metric {
        name: "sensor->actuator".into(),
        hist: e2e,
    }];
    let hop_names = [
        "hop plant->estimator",
        "hop estimator->outer",
        "hop outer->inner",
    ];
    for (n, h) in hop_names.into_iter().zip(hops) {
        m.push(Metric {
            name: n.into(),
            hist: h,
        });
    }
    for (i, h) in compute.into_iter().enumerate() {
        m.push(Metric {
            name: format!("compute {}", timing::STAGES[i]),
            hist: h,
        });
    }
    for (i, h) in wake.into_iter().enumerate() {
        m.push(Metric {
            name: format!("wake-up {}", timing::STAGES[i]),
            hist: h,
        });
    }
    m.push(Metric {
        name: "plant tick period jitter".into(),
        hist: tick,
    });
    (m, overruns)
}

/// The user's config, read once: its text (edited per variant, comments kept) and its values.
pub(crate) struct Base {
    doc: toml_edit::DocumentMut,
    pub(crate) cfg: FlightConfig,
}

impl Base {
    /// Reads `path`.
    pub(crate) fn load(path: &Path) -> Result<Self, String> {
        let cfg = FlightConfig::load(path).map_err(|e| e.to_string())?;
        Ok(Self {
            doc: std::fs::read_to_string(path)
                .map_err(|e| format!("{}: {e}", path.display()))?
                .parse()
                .map_err(|e| format!("{}: {e}", path.display()))?,
            cfg,
        })
    }
}

/// What a flight left for the bench.
pub(crate) struct Flown {
    pub(crate) rows: Vec<CycleTiming>,
    pub(crate) counters: Counters,
    /// CPU time of each process (summary.json), by stage name, ns.
    pub(crate) cpu_ns: Vec<(String, u64)>,
}

/// A plant step no longer than `step_s` that divides the period of `rate_hz`.
pub(crate) fn dividing_step(step_s: f64, rate_hz: f64) -> f64 {
    let period = 1.0 / rate_hz;
    period / (period / step_s).ceil()
}

/// The highest rate at or below `hz` that divides `rate_hz` (a whole number of ticks apart).
fn dividing_rate(hz: f64, rate_hz: f64) -> f64 {
    rate_hz / (rate_hz / hz).ceil()
}

/// Writes the variant's config: the user's file with `[pipeline]`, the rate and a plant step
/// that divides the period.
fn variant_config(base: &Base, v: &Variant, rate_hz: f64, path: &Path) -> Result<(), String> {
    let mut doc = base.doc.clone();
    let step = dividing_step(base.cfg.plant.step_s, rate_hz);
    doc["controller"]["rate_hz"] = toml_edit::value(rate_hz);
    doc["plant"]["step_s"] = toml_edit::value(step);
    // sensors measured every whole number of ticks: the nearest rate at or below the user's
    let sensors = &base.cfg.sensors;
    let mut every = vec![("fix", sensors.fix.rate_hz)];
    if let Some(m) = &sensors.mag {
        every.push(("mag", m.rate_hz));
    }
    for (table, hz) in every {
        doc["sensors"][table]["rate_hz"] = toml_edit::value(dividing_rate(hz, rate_hz));
    }
    let p = &mut doc["pipeline"];
    if p.is_none() {
        *p = toml_edit::table();
    }
    p["transport"] = toml_edit::value(snake(&v.transport));
    p["wake"] = toml_edit::value(snake(&v.wake));
    p["placement"] = toml_edit::value(snake(&v.placement));
    p["fifo"] = toml_edit::value(snake(&v.fifo));
    p["wait"] = toml_edit::value(snake(&v.wait));
    p["fanout"] = toml_edit::value(v.fanout as i64);
    p["payload_bytes"] = toml_edit::value(v.payload_bytes as i64);
    p["payload_rate_hz"] = toml_edit::value(v.payload_rate_hz);
    if let Some(r) = &v.remote_outer {
        let mut listen = toml_edit::Array::new();
        listen.push(r.router.as_str());
        doc["pipeline"]["zenoh"]["listen"] = toml_edit::value(listen);
        let o = &mut doc["stages"]["outer_loop"];
        o["remote"] = toml_edit::value(true);
        if let Some((_, b)) = &r.netns {
            let mut w = toml_edit::Array::new();
            for x in ["ip", "netns", "exec", b.as_str()] {
                w.push(x);
            }
            o["wrapper"] = toml_edit::value(w);
        }
    }
    std::fs::write(path, doc.to_string()).map_err(|e| format!("{}: {e}", path.display()))
}

pub(crate) fn flight(
    exe: &Path,
    base: &Base,
    v: &Variant,
    rate_hz: f64,
    duration_s: f64,
    dir: &Path,
) -> Result<Flown, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let cfg_path = dir.join("flight.toml");
    variant_config(base, v, rate_hz, &cfg_path)?;
    let log = std::fs::File::create(dir.join("fly.log")).map_err(|e| e.to_string())?;
    // across namespaces the flight runs in the first, its outer loop in the second
    let mut cmd = match v.remote_outer.as_ref().and_then(|r| r.netns.as_ref()) {
        Some((a, _)) => {
            let mut c = Command::new("ip");
            c.args(["netns", "exec", a.as_str()]).arg(exe);
            c
        }
        None => Command::new(exe),
    };
    let status = cmd
        .arg("fly")
        .arg("--config")
        .arg(&cfg_path)
        .arg("--duration")
        .arg(duration_s.to_string())
        .arg("--out")
        .arg(dir)
        .stdout(Stdio::from(log.try_clone().map_err(|e| e.to_string())?))
        .stderr(Stdio::from(log))
        .status()
        .map_err(|e| format!("{}: {e}", exe.display()))?;
    if !status.success() {
        let log = std::fs::read_to_string(dir.join("fly.log")).unwrap_or_default();
        let tail: Vec<&str> = log.lines().rev().take(3).collect();
        return Err(format!(
            "flight failed ({status}); {}/fly.log ends: {}",
            dir.display(),
            tail.into_iter().rev().collect::<Vec<_>>().join(" | ")
        ));
    }
    let f = std::fs::File::open(dir.join("timing.csv")).map_err(|e| e.to_string())?;
    let rows = timing::read_csv(std::io::BufReader::new(f)).map_err(|e| e.to_string())?;
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("summary.json")).map_err(|e| e.to_string())?,
    )
    .map_err(|e| e.to_string())?;
    let p = &summary["pipeline"];
    let num = |v: &serde_json::Value| v.as_u64().unwrap_or(0);
    let gaps: u64 = p["gaps"].as_array().map_or(0, |a| a.iter().map(num).sum());
    let stages = p["stages"].as_array().cloned().unwrap_or_default();
    let dropped: u64 = stages.iter().map(|s| num(&s["dropped"])).sum();
    let late = stages
        .iter()
        .find(|s| s["stage"] == "plant-sim")
        .map_or(0, |s| num(&s["overruns"]));
    let expected = num(&p["cycles_expected"]);
    let logged = num(&p["cycles_logged"]);
    let cpu_ns = stages
        .iter()
        .map(|s| {
            (
                s["stage"].as_str().unwrap_or("").to_string(),
                num(&s["cpu_ns"]),
            )
        })
        .collect();
    Ok(Flown {
        rows,
        counters: Counters {
            cycles: expected,
            cycles_logged: logged,
            lost: gaps + dropped + expected.saturating_sub(logged),
            overruns: 0,
            late_commands: late,
        },
        cpu_ns,
    })
}

pub(crate) fn bar(total_s: f64) -> ProgressBar {
    let pb = ProgressBar::new((total_s * 10.0).ceil() as u64);
    pb.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {wide_bar} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb
}

/// Runs `f` while the bar advances with the wall clock for `expect_s` seconds.
pub(crate) fn timed<T>(pb: &ProgressBar, msg: String, expect_s: f64, f: impl FnOnce() -> T) -> T {
    pb.set_message(msg);
    let start = pb.position();
    let done = std::sync::atomic::AtomicBool::new(false);
    std::thread::scope(|s| {
        s.spawn(|| {
            let t0 = Instant::now();
            while !done.load(std::sync::atomic::Ordering::Relaxed) {
                let ticks = (t0.elapsed().as_secs_f64().min(expect_s) * 10.0) as u64;
                pb.set_position(start + ticks);
                std::thread::sleep(Duration::from_millis(100));
            }
        });
        let out = f();
        done.store(true, std::sync::atomic::Ordering::Relaxed);
        pb.set_position(start + (expect_s * 10.0).ceil() as u64);
        out
    })
}

/// One rate of the plan: its timing and the time the bar gives each step.
pub(crate) struct Rate {
    pub(crate) rate_hz: f64,
    pub(crate) duration_s: f64,
    pub(crate) period_ns: u64,
    pub(crate) cycles: u64,
    pub(crate) deadline_ns: u64,
}

impl Rate {
    /// `duration_s` at `rate_hz`, overruns past `deadline_us` (default one period).
    pub(crate) fn new(rate_hz: f64, duration_s: f64, deadline_us: Option<f64>) -> Self {
        let period_ns = (1e9 / rate_hz).round() as u64;
        Self {
            rate_hz,
            duration_s,
            period_ns,
            cycles: (duration_s * rate_hz).round().max(1.0) as u64,
            deadline_ns: deadline_us.map_or(period_ns, |d| (d * 1e3).round() as u64),
        }
    }
}

/// A flight of variant `v` at rate `r`, analysed.
fn pipeline_outcome(plan: &Plan, base: &Base, v: &Variant, r: &Rate, pb: &ProgressBar) -> Outcome {
    let dir = plan
        .out
        .join(format!("{}hz", r.rate_hz))
        .join(v.name.replace([' ', '/', ','], "_"));
    let res = timed(
        pb,
        format!("{} Hz {}", r.rate_hz, v.name),
        r.duration_s + 2.0,
        || flight(&plan.exe, base, v, r.rate_hz, r.duration_s, &dir),
    );
    let (metrics, counters, error) = match res {
        Ok(Flown {
            rows,
            counters: mut c,
            ..
        }) => {
            let (metrics, overruns) = analyze(&rows, r.period_ns, r.deadline_ns);
            c.overruns = overruns;
            (metrics, Some(c), None)
        }
        Err(e) => (Vec::new(), None, Some(e)),
    };
    Outcome {
        name: v.name.clone(),
        kind: "pipeline",
        settings: v.settings(),
        metrics,
        counters,
        error,
    }
}

fn metric(name: &str, hist: Histogram<u64>) -> Metric {
    Metric {
        name: name.into(),
        hist,
    }
}

fn measured(name: &str, kind: &'static str, settings: String, metrics: Vec<Metric>) -> Outcome {
    Outcome {
        name: name.into(),
        kind,
        settings,
        metrics,
        counters: None,
        error: None,
    }
}

/// The machine's floors at rate `r`, measured in the same run as the flights: the timer, one
/// hop between two processes, cyclictest (when installed) and the stages' compute.
pub(crate) fn floor_outcomes(
    reference: Option<&Variant>,
    cfg: &FlightConfig,
    r: &Rate,
    out_dir: &Path,
    pb: &ProgressBar,
) -> Vec<Outcome> {
    let (rate, duration_s, period_ns, cycles) = (r.rate_hz, r.duration_s, r.period_ns, r.cycles);
    let mut rcfg = cfg.clone();
    rcfg.controller.rate_hz = rate;
    rcfg.plant.step_s = dividing_step(cfg.plant.step_s, rate);
    // the plant's placement and priority under the reference variant
    let mut pcfg = rcfg.clone();
    if let Some(v) = reference {
        pcfg.pipeline.placement = v.placement;
        pcfg.pipeline.fifo = v.fifo;
    }
    let opts = pcfg.process_options(protocol::StageId::Plant, false);
    let mut out = Vec::new();
    let res = timed(pb, format!("{rate} Hz timer floor"), duration_s, || {
        floor::timer_floor(period_ns, cycles, opts)
    });
    out.push(match res {
        Ok((wake, jitter)) => measured(
            "timer floor",
            "timer floor",
            format!(
                "clock_nanosleep(ABSTIME) loop, cores {:?}, fifo {:?}",
                opts.cores.map(runtime::process::cores_of),
                opts.fifo_priority
            ),
            vec![
                metric("wake-up latency", wake),
                metric("period jitter", jitter),
            ],
        ),
        Err(e) => failed("timer floor", "timer floor", e),
    });
    let res = timed(pb, format!("{rate} Hz hop floor"), duration_s, || {
        floor::hop_floor(period_ns, cycles, opts)
    });
    out.push(match res {
        Ok(h) => measured(
            "hop floor",
            "hop floor",
            "two processes, Unix socket pair, one round trip per tick, half of it".into(),
            vec![metric("one hop (wake-up + switch)", h)],
        ),
        Err(e) => failed("hop floor", "hop floor", e),
    });
    let core = opts
        .cores
        .filter(|m| m.count_ones() == 1)
        .map(|m| m.trailing_zeros() as usize);
    let prio = opts
        .fifo_priority
        .filter(|_| runtime::process::fifo_permitted());
    let scratch = out_dir.join(format!("{}hz", rate));
    let _ = std::fs::create_dir_all(&scratch);
    if let Some(res) = timed(pb, format!("{rate} Hz cyclictest"), duration_s, || {
        floor::cyclictest(period_ns, cycles, prio, core, &scratch)
    }) {
        out.push(match res {
            Ok((h, line)) => measured(
                "cyclictest",
                "cyclictest",
                line,
                vec![metric("wake-up latency", h)],
            ),
            Err(e) => failed("cyclictest", "cyclictest", e),
        });
    }
    pb.set_message(format!("{rate} Hz compute floor"));
    let f = floor::compute_floor(&rcfg, cycles.max(1000));
    out.push(measured(
        "compute floor",
        "compute floor",
        "all stages in one process, no transport".into(),
        vec![
            metric("compute estimator+outer+inner", f.stages),
            metric("control law (outer+inner)", f.control_law),
            metric("estimator step, no fix", f.estimator),
            metric("estimator step with a fix", f.estimator_fix),
            metric("plant period (RK4)", f.plant),
        ],
    ));
    out
}

/// Runs the plan: per rate, every variant's flight, then the floors.
pub fn run(plan: &Plan) -> Result<Vec<RateResult>, String> {
    let base = Base::load(&plan.config)?;
    let cfg = base.cfg.clone();
    let duration = |rate: f64| plan.cycles.map_or(plan.duration_s, |c| c as f64 / rate);
    // per rate: each flight (+ ~2 s start-up), the timer floor, cyclictest
    let total: f64 = plan
        .rates
        .iter()
        .map(|&r| {
            plan.variants.len() as f64 * (duration(r) + 2.0)
                + if plan.floors { 3.0 * duration(r) } else { 0.0 }
        })
        .sum();
    let pb = bar(total);
    // the floors run under the same idle policy as the flights (whose supervisor holds it too)
    let _idle = cfg
        .pipeline
        .cpu_dma_latency_zero
        .then(|| runtime::process::CpuDmaLatency::zero().ok())
        .flatten();
    let mut results = Vec::new();
    for &rate_hz in &plan.rates {
        let r = Rate::new(rate_hz, duration(rate_hz), plan.deadline_us);
        let mut outcomes: Vec<Outcome> = plan
            .variants
            .iter()
            .map(|v| pipeline_outcome(plan, &base, v, &r, &pb))
            .collect();
        if plan.floors {
            outcomes.extend(floor_outcomes(
                plan.variants.first(),
                &cfg,
                &r,
                &plan.out,
                &pb,
            ));
        }
        results.push(RateResult {
            rate_hz,
            cycles: r.cycles,
            deadline_ns: r.deadline_ns,
            outcomes,
        });
    }
    pb.finish_and_clear();
    Ok(results)
}

fn failed(name: &str, kind: &'static str, e: String) -> Outcome {
    Outcome {
        name: name.into(),
        kind,
        settings: String::new(),
        metrics: Vec::new(),
        counters: None,
        error: Some(e),
    }
}
