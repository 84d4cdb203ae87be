//! The bridge's safety rules, on plain data: every cycle, given the arm's reading, the commands
//! received, the mode the base reports and the flags from outside, [`Safety`] decides whether the
//! arm stays in (or goes back to) position mode, where it holds itself, or gets torques.
//!
//! No IPC, no clock, no vendor calls: every call takes `now_ns` from the caller, nothing
//! allocates after [`Safety::new`], nothing panics. [`crate::serve`] runs it on the link; the
//! unit tests below exercise each rule.
//!
//! # Per cycle
//! 1. [`Safety::on_command`] for every command received since the last cycle, in arrival order.
//! 2. [`Safety::decide`] with the cycle's [`CycleInput`]: returns a [`Decision`]; with
//!    [`Decision::EnterTorque`] / [`Decision::Torque`], [`Safety::torques`] are the torques to
//!    send (already checked).
//! 3. A vendor call that fails while carrying out the decision: [`Safety::on_vendor_error`]
//!    (position mode, latched).
//! 4. [`Safety::take_event`] hands out the events of the cycle for logging (off the hot path).
//!
//! # Rules
//! - **Commands.** A command whose `token` is not the run's is *untrusted*: counted, otherwise
//!   ignored (not fresh, does not disturb anything). A trusted command with `n_joints` other than
//!   the arm's, or a mode other than `Torque` / `Hold`, is refused, counted (not fresh) and is a
//!   safety event ([`Cause::RefusedCommand`]: the torque in force was computed by a controller
//!   that now sends what the arm cannot take). A
//!   trusted torque command with a non-finite entry or an entry beyond `torque_max` is refused
//!   (never sent) and is a safety event ([`Cause::NonFiniteCommand`], [`Cause::TorqueLimit`]).
//!   An accepted torque command is *fresh* and becomes the command in force (zero-order hold
//!   until the next one, as on sim-plant); the last word of the cycle wins. A trusted `Hold`
//!   command is fresh and puts the arm in position mode (not a fault).
//! - **Fresh time.** A fresh command's time is the earlier of its `stamp_ns` and its arrival
//!   (`CLOCK_MONOTONIC` is shared: a stamp in the past is when the command was computed, however
//!   old; only a stamp from the future falls back to the arrival). A command older than
//!   `stale_command_ms` by its stamp does not enter torque mode.
//! - **Leaving torque mode** (within the cycle the cause is seen), on each [`Cause`]: no fresh
//!   command for `stale_command_ms`; a refused command (above); a non-finite reading; a joint
//!   within `position_margin` of the model's position limit; a joint faster than
//!   `velocity_max`; the end-effector frame's origin outside the workspace box (forward
//!   kinematics on the model's [`FixedChain`]); a vendor error; the base leaving torque mode by
//!   itself (it reports position mode while we command torques); the controller's node gone; a
//!   user's stop; SIGINT/SIGTERM; a panic on any of the bridge's threads. Each is counted, and recorded with its values (joint, value,
//!   limit) and the cycle it was seen in. A cause seen while already in position mode is not an
//!   event (nothing to leave), except the latching ones, which are counted once.
//! - **Entering torque mode** needs, in the same cycle: no latched cause, the controller not
//!   gone, the reading inside every limit, and a fresh accepted torque command. At start-up and
//!   after a `Hold`, one such cycle is enough (as sim-plant releases its hold on the first fresh
//!   command).
//! - **Re-arming after an event.** [`Cause::latches`]: a vendor error, the firmware's own switch,
//!   a user's stop, a shutdown and a panic end torque mode for the rest of the run. Every other cause
//!   ("the controller misbehaved or vanished", "the arm is out of bounds") re-arms only after
//!   [`REARM_CYCLES`] consecutive cycles each with a fresh accepted torque command, no refused
//!   trusted command, the controller present and the reading inside every limit. (A joint that
//!   stopped inside its limit margin, or an end effector that stopped outside the box, therefore
//!   keeps the arm in position mode until it is moved back: the bridge never drives towards a
//!   limit on its own.)
//! - **Re-arming is bounded.** The [`REPEAT_LIMIT`]-th non-latching event within
//!   [`REPEAT_WINDOW_NS`] (5 within 10 s) latches [`Cause::RepeatedFaults`]: a fault that keeps
//!   coming back (a policy that overspeeds a joint every time it gets the arm, a controller that
//!   stalls every few cycles) ends torque mode for the run instead of switching the arm between
//!   its modes for as long as it lasts. The event is counted, and logged with the causes that led
//!   to it ([`Safety::repeated_causes`]).

use robot_model::{FixedChain, FixedData};
use shared_types::{Command, CommandMode, MAX_JOINTS};

use crate::arm::{ArmMode, ArmReading, VendorError};
use crate::config::LimitsConfig;

/// Consecutive valid cycles before torque mode is re-entered after a non-latching event (100 ms
/// at 100 Hz).
pub const REARM_CYCLES: u32 = 10;

/// Non-latching events within [`REPEAT_WINDOW_NS`] after which torque mode latches off
/// ([`Cause::RepeatedFaults`]).
pub const REPEAT_LIMIT: usize = 5;

/// The window of [`REPEAT_LIMIT`] \[ns\] (10 s).
pub const REPEAT_WINDOW_NS: u64 = 10_000_000_000;

/// Events kept for the summary, in order (the counts go on beyond).
pub const EVENTS_KEPT: usize = 64;

/// Events waiting to be logged (a ring; overflow is counted, never blocks).
const LOG_QUEUE: usize = 32;

/// Why the arm left (or may not enter) torque mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Cause {
    /// No fresh trusted command for `stale_command_ms`.
    StaleCommand,
    /// A command entry beyond `torque_max` (refused).
    TorqueLimit,
    /// A command entry NaN or infinite (refused).
    NonFiniteCommand,
    /// A reading (position, velocity or torque) NaN or infinite.
    NonFiniteReading,
    /// A joint within `position_margin` of its position limit.
    JointLimit,
    /// A joint faster than `velocity_max`.
    Velocity,
    /// The end effector outside the workspace box.
    Workspace,
    /// A vendor call failed.
    VendorError,
    /// The base left torque mode by itself (`GetTrajectoryTorqueMode` said position).
    FirmwareSwitch,
    /// The controller's node is gone (its command publisher vanished).
    ControllerGone,
    /// `jaco-bridge stop`.
    UserStop,
    /// SIGINT / SIGTERM.
    Shutdown,
    /// A panic on one of the bridge's threads (the panic hook switched the arm to position
    /// mode at once; this records it).
    Panic,
    /// A trusted command refused for its `n_joints` (other than the arm's) or its mode (neither
    /// `Torque` nor `Hold`).
    RefusedCommand,
    /// [`REPEAT_LIMIT`] non-latching events within [`REPEAT_WINDOW_NS`]: re-arming ends.
    RepeatedFaults,
}

/// Number of [`Cause`]s.
pub const CAUSES: usize = 15;

impl Cause {
    /// Every cause, in [`Cause::index`] order.
    pub const ALL: [Cause; CAUSES] = [
        Cause::StaleCommand,
        Cause::TorqueLimit,
        Cause::NonFiniteCommand,
        Cause::NonFiniteReading,
        Cause::JointLimit,
        Cause::Velocity,
        Cause::Workspace,
        Cause::VendorError,
        Cause::FirmwareSwitch,
        Cause::ControllerGone,
        Cause::UserStop,
        Cause::Shutdown,
        Cause::Panic,
        Cause::RefusedCommand,
        Cause::RepeatedFaults,
    ];

    /// The position in [`Cause::ALL`] (and in the per-cause counts).
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The name in the summary and the log (`stale_command`, …).
    pub const fn as_str(self) -> &'static str {
        match self {
            Cause::StaleCommand => "stale_command",
            Cause::TorqueLimit => "torque_limit",
            Cause::NonFiniteCommand => "non_finite_command",
            Cause::NonFiniteReading => "non_finite_reading",
            Cause::JointLimit => "joint_limit",
            Cause::Velocity => "velocity",
            Cause::Workspace => "workspace",
            Cause::VendorError => "vendor_error",
            Cause::FirmwareSwitch => "firmware_switch",
            Cause::ControllerGone => "controller_gone",
            Cause::UserStop => "user_stop",
            Cause::Shutdown => "shutdown",
            Cause::Panic => "panic",
            Cause::RefusedCommand => "refused_command",
            Cause::RepeatedFaults => "repeated_faults",
        }
    }

    /// Whether torque mode stays off for the rest of the run after this cause.
    pub const fn latches(self) -> bool {
        matches!(
            self,
            Cause::VendorError
                | Cause::FirmwareSwitch
                | Cause::UserStop
                | Cause::Shutdown
                | Cause::Panic
                | Cause::RepeatedFaults
        )
    }
}

/// One safety event, with the values that caused it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyEvent {
    /// The cause.
    pub cause: Cause,
    /// The cycle it was seen in.
    pub cycle: u64,
    /// The time of that cycle \[ns\] (`CLOCK_MONOTONIC` with the wall clock, the simulated
    /// time in lockstep).
    pub cause_ns: u64,
    /// The cycle in which `SwitchTrajectoryTorque(POSITION)` returned success for it (set by
    /// the caller through [`Safety::note_position_switch`]); `None`: no switch was made (the arm
    /// was in position mode already) or every attempt failed.
    pub switch_cycle: Option<u64>,
    /// `CLOCK_MONOTONIC` when that switch returned \[ns\].
    pub switch_ns: Option<u64>,
    /// The joint (0-based; the axis 0–2 = x, y, z for [`Cause::Workspace`]), if one is to blame.
    pub joint: Option<u8>,
    /// The offending value (rad, rad/s, N·m, m; the stale time in ms; the vendor's code).
    pub value: f64,
    /// The limit it broke (same unit; NaN where there is none).
    pub limit: f64,
    /// The vendor call, for [`Cause::VendorError`] (else empty).
    pub call: &'static str,
}

impl core::fmt::Display for SafetyEvent {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{} at cycle {}", self.cause.as_str(), self.cycle)?;
        match self.cause {
            Cause::VendorError => {
                let code = self.value as i32;
                write!(
                    f,
                    ": {}",
                    VendorError {
                        call: self.call,
                        code
                    }
                )
            }
            Cause::StaleCommand => write!(
                f,
                ": no fresh command for {:.1} ms (limit {:.1} ms)",
                self.value, self.limit
            ),
            Cause::Workspace => {
                let axis = ["x", "y", "z"]
                    .get(usize::from(self.joint.unwrap_or(0)))
                    .copied()
                    .unwrap_or("?");
                write!(
                    f,
                    ": end effector {axis} = {:.4} m beyond the box's {:.4} m",
                    self.value, self.limit
                )
            }
            _ => {
                if let Some(j) = self.joint {
                    write!(f, ": joint {}", u32::from(j) + 1)?;
                }
                if !self.value.is_nan() || !self.limit.is_nan() {
                    write!(f, " value {} limit {}", self.value, self.limit)?;
                }
                Ok(())
            }
        }
    }
}

/// What to do with the arm this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Position mode already: nothing to call.
    StayPosition,
    /// Switch to position mode now (`SwitchTrajectoryTorque(POSITION)`).
    ToPosition,
    /// Switch to torque mode, then send [`Safety::torques`].
    EnterTorque,
    /// Torque mode: send [`Safety::torques`].
    Torque,
}

/// Flags raised outside the cycle.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ExternalFlags {
    /// The controller's node is gone (the side thread saw its command publisher vanish).
    pub controller_gone: bool,
    /// `jaco-bridge stop` asked the bridge to leave torque mode and exit.
    pub user_stop: bool,
    /// SIGINT / SIGTERM.
    pub shutdown: bool,
    /// A thread of the bridge panicked (the panic hook counted it).
    pub panic: bool,
}

/// What the cycle knows besides the commands.
#[derive(Debug, Clone, Copy)]
pub struct CycleInput<'a> {
    /// `CLOCK_MONOTONIC` (or the simulated clock) \[ns\].
    pub now_ns: u64,
    /// The arm's reading this cycle (`Err`: the read failed).
    pub reading: Result<&'a ArmReading, VendorError>,
    /// The mode the base reports (`None`: not asked, e.g. a dry run; `Some(Err)`: the call failed).
    pub base_mode: Option<Result<ArmMode, VendorError>>,
    /// The flags from outside.
    pub flags: ExternalFlags,
}

/// Why a command was refused.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RefusedCounts {
    /// `n_joints` other than the arm's.
    pub n_joints: u64,
    /// A mode other than `Torque` / `Hold` (or unknown).
    pub mode: u64,
    /// A NaN or infinite entry.
    pub non_finite: u64,
    /// An entry beyond `torque_max`.
    pub torque_limit: u64,
}

impl RefusedCounts {
    /// All refused trusted commands.
    pub fn total(&self) -> u64 {
        self.n_joints + self.mode + self.non_finite + self.torque_limit
    }
}

/// The counters of a run (for the summary).
#[derive(Debug, Clone, PartialEq)]
pub struct SafetyCounts {
    /// Cycles decided.
    pub cycles: u64,
    /// Commands received (all, untrusted included).
    pub commands_received: u64,
    /// Trusted torque commands accepted.
    pub commands_accepted: u64,
    /// Accepted commands whose torques were sent (or, in a dry run, would have been) at least once.
    pub commands_applied: u64,
    /// Trusted commands refused, by reason.
    pub refused: RefusedCounts,
    /// Commands with another token.
    pub untrusted: u64,
    /// Trusted `Hold` commands.
    pub hold_commands: u64,
    /// The token of the first untrusted command, and its `seq`.
    pub first_untrusted: Option<(u64, u64)>,
    /// Times torque mode was entered.
    pub torque_entries: u64,
    /// Cycles with torques sent (or that would have been).
    pub torque_cycles: u64,
    /// Safety events per cause ([`Cause::index`]).
    pub events: [u64; CAUSES],
    /// The first [`EVENTS_KEPT`] events.
    pub first_events: [Option<SafetyEvent>; EVENTS_KEPT],
    /// Events that did not fit the log queue (counted, not logged one by one).
    pub events_not_logged: u64,
    /// Largest |torque| sent per joint \[N·m\].
    pub max_abs_torque: [f64; MAX_JOINTS],
    /// Vendor errors (all calls).
    pub vendor_errors: u64,
    /// Times the firmware left torque mode by itself.
    pub firmware_switches: u64,
    /// Cycles in which the controller's node was reported gone.
    pub controller_gone_cycles: u64,
}

impl SafetyCounts {
    fn new() -> Self {
        Self {
            cycles: 0,
            commands_received: 0,
            commands_accepted: 0,
            commands_applied: 0,
            refused: RefusedCounts::default(),
            untrusted: 0,
            hold_commands: 0,
            first_untrusted: None,
            torque_entries: 0,
            torque_cycles: 0,
            events: [0; CAUSES],
            first_events: [None; EVENTS_KEPT],
            events_not_logged: 0,
            max_abs_torque: [0.0; MAX_JOINTS],
            vendor_errors: 0,
            firmware_switches: 0,
            controller_gone_cycles: 0,
        }
    }

    /// Events of one cause.
    pub fn events_of(&self, c: Cause) -> u64 {
        self.events.get(c.index()).copied().unwrap_or(0)
    }

    /// All events.
    pub fn events_total(&self) -> u64 {
        self.events.iter().sum()
    }

    /// The recorded events, oldest first.
    pub fn recorded_events(&self) -> impl Iterator<Item = &SafetyEvent> {
        self.first_events.iter().flatten()
    }
}

/// Why the limits cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SafetyError {
    /// A list of the profile does not have one entry per joint.
    #[error("limits.{field}: {got} values for a model of {expected} joints")]
    Length {
        /// The field.
        field: &'static str,
        /// The model's joints.
        expected: usize,
        /// The values given.
        got: usize,
    },
    /// A value out of range.
    #[error("limits.{field}: {value} ({expected})")]
    Range {
        /// The field.
        field: &'static str,
        /// The value.
        value: f64,
        /// What was expected.
        expected: &'static str,
    },
    /// The model has more joints than the link carries.
    #[error("the model has {0} joints (the link carries at most {MAX_JOINTS})")]
    TooManyJoints(usize),
}

/// The limits the rules check, in fixed-size arrays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyLimits {
    n: usize,
    torque_max: [f64; MAX_JOINTS],
    velocity_max: [f64; MAX_JOINTS],
    position_limit: [Option<[f64; 2]>; MAX_JOINTS],
    position_margin: f64,
    workspace_min: [f64; 3],
    workspace_max: [f64; 3],
    stale_ns: u64,
    stale_ms: f64,
    chain: FixedChain,
}

impl SafetyLimits {
    /// The profile's `[limits]` over the model's chain (its joints' position limits, its
    /// end-effector frame).
    pub fn new(cfg: &LimitsConfig, chain: FixedChain) -> Result<Self, SafetyError> {
        let n = chain.nq();
        if n > MAX_JOINTS {
            return Err(SafetyError::TooManyJoints(n));
        }
        let per_joint =
            |field: &'static str, v: &[f64]| -> Result<[f64; MAX_JOINTS], SafetyError> {
                if v.len() != n {
                    return Err(SafetyError::Length {
                        field,
                        expected: n,
                        got: v.len(),
                    });
                }
                let mut a = [0.0; MAX_JOINTS];
                for (d, s) in a.iter_mut().zip(v) {
                    if !(s.is_finite() && *s > 0.0) {
                        return Err(SafetyError::Range {
                            field,
                            value: *s,
                            expected: "expected a finite value > 0",
                        });
                    }
                    *d = *s;
                }
                Ok(a)
            };
        let torque_max = per_joint("torque_max", &cfg.torque_max)?;
        let velocity_max = per_joint("velocity_max", &cfg.velocity_max)?;
        if !(cfg.position_margin.is_finite() && cfg.position_margin >= 0.0) {
            return Err(SafetyError::Range {
                field: "position_margin",
                value: cfg.position_margin,
                expected: "expected a finite value >= 0",
            });
        }
        if !(cfg.stale_command_ms.is_finite()
            && cfg.stale_command_ms > 0.0
            && cfg.stale_command_ms <= 60_000.0)
        {
            return Err(SafetyError::Range {
                field: "stale_command_ms",
                value: cfg.stale_command_ms,
                expected: "expected 0 < ms <= 60000",
            });
        }
        for i in 0..3 {
            let (lo, hi) = (cfg.workspace_min[i], cfg.workspace_max[i]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(SafetyError::Range {
                    field: "workspace_min",
                    value: lo,
                    expected: "expected finite corners with workspace_min < workspace_max",
                });
            }
        }
        let mut position_limit = [None; MAX_JOINTS];
        for (d, j) in position_limit.iter_mut().zip(chain.joints()) {
            *d = j.position_limit;
        }
        Ok(Self {
            n,
            torque_max,
            velocity_max,
            position_limit,
            position_margin: cfg.position_margin,
            workspace_min: cfg.workspace_min,
            workspace_max: cfg.workspace_max,
            stale_ns: (cfg.stale_command_ms * 1e6) as u64,
            stale_ms: cfg.stale_command_ms,
            chain,
        })
    }

    /// Joints.
    pub fn joints(&self) -> usize {
        self.n
    }

    /// The stale-command time \[ms\].
    pub fn stale_ms(&self) -> f64 {
        self.stale_ms
    }
}

/// A breach found in a command or a reading: (cause, joint, value, limit).
type Breach = (Cause, Option<u8>, f64, f64);

/// The rules' state; see the module documentation.
#[derive(Debug, Clone)]
pub struct Safety {
    limits: SafetyLimits,
    token: u64,
    fk: FixedData,
    /// The mode we commanded last (dry run: the mode we would be in).
    mode: ArmMode,
    /// A latching cause seen.
    latched: Option<Cause>,
    /// Consecutive valid cycles needed to enter torque mode.
    need_run: u32,
    /// Consecutive valid cycles so far.
    run: u32,
    /// The command in force: torques to send, and whether they were sent yet.
    current: Option<[f64; MAX_JOINTS]>,
    current_sent: bool,
    /// Newest fresh command's time \[ns\].
    last_fresh_ns: Option<u64>,
    // This cycle's commands.
    cyc_fresh_torque: bool,
    cyc_hold: bool,
    cyc_refused: bool,
    cyc_breach: Option<Breach>,
    counts: SafetyCounts,
    log: [Option<SafetyEvent>; LOG_QUEUE],
    log_head: usize,
    log_len: usize,
    user_stop_seen: bool,
    shutdown_seen: bool,
    panic_seen: bool,
    /// The cycle being decided (the last [`Self::decide`]'s) and its time.
    cycle_now: u64,
    now_ns: u64,
    /// The last [`REPEAT_LIMIT`] non-latching events (time, cause), a ring at `recent_head`.
    recent: [Option<(u64, Cause)>; REPEAT_LIMIT],
    recent_head: usize,
    /// `recent` when [`Cause::RepeatedFaults`] latched.
    repeated: [Option<(u64, Cause)>; REPEAT_LIMIT],
    repeated_head: usize,
}

impl Safety {
    /// The rules for `limits`, trusting commands with `token` (the run's trust token). Position
    /// mode until a controller commands.
    pub fn new(limits: SafetyLimits, token: u64) -> Self {
        let fk = limits.chain.create_data();
        Self {
            limits,
            token,
            fk,
            mode: ArmMode::Position,
            latched: None,
            need_run: 1,
            run: 0,
            current: None,
            current_sent: false,
            last_fresh_ns: None,
            cyc_fresh_torque: false,
            cyc_hold: false,
            cyc_refused: false,
            cyc_breach: None,
            counts: SafetyCounts::new(),
            log: [None; LOG_QUEUE],
            log_head: 0,
            log_len: 0,
            user_stop_seen: false,
            shutdown_seen: false,
            panic_seen: false,
            cycle_now: 0,
            now_ns: 0,
            recent: [None; REPEAT_LIMIT],
            recent_head: 0,
            repeated: [None; REPEAT_LIMIT],
            repeated_head: 0,
        }
    }

    /// The limits.
    pub fn limits(&self) -> &SafetyLimits {
        &self.limits
    }

    /// The counters so far.
    pub fn counts(&self) -> &SafetyCounts {
        &self.counts
    }

    /// The mode the rules put the arm in last.
    pub fn mode(&self) -> ArmMode {
        self.mode
    }

    /// The latching cause that ended torque mode for this run, if any.
    pub fn latched(&self) -> Option<Cause> {
        self.latched
    }

    /// The torques of [`Decision::EnterTorque`] / [`Decision::Torque`] (`joints()` entries; zeros
    /// otherwise).
    pub fn torques(&self) -> &[f64] {
        let n = self.limits.n;
        match &self.current {
            Some(t) => t.get(..n).unwrap_or(&[]),
            None => &[],
        }
    }

    /// Takes one received command (call for each, in arrival order, before [`Self::decide`]).
    pub fn on_command(&mut self, c: &Command, now_ns: u64) {
        let cn = &mut self.counts;
        cn.commands_received += 1;
        if c.token != self.token {
            cn.untrusted += 1;
            if cn.first_untrusted.is_none() {
                cn.first_untrusted = Some((c.token, c.seq));
            }
            return;
        }
        let mode = CommandMode::from_u32(c.mode);
        if mode == Some(CommandMode::Hold) {
            cn.hold_commands += 1;
            self.cyc_hold = true;
            self.cyc_fresh_torque = false;
            self.fresh(c, now_ns);
            return;
        }
        if mode != Some(CommandMode::Torque) {
            cn.refused.mode += 1;
            self.cyc_refused = true;
            self.cyc_breach.get_or_insert((
                Cause::RefusedCommand,
                None,
                f64::from(c.mode),
                f64::NAN,
            ));
            return;
        }
        let n = self.limits.n;
        if c.n_joints as usize != n {
            cn.refused.n_joints += 1;
            self.cyc_refused = true;
            self.cyc_breach.get_or_insert((
                Cause::RefusedCommand,
                None,
                f64::from(c.n_joints),
                n as f64,
            ));
            return;
        }
        let u = c.u.get(..n).unwrap_or(&[]);
        for (j, (v, max)) in u.iter().zip(&self.limits.torque_max).enumerate() {
            if !v.is_finite() {
                cn.refused.non_finite += 1;
                self.cyc_refused = true;
                self.cyc_breach.get_or_insert((
                    Cause::NonFiniteCommand,
                    Some(j as u8),
                    *v,
                    f64::NAN,
                ));
                return;
            }
            if v.abs() > *max {
                cn.refused.torque_limit += 1;
                self.cyc_refused = true;
                self.cyc_breach
                    .get_or_insert((Cause::TorqueLimit, Some(j as u8), *v, *max));
                return;
            }
        }
        cn.commands_accepted += 1;
        let mut t = [0.0; MAX_JOINTS];
        if let Some(d) = t.get_mut(..n) {
            d.copy_from_slice(u);
        }
        self.current = Some(t);
        self.current_sent = false;
        self.cyc_hold = false;
        self.cyc_fresh_torque = true;
        self.fresh(c, now_ns);
    }

    fn fresh(&mut self, c: &Command, now_ns: u64) {
        // min(stamp, arrival): a stamp in the past is real information (the clock is shared),
        // however old; only a stamp from the future falls back to the arrival.
        let t = c.stamp_ns.min(now_ns);
        self.last_fresh_ns = Some(self.last_fresh_ns.map_or(t, |f| f.max(t)));
    }

    /// The first breach of the reading: non-finite, joint limit margin, velocity, workspace.
    fn check_reading(&mut self, r: &ArmReading) -> Option<Breach> {
        let l = &self.limits;
        let n = l.n;
        let q = r.q.get(..n).unwrap_or(&[]);
        let qd = r.qd.get(..n).unwrap_or(&[]);
        let tau = r.tau.get(..n).unwrap_or(&[]);
        if r.n != n {
            return Some((Cause::NonFiniteReading, None, r.n as f64, n as f64));
        }
        for (j, v) in q.iter().chain(qd).chain(tau).enumerate() {
            if !v.is_finite() {
                return Some((Cause::NonFiniteReading, Some((j % n) as u8), *v, f64::NAN));
            }
        }
        for (j, (v, lim)) in q.iter().zip(&l.position_limit).enumerate() {
            if let Some([lo, hi]) = lim {
                if *v < lo + l.position_margin {
                    return Some((Cause::JointLimit, Some(j as u8), *v, lo + l.position_margin));
                }
                if *v > hi - l.position_margin {
                    return Some((Cause::JointLimit, Some(j as u8), *v, hi - l.position_margin));
                }
            }
        }
        for (j, (v, max)) in qd.iter().zip(&l.velocity_max).enumerate() {
            if v.abs() > *max {
                return Some((Cause::Velocity, Some(j as u8), *v, *max));
            }
        }
        l.chain.calc(&mut self.fk, q);
        let p = l.chain.ee_pose(&self.fk).translation;
        for i in 0..3 {
            let (x, lo, hi) = (p[i], l.workspace_min[i], l.workspace_max[i]);
            if !x.is_finite() {
                return Some((Cause::NonFiniteReading, None, x, f64::NAN));
            }
            if x < lo {
                return Some((Cause::Workspace, Some(i as u8), x, lo));
            }
            if x > hi {
                return Some((Cause::Workspace, Some(i as u8), x, hi));
            }
        }
        None
    }

    fn record(&mut self, b: Breach, call: &'static str) {
        let (cause, joint, value, limit) = b;
        let cycle = self.cycle_now;
        let e = SafetyEvent {
            cause,
            cycle,
            cause_ns: self.now_ns,
            switch_cycle: None,
            switch_ns: None,
            joint,
            value,
            limit,
            call,
        };
        let cn = &mut self.counts;
        if let Some(c) = cn.events.get_mut(cause.index()) {
            *c += 1;
        }
        if let Some(slot) = cn.first_events.iter_mut().find(|s| s.is_none()) {
            *slot = Some(e);
        }
        if self.log_len < LOG_QUEUE {
            let i = (self.log_head + self.log_len) % LOG_QUEUE;
            if let Some(s) = self.log.get_mut(i) {
                *s = Some(e);
            }
            self.log_len += 1;
        } else {
            cn.events_not_logged += 1;
        }
        if cause.latches() {
            self.latched.get_or_insert(cause);
        } else {
            self.need_run = REARM_CYCLES;
            if let Some(slot) = self.recent.get_mut(self.recent_head) {
                *slot = Some((self.now_ns, cause));
            }
            self.recent_head = (self.recent_head + 1) % REPEAT_LIMIT;
            // The ring is full and its oldest entry (the next to be overwritten) lies within the
            // window: too many faults to go on re-arming.
            let oldest = self.recent.get(self.recent_head).copied().flatten();
            if self.latched.is_none()
                && let Some((t0, _)) = oldest
                && self.now_ns.saturating_sub(t0) < REPEAT_WINDOW_NS
            {
                self.repeated = self.recent;
                self.repeated_head = self.recent_head;
                self.record(
                    (
                        Cause::RepeatedFaults,
                        None,
                        REPEAT_LIMIT as f64,
                        REPEAT_WINDOW_NS as f64 * 1e-9,
                    ),
                    "",
                );
            }
        }
        self.run = 0;
    }

    /// The non-latching causes (time, cause; oldest first) that latched
    /// [`Cause::RepeatedFaults`], if it did.
    pub fn repeated_causes(&self) -> impl Iterator<Item = (u64, Cause)> + '_ {
        let h = self.repeated_head;
        self.repeated
            .iter()
            .cycle()
            .skip(h)
            .take(REPEAT_LIMIT)
            .flatten()
            .copied()
    }

    /// The carrying-out of this cycle's [`Decision::ToPosition`] succeeded: the events recorded
    /// in this cycle (the last [`Self::decide`], and [`Self::on_vendor_error`] after it) get
    /// the switch's cycle and `switch_ns` (`CLOCK_MONOTONIC` when the call returned).
    ///
    /// # Real-time
    /// Does not allocate.
    pub fn note_position_switch(&mut self, switch_ns: u64) {
        let cycle = self.cycle_now;
        let mark = |e: &mut Option<SafetyEvent>| {
            if let Some(e) = e
                && e.cycle == cycle
                && e.switch_cycle.is_none()
            {
                e.switch_cycle = Some(cycle);
                e.switch_ns = Some(switch_ns);
            }
        };
        self.counts.first_events.iter_mut().for_each(mark);
        self.log.iter_mut().for_each(mark);
    }

    /// The oldest event not yet handed out, for logging (off the hot path).
    pub fn take_event(&mut self) -> Option<SafetyEvent> {
        if self.log_len == 0 {
            return None;
        }
        let e = self.log.get_mut(self.log_head).and_then(Option::take);
        self.log_head = (self.log_head + 1) % LOG_QUEUE;
        self.log_len -= 1;
        e
    }

    /// Decides the cycle (after this cycle's [`Self::on_command`] calls).
    pub fn decide(&mut self, input: &CycleInput<'_>) -> Decision {
        let now = input.now_ns;
        self.cycle_now = self.counts.cycles;
        self.now_ns = now;
        let in_torque = self.mode == ArmMode::Torque;
        let mut leave = false;
        // Causes that latch, seen in any mode (counted once each).
        if input.flags.shutdown && !self.shutdown_seen {
            self.shutdown_seen = true;
            self.record((Cause::Shutdown, None, f64::NAN, f64::NAN), "");
        }
        if input.flags.user_stop && !self.user_stop_seen {
            self.user_stop_seen = true;
            self.record((Cause::UserStop, None, f64::NAN, f64::NAN), "");
        }
        if input.flags.panic && !self.panic_seen {
            self.panic_seen = true;
            self.record((Cause::Panic, None, f64::NAN, f64::NAN), "");
        }
        let mut vendor = input.reading.err();
        let mut firmware = false;
        match input.base_mode {
            Some(Err(e)) => vendor = vendor.or(Some(e)),
            Some(Ok(ArmMode::Position)) if in_torque => firmware = true,
            _ => {}
        }
        if let Some(e) = vendor {
            self.counts.vendor_errors += 1;
            self.record(
                (Cause::VendorError, None, f64::from(e.code), f64::NAN),
                e.call,
            );
        }
        if firmware {
            self.counts.firmware_switches += 1;
            self.record((Cause::FirmwareSwitch, None, f64::NAN, f64::NAN), "");
            // The base is in position mode already; no torques follow.
            self.mode = ArmMode::Position;
        }
        // Causes that matter in torque mode, and block entry otherwise.
        let mut blocked = self.latched.is_some();
        if let Some(b) = self.cyc_breach.take() {
            blocked = true;
            if in_torque {
                self.record(b, "");
                leave = true;
            }
        }
        if let Ok(r) = input.reading
            && let Some(b) = self.check_reading(r)
        {
            blocked = true;
            if in_torque && !leave {
                self.record(b, "");
                leave = true;
            }
        }
        if input.flags.controller_gone {
            self.counts.controller_gone_cycles += 1;
            blocked = true;
            // A `Hold` in the same cycle was the controller's last word: no fault.
            if in_torque && !leave && !self.cyc_hold {
                self.record((Cause::ControllerGone, None, f64::NAN, f64::NAN), "");
                leave = true;
            }
        }
        if in_torque && !leave && !self.cyc_hold {
            let since = now.saturating_sub(self.last_fresh_ns.unwrap_or(0));
            if since > self.limits.stale_ns {
                self.record(
                    (
                        Cause::StaleCommand,
                        None,
                        since as f64 * 1e-6,
                        self.limits.stale_ms,
                    ),
                    "",
                );
                leave = true;
            }
        }
        let hold = core::mem::take(&mut self.cyc_hold);
        let fresh = core::mem::take(&mut self.cyc_fresh_torque);
        let refused = core::mem::take(&mut self.cyc_refused);
        // A fresh command computed more than the stale time ago (its stamp) does not arm.
        let old = now.saturating_sub(self.last_fresh_ns.unwrap_or(0)) > self.limits.stale_ns;
        let valid = fresh && !refused && !blocked && !hold && !old;
        self.counts.cycles += 1;
        self.run = if valid { self.run.saturating_add(1) } else { 0 };
        if leave || hold || blocked {
            // Position mode (a `Hold` is the controller's own word: no event, and one valid
            // cycle brings torque mode back unless an event asked for more).
            self.current = None;
            let was = self.mode;
            self.mode = ArmMode::Position;
            return if was == ArmMode::Torque || firmware || vendor.is_some() {
                Decision::ToPosition
            } else {
                Decision::StayPosition
            };
        }
        match self.mode {
            ArmMode::Torque if self.current.is_some() => {
                self.sent();
                Decision::Torque
            }
            ArmMode::Torque => {
                // Cannot happen (torque mode always has a command in force); be safe.
                self.mode = ArmMode::Position;
                Decision::ToPosition
            }
            ArmMode::Position if valid && self.run >= self.need_run => {
                self.mode = ArmMode::Torque;
                self.need_run = 1;
                self.counts.torque_entries += 1;
                self.sent();
                Decision::EnterTorque
            }
            ArmMode::Position => Decision::StayPosition,
        }
    }

    fn sent(&mut self) {
        let n = self.limits.n;
        let cn = &mut self.counts;
        cn.torque_cycles += 1;
        if !self.current_sent {
            self.current_sent = true;
            cn.commands_applied += 1;
        }
        if let Some(t) = &self.current {
            for (m, v) in cn.max_abs_torque.iter_mut().zip(t).take(n) {
                *m = m.max(v.abs());
            }
        }
    }

    /// The run ends with the arm in torque mode (the duration ran out): the caller switches it
    /// to position mode; no event, nothing latched.
    pub fn end_torque_mode(&mut self) {
        self.current = None;
        self.mode = ArmMode::Position;
    }

    /// A vendor call made to carry out the decision failed (`SwitchTrajectoryTorque`,
    /// `SendAngularTorqueCommand`): the event is recorded (latched) and the arm goes to position
    /// mode; returns [`Decision::ToPosition`], to carry out at once.
    pub fn on_vendor_error(&mut self, e: VendorError) -> Decision {
        self.counts.vendor_errors += 1;
        self.record(
            (Cause::VendorError, None, f64::from(e.code), f64::NAN),
            e.call,
        );
        self.current = None;
        self.mode = ArmMode::Position;
        Decision::ToPosition
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const TOKEN: u64 = 0xfeed;

    fn limits_cfg() -> LimitsConfig {
        LimitsConfig {
            torque_max: vec![10.0, 10.0, 10.0, 5.0, 5.0, 5.0],
            velocity_max: vec![1.0; 6],
            position_margin: 0.1,
            workspace_min: [-2.0, -2.0, -0.5],
            workspace_max: [2.0, 2.0, 2.0],
            stale_command_ms: 50.0,
        }
    }

    fn chain() -> FixedChain {
        robot_model::builtin::load("jaco2")
            .unwrap()
            .fixed_chain()
            .unwrap()
    }

    fn safety() -> Safety {
        Safety::new(SafetyLimits::new(&limits_cfg(), chain()).unwrap(), TOKEN)
    }

    /// A pose inside every limit of the j2n6s300 (joints 2 and 3 are limited).
    fn reading() -> ArmReading {
        let mut r = ArmReading::zero(6);
        r.q[..6].copy_from_slice(&[0.0, 3.1, 3.1, 0.0, 0.0, 0.0]);
        r
    }

    fn torque(seq: u64, u: &[f64]) -> Command {
        let mut c = Command::ZERO;
        c.seq = seq;
        c.token = TOKEN;
        c.n_joints = u.len() as u32;
        c.u[..u.len()].copy_from_slice(u);
        c
    }

    /// Takes `c` at `now_ns`, stamped then unless it carries a stamp (as controller-rt stamps).
    fn on(s: &mut Safety, c: &Command, now_ns: u64) {
        let mut c = *c;
        if c.stamp_ns == 0 {
            c.stamp_ns = now_ns;
        }
        s.on_command(&c, now_ns);
    }

    fn input(now_ns: u64, r: &ArmReading) -> CycleInput<'_> {
        CycleInput {
            now_ns,
            reading: Ok(r),
            base_mode: None,
            flags: ExternalFlags::default(),
        }
    }

    /// One cycle at `t` ms with one command `u` (None: no command).
    fn cycle(s: &mut Safety, t: u64, u: Option<&[f64]>, r: &ArmReading) -> Decision {
        if let Some(u) = u {
            on(s, &torque(t, u), t * MS);
        }
        s.decide(&input(t * MS, r))
    }

    /// Into torque mode at t = 0.
    fn armed() -> Safety {
        let mut s = safety();
        assert!(s.limits().chain.joints()[1].position_limit.is_some());
        assert_eq!(
            cycle(&mut s, 0, Some(&[1.0; 6]), &reading()),
            Decision::EnterTorque
        );
        s
    }

    #[test]
    fn the_test_pose_is_inside_every_limit() {
        let mut s = safety();
        assert_eq!(s.check_reading(&reading()), None);
    }

    #[test]
    fn enters_torque_mode_only_on_a_fresh_trusted_command_and_sends_it() {
        let mut s = safety();
        let r = reading();
        assert_eq!(cycle(&mut s, 0, None, &r), Decision::StayPosition);
        let mut c = torque(0, &[1.0; 6]);
        c.token = 7;
        on(&mut s, &c, 10 * MS);
        assert_eq!(s.decide(&input(10 * MS, &r)), Decision::StayPosition);
        assert_eq!(s.counts().untrusted, 1);
        assert_eq!(s.counts().first_untrusted, Some((7, 0)));
        assert_eq!(
            cycle(&mut s, 20, Some(&[1.0, -2.0, 0.0, 0.0, 0.0, 0.5]), &r),
            Decision::EnterTorque
        );
        assert_eq!(s.torques(), &[1.0, -2.0, 0.0, 0.0, 0.0, 0.5]);
        assert_eq!(s.mode(), ArmMode::Torque);
        // Zero-order hold: the same torques next cycle without a new command.
        assert_eq!(cycle(&mut s, 30, None, &r), Decision::Torque);
        assert_eq!(s.torques()[1], -2.0);
        let c = s.counts();
        assert_eq!(
            (c.torque_entries, c.torque_cycles, c.commands_applied),
            (1, 2, 1)
        );
        assert_eq!(c.max_abs_torque[..6], [1.0, 2.0, 0.0, 0.0, 0.0, 0.5]);
        assert_eq!(c.events_total(), 0);
    }

    #[test]
    fn untrusted_commands_do_not_keep_torque_mode_alive() {
        let mut s = armed();
        let r = reading();
        for t in (10..=50).step_by(10) {
            let mut c = torque(t, &[1.0; 6]);
            c.token = TOKEN + 1;
            on(&mut s, &c, t * MS);
            assert_eq!(s.decide(&input(t * MS, &r)), Decision::Torque, "{t}");
        }
        let mut c = torque(60, &[1.0; 6]);
        c.token = 0;
        on(&mut s, &c, 60 * MS);
        assert_eq!(s.decide(&input(60 * MS, &r)), Decision::ToPosition);
        assert_eq!(s.counts().events_of(Cause::StaleCommand), 1);
        assert_eq!(s.counts().untrusted, 6);
    }

    #[test]
    fn a_stale_command_leaves_torque_mode_after_the_stale_time() {
        let mut s = armed();
        let r = reading();
        assert_eq!(cycle(&mut s, 50, None, &r), Decision::Torque);
        assert_eq!(cycle(&mut s, 51, None, &r), Decision::ToPosition);
        assert_eq!(s.counts().events_of(Cause::StaleCommand), 1);
        let e = s.take_event().unwrap();
        assert_eq!((e.cause, e.cycle), (Cause::StaleCommand, 2));
        assert!((e.value - 51.0).abs() < 1e-9 && e.limit == 50.0, "{e:?}");
        assert!(e.to_string().contains("51.0 ms"), "{e}");
        assert_eq!(cycle(&mut s, 60, None, &r), Decision::StayPosition);
        assert_eq!(s.counts().events_of(Cause::StaleCommand), 1, "counted once");
    }

    #[test]
    fn a_trusted_stamp_counts_as_the_commands_time() {
        let mut s = armed();
        let r = reading();
        // Computed at 5 ms, arrived at 20 ms: fresh from 5 ms on, stale after 55 ms.
        let mut c = torque(1, &[1.0; 6]);
        c.stamp_ns = 5 * MS;
        on(&mut s, &c, 20 * MS);
        assert_eq!(s.decide(&input(20 * MS, &r)), Decision::Torque);
        assert_eq!(cycle(&mut s, 55, None, &r), Decision::Torque);
        assert_eq!(cycle(&mut s, 56, None, &r), Decision::ToPosition);
    }

    #[test]
    fn a_command_beyond_the_torque_limit_is_refused_and_leaves_torque_mode() {
        let mut s = armed();
        let r = reading();
        assert_eq!(
            cycle(&mut s, 10, Some(&[0.0, 0.0, 0.0, 5.5, 0.0, 0.0]), &r),
            Decision::ToPosition
        );
        assert_eq!(s.counts().refused.torque_limit, 1);
        assert_eq!(s.counts().events_of(Cause::TorqueLimit), 1);
        assert!(s.torques().is_empty(), "never sent");
        let e = s.take_event().unwrap();
        assert_eq!((e.joint, e.value, e.limit), (Some(3), 5.5, 5.0));
        assert_eq!(s.counts().max_abs_torque[3], 1.0);
        // Exactly at the limit is allowed.
        let mut s = armed();
        assert_eq!(
            cycle(&mut s, 10, Some(&[-10.0, 0.0, 0.0, 5.0, 0.0, 0.0]), &r),
            Decision::Torque
        );
    }

    #[test]
    fn a_non_finite_command_is_refused_and_leaves_torque_mode() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut s = armed();
            let u = [0.0, 0.0, bad, 0.0, 0.0, 0.0];
            assert_eq!(
                cycle(&mut s, 10, Some(&u), &reading()),
                Decision::ToPosition
            );
            assert_eq!(s.counts().refused.non_finite, 1);
            assert_eq!(s.counts().events_of(Cause::NonFiniteCommand), 1);
            assert_eq!(s.take_event().unwrap().joint, Some(2));
        }
    }

    #[test]
    fn a_refused_command_is_an_event_even_when_a_valid_one_follows_in_the_cycle() {
        let mut s = armed();
        on(&mut s, &torque(1, &[99.0; 6]), 10 * MS);
        on(&mut s, &torque(2, &[1.0; 6]), 10 * MS);
        assert_eq!(s.decide(&input(10 * MS, &reading())), Decision::ToPosition);
    }

    #[test]
    fn a_non_finite_reading_leaves_torque_mode() {
        for (field, j) in [(0, 4), (1, 0), (2, 5)] {
            let mut s = armed();
            let mut r = reading();
            match field {
                0 => r.q[j] = f64::NAN,
                1 => r.qd[j] = f64::INFINITY,
                _ => r.tau[j] = f64::NAN,
            }
            assert_eq!(cycle(&mut s, 10, Some(&[1.0; 6]), &r), Decision::ToPosition);
            assert_eq!(s.counts().events_of(Cause::NonFiniteReading), 1);
            assert_eq!(s.take_event().unwrap().joint, Some(j as u8));
        }
    }

    #[test]
    fn a_joint_inside_its_limit_margin_leaves_torque_mode() {
        let [lo, hi] = chain().joints()[1].position_limit.unwrap();
        for (q, limit) in [(hi - 0.09, hi - 0.1), (lo + 0.05, lo + 0.1)] {
            let mut s = armed();
            let mut r = reading();
            r.q[1] = q;
            assert_eq!(cycle(&mut s, 10, Some(&[1.0; 6]), &r), Decision::ToPosition);
            assert_eq!(s.counts().events_of(Cause::JointLimit), 1);
            let e = s.take_event().unwrap();
            assert_eq!((e.joint, e.value), (Some(1), q));
            assert!((e.limit - limit).abs() < 1e-12);
        }
        // Just outside the margin: fine. A continuous joint (0) has no limit.
        let mut s = armed();
        let mut r = reading();
        r.q[1] = hi - 0.11;
        r.q[0] = 100.0;
        assert_eq!(cycle(&mut s, 10, Some(&[1.0; 6]), &r), Decision::Torque);
    }

    #[test]
    fn a_joint_faster_than_its_limit_leaves_torque_mode() {
        let mut s = armed();
        let mut r = reading();
        r.qd[5] = -1.01;
        assert_eq!(cycle(&mut s, 10, Some(&[1.0; 6]), &r), Decision::ToPosition);
        assert_eq!(s.counts().events_of(Cause::Velocity), 1);
        let e = s.take_event().unwrap();
        assert_eq!((e.joint, e.value, e.limit), (Some(5), -1.01, 1.0));
        let mut s = armed();
        r.qd[5] = -1.0;
        assert_eq!(cycle(&mut s, 10, Some(&[1.0; 6]), &r), Decision::Torque);
    }

    #[test]
    fn the_end_effector_outside_the_workspace_box_leaves_torque_mode() {
        // Where the test pose puts the end effector, by the model's kinematics.
        let c = chain();
        let mut d = c.create_data();
        c.calc(&mut d, &reading().q[..6]);
        let p = c.ee_pose(&d).translation;
        let mut cfg = limits_cfg();
        cfg.workspace_min[2] = p[2] + 0.01; // the table just above the hand
        let mut s = Safety::new(SafetyLimits::new(&cfg, c).unwrap(), TOKEN);
        assert_eq!(
            cycle(&mut s, 0, Some(&[1.0; 6]), &reading()),
            Decision::StayPosition,
            "no entry outside the box"
        );
        let mut cfg = limits_cfg();
        cfg.workspace_min[2] = p[2] - 0.01;
        let mut s = Safety::new(SafetyLimits::new(&cfg, c).unwrap(), TOKEN);
        assert_eq!(
            cycle(&mut s, 0, Some(&[1.0; 6]), &reading()),
            Decision::EnterTorque
        );
        // Joint 3 moves the hand down through the table.
        let mut r = reading();
        let mut found = None;
        for k in 1..60 {
            r.q[2] = 3.1 + 0.02 * k as f64;
            c.calc(&mut d, &r.q[..6]);
            if c.ee_pose(&d).translation[2] < p[2] - 0.01 {
                found = Some(r);
                break;
            }
            r.q[2] = 3.1 - 0.02 * k as f64;
            c.calc(&mut d, &r.q[..6]);
            if c.ee_pose(&d).translation[2] < p[2] - 0.01 {
                found = Some(r);
                break;
            }
        }
        let r = found.expect("a pose below the table");
        assert_eq!(cycle(&mut s, 10, Some(&[1.0; 6]), &r), Decision::ToPosition);
        assert_eq!(s.counts().events_of(Cause::Workspace), 1);
        let e = s.take_event().unwrap();
        assert_eq!(e.joint, Some(2), "the z axis");
        assert!(e.value < e.limit && (e.limit - (p[2] - 0.01)).abs() < 1e-12);
    }

    #[test]
    fn a_vendor_error_latches_position_mode() {
        let mut s = armed();
        let r = reading();
        let e = VendorError {
            call: "GetAngularForce",
            code: 1022,
        };
        on(&mut s, &torque(1, &[1.0; 6]), 10 * MS);
        let d = s.decide(&CycleInput {
            reading: Err(e),
            ..input(10 * MS, &r)
        });
        assert_eq!(d, Decision::ToPosition);
        assert_eq!(s.latched(), Some(Cause::VendorError));
        assert_eq!(s.counts().vendor_errors, 1);
        let ev = s.take_event().unwrap();
        assert!(
            ev.to_string()
                .contains("GetAngularForce returned 1022 (ERROR_COMM_TIMEOUT)"),
            "{ev}"
        );
        for t in 2..40 {
            assert_eq!(
                cycle(&mut s, 10 * t, Some(&[1.0; 6]), &r),
                Decision::StayPosition
            );
        }
        // A failed send while in torque mode does the same.
        let mut s = armed();
        assert_eq!(
            s.on_vendor_error(VendorError {
                call: "SendAngularTorqueCommand",
                code: 1011
            }),
            Decision::ToPosition
        );
        assert_eq!(s.mode(), ArmMode::Position);
        assert_eq!(
            cycle(&mut s, 10, Some(&[1.0; 6]), &r),
            Decision::StayPosition
        );
        assert_eq!(s.counts().events_of(Cause::VendorError), 1);
    }

    #[test]
    fn a_failed_mode_query_is_a_vendor_error_even_in_position_mode() {
        let mut s = safety();
        let r = reading();
        let d = s.decide(&CycleInput {
            base_mode: Some(Err(VendorError {
                call: "GetTrajectoryTorqueMode",
                code: 1011,
            })),
            ..input(0, &r)
        });
        assert_eq!(d, Decision::ToPosition);
        assert_eq!(s.latched(), Some(Cause::VendorError));
    }

    #[test]
    fn the_firmware_leaving_torque_mode_by_itself_is_an_event_and_latches() {
        let mut s = armed();
        let r = reading();
        // While we command torques, the base says torque: fine.
        on(&mut s, &torque(1, &[1.0; 6]), 10 * MS);
        let d = s.decide(&CycleInput {
            base_mode: Some(Ok(ArmMode::Torque)),
            ..input(10 * MS, &r)
        });
        assert_eq!(d, Decision::Torque);
        on(&mut s, &torque(2, &[1.0; 6]), 20 * MS);
        let d = s.decide(&CycleInput {
            base_mode: Some(Ok(ArmMode::Position)),
            ..input(20 * MS, &r)
        });
        assert_eq!(d, Decision::ToPosition);
        assert!(s.torques().is_empty(), "no more torques");
        assert_eq!(s.counts().firmware_switches, 1);
        assert_eq!(s.latched(), Some(Cause::FirmwareSwitch));
        for t in 3..40 {
            assert_eq!(
                cycle(&mut s, 10 * t, Some(&[1.0; 6]), &r),
                Decision::StayPosition
            );
        }
        // In position mode, the base saying position is no event.
        let mut s = safety();
        let d = s.decide(&CycleInput {
            base_mode: Some(Ok(ArmMode::Position)),
            ..input(0, &r)
        });
        assert_eq!(d, Decision::StayPosition);
        assert_eq!(s.counts().events_total(), 0);
    }

    #[test]
    fn a_user_stop_a_shutdown_and_a_panic_latch_in_any_mode_and_count_once() {
        for cause in [Cause::UserStop, Cause::Shutdown, Cause::Panic] {
            let mut s = armed();
            let r = reading();
            let flags = ExternalFlags {
                user_stop: cause == Cause::UserStop,
                shutdown: cause == Cause::Shutdown,
                panic: cause == Cause::Panic,
                controller_gone: false,
            };
            for t in 1..5 {
                on(&mut s, &torque(t, &[1.0; 6]), t * 10 * MS);
                let d = s.decide(&CycleInput {
                    flags,
                    ..input(t * 10 * MS, &r)
                });
                assert_eq!(
                    d,
                    if t == 1 {
                        Decision::ToPosition
                    } else {
                        Decision::StayPosition
                    }
                );
            }
            assert_eq!(s.counts().events_of(cause), 1);
            assert_eq!(s.latched(), Some(cause));
            assert_eq!(
                cycle(&mut s, 100, Some(&[1.0; 6]), &r),
                Decision::StayPosition
            );
        }
        // Before torque mode was ever entered: counted, and it never is.
        let mut s = safety();
        let r = reading();
        on(&mut s, &torque(0, &[1.0; 6]), 0);
        let d = s.decide(&CycleInput {
            flags: ExternalFlags {
                shutdown: true,
                ..ExternalFlags::default()
            },
            ..input(0, &r)
        });
        assert_eq!(d, Decision::StayPosition);
        assert_eq!(s.counts().events_of(Cause::Shutdown), 1);
    }

    #[test]
    fn the_controller_gone_leaves_torque_mode_and_blocks_entry_while_it_is() {
        let mut s = armed();
        let r = reading();
        let gone = ExternalFlags {
            controller_gone: true,
            ..ExternalFlags::default()
        };
        on(&mut s, &torque(1, &[1.0; 6]), 10 * MS);
        let d = s.decide(&CycleInput {
            flags: gone,
            ..input(10 * MS, &r)
        });
        assert_eq!(d, Decision::ToPosition);
        assert_eq!(s.counts().events_of(Cause::ControllerGone), 1);
        for t in 2..30 {
            on(&mut s, &torque(t, &[1.0; 6]), t * 10 * MS);
            let d = s.decide(&CycleInput {
                flags: gone,
                ..input(t * 10 * MS, &r)
            });
            assert_eq!(d, Decision::StayPosition);
        }
        assert_eq!(s.counts().events_of(Cause::ControllerGone), 1);
        // A controller back: re-armed after the run of valid cycles.
        let mut entered = None;
        for t in 30..50 {
            if cycle(&mut s, t * 10, Some(&[1.0; 6]), &r) == Decision::EnterTorque {
                entered = Some(t - 30 + 1);
                break;
            }
        }
        assert_eq!(entered, Some(u64::from(REARM_CYCLES)));
    }

    #[test]
    fn a_hold_command_goes_to_position_mode_without_an_event_and_one_command_comes_back() {
        let mut s = armed();
        let r = reading();
        let mut hold = torque(1, &[0.0; 6]);
        hold.mode = CommandMode::Hold as u32;
        hold.n_joints = 0; // whatever its n_joints
        on(&mut s, &hold, 10 * MS);
        assert_eq!(s.decide(&input(10 * MS, &r)), Decision::ToPosition);
        assert_eq!(s.counts().events_total(), 0);
        assert_eq!(s.counts().hold_commands, 1);
        // Silence after a Hold is no stale event.
        assert_eq!(cycle(&mut s, 500, None, &r), Decision::StayPosition);
        assert_eq!(s.counts().events_total(), 0);
        assert_eq!(
            cycle(&mut s, 510, Some(&[1.0; 6]), &r),
            Decision::EnterTorque
        );
        assert_eq!(s.counts().torque_entries, 2);
        // A torque command after a hold in the same cycle: the last word wins.
        on(&mut s, &hold, 520 * MS);
        on(&mut s, &torque(2, &[1.0; 6]), 520 * MS);
        assert_eq!(s.decide(&input(520 * MS, &r)), Decision::Torque);
        on(&mut s, &torque(3, &[1.0; 6]), 530 * MS);
        on(&mut s, &hold, 530 * MS);
        assert_eq!(s.decide(&input(530 * MS, &r)), Decision::ToPosition);
    }

    #[test]
    fn a_hold_as_the_last_word_of_a_controller_that_leaves_is_no_event() {
        let mut s = armed();
        let r = reading();
        let mut hold = torque(1, &[0.0; 6]);
        hold.mode = CommandMode::Hold as u32;
        on(&mut s, &hold, 10 * MS);
        let d = s.decide(&CycleInput {
            flags: ExternalFlags {
                controller_gone: true,
                ..ExternalFlags::default()
            },
            ..input(10 * MS, &r)
        });
        assert_eq!(d, Decision::ToPosition);
        assert_eq!(s.counts().events_total(), 0);
        // Without the Hold, the same cycle is an event.
        let mut s = armed();
        on(&mut s, &torque(1, &[0.0; 6]), 10 * MS);
        let d = s.decide(&CycleInput {
            flags: ExternalFlags {
                controller_gone: true,
                ..ExternalFlags::default()
            },
            ..input(10 * MS, &r)
        });
        assert_eq!(d, Decision::ToPosition);
        assert_eq!(s.counts().events_of(Cause::ControllerGone), 1);
    }

    #[test]
    fn wrong_joints_and_modes_are_refused_counted_and_leave_torque_mode() {
        let mut s = armed();
        let r = reading();
        on(&mut s, &torque(1, &[1.0; 5]), 10 * MS);
        let mut v = torque(2, &[1.0; 6]);
        v.mode = CommandMode::Velocity as u32;
        on(&mut s, &v, 10 * MS);
        let mut u = torque(3, &[1.0; 6]);
        u.mode = 99;
        on(&mut s, &u, 10 * MS);
        assert_eq!(
            s.decide(&input(10 * MS, &r)),
            Decision::ToPosition,
            "the torque in force does not stay"
        );
        assert!(s.torques().is_empty());
        let c = s.counts();
        assert_eq!(
            (c.refused.n_joints, c.refused.mode, c.refused.total()),
            (1, 2, 3)
        );
        assert_eq!(c.events_of(Cause::RefusedCommand), 1);
        assert_eq!(c.events_total(), 1);
        let e = s.take_event().unwrap();
        assert_eq!((e.value, e.limit), (5.0, 6.0), "the first: 5 joints for 6");
        // A wrong mode alone does it too, and neither arms again.
        let mut s = armed();
        on(&mut s, &v, 10 * MS);
        assert_eq!(s.decide(&input(10 * MS, &r)), Decision::ToPosition);
        assert_eq!(s.counts().events_of(Cause::RefusedCommand), 1);
        for t in 2..40 {
            on(&mut s, &torque(t, &[1.0; 5]), t * 10 * MS);
            assert_eq!(s.decide(&input(t * 10 * MS, &r)), Decision::StayPosition);
        }
    }

    #[test]
    fn a_command_stamped_long_before_its_arrival_is_old_not_fresh() {
        // In torque mode: stamped 60 ms before it arrives (controller-rt stopped between
        // stamping and publishing): the stale rule fires in the cycle it arrives.
        let mut s = armed();
        let r = reading();
        assert_eq!(cycle(&mut s, 40, None, &r), Decision::Torque);
        let mut c = torque(1, &[1.0; 6]);
        c.stamp_ns = MS;
        on(&mut s, &c, 61 * MS);
        assert_eq!(s.decide(&input(61 * MS, &r)), Decision::ToPosition);
        assert_eq!(s.counts().events_of(Cause::StaleCommand), 1);
        // In position mode: it does not enter torque mode.
        let mut s = safety();
        let mut c = torque(1, &[1.0; 6]);
        c.stamp_ns = 10 * MS;
        on(&mut s, &c, 100 * MS);
        assert_eq!(s.decide(&input(100 * MS, &r)), Decision::StayPosition);
        // A stamp from the future counts from the arrival.
        let mut c = torque(2, &[1.0; 6]);
        c.stamp_ns = 900 * MS;
        on(&mut s, &c, 110 * MS);
        assert_eq!(s.decide(&input(110 * MS, &r)), Decision::EnterTorque);
        assert_eq!(cycle(&mut s, 160, None, &r), Decision::Torque);
        assert_eq!(cycle(&mut s, 161, None, &r), Decision::ToPosition);
    }

    /// Enters torque mode from `t` ms on, then a NaN command: one non-latching event; returns
    /// the time after it and the decision of the event's cycle.
    fn one_fault(s: &mut Safety, mut t: u64, r: &ArmReading) -> (u64, Decision) {
        let mut n = 0;
        while cycle(s, t, Some(&[1.0; 6]), r) != Decision::EnterTorque {
            t += 10;
            n += 1;
            if n > 100 {
                return (t, Decision::StayPosition);
            }
        }
        t += 10;
        (t + 10, cycle(s, t, Some(&[f64::NAN; 6]), r))
    }

    #[test]
    fn repeated_faults_within_the_window_latch_position_mode() {
        let mut s = safety();
        let r = reading();
        let mut t = 0;
        for k in 0..REPEAT_LIMIT {
            let (t2, d) = one_fault(&mut s, t, &r);
            assert_eq!(d, Decision::ToPosition, "fault {k}");
            t = t2;
        }
        assert_eq!(s.latched(), Some(Cause::RepeatedFaults));
        assert_eq!(s.counts().events_of(Cause::RepeatedFaults), 1);
        assert_eq!(s.counts().events_of(Cause::NonFiniteCommand), 5);
        let causes: Vec<Cause> = s.repeated_causes().map(|(_, c)| c).collect();
        assert_eq!(causes, vec![Cause::NonFiniteCommand; REPEAT_LIMIT]);
        for k in 0..200 {
            assert_eq!(
                cycle(&mut s, t + 10 * k, Some(&[1.0; 6]), &r),
                Decision::StayPosition
            );
        }
        // The same faults spread over more than the window re-arm every time.
        let mut s = safety();
        let mut t = 0;
        for k in 0..3 * REPEAT_LIMIT {
            let (t2, d) = one_fault(&mut s, t, &r);
            assert_eq!(d, Decision::ToPosition, "fault {k}");
            t = t2 + 2_600;
        }
        assert_eq!(s.latched(), None);
        assert_eq!(s.counts().events_of(Cause::RepeatedFaults), 0);
    }

    #[test]
    fn a_noted_switch_marks_the_events_of_its_cycle_only() {
        let mut s = armed();
        let r = reading();
        assert_eq!(cycle(&mut s, 50, None, &r), Decision::Torque);
        assert_eq!(cycle(&mut s, 61, None, &r), Decision::ToPosition);
        s.note_position_switch(123);
        let e = *s.counts().recorded_events().next().unwrap();
        assert_eq!(
            (e.cycle, e.cause_ns, e.switch_cycle, e.switch_ns),
            (2, 61 * MS, Some(2), Some(123))
        );
        assert_eq!(s.take_event(), Some(e), "the log's copy too");
        // An event seen in position mode (no switch made) keeps none, even after a later one.
        let d = s.decide(&CycleInput {
            flags: ExternalFlags {
                user_stop: true,
                ..ExternalFlags::default()
            },
            ..input(70 * MS, &r)
        });
        assert_eq!(d, Decision::StayPosition);
        assert_eq!(cycle(&mut s, 80, None, &r), Decision::StayPosition);
        s.note_position_switch(456);
        let e = s.take_event().unwrap();
        assert_eq!(
            (e.cause, e.switch_cycle, e.switch_ns),
            (Cause::UserStop, None, None)
        );
    }

    #[test]
    fn after_a_controller_fault_torque_mode_comes_back_only_after_a_run_of_valid_cycles() {
        let mut s = armed();
        let r = reading();
        assert_eq!(
            cycle(&mut s, 10, Some(&[50.0; 6]), &r),
            Decision::ToPosition
        );
        // Nine valid cycles, one refused (starts again), then ten valid ones.
        for t in 2..11 {
            assert_eq!(
                cycle(&mut s, t * 10, Some(&[1.0; 6]), &r),
                Decision::StayPosition
            );
        }
        assert_eq!(
            cycle(&mut s, 110, Some(&[1.0; 5]), &r),
            Decision::StayPosition
        );
        for t in 12..21 {
            assert_eq!(
                cycle(&mut s, t * 10, Some(&[1.0; 6]), &r),
                Decision::StayPosition,
                "{t}"
            );
        }
        // A cycle without a command breaks the run too.
        assert_eq!(cycle(&mut s, 210, None, &r), Decision::StayPosition);
        for t in 22..31 {
            assert_eq!(
                cycle(&mut s, t * 10, Some(&[1.0; 6]), &r),
                Decision::StayPosition,
                "{t}"
            );
        }
        assert_eq!(
            cycle(&mut s, 310, Some(&[2.0; 6]), &r),
            Decision::EnterTorque
        );
        assert_eq!(s.torques(), &[2.0; 6]);
        assert_eq!(s.counts().events_total(), 1);
    }

    #[test]
    fn after_a_limit_event_torque_mode_comes_back_once_the_reading_is_inside() {
        let mut s = armed();
        let mut r = reading();
        r.qd[0] = 3.0;
        assert_eq!(cycle(&mut s, 10, Some(&[1.0; 6]), &r), Decision::ToPosition);
        for t in 2..40 {
            assert_eq!(
                cycle(&mut s, t * 10, Some(&[1.0; 6]), &r),
                Decision::StayPosition
            );
        }
        assert_eq!(
            s.counts().events_of(Cause::Velocity),
            1,
            "one event, not one per cycle"
        );
        r.qd[0] = 0.0;
        let mut n = 0;
        while cycle(&mut s, 400 + n * 10, Some(&[1.0; 6]), &r) != Decision::EnterTorque {
            n += 1;
            assert!(n < 100);
        }
        assert_eq!(n + 1, u64::from(REARM_CYCLES));
    }

    #[test]
    fn the_event_log_is_bounded_and_the_summary_keeps_the_first_events() {
        let mut s = safety();
        let r = reading();
        let mut t = 0;
        for _ in 0..100 {
            // Enter (ten valid cycles after the first event), then a refused command.
            while cycle(&mut s, t, Some(&[1.0; 6]), &r) != Decision::EnterTorque {
                t += 10;
            }
            t += 10;
            assert_eq!(
                cycle(&mut s, t, Some(&[f64::NAN; 6]), &r),
                Decision::ToPosition
            );
            // Spread out: no more than four events in the re-arming window.
            t += 2_600;
        }
        let c = s.counts();
        assert_eq!(c.events_of(Cause::NonFiniteCommand), 100);
        assert_eq!(c.recorded_events().count(), EVENTS_KEPT);
        assert_eq!(c.events_not_logged, 100 - LOG_QUEUE as u64);
        let mut logged = 0;
        while s.take_event().is_some() {
            logged += 1;
        }
        assert_eq!(logged, LOG_QUEUE);
        assert!(s.take_event().is_none());
    }

    #[test]
    fn bad_limits_are_refused_naming_the_field() {
        let mut cfg = limits_cfg();
        cfg.torque_max.pop();
        let e = SafetyLimits::new(&cfg, chain()).unwrap_err();
        assert_eq!(
            e.to_string(),
            "limits.torque_max: 5 values for a model of 6 joints"
        );
        let mut cfg = limits_cfg();
        cfg.velocity_max[2] = f64::NAN;
        assert!(
            SafetyLimits::new(&cfg, chain())
                .unwrap_err()
                .to_string()
                .contains("velocity_max")
        );
        let mut cfg = limits_cfg();
        cfg.stale_command_ms = 0.0;
        assert!(
            SafetyLimits::new(&cfg, chain())
                .unwrap_err()
                .to_string()
                .contains("stale_command_ms")
        );
        let mut cfg = limits_cfg();
        cfg.workspace_max[1] = -3.0;
        assert!(
            SafetyLimits::new(&cfg, chain())
                .unwrap_err()
                .to_string()
                .contains("workspace")
        );
    }
}
