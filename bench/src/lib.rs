//! Benchmarks. `cascade bench` runs the real multi-process pipeline per variant (iceoryx2, the
//! same stages over Unix or UDP sockets, other placements and wait strategies) and the
//! machine's floors (timer, cyclictest, compute only) in one run, from the stages' own
//! timestamps; `lmi-solve-times` measures the gain-design solves of the `gains` crate.
//! Results are percentiles from hdrhistogram, alternatives compared in the same run as ratios.

pub mod floor;
pub mod report;
pub mod run;
pub mod sweep;
pub mod timing;

/// Registers the bundled font for the plots (no system font libraries needed).
pub fn register_fonts() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font(
            "sans-serif",
            plotters::style::FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

use hdrhistogram::Histogram;
use serde::Serialize;

/// The quantiles every figure of the project reports: the bench's rows and JSON, the LMI
/// solve times, a flight's latency and compute time in `summary.json`.
pub const QUANTILES: [(&str, f64); 6] = [
    ("p50", 0.5),
    ("p90", 0.9),
    ("p99", 0.99),
    ("p99.9", 0.999),
    ("p99.99", 0.9999),
    ("max", 1.0),
];

/// Percentiles of a histogram of ns, in µs.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Percentiles {
    /// Values recorded.
    pub count: u64,
    /// µs.
    pub p50: f64,
    /// µs.
    pub p90: f64,
    /// µs.
    pub p99: f64,
    /// µs.
    pub p999: f64,
    /// µs.
    pub p9999: f64,
    /// µs.
    pub max: f64,
}

impl Default for Percentiles {
    /// Of nothing: no count, and every value NaN (null in JSON: not measured).
    fn default() -> Self {
        Self::of_ns([])
    }
}

impl Percentiles {
    /// Of a set of durations, ns (hdrhistogram, 3 significant digits, 1 ns .. 100 s).
    pub fn of_ns(values: impl IntoIterator<Item = u64>) -> Self {
        let mut h = Histogram::<u64>::new_with_bounds(1, 100_000_000_000, 3).expect("valid bounds");
        for v in values {
            h.saturating_record(v);
        }
        Self::of(&h)
    }

    /// From a histogram of ns.
    pub fn of(h: &Histogram<u64>) -> Self {
        let q = |q: f64| {
            if h.is_empty() {
                f64::NAN
            } else if q >= 1.0 {
                h.max() as f64 / 1e3
            } else {
                h.value_at_quantile(q) as f64 / 1e3
            }
        };
        Self {
            count: h.len(),
            p50: q(0.5),
            p90: q(0.9),
            p99: q(0.99),
            p999: q(0.999),
            p9999: q(0.9999),
            max: q(1.0),
        }
    }

    /// The values in the order of [`QUANTILES`], µs.
    pub fn values(&self) -> [f64; 6] {
        [
            self.p50, self.p90, self.p99, self.p999, self.p9999, self.max,
        ]
    }
}

/// A histogram of durations in microseconds (1 µs .. 100 s, 3 significant digits).
pub fn micros_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 100_000_000, 3).expect("valid bounds")
}

/// One table row: name, count, percentiles in ms, and the p50 ratio to `baseline_p50_us`.
pub fn row(name: &str, h: &Histogram<u64>, baseline_p50_us: f64) -> String {
    let mut s = format!("{name:<44} {:>6}", h.len());
    for (_, q) in QUANTILES {
        s += &format!(" {:>9.3}", h.value_at_quantile(q) as f64 / 1e3);
    }
    s + &format!(
        " {:>7.1}x",
        h.value_at_quantile(0.5) as f64 / baseline_p50_us
    )
}

/// The table header matching [`row`].
pub fn header() -> String {
    let mut s = format!("{:<44} {:>6}", "problem", "n");
    for (n, _) in QUANTILES {
        s += &format!(" {:>9}", format!("{n} ms"));
    }
    s + "   vs Thm 1"
}
