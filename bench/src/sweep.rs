//! How the cost grows: the real pipeline (`cascade fly` of the user's config) swept over one
//! dimension at a time, iceoryx2, Unix-domain and UDP sockets at every point of the same run,
//! with the machine's floors measured in it too.
//!
//! - **payload**: a camera process sends image-like frames (30 Hz) to a vision process that
//!   waits for each, beside the control stages on their core ([`runtime::transport::frames`]):
//!   the frame's hop (publication → all of it in the reader's hands), what sending and taking
//!   it cost each side, the control cycle around it, the two processes' CPU time, lost frames;
//! - **fan-out**: extra readers of the state channel (`pipeline.fanout`): the control cycle,
//!   the estimator → outer-loop hop (the state's publisher serves every reader first) and the
//!   CPU time of the publisher and the readers;
//! - **vehicles**: N complete pipelines at once, each its own domain, all control stages on
//!   the control core: per vehicle, late commands (a tick whose previous command had not
//!   arrived: the actuators kept a stale one — the deadline that matters), overruns
//!   (sensor→actuator over one period) and latency;
//! - **rate**: the control rate: deadline misses, late commands and latency.

use crate::floor::ns_histogram;
use crate::run::{self, Base, Flown, Outcome, Rate, Variant};
use crate::{Percentiles, register_fonts};
use config::TransportChoice;
use hdrhistogram::Histogram;
use plotters::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// A dimension to sweep.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    /// Frame size of a camera → vision channel, bytes.
    Payload,
    /// Extra readers of the state channel.
    Fanout,
    /// Complete pipelines flying at once.
    Vehicles,
    /// Control rate, Hz.
    Rate,
}

impl Kind {
    /// Its name on the command line and in the JSON.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Payload => "payload",
            Kind::Fanout => "fanout",
            Kind::Vehicles => "vehicles",
            Kind::Rate => "rate",
        }
    }

    fn x_label(self) -> &'static str {
        match self {
            Kind::Payload => "frame bytes",
            Kind::Fanout => "extra state readers",
            Kind::Vehicles => "vehicles",
            Kind::Rate => "control rate, Hz",
        }
    }

    fn headline(self) -> &'static str {
        match self {
            Kind::Payload => "frame hop",
            _ => "sensor->actuator",
        }
    }

    fn log_x(self) -> bool {
        matches!(self, Kind::Payload | Kind::Rate)
    }
}

/// What the sweeps were asked.
#[derive(Clone, Debug)]
pub struct SweepPlan {
    /// The `cascade` executable.
    pub exe: PathBuf,
    /// The flight config every point starts from.
    pub config: PathBuf,
    /// Flight length per point and transport, s.
    pub duration_s: f64,
    /// The sweeps, in order.
    pub kinds: Vec<Kind>,
    /// Frame sizes, bytes.
    pub payloads: Vec<usize>,
    /// Frames per second of the payload sweep's camera.
    pub payload_rate_hz: f64,
    /// Extra readers.
    pub fanouts: Vec<usize>,
    /// Vehicle counts.
    pub vehicles: Vec<usize>,
    /// Control rates, Hz.
    pub rates: Vec<f64>,
    /// Every point's settings but the swept one and the transport.
    pub base: Variant,
    /// Flights' folders.
    pub out: PathBuf,
}

/// One point of a sweep on one transport.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// The swept value.
    pub x: f64,
    /// "iceoryx2", "uds" or "udp".
    pub transport: String,
    /// The headline distribution (µs).
    pub headline: Percentiles,
    /// Further figures, named with their unit.
    pub figures: Vec<(String, f64)>,
    /// Samples (frames in the payload sweep) lost.
    pub lost: u64,
    /// Why it could not run.
    pub error: Option<String>,
}

/// The rows of one sweep.
#[derive(Clone, Debug, Serialize)]
pub struct SweepResult {
    /// Which.
    pub kind: Kind,
    /// The x axis.
    pub x_label: &'static str,
    /// The headline's name.
    pub headline: &'static str,
    /// Point by point, the transports of each point together.
    pub rows: Vec<Row>,
}

const TRANSPORTS: [(&str, TransportChoice); 3] = [
    ("iceoryx2", TransportChoice::Iceoryx2),
    ("uds", TransportChoice::Uds),
    ("udp", TransportChoice::Udp),
];

fn us(h: &Histogram<u64>, q: f64) -> f64 {
    if h.is_empty() {
        f64::NAN
    } else {
        h.value_at_quantile(q) as f64 / 1e3
    }
}

fn cpu_ms_per_s(f: &Flown, stages: &[&str], duration_s: f64) -> f64 {
    let ns: u64 = f
        .cpu_ns
        .iter()
        .filter(|(s, _)| stages.contains(&s.as_str()))
        .map(|(_, n)| n)
        .sum();
    ns as f64 / 1e6 / duration_s
}

const CONTROL: [&str; 4] = ["plant-sim", "estimator", "outer-loop", "inner-loop"];

/// The control cycle's figures of a flight: sensor→actuator histogram, overruns.
fn control(f: &Flown, r: &Rate) -> (Histogram<u64>, u64, Vec<run::Metric>) {
    let (mut metrics, overruns) = run::analyze(&f.rows, r.period_ns, r.deadline_ns);
    let e2e = metrics.remove(0).hist;
    (e2e, overruns, metrics)
}

fn named<'a>(m: &'a [run::Metric], name: &str) -> Option<&'a Histogram<u64>> {
    m.iter().find(|m| m.name == name).map(|m| &m.hist)
}

fn failed(x: f64, transport: &str, e: String) -> Row {
    Row {
        x,
        transport: transport.into(),
        headline: Percentiles::default(),
        figures: Vec::new(),
        lost: 0,
        error: Some(e),
    }
}

/// What a vision process's `frames.csv` says: hop, take and send times, and how many of the
/// frames sent it lost (by sequence) or got torn.
struct Frames {
    hop: Histogram<u64>,
    take: Histogram<u64>,
    send: Histogram<u64>,
    lost: u64,
}

fn frames(dir: &Path) -> Result<Frames, String> {
    let path = dir.join("frames.csv");
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let (mut hop, mut take, mut send) = (ns_histogram(), ns_histogram(), ns_histogram());
    let (mut intact, mut top) = (0u64, None::<u64>);
    for (i, line) in text.lines().enumerate().skip(1) {
        let v: Vec<u64> = line
            .split(',')
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|e| format!("{} line {}: {e}", path.display(), i + 1))?;
        let [seq, _, publish, wake, taken, prev_send, ok] = v[..] else {
            return Err(format!(
                "{} line {}: 7 columns expected",
                path.display(),
                i + 1
            ));
        };
        hop.saturating_record(taken.saturating_sub(publish).max(1));
        take.saturating_record(taken.saturating_sub(wake).max(1));
        if prev_send > 0 {
            send.saturating_record(prev_send);
        }
        intact += ok;
        top = top.max(Some(seq));
    }
    let sent = top.map_or(0, |t| t + 1);
    Ok(Frames {
        hop,
        take,
        send,
        lost: sent.saturating_sub(intact),
    })
}

/// Runs one flight per transport of `v` (changed by `set`) at `r`.
fn each_transport(
    plan: &SweepPlan,
    base: &Base,
    kind: Kind,
    x: f64,
    r: &Rate,
    set: impl Fn(&mut Variant),
    mut row: impl FnMut(&str, &Path, Flown) -> Result<Row, String>,
) -> Vec<Row> {
    TRANSPORTS
        .iter()
        .map(|(name, t)| {
            let mut v = Variant {
                name: (*name).into(),
                transport: *t,
                ..plan.base.clone()
            };
            set(&mut v);
            let dir = plan.out.join(kind.name()).join(format!("{x}")).join(name);
            run::flight(&plan.exe, base, &v, r.rate_hz, r.duration_s, &dir)
                .and_then(|f| row(name, &dir, f))
                .unwrap_or_else(|e| failed(x, name, e))
        })
        .collect()
}

fn payload(plan: &SweepPlan, base: &Base, bytes: usize) -> Vec<Row> {
    let r = Rate::new(base.cfg.controller.rate_hz, plan.duration_s, None);
    each_transport(
        plan,
        base,
        Kind::Payload,
        bytes as f64,
        &r,
        |v| {
            v.payload_bytes = bytes;
            v.payload_rate_hz = plan.payload_rate_hz;
        },
        |name, dir, f| {
            let Frames {
                hop,
                take,
                send,
                lost,
            } = frames(dir)?;
            let (e2e, overruns, _) = control(&f, &r);
            Ok(Row {
                x: bytes as f64,
                transport: name.into(),
                headline: Percentiles::of(&hop),
                figures: vec![
                    ("take p50 us".into(), us(&take, 0.5)),
                    ("send p50 us".into(), us(&send, 0.5)),
                    ("control cycle p50 us".into(), us(&e2e, 0.5)),
                    ("control cycle p99 us".into(), us(&e2e, 0.99)),
                    ("overruns".into(), overruns as f64),
                    (
                        "camera+vision CPU ms/s".into(),
                        cpu_ms_per_s(&f, &["camera", "vision"], r.duration_s),
                    ),
                ],
                lost,
                error: None,
            })
        },
    )
}

fn fanout(plan: &SweepPlan, base: &Base, n: usize) -> Vec<Row> {
    let r = Rate::new(base.cfg.controller.rate_hz, plan.duration_s, None);
    each_transport(
        plan,
        base,
        Kind::Fanout,
        n as f64,
        &r,
        |v| v.fanout = n,
        |name, _, f| {
            let (e2e, overruns, m) = control(&f, &r);
            let hop = named(&m, "hop estimator->outer");
            Ok(Row {
                x: n as f64,
                transport: name.into(),
                headline: Percentiles::of(&e2e),
                figures: vec![
                    (
                        "hop estimator->outer p50 us".into(),
                        hop.map_or(f64::NAN, |h| us(h, 0.5)),
                    ),
                    ("overruns".into(), overruns as f64),
                    (
                        "estimator+readers CPU ms/s".into(),
                        cpu_ms_per_s(&f, &["estimator", "fanout"], r.duration_s),
                    ),
                ],
                lost: f.counters.lost,
                error: None,
            })
        },
    )
}

fn rate(plan: &SweepPlan, base: &Base, hz: f64) -> Vec<Row> {
    let r = Rate::new(hz, plan.duration_s, None);
    each_transport(
        plan,
        base,
        Kind::Rate,
        hz,
        &r,
        |_| {},
        |name, _, f| {
            let (e2e, overruns, _) = control(&f, &r);
            let cycles = f.counters.cycles.max(1) as f64;
            Ok(Row {
                x: hz,
                transport: name.into(),
                headline: Percentiles::of(&e2e),
                figures: vec![
                    ("misses %".into(), 100.0 * overruns as f64 / cycles),
                    (
                        "late commands %".into(),
                        100.0 * f.counters.late_commands as f64 / cycles,
                    ),
                    (
                        "control CPU ms/s".into(),
                        cpu_ms_per_s(&f, &CONTROL, r.duration_s),
                    ),
                ],
                lost: f.counters.lost,
                error: None,
            })
        },
    )
}

/// `n` pipelines at once per transport: every vehicle's flight is one `cascade fly`.
fn vehicles(plan: &SweepPlan, base: &Base, n: usize) -> Vec<Row> {
    let r = Rate::new(base.cfg.controller.rate_hz, plan.duration_s, None);
    TRANSPORTS
        .iter()
        .map(|(name, t)| {
            let v = Variant {
                name: (*name).into(),
                transport: *t,
                ..plan.base.clone()
            };
            let root = plan
                .out
                .join(Kind::Vehicles.name())
                .join(n.to_string())
                .join(name);
            let flights: Vec<Result<Flown, String>> = std::thread::scope(|s| {
                let handles: Vec<_> = (0..n)
                    .map(|i| {
                        let (v, dir) = (&v, root.join(format!("vehicle-{i}")));
                        let r = &r;
                        s.spawn(move || {
                            run::flight(&plan.exe, base, v, r.rate_hz, r.duration_s, &dir)
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| {
                        h.join()
                            .unwrap_or_else(|_| Err("flight thread panicked".into()))
                    })
                    .collect()
            });
            let mut e2e = ns_histogram();
            let (mut worst, mut late, mut lost, mut cpu) = (0.0f64, 0.0f64, 0u64, 0.0);
            for f in &flights {
                let f = match f {
                    Ok(f) => f,
                    Err(e) => return failed(n as f64, name, e.clone()),
                };
                let (h, overruns, _) = control(f, &r);
                let _ = e2e.add(&h);
                let cycles = f.counters.cycles.max(1) as f64;
                worst = worst.max(100.0 * overruns as f64 / cycles);
                late = late.max(100.0 * f.counters.late_commands as f64 / cycles);
                lost += f.counters.lost;
                cpu += cpu_ms_per_s(f, &CONTROL, r.duration_s);
            }
            Row {
                x: n as f64,
                transport: (*name).into(),
                headline: Percentiles::of(&e2e),
                figures: vec![
                    ("worst vehicle late commands %".into(), late),
                    ("worst vehicle overruns %".into(), worst),
                    ("control CPU ms/s per vehicle".into(), cpu / n as f64),
                ],
                lost,
                error: None,
            }
        })
        .collect()
}

/// Runs the sweeps, and the floors once at the config's rate (first, on a quiet core).
pub fn run(plan: &SweepPlan) -> Result<(Vec<Outcome>, Vec<SweepResult>), String> {
    let base = Base::load(&plan.config)?;
    let flights: usize = plan
        .kinds
        .iter()
        .map(|k| match k {
            Kind::Payload => plan.payloads.len(),
            Kind::Fanout => plan.fanouts.len(),
            Kind::Vehicles => plan.vehicles.len(),
            Kind::Rate => plan.rates.len(),
        })
        .sum::<usize>()
        * TRANSPORTS.len();
    let pb = run::bar(3.0 * plan.duration_s + flights as f64 * (plan.duration_s + 3.0));
    let r = Rate::new(base.cfg.controller.rate_hz, plan.duration_s, None);
    let floors = run::floor_outcomes(Some(&plan.base), &base.cfg, &r, &plan.out, &pb);
    let mut out = Vec::new();
    for &kind in &plan.kinds {
        let mut rows = Vec::new();
        let mut point = |label: String, f: &dyn Fn() -> Vec<Row>| {
            let expect = TRANSPORTS.len() as f64 * (plan.duration_s + 3.0);
            rows.extend(run::timed(
                &pb,
                format!("{} {label}", kind.name()),
                expect,
                f,
            ));
        };
        match kind {
            Kind::Payload => plan
                .payloads
                .iter()
                .for_each(|&b| point(format!("{b} B"), &|| payload(plan, &base, b))),
            Kind::Fanout => plan
                .fanouts
                .iter()
                .for_each(|&n| point(format!("{n} readers"), &|| fanout(plan, &base, n))),
            Kind::Vehicles => plan
                .vehicles
                .iter()
                .for_each(|&n| point(format!("{n} vehicles"), &|| vehicles(plan, &base, n))),
            Kind::Rate => plan
                .rates
                .iter()
                .for_each(|&hz| point(format!("{hz} Hz"), &|| rate(plan, &base, hz))),
        }
        out.push(SweepResult {
            kind,
            x_label: kind.x_label(),
            headline: kind.headline(),
            rows,
        });
    }
    pb.finish_and_clear();
    Ok((floors, out))
}

fn rows_of<'a>(s: &'a SweepResult, transport: &'a str) -> impl Iterator<Item = &'a Row> {
    s.rows
        .iter()
        .filter(move |r| r.transport == transport && r.error.is_none())
}

/// Least-squares slope of `y` over `x`.
fn slope(pts: &[(f64, f64)]) -> f64 {
    let n = pts.len() as f64;
    let (mx, my) = pts
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p.0 / n, b + p.1 / n));
    let (num, den) = pts.iter().fold((0.0, 0.0), |(a, b), p| {
        (a + (p.0 - mx) * (p.1 - my), b + (p.0 - mx).powi(2))
    });
    num / den
}

fn figure(r: &Row, name: &str) -> f64 {
    r.figures
        .iter()
        .find(|f| f.0 == name)
        .map_or(f64::NAN, |f| f.1)
}

/// The growth targets on this run (measured, never asserted).
pub fn targets(floors: &[Outcome], sweeps: &[SweepResult]) -> Vec<crate::report::Target> {
    use crate::report::Target;
    let mut t = Vec::new();
    // the plain pipeline of this run (no readers added, one vehicle, the config's rate) against
    // the floors measured in it
    let floor = |kind: &str, metric: &str| {
        floors
            .iter()
            .find(|o| o.kind == kind && o.error.is_none())
            .and_then(|o| o.metrics.iter().find(|m| m.name == metric))
            .map(|m| &m.hist)
    };
    let plain = sweeps.iter().find_map(|s| {
        let x = match s.kind {
            Kind::Fanout => 0.0,
            Kind::Vehicles => 1.0,
            _ => return None,
        };
        s.rows
            .iter()
            .find(|r| r.transport == "iceoryx2" && r.x == x && r.error.is_none())
    });
    if let (Some(p), Some(hop), Some(c), Some(timer)) = (
        plain,
        floor("hop floor", "one hop (wake-up + switch)"),
        floor("compute floor", "compute estimator+outer+inner"),
        floor("timer floor", "wake-up latency"),
    ) {
        let bound = 3.0 * us(hop, 0.5) + us(c, 0.5);
        t.push(Target::at_most(
            format!("iceoryx2 sensor->actuator p50 / machine bound ({bound:.1} us)"),
            p.headline.p50 / bound,
            1.5,
            "x",
        ));
        t.push(Target::at_most(
            format!(
                "iceoryx2 sensor->actuator p99 / timer floor p99 ({:.1} us)",
                us(timer, 0.99)
            ),
            p.headline.p99 / us(timer, 0.99),
            1.0,
            "x",
        ));
    }
    for s in sweeps {
        match s.kind {
            Kind::Payload => {
                let at = |tr: &str, bytes: f64| {
                    rows_of(s, tr)
                        .find(|r| r.x == bytes)
                        .map(|r| r.headline.p50)
                };
                let mib = 1048576.0;
                if let Some(i) = at("iceoryx2", mib) {
                    for tr in ["uds", "udp"] {
                        if let Some(v) = at(tr, mib) {
                            t.push(Target::at_least(
                                format!("1 MiB frame hop p50: {tr} / iceoryx2"),
                                v / i,
                                10.0,
                                "x (at least)",
                            ));
                        }
                    }
                }
                let p50s: Vec<f64> = rows_of(s, "iceoryx2").map(|r| r.headline.p50).collect();
                if p50s.len() > 1 {
                    let (lo, hi) = p50s
                        .iter()
                        .fold((f64::INFINITY, 0.0f64), |(a, b), &v| (a.min(v), b.max(v)));
                    t.push(Target::at_most(
                        "iceoryx2 frame hop p50, largest / smallest over the sizes".into(),
                        hi / lo,
                        2.0,
                        "x",
                    ));
                    for tr in ["uds", "udp"] {
                        let v: Vec<&Row> = rows_of(s, tr).collect();
                        if let (Some(a), Some(b)) = (v.first(), v.last()) {
                            t.push(Target::at_least(
                                format!("{tr} frame hop p50, largest / smallest size (grows)"),
                                b.headline.p50 / a.headline.p50,
                                2.0,
                                "x (at least)",
                            ));
                        }
                    }
                }
            }
            Kind::Fanout => {
                let per = |tr: &str, name: &str| {
                    let pts: Vec<(f64, f64)> =
                        rows_of(s, tr).map(|r| (r.x, figure(r, name))).collect();
                    (pts.len() > 1).then(|| slope(&pts))
                };
                let cpu = "estimator+readers CPU ms/s";
                let hop = "hop estimator->outer p50 us";
                if let (Some(i), Some(ih)) = (per("iceoryx2", cpu), per("iceoryx2", hop)) {
                    for tr in ["uds", "udp"] {
                        if let (Some(v), Some(vh)) = (per(tr, cpu), per(tr, hop)) {
                            t.push(Target::at_most(
                                format!(
                                    "CPU per added reader: iceoryx2 {i:.2} / {tr} {v:.2} ms/s (hop estimator->outer +{ih:.2} / +{vh:.2} us per reader)"
                                ),
                                i / v,
                                1.0,
                                "x",
                            ));
                        }
                    }
                }
            }
            Kind::Vehicles => {
                for (tr, _) in TRANSPORTS {
                    let holds = rows_of(s, tr)
                        .filter(|r| {
                            figure(r, "worst vehicle late commands %") < 0.1
                                && figure(r, "worst vehicle overruns %") < 0.1
                                && r.lost == 0
                        })
                        .map(|r| r.x)
                        .fold(0.0f64, f64::max);
                    t.push(Target::at_least(
                        format!(
                            "{tr}: most vehicles holding the deadline with < 0.1 % late commands and overruns, nothing lost"
                        ),
                        holds,
                        1.0,
                        "vehicles",
                    ));
                }
            }
            Kind::Rate => {
                for r in rows_of(s, "iceoryx2") {
                    t.push(Target::at_most(
                        format!("iceoryx2 deadline misses at {} Hz", r.x),
                        figure(r, "misses %"),
                        0.1,
                        "%",
                    ));
                }
            }
        }
    }
    t
}

/// The sweeps as text tables (markdown), one per sweep.
pub fn table(sweeps: &[SweepResult]) -> String {
    let mut s = String::new();
    for sw in sweeps {
        let extra: Vec<String> = sw
            .rows
            .iter()
            .find(|r| r.error.is_none())
            .map(|r| r.figures.iter().map(|f| f.0.clone()).collect())
            .unwrap_or_default();
        s += &format!("\n{} sweep (µs unless named)\n\n", sw.kind.name());
        s += &format!(
            "| {} | transport | {} p50 | p99 | p99.9 | {} | lost |\n",
            sw.x_label,
            sw.headline,
            extra.join(" | ")
        );
        s += &format!("|{}\n", "---|".repeat(6 + extra.len()));
        for r in &sw.rows {
            if let Some(e) = &r.error {
                s += &format!("| {} | {} | failed: {e} |\n", r.x, r.transport);
                continue;
            }
            let figs: Vec<String> = r.figures.iter().map(|f| fmt(f.1)).collect();
            s += &format!(
                "| {} | {} | {} | {} | {} | {} | {} |\n",
                r.x,
                r.transport,
                fmt(r.headline.p50),
                fmt(r.headline.p99),
                fmt(r.headline.p999),
                figs.join(" | "),
                r.lost
            );
        }
    }
    s
}

fn fmt(v: f64) -> String {
    if v.is_nan() {
        "-".into()
    } else if v.abs() >= 100.0 || v == v.trunc() {
        format!("{v:.0}")
    } else if v.abs() >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// An x tick's label: bytes in B/KiB/MiB, counts and rates as whole numbers.
fn x_text(kind: Kind, x: f64) -> String {
    match kind {
        Kind::Payload if x >= 1048576.0 => format!("{} MiB", fmt(x / 1048576.0)),
        Kind::Payload if x >= 1024.0 => format!("{} KiB", fmt(x / 1024.0)),
        Kind::Payload => format!("{x:.0} B"),
        _ => format!("{x:.0}"),
    }
}

/// One plot of a sweep: the headline's p50 (solid) and p99 (thin) per transport over x.
pub fn plot(sw: &SweepResult, path: &Path) -> Result<(), String> {
    register_fonts();
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    let res = match ext {
        "svg" => draw(SVGBackend::new(path, (900, 560)).into_drawing_area(), sw),
        "png" => draw(BitMapBackend::new(path, (900, 560)).into_drawing_area(), sw),
        other => {
            return Err(format!(
                "{}: plot format {other:?}; use .png or .svg",
                path.display()
            ));
        }
    };
    res.map_err(|e| format!("{}: {e}", path.display()))
}

fn draw<DB: DrawingBackend>(
    area: DrawingArea<DB, plotters::coord::Shift>,
    sw: &SweepResult,
) -> Result<(), Box<dyn std::error::Error>>
where
    DB::ErrorType: 'static,
{
    area.fill(&WHITE)?;
    let ok: Vec<&Row> = sw.rows.iter().filter(|r| r.error.is_none()).collect();
    let (xlo, xhi) = ok.iter().fold((f64::INFINITY, 0.0f64), |(a, b), r| {
        (a.min(r.x), b.max(r.x))
    });
    let (ylo, yhi) = ok.iter().fold((f64::INFINITY, 0.0f64), |(a, b), r| {
        (a.min(r.headline.p50), b.max(r.headline.p99))
    });
    if ok.is_empty() || !(ylo.is_finite() && yhi > 0.0) {
        return Err("nothing to plot".into());
    }
    let y = (ylo.max(0.1) / 1.5)..(yhi * 1.5);
    let title = format!("{} by {} (p50 solid, p99 thin)", sw.headline, sw.x_label);
    let colors = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
    ];
    let mut b = ChartBuilder::on(&area);
    b.caption(title, ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(65);
    macro_rules! series {
        ($chart:ident) => {
            $chart
                .configure_mesh()
                .x_label_formatter(&|x| x_text(sw.kind, *x))
                .x_desc(sw.x_label)
                .y_desc(format!("{}, µs", sw.headline))
                .draw()?;
            for ((name, _), c) in TRANSPORTS.iter().zip(colors) {
                let pts: Vec<&Row> = ok
                    .iter()
                    .copied()
                    .filter(|r| r.transport == *name)
                    .collect();
                $chart
                    .draw_series(LineSeries::new(
                        pts.iter().map(|r| (r.x, r.headline.p50)),
                        c.stroke_width(3),
                    ))?
                    .label(*name)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3))
                    });
                $chart.draw_series(LineSeries::new(
                    pts.iter().map(|r| (r.x, r.headline.p99)),
                    c.stroke_width(1),
                ))?;
                $chart.draw_series(
                    pts.iter()
                        .map(|r| Circle::new((r.x, r.headline.p50), 4, c.filled())),
                )?;
            }
            $chart
                .configure_series_labels()
                .border_style(BLACK)
                .background_style(WHITE.mix(0.8))
                .position(SeriesLabelPosition::UpperLeft)
                .draw()?;
        };
    }
    if sw.kind.log_x() {
        let mut chart = b.build_cartesian_2d((xlo / 1.5..xhi * 1.5).log_scale(), y.log_scale())?;
        series!(chart);
    } else {
        let pad = ((xhi - xlo) * 0.05).max(0.5);
        let mut chart = b.build_cartesian_2d((xlo - pad)..(xhi + pad), y.log_scale())?;
        series!(chart);
    }
    area.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_slope_of_a_line_is_its_gradient() {
        let pts: Vec<(f64, f64)> = (0..5).map(|i| (i as f64, 3.0 + 2.5 * i as f64)).collect();
        assert!((slope(&pts) - 2.5).abs() < 1e-12);
    }

    #[test]
    fn frames_csv_counts_lost_and_torn_frames() {
        let dir = std::env::temp_dir().join(format!("cascade-frames-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // frames 0, 1, 3 taken (2 lost), frame 3 torn: 2 of the 4 sent are lost
        std::fs::write(
            dir.join("frames.csv"),
            "sequence,bytes,publish_ns,wake_ns,taken_ns,prev_send_ns,intact\n\
             0,100,1000,1500,2000,0,1\n1,100,5000,5200,6000,700,1\n3,100,9000,9100,9400,800,0\n",
        )
        .unwrap();
        let Frames {
            hop,
            take,
            send,
            lost,
        } = frames(&dir).unwrap();
        assert_eq!(lost, 2);
        assert_eq!((hop.len(), take.len(), send.len()), (3, 3, 2));
        assert_eq!(hop.max(), 1000);
        assert_eq!(take.min(), 300);
        std::fs::remove_dir_all(&dir).ok();
    }
}
