//! The two ends of the lockstep ([`crate::lockstep`]) on the link: the [`Clockmaster`] (the
//! simulated plant) and a [`Participant`] (controller-rt).
//!
//! # Waiting
//! Each wait first polls its subscriber for a short spin (`spin`, tens of microseconds: on this
//! machine kind an event wake-up of a halted vCPU costs ~75 µs, and the other side's work per tick
//! is often shorter), then blocks on the event service's socket (`ppoll`, then
//! `Listener::try_wait_one`) in slices of at most 50 ms, checking the stop flag between them.
//! Neither allocates (iceoryx2 0.9.3's `timed_wait_one` and `timed_wait_all` both allocate once
//! per call), so a participant's tick stays allocation-free in lockstep too
//! (`controller-rt/tests/no_alloc.rs` counts it). A wait gives up after `timeout` of wall time and names who
//! stopped answering ([`LockstepError`]); a [`AckKind::Waiting`] answer (a participant waiting for
//! the learner while simulated time stands still) restarts that participant's timeout.
//!
//! Events latch: a notification sent between a poll that found nothing and the wait that follows
//! wakes that wait at once, so no wake-up is lost; a stale one only costs an extra poll.

use core::fmt;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;

use super::{Link, LinkError, Pub, Sub, Topic, err, monotonic_ns};
use crate::lockstep::{AckKind, LockstepAck, LockstepTick, participant};

/// Which clock a plant's loop (`sim-plant serve`, `jaco-bridge serve`) follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ClockMode {
    /// Real time: one period per period of `CLOCK_MONOTONIC` (times the loop's time scale).
    #[default]
    Wall,
    /// Simulated time: the plant is the [`Clockmaster`] of a lockstep, as fast as the
    /// participants answer.
    Sim,
}

impl ClockMode {
    /// `wall` or `sim`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Wall => "wall",
            Self::Sim => "sim",
        }
    }
}

/// Participants a plant can wait for at once.
pub const MAX_PARTICIPANTS: usize = 4;

/// The longest single blocking wait; the stop flag is checked between them.
const SLICE: Duration = Duration::from_millis(50);

/// How the ends wait for each other.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WaitSettings {
    /// Wall time after which a silent peer counts as gone.
    pub timeout: Duration,
    /// Wall time to poll before blocking on the event.
    pub spin: Duration,
}

impl Default for WaitSettings {
    fn default() -> Self {
        Self {
            timeout: Duration::from_secs(10),
            spin: Duration::from_micros(50),
        }
    }
}

/// Why a lockstep wait ended without its answer. `Copy` and built without allocating, so the
/// tick can return it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LockstepError {
    /// No tick came from the plant within the timeout.
    PlantSilent {
        /// The last tick seen (`None`: none yet).
        last_seq: Option<u64>,
        /// Its simulated time \[ns\].
        sim_ns: u64,
        /// Wall time waited \[s\].
        waited_s: f64,
    },
    /// A participant did not answer a tick within the timeout.
    ParticipantSilent {
        /// Who ([`participant`]).
        participant: u32,
        /// The tick (`None`: it never said it was ready).
        seq: Option<u64>,
        /// Its simulated time \[ns\].
        sim_ns: u64,
        /// Wall time waited \[s\].
        waited_s: f64,
    },
    /// The tick's period is not the participant's.
    PeriodMismatch {
        /// The plant's tick period \[ns\].
        plant_ns: u64,
        /// The participant's period \[ns\].
        ours_ns: u64,
    },
    /// A lockstep service failed.
    Link {
        /// What failed.
        op: &'static str,
    },
    /// A shutdown was requested while waiting.
    Interrupted,
}

impl fmt::Display for LockstepError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::PlantSilent {
                last_seq: Some(seq),
                sim_ns,
                waited_s,
            } => write!(
                f,
                "lockstep: sim-plant stopped answering: no tick after tick {seq} (simulated time {:.3} s) for {waited_s:.1} s of wall time",
                sim_ns as f64 * 1e-9
            ),
            Self::PlantSilent {
                last_seq: None,
                waited_s,
                ..
            } => write!(
                f,
                "lockstep: no tick from sim-plant for {waited_s:.1} s of wall time (is `sim-plant serve --clock sim` running on this prefix, and not still waiting for a controller that died? It names that one after its own timeout)"
            ),
            Self::ParticipantSilent {
                participant: p,
                seq: Some(seq),
                sim_ns,
                waited_s,
            } => write!(
                f,
                "lockstep: {} stopped answering: no answer to tick {seq} (simulated time {:.3} s) for {waited_s:.1} s of wall time",
                participant::name(p),
                sim_ns as f64 * 1e-9
            ),
            Self::ParticipantSilent {
                participant: p,
                seq: None,
                waited_s,
                ..
            } => write!(
                f,
                "lockstep: {} did not join for {waited_s:.1} s of wall time",
                participant::name(p)
            ),
            Self::PeriodMismatch { plant_ns, ours_ns } => write!(
                f,
                "lockstep: the plant ticks every {:.3} ms of simulated time, this process every {:.3} ms (give sim-plant serve --tick-hz the controller's rate)",
                plant_ns as f64 * 1e-6,
                ours_ns as f64 * 1e-6
            ),
            Self::Link { op } => write!(f, "lockstep: cannot {op}"),
            Self::Interrupted => f.write_str("lockstep: interrupted"),
        }
    }
}

impl std::error::Error for LockstepError {}

/// Wall time spent waiting for the other end, for the summaries.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WaitStats {
    /// Waits.
    pub waits: u64,
    /// Waits whose answer came while polling, before any blocking wait.
    pub answered_in_spin: u64,
    /// Total wall time waited \[ns\].
    pub wait_ns: u64,
    /// Longest wait \[ns\].
    pub max_wait_ns: u64,
    /// Waits for someone outside the lockstep ([`AckKind::Waiting`]) sent or received.
    pub keepalives: u64,
}

impl WaitStats {
    fn note(&mut self, ns: u64, in_spin: bool) {
        self.waits += 1;
        self.answered_in_spin += u64::from(in_spin);
        self.wait_ns += ns;
        self.max_wait_ns = self.max_wait_ns.max(ns);
    }

    /// Mean wait \[µs\].
    pub fn mean_wait_us(&self) -> f64 {
        self.wait_ns as f64 * 1e-3 / self.waits.max(1) as f64
    }
}

/// A wake-up pair: the notifier of one service and the listener of the other.
struct Events {
    notifier: Notifier<ipc::Service>,
    listener: Listener<ipc::Service>,
}

impl Events {
    fn open(link: &Link, notify: Topic, listen: Topic) -> Result<Self, LinkError> {
        let (nn, nf) = link.event_factory(notify)?;
        let (ln, lf) = link.event_factory(listen)?;
        Ok(Self {
            notifier: nf
                .notifier_builder()
                .create()
                .map_err(|e| err("create notifier", &nn, e))?,
            listener: lf
                .listener_builder()
                .create()
                .map_err(|e| err("create listener", &ln, e))?,
        })
    }

    /// # Real-time
    /// Does not allocate (after the first call, which sets up the connections).
    fn notify(&self) -> Result<(), LockstepError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|_| LockstepError::Link { op: "notify" })
    }

    /// Blocks until an event or `d` (at most [`SLICE`]).
    ///
    /// `Listener::timed_wait_one` formats its error context into a `String` on every call
    /// (iceoryx2 0.9.3's unix-datagram-socket events), so it allocates once per wait; this polls
    /// the listener's socket (`ppoll`, which does not) and takes the event with `try_wait_one`
    /// (a literal context).
    ///
    /// # Real-time
    /// Does not allocate.
    fn block(&self, d: Duration) -> Result<(), LockstepError> {
        let d = d.min(SLICE);
        let ts = libc::timespec {
            tv_sec: d.as_secs() as libc::time_t,
            tv_nsec: d.subsec_nanos() as libc::c_long,
        };
        let mut pfd = libc::pollfd {
            // SAFETY: the listener's own descriptor, open while the listener lives.
            fd: unsafe { self.listener.file_descriptor().native_handle() },
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd and a valid timeout; no signal mask. An interrupted wait
        // (EINTR) is a spurious wake-up, which the callers allow.
        let n = unsafe { libc::ppoll(&mut pfd, 1, &ts, core::ptr::null()) };
        if n > 0 {
            self.listener
                .try_wait_one()
                .map_err(|_| LockstepError::Link {
                    op: "wait for an event",
                })?;
        }
        Ok(())
    }
}

/// Polls `poll` for `spin`, then alternates blocking waits of at most [`SLICE`] with polls, until
/// it returns a value, `deadline_ns` passes (`Ok(None)`), or `stop()`.
fn wait_with<T>(
    events: &Events,
    spin: Duration,
    deadline_ns: impl Fn() -> u64,
    stop: &dyn Fn() -> bool,
    mut poll: impl FnMut() -> Result<Option<T>, LockstepError>,
) -> Result<(Option<T>, bool), LockstepError> {
    let t0 = monotonic_ns();
    let spin_end = t0.saturating_add(spin.as_nanos() as u64);
    loop {
        if let Some(v) = poll()? {
            return Ok((Some(v), monotonic_ns() <= spin_end));
        }
        let now = monotonic_ns();
        if now < spin_end {
            core::hint::spin_loop();
            continue;
        }
        let deadline = deadline_ns();
        if now >= deadline {
            return Ok((None, false));
        }
        if stop() {
            return Err(LockstepError::Interrupted);
        }
        events.block(Duration::from_nanos(deadline - now))?;
    }
}

/// The plant's end: publishes ticks, waits for every participant's answer.
pub struct Clockmaster {
    ticks: Pub<LockstepTick>,
    acks: Sub<LockstepAck>,
    events: Events,
    settings: WaitSettings,
    /// Per expected participant: its id, whether it is in, and when it was last heard \[ns\].
    members: [(u32, bool, u64); MAX_PARTICIPANTS],
    n_members: usize,
    stats: WaitStats,
}

impl fmt::Debug for Clockmaster {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Clockmaster")
            .field("members", &&self.members[..self.n_members])
            .finish()
    }
}

/// How a round of answers ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Round {
    /// Every participant in the lockstep answered the tick.
    Done,
    /// Every participant left (a clean exit): none is in the lockstep now.
    Deserted,
}

impl Clockmaster {
    /// Opens the plant's end under `link`'s prefix, to wait for `participants` ([`participant`]
    /// ids, at most [`MAX_PARTICIPANTS`]).
    pub fn open(
        link: &Link,
        participants: &[u32],
        settings: WaitSettings,
    ) -> Result<Self, LinkError> {
        if participants.is_empty() || participants.len() > MAX_PARTICIPANTS {
            return Err(err(
                "open",
                "lockstep",
                format_args!(
                    "{} participants (expected 1 to {MAX_PARTICIPANTS})",
                    participants.len()
                ),
            ));
        }
        let mut members = [(0, false, 0); MAX_PARTICIPANTS];
        for (m, p) in members.iter_mut().zip(participants) {
            m.0 = *p;
        }
        Ok(Self {
            ticks: link.publisher()?,
            acks: link.subscriber()?,
            events: Events::open(link, Topic::LockstepTick, Topic::LockstepAck)?,
            settings,
            members,
            n_members: participants.len(),
            stats: WaitStats::default(),
        })
    }

    /// Waiting figures so far.
    pub fn stats(&self) -> WaitStats {
        self.stats
    }

    fn members(&mut self) -> &mut [(u32, bool, u64)] {
        &mut self.members[..self.n_members]
    }

    /// Reads every answer; `on_done(participant)` for each `Done` of tick `seq`.
    fn read_acks(&mut self, seq: Option<u64>, done: &mut [bool]) -> Result<(), LockstepError> {
        let now = monotonic_ns();
        while let Some(a) = self.acks.receive_quiet().map_err(|_| LockstepError::Link {
            op: "receive lockstep answers",
        })? {
            let n = self.n_members;
            let Some(i) = self.members[..n].iter().position(|m| m.0 == a.participant) else {
                continue;
            };
            let m = &mut self.members[i];
            m.2 = now;
            match AckKind::from_u32(a.kind) {
                Some(AckKind::Ready) => m.1 = true,
                Some(AckKind::Done) => {
                    m.1 = true;
                    if Some(a.seq) == seq
                        && let Some(d) = done.get_mut(i)
                    {
                        *d = true;
                    }
                }
                Some(AckKind::Waiting) => {
                    m.1 = true;
                    self.stats.keepalives += 1;
                }
                Some(AckKind::Leave) => m.1 = false,
                None => {}
            }
        }
        Ok(())
    }

    /// Waits until every participant said it is ready (indefinitely: a plant waits for its
    /// controller), calling `waiting(seconds waited)` every 20 ms or so meanwhile (to log, and to
    /// deliver history to late subscribers).
    pub fn wait_for_participants(
        &mut self,
        stop: &dyn Fn() -> bool,
        mut waiting: impl FnMut(f64),
    ) -> Result<(), LockstepError> {
        let t0 = monotonic_ns();
        let mut none = [false; MAX_PARTICIPANTS];
        loop {
            self.read_acks(None, &mut none)?;
            if self.members().iter().all(|m| m.1) {
                return Ok(());
            }
            if stop() {
                return Err(LockstepError::Interrupted);
            }
            waiting(monotonic_ns().saturating_sub(t0) as f64 * 1e-9);
            self.events.block(Duration::from_millis(20))?;
        }
    }

    /// Publishes a tick and wakes the participants.
    pub fn publish(&mut self, tick: &LockstepTick) -> Result<(), LockstepError> {
        self.ticks
            .send_quiet(tick)
            .map_err(|_| LockstepError::Link {
                op: "publish a lockstep tick",
            })?;
        self.events.notify()
    }

    /// Waits until every participant in the lockstep answered tick `seq` (at `sim_ns`): a
    /// participant silent for the timeout is named; one that left is no longer waited for.
    pub fn wait_done(
        &mut self,
        seq: u64,
        sim_ns: u64,
        stop: &dyn Fn() -> bool,
    ) -> Result<Round, LockstepError> {
        let t0 = monotonic_ns();
        for m in self.members() {
            m.2 = t0;
        }
        let mut done = [false; MAX_PARTICIPANTS];
        let timeout = self.settings.timeout.as_nanos() as u64;
        let spin_end = t0.saturating_add(self.settings.spin.as_nanos() as u64);
        loop {
            self.read_acks(Some(seq), &mut done)?;
            let now = monotonic_ns();
            let (mut all, mut any_in) = (true, false);
            for (m, d) in self.members[..self.n_members].iter().zip(done.iter()) {
                if !m.1 {
                    continue;
                }
                any_in = true;
                if !*d {
                    all = false;
                    let silent = now.saturating_sub(m.2);
                    if silent > timeout {
                        return Err(LockstepError::ParticipantSilent {
                            participant: m.0,
                            seq: Some(seq),
                            sim_ns,
                            waited_s: silent as f64 * 1e-9,
                        });
                    }
                }
            }
            if !any_in {
                return Ok(Round::Deserted);
            }
            if all {
                self.stats.note(now.saturating_sub(t0), now <= spin_end);
                return Ok(Round::Done);
            }
            if now < spin_end {
                core::hint::spin_loop();
                continue;
            }
            if stop() {
                return Err(LockstepError::Interrupted);
            }
            self.events.block(SLICE)?;
        }
    }
}

/// A participant's end: answers each tick, waits for the next.
pub struct Participant {
    id: u32,
    period_ns: u64,
    ticks: Sub<LockstepTick>,
    acks: Pub<LockstepAck>,
    events: Events,
    settings: WaitSettings,
    current: Option<LockstepTick>,
    answered: bool,
    last_keepalive_ns: u64,
    stats: WaitStats,
}

impl fmt::Debug for Participant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Participant")
            .field("id", &self.id)
            .field("current", &self.current)
            .finish()
    }
}

impl Participant {
    /// Opens participant `id`'s end under `link`'s prefix; its ticks must be `period_ns` apart.
    pub fn open(
        link: &Link,
        id: u32,
        period_ns: u64,
        settings: WaitSettings,
    ) -> Result<Self, LinkError> {
        Ok(Self {
            id,
            period_ns,
            ticks: link.subscriber()?,
            acks: link.publisher()?,
            events: Events::open(link, Topic::LockstepAck, Topic::LockstepTick)?,
            settings,
            current: None,
            answered: false,
            last_keepalive_ns: 0,
            stats: WaitStats::default(),
        })
    }

    /// The tick in progress (`None` before [`Self::join`]).
    pub fn current(&self) -> Option<LockstepTick> {
        self.current
    }

    /// Waiting figures so far.
    pub fn stats(&self) -> WaitStats {
        self.stats
    }

    fn send(&self, kind: AckKind) -> Result<(), LockstepError> {
        let (seq, sim_ns) = self.current.map_or((0, 0), |t| (t.seq, t.sim_ns));
        self.acks
            .send_quiet(&LockstepAck::new(self.id, kind, seq, sim_ns))
            .map_err(|_| LockstepError::Link {
                op: "answer a lockstep tick",
            })?;
        self.events.notify()
    }

    fn check(&self, t: LockstepTick) -> Result<LockstepTick, LockstepError> {
        if t.period_ns != self.period_ns {
            return Err(LockstepError::PeriodMismatch {
                plant_ns: t.period_ns,
                ours_ns: self.period_ns,
            });
        }
        Ok(t)
    }

    /// Says it is ready (again every 50 ms) until the first tick comes; returns it. Gives up
    /// after the timeout, naming the plant.
    pub fn join(&mut self, stop: &dyn Fn() -> bool) -> Result<LockstepTick, LockstepError> {
        let t0 = monotonic_ns();
        let timeout = self.settings.timeout.as_nanos() as u64;
        loop {
            self.send(AckKind::Ready)?;
            let deadline = monotonic_ns()
                .saturating_add(50_000_000)
                .min(t0.saturating_add(timeout));
            let ticks = &self.ticks;
            let (t, _) = wait_with(
                &self.events,
                Duration::ZERO,
                || deadline,
                stop,
                || {
                    ticks.receive_quiet().map_err(|_| LockstepError::Link {
                        op: "receive a lockstep tick",
                    })
                },
            )?;
            if let Some(t) = t {
                // Later ticks may be queued already (a plant that started before us waits for
                // us, so there are none, but be sure): the newest is the current one.
                let mut t = t;
                while let Ok(Some(n)) = self.ticks.receive_quiet() {
                    t = n;
                }
                let t = self.check(t)?;
                self.current = Some(t);
                self.answered = false;
                return Ok(t);
            }
            if monotonic_ns() >= t0.saturating_add(timeout) {
                return Err(LockstepError::PlantSilent {
                    last_seq: None,
                    sim_ns: 0,
                    waited_s: monotonic_ns().saturating_sub(t0) as f64 * 1e-9,
                });
            }
        }
    }

    /// Answers the current tick (once) and waits for the next one; returns it.
    ///
    /// # Real-time
    /// Does not allocate or panic; blocks until the plant's next tick (that is the point of the
    /// lockstep), at most for the timeout.
    pub fn advance(&mut self, stop: &dyn Fn() -> bool) -> Result<LockstepTick, LockstepError> {
        if !self.answered {
            self.send(AckKind::Done)?;
            self.answered = true;
        }
        let after = self.current.map(|t| t.seq);
        let t0 = monotonic_ns();
        let deadline = t0.saturating_add(self.settings.timeout.as_nanos() as u64);
        let ticks = &self.ticks;
        let (t, in_spin) = wait_with(
            &self.events,
            self.settings.spin,
            || deadline,
            stop,
            || {
                loop {
                    match ticks.receive_quiet() {
                        Ok(Some(t)) if after.is_some_and(|a| t.seq <= a) => continue,
                        Ok(t) => return Ok(t),
                        Err(_) => {
                            return Err(LockstepError::Link {
                                op: "receive a lockstep tick",
                            });
                        }
                    }
                }
            },
        )?;
        let Some(t) = t else {
            return Err(LockstepError::PlantSilent {
                last_seq: after,
                sim_ns: self.current.map_or(0, |t| t.sim_ns),
                waited_s: monotonic_ns().saturating_sub(t0) as f64 * 1e-9,
            });
        };
        self.stats.note(monotonic_ns().saturating_sub(t0), in_spin);
        let t = self.check(t)?;
        self.current = Some(t);
        self.answered = false;
        Ok(t)
    }

    /// While waiting for someone outside the lockstep (simulated time stands still): tells the
    /// plant, at most every 0.5 s of wall time, that this participant is alive.
    ///
    /// # Real-time
    /// Does not allocate or block.
    pub fn keep_alive(&mut self) -> Result<(), LockstepError> {
        let now = monotonic_ns();
        if now.saturating_sub(self.last_keepalive_ns) < 500_000_000 {
            return Ok(());
        }
        self.last_keepalive_ns = now;
        self.stats.keepalives += 1;
        self.send(AckKind::Waiting)
    }

    /// Leaves the lockstep (a clean exit): the plant stops waiting for this participant.
    pub fn leave(&mut self) {
        let _ = self.send(AckKind::Leave);
    }
}
