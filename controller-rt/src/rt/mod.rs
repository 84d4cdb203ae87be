//! The real-time path: everything the tick runs, in one place.
//!
//! [`executor`] (the state machine stepped once per tick), [`runner`] (the fixed-rate loop around
//! it), [`slots`] and [`mailbox`] (the lock-free hand-overs with the intake thread, built on the
//! `handover` crate, which is model-checked with loom), [`timing`] (the
//! lateness record), the exploration noise, drawn from the workspace's one generator
//! (`shared_types::rng`), and the end-effector kinematics, which are `robot-model`'s fixed-size
//! [`robot_model::FixedChain`].
//!
//! Nothing here allocates, locks or blocks after start-up, and nothing may panic: the lints
//! below deny `unwrap`, `expect`, indexing that can go out of bounds and `panic!` in the whole
//! module (tests included; they use `get` and `Result`s or opt out explicitly).
#![deny(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]

pub mod executor;
pub mod runner;
pub mod slots;
pub mod timing;

/// The mailboxes between the tick and the intake thread (`handover`'s SPSC ring).
pub use handover::mailbox;
