//! `jaco-bridge stop`: tells the running bridge to leave torque mode and exit.
//!
//! The bridge's own iceoryx2 event service `<prefix>/bridge/stop` (not one of the link's
//! publish-subscribe topics): the running `serve` keeps a listener on it (polled by its side
//! thread, off the cycle); `stop` notifies it and waits until the bridge's listener is gone.
//! The bridge closes it last: after it switched the arm to position mode, returned from
//! `serve`, and printed its summary line and wrote `--summary FILE` (only the arm's
//! `StopControlAPI` / `CloseAPI` and the process's exit come after). So when `stop` returns,
//! the summary file is there.

use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;

/// The event service's name.
pub fn service_name(prefix: &str) -> String {
    format!("{prefix}/bridge/stop")
}

/// Why the stop service could not be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StopError {
    /// An iceoryx2 call failed.
    #[error("cannot {op} `{name}`: {reason}")]
    Link {
        /// What was being done.
        op: &'static str,
        /// The service or node.
        name: String,
        /// iceoryx2's reason.
        reason: String,
    },
    /// No bridge listens under this prefix.
    #[error(
        "no jaco-bridge serve is running under prefix `{0}` (nothing listens on {0}/bridge/stop)"
    )]
    NotRunning(String),
    /// The bridge did not exit in time.
    #[error(
        "jaco-bridge serve under prefix `{prefix}` got the stop request but was still running after {waited_s:.0} s"
    )]
    StillRunning {
        /// The prefix.
        prefix: String,
        /// Seconds waited.
        waited_s: f64,
    },
}

fn link_err(op: &'static str, name: &str, reason: impl core::fmt::Debug) -> StopError {
    StopError::Link {
        op,
        name: name.to_string(),
        reason: format!("{reason:?}"),
    }
}

type EventFactory = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

fn open(prefix: &str, role: &str) -> Result<(Node<ipc::Service>, EventFactory), StopError> {
    shared_types::link::validate_prefix(prefix)
        .map_err(|e| link_err("use prefix", prefix, e.reason))?;
    let node_name = format!("{prefix}/{role}");
    let nn: NodeName = node_name
        .as_str()
        .try_into()
        .map_err(|e| link_err("name node", &node_name, e))?;
    let node = NodeBuilder::new()
        .name(&nn)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| link_err("create node", &node_name, e))?;
    let name = service_name(prefix);
    let sn: ServiceName = name
        .as_str()
        .try_into()
        .map_err(|e| link_err("name service", &name, e))?;
    let f = node
        .service_builder(&sn)
        .event()
        .open_or_create()
        .map_err(|e| link_err("open event service", &name, e))?;
    Ok((node, f))
}

/// The bridge's end: a listener on `<prefix>/bridge/stop`.
pub struct StopListener {
    listener: Listener<ipc::Service>,
    _factory: EventFactory,
    _node: Node<ipc::Service>,
}

impl core::fmt::Debug for StopListener {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("StopListener")
    }
}

impl StopListener {
    /// Opens the listener (node `<prefix>/bridge-stop`).
    pub fn open(prefix: &str) -> Result<Self, StopError> {
        let (node, f) = open(prefix, "bridge-stop")?;
        let listener = f
            .listener_builder()
            .create()
            .map_err(|e| link_err("create listener", &service_name(prefix), e))?;
        Ok(Self {
            listener,
            _factory: f,
            _node: node,
        })
    }

    /// Whether a stop was requested since the last call (never blocks).
    pub fn requested(&self) -> bool {
        let mut any = false;
        while let Ok(Some(_)) = self.listener.try_wait_one() {
            any = true;
        }
        any
    }
}

/// `jaco-bridge stop`: notifies the bridge under `prefix` and waits up to `timeout` until its
/// listener closed (the bridge left torque mode and wrote its summary). Errors: no bridge there, or it did not exit in time.
pub fn request_stop(prefix: &str, timeout: Duration) -> Result<(), StopError> {
    let (node, f) = open(prefix, "bridge-stop-request")?;
    let name = service_name(prefix);
    if f.dynamic_config().number_of_listeners() == 0 {
        return Err(StopError::NotRunning(prefix.to_string()));
    }
    let notifier = f
        .notifier_builder()
        .create()
        .map_err(|e| link_err("create notifier", &name, e))?;
    let reached = notifier
        .notify()
        .map_err(|e| link_err("notify", &name, e))?;
    if reached == 0 {
        return Err(StopError::NotRunning(prefix.to_string()));
    }
    let t0 = Instant::now();
    while f.dynamic_config().number_of_listeners() > 0 {
        if t0.elapsed() >= timeout {
            return Err(StopError::StillRunning {
                prefix: prefix.to_string(),
                waited_s: t0.elapsed().as_secs_f64(),
            });
        }
        std::thread::sleep(Duration::from_millis(10));
        // A bridge killed meanwhile leaves its listener registered until cleaned up.
        Node::<ipc::Service>::try_cleanup_dead_nodes(node.config());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::link::unique_prefix;

    #[test]
    fn a_stop_reaches_the_listener_and_waits_for_it_to_close() {
        let prefix = unique_prefix("stop");
        assert_eq!(
            request_stop(&prefix, Duration::from_millis(100)),
            Err(StopError::NotRunning(prefix.clone()))
        );
        let l = StopListener::open(&prefix).unwrap();
        assert!(!l.requested());
        let p = prefix.clone();
        let t = std::thread::spawn(move || request_stop(&p, Duration::from_secs(30)));
        let t0 = Instant::now();
        while !l.requested() {
            assert!(t0.elapsed() < Duration::from_secs(30), "no stop came");
            std::thread::sleep(Duration::from_millis(5));
        }
        drop(l);
        assert_eq!(t.join().unwrap(), Ok(()));
        // Nobody closes it: the requester gives up, naming the prefix.
        let _l = StopListener::open(&prefix).unwrap();
        let e = request_stop(&prefix, Duration::from_millis(50)).unwrap_err();
        assert!(matches!(e, StopError::StillRunning { .. }), "{e}");
    }
}
