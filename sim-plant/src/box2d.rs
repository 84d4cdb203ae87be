//! A planar rigid-body world solved the way Box2D 2.3 solves it: sequential impulses with warm
//! starting, revolute joints with velocity motors, then non-linear Gauss–Seidel position
//! correction.
//!
//! Only what the GPS worlds use is modelled: dynamic and static bodies whose centre of mass is the
//! body origin, revolute joints (point constraint + motor, no limits) and linear/angular damping,
//! no gravity, no contacts. One [`World::step`] follows Box2D's island solver:
//!
//! 1. integrate velocities (damping `v ← v / (1 + h c)`);
//! 2. per joint, compute anchors and effective masses and apply the warm-start impulses (scaled
//!    by `dt / dt_previous`);
//! 3. `velocity_iterations` passes over the joints, each solving the motor (impulse clamped to
//!    `h · max_motor_torque`) and then the point constraint (2 × 2 block solve);
//! 4. integrate positions (per-step translation and rotation caps);
//! 5. up to `position_iterations` passes of full point-constraint position correction, stopping
//!    when every joint's anchor error is at most the linear slop.
//!
//! Joint order matters to Gauss–Seidel: Box2D solves the joints in island order, which for the
//! GPS arm is joint 2, then joint 1; the caller lists joints in solve order.

use core::f64::consts::PI;

use crate::error::SimError;

/// Box2D's linear slop \[m\]: the position solver stops when every joint is this close.
pub const LINEAR_SLOP: f64 = 0.005;
/// Box2D's per-step translation cap \[m\].
pub const MAX_TRANSLATION: f64 = 2.0;
/// Box2D's per-step rotation cap \[rad\].
pub const MAX_ROTATION: f64 = 0.5 * PI;

/// A rigid body of the planar world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    /// Inverse mass [1/kg] (0 for a static body).
    pub inv_mass: f64,
    /// Inverse rotational inertia about the centre of mass [1/(kg·m²)] (0 for a static body).
    pub inv_inertia: f64,
    /// Centre-of-mass (= body origin) position \[m\].
    pub c: [f64; 2],
    /// Angle \[rad\].
    pub a: f64,
    /// Linear velocity [m/s].
    pub v: [f64; 2],
    /// Angular velocity [rad/s].
    pub w: f64,
    /// Linear damping [1/s].
    pub linear_damping: f64,
    /// Angular damping [1/s].
    pub angular_damping: f64,
}

impl Body {
    /// A static body at `c`, angle `a`.
    pub fn fixed(c: [f64; 2], a: f64) -> Self {
        Self {
            inv_mass: 0.0,
            inv_inertia: 0.0,
            c,
            a,
            v: [0.0; 2],
            w: 0.0,
            linear_damping: 0.0,
            angular_damping: 0.0,
        }
    }

    /// A dynamic body of mass `m` and inertia `i` about its centre of mass.
    pub fn dynamic(m: f64, i: f64, c: [f64; 2], a: f64) -> Self {
        Self {
            inv_mass: 1.0 / m,
            inv_inertia: 1.0 / i,
            ..Self::fixed(c, a)
        }
    }

    /// World point of a body-local point.
    pub fn world_point(&self, local: [f64; 2]) -> [f64; 2] {
        let r = rotate(self.a, local);
        [self.c[0] + r[0], self.c[1] + r[1]]
    }
}

/// A revolute joint with an optional velocity motor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RevoluteJoint {
    /// Index of body A.
    pub body_a: usize,
    /// Index of body B.
    pub body_b: usize,
    /// Anchor in body A's frame \[m\].
    pub local_anchor_a: [f64; 2],
    /// Anchor in body B's frame \[m\].
    pub local_anchor_b: [f64; 2],
    /// `angle_b − angle_a` at which the joint angle is zero \[rad\].
    pub reference_angle: f64,
    /// Whether the motor is on.
    pub enable_motor: bool,
    /// Motor target speed `ω_b − ω_a` [rad/s].
    pub motor_speed: f64,
    /// Motor torque limit [N·m].
    pub max_motor_torque: f64,
    /// Accumulated point-constraint impulse (warm start) [N·s].
    pub impulse: [f64; 2],
    /// Accumulated motor impulse (warm start) [N·m·s].
    pub motor_impulse: f64,
    r_a: [f64; 2],
    r_b: [f64; 2],
    k: [f64; 4],
    motor_mass: f64,
}

impl RevoluteJoint {
    /// A joint between `body_a` and `body_b` at the given local anchors.
    pub fn new(
        body_a: usize,
        body_b: usize,
        local_anchor_a: [f64; 2],
        local_anchor_b: [f64; 2],
        reference_angle: f64,
    ) -> Self {
        Self {
            body_a,
            body_b,
            local_anchor_a,
            local_anchor_b,
            reference_angle,
            enable_motor: false,
            motor_speed: 0.0,
            max_motor_torque: 0.0,
            impulse: [0.0; 2],
            motor_impulse: 0.0,
            r_a: [0.0; 2],
            r_b: [0.0; 2],
            k: [0.0; 4],
            motor_mass: 0.0,
        }
    }

    /// Joint angle `a_b − a_a − reference` \[rad\].
    pub fn angle(&self, bodies: &[Body]) -> f64 {
        bodies[self.body_b].a - bodies[self.body_a].a - self.reference_angle
    }

    /// Joint speed `ω_b − ω_a` [rad/s].
    pub fn speed(&self, bodies: &[Body]) -> f64 {
        bodies[self.body_b].w - bodies[self.body_a].w
    }
}

fn rotate(a: f64, v: [f64; 2]) -> [f64; 2] {
    let (s, c) = a.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

fn cross_vv(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

fn cross_sv(w: f64, r: [f64; 2]) -> [f64; 2] {
    [-w * r[1], w * r[0]]
}

fn solve22(k: [f64; 4], b: [f64; 2]) -> [f64; 2] {
    // k = [k11, k12, k21, k22]
    let mut det = k[0] * k[3] - k[1] * k[2];
    if det != 0.0 {
        det = 1.0 / det;
    }
    [
        det * (k[3] * b[0] - k[1] * b[1]),
        det * (k[0] * b[1] - k[2] * b[0]),
    ]
}

/// A planar world of bodies and revolute joints (joints in solve order).
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    /// The bodies.
    pub bodies: Vec<Body>,
    /// The joints, in the order the solver visits them.
    pub joints: Vec<RevoluteJoint>,
    /// Velocity iterations per step (GPS: 8).
    pub velocity_iterations: usize,
    /// Position iterations per step (GPS: 3).
    pub position_iterations: usize,
    /// Whether impulses are warm-started from the previous step (GPS: on).
    pub warm_starting: bool,
    /// `1 / dt` of the previous step (0 before the first step).
    pub inv_dt0: f64,
}

impl World {
    /// Advances the world by `dt` seconds (one Box2D `Step`); a joint naming a missing body is
    /// an error and leaves the world untouched.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn step(&mut self, dt: f64) -> Result<(), SimError> {
        let nb = self.bodies.len();
        if let Some(j) = self
            .joints
            .iter()
            .find(|j| j.body_a >= nb || j.body_b >= nb)
        {
            return Err(SimError::DimensionMismatch {
                what: "box2d joint body index",
                expected: nb,
                got: j.body_a.max(j.body_b),
            });
        }
        if !(dt > 0.0 && dt.is_finite()) {
            return Err(SimError::InvalidSettings {
                field: "dt",
                message: format!("{dt} (expected a finite step > 0 s)"),
            });
        }
        let h = dt;
        let dt_ratio = self.inv_dt0 * dt;
        // 1. Integrate velocities (no forces, no gravity in these worlds).
        for b in self.bodies.iter_mut().filter(|b| b.inv_mass > 0.0) {
            let lin = 1.0 / (1.0 + h * b.linear_damping);
            b.v = [b.v[0] * lin, b.v[1] * lin];
            b.w *= 1.0 / (1.0 + h * b.angular_damping);
        }
        // 2. Initialise the joint constraints and warm start.
        for j in self.joints.iter_mut() {
            let (ba, bb) = (self.bodies[j.body_a], self.bodies[j.body_b]);
            j.r_a = rotate(ba.a, j.local_anchor_a);
            j.r_b = rotate(bb.a, j.local_anchor_b);
            let (ma, mb, ia, ib) = (ba.inv_mass, bb.inv_mass, ba.inv_inertia, bb.inv_inertia);
            let (ra, rb) = (j.r_a, j.r_b);
            j.k = [
                ma + mb + ra[1] * ra[1] * ia + rb[1] * rb[1] * ib,
                -ra[1] * ra[0] * ia - rb[1] * rb[0] * ib,
                -ra[1] * ra[0] * ia - rb[1] * rb[0] * ib,
                ma + mb + ra[0] * ra[0] * ia + rb[0] * rb[0] * ib,
            ];
            j.motor_mass = ia + ib;
            if j.motor_mass > 0.0 {
                j.motor_mass = 1.0 / j.motor_mass;
            }
            if !j.enable_motor {
                j.motor_impulse = 0.0;
            }
            if self.warm_starting {
                j.impulse = [j.impulse[0] * dt_ratio, j.impulse[1] * dt_ratio];
                j.motor_impulse *= dt_ratio;
                let p = j.impulse;
                let a = &mut self.bodies[j.body_a];
                a.v = [a.v[0] - ma * p[0], a.v[1] - ma * p[1]];
                a.w -= ia * (cross_vv(ra, p) + j.motor_impulse);
                let b = &mut self.bodies[j.body_b];
                b.v = [b.v[0] + mb * p[0], b.v[1] + mb * p[1]];
                b.w += ib * (cross_vv(rb, p) + j.motor_impulse);
            } else {
                j.impulse = [0.0; 2];
                j.motor_impulse = 0.0;
            }
        }
        // 3. Velocity iterations.
        for _ in 0..self.velocity_iterations {
            for j in self.joints.iter_mut() {
                let (ba, bb) = (self.bodies[j.body_a], self.bodies[j.body_b]);
                let (ma, mb, ia, ib) = (ba.inv_mass, bb.inv_mass, ba.inv_inertia, bb.inv_inertia);
                let (mut va, mut wa, mut vb, mut wb) = (ba.v, ba.w, bb.v, bb.w);
                if j.enable_motor && j.motor_mass > 0.0 {
                    let cdot = wb - wa - j.motor_speed;
                    let impulse = -j.motor_mass * cdot;
                    let old = j.motor_impulse;
                    let max = h * j.max_motor_torque;
                    j.motor_impulse = (old + impulse).clamp(-max, max);
                    let impulse = j.motor_impulse - old;
                    wa -= ia * impulse;
                    wb += ib * impulse;
                }
                let wa_ra = cross_sv(wa, j.r_a);
                let wb_rb = cross_sv(wb, j.r_b);
                let cdot = [
                    vb[0] + wb_rb[0] - va[0] - wa_ra[0],
                    vb[1] + wb_rb[1] - va[1] - wa_ra[1],
                ];
                let imp = solve22(j.k, [-cdot[0], -cdot[1]]);
                j.impulse = [j.impulse[0] + imp[0], j.impulse[1] + imp[1]];
                va = [va[0] - ma * imp[0], va[1] - ma * imp[1]];
                wa -= ia * cross_vv(j.r_a, imp);
                vb = [vb[0] + mb * imp[0], vb[1] + mb * imp[1]];
                wb += ib * cross_vv(j.r_b, imp);
                let a = &mut self.bodies[j.body_a];
                a.v = va;
                a.w = wa;
                let b = &mut self.bodies[j.body_b];
                b.v = vb;
                b.w = wb;
            }
        }
        // 4. Integrate positions with the per-step caps.
        for b in self.bodies.iter_mut().filter(|b| b.inv_mass > 0.0) {
            let t = [h * b.v[0], h * b.v[1]];
            let t2 = t[0] * t[0] + t[1] * t[1];
            if t2 > MAX_TRANSLATION * MAX_TRANSLATION {
                let ratio = MAX_TRANSLATION / t2.sqrt();
                b.v = [b.v[0] * ratio, b.v[1] * ratio];
            }
            let r = h * b.w;
            if r * r > MAX_ROTATION * MAX_ROTATION {
                b.w *= MAX_ROTATION / r.abs();
            }
            b.c = [b.c[0] + h * b.v[0], b.c[1] + h * b.v[1]];
            b.a += h * b.w;
        }
        // 5. Position correction.
        for _ in 0..self.position_iterations {
            let mut all_ok = true;
            for j in self.joints.iter() {
                let (ba, bb) = (self.bodies[j.body_a], self.bodies[j.body_b]);
                let (ma, mb, ia, ib) = (ba.inv_mass, bb.inv_mass, ba.inv_inertia, bb.inv_inertia);
                let ra = rotate(ba.a, j.local_anchor_a);
                let rb = rotate(bb.a, j.local_anchor_b);
                let c = [
                    bb.c[0] + rb[0] - ba.c[0] - ra[0],
                    bb.c[1] + rb[1] - ba.c[1] - ra[1],
                ];
                let error = (c[0] * c[0] + c[1] * c[1]).sqrt();
                let k12 = -ia * ra[0] * ra[1] - ib * rb[0] * rb[1];
                let k = [
                    ma + mb + ia * ra[1] * ra[1] + ib * rb[1] * rb[1],
                    k12,
                    k12,
                    ma + mb + ia * ra[0] * ra[0] + ib * rb[0] * rb[0],
                ];
                let s = solve22(k, c);
                let imp = [-s[0], -s[1]];
                let a = &mut self.bodies[j.body_a];
                a.c = [a.c[0] - ma * imp[0], a.c[1] - ma * imp[1]];
                a.a -= ia * cross_vv(ra, imp);
                let b = &mut self.bodies[j.body_b];
                b.c = [b.c[0] + mb * imp[0], b.c[1] + mb * imp[1]];
                b.a += ib * cross_vv(rb, imp);
                all_ok &= error <= LINEAR_SLOP;
            }
            if all_ok {
                break;
            }
        }
        self.inv_dt0 = 1.0 / dt;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_free_body_moves_in_a_straight_line_and_damping_follows_box2d() {
        let mut b = Body::dynamic(1.0, 1.0, [0.0, 0.0], 0.0);
        b.v = [1.0, 2.0];
        b.linear_damping = 0.1;
        let mut w = World {
            bodies: vec![b],
            joints: vec![],
            velocity_iterations: 8,
            position_iterations: 3,
            warm_starting: true,
            inv_dt0: 0.0,
        };
        w.step(0.05).unwrap();
        let v = 1.0 / (1.0 + 0.05 * 0.1);
        assert!((w.bodies[0].v[0] - v).abs() < 1e-15);
        assert!((w.bodies[0].c[1] - 0.05 * 2.0 * v).abs() < 1e-15);
    }

    #[test]
    fn a_saturated_motor_applies_its_torque_limit() {
        // A pendulum-free wheel on a pin: the motor can add at most h * max_torque of impulse.
        let mut j = RevoluteJoint::new(0, 1, [0.0, 0.0], [0.0, 0.0], 0.0);
        j.enable_motor = true;
        j.max_motor_torque = 2.0;
        j.motor_speed = 100.0;
        let mut w = World {
            bodies: vec![
                Body::fixed([0.0, 0.0], 0.0),
                Body::dynamic(1.0, 0.5, [0.0, 0.0], 0.0),
            ],
            joints: vec![j],
            velocity_iterations: 8,
            position_iterations: 3,
            warm_starting: true,
            inv_dt0: 0.0,
        };
        w.step(0.1).unwrap();
        // Δω = h τ / I = 0.1 · 2 / 0.5.
        assert!((w.bodies[1].w - 0.4).abs() < 1e-12);
    }
}
