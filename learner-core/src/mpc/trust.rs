//! The plans' trust region: a penalty on leaving the data the learned model was fitted on.
//!
//! A plan optimised against the learned model alone goes where the model promises most, which
//! is where it is wrong: away from its data the per-step fits extrapolate and the mixture
//! guesses, and the plan exploits the errors (the lectures' distribution mismatch). GPS bounds
//! each update by a KL divergence from the controller that produced the data; the planner gets
//! the same bound as a cost, in two terms per step `t`:
//!
//! * the **action term** `d²_u = rᵀ Σ_t⁻¹ r`, `r = u − K_t (x − x̄_t) − ū_t`: how far the plan's
//!   action is from what the base controller (the policy the episode runs: one KL-bounded step
//!   from the controllers whose episodes the model was fitted on) does at that state, in units of its exploration noise
//!   `Σ_t = L_t L_tᵀ` — for a deterministic plan, the per-step KL divergence from the base
//!   controller that GPS's update bounds;
//! * the **state term** `d²_x = (x − μ_x)ᵀ Σ_xx⁻¹ (x − μ_x)`: how far the state is from the
//!   step's data (the `x` marginal of the Gaussian the step's fit conditioned, [`StepFit`]'s
//!   `mean` and `cov`), where the per-step fit holds.
//!
//! The planner's cost gains `½ (w_u d²_u + w_x d²_x)` at every knot `t < T − 1` with a fit. With
//! `D = [−K_t  I]` and the centre `z̄_t = [μ_x; K_t (μ_x − x̄_t) + ū_t]` (where both terms are
//! zero: `D z̄_t` is the base controller's action there) it is one quadratic form,
//! `½ (z − z̄_t)ᵀ M_t (z − z̄_t)` over `z = [x; u]` with
//! `M_t = w_u Dᵀ Σ_t⁻¹ D + w_x [Σ_xx⁻¹ 0; 0 0]`, built once per model.
//!
//! [`StepFit`]: super::StepFit

use nalgebra::{DMatrix, DVector};

use super::{LearnedModelData, MpcError, invalid};
use crate::cost::{CostData, Penalty};

/// The trust region's weights.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrustWeights {
    /// `w_u`: the action term's weight (≥ 0).
    pub action: f64,
    /// `w_x`: the state term's weight (≥ 0).
    pub state: f64,
}

impl TrustWeights {
    /// Checks that both weights are finite and ≥ 0.
    pub fn validate(&self) -> Result<(), MpcError> {
        for (name, w) in [("action", self.action), ("state", self.state)] {
            if !(w.is_finite() && w >= 0.0) {
                return Err(invalid(
                    format!("trust.{name}"),
                    format!("{w} (must be finite and ≥ 0)"),
                ));
            }
        }
        Ok(())
    }

    /// Whether the penalty is zero everywhere.
    pub fn is_zero(&self) -> bool {
        self.action == 0.0 && self.state == 0.0
    }
}

/// The base controller at one step: `u = K (x − x̄) + ū + L ε`.
#[derive(Debug, Clone, PartialEq)]
pub struct BaseStep {
    /// `K` (`dU×dX`).
    pub feedback: DMatrix<f64>,
    /// `x̄` (`dX`).
    pub x: DVector<f64>,
    /// `ū` (`dU`).
    pub u: DVector<f64>,
    /// `L` (`dU×dU`, lower-triangular): the noise is `Σ = L Lᵀ`.
    pub noise_chol: DMatrix<f64>,
}

/// The penalty of one model (see the module doc): `z̄_t` and `M_t` of every step with a fit.
#[derive(Debug, Clone)]
pub struct DataTrust {
    dx: usize,
    du: usize,
    weights: TrustWeights,
    means: Vec<DVector<f64>>,
    metrics: Vec<DMatrix<f64>>,
}

impl DataTrust {
    /// The penalty of `data`'s per-step fits and the base controller `base` (one step per
    /// fitted step at least; unused when `weights.action` is 0) with `weights`;
    /// `regularization` is added to the diagonal of each state covariance before it is inverted
    /// (as the model does). Fails, naming the step, on a covariance or a noise factor that is
    /// not positive definite, and on a base controller that is too short or of other
    /// dimensions.
    pub fn new(
        data: &LearnedModelData,
        base: &[BaseStep],
        weights: TrustWeights,
        regularization: f64,
    ) -> Result<Self, MpcError> {
        weights.validate()?;
        data.validate()?;
        let (dx, du) = (data.dx, data.du);
        let n = dx + du;
        let steps = data.steps.len();
        if weights.action > 0.0 && base.len() < steps {
            return Err(invalid(
                "base controller",
                format!("{} steps, the model has {steps} fitted steps", base.len()),
            ));
        }
        let mut means = Vec::with_capacity(steps);
        let mut metrics = Vec::with_capacity(steps);
        for (t, s) in data.steps.iter().enumerate() {
            let not_pd =
                |what: &str| invalid(format!("steps[{t}].{what}"), "not positive definite");
            let mut sxx = DMatrix::from_fn(dx, dx, |i, j| s.cov[j * n + i]);
            crate::dynamics::niw::symmetrise(&mut sxx);
            for i in 0..dx {
                sxx[(i, i)] += regularization;
            }
            let sxx_inv = sxx.cholesky().ok_or_else(|| not_pd("cov"))?.inverse();
            let mu_x = DVector::from_column_slice(&s.mean[..dx]);
            let mut m = DMatrix::zeros(n, n);
            m.view_mut((0, 0), (dx, dx))
                .copy_from(&(sxx_inv * weights.state));
            let mut centre = DVector::zeros(n);
            centre.rows_mut(0, dx).copy_from(&mu_x);
            if weights.action > 0.0 {
                let b = &base[t];
                if b.feedback.shape() != (du, dx)
                    || b.x.len() != dx
                    || b.u.len() != du
                    || b.noise_chol.shape() != (du, du)
                {
                    return Err(invalid(
                        format!("base controller step {t}"),
                        format!("dimensions do not fit dX = {dx}, dU = {du}"),
                    ));
                }
                let bad_noise = || {
                    invalid(
                        format!("base controller step {t}"),
                        "noise factor is singular",
                    )
                };
                let l = b.noise_chol.lower_triangle();
                // Σ⁻¹ = L⁻ᵀ L⁻¹, from L⁻¹ D (D = [−K I]).
                let mut d = DMatrix::zeros(du, n);
                d.view_mut((0, 0), (du, dx)).copy_from(&(-&b.feedback));
                d.view_mut((0, dx), (du, du)).fill_with_identity();
                let ld = l.solve_lower_triangular(&d).ok_or_else(bad_noise)?;
                m += ld.transpose() * ld * weights.action;
                let u_c = &b.feedback * (&mu_x - &b.x) + &b.u;
                centre.rows_mut(dx, du).copy_from(&u_c);
            }
            crate::dynamics::niw::symmetrise(&mut m);
            if m.iter().chain(centre.iter()).any(|v| !v.is_finite()) {
                return Err(invalid(
                    format!("steps[{t}]"),
                    "the penalty is not finite (the covariance or the base controller's gains overflow)",
                ));
            }
            means.push(centre);
            metrics.push(m);
        }
        Ok(Self {
            dx,
            du,
            weights,
            means,
            metrics,
        })
    }

    /// The weights.
    pub fn weights(&self) -> TrustWeights {
        self.weights
    }
}

impl Penalty for DataTrust {
    /// Adds the penalty's values (and, with `diff`, its gradient and Hessian) to `data` at the
    /// knots `first..` that have an action and a fit. Allocates nothing.
    fn add(
        &self,
        data: &mut CostData,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
        diff: bool,
        first: usize,
    ) {
        let (dx, du, n) = (self.dx, self.du, self.dx + self.du);
        let knots = x.len().min(u.len()).min(self.means.len());
        for t in first..knots {
            let (xt, ut) = (x[t].as_slice(), u[t].as_slice());
            let (mu, m) = (self.means[t].as_slice(), self.metrics[t].as_slice());
            let e = |i: usize| {
                if i < dx {
                    xt[i] - mu[i]
                } else {
                    ut[i - dx] - mu[i]
                }
            };
            let mut s = 0.0;
            // g = M e, column by column of the symmetric M (contiguous in memory), on the
            // storage slices: a view's element iterator cost more than the sums (this was a
            // quarter of an MPC plan).
            for (j, col) in m.chunks_exact(n).enumerate() {
                let mut g = 0.0;
                for i in 0..dx {
                    g += col[i] * (xt[i] - mu[i]);
                }
                for i in dx..n {
                    g += col[i] * (ut[i - dx] - mu[i]);
                }
                s += e(j) * g;
                if diff {
                    if j < dx {
                        data.lx[t][j] += g;
                    } else {
                        data.lu[t][j - dx] += g;
                    }
                }
            }
            data.l[t] += 0.5 * s;
            if diff {
                // lxx += M_xx, lux += M_ux (the columns j < dX), luu += M_uu, column by column.
                let add = |a: &mut [f64], b: &[f64]| a.iter_mut().zip(b).for_each(|(a, b)| *a += b);
                for (j, col) in m.chunks_exact(n).enumerate() {
                    if j < dx {
                        add(
                            &mut data.lxx[t].as_mut_slice()[j * dx..(j + 1) * dx],
                            &col[..dx],
                        );
                        add(
                            &mut data.lux[t].as_mut_slice()[j * du..(j + 1) * du],
                            &col[dx..],
                        );
                    } else {
                        let c = j - dx;
                        add(
                            &mut data.luu[t].as_mut_slice()[c * du..(c + 1) * du],
                            &col[dx..],
                        );
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// [`DataTrust::add`] as it was written on nalgebra's views (the reference of the slices).
    fn add_on_views(
        tr: &DataTrust,
        data: &mut CostData,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
        diff: bool,
        first: usize,
    ) {
        let (dx, n) = (tr.dx, tr.dx + tr.du);
        let knots = x.len().min(u.len()).min(tr.means.len());
        for t in first..knots {
            let (xt, ut, mu, m) = (&x[t], &u[t], &tr.means[t], &tr.metrics[t]);
            let e = |i: usize| {
                if i < dx {
                    xt[i] - mu[i]
                } else {
                    ut[i - dx] - mu[i]
                }
            };
            let mut s = 0.0;
            for j in 0..n {
                let mut g = 0.0;
                for (i, mij) in m.column(j).iter().enumerate() {
                    g += mij * e(i);
                }
                s += e(j) * g;
                if diff {
                    if j < dx {
                        data.lx[t][j] += g;
                    } else {
                        data.lu[t][j - dx] += g;
                    }
                }
            }
            data.l[t] += 0.5 * s;
            if diff {
                data.lxx[t] += m.view((0, 0), (dx, dx));
                data.luu[t] += m.view((dx, dx), (tr.du, tr.du));
                data.lux[t] += m.view((dx, 0), (tr.du, dx));
            }
        }
    }

    #[test]
    fn the_penalty_on_slices_is_bitwise_the_one_on_views() {
        let (dx, du, knots) = (5, 2, 4);
        let n = dx + du;
        let f = |a: usize, b: usize| ((a * 7 + b * 13 + 1) as f64 * 0.43).sin();
        let metrics: Vec<DMatrix<f64>> = (0..knots)
            .map(|t| {
                let a = DMatrix::from_fn(n, n, |i, j| f(i + t, j));
                &a * a.transpose()
            })
            .collect();
        let tr = DataTrust {
            dx,
            du,
            weights: TrustWeights {
                action: 1.0,
                state: 1.0,
            },
            means: (0..knots)
                .map(|t| DVector::from_fn(n, |i, _| f(i, t + 3)))
                .collect(),
            metrics,
        };
        let x: Vec<DVector<f64>> = (0..knots + 1)
            .map(|t| DVector::from_fn(dx, |i, _| f(i + 9, t) * 2.0))
            .collect();
        let u: Vec<DVector<f64>> = (0..knots)
            .map(|t| DVector::from_fn(du, |i, _| f(i + 4, t + 1)))
            .collect();
        for (diff, first) in [(true, 0), (true, 2), (false, 1)] {
            // Non-zero data to add into, as the other terms leave it.
            let mut got = CostData::zeros(knots + 1, dx, du);
            got.l.iter_mut().for_each(|l| *l = 0.25);
            got.lxx.iter_mut().for_each(|m| m.fill(0.5));
            got.lux.iter_mut().for_each(|m| m.fill(-0.5));
            let mut want = got.clone();
            tr.add(&mut got, &x, &u, diff, first);
            add_on_views(&tr, &mut want, &x, &u, diff, first);
            let bits = |d: &CostData| {
                let mut v: Vec<u64> = d.l.iter().map(|v| v.to_bits()).collect();
                for t in 0..d.l.len() {
                    for s in [d.lx[t].as_slice(), d.lu[t].as_slice(), d.lxx[t].as_slice()] {
                        v.extend(s.iter().map(|v| v.to_bits()));
                    }
                    for s in [d.luu[t].as_slice(), d.lux[t].as_slice()] {
                        v.extend(s.iter().map(|v| v.to_bits()));
                    }
                }
                v
            };
            assert_eq!(bits(&got), bits(&want), "diff {diff}, first {first}");
            assert_ne!(got, CostData::zeros(knots + 1, dx, du));
        }
    }
}
