//! The policy message: a time-varying linear-Gaussian controller, and its validation.
//!
//! `u_t = K_t (x_t − x̂_t) + k_t + û_t + L_t ε_t`, `ε_t ~ N(0, I)`, `L_t L_tᵀ = Σ_t`, `L_t` lower
//! triangular with a positive diagonal. GPS's form `u = K x + k + Rᵀ ε` (R upper, Σ = RᵀR) is the
//! same with `x̂ = 0`, `û = 0`, `L = Rᵀ`.
//!
//! Matrices are stored column-major and packed: `K_t[i, j]` (row `i` < dU, column `j` < dX) is
//! `feedback[t][i + j * dU]`; `L_t[i, j]` is `noise_chol[t][i + j * dU]`.

use core::fmt;

use crate::{MAX_DU, MAX_DX, MAX_T};

/// A time-varying linear-Gaussian controller, as sent from the learner to the controller.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct PolicyMsg {
    /// The run's trust token: the controller rejects a policy whose token is not its own.
    pub token: u64,
    /// Policy id; strictly increasing over a run.
    pub policy_id: u64,
    /// When the learner made it [ns], learner's monotonic clock (information only).
    pub created_ns: u64,
    /// Policy time step [s]; a whole number of controller ticks.
    pub dt: f64,
    /// The condition (initial pose / target) this policy is for.
    pub condition: u32,
    /// Horizon `T` [policy steps], 1..=[`MAX_T`].
    pub horizon: u32,
    /// State dimension `dX`, 1..=[`MAX_DX`].
    pub dx: u32,
    /// Action dimension `dU`, 1..=[`MAX_DU`].
    pub du: u32,
    /// A plan's first step (MPC, [`PolicyMsg::validate_plan`]): rows before it are not used and
    /// not validated. 0 for an iteration's policy.
    pub start_step: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// A plan's episode (the controller's episode id it was computed in); 0 for an iteration's
    /// policy.
    pub episode_id: u64,
    /// `K_t`, dU×dX, column-major packed (unit: action unit per state unit).
    pub feedback: [[f64; MAX_DU * MAX_DX]; MAX_T],
    /// `k_t`, dU (action unit, e.g. [N·m]).
    pub feedforward: [[f64; MAX_DU]; MAX_T],
    /// `x̂_t`, the state operating point, dX (state units).
    pub x_hat: [[f64; MAX_DX]; MAX_T],
    /// `û_t`, the action operating point, dU (action unit).
    pub u_hat: [[f64; MAX_DU]; MAX_T],
    /// `L_t`, lower-triangular Cholesky factor of the noise covariance, dU×dU column-major packed.
    pub noise_chol: [[f64; MAX_DU * MAX_DU]; MAX_T],
}

/// The scalar fields of a [`PolicyMsg`], for [`PolicyMsg::reset`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicyHeader {
    /// The run's trust token.
    pub token: u64,
    /// Policy id.
    pub policy_id: u64,
    /// The condition.
    pub condition: u32,
    /// Horizon `T` [steps].
    pub horizon: u32,
    /// State dimension.
    pub dx: u32,
    /// Action dimension.
    pub du: u32,
    /// Policy time step [s].
    pub dt: f64,
}

/// Which field of a policy a rejection refers to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum PolicyField {
    /// `dt`.
    Dt = 0,
    /// `feedback` (K).
    Feedback = 1,
    /// `feedforward` (k).
    Feedforward = 2,
    /// `x_hat`.
    XHat = 3,
    /// `u_hat`.
    UHat = 4,
    /// `noise_chol` (L).
    NoiseChol = 5,
}

impl PolicyField {
    fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::Dt,
            1 => Self::Feedback,
            2 => Self::Feedforward,
            3 => Self::XHat,
            4 => Self::UHat,
            5 => Self::NoiseChol,
            _ => return None,
        })
    }
    fn name(self) -> &'static str {
        match self {
            Self::Dt => "dt",
            Self::Feedback => "feedback K",
            Self::Feedforward => "feedforward k",
            Self::XHat => "x_hat",
            Self::UHat => "u_hat",
            Self::NoiseChol => "noise factor L",
        }
    }
}

/// Which dimension a rejection refers to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum WhichDim {
    /// The state dimension dX.
    Dx = 0,
    /// The action dimension dU.
    Du = 1,
}

/// Why a policy was rejected. Small and `Copy`, so the controller can report it without allocating.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PolicyRejected {
    /// The token is not this run's.
    Untrusted,
    /// dX or dU differs from the controller's configuration.
    DimensionMismatch {
        /// Which dimension.
        which: WhichDim,
        /// Configured.
        expected: u32,
        /// In the message.
        got: u32,
    },
    /// The horizon is 0 or above [`MAX_T`].
    HorizonOutOfRange {
        /// In the message.
        got: u32,
    },
    /// The horizon differs from the one configured.
    HorizonMismatch {
        /// Configured.
        expected: u32,
        /// In the message.
        got: u32,
    },
    /// `dt` is not the configured policy step (or not a positive finite number).
    TimeStepMismatch {
        /// Configured [ns].
        expected_ns: u64,
        /// In the message [ns].
        got_ns: u64,
    },
    /// A NaN or infinity.
    NonFinite {
        /// Where.
        field: PolicyField,
        /// At which time step.
        step: u32,
    },
    /// `L_t` has a non-zero entry above the diagonal.
    NoiseFactorNotLowerTriangular {
        /// At which time step.
        step: u32,
    },
    /// `L_t` has a diagonal entry that is not positive.
    NoiseFactorDiagonalNotPositive {
        /// At which time step.
        step: u32,
    },
    /// An entry of K or k exceeds the configured bound in magnitude.
    GainAboveBound {
        /// K or k.
        field: PolicyField,
        /// At which time step.
        step: u32,
    },
    /// The policy id is not above the last accepted one (for a plan, also id 0, reserved for
    /// "the episode's policy": `last` is then the last accepted plan id, 0 if none).
    IdNotIncreasing {
        /// The last accepted id.
        last: u64,
        /// In the message.
        got: u64,
    },
    /// An entry of the state operating point x̂ lies outside the configured state range (the
    /// joint limits, velocity limits and workspace, with their margins).
    OperatingPointOutOfRange {
        /// Which state component (index into x).
        index: u32,
        /// At which time step.
        step: u32,
    },
    /// The mean command at the nominal state, `k_i + û_i`, exceeds the joint's command limit
    /// with its margin.
    MeanCommandAboveLimit {
        /// Which action (joint).
        joint: u32,
        /// At which time step.
        step: u32,
    },
    /// An entry of the noise factor L exceeds the configured noise bound in magnitude.
    NoiseAboveBound {
        /// Which row of L (the action the noise enters).
        row: u32,
        /// At which time step.
        step: u32,
    },
    /// A plan's `start_step` is not below its horizon.
    StartBeyondHorizon {
        /// In the message.
        start: u32,
        /// The horizon.
        horizon: u32,
    },
    /// A policy on the policy link carries a plan's fields (`start_step` or `episode_id` not 0).
    PlanFieldsInPolicy {
        /// `start_step` in the message.
        start: u32,
        /// `episode_id` in the message.
        episode_id: u64,
    },
    /// A plan for an episode that is not the one running (it ended, or the plan is stale).
    PlanForAnotherEpisode {
        /// The plan's episode.
        got: u64,
        /// The running episode (0: none).
        running: u64,
    },
    /// A plan starting at a step whose state cannot have been measured yet (beyond the first
    /// step not yet started).
    PlanStartsAhead {
        /// The plan's first step.
        start: u32,
        /// The first step not yet started.
        next: u32,
    },
}

impl PolicyRejected {
    /// Wire code (for [`crate::StatusMsg`]); 0 means "none".
    pub fn code(&self) -> u32 {
        match self {
            Self::Untrusted => 1,
            Self::DimensionMismatch { .. } => 2,
            Self::HorizonOutOfRange { .. } => 3,
            Self::HorizonMismatch { .. } => 4,
            Self::TimeStepMismatch { .. } => 5,
            Self::NonFinite { .. } => 6,
            Self::NoiseFactorNotLowerTriangular { .. } => 7,
            Self::NoiseFactorDiagonalNotPositive { .. } => 8,
            Self::GainAboveBound { .. } => 9,
            Self::IdNotIncreasing { .. } => 10,
            Self::OperatingPointOutOfRange { .. } => 11,
            Self::MeanCommandAboveLimit { .. } => 12,
            Self::NoiseAboveBound { .. } => 13,
            Self::StartBeyondHorizon { .. } => 14,
            Self::PlanFieldsInPolicy { .. } => 15,
            Self::PlanForAnotherEpisode { .. } => 16,
            Self::PlanStartsAhead { .. } => 17,
        }
    }

    /// Encodes as `(code, a, b)` for the status message.
    pub fn to_wire(&self) -> (u32, u64, u64) {
        let (a, b) = match *self {
            Self::Untrusted => (0, 0),
            Self::DimensionMismatch {
                which,
                expected,
                got,
            } => (((which as u64) << 32) | u64::from(expected), u64::from(got)),
            Self::HorizonOutOfRange { got } => (0, u64::from(got)),
            Self::HorizonMismatch { expected, got } => (u64::from(expected), u64::from(got)),
            Self::TimeStepMismatch {
                expected_ns,
                got_ns,
            } => (expected_ns, got_ns),
            Self::NonFinite { field, step } | Self::GainAboveBound { field, step } => {
                (field as u64, u64::from(step))
            }
            Self::NoiseFactorNotLowerTriangular { step }
            | Self::NoiseFactorDiagonalNotPositive { step } => (0, u64::from(step)),
            Self::IdNotIncreasing { last, got } => (last, got),
            Self::OperatingPointOutOfRange { index: i, step }
            | Self::MeanCommandAboveLimit { joint: i, step }
            | Self::NoiseAboveBound { row: i, step } => (u64::from(i), u64::from(step)),
            Self::StartBeyondHorizon { start, horizon } => (u64::from(start), u64::from(horizon)),
            Self::PlanFieldsInPolicy { start, episode_id } => (u64::from(start), episode_id),
            Self::PlanForAnotherEpisode { got, running } => (got, running),
            Self::PlanStartsAhead { start, next } => (u64::from(start), u64::from(next)),
        };
        (self.code(), a, b)
    }

    /// Decodes `(code, a, b)`; `None` for code 0 or an unknown code.
    pub fn from_wire(code: u32, a: u64, b: u64) -> Option<Self> {
        let lo = a as u32;
        let b32 = b as u32;
        Some(match code {
            1 => Self::Untrusted,
            2 => Self::DimensionMismatch {
                which: if (a >> 32) == 0 {
                    WhichDim::Dx
                } else {
                    WhichDim::Du
                },
                expected: lo,
                got: b32,
            },
            3 => Self::HorizonOutOfRange { got: b32 },
            4 => Self::HorizonMismatch {
                expected: lo,
                got: b32,
            },
            5 => Self::TimeStepMismatch {
                expected_ns: a,
                got_ns: b,
            },
            6 => Self::NonFinite {
                field: PolicyField::from_u32(lo)?,
                step: b32,
            },
            7 => Self::NoiseFactorNotLowerTriangular { step: b32 },
            8 => Self::NoiseFactorDiagonalNotPositive { step: b32 },
            9 => Self::GainAboveBound {
                field: PolicyField::from_u32(lo)?,
                step: b32,
            },
            10 => Self::IdNotIncreasing { last: a, got: b },
            11 => Self::OperatingPointOutOfRange {
                index: lo,
                step: b32,
            },
            12 => Self::MeanCommandAboveLimit {
                joint: lo,
                step: b32,
            },
            13 => Self::NoiseAboveBound { row: lo, step: b32 },
            14 => Self::StartBeyondHorizon {
                start: lo,
                horizon: b32,
            },
            15 => Self::PlanFieldsInPolicy {
                start: lo,
                episode_id: b,
            },
            16 => Self::PlanForAnotherEpisode { got: a, running: b },
            17 => Self::PlanStartsAhead {
                start: lo,
                next: b32,
            },
            _ => return None,
        })
    }
}

impl fmt::Display for PolicyRejected {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Untrusted => {
                f.write_str("policy token does not match this run's token (untrusted publisher)")
            }
            Self::DimensionMismatch {
                which,
                expected,
                got,
            } => {
                let n = if which == WhichDim::Dx { "dX" } else { "dU" };
                write!(f, "{n} mismatch: expected {expected}, got {got}")
            }
            Self::HorizonOutOfRange { got } => write!(f, "horizon {got} out of range 1..={MAX_T}"),
            Self::HorizonMismatch { expected, got } => {
                write!(f, "horizon mismatch: expected {expected}, got {got}")
            }
            Self::TimeStepMismatch {
                expected_ns,
                got_ns,
            } => {
                write!(
                    f,
                    "policy dt mismatch: expected {expected_ns} ns, got {got_ns} ns"
                )
            }
            Self::NonFinite { field, step } => {
                write!(f, "non-finite value in {} at step {step}", field.name())
            }
            Self::NoiseFactorNotLowerTriangular { step } => {
                write!(f, "noise factor L is not lower-triangular at step {step}")
            }
            Self::NoiseFactorDiagonalNotPositive { step } => {
                write!(
                    f,
                    "noise factor L has a non-positive diagonal entry at step {step}"
                )
            }
            Self::GainAboveBound { field, step } => {
                write!(
                    f,
                    "{} exceeds the configured bound at step {step}",
                    field.name()
                )
            }
            Self::IdNotIncreasing { last, got } => {
                write!(
                    f,
                    "policy id {got} is not above the last accepted id {last}"
                )
            }
            Self::OperatingPointOutOfRange { index, step } => write!(
                f,
                "x_hat[{index}] at step {step} is outside the configured state range \
                 (joint, velocity or workspace limits with their margins)"
            ),
            Self::MeanCommandAboveLimit { joint, step } => write!(
                f,
                "k + u_hat of joint {joint} at step {step} exceeds its command limit \
                 (plant.command_max with the margin)"
            ),
            Self::NoiseAboveBound { row, step } => write!(
                f,
                "noise factor L row {row} at step {step} exceeds the configured noise bound \
                 (policy.max_noise)"
            ),
            Self::StartBeyondHorizon { start, horizon } => write!(
                f,
                "plan start step {start} is not below the horizon {horizon}"
            ),
            Self::PlanFieldsInPolicy { start, episode_id } => write!(
                f,
                "a policy carries plan fields (start_step {start}, episode_id {episode_id}); \
                 plans go to the plan service"
            ),
            Self::PlanForAnotherEpisode { got, running } => write!(
                f,
                "plan for episode {got}, but the running episode is {running} (0: none)"
            ),
            Self::PlanStartsAhead { start, next } => write!(
                f,
                "plan starts at step {start}, beyond the first step not yet started ({next})"
            ),
        }
    }
}

impl core::error::Error for PolicyRejected {}

/// What a policy must satisfy to be accepted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicyLimits {
    /// The run's trust token.
    pub token: u64,
    /// Required dX.
    pub dx: u32,
    /// Required dU.
    pub du: u32,
    /// Required horizon, if the configuration fixes one.
    pub horizon: Option<u32>,
    /// Required policy step [ns], if the configuration fixes one (matched to ±1 µs).
    pub dt_ns: Option<u64>,
    /// Largest |K_ij| accepted.
    pub max_feedback: f64,
    /// Largest |k_i + û_i| accepted (action units).
    pub max_feedforward: f64,
    /// Smallest x̂_i accepted, per state component (state units; −inf: no bound).
    pub x_hat_min: [f64; MAX_DX],
    /// Largest x̂_i accepted, per state component (state units; +inf: no bound).
    pub x_hat_max: [f64; MAX_DX],
    /// Largest |k_i + û_i| accepted per action: the command limit with its margin (action
    /// units; +inf: no bound beyond `max_feedforward`).
    pub mean_command_max: [f64; MAX_DU],
    /// Largest |L_ij| accepted (action units).
    pub max_noise: f64,
}

impl PolicyLimits {
    /// Limits with only the shape and gain checks: no horizon or dt requirement, no state range,
    /// no per-action command limit, no noise bound (tests, fuzzing, and the learner's own
    /// self-check of what it sends).
    pub fn shape_only(token: u64, dx: u32, du: u32, max_gain: f64) -> Self {
        Self {
            token,
            dx,
            du,
            horizon: None,
            dt_ns: None,
            max_feedback: max_gain,
            max_feedforward: max_gain,
            x_hat_min: [f64::NEG_INFINITY; MAX_DX],
            x_hat_max: [f64::INFINITY; MAX_DX],
            mean_command_max: [f64::INFINITY; MAX_DU],
            max_noise: f64::INFINITY,
        }
    }
}

fn all_finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl PolicyMsg {
    /// Horizon clamped to [`MAX_T`] (so indexing never fails even before validation).
    pub fn steps(&self) -> usize {
        (self.horizon as usize).min(MAX_T)
    }
    fn dims(&self) -> (usize, usize) {
        (
            (self.dx as usize).min(MAX_DX),
            (self.du as usize).min(MAX_DU),
        )
    }

    /// Validates the message against the limits and the last accepted policy id.
    ///
    /// Checks, in order: token, dimensions, horizon, dt, id, then per step finiteness, the noise
    /// factor's shape and diagonal, the gain bounds, the operating point x̂ against the state
    /// range, the mean command at the nominal state (k + û) against the command limits, and the
    /// noise factor's entries against the noise bound. The first failure is returned.
    ///
    /// A bound on `K·x̂` itself would refuse valid policies (joint angles of several radians times
    /// gains in the hundreds); with x̂ inside the state range and |K| bounded, the feedback term
    /// `K (x − x̂)` is bounded for every state inside the range.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic (it is still O(T·dU·dX), so run it off the tick).
    pub fn validate(
        &self,
        limits: &PolicyLimits,
        last_id: Option<u64>,
    ) -> Result<(), PolicyRejected> {
        if self.token == limits.token && (self.start_step != 0 || self.episode_id != 0) {
            return Err(PolicyRejected::PlanFieldsInPolicy {
                start: self.start_step,
                episode_id: self.episode_id,
            });
        }
        self.validate_rows(limits, last_id)
    }

    /// Validates a plan (MPC's re-optimised rest of an episode) as [`PolicyMsg::validate`] does a
    /// policy, over its rows from `start_step` on, and against the episode running:
    /// `running` = (its episode id, 0 if none; the first step not yet started). Checks, after the
    /// token: the plan's episode is the running one, `start_step` is below the horizon and not
    /// beyond the first step not yet started (a plan for a step already passed is valid: the
    /// executor applies it from the first step not yet started), its id is not 0 (reserved for
    /// the policy: [`PolicyRejected::IdNotIncreasing`]); then everything
    /// [`PolicyMsg::validate`] checks. `last_id` is the last accepted *plan* id (plans have an
    /// id sequence of their own).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic (O((T − start)·dU·dX): run it off the tick).
    pub fn validate_plan(
        &self,
        limits: &PolicyLimits,
        last_id: Option<u64>,
        running: (u64, u32),
    ) -> Result<(), PolicyRejected> {
        if self.token != limits.token {
            return Err(PolicyRejected::Untrusted);
        }
        let (episode, next) = running;
        if self.episode_id != episode || episode == 0 {
            return Err(PolicyRejected::PlanForAnotherEpisode {
                got: self.episode_id,
                running: episode,
            });
        }
        if self.start_step >= self.horizon {
            return Err(PolicyRejected::StartBeyondHorizon {
                start: self.start_step,
                horizon: self.horizon,
            });
        }
        if self.start_step > next {
            return Err(PolicyRejected::PlanStartsAhead {
                start: self.start_step,
                next,
            });
        }
        // Plan id 0 is reserved: it stands for the episode's policy in `EpisodeRecord.plan_id`,
        // `StepMsg.plan_id` and `StatusMsg.active_plan_id`, so a plan numbered 0 would be
        // recorded as the policy. Refused as not above the last accepted plan (0 if none).
        if self.policy_id == 0 {
            return Err(PolicyRejected::IdNotIncreasing {
                last: last_id.unwrap_or(0),
                got: 0,
            });
        }
        self.validate_rows(limits, last_id)
    }

    /// The checks [`PolicyMsg::validate`] and [`PolicyMsg::validate_plan`] share, over the rows
    /// from `start_step` on (all rows for a policy).
    fn validate_rows(
        &self,
        limits: &PolicyLimits,
        last_id: Option<u64>,
    ) -> Result<(), PolicyRejected> {
        if self.token != limits.token {
            return Err(PolicyRejected::Untrusted);
        }
        if self.dx != limits.dx {
            return Err(PolicyRejected::DimensionMismatch {
                which: WhichDim::Dx,
                expected: limits.dx,
                got: self.dx,
            });
        }
        if self.du != limits.du {
            return Err(PolicyRejected::DimensionMismatch {
                which: WhichDim::Du,
                expected: limits.du,
                got: self.du,
            });
        }
        if self.dx as usize > MAX_DX || self.dx == 0 {
            return Err(PolicyRejected::DimensionMismatch {
                which: WhichDim::Dx,
                expected: limits.dx,
                got: self.dx,
            });
        }
        if self.du as usize > MAX_DU || self.du == 0 {
            return Err(PolicyRejected::DimensionMismatch {
                which: WhichDim::Du,
                expected: limits.du,
                got: self.du,
            });
        }
        if self.horizon == 0 || self.horizon as usize > MAX_T {
            return Err(PolicyRejected::HorizonOutOfRange { got: self.horizon });
        }
        if let Some(h) = limits.horizon
            && h != self.horizon
        {
            return Err(PolicyRejected::HorizonMismatch {
                expected: h,
                got: self.horizon,
            });
        }
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(PolicyRejected::NonFinite {
                field: PolicyField::Dt,
                step: 0,
            });
        }
        if let Some(want) = limits.dt_ns {
            let got = crate::Nanos::from_secs_f64(self.dt).0;
            if got.abs_diff(want) > 1_000 {
                return Err(PolicyRejected::TimeStepMismatch {
                    expected_ns: want,
                    got_ns: got,
                });
            }
        }
        if let Some(last) = last_id
            && self.policy_id <= last
        {
            return Err(PolicyRejected::IdNotIncreasing {
                last,
                got: self.policy_id,
            });
        }
        let (dx, du) = self.dims();
        for t in (self.start_step as usize).min(MAX_T)..self.steps() {
            let step = t as u32;
            let k_fb = &self.feedback[t][..du * dx];
            let k_ff = &self.feedforward[t][..du];
            let u_hat = &self.u_hat[t][..du];
            let l = &self.noise_chol[t][..du * du];
            for (field, v) in [
                (PolicyField::Feedback, k_fb),
                (PolicyField::Feedforward, k_ff),
                (PolicyField::XHat, &self.x_hat[t][..dx]),
                (PolicyField::UHat, u_hat),
                (PolicyField::NoiseChol, l),
            ] {
                if !all_finite(v) {
                    return Err(PolicyRejected::NonFinite { field, step });
                }
            }
            for j in 0..du {
                for i in 0..du {
                    let v = l[i + j * du];
                    if i < j && v != 0.0 {
                        return Err(PolicyRejected::NoiseFactorNotLowerTriangular { step });
                    }
                    if i == j && v <= 0.0 {
                        return Err(PolicyRejected::NoiseFactorDiagonalNotPositive { step });
                    }
                }
            }
            if k_fb.iter().any(|v| v.abs() > limits.max_feedback) {
                return Err(PolicyRejected::GainAboveBound {
                    field: PolicyField::Feedback,
                    step,
                });
            }
            let means = k_ff.iter().zip(u_hat).zip(&limits.mean_command_max);
            for (i, ((k, u), max)) in means.enumerate() {
                if (k + u).abs() > *max {
                    return Err(PolicyRejected::MeanCommandAboveLimit {
                        joint: i as u32,
                        step,
                    });
                }
            }
            if k_ff
                .iter()
                .zip(u_hat)
                .any(|(k, u)| (k + u).abs() > limits.max_feedforward)
            {
                return Err(PolicyRejected::GainAboveBound {
                    field: PolicyField::Feedforward,
                    step,
                });
            }
            let ranges = limits.x_hat_min.iter().zip(&limits.x_hat_max);
            for (i, (x, (lo, hi))) in self.x_hat[t][..dx].iter().zip(ranges).enumerate() {
                if *x < *lo || *x > *hi {
                    return Err(PolicyRejected::OperatingPointOutOfRange {
                        index: i as u32,
                        step,
                    });
                }
            }
            for j in 0..du {
                for i in j..du {
                    if l[i + j * du].abs() > limits.max_noise {
                        return Err(PolicyRejected::NoiseAboveBound {
                            row: i as u32,
                            step,
                        });
                    }
                }
            }
        }
        Ok(())
    }

    /// Evaluates the control law at step `t`: `u = K_t (x − x̂_t) + k_t + û_t + L_t ε`.
    ///
    /// `x` must hold dX entries, `eps` and `u` dU entries (extra entries are ignored; missing ones
    /// are treated as absent, so the call never panics). `t` beyond the horizon uses the last step.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    #[inline]
    pub fn control(&self, t: usize, x: &[f64], eps: &[f64], u: &mut [f64]) {
        let (dx, du) = self.dims();
        let t = t.min(self.steps().saturating_sub(1));
        let (Some(k_fb), Some(k_ff), Some(x_hat), Some(u_hat), Some(l)) = (
            self.feedback.get(t),
            self.feedforward.get(t),
            self.x_hat.get(t),
            self.u_hat.get(t),
            self.noise_chol.get(t),
        ) else {
            return;
        };
        for (i, ui) in u.iter_mut().take(du).enumerate() {
            let mut acc = k_ff[i] + u_hat[i];
            // Column j of K holds the entries for state j: K[i, j] = k_fb[i + j du].
            for (j, (xj, xh)) in x.iter().zip(x_hat.iter()).take(dx).enumerate() {
                acc += k_fb[i + j * du] * (xj - xh);
            }
            for (j, ej) in eps.iter().take(i + 1).enumerate() {
                acc += l[i + j * du] * ej;
            }
            *ui = acc;
        }
    }

    /// `K_t[i, j]` (row i < dU, column j < dX); 0 outside the used block.
    pub fn feedback_at(&self, t: usize, i: usize, j: usize) -> f64 {
        let (dx, du) = self.dims();
        if t < MAX_T && i < du && j < dx {
            self.feedback[t][i + j * du]
        } else {
            0.0
        }
    }

    /// Sets `K_t[i, j]`; ignored outside the used block.
    pub fn set_feedback(&mut self, t: usize, i: usize, j: usize, v: f64) {
        let (dx, du) = self.dims();
        if t < MAX_T && i < du && j < dx {
            self.feedback[t][i + j * du] = v;
        }
    }

    /// `L_t[i, j]`; 0 outside the used block.
    pub fn noise_chol_at(&self, t: usize, i: usize, j: usize) -> f64 {
        let (_, du) = self.dims();
        if t < MAX_T && i < du && j < du {
            self.noise_chol[t][i + j * du]
        } else {
            0.0
        }
    }

    /// Sets `L_t[i, j]`; ignored outside the used block.
    pub fn set_noise_chol(&mut self, t: usize, i: usize, j: usize, v: f64) {
        let (_, du) = self.dims();
        if t < MAX_T && i < du && j < du {
            self.noise_chol[t][i + j * du] = v;
        }
    }

    /// Resets every array entry to zero and sets the header (in place: the message is 2.9 MB, too
    /// large for a test thread's stack).
    pub fn reset(&mut self, h: PolicyHeader) {
        self.token = h.token;
        self.policy_id = h.policy_id;
        self.created_ns = 0;
        self.dt = h.dt;
        self.condition = h.condition;
        self.horizon = h.horizon;
        self.dx = h.dx;
        self.du = h.du;
        self.start_step = 0;
        self.reserved = 0;
        self.episode_id = 0;
        for row in self.feedback.iter_mut() {
            row.fill(0.0);
        }
        for row in self.feedforward.iter_mut().chain(self.u_hat.iter_mut()) {
            row.fill(0.0);
        }
        for row in self.x_hat.iter_mut() {
            row.fill(0.0);
        }
        for row in self.noise_chol.iter_mut() {
            row.fill(0.0);
        }
    }
}
