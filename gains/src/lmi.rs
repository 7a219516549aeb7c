//! A small LMI layer over clarabel. Decision variables are a symmetric X (n × n), optionally
//! M (r × n) and up to two scalars (κ, γ). Every constraint is written as a closure returning a
//! symmetric matrix that must be ⪰ 0; being affine in the variables, its coefficients are read
//! off by evaluating it at 0 and at each unit vector, so the solver sees exactly the matrices
//! the independent check evaluates later.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::DMatrix;

/// Values of the decision variables.
#[derive(Clone, Debug)]
pub(crate) struct Vars {
    /// X = Xᵀ.
    pub x: DMatrix<f64>,
    /// M.
    pub m: DMatrix<f64>,
    /// κ (bound on ‖u‖²) when present.
    pub kappa: f64,
    /// γ (H∞ bound) when present.
    pub gamma: f64,
}

/// Shapes of the decision variables.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Layout {
    /// Size of X.
    pub n: usize,
    /// Rows of M (0: no M).
    pub rows: usize,
}

impl Layout {
    fn sym(&self) -> usize {
        self.n * (self.n + 1) / 2
    }
    /// Number of scalar unknowns: X, M, κ, γ.
    pub fn count(&self) -> usize {
        self.sym() + self.rows * self.n + 2
    }
    /// Index of κ.
    pub fn kappa(&self) -> usize {
        self.count() - 2
    }
    /// Index of γ.
    pub fn gamma(&self) -> usize {
        self.count() - 1
    }
    pub fn unpack(&self, v: &[f64]) -> Vars {
        let n = self.n;
        let mut x = DMatrix::zeros(n, n);
        let mut k = 0;
        for j in 0..n {
            for i in 0..=j {
                x[(i, j)] = v[k];
                x[(j, i)] = v[k];
                k += 1;
            }
        }
        let m = DMatrix::from_fn(self.rows, n, |i, j| v[self.sym() + i * n + j]);
        Vars {
            x,
            m,
            kappa: v[self.kappa()],
            gamma: v[self.gamma()],
        }
    }
}

/// F(vars), affine in the variables.
pub(crate) type AffineFn = Box<dyn Fn(&Vars) -> DMatrix<f64>>;

/// A constraint F(vars) ⪰ 0 with the spec it encodes.
pub(crate) struct Constraint {
    /// The spec (for messages).
    pub name: &'static str,
    /// F, affine in the variables.
    pub f: AffineFn,
}

/// Solver answer.
pub(crate) struct Solution {
    pub vars: Vars,
    pub status: SolverStatus,
    pub solve_time_s: f64,
}

/// Clarabel's PSD-triangle vectorisation: upper triangle column by column, off-diagonals ×√2.
fn svec(m: &DMatrix<f64>, out: &mut Vec<f64>) {
    let s2 = std::f64::consts::SQRT_2;
    for j in 0..m.ncols() {
        for i in 0..=j {
            out.push(if i == j {
                m[(i, j)]
            } else {
                s2 * 0.5 * (m[(i, j)] + m[(j, i)])
            });
        }
    }
}

/// Minimises `cost · v` subject to every constraint ⪰ 0.
pub(crate) fn solve(
    layout: Layout,
    constraints: &[Constraint],
    cost: &[f64],
) -> Result<Solution, String> {
    let nv = layout.count();
    let zero = vec![0.0; nv];
    let (mut rows, mut cols, mut vals, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut cones = Vec::new();
    let mut unit = zero.clone();
    let mut f0v = Vec::new();
    let mut fiv = Vec::new();
    for c in constraints {
        let f0 = (c.f)(&layout.unpack(&zero));
        let dim = f0.nrows();
        f0v.clear();
        svec(&f0, &mut f0v);
        let base = b.len();
        for j in 0..nv {
            unit[j] = 1.0;
            let fi = (c.f)(&layout.unpack(&unit)) - &f0;
            unit[j] = 0.0;
            fiv.clear();
            svec(&fi, &mut fiv);
            for (r, v) in fiv.iter().enumerate() {
                if *v != 0.0 {
                    // s = b − A v ∈ K with s = svec(F0 + Σ vᵢ Fᵢ)
                    rows.push(base + r);
                    cols.push(j);
                    vals.push(-*v);
                }
            }
        }
        b.extend_from_slice(&f0v);
        cones.push(if dim == 1 {
            SupportedConeT::NonnegativeConeT(1)
        } else {
            SupportedConeT::PSDTriangleConeT(dim)
        });
    }
    let a = CscMatrix::new_from_triplets(b.len(), nv, rows, cols, vals);
    let p = CscMatrix::zeros((nv, nv));
    // tighter than clarabel's 1e-8 defaults: the answer must pass an independent eigenvalue
    // check, and "almost solved" answers are accepted only when they do
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(200)
        .time_limit(10.0)
        .tol_feas(1e-10)
        .tol_gap_abs(1e-10)
        .tol_gap_rel(1e-10)
        .build()
        .map_err(|e| format!("solver settings: {e:?}"))?;
    let mut solver = DefaultSolver::new(&p, cost, &a, &b, &cones, settings)
        .map_err(|e| format!("solver setup: {e:?}"))?;
    solver.solve();
    Ok(Solution {
        vars: layout.unpack(&solver.solution.x),
        status: solver.solution.status,
        solve_time_s: solver.solution.solve_time,
    })
}

/// Limits OpenBLAS to one thread: solve times on 2 shared cores are steadier and faster.
pub(crate) fn single_threaded_blas() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        unsafe extern "C" {
            fn openblas_set_num_threads(n: std::ffi::c_int);
        }
        // SAFETY: an OpenBLAS entry point taking a plain int; the library is linked by
        // openblas-src with the `system` feature.
        unsafe { openblas_set_num_threads(1) };
    });
}
