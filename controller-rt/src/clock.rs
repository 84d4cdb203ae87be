//! The injected clock: a monotonic real clock with a sleep-then-spin wait, and a manual clock for
//! tests (the simulated plant's clock is [`crate::lockstep::LockstepClock`]).

use std::cell::Cell;
use std::rc::Rc;

/// A monotonic time source the executor waits on.
pub trait Clock {
    /// Now [ns] on this clock.
    fn now_ns(&self) -> u64;
    /// Returns at `deadline_ns` or (unavoidably) a little later; returns at once if it has passed.
    fn sleep_until(&mut self, deadline_ns: u64);
    /// Called while the tick waits for the learner with the learner gate on
    /// ([`crate::Runner::set_learner_gate`]): keeps the clock where it is for a short while of
    /// wall time and returns whether to go on waiting. The default (real time: time cannot be
    /// held) returns `false` at once.
    fn hold_still(&mut self) -> bool {
        false
    }
}

/// `CLOCK_MONOTONIC` with a hybrid wait: an absolute `clock_nanosleep` until `spin_ns` before the
/// deadline, then a busy spin (timer wake-ups are ~50–100 µs late on this VM; the spin makes the
/// tick punctual to about a microsecond when the vCPU is not taken away).
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    /// How long before the deadline to stop sleeping and start spinning [ns].
    pub spin_ns: u64,
}

impl MonotonicClock {
    /// A clock that spins for the last `spin_ns` before each deadline.
    pub fn new(spin_ns: u64) -> Self {
        Self { spin_ns }
    }
}

impl Clock for MonotonicClock {
    /// # Real-time
    /// Does not allocate, block, or panic (a vDSO call).
    fn now_ns(&self) -> u64 {
        shared_types::link::monotonic_ns()
    }

    /// # Real-time
    /// Does not allocate or panic; sleeps in the kernel, then spins.
    fn sleep_until(&mut self, deadline_ns: u64) {
        loop {
            let now = self.now_ns();
            if now >= deadline_ns {
                return;
            }
            let left = deadline_ns - now;
            if left > self.spin_ns {
                let wake = deadline_ns - self.spin_ns;
                let ts = libc::timespec {
                    tv_sec: (wake / 1_000_000_000) as libc::time_t,
                    tv_nsec: (wake % 1_000_000_000) as libc::c_long,
                };
                // SAFETY: valid timespec; a null remainder is allowed with TIMER_ABSTIME.
                unsafe {
                    libc::clock_nanosleep(
                        libc::CLOCK_MONOTONIC,
                        libc::TIMER_ABSTIME,
                        &ts,
                        core::ptr::null_mut(),
                    );
                }
            } else {
                core::hint::spin_loop();
            }
        }
    }
}

/// A clock that only moves when told: `sleep_until` jumps to the deadline (plus any delay
/// scheduled with [`ManualClock::delay_next_wake`]); clones share the same time.
#[derive(Debug, Clone, Default)]
pub struct ManualClock {
    now: Rc<Cell<u64>>,
    delay: Rc<Cell<u64>>,
    work: Rc<Cell<u64>>,
}

impl ManualClock {
    /// A clock at `start_ns`.
    pub fn new(start_ns: u64) -> Self {
        let c = Self::default();
        c.now.set(start_ns);
        c
    }
    /// Moves time forward by `ns`.
    pub fn advance(&self, ns: u64) {
        self.now.set(self.now.get() + ns);
    }
    /// The next wake-up comes `ns` after its deadline (a late tick).
    pub fn delay_next_wake(&self, ns: u64) {
        self.delay.set(ns);
    }
    /// Every `now_ns` call after a wake-up advances time by `ns` (simulated compute time).
    pub fn set_work_per_read(&self, ns: u64) {
        self.work.set(ns);
    }
}

impl Clock for ManualClock {
    fn now_ns(&self) -> u64 {
        let t = self.now.get();
        self.now.set(t + self.work.get());
        t
    }
    fn sleep_until(&mut self, deadline_ns: u64) {
        let t = self.now.get().max(deadline_ns) + self.delay.take();
        self.now.set(t);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_clock_never_returns_before_the_deadline() {
        let mut c = MonotonicClock::new(100_000);
        for _ in 0..20 {
            let d = c.now_ns() + 300_000;
            c.sleep_until(d);
            assert!(c.now_ns() >= d);
        }
    }

    #[test]
    fn manual_clock_jumps_to_the_deadline_and_applies_a_scheduled_delay() {
        let mut c = ManualClock::new(10);
        c.sleep_until(100);
        assert_eq!(c.now_ns(), 100);
        c.delay_next_wake(7);
        c.sleep_until(200);
        assert_eq!(c.now_ns(), 207);
        c.sleep_until(50);
        assert_eq!(c.now_ns(), 207, "a passed deadline returns at once");
    }
}
