//! Small plants with analytic derivatives for testing the solvers: a pendulum and a planar
//! two-link arm, both integrated by semi-implicit Euler (`v' = v + dt a(q, v, τ)`, `q' = q + dt v'`).

use nalgebra::{DMatrix, DVector, Matrix2, Vector2};

use super::ilqr::Dynamics;

/// A damped pendulum, `x = [θ, ω]` (θ = 0 hanging down) \[rad, rad/s\], `u = [τ]` \[N·m\].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PendulumModel {
    /// Mass \[kg\].
    pub mass: f64,
    /// Length \[m\].
    pub length: f64,
    /// Gravity \[m/s²\].
    pub gravity: f64,
    /// Viscous damping \[N·m·s/rad\].
    pub damping: f64,
    /// Time step \[s\].
    pub dt: f64,
}

impl Default for PendulumModel {
    fn default() -> Self {
        Self {
            mass: 1.0,
            length: 1.0,
            gravity: 9.81,
            damping: 0.1,
            dt: 0.02,
        }
    }
}

impl Dynamics for PendulumModel {
    type Data = ();
    fn nx(&self) -> usize {
        2
    }
    fn nu(&self) -> usize {
        1
    }
    fn create_data(&self) {}
    fn calc(&self, _: &mut (), x: &DVector<f64>, u: &DVector<f64>, x_next: &mut DVector<f64>) {
        let ml2 = self.mass * self.length * self.length;
        let acc =
            (u[0] - self.damping * x[1] - self.mass * self.gravity * self.length * x[0].sin())
                / ml2;
        let w = x[1] + self.dt * acc;
        x_next[0] = x[0] + self.dt * w;
        x_next[1] = w;
    }
    fn calc_diff(
        &self,
        _: &mut (),
        x: &DVector<f64>,
        _u: &DVector<f64>,
        fx: &mut DMatrix<f64>,
        fu: &mut DMatrix<f64>,
    ) {
        let ml2 = self.mass * self.length * self.length;
        let (a_th, a_w, a_u) = (
            -self.gravity / self.length * x[0].cos(),
            -self.damping / ml2,
            1.0 / ml2,
        );
        let dt = self.dt;
        fx[(1, 0)] = dt * a_th;
        fx[(1, 1)] = 1.0 + dt * a_w;
        fx[(0, 0)] = 1.0 + dt * fx[(1, 0)];
        fx[(0, 1)] = dt * fx[(1, 1)];
        fu[(1, 0)] = dt * a_u;
        fu[(0, 0)] = dt * fu[(1, 0)];
    }
}

/// A planar two-link arm in a horizontal plane (no gravity), `x = [q1, q2, q̇1, q̇2]`
/// \[rad, rad/s\], `u = [τ1, τ2]` \[N·m\]; uniform links, viscous joint damping.
///
/// `M(q) q̈ + h(q, q̇) + B q̇ = τ` with `M = [[a + 2b cos q2, d + b cos q2], [d + b cos q2, d]]`,
/// `h = b sin q2 [−(2 q̇1 q̇2 + q̇2²), q̇1²]`, `a = I1 + I2 + m1 c1² + m2 (l1² + c2²)`,
/// `b = m2 l1 c2`, `d = I2 + m2 c2²`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoLinkArmModel {
    /// Link masses \[kg\].
    pub mass: [f64; 2],
    /// Link lengths \[m\].
    pub length: [f64; 2],
    /// Viscous damping per joint \[N·m·s/rad\].
    pub damping: f64,
    /// Time step \[s\].
    pub dt: f64,
}

impl Default for TwoLinkArmModel {
    fn default() -> Self {
        Self {
            mass: [1.0, 1.0],
            length: [1.0, 1.0],
            damping: 0.05,
            dt: 0.01,
        }
    }
}

impl TwoLinkArmModel {
    fn constants(&self) -> (f64, f64, f64) {
        let [m1, m2] = self.mass;
        let [l1, l2] = self.length;
        let (c1, c2) = (0.5 * l1, 0.5 * l2);
        let (i1, i2) = (m1 * l1 * l1 / 12.0, m2 * l2 * l2 / 12.0);
        (
            i1 + i2 + m1 * c1 * c1 + m2 * (l1 * l1 + c2 * c2),
            m2 * l1 * c2,
            i2 + m2 * c2 * c2,
        )
    }

    fn mass_matrix(&self, q2: f64) -> Matrix2<f64> {
        let (a, b, d) = self.constants();
        let c = q2.cos();
        Matrix2::new(a + 2.0 * b * c, d + b * c, d + b * c, d)
    }

    /// Joint accelerations `q̈` \[rad/s²\] and the inverse mass matrix.
    fn acceleration(&self, x: &DVector<f64>, u: &DVector<f64>) -> (Vector2<f64>, Matrix2<f64>) {
        let (_, b, _) = self.constants();
        let (q2, v1, v2) = (x[1], x[2], x[3]);
        let s = q2.sin();
        let h = Vector2::new(-b * s * (2.0 * v1 * v2 + v2 * v2), b * s * v1 * v1);
        let tau = Vector2::new(u[0], u[1]) - h - self.damping * Vector2::new(v1, v2);
        // M is symmetric positive definite for every q2 (a d − (d + b c)² > 0 for uniform links).
        let m_inv = self
            .mass_matrix(q2)
            .try_inverse()
            .unwrap_or_else(Matrix2::identity);
        (m_inv * tau, m_inv)
    }
}

impl Dynamics for TwoLinkArmModel {
    type Data = ();
    fn nx(&self) -> usize {
        4
    }
    fn nu(&self) -> usize {
        2
    }
    fn create_data(&self) {}
    fn calc(&self, _: &mut (), x: &DVector<f64>, u: &DVector<f64>, x_next: &mut DVector<f64>) {
        let (qdd, _) = self.acceleration(x, u);
        let dt = self.dt;
        let (v1, v2) = (x[2] + dt * qdd[0], x[3] + dt * qdd[1]);
        x_next[0] = x[0] + dt * v1;
        x_next[1] = x[1] + dt * v2;
        x_next[2] = v1;
        x_next[3] = v2;
    }
    fn calc_diff(
        &self,
        _: &mut (),
        x: &DVector<f64>,
        u: &DVector<f64>,
        fx: &mut DMatrix<f64>,
        fu: &mut DMatrix<f64>,
    ) {
        let (_, b, _) = self.constants();
        let (q2, v1, v2) = (x[1], x[2], x[3]);
        let (s, c) = (q2.sin(), q2.cos());
        let (qdd, m_inv) = self.acceleration(x, u);
        // ∂q̈/∂q2 = −M⁻¹ (∂M/∂q2 q̈ + ∂h/∂q2); ∂q̈/∂q1 = 0.
        let dm = Matrix2::new(-2.0 * b * s, -b * s, -b * s, 0.0);
        let dh_dq2 = Vector2::new(-b * c * (2.0 * v1 * v2 + v2 * v2), b * c * v1 * v1);
        let a_q2 = -m_inv * (dm * qdd + dh_dq2);
        // ∂q̈/∂q̇ = −M⁻¹ (∂h/∂q̇ + B).
        let dh_dv = Matrix2::new(
            -2.0 * b * s * v2,
            -2.0 * b * s * (v1 + v2),
            2.0 * b * s * v1,
            0.0,
        );
        let a_v = -m_inv * (dh_dv + Matrix2::identity() * self.damping);
        let mut a_q = Matrix2::zeros();
        a_q.set_column(1, &a_q2);
        let dt = self.dt;
        let id = Matrix2::identity();
        let dvq = a_q * dt;
        let dvv = id + a_v * dt;
        let dvu = m_inv * dt;
        fx.view_mut((2, 0), (2, 2)).copy_from(&dvq);
        fx.view_mut((2, 2), (2, 2)).copy_from(&dvv);
        fx.view_mut((0, 0), (2, 2)).copy_from(&(id + dvq * dt));
        fx.view_mut((0, 2), (2, 2)).copy_from(&(dvv * dt));
        fu.view_mut((2, 0), (2, 2)).copy_from(&dvu);
        fu.view_mut((0, 0), (2, 2)).copy_from(&(dvu * dt));
    }
}
