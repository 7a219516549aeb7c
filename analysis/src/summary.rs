//! The flight summary: tracking error over a window, convergence times, peak inputs, tilt,
//! rotor limits, flags and the controller's compute time.

use crate::sim::{FlightLog, Record};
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
    /// When the inner loop's guard switched to its fallback law (the first command flagged
    /// `GUARD_ENGAGED`; null: never), s.
    pub guard_engaged_at_s: Option<f64>,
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

/// The failsafe part of the summary, from every logged cycle (complete or not), a cycle at a
/// time.
#[derive(Clone, Debug)]
pub struct FailsafeAccumulator {
    hold_s: f64,
    out: Option<FailsafeSummary>,
}

impl FailsafeAccumulator {
    /// For the flight `cfg`.
    pub fn new(cfg: &FlightConfig) -> Self {
        Self {
            hold_s: cfg.failsafe.hold_s,
            out: None,
        }
    }

    /// Takes the next cycle.
    pub fn push(&mut self, x: &Record) {
        if x.plant.header.flags & flags::FAILSAFE == 0 {
            return;
        }
        let (t, z) = (x.plant.header.t, x.plant.position[2]);
        let f = self.out.get_or_insert(FailsafeSummary {
            engaged_at_s: t,
            cycles: 0,
            altitude_at_engagement_m: z,
            min_altitude_during_hold_m: f64::INFINITY,
            final_altitude_m: z,
        });
        f.cycles += 1;
        if t <= f.engaged_at_s + self.hold_s {
            f.min_altitude_during_hold_m = f.min_altitude_during_hold_m.min(z);
        }
        f.final_altitude_m = z;
    }

    /// The summary, if the failsafe engaged.
    pub fn finish(self) -> Option<FailsafeSummary> {
        self.out
    }
}

/// The failsafe part of the summary, from every logged cycle (complete or not).
pub fn failsafe_summary(cfg: &FlightConfig, log: &FlightLog) -> Option<FailsafeSummary> {
    let mut a = FailsafeAccumulator::new(cfg);
    for r in &log.records {
        a.push(r);
    }
    a.finish()
}

fn wrap_pi(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// Sums of squares per axis.
#[derive(Clone, Copy, Debug, Default)]
struct Sq3([f64; 3]);

impl Sq3 {
    fn add(&mut self, v: [f64; 3]) {
        for (s, x) in self.0.iter_mut().zip(v) {
            *s += x * x;
        }
    }

    fn rms(&self, n: f64) -> [f64; 3] {
        self.0.map(|s| (s / n).sqrt())
    }
}

/// When an error last came below a bound and stayed there ([`Summary::settle_1cm_s`]).
#[derive(Clone, Copy, Debug, Default)]
struct Settle {
    bound: f64,
    first_t: Option<f64>,
    /// A sample at or above the bound (or NaN) was seen.
    bad: bool,
    /// The newest sample was one.
    bad_last: bool,
    /// The time of the sample after the newest bad one.
    after: Option<f64>,
}

impl Settle {
    fn push(&mut self, t: f64, e: f64) {
        self.first_t.get_or_insert(t);
        if e.is_nan() || e >= self.bound {
            (self.bad, self.bad_last, self.after) = (true, true, None);
        } else if self.bad_last {
            (self.bad_last, self.after) = (false, Some(t));
        }
    }

    /// Time from which the error stays below the bound (None when the last sample is not).
    fn finish(&self) -> Option<f64> {
        if self.bad { self.after } else { self.first_t }
    }
}

/// The summary of a flight, a cycle at a time, in cycle order: memory stays flat however
/// long the flight ([`summarize`] folds a whole log through it). The window is
/// `summary.window_s`, or `window` where given.
pub struct Summarizer {
    window: [f64; 2],
    eskf: bool,
    rotors: usize,
    limits_after_s: f64,
    rotor_limits: [f64; 2],
    n: usize,
    sq: f64,
    sq_axes: Sq3,
    max_in_win: f64,
    last_err: Option<f64>,
    settle: [Settle; 2],
    diverged_at_s: Option<f64>,
    guard_at_s: Option<f64>,
    peaks: [f64; 9],
    flagged: [usize; 5],
    rot: (f64, f64, usize),
    compute: hdrhistogram::Histogram<u64>,
    est: Estimation,
}

/// The estimation error's sums over the window, and its counts over every cycle.
#[derive(Clone, Debug, Default)]
struct Estimation {
    pos_sq: f64,
    pos_axes: Sq3,
    vel: Sq3,
    euler: Sq3,
    rates: Sq3,
    pos_max: f64,
    nees: [f64; 3],
    dead_reckoning: usize,
    fixes: usize,
}

/// The flags counted in [`Summary::flagged_cycles`], in its order.
const FLAGGED: [u32; 5] = [
    flags::SINGULAR,
    flags::NEGATIVE_THRUST,
    flags::INVALID_INPUT,
    flags::TILT_SATURATED,
    flags::THRUST_SATURATED,
];

impl Summarizer {
    /// For the flight `cfg` with `rotors` rotors, over `window` (default: the config's).
    pub fn new(cfg: &FlightConfig, rotors: usize, window: Option<[f64; 2]>) -> Self {
        let rp = cfg.vehicle_params().rotors;
        let settle = |bound| Settle {
            bound,
            ..Default::default()
        };
        Self {
            window: window.unwrap_or(cfg.summary.window_s),
            eskf: cfg.estimator.kind == config::EstimatorKind::Eskf,
            rotors,
            limits_after_s: cfg.summary.limits_after_s,
            rotor_limits: [rp.speed_min_rad_s, rp.speed_max_rad_s],
            n: 0,
            sq: 0.0,
            sq_axes: Sq3::default(),
            max_in_win: 0.0,
            last_err: None,
            settle: [settle(0.01), settle(0.001)],
            diverged_at_s: None,
            guard_at_s: None,
            peaks: [0.0; 9],
            flagged: [0; 5],
            rot: (f64::INFINITY, 0.0, 0),
            compute: hdrhistogram::Histogram::new_with_bounds(1, 100_000_000_000, 3)
                .expect("valid bounds"),
            est: Estimation::default(),
        }
    }

    /// Takes the next cycle.
    pub fn push(&mut self, x: &Record) {
        let t = x.plant.header.t;
        // from the plant's truth, not the stage's (sanitised) error field: a diverged flight
        // must show as diverged
        let e = Vector3::from(x.setpoint.position_d) - Vector3::from(x.plant.position);
        let en = e.norm();
        if !en.is_finite() && self.diverged_at_s.is_none() {
            self.diverged_at_s = Some(t);
        }
        if x.command.header.flags & flags::GUARD_ENGAGED != 0 && self.guard_at_s.is_none() {
            self.guard_at_s = Some(t);
        }
        self.last_err = Some(en);
        for s in &mut self.settle {
            s.push(t, en);
        }
        let [w0, w1] = self.window;
        if t >= w0 - 1e-9 && t <= w1 + 1e-9 {
            self.n += 1;
            self.sq += en * en;
            self.sq_axes.add([e[0], e[1], e[2]]);
            self.max_in_win = self.max_in_win.max(en);
            self.estimation_in_window(x);
        }
        let tilt = (x.plant.euler[1].cos() * x.plant.euler[2].cos())
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees();
        let c = &x.command;
        let values = [
            x.setpoint.thrust,
            Vector3::from(c.force_body).norm(),
            c.tau_tilde[0],
            c.tau_tilde[1],
            c.tau_tilde[2],
            c.tau[0],
            c.tau[1],
            c.tau[2],
            tilt,
        ];
        for (p, v) in self.peaks.iter_mut().zip(values) {
            *p = p.max(v.abs());
        }
        for (n, f) in self.flagged.iter_mut().zip(FLAGGED) {
            *n += usize::from(c.header.flags & f != 0);
        }
        if self.rotors > 0 && t >= self.limits_after_s {
            for w in &x.plant.rotor_speeds[..self.rotors] {
                self.rot.0 = self.rot.0.min(*w);
                self.rot.1 = self.rot.1.max(*w);
            }
            self.rot.2 += usize::from(c.header.flags & flags::ROTOR_SATURATED != 0);
        }
        self.compute.saturating_record(x.compute_ns);
        self.est.dead_reckoning +=
            usize::from(x.estimate.header.flags & flags::DEAD_RECKONING != 0);
        self.est.fixes += usize::from(x.sensors.has(protocol::sensor::POSITION));
    }

    fn estimation_in_window(&mut self, x: &Record) {
        let sub = |a: &[f64; 3], b: &[f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
        let e = &x.estimate;
        let pos = sub(&e.position, &x.plant.position);
        let pos_n = Vector3::from(pos).norm();
        let s = &mut self.est;
        s.pos_sq += pos_n * pos_n;
        s.pos_max = s.pos_max.max(pos_n);
        s.pos_axes.add(pos);
        s.vel.add(sub(&e.velocity, &x.plant.velocity));
        s.euler.add(sub(&e.euler, &x.plant.euler).map(wrap_pi));
        s.rates.add(sub(&e.euler_rates, &x.plant.euler_rates));
        if self.eskf {
            let att = (quaternion(&e.quaternion).inverse() * quaternion(&x.plant.quaternion))
                .scaled_axis();
            let errs = [
                Vector3::from(pos),
                Vector3::from(sub(&e.velocity, &x.plant.velocity)),
                att,
            ];
            for (b, err) in errs.iter().enumerate() {
                for a in 0..3 {
                    s.nees[b] +=
                        err[a] * err[a] / e.variance[3 * b + a].max(f64::MIN_POSITIVE) / 3.0;
                }
            }
        }
    }

    /// The summary of the cycles taken, of the flight `cfg` named `case`.
    pub fn finish(self, case: &str, cfg: &FlightConfig) -> Summary {
        // no cycle in the window: no statistic of it (0/0), not a zero
        let n = self.n as f64;
        let e = &self.est;
        let estimation = EstimationSummary {
            estimator: if self.eskf { "eskf" } else { "truth" },
            rms_position_m: (e.pos_sq / n).sqrt(),
            rms_position_axes_m: e.pos_axes.rms(n),
            rms_velocity_axes_m_s: e.vel.rms(n),
            rms_euler_rad: e.euler.rms(n),
            rms_euler_rates_rad_s: e.rates.rms(n),
            max_position_m: e.pos_max,
            normalized_error_squared: (self.eskf && self.n > 0).then(|| e.nees.map(|s| s / n)),
            dead_reckoning_cycles: e.dead_reckoning,
            fixes: e.fixes,
        };
        let p = self.peaks;
        Summary {
            case: case.to_string(),
            duration_s: cfg.simulation.duration_s,
            rate_hz: cfg.controller.rate_hz,
            continuous: cfg.controller.continuous,
            window_s: self.window,
            cycles_in_window: self.n,
            rms_position_error_m: (self.sq / n).sqrt(),
            rms_position_error_axes_m: self.sq_axes.rms(n),
            max_position_error_m: if self.n == 0 {
                f64::NAN
            } else {
                self.max_in_win
            },
            final_position_error_m: self.last_err.unwrap_or(0.0),
            settle_1cm_s: self.settle[0].finish(),
            settle_1mm_s: self.settle[1].finish(),
            peak_thrust_n: p[0],
            peak_force_n: p[1],
            peak_tau_tilde: [p[2], p[3], p[4]],
            peak_tau_nm: [p[5], p[6], p[7]],
            max_tilt_deg: p[8],
            flagged_cycles: self.flagged,
            diverged_at_s: self.diverged_at_s,
            guard_engaged_at_s: self.guard_at_s,
            rotors: (self.rotors > 0 && self.rot.0 <= self.rot.1).then_some(RotorSummary {
                min_speed_rad_s: self.rot.0,
                max_speed_rad_s: self.rot.1,
                limits_rad_s: self.rotor_limits,
                saturated_cycles: self.rot.2,
            }),
            compute_us: Percentiles::of(&self.compute),
            timing: "controller compute per cycle (in-process)",
            estimation,
            failsafe: None,
        }
    }
}

/// Summarises `log` of the flight `cfg` named `case`.
pub fn summarize(case: &str, cfg: &FlightConfig, log: &FlightLog) -> Summary {
    let mut s = Summarizer::new(cfg, log.rotors, None);
    for r in &log.records {
        s.push(r);
    }
    let mut out = s.finish(case, cfg);
    out.failsafe = failsafe_summary(cfg, log);
    out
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
        if let Some(t) = self.guard_engaged_at_s {
            writeln!(
                f,
                "  GUARD: the inner loop switched to its fallback attitude law at t = {t:.3} s"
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
