//! The [`Plant`] trait and the serial-chain plant ([`ChainPlant`]) behind `jaco2` and URDF models.

use std::fmt;
use std::str::FromStr;

use crate::chain::ChainData;
use crate::error::{SimError, check_len, check_vec};
use crate::model::{ChainModel, Inertial};
use nalgebra::{Matrix3, Vector3};

/// How the command vector `u` acts on a plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActuatorMode {
    /// `u` = joint torques [N·m] (forces \[N\] on prismatic joints), clamped to the effort limits.
    Torque,
    /// The real Jaco 2's torque mode: the base adds its gravity compensation, so the joint torque
    /// is `clamp(u + g(q))` and `u = 0` holds the arm.
    GravityCompensatedTorque,
    /// `u` = joint motor target speeds [rad/s], Box2D revolute motors with their torque limit
    /// (the published GPS `arm2d` action); a discrete plant at the Box2D step.
    MotorSpeed,
    /// `u` = body linear velocity [m/s] set at every step (the published GPS point-mass action);
    /// a discrete plant at the Box2D step.
    VelocitySet,
}

impl ActuatorMode {
    /// The mode's name on the command line and in configuration files.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Torque => "torque",
            Self::GravityCompensatedTorque => "gravity_compensated_torque",
            Self::MotorSpeed => "motor_speed",
            Self::VelocitySet => "velocity_set",
        }
    }
}

impl fmt::Display for ActuatorMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for ActuatorMode {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        Ok(match s {
            "torque" | "force" => Self::Torque,
            "gravity_compensated_torque" => Self::GravityCompensatedTorque,
            "motor_speed" => Self::MotorSpeed,
            "velocity_set" => Self::VelocitySet,
            other => {
                return Err(SimError::InvalidSettings {
                    field: "mode",
                    message: format!(
                        "{other:?} (expected torque, gravity_compensated_torque, motor_speed or velocity_set)"
                    ),
                });
            }
        })
    }
}

/// Joint limits of a plant, one entry per joint.
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    /// Effort limit per joint [N·m or N]; commands are clamped to `±effort`.
    pub effort: Vec<f64>,
    /// Velocity limit per joint [rad/s or m/s] (informational: the plant does not enforce it).
    pub velocity: Vec<f64>,
    /// Position limits `[lower, upper]` [rad or m]; `None` for unlimited joints. The integrator
    /// enforces them as inelastic hard stops.
    pub position: Vec<Option<[f64; 2]>>,
}

impl Limits {
    fn from_chain(model: &ChainModel) -> Self {
        Self {
            effort: model.joints.iter().map(|j| j.effort_limit).collect(),
            velocity: model.joints.iter().map(|j| j.velocity_limit).collect(),
            position: model.joints.iter().map(|j| j.position_limit).collect(),
        }
    }

    /// Clamps `x = [q; q̇]` into the position limits: a joint beyond a stop is put on it and its
    /// outward velocity is zeroed. Returns whether any joint was clamped.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn project(&self, x: &mut [f64]) -> bool {
        let n = self.position.len();
        if x.len() != 2 * n {
            return false;
        }
        let mut hit = false;
        for (i, lim) in self.position.iter().enumerate() {
            if let Some([lo, hi]) = *lim {
                if x[i] < lo {
                    x[i] = lo;
                    x[n + i] = x[n + i].max(0.0);
                    hit = true;
                } else if x[i] > hi {
                    x[i] = hi;
                    x[n + i] = x[n + i].min(0.0);
                    hit = true;
                }
            }
        }
        hit
    }
}

/// A simulated plant: continuous dynamics `ẋ = f(x, u)` with `x = [q; q̇]`, plus the kinematic and
/// dynamic queries a hardware stand-in and a model-based learner need.
///
/// Model/Data split: the plant is immutable; [`Plant::create_data`] makes the workspace that every
/// call fills, so the per-step calls do not allocate. Plants whose actuator is a discrete-time
/// servo (Box2D motors) report a [`Plant::discrete_period`] and are advanced by
/// [`Plant::discrete_step`] instead of an integrator.
pub trait Plant {
    /// The workspace type.
    type Data: Clone;

    /// Allocates a workspace for this plant.
    fn create_data(&self) -> Self::Data;

    /// The plant's name (`jaco2`, `arm2d`, `pointmass`, or the URDF robot name).
    fn name(&self) -> &str;

    /// The rigid-body model behind the plant (frames, joint names, inertias).
    fn chain(&self) -> &ChainModel;

    /// The rigid-body workspace inside `data`.
    fn chain_data<'a>(&self, data: &'a mut Self::Data) -> &'a mut ChainData;

    /// Number of joints (position coordinates) `n`; the state has `2 n` entries.
    fn nq(&self) -> usize {
        self.chain().nq()
    }

    /// Length of the state `x = [q; q̇]`.
    fn nx(&self) -> usize {
        2 * self.nq()
    }

    /// Length of the command `u` (one per joint in every mode).
    fn nu(&self) -> usize {
        self.nq()
    }

    /// The actuator mode that gives `u` its meaning.
    fn mode(&self) -> ActuatorMode;

    /// Joint limits.
    fn limits(&self) -> &Limits;

    /// Continuous dynamics `ẋ = f(x, u)` in the current actuator mode.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    fn derivative(
        &self,
        data: &mut Self::Data,
        x: &[f64],
        u: &[f64],
        xdot: &mut [f64],
    ) -> Result<(), SimError>;

    /// Forgets whatever the workspace carries from step to step (the Box2D world of `arm2d`), so
    /// that the next step starts afresh. No-op for stateless workspaces.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    fn reset_data(&self, data: &mut Self::Data) {
        let _ = data;
    }

    /// `Some(h)` if the current mode is a discrete-time plant stepped every `h` seconds.
    fn discrete_period(&self) -> Option<f64> {
        None
    }

    /// One step of a discrete-time mode: `x_next = F(x, u)` over [`Plant::discrete_period`].
    fn discrete_step(
        &self,
        data: &mut Self::Data,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
    ) -> Result<(), SimError> {
        let _ = (data, x, u, x_next);
        Err(SimError::UnsupportedMode {
            plant: self.name().to_string(),
            mode: format!("{} (discrete step)", self.mode()),
        })
    }

    /// Forward dynamics `q̈` for a total applied joint torque `tau` (not a command: no clamp, no
    /// gravity compensation), with the plant's friction and armature settings.
    fn forward_dynamics(
        &self,
        data: &mut Self::Data,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        qdd: &mut [f64],
    ) -> Result<(), SimError>;

    /// Mass matrix `M(q)` (row-major n × n), armature included when the plant enables it.
    fn mass_matrix(&self, data: &mut Self::Data, q: &[f64], m: &mut [f64]) -> Result<(), SimError>;

    /// Total mechanical energy (kinetic + potential) at `x` \[J\].
    fn energy(&self, data: &mut Self::Data, x: &[f64]) -> Result<f64, SimError>;

    /// Gravity torque `g(q)` [N·m]: the torque that holds the plant still at `q`.
    fn gravity(&self, data: &mut Self::Data, q: &[f64], g: &mut [f64]) -> Result<(), SimError> {
        Ok(self.chain().gravity_torque(self.chain_data(data), q, g)?)
    }

    /// World position of frame `frame` (default: the end effector) at `q` \[m\].
    fn frame_position(
        &self,
        data: &mut Self::Data,
        frame: Option<&str>,
        q: &[f64],
    ) -> Result<[f64; 3], SimError> {
        let chain = self.chain();
        let index = match frame {
            Some(name) => chain.frame_index(name)?,
            None => chain.end_effector,
        };
        let cd = self.chain_data(data);
        chain.forward_kinematics(cd, q)?;
        let p = chain.frame_pose(cd, index)?.translation;
        Ok([p.x, p.y, p.z])
    }

    /// Frame Jacobian (6 × n row-major, linear rows first, world axes) of `frame` (default: the
    /// end effector) at `q`.
    fn frame_jacobian(
        &self,
        data: &mut Self::Data,
        frame: Option<&str>,
        q: &[f64],
        jac: &mut [f64],
    ) -> Result<(), SimError> {
        let chain = self.chain();
        let index = match frame {
            Some(name) => chain.frame_index(name)?,
            None => chain.end_effector,
        };
        let cd = self.chain_data(data);
        chain.forward_kinematics(cd, q)?;
        Ok(chain.frame_jacobian(cd, index, jac)?)
    }

    /// Clamps a state into the position limits (inelastic stops); returns whether it clamped.
    fn project_limits(&self, x: &mut [f64]) -> bool {
        self.limits().project(x)
    }

    /// Sets the external joint torque `tau` [N·m, or N] that [`Plant::derivative`] adds to the
    /// actuators' torque from now on (a disturbance: not clamped to the effort limits, not
    /// compensated, kept in `data` until set again; zeros remove it). Refused by a
    /// discrete-time servo mode, whose actuator sets velocities.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    fn set_external_torque(&self, data: &mut Self::Data, tau: &[f64]) -> Result<(), SimError> {
        let _ = (data, tau);
        Err(SimError::UnsupportedMode {
            plant: self.name().to_string(),
            mode: format!("{} (no external torque)", self.mode()),
        })
    }

    /// Attaches a point mass of `mass_kg` at `offset` \[m\] in the end-effector frame (0 removes
    /// it; a new one replaces the old): the dynamics include its weight and inertia from the
    /// next call on. Refused by a discrete-time servo mode.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    fn set_payload(&mut self, mass_kg: f64, offset: [f64; 3]) -> Result<(), SimError> {
        let _ = (mass_kg, offset);
        Err(SimError::UnsupportedMode {
            plant: self.name().to_string(),
            mode: format!("{} (no payload)", self.mode()),
        })
    }

    /// The payload in force: mass \[kg\] and offset \[m\] in the end-effector frame.
    fn payload(&self) -> (f64, [f64; 3]) {
        (0.0, [0.0; 3])
    }
}

/// Settings of a [`ChainPlant`].
#[derive(Debug, Clone, PartialEq)]
pub struct ChainPlantSettings {
    /// Actuator mode: [`ActuatorMode::Torque`] or [`ActuatorMode::GravityCompensatedTorque`].
    pub mode: ActuatorMode,
    /// Apply the joints' viscous and Coulomb friction (off: the rigid-body model exactly).
    pub friction: bool,
    /// Add the joints' reflected rotor inertia (armature) to the mass matrix.
    pub armature: bool,
    /// Velocity scale of the smoothed Coulomb term `c tanh(q̇ / v)` [rad/s].
    pub coulomb_smoothing_velocity: f64,
    /// Enforce the model's joint position limits as inelastic hard stops (off: the joints pass
    /// through, as in a pure rigid-body model).
    pub position_limits: bool,
}

impl Default for ChainPlantSettings {
    fn default() -> Self {
        Self {
            mode: ActuatorMode::Torque,
            friction: false,
            armature: false,
            coulomb_smoothing_velocity: 0.01,
            position_limits: true,
        }
    }
}

impl ChainPlantSettings {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), SimError> {
        if !matches!(
            self.mode,
            ActuatorMode::Torque | ActuatorMode::GravityCompensatedTorque
        ) {
            return Err(SimError::InvalidSettings {
                field: "mode",
                message: format!(
                    "{} (a chain plant supports torque and gravity_compensated_torque)",
                    self.mode
                ),
            });
        }
        if !(self.coulomb_smoothing_velocity > 0.0 && self.coulomb_smoothing_velocity.is_finite()) {
            return Err(SimError::InvalidSettings {
                field: "coulomb_smoothing_velocity",
                message: format!("{} (expected > 0 rad/s)", self.coulomb_smoothing_velocity),
            });
        }
        Ok(())
    }
}

/// Workspace of a [`ChainPlant`].
#[derive(Debug, Clone)]
pub struct ChainPlantData {
    /// The rigid-body workspace.
    pub chain: ChainData,
    tau: Vec<f64>,
    g: Vec<f64>,
    /// External joint torque added to the actuators' ([`Plant::set_external_torque`]).
    ext: Vec<f64>,
}

/// A torque-driven serial-chain plant (the Jaco 2, any URDF, and the torque modes of the 2-D
/// worlds).
#[derive(Debug, Clone)]
pub struct ChainPlant {
    name: String,
    model: ChainModel,
    settings: ChainPlantSettings,
    limits: Limits,
    /// The end effector's body and its inertial without a payload (`None`: the end effector is
    /// on the fixed root).
    tip: Option<(usize, Inertial)>,
    /// [`ActuatorMode::GravityCompensatedTorque`]: the model the base compensates with (without
    /// the payload: the real arm's base does not know one it was not told about).
    base_model: Option<Box<ChainModel>>,
    payload: (f64, [f64; 3]),
}

impl ChainPlant {
    /// Wraps `model` with `settings`.
    pub fn new(
        name: &str,
        model: ChainModel,
        settings: ChainPlantSettings,
    ) -> Result<Self, SimError> {
        settings.validate()?;
        if model.nq() == 0 {
            return Err(SimError::InvalidModel {
                model: model.name.clone(),
                message: "no movable joint".into(),
            });
        }
        let mut limits = Limits::from_chain(&model);
        if !settings.position_limits {
            limits.position.fill(None);
        }
        let tip = model
            .frames
            .get(model.end_effector)
            .and_then(|f| f.body)
            .and_then(|b| Some((b, model.joints.get(b)?.inertial)));
        let base_model = (settings.mode == ActuatorMode::GravityCompensatedTorque)
            .then(|| Box::new(model.clone()));
        Ok(Self {
            name: name.to_string(),
            model,
            settings,
            limits,
            tip,
            base_model,
            payload: (0.0, [0.0; 3]),
        })
    }

    /// Loads any serial-chain URDF file (gravity (0, 0, −9.81) m/s²); `end_effector` names the
    /// default end-effector frame (default: a link named `*end_effector`, else the last body).
    pub fn from_urdf_file(
        path: &str,
        end_effector: Option<&str>,
        settings: ChainPlantSettings,
    ) -> Result<Self, SimError> {
        let model = crate::loader::chain_from_urdf_file(path, [0.0, 0.0, -9.81], end_effector)?;
        let name = model.name.clone();
        Self::new(&name, model, settings)
    }

    /// The settings in use.
    pub fn settings(&self) -> &ChainPlantSettings {
        &self.settings
    }

    /// Torque actually applied for command `u` at `x` (clamp, gravity compensation, friction)
    /// into `data.tau`.
    fn applied_torque(
        &self,
        data: &mut ChainPlantData,
        x: &[f64],
        u: &[f64],
    ) -> Result<(), SimError> {
        let n = self.nq();
        let (q, qd) = x.split_at(n);
        if self.settings.mode == ActuatorMode::GravityCompensatedTorque {
            let base = self.base_model.as_deref().unwrap_or(&self.model);
            base.gravity_torque(&mut data.chain, q, &mut data.g)?;
        } else {
            data.g.fill(0.0);
        }
        for (((t, &ui), &gi), &lim) in data
            .tau
            .iter_mut()
            .zip(u)
            .zip(&data.g)
            .zip(&self.limits.effort)
        {
            *t = (ui + gi).clamp(-lim, lim);
        }
        if self.settings.friction {
            self.add_friction(qd, &mut data.tau);
        }
        for (t, e) in data.tau.iter_mut().zip(&data.ext) {
            *t += e;
        }
        Ok(())
    }

    fn add_friction(&self, qd: &[f64], tau: &mut [f64]) {
        let v = self.settings.coulomb_smoothing_velocity;
        for (i, j) in self.model.joints.iter().enumerate() {
            tau[i] -= j.damping * qd[i] + j.friction * (qd[i] / v).tanh();
        }
    }
}

impl Plant for ChainPlant {
    type Data = ChainPlantData;

    fn create_data(&self) -> ChainPlantData {
        let n = self.nq();
        ChainPlantData {
            chain: self.model.create_data(),
            tau: vec![0.0; n],
            g: vec![0.0; n],
            ext: vec![0.0; n],
        }
    }

    fn name(&self) -> &str {
        &self.name
    }

    fn chain(&self) -> &ChainModel {
        &self.model
    }

    fn chain_data<'a>(&self, data: &'a mut ChainPlantData) -> &'a mut ChainData {
        &mut data.chain
    }

    fn mode(&self) -> ActuatorMode {
        self.settings.mode
    }

    fn limits(&self) -> &Limits {
        &self.limits
    }

    fn derivative(
        &self,
        data: &mut ChainPlantData,
        x: &[f64],
        u: &[f64],
        xdot: &mut [f64],
    ) -> Result<(), SimError> {
        let n = self.nq();
        check_vec("x", x, 2 * n)?;
        check_vec("u", u, n)?;
        check_len("xdot", xdot, 2 * n)?;
        if data.tau.len() != n {
            return Err(SimError::DimensionMismatch {
                what: "ChainPlantData (made for another plant)",
                expected: n,
                got: data.tau.len(),
            });
        }
        self.model.check_data(&data.chain)?;
        self.applied_torque(data, x, u)?;
        let (q, qd) = x.split_at(n);
        let (xd_q, xd_v) = xdot.split_at_mut(n);
        xd_q.copy_from_slice(qd);
        Ok(self.model.forward_dynamics_checked(
            &mut data.chain,
            q,
            qd,
            &data.tau,
            self.settings.armature,
            xd_v,
        )?)
    }

    fn forward_dynamics(
        &self,
        data: &mut ChainPlantData,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        qdd: &mut [f64],
    ) -> Result<(), SimError> {
        let n = self.nq();
        check_vec("tau", tau, n)?;
        check_vec("qd", qd, n)?;
        data.tau.copy_from_slice(tau);
        if self.settings.friction {
            self.add_friction(qd, &mut data.tau);
        }
        Ok(self.model.forward_dynamics(
            &mut data.chain,
            q,
            qd,
            &data.tau,
            self.settings.armature,
            qdd,
        )?)
    }

    fn mass_matrix(
        &self,
        data: &mut ChainPlantData,
        q: &[f64],
        m: &mut [f64],
    ) -> Result<(), SimError> {
        Ok(self
            .model
            .crba(&mut data.chain, q, self.settings.armature, m)?)
    }

    fn energy(&self, data: &mut ChainPlantData, x: &[f64]) -> Result<f64, SimError> {
        let n = self.nq();
        check_vec("x", x, 2 * n)?;
        let (k, p) =
            self.model
                .energy(&mut data.chain, &x[..n], &x[n..], self.settings.armature)?;
        Ok(k + p)
    }
    fn set_external_torque(&self, data: &mut ChainPlantData, tau: &[f64]) -> Result<(), SimError> {
        check_vec("external torque", tau, self.nq())?;
        check_len(
            "ChainPlantData (made for another plant)",
            &data.ext,
            self.nq(),
        )?;
        data.ext.copy_from_slice(tau);
        Ok(())
    }

    /// The point mass is lumped into the end effector's body (robot-model's
    /// [`crate::model::Inertial::lump`]: mass, first moment, rotational inertia about the body's
    /// new centre of mass), so gravity, the mass matrix and the Coriolis terms all follow. In
    /// [`ActuatorMode::GravityCompensatedTorque`] the base keeps compensating the model without
    /// the payload.
    fn set_payload(&mut self, mass_kg: f64, offset: [f64; 3]) -> Result<(), SimError> {
        if !(mass_kg.is_finite() && mass_kg >= 0.0) || offset.iter().any(|v| !v.is_finite()) {
            return Err(SimError::InvalidSettings {
                field: "payload",
                message: format!("{mass_kg} kg at {offset:?} m (expected a finite mass >= 0)"),
            });
        }
        let Some((body, nominal)) = self.tip else {
            return Err(SimError::InvalidSettings {
                field: "payload",
                message: format!("{}: the end effector is not on a moving body", self.name),
            });
        };
        let frame = self.model.frames[self.model.end_effector].placement;
        let mut inertial = nominal;
        if mass_kg > 0.0 {
            let point = Inertial {
                mass: mass_kg,
                com: Vector3::from(offset),
                inertia: Matrix3::zeros(),
            };
            inertial.lump(&point, &frame);
        }
        if let Some(j) = self.model.joints.get_mut(body) {
            j.inertial = inertial;
        }
        self.payload = (mass_kg, offset);
        Ok(())
    }

    fn payload(&self) -> (f64, [f64; 3]) {
        self.payload
    }
}
