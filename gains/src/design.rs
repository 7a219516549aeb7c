//! Certification (Theorem 1 for given gains) and synthesis (Theorem 1 with Remark 2's
//! specifications), solved with clarabel and re-checked independently with [`crate::check`].

use crate::check::{self, Verification};
use crate::lmi::{self, Constraint, Layout, Vars};
use crate::{GainsError, Spec, Structure};
use clarabel::solver::SolverStatus;
use nalgebra::{Complex, DMatrix, Matrix3, Matrix6};
use serde::Serialize;
use vehicle::PdGains;

/// Margin making the strict inequalities of (23) numerically strict, relative to X ⪰ e₀² I.
const STRICT: f64 = 1e-6;
/// Tolerance of the independent check, relative to the matrix norm.
const CHECK_TOL: f64 = 1e-7;

/// A Theorem 1 certificate for given gains.
#[derive(Clone, Debug)]
pub struct Certificate {
    /// X > 0 with A X + B M + (*) < 0, M = K X.
    pub x: Matrix6<f64>,
    /// Independent check of X.
    pub verification: Verification,
    /// Closed-loop poles.
    pub poles: Vec<Complex<f64>>,
    /// Solver status.
    pub status: String,
    /// Solve time, s.
    pub solve_time_s: f64,
}

/// The independent check of a synthesized design.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// Closed-loop poles (re, im).
    pub poles: Vec<[f64; 2]>,
    /// Smallest eigenvalue of each LMI (⪰ 0 form) at the solution, by spec.
    pub lmi_min_eigs: Vec<(String, f64)>,
    /// H∞ norm of the closed loop by frequency sweep.
    pub hinf_norm_sweep: f64,
    /// max ‖u‖ over the invariant ellipsoid {eᵀ X⁻¹ e ≤ 1}.
    pub ellipsoid_input_bound: f64,
    /// Radius of the largest initial-error ball inside the ellipsoid.
    pub ellipsoid_inner_radius: f64,
    /// Specs the check found violated (empty: passed).
    pub failures: Vec<String>,
}

/// A synthesized design.
#[derive(Clone, Debug)]
pub struct Design {
    /// K_p, K_v from (24).
    pub gains: PdGains,
    /// The Lyapunov matrix X (6 × 6, [e; ė] order).
    pub x: Matrix6<f64>,
    /// √κ: the certified bound on ‖u‖ for ‖[e(0); ė(0)]‖ ≤ e₀.
    pub input_bound: f64,
    /// γ when H∞ was requested.
    pub gamma: Option<f64>,
    /// Independent check.
    pub report: Report,
    /// Solver status.
    pub status: String,
    /// Total solve time, s.
    pub solve_time_s: f64,
}

fn status_ok(s: SolverStatus) -> bool {
    matches!(s, SolverStatus::Solved | SolverStatus::AlmostSolved)
}

fn infeasible(s: SolverStatus) -> bool {
    matches!(
        s,
        SolverStatus::PrimalInfeasible
            | SolverStatus::AlmostPrimalInfeasible
            | SolverStatus::DualInfeasible
            | SolverStatus::AlmostDualInfeasible
    )
}

fn eye(n: usize) -> DMatrix<f64> {
    DMatrix::identity(n, n)
}

/// [[a, b], [bᵀ, d]].
fn blocks(a: &DMatrix<f64>, b: &DMatrix<f64>, d: &DMatrix<f64>) -> DMatrix<f64> {
    let (n, m) = (a.nrows(), d.nrows());
    let mut out = DMatrix::zeros(n + m, n + m);
    out.view_mut((0, 0), (n, n)).copy_from(a);
    out.view_mut((0, n), (n, m)).copy_from(b);
    out.view_mut((n, 0), (m, n)).copy_from(&b.transpose());
    out.view_mut((n, n), (m, m)).copy_from(d);
    out
}

fn to6(m: &DMatrix<f64>) -> Matrix6<f64> {
    Matrix6::from_fn(|i, j| m[(i, j)])
}

/// Finds a Theorem 1 certificate X for `g` (normalised: X ⪰ I, A X + B M + (*) ⪯ −I, minimal
/// λ_max(X)); errors when none exists.
pub fn certify(g: &PdGains) -> Result<Certificate, GainsError> {
    lmi::single_threaded_blas();
    let acl = DMatrix::from_fn(6, 6, |i, j| g.closed_loop()[(i, j)]);
    let layout = Layout { n: 6, rows: 0 };
    let a1 = acl.clone();
    let constraints = vec![
        Constraint {
            name: "X > 0",
            f: Box::new(|v: &Vars| &v.x - eye(6)),
        },
        Constraint {
            name: "bound on X",
            f: Box::new(|v: &Vars| eye(6) * v.kappa - &v.x),
        },
        Constraint {
            name: "(23)",
            f: Box::new(move |v: &Vars| -(&a1 * &v.x + &v.x * a1.transpose()) - eye(6)),
        },
    ];
    let mut cost = vec![0.0; layout.count()];
    cost[layout.kappa()] = 1.0;
    let sol = lmi::solve(layout, &constraints, &cost).map_err(GainsError::Infeasible)?;
    let poles = check::poles(g);
    let status = format!("{:?}", sol.status);
    let no_certificate = || {
        let worst = poles.first().map_or(0.0, |p| p.re);
        GainsError::Infeasible(format!(
            "no X > 0 satisfies Theorem 1 (23) for these gains: the closed loop is not stable (rightmost pole Re = {worst:.4}); solver: {status}"
        ))
    };
    if !status_ok(sol.status) {
        return Err(no_certificate());
    }
    let x = to6(&sol.vars.x);
    let verification = check::verify(g, &x);
    if !verification.certified {
        return Err(
            if infeasible(sol.status) || poles.iter().any(|p| p.re >= 0.0) {
                no_certificate()
            } else {
                GainsError::CheckFailed {
                    status,
                    failures: format!(
                        "X eigenvalues {:?}, LMI eigenvalues {:?}",
                        verification.x_eigs, verification.lmi_eigs
                    ),
                }
            },
        );
    }
    Ok(Certificate {
        x,
        verification,
        poles,
        status,
        solve_time_s: sol.solve_time_s,
    })
}

/// The error system (25) of `axes` axes: A = [[0, I], [0, 0]], B = [0; I].
fn error_system(axes: usize) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = 2 * axes;
    let a = DMatrix::from_fn(n, n, |i, j| if j == i + axes { 1.0 } else { 0.0 });
    let b = DMatrix::from_fn(n, axes, |i, j| if i == j + axes { 1.0 } else { 0.0 });
    (a, b)
}

/// The LMIs of `spec` for an error system of `axes` axes. The initial-error set is
/// {‖e‖² + ‖ė‖²/`w`² ≤ e₀²}... written as X ⪰ e₀² diag(I, w² I) (w = 1: the ball ‖[e; ė]‖ ≤ e₀;
/// other w: the same ball seen in time-scaled coordinates).
fn constraints(spec: &Spec, axes: usize, w: f64) -> Vec<Constraint> {
    let n = 2 * axes;
    let (a, b) = error_system(axes);
    let acl = move |v: &Vars| &a * &v.x + &b * &v.m; // A X + B M = A_cl X
    let mut cs = Vec::new();
    let e0 = spec.initial_error();
    // The ellipsoid {eᵀX⁻¹e ≤ 1} holds the ball ‖e‖ ≤ e₀. Without H∞ this also fixes the scale
    // of the otherwise homogeneous LMIs; with H∞ alone it would only add conservatism (the
    // bounded-real lemma is not homogeneous in X), so it is kept only for an input bound.
    if !spec.hinf || spec.max_input.is_some() {
        let shape = DMatrix::from_fn(n, n, |i, j| {
            if i != j {
                0.0
            } else if i < axes {
                e0 * e0
            } else {
                e0 * e0 * w * w
            }
        });
        cs.push(Constraint {
            name: "initial_error",
            f: Box::new(move |v: &Vars| &v.x - &shape),
        });
    }
    let alpha = spec.decay_rate.unwrap_or(0.0);
    let f = acl.clone();
    // strictness of (23) when no decay rate is asked (a decay rate is strict by itself)
    let margin = if spec.decay_rate.is_some() {
        0.0
    } else if spec.hinf && spec.max_input.is_none() {
        STRICT * 1e-3
    } else {
        STRICT * e0 * e0
    };
    cs.push(Constraint {
        name: if spec.decay_rate.is_some() {
            "decay_rate"
        } else {
            "stability"
        },
        f: Box::new(move |v: &Vars| {
            let ax = f(v);
            -(&ax + ax.transpose() + &v.x * (2.0 * alpha)) - eye(n) * margin
        }),
    });
    // ‖u‖² ≤ κ on the ellipsoid: [[X, Mᵀ], [M, κ I]] ⪰ 0
    cs.push(Constraint {
        name: "max_input",
        f: Box::new(move |v: &Vars| blocks(&v.x, &v.m.transpose(), &(eye(axes) * v.kappa))),
    });
    if let Some(umax) = spec.max_input {
        cs.push(Constraint {
            name: "max_input",
            f: Box::new(move |v: &Vars| DMatrix::from_element(1, 1, umax * umax - v.kappa)),
        });
    }
    if let (Some(c), Some(r)) = (spec.disk_center, spec.disk_radius) {
        let f = acl.clone();
        cs.push(Constraint {
            name: "disk",
            f: Box::new(move |v: &Vars| {
                let off = &v.x * c - f(v);
                blocks(&(&v.x * r), &off, &(&v.x * r))
            }),
        });
    }
    if let Some(zeta) = spec.min_damping {
        let th = zeta.acos();
        let (s, co) = th.sin_cos();
        let f = acl.clone();
        cs.push(Constraint {
            name: "min_damping",
            f: Box::new(move |v: &Vars| {
                let ax = f(v);
                let sum = &ax + ax.transpose();
                let diff = &ax - ax.transpose();
                -blocks(&(&sum * s), &(&diff * co), &(&sum * s))
            }),
        });
    }
    if let Some(h) = spec.max_decay_rate {
        let f = acl.clone();
        cs.push(Constraint {
            name: "max_decay_rate",
            f: Box::new(move |v: &Vars| {
                let ax = f(v);
                &ax + ax.transpose() + &v.x * (2.0 * h)
            }),
        });
    }
    if spec.hinf {
        let (_, bw) = error_system(axes);
        let f = acl.clone();
        cs.push(Constraint {
            name: "hinf",
            f: Box::new(move |v: &Vars| {
                // bounded-real lemma, dual form, C_z = [I, 0]:
                // [[A_cl X + (*), B_w, X C_zᵀ], [B_wᵀ, −γ I, 0], [C_z X, 0, −γ I]] ≺ 0
                let ax = f(v);
                let xcz = v.x.columns(0, axes).into_owned();
                let mut off = DMatrix::zeros(n, 2 * axes);
                off.view_mut((0, 0), (n, axes)).copy_from(&bw);
                off.view_mut((0, axes), (n, axes)).copy_from(&xcz);
                -blocks(&(&ax + ax.transpose()), &off, &(-eye(2 * axes) * v.gamma))
            }),
        });
    }
    cs
}

/// Relative back-off of the solved spec: the solver meets a slightly tighter spec so that the
/// user's spec holds with margin when checked independently, whatever the problem's scale.
const BACKOFF: f64 = 1e-6;

/// `spec` tightened by [`BACKOFF`].
fn backed_off(spec: &Spec) -> Spec {
    let mut s = spec.clone();
    s.decay_rate = s.decay_rate.map(|a| a * (1.0 + BACKOFF));
    s.max_decay_rate = s.max_decay_rate.map(|h| h * (1.0 - BACKOFF));
    s.max_input = s.max_input.map(|u| u * (1.0 - BACKOFF));
    s.initial_error = Some(spec.initial_error() * (1.0 + BACKOFF));
    s.disk_radius = s.disk_radius.map(|r| r * (1.0 - BACKOFF));
    s.min_damping = s.min_damping.map(|z| z + BACKOFF * (1.0 - z));
    s
}

/// Time scale λ of a spec: with τ = λ t and z = [e; ė/λ] the error system keeps its form with
/// K_p' = K_p/λ², K_v' = K_v/λ, poles p/λ, input bound u_max/λ² and γ' = λ² γ — the same
/// optimiser, but with data near 1 whatever the spec's own scale.
fn time_scale(spec: &Spec) -> f64 {
    spec.decay_rate
        .or(spec.disk_center.map(f64::abs))
        .or(spec.max_decay_rate)
        .unwrap_or(1.0)
}

/// `spec` in time-scaled coordinates (see [`time_scale`]).
fn scaled(spec: &Spec, l: f64) -> Spec {
    let mut s = spec.clone();
    s.decay_rate = s.decay_rate.map(|a| a / l);
    s.max_decay_rate = s.max_decay_rate.map(|h| h / l);
    s.max_input = s.max_input.map(|u| u / (l * l));
    s.disk_center = s.disk_center.map(|c| c / l);
    s.disk_radius = s.disk_radius.map(|r| r / l);
    s
}

/// A solved problem: physical variables, and the LMIs and variables the solver worked on.
struct Solved {
    /// X, M, κ, γ in physical coordinates.
    vars: Vars,
    /// The solver's own (time-scaled) variables.
    scaled: Vars,
    /// The LMIs of the user's spec (not backed off) in the solver's coordinates, for the check.
    checks: Vec<Constraint>,
    status: SolverStatus,
    time_s: f64,
}

/// Solves one problem of `axes` axes in time-scaled coordinates and maps the answer back.
fn solve_spec(spec: &Spec, axes: usize) -> Result<Solved, GainsError> {
    let layout = Layout {
        n: 2 * axes,
        rows: axes,
    };
    let l = time_scale(spec);
    let solved = constraints(&scaled(&backed_off(spec), l), axes, 1.0 / l);
    let checks = constraints(&scaled(spec, l), axes, 1.0 / l);
    let mut cost = vec![0.0; layout.count()];
    if spec.hinf {
        cost[layout.gamma()] = 1.0;
        cost[layout.kappa()] = 1e-6; // keeps κ finite when only a region bounds the gains
    } else {
        cost[layout.kappa()] = 1.0;
    }
    let sol = lmi::solve(layout, &solved, &cost).map_err(GainsError::Infeasible)?;
    // back to physical coordinates: X = T X_z T with T = diag(I, λ I); M = K X with
    // K = [−λ² K_p', −λ K_v'] gives M = λ² M_z T; κ = λ⁴ κ'; γ = γ'/λ²
    let n = 2 * axes;
    let t = DMatrix::from_fn(n, n, |i, j| {
        if i != j {
            0.0
        } else if i < axes {
            1.0
        } else {
            l
        }
    });
    let z = sol.vars;
    let vars = Vars {
        x: &t * &z.x * &t,
        m: &z.m * &t * (l * l),
        kappa: z.kappa * l.powi(4),
        gamma: z.gamma / (l * l),
    };
    Ok(Solved {
        vars,
        scaled: z,
        checks,
        status: sol.status,
        time_s: sol.solve_time_s,
    })
}

fn feasible(spec: &Spec, axes: usize) -> bool {
    matches!(solve_spec(spec, axes), Ok(s) if status_ok(s.status))
}

/// Synthesizes gains meeting `spec`, re-checked independently.
pub fn synthesize(spec: &Spec) -> Result<Design, GainsError> {
    spec.validate()?;
    lmi::single_threaded_blas();
    let axes = match spec.structure {
        Structure::PerAxis => 1,
        Structure::Full => 3,
    };
    let solved = solve_spec(spec, axes)?;
    let (vars, status, time) = (&solved.vars, solved.status, solved.time_s);
    if !status_ok(status) {
        let active = spec.active();
        let relax: Vec<&str> = active
            .iter()
            .copied()
            .filter(|name| feasible(&spec.without(name), axes))
            .collect();
        let msg = if infeasible(status) && !relax.is_empty() {
            format!(
                "no gains satisfy all of {active:?}: relax {} (the specs are feasible without it)",
                relax.join(" or ")
            )
        } else if infeasible(status) {
            format!(
                "no gains satisfy {active:?}, and dropping any single one does not help: relax several"
            )
        } else if spec.hinf {
            format!(
                "the solver did not converge ({status:?}) for {active:?} with hinf: minimising γ drives the gains to their bound, so lower max_input or add a pole region (disk, max_decay_rate)"
            )
        } else {
            format!(
                "the solver did not converge ({status:?}) for {active:?}: relax the tightest spec"
            )
        };
        return Err(GainsError::Infeasible(msg));
    }
    // (24): [−K_p, −K_v] = M X⁻¹
    let xinv = vars
        .x
        .clone()
        .try_inverse()
        .ok_or_else(|| GainsError::CheckFailed {
            status: format!("{status:?}"),
            failures: "X is singular".into(),
        })?;
    let mut k = -(&vars.m * xinv);
    // solver dust (e.g. 1e-16 off-diagonals of a decoupled full design) is zeroed before the
    // independent check, so the gains reported are exactly the gains checked
    let dust = 1e-10 * k.amax();
    k.apply(|v| {
        if v.abs() < dust {
            *v = 0.0;
        }
    });
    let (gains, x6) = match spec.structure {
        Structure::PerAxis => {
            let (kp, kv) = (k[(0, 0)], k[(0, 1)]);
            let mut x6 = Matrix6::zeros();
            for i in 0..3 {
                x6[(i, i)] = vars.x[(0, 0)];
                x6[(i, i + 3)] = vars.x[(0, 1)];
                x6[(i + 3, i)] = vars.x[(1, 0)];
                x6[(i + 3, i + 3)] = vars.x[(1, 1)];
            }
            (PdGains::diagonal([kp; 3], [kv; 3]), x6)
        }
        Structure::Full => (
            PdGains {
                kp: Matrix3::from_fn(|i, j| k[(i, j)]),
                kv: Matrix3::from_fn(|i, j| k[(i, j + 3)]),
            },
            to6(&vars.x),
        ),
    };
    let report = independent_check(spec, &gains, &x6, &solved);
    let design = Design {
        gains,
        x: x6,
        input_bound: vars.kappa.max(0.0).sqrt(),
        gamma: spec.hinf.then_some(vars.gamma),
        report,
        status: format!("{status:?}"),
        solve_time_s: time,
    };
    if !design.report.failures.is_empty() {
        let mut failures = design.report.failures.join("; ");
        if spec.hinf {
            failures +=
                " (with hinf the gains grow to their bound: lower max_input or add a pole region)";
        }
        return Err(GainsError::CheckFailed {
            status: design.status,
            failures,
        });
    }
    Ok(design)
}

/// (1) the eigenvalues of each LMI of the user's spec at the solver's variables (the solver
/// met a backed-off spec, so these hold with margin), and
/// (2) the user's spec in physical terms: poles, the swept H∞ norm, the ellipsoid's bounds.
fn independent_check(spec: &Spec, g: &PdGains, x: &Matrix6<f64>, solved: &Solved) -> Report {
    let vars = &solved.vars;
    let mut failures = Vec::new();
    let mut lmi_min_eigs = Vec::new();
    for c in &solved.checks {
        let f = (c.f)(&solved.scaled);
        let sym = (&f + f.transpose()) * 0.5;
        let min = sym.clone().symmetric_eigen().eigenvalues.min();
        if min < -CHECK_TOL * (1.0 + sym.norm()) {
            failures.push(format!("LMI {} has eigenvalue {min:e}", c.name));
        }
        lmi_min_eigs.push((c.name.to_string(), min));
    }
    let poles = check::poles(g);
    if poles.is_empty() {
        failures.push("the closed-loop poles could not be computed".to_string());
    }
    let tol = 1e-6;
    for p in &poles {
        if let Some(a) = spec.decay_rate
            && p.re > -a + tol * (1.0 + a)
        {
            failures.push(format!("pole {p} is right of −decay_rate = {}", -a));
        }
        if p.re >= 0.0 {
            failures.push(format!("pole {p} is unstable"));
        }
        if let Some(h) = spec.max_decay_rate
            && p.re < -h - tol * (1.0 + h)
        {
            failures.push(format!("pole {p} is left of −max_decay_rate = {}", -h));
        }
        if let (Some(c), Some(r)) = (spec.disk_center, spec.disk_radius)
            && (p - Complex::new(c, 0.0)).norm() > r * (1.0 + tol)
        {
            failures.push(format!(
                "pole {p} is outside the disk (centre {c}, radius {r})"
            ));
        }
        if let Some(z) = spec.min_damping {
            let damping = -p.re / p.norm();
            if damping < z - tol {
                failures.push(format!("pole {p} has damping {damping:.6} < {z}"));
            }
        }
    }
    let (hinf, _) = check::hinf_norm(g);
    if spec.hinf && hinf > vars.gamma * (1.0 + 1e-6) + 1e-9 {
        failures.push(format!(
            "H∞ norm {hinf} exceeds the solver's γ = {}",
            vars.gamma
        ));
    }
    let bound = check::ellipsoid_input_bound(g, x);
    let radius = check::ellipsoid_inner_radius(x);
    if let Some(umax) = spec.max_input
        && bound > umax * (1.0 + 1e-6)
    {
        failures.push(format!("input bound {bound} exceeds max_input = {umax}"));
    }
    let holds_ball = !spec.hinf || spec.max_input.is_some();
    if holds_ball && radius < spec.initial_error() * (1.0 - 1e-6) {
        failures.push(format!(
            "the invariant ellipsoid holds only ‖e(0)‖ ≤ {radius}, not {}",
            spec.initial_error()
        ));
    }
    Report {
        poles: poles.iter().map(|p| [p.re, p.im]).collect(),
        lmi_min_eigs,
        hinf_norm_sweep: hinf,
        ellipsoid_input_bound: bound,
        ellipsoid_inner_radius: radius,
        failures,
    }
}
