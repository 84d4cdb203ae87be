//! The policy slots: a lock-free hand-over of validated policies from the intake thread to the
//! tick.
//!
//! The hand-over itself is `handover::slots` (four preallocated slots of 2.9 MB, filled in place
//! by the intake and swapped in by the tick by compare-and-swap of slot states; see that module for
//! the protocol) and `handover::seqlock` (the last rejection, which the status message carries);
//! both are model-checked with loom (`handover/tests/loom.rs`). This module adds what is the
//! policies' own: the intake copies a policy into a free slot and validates the copy there (so a
//! publisher cannot change it after the check), and posts a rejection for the tick.
//!
//! Plans (MPC, `<prefix>/plan`) use a second exchange of the same kind ([`plan_exchange`]): its
//! own four slots, its own rejection seqlock and its own last id (plans have an id sequence of
//! their own). Its intake validates each plan with [`PolicyMsg::validate_plan`] against the
//! episode running, which the tick publishes through one more seqlock ([`PlanSlots::set_running`]:
//! the episode id, 0 when no planned episode runs, and the first step not yet started). The tick
//! may swap a plan in at any policy step ([`PolicySlots::swap_to`]), not only at a boundary.

use handover::seqlock::{self, seqlock};
use handover::slots::{self, OfferError, exchange};
use shared_types::{PolicyLimits, PolicyMsg, PolicyRejected, Zeroed};

/// The last rejection, as the status message carries it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rejection {
    /// The rejected policy's id.
    pub policy_id: u64,
    /// Why.
    pub reason: PolicyRejected,
    /// The episode the rejected message named (`PolicyMsg::episode_id`: a plan's episode; 0 for
    /// a policy), as it came (untrusted when `reason` is `Untrusted`).
    pub episode_id: u64,
    /// The first step the rejected message named (`PolicyMsg::start_step`; 0 for a policy).
    pub start_step: u32,
}

impl Rejection {
    /// Whether this rejection answers the wait for a plan at step `t` of episode `episode`
    /// (lockstep, [`crate::Executor::waits_for_plan`]): the refused plan carried the run's token
    /// (an `Untrusted` message is not the planner's, and its fields mean nothing), named this
    /// episode, and started at `t` or later. A refusal of a stale plan (another episode, or one
    /// made for an earlier step of this one) does not answer step `t`.
    pub fn answers_plan_wait(&self, episode: u64, t: usize) -> bool {
        !matches!(self.reason, PolicyRejected::Untrusted)
            && episode != 0
            && self.episode_id == episode
            && self.start_step as usize >= t
    }
}

/// The words of a rejection in the seqlock: the policy id, then `PolicyRejected::to_wire`, then
/// the message's `episode_id` and `start_step`.
type RejectionWords = [u64; 6];

/// The tick's side of the exchange.
#[derive(Debug)]
pub struct PolicySlots {
    slots: slots::Slots<PolicyMsg>,
    rejections: seqlock::Reader<6>,
}

/// The intake's side of the exchange (one per exchange; `Send`, so it can move to its thread).
#[derive(Debug)]
pub struct PolicyIntake {
    slots: slots::Intake<PolicyMsg>,
    rejections: seqlock::Writer<6>,
    limits: PolicyLimits,
    last_id: Option<u64>,
    /// A plan intake: the episode running, as the tick publishes it, and the last value read.
    running: Option<(seqlock::Reader<2>, (u64, u32))>,
}

/// The tick's side of the plan exchange: the plan slots, and the episode running for the
/// intake's validation.
#[derive(Debug)]
pub struct PlanSlots {
    slots: PolicySlots,
    running: seqlock::Writer<2>,
    published: (u64, u32),
}

/// Makes an exchange for plans (MPC) that must satisfy `limits`, as policies do, and be for the
/// episode running (allocates the four slots). No episode runs until
/// [`PlanSlots::set_running`] says so: every plan is refused as for another episode until then.
pub fn plan_exchange(limits: PolicyLimits) -> (PlanSlots, PolicyIntake) {
    let (slots, mut intake) = policy_exchange(limits);
    let (writer, reader) = seqlock();
    intake.running = Some((reader, (0, 0)));
    (
        PlanSlots {
            slots,
            running: writer,
            published: (0, 0),
        },
        intake,
    )
}

impl PlanSlots {
    /// Tells the intake which episode runs (`episode_id`, 0: none) and the first step not yet
    /// started (`next_step`); written only when it changed.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn set_running(&mut self, episode_id: u64, next_step: u32) {
        if self.published != (episode_id, next_step) {
            self.published = (episode_id, next_step);
            self.running.write([episode_id, u64::from(next_step)]);
        }
    }

    /// What [`PlanSlots::set_running`] last published.
    pub fn running(&self) -> (u64, u32) {
        self.published
    }
}

impl core::ops::Deref for PlanSlots {
    type Target = PolicySlots;
    fn deref(&self) -> &PolicySlots {
        &self.slots
    }
}

impl core::ops::DerefMut for PlanSlots {
    fn deref_mut(&mut self) -> &mut PolicySlots {
        &mut self.slots
    }
}

/// Makes an exchange for policies that must satisfy `limits` (allocates the four slots).
pub fn policy_exchange(limits: PolicyLimits) -> (PolicySlots, PolicyIntake) {
    let (slots, intake) = exchange(PolicyMsg::new_boxed);
    let (writer, reader) = seqlock();
    (
        PolicySlots {
            slots,
            rejections: reader,
        },
        PolicyIntake {
            slots: intake,
            rejections: writer,
            limits,
            last_id: None,
            running: None,
        },
    )
}

impl PolicyIntake {
    /// Copies `msg` into a free slot, validates the copy (so a publisher cannot change it after
    /// the check), and marks it ready; an older ready policy is dropped. Returns the id, or why it
    /// was rejected (also posted for the status message).
    ///
    /// A plan intake ([`plan_exchange`]) validates with [`PolicyMsg::validate_plan`] against the
    /// episode running as the tick last published it.
    pub fn offer(&mut self, msg: &PolicyMsg) -> Result<u64, PolicyRejected> {
        let running = self.read_running();
        let (limits, last_id) = (&self.limits, self.last_id);
        let (episode_id, start_step) = (msg.episode_id, msg.start_step);
        let offered = self.slots.offer(|dst: &mut PolicyMsg| {
            // SAFETY: both are valid PolicyMsg, and `dst` (a slot the intake owns while it fills
            // it) cannot overlap `msg`; copied in place (2.9 MB, never through the stack).
            unsafe { core::ptr::copy_nonoverlapping(msg as *const PolicyMsg, dst as *mut _, 1) };
            let id = dst.policy_id;
            match running {
                Some(r) => dst.validate_plan(limits, last_id, r),
                None => dst.validate(limits, last_id),
            }
            .map(|()| id)
            .map_err(|reason| (id, reason))
        });
        match offered {
            Ok(id) => {
                self.last_id = Some(id);
                Ok(id)
            }
            Err(OfferError::Refused((id, reason))) => {
                let (code, a, b) = reason.to_wire();
                self.rejections.write([
                    id,
                    u64::from(code),
                    a,
                    b,
                    episode_id,
                    u64::from(start_step),
                ]);
                Err(reason)
            }
            // Cannot happen (handover::slots: one slot is always free); treated as not accepted.
            Err(OfferError::NoFreeSlot) => Err(PolicyRejected::IdNotIncreasing {
                last: self.last_id.unwrap_or(0),
                got: msg.policy_id,
            }),
        }
    }
}

impl PolicyIntake {
    /// The episode running, for a plan intake: the tick's last publication (re-read while a write
    /// is under way; the tick writes two words, so the retry is short).
    fn read_running(&mut self) -> Option<(u64, u32)> {
        let (reader, last) = self.running.as_mut()?;
        for _ in 0..10_000 {
            if let Some([episode, next]) = reader.peek() {
                *last = (episode, u32::try_from(next).unwrap_or(u32::MAX));
                break;
            }
            if reader.written() == 0 {
                break; // nothing published yet: no episode runs
            }
            core::hint::spin_loop();
        }
        Some(*last)
    }
}

fn rejection(words: RejectionWords) -> Option<Rejection> {
    let [policy_id, code, a, b, episode_id, start_step] = words;
    let reason = PolicyRejected::from_wire(u32::try_from(code).ok()?, a, b)?;
    Some(Rejection {
        policy_id,
        reason,
        episode_id,
        start_step: u32::try_from(start_step).unwrap_or(u32::MAX),
    })
}

impl PolicySlots {
    /// The active policy, if any.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn active(&self) -> Option<&PolicyMsg> {
        self.slots.active()
    }

    /// The active policy's id (0: none).
    pub fn active_id(&self) -> u64 {
        self.slots.active_id().unwrap_or(0)
    }

    /// The newest ready policy's id, if any.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn ready_id(&self) -> Option<u64> {
        self.slots.ready_id()
    }

    /// Makes the ready policy `id` (or, with `None`, the newest ready one) active, releasing the
    /// previously active slot; returns whether the policy asked for is now active. The tick swaps
    /// policies in at an episode boundary, and plans at any policy step (or during a lockstep
    /// wait for a plan); the slot it releases is one the tick no longer reads.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic (a few compare-and-swaps; no copy).
    pub fn swap_to(&mut self, id: Option<u64>) -> bool {
        self.slots.swap_to(id)
    }

    /// Policies accepted so far.
    pub fn accepted(&self) -> u64 {
        self.slots.accepted()
    }

    /// Policies rejected so far.
    pub fn rejected(&self) -> u64 {
        self.rejections.written()
    }

    /// The newest rejection not seen before, if any.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn take_rejection(&mut self) -> Option<Rejection> {
        self.rejections.take().and_then(rejection)
    }

    /// The newest rejection not seen before, if any, without taking it (the next
    /// [`PolicySlots::take_rejection`] still returns it).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn peek_rejection(&self) -> Option<Rejection> {
        self.rejections.peek().and_then(rejection)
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
        assert_eq!(
            slots.active().map(|p| p.policy_id),
            Some(19),
            "the copy is the policy"
        );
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
                reason: PolicyRejected::Untrusted,
                episode_id: 0,
                start_step: 0,
            })
        );
        assert_eq!(slots.take_rejection(), None, "reported once");
        assert_eq!(slots.peek_rejection(), None);
        assert_eq!(slots.active_id(), 1);
        assert_eq!(slots.ready_id(), None);
        assert_eq!((slots.accepted(), slots.rejected()), (1, 1));
    }
}
