//! The iceoryx2 services of the actuator link and the learner link (feature `link`, std only).
//!
//! Ten typed publish/subscribe services, named `<prefix>/<topic>`:
//!
//! | topic     | payload            | from → to                         |
//! |-----------|--------------------|-----------------------------------|
//! | `state`   | [`PlantState`]     | plant → controller                |
//! | `command` | [`Command`]        | controller → plant                |
//! | `policy`  | [`PolicyMsg`]      | learner → controller (2.9 MB)     |
//! | `episode` | [`EpisodeRecord`]  | controller → learner (0.4 MB)     |
//! | `control` | [`ControlRequest`] | learner → controller              |
//! | `status`  | [`StatusMsg`]      | controller → learner              |
//! | `admin`   | [`AdminMsg`]       | test ↔ simulated plant (sim only) |
//! | `robot`   | [`RobotDescription`] | plant → controller (once, history) |
//! | `lockstep/tick` | [`crate::LockstepTick`] | plant → participants (simulated time only) |
//! | `lockstep/ack`  | [`crate::LockstepAck`]  | participants → plant (simulated time only) |
//!
//! The two lockstep services have event services of the same names for the wake-up
//! ([`lockstep`]).
//!
//! Every process opens the services with the same settings ([`Topic::qos`]), so whichever starts
//! first creates them. `--prefix` namespaces everything, so parallel systems and tests never see
//! each other's samples (service names are global to the machine).
//!
//! Design decisions, measured (see the project notes on iceoryx2):
//! - iceoryx2 is pinned to 0.9.3: its `loan_uninit`, `send`, `receive` do not allocate, so the
//!   controller's tick stays allocation-free with the link calls included (0.10.0 allocates once per
//!   loan). No WaitSet and no event waits are used on a real-time path.
//! - Nodes are created with signal handling disabled: each binary handles SIGINT/SIGTERM itself
//!   ([`install_shutdown_handler`]) and drops its ports, so no stale resources are left.
//! - Stale resources of killed processes are removed when a node is created (iceoryx2's default)
//!   and again by [`Link::cleanup_dead_nodes`], which long-running processes call periodically.
//! - Publishers with history call `update_connections` periodically ([`Pub::update_connections`]),
//!   since a late subscriber only gets the history when the publisher does so.

use core::fmt;
use core::mem::MaybeUninit;
use core::sync::atomic::{AtomicBool, Ordering};
use std::string::{String, ToString};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

pub mod lockstep;

/// iceoryx2's error codes carried by [`LinkFault`].
pub use iceoryx2::port::{LoanError, ReceiveError, SendError};

use crate::{
    AdminMsg, Command, ControlRequest, EpisodeRecord, PlantState, PolicyMsg, RobotDescription,
    StatusMsg,
};

/// A link failure: which operation on which service, and iceoryx2's reason.
#[derive(Debug, Clone)]
pub struct LinkError {
    /// What was being done (`"open service"`, `"loan"`, …).
    pub op: &'static str,
    /// The service or node name.
    pub name: String,
    /// iceoryx2's error, as text.
    pub reason: String,
}

impl fmt::Display for LinkError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "link: cannot {} `{}`: {}",
            self.op, self.name, self.reason
        )
    }
}

impl std::error::Error for LinkError {}

/// What iceoryx2 reported on a real-time path (all `Copy`: nothing is formatted).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultCause {
    /// Loaning a sample failed.
    Loan(LoanError),
    /// Sending a loaned sample failed.
    Send(SendError),
    /// Receiving failed.
    Receive(ReceiveError),
}

/// A link failure on a real-time path ([`Pub::send_quiet`], [`Sub::receive_quiet`]): `Copy` and
/// built without allocating, so the tick can keep it; [`LinkFault::describe`] makes the
/// descriptive [`LinkError`] (with the service name) later, off the tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkFault {
    /// The topic.
    pub topic: Topic,
    /// iceoryx2's reason.
    pub cause: FaultCause,
}

impl LinkFault {
    /// The operation, as in [`LinkError::op`].
    pub fn op(&self) -> &'static str {
        match self.cause {
            FaultCause::Loan(_) => "loan",
            FaultCause::Send(_) => "send",
            FaultCause::Receive(_) => "receive",
        }
    }

    /// The descriptive error, naming the service `<prefix>/<topic>` (allocates: not on the tick).
    pub fn describe(&self, prefix: &str) -> LinkError {
        let name = std::format!("{prefix}/{}", self.topic.suffix());
        match self.cause {
            FaultCause::Loan(e) => err(self.op(), &name, e),
            FaultCause::Send(e) => err(self.op(), &name, e),
            FaultCause::Receive(e) => err(self.op(), &name, e),
        }
    }
}

impl fmt::Display for LinkFault {
    /// Writes without allocating (the formatter's sink may, which is the caller's choice).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "link: cannot {} on `{}`: ",
            self.op(),
            self.topic.suffix()
        )?;
        match self.cause {
            FaultCause::Loan(e) => write!(f, "{e:?}"),
            FaultCause::Send(e) => write!(f, "{e:?}"),
            FaultCause::Receive(e) => write!(f, "{e:?}"),
        }
    }
}

impl std::error::Error for LinkFault {}

fn err(op: &'static str, name: &str, reason: impl fmt::Debug) -> LinkError {
    LinkError {
        op,
        name: name.to_string(),
        reason: std::format!("{reason:?}"),
    }
}

/// The services.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// [`PlantState`], plant → controller.
    State,
    /// [`Command`], controller → plant.
    Command,
    /// [`PolicyMsg`], learner → controller.
    Policy,
    /// [`EpisodeRecord`], controller → learner.
    Episode,
    /// [`ControlRequest`], learner → controller.
    Control,
    /// [`StatusMsg`], controller → learner.
    Status,
    /// [`AdminMsg`], test ↔ simulated plant: requests one way, acks back (simulation only).
    Admin,
    /// [`RobotDescription`], plant → controller: published once at start-up, kept as history.
    Robot,
    /// Lockstep ticks, plant → participants ([`crate::lockstep`]).
    LockstepTick,
    /// Lockstep answers, participants → plant.
    LockstepAck,
    /// [`PolicyMsg`] plans (MPC), planner → controller: the rest of an episode re-optimised
    /// from a measured state ([`PolicyMsg::validate_plan`]).
    Plan,
    /// [`crate::StepMsg`], controller → planner and observers: each policy step taken.
    Step,
}

/// The iceoryx2 release every process on the links is built with (pinned `=0.9.3` in the root
/// `Cargo.toml`). Services are not compatible across iceoryx2 releases, so a bridge written against
/// iceoryx2's C bindings must use this one too (`ARMLEARN_ICEORYX2_VERSION` in
/// `include/armlearn_link.h`); `tests/c_layout.rs` checks both against `Cargo.lock`.
pub const ICEORYX2_VERSION: &str = "0.9.3";

/// The prefix of the services when none is given (`--prefix`).
pub const DEFAULT_PREFIX: &str = "armlearn";

/// Every publish-subscribe service is opened with iceoryx2's safe overflow: a publisher sending
/// to a full subscriber buffer overwrites that subscriber's oldest sample instead of failing or
/// blocking (a gap then shows as a sequence-number gap).
pub const SAFE_OVERFLOW: bool = true;

/// Samples a publisher may loan at once (`publisher_builder().max_loaned_samples`).
pub const PUBLISHER_MAX_LOANED_SAMPLES: usize = 2;

/// The settings of an opened publish-subscribe service, as iceoryx2 stored them (the first
/// process to open it created it with them).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceSettings {
    /// Publishers, subscribers, buffer, history, borrowed samples.
    pub qos: Qos,
    /// iceoryx2's safe overflow.
    pub safe_overflow: bool,
}

/// The quality-of-service settings of one topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Publishers allowed at once.
    pub max_publishers: usize,
    /// Subscribers allowed at once.
    pub max_subscribers: usize,
    /// Samples a subscriber buffers before the oldest is overwritten.
    pub buffer: usize,
    /// Samples a late subscriber gets on connecting.
    pub history: usize,
    /// Samples a subscriber may hold at once.
    pub borrowed: usize,
}

impl Topic {
    /// The service name's last component.
    pub fn suffix(self) -> &'static str {
        match self {
            Topic::State => "state",
            Topic::Command => "command",
            Topic::Policy => "policy",
            Topic::Episode => "episode",
            Topic::Control => "control",
            Topic::Status => "status",
            Topic::Admin => "admin",
            Topic::Robot => "robot",
            Topic::LockstepTick => "lockstep/tick",
            Topic::LockstepAck => "lockstep/ack",
            Topic::Plan => "plan",
            Topic::Step => "controller/step",
        }
    }

    /// The settings every process uses for this topic.
    ///
    /// State and command buffers hold 256 samples (0.26 s at 1 kHz): the VM stalls 10–160 ms now
    /// and then, and a gap must show as a sequence-number gap, not as silently dropped samples.
    /// Policy and control allow extra publishers so that an untrusted process can be *seen* and
    /// rejected by token rather than failing to connect.
    pub fn qos(self) -> Qos {
        match self {
            Topic::State => Qos {
                max_publishers: 2,
                max_subscribers: 4,
                buffer: 256,
                history: 1,
                borrowed: 2,
            },
            Topic::Command => Qos {
                max_publishers: 2,
                max_subscribers: 4,
                buffer: 256,
                history: 0,
                borrowed: 2,
            },
            Topic::Policy => Qos {
                max_publishers: 4,
                max_subscribers: 2,
                buffer: 2,
                history: 1,
                borrowed: 2,
            },
            Topic::Episode => Qos {
                max_publishers: 2,
                max_subscribers: 2,
                buffer: 32,
                history: 0,
                borrowed: 2,
            },
            Topic::Control => Qos {
                max_publishers: 4,
                max_subscribers: 2,
                buffer: 16,
                history: 0,
                borrowed: 2,
            },
            Topic::Status => Qos {
                max_publishers: 2,
                max_subscribers: 4,
                buffer: 16,
                history: 1,
                borrowed: 2,
            },
            Topic::Admin => Qos {
                max_publishers: 4,
                max_subscribers: 4,
                buffer: 64,
                history: 0,
                borrowed: 2,
            },
            Topic::LockstepTick => Qos {
                max_publishers: 1,
                max_subscribers: 4,
                buffer: 16,
                history: 0,
                borrowed: 2,
            },
            Topic::LockstepAck => Qos {
                max_publishers: 4,
                max_subscribers: 1,
                buffer: 64,
                history: 0,
                borrowed: 2,
            },
            Topic::Robot => Qos {
                max_publishers: 2,
                max_subscribers: 8,
                buffer: 2,
                history: 1,
                borrowed: 2,
            },
            // Like the policy's (an untrusted publisher is seen and refused), without history:
            // a plan is for the step it was made in, never for a late subscriber.
            Topic::Plan => Qos {
                max_publishers: 4,
                max_subscribers: 2,
                buffer: 4,
                history: 0,
                borrowed: 2,
            },
            // Every step of an episode reaches the planner: 64 steps of buffer (3.2 s at 20 Hz).
            Topic::Step => Qos {
                max_publishers: 2,
                max_subscribers: 4,
                buffer: 64,
                history: 0,
                borrowed: 2,
            },
        }
    }
}

/// One process's connection to the links: an iceoryx2 node and the prefix.
pub struct Link {
    node: Node<ipc::Service>,
    prefix: String,
}

impl fmt::Debug for Link {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Link")
            .field("prefix", &self.prefix)
            .finish()
    }
}

/// Checks a prefix: 1–64 characters of `[A-Za-z0-9_-]`, separated by `/`.
pub fn validate_prefix(prefix: &str) -> Result<(), LinkError> {
    let ok = !prefix.is_empty()
        && prefix.len() <= 64
        && prefix.split('/').all(|p| {
            !p.is_empty()
                && p.chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        });
    if ok {
        Ok(())
    } else {
        Err(err(
            "use prefix",
            prefix,
            "a prefix is 1-64 characters of A-Z a-z 0-9 _ - separated by '/'",
        ))
    }
}

impl Link {
    /// Opens the link under `prefix` as a node named `<prefix>/<role>`; removes the resources that
    /// dead processes left behind.
    pub fn open(prefix: &str, role: &str) -> Result<Self, LinkError> {
        validate_prefix(prefix)?;
        set_log_level(LogLevel::Error);
        let node_name = std::format!("{prefix}/{role}");
        let name: NodeName = node_name
            .as_str()
            .try_into()
            .map_err(|e| err("name node", &node_name, e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| err("create node", &node_name, e))?;
        let link = Link {
            node,
            prefix: prefix.to_string(),
        };
        link.cleanup_dead_nodes();
        Ok(link)
    }

    /// The prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Removes the shared-memory resources of dead nodes (any prefix); returns how many were
    /// cleaned. Cheap enough to call once a second.
    pub fn cleanup_dead_nodes(&self) -> usize {
        let state = Node::<ipc::Service>::try_cleanup_dead_nodes(self.node.config());
        state.cleanups as usize
    }

    fn service_name(&self, topic: Topic) -> String {
        std::format!("{}/{}", self.prefix, topic.suffix())
    }

    /// The event service `<prefix>/<topic>` (the wake-up beside a lockstep topic).
    fn event_factory(
        &self,
        topic: Topic,
    ) -> Result<
        (
            String,
            iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
        ),
        LinkError,
    > {
        let name = self.service_name(topic);
        let sn: ServiceName = name
            .as_str()
            .try_into()
            .map_err(|e| err("name service", &name, e))?;
        let f = self
            .node
            .service_builder(&sn)
            .event()
            .open_or_create()
            .map_err(|e| err("open event service", &name, e))?;
        Ok((name, f))
    }

    fn factory<T: fmt::Debug + ZeroCopySend + 'static>(
        &self,
        topic: Topic,
    ) -> Result<
        (
            String,
            iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        ),
        LinkError,
    > {
        let name = self.service_name(topic);
        let sn: ServiceName = name
            .as_str()
            .try_into()
            .map_err(|e| err("name service", &name, e))?;
        let q = topic.qos();
        let f = self
            .node
            .service_builder(&sn)
            .publish_subscribe::<T>()
            .max_publishers(q.max_publishers)
            .max_subscribers(q.max_subscribers)
            .subscriber_max_buffer_size(q.buffer)
            .history_size(q.history)
            .subscriber_max_borrowed_samples(q.borrowed)
            .enable_safe_overflow(SAFE_OVERFLOW)
            .open_or_create()
            .map_err(|e| {
                // A payload of another layout version (another process or bridge build): name
                // both type names, not only iceoryx2's `IncompatibleTypes`.
                let mut e = err("open service", &name, e);
                if let Some(offered) = self.offered_type(&sn) {
                    // SAFETY: `type_name` only returns a constant string.
                    let ours = unsafe { T::type_name() };
                    if offered != ours {
                        e.reason = std::format!(
                            "the service carries `{offered}`, this program's payload is `{ours}` \
                             (layout versions differ: build both against the same shared-types \
                             or header); {}",
                            e.reason
                        );
                    }
                }
                e
            })?;
        Ok((name, f))
    }

    /// The payload type name of the existing publish-subscribe service `sn`, if there is one.
    fn offered_type(&self, sn: &ServiceName) -> Option<String> {
        let details =
            ipc::Service::details(sn, self.node.config(), MessagingPattern::PublishSubscribe)
                .ok()??;
        let pubsub = details.static_details.publish_subscribe();
        Some(
            pubsub
                .message_type_details()
                .payload
                .type_name()
                .to_string(),
        )
    }

    /// A publisher on `topic`, which must carry `T`.
    pub fn publisher<T: LinkPayload>(&self) -> Result<Pub<T>, LinkError> {
        self.publisher_on::<T>(T::TOPIC)
    }

    /// A publisher of `T` on `topic` (a payload that travels on more than one topic: plans are
    /// [`PolicyMsg`]s on [`Topic::Plan`]).
    pub fn publisher_on<T: LinkPayload>(&self, topic: Topic) -> Result<Pub<T>, LinkError> {
        let (name, f) = self.factory::<T>(topic)?;
        let inner = f
            .publisher_builder()
            .max_loaned_samples(PUBLISHER_MAX_LOANED_SAMPLES)
            .create()
            .map_err(|e| err("create publisher", &name, e))?;
        Ok(Pub {
            inner,
            name,
            factory: f,
        })
    }

    /// A subscriber on the topic of `T`.
    pub fn subscriber<T: LinkPayload>(&self) -> Result<Sub<T>, LinkError> {
        self.subscriber_on::<T>(T::TOPIC)
    }

    /// A subscriber of `T` on `topic` (see [`Link::publisher_on`]).
    pub fn subscriber_on<T: LinkPayload>(&self, topic: Topic) -> Result<Sub<T>, LinkError> {
        let (name, f) = self.factory::<T>(topic)?;
        let q = topic.qos();
        let inner = f
            .subscriber_builder()
            .buffer_size(q.buffer)
            .create()
            .map_err(|e| err("create subscriber", &name, e))?;
        Ok(Sub {
            inner,
            name,
            factory: f,
        })
    }
}

/// A payload type and its topic.
pub trait LinkPayload: fmt::Debug + Copy + ZeroCopySend + 'static {
    /// The topic that carries it.
    const TOPIC: Topic;
}

impl LinkPayload for PlantState {
    const TOPIC: Topic = Topic::State;
}
impl LinkPayload for Command {
    const TOPIC: Topic = Topic::Command;
}
impl LinkPayload for PolicyMsg {
    const TOPIC: Topic = Topic::Policy;
}
impl LinkPayload for EpisodeRecord {
    const TOPIC: Topic = Topic::Episode;
}
impl LinkPayload for ControlRequest {
    const TOPIC: Topic = Topic::Control;
}
impl LinkPayload for StatusMsg {
    const TOPIC: Topic = Topic::Status;
}
impl LinkPayload for AdminMsg {
    const TOPIC: Topic = Topic::Admin;
}
impl LinkPayload for RobotDescription {
    const TOPIC: Topic = Topic::Robot;
}
impl LinkPayload for crate::LockstepTick {
    const TOPIC: Topic = Topic::LockstepTick;
}
impl LinkPayload for crate::LockstepAck {
    const TOPIC: Topic = Topic::LockstepAck;
}
impl LinkPayload for crate::StepMsg {
    const TOPIC: Topic = Topic::Step;
}

type Factory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

/// A typed publisher.
pub struct Pub<T: LinkPayload> {
    inner: Publisher<ipc::Service, T, ()>,
    name: String,
    factory: Factory<T>,
}

impl<T: LinkPayload> fmt::Debug for Pub<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Pub").field("service", &self.name).finish()
    }
}

impl<T: LinkPayload> Pub<T> {
    /// The settings of the service this publisher sends on, read back from iceoryx2.
    pub fn service_settings(&self) -> ServiceSettings {
        let c = self.factory.static_config();
        ServiceSettings {
            qos: Qos {
                max_publishers: c.max_publishers(),
                max_subscribers: c.max_subscribers(),
                buffer: c.subscriber_max_buffer_size(),
                history: c.history_size(),
                borrowed: c.subscriber_max_borrowed_samples(),
            },
            safe_overflow: c.has_safe_overflow(),
        }
    }

    /// Publishes a copy of `value` (loan, write, send).
    ///
    /// # Real-time
    /// Does not allocate (iceoryx2 0.9.3; guarded by controller-rt's allocation test) or block
    /// when it succeeds; a failure builds a [`LinkError`] (`String`s). On a real-time path use
    /// [`Self::send_quiet`].
    pub fn send(&self, value: &T) -> Result<(), LinkError> {
        let mut s = self
            .inner
            .loan_uninit()
            .map_err(|e| err("loan", &self.name, e))?;
        // SAFETY: T is Copy and plain data; we write the whole value before assume_init.
        unsafe {
            core::ptr::copy_nonoverlapping(value as *const T, s.payload_mut().as_mut_ptr(), 1);
            s.assume_init()
        }
        .send()
        .map_err(|e| err("send", &self.name, e))?;
        Ok(())
    }

    /// Loans a sample, zero-fills it, lets `fill` write it in place, and publishes it. For the
    /// large payloads: nothing megabyte-sized touches the stack.
    pub fn send_with(&self, fill: impl FnOnce(&mut T)) -> Result<(), LinkError> {
        let mut s = self
            .inner
            .loan_uninit()
            .map_err(|e| err("loan", &self.name, e))?;
        let p: &mut MaybeUninit<T> = s.payload_mut();
        // SAFETY: every payload type is made of integers and floats only, for which all-zero bits
        // are a valid value.
        let mut s = unsafe {
            core::ptr::write_bytes(p.as_mut_ptr(), 0, 1);
            s.assume_init()
        };
        fill(s.payload_mut());
        s.send().map_err(|e| err("send", &self.name, e))?;
        Ok(())
    }

    /// [`Self::send`] with a `Copy` error: the failing path builds no message either (make one
    /// off the tick with [`LinkFault::describe`]). The tick's command publisher uses it.
    ///
    /// # Real-time
    /// Does not allocate or block (also when it fails; controller-rt's `tests/no_alloc.rs`).
    pub fn send_quiet(&self, value: &T) -> Result<(), LinkFault> {
        let topic = T::TOPIC;
        let mut s = self.inner.loan_uninit().map_err(|e| LinkFault {
            topic,
            cause: FaultCause::Loan(e),
        })?;
        // SAFETY: as in `send`.
        unsafe {
            core::ptr::copy_nonoverlapping(value as *const T, s.payload_mut().as_mut_ptr(), 1);
            s.assume_init()
        }
        .send()
        .map(|_| ())
        .map_err(|e| LinkFault {
            topic,
            cause: FaultCause::Send(e),
        })
    }

    /// Delivers history to subscribers that connected since the last send.
    pub fn update_connections(&self) -> Result<(), LinkError> {
        self.inner
            .update_connections()
            .map_err(|e| err("update connections", &self.name, e))
    }

    /// Subscribers connected now.
    pub fn subscribers(&self) -> usize {
        self.factory.dynamic_config().number_of_subscribers()
    }

    /// The service name.
    pub fn name(&self) -> &str {
        &self.name
    }
}

/// A typed subscriber.
pub struct Sub<T: LinkPayload> {
    inner: Subscriber<ipc::Service, T, ()>,
    name: String,
    factory: Factory<T>,
}

impl<T: LinkPayload> fmt::Debug for Sub<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Sub").field("service", &self.name).finish()
    }
}

/// A received sample, read in place in shared memory; derefs to the payload.
pub type Received<T> = Sample<ipc::Service, T, ()>;

impl<T: LinkPayload> Sub<T> {
    /// The oldest unread sample, if any.
    ///
    /// # Real-time
    /// Does not allocate or block when it succeeds; a failure builds a [`LinkError`]
    /// (`String`s). On a real-time path use [`Self::receive_quiet`].
    pub fn receive(&self) -> Result<Option<Received<T>>, LinkError> {
        self.inner
            .receive()
            .map_err(|e| err("receive", &self.name, e))
    }

    /// The next unread sample, copied, with a `Copy` error (make the message off the tick with
    /// [`LinkFault::describe`]). The tick's state subscriber uses it.
    ///
    /// # Real-time
    /// Does not allocate or block (also when it fails; controller-rt's `tests/no_alloc.rs`).
    pub fn receive_quiet(&self) -> Result<Option<T>, LinkFault> {
        match self.inner.receive() {
            Ok(Some(s)) => Ok(Some(*s)),
            Ok(None) => Ok(None),
            Err(e) => Err(LinkFault {
                topic: T::TOPIC,
                cause: FaultCause::Receive(e),
            }),
        }
    }

    /// Copies every unread sample into `f`, oldest first; returns how many.
    ///
    /// # Real-time
    /// Does not allocate or block.
    pub fn drain(&self, mut f: impl FnMut(&T)) -> Result<usize, LinkError> {
        let mut n = 0;
        while let Some(s) = self.receive()? {
            f(&s);
            n += 1;
        }
        Ok(n)
    }

    /// Publishers connected now.
    pub fn publishers(&self) -> usize {
        self.factory.dynamic_config().number_of_publishers()
    }

    /// The service name.
    pub fn name(&self) -> &str {
        &self.name
    }
}

static SHUTDOWN: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_sig: i32) {
    SHUTDOWN.store(true, Ordering::SeqCst);
}

/// Installs SIGINT and SIGTERM handlers that set a flag (async-signal-safe), and returns it; the
/// process's loops poll it and stop cleanly, dropping their ports.
pub fn install_shutdown_handler() -> &'static AtomicBool {
    let handler = on_signal as extern "C" fn(i32) as libc::sighandler_t;
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
    &SHUTDOWN
}

/// Whether a shutdown was requested (after [`install_shutdown_handler`]).
pub fn shutdown_requested() -> bool {
    SHUTDOWN.load(Ordering::SeqCst)
}

/// A unique prefix for a test: `t<pid>_<name>_<n>` (nextest and parallel CI share /dev/shm).
pub fn unique_prefix(name: &str) -> String {
    use core::sync::atomic::AtomicU32;
    static N: AtomicU32 = AtomicU32::new(0);
    let n = N.fetch_add(1, Ordering::SeqCst);
    let clean: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .take(24)
        .collect();
    std::format!("t{}_{}_{}", std::process::id(), clean, n)
}

/// The monotonic clock [ns] (`CLOCK_MONOTONIC`), shared by all processes on the machine, so a
/// stamp taken in one process can be compared in another.
///
/// # Real-time
/// Does not allocate, block, or panic (a vDSO call).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: ts is a valid out-pointer; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64)
        .wrapping_mul(1_000_000_000)
        .wrapping_add(ts.tv_nsec as u64)
}

/// Sleeps until 200 µs before `deadline_ns` of [`monotonic_ns`] (in slices of at most 50 ms, so
/// a shutdown request is seen even with a long period), then spins to it; returns early on
/// [`shutdown_requested`]. The fixed-rate loops of `sim-plant serve` and `jaco-bridge serve`.
pub fn wait_until(deadline_ns: u64) {
    const SPIN_NS: u64 = 200_000;
    const SLICE_NS: u64 = 50_000_000;
    loop {
        let now = monotonic_ns();
        if deadline_ns <= now + SPIN_NS || shutdown_requested() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_nanos(
            (deadline_ns - now - SPIN_NS).min(SLICE_NS),
        ));
    }
    while monotonic_ns() < deadline_ns && !shutdown_requested() {
        std::hint::spin_loop();
    }
}
