//! The receding-horizon planner: iLQR / box-DDP over the rest of an episode on a time-indexed
//! model, warm-started, with a fixed iteration budget.
//!
//! From `(t0, x_{t0})` it optimises the controls `u_{t0} … u_{T−2}` of an episode of `T` steps
//! against the run's cost over the knots `t0 … T−1` (the run's cost model of the whole episode,
//! `T` knots with the last one terminal, as the known-model baseline uses it: the knots before
//! `t0` are passed but not used), on a [`StepModel`] — `x_{t+1} = f_t(x_t, u_t)` with the step
//! index, because the learned model's per-step fits are time-varying (a
//! [`Dynamics`] without one plugs in through [`TrueModel`]).
//!
//! Each iteration is the iLQR of [`crate::traj_opt::ilqr`] (the same Riccati pass, box QP for
//! the action limits with zero feedback on clamped dimensions, Levenberg–Marquardt schedule,
//! backtracking line search on the closed-loop rollout), run for at most
//! `settings.max_iterations` iterations — the planner's fixed budget: a plan is due every policy
//! step, so it stops where the budget ends, converged or not, with the best trajectory found.
//!
//! # Warm start
//! [`WarmStart::Plan`] rolls the previous plan out *closed loop* from the new state,
//! `u_t = û_t + K_t (x_t − x̂_t)` (clamped): after a push the previous plan's feedback already
//! corrects most of the deviation, and iLQR starts from there; steps the previous plan does not
//! cover start from zero. [`WarmStart::Controls`] is an open-loop start (the base policy's
//! nominal actions for the first plan of an episode).

// Index loops mirror the maths (sums over i, j, k) in the small dense kernels.
#![allow(clippy::needless_range_loop)]

use nalgebra::{DMatrix, DVector};

use super::model::{LearnedModel, LearnedModelWork, ModelUsed};
use super::{MpcError, invalid};
use crate::cost::{Cost, CostData};
use crate::traj_opt::box_qp::BoxQpWorkspace;
use crate::traj_opt::ilqr::{Dynamics, IlqrSettings, IlqrStatus};
use crate::traj_opt::linalg::{
    cholesky_in_place, cholesky_solve_columns, cholesky_solve_many, cholesky_solve_vector,
    symmetrize,
};
use shared_types::{PolicyHeader, PolicyMsg};

/// Time-indexed discrete dynamics `x_{t+1} = f_t(x_t, u_t)` with derivatives.
pub trait StepModel {
    /// The workspace of one evaluation.
    type Data;
    /// State dimension.
    fn nx(&self) -> usize;
    /// Action dimension.
    fn nu(&self) -> usize;
    /// Creates the workspace.
    fn create_data(&self) -> Self::Data;
    /// `x_next = f_t(x, u)`; returns which model answered.
    fn step(
        &self,
        data: &mut Self::Data,
        t: usize,
        x: &DVector<f64>,
        u: &DVector<f64>,
        x_next: &mut DVector<f64>,
    ) -> ModelUsed;
    /// [`step`](Self::step), and `f_x`, `f_u` at `(x, u)` too when the model gets them with the
    /// prediction at no extra cost (returns `true` then): the learned model's prediction *is* its
    /// local linear model, so a rollout linearises the trajectory it produces for free.
    #[allow(clippy::too_many_arguments)]
    fn step_linearized(
        &self,
        data: &mut Self::Data,
        t: usize,
        x: &DVector<f64>,
        u: &DVector<f64>,
        x_next: &mut DVector<f64>,
        _fx: &mut DMatrix<f64>,
        _fu: &mut DMatrix<f64>,
    ) -> (ModelUsed, bool) {
        (self.step(data, t, x, u, x_next), false)
    }
    /// `f_x` (`nx×nx`) and `f_u` (`nx×nu`) of `f_t` at `(x, u)`; returns which model answered.
    fn linearize(
        &self,
        data: &mut Self::Data,
        t: usize,
        x: &DVector<f64>,
        u: &DVector<f64>,
        fx: &mut DMatrix<f64>,
        fu: &mut DMatrix<f64>,
    ) -> ModelUsed;
}

impl StepModel for LearnedModel {
    type Data = LearnedModelWork;
    fn nx(&self) -> usize {
        self.dx()
    }
    fn nu(&self) -> usize {
        self.du()
    }
    fn create_data(&self) -> LearnedModelWork {
        self.work()
    }
    fn step(
        &self,
        data: &mut LearnedModelWork,
        t: usize,
        x: &DVector<f64>,
        u: &DVector<f64>,
        x_next: &mut DVector<f64>,
    ) -> ModelUsed {
        self.predict(data, t, x, u, x_next)
    }
    fn step_linearized(
        &self,
        data: &mut LearnedModelWork,
        t: usize,
        x: &DVector<f64>,
        u: &DVector<f64>,
        x_next: &mut DVector<f64>,
        fx: &mut DMatrix<f64>,
        fu: &mut DMatrix<f64>,
    ) -> (ModelUsed, bool) {
        let used = self.predict(data, t, x, u, x_next);
        split_fm(data.fm(), fx, fu);
        (used, true)
    }
    fn linearize(
        &self,
        data: &mut LearnedModelWork,
        t: usize,
        x: &DVector<f64>,
        u: &DVector<f64>,
        fx: &mut DMatrix<f64>,
        fu: &mut DMatrix<f64>,
    ) -> ModelUsed {
        let used = self.linear_at(data, t, x, u);
        split_fm(data.fm(), fx, fu);
        used
    }
}

/// `F = [f_x f_u]` (`nx×(nx+nu)`, column-major) into `fx`, `fu`: the two blocks are the first
/// `nx²` and the next `nx·nu` numbers of its storage (slice copies: a column view's `copy_from`
/// goes element by element).
fn split_fm(fm: &DMatrix<f64>, fx: &mut DMatrix<f64>, fu: &mut DMatrix<f64>) {
    let (a, b) = fm.as_slice().split_at(fx.len());
    fx.as_mut_slice().copy_from_slice(a);
    fu.as_mut_slice().copy_from_slice(b);
}

/// A time-invariant [`Dynamics`] (the simulator's model: the yardstick) as a [`StepModel`].
#[derive(Debug, Clone, Copy)]
pub struct TrueModel<'a, D: Dynamics>(pub &'a D);

impl<D: Dynamics> StepModel for TrueModel<'_, D> {
    type Data = D::Data;
    fn nx(&self) -> usize {
        self.0.nx()
    }
    fn nu(&self) -> usize {
        self.0.nu()
    }
    fn create_data(&self) -> D::Data {
        self.0.create_data()
    }
    fn step(
        &self,
        data: &mut D::Data,
        _t: usize,
        x: &DVector<f64>,
        u: &DVector<f64>,
        x_next: &mut DVector<f64>,
    ) -> ModelUsed {
        self.0.calc(data, x, u, x_next);
        ModelUsed::True
    }
    fn linearize(
        &self,
        data: &mut D::Data,
        _t: usize,
        x: &DVector<f64>,
        u: &DVector<f64>,
        fx: &mut DMatrix<f64>,
        fu: &mut DMatrix<f64>,
    ) -> ModelUsed {
        self.0.calc_diff(data, x, u, fx, fu);
        ModelUsed::True
    }
}

/// A plan: the re-optimised rest of an episode from step `t0`.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The first step planned.
    pub t0: usize,
    /// The episode horizon `T`.
    pub horizon: usize,
    /// Predicted states `x̂_{t0} … x̂_{T−1}` (`T − t0`).
    pub xs: Vec<DVector<f64>>,
    /// Controls `û_{t0} … û_{T−2}` (`T − 1 − t0`).
    pub us: Vec<DVector<f64>>,
    /// Feedback gains `K_{t0} … K_{T−2}` (`nu×nx`), of the last backward pass.
    pub feedback: Vec<DMatrix<f64>>,
    /// The run's cost of knots `t0 … T−1` along `xs`, `us` under the model.
    pub cost: f64,
    /// iLQR iterations run.
    pub iterations: usize,
    /// How the solve ended (`MaxIterations`: the budget ran out).
    pub status: IlqrStatus,
    /// Line-search rollouts run (each a pass of the model and the cost over the plan).
    pub rollouts: usize,
    /// Which model predicted each transition `t0 … T−2` of `xs`.
    pub models: Vec<ModelUsed>,
}

impl Plan {
    /// `x̂_t` for absolute step `t`, if the plan covers it.
    pub fn x_at(&self, t: usize) -> Option<&DVector<f64>> {
        t.checked_sub(self.t0).and_then(|i| self.xs.get(i))
    }
    /// `û_t` for absolute step `t`, if the plan has a control there.
    pub fn u_at(&self, t: usize) -> Option<&DVector<f64>> {
        t.checked_sub(self.t0).and_then(|i| self.us.get(i))
    }
    /// `K_t` for absolute step `t`, if the plan has a control there.
    pub fn k_at(&self, t: usize) -> Option<&DMatrix<f64>> {
        t.checked_sub(self.t0).and_then(|i| self.feedback.get(i))
    }
    /// How many transitions each model predicted: (step fit, mixture, true).
    pub fn model_counts(&self) -> (usize, usize, usize) {
        let c = |m| self.models.iter().filter(|x| **x == m).count();
        (
            c(ModelUsed::StepFit),
            c(ModelUsed::Mixture),
            c(ModelUsed::True),
        )
    }
}

/// Where a plan starts from.
#[derive(Debug, Clone, Copy)]
pub enum WarmStart<'a> {
    /// Open loop: `u_{t0}, u_{t0+1}, …` (missing ones zero).
    Controls(&'a [DVector<f64>]),
    /// The previous plan rolled out closed loop from the new state (see the module doc).
    Plan(&'a Plan),
}

/// The planner with its buffers, for one model, cost and horizon (reused plan after plan).
pub struct Planner<'a, M: StepModel, C: Cost + ?Sized> {
    model: &'a M,
    cost_model: &'a C,
    settings: IlqrSettings,
    data: M::Data,
    horizon: usize,
    nx: usize,
    nu: usize,
    lo: DVector<f64>,
    hi: DVector<f64>,
    xs: Vec<DVector<f64>>,
    us: Vec<DVector<f64>>,
    new_xs: Vec<DVector<f64>>,
    new_us: Vec<DVector<f64>>,
    models: Vec<ModelUsed>,
    new_models: Vec<ModelUsed>,
    fx: Vec<DMatrix<f64>>,
    fu: Vec<DMatrix<f64>>,
    new_fx: Vec<DMatrix<f64>>,
    new_fu: Vec<DMatrix<f64>>,
    /// `fx`, `fu` hold the nominal's linearisation (from its rollout, or computed).
    lin_valid: bool,
    rollouts: usize,
    /// `cd` holds the nominal's cost derivatives.
    diff_valid: bool,
    kfb: Vec<DMatrix<f64>>,
    kff: Vec<DVector<f64>>,
    cd: CostData,
    cd_trial: CostData,
    cost: f64,
    mu: f64,
    dmu: f64,
    dv: (f64, f64),
    vx: DVector<f64>,
    vxx: DMatrix<f64>,
    qx: DVector<f64>,
    qu: DVector<f64>,
    qxx: DMatrix<f64>,
    quu: DMatrix<f64>,
    qux: DMatrix<f64>,
    vfx: DMatrix<f64>,
    vfu: DMatrix<f64>,
    w: DMatrix<f64>,
    chol: DMatrix<f64>,
    tmp_u: DVector<f64>,
    col: Vec<f64>,
    lo_t: DVector<f64>,
    hi_t: DVector<f64>,
    dx: DVector<f64>,
    box_ws: BoxQpWorkspace,
}

impl<'a, M: StepModel, C: Cost + ?Sized> Planner<'a, M, C> {
    /// A planner for episodes of `horizon` steps (`T ≥ 2`) of `model` under `cost` (the run's
    /// cost of `T` knots); `settings.max_iterations` is the per-plan budget,
    /// `settings.action_limits` the limits.
    pub fn new(
        model: &'a M,
        cost: &'a C,
        horizon: usize,
        settings: IlqrSettings,
    ) -> Result<Self, MpcError> {
        let (nx, nu) = (model.nx(), model.nu());
        settings.validate(nu)?;
        if horizon < 2 {
            return Err(invalid("horizon", format!("{horizon} (need at least 2)")));
        }
        let (lo, hi) = match &settings.action_limits {
            Some(l) => (l.lo.clone(), l.hi.clone()),
            None => (
                DVector::from_element(nu, f64::NEG_INFINITY),
                DVector::from_element(nu, f64::INFINITY),
            ),
        };
        let steps = horizon - 1;
        Ok(Self {
            model,
            cost_model: cost,
            data: model.create_data(),
            horizon,
            nx,
            nu,
            lo,
            hi,
            xs: vec![DVector::zeros(nx); horizon],
            us: vec![DVector::zeros(nu); steps],
            new_xs: vec![DVector::zeros(nx); horizon],
            new_us: vec![DVector::zeros(nu); steps],
            models: vec![ModelUsed::True; steps],
            new_models: vec![ModelUsed::True; steps],
            fx: vec![DMatrix::zeros(nx, nx); steps],
            fu: vec![DMatrix::zeros(nx, nu); steps],
            new_fx: vec![DMatrix::zeros(nx, nx); steps],
            new_fu: vec![DMatrix::zeros(nx, nu); steps],
            lin_valid: false,
            rollouts: 0,
            diff_valid: false,
            kfb: vec![DMatrix::zeros(nu, nx); steps],
            kff: vec![DVector::zeros(nu); steps],
            cd: cost.create_data(horizon, nx, nu),
            cd_trial: cost.create_data(horizon, nx, nu),
            cost: 0.0,
            mu: settings.mu_init,
            dmu: 1.0,
            dv: (0.0, 0.0),
            vx: DVector::zeros(nx),
            vxx: DMatrix::zeros(nx, nx),
            qx: DVector::zeros(nx),
            qu: DVector::zeros(nu),
            qxx: DMatrix::zeros(nx, nx),
            quu: DMatrix::zeros(nu, nu),
            qux: DMatrix::zeros(nu, nx),
            vfx: DMatrix::zeros(nx, nx),
            vfu: DMatrix::zeros(nx, nu),
            w: DMatrix::zeros(nu, nx),
            chol: DMatrix::zeros(nu, nu),
            tmp_u: DVector::zeros(nu),
            col: vec![0.0; nu * nx],
            lo_t: DVector::zeros(nu),
            hi_t: DVector::zeros(nu),
            dx: DVector::zeros(nx),
            box_ws: BoxQpWorkspace::new(nu),
            settings,
        })
    }

    /// The horizon `T`.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// The settings.
    pub fn settings(&self) -> &IlqrSettings {
        &self.settings
    }

    /// Plans steps `t0 … T−1` from `x0 = x_{t0}` (`t0 < T`), starting from `warm`, with at
    /// most `settings.max_iterations` iterations. At `t0 = T − 1` there is nothing to optimise:
    /// the plan is the state alone (0 iterations).
    pub fn plan(
        &mut self,
        t0: usize,
        x0: &DVector<f64>,
        warm: WarmStart<'_>,
    ) -> Result<Plan, MpcError> {
        self.plan_with_budget(t0, x0, warm, self.settings.max_iterations)
    }

    /// [`plan`](Self::plan) with another iteration budget (≥ 1).
    pub fn plan_with_budget(
        &mut self,
        t0: usize,
        x0: &DVector<f64>,
        warm: WarmStart<'_>,
        budget: usize,
    ) -> Result<Plan, MpcError> {
        let t_len = self.horizon;
        if t0 >= t_len {
            return Err(invalid(
                "t0",
                format!("{t0}: beyond the last step T − 1 = {}", t_len - 1),
            ));
        }
        if x0.len() != self.nx || x0.iter().any(|v| !v.is_finite()) {
            return Err(invalid(
                "x0",
                format!("need {} finite numbers, got {}", self.nx, x0.len()),
            ));
        }
        if budget == 0 {
            return Err(invalid("budget", "need at least one iteration"));
        }
        if let WarmStart::Plan(p) = warm
            && (p.horizon != t_len || p.xs.first().is_some_and(|x| x.len() != self.nx))
        {
            return Err(invalid(
                "warm start",
                format!("a plan of horizon {}, the planner's is {t_len}", p.horizon),
            ));
        }
        // The knots before t0 are only padding for the cost model (which needs all T knots for
        // its time profile): x_{t0} and zero controls.
        for t in 0..=t0 {
            self.xs[t].copy_from(x0);
            self.new_xs[t].copy_from(x0);
        }
        for t in 0..t0 {
            self.us[t].fill(0.0);
            self.new_us[t].fill(0.0);
        }
        if t0 + 1 == t_len {
            // The last step alone: nothing to optimise (its action moves no state the episode
            // sees; the plan's row holds û = 0, K = 0).
            self.cost_model
                .calc_diff_from(&mut self.cd_trial, &self.xs, &self.us, t0);
            return Ok(Plan {
                t0,
                horizon: t_len,
                xs: vec![x0.clone()],
                us: Vec::new(),
                feedback: Vec::new(),
                cost: self.cd_trial.l[t0],
                iterations: 0,
                status: IlqrStatus::Converged,
                rollouts: 0,
                models: Vec::new(),
            });
        }
        self.rollouts = 0;
        let mut lin_all = true;
        for t in t0..t_len - 1 {
            let u = &mut self.us[t];
            match warm {
                WarmStart::Controls(c) => match c.get(t - t0).filter(|v| v.len() == self.nu) {
                    Some(v) => u.copy_from(v),
                    None => u.fill(0.0),
                },
                WarmStart::Plan(p) => match (p.u_at(t), p.k_at(t), p.x_at(t)) {
                    (Some(uh), Some(k), Some(xh)) => {
                        self.dx.copy_from(&self.xs[t]);
                        self.dx -= xh;
                        u.copy_from(uh);
                        u.gemv(1.0, k, &self.dx, 1.0);
                    }
                    _ => u.fill(0.0),
                },
            }
            for i in 0..self.nu {
                u[i] = u[i].clamp(self.lo[i], self.hi[i]);
            }
            let (head, tail) = self.xs.split_at_mut(t + 1);
            let (used, lin) = self.model.step_linearized(
                &mut self.data,
                t,
                &head[t],
                &self.us[t],
                &mut tail[0],
                &mut self.fx[t],
                &mut self.fu[t],
            );
            self.models[t] = used;
            lin_all &= lin;
        }
        self.lin_valid = lin_all;
        // The derivatives with the values: the run's costs compute both in one pass anyway.
        self.cost_model
            .calc_diff_from(&mut self.cd, &self.xs, &self.us, t0);
        self.diff_valid = true;
        self.cost = self.cd.l[t0..].iter().sum();
        self.mu = self.settings.mu_init;
        self.dmu = 1.0;
        for k in &mut self.kfb[t0..] {
            k.fill(0.0);
        }
        let mut iterations = 0;
        let mut status = IlqrStatus::MaxIterations;
        if !self.cost.is_finite() {
            status = IlqrStatus::NonFinite;
        } else {
            while iterations < budget {
                iterations += 1;
                match self.iterate(t0) {
                    Ok(true) => {
                        status = IlqrStatus::Converged;
                        break;
                    }
                    Ok(false) => {}
                    Err(s) => {
                        status = s;
                        break;
                    }
                }
            }
        }
        Ok(Plan {
            t0,
            horizon: t_len,
            xs: self.xs[t0..].to_vec(),
            us: self.us[t0..].to_vec(),
            feedback: self.kfb[t0..].to_vec(),
            cost: self.cost,
            iterations,
            status,
            rollouts: self.rollouts,
            models: self.models[t0..].to_vec(),
        })
    }

    fn increase_mu(&mut self) {
        let f = self.settings.mu_factor;
        self.dmu = (self.dmu * f).max(f);
        self.mu = (self.mu * self.dmu).max(self.settings.mu_min);
    }

    fn decrease_mu(&mut self) {
        let f = self.settings.mu_factor;
        self.dmu = (self.dmu / f).min(1.0 / f);
        self.mu *= self.dmu;
        if self.mu < self.settings.mu_min {
            self.mu = 0.0;
        }
    }

    /// One iteration; `Ok(true)` when converged.
    fn iterate(&mut self, t0: usize) -> Result<bool, IlqrStatus> {
        let t_len = self.horizon;
        if !self.lin_valid {
            for t in t0..t_len - 1 {
                self.model.linearize(
                    &mut self.data,
                    t,
                    &self.xs[t],
                    &self.us[t],
                    &mut self.fx[t],
                    &mut self.fu[t],
                );
            }
            self.lin_valid = true;
        }
        if !self.diff_valid {
            self.cost_model
                .calc_diff_from(&mut self.cd, &self.xs, &self.us, t0);
            self.diff_valid = true;
        }
        loop {
            if self.backward(t0) {
                break;
            }
            self.increase_mu();
            if self.mu > self.settings.mu_max {
                return Err(IlqrStatus::RegularizationLimit);
            }
        }
        let steps = (t_len - 1 - t0) as f64;
        let g: f64 = (t0..t_len - 1)
            .map(|t| {
                (0..self.nu)
                    .map(|i| self.kff[t][i].abs() / (self.us[t][i].abs() + 1.0))
                    .fold(0.0, f64::max)
            })
            .sum::<f64>()
            / steps;
        if g < self.settings.gradient_tolerance {
            self.decrease_mu();
            return Ok(true);
        }
        for ai in 0..self.settings.alphas.len() {
            let alpha = self.settings.alphas[ai];
            let (new_cost, lin) = self.rollout(t0, alpha);
            if !new_cost.is_finite() {
                continue;
            }
            let expected = -alpha * (self.dv.0 + alpha * self.dv.1);
            let actual = self.cost - new_cost;
            let accept = if expected > 0.0 {
                actual / expected > self.settings.min_reduction_ratio
            } else {
                actual > 0.0
            };
            if accept {
                std::mem::swap(&mut self.xs, &mut self.new_xs);
                std::mem::swap(&mut self.us, &mut self.new_us);
                std::mem::swap(&mut self.models, &mut self.new_models);
                std::mem::swap(&mut self.fx, &mut self.new_fx);
                std::mem::swap(&mut self.fu, &mut self.new_fu);
                std::mem::swap(&mut self.cd, &mut self.cd_trial);
                self.lin_valid = lin;
                let old = self.cost;
                self.cost = new_cost;
                self.decrease_mu();
                return Ok(actual < self.settings.tolerance * old.abs().max(1e-12));
            }
        }
        self.increase_mu();
        if self.mu > self.settings.mu_max {
            return Err(IlqrStatus::RegularizationLimit);
        }
        Ok(false)
    }

    /// The closed-loop rollout at step `alpha` into the candidate buffers (with its linearisation
    /// when the model gives it, and its cost derivatives); its tail cost, and whether it was
    /// linearised.
    fn rollout(&mut self, t0: usize, alpha: f64) -> (f64, bool) {
        self.rollouts += 1;
        let mut lin_all = true;
        let t_len = self.horizon;
        self.new_xs[t0].copy_from(&self.xs[t0]);
        for t in t0..t_len - 1 {
            let u = &mut self.new_us[t];
            u.copy_from(&self.us[t]);
            u.axpy(alpha, &self.kff[t], 1.0);
            self.dx.copy_from(&self.new_xs[t]);
            self.dx -= &self.xs[t];
            u.gemv(1.0, &self.kfb[t], &self.dx, 1.0);
            for i in 0..self.nu {
                u[i] = u[i].clamp(self.lo[i], self.hi[i]);
            }
            let (head, tail) = self.new_xs.split_at_mut(t + 1);
            let (used, lin) = self.model.step_linearized(
                &mut self.data,
                t,
                &head[t],
                u,
                &mut tail[0],
                &mut self.new_fx[t],
                &mut self.new_fu[t],
            );
            self.new_models[t] = used;
            lin_all &= lin;
        }
        self.cost_model
            .calc_diff_from(&mut self.cd_trial, &self.new_xs, &self.new_us, t0);
        (self.cd_trial.l[t0..].iter().sum(), lin_all)
    }

    /// The Riccati pass over steps `T−2 … t0` at the current μ; false if some `Q_uu + μI` was
    /// not positive definite. The Jaco's sizes (`nx` = 18 or 12, `nu` = 6) run on fixed-size
    /// matrices.
    fn backward(&mut self, t0: usize) -> bool {
        match (self.nx, self.nu) {
            (18, 6) => self.backward_fixed::<18, 6>(t0),
            (12, 6) => self.backward_fixed::<12, 6>(t0),
            _ => self.backward_dynamic(t0),
        }
    }

    /// [`Self::backward`] on fixed-size `NX × NX` / `NU` matrices (unrolled products).
    fn backward_fixed<const NX: usize, const NU: usize>(&mut self, t0: usize) -> bool {
        use nalgebra::{SMatrix, SVector};
        let t_len = self.horizon;
        let mut vx = SVector::<f64, NX>::from_column_slice(self.cd.lx[t_len - 1].as_slice());
        let mut vxx = SMatrix::<f64, NX, NX>::from_column_slice(self.cd.lxx[t_len - 1].as_slice());
        self.dv = (0.0, 0.0);
        for t in (t0..t_len - 1).rev() {
            let cd = &self.cd;
            let fx = SMatrix::<f64, NX, NX>::from_column_slice(self.fx[t].as_slice());
            let fu = SMatrix::<f64, NX, NU>::from_column_slice(self.fu[t].as_slice());
            let qx = SVector::<f64, NX>::from_column_slice(cd.lx[t].as_slice()) + fx.tr_mul(&vx);
            let qu = SVector::<f64, NU>::from_column_slice(cd.lu[t].as_slice()) + fu.tr_mul(&vx);
            let vfx = vxx * fx;
            let vfu = vxx * fu;
            let mut qxx =
                SMatrix::<f64, NX, NX>::from_column_slice(cd.lxx[t].as_slice()) + fx.tr_mul(&vfx);
            qxx = (qxx + qxx.transpose()) * 0.5;
            let mut quu =
                SMatrix::<f64, NU, NU>::from_column_slice(cd.luu[t].as_slice()) + fu.tr_mul(&vfu);
            quu = (quu + quu.transpose()) * 0.5;
            let qux =
                SMatrix::<f64, NU, NX>::from_column_slice(cd.lux[t].as_slice()) + fu.tr_mul(&vfx);
            self.qu.as_mut_slice().copy_from_slice(qu.as_slice());
            self.quu.as_mut_slice().copy_from_slice(quu.as_slice());
            self.qux.as_mut_slice().copy_from_slice(qux.as_slice());
            if !self.gains(t) {
                return false;
            }
            let k_fb = SMatrix::<f64, NU, NX>::from_column_slice(self.kfb[t].as_slice());
            let k_ff = SVector::<f64, NU>::from_column_slice(self.kff[t].as_slice());
            let w = quu * k_fb + qux;
            vx = qx + k_fb.tr_mul(&(quu * k_ff + qu)) + qux.tr_mul(&k_ff);
            vxx = qxx + k_fb.tr_mul(&w) + qux.tr_mul(&k_fb);
            vxx = (vxx + vxx.transpose()) * 0.5;
        }
        true
    }

    /// [`Self::backward`] on dynamic-size matrices.
    fn backward_dynamic(&mut self, t0: usize) -> bool {
        let t_len = self.horizon;
        self.vx.copy_from(&self.cd.lx[t_len - 1]);
        self.vxx.copy_from(&self.cd.lxx[t_len - 1]);
        self.dv = (0.0, 0.0);
        for t in (t0..t_len - 1).rev() {
            let (fx, fu, cd) = (&self.fx[t], &self.fu[t], &self.cd);
            self.qx.copy_from(&cd.lx[t]);
            self.qx.gemv_tr(1.0, fx, &self.vx, 1.0);
            self.qu.copy_from(&cd.lu[t]);
            self.qu.gemv_tr(1.0, fu, &self.vx, 1.0);
            self.vfx.gemm(1.0, &self.vxx, fx, 0.0);
            self.vfu.gemm(1.0, &self.vxx, fu, 0.0);
            self.qxx.copy_from(&cd.lxx[t]);
            self.qxx.gemm_tr(1.0, fx, &self.vfx, 1.0);
            symmetrize(&mut self.qxx);
            self.quu.copy_from(&cd.luu[t]);
            self.quu.gemm_tr(1.0, fu, &self.vfu, 1.0);
            symmetrize(&mut self.quu);
            self.qux.copy_from(&cd.lux[t]);
            self.qux.gemm_tr(1.0, fu, &self.vfx, 1.0);
            if !self.gains(t) {
                return false;
            }
            let (k_fb, k_ff) = (&self.kfb[t], &self.kff[t]);
            // V_x = Q_x + Kᵀ (Q_uu k + Q_u) + Q_uxᵀ k.
            self.tmp_u.copy_from(&self.qu);
            self.tmp_u.gemv(1.0, &self.quu, k_ff, 1.0);
            self.vx.copy_from(&self.qx);
            self.vx.gemv_tr(1.0, k_fb, &self.tmp_u, 1.0);
            self.vx.gemv_tr(1.0, &self.qux, k_ff, 1.0);
            // V_xx = Q_xx + Kᵀ (Q_uu K + Q_ux) + Q_uxᵀ K.
            self.w.copy_from(&self.qux);
            self.w.gemm(1.0, &self.quu, k_fb, 1.0);
            self.vxx.copy_from(&self.qxx);
            self.vxx.gemm_tr(1.0, k_fb, &self.w, 1.0);
            self.vxx.gemm_tr(1.0, &self.qux, k_fb, 1.0);
            symmetrize(&mut self.vxx);
        }
        true
    }

    /// Gains of step `t` from `quu` (without μ), `qu`, `qux`, as the iLQR's: box QP with the
    /// limits (zero feedback on clamped dimensions) or the plain Newton step; adds the step's
    /// expected-decrease terms to `dv`.
    fn gains(&mut self, t: usize) -> bool {
        let (nx, nu) = (self.nx, self.nu);
        for i in 0..nu {
            self.quu[(i, i)] += self.mu;
        }
        let (k_fb, k_ff) = (&mut self.kfb[t], &mut self.kff[t]);
        if self.settings.action_limits.is_some() {
            self.lo_t.copy_from(&self.lo);
            self.lo_t -= &self.us[t];
            self.hi_t.copy_from(&self.hi);
            self.hi_t -= &self.us[t];
            let status = self.box_ws.solve(
                &self.settings.box_qp,
                &self.quu,
                &self.qu,
                &self.lo_t,
                &self.hi_t,
                k_ff,
            );
            if !status.is_ok() {
                return false;
            }
            k_ff.copy_from(self.box_ws.x());
            k_fb.fill(0.0);
            let (idx, l) = self.box_ws.free_factor();
            let nf = idx.len();
            // All the columns of Q_ux's free rows at once (interleaved: row a of column j at
            // a·nx + j).
            for j in 0..nx {
                for (a, &i) in idx.iter().enumerate() {
                    self.col[a * nx + j] = self.qux[(i, j)];
                }
            }
            cholesky_solve_many(l, nf, &mut self.col, nx);
            for j in 0..nx {
                for (a, &i) in idx.iter().enumerate() {
                    k_fb[(i, j)] = -self.col[a * nx + j];
                }
            }
        } else {
            self.chol.copy_from(&self.quu);
            if !cholesky_in_place(&mut self.chol, nu) {
                return false;
            }
            k_ff.copy_from(&self.qu);
            cholesky_solve_vector(&self.chol, nu, k_ff);
            k_ff.neg_mut();
            k_fb.copy_from(&self.qux);
            cholesky_solve_columns(&self.chol, nu, k_fb);
            k_fb.neg_mut();
        }
        for i in 0..nu {
            self.quu[(i, i)] -= self.mu;
        }
        self.dv.0 += k_ff.dot(&self.qu);
        self.tmp_u.gemv(1.0, &self.quu, k_ff, 0.0);
        self.dv.1 += 0.5 * k_ff.dot(&self.tmp_u);
        true
    }
}

/// The plan's settings as the planner takes them: an [`IlqrSettings`] whose `max_iterations` is
/// the per-plan budget.
pub type PlanSettings = IlqrSettings;

/// Writes `plan` into `p` as a plan message for episode `episode_id` (see
/// [`PolicyMsg::validate_plan`]): the header, `start_step = plan.t0`; rows `t0 … T−2`
/// `x̂_t, û_t, K_t` of the plan with `k_t = 0`; the last row `T−1` (whose action moves no state
/// the episode sees) `x̂ = x̂_{T−1}`, `û = 0`, `K = 0`; rows before `t0` zero. `L_t` =
/// `noise_chol[t]` (`dU×dU`, lower-triangular, column-major; the base policy's). Entries of `K`
/// beyond `±max_feedback` (the executor's bound) are clipped to it; returns how many.
pub fn write_plan(
    plan: &Plan,
    noise_chol: &[Vec<f64>],
    header: PolicyHeader,
    episode_id: u64,
    max_feedback: f64,
    p: &mut PolicyMsg,
) -> Result<usize, MpcError> {
    let (nx, nu, t_len) = (header.dx as usize, header.du as usize, plan.horizon);
    if header.horizon as usize != t_len || t_len > shared_types::MAX_T {
        return Err(invalid(
            "header.horizon",
            format!("{} for a plan of horizon {t_len}", header.horizon),
        ));
    }
    if plan.xs.first().is_some_and(|x| x.len() != nx)
        || plan.us.first().is_some_and(|u| u.len() != nu)
        || nx > shared_types::MAX_DX
        || nu > shared_types::MAX_DU
    {
        return Err(invalid("header", "dX / dU do not match the plan"));
    }
    if plan.xs.len() != t_len - plan.t0 || plan.us.len() + 1 != plan.xs.len() {
        return Err(invalid("plan", "rows do not cover t0 … T−1"));
    }
    if noise_chol.len() < t_len {
        return Err(invalid(
            "noise_chol",
            format!("{} rows, the horizon is {t_len}", noise_chol.len()),
        ));
    }
    p.reset(header);
    p.start_step = plan.t0 as u32;
    p.episode_id = episode_id;
    let mut clipped = 0;
    for t in plan.t0..t_len {
        let i = t - plan.t0;
        p.x_hat[t][..nx].copy_from_slice(plan.xs[i].as_slice());
        if let (Some(u), Some(k)) = (plan.us.get(i), plan.feedback.get(i)) {
            p.u_hat[t][..nu].copy_from_slice(u.as_slice());
            for a in 0..nu {
                for j in 0..nx {
                    let v = k[(a, j)];
                    let c = v.clamp(-max_feedback, max_feedback);
                    if c != v {
                        clipped += 1;
                    }
                    p.set_feedback(t, a, j, c);
                }
            }
        }
        let l = &noise_chol[t];
        if l.len() != nu * nu {
            return Err(invalid(
                format!("noise_chol[{t}]"),
                format!("{} numbers, expected {}", l.len(), nu * nu),
            ));
        }
        for j in 0..nu {
            for a in j..nu {
                p.set_noise_chol(t, a, j, l[a + j * nu]);
            }
        }
    }
    Ok(clipped)
}
