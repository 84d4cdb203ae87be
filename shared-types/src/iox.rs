//! `ZeroCopySend` for the link payloads, so iceoryx2 can place them in shared memory.
//!
//! Written by hand rather than derived: the derive pulls in a proc-macro crate and its support
//! crate, while the trait alone is all we need. Every type here is `#[repr(C)]`, pointer-free and
//! made only of integers, floats and arrays of them. The type names are the cross-process (and
//! cross-language) identity of each payload: bump the suffix when a layout changes.

use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

use crate::{
    AdminMsg, Command, ControlRequest, EpisodeRecord, LockstepAck, LockstepTick, PlantState,
    PolicyMsg, RobotDescription, StatusMsg,
};

macro_rules! zero_copy {
    ($($t:ty => $name:literal),* $(,)?) => {$(
        // SAFETY: #[repr(C)], no pointers or references, only plain numbers and arrays of them.
        unsafe impl ZeroCopySend for $t {
            unsafe fn type_name() -> &'static str {
                $name
            }
        }
    )*};
}

zero_copy! {
    PlantState => "armlearn::PlantState.v1",
    Command => "armlearn::Command.v1",
    PolicyMsg => "armlearn::PolicyMsg.v1",
    EpisodeRecord => "armlearn::EpisodeRecord.v2",
    ControlRequest => "armlearn::ControlRequest.v1",
    StatusMsg => "armlearn::StatusMsg.v2",
    AdminMsg => "armlearn::AdminMsg.v1",
    RobotDescription => "armlearn::RobotDescription.v1",
    LockstepTick => "armlearn::LockstepTick.v1",
    LockstepAck => "armlearn::LockstepAck.v1",
}
