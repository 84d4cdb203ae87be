//! `learner solve`: one KL-constrained LQR update of a linear-Gaussian controller from a JSON problem.
//!
//! Input keys (row-major nested arrays, names of `shared/fixtures/README.md`):
//! `prev/K` (T×dU×dX), `prev/k` (T×dU), `prev/pol_covar` (T×dU×dU), optional
//! `prev/chol_pol_covar` and `prev/inv_pol_covar` (computed from `prev/pol_covar` when absent),
//! `traj_info/Cm` (T×n×n, n = dX+dU), `traj_info/cv` (T×n), `traj_info/cc` (T),
//! `traj_info/x0mu` (dX), `traj_info/x0sigma` (dX×dX), `traj_info/dynamics/Fm` (T×dX×n),
//! `traj_info/dynamics/fv` (T×dX), `traj_info/dynamics/dyn_covar` (T×dX×dX).
//! Optional numbers: `eta` (one pass at this η), else the η search with `kl_step` (0.2),
//! `step_mult` (1) and `eta0` (1); optional `eta_search` (`"gps"`, the default, or
//! `"log_secant"`); optional torque limits `action_limits/lo`, `action_limits/hi` (dU).
//!
//! Output keys: `new/K`, `new/k`, `new/pol_covar`, `new/chol_pol_covar`, `new/inv_pol_covar`,
//! `forward/mu`, `forward/sigma`, `eta`, `next_eta`, `kl`, `epsilon`, `expected_cost`, `status`,
//! `backward_passes`, `solve_ms` (time in the solver, I/O excluded).

use std::path::PathBuf;
use std::time::Instant;

use nalgebra::DMatrix;

use crate::json_io::{InputError, JsonProblem, JsonWriter};
use learner_core::traj_opt::TrajOptError;
use learner_core::traj_opt::lg_update::{
    ActionLimits, CostExpansion, EtaSearch, LgUpdate, LgUpdateReport, LgUpdateSettings,
    LinearGaussianController, LinearGaussianDynamics, PSD_TOL, TrajInfo,
};
use learner_core::traj_opt::linalg::{
    cholesky_in_place, cholesky_solve_columns, is_psd, symmetrize,
};

/// Arguments of `learner solve`.
#[derive(Debug, clap::Args)]
pub struct SolveArgs {
    /// The JSON problem (key names of the fixture README: `prev/*`, `traj_info/*`, optional `eta`).
    #[arg(long)]
    pub input: PathBuf,
    /// Where to write the JSON result (stdout when absent).
    #[arg(long)]
    pub output: Option<PathBuf>,
}

/// A parsed `solve` problem.
#[derive(Debug, Clone)]
pub struct SolveProblem {
    /// The previous controller (the KL anchor).
    pub prev: LinearGaussianController,
    /// Dynamics, cost, initial state.
    pub info: TrajInfo,
    /// `Some(η)`: one pass at η; `None`: the η search.
    pub eta: Option<f64>,
    /// Start of the η search.
    pub eta0: f64,
    /// Update settings (`kl_step`, `step_mult`, limits).
    pub settings: LgUpdateSettings,
}

fn psd_check(key: &str, ms: &[DMatrix<f64>]) -> Result<(), InputError> {
    for (t, m) in ms.iter().enumerate() {
        if !is_psd(m, PSD_TOL) {
            return Err(InputError::Invalid {
                key: key.into(),
                reason: format!("entry {t} is not a symmetric positive semi-definite matrix"),
            });
        }
    }
    Ok(())
}

fn positive(key: &str, x: f64) -> Result<f64, InputError> {
    if x > 0.0 {
        Ok(x)
    } else {
        Err(InputError::Invalid {
            key: key.into(),
            reason: format!("expected a number > 0, got {x}"),
        })
    }
}

/// Reads a `solve` problem; every failure names the key and the expected shape.
pub fn problem_from_json(p: &JsonProblem) -> Result<SolveProblem, InputError> {
    let shape = p.shape_of("prev/K")?;
    let (t, du, dx) = match shape.as_slice() {
        [t, du, dx] if *t > 0 && *du > 0 && *dx > 0 => (*t, *du, *dx),
        _ => {
            return Err(InputError::Shape {
                key: "prev/K".into(),
                expected: crate::json_io::Shape(vec![0, 0, 0]),
                got: format!("shape {shape:?} (expected T×dU×dX, all ≥ 1)"),
            });
        }
    };
    let n = dx + du;
    let feedback = p.matrices("prev/K", Some(t), du, dx)?;
    let feedforward = p.vectors("prev/k", Some(t), du)?;
    let pol_covar = p.matrices("prev/pol_covar", Some(t), du, du)?;
    psd_check("prev/pol_covar", &pol_covar)?;
    let chol = if p.has("prev/chol_pol_covar") {
        let c = p.matrices("prev/chol_pol_covar", Some(t), du, du)?;
        for (i, r) in c.iter().enumerate() {
            if !(0..du).all(|a| r[(a, a)] > 0.0 && (0..a).all(|b| r[(a, b)] == 0.0)) {
                return Err(InputError::Invalid {
                    key: "prev/chol_pol_covar".into(),
                    reason: format!("entry {i} is not upper triangular with a positive diagonal"),
                });
            }
        }
        Some(c)
    } else {
        None
    };
    let inv = if p.has("prev/inv_pol_covar") {
        let c = p.matrices("prev/inv_pol_covar", Some(t), du, du)?;
        psd_check("prev/inv_pol_covar", &c)?;
        Some(c)
    } else {
        None
    };
    let mut chol_v = Vec::with_capacity(t);
    let mut inv_v = Vec::with_capacity(t);
    for (i, s) in pol_covar.iter().enumerate() {
        let mut l = s.clone();
        if !cholesky_in_place(&mut l, du) {
            return Err(InputError::Invalid {
                key: "prev/pol_covar".into(),
                reason: format!("entry {i} is singular (a positive definite covariance is needed)"),
            });
        }
        let mut si = DMatrix::identity(du, du);
        cholesky_solve_columns(&l, du, &mut si);
        symmetrize(&mut si);
        chol_v.push(l.transpose());
        inv_v.push(si);
    }
    let prev = LinearGaussianController {
        feedback,
        feedforward,
        pol_covar,
        chol_pol_covar: chol.unwrap_or(chol_v),
        inv_pol_covar: inv.unwrap_or(inv_v),
    };
    let cm = p.matrices("traj_info/Cm", Some(t), n, n)?;
    let cv = p.vectors("traj_info/cv", Some(t), n)?;
    let (_, cc) = p.array("traj_info/cc", &[Some(t)])?;
    let x0mu = p.vector("traj_info/x0mu", dx)?;
    let x0sigma = p.matrix("traj_info/x0sigma", dx, dx)?;
    psd_check("traj_info/x0sigma", std::slice::from_ref(&x0sigma))?;
    let fm = p.matrices("traj_info/dynamics/Fm", Some(t), dx, n)?;
    let fv = p.vectors("traj_info/dynamics/fv", Some(t), dx)?;
    let dyn_covar = p.matrices("traj_info/dynamics/dyn_covar", Some(t), dx, dx)?;
    psd_check("traj_info/dynamics/dyn_covar", &dyn_covar)?;
    let info = TrajInfo {
        dynamics: LinearGaussianDynamics { fm, fv, dyn_covar },
        cost: CostExpansion { cm, cv, cc },
        x0mu,
        x0sigma,
    };
    let eta = p
        .opt_scalar("eta")?
        .map(|e| positive("eta", e))
        .transpose()?;
    let eta0 = positive("eta0", p.opt_scalar("eta0")?.unwrap_or(1.0))?;
    let mut settings = LgUpdateSettings {
        kl_step: positive("kl_step", p.opt_scalar("kl_step")?.unwrap_or(0.2))?,
        step_mult: positive("step_mult", p.opt_scalar("step_mult")?.unwrap_or(1.0))?,
        ..LgUpdateSettings::default()
    };
    settings.eta_search = match p.opt_str("eta_search")? {
        None | Some("gps") => EtaSearch::Gps,
        Some("log_secant") => EtaSearch::LogSecant,
        Some(other) => {
            return Err(InputError::Invalid {
                key: "eta_search".into(),
                reason: format!("expected \"gps\" or \"log_secant\", got {other:?}"),
            });
        }
    };
    match (p.has("action_limits/lo"), p.has("action_limits/hi")) {
        (false, false) => {}
        (true, true) => {
            let lo = p.vector("action_limits/lo", du)?;
            let hi = p.vector("action_limits/hi", du)?;
            if lo.iter().zip(hi.iter()).any(|(l, h)| l > h) {
                return Err(InputError::Invalid {
                    key: "action_limits/lo".into(),
                    reason: "every lower limit must be ≤ the upper limit in action_limits/hi"
                        .into(),
                });
            }
            settings.action_limits = Some(ActionLimits { lo, hi });
        }
        (true, false) => {
            return Err(InputError::Missing {
                key: "action_limits/hi".into(),
                expected: format!("{du} (with action_limits/lo)"),
            });
        }
        (false, true) => {
            return Err(InputError::Missing {
                key: "action_limits/lo".into(),
                expected: format!("{du} (with action_limits/hi)"),
            });
        }
    }
    Ok(SolveProblem {
        prev,
        info,
        eta,
        eta0,
        settings,
    })
}

fn invalid(e: TrajOptError) -> InputError {
    InputError::Invalid {
        key: "<problem>".into(),
        reason: e.to_string(),
    }
}

/// Solves a parsed problem; returns the report and the time spent in the solver \[ms\].
pub fn solve_problem(problem: &SolveProblem) -> Result<(LgUpdateReport, f64), InputError> {
    let start = Instant::now();
    let mut solver =
        LgUpdate::new(&problem.prev, &problem.info, problem.settings.clone()).map_err(invalid)?;
    let report = match problem.eta {
        Some(eta) => solver.solve_at(eta),
        None => solver.solve(problem.eta0),
    };
    Ok((report, start.elapsed().as_secs_f64() * 1e3))
}

/// The JSON result of a report.
pub fn report_to_json(report: &LgUpdateReport, solve_ms: f64) -> JsonWriter {
    let mut w = JsonWriter::new();
    let c = &report.controller;
    w.put_matrices("new/K", &c.feedback);
    w.put_vectors("new/k", &c.feedforward);
    w.put_matrices("new/pol_covar", &c.pol_covar);
    w.put_matrices("new/chol_pol_covar", &c.chol_pol_covar);
    w.put_matrices("new/inv_pol_covar", &c.inv_pol_covar);
    w.put_vectors("forward/mu", &report.distribution.mu);
    w.put_matrices("forward/sigma", &report.distribution.sigma);
    w.put_scalar("eta", report.eta);
    w.put_scalar("next_eta", report.next_eta);
    w.put_scalar("kl", report.kl);
    w.put_scalar("epsilon", report.epsilon);
    w.put_scalar("expected_cost", report.expected_cost);
    w.put_str("status", report.status.as_str());
    w.put_scalar("backward_passes", report.backward_passes as f64);
    w.put_scalar("projected_steps", report.projected_steps as f64);
    w.put_scalar("solve_ms", solve_ms);
    w
}

/// Runs `learner solve`.
pub fn run(args: &SolveArgs) -> anyhow::Result<()> {
    let json = JsonProblem::from_file(&args.input)?;
    let problem = problem_from_json(&json)?;
    let (report, ms) = solve_problem(&problem)?;
    report_to_json(&report, ms).write(args.output.as_deref())?;
    if !report.status.is_ok() {
        anyhow::bail!("the update failed: {:?}", report.status);
    }
    Ok(())
}
