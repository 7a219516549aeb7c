//! Reference trajectories η_d(t) with derivatives up to the 5th (the outer loop needs η̈_d for
//! (34), η⃛_d, η⁗_d for the exact ξ̇_d, ξ̈_d of the inner loop (21), and η⁽⁵⁾_d for the ξ⃛_d of
//! the motor-level law), and a yaw reference.

use nalgebra::{Matrix4, Vector3, Vector4};

/// How many of η_d's derivatives a reference carries, the value included: η_d … η⁽⁵⁾_d.
pub const ORDERS: usize = 6;

/// η_d and its derivatives, [η_d, η̇_d, η̈_d, η⃛_d, η⁗_d, η⁽⁵⁾_d].
pub type Derivatives = [Vector3<f64>; ORDERS];

/// One sample of the reference: η_d and its derivatives, and ψ_d with three derivatives.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Reference {
    /// [η_d, η̇_d, η̈_d, η⃛_d, η⁗_d, η⁽⁵⁾_d].
    pub pos: Derivatives,
    /// [ψ_d, ψ̇_d, ψ̈_d, ψ⃛_d].
    pub yaw: [f64; 4],
    /// A term a added to every law's v = η̈_d + K_p e + K_v ė, with ȧ and ä for the exact
    /// ξ̇_d, ξ̈_d: the position loop's integral action a = K_i ∫e (zero without one). Its third
    /// derivative is taken as zero in ξ⃛_d (K_i ë: the integral is the slow loop).
    pub feedback: [Vector3<f64>; 3],
    /// What the vehicle accelerates beyond the law's model, m/s², and its rate, m/s³: the
    /// laws add them to the model's η̈ and η⃛ where they need ë and e⃛ for ξ̇_d, ξ̈_d (an
    /// observer's estimate d̂ and δ; zero without one). A model that misses a steady force
    /// otherwise feeds the inner loop a ξ̇_d that never settles, and one that misses a
    /// turning force an attitude that lags it. Its second derivative is taken as zero in ξ⃛_d.
    pub accel_error: [Vector3<f64>; 2],
}

/// sin(ω t) and cos(ω t) terms of a sum of sinusoids: `sin · sin(ω t) + cos · cos(ω t)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Harmonic {
    /// Amplitude of sin(ω t).
    pub sin: f64,
    /// Amplitude of cos(ω t).
    pub cos: f64,
    /// ω, rad/s.
    pub omega: f64,
}

/// A reference trajectory.
// A transfer is two septic segments held in place (~450 bytes), the other variants less than
// 100: boxing it would allocate in the cycle that takes a reference, which the hot loop must
// not; one trajectory per outer loop, so the size costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum Trajectory {
    /// Hold a point.
    Hover {
        /// Position, m.
        position: Vector3<f64>,
    },
    /// Per axis: offset plus a sum of harmonics (the paper's references).
    Sinusoids {
        /// Constant part per axis, m.
        offset: Vector3<f64>,
        /// Harmonics per axis.
        terms: [Vec<Harmonic>; 3],
    },
    /// Horizontal circle c + r (cos(s + φ₀), sin(s + φ₀), 0), with the phase s(t) entered
    /// smoothly: after `hold` seconds at rest, ṡ ramps from 0 to ω over `entry` seconds along a
    /// C³ septic smoothstep, so η_d stays four times differentiable.
    Circle {
        /// Centre, m.
        center: Vector3<f64>,
        /// Radius, m.
        radius: f64,
        /// Final angular rate ω, rad/s (sign sets the direction).
        omega: f64,
        /// Initial phase φ₀, rad.
        phase: f64,
        /// Phase ramp.
        ramp: PhaseRamp,
    },
    /// Figure-eight (lemniscate of Gerono) c + a (sin s, ½ sin 2s, 0), phase as for the circle.
    Lemniscate {
        /// Centre (and start point), m.
        center: Vector3<f64>,
        /// Half-width a, m.
        size: f64,
        /// Final angular rate ω, rad/s.
        omega: f64,
        /// Phase ramp.
        ramp: PhaseRamp,
    },
    /// Septic (C³) polynomial segments through waypoints, rest at both ends; interior
    /// velocities by Catmull–Rom, accelerations and jerks zero at the waypoints.
    Waypoints(PolySegments),
    /// A ground station's reference taken in flight: from the reference flown then to rest at
    /// its goal, inside the envelope ([`crate::transfer::plan`]).
    Transfer(crate::transfer::Transfer),
}

/// Phase s(t): zero for `hold` seconds, then a C³ ramp of ṡ from 0 to ω over `entry` seconds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhaseRamp {
    /// Rest before the ramp, s.
    pub hold: f64,
    /// Ramp duration, s (0 = jump straight to ω).
    pub entry: f64,
}

impl PhaseRamp {
    /// [s, ṡ, s̈, s⃛, s⁗, s⁽⁵⁾] at time t for final rate ω.
    pub fn phase(&self, omega: f64, t: f64) -> [f64; ORDERS] {
        let t = t - self.hold;
        if t <= 0.0 {
            return [0.0; ORDERS];
        }
        let big_t = self.entry;
        if t >= big_t {
            return [
                omega * (0.5 * big_t + (t - big_t)),
                omega,
                0.0,
                0.0,
                0.0,
                0.0,
            ];
        }
        let x = t / big_t;
        let (x2, x3) = (x * x, x * x * x);
        let x4 = x2 * x2;
        // σ(x) = 35x⁴ − 84x⁵ + 70x⁶ − 20x⁷: σ(0)=0, σ(1)=1, σ', σ'', σ''' vanish at both ends.
        let s = omega * big_t * x4 * x * (7.0 - 14.0 * x + 10.0 * x2 - 2.5 * x3);
        let s1 = omega * x4 * (35.0 - 84.0 * x + 70.0 * x2 - 20.0 * x3);
        let s2 = omega / big_t * x3 * (140.0 - 420.0 * x + 420.0 * x2 - 140.0 * x3);
        let s3 = omega / (big_t * big_t) * x2 * (420.0 - 1680.0 * x + 2100.0 * x2 - 840.0 * x3);
        let s4 =
            omega / (big_t * big_t * big_t) * x * (840.0 - 5040.0 * x + 8400.0 * x2 - 4200.0 * x3);
        let s5 = omega / (big_t * big_t * big_t * big_t)
            * (840.0 - 10080.0 * x + 25200.0 * x2 - 16800.0 * x3);
        [s, s1, s2, s3, s4, s5]
    }
}

/// Derivatives 0..5 of f(s(t)) from those of f (at s) and of s (Faà di Bruno).
fn compose(f: [f64; ORDERS], s: [f64; ORDERS]) -> [f64; ORDERS] {
    let [_, s1, s2, s3, s4, s5] = s;
    [
        f[0],
        f[1] * s1,
        f[2] * s1 * s1 + f[1] * s2,
        f[3] * s1 * s1 * s1 + 3.0 * f[2] * s1 * s2 + f[1] * s3,
        f[4] * s1.powi(4)
            + 6.0 * f[3] * s1 * s1 * s2
            + f[2] * (3.0 * s2 * s2 + 4.0 * s1 * s3)
            + f[1] * s4,
        f[5] * s1.powi(5)
            + 10.0 * f[4] * s1.powi(3) * s2
            + f[3] * (15.0 * s1 * s2 * s2 + 10.0 * s1 * s1 * s3)
            + f[2] * (10.0 * s2 * s3 + 5.0 * s1 * s4)
            + f[1] * s5,
    ]
}

/// Derivatives 0..5 of a sin(k s) with respect to s.
fn sin_derivs(a: f64, k: f64, s: f64) -> [f64; ORDERS] {
    let (sn, cs) = (k * s).sin_cos();
    [
        a * sn,
        a * k * cs,
        -a * k * k * sn,
        -a * k.powi(3) * cs,
        a * k.powi(4) * sn,
        a * k.powi(5) * cs,
    ]
}

impl Trajectory {
    /// The reference at time t, ψ_d = `yaw` (constant).
    pub fn sample(&self, t: f64, yaw: f64) -> Reference {
        let mut pos = [Vector3::zeros(); ORDERS];
        match self {
            Trajectory::Hover { position } => pos[0] = *position,
            Trajectory::Sinusoids { offset, terms } => {
                pos[0] = *offset;
                for (axis, harmonics) in terms.iter().enumerate() {
                    for h in harmonics {
                        let (s, c) = (h.omega * t).sin_cos();
                        let mut w = 1.0;
                        // d^k/dt^k of (A sin + B cos)(ωt) cycles through ±(A s + B c), ±(A c − B s)
                        let cycle = [h.sin * s + h.cos * c, h.sin * c - h.cos * s];
                        for (k, p) in pos.iter_mut().enumerate() {
                            let sign = if k % 4 < 2 { 1.0 } else { -1.0 };
                            p[axis] += sign * w * cycle[k % 2];
                            w *= h.omega;
                        }
                    }
                }
            }
            Trajectory::Circle {
                center,
                radius,
                omega,
                phase,
                ramp,
            } => {
                let s = ramp.phase(*omega, t);
                let mut shifted = s;
                shifted[0] += phase;
                let quarter = std::f64::consts::FRAC_PI_2;
                let x = compose(sin_derivs(*radius, 1.0, shifted[0] + quarter), shifted);
                let y = compose(sin_derivs(*radius, 1.0, shifted[0]), shifted);
                for k in 0..ORDERS {
                    pos[k] = Vector3::new(x[k], y[k], 0.0);
                }
                pos[0] += center;
            }
            Trajectory::Lemniscate {
                center,
                size,
                omega,
                ramp,
            } => {
                let s = ramp.phase(*omega, t);
                let x = compose(sin_derivs(*size, 1.0, s[0]), s);
                let y = compose(sin_derivs(0.5 * size, 2.0, s[0]), s);
                for k in 0..ORDERS {
                    pos[k] = Vector3::new(x[k], y[k], 0.0);
                }
                pos[0] += center;
            }
            Trajectory::Waypoints(p) => pos = p.sample(t),
            Trajectory::Transfer(p) => pos = p.sample(t),
        }
        Reference {
            pos,
            yaw: [yaw, 0.0, 0.0, 0.0],
            feedback: [Vector3::zeros(); 3],
            accel_error: [Vector3::zeros(); 2],
        }
    }
}

/// k!/(k − d)! = k (k − 1) … (k − d + 1): the d-th derivative of τ^k is that times τ^(k−d).
pub(crate) fn falling(k: usize, d: usize) -> f64 {
    (0..d).map(|j| (k - j) as f64).product()
}

/// c₀..c₇ of the septic P(τ) = Σ c_k τ^k on τ ∈ [0, 1] whose c₀..c₃ are `head` and whose
/// value and first three τ-derivatives at τ = 1 are `end`: four linear conditions per axis on
/// c₄..c₇.
pub(crate) fn septic(head: [Vector3<f64>; 4], end: [Vector3<f64>; 4]) -> [Vector3<f64>; 8] {
    // row d, column j: the d-th derivative of τ^(4+j) at τ = 1
    let lu = Matrix4::from_fn(|d, j| falling(4 + j, d)).lu();
    let mut c = [Vector3::zeros(); 8];
    c[..4].copy_from_slice(&head);
    for axis in 0..3 {
        // what c₀..c₃ already give at τ = 1, taken from each condition
        let rhs = Vector4::from_fn(|d, _| {
            end[d][axis] - (d..4).map(|k| falling(k, d) * head[k][axis]).sum::<f64>()
        });
        let x = lu.solve(&rhs).expect("constant, invertible system");
        for k in 0..4 {
            c[4 + k][axis] = x[k];
        }
    }
    c
}

/// Septic polynomial segments through timed waypoints.
#[derive(Clone, Debug, PartialEq)]
pub struct PolySegments {
    times: Vec<f64>,
    /// Per segment, coefficients c₀..c₇ of P(τ), τ = (t − t_i)/T_i ∈ [0, 1].
    coeffs: Vec<[Vector3<f64>; 8]>,
    /// The point held after the last segment: exactly the last waypoint (P(1), a sum of eight
    /// coefficients, meets it only to rounding).
    end: Vector3<f64>,
}

impl PolySegments {
    /// Segments through `points` reached at increasing `times` (checked by the config).
    pub fn new(points: &[Vector3<f64>], times: &[f64]) -> Self {
        let n = points.len();
        let vel = |i: usize| {
            if i == 0 || i + 1 == n {
                Vector3::zeros()
            } else {
                (points[i + 1] - points[i - 1]) / (times[i + 1] - times[i - 1])
            }
        };
        let coeffs = (0..n.saturating_sub(1))
            .map(|i| {
                let big_t = times[i + 1] - times[i];
                let z = Vector3::zeros();
                septic(
                    [points[i], vel(i) * big_t, z, z],
                    [points[i + 1], vel(i + 1) * big_t, z, z],
                )
            })
            .collect();
        Self {
            times: times.to_vec(),
            coeffs,
            end: points[n - 1],
        }
    }

    /// [η_d, …, η⁽⁵⁾_d] at t (held at the last point after the end).
    pub fn sample(&self, t: f64) -> Derivatives {
        let mut out = [Vector3::zeros(); ORDERS];
        let last = self.coeffs.len() - 1;
        let i = self.times[1..last + 1]
            .partition_point(|&ti| ti <= t)
            .min(last);
        let big_t = self.times[i + 1] - self.times[i];
        let tau = ((t - self.times[i]) / big_t).clamp(0.0, 1.0);
        let c = &self.coeffs[i];
        if t > self.times[last + 1] {
            out[0] = self.end;
            return out;
        }
        let outside = t < self.times[0];
        for (d, o) in out.iter_mut().enumerate() {
            if outside && d > 0 {
                break;
            }
            // d-th derivative of Σ c_k τ^k, scaled by 1/T^d
            let mut acc = Vector3::zeros();
            for (k, ck) in c.iter().enumerate().skip(d) {
                acc += ck * (falling(k, d) * tau.powi((k - d) as i32));
            }
            *o = acc / big_t.powi(d as i32);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check_derivatives(tr: &Trajectory, times: &[f64]) {
        let h = 1e-5;
        for &t in times {
            let (a, b, c) = (
                tr.sample(t - h, 0.0),
                tr.sample(t, 0.0),
                tr.sample(t + h, 0.0),
            );
            for k in 0..ORDERS - 1 {
                let fd = (c.pos[k] - a.pos[k]) / (2.0 * h);
                let scale = 1.0 + b.pos[k + 1].norm();
                assert!(
                    (fd - b.pos[k + 1]).norm() < 1e-5 * scale,
                    "{tr:?} t={t} k={k}: {fd} vs {}",
                    b.pos[k + 1]
                );
            }
        }
    }

    #[test]
    fn paper_sinusoids_match_closed_form() {
        // Example 1: (1 + cos t, −sin t, 1 + 0.2 sin 2t)
        let tr = Trajectory::Sinusoids {
            offset: Vector3::new(1.0, 0.0, 1.0),
            terms: [
                vec![Harmonic {
                    sin: 0.0,
                    cos: 1.0,
                    omega: 1.0,
                }],
                vec![Harmonic {
                    sin: -1.0,
                    cos: 0.0,
                    omega: 1.0,
                }],
                vec![Harmonic {
                    sin: 0.2,
                    cos: 0.0,
                    omega: 2.0,
                }],
            ],
        };
        for &t in &[0.0, 0.7, 3.1] {
            let r = tr.sample(t, 0.0);
            let expect = [
                Vector3::new(1.0 + t.cos(), -t.sin(), 1.0 + 0.2 * (2.0 * t).sin()),
                Vector3::new(-t.sin(), -t.cos(), 0.4 * (2.0 * t).cos()),
                Vector3::new(-t.cos(), t.sin(), -0.8 * (2.0 * t).sin()),
                Vector3::new(t.sin(), t.cos(), -1.6 * (2.0 * t).cos()),
                Vector3::new(t.cos(), -t.sin(), 3.2 * (2.0 * t).sin()),
                Vector3::new(-t.sin(), -t.cos(), 6.4 * (2.0 * t).cos()),
            ];
            for (k, ex) in expect.iter().enumerate() {
                assert!((r.pos[k] - ex).norm() < 1e-14, "k={k}");
            }
        }
    }

    #[test]
    fn all_kinds_have_consistent_derivatives() {
        let ramp = PhaseRamp {
            hold: 0.5,
            entry: 3.0,
        };
        let trs = [
            Trajectory::Circle {
                center: Vector3::new(0.0, 0.0, 2.0),
                radius: 5.0,
                omega: 0.8,
                phase: 0.3,
                ramp,
            },
            Trajectory::Lemniscate {
                center: Vector3::new(1.0, 0.0, 2.0),
                size: 3.0,
                omega: 0.6,
                ramp,
            },
            Trajectory::Waypoints(PolySegments::new(
                &[
                    Vector3::new(0.0, 0.0, 1.0),
                    Vector3::new(2.0, 1.0, 2.0),
                    Vector3::new(4.0, -1.0, 2.5),
                    Vector3::new(5.0, 0.0, 1.0),
                ],
                &[0.0, 3.0, 5.0, 9.0],
            )),
        ];
        for tr in &trs {
            check_derivatives(tr, &[0.2, 0.9, 1.7, 2.9, 3.4, 4.8, 7.0, 10.0]);
        }
    }

    #[test]
    fn waypoints_are_passed_and_circle_starts_at_rest() {
        let pts = [
            Vector3::new(0.0, 0.0, 1.0),
            Vector3::new(2.0, 1.0, 2.0),
            Vector3::new(4.0, -1.0, 2.5),
        ];
        let tr = Trajectory::Waypoints(PolySegments::new(&pts, &[1.0, 3.0, 5.0]));
        for (p, t) in pts.iter().zip([1.0, 3.0, 5.0]) {
            assert!((tr.sample(t, 0.0).pos[0] - p).norm() < 1e-12);
        }
        assert_eq!(tr.sample(0.0, 0.0).pos[1], Vector3::zeros());
        let circle = Trajectory::Circle {
            center: Vector3::zeros(),
            radius: 5.0,
            omega: 1.0,
            phase: 0.0,
            ramp: PhaseRamp {
                hold: 1.0,
                entry: 4.0,
            },
        };
        let r = circle.sample(0.5, 0.0);
        assert!((r.pos[0] - Vector3::new(5.0, 0.0, 0.0)).norm() < 1e-15);
        assert!(r.pos[1..].iter().all(|d| d.norm() == 0.0));
        // full speed after the ramp: |v| = r ω
        assert!((circle.sample(8.0, 0.0).pos[1].norm() - 5.0).abs() < 1e-12);
    }
}
