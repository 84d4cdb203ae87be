//! The policy slots: a lock-free hand-over of validated policies from the intake thread to the
//! tick.
//!
//! Four preallocated slots (4 × 2.9 MB), each `Free`, `Filling` (the intake copies and validates
//! a policy into it), `Ready` (validated, waiting for an episode boundary) or `Active` (the tick
//! runs it). The intake ([`PolicyIntake`], one per exchange) is the only writer of slot contents
//! and only touches `Free`/`Filling` slots; the tick ([`PolicySlots`]) only reads `Active` and
//! `Ready` slots and swaps by changing states with compare-and-swap, so no policy is ever copied
//! in the tick and no lock is shared with the non-real-time thread. When the intake looks for a
//! `Free` slot, at most three are taken: at most one `Ready` (the intake supersedes the older
//! one before it marks a new one ready) and one `Active`, or two for a moment while the tick
//! swaps (the new slot becomes `Active` before the old one is released). Four slots, so one is
//! always `Free`: with three, the intake could find none during a swap and refuse a valid policy.

use core::cell::UnsafeCell;
use core::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::Arc;

use shared_types::{PolicyLimits, PolicyMsg, PolicyRejected, Zeroed};

const FREE: u32 = 0;
const FILLING: u32 = 1;
const READY: u32 = 2;
const ACTIVE: u32 = 3;
const N_SLOTS: usize = 4;

/// The last rejection, as the status message carries it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rejection {
    /// The rejected policy's id.
    pub policy_id: u64,
    /// Why.
    pub reason: PolicyRejected,
}

struct Exchange {
    slots: [UnsafeCell<Box<PolicyMsg>>; N_SLOTS],
    state: [AtomicU32; N_SLOTS],
    ids: [AtomicU64; N_SLOTS],
    limits: PolicyLimits,
    accepted: AtomicU64,
    rejected: AtomicU64,
    // The last rejection: written by the intake, then `rejected` is bumped (Release); the tick
    // reads `rejected`, the fields, and `rejected` again (a seqlock with the counter as version).
    rej_id: AtomicU64,
    rej_code: AtomicU64,
    rej_a: AtomicU64,
    rej_b: AtomicU64,
    writing: AtomicU64,
}

// SAFETY: a slot's contents are written only by the single PolicyIntake while the slot is
// FILLING (which it acquired by CAS from FREE), and read by the single PolicySlots only while it
// is READY or ACTIVE; the state changes use Release/Acquire, so the accesses never overlap.
unsafe impl Sync for Exchange {}
unsafe impl Send for Exchange {}

/// The tick's side of the exchange.
pub struct PolicySlots {
    ex: Arc<Exchange>,
    active: Option<usize>,
    seen_rejected: u64,
}

/// The intake's side of the exchange (one per exchange; `Send`, so it can move to its thread).
pub struct PolicyIntake {
    ex: Arc<Exchange>,
    last_id: Option<u64>,
}

impl core::fmt::Debug for PolicySlots {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("PolicySlots")
            .field("active", &self.active)
            .finish()
    }
}
impl core::fmt::Debug for PolicyIntake {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("PolicyIntake")
            .field("last_id", &self.last_id)
            .finish()
    }
}

/// Makes an exchange for policies that must satisfy `limits` (allocates the four slots).
pub fn policy_exchange(limits: PolicyLimits) -> (PolicySlots, PolicyIntake) {
    let ex = Arc::new(Exchange {
        slots: core::array::from_fn(|_| UnsafeCell::new(PolicyMsg::new_boxed())),
        state: core::array::from_fn(|_| AtomicU32::new(FREE)),
        ids: core::array::from_fn(|_| AtomicU64::new(0)),
        limits,
        accepted: AtomicU64::new(0),
        rejected: AtomicU64::new(0),
        rej_id: AtomicU64::new(0),
        rej_code: AtomicU64::new(0),
        rej_a: AtomicU64::new(0),
        rej_b: AtomicU64::new(0),
        writing: AtomicU64::new(0),
    });
    (
        PolicySlots {
            ex: ex.clone(),
            active: None,
            seen_rejected: 0,
        },
        PolicyIntake { ex, last_id: None },
    )
}

impl PolicyIntake {
    /// Copies `msg` into a free slot, validates the copy (so a publisher cannot change it after
    /// the check), and marks it ready; an older ready policy is dropped. Returns the id, or why it
    /// was rejected (also posted for the status message).
    pub fn offer(&mut self, msg: &PolicyMsg) -> Result<u64, PolicyRejected> {
        let ex = &*self.ex;
        // Cannot fail (see the module's notes: at most three slots are taken); treated as not
        // accepted.
        let full = PolicyRejected::IdNotIncreasing {
            last: self.last_id.unwrap_or(0),
            got: msg.policy_id,
        };
        let Some((slot, state)) = ex.state.iter().enumerate().find(|(_, s)| {
            s.compare_exchange(FREE, FILLING, Ordering::Acquire, Ordering::Relaxed)
                .is_ok()
        }) else {
            return Err(full);
        };
        let (Some(cell), Some(id_store)) = (ex.slots.get(slot), ex.ids.get(slot)) else {
            state.store(FREE, Ordering::Release);
            return Err(full);
        };
        // SAFETY: the slot is FILLING, owned by this (single) intake.
        let dst: &mut PolicyMsg = unsafe { &mut *cell.get() };
        // SAFETY: both are valid PolicyMsg; copy in place (2.9 MB, never on the stack).
        unsafe { core::ptr::copy_nonoverlapping(msg as *const PolicyMsg, dst as *mut _, 1) };
        match dst.validate(&ex.limits, self.last_id) {
            Ok(()) => {
                let id = dst.policy_id;
                self.last_id = Some(id);
                id_store.store(id, Ordering::Relaxed);
                // An older ready policy is superseded (unless the tick just took it) before this
                // one is ready, so at most one slot is ever ready. The other order let the tick
                // take this policy and then, at its next boundary, the older one still ready.
                for (_, other) in ex.state.iter().enumerate().filter(|(i, _)| *i != slot) {
                    let _ =
                        other.compare_exchange(READY, FREE, Ordering::AcqRel, Ordering::Relaxed);
                }
                state.store(READY, Ordering::Release);
                ex.accepted.fetch_add(1, Ordering::Release);
                Ok(id)
            }
            Err(reason) => {
                let id = dst.policy_id;
                state.store(FREE, Ordering::Release);
                let (code, a, b) = reason.to_wire();
                // The seqlock's write side: the version bump must be visible before any field
                // (a release fence after it; a release operation would only order what precedes
                // it), so a reader that sees a new field also sees the bump and retries.
                ex.writing.fetch_add(1, Ordering::Relaxed);
                core::sync::atomic::fence(Ordering::Release);
                ex.rej_id.store(id, Ordering::Relaxed);
                ex.rej_code.store(u64::from(code), Ordering::Relaxed);
                ex.rej_a.store(a, Ordering::Relaxed);
                ex.rej_b.store(b, Ordering::Relaxed);
                ex.rejected.fetch_add(1, Ordering::Release);
                Err(reason)
            }
        }
    }
}

impl PolicySlots {
    /// The active policy, if any.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn active(&self) -> Option<&PolicyMsg> {
        let i = self.active?;
        let slot = self.ex.slots.get(i)?;
        // SAFETY: the slot is ACTIVE, so the intake never writes it.
        Some(unsafe { &**slot.get() })
    }

    /// The active policy's id (0: none).
    pub fn active_id(&self) -> u64 {
        self.active().map_or(0, |p| p.policy_id)
    }

    /// The newest ready policy's id, if any.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn ready_id(&self) -> Option<u64> {
        self.ex
            .state
            .iter()
            .zip(self.ex.ids.iter())
            .filter(|(s, _)| s.load(Ordering::Acquire) == READY)
            .map(|(_, id)| id.load(Ordering::Relaxed))
            .max()
    }

    /// Makes the ready policy `id` (or, with `None`, the newest ready one) active, releasing the
    /// previously active slot; returns whether the policy asked for is now active. Call only at
    /// an episode boundary.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic (a few compare-and-swaps; no copy).
    pub fn swap_to(&mut self, id: Option<u64>) -> bool {
        let want = match id {
            Some(w) => w,
            None => match self.ready_id() {
                Some(w) => w,
                None => return false,
            },
        };
        for i in 0..N_SLOTS {
            let (Some(st), Some(sid)) = (self.ex.state.get(i), self.ex.ids.get(i)) else {
                continue;
            };
            if st.load(Ordering::Acquire) == READY
                && sid.load(Ordering::Relaxed) == want
                && st
                    .compare_exchange(READY, ACTIVE, Ordering::AcqRel, Ordering::Relaxed)
                    .is_ok()
            {
                if let Some(old) = self.active.and_then(|o| self.ex.state.get(o)) {
                    old.store(FREE, Ordering::Release);
                }
                self.active = Some(i);
                // The slot may have been superseded and refilled between the id check and the
                // compare-and-swap (ABA): it is then a newer valid policy, active now, but not
                // the one asked for.
                return self.active_id() == want;
            }
        }
        false
    }

    /// Policies accepted so far.
    pub fn accepted(&self) -> u64 {
        self.ex.accepted.load(Ordering::Acquire)
    }

    /// Policies rejected so far.
    pub fn rejected(&self) -> u64 {
        self.ex.rejected.load(Ordering::Acquire)
    }

    /// The newest rejection not seen before, if any.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn take_rejection(&mut self) -> Option<Rejection> {
        let (n, r) = self.read_rejection()?;
        self.seen_rejected = n;
        r
    }

    /// The newest rejection not seen before, if any, without taking it (the next
    /// [`PolicySlots::take_rejection`] still returns it).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn peek_rejection(&self) -> Option<Rejection> {
        self.read_rejection().and_then(|(_, r)| r)
    }

    /// `(the rejection count, the rejection)` when a rejection not seen before can be read now.
    fn read_rejection(&self) -> Option<(u64, Option<Rejection>)> {
        let ex = &*self.ex;
        let n = ex.rejected.load(Ordering::Acquire);
        if n == self.seen_rejected {
            return None;
        }
        let w = ex.writing.load(Ordering::Acquire);
        if w != n {
            return None; // a rejection is being written; read it next tick
        }
        let id = ex.rej_id.load(Ordering::Relaxed);
        let code = ex.rej_code.load(Ordering::Relaxed) as u32;
        let a = ex.rej_a.load(Ordering::Relaxed);
        let b = ex.rej_b.load(Ordering::Relaxed);
        core::sync::atomic::fence(Ordering::Acquire);
        if ex.writing.load(Ordering::Relaxed) != w {
            return None; // overwritten while reading; read it next tick
        }
        Some((
            n,
            PolicyRejected::from_wire(code, a, b).map(|reason| Rejection {
                policy_id: id,
                reason,
            }),
        ))
    }
}

#[cfg(test)]
// Tests may panic: a failed unwrap is a failed test.
#[allow(clippy::unwrap_used, clippy::indexing_slicing)]
mod tests {
    use super::*;
    use shared_types::PolicyHeader;

    fn limits() -> PolicyLimits {
        PolicyLimits {
            token: 5,
            dx: 2,
            du: 1,
            horizon: Some(3),
            dt_ns: None,
            max_feedback: 100.0,
            max_feedforward: 100.0,
            ..PolicyLimits::shape_only(0, 0, 0, 0.0)
        }
    }

    fn policy(id: u64, token: u64) -> Box<PolicyMsg> {
        let mut p = PolicyMsg::new_boxed();
        p.reset(PolicyHeader {
            token,
            policy_id: id,
            condition: 0,
            horizon: 3,
            dx: 2,
            du: 1,
            dt: 0.05,
        });
        for t in 0..3 {
            p.set_noise_chol(t, 0, 0, 1.0);
        }
        p
    }

    #[test]
    fn a_policy_becomes_active_only_when_swapped_in() {
        let (mut slots, mut intake) = policy_exchange(limits());
        assert_eq!(intake.offer(&policy(1, 5)), Ok(1));
        assert_eq!(slots.active_id(), 0);
        assert_eq!(slots.ready_id(), Some(1));
        assert!(slots.swap_to(Some(1)));
        assert_eq!(slots.active_id(), 1);
        // Many more policies: never runs out of slots, newest wins.
        for id in 2..20 {
            intake.offer(&policy(id, 5)).unwrap();
        }
        assert_eq!(slots.ready_id(), Some(19));
        assert!(!slots.swap_to(Some(7)), "superseded policies are gone");
        assert!(slots.swap_to(None));
        assert_eq!(slots.active_id(), 19);
    }

    #[test]
    fn concurrent_offers_and_swaps_never_show_a_torn_policy() {
        let (mut slots, mut intake) = policy_exchange(limits());
        let n = 150u64;
        let producer = std::thread::spawn(move || {
            for id in 1..=n {
                let mut p = policy(id, 5);
                for t in 0..3 {
                    p.feedforward[t][0] = id as f64 * 0.5;
                    p.x_hat[t][1] = id as f64;
                }
                intake.offer(&p).unwrap();
            }
        });
        let mut last = 0;
        let mut swaps = 0;
        while last < n {
            assert!(
                !producer.is_finished() || slots.ready_id().is_some() || last == n,
                "the producer stopped early"
            );
            if slots.swap_to(None) {
                swaps += 1;
            }
            if let Some(p) = slots.active() {
                let id = p.policy_id;
                assert!(id >= last, "ids only increase");
                for t in 0..3 {
                    assert_eq!(p.feedforward[t][0], id as f64 * 0.5, "torn policy {id}");
                    assert_eq!(p.x_hat[t][1], id as f64, "torn policy {id}");
                }
                last = id;
            }
            std::hint::spin_loop();
        }
        producer.join().unwrap();
        assert!(swaps >= 1);
        assert_eq!(slots.accepted(), n);
    }

    #[test]
    fn offers_find_a_free_slot_while_the_tick_is_midway_through_a_swap() {
        let (mut slots, mut intake) = policy_exchange(limits());
        intake.offer(&policy(1, 5)).unwrap();
        assert!(slots.swap_to(Some(1)));
        intake.offer(&policy(2, 5)).unwrap();
        // The tick's compare-and-swap has made policy 2 active, and it has not yet released the
        // slot of policy 1: two slots are active.
        let ready = (0..N_SLOTS)
            .find(|&i| slots.ex.state[i].load(Ordering::Acquire) == READY)
            .unwrap();
        slots.ex.state[ready].store(ACTIVE, Ordering::Release);
        for id in 3..6 {
            assert_eq!(intake.offer(&policy(id, 5)), Ok(id), "policy {id}");
        }
        assert_eq!(slots.ready_id(), Some(5));
    }

    #[test]
    fn a_rejected_policy_is_reported_and_the_active_one_stays() {
        let (mut slots, mut intake) = policy_exchange(limits());
        intake.offer(&policy(1, 5)).unwrap();
        slots.swap_to(None);
        assert_eq!(intake.offer(&policy(2, 6)), Err(PolicyRejected::Untrusted));
        let peeked = slots.peek_rejection();
        assert_eq!(peeked.map(|r| r.policy_id), Some(2));
        assert_eq!(slots.peek_rejection(), peeked, "peeking takes nothing");
        assert_eq!(
            slots.take_rejection(),
            Some(Rejection {
                policy_id: 2,
                reason: PolicyRejected::Untrusted
            })
        );
        assert_eq!(slots.take_rejection(), None, "reported once");
        assert_eq!(slots.peek_rejection(), None);
        assert_eq!(slots.active_id(), 1);
        assert_eq!(slots.ready_id(), None);
        assert_eq!((slots.accepted(), slots.rejected()), (1, 1));
    }
}
