//! The tick's view of the links ([`Io`]), its iceoryx2 implementation ([`LinkIo`]), and the intake
//! thread that serves the learner's side of the links ([`spawn_intake`]).
//!
//! # Why the tick does not allocate, whoever connects when
//! iceoryx2 is pinned to 0.9.3, whose `loan_uninit`/`send`/`receive` do not allocate in the steady
//! state (0.10.0 allocates an `Rc` in every loan); the tick never uses a WaitSet (2 allocations
//! per wait) or an event wait (it must not block). But every `send` and `receive` of 0.9.3 first
//! updates the port's connections when the set of peers changed, and setting up a connection to a
//! new peer allocates: with every port but the policy subscriber on the tick thread (the layout
//! before this one), a learner connecting after start-up (episode and status subscribers, a
//! control publisher) cost the tick 75 allocations, counted with a counting allocator. So the tick
//! thread owns only the two ports whose peer is the plant — the state subscriber and the command
//! publisher — which connect during the warm-up, before the first counted tick. Everything the learner (or any observer) connects to — policy, control, episode
//! and status — lives on the intake thread, which may allocate. The two threads exchange data
//! through preallocated lock-free SPSC mailboxes ([`crate::rt::mailbox`]): control requests in,
//! statuses and finished episode records out, and empty record buffers back. A 0.4 MB episode
//! record is handed over as its `Box` (a pointer swap with an empty buffer from a pool made at
//! start-up), never copied in the tick; the intake thread copies it into the loaned sample.
//!
//! The step topic (`<prefix>/controller/step`, a [`StepMsg`] per policy step, for the planner and
//! the simulated plant's disturbances) and the plan topic (`<prefix>/plan`, MPC's plans) have
//! peers that come and go too (a planner starts after the controller), so they are the intake
//! thread's as well: the tick hands each step over through the same outgoing mailbox (a 384-byte
//! copy), and the intake thread validates each plan into the plan exchange
//! ([`crate::rt::slots::plan_exchange`]). With the learner gate on (simulated time) the tick
//! waits until the step is published ([`Io::steps_pending`]), so the plant and the planner see
//! it before the plant's next period; in real time it costs the planner the intake thread's
//! poll (at most a millisecond when idle).
//!
//! What remains: a *new plant-side peer* (a restarted plant, or an extra subscriber of the
//! command topic) makes the next state `receive` / command `send` set up its connection on the
//! tick thread, once per change. That is outside the learner's reach and shows in
//! `allocations_after_start` of `--summary`. The allocation test (`tests/no_alloc.rs`) runs the
//! real ports with learners connecting and disconnecting after start-up, and fails if a
//! dependency change brings an allocation into the tick.

use core::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use shared_types::link::{Link, LinkError, LinkFault, Pub, Sub, Topic};
use shared_types::{
    Command, ControlRequest, EpisodeRecord, PlantState, PolicyMsg, PolicyRejected, StatusMsg,
    StepMsg, Zeroed,
};

use crate::rt::mailbox::{Receiver, Sender, mailbox};
use crate::rt::slots::PolicyIntake;

/// A link operation that failed in the tick. `Copy`, built without allocating (iceoryx2's own
/// error codes, [`LinkFault`]); the descriptive [`LinkError`] is made off the tick
/// ([`IoError::describe`], for the summary and the log).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IoError {
    /// Receiving on a topic failed.
    Receive(LinkFault),
    /// Loaning or sending on a topic failed.
    Send(LinkFault),
    /// The mailbox to the intake thread for a topic was full (or, for episodes, no empty record
    /// buffer was back yet): a status is dropped, a record waits for the next tick.
    MailboxFull(Topic),
}

impl fmt::Display for IoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Receive(e) | Self::Send(e) => e.fmt(f),
            Self::MailboxFull(t) => write!(
                f,
                "the intake thread's mailbox for `{}` is full",
                t.suffix()
            ),
        }
    }
}

impl core::error::Error for IoError {}

impl IoError {
    /// The descriptive error, naming the service under `prefix` (allocates: not on the tick).
    pub fn describe(&self, prefix: &str) -> String {
        match self {
            Self::Receive(e) | Self::Send(e) => e.describe(prefix).to_string(),
            Self::MailboxFull(_) => std::format!("{self} (prefix `{prefix}`)"),
        }
    }
}

/// What the tick reads from and writes to the links.
pub trait Io {
    /// Drains the state topic; copies the newest unread state into `out` and returns `true`, or
    /// returns `false` when nothing new arrived.
    fn latest_state(&mut self, out: &mut PlantState) -> Result<bool, IoError>;
    /// The next unread control request, copied into `out`.
    fn next_request(&mut self, out: &mut ControlRequest) -> Result<bool, IoError>;
    /// Publishes a command.
    fn send_command(&mut self, c: &Command) -> Result<(), IoError>;
    /// Takes a finished episode record for publishing by swapping `rec` with an empty record
    /// buffer (no copy). On an error `rec` is unchanged: the record stays with the caller, who
    /// tries again on a later tick.
    fn hand_over_episode(&mut self, rec: &mut Box<EpisodeRecord>) -> Result<(), IoError>;
    /// Publishes a status.
    fn send_status(&mut self, s: &StatusMsg) -> Result<(), IoError>;
    /// Whether a control request is waiting for [`Io::next_request`] (it is not taken).
    fn request_waiting(&self) -> bool;
    /// Whether [`Io::hand_over_episode`] would succeed now (an empty record buffer is back).
    fn record_buffer_free(&self) -> bool;
    /// Publishes a policy step on the step topic.
    fn send_step(&mut self, s: &StepMsg) -> Result<(), IoError>;
    /// Whether steps handed to [`Io::send_step`] are not yet published (the intake thread's).
    fn steps_pending(&self) -> bool;
}

/// What the tick hands to the intake thread, in the order it happened.
#[derive(Debug)]
pub enum Outgoing {
    /// A finished episode record (its buffer comes back through the free-buffer mailbox).
    Episode(Box<EpisodeRecord>),
    /// A status.
    Status(StatusMsg),
    /// A policy step, for the step topic.
    Step(StepMsg),
}

/// Control requests waiting for the tick (the control topic itself buffers 16 more).
const REQUESTS: usize = 16 + 1;
/// Statuses and records waiting for the intake thread: 1.3 s of 50 Hz statuses.
const OUTGOING: usize = 64 + 1;
/// Episode record buffers: one recording, the others in flight (4 × 0.4 MB).
pub const RECORD_BUFFERS: usize = 4;
const FREE: usize = RECORD_BUFFERS + 1;
/// Wall time without a status after which the intake thread publishes the newest one again.
pub const STATUS_SILENCE: Duration = Duration::from_secs(1);

/// The tick's iceoryx2 ports (the plant's two topics) and its ends of the mailboxes to the intake
/// thread. Created on, and used only by, the tick thread.
#[derive(Debug)]
pub struct LinkIo {
    /// Keeps the node alive.
    pub link: Link,
    state: Sub<PlantState>,
    command: Pub<Command>,
    requests: Receiver<ControlRequest, REQUESTS>,
    outgoing: Sender<Outgoing, OUTGOING>,
    free: Receiver<Box<EpisodeRecord>, FREE>,
    /// Steps handed over, and (the intake thread's count) published or given up on.
    steps_sent: u64,
    steps_done: Arc<AtomicU64>,
}

/// The intake thread's ends of the mailboxes, made with the [`LinkIo`] they belong to; moved
/// into [`spawn_intake`].
#[derive(Debug)]
pub struct LearnerSide {
    requests: Sender<ControlRequest, REQUESTS>,
    outgoing: Receiver<Outgoing, OUTGOING>,
    free: Sender<Box<EpisodeRecord>, FREE>,
    steps_done: Arc<AtomicU64>,
}

impl LinkIo {
    /// Opens the node `<prefix>/controller` with the tick's two ports (state, command), and the
    /// mailboxes with [`RECORD_BUFFERS`] − 1 empty record buffers (the executor records into its
    /// own); returns the intake thread's ends with it.
    pub fn open(prefix: &str) -> Result<(Self, LearnerSide), LinkError> {
        let link = Link::open(prefix, "controller")?;
        let (req_tx, req_rx) = mailbox();
        let (out_tx, out_rx) = mailbox();
        let (mut free_tx, free_rx) = mailbox();
        for _ in 1..RECORD_BUFFERS {
            // Cannot fail: the mailbox holds RECORD_BUFFERS.
            let _ = free_tx.send(EpisodeRecord::new_boxed());
        }
        let steps_done = Arc::new(AtomicU64::new(0));
        Ok((
            Self {
                state: link.subscriber()?,
                command: link.publisher()?,
                requests: req_rx,
                outgoing: out_tx,
                free: free_rx,
                steps_sent: 0,
                steps_done: steps_done.clone(),
                link,
            },
            LearnerSide {
                requests: req_tx,
                outgoing: out_rx,
                free: free_tx,
                steps_done,
            },
        ))
    }

    /// Whether the plant is connected now (a command subscriber and a state publisher).
    pub fn plant_connected(&self) -> bool {
        self.command.subscribers() > 0 && self.state.publishers() > 0
    }
}

impl Io for LinkIo {
    /// # Real-time
    /// Does not allocate, block, or panic, also when the receive fails (`receive_quiet`: a
    /// `Copy` error, no message built).
    fn latest_state(&mut self, out: &mut PlantState) -> Result<bool, IoError> {
        let mut got = false;
        loop {
            match self.state.receive_quiet() {
                Ok(Some(s)) => {
                    *out = s;
                    got = true;
                }
                Ok(None) => return Ok(got),
                Err(e) => return Err(IoError::Receive(e)),
            }
        }
    }
    /// # Real-time
    /// Does not allocate, block, or panic (a mailbox read).
    fn next_request(&mut self, out: &mut ControlRequest) -> Result<bool, IoError> {
        Ok(self.requests.recv().map(|r| *out = r).is_some())
    }
    /// # Real-time
    /// Does not allocate, block, or panic, also when the send fails (`send_quiet`).
    fn send_command(&mut self, c: &Command) -> Result<(), IoError> {
        self.command.send_quiet(c).map_err(IoError::Send)
    }
    /// # Real-time
    /// Does not allocate, block, or panic: two mailbox operations and a pointer swap.
    fn hand_over_episode(&mut self, rec: &mut Box<EpisodeRecord>) -> Result<(), IoError> {
        if !self.outgoing.has_room() {
            return Err(IoError::MailboxFull(Topic::Episode));
        }
        let Some(mut empty) = self.free.recv() else {
            return Err(IoError::MailboxFull(Topic::Episode));
        };
        core::mem::swap(rec, &mut empty);
        // Cannot fail (checked above, and only this thread sends); were it to, the record would
        // be dropped here, which frees memory but does not allocate.
        let _ = self.outgoing.send(Outgoing::Episode(empty));
        Ok(())
    }
    /// # Real-time
    /// Does not allocate, block, or panic (a 136-byte copy into the mailbox).
    fn send_status(&mut self, s: &StatusMsg) -> Result<(), IoError> {
        self.outgoing
            .send(Outgoing::Status(*s))
            .map_err(|_| IoError::MailboxFull(Topic::Status))
    }
    /// # Real-time
    /// Does not allocate, block, or panic (an atomic load).
    fn request_waiting(&self) -> bool {
        self.requests.has_item()
    }
    /// # Real-time
    /// Does not allocate, block, or panic (two atomic loads).
    fn record_buffer_free(&self) -> bool {
        self.outgoing.has_room() && self.free.has_item()
    }
    /// # Real-time
    /// Does not allocate, block, or panic (a 384-byte copy into the mailbox).
    fn send_step(&mut self, s: &StepMsg) -> Result<(), IoError> {
        self.outgoing
            .send(Outgoing::Step(*s))
            .map_err(|_| IoError::MailboxFull(Topic::Step))?;
        self.steps_sent += 1;
        Ok(())
    }
    /// # Real-time
    /// Does not allocate, block, or panic (an atomic load).
    fn steps_pending(&self) -> bool {
        self.steps_done.load(Ordering::Acquire) < self.steps_sent
    }
}

/// The intake thread's counters (shared with the tick thread's owner for the summary).
#[derive(Debug, Default)]
pub struct IntakeStats {
    episodes_published: AtomicU64,
    statuses_published: AtomicU64,
    statuses_repeated: AtomicU64,
    requests_forwarded: AtomicU64,
    send_errors: AtomicU64,
    receive_errors: AtomicU64,
    steps_published: AtomicU64,
    plans_received: AtomicU64,
}

/// A snapshot of [`IntakeStats`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct IntakeCounts {
    /// Episode records published.
    pub episodes_published: u64,
    /// Statuses published.
    pub statuses_published: u64,
    /// Of those, the newest status published again after a second of wall time without one
    /// (the tick publishes none while it holds simulated time still for the learner).
    pub statuses_repeated: u64,
    /// Control requests passed on to the tick.
    pub requests_forwarded: u64,
    /// Failed publishes (episode or status).
    pub send_errors: u64,
    /// Failed receives (policy, plan or control).
    pub receive_errors: u64,
    /// Policy steps published on the step topic.
    pub steps_published: u64,
    /// Plans received on the plan topic (accepted or not).
    pub plans_received: u64,
}

impl IntakeStats {
    /// The counts now.
    pub fn counts(&self) -> IntakeCounts {
        let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
        IntakeCounts {
            episodes_published: l(&self.episodes_published),
            statuses_published: l(&self.statuses_published),
            statuses_repeated: l(&self.statuses_repeated),
            requests_forwarded: l(&self.requests_forwarded),
            send_errors: l(&self.send_errors),
            receive_errors: l(&self.receive_errors),
            steps_published: l(&self.steps_published),
            plans_received: l(&self.plans_received),
        }
    }
    fn bump(a: &AtomicU64) {
        a.fetch_add(1, Ordering::Relaxed);
    }
}

/// A running intake thread; stops (after publishing what the tick handed over) and joins on drop.
#[derive(Debug)]
pub struct IntakeThread {
    stop: Arc<AtomicBool>,
    stats: Arc<IntakeStats>,
    handle: Option<JoinHandle<()>>,
}

impl IntakeThread {
    /// Its counters.
    pub fn counts(&self) -> IntakeCounts {
        self.stats.counts()
    }
    /// Stops the thread and waits for it; returns its final counts.
    pub fn stop(mut self) -> IntakeCounts {
        self.shutdown();
        self.stats.counts()
    }
    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

impl Drop for IntakeThread {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The learner's four ports, the step publisher and (with a plan intake) the plan subscriber, on
/// the intake thread's own node.
struct LearnerPorts {
    link: Link,
    policy: Sub<PolicyMsg>,
    control: Sub<ControlRequest>,
    episode: Pub<EpisodeRecord>,
    status: Pub<StatusMsg>,
    step: Pub<StepMsg>,
    plan: Option<Sub<PolicyMsg>>,
}

impl LearnerPorts {
    fn open(prefix: &str, plans: bool) -> Result<Self, LinkError> {
        let link = Link::open(prefix, "controller-policy")?;
        Ok(Self {
            policy: link.subscriber()?,
            control: link.subscriber()?,
            episode: link.publisher()?,
            status: link.publisher()?,
            step: link.publisher()?,
            plan: if plans {
                Some(link.subscriber_on(Topic::Plan)?)
            } else {
                None
            },
            link,
        })
    }
}

struct Intake<F, G> {
    ports: LearnerPorts,
    side: LearnerSide,
    policies: PolicyIntake,
    plans: Option<PolicyIntake>,
    on_result: F,
    on_plan: G,
    stats: Arc<IntakeStats>,
    /// The newest status the tick handed over, and when a status last went out.
    last_status: Option<StatusMsg>,
    status_at: Instant,
    /// [`Intake::peers`] after the last dead-node cleanup.
    peers_seen: [usize; 6],
}

impl<F, G> Intake<F, G>
where
    F: Fn(u64, Result<u64, PolicyRejected>),
    G: Fn(u64, Result<u64, PolicyRejected>),
{
    /// One pass over everything; returns whether there was anything to do.
    fn pass(&mut self) -> bool {
        let mut busy = false;
        // Plans first: each is for the step the planner saw last, and the tick may be waiting.
        if let (Some(sub), Some(plans)) = (&self.ports.plan, self.plans.as_mut()) {
            loop {
                match sub.receive() {
                    Ok(Some(p)) => {
                        busy = true;
                        IntakeStats::bump(&self.stats.plans_received);
                        let id = p.policy_id;
                        (self.on_plan)(id, plans.offer(&p));
                    }
                    Ok(None) => break,
                    Err(_) => {
                        IntakeStats::bump(&self.stats.receive_errors);
                        break;
                    }
                }
            }
        }
        loop {
            match self.ports.policy.receive() {
                Ok(Some(p)) => {
                    busy = true;
                    let id = p.policy_id;
                    (self.on_result)(id, self.policies.offer(&p));
                }
                Ok(None) => break,
                Err(_) => {
                    IntakeStats::bump(&self.stats.receive_errors);
                    break;
                }
            }
        }
        // Requests the tick has no room for yet stay in the control topic's buffer.
        while self.side.requests.has_room() {
            match self.ports.control.receive() {
                Ok(Some(r)) => {
                    busy = true;
                    let _ = self.side.requests.send(*r);
                    IntakeStats::bump(&self.stats.requests_forwarded);
                }
                Ok(None) => break,
                Err(_) => {
                    IntakeStats::bump(&self.stats.receive_errors);
                    break;
                }
            }
        }
        while let Some(out) = self.side.outgoing.recv() {
            busy = true;
            let (sent, counter) = match out {
                Outgoing::Episode(rec) => {
                    // SAFETY: both are valid EpisodeRecords; copied in place (0.4 MB, never on
                    // the stack).
                    let sent = self
                        .ports
                        .episode
                        .send_with(|dst| unsafe { core::ptr::copy_nonoverlapping(&*rec, dst, 1) });
                    // Cannot fail: RECORD_BUFFERS boxes exist and the mailbox holds them all.
                    let _ = self.side.free.send(rec);
                    (sent, &self.stats.episodes_published)
                }
                Outgoing::Status(s) => {
                    self.last_status = Some(s);
                    self.status_at = Instant::now();
                    (self.ports.status.send(&s), &self.stats.statuses_published)
                }
                Outgoing::Step(s) => {
                    let sent = self.ports.step.send(&s);
                    // Published or given up on: the tick waits for neither any longer.
                    self.side.steps_done.fetch_add(1, Ordering::Release);
                    (sent, &self.stats.steps_published)
                }
            };
            match sent {
                Ok(()) => IntakeStats::bump(counter),
                Err(_) => IntakeStats::bump(&self.stats.send_errors),
            }
        }
        busy
    }

    /// After [`STATUS_SILENCE`] without a status, publishes the newest one again: the learner
    /// takes any status as the controller's heartbeat, and a tick holding simulated time still
    /// for the learner publishes none (at 10 Hz in real time this never fires).
    fn repeat_status(&mut self) {
        if self.status_at.elapsed() < STATUS_SILENCE {
            return;
        }
        self.status_at = Instant::now();
        if let Some(s) = &self.last_status {
            match self.ports.status.send(s) {
                Ok(()) => {
                    IntakeStats::bump(&self.stats.statuses_published);
                    IntakeStats::bump(&self.stats.statuses_repeated);
                }
                Err(_) => IntakeStats::bump(&self.stats.send_errors),
            }
        }
    }

    /// The learner-side peer counts: policy, control and plan publishers, episode, status and
    /// step subscribers (reads of the services' shared-memory counters; no allocation).
    fn peers(&self) -> [usize; 6] {
        [
            self.ports.policy.publishers(),
            self.ports.control.publishers(),
            self.ports.episode.subscribers(),
            self.ports.status.subscribers(),
            self.ports.step.subscribers(),
            self.ports.plan.as_ref().map_or(0, |p| p.publishers()),
        ]
    }

    /// Once a second: history to late status subscribers; and, when the learner-side peers
    /// changed since the last look, dead nodes' resources removed.
    ///
    /// The cleanup lists every iceoryx2 node on the machine (a directory scan and a formatted
    /// name per entry): about 2,400 allocations per call on the test machine, which made the
    /// whole of the controller's steady-state allocation rate when it ran once a second (issue
    /// 21, item 12). A dead learner's ports stay counted until then; the next process to open a
    /// node (a restarted learner) removes them itself ([`Link::open`]), and its ports change the
    /// counts, which runs this cleanup too.
    fn upkeep(&mut self) {
        let _ = self.ports.status.update_connections();
        let now = self.peers();
        if now != self.peers_seen {
            self.ports.link.cleanup_dead_nodes();
            self.peers_seen = self.peers();
        }
    }
}

/// Starts the intake thread, on its own node `<prefix>/controller-policy` (iceoryx2 ports are not
/// `Send`): it receives policies and copies and validates each into a free slot (`policies`),
/// passes control requests to the tick, publishes the statuses and episode records the tick
/// hands over (returning each record buffer), publishes the newest status again after
/// [`STATUS_SILENCE`] without one, and once a second delivers status history to late
/// subscribers and, when the learner-side peers changed, removes dead nodes' resources. It polls every millisecond when idle. Returns
/// once its ports exist, or the link error.
///
/// `on_result` is called for every policy (logging; runs on the intake thread).
///
/// It also publishes the policy steps the tick hands over on `<prefix>/controller/step`. Without
/// a plan intake no plan is taken ([`spawn_intake_with_plans`]).
pub fn spawn_intake(
    prefix: &str,
    side: LearnerSide,
    policies: PolicyIntake,
    on_result: impl Fn(u64, Result<u64, PolicyRejected>) + Send + 'static,
) -> Result<IntakeThread, LinkError> {
    start_intake(prefix, side, policies, None, on_result, |_, _| {})
}

/// As [`spawn_intake`], and subscribes `<prefix>/plan` (MPC): each plan is copied and validated
/// into the plan exchange (`plans`, from [`crate::rt::slots::plan_exchange`]) against the
/// episode running; `on_plan` is called for every plan (logging; runs on the intake thread).
pub fn spawn_intake_with_plans(
    prefix: &str,
    side: LearnerSide,
    policies: PolicyIntake,
    plans: PolicyIntake,
    on_result: impl Fn(u64, Result<u64, PolicyRejected>) + Send + 'static,
    on_plan: impl Fn(u64, Result<u64, PolicyRejected>) + Send + 'static,
) -> Result<IntakeThread, LinkError> {
    start_intake(prefix, side, policies, Some(plans), on_result, on_plan)
}

fn start_intake(
    prefix: &str,
    side: LearnerSide,
    policies: PolicyIntake,
    plans: Option<PolicyIntake>,
    on_result: impl Fn(u64, Result<u64, PolicyRejected>) + Send + 'static,
    on_plan: impl Fn(u64, Result<u64, PolicyRejected>) + Send + 'static,
) -> Result<IntakeThread, LinkError> {
    let stop = Arc::new(AtomicBool::new(false));
    let stats = Arc::new(IntakeStats::default());
    let (tx, rx) = std::sync::mpsc::channel::<Result<(), LinkError>>();
    let prefix = prefix.to_string();
    let (stop2, stats2) = (stop.clone(), stats.clone());
    let handle = std::thread::Builder::new()
        .name("intake".into())
        .spawn(move || {
            let ports = match LearnerPorts::open(&prefix, plans.is_some()) {
                Ok(p) => {
                    let _ = tx.send(Ok(()));
                    p
                }
                Err(e) => {
                    let _ = tx.send(Err(e));
                    return;
                }
            };
            let mut intake = Intake {
                ports,
                side,
                policies,
                plans,
                on_result,
                on_plan,
                stats: stats2,
                last_status: None,
                status_at: Instant::now(),
                peers_seen: [0; 6],
            };
            intake.peers_seen = intake.peers();
            let mut last_upkeep = Instant::now();
            while !stop2.load(Ordering::SeqCst) {
                let busy = intake.pass();
                intake.repeat_status();
                if last_upkeep.elapsed() > Duration::from_secs(1) {
                    intake.upkeep();
                    last_upkeep = Instant::now();
                }
                if !busy {
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
            // What the tick handed over before it stopped still goes out.
            intake.pass();
        })
        .map_err(|e| LinkError {
            op: "spawn",
            name: "intake".into(),
            reason: e.to_string(),
        })?;
    match rx.recv() {
        Ok(Ok(())) => Ok(IntakeThread {
            stop,
            stats,
            handle: Some(handle),
        }),
        Ok(Err(e)) => {
            let _ = handle.join();
            Err(e)
        }
        Err(_) => Err(LinkError {
            op: "start",
            name: "intake".into(),
            reason: "the thread ended early".into(),
        }),
    }
}
