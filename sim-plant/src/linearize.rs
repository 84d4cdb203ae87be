//! Linearisation of the discrete step `x' = F(x, u)` for the known-model iLQR: `fx = ∂F/∂x`,
//! `fu = ∂F/∂u`, by central finite differences of [`Simulator::step_from`] over a whole number of
//! steps.

use crate::error::{SimError, check_len, check_vec};
use crate::integrator::Simulator;
use crate::plant::Plant;

/// Settings of [`linearize`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearizeSettings {
    /// Relative finite-difference step: `ε_i = rel_step · max(1, |z_i|)`.
    pub rel_step: f64,
    /// Number of simulator steps the linearised map spans (e.g. the policy period in steps).
    pub steps: usize,
}

impl Default for LinearizeSettings {
    fn default() -> Self {
        Self {
            rel_step: 1e-6,
            steps: 1,
        }
    }
}

/// Fills `fx` (nx × nx, row-major) and `fu` (nx × nu, row-major) with the derivatives of
/// `F(x, u)` = `settings.steps` steps of `sim` from `x` under constant `u`. The simulator's own
/// state is not changed. Position limits and effort clamps make `F` non-smooth: at a limit the
/// one-sided behaviour is averaged.
pub fn linearize<P: Plant>(
    sim: &mut Simulator<P>,
    x: &[f64],
    u: &[f64],
    settings: &LinearizeSettings,
    fx: &mut [f64],
    fu: &mut [f64],
) -> Result<(), SimError> {
    let nx = sim.plant().nx();
    let nu = sim.plant().nu();
    check_vec("x", x, nx)?;
    check_vec("u", u, nu)?;
    check_len("fx", fx, nx * nx)?;
    check_len("fu", fu, nx * nu)?;
    if settings.steps == 0 || settings.rel_step.is_nan() || settings.rel_step <= 0.0 {
        return Err(SimError::InvalidSettings {
            field: "linearize",
            message: "steps must be >= 1 and rel_step > 0".into(),
        });
    }
    let mut xp = vec![0.0; nx];
    let mut up = u.to_vec();
    let mut plus = vec![0.0; nx];
    let mut minus = vec![0.0; nx];
    let roll = |sim: &mut Simulator<P>, x0: &[f64], u: &[f64], out: &mut [f64]| {
        let mut a = x0.to_vec();
        for _ in 0..settings.steps {
            sim.step_from(&a, u, out)?;
            a.copy_from_slice(out);
        }
        Ok::<(), SimError>(())
    };
    for j in 0..nx {
        let eps = settings.rel_step * x[j].abs().max(1.0);
        xp.copy_from_slice(x);
        xp[j] = x[j] + eps;
        roll(sim, &xp, u, &mut plus)?;
        xp[j] = x[j] - eps;
        roll(sim, &xp, u, &mut minus)?;
        for i in 0..nx {
            fx[i * nx + j] = (plus[i] - minus[i]) / (2.0 * eps);
        }
    }
    for j in 0..nu {
        let eps = settings.rel_step * u[j].abs().max(1.0);
        up[j] = u[j] + eps;
        roll(sim, x, &up, &mut plus)?;
        up[j] = u[j] - eps;
        roll(sim, x, &up, &mut minus)?;
        up[j] = u[j];
        for i in 0..nx {
            fu[i * nu + j] = (plus[i] - minus[i]) / (2.0 * eps);
        }
    }
    Ok(())
}
