//! The tick's view of the links ([`Io`]), its iceoryx2 implementation ([`LinkIo`]), and the policy
//! intake thread ([`spawn_policy_intake`]).
//!
//! Why these calls: iceoryx2 is pinned to 0.9.3, whose `loan_uninit`/`send`/`receive` do not
//! allocate (0.10.0 allocates an `Rc` in every loan); the tick uses only those three, never a
//! WaitSet (2 allocations per wait) or an event wait (it must not block). The allocation test
//! (`tests/no_alloc.rs`) runs the real ports and fails if a dependency change breaks this.

use core::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use shared_types::link::{Link, LinkError, Pub, Sub, Topic};
use shared_types::{Command, ControlRequest, EpisodeRecord, PlantState, PolicyMsg, StatusMsg};

use crate::slots::PolicyIntake;

/// A link operation that failed in the tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IoError {
    /// Receiving on a topic failed.
    Receive(Topic),
    /// Loaning or sending on a topic failed.
    Send(Topic),
}

impl fmt::Display for IoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Receive(t) => write!(f, "cannot receive on `{}`", t.suffix()),
            Self::Send(t) => write!(f, "cannot send on `{}`", t.suffix()),
        }
    }
}

impl core::error::Error for IoError {}

/// What the tick reads from and writes to the links.
pub trait Io {
    /// Drains the state topic; copies the newest unread state into `out` and returns `true`, or
    /// returns `false` when nothing new arrived.
    fn latest_state(&mut self, out: &mut PlantState) -> Result<bool, IoError>;
    /// The next unread control request, copied into `out`.
    fn next_request(&mut self, out: &mut ControlRequest) -> Result<bool, IoError>;
    /// Publishes a command.
    fn send_command(&mut self, c: &Command) -> Result<(), IoError>;
    /// Publishes an episode record.
    fn send_episode(&mut self, r: &EpisodeRecord) -> Result<(), IoError>;
    /// Publishes a status.
    fn send_status(&mut self, s: &StatusMsg) -> Result<(), IoError>;
    /// Periodic upkeep (history delivery to late subscribers); called with the heartbeat.
    fn maintain(&mut self) {}
}

/// The tick's iceoryx2 ports (created on, and used only by, the tick thread).
#[derive(Debug)]
pub struct LinkIo {
    /// Keeps the node alive.
    pub link: Link,
    state: Sub<PlantState>,
    control: Sub<ControlRequest>,
    command: Pub<Command>,
    episode: Pub<EpisodeRecord>,
    status: Pub<StatusMsg>,
}

impl LinkIo {
    /// Opens the node `<prefix>/controller` and the tick's five ports.
    pub fn open(prefix: &str) -> Result<Self, LinkError> {
        let link = Link::open(prefix, "controller")?;
        Ok(Self {
            state: link.subscriber()?,
            control: link.subscriber()?,
            command: link.publisher()?,
            episode: link.publisher()?,
            status: link.publisher()?,
            link,
        })
    }

    /// Subscribers of the command topic (the plant) connected now.
    pub fn plant_connected(&self) -> bool {
        self.command.subscribers() > 0 && self.state.publishers() > 0
    }

    /// Subscribers on the episode topic now.
    pub fn episode_subscribers(&self) -> usize {
        self.episode.subscribers()
    }
}

impl Io for LinkIo {
    /// # Real-time
    /// Does not allocate, block, or panic.
    fn latest_state(&mut self, out: &mut PlantState) -> Result<bool, IoError> {
        let mut got = false;
        loop {
            match self.state.receive() {
                Ok(Some(s)) => {
                    *out = *s;
                    got = true;
                }
                Ok(None) => return Ok(got),
                Err(_) => return Err(IoError::Receive(Topic::State)),
            }
        }
    }
    /// # Real-time
    /// Does not allocate, block, or panic.
    fn next_request(&mut self, out: &mut ControlRequest) -> Result<bool, IoError> {
        match self.control.receive() {
            Ok(Some(r)) => {
                *out = *r;
                Ok(true)
            }
            Ok(None) => Ok(false),
            Err(_) => Err(IoError::Receive(Topic::Control)),
        }
    }
    /// # Real-time
    /// Does not allocate, block, or panic.
    fn send_command(&mut self, c: &Command) -> Result<(), IoError> {
        self.command
            .send(c)
            .map_err(|_| IoError::Send(Topic::Command))
    }
    /// # Real-time
    /// Does not allocate, block, or panic (a 0.4 MB copy into the loaned sample).
    fn send_episode(&mut self, r: &EpisodeRecord) -> Result<(), IoError> {
        self.episode
            .send(r)
            .map_err(|_| IoError::Send(Topic::Episode))
    }
    /// # Real-time
    /// Does not allocate, block, or panic.
    fn send_status(&mut self, s: &StatusMsg) -> Result<(), IoError> {
        self.status
            .send(s)
            .map_err(|_| IoError::Send(Topic::Status))
    }
    fn maintain(&mut self) {
        let _ = self.status.update_connections();
    }
}

/// A running policy intake thread; stops and joins on drop.
#[derive(Debug)]
pub struct IntakeThread {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl IntakeThread {
    /// Stops the thread and waits for it.
    pub fn stop(mut self) {
        self.shutdown();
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

/// Starts the thread that receives policies (its own node `<prefix>/controller-policy`, since
/// iceoryx2 ports are not `Send`), copies and validates each into a free slot, and removes dead
/// nodes' resources once a second. Returns once the subscriber exists, or the link error.
///
/// `on_result` is called for every policy (logging; runs on the intake thread).
pub fn spawn_policy_intake(
    prefix: &str,
    mut intake: PolicyIntake,
    on_result: impl Fn(u64, Result<u64, shared_types::PolicyRejected>) + Send + 'static,
) -> Result<IntakeThread, LinkError> {
    let stop = Arc::new(AtomicBool::new(false));
    let (tx, rx) = std::sync::mpsc::channel::<Result<(), LinkError>>();
    let prefix = prefix.to_string();
    let stop2 = stop.clone();
    let handle = std::thread::Builder::new()
        .name("policy-intake".into())
        .spawn(move || {
            let opened = Link::open(&prefix, "controller-policy")
                .and_then(|l| l.subscriber::<PolicyMsg>().map(|s| (l, s)));
            let (link, sub) = match opened {
                Ok(v) => {
                    let _ = tx.send(Ok(()));
                    v
                }
                Err(e) => {
                    let _ = tx.send(Err(e));
                    return;
                }
            };
            let mut last_cleanup = Instant::now();
            while !stop2.load(Ordering::SeqCst) {
                let mut got = false;
                while let Ok(Some(p)) = sub.receive() {
                    got = true;
                    let id = p.policy_id;
                    on_result(id, intake.offer(&p));
                }
                if last_cleanup.elapsed() > Duration::from_secs(1) {
                    link.cleanup_dead_nodes();
                    last_cleanup = Instant::now();
                }
                if !got {
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
        })
        .map_err(|e| LinkError {
            op: "spawn",
            name: "policy-intake".into(),
            reason: e.to_string(),
        })?;
    match rx.recv() {
        Ok(Ok(())) => Ok(IntakeThread {
            stop,
            handle: Some(handle),
        }),
        Ok(Err(e)) => {
            let _ = handle.join();
            Err(e)
        }
        Err(_) => Err(LinkError {
            op: "start",
            name: "policy-intake".into(),
            reason: "the thread ended early".into(),
        }),
    }
}
