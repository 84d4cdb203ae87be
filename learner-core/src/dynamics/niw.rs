//! The normal-inverse-Wishart prior and the posterior covariance of the per-step regression.
//!
//! With a prior `(μ0, Φ, m, n0)` on the mean and covariance of `y = [x; u; x']`, and `N` points of
//! empirical mean `μ̂` and scatter `S = Σᵢ (yᵢ − μ̂)(yᵢ − μ̂)ᵀ`, the posterior mode of the covariance is
//!
//! ```text
//! Σ = (Φ + S + N m / (N + m) · (μ̂ − μ0)(μ̂ − μ0)ᵀ) / (N + n0).
//! ```
//!
//! As in the published method, the mean used for conditioning is `μ̂` itself, not the posterior
//! mean.

use nalgebra::{DMatrix, DVector};

/// A normal-inverse-Wishart prior over a joint Gaussian: mean `mu0`, scale `phi`, mean strength `m`
/// and degrees of freedom `n0` (both in pseudo-samples).
#[derive(Debug, Clone, PartialEq)]
pub struct NiwPrior {
    /// Prior mean `μ0` (length `D`).
    pub mu0: DVector<f64>,
    /// Prior scale matrix `Φ` (`D×D`, symmetric PSD): a covariance times a pseudo-count.
    pub phi: DMatrix<f64>,
    /// Pseudo-count of the prior mean.
    pub m: f64,
    /// Pseudo-count of the prior covariance.
    pub n0: f64,
}

/// The empirical mean and scatter of the columns of `y` (`D×N`, one point per column).
pub fn mean_and_scatter(y: &DMatrix<f64>) -> (DVector<f64>, DMatrix<f64>) {
    let n = y.ncols();
    let mean = y.column_mean();
    let mut centred = y.clone();
    for mut c in centred.column_iter_mut() {
        c -= &mean;
    }
    let scatter = &centred * centred.transpose();
    debug_assert!(n > 0);
    (mean, scatter)
}

/// The NIW posterior covariance from the prior, the empirical mean `mu_hat` and scatter of `n`
/// points; symmetrised.
pub fn posterior_covariance(
    prior: &NiwPrior,
    mu_hat: &DVector<f64>,
    scatter: &DMatrix<f64>,
    n: usize,
) -> DMatrix<f64> {
    let nf = n as f64;
    let d = mu_hat - &prior.mu0;
    let shift = nf * prior.m / (nf + prior.m);
    let mut sigma = &prior.phi + scatter;
    sigma.ger(shift, &d, &d, 1.0);
    sigma /= nf + prior.n0;
    symmetrise(&mut sigma);
    sigma
}

/// Replaces `a` by `(a + aᵀ) / 2`.
pub fn symmetrise(a: &mut DMatrix<f64>) {
    let n = a.nrows();
    for j in 0..n {
        for i in (j + 1)..n {
            let v = 0.5 * (a[(i, j)] + a[(j, i)]);
            a[(i, j)] = v;
            a[(j, i)] = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn posterior_with_weightless_prior_is_the_scatter_over_n() {
        let y = DMatrix::from_row_slice(2, 3, &[1.0, 2.0, 4.0, 0.0, 1.0, -1.0]);
        let (mu, s) = mean_and_scatter(&y);
        let prior = NiwPrior {
            mu0: DVector::zeros(2),
            phi: DMatrix::zeros(2, 2),
            m: 0.0,
            n0: 0.0,
        };
        let sigma = posterior_covariance(&prior, &mu, &s, 3);
        assert!((sigma - s / 3.0).abs().max() < 1e-15);
    }
}
