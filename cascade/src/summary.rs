//! The flight summary: tracking error over a window, convergence times, peak inputs, tilt,
//! rotor limits, flags and the controller's compute time.

use crate::sim::FlightLog;
use config::FlightConfig;
use nalgebra::Vector3;
use protocol::flags;
use serde::Serialize;
use vehicle::kinematics::quaternion;

pub use bench::Percentiles;

/// Rotor usage after `limits_after_s`.
#[derive(Clone, Debug, Serialize)]
pub struct RotorSummary {
    /// Lowest actual rotor speed, rad/s.
    pub min_speed_rad_s: f64,
    /// Highest actual rotor speed, rad/s.
    pub max_speed_rad_s: f64,
    /// Allowed range, rad/s.
    pub limits_rad_s: [f64; 2],
    /// Cycles in which a rotor command was clamped.
    pub saturated_cycles: usize,
}

/// Estimation error over the summary window: estimate − truth.
#[derive(Clone, Debug, Serialize)]
pub struct EstimationSummary {
    /// `truth` or `eskf`.
    pub estimator: &'static str,
    /// RMS of ‖η̂ − η‖, m.
    pub rms_position_m: f64,
    /// RMS per axis (x, y, z), m.
    pub rms_position_axes_m: [f64; 3],
    /// RMS per axis of η̇̂ − η̇, m/s.
    pub rms_velocity_axes_m_s: [f64; 3],
    /// RMS per angle (ψ, θ, φ) of ξ̂ − ξ, rad.
    pub rms_euler_rad: [f64; 3],
    /// RMS per angle of ξ̇̂ − ξ̇, rad/s.
    pub rms_euler_rates_rad_s: [f64; 3],
    /// Max ‖η̂ − η‖, m.
    pub max_position_m: f64,
    /// Mean of e_i²/σ_i² per block (position, velocity, attitude about the body axes), with
    /// σ_i² the estimator's own variance: ≈ 1 for a consistent filter (null without variances).
    pub normalized_error_squared: Option<[f64; 3]>,
    /// Cycles flagged dead reckoning (no position fix within the estimator's timeout).
    pub dead_reckoning_cycles: usize,
    /// Position fixes delivered.
    pub fixes: usize,
}

/// `summary.json`.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Config name.
    pub case: String,
    /// Flight duration, s.
    pub duration_s: f64,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Continuous-time controller evaluation.
    pub continuous: bool,
    /// Window of the error statistics, s.
    pub window_s: [f64; 2],
    /// Cycles logged inside the window; with none, every statistic of the window is NaN (null
    /// in JSON) and the summary says so instead of a number.
    pub cycles_in_window: usize,
    /// RMS of ‖e_η‖ over the window, m.
    pub rms_position_error_m: f64,
    /// RMS per axis over the window, m.
    pub rms_position_error_axes_m: [f64; 3],
    /// Max ‖e_η‖ over the window, m.
    pub max_position_error_m: f64,
    /// ‖e_η‖ at the end, m.
    pub final_position_error_m: f64,
    /// Time from which ‖e_η‖ stays below 1 cm (null: never), s.
    pub settle_1cm_s: Option<f64>,
    /// Time from which ‖e_η‖ stays below 1 mm (null: never), s.
    pub settle_1mm_s: Option<f64>,
    /// Peak thrust u (or u_z), N.
    pub peak_thrust_n: f64,
    /// Peak ‖U‖, N.
    pub peak_force_n: f64,
    /// Peak |τ̃| per axis (ψ, θ, φ), rad/s².
    pub peak_tau_tilde: [f64; 3],
    /// Peak |τ| per axis (ψ, θ, φ), N·m.
    pub peak_tau_nm: [f64; 3],
    /// Largest tilt of the body z axis from vertical, degrees.
    pub max_tilt_deg: f64,
    /// Cycles flagged singular / negative thrust / invalid input / tilt saturated / thrust
    /// saturated (the outer loop's setpoints).
    pub flagged_cycles: [usize; 5],
    /// First time the plant state was not finite (null: never), s.
    pub diverged_at_s: Option<f64>,
    /// Rotors (rigid-body plant only).
    pub rotors: Option<RotorSummary>,
    /// Compute time of estimator + outer + inner loop per cycle, µs (this machine, this run);
    /// in a pipeline flight, the sensor→actuator latency.
    pub compute_us: Percentiles,
    /// What `compute_us` measures.
    pub timing: &'static str,
    /// Estimation error.
    pub estimation: EstimationSummary,
    /// The actuator side's failsafe, if it engaged.
    pub failsafe: Option<FailsafeSummary>,
}

/// When the plant flew its failsafe (samples flagged [`flags::FAILSAFE`]).
#[derive(Clone, Debug, Serialize)]
pub struct FailsafeSummary {
    /// First flagged sample, s.
    pub engaged_at_s: f64,
    /// Cycles flown on the failsafe.
    pub cycles: usize,
    /// Altitude at engagement, m.
    pub altitude_at_engagement_m: f64,
    /// Lowest altitude over the configured hold after engagement, m.
    pub min_altitude_during_hold_m: f64,
    /// Altitude at the end, m.
    pub final_altitude_m: f64,
}

/// The failsafe part of the summary, from every logged cycle (complete or not).
pub fn failsafe_summary(cfg: &FlightConfig, log: &FlightLog) -> Option<FailsafeSummary> {
    let r = &log.records;
    let on: Vec<&crate::sim::Record> = r
        .iter()
        .filter(|x| x.plant.header.flags & flags::FAILSAFE != 0)
        .collect();
    let first = on.first()?;
    let t0 = first.plant.header.t;
    let hold_end = t0 + cfg.failsafe.hold_s;
    Some(FailsafeSummary {
        engaged_at_s: t0,
        cycles: on.len(),
        altitude_at_engagement_m: first.plant.position[2],
        min_altitude_during_hold_m: on
            .iter()
            .filter(|x| x.plant.header.t <= hold_end)
            .map(|x| x.plant.position[2])
            .fold(f64::INFINITY, f64::min),
        final_altitude_m: on.last().map_or(f64::NAN, |x| x.plant.position[2]),
    })
}

fn wrap_pi(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// Estimation error of `log` over the window `win` (indices).
pub fn estimation(cfg: &FlightConfig, log: &FlightLog, win: &[usize]) -> EstimationSummary {
    let r = &log.records;
    // an empty window gives NaN (0/0): no statistic, not a zero
    let n = win.len() as f64;
    let rms3 = |f: &dyn Fn(usize) -> [f64; 3]| {
        let mut acc = [0.0; 3];
        for &i in win {
            let v = f(i);
            for a in 0..3 {
                acc[a] += v[a] * v[a];
            }
        }
        acc.map(|s| (s / n).sqrt())
    };
    let sub = |a: &[f64; 3], b: &[f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let pos = |i: usize| sub(&r[i].estimate.position, &r[i].plant.position);
    let pos_n: Vec<f64> = win.iter().map(|&i| Vector3::from(pos(i)).norm()).collect();
    let att = |i: usize| -> Vector3<f64> {
        (quaternion(&r[i].estimate.quaternion).inverse() * quaternion(&r[i].plant.quaternion))
            .scaled_axis()
    };
    let eskf = cfg.estimator.kind == config::EstimatorKind::Eskf;
    let nees = (eskf && !win.is_empty()).then(|| {
        let mut acc = [0.0; 3];
        for &i in win {
            let (e, var) = (&r[i].estimate, &r[i].estimate.variance);
            let errs = [
                Vector3::from(pos(i)),
                Vector3::from(sub(&e.velocity, &r[i].plant.velocity)),
                att(i),
            ];
            for (b, err) in errs.iter().enumerate() {
                for a in 0..3 {
                    acc[b] += err[a] * err[a] / var[3 * b + a].max(f64::MIN_POSITIVE) / 3.0;
                }
            }
        }
        acc.map(|s| s / n)
    });
    EstimationSummary {
        estimator: if eskf { "eskf" } else { "truth" },
        rms_position_m: (pos_n.iter().map(|v| v * v).sum::<f64>() / n).sqrt(),
        rms_position_axes_m: rms3(&pos),
        rms_velocity_axes_m_s: rms3(&|i| sub(&r[i].estimate.velocity, &r[i].plant.velocity)),
        rms_euler_rad: rms3(&|i| sub(&r[i].estimate.euler, &r[i].plant.euler).map(wrap_pi)),
        rms_euler_rates_rad_s: rms3(&|i| sub(&r[i].estimate.euler_rates, &r[i].plant.euler_rates)),
        max_position_m: pos_n.iter().copied().fold(0.0, f64::max),
        normalized_error_squared: nees,
        dead_reckoning_cycles: r
            .iter()
            .filter(|x| x.estimate.header.flags & flags::DEAD_RECKONING != 0)
            .count(),
        fixes: r
            .iter()
            .filter(|x| x.sensors.has(protocol::sensor::POSITION))
            .count(),
    }
}

/// Time from which `err` stays below `bound` (None when the last sample is not below it).
fn settle(t: &[f64], err: &[f64], bound: f64) -> Option<f64> {
    match err.iter().rposition(|e| e.is_nan() || *e >= bound) {
        None => t.first().copied(),
        Some(i) if i + 1 < t.len() => Some(t[i + 1]),
        Some(_) => None,
    }
}

/// Summarises `log` of the flight `cfg` named `case`.
pub fn summarize(case: &str, cfg: &FlightConfig, log: &FlightLog) -> Summary {
    let r = &log.records;
    let t: Vec<f64> = r.iter().map(|x| x.plant.header.t).collect();
    // from the plant's truth, not the stage's (sanitised) error field: a diverged flight must
    // show as diverged
    let e: Vec<Vector3<f64>> = r
        .iter()
        .map(|x| Vector3::from(x.setpoint.position_d) - Vector3::from(x.plant.position))
        .collect();
    let en: Vec<f64> = e.iter().map(|v| v.norm()).collect();
    let diverged_at_s = en.iter().position(|v| !v.is_finite()).map(|i| t[i]);
    let [w0, w1] = cfg.summary.window_s;
    let in_win: Vec<usize> = (0..r.len())
        .filter(|&i| t[i] >= w0 - 1e-9 && t[i] <= w1 + 1e-9)
        .collect();
    // no cycle in the window: no statistic of it (0/0), not a zero
    let n = in_win.len() as f64;
    let rms = (in_win.iter().map(|&i| en[i] * en[i]).sum::<f64>() / n).sqrt();
    let rms_axes =
        [0, 1, 2].map(|a| (in_win.iter().map(|&i| e[i][a] * e[i][a]).sum::<f64>() / n).sqrt());
    let max_abs =
        |f: &dyn Fn(usize) -> f64| (0..r.len()).map(f).fold(0.0, |m: f64, v| m.max(v.abs()));
    let count = |f: u32| r.iter().filter(|x| x.command.header.flags & f != 0).count();
    let rotors = (log.rotors > 0)
        .then(|| {
            let rp = cfg.vehicle_params().rotors;
            let after = r
                .iter()
                .filter(|x| x.plant.header.t >= cfg.summary.limits_after_s);
            let (mut lo, mut hi, mut sat) = (f64::INFINITY, 0.0f64, 0);
            for x in after {
                for w in &x.plant.rotor_speeds[..log.rotors] {
                    lo = lo.min(*w);
                    hi = hi.max(*w);
                }
                sat += usize::from(x.command.header.flags & flags::ROTOR_SATURATED != 0);
            }
            (lo <= hi).then_some(RotorSummary {
                min_speed_rad_s: lo,
                max_speed_rad_s: hi,
                limits_rad_s: [rp.speed_min_rad_s, rp.speed_max_rad_s],
                saturated_cycles: sat,
            })
        })
        .flatten();
    Summary {
        case: case.to_string(),
        duration_s: cfg.simulation.duration_s,
        rate_hz: cfg.controller.rate_hz,
        continuous: cfg.controller.continuous,
        window_s: cfg.summary.window_s,
        cycles_in_window: in_win.len(),
        rms_position_error_m: rms,
        rms_position_error_axes_m: rms_axes,
        max_position_error_m: if in_win.is_empty() {
            f64::NAN
        } else {
            in_win.iter().map(|&i| en[i]).fold(0.0, f64::max)
        },
        final_position_error_m: *en.last().unwrap_or(&0.0),
        settle_1cm_s: settle(&t, &en, 0.01),
        settle_1mm_s: settle(&t, &en, 0.001),
        peak_thrust_n: max_abs(&|i| r[i].setpoint.thrust),
        peak_force_n: max_abs(&|i| Vector3::from(r[i].command.force_body).norm()),
        peak_tau_tilde: [0, 1, 2].map(|a| max_abs(&|i| r[i].command.tau_tilde[a])),
        peak_tau_nm: [0, 1, 2].map(|a| max_abs(&|i| r[i].command.tau[a])),
        max_tilt_deg: max_abs(&|i| {
            (r[i].plant.euler[1].cos() * r[i].plant.euler[2].cos())
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees()
        }),
        flagged_cycles: [
            count(flags::SINGULAR),
            count(flags::NEGATIVE_THRUST),
            count(flags::INVALID_INPUT),
            count(flags::TILT_SATURATED),
            count(flags::THRUST_SATURATED),
        ],
        diverged_at_s,
        rotors,
        compute_us: Percentiles::of_ns(r.iter().map(|x| x.compute_ns)),
        timing: "controller compute per cycle (in-process)",
        estimation: estimation(cfg, log, &in_win),
        failsafe: failsafe_summary(cfg, log),
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let opt = |v: Option<f64>| v.map_or("never".to_string(), |t| format!("{t:.3} s"));
        writeln!(
            f,
            "case {}: {:.1} s at {} Hz{}",
            self.case,
            self.duration_s,
            self.rate_hz,
            if self.continuous { " (continuous)" } else { "" }
        )?;
        if self.cycles_in_window == 0 {
            writeln!(
                f,
                "  tracking error over [{}, {}] s: no cycle was logged in that window (final {:.3e} m)",
                self.window_s[0], self.window_s[1], self.final_position_error_m
            )?;
        } else {
            writeln!(
                f,
                "  tracking error over [{}, {}] s: RMS {:.3e} m (x {:.2e}, y {:.2e}, z {:.2e}), max {:.3e} m, final {:.3e} m",
                self.window_s[0],
                self.window_s[1],
                self.rms_position_error_m,
                self.rms_position_error_axes_m[0],
                self.rms_position_error_axes_m[1],
                self.rms_position_error_axes_m[2],
                self.max_position_error_m,
                self.final_position_error_m
            )?;
        }
        writeln!(
            f,
            "  stays below 1 cm from {}, below 1 mm from {}",
            opt(self.settle_1cm_s),
            opt(self.settle_1mm_s)
        )?;
        writeln!(
            f,
            "  peak thrust {:.2} N, peak |U| {:.2} N, peak |tau~| ({:.1}, {:.1}, {:.1}) rad/s^2, max tilt {:.1} deg",
            self.peak_thrust_n,
            self.peak_force_n,
            self.peak_tau_tilde[0],
            self.peak_tau_tilde[1],
            self.peak_tau_tilde[2],
            self.max_tilt_deg
        )?;
        if let Some(t) = self.diverged_at_s {
            writeln!(
                f,
                "  DIVERGED: the plant state became non-finite at t = {t:.3} s"
            )?;
        }
        if let Some(r) = &self.rotors {
            writeln!(
                f,
                "  rotors: {:.0}..{:.0} rad/s (limits {:.0}..{:.0}), saturated in {} cycles",
                r.min_speed_rad_s,
                r.max_speed_rad_s,
                r.limits_rad_s[0],
                r.limits_rad_s[1],
                r.saturated_cycles
            )?;
        }
        let e = &self.estimation;
        if e.estimator == "eskf" && self.cycles_in_window == 0 {
            writeln!(f, "  estimation error (eskf): no cycle in the window")?;
        } else if e.estimator == "eskf" {
            let deg = |v: [f64; 3]| v.map(f64::to_degrees);
            let [a, b, c] = e.rms_position_axes_m.map(|v| v * 1e3);
            let [va, vb, vc] = e.rms_velocity_axes_m_s.map(|v| v * 1e3);
            let [pa, pb, pc] = deg(e.rms_euler_rad);
            let [ra, rb, rc] = deg(e.rms_euler_rates_rad_s);
            writeln!(
                f,
                "  estimation error (eskf) RMS: position {:.2} mm (x {a:.2}, y {b:.2}, z {c:.2}), velocity ({va:.1}, {vb:.1}, {vc:.1}) mm/s",
                e.rms_position_m * 1e3
            )?;
            writeln!(
                f,
                "    euler (psi, theta, phi) ({pa:.3}, {pb:.3}, {pc:.3}) deg, euler rates ({ra:.2}, {rb:.2}, {rc:.2}) deg/s; {} fixes, {} cycles dead reckoning",
                e.fixes, e.dead_reckoning_cycles
            )?;
            if let Some([np, nv, na]) = e.normalized_error_squared {
                writeln!(
                    f,
                    "    normalised error squared per axis (1 = consistent): position {np:.2}, velocity {nv:.2}, attitude {na:.2}"
                )?;
            }
        } else {
            writeln!(f, "  estimator: ground truth")?;
        }
        if let Some(fs) = &self.failsafe {
            writeln!(
                f,
                "  FAILSAFE from t = {:.3} s ({} cycles): altitude {:.3} m at engagement, min {:.3} m during the hold, {:.3} m at the end",
                fs.engaged_at_s,
                fs.cycles,
                fs.altitude_at_engagement_m,
                fs.min_altitude_during_hold_m,
                fs.final_altitude_m
            )?;
        }
        let [s, n, i, tilt, thrust] = self.flagged_cycles;
        if s + n + i + tilt + thrust > 0 {
            writeln!(
                f,
                "  flagged cycles: singular {s}, negative thrust {n}, invalid input {i}, tilt saturated {tilt}, thrust saturated {thrust}"
            )?;
        }
        write!(
            f,
            "  {}: p50 {:.1} us, p99 {:.1} us, p99.9 {:.1} us, max {:.1} us",
            self.timing,
            self.compute_us.p50,
            self.compute_us.p99,
            self.compute_us.p999,
            self.compute_us.max
        )
    }
}
