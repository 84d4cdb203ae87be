//! The learned model at any `(t, x, u)`: the per-step fit near the step's data, the GMM
//! conditioned at `(x, u)` elsewhere.
//!
//! With `z = [x; u]` (`n = dX + dU`):
//!
//! * **Near test.** Step `t`'s `[x; u]` Gaussian `N(μ_t, Σ_t)` ([`StepFit`]): `z` is near when
//!   `d² = (z − μ_t)ᵀ Σ_t⁻¹ (z − μ_t) ≤ n + s·√(2n)` with `s` =
//!   [`ModelSettings::near_sigmas`] (3): a point drawn from that Gaussian has `d² ~ χ²_n`, of
//!   mean `n` and standard deviation `√(2n)`, so the test accepts the step's own data and refuses
//!   what lies `s` standard deviations of `d²` beyond it. Then `x' = F_t z + f_t`.
//! * **Mixture.** Otherwise (and at steps without a fit) cluster `k` of the mixture over
//!   `[x; u; x']` gives the marginal `N(μ_k^z, Σ_k^zz)` of `z` and the conditional regression
//!   `x' ≈ F_k z + f_k`, `F_k = Σ_k^{x'z} (Σ_k^zz)⁻¹`, `f_k = μ_k^{x'} − F_k μ_k^z`; the
//!   responsibilities `r_k(z) ∝ π_k N(z | μ_k^z, Σ_k^zz)` weight them:
//!   `x' = Σ_k r_k(z) (F_k z + f_k)`. The linearisation at `z` is `A = Σ_k r_k(z) F_k^x`,
//!   `B = Σ_k r_k(z) F_k^u` — the responsibilities held fixed (their own derivative is left
//!   out: the local model is the mixture of the clusters' regressions *at* `z`, as the GPS
//!   prior conditions a mixture into one Gaussian, and it keeps the planner's linearisation
//!   smooth where two clusters meet).
//!
//! The switch between the two is a hard one at the threshold: the model is continuous in `z`
//! within each region and the planner's line search only needs a descent, which it checks on
//! the model itself.

// Index loops mirror the maths (sums over i, j, k) in the small dense kernels.
#![allow(clippy::needless_range_loop)]

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::{LearnedModelData, MpcError, invalid};
use crate::dynamics::linreg::condition;
use crate::dynamics::{DynamicsError, Gmm};

/// Which model gave the prediction at a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelUsed {
    /// The step's own linear fit (`(x, u)` near the step's data).
    StepFit,
    /// The GMM conditioned at `(x, u)`.
    Mixture,
    /// A known model (the simulator's: the yardstick).
    True,
}

impl ModelUsed {
    /// One letter for compact logs: `s` step fit, `g` mixture (GMM), `t` true model.
    pub fn letter(self) -> char {
        match self {
            Self::StepFit => 's',
            Self::Mixture => 'g',
            Self::True => 't',
        }
    }
}

/// Settings of the learned model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModelSettings {
    /// The near test's threshold in standard deviations of `d²` beyond its mean:
    /// `d² ≤ n + near_sigmas·√(2n)` (3.0). Negative infinity: never near (the mixture
    /// everywhere); infinity: the step fits wherever there is one.
    pub near_sigmas: f64,
    /// Added to the diagonal of every `[x; u]` covariance (the clusters' and the steps') before
    /// it is factored (1e-6, as the fit's regularisation).
    pub regularization: f64,
    /// Clusters whose responsibility is below this are left out of the mixture's regression
    /// (1e-9; their share is renormalised away).
    pub min_responsibility: f64,
}

impl Default for ModelSettings {
    fn default() -> Self {
        Self {
            near_sigmas: 3.0,
            regularization: 1e-6,
            min_responsibility: 1e-9,
        }
    }
}

impl ModelSettings {
    /// Checks ranges.
    pub fn validate(&self) -> Result<(), MpcError> {
        if self.near_sigmas.is_nan() {
            return Err(invalid("near_sigmas", "is NaN"));
        }
        if !(self.regularization >= 0.0 && self.regularization.is_finite()) {
            return Err(invalid(
                "regularization",
                format!("{} (must be finite and ≥ 0)", self.regularization),
            ));
        }
        if !(0.0..1.0).contains(&self.min_responsibility) {
            return Err(invalid(
                "min_responsibility",
                format!("{} (must be in [0, 1))", self.min_responsibility),
            ));
        }
        Ok(())
    }
}

/// One cluster's marginal over `z` and its regression of `x'` on `z`.
#[derive(Debug, Clone)]
struct Cluster {
    /// `log π_k − ½ log det Σ_k^zz − n/2 log 2π`.
    log_c: f64,
    fm: DMatrix<f64>,
    fv: DVector<f64>,
}

/// One step's fit and its near test.
#[derive(Debug, Clone)]
struct Step {
    fm: DMatrix<f64>,
    fv: DVector<f64>,
    /// `L⁻¹` of the step's `[x; u]` covariance, lower triangle packed ([`pack_lower`], `K` = 1).
    linv: Vec<f64>,
    /// `L⁻¹ μ`: the distance is `|L⁻¹ z − L⁻¹ μ|`.
    linv_mean: DVector<f64>,
    threshold: f64,
}

/// The learned model (see the module doc), built once from [`LearnedModelData`].
#[derive(Debug, Clone)]
pub struct LearnedModel {
    dx: usize,
    du: usize,
    horizon: usize,
    settings: ModelSettings,
    clusters: Vec<Cluster>,
    /// Every cluster's `L_k⁻¹` (`Σ_k^zz = L_k L_kᵀ`), the lower triangles packed together
    /// ([`pack_lower`]: `K·n(n+1)/2`), so that all the responsibilities' distances come from one
    /// pass of long vector operations.
    linv_stack: Vec<f64>,
    /// Every cluster's `L_k⁻¹ μ_k^z`, interleaved as [`pack_lower`] (entry `i·K + k`).
    linv_mean_stack: DVector<f64>,
    steps: Vec<Step>,
}

/// The workspace of one evaluation of a [`LearnedModel`].
#[derive(Debug, Clone)]
pub struct LearnedModelWork {
    z: DVector<f64>,
    c: DVector<f64>,
    v: DVector<f64>,
    w: DVector<f64>,
    logr: Vec<f64>,
    /// The 8 running sums per cluster of [`interleaved_norms2`].
    acc: Vec<f64>,
    fm: DMatrix<f64>,
    fv: DVector<f64>,
}

/// `Lᵀ`-free inverse of the lower Cholesky factor of `a` (`a = L Lᵀ`), and `log det a`.
fn inverse_factor(a: &DMatrix<f64>) -> Option<(DMatrix<f64>, f64)> {
    let chol = a.clone().cholesky()?;
    let l = chol.l();
    let logdet = 2.0 * l.diagonal().iter().map(|v| v.ln()).sum::<f64>();
    let n = a.nrows();
    let linv = l.solve_lower_triangular(&DMatrix::identity(n, n))?;
    (logdet.is_finite() && linv.iter().all(|v| v.is_finite())).then_some((linv, logdet))
}

/// The lower triangles of the square `ls` (`K` of them, `n×n`) packed together by columns and
/// interleaved: for `j = 0 … n−1`, for `i = j … n−1`, the `K` entries `ls[k][(i, j)]`. With
/// the right-hand sides interleaved the same way (`m[i·K + k]`), [`lower_residual`] runs down
/// each column of all of them as one long vector.
fn pack_lower(ls: &[&DMatrix<f64>]) -> Vec<f64> {
    let kk = ls.len();
    let n = ls.first().map_or(0, |l| l.nrows());
    let mut out = Vec::with_capacity(kk * n * (n + 1) / 2);
    for j in 0..n {
        for i in j..n {
            out.extend(ls.iter().map(|l| l[(i, j)]));
        }
    }
    out
}

/// `out[i·K + k] = (L_k z − m_k)_i` for the `K` lower-triangular `L_k` packed by
/// [`pack_lower`] (`m`, `out` interleaved as there): the products of the structural zeros above
/// the diagonals (the inverse of a lower factor has exact zeros there) are left out, which
/// changes no bit of the result for a finite `z` — each sum is accumulated column by column as
/// `gemv` does (`L_i0 z_0 − m_i`, then `+ L_ij z_j` for `j = 1, 2, …`).
fn lower_residual(packed: &[f64], m: &[f64], z: &[f64], out: &mut [f64]) {
    let n = z.len();
    let kk = out.len().checked_div(n).unwrap_or(0);
    let (col, mut rest) = packed.split_at(n * kk);
    for ((o, l), m) in out.iter_mut().zip(col).zip(m) {
        *o = l * z[0] + -m;
    }
    // Two columns a pass (`(o + a·z_j) + b·z_{j+1}`: the same two roundings in the same order
    // as two passes), which halves the loads and stores of `out`.
    let mut j = 1;
    while j + 1 < n {
        let (a, r) = rest.split_at((n - j) * kk);
        let (b, r) = r.split_at((n - j - 1) * kk);
        let (za, zb) = (z[j], z[j + 1]);
        let (row_j, below) = out[j * kk..].split_at_mut(kk);
        for (o, l) in row_j.iter_mut().zip(&a[..kk]) {
            *o += l * za;
        }
        for ((o, la), lb) in below.iter_mut().zip(&a[kk..]).zip(b) {
            *o = (*o + la * za) + lb * zb;
        }
        rest = r;
        j += 2;
    }
    if j < n {
        let zj = z[j];
        for (o, l) in out[j * kk..].iter_mut().zip(rest) {
            *o += l * zj;
        }
    }
}

/// `out[k] = |v_k|²` for the `K = out.len()` vectors interleaved in `v` (`v[i·K + k]`), summed
/// as nalgebra's `norm_squared` sums one vector — 8 running sums over the rows `i ≡ r (mod 8)`
/// of the first `8·⌊n/8⌋` rows, folded as `(s0 + s4) + (s1 + s5) + (s2 + s6) + (s3 + s7)`, then
/// the last `n mod 8` rows one by one — so the result is bitwise that of gathering each vector
/// and calling `norm_squared`, without the strided gathers (all `K` sums run as one long vector
/// per row). `acc` (`8·K`) is the scratch of the running sums.
fn interleaved_norms2(v: &[f64], acc: &mut [f64], out: &mut [f64]) {
    let kk = out.len();
    let n = v.len().checked_div(kk).unwrap_or(0);
    let full = n - n % 8;
    acc.fill(0.0);
    for (i, row) in v.chunks_exact(kk).take(full).enumerate() {
        let r = i % 8;
        for (a, x) in acc[r * kk..(r + 1) * kk].iter_mut().zip(row) {
            *a += x * x;
        }
    }
    for (k, o) in out.iter_mut().enumerate() {
        let s = |r: usize| acc[r * kk + k];
        let mut res = 0.0;
        res += s(0) + s(4);
        res += s(1) + s(5);
        res += s(2) + s(6);
        res += s(3) + s(7);
        *o = res;
    }
    for row in v.chunks_exact(kk).skip(full) {
        for (o, x) in out.iter_mut().zip(row) {
            *o += x * x;
        }
    }
}

/// `|L⁻¹ z − L⁻¹ μ|²` (`L⁻¹` packed by columns) with `c` as the scratch.
fn mahalanobis2(
    linv: &[f64],
    linv_mu: &DVector<f64>,
    z: &DVector<f64>,
    c: &mut DVector<f64>,
) -> f64 {
    lower_residual(linv, linv_mu.as_slice(), z.as_slice(), c.as_mut_slice());
    c.norm_squared()
}

impl LearnedModel {
    /// Builds the model: factors every cluster's and step's `[x; u]` covariance and conditions
    /// every cluster (fails, naming it, on a covariance that is not positive definite).
    pub fn new(data: &LearnedModelData, settings: ModelSettings) -> Result<Self, MpcError> {
        settings.validate()?;
        data.validate()?;
        let (dx, du) = (data.dx, data.du);
        let n = dx + du;
        let gmm = Gmm::from_state(&data.gmm)?;
        let mut clusters = Vec::with_capacity(gmm.clusters());
        let kk = gmm.clusters();
        let mut linv_mean_stack = DVector::zeros(kk * n);
        let mut linvs = Vec::with_capacity(kk);
        let half_log_2pi = 0.5 * n as f64 * std::f64::consts::TAU.ln();
        for (k, (mu, sigma)) in gmm.means().iter().zip(gmm.covariances()).enumerate() {
            let mut s = sigma.clone();
            for i in 0..n {
                s[(i, i)] += settings.regularization;
            }
            let c = condition(mu, &s, dx, du, k).map_err(|e| match e {
                DynamicsError::NotPositiveDefinite { .. } => invalid(
                    format!("gmm.sigma[{k}]"),
                    "the [x, u] block is not positive definite",
                ),
                e => MpcError::Dynamics(e),
            })?;
            let szz = s.view((0, 0), (n, n)).into_owned();
            let (linv, logdet) = inverse_factor(&szz).ok_or_else(|| {
                invalid(
                    format!("gmm.sigma[{k}]"),
                    "the [x, u] block is not positive definite",
                )
            })?;
            let lm = &linv * mu.rows(0, n);
            for i in 0..n {
                linv_mean_stack[i * kk + k] = lm[i];
            }
            linvs.push(linv);
            clusters.push(Cluster {
                log_c: gmm.logmass()[k] - 0.5 * logdet - half_log_2pi,
                fm: c.fm,
                fv: c.fv,
            });
        }
        let linv_stack = pack_lower(&linvs.iter().collect::<Vec<_>>());
        let threshold = n as f64 + settings.near_sigmas * (2.0 * n as f64).sqrt();
        let mut steps = Vec::with_capacity(data.steps.len());
        for (t, s) in data.steps.iter().enumerate() {
            let mut cov = DMatrix::from_column_slice(n, n, &s.cov);
            crate::dynamics::niw::symmetrise(&mut cov);
            for i in 0..n {
                cov[(i, i)] += settings.regularization;
            }
            let (linv, _) = inverse_factor(&cov)
                .ok_or_else(|| invalid(format!("steps[{t}].cov"), "not positive definite"))?;
            steps.push(Step {
                fm: DMatrix::from_column_slice(dx, n, &s.fm),
                fv: DVector::from_column_slice(&s.fv),
                linv_mean: &linv * DVector::from_column_slice(&s.mean),
                linv: pack_lower(&[&linv]),
                threshold,
            });
        }
        Ok(Self {
            dx,
            du,
            horizon: data.horizon,
            settings,
            clusters,
            linv_stack,
            linv_mean_stack,
            steps,
        })
    }

    /// State dimension.
    pub fn dx(&self) -> usize {
        self.dx
    }

    /// Action dimension.
    pub fn du(&self) -> usize {
        self.du
    }

    /// The episode horizon the model was fitted for.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// The settings.
    pub fn settings(&self) -> &ModelSettings {
        &self.settings
    }

    /// A workspace for [`linear_at`](Self::linear_at).
    pub fn work(&self) -> LearnedModelWork {
        let n = self.dx + self.du;
        LearnedModelWork {
            z: DVector::zeros(n),
            c: DVector::zeros(n),
            v: DVector::zeros(self.clusters.len() * n),
            w: DVector::zeros(self.clusters.len()),
            logr: vec![0.0; self.clusters.len()],
            acc: vec![0.0; 8 * self.clusters.len()],
            fm: DMatrix::zeros(self.dx, n),
            fv: DVector::zeros(self.dx),
        }
    }

    /// The squared Mahalanobis distance of `(x, u)` from step `t`'s data and the threshold of the
    /// near test; `None` at a step without a fit.
    pub fn distance2(
        &self,
        w: &mut LearnedModelWork,
        t: usize,
        x: &DVector<f64>,
        u: &DVector<f64>,
    ) -> Option<(f64, f64)> {
        let s = self.steps.get(t)?;
        self.load(w, x, u);
        Some((
            mahalanobis2(&s.linv, &s.linv_mean, &w.z, &mut w.c),
            s.threshold,
        ))
    }

    fn load(&self, w: &mut LearnedModelWork, x: &DVector<f64>, u: &DVector<f64>) {
        w.z.rows_mut(0, self.dx).copy_from(x);
        w.z.rows_mut(self.dx, self.du).copy_from(u);
    }

    /// The local linear model `x' ≈ F [x; u] + f` at step `t` and `(x, u)` into the workspace's
    /// `fm`, `fv` ([`LearnedModelWork::fm`]), and which model it is.
    pub fn linear_at(
        &self,
        w: &mut LearnedModelWork,
        t: usize,
        x: &DVector<f64>,
        u: &DVector<f64>,
    ) -> ModelUsed {
        self.load(w, x, u);
        if let Some(s) = self.steps.get(t)
            && mahalanobis2(&s.linv, &s.linv_mean, &w.z, &mut w.c) <= s.threshold
        {
            w.fm.as_mut_slice().copy_from_slice(s.fm.as_slice());
            w.fv.copy_from(&s.fv);
            return ModelUsed::StepFit;
        }
        // Responsibilities at z: every cluster's L⁻¹ z − L⁻¹ μ (the triangles only, all at once),
        // and their squared norms (all at once too).
        lower_residual(
            &self.linv_stack,
            self.linv_mean_stack.as_slice(),
            w.z.as_slice(),
            w.v.as_mut_slice(),
        );
        interleaved_norms2(w.v.as_slice(), &mut w.acc, &mut w.logr);
        let mut max = f64::NEG_INFINITY;
        for (c, l) in self.clusters.iter().zip(&mut w.logr) {
            *l = c.log_c - 0.5 * *l;
            max = max.max(*l);
        }
        let mut sum = 0.0;
        for (k, l) in w.logr.iter().enumerate() {
            let r = if max.is_finite() {
                (l - max).exp()
            } else {
                1.0
            };
            w.w[k] = r;
            sum += r;
        }
        // On the storage slices (nalgebra's `zip_apply` walks an element iterator, which costs
        // more than the sum itself at these sizes); the first cluster kept writes `0 + r·F_k`,
        // what the sum into a zeroed `F` would, without the zeroing pass.
        w.fv.fill(0.0);
        let mut kept = 0.0;
        let mut none_kept = true;
        for (k, c) in self.clusters.iter().enumerate() {
            let r = w.w[k] / sum;
            if r < self.settings.min_responsibility {
                continue;
            }
            kept += r;
            let terms = w.fm.as_mut_slice().iter_mut().zip(c.fm.as_slice());
            if none_kept {
                terms.for_each(|(a, b)| *a = 0.0 + r * b);
                none_kept = false;
            } else {
                terms.for_each(|(a, b)| *a += r * b);
            }
            w.fv.axpy(r, &c.fv, 1.0);
        }
        if none_kept {
            w.fm.as_mut_slice().fill(0.0);
        }
        if kept > 0.0 && kept != 1.0 {
            w.fm /= kept;
            w.fv /= kept;
        }
        ModelUsed::Mixture
    }

    /// The prediction `x' = F [x; u] + f` of the local model at `(t, x, u)` into `x_next`.
    pub fn predict(
        &self,
        w: &mut LearnedModelWork,
        t: usize,
        x: &DVector<f64>,
        u: &DVector<f64>,
        x_next: &mut DVector<f64>,
    ) -> ModelUsed {
        let used = self.linear_at(w, t, x, u);
        x_next.copy_from(&w.fv);
        x_next.gemv(1.0, &w.fm, &w.z, 1.0);
        used
    }
}

impl LearnedModelWork {
    /// `F` of the last [`LearnedModel::linear_at`] (`dX×(dX+dU)`).
    pub fn fm(&self) -> &DMatrix<f64> {
        &self.fm
    }

    /// `f` of the last [`LearnedModel::linear_at`] (`dX`).
    pub fn fv(&self) -> &DVector<f64> {
        &self.fv
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_packed_triangle_gives_bitwise_the_full_gemv() {
        // Odd and even: the columns go two a pass, an even n leaves the last one alone.
        for n in [8, 9] {
            the_packed_triangle_gives_bitwise_the_full_gemv_at(n);
        }
    }

    fn the_packed_triangle_gives_bitwise_the_full_gemv_at(n: usize) {
        let l = DMatrix::from_fn(n, n, |i, j| {
            if j <= i {
                ((i * 5 + j * 11) as f64 * 0.73).sin() + if i == j { 2.0 } else { 0.0 }
            } else {
                0.0
            }
        });
        let m = DVector::from_fn(n, |i, _| (i as f64 * 1.3).cos());
        let z = DVector::from_fn(n, |i, _| (i as f64 * 0.47).sin() * 4.0 - 1.0);
        let mut want = m.clone();
        want.gemv(1.0, &l, &z, -1.0);
        let mut got = DVector::zeros(n);
        lower_residual(
            &pack_lower(&[&l]),
            m.as_slice(),
            z.as_slice(),
            got.as_mut_slice(),
        );
        assert_eq!(got, want);
        let mut c = DVector::zeros(n);
        assert_eq!(
            mahalanobis2(&pack_lower(&[&l]), &m, &z, &mut c),
            want.norm_squared()
        );
        // Three triangles interleaved: each the gemv of its own.
        let l2 = l.map(|v| v * 0.5 - 0.1).lower_triangle();
        let l3 = l.map(|v| v.cos()).lower_triangle();
        let ls = [&l, &l2, &l3];
        let ms = [m.clone(), m.map(|v| v + 1.0), m.map(|v| -v)];
        let mut mi = vec![0.0; 3 * n];
        for (k, mk) in ms.iter().enumerate() {
            for i in 0..n {
                mi[i * 3 + k] = mk[i];
            }
        }
        let mut out = vec![0.0; 3 * n];
        lower_residual(&pack_lower(&ls), &mi, z.as_slice(), &mut out);
        for (k, (lk, mk)) in ls.iter().zip(&ms).enumerate() {
            let mut want = mk.clone();
            want.gemv(1.0, lk, &z, -1.0);
            for i in 0..n {
                assert_eq!(out[i * 3 + k], want[i], "cluster {k} row {i}");
            }
        }
    }

    #[test]
    fn the_interleaved_norms_are_bitwise_norm_squared() {
        // Below, at and beyond the 8 running sums (the Jaco's n = 24), with a remainder.
        for (n, kk) in [(5, 3), (8, 2), (24, 17), (29, 4)] {
            let v: Vec<f64> = (0..n * kk)
                .map(|i| ((i * 7 + 3) as f64 * 0.61).sin() * 10f64.powi(i as i32 % 5 - 2))
                .collect();
            let mut acc = vec![f64::NAN; 8 * kk];
            let mut got = vec![f64::NAN; kk];
            interleaved_norms2(&v, &mut acc, &mut got);
            for k in 0..kk {
                let vk = DVector::from_fn(n, |i, _| v[i * kk + k]);
                assert_eq!(
                    got[k].to_bits(),
                    vk.norm_squared().to_bits(),
                    "n {n}, vector {k}"
                );
            }
        }
    }
}
