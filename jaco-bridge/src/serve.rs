//! `jaco-bridge serve`: the arm on the actuator link, drop-in for `sim-plant serve`, with the
//! rules of [`crate::safety`] between every command and the arm.
//!
//! Two layers, as in sim-plant: [`BridgeCore`] is the cycle on plain data (the [`Arm`], the
//! [`Safety`] rules, the state it publishes, its counters; every call takes `now_ns`), and
//! [`serve`] is the loop on the link around it.
//!
//! # The cycle (one per base-loop period, 10 ms)
//! Read the arm (and, in torque mode, the mode the base reports) → publish [`PlantState`] on
//! `<prefix>/state` → drain `<prefix>/command` into the rules → decide → switch mode or send the
//! torques. Flags: `TORQUE_MEASURED | GRAVITY_COMPENSATED` always, `HOLD` while in position mode,
//! `SIMULATED` with `--clock sim`, `COMMAND_REJECTED` after a refused trusted command. The
//! model's [`RobotDescription`] is published once on `<prefix>/robot` (history 1, delivered to
//! late subscribers as sim-plant does).
//!
//! - **Wall clock**: the grid `start + k · 10 ms` of `CLOCK_MONOTONIC` (sleep until 200 µs before,
//!   then spin); a late start is counted, missed periods are skipped, not caught up.
//! - **Simulated clock** (`--clock sim`, the stand-in library only): the bridge is the lockstep's
//!   Clockmaster, as sim-plant's `serve_lockstep` (tick 10 ms, `command_delay_ticks` 1): each
//!   tick reads, publishes the state and the tick, waits for controller-rt's answer, runs the
//!   rules on the commands, and ends with [`Arm::step`] (one base-loop period of the stand-in).
//! - **Side thread** (off the cycle): every 20 ms it removes dead nodes' resources, watches the
//!   command topic's publishers (a controller that had one and has none now is *gone*: the
//!   rules leave torque mode within the cycle that sees the flag, well inside the stale-command
//!   time), and polls `<prefix>/bridge/stop` ([`crate::stop`]). It counts publishers, not
//!   tokens: while another process (an untrusted one) keeps a command publisher open, a dead
//!   controller is caught by the stale-command rule instead.
//! - **Every way out** leaves torque mode: the rules on a stop, a signal or a vendor error; the
//!   cycle's thread itself at the end of the duration or the lockstep, before the side thread is
//!   joined ([`BridgeCore::leave_torque_mode`]); the [`PositionGuard`] on drop and on unwind; a
//!   panic hook on any thread (through a static).
//! - **A failed switch to position mode** (`SwitchTrajectoryTorque(POSITION)` returning an
//!   error): one all-zero torque command, then again, [`SWITCH_ATTEMPTS`] attempts in the period
//!   (the guard and the hook retry alike); every failure is counted, the run ends (exit 1).
//! - **Lockstep, a controller that vanishes** without leaving (SIGKILL): the wait for its answer
//!   watches the side thread's flag, so torque mode ends at once and the run ends (exit 1),
//!   not after `--lockstep-timeout`.
//! - **The summary's events** carry the detection (`cycle`, `cause_ns`) and the switch that was
//!   actually made for them (`switch_cycle`, `switch_ns`: `CLOCK_MONOTONIC` when the call
//!   returned; null when no switch was needed or every attempt failed).
//! - **`jaco-bridge stop`** returns when the stop listener closes: the side thread lives on in
//!   the returned core until [`BridgeCore::close`] (the binary calls it after writing the
//!   summary).
//! - **Dry run**: the same rules on the same commands, but the arm is never switched to torque
//!   mode and never sent a torque; what would have been sent is counted (and logged, rate-limited).
//! - **Ends**: the duration, SIGINT/SIGTERM, `jaco-bridge stop`, or a vendor error (the arm goes
//!   to position mode first; the report carries the failure, the binary exits 1).

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use shared_types::link::{Link, LinkFault, Pub, Sub, monotonic_ns, shutdown_requested};
use shared_types::{Command, MAX_JOINTS, PlantState, RobotDescription, StateFlags};

use crate::arm::{Arm, ArmMode, ArmReading, VendorError};
use crate::safety::{Cause, CycleInput, Decision, ExternalFlags, Safety, SafetyCounts};
use crate::stop::StopListener;

/// The base loop's period, and the bridge's \[ns\] (the Jaco 2's 100 Hz).
pub const PERIOD_NS: u64 = 10_000_000;

/// Attempts at `SwitchTrajectoryTorque(POSITION)` within one cycle (and in the guard).
pub const SWITCH_ATTEMPTS: u32 = 3;

/// How often the side thread looks \[ms\].
pub const WATCH_MS: u64 = 20;

/// Which clock the bridge follows: the wall (one cycle per 10 ms of `CLOCK_MONOTONIC`) or the
/// lockstep's (the stand-in's stepped clock).
pub use shared_types::link::lockstep::ClockMode;

/// Settings of the loop.
#[derive(Debug, Clone, PartialEq)]
pub struct ServeSettings {
    /// Namespace of the services.
    pub prefix: String,
    /// Never leave position mode; count what would be sent.
    pub dry_run: bool,
    /// The clock.
    pub clock: ClockMode,
    /// Wall time to run \[s\] (`None`: until stopped).
    pub duration_s: Option<f64>,
    /// Lockstep: wall time after which a silent controller counts as gone \[s\].
    pub lockstep_timeout_s: f64,
}

impl Default for ServeSettings {
    fn default() -> Self {
        Self {
            prefix: "armlearn".into(),
            dry_run: false,
            clock: ClockMode::Wall,
            duration_s: None,
            lockstep_timeout_s: 10.0,
        }
    }
}

/// Why `serve` could not run.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// A setting out of range (the flag is named).
    #[error("{flag}: {message}")]
    Settings {
        /// The flag.
        flag: &'static str,
        /// What is wrong.
        message: String,
    },
    /// The link failed while running.
    #[error("{0}")]
    Link(String),
    /// The link's services or the side thread could not be opened before the first cycle (a
    /// prefix in use, iceoryx2's resources).
    #[error("cannot start serving on the link: {0}")]
    StartUp(String),
    /// The stop service failed.
    #[error(transparent)]
    Stop(#[from] crate::stop::StopError),
    /// A vendor call failed at start-up.
    #[error("{0}")]
    Vendor(VendorError),
    /// `--clock sim` with a library that has no stepped clock.
    #[error(
        "--clock sim needs the stand-in library's stepped clock (`{}`); this library has none (the vendor's arm runs in real time only: use --clock wall)",
        kinova_api::STANDIN_STEP_SYMBOL
    )]
    NoSteppedClock,
}

impl ServeError {
    /// The exit code: 2 for settings and start-up failures, 1 for a link failure mid-run.
    pub fn exit_code(&self) -> u8 {
        match self {
            ServeError::Link(_) => cli_common::exit::FAILURE,
            _ => cli_common::exit::BAD_INPUT,
        }
    }
}

impl ServeSettings {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), ServeError> {
        if let Some(d) = self.duration_s
            && !(d.is_finite() && d >= 0.0)
        {
            return Err(ServeError::Settings {
                flag: "--duration",
                message: format!("{d} (expected seconds >= 0)"),
            });
        }
        if !(self.lockstep_timeout_s.is_finite()
            && (1.0..=3600.0).contains(&self.lockstep_timeout_s))
        {
            return Err(ServeError::Settings {
                flag: "--lockstep-timeout",
                message: format!("{} (expected 1 <= s <= 3600)", self.lockstep_timeout_s),
            });
        }
        shared_types::link::validate_prefix(&self.prefix).map_err(|e| ServeError::Settings {
            flag: "--prefix",
            message: e.reason,
        })
    }
}

/// How the run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EndReason {
    /// Still running / not ended yet.
    #[default]
    Running,
    /// `--duration` ran out.
    Duration,
    /// SIGINT / SIGTERM.
    Signal,
    /// `jaco-bridge stop`.
    Stop,
    /// A vendor error (exit 1).
    VendorError,
    /// The lockstep ended (a participant silent).
    Lockstep,
    /// A thread of the bridge panicked (exit 1).
    Panic,
}

impl EndReason {
    /// The name in the summary.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Running => "running",
            Self::Duration => "duration",
            Self::Signal => "signal",
            Self::Stop => "stop",
            Self::VendorError => "vendor_error",
            Self::Lockstep => "lockstep",
            Self::Panic => "panic",
        }
    }
}

/// The figures of a run besides the rules' counts.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LoopCounts {
    /// Cycles run.
    pub periods: u64,
    /// States published.
    pub states_published: u64,
    /// Periods started more than 1 ms after their deadline.
    pub late_periods: u64,
    /// Deadlines missed altogether (skipped).
    pub skipped_periods: u64,
    /// Largest lateness of a cycle start \[ms\].
    pub max_late_ms: f64,
    /// Sum of the cycles' work \[ns\].
    pub work_ns_sum: u64,
    /// Largest work of one cycle \[ns\].
    pub work_ns_max: u64,
    /// Dry run: torque commands that would have been sent.
    pub would_send: u64,
    /// Dry run: times torque mode would have been entered.
    pub would_enter: u64,
    /// Switches to position mode made (`SwitchTrajectoryTorque(POSITION)` returned success).
    pub position_switches: u64,
    /// `SwitchTrajectoryTorque(POSITION)` calls that failed (each attempt).
    pub position_switch_failures: u64,
    /// Switches made at the end of the run by [`BridgeCore::leave_torque_mode`] (0 or 1).
    pub end_switches: u64,
    /// Lockstep ticks.
    pub lockstep_ticks: u64,
    /// Lockstep: mean wait for the controller \[µs\].
    pub lockstep_mean_wait_us: f64,
    /// Lockstep: longest wait \[ms\].
    pub lockstep_max_wait_ms: f64,
    /// Wall time \[s\].
    pub wall_s: f64,
    /// How it ended.
    pub end: EndReason,
    /// The failure that ended it (a vendor error, the link), for the exit code 1.
    pub failure: Option<String>,
}

/// The cycle on plain data: the arm, the rules, the state, the counters.
#[derive(Debug)]
pub struct BridgeCore<A: Arm> {
    arm: A,
    safety: Safety,
    dry_run: bool,
    base_flags: u32,
    reading: ArmReading,
    read_result: Result<(), VendorError>,
    base_mode: Option<Result<ArmMode, VendorError>>,
    seq: u64,
    refused_seen: u64,
    fatal: Option<VendorError>,
    counts: LoopCounts,
    last_decision: Decision,
    /// Dry run: what was last logged (cycle).
    dry_logged: u64,
    untrusted_logged: bool,
    /// The outcome of this cycle's [`BridgeCore::switch_to_position`], if it ran.
    last_switch: Option<Result<(), VendorError>>,
    /// The side thread, kept after the run until the core is dropped (its stop listener closes
    /// then: `jaco-bridge stop` returns after the summary is written).
    watch: Option<Watch>,
}

impl<A: Arm> BridgeCore<A> {
    /// The cycle for `arm` under `safety`; `simulated` sets the `SIMULATED` flag.
    pub fn new(arm: A, safety: Safety, dry_run: bool, simulated: bool) -> Self {
        let n = arm.joints();
        let mut base_flags = StateFlags::TORQUE_MEASURED | StateFlags::GRAVITY_COMPENSATED;
        if simulated {
            base_flags |= StateFlags::SIMULATED;
        }
        Self {
            arm,
            safety,
            dry_run,
            base_flags,
            reading: ArmReading::zero(n),
            read_result: Ok(()),
            base_mode: None,
            seq: 0,
            refused_seen: 0,
            fatal: None,
            counts: LoopCounts::default(),
            last_decision: Decision::StayPosition,
            dry_logged: 0,
            untrusted_logged: false,
            last_switch: None,
            watch: None,
        }
    }

    /// Puts the arm in position mode (start-up: whatever mode it was left in).
    pub fn start(&mut self) -> Result<(), VendorError> {
        self.arm.set_mode(ArmMode::Position)?;
        self.counts.position_switches += 1;
        Ok(())
    }

    /// Sets or clears the `SIMULATED` flag of the states (serve sets it from its clock).
    pub fn set_simulated(&mut self, simulated: bool) {
        if simulated {
            self.base_flags |= StateFlags::SIMULATED;
        } else {
            self.base_flags &= !StateFlags::SIMULATED;
        }
    }

    /// Joins the side thread kept after the run and closes its stop listener: call after the
    /// summary is written (`jaco-bridge stop` returns then). Dropping the core does it too.
    pub fn close(&mut self) {
        self.watch = None;
    }

    /// The arm.
    pub fn arm(&self) -> &A {
        &self.arm
    }

    /// The arm, mutable (the lockstep's step, tests).
    pub fn arm_mut(&mut self) -> &mut A {
        &mut self.arm
    }

    /// The rules' counts.
    pub fn safety(&self) -> &Safety {
        &self.safety
    }

    /// The loop's counts.
    pub fn counts(&self) -> &LoopCounts {
        &self.counts
    }

    /// The loop's counts, mutable (the link loop adds its figures).
    pub fn counts_mut(&mut self) -> &mut LoopCounts {
        &mut self.counts
    }

    /// The vendor error that ends the run, if one came.
    pub fn fatal(&self) -> Option<VendorError> {
        self.fatal
    }

    /// The last decision carried out.
    pub fn last_decision(&self) -> Decision {
        self.last_decision
    }

    /// Step 1: reads the arm (and, in torque mode, the base's mode); returns the state to
    /// publish (`None` when the read failed: nothing trustworthy to say).
    ///
    /// # Real-time
    /// Does not allocate (the bridge's own code; the vendor's is the vendor's).
    pub fn read(&mut self, now_ns: u64) -> Option<PlantState> {
        self.counts.periods += 1;
        self.read_result = self.arm.read(&mut self.reading);
        self.base_mode = if !self.dry_run && self.safety.mode() == ArmMode::Torque {
            Some(self.arm.mode())
        } else {
            None
        };
        if self.read_result.is_err() {
            return None;
        }
        let n = self.reading.n.min(MAX_JOINTS);
        let mut st = PlantState::ZERO;
        st.seq = self.seq;
        self.seq += 1;
        st.stamp_ns = now_ns;
        st.n_joints = n as u32;
        st.q = self.reading.q;
        st.qd = self.reading.qd;
        st.tau = self.reading.tau;
        st.flags = self.base_flags;
        if self.safety.mode() == ArmMode::Position || self.dry_run {
            st.flags |= StateFlags::HOLD;
        }
        // Refused trusted commands and untrusted ones alike (as sim-plant flags them).
        let refused = self.safety.counts().refused.total() + self.safety.counts().untrusted;
        if refused != self.refused_seen {
            self.refused_seen = refused;
            st.flags |= StateFlags::COMMAND_REJECTED;
        }
        Some(st)
    }

    /// Step 2: one received command (arrival order).
    ///
    /// # Real-time
    /// Does not allocate.
    pub fn on_command(&mut self, c: &Command, now_ns: u64) {
        self.safety.on_command(c, now_ns);
    }

    /// Step 3: the rules decide and the decision is carried out on the arm (a dry run counts
    /// what it would send instead).
    ///
    /// # Real-time
    /// Does not allocate.
    pub fn act(&mut self, now_ns: u64, flags: ExternalFlags) -> Decision {
        let reading = match self.read_result {
            Ok(()) => Ok(&self.reading),
            Err(e) => Err(e),
        };
        let base_mode = self.base_mode.take();
        let input = CycleInput {
            now_ns,
            reading,
            base_mode,
            flags,
        };
        let was_torque = self.safety.mode() == ArmMode::Torque;
        let mut d = self.safety.decide(&input);
        // A failed read or mode query ends the run (after the switch to position mode).
        if let Err(e) = self.read_result {
            self.fatal.get_or_insert(e);
        }
        if let Some(Err(e)) = base_mode {
            self.fatal.get_or_insert(e);
        }
        if self.dry_run {
            match d {
                Decision::EnterTorque => {
                    self.counts.would_enter += 1;
                    self.counts.would_send += 1;
                }
                Decision::Torque => self.counts.would_send += 1,
                Decision::StayPosition | Decision::ToPosition => {}
            }
            self.last_decision = d;
            return d;
        }
        let result = match d {
            Decision::StayPosition => Ok(()),
            Decision::ToPosition => self.switch_to_position(was_torque, true),
            Decision::EnterTorque => self
                .arm
                .set_mode(ArmMode::Torque)
                .and_then(|()| self.arm.send_torques(self.safety.torques())),
            Decision::Torque => self.arm.send_torques(self.safety.torques()),
        };
        if let Err(e) = result {
            self.fatal.get_or_insert(e);
            if self.last_switch.is_none() {
                // A call of torque mode failed (the switch to it, or the send): leave at once
                // (the call may be the link to the arm itself).
                d = self.safety.on_vendor_error(e);
                let _ = self.switch_to_position(true, false);
            }
        }
        self.last_switch = None;
        self.last_decision = d;
        d
    }

    /// `SwitchTrajectoryTorque(POSITION)`, up to [`SWITCH_ATTEMPTS`] times; after a first
    /// failure while the base may be in torque mode (`torque`), one all-zero torque command
    /// goes first, so that a switch that keeps failing leaves no torque in force (not after
    /// 1011, `ERROR_LIBUSB_NO_DEVICE`: the device is gone). Each failed
    /// attempt is counted (`position_switch_failures`), each success in `position_switches`; on
    /// success the rules' events of this cycle get the switch ([`Safety::note_position_switch`]).
    ///
    /// # Real-time
    /// Does not allocate.
    /// A failure ends the run (`fatal`); the run's first vendor error is, with `record`, the
    /// rules' vendor error event too (the switch, if a retry makes it, is noted on it).
    fn switch_to_position(&mut self, torque: bool, record: bool) -> Result<(), VendorError> {
        let mut last = Ok(());
        for attempt in 0..SWITCH_ATTEMPTS {
            match self.arm.set_mode(ArmMode::Position) {
                Ok(()) => {
                    self.counts.position_switches += 1;
                    self.safety.note_position_switch(monotonic_ns());
                    self.last_switch = Some(Ok(()));
                    return Ok(());
                }
                Err(e) => {
                    self.counts.position_switch_failures += 1;
                    last = Err(e);
                    // The run's first vendor error is the rules' event too; a switch failing
                    // after another vendor error (the device gone) is counted above only.
                    if attempt == 0 && self.fatal.is_none() {
                        self.fatal = Some(e);
                        if record {
                            self.safety.on_vendor_error(e);
                        }
                    }
                    // (Not when the device is gone: every call fails, there is nothing to zero.)
                    if attempt == 0 && torque && e.code != kinova_api::ERROR_LIBUSB_NO_DEVICE {
                        let zeros = [0.0; MAX_JOINTS];
                        let n = self.arm.joints().min(MAX_JOINTS);
                        let _ = self.arm.send_torques(zeros.get(..n).unwrap_or(&[]));
                    }
                }
            }
        }
        self.last_switch = Some(last);
        last
    }

    /// Leaves torque mode at the end of the run (the duration ran out, the lockstep's deadline,
    /// a link failure): not a safety event of the arm, but a switch made by the cycle before
    /// anything else closes, counted in `position_switches` (and `end_switches`). Nothing when
    /// the rules have the arm in position mode already (or in a dry run).
    pub fn leave_torque_mode(&mut self) {
        if self.dry_run || self.safety.mode() != ArmMode::Torque {
            return;
        }
        self.safety.end_torque_mode();
        self.counts.end_switches += 1;
        let _ = self.switch_to_position(true, true);
        self.last_switch = None;
        self.last_decision = Decision::ToPosition;
    }

    /// The rules' oldest event not yet handed out (what [`Self::log_events`] logs).
    ///
    /// # Real-time
    /// Does not allocate.
    pub fn take_event(&mut self) -> Option<crate::safety::SafetyEvent> {
        self.safety.take_event()
    }

    /// Off the hot path: logs the rules' new events (and, in a dry run, what would be sent,
    /// once a second).
    pub fn log_events(&mut self) {
        if !self.untrusted_logged
            && let Some((token, seq)) = self.safety.counts().first_untrusted
        {
            self.untrusted_logged = true;
            tracing::warn!(
                token,
                seq,
                "refused a command with another trust token (token {token}, seq {seq}): not the run's controller"
            );
        }
        while let Some(e) = self.safety.take_event() {
            tracing::warn!(
                cause = e.cause.as_str(),
                cycle = e.cycle,
                "safety event: {e}; position mode"
            );
            if e.cause == Cause::RepeatedFaults {
                let causes: Vec<&str> = self
                    .safety
                    .repeated_causes()
                    .map(|(_, c)| c.as_str())
                    .collect();
                tracing::warn!(
                    ?causes,
                    "{} faults within {} s ({}): torque mode stays off for the rest of the run",
                    crate::safety::REPEAT_LIMIT,
                    crate::safety::REPEAT_WINDOW_NS / 1_000_000_000,
                    causes.join(", ")
                );
            }
        }
        if self.dry_run
            && matches!(self.last_decision, Decision::EnterTorque | Decision::Torque)
            && (self.dry_logged == 0 || self.counts.periods >= self.dry_logged + 100)
        {
            self.dry_logged = self.counts.periods;
            tracing::info!(
                cycle = self.counts.periods,
                would_send = self.counts.would_send,
                "dry run: would send torques {:?} N·m",
                self.safety.torques()
            );
        }
    }

    /// The summary (one JSON object).
    pub fn summary(&self, settings: &ServeSettings) -> serde_json::Value {
        let mut v = summary_json(
            self.safety.counts(),
            &self.counts,
            settings,
            self.arm.joints(),
        );
        let repeated: Vec<&str> = self
            .safety
            .repeated_causes()
            .map(|(_, c)| c.as_str())
            .collect();
        if let Some(o) = v.as_object_mut() {
            o.insert("repeated_fault_causes".into(), repeated.into());
        }
        v
    }
}

/// The summary as JSON: the loop's and the rules' counts.
pub fn summary_json(
    s: &SafetyCounts,
    l: &LoopCounts,
    settings: &ServeSettings,
    joints: usize,
) -> serde_json::Value {
    let n = joints.min(MAX_JOINTS);
    let events: serde_json::Map<String, serde_json::Value> = Cause::ALL
        .iter()
        .map(|c| (c.as_str().to_string(), s.events_of(*c).into()))
        .collect();
    let recorded: Vec<serde_json::Value> = s
        .recorded_events()
        .map(|e| {
            serde_json::json!({
                "cause": e.cause.as_str(),
                "cycle": e.cycle,
                "cause_ns": e.cause_ns,
                "switch_cycle": e.switch_cycle,
                "switch_ns": e.switch_ns,
                "joint": e.joint,
                "value": finite_or_null(e.value),
                "limit": finite_or_null(e.limit),
                "call": if e.call.is_empty() { None } else { Some(e.call) },
            })
        })
        .collect();
    let periods = l.periods.max(1) as f64;
    let mut v = serde_json::json!({
        "plant": "jaco-bridge",
        "dry_run": settings.dry_run,
        "clock": settings.clock.as_str(),
        "prefix": settings.prefix,
        "rate_hz": 1e9 / PERIOD_NS as f64,
        "end": l.end.as_str(),
        "failure": l.failure,
        "periods": l.periods,
        "states_published": l.states_published,
        "commands_received": s.commands_received,
        "commands_accepted": s.commands_accepted,
        "commands_applied": s.commands_applied,
        "commands_refused": s.refused.total(),
        "refused_n_joints": s.refused.n_joints,
        "refused_mode": s.refused.mode,
        "refused_non_finite": s.refused.non_finite,
        "refused_torque_limit": s.refused.torque_limit,
        "commands_untrusted": s.untrusted,
        "first_untrusted": s.first_untrusted.map(|(token, seq)| serde_json::json!({"token": token, "seq": seq})),
        "hold_commands": s.hold_commands,
        "torque_mode_entries": if settings.dry_run { 0 } else { s.torque_entries },
        "torque_cycles": if settings.dry_run { 0 } else { s.torque_cycles },
        "would_enter_torque_mode": l.would_enter,
        "would_send": l.would_send,
        "position_switches": l.position_switches,
        "position_switch_failures": l.position_switch_failures,
        "end_switches": l.end_switches,
        "safety_events": events,
        "safety_events_total": s.events_total(),
        "safety_event_list": recorded,
        "events_not_logged": s.events_not_logged,
        "max_abs_torque_sent": if settings.dry_run { vec![0.0; n] } else { s.max_abs_torque[..n].to_vec() },
        "max_abs_torque_would_send": if settings.dry_run { s.max_abs_torque[..n].to_vec() } else { vec![0.0; n] },
    });
    let more = serde_json::json!({
        "vendor_errors": s.vendor_errors,
        "firmware_switches": s.firmware_switches,
        "controller_gone_cycles": s.controller_gone_cycles,
        "late_periods": l.late_periods,
        "skipped_periods": l.skipped_periods,
        "max_late_ms": l.max_late_ms,
        "work_mean_us": l.work_ns_sum as f64 * 1e-3 / periods,
        "work_max_us": l.work_ns_max as f64 * 1e-3,
        "lockstep_ticks": l.lockstep_ticks,
        "lockstep_mean_wait_us": l.lockstep_mean_wait_us,
        "lockstep_max_wait_ms": l.lockstep_max_wait_ms,
        "wall_s": l.wall_s,
    });
    if let (Some(o), serde_json::Value::Object(m)) = (v.as_object_mut(), more) {
        o.extend(m);
    }
    v
}

fn finite_or_null(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// Writes `text` to `path` atomically (a temporary file beside it, then a rename).
pub fn write_atomically(path: &std::path::Path, text: &str) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

/// The position-mode switch of the arm, for the guard and the panic hook: a call that needs
/// nothing but itself (the vendor's `SwitchTrajectoryTorque(POSITION)` through a fn pointer).
pub type Engage = Arc<dyn Fn() -> i32 + Send + Sync>;

/// The switches the panic hook uses: one per live [`PositionGuard`] (one in a bridge process;
/// tests in one process may hold several), each under its guard's id, so that a guard's drop
/// removes its own and no other.
static PANIC_ENGAGE: Mutex<Vec<(u64, Engage)>> = Mutex::new(Vec::new());
static NEXT_GUARD: AtomicU64 = AtomicU64::new(0);
static HOOK: std::sync::Once = std::sync::Once::new();
/// Panics seen by the hook while a guard was live (any thread), for the safety rules.
static PANICS: AtomicU32 = AtomicU32::new(0);

/// Panics seen by the panic hook while a [`PositionGuard`] was live, since the process started.
pub fn panics() -> u32 {
    PANICS.load(Ordering::Relaxed)
}

/// Switches the arm to position mode when dropped, on every way out of `serve` (return, error,
/// unwind), and installs a panic hook (once per process) that does the same on any thread and
/// counts the panic ([`panics`]: the cycle then records [`crate::safety::Cause::Panic`]).
pub struct PositionGuard {
    engage: Engage,
    id: u64,
}

impl core::fmt::Debug for PositionGuard {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("PositionGuard")
    }
}

impl PositionGuard {
    /// Arms the guard and the panic hook with `engage`.
    pub fn new(engage: Engage) -> Self {
        let id = NEXT_GUARD.fetch_add(1, Ordering::Relaxed);
        PANIC_ENGAGE
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .push((id, engage.clone()));
        HOOK.call_once(|| {
            let prev = std::panic::take_hook();
            std::panic::set_hook(Box::new(move |info| {
                // try_lock: a panic while the list is held must not deadlock the hook.
                if let Ok(g) = PANIC_ENGAGE.try_lock()
                    && !g.is_empty()
                {
                    PANICS.fetch_add(1, Ordering::SeqCst);
                    for (_, e) in g.iter() {
                        let (code, _) = engage_with_retries(e);
                        eprintln!(
                            "jaco-bridge: panic: the arm was switched to position mode (SwitchTrajectoryTorque returned {code})"
                        );
                    }
                }
                prev(info);
            }));
        });
        Self { engage, id }
    }
}

/// `engage` until it returns `NO_ERROR_KINOVA`, at most [`SWITCH_ATTEMPTS`] times: (the last
/// code, the attempts made).
pub fn engage_with_retries(engage: &Engage) -> (i32, u32) {
    let mut code = kinova_api::NO_ERROR_KINOVA;
    for attempt in 1..=SWITCH_ATTEMPTS {
        code = engage();
        if code == kinova_api::NO_ERROR_KINOVA {
            return (code, attempt);
        }
    }
    (code, SWITCH_ATTEMPTS)
}

impl Drop for PositionGuard {
    fn drop(&mut self) {
        let (code, attempts) = engage_with_retries(&self.engage);
        if code != kinova_api::NO_ERROR_KINOVA {
            tracing::warn!(
                code,
                attempts,
                "switching to position mode on the way out returned {code} ({attempts} attempts)"
            );
        }
        PANIC_ENGAGE
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .retain(|(id, _)| *id != self.id);
    }
}

/// The side thread's flags.
#[derive(Debug, Default)]
struct WatchFlags {
    controller_gone: AtomicBool,
    /// Times a controller was seen to go (the flag rising).
    gone_count: AtomicU64,
    user_stop: AtomicBool,
    quit: AtomicBool,
}

/// The side thread: dead-node cleanup, the controller's presence, the stop service.
#[derive(Debug)]
pub struct Watch {
    flags: Arc<WatchFlags>,
    thread: Option<std::thread::JoinHandle<()>>,
    /// [`panics`] when it started: only later panics are this run's.
    panics_at_start: u32,
}

impl Watch {
    /// Starts the side thread under `prefix`; returns when its services are open.
    pub fn spawn(prefix: &str) -> Result<Self, ServeError> {
        let panics_at_start = panics();
        let flags = Arc::new(WatchFlags::default());
        let (tx, rx) = std::sync::mpsc::channel::<Result<(), ServeError>>();
        let f = flags.clone();
        let prefix = prefix.to_string();
        let thread = std::thread::Builder::new()
            .name("bridge-watch".into())
            .spawn(move || {
                let opened = (|| {
                    let link = Link::open(&prefix, "bridge-watch")
                        .map_err(|e| ServeError::Link(e.to_string()))?;
                    let sub = link
                        .subscriber::<Command>()
                        .map_err(|e| ServeError::Link(e.to_string()))?;
                    let stop = StopListener::open(&prefix)?;
                    Ok((link, sub, stop))
                })();
                let (link, sub, stop) = match opened {
                    Ok(p) => {
                        let _ = tx.send(Ok(()));
                        p
                    }
                    Err(e) => {
                        let _ = tx.send(Err(e));
                        return;
                    }
                };
                let mut seen = false;
                while !f.quit.load(Ordering::SeqCst) {
                    link.cleanup_dead_nodes();
                    // Our own subscriber is not a publisher: the count is the controllers'.
                    let publishers = sub.publishers();
                    if publishers > 0 {
                        if !seen {
                            tracing::debug!("a command publisher is connected");
                        }
                        seen = true;
                        f.controller_gone.store(false, Ordering::SeqCst);
                    } else if seen && !f.controller_gone.swap(true, Ordering::SeqCst) {
                        f.gone_count.fetch_add(1, Ordering::SeqCst);
                        tracing::info!("the controller's command publisher is gone");
                    }
                    // Drain the samples the controller sends us too.
                    let _ = sub.drain(|_| {});
                    if stop.requested() {
                        tracing::info!("jaco-bridge stop: leaving torque mode and exiting");
                        f.user_stop.store(true, Ordering::SeqCst);
                    }
                    std::thread::sleep(Duration::from_millis(WATCH_MS));
                }
            })
            .map_err(|e| ServeError::Link(format!("cannot start the side thread: {e}")))?;
        match rx.recv() {
            Ok(Ok(())) => Ok(Self {
                flags,
                thread: Some(thread),
                panics_at_start,
            }),
            Ok(Err(e)) => {
                let _ = thread.join();
                Err(e)
            }
            Err(_) => {
                let _ = thread.join();
                Err(ServeError::Link("the side thread ended at start-up".into()))
            }
        }
    }

    /// Times the side thread saw a controller go (its command publisher vanish).
    pub fn gone_count(&self) -> u64 {
        self.flags.gone_count.load(Ordering::SeqCst)
    }

    /// The flags for this cycle.
    ///
    /// # Real-time
    /// Does not allocate (atomic loads).
    pub fn flags(&self) -> ExternalFlags {
        ExternalFlags {
            controller_gone: self.flags.controller_gone.load(Ordering::Relaxed),
            user_stop: self.flags.user_stop.load(Ordering::Relaxed),
            shutdown: shutdown_requested(),
            // A side thread's panic (the watch, or any other): the cycle goes on to record it.
            panic: panics() > self.panics_at_start,
        }
    }
}

impl Drop for Watch {
    fn drop(&mut self) {
        self.flags.quit.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The bridge's ports on the link.
struct Ports {
    _link: Link,
    states: Pub<PlantState>,
    commands: Sub<Command>,
    robot: Pub<RobotDescription>,
}

fn link_err(e: shared_types::link::LinkError) -> ServeError {
    ServeError::Link(e.to_string())
}

impl Ports {
    fn open(prefix: &str, description: &RobotDescription) -> Result<Self, ServeError> {
        let link = Link::open(prefix, "jaco-bridge").map_err(link_err)?;
        let p = Self {
            states: link.publisher().map_err(link_err)?,
            commands: link.subscriber().map_err(link_err)?,
            robot: link.publisher().map_err(link_err)?,
            _link: link,
        };
        p.robot.send(description).map_err(link_err)?;
        Ok(p)
    }
}

/// Step 1 on the link: reads the arm and publishes its state (none when the read failed).
///
/// # Real-time
/// Does not allocate (the quiet send; `tests/no_alloc.rs`).
pub fn publish_state<A: Arm>(
    core: &mut BridgeCore<A>,
    states: &Pub<PlantState>,
    now_ns: u64,
) -> Result<(), LinkFault> {
    if let Some(st) = core.read(now_ns) {
        states.send_quiet(&st)?;
        core.counts.states_published += 1;
    }
    Ok(())
}

/// Step 2 on the link: every command received since the last cycle, into the rules.
///
/// # Real-time
/// Does not allocate (the quiet receive; `tests/no_alloc.rs`).
pub fn drain_commands<A: Arm>(
    core: &mut BridgeCore<A>,
    commands: &Sub<Command>,
    now_ns: u64,
) -> Result<(), LinkFault> {
    while let Some(c) = commands.receive_quiet()? {
        core.on_command(&c, now_ns);
    }
    Ok(())
}

/// One wall-clock cycle on the link: read, publish, drain, decide, act. A link failure counts as
/// the controller gone for the rules (the arm leaves torque mode) and is returned.
///
/// # Real-time
/// Does not allocate (`tests/no_alloc.rs`); `benches/cycle.rs` times it.
pub fn link_cycle<A: Arm>(
    core: &mut BridgeCore<A>,
    states: &Pub<PlantState>,
    commands: &Sub<Command>,
    now_ns: u64,
    flags: ExternalFlags,
) -> (Decision, Result<(), LinkFault>) {
    let linked =
        publish_state(core, states, now_ns).and_then(|()| drain_commands(core, commands, now_ns));
    let flags = ExternalFlags {
        controller_gone: flags.controller_gone || linked.is_err(),
        ..flags
    };
    (core.act(now_ns, flags), linked)
}

/// Runs the bridge on the link until the duration, a signal, `jaco-bridge stop` or a vendor
/// error; returns the core with its counts (and the failure, if one ended the run).
pub fn serve<A: Arm>(
    mut core: BridgeCore<A>,
    description: &RobotDescription,
    settings: &ServeSettings,
    engage: Engage,
) -> Result<BridgeCore<A>, ServeError> {
    settings.validate()?;
    let _guard = PositionGuard::new(engage);
    core.set_simulated(settings.clock == ClockMode::Sim);
    core.start().map_err(ServeError::Vendor)?;
    if settings.clock == ClockMode::Sim {
        // Refused before anything opens when the library has no stepped clock (one period of
        // the stand-in in position mode otherwise).
        match core.arm_mut().step() {
            None => return Err(ServeError::NoSteppedClock),
            Some(Err(e)) => {
                return Err(ServeError::Settings {
                    flag: "--clock sim",
                    message: format!(
                        "{e}: the library's stepped clock is off (the stand-in: clock = \"stepped\" in the file KINOVA_STANDIN_CONFIG names)"
                    ),
                });
            }
            Some(Ok(())) => {}
        }
    }
    let ports = Ports::open(&settings.prefix, description).map_err(start_up)?;
    let watch = Watch::spawn(&settings.prefix).map_err(start_up)?;
    let start = monotonic_ns();
    let end = settings
        .duration_s
        .map(|d| start.saturating_add((d * 1e9).min(1e18) as u64));
    // A panic on the cycle's own thread: the hook has switched the arm to position mode; the
    // run ends as a panic with its summary rather than unwinding out of `serve`.
    let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| match settings.clock {
        ClockMode::Wall => run_wall(&mut core, &ports, &watch, start, end),
        ClockMode::Sim => run_lockstep(&mut core, &ports, &watch, settings, end),
    }));
    let result = match run {
        Ok(r) => r,
        Err(_) => {
            let flags = ExternalFlags {
                panic: true,
                ..watch.flags()
            };
            core.act(monotonic_ns(), flags);
            core.counts.end = EndReason::Panic;
            Ok(())
        }
    };
    if core.counts.end == EndReason::Panic {
        core.counts.failure.get_or_insert_with(|| {
            "a thread of the bridge panicked: the arm was switched to position mode".to_string()
        });
    }
    core.counts.wall_s = monotonic_ns().saturating_sub(start) as f64 * 1e-9;
    if let Err(e) = result {
        core.counts.failure.get_or_insert(e.to_string());
    }
    if let Some(e) = core.fatal() {
        core.counts.end = EndReason::VendorError;
        core.counts.failure.get_or_insert(e.to_string());
    }
    // Whatever ended the run, the cycle's thread leaves torque mode now, before the side
    // thread is joined (the duration's end is no event of the arm: the rules had it in torque
    // mode).
    core.leave_torque_mode();
    core.log_events();
    // The side thread (and its stop listener) lives on with the core: `jaco-bridge stop`
    // returns once the caller has written the summary and dropped the core.
    core.watch = Some(watch);
    Ok(core)
}

/// A failure before the first cycle is a start-up failure (exit 2), named in one line.
fn start_up(e: ServeError) -> ServeError {
    match e {
        ServeError::Link(m) => ServeError::StartUp(m),
        ServeError::Stop(e) => ServeError::StartUp(e.to_string()),
        e => e,
    }
}

/// Whether the run ends after this cycle, and why.
fn end_of<A: Arm>(
    core: &BridgeCore<A>,
    flags: ExternalFlags,
    deadline_passed: bool,
) -> Option<EndReason> {
    if core.fatal().is_some() {
        Some(EndReason::VendorError)
    } else if flags.panic {
        Some(EndReason::Panic)
    } else if flags.user_stop {
        Some(EndReason::Stop)
    } else if flags.shutdown {
        Some(EndReason::Signal)
    } else if deadline_passed {
        Some(EndReason::Duration)
    } else {
        None
    }
}

fn run_wall<A: Arm>(
    core: &mut BridgeCore<A>,
    ports: &Ports,
    watch: &Watch,
    start: u64,
    end: Option<u64>,
) -> Result<(), ServeError> {
    let late_ns = PERIOD_NS / 10;
    let mut deadline = start;
    let mut last_history = start;
    loop {
        shared_types::link::wait_until(deadline);
        let now = monotonic_ns();
        let late = now.saturating_sub(deadline);
        {
            let c = &mut core.counts;
            if late > late_ns {
                c.late_periods += 1;
            }
            c.max_late_ms = c.max_late_ms.max(late as f64 * 1e-6);
            if late >= PERIOD_NS {
                let missed = late / PERIOD_NS;
                c.skipped_periods += missed;
                deadline += missed * PERIOD_NS;
            }
        }
        let flags = watch.flags();
        let (_, linked) = link_cycle(core, &ports.states, &ports.commands, now, flags);
        let done = monotonic_ns();
        let work = done.saturating_sub(now);
        core.counts.work_ns_sum += work;
        core.counts.work_ns_max = core.counts.work_ns_max.max(work);
        core.log_events();
        if let Err(f) = linked {
            return Err(ServeError::Link(f.to_string()));
        }
        if done.saturating_sub(last_history) > 20_000_000 {
            // A late subscriber gets the description only when the publisher updates.
            last_history = done;
            ports.robot.update_connections().map_err(link_err)?;
        }
        deadline += PERIOD_NS;
        if let Some(r) = end_of(core, flags, end.is_some_and(|e| deadline > e)) {
            core.counts.end = r;
            return Ok(());
        }
    }
}

fn run_lockstep<A: Arm>(
    core: &mut BridgeCore<A>,
    ports: &Ports,
    watch: &Watch,
    settings: &ServeSettings,
    end: Option<u64>,
) -> Result<(), ServeError> {
    use shared_types::link::lockstep::{Clockmaster, LockstepError, Round, WaitSettings};
    use shared_types::lockstep::{LockstepTick, participant};

    let link = Link::open(&settings.prefix, "jaco-bridge-clock").map_err(link_err)?;
    let mut master = Clockmaster::open(
        &link,
        &[participant::CONTROLLER],
        WaitSettings {
            timeout: Duration::from_secs_f64(settings.lockstep_timeout_s),
            ..WaitSettings::default()
        },
    )
    .map_err(link_err)?;
    let stop = || {
        let f = watch.flags();
        f.shutdown || f.user_stop || end.is_some_and(|e| monotonic_ns() >= e)
    };
    let stop: &dyn Fn() -> bool = &stop;
    // The wait for the controller's answer also ends when its node vanished (a SIGKILLed
    // controller-rt sends no leave): counted from the controller's last join.
    let gone_base = std::cell::Cell::new(watch.gone_count());
    let gone = || watch.gone_count() > gone_base.get();
    let stop_or_gone = || stop() || gone();
    let stop_or_gone: &dyn Fn() -> bool = &stop_or_gone;
    let robot = &ports.robot;
    let wait_for_controller = |master: &mut Clockmaster| {
        tracing::info!("lockstep: waiting for controller-rt to join");
        master.wait_for_participants(stop, |_| {
            let _ = robot.update_connections();
        })
    };
    let finish = |core: &mut BridgeCore<A>, t: u64| {
        // Leave torque mode before the run ends (the rules see the flags that ended it).
        let flags = watch.flags();
        core.act(t, flags);
        core.log_events();
        let deadline = end.is_some_and(|e| monotonic_ns() >= e);
        core.counts.end = end_of(core, flags, deadline).unwrap_or(EndReason::Signal);
    };
    let lockstep_fail = |core: &mut BridgeCore<A>, t: u64, e: LockstepError| {
        let gone = ExternalFlags {
            controller_gone: true,
            ..watch.flags()
        };
        core.act(t, gone);
        core.log_events();
        core.counts.end = EndReason::Lockstep;
        ServeError::Link(e.to_string())
    };
    match wait_for_controller(&mut master) {
        Ok(()) => gone_base.set(watch.gone_count()),
        Err(LockstepError::Interrupted) => {
            finish(core, 0);
            return Ok(());
        }
        Err(e) => return Err(lockstep_fail(core, 0, e)),
    }
    let mut k: u64 = 0;
    loop {
        let t = k.saturating_mul(PERIOD_NS);
        let w0 = monotonic_ns();
        if let Err(f) = publish_state(core, &ports.states, t) {
            return Err(lockstep_fail(core, t, LockstepError::Link { op: f.op() }));
        }
        master
            .publish(&LockstepTick {
                seq: k,
                sim_ns: t,
                period_ns: PERIOD_NS,
                plant_period_ns: PERIOD_NS,
                command_delay_ticks: 1,
                flags: 0,
            })
            .map_err(|e| lockstep_fail(core, t, e))?;
        let mut work = monotonic_ns().saturating_sub(w0);
        match master.wait_done(k, t, stop_or_gone) {
            Ok(Round::Done) => {}
            Err(LockstepError::Interrupted) if !stop() && gone() => {
                tracing::warn!(
                    tick = k,
                    "lockstep: controller-rt's node is gone without leaving (killed?)"
                );
                let _ = drain_commands(core, &ports.commands, t);
                let gone = ExternalFlags {
                    controller_gone: true,
                    ..watch.flags()
                };
                core.act(t, gone);
                core.log_events();
                core.counts.end = EndReason::Lockstep;
                return Err(ServeError::Link(format!(
                    "lockstep: controller-rt's node vanished at tick {k} without leaving (killed?); the arm was switched to position mode"
                )));
            }
            Ok(Round::Deserted) => {
                tracing::info!(tick = k, "lockstep: controller-rt left");
                // Its last words (the exit Hold) first.
                let _ = drain_commands(core, &ports.commands, t);
                let gone = ExternalFlags {
                    controller_gone: true,
                    ..watch.flags()
                };
                // Torque mode ends before simulated time stands still.
                core.act(t, gone);
                core.log_events();
                match wait_for_controller(&mut master) {
                    Ok(()) => {
                        gone_base.set(watch.gone_count());
                        k += 1;
                        if let Some(Err(e)) = core.arm_mut().step() {
                            core.fatal.get_or_insert(e);
                        }
                        continue;
                    }
                    Err(LockstepError::Interrupted) => {
                        finish(core, t);
                        return Ok(());
                    }
                    Err(e) => return Err(lockstep_fail(core, t, e)),
                }
            }
            Err(LockstepError::Interrupted) => {
                finish(core, t);
                return Ok(());
            }
            Err(e) => return Err(lockstep_fail(core, t, e)),
        }
        let w1 = monotonic_ns();
        // The controller's answer is in the queue now.
        let drained = drain_commands(core, &ports.commands, t);
        let mut flags = watch.flags();
        flags.controller_gone |= drained.is_err();
        core.act(t, flags);
        match core.arm_mut().step() {
            Some(Ok(())) => {}
            Some(Err(e)) => {
                core.fatal.get_or_insert(e);
                // The rules see it next cycle; switch now.
                let d = core.safety.on_vendor_error(e);
                if d == Decision::ToPosition {
                    let _ = core.arm.set_mode(ArmMode::Position);
                }
            }
            None => return Err(ServeError::NoSteppedClock),
        }
        work += monotonic_ns().saturating_sub(w1);
        core.counts.work_ns_sum += work;
        core.counts.work_ns_max = core.counts.work_ns_max.max(work);
        core.log_events();
        k += 1;
        core.counts.lockstep_ticks = k;
        if let Err(f) = drained {
            core.counts.end = EndReason::Lockstep;
            return Err(ServeError::Link(f.to_string()));
        }
        let stats = master.stats();
        core.counts.lockstep_mean_wait_us = stats.mean_wait_us();
        core.counts.lockstep_max_wait_ms = stats.max_wait_ns as f64 * 1e-6;
        if let Some(r) = end_of(core, flags, end.is_some_and(|e| monotonic_ns() >= e)) {
            core.counts.end = r;
            return Ok(());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fake::FakeArm;
    use crate::fake::{FAKE_Q0, fake_core, fake_limits};
    use crate::safety::SafetyLimits;
    use shared_types::CommandMode;
    use std::sync::atomic::AtomicU32;

    const TOKEN: u64 = 42;
    const Q0: [f64; 6] = FAKE_Q0;

    fn core(dry_run: bool) -> BridgeCore<FakeArm> {
        fake_core(50.0, TOKEN, dry_run)
    }

    fn torque(seq: u64, u: f64) -> Command {
        let mut c = Command::ZERO;
        c.seq = seq;
        c.token = TOKEN;
        c.n_joints = 6;
        c.u[..6].fill(u);
        c
    }

    /// One cycle at `k` · 10 ms, with `cmd` received.
    fn cycle(
        c: &mut BridgeCore<FakeArm>,
        k: u64,
        cmd: Option<Command>,
    ) -> (Option<PlantState>, Decision) {
        let now = k * PERIOD_NS;
        let st = c.read(now);
        if let Some(mut cmd) = cmd {
            cmd.stamp_ns = now;
            c.on_command(&cmd, now);
        }
        (st, c.act(now, ExternalFlags::default()))
    }

    #[test]
    fn torques_reach_the_arm_in_torque_mode_and_a_stale_controller_ends_it() {
        let mut c = core(false);
        c.start().unwrap();
        let (st, d) = cycle(&mut c, 0, Some(torque(0, 0.5)));
        let st = st.unwrap();
        assert!(StateFlags(st.flags).has(StateFlags::HOLD));
        assert!(
            StateFlags(st.flags).has(StateFlags::TORQUE_MEASURED | StateFlags::GRAVITY_COMPENSATED)
        );
        assert!(!StateFlags(st.flags).has(StateFlags::SIMULATED));
        assert_eq!((st.seq, st.n_joints, st.q[1]), (0, 6, 3.1));
        assert_eq!(d, Decision::EnterTorque);
        assert_eq!(
            (c.arm().mode, c.arm().sends, c.arm().switches),
            (ArmMode::Torque, 1, (1, 1))
        );
        let (st, d) = cycle(&mut c, 1, Some(torque(1, -0.25)));
        let st = st.unwrap();
        assert!(!StateFlags(st.flags).has(StateFlags::HOLD));
        assert_eq!(st.tau[0], 0.5, "the measured torque is the arm's");
        assert_eq!(d, Decision::Torque);
        for k in 2..=6 {
            assert_eq!(
                cycle(&mut c, k, None).1,
                Decision::Torque,
                "{k}: {:?}",
                c.safety().counts().recorded_events().collect::<Vec<_>>()
            );
        }
        assert_eq!(cycle(&mut c, 7, None).1, Decision::ToPosition);
        assert_eq!(c.arm().mode, ArmMode::Position);
        assert_eq!(c.arm().sends, 7);
        assert_eq!(c.arm().max_abs_tau[0], 0.5);
        let s = c.summary(&ServeSettings::default());
        assert_eq!(s["periods"], 8);
        assert_eq!(s["commands_received"], 2);
        assert_eq!(s["commands_applied"], 2);
        assert_eq!(s["torque_mode_entries"], 1);
        assert_eq!(s["torque_cycles"], 7);
        assert_eq!(s["safety_events"]["stale_command"], 1);
        assert_eq!(s["safety_events_total"], 1);
        assert_eq!(s["safety_event_list"][0]["cause"], "stale_command");
        assert_eq!(s["safety_event_list"][0]["cycle"], 7);
        assert_eq!(s["max_abs_torque_sent"][0], 0.5);
        assert_eq!(s["position_switches"], 2);
        assert_eq!(s["would_send"], 0);
    }

    #[test]
    fn a_dry_run_checks_and_counts_but_never_leaves_position_mode() {
        let mut c = core(true);
        c.start().unwrap();
        for k in 0..20 {
            let (st, d) = cycle(&mut c, k, Some(torque(k, 1.0)));
            assert!(StateFlags(st.unwrap().flags).has(StateFlags::HOLD));
            assert_eq!(
                d,
                if k == 0 {
                    Decision::EnterTorque
                } else {
                    Decision::Torque
                }
            );
        }
        // A command beyond the limit: refused, an event, as it would be for real.
        let (_, d) = cycle(&mut c, 20, Some(torque(20, 11.0)));
        assert_eq!(d, Decision::ToPosition);
        let (st, _) = cycle(&mut c, 21, None);
        assert!(StateFlags(st.unwrap().flags).has(StateFlags::COMMAND_REJECTED));
        let a = c.arm();
        assert_eq!(
            (a.mode, a.sends, a.switches.1),
            (ArmMode::Position, 0, 0),
            "never a torque, never torque mode"
        );
        let s = c.summary(&ServeSettings {
            dry_run: true,
            ..ServeSettings::default()
        });
        assert_eq!(s["dry_run"], true);
        assert_eq!(s["would_send"], 20);
        assert_eq!(s["would_enter_torque_mode"], 1);
        assert_eq!(s["torque_mode_entries"], 0);
        assert_eq!(s["max_abs_torque_would_send"][3], 1.0);
        assert_eq!(s["max_abs_torque_sent"][3], 0.0);
        assert_eq!(s["refused_torque_limit"], 1);
        assert_eq!(s["safety_events"]["torque_limit"], 1);
    }

    #[test]
    fn a_failed_read_switches_to_position_mode_and_ends_the_run() {
        let mut c = core(false);
        c.arm_mut().fail_read_from = Some((3, 1011));
        for k in 0..3 {
            assert!(cycle(&mut c, k, Some(torque(k, 0.1))).0.is_some());
        }
        assert_eq!(c.arm().mode, ArmMode::Torque);
        let (st, d) = cycle(&mut c, 3, Some(torque(3, 0.1)));
        assert!(st.is_none(), "no state from a failed read");
        assert_eq!(d, Decision::ToPosition);
        assert_eq!(c.arm().mode, ArmMode::Position);
        let e = c.fatal().unwrap();
        assert_eq!((e.call, e.code), ("GetAngularPosition", 1011));
        assert_eq!(c.safety().counts().events_of(Cause::VendorError), 1);
    }

    #[test]
    fn the_summary_records_the_real_switch_of_each_event() {
        let mut c = core(false);
        c.start().unwrap();
        cycle(&mut c, 0, Some(torque(0, 0.1)));
        // Stale at cycle 6 (60 ms > 50 ms): detected and switched in that cycle.
        for k in 1..=6 {
            cycle(&mut c, k, None);
        }
        assert_eq!(c.last_decision(), Decision::ToPosition);
        let t0 = monotonic_ns();
        let s = c.summary(&ServeSettings::default());
        let e = &s["safety_event_list"][0];
        assert_eq!(e["cause"], "stale_command");
        assert_eq!(
            (e["cycle"].as_u64(), e["switch_cycle"].as_u64()),
            (Some(6), Some(6))
        );
        assert_eq!(e["cause_ns"].as_u64(), Some(6 * PERIOD_NS));
        let sw = e["switch_ns"].as_u64().unwrap();
        assert!(sw > 0 && sw <= t0, "CLOCK_MONOTONIC of the switch: {sw}");
        // An event whose switch failed every time has none.
        let mut c = core(false);
        cycle(&mut c, 0, Some(torque(0, 0.1)));
        c.arm_mut().fail_position_switches = 100;
        let (_, d) = cycle(&mut c, 1, Some(torque(1, 99.0)));
        assert_eq!(d, Decision::ToPosition);
        let s = c.summary(&ServeSettings::default());
        let e = &s["safety_event_list"][0];
        assert_eq!(
            (e["cause"].as_str(), e["cycle"].as_u64()),
            (Some("torque_limit"), Some(1))
        );
        assert!(
            e["switch_cycle"].is_null() && e["switch_ns"].is_null(),
            "{e}"
        );
    }

    #[test]
    fn a_failed_switch_to_position_mode_zeroes_the_torque_and_is_retried() {
        let mut c = core(false);
        cycle(&mut c, 0, Some(torque(0, 0.5)));
        assert_eq!(c.arm().mode, ArmMode::Torque);
        c.arm_mut().fail_position_switches = 2;
        let sends = c.arm().sends;
        // An over-limit command: leave torque mode; the switch fails twice, then works.
        let (_, d) = cycle(&mut c, 1, Some(torque(1, 99.0)));
        assert_eq!(d, Decision::ToPosition);
        assert_eq!(c.arm().mode, ArmMode::Position);
        assert_eq!(c.arm().sends, sends + 1, "one command between the attempts");
        assert_eq!(c.arm().last_sent[..6], [0.0; 6], "all zeros");
        let s = c.summary(&ServeSettings::default());
        assert_eq!(s["position_switch_failures"], 2);
        assert_eq!(s["position_switches"], 1);
        assert_eq!(s["safety_events"]["vendor_error"], 1, "{s}");
        assert_eq!(c.fatal().map(|e| e.code), Some(1022), "the run ends");
        // Both events of the cycle carry the switch the retry made.
        let list = s["safety_event_list"].as_array().unwrap();
        assert_eq!(list.len(), 2);
        assert!(list.iter().all(|e| e["switch_cycle"] == 1), "{list:?}");
        // A switch that always fails: SWITCH_ATTEMPTS attempts, one zero command.
        let mut c = core(false);
        cycle(&mut c, 0, Some(torque(0, 0.5)));
        c.arm_mut().fail_position_switches = 100;
        let sends = c.arm().sends;
        cycle(&mut c, 1, Some(torque(1, 99.0)));
        assert_eq!(
            c.counts().position_switch_failures,
            u64::from(SWITCH_ATTEMPTS)
        );
        assert_eq!(c.arm().sends, sends + 1);
        assert_eq!(c.arm().tau[..6], [0.0; 6], "no torque in force");
    }

    #[test]
    fn no_zero_command_to_a_device_that_is_gone() {
        struct Gone(FakeArm);
        impl Arm for Gone {
            fn joints(&self) -> usize {
                self.0.joints()
            }
            fn read(&mut self, out: &mut ArmReading) -> Result<(), VendorError> {
                self.0.read(out)
            }
            fn send_torques(&mut self, tau: &[f64]) -> Result<(), VendorError> {
                self.0.send_torques(tau)
            }
            fn set_mode(&mut self, mode: ArmMode) -> Result<(), VendorError> {
                if mode == ArmMode::Position && self.0.sends > 0 {
                    return Err(VendorError {
                        call: "SwitchTrajectoryTorque",
                        code: kinova_api::ERROR_LIBUSB_NO_DEVICE,
                    });
                }
                self.0.set_mode(mode)
            }
            fn mode(&mut self) -> Result<ArmMode, VendorError> {
                self.0.mode()
            }
            fn step(&mut self) -> Option<Result<(), VendorError>> {
                None
            }
        }
        let chain = robot_model::builtin::load("jaco2")
            .unwrap()
            .fixed_chain()
            .unwrap();
        let safety = Safety::new(SafetyLimits::new(&fake_limits(50.0), chain).unwrap(), TOKEN);
        let mut c = BridgeCore::new(Gone(FakeArm::new(6, &Q0)), safety, false, false);
        c.read(0);
        let mut cmd = torque(0, 0.5);
        c.on_command(&cmd, 0);
        assert_eq!(c.act(0, ExternalFlags::default()), Decision::EnterTorque);
        c.read(PERIOD_NS);
        cmd = torque(1, 99.0);
        c.on_command(&cmd, PERIOD_NS);
        assert_eq!(
            c.act(PERIOD_NS, ExternalFlags::default()),
            Decision::ToPosition
        );
        assert_eq!(
            c.counts().position_switch_failures,
            u64::from(SWITCH_ATTEMPTS)
        );
        assert_eq!(c.arm().0.sends, 1, "no zero command after 1011");
    }

    #[test]
    fn the_guard_retries_a_failed_switch() {
        let calls = Arc::new(AtomicU32::new(0));
        let k = calls.clone();
        let engage: Engage = Arc::new(move || {
            if k.fetch_add(1, Ordering::SeqCst) < 2 {
                1022
            } else {
                kinova_api::NO_ERROR_KINOVA
            }
        });
        assert_eq!(
            engage_with_retries(&engage),
            (kinova_api::NO_ERROR_KINOVA, 3)
        );
        calls.store(0, Ordering::SeqCst);
        drop(PositionGuard::new(engage.clone()));
        assert_eq!(calls.load(Ordering::SeqCst), 3);
        let never: Engage = Arc::new(|| 1022);
        assert_eq!(engage_with_retries(&never), (1022, SWITCH_ATTEMPTS));
    }

    #[test]
    fn leaving_torque_mode_at_the_end_is_a_switch_not_an_event() {
        let mut c = core(false);
        cycle(&mut c, 0, Some(torque(0, 0.5)));
        cycle(&mut c, 1, Some(torque(1, 0.5)));
        assert_eq!(c.arm().mode, ArmMode::Torque);
        c.leave_torque_mode();
        assert_eq!(c.arm().mode, ArmMode::Position);
        assert_eq!(c.safety().mode(), ArmMode::Position);
        let s = c.summary(&ServeSettings::default());
        assert_eq!(
            (s["position_switches"].as_u64(), s["end_switches"].as_u64()),
            (Some(1), Some(1))
        );
        assert_eq!(s["safety_events_total"], 0);
        // In position mode already: nothing.
        c.leave_torque_mode();
        assert_eq!(c.counts().position_switches, 1);
    }

    #[test]
    fn a_link_failure_at_start_up_exits_2() {
        let e = start_up(ServeError::Link("cannot create publisher".into()));
        assert_eq!(e.exit_code(), 2);
        assert_eq!(
            e.to_string(),
            "cannot start serving on the link: cannot create publisher"
        );
        assert_eq!(ServeError::Link("x".into()).exit_code(), 1, "mid-run: 1");
    }

    #[test]
    fn the_firmware_leaving_torque_mode_stops_the_torques() {
        let mut c = core(false);
        c.arm_mut().firmware_switch_at = Some(4);
        for k in 0..4 {
            cycle(&mut c, k, Some(torque(k, 0.1)));
        }
        let sends = c.arm().sends;
        assert_eq!(sends, 4);
        for k in 4..30 {
            let (st, d) = cycle(&mut c, k, Some(torque(k, 0.1)));
            assert!(StateFlags(st.unwrap().flags).has(StateFlags::HOLD) || k == 4);
            assert_ne!(d, Decision::Torque);
        }
        assert_eq!(c.arm().sends, sends, "no more torques");
        assert_eq!(c.safety().counts().firmware_switches, 1);
        assert!(c.fatal().is_none(), "not a vendor error: the run goes on");
    }

    #[test]
    fn a_hold_command_and_untrusted_commands() {
        let mut c = core(false);
        cycle(&mut c, 0, Some(torque(0, 0.1)));
        let mut hold = torque(1, 0.0);
        hold.mode = CommandMode::Hold as u32;
        assert_eq!(cycle(&mut c, 1, Some(hold)).1, Decision::ToPosition);
        let mut other = torque(2, 0.1);
        other.token = 7;
        assert_eq!(cycle(&mut c, 2, Some(other)).1, Decision::StayPosition);
        let s = c.summary(&ServeSettings::default());
        assert_eq!(s["hold_commands"], 1);
        assert_eq!(s["commands_untrusted"], 1);
        assert_eq!(s["first_untrusted"]["token"], 7);
        assert_eq!(s["safety_events_total"], 0);
    }

    /// Robust under `cargo test` (tests in parallel threads of one process): each guard
    /// removes only its own switch, so another test's guard cannot disarm this one; another
    /// test's panic may only add hook calls, never remove them (hence the lower bounds).
    #[test]
    fn the_guard_switches_to_position_mode_on_drop_and_on_a_panic() {
        static CALLS: AtomicU32 = AtomicU32::new(0);
        let engage: Engage = Arc::new(|| {
            CALLS.fetch_add(1, Ordering::SeqCst);
            kinova_api::NO_ERROR_KINOVA
        });
        drop(PositionGuard::new(engage.clone()));
        assert_eq!(CALLS.load(Ordering::SeqCst), 1, "the drop engaged");
        let g = PositionGuard::new(engage);
        // Another guard coming and going does not disarm this one.
        drop(PositionGuard::new(Arc::new(|| kinova_api::NO_ERROR_KINOVA)));
        let panics_before = panics();
        let r = std::thread::spawn(|| panic!("a panic on another thread")).join();
        assert!(r.is_err());
        assert!(CALLS.load(Ordering::SeqCst) >= 2, "the hook engaged");
        assert!(panics() > panics_before, "the hook counted the panic");
        let before = CALLS.load(Ordering::SeqCst);
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
            let _g = g;
            panic!("unwinding through the guard");
        }));
        assert!(r.is_err());
        // The hook, then the guard's drop on unwind.
        assert!(CALLS.load(Ordering::SeqCst) >= before + 2);
        // Gone with its guard: a later panic does not call it.
        let after = CALLS.load(Ordering::SeqCst);
        let _ = std::thread::spawn(|| panic!("no guard of ours")).join();
        assert_eq!(
            CALLS.load(Ordering::SeqCst),
            after,
            "the dropped guard's switch was removed"
        );
    }

    #[test]
    fn a_panic_ends_the_run_first_among_the_flags() {
        let c = core(false);
        let flags = ExternalFlags {
            panic: true,
            shutdown: true,
            ..ExternalFlags::default()
        };
        assert_eq!(end_of(&c, flags, false), Some(EndReason::Panic));
        assert_eq!(EndReason::Panic.as_str(), "panic");
        assert_eq!(end_of(&c, ExternalFlags::default(), false), None);
        // The cycle records it as a safety cause, in the summary.
        let mut c = core(false);
        c.start().unwrap();
        c.act(10_000_000, flags);
        let s = c.summary(&ServeSettings::default());
        assert_eq!(s["safety_events"]["panic"], 1, "{s}");
    }

    #[test]
    fn summary_files_are_written_atomically() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("summary.json");
        write_atomically(&p, "{\"a\":1}\n").unwrap();
        write_atomically(&p, "{\"a\":2}\n").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "{\"a\":2}\n");
        assert_eq!(
            std::fs::read_dir(d.path()).unwrap().count(),
            1,
            "no temporary left"
        );
    }
}

#[cfg(test)]
mod link_tests_support {
    use super::*;
    use crate::fake::FakeArm;

    pub const TOKEN: u64 = 99;

    pub fn core(stale_ms: f64) -> BridgeCore<FakeArm> {
        crate::fake::fake_core(stale_ms, TOKEN, false)
    }

    /// `serve`, then [`BridgeCore::close`] (as the binary does after writing its summary).
    pub fn serve_and_close(
        core: BridgeCore<FakeArm>,
        settings: &ServeSettings,
        engage: Engage,
    ) -> Result<BridgeCore<FakeArm>, ServeError> {
        serve(core, &description(), settings, engage).map(|mut c| {
            c.close();
            c
        })
    }

    pub fn description() -> RobotDescription {
        robot_model::builtin::load("jaco2")
            .unwrap()
            .description()
            .unwrap()
    }
}

#[cfg(test)]
mod link_tests {
    use super::link_tests_support::*;
    use super::*;
    use shared_types::link::unique_prefix;
    use std::time::Instant;

    fn wait_for(what: &str, mut f: impl FnMut() -> bool) {
        let t0 = Instant::now();
        while !f() {
            assert!(t0.elapsed() < Duration::from_secs(30), "{what} never came");
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// A controller on the link: answers every state with a trusted command.
    struct Controller {
        states: shared_types::link::Sub<PlantState>,
        commands: shared_types::link::Pub<Command>,
        robot: shared_types::link::Sub<RobotDescription>,
        seq: u64,
        last: Option<PlantState>,
        _link: Link,
    }

    impl Controller {
        fn open(prefix: &str) -> Self {
            let link = Link::open(prefix, "controller").unwrap();
            Self {
                states: link.subscriber().unwrap(),
                commands: link.publisher().unwrap(),
                robot: link.subscriber().unwrap(),
                seq: 0,
                last: None,
                _link: link,
            }
        }
        /// Answers the states received so far; returns how many.
        fn answer(&mut self, token: u64) -> usize {
            let mut n = 0;
            while let Some(st) = self.states.receive_quiet().unwrap() {
                let mut c = Command::ZERO;
                c.seq = self.seq;
                c.state_seq = st.seq;
                c.stamp_ns = monotonic_ns();
                c.token = token;
                c.n_joints = 6;
                c.u[..6].fill(0.2);
                self.commands.send(&c).unwrap();
                self.seq += 1;
                self.last = Some(st);
                n += 1;
            }
            n
        }
    }

    #[test]
    fn serve_publishes_states_and_the_robot_takes_trusted_commands_and_stops_on_request() {
        let prefix = unique_prefix("bridge_serve");
        let settings = ServeSettings {
            prefix: prefix.clone(),
            duration_s: Some(60.0),
            ..ServeSettings::default()
        };
        let engaged = Arc::new(AtomicBool::new(false));
        let e = engaged.clone();
        let engage: Engage = Arc::new(move || {
            e.store(true, Ordering::SeqCst);
            kinova_api::NO_ERROR_KINOVA
        });
        let mut ctl = Controller::open(&prefix);
        let s2 = settings.clone();
        let t = std::thread::spawn(move || serve_and_close(core(500.0), &s2, engage));
        // The description comes as history.
        wait_for("the robot description", || {
            ctl.robot
                .receive_quiet()
                .unwrap()
                .is_some_and(|d| d.n_joints == 6)
        });
        let mut answered = 0;
        let mut torque_states = 0;
        wait_for("states out of hold", || {
            let before = ctl.seq;
            answered += ctl.answer(TOKEN);
            if ctl.seq > before
                && let Some(st) = ctl.last
                && !StateFlags(st.flags).has(StateFlags::HOLD)
            {
                torque_states += 1;
            }
            torque_states >= 20
        });
        // An untrusted publisher does not stop anything.
        ctl.answer(TOKEN + 1);
        crate::stop::request_stop(&prefix, Duration::from_secs(30)).unwrap();
        let core = t.join().unwrap().unwrap();
        assert!(
            engaged.load(Ordering::SeqCst),
            "the guard engaged position mode"
        );
        let c = core.counts();
        assert_eq!(c.end, EndReason::Stop);
        assert!(c.failure.is_none());
        assert_eq!(core.arm().mode, ArmMode::Position);
        let s = core.safety().counts();
        assert!(s.commands_accepted >= 20 && s.torque_entries == 1, "{s:?}");
        assert_eq!(s.events_of(Cause::UserStop), 1);
        assert!(core.arm().sends >= 20);
        assert!(c.states_published >= answered as u64);
        let summary = core.summary(&settings);
        assert_eq!(summary["end"], "stop");
        assert!(summary["work_max_us"].as_f64().unwrap() > 0.0);
    }

    #[test]
    fn at_the_end_of_the_duration_the_cycle_leaves_torque_mode() {
        let prefix = unique_prefix("bridge_duration");
        let settings = ServeSettings {
            prefix: prefix.clone(),
            duration_s: Some(1.5),
            ..ServeSettings::default()
        };
        // The guard's switch is not the arm's: only the cycle can put the FakeArm in position
        // mode.
        let engage: Engage = Arc::new(|| kinova_api::NO_ERROR_KINOVA);
        let mut ctl = Controller::open(&prefix);
        let s2 = settings.clone();
        let t = std::thread::spawn(move || serve_and_close(core(30_000.0), &s2, engage));
        while !t.is_finished() {
            ctl.answer(TOKEN);
            std::thread::sleep(Duration::from_millis(2));
        }
        let core = t.join().unwrap().unwrap();
        assert_eq!(core.counts().end, EndReason::Duration);
        assert_eq!(
            core.safety().counts().torque_entries,
            1,
            "it was in torque mode"
        );
        assert_eq!(core.arm().mode, ArmMode::Position);
        assert_eq!(core.counts().end_switches, 1);
        assert_eq!(core.safety().counts().events_total(), 0);
    }

    #[test]
    fn stop_returns_after_the_bridge_closed_its_core() {
        let prefix = unique_prefix("bridge_stop_summary");
        let settings = ServeSettings {
            prefix: prefix.clone(),
            duration_s: Some(60.0),
            ..ServeSettings::default()
        };
        let engage: Engage = Arc::new(|| kinova_api::NO_ERROR_KINOVA);
        let written = Arc::new(AtomicBool::new(false));
        let w = written.clone();
        let s2 = settings.clone();
        let t = std::thread::spawn(move || {
            let mut c = serve(core(500.0), &description(), &s2, engage).unwrap();
            // As the binary: the summary is written after `serve` returns.
            std::thread::sleep(Duration::from_millis(300));
            w.store(true, Ordering::SeqCst);
            c.close();
            c
        });
        let watcher = Link::open(&prefix, "watcher").unwrap();
        let states: shared_types::link::Sub<PlantState> = watcher.subscriber().unwrap();
        wait_for("a state", || matches!(states.receive_quiet(), Ok(Some(_))));
        crate::stop::request_stop(&prefix, Duration::from_secs(30)).unwrap();
        assert!(
            written.load(Ordering::SeqCst),
            "stop returned before the summary"
        );
        assert_eq!(t.join().unwrap().counts().end, EndReason::Stop);
    }

    #[test]
    fn the_controller_vanishing_is_noticed_off_the_cycle_before_the_stale_time() {
        let prefix = unique_prefix("bridge_gone");
        let settings = ServeSettings {
            prefix: prefix.clone(),
            duration_s: Some(60.0),
            ..ServeSettings::default()
        };
        let engage: Engage = Arc::new(|| kinova_api::NO_ERROR_KINOVA);
        let mut ctl = Controller::open(&prefix);
        let s2 = settings.clone();
        // A stale time far beyond the test: only the side thread can end torque mode.
        let t = std::thread::spawn(move || serve_and_close(core(30_000.0), &s2, engage));
        wait_for("torque mode", || {
            ctl.answer(TOKEN);
            ctl.last
                .is_some_and(|st| !StateFlags(st.flags).has(StateFlags::HOLD))
        });
        let t_gone = Instant::now();
        drop(ctl);
        let watcher = Link::open(&prefix, "watcher").unwrap();
        let states: shared_types::link::Sub<PlantState> = watcher.subscriber().unwrap();
        wait_for(
            "a state in hold",
            || matches!(states.receive_quiet(), Ok(Some(st)) if StateFlags(st.flags).has(StateFlags::HOLD)),
        );
        assert!(t_gone.elapsed() < Duration::from_secs(10));
        crate::stop::request_stop(&prefix, Duration::from_secs(30)).unwrap();
        let core = t.join().unwrap().unwrap();
        let s = core.safety().counts();
        assert_eq!(s.events_of(Cause::ControllerGone), 1, "{s:?}");
        assert_eq!(s.events_of(Cause::StaleCommand), 0);
        assert_eq!(core.arm().mode, ArmMode::Position);
    }
}

#[cfg(test)]
mod lockstep_tests {
    use super::link_tests_support::*;
    use super::*;
    use shared_types::link::lockstep::{Participant, WaitSettings};
    use shared_types::link::unique_prefix;
    use shared_types::lockstep::participant;

    #[test]
    fn in_lockstep_each_tick_ends_with_a_step_and_a_leaving_controller_ends_torque_mode() {
        let prefix = unique_prefix("bridge_lockstep");
        let settings = ServeSettings {
            prefix: prefix.clone(),
            clock: ClockMode::Sim,
            duration_s: Some(120.0),
            ..ServeSettings::default()
        };
        let engage: Engage = Arc::new(|| kinova_api::NO_ERROR_KINOVA);
        let link = Link::open(&prefix, "controller").unwrap();
        let states: Sub<PlantState> = link.subscriber().unwrap();
        let commands: Pub<Command> = link.publisher().unwrap();
        let s2 = settings.clone();
        let mut arm_core = core(50.0);
        arm_core.arm_mut().stepped = true;
        let t = std::thread::spawn(move || serve_and_close(arm_core, &s2, engage));
        let mut p = Participant::open(
            &link,
            participant::CONTROLLER,
            PERIOD_NS,
            WaitSettings::default(),
        )
        .unwrap();
        let no = || false;
        let mut tick = p.join(&no).unwrap();
        assert_eq!((tick.seq, tick.sim_ns, tick.command_delay_ticks), (0, 0, 1));
        let mut seen = Vec::new();
        for k in 0..50u64 {
            // The state of the tick was published before it.
            let st = states.receive_quiet().unwrap().expect("the tick's state");
            assert!(StateFlags(st.flags).has(StateFlags::SIMULATED));
            assert_eq!(st.stamp_ns, tick.sim_ns);
            seen.push(StateFlags(st.flags).has(StateFlags::HOLD));
            let mut c = Command::ZERO;
            c.seq = k;
            c.state_seq = st.seq;
            c.stamp_ns = tick.sim_ns;
            c.token = TOKEN;
            c.n_joints = 6;
            c.u[..6].fill(0.1);
            commands.send(&c).unwrap();
            tick = p.advance(&no).unwrap();
            assert_eq!(tick.seq, k + 1);
        }
        assert!(seen[0] && !seen[1..].iter().any(|h| *h), "{seen:?}");
        p.leave();
        drop(p);
        crate::stop::request_stop(&prefix, Duration::from_secs(60)).unwrap();
        let core = t.join().unwrap().unwrap();
        let s = core.safety().counts();
        assert_eq!(s.torque_entries, 1);
        assert_eq!(s.commands_accepted, 50);
        assert_eq!(s.events_of(Cause::ControllerGone), 1, "{s:?}");
        assert_eq!(
            s.events_of(Cause::StaleCommand),
            0,
            "simulated time stood still"
        );
        assert_eq!(core.arm().mode, ArmMode::Position);
        // The probe at start-up, then one step per answered tick.
        assert_eq!(core.arm().steps, 1 + 50);
        assert_eq!(core.counts().end, EndReason::Stop);
    }

    #[test]
    fn in_lockstep_a_killed_controller_ends_torque_mode_without_waiting_for_the_timeout() {
        let prefix = unique_prefix("bridge_lockstep_kill");
        let settings = ServeSettings {
            prefix: prefix.clone(),
            clock: ClockMode::Sim,
            duration_s: Some(300.0),
            lockstep_timeout_s: 300.0,
            ..ServeSettings::default()
        };
        let engage: Engage = Arc::new(|| kinova_api::NO_ERROR_KINOVA);
        let link = Link::open(&prefix, "controller").unwrap();
        let states: Sub<PlantState> = link.subscriber().unwrap();
        let commands: Pub<Command> = link.publisher().unwrap();
        let s2 = settings.clone();
        let mut arm_core = core(50.0);
        arm_core.arm_mut().stepped = true;
        let t = std::thread::spawn(move || serve_and_close(arm_core, &s2, engage));
        let mut p = Participant::open(
            &link,
            participant::CONTROLLER,
            PERIOD_NS,
            WaitSettings::default(),
        )
        .unwrap();
        let no = || false;
        let mut tick = p.join(&no).unwrap();
        for k in 0..20u64 {
            let st = states.receive_quiet().unwrap().expect("the tick's state");
            let mut c = Command::ZERO;
            c.seq = k;
            c.state_seq = st.seq;
            c.stamp_ns = tick.sim_ns;
            c.token = TOKEN;
            c.n_joints = 6;
            c.u[..6].fill(0.1);
            commands.send(&c).unwrap();
            tick = p.advance(&no).unwrap();
        }
        // Killed: no leave, its ports vanish.
        let t_kill = std::time::Instant::now();
        drop(p);
        drop(commands);
        let core = t.join().unwrap().unwrap();
        assert!(
            t_kill.elapsed() < Duration::from_secs(60),
            "acted on after {:?}, not at the lockstep timeout",
            t_kill.elapsed()
        );
        assert_eq!(core.counts().end, EndReason::Lockstep);
        assert!(
            core.counts()
                .failure
                .as_deref()
                .is_some_and(|f| f.contains("vanished")),
            "{:?}",
            core.counts().failure
        );
        let s = core.safety().counts();
        assert_eq!(s.torque_entries, 1);
        assert_eq!(s.events_of(Cause::ControllerGone), 1, "{s:?}");
        assert_eq!(core.arm().mode, ArmMode::Position);
        let e = s.recorded_events().next().unwrap();
        assert!(e.switch_cycle.is_some(), "{e:?}");
    }

    #[test]
    fn lockstep_is_refused_without_a_stepped_clock() {
        let settings = ServeSettings {
            prefix: unique_prefix("bridge_nostep"),
            clock: ClockMode::Sim,
            ..ServeSettings::default()
        };
        let engage: Engage = Arc::new(|| kinova_api::NO_ERROR_KINOVA);
        let e = serve(core(50.0), &description(), &settings, engage).unwrap_err();
        assert!(matches!(e, ServeError::NoSteppedClock), "{e}");
        assert!(e.to_string().contains("ArmlearnStandInStep"), "{e}");
        assert_eq!(e.exit_code(), 2);
    }
}
