//! The episode data as the fits take it: validation, and the `[x_t; u_t; x_{t+1}]` points.
//!
//! Shared by the per-step fit ([`super::fit`]) and the prior ([`super::prior`]), which both read
//! the same layout: `x[i]` is `T×dX`, `u[i]` is `T×dU`, one matrix per episode.

use nalgebra::{DMatrix, DVector};

use super::DynamicsError;

/// Checks a data set and returns `(N, T, dX, dU)`.
///
/// Every episode must have the first one's shape, `T ≥ 2`, and only finite values; a NaN or
/// infinity is reported with its episode, step and component.
pub fn validate_episodes(
    x: &[DMatrix<f64>],
    u: &[DMatrix<f64>],
) -> Result<(usize, usize, usize, usize), DynamicsError> {
    if x.len() != u.len() {
        return Err(DynamicsError::EpisodeCountMismatch {
            x: x.len(),
            u: u.len(),
        });
    }
    let (Some(x0), Some(u0)) = (x.first(), u.first()) else {
        return Err(DynamicsError::NoEpisodes);
    };
    let (t, dx) = x0.shape();
    let du = u0.ncols();
    if t < 2 {
        return Err(DynamicsError::TooShort { t });
    }
    for (what, eps, cols) in [("x", x, dx), ("u", u, du)] {
        for (i, m) in eps.iter().enumerate() {
            if m.shape() != (t, cols) {
                return Err(DynamicsError::EpisodeShape {
                    what,
                    episode: i,
                    rows: t,
                    cols,
                    got_rows: m.nrows(),
                    got_cols: m.ncols(),
                });
            }
            for step in 0..t {
                if let Some(component) = (0..cols).find(|&c| !m[(step, c)].is_finite()) {
                    return Err(DynamicsError::NonFinite {
                        what,
                        episode: i,
                        step,
                        component,
                    });
                }
            }
        }
    }
    Ok((x.len(), t, dx, du))
}

/// The points `[x_t; u_t; x_{t+1}]` of step `t`, one column per episode (`D×N`).
pub fn step_points(x: &[DMatrix<f64>], u: &[DMatrix<f64>], t: usize) -> DMatrix<f64> {
    let dx = x[0].ncols();
    let du = u[0].ncols();
    let mut y = DMatrix::zeros(2 * dx + du, x.len());
    for (i, (xi, ui)) in x.iter().zip(u).enumerate() {
        let mut c = y.column_mut(i);
        c.rows_mut(0, dx).tr_copy_from(&xi.row(t));
        c.rows_mut(dx, du).tr_copy_from(&ui.row(t));
        c.rows_mut(dx + du, dx).tr_copy_from(&xi.row(t + 1));
    }
    y
}

/// All points `[x_t; u_t; x_{t+1}]`, `t < T−1`, episode by episode (`D×N(T−1)`).
pub fn all_points(x: &[DMatrix<f64>], u: &[DMatrix<f64>]) -> DMatrix<f64> {
    let dx = x[0].ncols();
    let du = u[0].ncols();
    let t = x[0].nrows();
    let mut y = DMatrix::zeros(2 * dx + du, x.len() * (t - 1));
    for (i, (xi, ui)) in x.iter().zip(u).enumerate() {
        for s in 0..t - 1 {
            let mut c = y.column_mut(i * (t - 1) + s);
            c.rows_mut(0, dx).tr_copy_from(&xi.row(s));
            c.rows_mut(dx, du).tr_copy_from(&ui.row(s));
            c.rows_mut(dx + du, dx).tr_copy_from(&xi.row(s + 1));
        }
    }
    y
}

/// `1/N` variance of each row of `x` about `mean`.
pub(crate) fn population_variance(x: &DMatrix<f64>, mean: &DVector<f64>) -> DVector<f64> {
    let n = x.ncols() as f64;
    DVector::from_fn(x.nrows(), |r, _| {
        x.row(r).iter().map(|v| (v - mean[r]).powi(2)).sum::<f64>() / n
    })
}
