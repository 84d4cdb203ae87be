//! The fixed-rate loop: waits for each release time on the injected [`Clock`], runs one tick of the
//! [`Executor`] against an [`Io`], publishes, and keeps the timing record.
//!
//! Release times are `t0 + k·period`. A tick misses its deadline when it finishes after the next
//! release time; when the loop is more than a period late, the release times already past are
//! skipped (not run in a burst) and each counts as a missed deadline.
//!
//! Each policy step goes out on the step topic ([`Io::send_step`]) after the tick that took it.
//! With the learner gate on (simulated time), the tick also holds the plant's time still (a) until
//! the intake thread published that step (so the plant and the planner see step `t` before the
//! plant's next period, whatever the intake thread's timing), and (b) at a step of a planned
//! episode until its plan is there ([`Executor::waits_for_plan`]), at most `mpc.plan_wait_s` of
//! wall time per step ([`Executor::plan_wait_expired`]).

use shared_types::{ControlRequest, PlantState, StatusMsg, Zeroed};

use crate::clock::Clock;
use crate::io::{Io, IoError};
use crate::rt::executor::Executor;
use crate::rt::timing::TickTiming;

/// Link-error counts by direction.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkErrors {
    /// Receive failures.
    pub receive: u64,
    /// Send failures.
    pub send: u64,
    /// Full mailboxes to the intake thread: statuses dropped, plus ticks a finished record
    /// waited for an empty buffer.
    pub mailbox_full: u64,
    /// The last one.
    pub last: Option<IoError>,
}

/// The loop: clock, link, executor and timing.
pub struct Runner<C: Clock, L: Io> {
    /// The clock.
    pub clock: C,
    /// The link.
    pub io: L,
    /// The executor.
    pub exec: Executor,
    /// The timing record.
    pub timing: TickTiming,
    /// Link failures seen.
    pub link_errors: LinkErrors,
    next_release: u64,
    started: bool,
    state_buf: Box<PlantState>,
    req_buf: Box<ControlRequest>,
    status: Box<StatusMsg>,
    since_status: u64,
    learner_gate: bool,
    /// Wall time the current wait for a plan began \[ns\].
    plan_wait_since: Option<u64>,
    /// Wall time the tick held the clock still for plans, and the waits \[ns\].
    plan_waits: PlanWaits,
}

/// The waits for plans (simulated time), for the summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PlanWaits {
    /// Ticks that waited for a plan.
    pub ticks: u64,
    /// Wall time they waited \[ns\].
    pub wall_ns: u64,
    /// The longest wait of one tick \[ns\].
    pub max_ns: u64,
}

impl<C: Clock, L: Io> core::fmt::Debug for Runner<C, L> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Runner")
            .field("exec", &self.exec)
            .field("ticks", &self.timing.ticks)
            .finish()
    }
}

impl<C: Clock, L: Io> Runner<C, L> {
    /// A loop whose first release is one period from now.
    pub fn new(clock: C, io: L, exec: Executor) -> Self {
        Self {
            clock,
            io,
            exec,
            timing: TickTiming::default(),
            link_errors: LinkErrors::default(),
            next_release: 0,
            started: false,
            state_buf: PlantState::new_boxed(),
            req_buf: ControlRequest::new_boxed(),
            status: StatusMsg::new_boxed(),
            since_status: 0,
            learner_gate: false,
            plan_wait_since: None,
            plan_waits: PlanWaits::default(),
        }
    }

    /// Turns the learner gate on or off (off at first): while it is on, each tick, once the
    /// clock's wait is over, waits as long as the executor only waits for the learner
    /// ([`Executor::waits_for_learner`]), calling [`Clock::hold_still`] until that changes or it
    /// returns `false`. In simulated time (lockstep) this keeps the plant's time still while the
    /// learner computes, so a run does not depend on how fast the learner was; a real-time clock
    /// does not hold, so the gate costs it nothing.
    pub fn set_learner_gate(&mut self, on: bool) {
        self.learner_gate = on;
    }

    /// The waits for plans so far (simulated time; none in real time).
    pub fn plan_waits(&self) -> PlanWaits {
        self.plan_waits
    }

    /// The next release time [ns].
    pub fn next_release(&self) -> u64 {
        self.next_release
    }

    fn note(&mut self, r: Result<(), IoError>) {
        if let Err(e) = r {
            match e {
                IoError::Receive(_) => self.link_errors.receive += 1,
                IoError::Send(_) => self.link_errors.send += 1,
                IoError::MailboxFull(_) => self.link_errors.mailbox_full += 1,
            }
            self.link_errors.last = Some(e);
        }
    }

    /// Waits for the next release time and runs one tick.
    ///
    /// # Real-time
    /// Does not allocate or panic; blocks only in the clock's wait (and, with the learner gate
    /// on, in [`Clock::hold_still`]).
    pub fn tick(&mut self) {
        let period = self.exec.settings().wall_period_ns;
        if !self.started {
            self.started = true;
            self.next_release = self.clock.now_ns() + period;
        }
        let release = self.next_release;
        self.clock.sleep_until(release);
        let start = self.clock.now_ns();
        let lateness = start.saturating_sub(release);

        if self.learner_gate {
            while self
                .exec
                .waits_for_learner(self.io.request_waiting(), self.io.record_buffer_free())
            {
                if !self.clock.hold_still() {
                    break;
                }
            }
            self.wait_for_plan();
        }
        // A record left from the last tick goes before the step once a buffer is back, so the
        // tick the next attempt begins on does not depend on how fast the intake thread returned
        // one (a failed try is counted once, after the step).
        if self.io.record_buffer_free()
            && let Some(rec) = self.exec.pending_record_mut()
            && self.io.hand_over_episode(rec).is_ok()
        {
            self.exec.record_published();
        }
        // While a finished record waits for a buffer, requests wait too: a new episode would
        // record into the same buffer. With the gate on, a request also waits (in the mailbox)
        // while the plant still holds itself before it let go for the controller's own hold
        // (start-up): taken now it would only be refused as not ready, and taken when the plant
        // lets go it starts on the same tick whenever it arrived.
        while self.exec.pending_record().is_none()
            && !(self.learner_gate && self.exec.plant_holds_before_hold())
        {
            match self.io.next_request(&mut self.req_buf) {
                Ok(true) => self.exec.handle_request(&self.req_buf),
                Ok(false) => break,
                Err(e) => {
                    self.note(Err(e));
                    break;
                }
            }
        }
        let fresh = match self.io.latest_state(&mut self.state_buf) {
            Ok(f) => f,
            Err(e) => {
                self.note(Err(e));
                false
            }
        };
        self.exec.step(start, fresh.then_some(&*self.state_buf));
        let r = self.io.send_command(self.exec.command());
        self.note(r);
        if let Some(m) = self.exec.take_step() {
            let r = self.io.send_step(m);
            self.note(r);
        }
        if let Some(rec) = self.exec.pending_record_mut() {
            // Handed over by swapping buffers (no copy); when no empty buffer is back yet the
            // record stays pending and goes on a later tick.
            let r = self.io.hand_over_episode(rec);
            if r.is_ok() {
                self.exec.record_published();
            }
            self.note(r);
        }
        self.since_status += 1;
        let heartbeat = self.since_status >= self.exec.settings().status_every_ticks;
        if heartbeat || self.exec.take_mode_change() {
            self.since_status = 0;
            self.exec.fill_status(&mut self.status, start, &self.timing);
            let r = self.io.send_status(&self.status);
            self.note(r);
        }

        if self.learner_gate {
            // The step goes out before the plant's next period (the plant and the planner read
            // it there): simulated time stands still until the intake thread published it.
            while self.io.steps_pending() {
                if !self.clock.hold_still() {
                    break;
                }
            }
        }

        let end = self.clock.now_ns();
        let compute = end.saturating_sub(start);
        // Deadline: the next release time.
        let mut missed = u64::from(end > release + period);
        let mut next = release + period;
        let mut skipped = 0;
        if end > next {
            // Skip release times already past; each is a missed deadline.
            skipped = (end - next) / period;
            // `next` is now the latest release time already past: it runs late, not skipped.
            next += skipped * period;
            missed += skipped;
        }
        self.next_release = next;
        self.exec.note_deadline_misses(missed);
        self.timing.record(lateness, compute, missed, skipped);
    }

    /// The gate's wait for a plan (simulated time): while the executor only waits for the plan
    /// of its next step, holds the clock still, for at most `mpc.plan_wait_s` of wall time per
    /// step; then the step goes on with the gains in force and the episode waits no more. A
    /// control request (a `Stop`) ends the wait for this tick: it is taken now.
    fn wait_for_plan(&mut self) {
        let limit = self.exec.settings().plan_wait_ns;
        let mut began = None;
        while !self.io.request_waiting() && self.exec.waits_for_plan() {
            let now = shared_types::link::monotonic_ns();
            began.get_or_insert(now);
            let since = *self.plan_wait_since.get_or_insert(now);
            if now.saturating_sub(since) >= limit {
                self.exec.plan_wait_expired();
                break;
            }
            if !self.clock.hold_still() {
                break;
            }
        }
        if !self.exec.waits_for_plan() {
            self.plan_wait_since = None;
        }
        if let Some(b) = began {
            let w = shared_types::link::monotonic_ns().saturating_sub(b);
            self.plan_waits.ticks += 1;
            self.plan_waits.wall_ns += w;
            self.plan_waits.max_ns = self.plan_waits.max_ns.max(w);
        }
    }

    /// Runs `n` ticks, or until `stop()` returns true (checked every tick).
    pub fn run(&mut self, n: Option<u64>, stop: impl Fn() -> bool) {
        let mut k = 0u64;
        while n.is_none_or(|n| k < n) && !stop() {
            self.tick();
            k += 1;
        }
    }
}
