//! `ZeroCopySend` for the link payloads, so iceoryx2 can place them in shared memory.
//!
//! Written by hand rather than derived: the derive pulls in a proc-macro crate and its support
//! crate, while the trait alone is all we need. Every type here is `#[repr(C)]`, pointer-free and
//! made only of integers, floats and arrays of them. The type names ([`crate::type_names`]) are
//! the cross-process (and cross-language) identity of each payload and end in its link's layout
//! version: bump [`crate::LINK_LAYOUT_VERSION`] or [`crate::LEARNER_LINK_LAYOUT_VERSION`] when a
//! layout changes.

use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

use crate::type_names as names;
use crate::{
    AdminMsg, Command, ControlRequest, EpisodeRecord, LockstepAck, LockstepTick, PlantState,
    PolicyMsg, RobotDescription, StatusMsg, StepMsg,
};

macro_rules! zero_copy {
    ($($t:ty => $name:expr),* $(,)?) => {$(
        // SAFETY: #[repr(C)], no pointers or references, only plain numbers and arrays of them.
        unsafe impl ZeroCopySend for $t {
            unsafe fn type_name() -> &'static str {
                $name
            }
        }
    )*};
}

zero_copy! {
    PlantState => names::PLANT_STATE,
    Command => names::COMMAND,
    PolicyMsg => names::POLICY,
    EpisodeRecord => names::EPISODE,
    ControlRequest => names::CONTROL,
    StatusMsg => names::STATUS,
    AdminMsg => names::ADMIN,
    RobotDescription => names::ROBOT_DESCRIPTION,
    LockstepTick => names::LOCKSTEP_TICK,
    LockstepAck => names::LOCKSTEP_ACK,
    StepMsg => names::STEP,
}
