//! Linear state constraints over the horizon (joint limits and the like) on top of box-DDP.
//!
//! Box-DDP handles the torque limits per step but cannot see state constraints. This module
//! refines its solution by sequential quadratic programming in single-shooting form: at each
//! outer iteration the dynamics and cost are expanded along the nominal trajectory and one sparse
//! QP over the whole horizon is solved with clarabel,
//!
//! ```text
//! min  Σ_t ½ [δx;δu]ᵀ H_t [δx;δu] + g_tᵀ [δx;δu] + ½ ρ |δu|²
//! s.t. δx_{t+1} = f_x δx_t + f_u δu_t,  δx_0 = 0,
//!      lo ≤ ū_t + δu_t ≤ hi,   G (x̄_t + δx_t) ≤ h   (t = 1 … T),
//! ```
//!
//! then the controls `ū + α δu` are rolled out through the nonlinear model with a backtracking
//! line search on the ℓ1 merit `J + ν Σ max(0, G x − h)` (ν from the QP's multipliers). The
//! torque limits stay hard (the rollout clamps); the state constraints hold at convergence to
//! the stated tolerance.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::{DMatrix, DVector};

use super::TrajOptError;
use super::ilqr::{Dynamics, Ilqr, IlqrReport, IlqrSettings};
use crate::cost::Cost;

/// Linear state constraints `G x_t ≤ h` at every step `t = 1 … T`.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearStateConstraint {
    /// `G`, `rows × nx`.
    pub g: DMatrix<f64>,
    /// `h`, length `rows`.
    pub h: DVector<f64>,
}

impl LinearStateConstraint {
    /// Box limits on some state coordinates (joint positions): `lo_i ≤ x_{index_i} ≤ hi_i`
    /// (infinite bounds are skipped).
    pub fn state_box(nx: usize, bounds: &[(usize, f64, f64)]) -> Self {
        let mut rows: Vec<(usize, f64, f64)> = Vec::new();
        for &(i, lo, hi) in bounds {
            if hi.is_finite() {
                rows.push((i, 1.0, hi));
            }
            if lo.is_finite() {
                rows.push((i, -1.0, -lo));
            }
        }
        let mut g = DMatrix::zeros(rows.len(), nx);
        let mut h = DVector::zeros(rows.len());
        for (r, &(i, s, b)) in rows.iter().enumerate() {
            g[(r, i)] = s;
            h[r] = b;
        }
        Self { g, h }
    }

    /// The largest violation `max(0, max_i (G x − h)_i)` over the states `xs[1..]`.
    pub fn max_violation(&self, xs: &[DVector<f64>]) -> f64 {
        xs.iter()
            .skip(1)
            .map(|x| (&self.g * x - &self.h).max().max(0.0))
            .fold(0.0, f64::max)
    }

    fn violation_sum(&self, xs: &[DVector<f64>]) -> f64 {
        xs.iter()
            .skip(1)
            .map(|x| {
                (&self.g * x - &self.h)
                    .iter()
                    .map(|v| v.max(0.0))
                    .sum::<f64>()
            })
            .sum()
    }
}

/// Settings of the state-constrained refinement.
#[derive(Debug, Clone, PartialEq)]
pub struct ConstrainedSettings {
    /// Settings of the box-DDP warm start (its torque limits are used throughout).
    pub ilqr: IlqrSettings,
    /// Maximum SQP iterations (50).
    pub max_iterations: usize,
    /// Converged when `max |δu| · α` falls below this (1e-7) …
    pub step_tolerance: f64,
    /// … and the largest state-constraint violation is below this (1e-7).
    pub violation_tolerance: f64,
    /// Proximal weight ρ on `|δu|²` in the QP (1e-6), keeps it strictly convex.
    pub proximal: f64,
}

impl Default for ConstrainedSettings {
    fn default() -> Self {
        Self {
            ilqr: IlqrSettings::default(),
            max_iterations: 50,
            step_tolerance: 1e-7,
            violation_tolerance: 1e-7,
            proximal: 1e-6,
        }
    }
}

/// How the constrained solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConstrainedStatus {
    /// Steps vanished with the constraints satisfied to tolerance.
    Converged,
    /// The iteration limit was reached.
    MaxIterations,
    /// The QP was infeasible or clarabel failed.
    QpFailed,
    /// No step decreased the merit function.
    LineSearchFailed,
}

/// The result of a constrained solve.
#[derive(Debug, Clone, PartialEq)]
pub struct ConstrainedReport {
    /// How it ended.
    pub status: ConstrainedStatus,
    /// The box-DDP warm start's report.
    pub warm_start: IlqrReport,
    /// SQP iterations run.
    pub iterations: usize,
    /// Final cost.
    pub cost: f64,
    /// Final largest state-constraint violation.
    pub max_violation: f64,
    /// States `x_0 … x_T`.
    pub xs: Vec<DVector<f64>>,
    /// Controls `u_0 … u_{T−1}`.
    pub us: Vec<DVector<f64>>,
}

struct Triplets {
    i: Vec<usize>,
    j: Vec<usize>,
    v: Vec<f64>,
}

impl Triplets {
    fn new() -> Self {
        Self {
            i: Vec::new(),
            j: Vec::new(),
            v: Vec::new(),
        }
    }
    fn push(&mut self, i: usize, j: usize, v: f64) {
        if v != 0.0 {
            self.i.push(i);
            self.j.push(j);
            self.v.push(v);
        }
    }
    fn into_csc(self, m: usize, n: usize) -> CscMatrix<f64> {
        CscMatrix::new_from_triplets(m, n, self.i, self.j, self.v)
    }
}

/// Solves a reach with hard torque limits (box-DDP) and linear state constraints (SQP with
/// clarabel), from `x0` and initial controls `us`.
pub fn solve_constrained<D: Dynamics, C: Cost + ?Sized>(
    model: &D,
    cost: &C,
    x0: &DVector<f64>,
    us: Vec<DVector<f64>>,
    constraint: &LinearStateConstraint,
    settings: &ConstrainedSettings,
) -> Result<ConstrainedReport, TrajOptError> {
    let (nx, nu) = (model.nx(), model.nu());
    if constraint.g.ncols() != nx || constraint.g.nrows() != constraint.h.len() {
        return Err(TrajOptError::Dimension {
            what: "state constraint".into(),
            expected: format!("G: rows×{nx}, h: rows"),
            got: format!(
                "G: {}×{}, h: {}",
                constraint.g.nrows(),
                constraint.g.ncols(),
                constraint.h.len()
            ),
        });
    }
    if constraint
        .g
        .iter()
        .chain(constraint.h.iter())
        .any(|x| !x.is_finite())
    {
        return Err(TrajOptError::NonFinite {
            what: "state constraint".into(),
        });
    }
    let mut ilqr = Ilqr::new(model, cost, x0, us, settings.ilqr.clone())?;
    let warm_start = ilqr.solve();
    let t_len = ilqr.horizon();
    let (lo, hi) = match &settings.ilqr.action_limits {
        Some(l) => (l.lo.clone(), l.hi.clone()),
        None => (
            DVector::from_element(nu, f64::NEG_INFINITY),
            DVector::from_element(nu, f64::INFINITY),
        ),
    };
    let n_u = t_len * nu;
    let n_var = n_u + t_len * nx;
    let du = |t: usize, i: usize| t * nu + i;
    let dx = |t: usize, i: usize| n_u + (t - 1) * nx + i; // t ≥ 1
    let rows_g = constraint.g.nrows();
    let mut nu_merit: f64 = 1.0;
    let mut status = ConstrainedStatus::MaxIterations;
    let mut iterations = 0;
    let merit = |c: f64, xs: &[DVector<f64>], nu_m: f64| c + nu_m * constraint.violation_sum(xs);
    for _ in 0..settings.max_iterations {
        iterations += 1;
        ilqr.calc_diff();
        let (fx, fu) = ilqr.jacobians();
        let cd = ilqr.cost_derivatives();
        // Objective (upper triangle of P).
        let mut p = Triplets::new();
        let mut q = vec![0.0; n_var];
        for t in 0..t_len {
            let (lx, lu, luu, lux) = (&cd.lx[t], &cd.lu[t], &cd.luu[t], &cd.lux[t]);
            for a in 0..nu {
                q[du(t, a)] += lu[a];
                for b in a..nu {
                    p.push(
                        du(t, a),
                        du(t, b),
                        luu[(a, b)] + if a == b { settings.proximal } else { 0.0 },
                    );
                }
            }
            if t >= 1 {
                for a in 0..nx {
                    q[dx(t, a)] += lx[a];
                    for b in a..nx {
                        p.push(dx(t, a), dx(t, b), cd.lxx[t][(a, b)]);
                    }
                    // Cross term ℓ_ux: the u block comes first in the variable order.
                    for b in 0..nu {
                        p.push(du(t, b), dx(t, a), lux[(b, a)]);
                    }
                }
            }
        }
        let (lx, lxx) = (&cd.lx[t_len], &cd.lxx[t_len]);
        for a in 0..nx {
            q[dx(t_len, a)] += lx[a];
            for b in a..nx {
                p.push(dx(t_len, a), dx(t_len, b), lxx[(a, b)]);
            }
        }
        // Constraints: dynamics (zero cone), torque box, state constraints (nonnegative cone).
        let mut a_t = Triplets::new();
        let mut b = Vec::new();
        let mut row = 0;
        for t in 0..t_len {
            for i in 0..nx {
                a_t.push(row, dx(t + 1, i), 1.0);
                if t >= 1 {
                    for j in 0..nx {
                        a_t.push(row, dx(t, j), -fx[t][(i, j)]);
                    }
                }
                for j in 0..nu {
                    a_t.push(row, du(t, j), -fu[t][(i, j)]);
                }
                b.push(0.0);
                row += 1;
            }
        }
        let n_eq = row;
        for t in 0..t_len {
            for i in 0..nu {
                if hi[i].is_finite() {
                    a_t.push(row, du(t, i), 1.0);
                    b.push(hi[i] - ilqr.us[t][i]);
                    row += 1;
                }
                if lo[i].is_finite() {
                    a_t.push(row, du(t, i), -1.0);
                    b.push(ilqr.us[t][i] - lo[i]);
                    row += 1;
                }
            }
        }
        let first_state_row = row;
        for t in 1..=t_len {
            let gx = &constraint.g * &ilqr.xs[t];
            for r in 0..rows_g {
                for j in 0..nx {
                    a_t.push(row, dx(t, j), constraint.g[(r, j)]);
                }
                b.push(constraint.h[r] - gx[r]);
                row += 1;
            }
        }
        let n_rows = row;
        let pm = p.into_csc(n_var, n_var);
        let am = a_t.into_csc(n_rows, n_var);
        let cones = [
            SupportedConeT::ZeroConeT(n_eq),
            SupportedConeT::NonnegativeConeT(n_rows - n_eq),
        ];
        let qp_settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .build()
            .map_err(|e| TrajOptError::Setting {
                name: "clarabel",
                reason: format!("{e:?}"),
            })?;
        let Ok(mut solver) = DefaultSolver::new(&pm, &q, &am, &b, &cones, qp_settings) else {
            status = ConstrainedStatus::QpFailed;
            break;
        };
        solver.solve();
        if !matches!(
            solver.solution.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ) {
            status = ConstrainedStatus::QpFailed;
            break;
        }
        let z = &solver.solution.x;
        let max_dual = solver.solution.z[first_state_row..]
            .iter()
            .fold(0.0_f64, |m, v| m.max(v.abs()));
        nu_merit = nu_merit.max(2.0 * max_dual + 1.0);
        let step: Vec<DVector<f64>> = (0..t_len)
            .map(|t| DVector::from_fn(nu, |i, _| z[du(t, i)]))
            .collect();
        let step_norm = step.iter().map(|s| s.amax()).fold(0.0, f64::max);
        let m0 = merit(ilqr.cost(), &ilqr.xs, nu_merit);
        let viol0 = constraint.max_violation(&ilqr.xs);
        if step_norm < settings.step_tolerance && viol0 < settings.violation_tolerance {
            status = ConstrainedStatus::Converged;
            break;
        }
        let mut accepted = None;
        let mut alpha = 1.0;
        for _ in 0..30 {
            let cand: Vec<DVector<f64>> = ilqr
                .us
                .iter()
                .zip(&step)
                .map(|(u, s)| u + s * alpha)
                .collect();
            let cand: Vec<DVector<f64>> = cand
                .into_iter()
                .map(|u| DVector::from_fn(nu, |i, _| u[i].clamp(lo[i], hi[i])))
                .collect();
            let (xs, c) = ilqr.simulate(&cand);
            if c.is_finite() && merit(c, &xs, nu_merit) < m0 {
                accepted = Some(cand);
                break;
            }
            alpha *= 0.5;
        }
        match accepted {
            Some(us_new) => {
                ilqr.set_controls(&us_new);
                if alpha * step_norm < settings.step_tolerance
                    && constraint.max_violation(&ilqr.xs) < settings.violation_tolerance
                {
                    status = ConstrainedStatus::Converged;
                    break;
                }
            }
            None => {
                status = if viol0 < settings.violation_tolerance {
                    ConstrainedStatus::Converged
                } else {
                    ConstrainedStatus::LineSearchFailed
                };
                break;
            }
        }
    }
    Ok(ConstrainedReport {
        status,
        warm_start,
        iterations,
        cost: ilqr.cost(),
        max_violation: constraint.max_violation(&ilqr.xs),
        xs: ilqr.xs.clone(),
        us: ilqr.us.clone(),
    })
}
