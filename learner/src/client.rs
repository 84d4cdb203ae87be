//! The learner's side of the learner link: publish policies, request episodes, collect records,
//! watch the controller's heartbeat.
//!
//! The protocol (controller-rt's README): a `PolicyMsg` on `policy` (ids strictly increasing,
//! the run's token), then a `ControlRequest` `RunEpisodes` on `control` (request ids strictly
//! increasing) naming the policy; the controller resets, runs, and publishes one `EpisodeRecord` per
//! episode on `episode`. Any abort ends the request; the learner asks again for the rest. Status
//! heartbeats on `status` carry the mode, counters and the last rejection.

use std::time::{Duration, Instant};
use tracing::{info, warn};

use shared_types::link::{Link, LinkError, Pub, Sub};
use shared_types::{
    ControlKind, ControlRequest, ControllerMode, EpisodeRecord, MAX_JOINTS, PolicyMsg,
    PolicyRejected, StatusMsg, Zeroed,
};

/// Failures talking to the controller.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// No heartbeat from the controller.
    #[error(
        "controller-rt is not answering: no status heartbeat for {0:.1} s (is it running with prefix `{1}` and this run's token, run.token?)"
    )]
    ControllerGone(f64, String),
    /// The controller rejected our policy.
    #[error("controller-rt rejected policy {policy_id}: {reason}")]
    PolicyRejected {
        /// The policy.
        policy_id: u64,
        /// Why.
        reason: PolicyRejected,
    },
    /// The controller rejected our request.
    #[error("controller-rt rejected request {request_id} (code {code}, detail {a}/{b})")]
    RequestRejected {
        /// The request.
        request_id: u64,
        /// The rejection code (101–110).
        code: u32,
        /// Detail a.
        a: u64,
        /// Detail b.
        b: u64,
    },
    /// Episodes did not come within the time-outs and retries.
    #[error("no episode record for {0} attempts of {1:.0} s each")]
    Timeout(usize, f64),
    /// A shutdown was requested (SIGINT/SIGTERM).
    #[error("interrupted")]
    Interrupted,
}

/// A connection to one controller.
pub struct ControllerClient {
    policy: Pub<PolicyMsg>,
    control: Pub<ControlRequest>,
    episodes: Sub<EpisodeRecord>,
    status: Sub<StatusMsg>,
    last_status: Option<StatusMsg>,
    last_status_at: Option<Instant>,
    link: Link,
    token: u64,
    /// Messages dropped because they do not carry the run's token.
    untrusted: Untrusted,
    /// Fresh plant states with the plant's `COMMAND_REJECTED` flag, summed over the records
    /// received (`EpisodeRecord::plant_clamp_events`).
    plant_clamp_events: u64,
    /// Seconds without heartbeat after which the controller counts as gone.
    pub heartbeat_timeout: f64,
}

/// Learner-link messages dropped because their token is not the run's (another run's controller
/// on the same prefix, a misconfigured or stray process).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Untrusted {
    /// Episode records.
    pub records: u64,
    /// Status messages.
    pub statuses: u64,
}

impl std::fmt::Debug for ControllerClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ControllerClient")
            .field("prefix", &self.link.prefix())
            .finish()
    }
}

/// What came back for one request.
#[derive(Debug, Default)]
pub struct Collected {
    /// Records of this request (in arrival order), clean or not.
    pub records: Vec<Box<EpisodeRecord>>,
    /// Records of other (earlier) requests that arrived meanwhile: not this request's episodes,
    /// but episodes the arm ran, for the dataset.
    pub stray: Vec<Box<EpisodeRecord>>,
    /// Whether the request ended early (an abort or a rejection).
    pub ended_early: bool,
    /// The controller refused the request's policy (then the request ends without an episode:
    /// see [`ControllerClient::end_rejected`]).
    pub rejected: Option<PolicyRejected>,
}

fn copy_record(r: &EpisodeRecord) -> Box<EpisodeRecord> {
    let mut b = EpisodeRecord::new_boxed();
    b.as_mut().clone_from(r);
    b
}

fn interrupted() -> bool {
    shared_types::link::shutdown_requested()
}

impl ControllerClient {
    /// Opens the learner's ports under `prefix`.
    pub fn open(prefix: &str, token: u64, heartbeat_timeout: f64) -> Result<Self, ClientError> {
        let link = Link::open(prefix, "learner")?;
        Ok(Self {
            policy: link.publisher()?,
            control: link.publisher()?,
            episodes: link.subscriber()?,
            status: link.subscriber()?,
            last_status: None,
            last_status_at: None,
            link,
            token,
            untrusted: Untrusted::default(),
            plant_clamp_events: 0,
            heartbeat_timeout,
        })
    }

    /// Reads pending status messages; returns the newest seen so far. A status without the
    /// run's token is dropped and counted ([`ControllerClient::untrusted`]).
    pub fn poll_status(&mut self) -> Result<Option<StatusMsg>, ClientError> {
        while let Some(s) = self.status.receive()? {
            if s.token != self.token {
                self.untrusted.statuses += 1;
                if self.untrusted.statuses == 1 {
                    warn!(
                        "dropped a status message without this run's token (token {}, seq {}) on prefix `{}`: another run or a stray process publishes there; counted in the summary",
                        s.token,
                        s.seq,
                        self.link.prefix()
                    );
                }
                continue;
            }
            self.last_status = Some(*s);
            self.last_status_at = Some(Instant::now());
        }
        Ok(self.last_status)
    }

    /// Waits for a heartbeat (up to `timeout`); says so on stderr while waiting.
    pub fn wait_for_controller(&mut self, timeout: Duration) -> Result<StatusMsg, ClientError> {
        let start = Instant::now();
        let mut said = false;
        loop {
            if interrupted() {
                return Err(ClientError::Interrupted);
            }
            self.poll_status()?;
            if let (Some(s), Some(at)) = (self.last_status, self.last_status_at)
                && at.elapsed().as_secs_f64() < self.heartbeat_timeout
                && self.policy.subscribers() > 0
                && self.control.subscribers() > 0
            {
                return Ok(s);
            }
            if start.elapsed() > timeout {
                return Err(ClientError::ControllerGone(
                    start.elapsed().as_secs_f64(),
                    self.link.prefix().into(),
                ));
            }
            if !said && start.elapsed() > Duration::from_secs(2) {
                info!(
                    "waiting for controller-rt on prefix `{}` ...",
                    self.link.prefix()
                );
                said = true;
            }
            self.policy.update_connections()?;
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Connects to the ports of a controller that came back (a restart): the policy publisher's
    /// history hands the new policy subscriber the last policy published.
    fn reconnect(&mut self) -> Result<(), ClientError> {
        self.wait_for_controller(Duration::from_secs_f64(self.heartbeat_timeout))?;
        self.policy.update_connections()?;
        self.control.update_connections()?;
        Ok(())
    }

    /// Publishes a policy (copied into the loaned sample in place; it must carry the run's token).
    pub fn publish_policy(&mut self, p: &PolicyMsg) -> Result<(), ClientError> {
        self.policy.send(p)?;
        Ok(())
    }

    /// Sends a control request (the token is set here).
    pub fn send_request(&mut self, mut r: ControlRequest) -> Result<(), ClientError> {
        r.token = self.token;
        self.control.send(&r)?;
        Ok(())
    }

    /// Asks the controller to stop what runs.
    pub fn stop(&mut self, request_id: u64) -> Result<(), ClientError> {
        let mut r = blank_request();
        r.kind = ControlKind::Stop as u32;
        r.request_id = request_id;
        self.send_request(r)
    }

    /// Runs one request and collects its records until `n` arrived, the request ended early, or
    /// `timeout` passed without a record. Heartbeat loss is waited out (up to the heartbeat
    /// time-out, then an error).
    pub fn run_request(
        &mut self,
        req: ControlRequest,
        timeout: Duration,
    ) -> Result<Collected, ClientError> {
        let rid = req.request_id;
        let pid = req.policy_id;
        let n = req.n_episodes as usize;
        self.send_request(req)?;
        let mut out = Collected::default();
        let mut last_progress = Instant::now();
        let mut gone_since: Option<Instant> = None;
        loop {
            if interrupted() {
                return Err(ClientError::Interrupted);
            }
            while let Some(r) = self.episodes.receive()? {
                if !self.trusted(&r) {
                    continue;
                }
                if r.request_id != rid {
                    // A record of an older request (e.g. after a retry).
                    out.stray.push(copy_record(&r));
                    continue;
                }
                let b = copy_record(&r);
                let aborted = !b.is_clean();
                out.records.push(b);
                last_progress = Instant::now();
                if aborted {
                    out.ended_early = true;
                    return Ok(out);
                }
                if out.records.len() >= n {
                    return Ok(out);
                }
            }
            if let Some(s) = self.poll_status()? {
                // Untrusted (code 1) never names a policy of ours (they carry the token): it is a
                // stray process's policy that took our id, not a refusal of our update.
                if s.last_reject_code != 0
                    && s.last_reject_code < 100
                    && s.last_reject_code != shared_types::PolicyRejected::Untrusted.code()
                    && s.last_reject_policy_id == pid
                    && let Some(reason) = s.last_reject()
                {
                    out.rejected = Some(reason);
                    out.ended_early = true;
                    return Ok(out);
                }
                // 101 (untrusted) never names a request of ours (they carry the token): it is a
                // stray process's request that took our id.
                if s.last_reject_code > 100
                    && s.last_reject_code != 101
                    && s.last_reject_policy_id == rid
                {
                    return Err(ClientError::RequestRejected {
                        request_id: rid,
                        code: s.last_reject_code,
                        a: s.last_reject_a,
                        b: s.last_reject_b,
                    });
                }
            }
            let beat_age = self
                .last_status_at
                .map_or(f64::INFINITY, |t| t.elapsed().as_secs_f64());
            if beat_age > self.heartbeat_timeout.min(2.0) {
                let limit = self.heartbeat_timeout;
                let since = *gone_since.get_or_insert_with(|| {
                    warn!(
                        "controller-rt heartbeat stopped ({beat_age:.1} s without a status on prefix `{}`, request {rid} in flight); waiting up to {limit:.0} s (run.heartbeat_timeout_s) for it to come back",
                        self.link.prefix()
                    );
                    Instant::now()
                });
                if since.elapsed().as_secs_f64() > self.heartbeat_timeout {
                    return Err(ClientError::ControllerGone(
                        beat_age,
                        self.link.prefix().into(),
                    ));
                }
                last_progress = Instant::now();
            } else if let Some(since) = gone_since.take() {
                info!(
                    "controller-rt is back after {:.1} s; request {rid} ended with {} of {n} records, asking again for the rest",
                    since.elapsed().as_secs_f64(),
                    out.records.len()
                );
                // A restarted controller knows nothing of our request nor of the policy: connect
                // to its new ports (the policy publisher hands the new subscriber the last policy
                // from its history), then the caller re-requests.
                self.reconnect()?;
                out.ended_early = true;
                return Ok(out);
            }
            if last_progress.elapsed() > timeout {
                return Ok(out);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Ends request `rid` whose policy the controller refused: asks it to stop (with request id
    /// `stop_id`) and collects into `out` the record that ends the request (an aborted attempt of
    /// no steps, which still has an episode id) and any other that arrives, for up to `timeout`.
    pub fn end_rejected(
        &mut self,
        rid: u64,
        stop_id: u64,
        timeout: Duration,
        out: &mut Collected,
    ) -> Result<(), ClientError> {
        self.stop(stop_id)?;
        let start = Instant::now();
        while start.elapsed() < timeout {
            if interrupted() {
                return Err(ClientError::Interrupted);
            }
            while let Some(r) = self.episodes.receive()? {
                if !self.trusted(&r) {
                    continue;
                }
                if r.request_id == rid {
                    out.records.push(copy_record(&r));
                    return Ok(());
                }
                out.stray.push(copy_record(&r));
            }
            self.poll_status()?;
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }

    /// Whether a record carries the run's token; one that does not is counted and dropped, one
    /// that does adds its plant clamps to the count.
    fn trusted(&mut self, r: &EpisodeRecord) -> bool {
        if r.token != self.token {
            self.untrusted.records += 1;
            if self.untrusted.records == 1 {
                warn!(
                    "dropped an episode record without this run's token (token {}, request {}, episode {}) on prefix `{}`: another run or a stray process publishes there; counted in the summary",
                    r.token,
                    r.request_id,
                    r.episode_id,
                    self.link.prefix()
                );
            }
            return false;
        }
        self.plant_clamp_events += u64::from(r.plant_clamp_events);
        true
    }

    /// Messages dropped so far for want of the run's token.
    pub fn untrusted(&self) -> Untrusted {
        self.untrusted
    }

    /// The plant's clamp flags summed over the trusted records received so far.
    pub fn plant_clamp_events(&self) -> u64 {
        self.plant_clamp_events
    }

    /// The newest status, if any arrived.
    pub fn last_status(&self) -> Option<StatusMsg> {
        self.last_status
    }

    /// Whether the controller is in a mode that accepts a new request.
    pub fn is_idle(&self) -> bool {
        self.last_status.is_some_and(|s| {
            matches!(
                ControllerMode::from_u32(s.mode),
                Some(ControllerMode::Hold | ControllerMode::Starting)
            )
        })
    }

    /// Cleans dead nodes' resources (after a crash of a peer).
    pub fn cleanup(&self) {
        self.link.cleanup_dead_nodes();
    }
}

/// A zeroed request.
pub fn blank_request() -> ControlRequest {
    ControlRequest {
        token: 0,
        request_id: 0,
        policy_id: 0,
        noise_seed: 0,
        kind: ControlKind::RunEpisodes as u32,
        condition: 0,
        n_episodes: 0,
        noisy: 1,
        n_joints: 0,
        planned: 0,
        reset_q: [0.0; MAX_JOINTS],
    }
}

/// The learner's client of a simulated plant's admin service (`<prefix>/admin`), for the
/// evaluation's disturbances (`[disturbance]`): it sends a request without waiting (in lockstep
/// the plant takes admin requests only while simulated time runs, that is during the next
/// request's episode) and checks the plant's ack afterwards.
pub struct AdminClient {
    _link: Link,
    tx: Pub<shared_types::AdminMsg>,
    acks: Sub<shared_types::AdminMsg>,
    seq: u64,
    /// Requests sent whose ack has not come yet: `(seq, what)`.
    pending: Vec<(u64, String)>,
}

impl std::fmt::Debug for AdminClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AdminClient")
            .field("seq", &self.seq)
            .field("pending", &self.pending)
            .finish()
    }
}

/// A failure of the admin service.
#[derive(Debug, thiserror::Error)]
pub enum AdminError {
    /// The link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// No simulated plant answers on the prefix.
    #[error(
        "no simulated plant's admin service on prefix `{0}`: a disturbance ([disturbance]) needs sim-plant (a real arm has none)"
    )]
    NoPlant(String),
    /// The plant refused the request.
    #[error("the plant refused {what}: {status}")]
    Refused {
        /// The request.
        what: String,
        /// The ack's status.
        status: String,
    },
    /// No ack came.
    #[error("the plant did not acknowledge {0} within {1:.0} s")]
    NoAck(String, f64),
}

impl AdminClient {
    /// Opens `<prefix>/admin` (a publisher and the ack subscriber).
    pub fn open(prefix: &str) -> Result<Self, AdminError> {
        let link = Link::open(prefix, "learner-admin")?;
        let tx = link.publisher()?;
        let acks = link.subscriber()?;
        Ok(Self {
            _link: link,
            tx,
            acks,
            seq: 0,
            pending: Vec::new(),
        })
    }

    /// Sends `m` (its `seq` set here), named `what` in errors; waits up to `timeout` for the
    /// plant's admin subscriber to be there.
    pub fn send(
        &mut self,
        mut m: shared_types::AdminMsg,
        what: &str,
        timeout: Duration,
    ) -> Result<(), AdminError> {
        let t0 = Instant::now();
        while self.tx.subscribers() < 2 {
            // Our own ack subscriber is one; the plant's is the other.
            if t0.elapsed() > timeout {
                return Err(AdminError::NoPlant(self._link.prefix().into()));
            }
            self.tx.update_connections()?;
            std::thread::sleep(Duration::from_millis(5));
        }
        self.seq += 1;
        m.seq = self.seq;
        self.tx.send(&m)?;
        self.pending.push((m.seq, what.to_string()));
        Ok(())
    }

    /// Reads the acks that came; the first refusal among them is an error.
    pub fn poll(&mut self) -> Result<(), AdminError> {
        let mut refused = None;
        let pending = &mut self.pending;
        self.acks.drain(|a| {
            if a.is_request() {
                return;
            }
            if let Some(i) = pending.iter().position(|(s, _)| *s == a.seq) {
                let (_, what) = pending.remove(i);
                if a.status != shared_types::AdminStatus::Applied as u32 && refused.is_none() {
                    let status = shared_types::AdminStatus::from_u32(a.status)
                        .map_or_else(|| format!("status {}", a.status), |s| format!("{s:?}"));
                    refused = Some(AdminError::Refused { what, status });
                }
            }
        })?;
        refused.map_or(Ok(()), Err)
    }

    /// Waits up to `timeout` for every pending ack (simulated time must run meanwhile).
    pub fn settle(&mut self, timeout: Duration) -> Result<(), AdminError> {
        let t0 = Instant::now();
        loop {
            self.poll()?;
            let Some((_, what)) = self.pending.first() else {
                return Ok(());
            };
            if t0.elapsed() > timeout {
                return Err(AdminError::NoAck(what.clone(), timeout.as_secs_f64()));
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Requests not yet acknowledged.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }
}
