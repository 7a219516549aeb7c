//! A robustness certificate for the whole cascade, motors and delay included, over a box of
//! the uncertainties: Theorem 1's Lyapunov LMI (23) carried from one closed loop to a polytope
//! of them (Remark 2's decay rate on every vertex with one common X).
//!
//! The loop is one horizontal axis linearised at hover (x and pitch θ; the y–roll axis is the
//! same with its own inertia), the reference at rest, every stage as the code runs it:
//! - the plant: ẍ = μ g θ, θ̈ = b u, with μ = m̂/m (the law's mass over the vehicle's, times the
//!   rotors' thrust constant over the model's) and b = 𝓘̂/𝓘 likewise; u̇ = (y − u)/τ_m, a
//!   first-order motor of lag τ_m behind a delay d, y its first-order Padé approximant
//!   (c − s)/(c + s) e.g. c = 2/d;
//! - the position law (34)–(35) with its exact derivatives along its model, and, when the
//!   controller has them, integral action and the acceleration-error observer (the
//!   extended-state observer ζ̇ = g θ + d̂ + 3L ε, d̂̇ = δ + 3L² ε, δ̇ = L³ ε, ε = ẋ − ζ, with d̂
//!   and δ in the law's derivatives);
//! - the attitude law: the computed torque (21) (u_c = θ̈_d + K_pξ e + K_vξ ė) or the motor
//!   law (u_c = û + τ̂ j, û̇ = j, j = θ⃛_d + its third-order error law), with its attitude
//!   observer; θ⃛_d as the outer loop gives it, on its premise θ̈ = θ̈_d in the model's x⁗ and
//!   with the integral's and the observer's next derivatives left out, as the code does.
//!
//! The closed-loop matrix A is multilinear in (ρ, m̂/m, 𝓘̂/𝓘, 1/τ_m, 1/d) (μ = ρ m̂/m and
//! b = ρ 𝓘̂/𝓘 enter one entry each, 1/τ_m and c = 2/d one row each), so every A of the box
//! lies in the convex hull of its 32 vertices, and one X ≻ 0 with
//! A_i X + X A_iᵀ + 2 α X ≺ 0 at every vertex proves that every plant of the box — every
//! constant combination, not only the corners — converges at least as fast as e^(−α t).
//! What it does not cover, said plainly: the delay enters by its Padé approximant (not a
//! delay-robust certificate in the Razumikhin sense), the 1-kHz sampling only as the half
//! period the zero-order hold adds to the delay, and the nonlinear terms (large angles,
//! saturations, the yaw coupling) not at all. The campaign checks it flown.

use nalgebra::DMatrix;

/// The controller, per axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisLoop {
    /// Gravity, m/s².
    pub g: f64,
    /// K_pη, K_vη of this axis (1/s², 1/s).
    pub kp: f64,
    /// K_vη.
    pub kv: f64,
    /// K_i of the integral action, 1/s³ (0: none).
    pub ki: f64,
    /// K_pξ, K_vξ of the attitude axis.
    pub kp_att: f64,
    /// K_vξ.
    pub kv_att: f64,
    /// The motor law's (τ̂ s, λ 1/s); none: the computed torque (21).
    pub motor: Option<(f64, f64)>,
    /// The acceleration-error observer's bandwidth L, rad/s (0: none).
    pub observer: f64,
    /// The attitude observer's bandwidth, rad/s (0: none; the motor law only).
    pub attitude_observer: f64,
}

/// The box of plants: each parameter between two bounds, independently, as a campaign draws
/// them. The rotor constant scales both the thrust and the torque, so μ = ρ m̂/m and
/// b = ρ 𝓘̂/𝓘 share ρ: A is multilinear in (ρ, m̂/m, 𝓘̂/𝓘, 1/τ_m, 1/d), and the box's image
/// lies in the hull of its 32 corners.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UncertaintyBox {
    /// m/m̂, the vehicle's mass over the law's, min and max.
    pub mass_ratio: [f64; 2],
    /// 𝓘/𝓘̂ (every axis alike).
    pub inertia_ratio: [f64; 2],
    /// ρ = k/k̂, the rotors' thrust and moment constants over the model's.
    pub rotor_constant_ratio: [f64; 2],
    /// The motor lag τ_m, s.
    pub motor_time_constant_s: [f64; 2],
    /// The delay d, s (> 0: the zero-order hold alone adds half a period).
    pub delay_s: [f64; 2],
}

/// One plant of the box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plant {
    /// μ = ρ m̂/m.
    pub mu: f64,
    /// b = ρ 𝓘̂/𝓘.
    pub b: f64,
    /// τ_m, s.
    pub motor_time_constant_s: f64,
    /// d, s.
    pub delay_s: f64,
}

/// The five coordinates A is multilinear in: ρ, m̂/m, 𝓘̂/𝓘, 1/τ_m, 1/d, each as (min, max).
fn coordinates(bx: &UncertaintyBox) -> [[f64; 2]; 5] {
    let inv = |r: [f64; 2]| [1.0 / r[1], 1.0 / r[0]];
    [
        bx.rotor_constant_ratio,
        inv(bx.mass_ratio),
        inv(bx.inertia_ratio),
        inv(bx.motor_time_constant_s),
        inv(bx.delay_s),
    ]
}

fn plant_of(c: [f64; 5]) -> Plant {
    Plant {
        mu: c[0] * c[1],
        b: c[0] * c[2],
        motor_time_constant_s: 1.0 / c[3],
        delay_s: 1.0 / c[4],
    }
}

impl UncertaintyBox {
    /// Its 32 corners.
    pub fn vertices(&self) -> Vec<Plant> {
        let c = coordinates(self);
        (0..32usize)
            .map(|k| plant_of(std::array::from_fn(|i| c[i][(k >> i) & 1])))
            .collect()
    }

    /// The plant at `s` ∈ [0, 1]⁵ across the box, linear in each coordinate.
    pub fn at(&self, s: [f64; 5]) -> Plant {
        let c = coordinates(self);
        plant_of(std::array::from_fn(|i| {
            c[i][0] + (c[i][1] - c[i][0]) * s[i]
        }))
    }

    /// Refuses an empty or non-physical box, naming the field.
    pub fn validate(&self) -> Result<(), String> {
        let fields = [
            ("mass_ratio", self.mass_ratio),
            ("inertia_ratio", self.inertia_ratio),
            ("rotor_constant_ratio", self.rotor_constant_ratio),
            ("motor_time_constant_s", self.motor_time_constant_s),
            ("delay_s", self.delay_s),
        ];
        for (name, [lo, hi]) in fields {
            if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
                return Err(format!(
                    "{name} = [{lo}, {hi}]: allowed finite bounds 0 < min <= max"
                ));
            }
        }
        Ok(())
    }

    /// The two halves along coordinate `k` (0: ρ, 1: m̂/m, 2: 𝓘̂/𝓘, 3: 1/τ_m, 4: 1/d), cut
    /// at the middle of the coordinate A is multilinear in.
    pub fn split(&self, k: usize) -> (UncertaintyBox, UncertaintyBox) {
        let (mut lo, mut hi) = (*self, *self);
        let mid = |r: [f64; 2]| 0.5 * (r[0] + r[1]);
        let inv_mid = |r: [f64; 2]| 2.0 / (1.0 / r[0] + 1.0 / r[1]);
        let (lo_f, hi_f, m) = match k {
            0 => (
                &mut lo.rotor_constant_ratio,
                &mut hi.rotor_constant_ratio,
                mid(self.rotor_constant_ratio),
            ),
            1 => (
                &mut lo.mass_ratio,
                &mut hi.mass_ratio,
                inv_mid(self.mass_ratio),
            ),
            2 => (
                &mut lo.inertia_ratio,
                &mut hi.inertia_ratio,
                inv_mid(self.inertia_ratio),
            ),
            3 => (
                &mut lo.motor_time_constant_s,
                &mut hi.motor_time_constant_s,
                inv_mid(self.motor_time_constant_s),
            ),
            _ => (&mut lo.delay_s, &mut hi.delay_s, inv_mid(self.delay_s)),
        };
        lo_f[1] = m;
        hi_f[0] = m;
        (lo, hi)
    }
}

/// The states of the loop, in order: x, ẋ, θ, θ̇, u, û, the Padé state, ζ, ζ_θ, ∫x, d̂, δ.
const STATES: usize = 12;

impl AxisLoop {
    /// Which of the [`STATES`] this controller has (the others never act on the rest).
    fn active(&self) -> Vec<usize> {
        (0..STATES)
            .filter(|&i| match i {
                5 => self.motor.is_some(),
                7 | 10 | 11 => self.observer > 0.0,
                8 => self.attitude_observer > 0.0 && self.motor.is_some(),
                9 => self.ki > 0.0,
                _ => true,
            })
            .collect()
    }

    /// ṡ for state `s` of plant `p` (linear in `s`).
    fn derivative(&self, p: &Plant, s: &[f64; STATES]) -> [f64; STATES] {
        let [x, xd, th, thd, u, uh, pade, zeta, zeta_th, z, d_hat, d_rate] = *s;
        let g = self.g;
        let l = self.observer;
        let eps = xd - zeta;
        // the law's model: η̈ = g θ + d̂, η⃛ = g θ̇ + δ (ḋ̂ = δ, δ̇ held in its derivatives)
        let xdd_model = g * th + d_hat;
        let xddd_model = g * thd + d_rate;
        let v = -self.kp * x - self.kv * xd - self.ki * z - d_hat;
        let v_dot = -self.kp * xd - self.kv * xdd_model - self.ki * x - d_rate;
        let v_ddot = -self.kp * xdd_model - self.kv * xddd_model - self.ki * xd;
        let (th_d, th_d_dot, th_d_ddot) = (v / g, v_dot / g, v_ddot / g);
        // θ⃛_d: the model's x⁗ = g θ̈ taken at θ̈ = θ̈_d
        let th_d_dddot = (-self.kp * xddd_model - self.kv * g * th_d_ddot) / g;
        let (e, e_dot) = (th_d - th, th_d_dot - thd);
        let (command, model_rate, att_rate) = match self.motor {
            None => (th_d_ddot + self.kp_att * e + self.kv_att * e_dot, 0.0, 0.0),
            Some((tau_hat, lambda)) => {
                let d_th = self.attitude_observer * (thd - zeta_th);
                let xi_ddot = uh + d_th;
                let e_ddot = th_d_ddot - xi_ddot;
                let j = th_d_dddot
                    + (self.kv_att + lambda) * e_ddot
                    + (self.kp_att + lambda * self.kv_att) * e_dot
                    + lambda * self.kp_att * e;
                (uh + tau_hat * j, j, xi_ddot)
            }
        };
        // first-order Padé of the delay: (c − s)/(c + s), c = 2/d
        let c = 2.0 / p.delay_s;
        let y = 2.0 * pade - command;
        [
            xd,
            p.mu * g * th,
            thd,
            p.b * u,
            (y - u) / p.motor_time_constant_s,
            model_rate,
            c * (command - pade),
            xdd_model + 3.0 * l * eps,
            att_rate,
            x,
            d_rate + 3.0 * l * l * eps,
            l * l * l * eps,
        ]
    }

    /// The closed-loop matrix A of plant `p`, over the states this controller has.
    pub fn closed_loop(&self, p: &Plant) -> DMatrix<f64> {
        let active = self.active();
        let n = active.len();
        let mut a = DMatrix::zeros(n, n);
        for (col, &j) in active.iter().enumerate() {
            let mut s = [0.0; STATES];
            s[j] = 1.0;
            let ds = self.derivative(p, &s);
            for (row, &i) in active.iter().enumerate() {
                a[(row, col)] = ds[i];
            }
        }
        a
    }

    /// The decay rate of plant `p` alone: −max Re λ(A).
    pub fn decay_rate(&self, p: &Plant) -> f64 {
        -self
            .closed_loop(p)
            .complex_eigenvalues()
            .iter()
            .map(|z| z.re)
            .fold(f64::NEG_INFINITY, f64::max)
    }
}

/// The robust certificate: the box cut into sub-boxes, each with one X for its 32 vertices.
#[derive(Clone, Debug)]
pub struct RobustCertificate {
    /// The decay rate α every plant of the box is proved to have, 1/s.
    pub decay_rate: f64,
    /// The sub-boxes, each certified with its own X (the uncertainty is constant in time, so
    /// every plant lies in one of them and its X proves it), with the number of cuts that
    /// made each.
    pub leaves: Vec<(UncertaintyBox, usize)>,
    /// The slowest vertex of the whole box alone, and its decay rate (an upper bound on any α
    /// that can be proved), 1/s.
    pub slowest_vertex: (Plant, f64),
    /// The largest eigenvalue of any leaf's A_i X + X A_iᵀ + 2αX, rechecked without the
    /// solver (< 0).
    pub worst_lmi_eig: f64,
    /// Solver calls.
    pub solves: usize,
}

/// Eigenvalues of a symmetric matrix (its symmetric part).
fn sym_eigs(m: &DMatrix<f64>) -> Vec<f64> {
    let s = (m + m.transpose()) * 0.5;
    s.symmetric_eigen().eigenvalues.iter().copied().collect()
}

/// Rechecks X for rate α on closed loops `mats`: (min eig X, max eig of the LMIs).
pub fn check(mats: &[DMatrix<f64>], x: &DMatrix<f64>, alpha: f64) -> (f64, f64) {
    let min_x = sym_eigs(x).into_iter().fold(f64::INFINITY, f64::min);
    let worst = mats
        .iter()
        .map(|a| {
            sym_eigs(&(a * x + x * a.transpose() + x * (2.0 * alpha)))
                .into_iter()
                .fold(f64::NEG_INFINITY, f64::max)
        })
        .fold(f64::NEG_INFINITY, f64::max);
    (min_x, worst)
}

/// Osborne's diagonal balancing of `a`: d with D⁻¹ A D of equal row and column norms. The
/// loop's states span metres to thousands of rad/s²; the LMIs are solved in these
/// coordinates (a similarity: the same stability, X = D X' Dᵀ).
#[cfg(feature = "solver")]
fn balance(a: &DMatrix<f64>) -> Vec<f64> {
    let n = a.nrows();
    let mut d = vec![1.0; n];
    let mut b = a.clone();
    for _ in 0..50 {
        for i in 0..n {
            let (mut c, mut r) = (0.0, 0.0);
            for j in (0..n).filter(|&j| j != i) {
                c += b[(j, i)] * b[(j, i)];
                r += b[(i, j)] * b[(i, j)];
            }
            if c > 0.0 && r > 0.0 {
                let f = (r.sqrt() / c.sqrt()).sqrt();
                d[i] *= f;
                for j in 0..n {
                    b[(j, i)] *= f;
                    b[(i, j)] /= f;
                }
            }
        }
    }
    d
}

/// Deepest cut of one branch (the cuts concentrate where they are needed: the shipped
/// campaign's corner of light inertia, strong rotors, fast motors and 10 ms of delay needs
/// more than 20, the rest of its box far fewer).
pub const MAX_DEPTH: usize = 30;

/// Proves that every plant of `bx` decays at least as fast as e^(−α t) (α = `alpha`, 1/s):
/// one common X on the box's vertices, else the box cut in two across its relatively widest
/// coordinate ([`widest_coordinate`]) and each half proved, down to [`MAX_DEPTH`]. An error names the sub-box that
/// resisted and its slowest vertex.
#[cfg(feature = "solver")]
pub fn certify_box(
    l: &AxisLoop,
    bx: &UncertaintyBox,
    alpha: f64,
) -> Result<RobustCertificate, crate::GainsError> {
    certify_from(l, bx, vec![(*bx, 0)], alpha)
}

/// [`certify_box`] starting from a partition of `bx` (the leaves of a certificate at a lower
/// rate: a faster one needs the same cuts or more).
#[cfg(feature = "solver")]
pub fn certify_from(
    l: &AxisLoop,
    bx: &UncertaintyBox,
    start: Vec<(UncertaintyBox, usize)>,
    alpha: f64,
) -> Result<RobustCertificate, crate::GainsError> {
    use crate::GainsError;
    bx.validate().map_err(|reason| GainsError::BadSpec {
        field: "box",
        value: format!("{bx:?}"),
        reason,
    })?;
    crate::lmi::single_threaded_blas();
    let slowest = slowest_vertex(l, bx);
    if slowest.1 <= alpha {
        return Err(GainsError::Infeasible(format!(
            "the box cannot decay at {alpha}/s: its vertex (mu {:.3}, b {:.3}, motor {:.3} s, delay {:.4} s) alone decays at {:.3}/s{}",
            slowest.0.mu,
            slowest.0.b,
            slowest.0.motor_time_constant_s,
            slowest.0.delay_s,
            slowest.1,
            if slowest.1 <= 0.0 { " (unstable)" } else { "" }
        )));
    }
    let mut cert = RobustCertificate {
        decay_rate: alpha,
        leaves: Vec::new(),
        slowest_vertex: slowest,
        worst_lmi_eig: f64::NEG_INFINITY,
        solves: 0,
    };
    let mut stack = start;
    stack.reverse();
    while let Some((b, depth)) = stack.pop() {
        let mats: Vec<DMatrix<f64>> = b.vertices().iter().map(|p| l.closed_loop(p)).collect();
        cert.solves += 1;
        if let Some(worst) = common_x(&mats, alpha) {
            cert.worst_lmi_eig = cert.worst_lmi_eig.max(worst);
            cert.leaves.push((b, depth));
            continue;
        }
        if depth == MAX_DEPTH {
            let s = slowest_vertex(l, &b);
            return Err(GainsError::Infeasible(format!(
                "no certificate at {alpha}/s: the sub-box m/m^ {:?}, I/I^ {:?}, k/k^ {:?}, motor {:?} s, delay {:?} s resisted {MAX_DEPTH} cuts (its slowest vertex decays at {:.3}/s)",
                b.mass_ratio,
                b.inertia_ratio,
                b.rotor_constant_ratio,
                b.motor_time_constant_s,
                b.delay_s,
                s.1
            )));
        }
        let (lo, hi) = b.split(widest_coordinate(&b));
        stack.push((hi, depth + 1));
        stack.push((lo, depth + 1));
    }
    Ok(cert)
}

/// The coordinate (ρ, m̂/m, 𝓘̂/𝓘, 1/τ_m, 1/d) of `bx` widest relative to its size: the
/// cut that halves the largest relative spread of the plants one X must cover. (Not the
/// largest change of A: that is always the Padé pole's row at small delays, which is fast,
/// well damped and rarely what keeps a common X from existing.)
#[cfg(feature = "solver")]
fn widest_coordinate(bx: &UncertaintyBox) -> usize {
    let c = coordinates(bx);
    (0..5)
        .map(|i| (i, (c[i][1] - c[i][0]) / c[i][1]))
        .fold((0, f64::NEG_INFINITY), |a, b| if b.1 > a.1 { b } else { a })
        .0
}

/// The vertex of `bx` that decays slowest, and its rate.
#[cfg(feature = "solver")]
fn slowest_vertex(l: &AxisLoop, bx: &UncertaintyBox) -> (Plant, f64) {
    bx.vertices()
        .into_iter()
        .map(|p| (p, l.decay_rate(&p)))
        .fold((bx.at([0.0; 5]), f64::INFINITY), |a, b| {
            if b.1 < a.1 { b } else { a }
        })
}

/// One X ⪰ I with A_i X + X A_iᵀ + 2αX ⪯ −I for every A_i of `mats` (solved in balanced
/// coordinates); the largest rechecked LMI eigenvalue when found.
#[cfg(feature = "solver")]
fn common_x(mats: &[DMatrix<f64>], alpha: f64) -> Option<f64> {
    use crate::lmi::{self, Constraint, Layout, Vars};
    let n = mats[0].nrows();
    let mean = mats.iter().fold(DMatrix::zeros(n, n), |s, a| s + a) / mats.len() as f64;
    let d = balance(&mean);
    let (dm, dinv) = (
        DMatrix::from_diagonal(&nalgebra::DVector::from_vec(d.clone())),
        DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(
            n,
            d.iter().map(|x| 1.0 / x),
        )),
    );
    let scaled: Vec<DMatrix<f64>> = mats.iter().map(|a| &dinv * a * &dm).collect();
    let mut cs = vec![
        Constraint {
            name: "X > 0",
            f: Box::new(move |v: &Vars| &v.x - DMatrix::identity(n, n)),
        },
        Constraint {
            name: "bound on X",
            f: Box::new(move |v: &Vars| DMatrix::identity(n, n) * v.kappa - &v.x),
        },
    ];
    for a in &scaled {
        let a = a.clone();
        cs.push(Constraint {
            name: "vertex",
            f: Box::new(move |v: &Vars| {
                -(&a * &v.x + &v.x * a.transpose() + &v.x * (2.0 * alpha)) - DMatrix::identity(n, n)
            }),
        });
    }
    let layout = Layout { n, rows: 0 };
    let mut cost = vec![0.0; layout.count()];
    cost[layout.kappa()] = 1.0;
    let sol = lmi::solve(layout, &cs, &cost).ok()?;
    // back in the loop's own coordinates, rechecked without the solver
    let x = &dm * &sol.vars.x * &dm;
    let (min_x, worst) = check(mats, &x, alpha);
    (min_x > 0.0 && worst < 0.0).then_some(worst)
}

/// The candidates a robust synthesis tries: every combination of the motor law's τ̂ and λ,
/// the attitude observer's L_ξ and the position observer's L.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthesisGrid {
    /// τ̂, s.
    pub tau_hat_s: Vec<f64>,
    /// λ, 1/s.
    pub torque_rate: Vec<f64>,
    /// L_ξ, rad/s.
    pub attitude_observer: Vec<f64>,
    /// L, rad/s.
    pub observer: Vec<f64>,
}

impl SynthesisGrid {
    /// The grid for `base` on `bx`: τ̂ at the middle, three quarters and the slow end of the
    /// box's motor lags (the law must lead the slowest motor), λ from 2 to 20/s, and each
    /// observer `base` has from 2 (5 for L) to 30 rad/s; an observer `base` lacks stays absent
    /// (the certificate sees parameters, not steady disturbances: without its observer a loop
    /// certifies faster and flies worse, docs/campaign.md).
    pub fn around(base: &AxisLoop, bx: &UncertaintyBox) -> Self {
        let [t0, t1] = bx.motor_time_constant_s;
        let keep = |has: bool, values: &[f64]| if has { values.to_vec() } else { vec![0.0] };
        Self {
            tau_hat_s: vec![t0 + 0.5 * (t1 - t0), t0 + 0.75 * (t1 - t0), t1],
            torque_rate: vec![2.0, 5.0, 10.0, 20.0],
            attitude_observer: keep(base.attitude_observer > 0.0, &[2.0, 5.0, 10.0]),
            observer: keep(base.observer > 0.0, &[5.0, 10.0, 15.0, 30.0]),
        }
    }

    /// Every candidate: `base` with one combination.
    pub fn candidates(&self, base: &AxisLoop) -> Vec<AxisLoop> {
        let mut out = Vec::new();
        for &t in &self.tau_hat_s {
            for &lambda in &self.torque_rate {
                for &l_xi in &self.attitude_observer {
                    for &l in &self.observer {
                        out.push(AxisLoop {
                            motor: Some((t, lambda)),
                            attitude_observer: l_xi,
                            observer: l,
                            ..*base
                        });
                    }
                }
            }
        }
        out
    }
}

/// Points per coordinate of [`sampled_decay`]'s grid (3: each end and the middle).
pub const SAMPLES_PER_COORDINATE: usize = 3;

/// The slowest decay rate of `l` over a grid of plants across `bx` (its 32 vertices among
/// them): a cheap upper bound on what a certificate can prove, 1/s.
pub fn sampled_decay(l: &AxisLoop, bx: &UncertaintyBox) -> f64 {
    let n = SAMPLES_PER_COORDINATE;
    let mut worst = f64::INFINITY;
    for k in 0..n.pow(5) {
        let s: [f64; 5] =
            std::array::from_fn(|i| ((k / n.pow(i as u32)) % n) as f64 / (n - 1) as f64);
        worst = worst.min(l.decay_rate(&bx.at(s)));
    }
    worst
}

/// What a robust synthesis found.
#[derive(Clone, Debug)]
pub struct Synthesis {
    /// The certified controller.
    pub loop_: AxisLoop,
    /// Its certificate at rate 0 (stability on the whole box).
    pub certificate: RobustCertificate,
    /// Its sampled decay rate ([`sampled_decay`]), 1/s.
    pub sampled_decay: f64,
    /// Candidates ranked, and how many were tried with the LMIs before one certified.
    pub ranked: usize,
    /// Candidates the LMIs were tried on.
    pub tried: usize,
}

/// Synthesis over a box: ranks every candidate of `grid` on `base` by its [`sampled_decay`]
/// on `bx` and proves them best first with [`certify_box`] (at rate 0), up to `max_tries`; the
/// first proved wins. An error says why none was.
#[cfg(feature = "solver")]
pub fn synthesize_box(
    base: &AxisLoop,
    bx: &UncertaintyBox,
    grid: &SynthesisGrid,
    max_tries: usize,
) -> Result<Synthesis, crate::GainsError> {
    let mut ranked: Vec<(AxisLoop, f64)> = grid
        .candidates(base)
        .into_iter()
        .map(|l| {
            let d = sampled_decay(&l, bx);
            (l, d)
        })
        .filter(|(_, d)| *d > 0.0)
        .collect();
    ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
    let n = ranked.len();
    let mut last = None;
    for (tried, (l, d)) in ranked.into_iter().take(max_tries).enumerate() {
        match certify_box(&l, bx, 0.0) {
            Ok(certificate) => {
                return Ok(Synthesis {
                    loop_: l,
                    certificate,
                    sampled_decay: d,
                    ranked: n,
                    tried: tried + 1,
                });
            }
            Err(e) => last = Some(e),
        }
    }
    Err(crate::GainsError::Infeasible(match last {
        None => format!(
            "none of the grid's candidates is stable at every sampled plant of the box ({n} of them are)"
        ),
        Some(e) => format!(
            "none of the {} best of {n} stable candidates was certified; the last: {e}",
            max_tries.min(n)
        ),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn motor_loop() -> AxisLoop {
        AxisLoop {
            g: 9.81,
            kp: 4.0,
            kv: 4.0,
            ki: 0.0,
            kp_att: 400.0,
            kv_att: 40.0,
            motor: Some((0.07, 20.0)),
            observer: 0.0,
            attitude_observer: 0.0,
        }
    }

    /// The real parts of A's eigenvalues above −10⁵ (the Padé pole of a near-zero delay and
    /// a near-instant motor are left out), sorted.
    fn slow_poles(l: &AxisLoop, p: &Plant) -> Vec<f64> {
        let mut eig: Vec<f64> = l
            .closed_loop(p)
            .complex_eigenvalues()
            .iter()
            .filter(|z| z.re > -1e5)
            .map(|z| z.re)
            .collect();
        eig.sort_by(f64::total_cmp);
        eig
    }

    /// The model itself behind near-instant motors and no delay.
    const INSTANT_NOMINAL: Plant = Plant {
        mu: 1.0,
        b: 1.0,
        motor_time_constant_s: 1e-7,
        delay_s: 1e-7,
    };

    fn assert_poles(have: &[f64], want: &[f64]) {
        assert_eq!(have.len(), want.len(), "{have:?} vs {want:?}");
        for (e, w) in have.iter().zip(want) {
            // repeated poles split by about the cube root of the perturbations
            assert!((e - w).abs() < 2e-2 * w.abs(), "{have:?} vs {want:?}");
        }
    }

    #[test]
    fn with_instant_motors_the_computed_torque_cascade_has_the_papers_separated_poles() {
        // (21) with (34)–(35) on the model: ë_ξ = −K_pξ e_ξ − K_vξ ė_ξ exactly, and the position
        // error driven by it: the poles of s² + 4 s + 4 and s² + 40 s + 400
        let l = AxisLoop {
            motor: None,
            ..motor_loop()
        };
        let p = INSTANT_NOMINAL;
        assert_poles(&slow_poles(&l, &p), &[-20.0, -20.0, -2.0, -2.0]);
    }

    #[test]
    fn the_extended_state_observer_adds_its_triple_pole_and_moves_no_other() {
        // on the model the observer's error is autonomous ((s + L)³) and drives the rest:
        // the loop's poles are the separated ones plus −L three times
        let l = AxisLoop {
            motor: None,
            observer: 8.0,
            ..motor_loop()
        };
        let p = INSTANT_NOMINAL;
        let poles = slow_poles(&l, &p);
        assert_poles(
            &[poles[0], poles[1], poles[5], poles[6]],
            &[-20.0, -20.0, -2.0, -2.0],
        );
        // a triple pole splits by the cube root of the near-zero lags' perturbation; its
        // centroid does not
        let triple = &poles[2..5];
        assert!(triple.iter().all(|p| (p + 8.0).abs() < 0.5), "{poles:?}");
        assert!(
            (triple.iter().sum::<f64>() / 3.0 + 8.0).abs() < 1e-3,
            "{poles:?}"
        );
    }

    #[test]
    fn through_motors_of_the_modelled_lag_the_motor_cascade_has_the_poles_its_premise_gives() {
        // with θ⃛_d carried, the motor law on its own model (τ_m = τ̂): the position error has
        // the paper's separated −2, −2, and the motor its own −1/τ_m. The attitude error is
        // (s² + 40 s + 400)(s + λ) but for θ⃛_d's premise θ̈ = θ̈_d: the outer loop's θ⃛_d holds
        // −K_vη θ̈_d where the truth has −K_vη θ̈, which adds K_vη ë_θ to e⃛_θ, so its polynomial
        // is s³ + (K_vξ + λ − K_vη) s² + (K_pξ + λ K_vξ) s + λ K_pξ
        let l = motor_loop();
        let tau = 0.07;
        let p = Plant {
            mu: 1.0,
            b: 1.0,
            motor_time_constant_s: tau,
            delay_s: 1e-7,
        };
        let poles: Vec<nalgebra::Complex<f64>> = l
            .closed_loop(&p)
            .complex_eigenvalues()
            .iter()
            .filter(|z| z.re > -1e5)
            .copied()
            .collect();
        let (position, rest): (Vec<_>, Vec<_>) = poles
            .iter()
            .copied()
            .partition(|z| (z.re + 2.0).abs() < 0.1);
        assert_eq!(position.len(), 2, "{poles:?}");
        for z in &position {
            assert!((z.re + 2.0).abs() < 1e-2 && z.im.abs() < 1e-1, "{poles:?}");
        }
        let (motor, attitude): (Vec<_>, Vec<_>) = rest
            .into_iter()
            .partition(|z| (z.re + 1.0 / tau).abs() < 1e-6);
        assert_eq!((motor.len(), attitude.len()), (1, 3), "{poles:?}");
        // the attitude cubic's coefficients from its roots (Vieta), against the closed form (to
        // the near-zero delay's and lag's perturbation, a few 1e-6)
        let (a, b, c) = (attitude[0], attitude[1], attitude[2]);
        let s1 = -(a + b + c);
        let s2 = a * b + b * c + c * a;
        let s3 = -(a * b * c);
        let (lambda, kv) = (l.motor.unwrap().1, l.kv);
        let want = [
            l.kv_att + lambda - kv,
            l.kp_att + lambda * l.kv_att,
            lambda * l.kp_att,
        ];
        for (have, want) in [s1, s2, s3].iter().zip(want) {
            assert!(
                (have.re - want).abs() < 1e-5 * want && have.im.abs() < 1e-5 * want,
                "{:?} vs {want:?} ({poles:?})",
                [s1, s2, s3]
            );
        }
    }

    #[test]
    fn through_motors_of_the_modelled_lag_the_motor_law_adds_its_pole_at_minus_lambda() {
        // the attitude alone (position gains ≈ 0): (s² + 40 s + 400)(s + λ), and the motor's
        // own mode −1/τ_m (u − û, not excited through the model), with τ_m = τ̂
        let l = AxisLoop {
            kp: 1e-9,
            kv: 1e-9,
            ..motor_loop()
        };
        let p = Plant {
            mu: 1.0,
            b: 1.0,
            motor_time_constant_s: 0.07,
            delay_s: 1e-7,
        };
        let poles = slow_poles(&l, &p);
        // the position pair sits at ≈ 0 with these gains
        assert_poles(&poles[..4], &[-20.0, -20.0, -20.0, -1.0 / 0.07]);
    }

    #[test]
    fn the_computed_torque_axis_is_unstable_behind_a_motor_slower_than_routh_allows() {
        // attitude alone (position gains ≈ 0): τ s³ + s² + K_vξ s + K_pξ, stable iff
        // τ < K_vξ / K_pξ = 0.1 s
        let l = AxisLoop {
            kp: 1e-9,
            kv: 1e-9,
            motor: None,
            ..motor_loop()
        };
        let at = |tau: f64| {
            l.decay_rate(&Plant {
                mu: 1.0,
                b: 1.0,
                motor_time_constant_s: tau,
                delay_s: 1e-7,
            })
        };
        assert!(
            at(0.095) > 0.0 && at(0.105) < 0.0,
            "{} {}",
            at(0.095),
            at(0.105)
        );
    }

    #[cfg(feature = "solver")]
    #[test]
    fn what_a_box_certifies_holds_at_every_plant_inside_and_no_more_than_its_slowest() {
        let l = motor_loop();
        let bx = UncertaintyBox {
            mass_ratio: [0.7, 1.3],
            inertia_ratio: [0.7, 1.3],
            rotor_constant_ratio: [0.9, 1.1],
            motor_time_constant_s: [0.02, 0.12],
            delay_s: [0.0005, 0.0105],
        };
        let alpha = 0.3;
        let c = certify_box(&l, &bx, alpha).unwrap();
        assert!(c.worst_lmi_eig < 0.0 && !c.leaves.is_empty());
        assert!(c.slowest_vertex.1 > alpha);
        // Lyapunov: every plant sampled inside decays at least at α (a sampled truth, not the
        // certificate's own numbers)
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..500 {
            let q = bx.at([next(), next(), next(), next(), next()]);
            assert!(
                l.decay_rate(&q) >= alpha,
                "{q:?} decays at {}",
                l.decay_rate(&q)
            );
        }
        // beyond the slowest vertex's own rate nothing can be proved
        assert!(certify_box(&l, &bx, c.slowest_vertex.1 + 0.01).is_err());
        // and the computed torque cannot be certified at all: 120 ms is beyond Routh's bound
        let ct = AxisLoop { motor: None, ..l };
        let e = certify_box(&ct, &bx, 0.0).unwrap_err().to_string();
        assert!(e.contains("unstable"), "{e}");
    }

    #[cfg(feature = "solver")]
    #[test]
    fn synthesis_finds_a_motor_law_that_certifies_a_slow_motor_box_its_base_does_not() {
        // motors of 90–120 ms, 3–8 ms late, ±5 % mass and inertia: the motor law modelling
        // 35 ms with λ = 20/s is unstable at a corner; the synthesis must find a set the LMIs
        // prove on the whole box, and the proof must hold where the grid sampled it
        let bx = UncertaintyBox {
            mass_ratio: [0.95, 1.05],
            inertia_ratio: [0.95, 1.05],
            rotor_constant_ratio: [1.0, 1.0],
            motor_time_constant_s: [0.09, 0.12],
            delay_s: [0.003, 0.008],
        };
        let base = AxisLoop {
            motor: Some((0.035, 20.0)),
            observer: 15.0,
            attitude_observer: 5.0,
            ..motor_loop()
        };
        assert!(
            sampled_decay(&base, &bx) < 0.0,
            "the base set must be unstable somewhere on this box"
        );
        assert!(certify_box(&base, &bx, 0.0).is_err());
        let grid = SynthesisGrid::around(&base, &bx);
        assert_eq!(grid.candidates(&base).len(), 3 * 4 * 3 * 4);
        let s = synthesize_box(&base, &bx, &grid, 5).unwrap();
        let (tau_hat, _) = s.loop_.motor.unwrap();
        assert!((0.09..=0.12).contains(&tau_hat), "τ̂ = {tau_hat}");
        assert!(
            s.loop_.observer > 0.0 && s.loop_.attitude_observer > 0.0,
            "observers kept"
        );
        assert!(s.certificate.worst_lmi_eig < 0.0);
        // what it proves holds at plants it never sampled
        let mut seed = 7u64;
        for _ in 0..200 {
            let u: [f64; 5] = std::array::from_fn(|_| {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                (seed >> 11) as f64 / (1u64 << 53) as f64
            });
            assert!(s.loop_.decay_rate(&bx.at(u)) > 0.0);
        }
        assert!(s.sampled_decay > 0.0);
    }
}
