//! `cascade replay RECORDING (--stage NAME | --chain) [--config FILE] --out DIR`: reruns
//! stages on the inputs a recording holds, as Copper's resim, dora's record/replay and PX4's
//! EKF2 replay do — the regression check of a new controller against yesterday's flights.
//!
//! The stages are the very objects the flight ran (built from the recording's own config, or
//! from `--config`), stepped in-process in cycle order: `--stage estimator` on the recorded
//! plant samples, `--stage outer-loop` on the recorded estimates, `--stage inner-loop` on the
//! recorded estimates and setpoints, `--chain` all three, each on what the one before it
//! replayed (only the plant's samples come from the recording). Each output is compared with
//! the recorded one, byte for byte, after the fields the stage's shell owns — the runtime's
//! sequence number, stage id and clock stamps, and the STALE_INPUT, FAILSAFE and EVALUATION
//! bits — are taken from the recorded sample: those are the pipeline's, not the stage's, and a
//! replay has no clock to reproduce them with. With the flight's own config the outputs are
//! equal (the stages are deterministic); with another config or law the report says where
//! they differ: per field the largest and the RMS difference, and the first cycle that
//! differs, and `replay.png` draws a headline output of each stage, recorded against replayed.
//!
//! A cycle whose input was not recorded (the logger was down) is skipped: a stage with state
//! (the filter, the integral) then diverges from there, which the report shows.

use crate::export::{Cycles, read_cycles};
use crate::sim::Record;
use crate::sim::present;
use anyhow::{Context, Result, bail};
use config::FlightConfig;
use protocol::schema::TypeDoc;
use protocol::{Header, Plain, Sample, StageId, flags};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// What to replay.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    /// One stage on its recorded inputs.
    Stage(StageId),
    /// Estimator, outer loop and inner loop, each on the one before.
    Chain,
}

/// The bits of [`Header::flags`] the stage's shell sets, not the stage.
const SHELL_FLAGS: u32 = flags::STALE_INPUT | flags::FAILSAFE | flags::EVALUATION;

/// How one field's replayed values stand to the recorded ones.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct FieldDiff {
    /// `position`, `header.flags`, …
    pub field: String,
    /// Cycles in which it differs.
    pub cycles: u64,
    /// Largest |replayed − recorded| over its elements and the cycles.
    pub max_abs: f64,
    /// RMS of the difference over its elements and every cycle compared.
    pub rms: f64,
    #[serde(skip)]
    sum_sq: f64,
    #[serde(skip)]
    n: u64,
}

/// The first cycle whose output differs.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Divergence {
    /// Its cycle.
    pub cycle: u64,
    /// Its flight time, s.
    pub t: f64,
    /// The fields that differ in it.
    pub fields: Vec<String>,
}

/// One stage's replay.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct StageReport {
    /// Its name.
    pub stage: &'static str,
    /// Outputs compared.
    pub compared: u64,
    /// Of those, equal to the recorded bytes.
    pub identical: u64,
    /// Cycles skipped: an input or the recorded output missing.
    pub skipped: u64,
    /// The first cycle that differs.
    pub first_divergence: Option<Divergence>,
    /// Every field that differs somewhere.
    pub fields: Vec<FieldDiff>,
}

/// A replay's report (`replay.json`).
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// The recording.
    pub recording: PathBuf,
    /// `the recording's`, or the config file replayed with.
    pub config: String,
    /// How the recording was flown.
    pub mode: String,
    /// Per stage replayed.
    pub stages: Vec<StageReport>,
}

impl Report {
    /// True when every output equals the recorded one.
    pub fn identical(&self) -> bool {
        self.stages.iter().all(|s| s.identical == s.compared)
    }
}

/// The table of `T`'s fields with the header's expanded (`header.cycle`, …): name, offset,
/// element width (8 or 4 bytes), float or not, element count.
fn layout(name: &str) -> Vec<(String, usize, usize, bool, usize)> {
    let types = protocol::schema::types();
    let find = |n: &str| -> Option<&TypeDoc> { types.iter().find(|t| t.name == n) };
    let mut out = Vec::new();
    let Some(t) = find(name) else {
        return out;
    };
    for f in &t.fields {
        if f.ty == "Header" {
            for h in &find("Header").expect("the header's table").fields {
                let (w, float) = element(h.ty);
                out.push((
                    format!("header.{}", h.name),
                    f.offset + h.offset,
                    w,
                    float,
                    h.size / w,
                ));
            }
        } else {
            let (w, float) = element(f.ty);
            out.push((f.name.to_string(), f.offset, w, float, f.size / w));
        }
    }
    out
}

/// Width and floatness of a field type's elements (`[f64; 3]` → 8, true).
fn element(ty: &str) -> (usize, bool) {
    if ty.contains("f64") {
        (8, true)
    } else if ty.contains("u32") {
        (4, false)
    } else {
        (8, false)
    }
}

/// The comparison of one stage's outputs.
struct Compare {
    report: StageReport,
    layout: Vec<(String, usize, usize, bool, usize)>,
    /// The headline value, for the plot.
    trace: Trace,
    /// Byte offset of the headline value (an f64).
    headline: usize,
    /// Every how many outputs the trace keeps one (doubling as the flight grows: memory stays
    /// flat).
    every: u64,
}

/// A stage's headline value over the flight: (t, recorded, replayed).
pub type Trace = (Vec<f64>, Vec<f64>, Vec<f64>);

/// Most points a trace keeps.
const TRACE_POINTS: usize = 8000;

impl Compare {
    fn new(stage: StageId, type_name: &str, headline: &str) -> Self {
        let layout = layout(type_name);
        let headline = layout.iter().find(|f| f.0 == headline).map_or(0, |f| f.1);
        Compare {
            report: StageReport {
                stage: stage.name(),
                compared: 0,
                identical: 0,
                skipped: 0,
                first_divergence: None,
                fields: Vec::new(),
            },
            layout,
            trace: Default::default(),
            headline,
            every: 1,
        }
    }

    /// Compares `replayed` with `recorded`, the shell's fields taken from the recorded one.
    fn compare<T: Plain + Sample>(&mut self, mut replayed: T, recorded: &T) {
        let (h, r): (&mut Header, &Header) = (replayed.header_mut(), recorded.header());
        h.sequence = r.sequence;
        h.stage = r.stage;
        h.publish_time_ns = r.publish_time_ns;
        h.scheduled_time_ns = r.scheduled_time_ns;
        h.wake_time_ns = r.wake_time_ns;
        h.flags = (h.flags & !SHELL_FLAGS) | (r.flags & SHELL_FLAGS);
        let (a, b) = (replayed.as_bytes(), recorded.as_bytes());
        let t = r.t;
        if self.report.compared.is_multiple_of(self.every) {
            self.trace.0.push(t);
            self.trace.1.push(f64_at(b, self.headline));
            self.trace.2.push(f64_at(a, self.headline));
            if self.trace.0.len() >= 2 * TRACE_POINTS {
                let thin = |v: &mut Vec<f64>| *v = v.iter().step_by(2).copied().collect();
                thin(&mut self.trace.0);
                thin(&mut self.trace.1);
                thin(&mut self.trace.2);
                self.every *= 2;
            }
        }
        self.report.compared += 1;
        if a == b {
            self.report.identical += 1;
        }
        let mut differ = Vec::new();
        for (name, off, w, float, count) in &self.layout {
            let at = |bytes: &[u8], i: usize| -> f64 {
                let s = &bytes[off + i * w..off + (i + 1) * w];
                match (w, float) {
                    (8, true) => f64::from_ne_bytes(s.try_into().expect("8 bytes")),
                    (8, false) => u64::from_ne_bytes(s.try_into().expect("8 bytes")) as f64,
                    _ => u32::from_ne_bytes(s.try_into().expect("4 bytes")) as f64,
                }
            };
            let mut max = 0.0f64;
            let mut sq = 0.0;
            let mut same = true;
            for i in 0..*count {
                let s = off + i * w..off + (i + 1) * w;
                if a[s.clone()] == b[s] {
                    continue;
                }
                same = false;
                let d = (at(a, i) - at(b, i)).abs();
                // NaN against a number is as far apart as can be
                let d = if d.is_nan() { f64::INFINITY } else { d };
                max = max.max(d);
                sq += d * d;
            }
            let entry = match self.report.fields.iter_mut().find(|f| &f.field == name) {
                Some(e) => e,
                None if same => continue,
                None => {
                    self.report.fields.push(FieldDiff {
                        field: name.clone(),
                        ..Default::default()
                    });
                    self.report.fields.last_mut().expect("just pushed")
                }
            };
            entry.n += *count as u64;
            entry.sum_sq += sq;
            if !same {
                entry.cycles += 1;
                entry.max_abs = entry.max_abs.max(max);
                differ.push(name.clone());
            }
        }
        if !differ.is_empty() && self.report.first_divergence.is_none() {
            self.report.first_divergence = Some(Divergence {
                cycle: r.cycle,
                t,
                fields: differ,
            });
        }
    }

    fn finish(mut self) -> (StageReport, Trace) {
        // the RMS over every element compared, counting the cycles where it was equal too
        let per_cycle: std::collections::HashMap<String, usize> =
            self.layout.iter().map(|l| (l.0.clone(), l.4)).collect();
        for f in &mut self.report.fields {
            let n =
                per_cycle.get(&f.field).copied().unwrap_or(1) as f64 * self.report.compared as f64;
            f.rms = (f.sum_sq / n.max(1.0)).sqrt();
        }
        (self.report, self.trace)
    }
}

fn f64_at(b: &[u8], off: usize) -> f64 {
    f64::from_ne_bytes(b[off..off + 8].try_into().expect("8 bytes"))
}

/// Replays `target` of the recording `recording`, with `config` or the recording's own, and
/// writes `replay.json` and `replay.png` into `out`.
pub fn replay(
    recording: &Path,
    target: Target,
    config: Option<&Path>,
    out: &Path,
) -> Result<Report> {
    let which = |s: StageId| target == Target::Chain || target == Target::Stage(s);
    let (est_on, outer_on, inner_on) = (
        which(StageId::Estimator),
        which(StageId::OuterLoop),
        which(StageId::InnerLoop),
    );
    if !(est_on || outer_on || inner_on) {
        bail!("replay: only the estimator, the outer loop and the inner loop can be replayed");
    }
    let other = match config {
        Some(p) => {
            Some(FlightConfig::load(p).with_context(|| format!("cannot load {}", p.display()))?)
        }
        None => None,
    };
    // each with a headline value, drawn recorded against replayed: the first element of
    // the field named
    let est = Compare::new(StageId::Estimator, "StateEstimate", "position");
    let outer = Compare::new(StageId::OuterLoop, "AttitudeSetpoint", "thrust");
    let inner = Compare::new(StageId::InnerLoop, "ActuatorCommand", "torque_body");
    let mut r = Replayer {
        target,
        on: [est_on, outer_on, inner_on],
        other,
        built: None,
        est,
        outer,
        inner,
    };
    let read = read_cycles(recording, &mut r)?;
    let Replayer {
        est, outer, inner, ..
    } = r;
    let mut reports = Vec::new();
    let mut traces = Vec::new();
    for (on, c, what) in [
        (est_on, est, "estimator: position x [m]"),
        (outer_on, outer, "outer loop: thrust [N]"),
        (inner_on, inner, "inner loop: body torque x [N m]"),
    ] {
        if on {
            let (rep, trace) = c.finish();
            reports.push(rep);
            traces.push((what, trace));
        }
    }
    let report = Report {
        recording: recording.to_path_buf(),
        config: config.map_or("the recording's".into(), |p| p.display().to_string()),
        mode: read.mode.clone(),
        stages: reports,
    };
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let json = out.join("replay.json");
    std::fs::write(&json, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("cannot write {}", json.display()))?;
    crate::plot::replay(&out.join("replay.png"), &traces)
        .map_err(|e| anyhow::anyhow!("cannot draw replay.png: {e}"))?;
    Ok(report)
}

impl std::fmt::Display for Report {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "replay of {} ({}) with {} config:",
            self.recording.display(),
            self.mode,
            self.config
        )?;
        for s in &self.stages {
            write!(
                f,
                "  {:<11} {} of {} outputs equal to the recorded bytes",
                s.stage, s.identical, s.compared
            )?;
            if s.skipped > 0 {
                write!(f, " ({} cycles skipped: not recorded)", s.skipped)?;
            }
            writeln!(f)?;
            if let Some(d) = &s.first_divergence {
                writeln!(
                    f,
                    "    first differs at cycle {} (t = {:.3} s): {}",
                    d.cycle,
                    d.t,
                    d.fields.join(", ")
                )?;
                for x in s.fields.iter().filter(|x| x.cycles > 0).take(12) {
                    writeln!(
                        f,
                        "    {:<22} in {:>6} cycles, max |diff| {:.3e}, RMS {:.3e}",
                        x.field, x.cycles, x.max_abs, x.rms
                    )?;
                }
            }
        }
        Ok(())
    }
}

/// The stages rerun, a cycle at a time.
struct Replayer {
    target: Target,
    /// Estimator, outer loop, inner loop.
    on: [bool; 3],
    other: Option<FlightConfig>,
    /// The stages, and the bit of the estimator's plant input.
    built: Option<(config::Stages, u8)>,
    est: Compare,
    outer: Compare,
    inner: Compare,
}

impl Cycles for Replayer {
    fn config(&mut self, recorded: &FlightConfig, _: &str) -> Result<()> {
        let cfg = self.other.as_ref().unwrap_or(recorded);
        if cfg.controller.rate_hz != recorded.controller.rate_hz {
            bail!(
                "--config: controller.rate_hz = {}, the recording's is {}: a replay reruns the recorded cycles",
                cfg.controller.rate_hz,
                recorded.controller.rate_hz
            );
        }
        let plant_bit = if cfg.estimator.kind == config::EstimatorKind::Truth {
            present::TRUTH
        } else {
            present::SENSORS
        };
        self.built = Some((cfg.build(), plant_bit));
        Ok(())
    }

    fn cycle(&mut self, r: &Record) -> Result<()> {
        let chain = self.target == Target::Chain;
        let [est_on, outer_on, inner_on] = self.on;
        let (stages, plant_bit) = self.built.as_mut().expect("the config comes first");
        let has = |bit: u8| r.present & bit != 0;
        // the estimate the outer and inner loops take: replayed in a chain, else recorded
        let mut estimate = has(present::ESTIMATE).then_some(r.estimate);
        if est_on {
            if has(*plant_bit) {
                let e = stages.estimator.step(&r.plant, &r.sensors);
                if has(present::ESTIMATE) {
                    self.est.compare(e, &r.estimate);
                } else {
                    self.est.report.skipped += 1;
                }
                if chain {
                    estimate = Some(e);
                }
            } else {
                self.est.report.skipped += 1;
                if chain {
                    estimate = None;
                }
            }
        }
        let mut setpoint = has(present::SETPOINT).then_some(r.setpoint);
        if outer_on {
            match estimate {
                Some(e) => {
                    let s = stages.outer.step(&e);
                    if has(present::SETPOINT) {
                        self.outer.compare(s, &r.setpoint);
                    } else {
                        self.outer.report.skipped += 1;
                    }
                    if chain {
                        setpoint = Some(s);
                    }
                }
                None => {
                    self.outer.report.skipped += 1;
                    if chain {
                        setpoint = None;
                    }
                }
            }
        }
        if inner_on {
            match (estimate, setpoint) {
                (Some(e), Some(s)) if has(present::COMMAND) => {
                    let c = stages.inner.step(&e, &s);
                    self.inner.compare(c, &r.command);
                }
                _ => self.inner.report.skipped += 1,
            }
        }
        Ok(())
    }
}
