//! Conditioning a joint Gaussian over `[x, u, x']` into a linear-Gaussian model of `x'`.
//!
//! With `n = dX + dU`, `A = Σ_{xu,xu}` (`n×n`), `B = Σ_{xu,x'}` (`n×dX`):
//! `F = Bᵀ A⁻¹` (via a Cholesky solve `A Fᵀ = B`), `f = μ_{x'} − F μ_{xu}`,
//! `N = Σ_{x'x'} − F A Fᵀ` (symmetrised).

use nalgebra::{DMatrix, DVector};

use super::DynamicsError;
use super::niw::symmetrise;

/// Smallest accepted squared Cholesky pivot, relative to the largest diagonal entry.
const MIN_PIVOT: f64 = 1e-13;

/// One step's linear-Gaussian model `x' ~ N(fm [x; u] + fv, covar)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Conditional {
    /// `F` (`dX×(dX+dU)`).
    pub fm: DMatrix<f64>,
    /// `f` (`dX`).
    pub fv: DVector<f64>,
    /// `N` (`dX×dX`).
    pub covar: DMatrix<f64>,
    /// Extra diagonal jitter that had to be added to `A` beyond the regularisation (0 normally).
    pub jitter: f64,
}

/// How the regularisation is added to the `[x, u]` block.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum XuRegularization {
    /// `reg · I` on the block's diagonal: a ridge that lifts every direction (the default).
    #[default]
    Diagonal,
    /// `reg` added to every entry of the block (`reg · 11ᵀ`), which is what the published code
    /// does (a slice assignment that fills the whole block, not its diagonal). Needed to
    /// reproduce the peer's fixture; it only lifts the all-ones direction, so a constant state
    /// dimension leaves the block singular and the jitter fallback of [`condition`] takes over.
    EveryEntry,
}

/// Adds `reg` to the leading `n_xu×n_xu` block of `sigma`, on its diagonal or on every entry.
pub fn regularize_xu(sigma: &mut DMatrix<f64>, n_xu: usize, reg: f64, kind: XuRegularization) {
    match kind {
        XuRegularization::Diagonal => {
            for i in 0..n_xu {
                sigma[(i, i)] += reg;
            }
        }
        XuRegularization::EveryEntry => {
            sigma.view_mut((0, 0), (n_xu, n_xu)).add_scalar_mut(reg);
        }
    }
}

/// Conditions the joint Gaussian `N(mu, sigma)` over `[x, u, x']` on `[x, u]`.
///
/// `sigma` must already carry the regularisation. If its `[x, u]` block is not numerically
/// positive definite (a Cholesky pivot below 1e-13 of the largest diagonal entry, for example a
/// constant state dimension with zero regularisation), diagonal
/// jitter growing from `1e-12` of its mean diagonal is added until the Cholesky factorisation
/// succeeds; the amount is returned in [`Conditional::jitter`]. `step` only names the step in the
/// error.
pub fn condition(
    mu: &DVector<f64>,
    sigma: &DMatrix<f64>,
    dx: usize,
    du: usize,
    step: usize,
) -> Result<Conditional, DynamicsError> {
    let n = dx + du;
    let a = sigma.view((0, 0), (n, n)).into_owned();
    let b = sigma.view((0, n), (n, dx));
    let mean_diag = (a.trace() / n as f64).abs();
    let mut jitter = 0.0;
    let mut next_jitter = if mean_diag > 0.0 && mean_diag.is_finite() {
        1e-12 * mean_diag
    } else {
        1e-12
    };
    let chol = loop {
        let mut aj = a.clone();
        if jitter > 0.0 {
            for i in 0..n {
                aj[(i, i)] += jitter;
            }
        }
        // A pivot below 1e-13 of the largest diagonal entry means a direction with no variance
        // (a constant component with rounding noise): solving against it would give huge,
        // meaningless gains, so it counts as a failure too.
        let max_diag = aj.diagonal().max();
        if let Some(c) = aj.cholesky()
            && c.l_dirty()
                .diagonal()
                .iter()
                .all(|p| p * p >= MIN_PIVOT * max_diag)
        {
            break c;
        }
        // 12 decades of jitter: beyond that the block is not a covariance (non-finite entries).
        if next_jitter > 1.0 * mean_diag.max(1.0) {
            return Err(DynamicsError::NotPositiveDefinite { step });
        }
        jitter = next_jitter;
        next_jitter *= 10.0;
    };
    // A Fᵀ = B.
    let ft = chol.solve(&b);
    let fm = ft.transpose();
    let fv = mu.rows(n, dx) - &fm * mu.rows(0, n);
    let mut covar = sigma.view((n, n), (dx, dx)).into_owned();
    // F A Fᵀ = F B since A Fᵀ = B; use the explicit form of the method for the same rounding.
    let mut aj = a;
    for i in 0..n {
        aj[(i, i)] += jitter;
    }
    covar -= &fm * aj * &ft;
    symmetrise(&mut covar);
    Ok(Conditional {
        fm,
        fv,
        covar,
        jitter,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conditioning_a_known_joint_recovers_the_linear_map() {
        // x' = 2 x + 3 u + 1 with x, u independent of variance 1 and 4, noise variance 0.5.
        let (dx, du) = (1, 1);
        let mu = DVector::from_vec(vec![1.0, -1.0, 2.0 * 1.0 - 3.0 * 1.0 + 1.0]);
        let sigma = DMatrix::from_row_slice(
            3,
            3,
            &[
                1.0,
                0.0,
                2.0, //
                0.0,
                4.0,
                12.0, //
                2.0,
                12.0,
                4.0 + 36.0 + 0.5,
            ],
        );
        let c = condition(&mu, &sigma, dx, du, 0).unwrap();
        assert!((c.fm[(0, 0)] - 2.0).abs() < 1e-14);
        assert!((c.fm[(0, 1)] - 3.0).abs() < 1e-14);
        assert!((c.fv[0] - 1.0).abs() < 1e-14);
        assert!((c.covar[(0, 0)] - 0.5).abs() < 1e-13);
        assert_eq!(c.jitter, 0.0);
    }

    #[test]
    fn singular_block_gets_jitter_and_finite_fit() {
        let mu = DVector::from_vec(vec![1.0, 0.0, 1.0]);
        let mut sigma = DMatrix::zeros(3, 3);
        sigma[(1, 1)] = 1.0;
        let c = condition(&mu, &sigma, 1, 1, 4).unwrap();
        assert!(c.jitter > 0.0);
        assert!(c.fm.iter().chain(c.fv.iter()).all(|v| v.is_finite()));
        assert!((c.fv[0] - 1.0).abs() < 1e-12);
    }
}
