//! Lock-free hand-overs between one writer thread and one reader thread, as controller-rt's
//! intake thread and real-time tick use them: nothing here allocates, locks, blocks or panics
//! after the constructors, which allocate once.
//!
//! - [`slots`]: four preallocated slots through which a writer hands big payloads (controller-rt:
//!   2.9 MB policies) to a reader by compare-and-swap of slot states; payloads are filled in
//!   place and never copied or moved by the reader.
//! - [`seqlock`]: a few words written by one thread and read by another without ever returning a
//!   torn value (controller-rt: the last policy rejection).
//! - [`mailbox`]: a bounded single-producer single-consumer ring of values.
//!
//! The crate is `no_std` (core and alloc) with no dependencies. Built with `--cfg loom`, its
//! atomics, cells and `Arc` are loom's (the private `sync` module chooses), and `tests/loom.rs` model-checks every
//! interleaving of the protocols up to a bound of preemptions.
#![no_std]
#![deny(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]

extern crate alloc;
#[cfg(test)]
extern crate std;

pub mod mailbox;
pub mod seqlock;
pub mod slots;
mod sync;
