//! Message types of the actuator link and the learner link, their validation and their encoding.
//!
//! Three processes talk through iceoryx2 shared memory: `sim-plant` (or a hardware bridge) publishes
//! [`PlantState`] and applies [`Command`]; `controller-rt` runs a time-varying linear-Gaussian
//! controller ([`PolicyMsg`]) and records [`EpisodeRecord`]s; `learner` sends policies and
//! [`ControlRequest`]s and reads [`StatusMsg`]s. The plant also publishes its
//! [`RobotDescription`], which the controller checks against its own model at start-up.
//!
//! Every payload is `#[repr(C)]`, fixed-size and pointer-free, so it can live in shared memory and be
//! read by a C or C++ bridge (`include/armlearn_link.h`). Sizes are bounded by [`MAX_JOINTS`],
//! [`MAX_DX`], [`MAX_DU`] and [`MAX_T`]; a message carries its own used dimensions. Layouts are pinned
//! by compile-time assertions below.
//!
//! The key design decision: the crate is `no_std` without `alloc`, so the real-time controller can
//! validate and evaluate a policy without touching the heap. The `iox` feature adds the
//! `ZeroCopySend` impls iceoryx2 needs (its support crate needs `alloc`); the `link` feature adds the
//! iceoryx2 services themselves (std).
#![cfg_attr(not(feature = "std"), no_std)]

mod actuator;
mod admin;
#[cfg(feature = "std")]
pub mod alloc_count;
mod control;
pub mod encode;
mod episode;
#[cfg(feature = "iox")]
mod iox;
#[cfg(feature = "link")]
pub mod link;
pub mod lockstep;
mod policy;
pub mod rng;
mod robot;
#[cfg(feature = "link")]
pub mod rt_setup;
mod time;

pub use actuator::{Command, CommandMode, PlantState, StateFlags};
pub use admin::{AdminMsg, AdminOp, AdminStatus};
pub use control::{ControlKind, ControlRequest, ControllerMode, RejectWire, StatusMsg};
pub use episode::{EpisodeEnd, EpisodeRecord, SafetyEvent};
pub use lockstep::{AckKind, LockstepAck, LockstepTick};
pub use policy::{PolicyField, PolicyHeader, PolicyLimits, PolicyMsg, PolicyRejected, WhichDim};
pub use robot::{JointDescKind, JointDescription, RobotDescription};
pub use time::{Nanos, Tick};

/// Largest number of joints (actuated degrees of freedom) on the actuator link.
pub const MAX_JOINTS: usize = 8;
/// Largest state dimension of a policy (`dX`).
pub const MAX_DX: usize = 32;
/// Largest action dimension of a policy (`dU`).
pub const MAX_DU: usize = 8;
/// Largest horizon of a policy or an episode (`T`, in policy steps).
pub const MAX_T: usize = 1000;

const _: () = {
    use core::mem::{align_of, size_of};
    assert!(size_of::<PlantState>() == 216 && align_of::<PlantState>() == 8);
    assert!(size_of::<Command>() == 96 && align_of::<Command>() == 8);
    assert!(
        size_of::<PolicyMsg>()
            == 48 + MAX_T * 8 * (MAX_DU * MAX_DX + MAX_DU + MAX_DX + MAX_DU + MAX_DU * MAX_DU)
    );
    assert!(align_of::<PolicyMsg>() == 8);
    assert!(size_of::<EpisodeRecord>() == 96 + MAX_T * 8 * (MAX_DX + 2 * MAX_DU + 1));
    assert!(align_of::<EpisodeRecord>() == 8);
    assert!(
        size_of::<ControlRequest>() == 56 + 8 * MAX_JOINTS && align_of::<ControlRequest>() == 8
    );
    assert!(size_of::<StatusMsg>() == 144 && align_of::<StatusMsg>() == 8);
    assert!(size_of::<AdminMsg>() == 48 + 16 * MAX_JOINTS && align_of::<AdminMsg>() == 8);
    assert!(size_of::<JointDescription>() == 112 && align_of::<JointDescription>() == 8);
    assert!(
        size_of::<RobotDescription>() == 88 + 112 * MAX_JOINTS
            && align_of::<RobotDescription>() == 8
    );
    assert!(size_of::<LockstepTick>() == 40 && align_of::<LockstepTick>() == 8);
    assert!(size_of::<LockstepAck>() == 24 && align_of::<LockstepAck>() == 8);
};

/// Heap-allocated, zero-filled payloads (std only): the large messages must never be built on the
/// stack.
#[cfg(feature = "std")]
pub trait Zeroed: Sized {
    /// A zero-filled value on the heap.
    fn new_boxed() -> Box<Self>;
}

#[cfg(feature = "std")]
macro_rules! impl_zeroed {
    ($($t:ty),*) => {$(
        impl Zeroed for $t {
            fn new_boxed() -> Box<Self> {
                // SAFETY: the type is made of integers and floats only; all-zero bits are valid.
                unsafe { Box::<Self>::new_zeroed().assume_init() }
            }
        }
    )*};
}
#[cfg(feature = "std")]
impl_zeroed!(
    PolicyMsg,
    EpisodeRecord,
    PlantState,
    Command,
    ControlRequest,
    StatusMsg,
    AdminMsg,
    RobotDescription,
    LockstepTick,
    LockstepAck
);
