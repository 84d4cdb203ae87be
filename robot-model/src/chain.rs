//! Rigid-body algorithms on a [`ChainModel`]: forward kinematics, frame Jacobians, RNEA, CRBA and
//! forward dynamics by a Cholesky solve of the mass matrix.
//!
//! Everything is computed in the root ("world") frame, with spatial vectors taken about the world
//! origin. In that form a joint's motion subspace is `S = (z, o × z)` for a revolute joint with
//! unit axis `z` through the point `o`, `(0, z)` for a prismatic one; body velocities add along the
//! tree (`V_i = V_parent + S_i q̇_i`) and composite inertias are plain sums, so no spatial
//! transforms are needed. A body's inertia about the world origin is kept as (mass `m`, first
//! moment `h = m c`, rotational inertia `J_O`); its momentum for a velocity `(ω, v)` is
//! `(J_O ω + h × v, m v + ω × h)`.
//!
//! Forward dynamics makes one forward sweep (kinematics, velocities, bias accelerations and
//! forces) and one backward sweep (bias torques, composite inertias and the mass-matrix rows
//! together: in world axes a body's composite inertia is final when the sweep reaches it), then an
//! `L D Lᵀ` solve; the per-body quantities live in one array of structs, so each body is touched
//! with one bounds check.
//!
//! All per-step work happens in the preallocated [`ChainData`]; nothing allocates after
//! [`ChainData::new`].

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

type V6 = Vector6<f64>;
type M6 = Matrix6<f64>;

use crate::error::{ModelError, check_len, check_vec};
use crate::model::{ChainModel, JointModel, Pose};
pub use crate::transform::sin_cos;
use crate::transform::{BodyFrame, joint_frame};

type V3 = Vector3<f64>;
type M3 = Matrix3<f64>;

/// Per-body quantities of the last evaluation, all in world axes about the world origin.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Body {
    /// World rotation of the body frame.
    pub(crate) rot: M3,
    /// World position of the body frame origin \[m\].
    pub(crate) pos: V3,
    /// Angular part of the joint's world motion subspace.
    pub(crate) s_w: V3,
    /// Linear part (about the world origin) of the joint's motion subspace.
    pub(crate) s_v: V3,
    /// First moment `m c` about the world origin [kg·m].
    pub(crate) h: V3,
    /// Rotational inertia about the world origin [kg·m²].
    pub(crate) jo: M3,
    pub(crate) vel_w: V3,
    pub(crate) vel_v: V3,
    pub(crate) acc_w: V3,
    pub(crate) acc_v: V3,
    pub(crate) f_n: V3,
    pub(crate) f_f: V3,
    /// Composite (subtree) inertia: mass, first moment, rotational inertia.
    pub(crate) mc: f64,
    pub(crate) hc: V3,
    pub(crate) jc: M3,
}

impl Body {
    fn zero() -> Self {
        Self {
            rot: M3::identity(),
            pos: V3::zeros(),
            s_w: V3::zeros(),
            s_v: V3::zeros(),
            h: V3::zeros(),
            jo: M3::zeros(),
            vel_w: V3::zeros(),
            vel_v: V3::zeros(),
            acc_w: V3::zeros(),
            acc_v: V3::zeros(),
            f_n: V3::zeros(),
            f_f: V3::zeros(),
            mc: 0.0,
            hc: V3::zeros(),
            jc: M3::zeros(),
        }
    }
}

/// Workspace of the rigid-body algorithms for one [`ChainModel`] (the "Data" of the Model/Data split).
#[derive(Debug, Clone)]
pub struct ChainData {
    n: usize,
    pub(crate) bodies: Vec<Body>,
    /// Per-body workspace of the RNEA derivatives (empty until first used).
    pub(crate) deriv: RneaDerivData,
    /// Joint-space mass matrix, row-major n × n.
    mass: Vec<f64>,
    /// Its Cholesky factor (lower, row-major).
    chol: Vec<f64>,
    /// Bias torques `C(q, q̇) q̇ + g(q)`.
    bias: Vec<f64>,
}

impl ChainData {
    /// Allocates the workspace for `model`.
    pub fn new(model: &ChainModel) -> Self {
        let n = model.nq();
        Self {
            n,
            bodies: vec![Body::zero(); n],
            deriv: RneaDerivData::new(n),
            mass: vec![0.0; n * n],
            chol: vec![0.0; n * n],
            bias: vec![0.0; n],
        }
    }

    /// The mass matrix of the last [`ChainModel::crba`] or forward-dynamics call (row-major).
    pub fn mass_matrix(&self) -> &[f64] {
        &self.mass
    }

    /// World pose of body `i` after the last forward-kinematics pass.
    pub fn body_pose(&self, i: usize) -> Option<Pose> {
        let b = self.bodies.get(i)?;
        Some(Pose {
            rotation: b.rot,
            translation: b.pos,
        })
    }

    /// Angular and linear (about the world origin) parts of joint `i`'s world motion subspace
    /// after the last forward-kinematics pass.
    pub fn motion_subspace(&self, i: usize) -> Option<(V3, V3)> {
        let b = self.bodies.get(i)?;
        Some((b.s_w, b.s_v))
    }
}

#[inline]
fn momentum(m: f64, h: &V3, j: &M3, w: &V3, v: &V3) -> (V3, V3) {
    (j * w + h.cross(v), v * m + w.cross(h))
}

/// Newton–Euler forward step of body `i` after its kinematics: velocity, acceleration (bias
/// `Ṡ q̇ = V_i × (S q̇)` plus `S q̈` when `qdd_i` is given; the root accelerates at `a0`) and the
/// net force `I a + V ×* I V`.
#[inline]
pub(crate) fn body_newton_euler(
    m: f64,
    parent: Option<&Body>,
    a0: &V3,
    qdi: f64,
    qdd_i: Option<f64>,
    b: &mut Body,
) {
    let (vw, vv, aw, av) = match parent {
        Some(p) => (p.vel_w, p.vel_v, p.acc_w, p.acc_v),
        None => (V3::zeros(), V3::zeros(), V3::zeros(), *a0),
    };
    let (jw, jv) = (b.s_w * qdi, b.s_v * qdi);
    let (wi, vi) = (vw + jw, vv + jv);
    let mut ai_w = aw + wi.cross(&jw);
    let mut ai_v = av + wi.cross(&jv) + vi.cross(&jw);
    if let Some(a) = qdd_i {
        ai_w += b.s_w * a;
        ai_v += b.s_v * a;
    }
    let (ia_n, ia_f) = momentum(m, &b.h, &b.jo, &ai_w, &ai_v);
    let (pl, pp) = momentum(m, &b.h, &b.jo, &wi, &vi);
    b.f_n = ia_n + wi.cross(&pl) + vi.cross(&pp);
    b.f_f = ia_f + wi.cross(&pp);
    b.vel_w = wi;
    b.vel_v = vi;
    b.acc_w = ai_w;
    b.acc_v = ai_v;
}

/// Kinematics and world inertia of body `i` given its parent's pose (`None`: the root).
#[inline]
fn body_kinematics(j: &JointModel, parent: Option<&Body>, qi: f64, b: &mut Body) {
    let BodyFrame { rot, pos, s_w, s_v } = joint_frame(
        parent.map(|p| (&p.rot, &p.pos)),
        &j.origin,
        &j.axis,
        j.kind,
        qi,
    );
    b.rot = rot;
    b.pos = pos;
    b.s_w = s_w;
    b.s_v = s_v;
    let bi = &j.inertial;
    let r = b.rot;
    let c = b.pos + r * bi.com;
    let ii = &bi.inertia;
    let ic = if ii[(0, 1)] == 0.0 && ii[(0, 2)] == 0.0 && ii[(1, 2)] == 0.0 {
        // Principal axes along the body axes (the URDF-usual case): Σ_k I_k r_k r_kᵀ, six
        // unique entries.
        let d = [ii[(0, 0)], ii[(1, 1)], ii[(2, 2)]];
        let e = |a: usize, b: usize| {
            d[0] * r[(a, 0)] * r[(b, 0)]
                + d[1] * r[(a, 1)] * r[(b, 1)]
                + d[2] * r[(a, 2)] * r[(b, 2)]
        };
        let (xx, yy, zz, xy, xz, yz) = (e(0, 0), e(1, 1), e(2, 2), e(0, 1), e(0, 2), e(1, 2));
        M3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz)
    } else {
        r * ii * r.transpose()
    };
    // Parallel axis to the world origin: J_O = I_c + m (|c|² 1 − c cᵀ).
    let m = bi.mass;
    let (mx, my, mz) = (m * c.x, m * c.y, m * c.z);
    let (pxy, pxz, pyz) = (-mx * c.y, -mx * c.z, -my * c.z);
    let (pxx, pyy, pzz) = (
        my * c.y + mz * c.z,
        mx * c.x + mz * c.z,
        mx * c.x + my * c.y,
    );
    b.h = V3::new(mx, my, mz);
    b.jo = ic + M3::new(pxx, pxy, pxz, pxy, pyy, pyz, pxz, pyz, pzz);
}

impl ChainModel {
    /// Creates the workspace for this model.
    pub fn create_data(&self) -> ChainData {
        ChainData::new(self)
    }

    /// Checks that `data` was made for this model.
    pub fn check_data(&self, data: &ChainData) -> Result<(), ModelError> {
        if data.n != self.nq() || data.bodies.len() != self.nq() {
            return Err(ModelError::DimensionMismatch {
                what: "ChainData (made for another model)",
                expected: self.nq(),
                got: data.n,
            });
        }
        Ok(())
    }

    /// Forward kinematics: world poses of all bodies, joint motion subspaces and body inertias
    /// about the world origin, at `q`.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn forward_kinematics(&self, data: &mut ChainData, q: &[f64]) -> Result<(), ModelError> {
        self.check_data(data)?;
        check_vec("q", q, self.nq())?;
        self.fk_checked(data, q);
        Ok(())
    }

    /// Forward kinematics once `data` and `q` have been validated (lengths: [`Self::check_data`]).
    pub fn fk_checked(&self, data: &mut ChainData, q: &[f64]) {
        for (i, (j, &qi)) in self.joints.iter().zip(q).enumerate() {
            let (head, tail) = data.bodies.split_at_mut(i);
            let parent = j.parent.and_then(|p| head.get(p));
            body_kinematics(j, parent, qi, &mut tail[0]);
        }
    }

    /// World pose of frame `frame` (an index into `self.frames`) after [`Self::forward_kinematics`].
    pub fn frame_pose(&self, data: &ChainData, frame: usize) -> Result<Pose, ModelError> {
        let f = self
            .frames
            .get(frame)
            .ok_or(ModelError::DimensionMismatch {
                what: "frame index",
                expected: self.frames.len(),
                got: frame,
            })?;
        Ok(match f.body.and_then(|b| data.bodies.get(b)) {
            Some(b) => Pose {
                rotation: b.rot,
                translation: b.pos,
            }
            .compose(&f.placement),
            None => f.placement,
        })
    }

    /// Frame Jacobian `J(q)` (6 × n, row-major) of frame `frame` after forward kinematics: rows
    /// 0–2 map `q̇` to the linear velocity of the frame origin, rows 3–5 to the angular velocity,
    /// both in world axes.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn frame_jacobian(
        &self,
        data: &ChainData,
        frame: usize,
        jac: &mut [f64],
    ) -> Result<(), ModelError> {
        let p = self.frame_pose(data, frame)?.translation;
        self.point_jacobian(data, self.frames[frame].body, &p, jac)
    }

    /// World positions (3 per point, into `pos`) and linear Jacobians (3·k × n, row-major, into
    /// `jac`) of the k points fixed to frame `frame` at `offsets` (in the frame's axes, from its
    /// origin), after forward kinematics: the end-effector points of a task, the one definition
    /// the learner's cost and the known-model baseline share. No offsets: nothing to write.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn frame_points(
        &self,
        data: &ChainData,
        frame: usize,
        offsets: &[[f64; 3]],
        pos: &mut [f64],
        jac: &mut [f64],
    ) -> Result<(), ModelError> {
        let n = self.nq();
        check_len("frame points", pos, 3 * offsets.len())?;
        check_len("frame points jacobian", jac, 3 * offsets.len() * n)?;
        let pose = self.frame_pose(data, frame)?;
        let body = self.frames.get(frame).and_then(|f| f.body);
        jac.fill(0.0);
        for (k, o) in offsets.iter().enumerate() {
            let p = pose.transform_point(&V3::from(*o));
            pos[3 * k..3 * k + 3].copy_from_slice(p.as_slice());
            let mut b = body;
            while let Some(i) = b {
                let Some(bd) = data.bodies.get(i) else { break };
                let lin = bd.s_v + bd.s_w.cross(&p);
                for r in 0..3 {
                    jac[(3 * k + r) * n + i] = lin[r];
                }
                b = self.joints[i].parent;
            }
        }
        Ok(())
    }

    /// Jacobian (6 × n, row-major, linear rows first) of the point at world position `p` fixed to
    /// body `body` (`None`: the root, a zero Jacobian) after forward kinematics.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn point_jacobian(
        &self,
        data: &ChainData,
        body: Option<usize>,
        p: &V3,
        jac: &mut [f64],
    ) -> Result<(), ModelError> {
        let n = self.nq();
        check_len("jacobian", jac, 6 * n)?;
        jac.fill(0.0);
        let mut body = body;
        while let Some(b) = body {
            let Some(bd) = data.bodies.get(b) else { break };
            // Velocity of the point p: v_O + ω × p.
            let lin = bd.s_v + bd.s_w.cross(p);
            for r in 0..3 {
                jac[r * n + b] = lin[r];
                jac[(r + 3) * n + b] = bd.s_w[r];
            }
            body = self.joints[b].parent;
        }
        Ok(())
    }

    /// Body twists `V_i = V_parent + S_i q̇_i` after forward kinematics, into the bodies.
    fn velocities_after_fk(&self, data: &mut ChainData, qd: &[f64]) {
        for (i, (j, &qdi)) in self.joints.iter().zip(qd).enumerate() {
            let (head, tail) = data.bodies.split_at_mut(i);
            let b = &mut tail[0];
            let (vw, vv) = match j.parent.and_then(|p| head.get(p)) {
                Some(p) => (p.vel_w, p.vel_v),
                None => (V3::zeros(), V3::zeros()),
            };
            b.vel_w = vw + b.s_w * qdi;
            b.vel_v = vv + b.s_v * qdi;
        }
    }

    /// `∂v_p/∂q` (3 × n, row-major) of the world velocity `v_p = J_p(q) q̇` of the point at world
    /// position `p` fixed to body `body`, after forward kinematics (the Jacobian `∂v_p/∂q̇` is
    /// [`Self::point_jacobian`]'s linear rows). Turning joint `k` moves the body with the twist
    /// `S_k`: `∂V/∂q_k = S_k × (V − V_λ(k))` for the body's twist `V`, `∂p/∂q_k = s_w,k × p + s_v,k`,
    /// and `v_p = v_O + ω × p`.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn point_velocity_derivative(
        &self,
        data: &mut ChainData,
        body: Option<usize>,
        p: &V3,
        qd: &[f64],
        out: &mut [f64],
    ) -> Result<(), ModelError> {
        let n = self.nq();
        check_vec("qd", qd, n)?;
        check_len("velocity derivative", out, 3 * n)?;
        self.check_data(data)?;
        out.fill(0.0);
        self.velocities_after_fk(data, qd);
        let Some(bi) = body else { return Ok(()) };
        let Some(tip) = data.bodies.get(bi) else {
            return Ok(());
        };
        let (ww, wv) = (tip.vel_w, tip.vel_v);
        let mut k = Some(bi);
        while let Some(kk) = k {
            let parent = self.joints[kk].parent;
            let (lw, lv) = match parent.and_then(|p| data.bodies.get(p)) {
                Some(pb) => (pb.vel_w, pb.vel_v),
                None => (V3::zeros(), V3::zeros()),
            };
            let bk = &data.bodies[kk];
            let (rw, rv) = (ww - lw, wv - lv);
            let dw = bk.s_w.cross(&rw);
            let dv = bk.s_w.cross(&rv) + bk.s_v.cross(&rw);
            let dp = bk.s_w.cross(p) + bk.s_v;
            let d = dv + dw.cross(p) + ww.cross(&dp);
            for r in 0..3 {
                out[r * n + kk] = d[r];
            }
            k = parent;
        }
        Ok(())
    }

    /// Recursive Newton–Euler inverse dynamics after forward kinematics:
    /// `tau = M(q) q̈ + C(q, q̇) q̇ + g(q)` (rigid bodies only: no friction, no armature);
    /// `qdd = None` means zero accelerations (the bias torques).
    fn rnea_after_fk(
        &self,
        data: &mut ChainData,
        qd: &[f64],
        qdd: Option<&[f64]>,
        tau: &mut [f64],
    ) {
        let a0 = -self.gravity;
        for (i, (j, &qdi)) in self.joints.iter().zip(qd).enumerate() {
            let (head, tail) = data.bodies.split_at_mut(i);
            let parent = j.parent.and_then(|p| head.get(p));
            let qdd_i = qdd.map(|a| a[i]);
            body_newton_euler(j.inertial.mass, parent, &a0, qdi, qdd_i, &mut tail[0]);
        }
        for i in (0..data.bodies.len()).rev() {
            let (head, tail) = data.bodies.split_at_mut(i);
            let b = &tail[0];
            tau[i] = b.s_w.dot(&b.f_n) + b.s_v.dot(&b.f_f);
            if let Some(p) = self.joints[i].parent.and_then(|p| head.get_mut(p)) {
                p.f_n += b.f_n;
                p.f_f += b.f_f;
            }
        }
    }

    /// Inverse dynamics (RNEA): `tau = M(q) q̈ + C(q, q̇) q̇ + g(q)` of the rigid bodies.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn rnea(
        &self,
        data: &mut ChainData,
        q: &[f64],
        qd: &[f64],
        qdd: &[f64],
        tau: &mut [f64],
    ) -> Result<(), ModelError> {
        let n = self.nq();
        check_vec("qd", qd, n)?;
        check_vec("qdd", qdd, n)?;
        check_len("tau", tau, n)?;
        self.forward_kinematics(data, q)?;
        self.rnea_after_fk(data, qd, Some(qdd), tau);
        Ok(())
    }

    /// Generalised gravity torque `g(q)`: the torque that holds the chain still at `q` [N·m].
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn gravity_torque(
        &self,
        data: &mut ChainData,
        q: &[f64],
        g: &mut [f64],
    ) -> Result<(), ModelError> {
        let n = self.nq();
        check_len("gravity", g, n)?;
        self.forward_kinematics(data, q)?;
        self.gravity_after_fk(data, g);
        Ok(())
    }

    /// Gravity torque after forward kinematics: one backward sweep of the bodies' weights.
    pub(crate) fn gravity_after_fk(&self, data: &mut ChainData, g: &mut [f64]) {
        // Each body's weight as a world wrench about the origin: force m g at the COM c, moment
        // c × m g = h × g; the joint torque opposes the subtree's wrench.
        for (b, j) in data.bodies.iter_mut().zip(&self.joints) {
            b.f_n = b.h.cross(&self.gravity);
            b.f_f = self.gravity * j.inertial.mass;
        }
        for i in (0..data.bodies.len()).rev() {
            let (head, tail) = data.bodies.split_at_mut(i);
            let b = &tail[0];
            g[i] = -(b.s_w.dot(&b.f_n) + b.s_v.dot(&b.f_f));
            if let Some(p) = self.joints[i].parent.and_then(|p| head.get_mut(p)) {
                p.f_n += b.f_n;
                p.f_f += b.f_f;
            }
        }
    }

    /// Writes row `i` of the mass matrix (and its mirror) from body `i`'s composite inertia:
    /// `M_ij = S_jᵀ I^c_i S_i` for `j` = `i` and its ancestors.
    #[inline]
    fn mass_row(&self, bodies: &[Body], i: usize, mass: &mut [f64], armature: bool) {
        let n = bodies.len();
        let b = &bodies[i];
        let (fl, fp) = momentum(b.mc, &b.hc, &b.jc, &b.s_w, &b.s_v);
        let mut k = Some(i);
        while let Some(j) = k {
            let Some(bj) = bodies.get(j) else { break };
            let mij = bj.s_w.dot(&fl) + bj.s_v.dot(&fp);
            mass[i * n + j] = mij;
            mass[j * n + i] = mij;
            k = self.joints[j].parent;
        }
        if armature {
            mass[i * n + i] += self.joints[i].armature;
        }
    }

    /// Composite-rigid-body mass matrix after forward kinematics, into `data.mass`.
    fn crba_after_fk(&self, data: &mut ChainData, armature: bool) {
        for (b, j) in data.bodies.iter_mut().zip(&self.joints) {
            b.mc = j.inertial.mass;
            b.hc = b.h;
            b.jc = b.jo;
        }
        data.mass.fill(0.0);
        for i in (0..data.bodies.len()).rev() {
            let (head, tail) = data.bodies.split_at_mut(i);
            let b = &tail[0];
            if let Some(p) = self.joints[i].parent.and_then(|p| head.get_mut(p)) {
                p.mc += b.mc;
                p.hc += b.hc;
                p.jc += b.jc;
            }
        }
        for i in 0..data.bodies.len() {
            self.mass_row(&data.bodies, i, &mut data.mass, armature);
        }
    }

    /// Joint-space mass matrix `M(q)` (row-major n × n) by the composite-rigid-body algorithm;
    /// with `armature` the joints' reflected rotor inertias are added to the diagonal.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn crba(
        &self,
        data: &mut ChainData,
        q: &[f64],
        armature: bool,
        mass: &mut [f64],
    ) -> Result<(), ModelError> {
        let n = self.nq();
        check_len("mass_matrix", mass, n * n)?;
        self.forward_kinematics(data, q)?;
        self.crba_after_fk(data, armature);
        mass.copy_from_slice(&data.mass);
        Ok(())
    }

    /// Forward dynamics `q̈ = M(q)⁻¹ (tau − C(q, q̇) q̇ − g(q))` by RNEA, CRBA and a Cholesky solve;
    /// `tau` is the total joint torque (friction already included by the caller).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn forward_dynamics(
        &self,
        data: &mut ChainData,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        armature: bool,
        qdd: &mut [f64],
    ) -> Result<(), ModelError> {
        let n = self.nq();
        self.check_data(data)?;
        check_vec("q", q, n)?;
        check_vec("qd", qd, n)?;
        check_vec("tau", tau, n)?;
        check_len("qdd", qdd, n)?;
        self.forward_dynamics_checked(data, q, qd, tau, armature, qdd)
    }

    /// Kinematics, bias torques `C(q, q̇) q̇ + g(q)` (into `data.bias`) and mass matrix (into
    /// `data.mass`) in one forward and one backward sweep, once every argument has been validated.
    pub(crate) fn bias_and_mass_checked(
        &self,
        data: &mut ChainData,
        q: &[f64],
        qd: &[f64],
        armature: bool,
    ) {
        let a0 = -self.gravity;
        for (i, ((j, &qi), &qdi)) in self.joints.iter().zip(q).zip(qd).enumerate() {
            let (head, tail) = data.bodies.split_at_mut(i);
            let b = &mut tail[0];
            let parent = j.parent.and_then(|p| head.get(p));
            body_kinematics(j, parent, qi, b);
            let m = j.inertial.mass;
            body_newton_euler(m, parent, &a0, qdi, None, b);
            b.mc = m;
            b.hc = b.h;
            b.jc = b.jo;
        }
        for i in (0..data.bodies.len()).rev() {
            {
                let (head, tail) = data.bodies.split_at_mut(i);
                let b = &tail[0];
                data.bias[i] = b.s_w.dot(&b.f_n) + b.s_v.dot(&b.f_f);
                if let Some(p) = self.joints[i].parent.and_then(|p| head.get_mut(p)) {
                    p.f_n += b.f_n;
                    p.f_f += b.f_f;
                    p.mc += b.mc;
                    p.hc += b.hc;
                    p.jc += b.jc;
                }
            }
            // Every descendant has been added: body i's composite inertia is final.
            self.mass_row(&data.bodies, i, &mut data.mass, armature);
        }
    }

    /// Forward dynamics once every argument has been validated (lengths and finiteness, as
    /// [`Self::forward_dynamics`] does).
    pub fn forward_dynamics_checked(
        &self,
        data: &mut ChainData,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        armature: bool,
        qdd: &mut [f64],
    ) -> Result<(), ModelError> {
        let n = self.nq();
        self.bias_and_mass_checked(data, q, qd, armature);
        for ((a, t), b) in qdd.iter_mut().zip(tau).zip(&data.bias) {
            *a = t - b;
        }
        solve_spd(&data.mass, &mut data.chol, n, qdd)?;
        Ok(())
    }

    /// Kinetic and potential energy at `(q, q̇)` \[J\]; potential is `−Σ m g·c` (zero at the root
    /// origin). With `armature`, the rotor energy `½ Σ I_a q̇²` is included in the kinetic part.
    pub fn energy(
        &self,
        data: &mut ChainData,
        q: &[f64],
        qd: &[f64],
        armature: bool,
    ) -> Result<(f64, f64), ModelError> {
        let n = self.nq();
        check_vec("qd", qd, n)?;
        self.forward_kinematics(data, q)?;
        let mut kinetic = 0.0;
        let mut potential = 0.0;
        self.velocities_after_fk(data, qd);
        for ((b, j), &qdi) in data.bodies.iter().zip(&self.joints).zip(qd) {
            let (wi, vi) = (b.vel_w, b.vel_v);
            let m = j.inertial.mass;
            let (l, p) = momentum(m, &b.h, &b.jo, &wi, &vi);
            kinetic += 0.5 * (wi.dot(&l) + vi.dot(&p));
            potential -= self.gravity.dot(&b.h);
            if armature {
                kinetic += 0.5 * j.armature * qdi * qdi;
            }
        }
        Ok((kinetic, potential))
    }
}

/// Cholesky factorisation `A = L Lᵀ` of a symmetric row-major n × n matrix into the lower
/// triangle of `l` (the strict upper triangle of `l` is left as it was).
///
/// # Real-time
/// Does not allocate, block, or panic.
pub fn cholesky_in_place(a: &[f64], l: &mut [f64], n: usize) -> Result<(), ModelError> {
    check_len("cholesky input", a, n * n)?;
    check_len("cholesky factor", l, n * n)?;
    for j in 0..n {
        // Rows 0..=j of L are final; split so row j can be read while rows below are written.
        let (done, rest) = l.split_at_mut((j + 1) * n);
        let row_j = &mut done[j * n..(j + 1) * n];
        let d = a[j * n + j] - dot(&row_j[..j], &row_j[..j]);
        if !(d > 0.0 && d.is_finite()) {
            return Err(ModelError::NotPositiveDefinite { pivot: j });
        }
        let d = d.sqrt();
        row_j[j] = d;
        let inv = 1.0 / d;
        let row_j = &row_j[..j];
        for (r, row_i) in rest.chunks_exact_mut(n).enumerate() {
            let i = j + 1 + r;
            row_i[j] = (a[i * n + j] - dot(&row_i[..j], row_j)) * inv;
        }
    }
    Ok(())
}

#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Solves `L Lᵀ x = b` in place (`b` becomes `x`) with the factor of [`cholesky_in_place`].
///
/// # Real-time
/// Does not allocate, block, or panic.
pub fn cholesky_solve(l: &[f64], n: usize, b: &mut [f64]) -> Result<(), ModelError> {
    check_len("cholesky factor", l, n * n)?;
    check_len("right-hand side", b, n)?;
    for (i, row) in l.chunks_exact(n).enumerate() {
        let s = b[i] - dot(&row[..i], &b[..i]);
        b[i] = s / row[i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in (i + 1)..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
    Ok(())
}

/// Solves `A x = b` in place for a symmetric positive-definite row-major `A` (n × n), using
/// `scratch` (n × n) for the factor; sizes up to 8 use a fixed-size, fully unrolled path.
///
/// # Real-time
/// Does not allocate, block, or panic.
pub fn solve_spd(
    a: &[f64],
    scratch: &mut [f64],
    n: usize,
    b: &mut [f64],
) -> Result<(), ModelError> {
    check_len("matrix", a, n * n)?;
    check_len("right-hand side", b, n)?;
    match n {
        1 => solve_spd_fixed::<1>(a, b),
        2 => solve_spd_fixed::<2>(a, b),
        3 => solve_spd_fixed::<3>(a, b),
        4 => solve_spd_fixed::<4>(a, b),
        5 => solve_spd_fixed::<5>(a, b),
        6 => solve_spd_fixed::<6>(a, b),
        7 => solve_spd_fixed::<7>(a, b),
        8 => solve_spd_fixed::<8>(a, b),
        _ => {
            cholesky_in_place(a, scratch, n)?;
            cholesky_solve(scratch, n, b)
        }
    }
}

// Index loops over the fixed-size factor read as the textbook algorithm and unroll fully.
#[allow(clippy::needless_range_loop)]
fn solve_spd_fixed<const N: usize>(a: &[f64], b: &mut [f64]) -> Result<(), ModelError> {
    // A = L D Lᵀ with unit lower L: no square roots on the (latency-bound) critical path.
    let mut l = [[0.0f64; N]; N];
    for (i, row) in l.iter_mut().enumerate() {
        row.copy_from_slice(&a[i * N..(i + 1) * N]);
    }
    let mut d = [0.0f64; N];
    let mut inv = [0.0f64; N];
    for j in 0..N {
        // w_k = l_jk d_k, reused by every row below.
        let mut w = [0.0f64; N];
        let mut dj = l[j][j];
        for k in 0..j {
            w[k] = l[j][k] * d[k];
            dj -= l[j][k] * w[k];
        }
        if !(dj > 0.0 && dj.is_finite()) {
            return Err(ModelError::NotPositiveDefinite { pivot: j });
        }
        d[j] = dj;
        inv[j] = 1.0 / dj;
        for i in (j + 1)..N {
            let mut s = l[i][j];
            for k in 0..j {
                s -= l[i][k] * w[k];
            }
            l[i][j] = s * inv[j];
        }
    }
    let mut x = [0.0f64; N];
    x.copy_from_slice(&b[..N]);
    for i in 0..N {
        let mut s = x[i];
        for k in 0..i {
            s -= l[i][k] * x[k];
        }
        x[i] = s;
    }
    for i in 0..N {
        x[i] *= inv[i];
    }
    for i in (0..N).rev() {
        let mut s = x[i];
        for k in (i + 1)..N {
            s -= l[k][i] * x[k];
        }
        x[i] = s;
    }
    b[..N].copy_from_slice(&x);
    Ok(())
}

/// Per-body workspace of [`ChainModel::rnea_derivatives`] (in `derivatives`); it lives here,
/// inside [`ChainData`], so that the chain's data owns every buffer and `derivatives` only uses it.
#[derive(Debug, Clone)]
pub(crate) struct RneaDerivData {
    pub(crate) ic: Vec<M6>,
    pub(crate) bc: Vec<M6>,
    pub(crate) s: Vec<V6>,
    pub(crate) psi: Vec<V6>,
    pub(crate) alpha: Vec<V6>,
    pub(crate) phi: Vec<V6>,
    pub(crate) theta: Vec<V6>,
    pub(crate) u: Vec<V6>,
    pub(crate) w: Vec<V6>,
}

impl RneaDerivData {
    pub(crate) fn new(n: usize) -> Self {
        Self {
            ic: vec![M6::zeros(); n],
            bc: vec![M6::zeros(); n],
            s: vec![V6::zeros(); n],
            psi: vec![V6::zeros(); n],
            alpha: vec![V6::zeros(); n],
            phi: vec![V6::zeros(); n],
            theta: vec![V6::zeros(); n],
            u: vec![V6::zeros(); n],
            w: vec![V6::zeros(); n],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_and_dynamic_spd_solves_agree() {
        for n in 1..=10 {
            // A = B Bᵀ + n I is symmetric positive definite.
            let b: Vec<f64> = (0..n * n)
                .map(|k| ((k * 7 + 3) % 11) as f64 / 11.0 - 0.5)
                .collect();
            let mut a = vec![0.0; n * n];
            for i in 0..n {
                for j in 0..n {
                    a[i * n + j] = (0..n).map(|k| b[i * n + k] * b[j * n + k]).sum::<f64>()
                        + if i == j { n as f64 } else { 0.0 };
                }
            }
            let rhs: Vec<f64> = (0..n).map(|i| i as f64 - 1.5).collect();
            let mut x = rhs.clone();
            let mut scratch = vec![0.0; n * n];
            solve_spd(&a, &mut scratch, n, &mut x).unwrap();
            let mut y = rhs.clone();
            cholesky_in_place(&a, &mut scratch, n).unwrap();
            cholesky_solve(&scratch, n, &mut y).unwrap();
            for i in 0..n {
                let ax: f64 = (0..n).map(|j| a[i * n + j] * x[j]).sum();
                assert!((ax - rhs[i]).abs() < 1e-12, "n = {n}");
                assert!((x[i] - y[i]).abs() < 1e-12, "n = {n}");
            }
        }
    }

    #[test]
    fn frame_points_apply_the_offsets_and_match_finite_differences() {
        let model = crate::builtin::load("jaco2").unwrap();
        let mut data = model.create_data();
        let n = model.nq();
        let q: Vec<f64> = (0..n).map(|i| 0.3 + 0.4 * i as f64).collect();
        let offsets = [[0.0, 0.0, 0.0], [0.05, -0.02, 0.1]];
        let ee = model.end_effector;
        let points = |data: &mut ChainData, q: &[f64]| {
            model.forward_kinematics(data, q).unwrap();
            let mut pos = vec![0.0; 6];
            let mut jac = vec![0.0; 6 * n];
            model
                .frame_points(data, ee, &offsets, &mut pos, &mut jac)
                .unwrap();
            (pos, jac)
        };
        let (pos, mut jac) = points(&mut data, &q);
        // The first point is the frame origin, the second is off it by the offset's length.
        let origin = model.frame_pose(&data, ee).unwrap().translation;
        for r in 0..3 {
            assert!((pos[r] - origin[r]).abs() < 1e-15);
        }
        let d = ((pos[3] - pos[0]).powi(2) + (pos[4] - pos[1]).powi(2) + (pos[5] - pos[2]).powi(2))
            .sqrt();
        let len = (0.05f64.powi(2) + 0.02f64.powi(2) + 0.1f64.powi(2)).sqrt();
        assert!((d - len).abs() < 1e-12, "{d} against {len}");
        // The first point's rows are the frame Jacobian's linear rows.
        let mut fj = vec![0.0; 6 * n];
        model.frame_jacobian(&data, ee, &mut fj).unwrap();
        for i in 0..3 * n {
            assert!((jac[i] - fj[i]).abs() < 1e-12);
        }
        // Every row against central differences.
        let h = 1e-6;
        for c in 0..n {
            let (mut qp, mut qm) = (q.clone(), q.clone());
            qp[c] += h;
            qm[c] -= h;
            let (pp, _) = points(&mut data, &qp);
            let (pm, _) = points(&mut data, &qm);
            for r in 0..6 {
                let fd = (pp[r] - pm[r]) / (2.0 * h);
                assert!(
                    (jac[r * n + c] - fd).abs() < 1e-6,
                    "row {r}, joint {c}: {} against {fd}",
                    jac[r * n + c]
                );
            }
        }
        let mut short = vec![0.0; 3];
        assert!(
            model
                .frame_points(&data, ee, &offsets, &mut short, &mut jac)
                .is_err()
        );
    }

    #[test]
    fn solve_reports_an_indefinite_matrix() {
        let a = [1.0, 2.0, 2.0, 1.0];
        let mut b = [1.0, 1.0];
        let mut s = [0.0; 4];
        assert!(matches!(
            solve_spd(&a, &mut s, 2, &mut b),
            Err(ModelError::NotPositiveDefinite { pivot: 1 })
        ));
    }
}
