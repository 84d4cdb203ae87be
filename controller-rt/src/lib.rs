//! The fixed-rate executor that runs time-varying linear-Gaussian gains on the arm.
//!
//! # Problem
//! The learner hands over controllers `u_t = K_t (x_t − x̂_t) + k_t + û_t + L_t ε_t` (one per
//! episode of `T` policy steps) and asks for episodes; the arm (or `sim-plant serve`) streams its
//! state and takes commands. `controller-rt` runs the controller at a fixed rate between the two,
//! records every episode `(x_t, u_t, ε_t, stamps)` for the learner, and keeps the arm safe whatever
//! the learner or the link does.
//!
//! # Maths
//! Ticks are released at `t0 + k·P` (default `P` = 10 ms, the Jaco 2 API rate). The policy step
//! `dt` is a whole number `m` of ticks; the command is held between policy steps (zero-order
//! hold), so step `t` of an episode is computed at tick `m·t` from the newest state then (with
//! `plant.state_per_step`, a plant that publishes once per step, at the tick that brings the
//! plant's `t`-th state after the episode's first, see [`rt::executor`]). `x` is
//! built by a configured layout: joint positions, joint velocities, end-effector points by
//! forward kinematics of the configured robot model (`robot-model`'s fixed-size
//! [`robot_model::FixedChain`], the same kinematics the simulator uses), their velocities
//! `Σ q̇_j (s_v,j + s_w,j × p)`.
//! `ε_t ~ N(0, I)` from the workspace's one generator (`shared_types::rng`: xoshiro256++ and
//! Box–Muller), seeded per episode.
//!
//! # Key design decision
//! Nothing in the tick allocates, locks or blocks: every buffer is sized at start-up; policies
//! are validated and copied into one of four preallocated slots on a separate intake thread and
//! handed over by compare-and-swap of slot states ([`rt::slots`]); the tick only swaps slot indices at
//! an episode boundary. Everything the tick runs lives in [`rt`]. The core ([`rt::executor`]) knows no IPC, clock or thread: it is a state
//! machine stepped with a state and a time; [`rt::runner`] adds the clock ([`clock::Clock`], injected)
//! and the link ([`io::Io`], iceoryx2 0.9.3 whose loan/send/receive are allocation-free). The tick
//! thread owns only the plant's two ports (state, command); the learner's ports (policy, control,
//! episode, status), whose peers come and go, live on the intake thread, because a port sets up a
//! connection to a new peer — allocating — in its next send or receive. The two threads exchange
//! requests, statuses and episode-record buffers through preallocated lock-free mailboxes
//! ([`rt::mailbox`]; see [`io`] for the whole argument). A counting global allocator proves it
//! (`tests/no_alloc.rs`, learners connecting and disconnecting mid-run, and
//! `allocations_after_start` in the binary's `--summary`).
//!
//! MPC: a planner (`learner mpc`) reads every policy step on `<prefix>/controller/step` and sends
//! plans (the rest of the episode re-optimised from the measured state) on `<prefix>/plan`; they
//! go through a second exchange of four slots, validated against the episode running, and the
//! tick swaps one in at any policy step of a planned episode, with the same guarantees as a
//! policy at an episode boundary ([`rt::executor`], [`rt::slots::plan_exchange`]).
//!
//! In simulated time (`--clock sim`) the clock is the simulated plant's ([`lockstep`]): the tick
//! waits for the plant's next tick — the one wait the tick makes, allocation-free and given up
//! after a wall-clock timeout — and, with the learner gate ([`Runner::set_learner_gate`]), keeps
//! the plant's time still while it only waits for the learner (or, in a planned episode, for the
//! plan of its next step, at most `mpc.plan_wait_s`), so a run is reproducible by seed.

pub mod clock;
pub mod config;
pub mod io;
pub mod lockstep;
pub mod policy_limits;
pub mod realtime;
pub mod robot_check;
pub mod rt;
pub mod summary;

// The real-time modules keep their old paths too (benches, tests, other crates).
pub use rt::{executor, mailbox, runner, slots, timing};

pub use clock::{Clock, ManualClock, MonotonicClock};
pub use config::{ClockKind, ConfigError, Settings};
pub use executor::{Counters, Executor, LastReject, RequestRejected};
pub use io::{Io, IoError, LinkIo, spawn_intake, spawn_intake_with_plans};
pub use lockstep::{LockstepClock, LockstepStats};
pub use runner::Runner;
pub use slots::{PlanSlots, PolicyIntake, PolicySlots, plan_exchange, policy_exchange};
