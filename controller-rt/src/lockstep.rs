//! Simulated time: the [`LockstepClock`], a [`Clock`] that is the simulated plant's
//! (`sim-plant serve --clock sim`), through the participant's end of the lockstep
//! ([`shared_types::link::lockstep::Participant`]).
//!
//! The plant publishes a tick (after the states due at its simulated time) and waits until
//! controller-rt answered it; so `now_ns` is the current tick's simulated time, and
//! `sleep_until(deadline)` answers ticks (`Done`) and waits for the next until the plant's time
//! reaches the deadline: one plant tick per executor tick, lateness 0, no deadline misses, and the
//! run goes as fast as both processes compute. While the tick waits for the learner (the learner
//! gate, [`crate::Runner::set_learner_gate`]), [`Clock::hold_still`] keeps the plant's time where
//! it is and tells the plant now and then that controller-rt is alive (`Waiting`), so the
//! learner's compute time does not move the arm and a seed fixes the whole run.
//!
//! This wait is the one exception to "the tick never blocks": it is the point of the lockstep. It
//! does not allocate (a `ppoll` on the event's socket, then `Listener::try_wait_one`: iceoryx2
//! 0.9.3's `timed_wait_one` allocates), and it gives up after the wall-clock timeout,
//! naming sim-plant ([`LockstepError::PlantSilent`]); the error is kept ([`LockstepClock::error`])
//! for the caller to end the run, and the clock stops advancing.

use std::time::Duration;

use shared_types::link::lockstep::{LockstepError, Participant, WaitSettings, WaitStats};
use shared_types::link::{Link, LinkError, monotonic_ns};
use shared_types::lockstep::{LockstepTick, participant};

use crate::clock::Clock;

/// Wall time each [`Clock::hold_still`] call sleeps.
const HOLD_SLEEP: Duration = Duration::from_micros(100);

/// What the lockstep cost, for the summary.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LockstepStats {
    /// The waits for the plant's ticks.
    pub wait: WaitStats,
    /// Wall time the tick held the plant's time still while waiting for the learner \[ns\].
    pub gated_ns: u64,
    /// Ticks that waited for the learner.
    pub gated_ticks: u64,
    /// Simulated time from the first tick to the current one \[ns\].
    pub sim_ns: u64,
}

/// The simulated plant's clock: controller-rt's end of the lockstep (participant
/// [`participant::CONTROLLER`]).
pub struct LockstepClock {
    p: Participant,
    stop: Box<dyn Fn() -> bool>,
    error: Option<LockstepError>,
    first_ns: Option<u64>,
    hold_since: Option<u64>,
    gated_ns: u64,
    gated_ticks: u64,
}

impl core::fmt::Debug for LockstepClock {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("LockstepClock")
            .field("participant", &self.p)
            .field("error", &self.error)
            .finish()
    }
}

impl LockstepClock {
    /// Opens the lockstep under `link`'s prefix for an executor ticking every `period_ns` of
    /// simulated time (the plant's ticks must have that period), waiting at most `timeout` of
    /// wall time for each tick; `stop()` (a shutdown request) interrupts a wait. Call
    /// [`LockstepClock::join`] before the first tick.
    pub fn open(
        link: &Link,
        period_ns: u64,
        timeout: Duration,
        stop: impl Fn() -> bool + 'static,
    ) -> Result<Self, LinkError> {
        let settings = WaitSettings {
            timeout,
            ..WaitSettings::default()
        };
        Ok(Self {
            p: Participant::open(link, participant::CONTROLLER, period_ns, settings)?,
            stop: Box::new(stop),
            error: None,
            first_ns: None,
            hold_since: None,
            gated_ns: 0,
            gated_ticks: 0,
        })
    }

    /// Joins the lockstep: says it is ready until the plant's first tick comes (that tick gets no
    /// command from this process) and returns it. Gives up after the timeout, naming the plant;
    /// a plant whose period is not the executor's is [`LockstepError::PeriodMismatch`].
    pub fn join(&mut self) -> Result<LockstepTick, LockstepError> {
        let t = self.p.join(&*self.stop)?;
        self.first_ns = Some(t.sim_ns);
        Ok(t)
    }

    /// Why the clock stopped advancing, if it did: the plant went silent, the link failed, or a
    /// shutdown interrupted a wait ([`LockstepError::Interrupted`]). The run should end.
    pub fn error(&self) -> Option<LockstepError> {
        self.error
    }

    /// The tick in progress (`None` before [`LockstepClock::join`]).
    pub fn current(&self) -> Option<LockstepTick> {
        self.p.current()
    }

    /// What the lockstep cost so far.
    pub fn stats(&self) -> LockstepStats {
        let holding = self
            .hold_since
            .map_or(0, |s| monotonic_ns().saturating_sub(s));
        let now = self.p.current().map_or(0, |t| t.sim_ns);
        LockstepStats {
            wait: self.p.stats(),
            gated_ns: self.gated_ns + holding,
            gated_ticks: self.gated_ticks,
            sim_ns: now.saturating_sub(self.first_ns.unwrap_or(now)),
        }
    }

    /// Leaves the lockstep (a clean exit, after the last command): the plant stops waiting for
    /// this process.
    pub fn leave(&mut self) {
        self.p.leave();
    }

    fn end_hold(&mut self) {
        if let Some(s) = self.hold_since.take() {
            self.gated_ns += monotonic_ns().saturating_sub(s);
        }
    }
}

impl Clock for LockstepClock {
    /// The current tick's simulated time \[ns\] (0 before the first).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    fn now_ns(&self) -> u64 {
        self.p.current().map_or(0, |t| t.sim_ns)
    }

    /// Answers the current tick and waits for the next, until the plant's time reaches
    /// `deadline_ns` (one tick when the executor's period is the plant's tick); on an error it
    /// keeps it ([`LockstepClock::error`]) and returns.
    ///
    /// # Real-time
    /// Does not allocate or panic; blocks until the plant's next tick, at most for the timeout.
    fn sleep_until(&mut self, deadline_ns: u64) {
        self.end_hold();
        while self.error.is_none() && self.now_ns() < deadline_ns {
            if let Err(e) = self.p.advance(&*self.stop) {
                self.error = Some(e);
            }
        }
    }

    /// Keeps the plant's time still for about 100 µs of wall time, telling the plant at most
    /// every 0.5 s that this process is alive; `false` after an error or on a shutdown request.
    ///
    /// # Real-time
    /// Does not allocate or panic; sleeps.
    fn hold_still(&mut self) -> bool {
        if self.error.is_some() || (self.stop)() {
            return false;
        }
        if self.hold_since.is_none() {
            self.hold_since = Some(monotonic_ns());
            self.gated_ticks += 1;
        }
        if let Err(e) = self.p.keep_alive() {
            self.error = Some(e);
            return false;
        }
        std::thread::sleep(HOLD_SLEEP);
        true
    }
}
