//! Transfers to a reference from outside (a ground station's), planned so that the whole path —
//! not only its goal — stays inside the flight envelope and under its speed limit.
//!
//! A transfer starts from the reference being flown at the cycle it is taken (η_d and three
//! derivatives, so that nothing the exact laws differentiate jumps) and comes to rest at the
//! goal. From a start at rest one septic segment goes straight there (a straight line inside
//! the box, which is convex). From a moving start the septic inherits the start's momentum, and
//! a long one carries it far (the last round's defect: a transfer taken at 4 m/s swung 5.6 m out
//! of the box). So [`plan`] tries, gentlest first:
//! 1. the **direct** segment, only where the start is no faster than the speed asked;
//! 2. **brake, then go**: a septic from the start to rest at the stop point of least snap
//!    (η_b = η + η̇ T/2 + η̈ T²/10 + η⃛ T³/120, see [`stop_point`]), for braking times from gentle
//!    to firm ([`BRAKE_DECELS_M_S2`]), then a rest-to-rest septic along the straight line to the
//!    goal, whose peak speed is exactly (35/16) d / T ≤ the speed asked;
//!
//! and takes the first whose every segment passes [`Segment::check`]: inside the box and under
//! the speed cap at every instant (sampled, with the interpolation error bounded from the
//! segment's own coefficients, so a pass is a proof, not a hope), and under the acceleration
//! cap at the samples. None passes: the reference is refused (`path_outside_envelope`).
//!
//! Fixed size: a [`Transfer`] is two segments in place, so taking a reference allocates
//! nothing.

use crate::trajectory::{Derivatives, ORDERS, falling, septic};
use nalgebra::Vector3;

/// The box a reference's transfer must stay in, and its speed limit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Envelope {
    /// Lower corner, world frame, m.
    pub min_m: [f64; 3],
    /// Upper corner, world frame, m.
    pub max_m: [f64; 3],
    /// Largest transfer speed, m/s (also the speed of a reference that asks for 0).
    pub max_speed_m_s: f64,
}

impl Envelope {
    /// Distance from `p` to the nearest wall, m: negative outside the box.
    pub fn margin(&self, p: &Vector3<f64>) -> f64 {
        (0..3)
            .map(|i| (p[i] - self.min_m[i]).min(self.max_m[i] - p[i]))
            .fold(f64::INFINITY, f64::min)
    }

    /// True when `p` is inside the box (walls included).
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        self.margin(p) >= 0.0
    }
}

/// The shortest segment of a transfer, s.
pub const MIN_TRANSFER_S: f64 = 1.0;

/// Peak over mean speed of a rest-to-rest septic segment: max of σ'(x) = 35/16 at x = ½.
pub const PEAK_TO_MEAN_SPEED: f64 = 35.0 / 16.0;

/// Peak acceleration of a rest-to-rest septic over d/T²: max |σ''(x)| = 84√5/25 at
/// x = ½ ∓ √5/10.
pub const PEAK_ACCEL_COEF: f64 = 84.0 * 2.236_067_977_499_79 / 25.0;

/// The deceleration the direct segment budgets for the speed it starts with, m/s² (about
/// 0.1 g).
pub const TRANSFER_DECEL_M_S2: f64 = 1.0;

/// Peak over mean deceleration of the least-snap stop from a speed v₀ (no acceleration or
/// jerk at the start): its speed falls monotonically from v₀ to 0 in T with a peak
/// deceleration of (15/8) v₀/T.
pub const STOP_PEAK_TO_MEAN_DECEL: f64 = 15.0 / 8.0;

/// The peak decelerations braking is planned for, gentlest first, m/s² (0.1 g to 0.5 g).
pub const BRAKE_DECELS_M_S2: [f64; 5] = [1.0, 2.0, 3.0, 4.0, 5.0];

/// The shortest braking segment, s.
pub const MIN_BRAKE_S: f64 = 0.5;

/// The most acceleration a transfer may ask, m/s² (about 0.5 g, under g·tan 30°), or the
/// start's own where that is more (C³ continuity cannot shed it at once).
pub const MAX_TRANSFER_ACCEL_M_S2: f64 = 5.0;

/// How far above its cap a transfer's speed may rise, as a fraction: a C³ start that is still
/// speeding up (η̇·η̈ > 0) cannot stop speeding up at once (the default circle's entry, at
/// 2 m/s and 1.7 m/s² forward, rises 6.5 % in the firmest stop within the acceleration cap).
pub const SPEED_TOLERANCE: f64 = 0.1;

/// Samples per segment in [`Segment::check`].
pub const CHECK_SAMPLES: usize = 512;

/// One septic segment P(τ) = Σ c_k τ^k, τ = (t − t0)/T ∈ [0, 1].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    /// Start, s.
    pub t0: f64,
    /// Duration T, s.
    pub duration: f64,
    c: [Vector3<f64>; 8],
    end: Vector3<f64>,
}

impl Segment {
    /// The segment from `start` = [η, η̇, η̈, η⃛] at `t0` to rest at `goal` after `duration`.
    pub fn to_rest(t0: f64, duration: f64, start: [Vector3<f64>; 4], goal: Vector3<f64>) -> Self {
        let big_t = duration;
        let [p, v, a, j] = start;
        // c₀..c₃ are the start's Taylor terms in τ
        let head = [
            p,
            v * big_t,
            a * (big_t * big_t / 2.0),
            j * (big_t.powi(3) / 6.0),
        ];
        let z = Vector3::zeros();
        Self {
            t0,
            duration,
            c: septic(head, [goal, z, z, z]),
            end: goal,
        }
    }

    /// When it ends, s.
    pub fn t1(&self) -> f64 {
        self.t0 + self.duration
    }

    /// [η_d, …, η⁽⁵⁾_d] at t; at rest on its end point after it (exactly that point).
    pub fn sample(&self, t: f64) -> Derivatives {
        let mut out = [Vector3::zeros(); ORDERS];
        if t >= self.t1() {
            out[0] = self.end;
            return out;
        }
        let tau = ((t - self.t0) / self.duration).max(0.0);
        for (d, o) in out.iter_mut().enumerate() {
            // d-th derivative of Σ c_k τ^k, scaled by 1/T^d
            let mut acc = Vector3::zeros();
            for (k, ck) in self.c.iter().enumerate().skip(d) {
                acc += ck * (falling(k, d) * tau.powi((k - d) as i32));
            }
            *o = acc / self.duration.powi(d as i32);
        }
        out
    }

    /// Per axis, a bound on |d-th t-derivative| over the whole segment: Σ_k |c_k| k!/(k−d)!
    /// / T^d (τ^m ≤ 1 on [0, 1]).
    fn bound(&self, d: usize) -> Vector3<f64> {
        let mut b = Vector3::zeros();
        for (k, ck) in self.c.iter().enumerate().skip(d) {
            b += ck.abs() * falling(k, d);
        }
        b / self.duration.powi(d as i32)
    }

    /// Whether the whole segment stays inside `env`'s box, never faster than `speed_cap`
    /// and, at the samples, never accelerating more than `accel_cap`: its peak speed, its least
    /// distance to a wall and its peak acceleration if so.
    ///
    /// Exact between the samples: a C² function departs from the chord between two samples h
    /// apart by at most h²/8 · max|f''|, and the chord of two points inside a convex set lies
    /// inside it; so each sampled coordinate must clear the wall by h²/8 times the bound on
    /// the acceleration of that axis ([`Segment::bound`]), and each sampled speed stay under
    /// the cap by h²/8 times the bound on the jerk.
    pub fn check(&self, env: &Envelope, speed_cap: f64, accel_cap: f64) -> Option<Checked> {
        let h = self.duration / CHECK_SAMPLES as f64;
        let slack = h * h / 8.0;
        let dp = self.bound(2) * slack;
        let dv = self.bound(3).norm() * slack;
        let mut out = Checked {
            peak_speed: 0.0,
            margin_m: f64::INFINITY,
            peak_accel: 0.0,
        };
        // the τ-polynomials of position, velocity and acceleration, evaluated by Horner
        let (t1, t2) = (1.0 / self.duration, 1.0 / (self.duration * self.duration));
        let d1: [Vector3<f64>; 7] = std::array::from_fn(|k| self.c[k + 1] * ((k + 1) as f64 * t1));
        let d2: [Vector3<f64>; 6] =
            std::array::from_fn(|k| self.c[k + 2] * (((k + 2) * (k + 1)) as f64 * t2));
        let horner = |c: &[Vector3<f64>], tau: f64| {
            c.iter()
                .rev()
                .fold(Vector3::zeros(), |acc, ck| acc * tau + ck)
        };
        for i in 0..=CHECK_SAMPLES {
            let tau = i as f64 / CHECK_SAMPLES as f64;
            let p = horner(&self.c, tau);
            for k in 0..3 {
                let wall = (p[k] - env.min_m[k]).min(env.max_m[k] - p[k]) - dp[k];
                out.margin_m = out.margin_m.min(wall);
            }
            out.peak_speed = out.peak_speed.max(horner(&d1, tau).norm() + dv);
            out.peak_accel = out.peak_accel.max(horner(&d2, tau).norm());
        }
        (out.margin_m >= 0.0 && out.peak_speed <= speed_cap && out.peak_accel <= accel_cap)
            .then_some(out)
    }
}

/// What [`Segment::check`] found of a segment that passed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Checked {
    /// Its peak speed (a bound), m/s.
    pub peak_speed: f64,
    /// Its least distance to a wall (a bound), m.
    pub margin_m: f64,
    /// Its peak acceleration at the samples, m/s².
    pub peak_accel: f64,
}

impl Checked {
    fn join(self, other: Checked) -> Checked {
        Checked {
            peak_speed: self.peak_speed.max(other.peak_speed),
            margin_m: self.margin_m.min(other.margin_m),
            peak_accel: self.peak_accel.max(other.peak_accel),
        }
    }
}

/// The stop point of least snap for a segment of duration `big_t` from `start`: the end point
/// minimising ∫ ‖P⁗‖² over the septic that brings `start` to rest (the septic is itself the
/// least-snap polynomial, so this is the least-snap stop of all): η + η̇ T/2 + η̈ T²/10 +
/// η⃛ T³/120.
pub fn stop_point(big_t: f64, start: [Vector3<f64>; 4]) -> Vector3<f64> {
    let [p, v, a, j] = start;
    p + v * (big_t / 2.0) + a * (big_t * big_t / 10.0) + j * (big_t.powi(3) / 120.0)
}

/// A planned transfer: one segment (direct) or two (brake, go), at rest on the goal after.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transfer {
    segments: [Segment; 2],
    count: usize,
}

impl Transfer {
    /// The segments, in time order.
    pub fn segments(&self) -> &[Segment] {
        &self.segments[..self.count]
    }

    /// When it starts, s.
    pub fn start(&self) -> f64 {
        self.segments[0].t0
    }

    /// When it comes to rest on the goal, s.
    pub fn arrival(&self) -> f64 {
        self.segments[self.count - 1].t1()
    }

    /// When the braking ends (the start for a direct transfer), s.
    pub fn braked_at(&self) -> f64 {
        if self.count == 2 {
            self.segments[0].t1()
        } else {
            self.start()
        }
    }

    /// [η_d, …, η⁽⁵⁾_d] at t.
    pub fn sample(&self, t: f64) -> Derivatives {
        let s = &self.segments[..self.count];
        match s.iter().find(|g| t < g.t1()) {
            Some(g) => g.sample(t),
            None => s[self.count - 1].sample(t),
        }
    }
}

/// A transfer that passed, with what its check found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plan {
    /// The path.
    pub transfer: Transfer,
    /// Its peak speed, least wall distance and peak acceleration.
    pub checked: Checked,
    /// The speed cap it was checked against from its start to the end of braking, m/s (the
    /// asked speed's for a direct transfer and for the segment after braking).
    pub speed_cap: f64,
}

/// Why no transfer was planned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoTransfer {
    /// Every candidate leaves the box, or breaks the speed or acceleration cap (or the start
    /// is outside the box already).
    PathOutsideEnvelope,
}

/// The transfer from `start` = [η_d, η̇_d, η̈_d, η⃛_d] at `t0` to rest at `goal`, inside `env`
/// throughout (see the module docs), or why not. Its speed never passes `speed` (m/s, > 0)
/// on a direct transfer or once braked; while braking, never the envelope's limit, or the
/// start's speed where that is more (each with [`SPEED_TOLERANCE`]).
pub fn plan(
    t0: f64,
    start: [Vector3<f64>; 4],
    goal: Vector3<f64>,
    speed: f64,
    env: &Envelope,
) -> Result<Plan, NoTransfer> {
    let (v0, a0) = (start[1].norm(), start[2].norm());
    let accel_cap = MAX_TRANSFER_ACCEL_M_S2.max(a0 * (1.0 + SPEED_TOLERANCE));
    let cap = |v: f64| v * (1.0 + SPEED_TOLERANCE);
    if !(speed > 0.0 && env.contains(&start[0]) && env.contains(&goal)) {
        return Err(NoTransfer::PathOutsideEnvelope);
    }
    // long enough for the speed asked, and for the acceleration cap (on a rest-to-rest
    // septic both are closed forms)
    let rest_to_rest_s = |d: f64| {
        (PEAK_TO_MEAN_SPEED * d / speed)
            .max((PEAK_ACCEL_COEF * d / MAX_TRANSFER_ACCEL_M_S2).sqrt())
            .max(MIN_TRANSFER_S)
    };
    let rest_to_goal = |t: f64, from: Vector3<f64>| {
        let z = Vector3::zeros();
        let big_t = rest_to_rest_s((goal - from).norm());
        Segment::to_rest(t, big_t, [from, z, z, z], goal)
    };
    // 1. direct, from a start no faster than asked
    if v0 <= speed {
        let d = (goal - start[0]).norm();
        let big_t = rest_to_rest_s(d) + v0 / TRANSFER_DECEL_M_S2;
        let seg = Segment::to_rest(t0, big_t, start, goal);
        if let Some(checked) = seg.check(env, cap(speed), accel_cap) {
            return Ok(Plan {
                transfer: Transfer {
                    segments: [seg, seg],
                    count: 1,
                },
                checked,
                speed_cap: cap(speed),
            });
        }
    }
    // 2. brake to rest, then straight to the goal; while braking the speed may not pass the
    // envelope's limit, or the speed it started with where that is more
    let brake_cap = cap(env.max_speed_m_s.max(v0));
    for decel in BRAKE_DECELS_M_S2 {
        let big_t = (STOP_PEAK_TO_MEAN_DECEL * v0 / decel).max(MIN_BRAKE_S);
        let stop = stop_point(big_t, start);
        let brake = Segment::to_rest(t0, big_t, start, stop);
        let Some(b) = brake.check(env, brake_cap, accel_cap) else {
            continue;
        };
        let go = rest_to_goal(brake.t1(), stop);
        let Some(g) = go.check(env, cap(speed), accel_cap) else {
            continue;
        };
        return Ok(Plan {
            transfer: Transfer {
                segments: [brake, go],
                count: 2,
            },
            checked: b.join(g),
            speed_cap: brake_cap,
        });
    }
    Err(NoTransfer::PathOutsideEnvelope)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trajectory::{PhaseRamp, Trajectory};

    /// The docs' envelope.
    fn envelope() -> Envelope {
        Envelope {
            min_m: [-20.0, -20.0, 0.5],
            max_m: [20.0, 20.0, 10.0],
            max_speed_m_s: 2.0,
        }
    }

    /// The default flight's circle (r 5 m, ω 0.8 rad/s: 4 m/s).
    fn circle() -> Trajectory {
        Trajectory::Circle {
            center: Vector3::new(0.0, 0.0, 2.0),
            radius: 5.0,
            omega: 0.8,
            phase: 0.0,
            ramp: PhaseRamp {
                hold: 1.0,
                entry: 6.0,
            },
        }
    }

    fn start_of(tr: &Trajectory, t: f64) -> [Vector3<f64>; 4] {
        let r = tr.sample(t, 0.0).pos;
        [r[0], r[1], r[2], r[3]]
    }

    /// Densely, independently of the check: the least wall distance and the peak speed, and
    /// the largest speed after `after`.
    fn flown(p: &Plan, env: &Envelope, after: f64) -> (f64, f64, f64) {
        let (t0, t1) = (p.transfer.start(), p.transfer.arrival() + 1.0);
        let n = 20_000;
        let (mut margin, mut peak, mut late) = (f64::INFINITY, 0.0f64, 0.0f64);
        for i in 0..=n {
            let t = t0 + (t1 - t0) * i as f64 / n as f64;
            let s = p.transfer.sample(t);
            margin = margin.min(env.margin(&s[0]));
            peak = peak.max(s[1].norm());
            if t >= after {
                late = late.max(s[1].norm());
            }
        }
        (margin, peak, late)
    }

    #[test]
    fn the_issues_reference_taken_on_the_circle_at_4_m_s_stays_inside_and_brakes() {
        // (3, −2, 3) at 1 m/s, taken at t = 7 s on the circle at 4 m/s: the old single septic
        // swung out to y = −25.6 m
        let env = envelope();
        let (t0, goal, speed) = (7.0, Vector3::new(3.0, -2.0, 3.0), 1.0);
        let start = start_of(&circle(), t0);
        let v0 = start[1].norm();
        assert!((v0 - 4.0).abs() < 1e-6, "on the circle at full speed: {v0}");
        let p = plan(t0, start, goal, speed, &env).expect("a transfer fits");
        assert_eq!(p.transfer.segments().len(), 2, "it brakes first");
        let (margin, peak, late) = flown(&p, &env, p.transfer.braked_at());
        assert!(margin >= 0.0, "margin {margin}");
        assert!(
            margin >= p.checked.margin_m - 1e-12,
            "the check's margin is a bound"
        );
        assert!(
            peak <= p.checked.peak_speed + 1e-12,
            "the check's speed is a bound"
        );
        assert!(
            peak <= v0 * (1.0 + SPEED_TOLERANCE),
            "never faster than it started"
        );
        assert!(
            late <= speed * (1.0 + 1e-9),
            "after braking, at most the speed asked"
        );
        let end = p.transfer.sample(p.transfer.arrival() + 0.5);
        assert_eq!(end[0], goal);
        assert_eq!(end[1], Vector3::zeros());
    }

    #[test]
    fn a_transfer_joins_the_flown_reference_at_every_derivative() {
        // both kinds: direct (from a slow start) and braking (from the circle at speed)
        let env = envelope();
        for (t0, speed) in [(1.5, 2.0), (9.0, 1.0)] {
            let start = start_of(&circle(), t0);
            let p = plan(t0, start, Vector3::new(-3.0, 4.0, 5.0), speed, &env).unwrap();
            let s = p.transfer.sample(t0);
            for k in 0..4 {
                assert!(
                    (s[k] - start[k]).norm() < 1e-9 * (1.0 + start[k].norm()),
                    "derivative {k} at t0 = {t0}"
                );
            }
            // C³ where braking meets the go segment: both at rest on the stop point
            if let [b, g] = p.transfer.segments() {
                let (x, y) = (b.sample(b.t1() - 1e-9), g.sample(g.t0));
                assert!((x[0] - y[0]).norm() < 1e-6);
                for k in 1..4 {
                    assert!(x[k].norm() < 1e-4 && y[k].norm() < 1e-12, "derivative {k}");
                }
            }
            // derivatives by central differences
            let h = 1e-5;
            for f in [0.1, 0.37, 0.61, 0.9] {
                let t = t0 + f * (p.transfer.arrival() - t0);
                let (a, b, c) = (
                    p.transfer.sample(t - h),
                    p.transfer.sample(t),
                    p.transfer.sample(t + h),
                );
                for k in 0..4 {
                    let fd = (c[k] - a[k]) / (2.0 * h);
                    assert!(
                        (fd - b[k + 1]).norm() < 1e-4 * (1.0 + b[k + 1].norm()),
                        "d{} at {t}: {fd} vs {}",
                        k + 1,
                        b[k + 1]
                    );
                }
            }
        }
    }

    #[test]
    fn the_least_snap_stop_from_a_speed_decelerates_monotonically_at_15_8_of_the_mean() {
        let v = Vector3::new(3.0, 0.0, 0.0);
        let z = Vector3::zeros();
        let big_t = 2.0;
        let start = [z, v, z, z];
        let s = Segment::to_rest(0.0, big_t, start, stop_point(big_t, start));
        let n = 100_000;
        let (mut last, mut peak_decel) = (f64::INFINITY, 0.0f64);
        for i in 0..=n {
            let x = s.sample(big_t * i as f64 / n as f64);
            assert!(
                x[1].x <= last + 1e-12 && x[1].x >= -1e-12,
                "monotone, never reversing"
            );
            last = x[1].x;
            peak_decel = peak_decel.max(-x[2].x);
        }
        // closed form: peak −P''(τ)/T² over v₀/T
        assert!(
            (peak_decel - STOP_PEAK_TO_MEAN_DECEL * 3.0 / big_t).abs() < 1e-6,
            "peak deceleration {peak_decel}"
        );
        // the stop point is vT/2 ahead
        assert!((s.sample(big_t + 1.0)[0].x - 3.0).abs() < 1e-12);
    }

    #[test]
    fn a_transfer_from_rest_is_the_straight_septic_at_the_asked_speed() {
        let env = envelope();
        let z = Vector3::zeros();
        let from = Vector3::new(0.0, 0.0, 2.0);
        let goal = Vector3::new(6.0, 0.0, 2.0);
        let p = plan(3.0, [from, z, z, z], goal, 2.0, &env).unwrap();
        assert_eq!(p.transfer.segments().len(), 1);
        // closed form: T = (35/16) d / v, peak speed v at the midpoint
        assert!((p.transfer.arrival() - 3.0 - 35.0 / 16.0 * 6.0 / 2.0).abs() < 1e-12);
        let mid = p.transfer.sample(3.0 + 0.5 * (p.transfer.arrival() - 3.0));
        assert!((mid[1].norm() - 2.0).abs() < 1e-9);
    }

    #[test]
    fn near_a_wall_it_brakes_harder_and_refuses_only_when_nothing_fits() {
        // heading for the wall at x = 20 at 4 m/s, 4 m from it: a gentle stop (v T/2 = 7.5 m
        // at a 1 m/s² peak) would cross it, a firm one (3.75 m at 4 m/s²) does not
        let env = envelope();
        let z = Vector3::zeros();
        let start = [
            Vector3::new(16.0, 0.0, 2.0),
            Vector3::new(4.0, 0.0, 0.0),
            z,
            z,
        ];
        let goal = Vector3::new(0.0, 0.0, 2.0);
        let p = plan(0.0, start, goal, 1.0, &env).expect("a firm stop fits");
        let (margin, _, _) = flown(&p, &env, 0.0);
        assert!(margin >= 0.0);
        let brake = p.transfer.segments()[0];
        assert!(brake.duration < STOP_PEAK_TO_MEAN_DECEL * 4.0 / BRAKE_DECELS_M_S2[0]);
        // 0.5 m from the wall at 4 m/s: no stop within 0.5 g fits
        let start = [
            Vector3::new(19.5, 0.0, 2.0),
            Vector3::new(4.0, 0.0, 0.0),
            z,
            z,
        ];
        assert_eq!(
            plan(0.0, start, goal, 1.0, &env),
            Err(NoTransfer::PathOutsideEnvelope)
        );
        // nor from outside the box, nor to a goal outside it
        let outside = [Vector3::new(0.0, 0.0, 0.2), z, z, z];
        assert!(plan(0.0, outside, goal, 1.0, &env).is_err());
        let inside = [goal, z, z, z];
        assert!(plan(0.0, inside, Vector3::new(0.0, 0.0, 11.0), 1.0, &env).is_err());
    }

    #[test]
    fn every_point_of_the_circle_has_a_transfer_that_keeps_inside() {
        // taken anywhere along the default flight, to points all over the box
        let env = envelope();
        let goals = [
            Vector3::new(3.0, -2.0, 3.0),
            Vector3::new(-19.0, 19.0, 9.5),
            Vector3::new(19.0, -19.0, 0.6),
            Vector3::new(0.0, 0.0, 2.0),
        ];
        for i in 0..40 {
            let t0 = 0.5 * i as f64;
            let start = start_of(&circle(), t0);
            for goal in goals {
                for speed in [0.5, 2.0] {
                    let p = plan(t0, start, goal, speed, &env)
                        .unwrap_or_else(|e| panic!("t0 {t0} to {goal:?}: {e:?}"));
                    let (margin, peak, late) = flown(&p, &env, p.transfer.braked_at());
                    assert!(margin >= 0.0, "t0 {t0}: margin {margin}");
                    assert!(peak <= p.speed_cap + 1e-9, "t0 {t0}: peak {peak}");
                    assert!(
                        late <= speed * (1.0 + SPEED_TOLERANCE) + 1e-9,
                        "t0 {t0}: {late}"
                    );
                }
            }
        }
    }
}
