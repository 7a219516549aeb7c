//! The bench's outputs: the terminal table (percentiles, and ratios to the reference iceoryx2
//! variant of the same run), the JSON with every figure and the machine, and the percentile
//! plot (HdrHistogram style: latency against 1/(1 − q) on log axes).

use crate::run::{Counters, Outcome, RateResult};
use crate::{Percentiles, QUANTILES};
use hdrhistogram::Histogram;
use plotters::prelude::*;
use serde::Serialize;
use std::path::Path;

/// What this machine is, for the JSON (numbers from one machine are read with it).
#[derive(Clone, Debug, Serialize)]
pub struct Machine {
    /// CPU cores.
    pub cores: usize,
    /// CPU model.
    pub cpu: String,
    /// Kernel release.
    pub kernel: String,
    /// Clock source.
    pub clocksource: String,
    /// /proc/loadavg before the run.
    pub load_before: String,
    /// /proc/loadavg after the run.
    pub load_after: String,
    /// Whether SCHED_FIFO was permitted.
    pub fifo_permitted: bool,
    /// Whether this is a virtual machine (cpuinfo's hypervisor flag).
    pub virtualized: bool,
}

fn read(path: &str) -> String {
    std::fs::read_to_string(path)
        .map(|s| s.trim().to_string())
        .unwrap_or_default()
}

impl Machine {
    /// Reads /proc and /sys now (`load_after` is filled by [`Machine::finish`]).
    pub fn describe() -> Self {
        let cpuinfo = read("/proc/cpuinfo");
        Self {
            cores: runtime::process::core_count(),
            cpu: cpuinfo
                .lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .unwrap_or("unknown")
                .trim()
                .to_string(),
            kernel: read("/proc/sys/kernel/osrelease"),
            clocksource: read("/sys/devices/system/clocksource/clocksource0/current_clocksource"),
            load_before: read("/proc/loadavg"),
            load_after: String::new(),
            fifo_permitted: runtime::process::fifo_permitted(),
            virtualized: cpuinfo.contains(" hypervisor"),
        }
    }

    /// Records the load after the run.
    pub fn finish(&mut self) {
        self.load_after = read("/proc/loadavg");
    }
}

#[derive(Serialize)]
struct MetricJson {
    name: String,
    #[serde(flatten)]
    percentiles: Percentiles,
    /// this p50 / the reference's p50 of the same metric (null without one).
    ratio_p50: Option<f64>,
    ratio_p99: Option<f64>,
}

#[derive(Serialize)]
struct OutcomeJson {
    name: String,
    kind: &'static str,
    settings: String,
    metrics: Vec<MetricJson>,
    counters: Option<Counters>,
    error: Option<String>,
}

#[derive(Serialize)]
struct RateJson {
    rate_hz: f64,
    cycles: u64,
    deadline_us: f64,
    outcomes: Vec<OutcomeJson>,
    targets: Vec<Target>,
}

/// One of the targets, evaluated on this run (never asserted: timing is noisy here).
#[derive(Clone, Debug, Serialize)]
pub struct Target {
    /// What is compared.
    pub what: String,
    /// Measured value.
    pub value: f64,
    /// Limit.
    pub limit: f64,
    /// Unit of both.
    pub unit: &'static str,
    /// value ≤ limit (or ≥ for "at least" targets).
    pub met: bool,
}

impl Target {
    pub(crate) fn at_most(what: String, value: f64, limit: f64, unit: &'static str) -> Self {
        Self {
            what,
            value,
            limit,
            unit,
            met: value <= limit,
        }
    }

    pub(crate) fn at_least(what: String, value: f64, limit: f64, unit: &'static str) -> Self {
        Self {
            met: value >= limit,
            ..Self::at_most(what, value, limit, unit)
        }
    }
}

/// The reference (first pipeline outcome) metric of the same name.
fn reference<'a>(r: &'a RateResult, name: &str) -> Option<&'a Histogram<u64>> {
    r.outcomes
        .iter()
        .find(|o| o.kind == "pipeline" && o.error.is_none())?
        .metrics
        .iter()
        .find(|m| m.name == name)
        .map(|m| &m.hist)
}

fn q(h: &Histogram<u64>, x: f64) -> f64 {
    h.value_at_quantile(x) as f64
}

fn ratio(h: &Histogram<u64>, r: Option<&Histogram<u64>>, x: f64) -> Option<f64> {
    let r = r.filter(|r| !r.is_empty() && !h.is_empty())?;
    Some(q(h, x) / q(r, x).max(1.0))
}

fn metric<'a>(o: &'a Outcome, name: &str) -> Option<&'a Histogram<u64>> {
    o.metrics.iter().find(|m| m.name == name).map(|m| &m.hist)
}

/// The targets on one rate's results.
pub fn targets(r: &RateResult) -> Vec<Target> {
    let mut t = Vec::new();
    let Some(reference) = r
        .outcomes
        .iter()
        .find(|o| o.kind == "pipeline" && o.error.is_none())
    else {
        return t;
    };
    let us = |h: &Histogram<u64>, x| q(h, x) / 1e3;
    if let Some(e) = metric(reference, "sensor->actuator") {
        t.push(Target::at_most(
            format!("{} sensor->actuator p50", reference.name),
            us(e, 0.5),
            20.0,
            "us",
        ));
        t.push(Target::at_most(
            format!("{} sensor->actuator p99", reference.name),
            us(e, 0.99),
            100.0,
            "us",
        ));
        for o in r
            .outcomes
            .iter()
            .filter(|o| o.kind == "pipeline" && o.error.is_none() && o.settings.starts_with("ud"))
        {
            if let Some(h) = metric(o, "sensor->actuator") {
                for (name, x) in [("p50", 0.5), ("p99", 0.99)] {
                    let v = q(h, x) / q(e, x).max(1.0);
                    t.push(Target::at_least(
                        format!("{} / {} sensor->actuator {name}", o.name, reference.name),
                        v,
                        1.5,
                        "x (at least)",
                    ));
                }
            }
        }
    }
    let floor = r
        .outcomes
        .iter()
        .find(|o| o.kind == "timer floor" && o.error.is_none());
    if let (Some(w), Some(f)) = (
        metric(reference, "wake-up plant-sim"),
        floor.and_then(|f| metric(f, "wake-up latency")),
    ) {
        let v = q(w, 0.99) / q(f, 0.99).max(1.0);
        t.push(Target::at_most(
            "plant tick wake-up p99 / timer floor p99".into(),
            v,
            1.2,
            "x",
        ));
    }
    if let Some(c) = r
        .outcomes
        .iter()
        .find(|o| o.kind == "compute floor")
        .and_then(|o| metric(o, "control law (outer+inner)"))
    {
        t.push(Target::at_most(
            "control law (outer+inner) p50".into(),
            us(c, 0.5),
            2.0,
            "us",
        ));
    }
    // the lower bound of this machine: three wake-up hops and the stages' compute
    if let (Some(h), Some(c)) = (
        r.outcomes
            .iter()
            .find(|o| o.kind == "hop floor")
            .and_then(|o| metric(o, "one hop (wake-up + switch)")),
        r.outcomes
            .iter()
            .find(|o| o.kind == "compute floor")
            .and_then(|o| metric(o, "compute estimator+outer+inner")),
    ) {
        let bound = 3.0 * us(h, 0.5) + us(c, 0.5);
        t.push(Target::at_most(
            "machine bound for sensor->actuator p50: 3 x hop floor p50 + compute p50".into(),
            bound,
            20.0,
            "us",
        ));
        if let Some(e) = metric(reference, "sensor->actuator") {
            t.push(Target::at_most(
                format!("{} sensor->actuator p50 / machine bound", reference.name),
                us(e, 0.5) / bound.max(1e-3),
                1.5,
                "x",
            ));
        }
        // a hop's own cost: the next stage's wake-up after the sample's publication
        for stage in ["estimator", "outer-loop", "inner-loop"] {
            if let Some(w) = metric(reference, &format!("wake-up {stage}")) {
                t.push(Target::at_most(
                    format!(
                        "{} hop into the {stage} (its wake-up) p50 / hop floor p50",
                        reference.name
                    ),
                    us(w, 0.5) / us(h, 0.5).max(1e-3),
                    1.5,
                    "x",
                ));
            }
        }
    }
    if let (Some(e), Some(f)) = (
        metric(reference, "sensor->actuator"),
        floor.and_then(|f| metric(f, "wake-up latency")),
    ) {
        t.push(Target::at_most(
            format!("{} sensor->actuator p99 / timer floor p99", reference.name),
            q(e, 0.99) / q(f, 0.99).max(1.0),
            1.0,
            "x",
        ));
    }
    if let Some(c) = reference.counters {
        t.push(Target::at_most(
            format!("{} lost samples", reference.name),
            c.lost as f64,
            0.0,
            "samples",
        ));
        let pct = 100.0 * c.overruns as f64 / c.cycles.max(1) as f64;
        t.push(Target::at_most(
            format!("{} deadline overruns at {} Hz", reference.name, r.rate_hz),
            pct,
            0.1,
            "%",
        ));
    }
    t
}

/// The JSON document of a run.
pub fn json(machine: &Machine, command: &str, results: &[RateResult]) -> serde_json::Value {
    let rates: Vec<RateJson> = results
        .iter()
        .map(|r| RateJson {
            rate_hz: r.rate_hz,
            cycles: r.cycles,
            deadline_us: r.deadline_ns as f64 / 1e3,
            targets: targets(r),
            outcomes: r
                .outcomes
                .iter()
                .map(|o| OutcomeJson {
                    name: o.name.clone(),
                    kind: o.kind,
                    settings: o.settings.clone(),
                    counters: o.counters,
                    error: o.error.clone(),
                    metrics: o
                        .metrics
                        .iter()
                        .map(|m| {
                            let rf = reference(r, &m.name);
                            MetricJson {
                                name: m.name.clone(),
                                percentiles: Percentiles::of(&m.hist),
                                ratio_p50: ratio(&m.hist, rf, 0.5),
                                ratio_p99: ratio(&m.hist, rf, 0.99),
                            }
                        })
                        .collect(),
                })
                .collect(),
        })
        .collect();
    serde_json::json!({
        "command": command,
        "machine": machine,
        "units": "microseconds; ratios are this / the reference (first) pipeline variant of the same run and metric",
        "rates": rates,
    })
}

fn fmt_ratio(r: Option<f64>) -> String {
    r.map_or("-".into(), |r| format!("{r:.2}x"))
}

/// The terminal table.
pub fn table(results: &[RateResult], all_metrics: bool) -> String {
    let mut s = String::new();
    for r in results {
        s += &format!(
            "\n== {} Hz, {} cycles per flight, deadline {:.0} us ==\n",
            r.rate_hz,
            r.cycles,
            r.deadline_ns as f64 / 1e3
        );
        s += &format!("{:<26} {:<32} {:>7}", "variant", "metric (us)", "n");
        for (n, _) in QUANTILES {
            s += &format!(" {n:>8}");
        }
        s += &format!(" {:>7} {:>7}\n", "p50 x", "p99 x");
        for o in &r.outcomes {
            if let Some(e) = &o.error {
                s += &format!("{:<26} failed: {e}\n", o.name);
                continue;
            }
            for (i, m) in o.metrics.iter().enumerate() {
                let headline = i == 0
                    || m.name.starts_with("wake-up plant")
                    || m.name.starts_with("control law")
                    || m.name.starts_with("estimator step")
                    || m.name == "compute estimator"
                    || m.name == "period jitter";
                if !(all_metrics || headline) {
                    continue;
                }
                let p = Percentiles::of(&m.hist);
                let rf = reference(r, &m.name);
                s += &format!(
                    "{:<26} {:<32} {:>7}",
                    if i == 0 { o.name.as_str() } else { "" },
                    m.name,
                    p.count
                );
                for v in p.values() {
                    s += &format!(" {v:>8.1}");
                }
                s += &format!(
                    " {:>7} {:>7}\n",
                    fmt_ratio(ratio(&m.hist, rf, 0.5)),
                    fmt_ratio(ratio(&m.hist, rf, 0.99))
                );
            }
            if let Some(c) = o.counters {
                s += &format!(
                    "{:<26} cycles {} logged {} lost {} overruns {} late commands {}  [{}]\n",
                    "", c.cycles, c.cycles_logged, c.lost, c.overruns, c.late_commands, o.settings
                );
            }
        }
        let t = targets(r);
        if !t.is_empty() {
            s += "targets (measured here, not asserted):\n";
            for t in t {
                s += &format!(
                    "  [{}] {}: {:.3} {} (limit {})\n",
                    if t.met { "met" } else { "MISSED" },
                    t.what,
                    t.value,
                    t.unit,
                    t.limit
                );
            }
        }
    }
    s
}

const COLORS: [RGBColor; 8] = [
    RGBColor(0, 90, 200),
    RGBColor(220, 60, 30),
    RGBColor(0, 150, 70),
    RGBColor(140, 70, 170),
    RGBColor(230, 150, 0),
    RGBColor(90, 90, 90),
    RGBColor(0, 170, 190),
    RGBColor(170, 0, 90),
];

/// Percentile curves of one rate: each pipeline's sensor→actuator latency, the timer floor
/// and cyclictest wake-up latency, the compute floor; x = 1/(1 − q) (log), y = µs (log).
pub fn plot(r: &RateResult, path: &Path) -> Result<(), String> {
    crate::register_fonts();
    let mut curves: Vec<Curve> = Vec::new();
    for o in r.outcomes.iter().filter(|o| o.error.is_none()) {
        let Some(m) = o.metrics.first() else { continue };
        if m.hist.is_empty() {
            continue;
        }
        let mut pts = Vec::new();
        let n = m.hist.len() as f64;
        // from p0 to the last quantile the sample count resolves
        let top = (1.0 - 1.0 / n).max(0.5);
        let mut x = 1.0f64;
        while 1.0 - 1.0 / x <= top {
            let qv = 1.0 - 1.0 / x;
            pts.push((x, (m.hist.value_at_quantile(qv) as f64 / 1e3).max(0.01)));
            x *= 1.05;
        }
        pts.push((n, (m.hist.max() as f64 / 1e3).max(0.01)));
        curves.push((format!("{} — {}", o.name, m.name), pts));
    }
    if curves.is_empty() {
        return Err("nothing to plot".into());
    }
    let xmax = curves
        .iter()
        .flat_map(|c| c.1.iter().map(|p| p.0))
        .fold(10.0, f64::max);
    let (ylo, yhi) = curves
        .iter()
        .flat_map(|c| c.1.iter().map(|p| p.1))
        .fold((f64::INFINITY, 0.0f64), |(a, b), y| (a.min(y), b.max(y)));
    let title = format!(
        "latency by percentile, {} Hz, {} cycles",
        r.rate_hz, r.cycles
    );
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    let res = match ext {
        "svg" => draw(
            SVGBackend::new(path, (1000, 650)).into_drawing_area(),
            &title,
            &curves,
            xmax,
            (ylo, yhi),
        ),
        "png" => draw(
            BitMapBackend::new(path, (1000, 650)).into_drawing_area(),
            &title,
            &curves,
            xmax,
            (ylo, yhi),
        ),
        other => {
            return Err(format!(
                "{}: plot format {other:?}; use .png or .svg",
                path.display()
            ));
        }
    };
    res.map_err(|e| format!("{}: {e}", path.display()))
}

type Curve = (String, Vec<(f64, f64)>);

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    curves: &[Curve],
    xmax: f64,
    (ylo, yhi): (f64, f64),
) -> Result<(), Box<dyn std::error::Error>>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(
            (1.0..xmax * 1.2).log_scale(),
            ((ylo * 0.7).max(0.005)..yhi * 1.5).log_scale(),
        )?;
    chart
        .configure_mesh()
        .x_desc("percentile")
        .y_desc("latency, us")
        .x_label_formatter(&|x| {
            let p = 100.0 * (1.0 - 1.0 / x);
            if p < 99.0 {
                format!("{p:.0}%")
            } else {
                format!(
                    "{}%",
                    format!("{p:.3}")
                        .trim_end_matches('0')
                        .trim_end_matches('.')
                )
            }
        })
        .draw()?;
    for (i, (name, pts)) in curves.iter().enumerate() {
        let c = COLORS[i % COLORS.len()];
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
