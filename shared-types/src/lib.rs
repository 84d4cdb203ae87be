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

// The layout versions of the link payloads (one place each; see `LINK_LAYOUT_VERSION`). Macros so
// that the iceoryx2 type names below are literals built from them.
/// The actuator link's layout version (the C header's `ARMLEARN_LINK_LAYOUT_VERSION`).
macro_rules! link_layout_version {
    () => {
        2
    };
}
/// The Rust-only payloads' layout version (learner link, admin, lockstep).
macro_rules! learner_link_layout_version {
    () => {
        3
    };
}

mod actuator;
mod admin;
#[cfg(feature = "std")]
pub mod alloc_count;
mod control;
pub mod encode;
mod episode;
#[cfg(feature = "fuzz-bodies")]
pub mod fuzz_bodies;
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
mod step;
mod time;

pub use actuator::{Command, CommandMode, PlantState, StateFlags};
pub use admin::{AdminMsg, AdminOp, AdminStatus};
pub use control::{ControlKind, ControlRequest, ControllerMode, RejectWire, StatusMsg};
pub use episode::{EpisodeEnd, EpisodeRecord, SafetyEvent};
pub use lockstep::{AckKind, LockstepAck, LockstepTick};
pub use policy::{PolicyField, PolicyHeader, PolicyLimits, PolicyMsg, PolicyRejected, WhichDim};
pub use robot::{JointDescKind, JointDescription, RobotDescription};
pub use step::StepMsg;
pub use time::{Nanos, Tick};

/// The layout version of the actuator link's payloads ([`PlantState`], [`Command`],
/// [`RobotDescription`]), which `include/armlearn_link.h` mirrors as
/// `ARMLEARN_LINK_LAYOUT_VERSION`. It ends their iceoryx2 type names ([`type_names`]), and
/// iceoryx2 checks the type name when a process opens a service: a process or a C bridge built
/// against another layout cannot connect. Bump it (the `link_layout_version!` macro at the top of
/// this file, and the header's `#define`) when any of these payloads changes;
/// `tests/c_layout.rs` checks that the header agrees.
pub const LINK_LAYOUT_VERSION: u32 = link_layout_version!();
/// The layout version of the Rust-only payloads ([`PolicyMsg`], [`EpisodeRecord`],
/// [`ControlRequest`], [`StatusMsg`], [`AdminMsg`], [`LockstepTick`], [`LockstepAck`],
/// [`StepMsg`]), the end of their iceoryx2 type names. Bump it (the `learner_link_layout_version!` macro at the top of this
/// file) when any of them changes.
pub const LEARNER_LINK_LAYOUT_VERSION: u32 = learner_link_layout_version!();

/// The iceoryx2 type names of the payloads: the cross-process (and cross-language) identity of
/// each, ending in its link's layout version.
pub mod type_names {
    /// [`crate::PlantState`].
    pub const PLANT_STATE: &str = concat!("armlearn::PlantState.v", link_layout_version!());
    /// [`crate::Command`].
    pub const COMMAND: &str = concat!("armlearn::Command.v", link_layout_version!());
    /// [`crate::RobotDescription`].
    pub const ROBOT_DESCRIPTION: &str =
        concat!("armlearn::RobotDescription.v", link_layout_version!());
    /// [`crate::PolicyMsg`].
    pub const POLICY: &str = concat!("armlearn::PolicyMsg.v", learner_link_layout_version!());
    /// [`crate::EpisodeRecord`].
    pub const EPISODE: &str = concat!("armlearn::EpisodeRecord.v", learner_link_layout_version!());
    /// [`crate::ControlRequest`].
    pub const CONTROL: &str = concat!("armlearn::ControlRequest.v", learner_link_layout_version!());
    /// [`crate::StatusMsg`].
    pub const STATUS: &str = concat!("armlearn::StatusMsg.v", learner_link_layout_version!());
    /// [`crate::AdminMsg`].
    pub const ADMIN: &str = concat!("armlearn::AdminMsg.v", learner_link_layout_version!());
    /// [`crate::LockstepTick`].
    pub const LOCKSTEP_TICK: &str =
        concat!("armlearn::LockstepTick.v", learner_link_layout_version!());
    /// [`crate::LockstepAck`].
    pub const LOCKSTEP_ACK: &str =
        concat!("armlearn::LockstepAck.v", learner_link_layout_version!());
    /// [`crate::StepMsg`].
    pub const STEP: &str = concat!("armlearn::StepMsg.v", learner_link_layout_version!());
}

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
    assert!(size_of::<Command>() == 104 && align_of::<Command>() == 8);
    assert!(
        size_of::<PolicyMsg>()
            == 64 + MAX_T * 8 * (MAX_DU * MAX_DX + MAX_DU + MAX_DX + MAX_DU + MAX_DU * MAX_DU)
    );
    assert!(align_of::<PolicyMsg>() == 8);
    assert!(size_of::<EpisodeRecord>() == 96 + MAX_T * 8 * (MAX_DX + 2 * MAX_DU + 2));
    assert!(align_of::<EpisodeRecord>() == 8);
    assert!(
        size_of::<ControlRequest>() == 56 + 8 * MAX_JOINTS && align_of::<ControlRequest>() == 8
    );
    assert!(size_of::<StatusMsg>() == 200 && align_of::<StatusMsg>() == 8);
    assert!(size_of::<StepMsg>() == 72 + 8 * (MAX_DX + MAX_DU) && align_of::<StepMsg>() == 8);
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
    LockstepAck,
    StepMsg
);
