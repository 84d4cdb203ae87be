//! Simulated time: the messages of the lockstep between a simulated plant and the processes that
//! take part in each of its steps.
//!
//! In lockstep the plant is the clock. Simulated time advances by one *tick* (the executor's
//! period) only when every participant has done its part of the tick:
//!
//! 1. The plant publishes the states due at the tick's simulated time `sim_ns` (a plant slower than
//!    the tick, such as the 20 Hz Box2D worlds under a 100 Hz executor, has one every few ticks),
//!    then a [`LockstepTick`], and wakes the participants.
//! 2. Each participant reads the tick (its clock is now `sim_ns`), does its work (controller-rt:
//!    reads the state, sends its command) and answers with a [`LockstepAck`] of kind
//!    [`AckKind::Done`] for that tick.
//! 3. The plant takes the commands, integrates, and publishes the next tick.
//!
//! A participant that has to wait for someone outside the lockstep (controller-rt waiting for the
//! learner between episodes: simulated time stands still meanwhile) sends [`AckKind::Waiting`]
//! now and then, so the plant knows it is alive; one that stops answering is named by the plant
//! after a wall-clock timeout, as the plant is by the participants.
//!
//! The services are `<prefix>/lockstep/tick` (plant → participants) and
//! `<prefix>/lockstep/ack` (participants → plant), each with an event service of the same name for
//! the wake-up.

/// Who takes part in the lockstep: the `participant` field of a [`LockstepAck`].
pub mod participant {
    /// controller-rt.
    pub const CONTROLLER: u32 = 0;

    /// A participant's name, for messages.
    pub const fn name(id: u32) -> &'static str {
        match id {
            CONTROLLER => "controller-rt",
            _ => "a lockstep participant",
        }
    }
}

/// One tick of simulated time, published by the plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(C)]
pub struct LockstepTick {
    /// Tick number, from 0 at the plant's start, +1 per tick.
    pub seq: u64,
    /// Simulated time of the tick \[ns\]: `seq · period_ns`.
    pub sim_ns: u64,
    /// The tick's period \[ns\] of simulated time (the executor's period).
    pub period_ns: u64,
    /// The plant's own period \[ns\] (a whole number of ticks): states come every
    /// `plant_period_ns / period_ns` ticks.
    pub plant_period_ns: u64,
    /// Ticks between a command's tick and the first tick over which the plant applies it (0: the
    /// command answers the state of its own tick at once; 1: the real link's one-tick delay).
    pub command_delay_ticks: u32,
    /// Reserved (zero).
    pub flags: u32,
}

/// What a [`LockstepAck`] says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum AckKind {
    /// The participant is here and waits for the first tick.
    Ready = 1,
    /// The participant has done its part of tick `seq`.
    Done = 2,
    /// The participant is alive but waits for something outside the lockstep (simulated time
    /// stands still): the plant keeps waiting.
    Waiting = 3,
    /// The participant leaves the lockstep (a clean exit); the plant stops waiting for it.
    Leave = 4,
}

impl AckKind {
    /// From the wire value.
    pub const fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            1 => Self::Ready,
            2 => Self::Done,
            3 => Self::Waiting,
            4 => Self::Leave,
            _ => return None,
        })
    }
}

/// A participant's answer to the plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(C)]
pub struct LockstepAck {
    /// The tick this answers (for `Done`); the last tick seen (otherwise).
    pub seq: u64,
    /// That tick's simulated time \[ns\].
    pub sim_ns: u64,
    /// Who answers ([`participant`]).
    pub participant: u32,
    /// What it says ([`AckKind`]).
    pub kind: u32,
}

impl LockstepAck {
    /// An answer of `kind` from `participant` about tick `seq` at `sim_ns`.
    pub const fn new(participant: u32, kind: AckKind, seq: u64, sim_ns: u64) -> Self {
        Self {
            seq,
            sim_ns,
            participant,
            kind: kind as u32,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ack_kinds_round_trip_and_unknown_ones_are_refused() {
        for k in [
            AckKind::Ready,
            AckKind::Done,
            AckKind::Waiting,
            AckKind::Leave,
        ] {
            assert_eq!(AckKind::from_u32(k as u32), Some(k));
        }
        assert_eq!(AckKind::from_u32(0), None);
        assert_eq!(AckKind::from_u32(5), None);
    }
}
