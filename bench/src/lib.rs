//! Benchmarks. `cascade bench` runs the real multi-process pipeline per variant (iceoryx2, the
//! same stages over Unix or UDP sockets, other placements and wait strategies) and the
//! machine's floors (timer, cyclictest, compute only) in one run, from the stages' own
//! timestamps; `lmi-solve-times` measures the gain-design solves of the `gains` crate.
//! Results are percentiles from hdrhistogram, alternatives compared in the same run as ratios.

pub mod floor;
pub mod report;
pub mod run;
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

/// Percentiles reported by every benchmark.
pub const QUANTILES: [(&str, f64); 5] = [
    ("p50", 0.5),
    ("p90", 0.9),
    ("p99", 0.99),
    ("p99.9", 0.999),
    ("max", 1.0),
];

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
