//! The cost family: one [`Cost`] model trait for the KL-constrained update, iLQR / box-DDP and
//! the known-model baseline, with the published GPS system's terms, composable, with analytic
//! derivatives.
//!
//! A cost model evaluates a whole trajectory of knots (`x_t`, `u_t`) into its [`CostData`]: the
//! value `l_t` and the derivatives `lx, lu, lxx, luu, lux` per knot. The learner turns them into
//! a quadratic expansion ([`quadratic_about_origin`]); iLQR reads them along its nominal
//! trajectory, whose last knot is terminal (no action).
//!
//! Terms (maths in `reference/gps_algorithm.md`, section 4):
//! - [`ActionCost`]: `½ Σ w_u u²`.
//! - [`StateCost`]: distance of a state block to a target, through an l1/l2 norm.
//! - [`EndEffectorCost`]: distance of end-effector points (forward kinematics of the joint block,
//!   through a [`Kinematics`] model) to targets, l1/l2 or log-l2 norm, Gauss–Newton Hessian
//!   (`Jᵀ H J`, no second-order kinematics term, as published).
//! - [`SumCost`]: a weighted sum.
//! - [`QuadraticCost`]: quadratic tracking with a terminal weight (the iLQR test problems).
//!
//! Each norm term takes per-dimension weights `wp` and a time [`Ramp`] with a final multiplier.
//! The log-l2 Hessian is the exact one by default; the published code drops a factor 2 in its
//! outer-product term, which [`NormKind::LogL2Gps`] reproduces for parity.

use nalgebra::{DMatrix, DVector};

use crate::traj_opt::linear_gaussian::CostExpansion;

/// Value and derivatives of a cost along one trajectory: the data a [`Cost`] model fills, one
/// entry per knot.
#[derive(Debug, Clone, PartialEq)]
pub struct CostData {
    /// `l_t`.
    pub l: Vec<f64>,
    /// `∂l/∂x`, dX.
    pub lx: Vec<DVector<f64>>,
    /// `∂l/∂u`, dU (zero at a terminal knot).
    pub lu: Vec<DVector<f64>>,
    /// `∂²l/∂x²`, dX×dX.
    pub lxx: Vec<DMatrix<f64>>,
    /// `∂²l/∂u²`, dU×dU (zero at a terminal knot).
    pub luu: Vec<DMatrix<f64>>,
    /// `∂²l/∂u∂x`, dU×dX (zero at a terminal knot).
    pub lux: Vec<DMatrix<f64>>,
}

impl CostData {
    /// All zeros for `knots` knots.
    pub fn zeros(knots: usize, dx: usize, du: usize) -> Self {
        Self {
            l: vec![0.0; knots],
            lx: vec![DVector::zeros(dx); knots],
            lu: vec![DVector::zeros(du); knots],
            lxx: vec![DMatrix::zeros(dx, dx); knots],
            luu: vec![DMatrix::zeros(du, du); knots],
            lux: vec![DMatrix::zeros(du, dx); knots],
        }
    }

    /// Whether the data has `knots` knots of `dx` states and `du` actions.
    pub fn fits(&self, knots: usize, dx: usize, du: usize) -> bool {
        self.l.len() == knots
            && self.lx.first().is_none_or(|v| v.len() == dx)
            && self.lu.first().is_none_or(|v| v.len() == du)
    }

    /// The number of knots.
    pub fn knots(&self) -> usize {
        self.l.len()
    }

    /// Zeros for `knots` knots of `dx` states and `du` actions: in place when the data has those
    /// sizes (no allocation), reallocated otherwise.
    pub fn reset(&mut self, knots: usize, dx: usize, du: usize) {
        if !self.fits(knots, dx, du) {
            *self = Self::zeros(knots, dx, du);
            return;
        }
        // Through the storage slices (a `memset`): nalgebra's `fill` walks its element iterator,
        // and zeroing the 100 knots of an MPC plan three times a plan was 6 % of the plan.
        self.l.fill(0.0);
        let vectors = self.lx.iter_mut().chain(&mut self.lu);
        vectors.for_each(|v| v.as_mut_slice().fill(0.0));
        let matrices = self
            .lxx
            .iter_mut()
            .chain(&mut self.luu)
            .chain(&mut self.lux);
        matrices.for_each(|m| m.as_mut_slice().fill(0.0));
    }

    /// Zeros knot `t`'s entries (as [`reset`](Self::reset), through the storage slices).
    fn zero_knot(&mut self, t: usize) {
        self.l[t] = 0.0;
        self.lx[t].as_mut_slice().fill(0.0);
        self.lu[t].as_mut_slice().fill(0.0);
        self.lxx[t].as_mut_slice().fill(0.0);
        self.luu[t].as_mut_slice().fill(0.0);
        self.lux[t].as_mut_slice().fill(0.0);
    }

    /// [`reset`](Self::reset) of the knots `first..` only (all of them when the sizes change).
    pub fn reset_from(&mut self, first: usize, knots: usize, dx: usize, du: usize) {
        let fits = self.l.len() == knots
            && self.lx.first().is_none_or(|v| v.len() == dx)
            && self.lu.first().is_none_or(|v| v.len() == du);
        if !fits || first == 0 {
            self.reset(knots, dx, du);
            return;
        }
        for t in first.min(knots)..knots {
            self.zero_knot(t);
        }
    }

    /// `self += w · other`.
    pub fn add_scaled(&mut self, w: f64, other: &CostData) {
        self.add_scaled_from(0, w, other);
    }

    /// `self += w · other` on the knots `first..`.
    pub fn add_scaled_from(&mut self, first: usize, w: f64, other: &CostData) {
        // In place (no temporaries): `a + w·b`, rounded as `a + (w·b)`.
        for t in first.min(self.l.len())..self.l.len() {
            self.l[t] += w * other.l[t];
            self.lx[t].zip_apply(&other.lx[t], |a, b| *a += w * b);
            self.lu[t].zip_apply(&other.lu[t], |a, b| *a += w * b);
            self.lxx[t].zip_apply(&other.lxx[t], |a, b| *a += w * b);
            self.luu[t].zip_apply(&other.luu[t], |a, b| *a += w * b);
            self.lux[t].zip_apply(&other.lux[t], |a, b| *a += w * b);
        }
    }

    /// The total cost `Σ l_t`.
    pub fn total(&self) -> f64 {
        self.l.iter().sum()
    }
}

/// The sizes of `data` for a trajectory: knots and dX from `x`, dU from `u` (from `data` when the
/// trajectory has no action).
fn dims(data: &CostData, x: &[DVector<f64>], u: &[DVector<f64>]) -> (usize, usize, usize) {
    let du = u.first().or(data.lu.first()).map_or(0, |v| v.len());
    (x.len(), x.first().map_or(0, |v| v.len()), du)
}

/// The sizes of a trajectory: knots, dX, dU (dU from the actions, 0 without any).
fn sizes(x: &[DVector<f64>], u: &[DVector<f64>]) -> (usize, usize, usize) {
    (
        x.len(),
        x.first().map_or(0, |v| v.len()),
        u.first().map_or(0, |v| v.len()),
    )
}

/// A cost model over a trajectory of knots `(x_t, u_t)`, crocoddyl's model / data split: the
/// model holds immutable parameters, [`create_data`](Cost::create_data) makes its workspace once,
/// [`calc`](Cost::calc) fills the values `l_t`, [`calc_diff`](Cost::calc_diff) the values and the
/// derivatives.
///
/// `x` has one state per knot; `u` has one action per knot, or one fewer: then the last knot is
/// terminal, a function of its state alone (`lu`, `luu`, `lux` zero there). The learner's episodes
/// give an action at every knot (`T` of each); iLQR passes `T + 1` states and `T` controls. Each
/// knot's value depends only on its own `(x_t, u_t)` (and on `t`, through time-varying weights).
///
/// One family serves the KL-constrained update (through [`quadratic_about_origin`]), iLQR /
/// box-DDP and the known-model baseline.
pub trait Cost {
    /// The workspace for `knots` knots of `dx` states and `du` actions.
    fn create_data(&self, knots: usize, dx: usize, du: usize) -> CostData {
        CostData::zeros(knots, dx, du)
    }

    /// The values `l_t` into `data.l` (an implementation may fill the derivatives too).
    fn calc(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]);

    /// The values and their derivatives into `data`. The default uses finite differences of
    /// [`calc`](Cost::calc) ([`finite_difference_cost`]).
    fn calc_diff(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
        finite_difference_cost(self, data, x, u);
    }

    /// [`calc_diff`](Cost::calc_diff) of the knots `first..` only, for a receding-horizon planner
    /// that plans the rest of an episode: the knots before `first` are passed (the time profile
    /// counts every knot, as in a full call) but need not be evaluated — their entries in `data`
    /// are unspecified (left as they were, or evaluated). The default evaluates every knot.
    fn calc_diff_from(
        &self,
        data: &mut CostData,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
        first: usize,
    ) {
        let _ = first;
        self.calc_diff(data, x, u);
    }

    /// `data += w ·` the values and derivatives of [`calc_diff_from`](Cost::calc_diff_from) on
    /// the knots `first..` — what a [`SumCost`] does with each term — written into `data`
    /// directly, touching only the blocks the cost fills (each entry rounded as
    /// [`CostData::add_scaled_from`] rounds it, `a + (w·b)`; the entries left out are those that
    /// would add `w·0`, which changes nothing for a finite `w`). Returns `false`, having done
    /// nothing, for a cost that does not implement it (the default): the caller then evaluates it
    /// into a workspace and adds that.
    fn add_scaled_diff_from(
        &self,
        data: &mut CostData,
        w: f64,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
        first: usize,
    ) -> bool {
        let _ = (data, w, x, u, first);
        false
    }

    /// Values and derivatives along `x`, `u` in fresh data (allocates; a convenience).
    fn eval(&self, x: &[DVector<f64>], u: &[DVector<f64>]) -> CostData {
        let (t_n, dx, du) = sizes(x, u);
        let mut d = self.create_data(t_n, dx, du);
        self.calc_diff(&mut d, x, u);
        d
    }
}

/// A term added onto a cost's values and derivatives knot by knot — a penalty a planner keeps
/// to (speed limits, a trust region): [`Penalized`] makes the sum a [`Cost`].
pub trait Penalty {
    /// Adds the term's values (with `diff`, its derivatives too) to `data` at the knots `first..`.
    fn add(
        &self,
        data: &mut CostData,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
        diff: bool,
        first: usize,
    );
}

impl<P: Penalty + ?Sized> Penalty for &P {
    fn add(
        &self,
        data: &mut CostData,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
        diff: bool,
        first: usize,
    ) {
        (**self).add(data, x, u, diff, first);
    }
}

/// No term at all when `None`.
impl<P: Penalty> Penalty for Option<P> {
    fn add(
        &self,
        data: &mut CostData,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
        diff: bool,
        first: usize,
    ) {
        if let Some(p) = self {
            p.add(data, x, u, diff, first);
        }
    }
}

/// A cost plus a [`Penalty`].
pub struct Penalized<'a, P> {
    /// The cost.
    pub inner: &'a dyn Cost,
    /// The term added to it.
    pub penalty: P,
}

impl<P: Penalty> Cost for Penalized<'_, P> {
    fn calc(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
        self.inner.calc(data, x, u);
        self.penalty.add(data, x, u, false, 0);
    }
    fn calc_diff(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
        self.inner.calc_diff(data, x, u);
        self.penalty.add(data, x, u, true, 0);
    }
    fn calc_diff_from(
        &self,
        data: &mut CostData,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
        first: usize,
    ) {
        self.inner.calc_diff_from(data, x, u, first);
        self.penalty.add(data, x, u, true, first);
    }
}

/// Finite-difference derivatives of a cost model: second differences with step
/// `1e-4 · max(1, |z_i|)` per knot (error `O(h²)`, about 1e-7 relative), every knot perturbed at
/// once (knots are independent). Allocates; a fallback, not a fast path.
pub fn finite_difference_cost<C: Cost + ?Sized>(
    cost: &C,
    data: &mut CostData,
    x: &[DVector<f64>],
    u: &[DVector<f64>],
) {
    let (t_n, dx, _) = sizes(x, u);
    let du = data.lu.first().map_or(0, |v| v.len());
    data.reset(t_n, dx, du);
    let n = dx + du;
    let mut scratch = cost.create_data(t_n, dx, du);
    // Knot t's variables z_t = [x_t; u_t] (u_t only where the knot has an action).
    let has_u = |t: usize| t < u.len();
    let get = |xs: &[DVector<f64>], us: &[DVector<f64>], t: usize, i: usize| {
        if i < dx { xs[t][i] } else { us[t][i - dx] }
    };
    let h: Vec<Vec<f64>> = (0..t_n)
        .map(|t| {
            (0..n)
                .map(|i| {
                    if i >= dx && !has_u(t) {
                        0.0
                    } else {
                        1e-4 * get(x, u, t, i).abs().max(1.0)
                    }
                })
                .collect()
        })
        .collect();
    // The values with the listed (component, sign) steps applied at every knot.
    let mut values = |steps: &[(usize, f64)]| -> Vec<f64> {
        let (mut xs, mut us) = (x.to_vec(), u.to_vec());
        for t in 0..t_n {
            for &(i, s) in steps {
                if i < dx {
                    xs[t][i] += s * h[t][i];
                } else if has_u(t) {
                    us[t][i - dx] += s * h[t][i];
                }
            }
        }
        cost.calc(&mut scratch, &xs, &us);
        scratch.l.clone()
    };
    let f0 = values(&[]);
    let mut g = vec![DVector::<f64>::zeros(n); t_n];
    let mut hess = vec![DMatrix::<f64>::zeros(n, n); t_n];
    for i in 0..n {
        let (fp, fm) = (values(&[(i, 1.0)]), values(&[(i, -1.0)]));
        for t in 0..t_n {
            if h[t][i] == 0.0 {
                continue;
            }
            g[t][i] = (fp[t] - fm[t]) / (2.0 * h[t][i]);
            hess[t][(i, i)] = (fp[t] - 2.0 * f0[t] + fm[t]) / (h[t][i] * h[t][i]);
        }
        for j in 0..i {
            let mut acc = vec![0.0; t_n];
            for (si, sj) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                let f = values(&[(i, si), (j, sj)]);
                for t in 0..t_n {
                    acc[t] += si * sj * f[t];
                }
            }
            for t in 0..t_n {
                if h[t][i] == 0.0 || h[t][j] == 0.0 {
                    continue;
                }
                let v = acc[t] / (4.0 * h[t][i] * h[t][j]);
                hess[t][(i, j)] = v;
                hess[t][(j, i)] = v;
            }
        }
    }
    for t in 0..t_n {
        data.l[t] = f0[t];
        data.lx[t].copy_from(&g[t].rows(0, dx));
        data.lxx[t].copy_from(&hess[t].view((0, 0), (dx, dx)));
        if has_u(t) {
            data.lu[t].copy_from(&g[t].rows(dx, du));
            data.luu[t].copy_from(&hess[t].view((dx, dx), (du, du)));
            data.lux[t].copy_from(&hess[t].view((dx, 0), (du, dx)));
        }
    }
}

/// A quadratic tracking cost: `½ (x−x*)ᵀ Q (x−x*) + ½ uᵀ R u` at every knot with an action,
/// `½ (x−x*)ᵀ Q_f (x−x*)` at a terminal one.
#[derive(Debug, Clone, PartialEq)]
pub struct QuadraticCost {
    /// The goal state `x*`.
    pub x_goal: DVector<f64>,
    /// State weight per step.
    pub q: DMatrix<f64>,
    /// Control weight per step.
    pub r: DMatrix<f64>,
    /// Terminal state weight.
    pub qf: DMatrix<f64>,
}

impl QuadraticCost {
    /// `½ (x−x*)ᵀ Q (x−x*) + ½ uᵀ R u`.
    pub fn running(&self, x: &DVector<f64>, u: &DVector<f64>) -> f64 {
        let e = x - &self.x_goal;
        0.5 * e.dot(&(&self.q * &e)) + 0.5 * u.dot(&(&self.r * u))
    }

    /// `½ (x−x*)ᵀ Q_f (x−x*)`.
    pub fn terminal(&self, x: &DVector<f64>) -> f64 {
        let e = x - &self.x_goal;
        0.5 * e.dot(&(&self.qf * &e))
    }
}

impl Cost for QuadraticCost {
    fn calc(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
        for (t, xt) in x.iter().enumerate() {
            data.l[t] = match u.get(t) {
                Some(ut) => self.running(xt, ut),
                None => self.terminal(xt),
            };
        }
    }

    fn calc_diff(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
        for (t, xt) in x.iter().enumerate() {
            let e = xt - &self.x_goal;
            match u.get(t) {
                Some(ut) => {
                    data.l[t] = self.running(xt, ut);
                    data.lx[t].gemv(1.0, &self.q, &e, 0.0);
                    data.lu[t].gemv(1.0, &self.r, ut, 0.0);
                    data.lxx[t].copy_from(&self.q);
                    data.luu[t].copy_from(&self.r);
                }
                None => {
                    data.l[t] = self.terminal(xt);
                    data.lx[t].gemv(1.0, &self.qf, &e, 0.0);
                    data.lu[t].fill(0.0);
                    data.lxx[t].copy_from(&self.qf);
                    data.luu[t].fill(0.0);
                }
            }
            data.lux[t].fill(0.0);
        }
    }
}

/// A time profile of the weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Ramp {
    /// 1 at every step.
    Constant,
    /// `(t+1)/T`.
    Linear,
    /// `((t+1)/T)²`.
    Quadratic,
    /// 0 except 1 at the last step.
    FinalOnly,
}

/// The ramp multipliers for `t_n` steps, the last one times `final_multiplier`.
///
/// Computed in f64 (the published code computes in f32, which only matters for bitwise parity).
pub fn ramp_multipliers(ramp: Ramp, t_n: usize, final_multiplier: f64) -> Vec<f64> {
    let tf = t_n as f64;
    let mut m: Vec<f64> = (0..t_n)
        .map(|t| match ramp {
            Ramp::Constant => 1.0,
            Ramp::Linear => (t + 1) as f64 / tf,
            Ramp::Quadratic => ((t + 1) as f64 / tf).powi(2),
            Ramp::FinalOnly => {
                if t + 1 == t_n {
                    1.0
                } else {
                    0.0
                }
            }
        })
        .collect();
    if let Some(last) = m.last_mut() {
        *last *= final_multiplier;
    }
    m
}

/// The norm applied to a weighted distance `d`, `s = Σ (wp_j d_j)²`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NormKind {
    /// `½ l2 Σ wp d² + l1 √(α + s)`.
    L1L2,
    /// `½ l2 Σ wp d² + ½ l1 log(α + s)`, exact Hessian.
    LogL2,
    /// As [`NormKind::LogL2`] with the published code's Hessian (outer-product term without its
    /// factor 2), for parity with its results.
    LogL2Gps,
}

/// Weights of a norm term.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NormWeights {
    /// The norm.
    pub kind: NormKind,
    /// Weight of the l1 (or log) part.
    pub l1: f64,
    /// Weight of the squared part.
    pub l2: f64,
    /// Smoothing `α` of the l1/log part.
    pub alpha: f64,
}

/// Value, gradient and Hessian w.r.t. `d` of the norm with per-dimension weights `wp`.
pub fn norm_term(w: &NormWeights, wp: &[f64], d: &[f64]) -> (f64, DVector<f64>, DMatrix<f64>) {
    let n = d.len();
    let s: f64 = wp.iter().zip(d).map(|(w, d)| (w * d).powi(2)).sum();
    let a = w.alpha + s;
    let mut l = 0.5 * w.l2 * wp.iter().zip(d).map(|(w, d)| w * d * d).sum::<f64>();
    let mut g = DVector::from_iterator(n, wp.iter().zip(d).map(|(wj, dj)| w.l2 * wj * dj));
    let mut h = DMatrix::zeros(n, n);
    for j in 0..n {
        h[(j, j)] = w.l2 * wp[j];
    }
    // Entry by entry, without the temporaries of the matrix expressions it replaces (an MPC
    // plan evaluates this 600 times): `g += c_g · w²d`, `h += l1 · (diag(w²) / c_d − c_o ·
    // (w²d)(w²d)ᵀ / c_a)`, each entry rounded as the expression rounds it.
    let wp2d = |j: usize| wp[j] * wp[j] * d[j];
    let (c_g, c_d, c_o, c_a) = match w.kind {
        NormKind::L1L2 => {
            let r = a.sqrt();
            l += w.l1 * r;
            (w.l1 / r, r, None, a * r)
        }
        NormKind::LogL2 | NormKind::LogL2Gps => {
            l += 0.5 * w.l1 * a.ln();
            let outer = if w.kind == NormKind::LogL2 { 2.0 } else { 1.0 };
            (w.l1 / a, a, Some(outer), a * a)
        }
    };
    for i in 0..n {
        g[i] += c_g * wp2d(i);
    }
    for j in 0..n {
        for i in 0..n {
            let wp2 = if i == j { wp[i] * wp[i] } else { 0.0 };
            let p = wp2d(i) * wp2d(j);
            let o = match c_o {
                Some(c) => c * p / c_a,
                None => p / c_a,
            };
            h[(i, j)] += w.l1 * (wp2 / c_d - o);
        }
    }
    (l, g, h)
}

/// `½ Σ_j w_u,j u_j²`.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionCost {
    /// Per-action weights `w_u`.
    pub wu: Vec<f64>,
}

impl Cost for ActionCost {
    fn calc(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
        self.calc_diff(data, x, u);
    }

    fn calc_diff(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
        self.calc_diff_from(data, x, u, 0);
    }

    fn calc_diff_from(
        &self,
        data: &mut CostData,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
        first: usize,
    ) {
        let dx = x.first().map_or(0, |v| v.len());
        data.reset_from(first, x.len(), dx, self.wu.len());
        let wu = DVector::from_column_slice(&self.wu);
        for (t, ut) in u.iter().enumerate().take(x.len()).skip(first) {
            data.l[t] = self.value(ut);
            data.lu[t] = ut.component_mul(&wu);
            data.luu[t] = DMatrix::from_diagonal(&wu);
        }
    }

    fn add_scaled_diff_from(
        &self,
        data: &mut CostData,
        w: f64,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
        first: usize,
    ) -> bool {
        if data.lu.first().is_some_and(|v| v.len() != self.wu.len()) {
            return false;
        }
        for (t, ut) in u.iter().enumerate().take(x.len()).skip(first) {
            data.l[t] += w * self.value(ut);
            for (i, wi) in self.wu.iter().enumerate() {
                data.lu[t][i] += w * (ut[i] * wi);
                data.luu[t][(i, i)] += w * wi;
            }
        }
        true
    }
}

impl ActionCost {
    /// `½ Σ_j w_u,j u_j²`.
    fn value(&self, u: &DVector<f64>) -> f64 {
        0.5 * u.iter().zip(&self.wu).map(|(u, w)| w * u * u).sum::<f64>()
    }
}

/// Distance of the state block `x[start..start+n]` to a target.
#[derive(Debug, Clone, PartialEq)]
pub struct StateCost {
    /// First state index of the block.
    pub start: usize,
    /// The target, n entries.
    pub target: Vec<f64>,
    /// Per-dimension weights, n entries.
    pub wp: Vec<f64>,
    /// The norm.
    pub norm: NormWeights,
    /// Time profile.
    pub ramp: Ramp,
    /// Multiplier of the last step.
    pub final_multiplier: f64,
}

impl Cost for StateCost {
    fn calc(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
        self.calc_diff(data, x, u);
    }

    fn calc_diff(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
        self.calc_diff_from(data, x, u, 0);
    }

    fn calc_diff_from(
        &self,
        data: &mut CostData,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
        first: usize,
    ) {
        let (t_n, dx, du) = dims(data, x, u);
        data.reset_from(first, t_n, dx, du);
        let n = self.target.len();
        let ramp = ramp_multipliers(self.ramp, t_n, self.final_multiplier);
        for t in first.min(t_n)..t_n {
            let (l, g, h) = self.knot(&x[t], ramp[t]);
            data.l[t] = l;
            data.lx[t].rows_mut(self.start, n).copy_from(&g);
            data.lxx[t]
                .view_mut((self.start, self.start), (n, n))
                .copy_from(&h);
        }
    }

    fn add_scaled_diff_from(
        &self,
        data: &mut CostData,
        w: f64,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
        first: usize,
    ) -> bool {
        let (t_n, dx, du) = dims(data, x, u);
        if !data.fits(t_n, dx, du) {
            return false;
        }
        let n = self.target.len();
        let ramp = ramp_multipliers(self.ramp, t_n, self.final_multiplier);
        for t in first.min(t_n)..t_n {
            let (l, g, h) = self.knot(&x[t], ramp[t]);
            data.l[t] += w * l;
            data.lx[t]
                .rows_mut(self.start, n)
                .zip_apply(&g, |a, b| *a += w * b);
            data.lxx[t]
                .view_mut((self.start, self.start), (n, n))
                .zip_apply(&h, |a, b| *a += w * b);
        }
        true
    }
}

impl StateCost {
    /// The value, gradient and Hessian (w.r.t. the block) at one knot of ramp multiplier `ramp`.
    fn knot(&self, x: &DVector<f64>, ramp: f64) -> (f64, DVector<f64>, DMatrix<f64>) {
        let wp: Vec<f64> = self.wp.iter().map(|w| w * ramp).collect();
        let d: Vec<f64> = (0..self.target.len())
            .map(|j| x[self.start + j] - self.target[j])
            .collect();
        norm_term(&self.norm, &wp, &d)
    }
}

/// Forward kinematics of end-effector points: positions (3 per point) and their Jacobian
/// w.r.t. the joint positions.
pub trait Kinematics: Send + Sync {
    /// Number of joints.
    fn joints(&self) -> usize;
    /// Number of points.
    fn points(&self) -> usize;
    /// Positions of the points [m] (3·points) and the Jacobian (3·points × joints) at `q`.
    fn points_and_jacobian(&self, q: &[f64]) -> (DVector<f64>, DMatrix<f64>);
}

/// Distance of end-effector points to their targets, through the kinematics of the joint block
/// `x[q_start..q_start+joints]`.
pub struct EndEffectorCost {
    /// The kinematics.
    pub kinematics: Box<dyn Kinematics>,
    /// First state index of the joint positions.
    pub q_start: usize,
    /// Target positions [m], 3 per point.
    pub target: Vec<f64>,
    /// Per-coordinate weights, 3 per point.
    pub wp: Vec<f64>,
    /// The norm (published default: log-l2, l1 0, l2 1, α 1e-5).
    pub norm: NormWeights,
    /// Time profile.
    pub ramp: Ramp,
    /// Multiplier of the last step.
    pub final_multiplier: f64,
}

impl std::fmt::Debug for EndEffectorCost {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EndEffectorCost")
            .field("target", &self.target)
            .field("wp", &self.wp)
            .finish()
    }
}

impl EndEffectorCost {
    /// End-effector positions along a trajectory (3·points per step).
    pub fn positions(&self, x: &[DVector<f64>]) -> Vec<DVector<f64>> {
        let nq = self.kinematics.joints();
        x.iter()
            .map(|xt| {
                self.kinematics
                    .points_and_jacobian(&xt.as_slice()[self.q_start..self.q_start + nq])
                    .0
            })
            .collect()
    }
}

impl Cost for EndEffectorCost {
    fn calc(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
        self.calc_diff(data, x, u);
    }

    fn calc_diff(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
        self.calc_diff_from(data, x, u, 0);
    }

    fn calc_diff_from(
        &self,
        data: &mut CostData,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
        first: usize,
    ) {
        let (t_n, dx, du) = dims(data, x, u);
        data.reset_from(first, t_n, dx, du);
        let nq = self.kinematics.joints();
        let ramp = ramp_multipliers(self.ramp, t_n, self.final_multiplier);
        for t in first.min(t_n)..t_n {
            let (l, g, h) = self.knot(&x[t], ramp[t]);
            data.l[t] = l;
            data.lx[t].rows_mut(self.q_start, nq).copy_from(&g);
            data.lxx[t]
                .view_mut((self.q_start, self.q_start), (nq, nq))
                .copy_from(&h);
        }
    }

    fn add_scaled_diff_from(
        &self,
        data: &mut CostData,
        w: f64,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
        first: usize,
    ) -> bool {
        let (t_n, dx, du) = dims(data, x, u);
        if !data.fits(t_n, dx, du) {
            return false;
        }
        let nq = self.kinematics.joints();
        let ramp = ramp_multipliers(self.ramp, t_n, self.final_multiplier);
        for t in first.min(t_n)..t_n {
            let (l, g, h) = self.knot(&x[t], ramp[t]);
            data.l[t] += w * l;
            data.lx[t]
                .rows_mut(self.q_start, nq)
                .zip_apply(&g, |a, b| *a += w * b);
            data.lxx[t]
                .view_mut((self.q_start, self.q_start), (nq, nq))
                .zip_apply(&h, |a, b| *a += w * b);
        }
        true
    }
}

impl EndEffectorCost {
    /// The value, gradient and Hessian (w.r.t. the joint block, Gauss–Newton `Jᵀ H J`) at one
    /// knot of ramp multiplier `ramp`.
    fn knot(&self, x: &DVector<f64>, ramp: f64) -> (f64, DVector<f64>, DMatrix<f64>) {
        let nq = self.kinematics.joints();
        let q = &x.as_slice()[self.q_start..self.q_start + nq];
        let (p, j) = self.kinematics.points_and_jacobian(q);
        let wp: Vec<f64> = self.wp.iter().map(|w| w * ramp).collect();
        let d: Vec<f64> = p.iter().zip(&self.target).map(|(p, g)| p - g).collect();
        let (l, g, h) = norm_term(&self.norm, &wp, &d);
        (l, j.transpose() * &g, j.transpose() * &h * &j)
    }
}

/// A weighted sum of costs.
#[derive(Default)]
pub struct SumCost {
    /// `(weight, cost)` pairs.
    pub terms: Vec<(f64, Box<dyn Cost>)>,
    /// The terms' workspace, kept between calls (a trajectory's worth of matrices: allocating it
    /// each call was most of an MPC plan's cost evaluation).
    scratch: std::sync::Mutex<Option<CostData>>,
}

impl SumCost {
    /// A sum of `terms`.
    pub fn new(terms: Vec<(f64, Box<dyn Cost>)>) -> Self {
        Self {
            terms,
            scratch: std::sync::Mutex::new(None),
        }
    }
}

impl std::fmt::Debug for SumCost {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SumCost")
            .field("terms", &self.terms.len())
            .finish()
    }
}

impl Cost for SumCost {
    fn calc(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
        self.calc_diff(data, x, u);
    }

    fn calc_diff(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
        self.calc_diff_from(data, x, u, 0);
    }

    fn calc_diff_from(
        &self,
        data: &mut CostData,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
        first: usize,
    ) {
        let (t_n, dx, du) = dims(data, x, u);
        data.reset_from(first, t_n, dx, du);
        let mut guard = match self.scratch.lock() {
            Ok(g) => g,
            Err(poisoned) => poisoned.into_inner(),
        };
        // A term that adds itself into `data` skips the workspace (zeroing it and adding every
        // entry of it was most of the sum's time); the others fill the workspace's knots
        // `first..` (each resets them first), so nothing of the last term or call is left in them.
        for (w, term) in &self.terms {
            if term.add_scaled_diff_from(data, *w, x, u, first) {
                continue;
            }
            let term_data = guard.get_or_insert_with(|| CostData::zeros(t_n, dx, du));
            term.calc_diff_from(term_data, x, u, first);
            data.add_scaled_from(first, *w, term_data);
        }
    }
}

/// One sample for [`quadratic_about_origin`]: its states, actions, and cost derivatives there.
pub type CostSample<'a> = (&'a [DVector<f64>], &'a [DVector<f64>], &'a CostData);

/// Turns each sample's derivatives at its own `(x̂, û)` into an expansion about the origin
/// (`cv = g − Cm ŷ`, `cc = l − ŷᵀg + ½ ŷᵀ Cm ŷ`) and averages over the samples: the quadratic
/// cost `c_t(y) ≈ cc + cvᵀy + ½ yᵀCm y`, `y = [x; u]`, that the trajectory update consumes.
pub fn quadratic_about_origin(samples: &[CostSample<'_>]) -> CostExpansion {
    let Some((x0, u0, _)) = samples.first() else {
        return CostExpansion {
            cc: vec![],
            cv: vec![],
            cm: vec![],
        };
    };
    let (t_n, dx, du) = (x0.len(), x0[0].len(), u0[0].len());
    let n = dx + du;
    let mut out = CostExpansion {
        cc: vec![0.0; t_n],
        cv: vec![DVector::zeros(n); t_n],
        cm: vec![DMatrix::zeros(n, n); t_n],
    };
    let inv_n = 1.0 / samples.len() as f64;
    for (x, u, d) in samples {
        for t in 0..t_n {
            let mut cm = DMatrix::zeros(n, n);
            cm.view_mut((0, 0), (dx, dx)).copy_from(&d.lxx[t]);
            cm.view_mut((dx, dx), (du, du)).copy_from(&d.luu[t]);
            cm.view_mut((dx, 0), (du, dx)).copy_from(&d.lux[t]);
            cm.view_mut((0, dx), (dx, du))
                .copy_from(&d.lux[t].transpose());
            let mut g = DVector::zeros(n);
            g.rows_mut(0, dx).copy_from(&d.lx[t]);
            g.rows_mut(dx, du).copy_from(&d.lu[t]);
            let mut y = DVector::zeros(n);
            y.rows_mut(0, dx).copy_from(&x[t]);
            y.rows_mut(dx, du).copy_from(&u[t]);
            let cmy = &cm * &y;
            let cv = &g - &cmy;
            let cc = d.l[t] - y.dot(&g) + 0.5 * y.dot(&cmy);
            out.cc[t] += inv_n * cc;
            out.cv[t] += inv_n * cv;
            out.cm[t] += inv_n * cm;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A planar 2-link arm: points at the elbow and the tip.
    struct TwoLink;
    impl Kinematics for TwoLink {
        fn joints(&self) -> usize {
            2
        }
        fn points(&self) -> usize {
            2
        }
        fn points_and_jacobian(&self, q: &[f64]) -> (DVector<f64>, DMatrix<f64>) {
            let (l1, l2) = (1.0, 0.7);
            let (a, b) = (q[0], q[0] + q[1]);
            let p = DVector::from_vec(vec![
                l1 * a.cos(),
                l1 * a.sin(),
                0.0,
                l1 * a.cos() + l2 * b.cos(),
                l1 * a.sin() + l2 * b.sin(),
                0.0,
            ]);
            let mut j = DMatrix::zeros(6, 2);
            j[(0, 0)] = -l1 * a.sin();
            j[(1, 0)] = l1 * a.cos();
            j[(3, 0)] = -l1 * a.sin() - l2 * b.sin();
            j[(3, 1)] = -l2 * b.sin();
            j[(4, 0)] = l1 * a.cos() + l2 * b.cos();
            j[(4, 1)] = l2 * b.cos();
            (p, j)
        }
    }

    fn traj(t_n: usize, dx: usize, du: usize) -> (Vec<DVector<f64>>, Vec<DVector<f64>>) {
        let x = (0..t_n)
            .map(|t| DVector::from_fn(dx, |i, _| ((t * 7 + i * 3) as f64 * 0.37).sin()))
            .collect();
        let u = (0..t_n)
            .map(|t| DVector::from_fn(du, |i, _| ((t * 5 + i) as f64 * 0.61).cos()))
            .collect();
        (x, u)
    }

    /// Central finite differences of `l_t` and of the gradient, against the analytic derivatives.
    fn check_fd(cost: &dyn Cost, dx: usize, du: usize, exact_hessian: bool) {
        let (x, u) = traj(5, dx, du);
        let c = cost.eval(&x, &u);
        let h = 1e-6;
        for t in 0..5 {
            for i in 0..dx {
                let (mut xp, mut xm) = (x.clone(), x.clone());
                xp[t][i] += h;
                xm[t][i] -= h;
                let (cp, cm) = (cost.eval(&xp, &u), cost.eval(&xm, &u));
                let fd = (cp.l[t] - cm.l[t]) / (2.0 * h);
                assert!(
                    (fd - c.lx[t][i]).abs() < 1e-6 * (1.0 + fd.abs()),
                    "lx[{t}][{i}]: fd {fd} vs {}",
                    c.lx[t][i]
                );
                if exact_hessian {
                    for k in 0..dx {
                        let fd2 = (cp.lx[t][k] - cm.lx[t][k]) / (2.0 * h);
                        assert!(
                            (fd2 - c.lxx[t][(k, i)]).abs() < 1e-5 * (1.0 + fd2.abs()),
                            "lxx[{t}][{k},{i}]: fd {fd2} vs {}",
                            c.lxx[t][(k, i)]
                        );
                    }
                }
            }
            for i in 0..du {
                let (mut up, mut um) = (u.clone(), u.clone());
                up[t][i] += h;
                um[t][i] -= h;
                let (cp, cm) = (cost.eval(&x, &up), cost.eval(&x, &um));
                let fd = (cp.l[t] - cm.l[t]) / (2.0 * h);
                assert!(
                    (fd - c.lu[t][i]).abs() < 1e-6 * (1.0 + fd.abs()),
                    "lu[{t}][{i}]"
                );
                for k in 0..du {
                    let fd2 = (cp.lu[t][k] - cm.lu[t][k]) / (2.0 * h);
                    assert!(
                        (fd2 - c.luu[t][(k, i)]).abs() < 1e-5 * (1.0 + fd2.abs()),
                        "luu"
                    );
                }
            }
        }
    }

    #[test]
    fn action_cost_derivatives_match_finite_differences() {
        check_fd(
            &ActionCost {
                wu: vec![1e-2, 3.0],
            },
            4,
            2,
            true,
        );
    }

    #[test]
    fn state_cost_derivatives_match_finite_differences_for_every_norm() {
        for kind in [NormKind::L1L2, NormKind::LogL2] {
            for ramp in [
                Ramp::Constant,
                Ramp::Linear,
                Ramp::Quadratic,
                Ramp::FinalOnly,
            ] {
                let c = StateCost {
                    start: 1,
                    target: vec![0.3, -0.2],
                    wp: vec![1.0, 2.0],
                    norm: NormWeights {
                        kind,
                        l1: 0.7,
                        l2: 1.3,
                        alpha: 1e-2,
                    },
                    ramp,
                    final_multiplier: 5.0,
                };
                check_fd(&c, 4, 2, true);
            }
        }
    }

    #[test]
    fn published_log_hessian_differs_from_the_exact_one_only_in_the_outer_term() {
        let w = NormWeights {
            kind: NormKind::LogL2,
            l1: 1.0,
            l2: 0.0,
            alpha: 1e-3,
        };
        let wg = NormWeights {
            kind: NormKind::LogL2Gps,
            ..w
        };
        let (l, g, h) = norm_term(&w, &[1.0, 1.0], &[0.1, -0.2]);
        let (lg, gg, hg) = norm_term(&wg, &[1.0, 1.0], &[0.1, -0.2]);
        assert_eq!((l, &g), (lg, &gg));
        let a: f64 = 1e-3 + 0.05;
        let wp2d = DVector::from_vec(vec![0.1, -0.2]);
        let diff = &hg - &h;
        assert!((diff - (&wp2d * wp2d.transpose()) / (a * a)).norm() < 1e-9);
    }

    /// `norm_term` as matrix expressions (its form before it was written entry by entry).
    fn norm_term_expressions(
        w: &NormWeights,
        wp: &[f64],
        d: &[f64],
    ) -> (f64, DVector<f64>, DMatrix<f64>) {
        let n = d.len();
        let s: f64 = wp.iter().zip(d).map(|(w, d)| (w * d).powi(2)).sum();
        let a = w.alpha + s;
        let wp2d = DVector::from_iterator(n, wp.iter().zip(d).map(|(w, d)| w * w * d));
        let mut l = 0.5 * w.l2 * wp.iter().zip(d).map(|(w, d)| w * d * d).sum::<f64>();
        let mut g = DVector::from_iterator(n, wp.iter().zip(d).map(|(wj, dj)| w.l2 * wj * dj));
        let mut h =
            DMatrix::from_diagonal(&DVector::from_iterator(n, wp.iter().map(|wj| w.l2 * wj)));
        let wp2 = DMatrix::from_diagonal(&DVector::from_iterator(n, wp.iter().map(|wj| wj * wj)));
        match w.kind {
            NormKind::L1L2 => {
                let r = a.sqrt();
                l += w.l1 * r;
                g += (w.l1 / r) * &wp2d;
                h += w.l1 * (&wp2 / r - (&wp2d * wp2d.transpose()) / (a * r));
            }
            NormKind::LogL2 | NormKind::LogL2Gps => {
                l += 0.5 * w.l1 * a.ln();
                g += (w.l1 / a) * &wp2d;
                let outer = if w.kind == NormKind::LogL2 { 2.0 } else { 1.0 };
                h += w.l1 * (&wp2 / a - outer * (&wp2d * wp2d.transpose()) / (a * a));
            }
        }
        (l, g, h)
    }

    #[test]
    fn norm_term_is_bitwise_its_matrix_expressions() {
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for kind in [NormKind::L1L2, NormKind::LogL2, NormKind::LogL2Gps] {
            for n in [1, 3, 9] {
                let wp: Vec<f64> = (0..n).map(|i| 0.3 + (i as f64 * 1.7).sin().abs()).collect();
                let d: Vec<f64> = (0..n).map(|i| (i as f64 * 0.9 + 0.2).cos() * 0.4).collect();
                let w = NormWeights {
                    kind,
                    l1: 0.7,
                    l2: 3.0,
                    alpha: 1e-5,
                };
                let (l, g, h) = norm_term(&w, &wp, &d);
                let (le, ge, he) = norm_term_expressions(&w, &wp, &d);
                assert_eq!(l.to_bits(), le.to_bits(), "{kind:?} n {n}");
                assert_eq!(bits(g.as_slice()), bits(ge.as_slice()), "{kind:?} n {n}");
                assert_eq!(bits(h.as_slice()), bits(he.as_slice()), "{kind:?} n {n}");
            }
        }
    }

    #[test]
    fn end_effector_cost_gradient_matches_finite_differences() {
        for kind in [NormKind::L1L2, NormKind::LogL2] {
            let c = EndEffectorCost {
                kinematics: Box::new(TwoLink),
                q_start: 0,
                target: vec![0.5, 0.5, 0.0, 1.0, 0.8, 0.0],
                wp: vec![1.0; 6],
                norm: NormWeights {
                    kind,
                    l1: 0.1,
                    l2: 10.0,
                    alpha: 1e-5,
                },
                ramp: Ramp::Linear,
                final_multiplier: 10.0,
            };
            // Gauss–Newton Hessian: only the gradient is exact.
            check_fd(&c, 4, 2, false);
        }
    }

    #[test]
    fn sum_cost_is_the_weighted_sum() {
        let a = ActionCost { wu: vec![1.0, 2.0] };
        let s = StateCost {
            start: 0,
            target: vec![0.0; 2],
            wp: vec![1.0; 2],
            norm: NormWeights {
                kind: NormKind::L1L2,
                l1: 0.0,
                l2: 1.0,
                alpha: 1e-2,
            },
            ramp: Ramp::Constant,
            final_multiplier: 1.0,
        };
        let (x, u) = traj(4, 4, 2);
        let want = 1e-5 * a.eval(&x, &u).total() + s.eval(&x, &u).total();
        let sum = SumCost::new(vec![(1e-5, Box::new(a)), (1.0, Box::new(s))]);
        assert!((sum.eval(&x, &u).total() - want).abs() < 1e-12);
        check_fd(&sum, 4, 2, true);
    }

    /// A cost that hides its `add_scaled_diff_from`: a sum of these goes through the workspace.
    struct ViaWorkspace(Box<dyn Cost>);

    impl Cost for ViaWorkspace {
        fn calc(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
            self.0.calc(data, x, u);
        }
        fn calc_diff(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
            self.0.calc_diff(data, x, u);
        }
        fn calc_diff_from(
            &self,
            data: &mut CostData,
            x: &[DVector<f64>],
            u: &[DVector<f64>],
            first: usize,
        ) {
            self.0.calc_diff_from(data, x, u, first);
        }
    }

    #[test]
    fn sum_cost_adding_terms_in_place_is_bitwise_the_workspace_sum() {
        let terms = || -> Vec<(f64, Box<dyn Cost>)> {
            let norm = NormWeights {
                kind: NormKind::LogL2,
                l1: 0.1,
                l2: 10.0,
                alpha: 1e-5,
            };
            vec![
                (1e-3, Box::new(ActionCost { wu: vec![1.0, 2.0] })),
                (
                    0.7,
                    Box::new(EndEffectorCost {
                        kinematics: Box::new(TwoLink),
                        q_start: 0,
                        target: vec![0.5, 0.5, 0.0, 1.0, 0.8, 0.0],
                        wp: vec![1.0, 0.5, 2.0, 1.0, 1.0, 0.3],
                        norm,
                        ramp: Ramp::Linear,
                        final_multiplier: 10.0,
                    }),
                ),
                (
                    0.3,
                    Box::new(StateCost {
                        start: 2,
                        target: vec![0.1, -0.2],
                        wp: vec![1.0, 3.0],
                        norm,
                        ramp: Ramp::Quadratic,
                        final_multiplier: 5.0,
                    }),
                ),
            ]
        };
        let direct = SumCost::new(terms());
        let via = SumCost::new(
            terms()
                .into_iter()
                .map(|(w, c)| (w, Box::new(ViaWorkspace(c)) as Box<dyn Cost>))
                .collect(),
        );
        let (x, mut u) = traj(6, 4, 2);
        u.pop(); // the last knot terminal
        for first in [0, 2] {
            let (mut a, mut b) = (CostData::zeros(6, 4, 2), CostData::zeros(6, 4, 2));
            // Twice: the second call must not keep anything of the first.
            for _ in 0..2 {
                direct.calc_diff_from(&mut a, &x, &u, first);
                via.calc_diff_from(&mut b, &x, &u, first);
            }
            assert_eq!(a, b, "first {first}");
            assert!(a.l[first..].iter().all(|l| *l != 0.0));
        }
    }

    #[test]
    fn ramps_have_the_published_profiles() {
        assert_eq!(
            ramp_multipliers(Ramp::Constant, 3, 2.0),
            vec![1.0, 1.0, 2.0]
        );
        assert_eq!(
            ramp_multipliers(Ramp::Linear, 4, 1.0),
            vec![0.25, 0.5, 0.75, 1.0]
        );
        assert_eq!(ramp_multipliers(Ramp::Quadratic, 2, 1.0), vec![0.25, 1.0]);
        assert_eq!(
            ramp_multipliers(Ramp::FinalOnly, 3, 10.0),
            vec![0.0, 0.0, 10.0]
        );
    }

    #[test]
    fn expansion_about_origin_reproduces_the_cost_at_the_sample() {
        let s = StateCost {
            start: 0,
            target: vec![0.2, 0.1],
            wp: vec![1.0; 2],
            norm: NormWeights {
                kind: NormKind::L1L2,
                l1: 0.3,
                l2: 1.0,
                alpha: 1e-2,
            },
            ramp: Ramp::Constant,
            final_multiplier: 1.0,
        };
        let (x, u) = traj(3, 3, 1);
        let d = s.eval(&x, &u);
        let q = quadratic_about_origin(&[(&x, &u, &d)]);
        for t in 0..3 {
            let y = DVector::from_iterator(4, x[t].iter().chain(u[t].iter()).copied());
            let v = q.cc[t] + q.cv[t].dot(&y) + 0.5 * y.dot(&(&q.cm[t] * &y));
            assert!((v - d.l[t]).abs() < 1e-12);
        }
    }
}
