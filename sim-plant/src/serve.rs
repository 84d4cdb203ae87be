//! `sim-plant serve`: a [`PlantRunner`] on the iceoryx2 actuator link, with a command watchdog and
//! the simulation-only admin service (reset, fault injection).
//!
//! Two layers, as everywhere in the project: [`ServeCore`] knows no IPC and no clock (every call
//! takes `now_ns`), so its rules are unit-tested; [`serve`] is the thin loop that drains the
//! `command` and `admin` subscribers, calls the core once per link period on a fixed monotonic
//! schedule, and publishes what it returns.
//!
//! # Rules
//! - **Schedule.** One state per link period, on the grid `start + k · period / time_scale` of
//!   `CLOCK_MONOTONIC` (sleep until 200 µs before the deadline, then spin). A period that starts
//!   more than a tenth of a period after its deadline is *late* (counted); deadlines missed
//!   altogether are *skipped* (counted), not caught up in a burst: the simulation advances one
//!   link period per state, so simulated time is `states × period` whatever the wall clock did.
//! - **Commands.** Every received command is checked, in arrival order; the last one accepted is
//!   held (zero-order hold) over the physics steps of the period. Refused: a `token` other than
//!   the run's trust token ([`ServeSettings::token`], controller-rt's `run.token`: any other
//!   local process could otherwise drive the plant past controller-rt's limits; a `Hold` with
//!   another token is refused too, it is not fresh for the watchdog; the first such command is
//!   logged with its token and seq, later ones only counted), `n_joints` other than
//!   the plant's, a mode that is not the plant's (`Torque` drives the torque modes, `Velocity` the
//!   motor-speed and velocity-set modes), an unknown mode, a non-finite entry; the previous
//!   command stays in force. Torque entries beyond the effort limits are clamped. Both are
//!   counted and flag `COMMAND_REJECTED` on the next state. `Hold` (whatever its `n_joints` and
//!   `u`) engages the safe hold. Command sequence gaps are counted (`commands_lost`).
//! - **Watchdog.** A *fresh* command is an accepted, clamped or `Hold` command (a refused one does
//!   not count). Its time is its `stamp_ns` when that lies between the previous period start and
//!   its arrival (`CLOCK_MONOTONIC` is shared by the processes), else its arrival (a stamp from
//!   elsewhere is not trusted). When no fresh command is newer than `watchdog_ms` of wall time,
//!   the plant goes to its safe hold at the pose where the watchdog fired
//!   ([`PlantRunner::engage_hold`]), flag `HOLD`; the time from the last fresh command to the trip
//!   is recorded. A timeout while the plant already holds (after a `Hold` command, say, the
//!   controller's last word on exit) changes nothing and is not counted as a trip. The check runs once per period, so it fires within one period of the timeout
//!   (plus whatever the OS stalls the plant).
//! - **Hold and release.** The plant holds from start-up until the first fresh command, after a
//!   watchdog trip, after a `Hold` command and after an admin reset; the first fresh non-`Hold`
//!   command releases the hold and is applied from that period on.
//! - **Admin** ([`shared_types::AdminMsg`]): requests are applied at the start of a period, after
//!   the commands and the watchdog (so a reset's hold shows in that period's state), and acked with the sequence number of the first state they affect. Faults set
//!   `FAULT_INJECTED` on every state they touch; the simulation itself is never corrupted (only
//!   what is reported, or when it is published).
//! - **Disturbances** (simulation only, issue 19): the physics itself is disturbed, nothing is
//!   flagged in the states, and neither counts as an injected fault.
//!   - [`AdminOp::Impulse`] arms an impulse; the plant reads the controller's step messages
//!     (`<prefix>/controller/step`, [`StepMsg`]) at the start of every period, after the admin
//!     requests. When a message reports policy step `count` (exactly) of an episode the armed
//!     impulse has not started in (any episode id; the token is not checked), `q[..n]` is added
//!     to the joint torques from the physics of *that* period on, for `value` s rounded to
//!     whole physics steps (1 ms; it may run on into later periods), unclamped and not
//!     compensated. `joint` episodes (0: every one), then disarmed. In lockstep, where the
//!     controller publishes step k (built from state j) before it answers tick j, the impulse
//!     acts from the start of period j, at the simulated time of the message's `stamp_ns`, and
//!     state j + 1 is the first it changes (`impulse_state_seq` in the summary): the period the
//!     command of step k first acts in with `--command-delay 0`, one period before it with the
//!     default 1. In real time the message is read at the first period start after it arrives. A new impulse
//!     replaces one in progress; `ClearFaults` disarms and ends it, `Reset` too.
//!   - [`AdminOp::Payload`] lumps a point mass into the end effector's body
//!     ([`crate::plant::Plant::set_payload`]) from this period's physics on; `Reset` and
//!     `ClearFaults` keep it, 0 kg removes it.
//!   - Both are refused (`BadValue`) by the Box2D worlds' published modes (motor speeds,
//!     velocities: no joint torque to add to).

use std::collections::VecDeque;
use std::time::Duration;

use shared_types::link::Topic;
use shared_types::link::{Link, monotonic_ns, shutdown_requested};
use shared_types::rt_setup::{self, RtRequest};
use shared_types::{
    AdminMsg, AdminOp, AdminStatus, Command, CommandMode, MAX_JOINTS, PlantState, RobotDescription,
    StateFlags, StepMsg,
};

use crate::disturb::Disturbances;
use crate::error::SimError;
use crate::plant::{ActuatorMode, Plant};
use crate::runner::{CommandOutcome, PlantRunner};

/// Settings of the link loop (the plant itself is configured by [`crate::PlantConfig`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ServeSettings {
    /// Namespace of the iceoryx2 services (`<prefix>/state`, `<prefix>/command`, `<prefix>/admin`).
    pub prefix: String,
    /// The run's trust token (controller-rt's `run.token`): a command carrying another one is
    /// refused.
    pub token: u64,
    /// Command watchdog timeout \[ms\] of wall time (the Jaco 2's torque-mode inactivity: 250 ms).
    pub watchdog_ms: f64,
    /// Simulated seconds per wall second: the link period in wall time is `period / time_scale`
    /// (1: real time).
    pub time_scale: f64,
    /// Wall time to run \[s\] (`None`: until SIGINT/SIGTERM).
    pub duration_s: Option<f64>,
    /// Run the loop under `SCHED_FIFO` at this priority (1–99) with its memory locked
    /// (`mlockall`); `None`: the default scheduler.
    pub rt_priority: Option<i32>,
    /// Wall clock (real time at `time_scale`) or simulated time (lockstep, [`serve_lockstep`]).
    pub clock: ClockMode,
    /// Lockstep: the tick rate \[Hz\] (the executor's rate; `None`: the plant's own rate). The
    /// plant's period must be a whole number of ticks.
    pub tick_hz: Option<f64>,
    /// Plant periods between the period a command arrives in and the first period the plant
    /// applies it over: 0 applies a command over the period after the state it answers; 1 is
    /// the real arm's one-cycle delay (its 100 Hz loop measures and actuates at the same
    /// instants, so a command computed from one reading acts from the next cycle on).
    pub command_delay_periods: u32,
    /// Lockstep: wall time after which a silent participant counts as gone \[s\].
    pub lockstep_timeout_s: f64,
}

/// Which clock `serve` follows: the wall (times `time_scale`, one state per period of
/// `CLOCK_MONOTONIC`) or the lockstep's (as fast as the participants answer).
pub use shared_types::link::lockstep::ClockMode;

impl Default for ServeSettings {
    fn default() -> Self {
        Self {
            prefix: shared_types::link::DEFAULT_PREFIX.into(),
            token: 0,
            watchdog_ms: 250.0,
            time_scale: 1.0,
            duration_s: None,
            rt_priority: None,
            clock: ClockMode::Wall,
            tick_hz: None,
            command_delay_periods: 0,
            lockstep_timeout_s: 10.0,
        }
    }
}

/// The largest command delay \[plant periods\].
pub const MAX_COMMAND_DELAY: u32 = 100;

impl ServeSettings {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad =
            |field: &'static str, message: String| SimError::InvalidSettings { field, message };
        if !(self.watchdog_ms.is_finite() && self.watchdog_ms > 0.0 && self.watchdog_ms <= 60_000.0)
        {
            return Err(bad(
                "watchdog_ms",
                format!("{} (expected 0 < ms <= 60000)", self.watchdog_ms),
            ));
        }
        if !(self.time_scale.is_finite() && self.time_scale > 0.0 && self.time_scale <= 1000.0) {
            return Err(bad(
                "time_scale",
                format!("{} (expected 0 < S <= 1000)", self.time_scale),
            ));
        }
        if let Some(d) = self.duration_s
            && !(d.is_finite() && d >= 0.0)
        {
            return Err(bad("duration", format!("{d} (expected seconds >= 0)")));
        }
        if let Some(p) = self.rt_priority
            && !(1..=99).contains(&p)
        {
            return Err(bad("rt_priority", format!("{p} (expected 1..=99)")));
        }
        if self.command_delay_periods > MAX_COMMAND_DELAY {
            return Err(bad(
                "command_delay",
                format!(
                    "{} (expected 0 to {MAX_COMMAND_DELAY} periods)",
                    self.command_delay_periods
                ),
            ));
        }
        if let Some(h) = self.tick_hz
            && !(h.is_finite() && h > 0.0 && h <= 100_000.0)
        {
            return Err(bad("tick_hz", format!("{h} (expected 0 < Hz <= 100000)")));
        }
        // At least 1 s: a controller waiting for the learner says it is alive every 0.5 s.
        if !(self.lockstep_timeout_s.is_finite()
            && self.lockstep_timeout_s >= 1.0
            && self.lockstep_timeout_s <= 3600.0)
        {
            return Err(bad(
                "lockstep_timeout",
                format!("{} (expected 1 <= s <= 3600)", self.lockstep_timeout_s),
            ));
        }
        if self.clock == ClockMode::Sim && self.time_scale != 1.0 {
            return Err(bad(
                "time_scale",
                format!(
                    "{} with the simulated clock (the time scale applies to the wall clock only)",
                    self.time_scale
                ),
            ));
        }
        if self.clock == ClockMode::Wall && self.tick_hz.is_some() {
            return Err(bad(
                "tick_hz",
                "the tick rate applies to the simulated clock only (--clock sim)".into(),
            ));
        }
        shared_types::link::validate_prefix(&self.prefix).map_err(|e| bad("prefix", e.reason))
    }
}

/// Counters of a serve run; [`ServeReport::to_json`] is the one-line summary printed on exit.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ServeReport {
    /// Link periods run.
    pub periods: u64,
    /// States published.
    pub states_published: u64,
    /// States not published on purpose ([`AdminOp::DropStates`]).
    pub states_dropped: u64,
    /// States published late on purpose ([`AdminOp::DelayStates`]).
    pub states_delayed: u64,
    /// Repeated states published ([`AdminOp::RepeatState`]).
    pub states_repeated: u64,
    /// Delayed states still queued at exit (not published).
    pub states_unsent_at_exit: u64,
    /// Commands received.
    pub commands_received: u64,
    /// Commands taken into force (including clamped ones; excluding `Hold`).
    pub commands_applied: u64,
    /// Commands with entries clamped to the effort limits.
    pub commands_clamped: u64,
    /// Commands refused (sum of the four below).
    pub commands_rejected: u64,
    /// Refused: the command's `token` is not the run's trust token (a `Hold` included).
    pub rejected_untrusted: u64,
    /// Refused: a NaN or infinite entry.
    pub rejected_non_finite: u64,
    /// Refused: `n_joints` differs from the plant's.
    pub rejected_n_joints: u64,
    /// Refused: the mode is unknown or not the plant's actuator mode.
    pub rejected_mode: u64,
    /// `Hold` commands received.
    pub hold_commands: u64,
    /// Command sequence numbers skipped (gaps between consecutive commands).
    pub commands_lost: u64,
    /// Commands whose `seq` did not increase (a restarted controller starts again from 0).
    pub commands_seq_restarts: u64,
    /// Watchdog trips.
    pub watchdog_trips: u64,
    /// Per trip (first 64): wall time from the last fresh command (see the watchdog rule) to the
    /// trip \[ms\].
    pub watchdog_trip_ms: Vec<f64>,
    /// Per trip (first 64): from the last fresh command's `stamp_ns` to the trip \[ms\].
    pub watchdog_trip_since_stamp_ms: Vec<f64>,
    /// Holds released by a fresh command.
    pub hold_releases: u64,
    /// Periods started more than a tenth of a period after their deadline.
    pub late_periods: u64,
    /// Deadlines missed altogether (not caught up).
    pub skipped_periods: u64,
    /// Largest lateness of a period start \[ms\].
    pub max_late_ms: f64,
    /// Largest work time of a period (receive, simulate, publish) \[ms\].
    pub max_work_ms: f64,
    /// Mean work time of a period \[ms\].
    pub mean_work_ms: f64,
    /// Largest time of one stale-resource cleanup (once a second) \[ms\].
    pub max_cleanup_ms: f64,
    /// Admin requests applied.
    pub admin_applied: u64,
    /// Admin requests refused.
    pub admin_refused: u64,
    /// Faults injected: admin fault requests applied (every op but `Reset` and `ClearFaults`).
    pub faults_injected: u64,
    /// Per injected fault (first 64): wall time from the period the fault took effect to the
    /// first `Hold` command after it \[ms\] (the command's `stamp_ns` when trusted, see the
    /// watchdog rule). Faults the controller did not answer with a `Hold` have no entry.
    pub fault_to_hold_ms: Vec<f64>,
    /// Largest |u| entry of a command taken into force, before clamping \[N·m, rad/s or m/s\].
    pub max_abs_command: f64,
    /// Commands taken into force (not `Hold`) whose `state_seq` names a state this plant
    /// corrupted on purpose (NaN, beyond a limit, velocity spike): a controller acted on bad
    /// sensor data.
    pub commands_from_faulted_states: u64,
    /// Wall time of the run \[s\].
    pub wall_s: f64,
    /// Simulated time \[s\].
    pub sim_s: f64,
    /// Lockstep: ticks run.
    pub lockstep_ticks: u64,
    /// Lockstep: mean wall time from a tick to the last answer \[µs\].
    pub lockstep_mean_wait_us: f64,
    /// Lockstep: longest such wait \[ms\] (the learner's computing between episodes included).
    pub lockstep_max_wait_ms: f64,
    /// Lockstep: ticks answered while the plant was still polling (no event wake-up needed).
    pub lockstep_answered_in_spin: u64,
    /// Lockstep: "waiting for the learner" keepalives received.
    pub lockstep_keepalives: u64,
    /// Commands dropped because the delay line was full.
    pub commands_dropped_delay: u64,
    /// Step messages read (`<prefix>/controller/step`).
    pub steps_received: u64,
    /// Impulses armed ([`AdminOp::Impulse`] requests applied).
    pub impulses_armed: u64,
    /// Impulses started (a step message matched an armed impulse).
    pub impulses_applied: u64,
    /// Per impulse started (first 64): the `seq` of the first state whose period ran under it.
    pub impulse_state_seq: Vec<u64>,
    /// Per impulse started (first 64): simulated time at its start \[s\].
    pub impulse_sim_s: Vec<f64>,
    /// Physics steps run under an impulse.
    pub impulse_physics_steps: u64,
    /// Payload requests applied ([`AdminOp::Payload`]).
    pub payload_changes: u64,
    /// The payload in force at exit \[kg\].
    pub payload_kg: f64,
    /// Its offset in the end-effector frame \[m\].
    pub payload_offset_m: [f64; 3],
}

impl ServeReport {
    /// The summary as one line of JSON (plus plant name, mode, rate, time scale and watchdog).
    pub fn to_json(
        &self,
        plant: &str,
        mode: &str,
        rate_hz: f64,
        settings: &ServeSettings,
    ) -> String {
        let mut v = serde_json::json!({
            "plant": plant,
            "mode": mode,
            "rate_hz": rate_hz,
            "time_scale": settings.time_scale,
            "watchdog_ms": settings.watchdog_ms,
            "periods": self.periods,
            "states_published": self.states_published,
            "states_dropped": self.states_dropped,
            "states_delayed": self.states_delayed,
            "states_repeated": self.states_repeated,
            "states_unsent_at_exit": self.states_unsent_at_exit,
            "commands_received": self.commands_received,
            "commands_applied": self.commands_applied,
            "commands_clamped": self.commands_clamped,
            "commands_rejected": self.commands_rejected,
            "rejected_untrusted": self.rejected_untrusted,
            "rejected_non_finite": self.rejected_non_finite,
            "rejected_n_joints": self.rejected_n_joints,
            "rejected_mode": self.rejected_mode,
            "hold_commands": self.hold_commands,
            "commands_lost": self.commands_lost,
            "commands_seq_restarts": self.commands_seq_restarts,
            "watchdog_trips": self.watchdog_trips,
            "watchdog_trip_ms": self.watchdog_trip_ms,
            "watchdog_trip_since_stamp_ms": self.watchdog_trip_since_stamp_ms,
            "hold_releases": self.hold_releases,
            "late_periods": self.late_periods,
            "skipped_periods": self.skipped_periods,
            "max_late_ms": self.max_late_ms,
            "max_work_ms": self.max_work_ms,
            "mean_work_ms": self.mean_work_ms,
            "max_cleanup_ms": self.max_cleanup_ms,
            "admin_applied": self.admin_applied,
            "admin_refused": self.admin_refused,
            "faults_injected": self.faults_injected,
            "fault_to_hold_ms": self.fault_to_hold_ms,
            "max_abs_command": self.max_abs_command,
            "commands_from_faulted_states": self.commands_from_faulted_states,
            "wall_s": self.wall_s,
            "sim_s": self.sim_s,
        });
        let more = serde_json::json!({
            "clock": settings.clock.as_str(),
            "command_delay_periods": settings.command_delay_periods,
            "lockstep_ticks": self.lockstep_ticks,
            "lockstep_mean_wait_us": self.lockstep_mean_wait_us,
            "lockstep_max_wait_ms": self.lockstep_max_wait_ms,
            "lockstep_answered_in_spin": self.lockstep_answered_in_spin,
            "lockstep_keepalives": self.lockstep_keepalives,
            "commands_dropped_delay": self.commands_dropped_delay,
            "steps_received": self.steps_received,
            "impulses_armed": self.impulses_armed,
            "impulses_applied": self.impulses_applied,
            "impulse_state_seq": self.impulse_state_seq,
            "impulse_sim_s": self.impulse_sim_s,
            "impulse_physics_steps": self.impulse_physics_steps,
            "payload_changes": self.payload_changes,
            "payload_kg": self.payload_kg,
            "payload_offset_m": self.payload_offset_m,
        });
        if let (Some(o), serde_json::Value::Object(m)) = (v.as_object_mut(), more) {
            o.extend(m);
        }
        v.to_string()
    }
}

/// Delayed states waiting for their time; bounded so a long delay cannot grow without limit.
const DELAY_QUEUE: usize = 4096;
/// Trips whose latency is kept for the report.
const TRIPS_KEPT: usize = 64;
/// Sequence numbers of corrupted states remembered to check the commands computed from them.
const CORRUPTED_KEPT: usize = 64;

/// Faults in force, each with the number of states it still lasts.
#[derive(Debug, Clone, Copy, Default)]
struct Faults {
    drop: u32,
    flag_next: bool,
    delay: u32,
    delay_ns: u64,
    nan: u32,
    nan_joint: usize,
    freeze: u32,
    frozen_q: [f64; MAX_JOINTS],
    frozen_qd: [f64; MAX_JOINTS],
    repeat: u32,
    beyond: u32,
    beyond_joint: usize,
    beyond_q: f64,
    spike: u32,
    spike_joint: usize,
    spike_qd: f64,
}

pub use crate::disturb::{MAX_IMPULSE_TORQUE, MAX_PAYLOAD_KG, MAX_PAYLOAD_OFFSET_M};

/// The link-less rules of `serve`: command checks, watchdog, hold and release, admin faults, the
/// state sequence. Every method takes the monotonic time `now_ns` from the caller.
#[derive(Debug)]
pub struct ServeCore {
    runner: PlantRunner,
    n: usize,
    command_mode: CommandMode,
    base_flags: u32,
    watchdog_ns: u64,
    token: u64,
    seq: u64,
    last_state: PlantState,
    have_state: bool,
    last_fresh_ns: Option<u64>,
    last_fresh_stamp_ns: u64,
    prev_period_ns: u64,
    tripped: bool,
    last_cmd_seq: Option<u64>,
    reject_flag: bool,
    faults: Faults,
    /// When the newest fault not yet answered by a `Hold` command took effect.
    fault_since_ns: Option<u64>,
    /// Ring of the last corrupted states' `seq` (`u64::MAX`: empty).
    corrupted: [u64; CORRUPTED_KEPT],
    corrupted_next: usize,
    delayed: VecDeque<(u64, PlantState)>,
    disturb: Disturbances,
    report: ServeReport,
}

impl ServeCore {
    /// Wraps `runner` (built from a [`crate::PlantConfig`]); the plant holds at its initial pose
    /// until the first fresh command carrying `token` (the run's trust token).
    pub fn new(mut runner: PlantRunner, watchdog_ms: f64, token: u64) -> Result<Self, SimError> {
        let n = runner.simulator().plant().nq();
        if n > MAX_JOINTS {
            return Err(SimError::InvalidSettings {
                field: "plant",
                message: format!("{n} joints (the link carries at most {MAX_JOINTS})"),
            });
        }
        let mode = runner.simulator().plant().mode();
        let command_mode = match mode {
            ActuatorMode::Torque | ActuatorMode::GravityCompensatedTorque => CommandMode::Torque,
            ActuatorMode::MotorSpeed | ActuatorMode::VelocitySet => CommandMode::Velocity,
        };
        let mut base_flags = StateFlags::SIMULATED;
        if mode == ActuatorMode::GravityCompensatedTorque {
            base_flags |= StateFlags::GRAVITY_COMPENSATED;
        }
        runner.engage_hold()?;
        Ok(Self {
            runner,
            n,
            command_mode,
            base_flags,
            watchdog_ns: (watchdog_ms * 1e6) as u64,
            token,
            seq: 0,
            last_state: PlantState::ZERO,
            have_state: false,
            last_fresh_ns: None,
            last_fresh_stamp_ns: 0,
            prev_period_ns: 0,
            tripped: false,
            last_cmd_seq: None,
            reject_flag: false,
            faults: Faults::default(),
            fault_since_ns: None,
            corrupted: [u64::MAX; CORRUPTED_KEPT],
            corrupted_next: 0,
            delayed: VecDeque::with_capacity(DELAY_QUEUE),
            disturb: Disturbances::new(),
            report: ServeReport {
                impulse_state_seq: Vec::with_capacity(TRIPS_KEPT),
                impulse_sim_s: Vec::with_capacity(TRIPS_KEPT),
                watchdog_trip_ms: Vec::with_capacity(TRIPS_KEPT),
                fault_to_hold_ms: Vec::with_capacity(TRIPS_KEPT),
                watchdog_trip_since_stamp_ms: Vec::with_capacity(TRIPS_KEPT),
                ..ServeReport::default()
            },
        })
    }

    /// The runner (plant, simulator, hold state).
    pub fn runner(&self) -> &PlantRunner {
        &self.runner
    }

    /// The counters so far.
    pub fn report(&self) -> &ServeReport {
        &self.report
    }

    /// Mutable counters (the link loop adds its timing figures).
    pub fn report_mut(&mut self) -> &mut ServeReport {
        &mut self.report
    }

    /// The `seq` the next new state will carry.
    pub fn next_seq(&self) -> u64 {
        self.seq
    }

    /// Refuses `c` (counted as received and refused, flagged on the next state, the first one
    /// logged) when it does not carry the run's trust token; returns whether it did. The link
    /// loop calls it as a command arrives, so that no untrusted command takes a place in the
    /// command delay line; [`Self::on_command`] calls it too.
    pub fn refuse_untrusted(&mut self, c: &Command) -> bool {
        if c.token == self.token {
            return false;
        }
        // Before anything else: an untrusted command changes no state (not the sequence
        // accounting, not the watchdog, not the hold), it only flags the next state.
        let r = &mut self.report;
        r.commands_received += 1;
        r.commands_rejected += 1;
        r.rejected_untrusted += 1;
        if r.rejected_untrusted == 1 {
            tracing::warn!(
                token = c.token,
                seq = c.seq,
                mode = c.mode,
                "refused a command without this run's trust token (token {}, seq {}): another process publishes on the command topic; later ones are only counted (rejected_untrusted)",
                c.token,
                c.seq
            );
        }
        self.reject_flag = true;
        true
    }

    /// Checks and applies one received command (arrival order).
    pub fn on_command(&mut self, c: &Command, now_ns: u64) {
        if self.refuse_untrusted(c) {
            return;
        }
        let r = &mut self.report;
        r.commands_received += 1;
        match self.last_cmd_seq {
            Some(last) if c.seq > last => r.commands_lost += c.seq - last - 1,
            Some(_) => r.commands_seq_restarts += 1,
            None => {}
        }
        self.last_cmd_seq = Some(c.seq);
        let mode = CommandMode::from_u32(c.mode);
        if mode == Some(CommandMode::Hold) {
            r.hold_commands += 1;
            if let Some(t0) = self.fault_since_ns.take()
                && r.fault_to_hold_ms.len() < TRIPS_KEPT
            {
                let t = if (t0..=now_ns).contains(&c.stamp_ns) {
                    c.stamp_ns
                } else {
                    now_ns
                };
                r.fault_to_hold_ms.push(t.saturating_sub(t0) as f64 * 1e-6);
            }
            self.fresh(c, now_ns);
            // engage_hold only fails on a non-positive-definite mass matrix, which the plant
            // would have hit while stepping already; the plant then keeps its command.
            let _ = self.runner.engage_hold();
            return;
        }
        if mode != Some(self.command_mode) {
            r.commands_rejected += 1;
            r.rejected_mode += 1;
            self.reject_flag = true;
            return;
        }
        if c.n_joints as usize != self.n {
            r.commands_rejected += 1;
            r.rejected_n_joints += 1;
            self.reject_flag = true;
            return;
        }
        let n = self.n;
        match self.runner.apply_command(&c.u[..n]) {
            CommandOutcome::Rejected => {
                r.commands_rejected += 1;
                r.rejected_non_finite += 1;
                self.reject_flag = true;
            }
            outcome => {
                r.commands_applied += 1;
                let peak = c.u[..n].iter().fold(0.0_f64, |m, u| m.max(u.abs()));
                r.max_abs_command = r.max_abs_command.max(peak);
                if self.corrupted.contains(&c.state_seq) {
                    r.commands_from_faulted_states += 1;
                }
                if outcome == CommandOutcome::Clamped {
                    r.commands_clamped += 1;
                    self.reject_flag = true;
                }
                self.fresh(c, now_ns);
                if self.runner.holding() {
                    self.runner.release_hold();
                    self.report.hold_releases += 1;
                }
            }
        }
    }

    fn fresh(&mut self, c: &Command, now_ns: u64) {
        let t = if (self.prev_period_ns..=now_ns).contains(&c.stamp_ns) {
            c.stamp_ns
        } else {
            now_ns
        };
        self.last_fresh_ns = Some(self.last_fresh_ns.map_or(t, |f| f.max(t)));
        self.last_fresh_stamp_ns = c.stamp_ns;
        self.tripped = false;
    }

    /// Runs the watchdog, once per period after the commands: returns whether it fired now.
    pub fn check_watchdog(&mut self, now_ns: u64) -> bool {
        self.prev_period_ns = now_ns;
        let Some(rx) = self.last_fresh_ns else {
            return false; // holding since start-up anyway
        };
        if self.tripped || now_ns.saturating_sub(rx) <= self.watchdog_ns {
            return false;
        }
        self.tripped = true;
        if self.runner.holding() {
            // Already in the safe hold (a `Hold` command, a reset): nothing changes, no trip.
            return false;
        }
        let _ = self.runner.engage_hold();
        let r = &mut self.report;
        r.watchdog_trips += 1;
        if r.watchdog_trip_ms.len() < TRIPS_KEPT {
            r.watchdog_trip_ms
                .push(now_ns.saturating_sub(rx) as f64 * 1e-6);
            let since = if self.last_fresh_stamp_ns <= now_ns {
                now_ns.saturating_sub(self.last_fresh_stamp_ns) as f64 * 1e-6
            } else {
                f64::NAN
            };
            r.watchdog_trip_since_stamp_ms.push(since);
        }
        true
    }

    /// Applies an admin request; returns the ack to publish (`None` for messages that are acks).
    pub fn on_admin(&mut self, m: &AdminMsg) -> Option<AdminMsg> {
        if !m.is_request() {
            return None;
        }
        let status = self.apply_admin(m);
        if status == AdminStatus::Applied {
            self.report.admin_applied += 1;
            match AdminOp::from_u32(m.op) {
                Some(AdminOp::Reset | AdminOp::ClearFaults) => {}
                // Disturbances of the physics, not faults for the controller to answer.
                Some(AdminOp::Impulse) => self.report.impulses_armed += 1,
                Some(AdminOp::Payload) => self.report.payload_changes += 1,
                _ => {
                    self.report.faults_injected += 1;
                    self.fault_since_ns = Some(self.prev_period_ns);
                }
            }
        } else {
            self.report.admin_refused += 1;
        }
        let mut ack = *m;
        ack.status = status as u32;
        ack.state_seq = self.seq;
        Some(ack)
    }

    fn apply_admin(&mut self, m: &AdminMsg) -> AdminStatus {
        let Some(op) = AdminOp::from_u32(m.op) else {
            return AdminStatus::UnknownOp;
        };
        let n = self.n;
        let joint = m.joint as usize;
        let needs_joint = matches!(
            op,
            AdminOp::NanJoint | AdminOp::BeyondLimit | AdminOp::VelocitySpike
        );
        if needs_joint && joint >= n {
            return AdminStatus::BadJoint;
        }
        let needs_count = !matches!(
            op,
            AdminOp::Reset | AdminOp::ClearFaults | AdminOp::Payload | AdminOp::Impulse
        );
        if needs_count && m.count == 0 {
            return AdminStatus::BadValue;
        }
        if !m.value.is_finite() {
            return AdminStatus::BadValue;
        }
        let f = &mut self.faults;
        match op {
            AdminOp::Impulse => {
                return self
                    .disturb
                    .apply(m, &mut self.runner)
                    .unwrap_or(AdminStatus::UnknownOp);
            }
            AdminOp::Payload => {
                let status = self
                    .disturb
                    .apply(m, &mut self.runner)
                    .unwrap_or(AdminStatus::UnknownOp);
                if status == AdminStatus::Applied {
                    self.report.payload_kg = m.value;
                    self.report.payload_offset_m = [m.q[0], m.q[1], m.q[2]];
                }
                return status;
            }
            AdminOp::Reset => {
                if m.n_joints as usize != n
                    || m.q[..n].iter().chain(&m.qd[..n]).any(|v| !v.is_finite())
                {
                    return AdminStatus::BadValue;
                }
                let mut x = [0.0; 2 * MAX_JOINTS];
                x[..n].copy_from_slice(&m.q[..n]);
                x[n..2 * n].copy_from_slice(&m.qd[..n]);
                if self.runner.reset(&x[..2 * n]).is_err() {
                    return AdminStatus::BadValue;
                }
                self.faults = Faults::default();
                self.disturb.disarm(&mut self.runner, false);
                let _ = self.runner.engage_hold();
            }
            AdminOp::DropStates => f.drop = m.count,
            AdminOp::DelayStates => {
                if !(m.value > 0.0 && m.value <= 10_000.0) {
                    return AdminStatus::BadValue;
                }
                f.delay = m.count;
                f.delay_ns = (m.value * 1e6) as u64;
            }
            AdminOp::NanJoint => {
                f.nan = m.count;
                f.nan_joint = joint;
            }
            AdminOp::FreezeSensor => {
                let (q, qd) = (self.last_clean_q(), self.last_clean_qd());
                let f = &mut self.faults;
                f.freeze = m.count;
                f.frozen_q = q;
                f.frozen_qd = qd;
            }
            AdminOp::RepeatState => {
                if !self.have_state {
                    return AdminStatus::BadValue;
                }
                f.repeat = m.count;
            }
            AdminOp::BeyondLimit => {
                if m.value <= 0.0 {
                    return AdminStatus::BadValue;
                }
                let lim = self
                    .runner
                    .simulator()
                    .plant()
                    .limits()
                    .position
                    .get(joint)
                    .copied()
                    .flatten();
                let Some([_, hi]) = lim else {
                    return AdminStatus::NoLimit;
                };
                let f = &mut self.faults;
                f.beyond = m.count;
                f.beyond_joint = joint;
                f.beyond_q = hi + m.value;
            }
            AdminOp::VelocitySpike => {
                f.spike = m.count;
                f.spike_joint = joint;
                f.spike_qd = m.value;
            }
            AdminOp::ClearFaults => {
                self.faults = Faults::default();
                self.disturb.disarm(&mut self.runner, true);
            }
        }
        AdminStatus::Applied
    }

    /// Reads one step message (`<prefix>/controller/step`, at the start of a period, after the
    /// admin requests): the armed impulse starts with this period's physics when the message
    /// reports its step of an episode it has not started in yet.
    pub fn on_step(&mut self, s: &StepMsg) {
        self.report.steps_received += 1;
        if self.disturb.on_step(s, &mut self.runner) {
            let sim_s = self.runner.simulator().time();
            let r = &mut self.report;
            r.impulses_applied += 1;
            if r.impulse_state_seq.len() < TRIPS_KEPT {
                r.impulse_state_seq.push(self.seq);
                r.impulse_sim_s.push(sim_s);
            }
        }
    }

    /// Whether an impulse is armed (not yet started in the episodes it applies to).
    pub fn impulse_armed(&self) -> bool {
        self.disturb.armed()
    }

    fn last_clean_q(&self) -> [f64; MAX_JOINTS] {
        let mut q = [0.0; MAX_JOINTS];
        q[..self.n].copy_from_slice(&self.runner.measurement()[..self.n]);
        q
    }

    fn last_clean_qd(&self) -> [f64; MAX_JOINTS] {
        let mut qd = [0.0; MAX_JOINTS];
        qd[..self.n].copy_from_slice(&self.runner.measurement()[self.n..2 * self.n]);
        qd
    }

    /// Advances one link period (the simulation steps whatever the faults) and queues the state
    /// for publishing; then [`Self::due`] hands out what is due.
    pub fn step(&mut self, now_ns: u64) -> Result<(), SimError> {
        self.report.periods += 1;
        let n = self.n;
        self.runner.tick()?;
        self.report.impulse_physics_steps = self.runner.impulse_steps();
        let y = self.runner.measurement();
        let mut st = PlantState::ZERO;
        st.stamp_ns = now_ns;
        st.n_joints = n as u32;
        st.q[..n].copy_from_slice(&y[..n]);
        st.qd[..n].copy_from_slice(&y[n..2 * n]);
        st.flags = self.base_flags;
        if self.runner.holding() {
            st.flags |= StateFlags::HOLD;
        }
        if std::mem::take(&mut self.reject_flag) {
            st.flags |= StateFlags::COMMAND_REJECTED;
        }
        let f = &mut self.faults;
        if f.repeat > 0 {
            f.repeat -= 1;
            self.report.states_repeated += 1;
            let mut copy = self.last_state;
            copy.flags |= StateFlags::FAULT_INJECTED;
            self.last_state = copy;
            self.enqueue(copy, now_ns, 0);
            return Ok(());
        }
        st.seq = self.seq;
        self.seq += 1;
        let mut faulted = std::mem::take(&mut f.flag_next);
        if f.freeze > 0 {
            f.freeze -= 1;
            st.q = f.frozen_q;
            st.qd = f.frozen_qd;
            faulted = true;
        }
        let mut corrupted = false;
        if f.beyond > 0 {
            f.beyond -= 1;
            if let Some(q) = st.q.get_mut(f.beyond_joint) {
                *q = f.beyond_q;
            }
            corrupted = true;
        }
        if f.spike > 0 {
            f.spike -= 1;
            if let Some(qd) = st.qd.get_mut(f.spike_joint) {
                *qd += f.spike_qd;
            }
            corrupted = true;
        }
        if f.nan > 0 {
            f.nan -= 1;
            if let Some(q) = st.q.get_mut(f.nan_joint) {
                *q = f64::NAN;
            }
            if let Some(qd) = st.qd.get_mut(f.nan_joint) {
                *qd = f64::NAN;
            }
            corrupted = true;
        }
        faulted |= corrupted;
        let mut delay = 0;
        if f.delay > 0 {
            f.delay -= 1;
            delay = f.delay_ns;
            faulted = true;
            self.report.states_delayed += 1;
        }
        if f.drop > 0 {
            f.drop -= 1;
            f.flag_next = true;
            self.report.states_dropped += 1;
            return Ok(());
        }
        if corrupted {
            if let Some(slot) = self.corrupted.get_mut(self.corrupted_next) {
                *slot = st.seq;
            }
            self.corrupted_next = (self.corrupted_next + 1) % CORRUPTED_KEPT;
        }
        if faulted {
            st.flags |= StateFlags::FAULT_INJECTED;
        }
        self.last_state = st;
        self.have_state = true;
        self.enqueue(st, now_ns, delay);
        Ok(())
    }

    fn enqueue(&mut self, st: PlantState, now_ns: u64, delay_ns: u64) {
        let due = now_ns.saturating_add(delay_ns);
        // Order is kept: a state never overtakes a delayed one.
        let due = self.delayed.back().map_or(due, |(d, _)| due.max(*d));
        if self.delayed.len() >= DELAY_QUEUE {
            // Full (an absurd delay at a high rate): publish the oldest now rather than grow.
            if let Some((_, old)) = self.delayed.pop_front() {
                self.delayed.push_back((due, st));
                self.delayed.push_front((0, old));
                return;
            }
        }
        self.delayed.push_back((due, st));
    }

    /// The next state due for publishing at `now_ns`, oldest first.
    pub fn due(&mut self, now_ns: u64) -> Option<PlantState> {
        match self.delayed.front() {
            Some((due, _)) if *due <= now_ns => self.delayed.pop_front().map(|(_, s)| s),
            _ => None,
        }
    }

    /// States queued (delayed) and not yet due.
    pub fn queued(&self) -> usize {
        self.delayed.len()
    }
}

/// Commands waiting out the command delay: each is tagged with the period it was taken in and
/// applied `delay` periods later. Bounded (the oldest go first when full, and are counted).
#[derive(Debug)]
struct CommandDelay {
    delay: u64,
    queue: VecDeque<(u64, Command)>,
}

/// Commands the delay line holds at most.
const DELAY_LINE: usize = 1024;

impl CommandDelay {
    fn new(delay_periods: u32) -> Self {
        Self {
            delay: u64::from(delay_periods),
            queue: VecDeque::with_capacity(DELAY_LINE),
        }
    }

    /// Takes `c`, received in period `period`; returns whether an old command had to be dropped.
    fn push(&mut self, period: u64, c: &Command) -> bool {
        let full = self.queue.len() >= DELAY_LINE;
        if full {
            self.queue.pop_front();
        }
        self.queue.push_back((period, *c));
        full
    }

    /// Hands `apply` every command due in period `period`, oldest first.
    fn release(&mut self, period: u64, mut apply: impl FnMut(&Command)) {
        while let Some((p, c)) = self.queue.front() {
            if p.saturating_add(self.delay) > period {
                break;
            }
            apply(c);
            self.queue.pop_front();
        }
    }
}

fn link_err(e: shared_types::link::LinkError) -> SimError {
    SimError::Link(e.to_string())
}

/// Drains the command topic into the delay line, tagged with `period`; a command without the
/// run's trust token is refused on arrival and takes no place in the line.
fn take_commands(
    core: &mut ServeCore,
    commands: &shared_types::link::Sub<Command>,
    delay: &mut CommandDelay,
    period: u64,
) -> Result<(), SimError> {
    let mut dropped = 0;
    commands
        .drain(|c| {
            if !core.refuse_untrusted(c) {
                dropped += u64::from(delay.push(period, c));
            }
        })
        .map_err(link_err)?;
    core.report_mut().commands_dropped_delay += dropped;
    Ok(())
}

/// What comes before a period's physics, in both clocks: the commands due in `period` (in
/// arrival order), the watchdog, the admin requests (their acks into `acks`), then the step
/// messages (an armed impulse starts with this period's physics).
fn start_period(
    core: &mut ServeCore,
    delay: &mut CommandDelay,
    period: u64,
    now_ns: u64,
    ports: (
        &shared_types::link::Sub<AdminMsg>,
        &shared_types::link::Sub<StepMsg>,
    ),
    acks: &mut Vec<AdminMsg>,
) -> Result<(), SimError> {
    let (admin_in, steps) = ports;
    delay.release(period, |c| core.on_command(c, now_ns));
    core.check_watchdog(now_ns);
    acks.clear();
    admin_in
        .drain(|m| {
            if let Some(a) = core.on_admin(m)
                && acks.len() < acks.capacity()
            {
                acks.push(a);
            }
        })
        .map_err(link_err)?;
    steps.drain(|s| core.on_step(s)).map_err(link_err)?;
    Ok(())
}

/// The plant's ports on the link.
struct Ports {
    link: Link,
    states: shared_types::link::Pub<PlantState>,
    commands: shared_types::link::Sub<Command>,
    admin_in: shared_types::link::Sub<AdminMsg>,
    admin_out: shared_types::link::Pub<AdminMsg>,
    robot: shared_types::link::Pub<RobotDescription>,
    steps: shared_types::link::Sub<StepMsg>,
}

impl Ports {
    /// Opens the node `<prefix>/plant` and its ports, publishes the robot description (kept as
    /// history for controllers that connect later) and applies the real-time request.
    fn open(core: &ServeCore, settings: &ServeSettings) -> Result<Self, SimError> {
        let link = Link::open(&settings.prefix, "plant").map_err(link_err)?;
        let p = Self {
            states: link.publisher().map_err(link_err)?,
            commands: link.subscriber().map_err(link_err)?,
            admin_in: link.subscriber().map_err(link_err)?,
            admin_out: link.publisher().map_err(link_err)?,
            robot: link.publisher().map_err(link_err)?,
            steps: link.subscriber_on(Topic::Step).map_err(link_err)?,
            link,
        };
        let description = core.runner().simulator().plant().chain().description()?;
        p.robot.send(&description).map_err(link_err)?;
        if let Some(prio) = settings.rt_priority {
            go_real_time(prio)?;
        }
        Ok(p)
    }
}

/// Runs `serve` on the link until SIGINT/SIGTERM (after
/// [`shared_types::link::install_shutdown_handler`]) or the duration; returns the report.
pub fn serve(mut core: ServeCore, settings: &ServeSettings) -> Result<ServeReport, SimError> {
    if settings.clock == ClockMode::Sim {
        return serve_lockstep(core, settings);
    }
    settings.validate()?;
    let Ports {
        link,
        states,
        commands,
        admin_in,
        admin_out,
        robot,
        steps,
    } = Ports::open(&core, settings)?;

    let period_ns = ((core.runner().period() / settings.time_scale) * 1e9).round() as u64;
    let period_ns = period_ns.max(1);
    let late_ns = period_ns / 10;
    let start = monotonic_ns();
    let end = settings
        .duration_s
        .map(|d| start.saturating_add((d * 1e9).min(1e18) as u64));
    let mut deadline = start;
    let mut last_cleanup = start;
    let mut last_history = start;
    let mut acks: Vec<AdminMsg> = Vec::with_capacity(64);
    let mut work_sum_ms = 0.0;
    let mut delay = CommandDelay::new(settings.command_delay_periods);
    let mut period: u64 = 0;
    loop {
        if shutdown_requested() || end.is_some_and(|e| deadline >= e) {
            break;
        }
        shared_types::link::wait_until(deadline);
        let now = monotonic_ns();
        let start_of_period = now;
        let late = now.saturating_sub(deadline);
        {
            let r = core.report_mut();
            if late > late_ns {
                r.late_periods += 1;
            }
            r.max_late_ms = r.max_late_ms.max(late as f64 * 1e-6);
            if late >= period_ns {
                // Missed deadlines are skipped, not caught up in a burst (keep the grid).
                let missed = late / period_ns;
                r.skipped_periods += missed;
                deadline += missed * period_ns;
            }
        }
        take_commands(&mut core, &commands, &mut delay, period)?;
        start_period(
            &mut core,
            &mut delay,
            period,
            now,
            (&admin_in, &steps),
            &mut acks,
        )?;
        period += 1;
        core.step(now)?;
        let now = monotonic_ns();
        while let Some(st) = core.due(now) {
            states.send(&st).map_err(link_err)?;
            core.report_mut().states_published += 1;
        }
        for a in &acks {
            admin_out.send(a).map_err(link_err)?;
        }
        let done = monotonic_ns();
        let r = core.report_mut();
        let work_ms = done.saturating_sub(start_of_period) as f64 * 1e-6;
        r.max_work_ms = r.max_work_ms.max(work_ms);
        work_sum_ms += work_ms;
        if done.saturating_sub(last_history) > 20_000_000 {
            // A late subscriber gets the description only when the publisher updates.
            last_history = done;
            robot.update_connections().map_err(link_err)?;
        }
        if done.saturating_sub(last_cleanup) > 1_000_000_000 {
            last_cleanup = done;
            link.cleanup_dead_nodes();
            let r = core.report_mut();
            r.max_cleanup_ms = r
                .max_cleanup_ms
                .max(monotonic_ns().saturating_sub(done) as f64 * 1e-6);
        }
        deadline += period_ns;
    }
    let now = monotonic_ns();
    let queued = core.queued() as u64;
    let sim_s = core.runner().simulator().time();
    let r = core.report_mut();
    r.states_unsent_at_exit = queued;
    r.mean_work_ms = work_sum_ms / (r.periods.max(1) as f64);
    r.wall_s = now.saturating_sub(start) as f64 * 1e-9;
    r.sim_s = sim_s;
    Ok(core.report().clone())
}

/// The lockstep's tick and the plant's period in it: `(tick_ns, ticks per plant period)`.
pub fn lockstep_periods(plant_period_s: f64, tick_hz: Option<f64>) -> Result<(u64, u64), SimError> {
    let bad = |message: String| SimError::InvalidSettings {
        field: "tick_hz",
        message,
    };
    let plant_ns = (plant_period_s * 1e9).round() as u64;
    let tick_ns = match tick_hz {
        Some(h) => (1e9 / h).round() as u64,
        None => plant_ns,
    };
    if tick_ns == 0 || plant_ns == 0 {
        return Err(bad(format!("{tick_ns} ns ticks (too fast)")));
    }
    let m = (plant_ns as f64 / tick_ns as f64).round() as u64;
    if m == 0 || m * tick_ns != plant_ns {
        return Err(bad(format!(
            "the plant's period ({:.3} ms) is not a whole number of ticks of {:.3} ms",
            plant_ns as f64 * 1e-6,
            tick_ns as f64 * 1e-6
        )));
    }
    Ok((tick_ns, m))
}

/// `serve` in simulated time: the plant is the clock of a lockstep with controller-rt
/// ([`shared_types::lockstep`]). Per tick (the executor's period): publish the states due at the
/// tick's simulated time, publish the tick, wait until the controller answered it (its command
/// is then in the command queue). After the last tick of a plant period: the commands of the
/// period go through the delay line, then watchdog, admin requests and one period of physics,
/// whose state is due at the next period's first tick. No wall-clock sleep anywhere: it runs as
/// fast as the participants answer, and the same commands give the same states to the bit.
///
/// Every rule is counted in simulated time (the watchdog, the admin faults' delays). A
/// participant silent for `lockstep_timeout_s` of wall time ends the run with an error naming
/// it; one that leaves cleanly is waited for again (a controller may rejoin).
pub fn serve_lockstep(
    mut core: ServeCore,
    settings: &ServeSettings,
) -> Result<ServeReport, SimError> {
    use shared_types::link::lockstep::{Clockmaster, Round, WaitSettings};
    use shared_types::lockstep::{LockstepTick, participant};

    settings.validate()?;
    let (tick_ns, per_period) = lockstep_periods(core.runner().period(), settings.tick_hz)?;
    let Ports {
        link,
        states,
        commands,
        admin_in,
        admin_out,
        robot,
        steps,
    } = Ports::open(&core, settings)?;
    let lockstep_err =
        |e: shared_types::link::lockstep::LockstepError| SimError::Link(e.to_string());
    let mut master = Clockmaster::open(
        &link,
        &[participant::CONTROLLER],
        WaitSettings {
            timeout: Duration::from_secs_f64(settings.lockstep_timeout_s),
            ..WaitSettings::default()
        },
    )
    .map_err(link_err)?;
    let start = monotonic_ns();
    let end = settings
        .duration_s
        .map(|d| start.saturating_add((d * 1e9).min(1e18) as u64));
    let stop = move || shutdown_requested() || end.is_some_and(|e| monotonic_ns() >= e);
    let stop: &dyn Fn() -> bool = &stop;

    let mut acks: Vec<AdminMsg> = Vec::with_capacity(64);
    let mut delay = CommandDelay::new(settings.command_delay_periods);
    // The plant's own work (publish, receive, simulate), summed over the ticks of a period.
    let (mut work_ns, mut period_work_ns): (u64, u64) = (0, 0);
    let wait_for_controller = |master: &mut Clockmaster| {
        tracing::info!("lockstep: waiting for controller-rt to join");
        let mut said = 0.0;
        master.wait_for_participants(stop, |s| {
            // A controller that connects now gets the robot description only when its publisher
            // updates its connections.
            let _ = robot.update_connections();
            if s >= said + 5.0 {
                said = s.floor();
                if s >= 5.0 {
                    tracing::info!("lockstep: still waiting for controller-rt to join ({s:.0} s)");
                }
            }
        })
    };
    let mut running = match wait_for_controller(&mut master) {
        Ok(()) => true,
        Err(shared_types::link::lockstep::LockstepError::Interrupted) => false,
        Err(e) => return Err(lockstep_err(e)),
    };
    // The first state: one period under the hold (as in real time), due at 0.
    core.check_watchdog(0);
    core.step(0)?;
    let mut k: u64 = 0;
    let mut last_cleanup = start;
    while running {
        let t = k.saturating_mul(tick_ns);
        let w0 = monotonic_ns();
        while let Some(st) = core.due(t) {
            states.send(&st).map_err(link_err)?;
            core.report_mut().states_published += 1;
        }
        master
            .publish(&LockstepTick {
                seq: k,
                sim_ns: t,
                period_ns: tick_ns,
                plant_period_ns: tick_ns * per_period,
                command_delay_ticks: settings
                    .command_delay_periods
                    .saturating_mul(per_period as u32),
                flags: 0,
            })
            .map_err(lockstep_err)?;
        period_work_ns += monotonic_ns().saturating_sub(w0);
        match master.wait_done(k, t, stop) {
            Ok(Round::Done) => {}
            Ok(Round::Deserted) => {
                tracing::info!(tick = k, "lockstep: controller-rt left");
                match wait_for_controller(&mut master) {
                    // The tick again, for the participant that joined.
                    Ok(()) => continue,
                    Err(shared_types::link::lockstep::LockstepError::Interrupted) => break,
                    Err(e) => return Err(lockstep_err(e)),
                }
            }
            Err(shared_types::link::lockstep::LockstepError::Interrupted) => break,
            Err(e) => return Err(lockstep_err(e)),
        }
        let w0 = monotonic_ns();
        let period = k / per_period;
        take_commands(&mut core, &commands, &mut delay, period)?;
        if (k + 1).is_multiple_of(per_period) {
            // The period ends with this tick: its physics, with the commands now in force.
            start_period(
                &mut core,
                &mut delay,
                period,
                t,
                (&admin_in, &steps),
                &mut acks,
            )?;
            core.step(t + tick_ns)?;
            for a in &acks {
                admin_out.send(a).map_err(link_err)?;
            }
        }
        let done = monotonic_ns();
        period_work_ns += done.saturating_sub(w0);
        if (k + 1).is_multiple_of(per_period) {
            work_ns += period_work_ns;
            let r = core.report_mut();
            r.max_work_ms = r.max_work_ms.max(period_work_ns as f64 * 1e-6);
            period_work_ns = 0;
        }
        if done.saturating_sub(last_cleanup) > 1_000_000_000 {
            last_cleanup = done;
            link.cleanup_dead_nodes();
        }
        k += 1;
        running = !stop();
    }
    let now = monotonic_ns();
    let queued = core.queued() as u64;
    let sim_s = core.runner().simulator().time();
    let stats = master.stats();
    let r = core.report_mut();
    r.states_unsent_at_exit = queued;
    r.wall_s = now.saturating_sub(start) as f64 * 1e-9;
    r.sim_s = sim_s;
    r.lockstep_ticks = k;
    r.lockstep_mean_wait_us = stats.mean_wait_us();
    r.lockstep_max_wait_ms = stats.max_wait_ns as f64 * 1e-6;
    r.lockstep_answered_in_spin = stats.answered_in_spin;
    r.lockstep_keepalives = stats.keepalives;
    r.mean_work_ms = work_ns as f64 * 1e-6 / r.periods.max(1) as f64;
    Ok(core.report().clone())
}

/// `SCHED_FIFO` at `priority` for this thread, and every page locked in memory
/// ([`shared_types::rt_setup`]); a refused step is an error.
fn go_real_time(priority: i32) -> Result<(), SimError> {
    let bad = |message: String| SimError::InvalidSettings {
        field: "rt_priority",
        message,
    };
    let refused = rt_setup::apply(&RtRequest {
        fifo_priority: Some(priority),
        mlockall: true,
        cpu_affinity: Vec::new(),
    })
    .map_err(|e| bad(e.to_string()))?;
    if let Some(r) = refused.first() {
        return Err(bad(r.to_string()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PlantConfig;

    const MS: u64 = 1_000_000;
    /// The run's trust token of these tests.
    const TOKEN: u64 = 0x5eed_0018;

    fn core(plant: &str) -> ServeCore {
        let cfg = PlantConfig {
            plant: plant.into(),
            rate_hz: Some(100.0),
            ..PlantConfig::default()
        };
        ServeCore::new(PlantRunner::new(&cfg).unwrap(), 250.0, TOKEN).unwrap()
    }

    fn torque(seq: u64, u: &[f64]) -> Command {
        let mut c = Command::ZERO;
        c.seq = seq;
        c.token = TOKEN;
        c.n_joints = u.len() as u32;
        c.u[..u.len()].copy_from_slice(u);
        c
    }

    fn next(c: &mut ServeCore, now: u64) -> Option<PlantState> {
        c.step(now).unwrap();
        c.due(now)
    }

    #[test]
    fn holds_until_the_first_command_then_releases_and_the_watchdog_fires_after_its_timeout() {
        let mut c = core("jaco2");
        let s = next(&mut c, 0).unwrap();
        assert!(StateFlags(s.flags).has(StateFlags::HOLD));
        assert!(StateFlags(s.flags).has(StateFlags::SIMULATED));
        c.check_watchdog(0);
        let mut first = torque(0, &[0.0; 6]);
        first.stamp_ns = 10 * MS;
        c.on_command(&first, 12 * MS);
        assert!(!c.check_watchdog(12 * MS));
        let s = next(&mut c, 12 * MS).unwrap();
        assert!(!StateFlags(s.flags).has(StateFlags::HOLD));
        assert_eq!(s.seq, 1);
        assert!(!c.check_watchdog(260 * MS));
        assert!(c.check_watchdog(261 * MS));
        assert!(!c.check_watchdog(271 * MS), "fires once");
        let s = next(&mut c, 261 * MS).unwrap();
        assert!(StateFlags(s.flags).has(StateFlags::HOLD));
        assert_eq!(c.report().watchdog_trips, 1);
        assert!((c.report().watchdog_trip_ms[0] - 251.0).abs() < 1e-9);
        // A stamp from before the previous period start is not trusted: the arrival counts.
        c.on_command(&torque(1, &[0.0; 6]), 300 * MS);
        let s = next(&mut c, 300 * MS).unwrap();
        assert!(!StateFlags(s.flags).has(StateFlags::HOLD));
        assert_eq!(c.report().hold_releases, 2);
        assert!(!c.check_watchdog(300 * MS + 250 * MS));
        assert!(c.check_watchdog(300 * MS + 251 * MS));
        assert_eq!(c.report().watchdog_trips, 2);
        // After a Hold command (the controller's last word), silence is not a trip.
        let mut hold = torque(3, &[0.0; 6]);
        hold.mode = CommandMode::Hold as u32;
        c.on_command(&torque(2, &[0.0; 6]), 600 * MS);
        c.on_command(&hold, 610 * MS);
        assert!(c.runner().holding());
        assert!(!c.check_watchdog(2000 * MS));
        assert_eq!(c.report().watchdog_trips, 2);
    }

    #[test]
    fn refuses_nan_wrong_joints_and_wrong_mode_clamps_over_limit_and_flags_the_next_state() {
        let mut c = core("jaco2");
        c.on_command(&torque(0, &[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]), 0);
        c.on_command(&torque(1, &[0.0; 5]), 0);
        let mut v = torque(2, &[0.0; 6]);
        v.mode = CommandMode::Velocity as u32;
        c.on_command(&v, 0);
        let mut bad = torque(3, &[0.0; 6]);
        bad.mode = 77;
        c.on_command(&bad, 0);
        let r = c.report();
        assert_eq!(
            (
                r.commands_rejected,
                r.rejected_non_finite,
                r.rejected_n_joints,
                r.rejected_mode
            ),
            (4, 1, 1, 2)
        );
        assert!(
            c.runner().holding(),
            "refused commands do not release the hold"
        );
        let s = next(&mut c, 0).unwrap();
        assert!(StateFlags(s.flags).has(StateFlags::COMMAND_REJECTED));
        let s = next(&mut c, 10 * MS).unwrap();
        assert!(!StateFlags(s.flags).has(StateFlags::COMMAND_REJECTED));
        c.on_command(&torque(4, &[1e6, 0.0, 0.0, 0.0, 0.0, 0.0]), 20 * MS);
        assert_eq!(c.report().commands_clamped, 1);
        assert!(c.runner().command()[0] < 1e6);
        let s = next(&mut c, 20 * MS).unwrap();
        assert!(StateFlags(s.flags).has(StateFlags::COMMAND_REJECTED));
        assert!(s.is_finite());
        c.on_command(&torque(9, &[0.0; 6]), 30 * MS);
        assert_eq!(c.report().commands_lost, 4);
    }

    #[test]
    fn refuses_commands_without_the_run_token_neither_releasing_nor_feeding_the_watchdog() {
        let mut c = core("jaco2");
        let q0 = next(&mut c, 0).unwrap().q;
        c.check_watchdog(0);
        // Untrusted torques, then an untrusted Hold: none counts, none releases the hold.
        for (k, token) in [0, TOKEN + 1, u64::MAX].into_iter().enumerate() {
            let mut f = torque(100 + k as u64, &[5.0; 6]);
            f.token = token;
            c.on_command(&f, MS);
        }
        let mut forged_hold = torque(200, &[0.0; 6]);
        forged_hold.mode = CommandMode::Hold as u32;
        forged_hold.token = 1;
        c.on_command(&forged_hold, MS);
        let r = c.report();
        assert_eq!(
            (
                r.commands_received,
                r.commands_rejected,
                r.rejected_untrusted,
                r.commands_applied,
                r.hold_commands,
                r.commands_lost,
                r.commands_seq_restarts
            ),
            (4, 4, 4, 0, 0, 0, 0)
        );
        assert!(
            c.runner().holding(),
            "untrusted commands do not release the hold"
        );
        let s = next(&mut c, 10 * MS).unwrap();
        assert!(StateFlags(s.flags).has(StateFlags::COMMAND_REJECTED));
        assert!(StateFlags(s.flags).has(StateFlags::HOLD));
        // Still holding after many periods of untrusted torques: the pose stays.
        for k in 2..50u64 {
            let mut f = torque(300 + k, &[5.0; 6]);
            f.token = 9;
            c.on_command(&f, k * 10 * MS);
            let s = next(&mut c, k * 10 * MS).unwrap();
            assert!(StateFlags(s.flags).has(StateFlags::HOLD), "period {k}");
        }
        let q = next(&mut c, 500 * MS).unwrap().q;
        for (a, b) in q.iter().zip(q0.iter()).take(6) {
            assert!((a - b).abs() < 1e-3, "{q:?} vs {q0:?}");
        }
        assert_eq!(c.report().rejected_untrusted, 52);
        // A trusted command releases the hold and is the first seq seen (no gap counted).
        let mut trusted = torque(0, &[0.0; 6]);
        trusted.stamp_ns = 510 * MS;
        c.on_command(&trusted, 510 * MS);
        assert!(!c.runner().holding());
        assert_eq!(c.report().hold_releases, 1);
        assert_eq!(c.report().commands_lost, 0);
        // Untrusted commands are not fresh for the watchdog: it fires 250 ms after the trusted one.
        for k in 0..30u64 {
            let mut f = torque(1 + k, &[0.0; 6]);
            f.token = TOKEN ^ 1;
            c.on_command(&f, (520 + 10 * k) * MS);
        }
        assert!(!c.check_watchdog(760 * MS));
        assert!(c.check_watchdog(761 * MS));
        assert_eq!(c.report().watchdog_trips, 1);
        assert_eq!(c.report().rejected_untrusted, 82);
        assert!(
            c.report()
                .to_json("jaco2", "torque", 100.0, &ServeSettings::default())
                .contains("\"rejected_untrusted\":82")
        );
    }

    #[test]
    fn admin_faults_show_in_the_states_and_are_acked_with_the_first_affected_seq() {
        let mut c = core("jaco2");
        c.on_command(&torque(0, &[0.0; 6]), 0);
        let s0 = next(&mut c, 0).unwrap();
        assert_eq!(s0.flags & StateFlags::FAULT_INJECTED, 0);
        let ack = c
            .on_admin(&AdminMsg::fault(1, AdminOp::DropStates, 0, 2, 0.0))
            .unwrap();
        assert_eq!(
            (ack.status, ack.state_seq),
            (AdminStatus::Applied as u32, 1)
        );
        assert!(next(&mut c, 1).is_none());
        assert!(next(&mut c, 2).is_none());
        let s = next(&mut c, 3).unwrap();
        assert_eq!(s.seq, 3);
        assert!(StateFlags(s.flags).has(StateFlags::FAULT_INJECTED));
        c.on_admin(&AdminMsg::fault(2, AdminOp::NanJoint, 2, 1, 0.0));
        let s = next(&mut c, 4).unwrap();
        assert!(s.q[2].is_nan() && s.qd[2].is_nan() && s.q[1].is_finite());
        c.on_admin(&AdminMsg::fault(3, AdminOp::RepeatState, 0, 2, 0.0));
        let r1 = next(&mut c, 5).unwrap();
        let r2 = next(&mut c, 6).unwrap();
        assert_eq!((r1.seq, r2.seq, r1.stamp_ns), (4, 4, 4));
        let s = next(&mut c, 7).unwrap();
        assert_eq!(s.seq, 5);
        let ack = c
            .on_admin(&AdminMsg::fault(4, AdminOp::BeyondLimit, 0, 1, 0.1))
            .unwrap();
        // j2n6s300 joint 1 is continuous.
        assert_eq!(ack.status, AdminStatus::NoLimit as u32);
        let ack = c
            .on_admin(&AdminMsg::fault(5, AdminOp::NanJoint, 9, 1, 0.0))
            .unwrap();
        assert_eq!(ack.status, AdminStatus::BadJoint as u32);
        c.on_admin(&AdminMsg::fault(6, AdminOp::DelayStates, 0, 1, 50.0));
        c.step(8 * MS).unwrap();
        assert!(c.due(8 * MS).is_none());
        let d = c.due(58 * MS).unwrap();
        assert_eq!((d.seq, d.stamp_ns), (6, 8 * MS));
        assert!(c.on_admin(&ack).is_none(), "acks are ignored");
    }

    #[test]
    fn counts_commands_computed_from_corrupted_states_and_the_time_from_a_fault_to_the_hold() {
        let mut c = core("jaco2");
        c.on_command(&torque(0, &[0.0; 6]), 0);
        let good = next(&mut c, 0).unwrap();
        c.check_watchdog(10 * MS);
        c.on_admin(&AdminMsg::fault(1, AdminOp::NanJoint, 2, 1, 0.0));
        let bad = next(&mut c, 10 * MS).unwrap();
        assert!(bad.q[2].is_nan() && bad.seq == good.seq + 1);
        let mut on_good = torque(1, &[0.1; 6]);
        on_good.state_seq = good.seq;
        c.on_command(&on_good, 11 * MS);
        let mut on_bad = torque(2, &[0.5, 0.0, 0.0, 0.0, 0.0, -2.0]);
        on_bad.state_seq = bad.seq;
        c.on_command(&on_bad, 12 * MS);
        let mut hold = torque(3, &[0.0; 6]);
        hold.mode = CommandMode::Hold as u32;
        hold.stamp_ns = 13 * MS;
        c.on_command(&hold, 15 * MS);
        c.on_command(&hold, 16 * MS);
        let r = c.report();
        assert_eq!(r.faults_injected, 1);
        assert_eq!(r.commands_from_faulted_states, 1);
        assert_eq!(r.max_abs_command, 2.0);
        assert_eq!(r.fault_to_hold_ms.len(), 1, "one entry per fault");
        assert!((r.fault_to_hold_ms[0] - 3.0).abs() < 1e-9);
    }

    fn step_msg(episode_id: u64, step: u32) -> StepMsg {
        let mut s = StepMsg::ZERO;
        s.episode_id = episode_id;
        s.step = step;
        s.horizon = 100;
        s
    }

    /// `g(q)` of the Jaco 2 at its initial pose (the command that holds it, nearly).
    fn jaco_gravity(c: &ServeCore) -> Vec<f64> {
        let mut sim = c.runner().simulator().clone();
        let q0 = c.runner().initial_state()[..6].to_vec();
        let (p, d) = sim.plant_and_data();
        let mut g = vec![0.0; 6];
        p.gravity(d, &q0, &mut g).unwrap();
        g
    }

    /// Runs `periods` periods of `c` under the command `u`, a step message every fifth period
    /// (policy step `period / 5` of `episode`), the impulse request `arm` (if any) applied in
    /// period `arm_at`; returns the states.
    fn run_policy(
        c: &mut ServeCore,
        u: &[f64],
        episode: u64,
        periods: u64,
        arm: Option<(u64, AdminMsg)>,
    ) -> Vec<PlantState> {
        let mut out = Vec::new();
        for k in 0..periods {
            let now = k * 10 * MS;
            c.on_command(&torque(k, u), now);
            c.check_watchdog(now);
            if let Some((at, m)) = arm
                && at == k
            {
                let ack = c.on_admin(&m).unwrap();
                assert_eq!(ack.status, AdminStatus::Applied as u32);
            }
            if k % 5 == 0 {
                c.on_step(&step_msg(episode, (k / 5) as u32));
            }
            out.push(next(c, now).unwrap());
        }
        out
    }

    const TAU: [f64; 6] = [3.0, -2.0, 1.5, 0.5, 0.3, -0.2];

    #[test]
    fn an_impulse_starts_with_its_step_lasts_its_duration_and_adds_m_inverse_tau_dt() {
        let (mut a, mut b) = (core("jaco2"), core("jaco2"));
        let g = jaco_gravity(&a);
        // Armed in period 2 for policy step 3 (read in period 15), 25 ms: 25 physics steps over
        // periods 15, 16 and half of 17.
        let arm = AdminMsg::impulse(1, 3, 0.025, &TAU, 1);
        let sa = run_policy(&mut a, &g, 7, 40, Some((2, arm)));
        let sb = run_policy(&mut b, &g, 7, 40, None);
        let bits = |s: &PlantState| -> Vec<u64> {
            s.q[..6]
                .iter()
                .chain(&s.qd[..6])
                .map(|v| v.to_bits())
                .collect()
        };
        for k in 0..15 {
            assert_eq!(
                bits(&sa[k]),
                bits(&sb[k]),
                "state {k}: nothing before step 3"
            );
        }
        assert_ne!(
            bits(&sa[15]),
            bits(&sb[15]),
            "the impulse acts in period 15"
        );
        let r = a.report();
        assert_eq!((r.impulses_armed, r.impulses_applied), (1, 1));
        assert_eq!(r.impulse_state_seq, vec![15]);
        assert!(
            (r.impulse_sim_s[0] - 0.15).abs() < 1e-12,
            "{:?}",
            r.impulse_sim_s
        );
        assert_eq!(r.impulse_physics_steps, 25, "25 ms of 1 ms physics steps");
        assert_eq!(a.runner().impulse_remaining(), 0);
        assert!(!a.impulse_armed(), "once (episodes = 1)");
        assert_eq!(r.faults_injected, 0, "a disturbance, not a sensor fault");
        assert_eq!(sa[15].flags, sb[15].flags, "not flagged in the state");
        // Δq̇ ≈ M(q)⁻¹ τ Δt over the impulse (the arm barely moves in 25 ms).
        let mut sim = a.runner().simulator().clone();
        let (p, d) = sim.plant_and_data();
        let mut m = vec![0.0; 36];
        p.mass_matrix(d, &sa[14].q[..6], &mut m).unwrap();
        let mut want = TAU.map(|t| t * 0.025);
        crate::chain::solve_spd(&m, &mut [0.0; 36], 6, &mut want).unwrap();
        let dqd = |k: usize| -> Vec<f64> { (0..6).map(|j| sa[k].qd[j] - sb[k].qd[j]).collect() };
        let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let err: Vec<f64> = dqd(17).iter().zip(&want).map(|(x, y)| x - y).collect();
        assert!(
            norm(&err) < 0.05 * norm(&want),
            "Δq̇ {:?} vs M⁻¹τΔt {want:?}",
            dqd(17)
        );
        // Nothing after the duration: from the end of period 18 on, the plant runs exactly as a
        // copy of it with no external torque does.
        let mut a2 = core("jaco2");
        run_policy(&mut a2, &g, 7, 19, Some((2, arm)));
        let mut copy = a2.runner().simulator().clone();
        {
            let (p, d) = copy.plant_and_data();
            p.set_external_torque(d, &[0.0; 6]).unwrap();
        }
        run_policy(&mut a2, &g, 7, 10, None);
        for _ in 0..100 {
            copy.step(&g).unwrap();
        }
        let xbits = |x: &[f64]| -> Vec<u64> { x.iter().map(|v| v.to_bits()).collect() };
        assert_eq!(
            xbits(a2.runner().simulator().state()),
            xbits(copy.state()),
            "no torque after the impulse's 25 ms"
        );
        // Once: a new episode's step 3 does not start it again.
        run_policy(&mut a, &g, 8, 20, None);
        assert_eq!(a.report().impulses_applied, 1);
        assert_eq!(a.report().impulse_physics_steps, 25);
    }

    #[test]
    fn impulse_episodes_count_clear_faults_disarms_and_ends_it_reset_clears_it() {
        let mut c = core("jaco2");
        let g = jaco_gravity(&c);
        let applied = |c: &ServeCore| c.report().impulses_applied;
        // Every episode (0): once per episode, whatever repeats its step message.
        run_policy(
            &mut c,
            &g,
            1,
            3,
            Some((0, AdminMsg::impulse(1, 0, 0.005, &TAU, 0))),
        );
        c.on_step(&step_msg(1, 0));
        assert_eq!(applied(&c), 1, "once per episode");
        c.on_step(&step_msg(2, 0));
        c.on_step(&step_msg(3, 1));
        c.on_step(&step_msg(3, 0));
        assert_eq!(applied(&c), 3);
        assert!(c.impulse_armed());
        // Two episodes, then disarmed.
        c.on_admin(&AdminMsg::impulse(2, 4, 0.005, &TAU, 2));
        for e in 10..14 {
            c.on_step(&step_msg(e, 4));
        }
        assert_eq!(applied(&c), 5);
        assert!(!c.impulse_armed());
        // ClearFaults disarms, and ends one in progress.
        c.on_admin(&AdminMsg::impulse(3, 0, 1.0, &TAU, 0));
        c.on_step(&step_msg(20, 0));
        assert_eq!(applied(&c), 6);
        next(&mut c, 0).unwrap();
        assert_eq!(c.runner().impulse_remaining(), 990);
        let ack = c
            .on_admin(&AdminMsg::fault(4, AdminOp::ClearFaults, 0, 0, 0.0))
            .unwrap();
        assert_eq!(ack.status, AdminStatus::Applied as u32);
        assert!(!c.impulse_armed());
        assert_eq!(c.runner().impulse_remaining(), 0);
        let before = c.report().impulse_physics_steps;
        c.on_step(&step_msg(21, 0));
        next(&mut c, 0).unwrap();
        assert_eq!(applied(&c), 6);
        assert_eq!(c.report().impulse_physics_steps, before);
        // Reset clears an armed one and one in progress.
        c.on_admin(&AdminMsg::impulse(5, 0, 1.0, &TAU, 0));
        c.on_step(&step_msg(22, 0));
        assert!(c.runner().impulse_remaining() > 0);
        let q0 = c.runner().initial_state()[..6].to_vec();
        let ack = c.on_admin(&AdminMsg::reset(6, &q0, &[0.0; 6])).unwrap();
        assert_eq!(ack.status, AdminStatus::Applied as u32);
        assert!(!c.impulse_armed());
        assert_eq!(c.runner().impulse_remaining(), 0);
        let r = c.report();
        assert_eq!((r.impulses_armed, r.faults_injected), (4, 0));
        assert!(
            c.report()
                .to_json("jaco2", "torque", 100.0, &ServeSettings::default())
                .contains("\"impulses_applied\":7")
        );
    }

    #[test]
    fn bad_impulses_and_payloads_are_refused() {
        let mut c = core("jaco2");
        let status = |c: &mut ServeCore, m: AdminMsg| c.on_admin(&m).unwrap().status;
        let bad = AdminStatus::BadValue as u32;
        for d in [0.0, -0.1, 1.5, f64::NAN, f64::INFINITY] {
            assert_eq!(
                status(&mut c, AdminMsg::impulse(1, 3, d, &TAU, 1)),
                bad,
                "{d} s"
            );
        }
        assert_eq!(
            status(&mut c, AdminMsg::impulse(2, 3, 0.1, &TAU[..5], 1)),
            bad
        );
        for t in [f64::NAN, 1e4, -f64::INFINITY] {
            let mut tau = TAU;
            tau[2] = t;
            assert_eq!(
                status(&mut c, AdminMsg::impulse(3, 3, 0.1, &tau, 1)),
                bad,
                "{t}"
            );
        }
        // Beyond the joint's effort limit (the Jaco 2's wrist: far below 1000 N·m).
        let mut tau = TAU;
        tau[5] = 900.0;
        assert_eq!(
            status(&mut c, AdminMsg::impulse(3, 3, 0.1, &tau, 1)),
            bad,
            "beyond the effort limit"
        );
        for m in [-1.0, 20.5, f64::NAN] {
            assert_eq!(
                status(&mut c, AdminMsg::payload(4, m, [0.0; 3])),
                bad,
                "{m} kg"
            );
        }
        for o in [f64::NAN, 2.5] {
            assert_eq!(
                status(&mut c, AdminMsg::payload(5, 1.0, [0.0, o, 0.0])),
                bad
            );
        }
        assert!(!c.impulse_armed());
        assert_eq!(c.report().admin_refused, 15);
        assert_eq!(c.report().payload_kg, 0.0);
        // The Box2D arm's published mode sets motor speeds: neither applies.
        let cfg = PlantConfig {
            plant: "arm2d".into(),
            ..PlantConfig::default()
        };
        let mut b = ServeCore::new(PlantRunner::new(&cfg).unwrap(), 250.0, TOKEN).unwrap();
        assert_eq!(
            status(&mut b, AdminMsg::impulse(1, 3, 0.1, &[1.0, 1.0], 1)),
            bad
        );
        assert_eq!(status(&mut b, AdminMsg::payload(2, 1.0, [0.0; 3])), bad);
        // Step 0 is a valid step.
        assert_eq!(
            status(&mut c, AdminMsg::impulse(6, 0, 0.1, &TAU, 1)),
            AdminStatus::Applied as u32
        );
    }
}
