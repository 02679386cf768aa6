//! The runtime's iceoryx2 services, built in one place from a per-run prefix.
//!
//! [`service_spec`] is the single function that names every service of a run and
//! sizes its QoS limits from the fleet: the orchestrator creates each service with
//! these limits before it spawns anything, and the supervisor and agents open them
//! with the very same limits (an opener never asks for more than the creator).
//!
//! | endpoint | pattern | publishers / notifiers | subscribers / listeners |
//! |---|---|---|---|
//! | `cmd` | pub-sub [`FleetCommand`] | orchestrator | supervisor, agents |
//! | `setup` | pub-sub [`Setup`] | orchestrator | supervisor, agents |
//! | `directives` | pub-sub [`DirectiveBatch`] | supervisor | agents, orchestrator |
//! | `plan/i` | pub-sub [`AgentMsg`] | agent i | other agents, orchestrator |
//! | `wake/orchestrator` | event | supervisor, agents | orchestrator |
//! | `wake/supervisor` | event | orchestrator, agents | supervisor |
//! | `wake/agent/i` | event | orchestrator, supervisor, other agents | agent i |
//!
//! Every process of a run uses the run's prefix (it ends in `_` and names every
//! `/dev/shm` file) and its own root directory (sockets, node and service tags), so
//! two runs never see each other and [`purge`] can remove everything a run leaves.
//! [`node_liveness`] is iceoryx2's dead-node detection for one run (which of
//! its processes died); [`clean_stale_runs`] removes
//! what runs whose orchestrator was killed left behind, never touching a live run.

use std::fmt::Debug;
use std::path::{Path, PathBuf};

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::msg::{AgentMsg, DirectiveBatch, FleetCommand, Setup};
use shared_types::AgentId;
use shared_types::MAX_AGENTS;
use zerocopy::FromZeros;

/// The socket of an event listener is `<root>/<prefix><id>.event` and must fit in
/// `sun_path` (108 bytes with its terminating nul, an id of up to 39 digits): root
/// plus prefix stay within `108 - 1 - 1 - 39 - 6`.
pub const MAX_ROOT_AND_PREFIX_LEN: usize = 61;

/// The error of the layer below (iceoryx2's own error types, kept whole).
pub type Source = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Why a service or port could not be set up, with iceoryx2's error as the
/// source.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    #[error("invalid ipc name {name:?}")]
    Name {
        name: String,
        #[source]
        source: Source,
    },
    #[error("root {root:?} plus prefix {prefix:?} exceed {MAX_ROOT_AND_PREFIX_LEN} characters (unix socket path limit)")]
    TooLong { root: String, prefix: String },
    #[error("fleet of {0} agents exceeds MAX_AGENTS = {MAX_AGENTS}")]
    FleetTooLarge(usize),
    #[error("{what} {name:?}")]
    Service {
        what: &'static str,
        name: String,
        #[source]
        source: Source,
    },
    #[error("{what}")]
    Port {
        what: &'static str,
        #[source]
        source: Source,
    },
}

fn port_err<E: Into<Source>>(what: &'static str) -> impl FnOnce(E) -> IpcError {
    move |e| IpcError::Port {
        what,
        source: e.into(),
    }
}

fn name_err<E: Into<Source>>(name: &str) -> impl FnOnce(E) -> IpcError + '_ {
    move |e| IpcError::Name {
        name: name.to_string(),
        source: e.into(),
    }
}

/// Samples a subscriber may still hold from publishers that left: at least
/// the most any service lets a subscriber borrow ([`service_spec`]: 1).
pub const EXPIRED_CONNECTION_BUFFER: usize = 2;

/// The iceoryx2 configuration of a run: its prefix and root, nothing read from
/// files (`Config::default()`, not `global_config()`), and iceoryx2's own logging
/// quiet unless `IOX2_LOG_LEVEL` says otherwise.
pub fn config(prefix: &str, root: &Path) -> Result<Config, IpcError> {
    set_log_level_from_env_or(LogLevel::Fatal);
    let root_s = root.to_string_lossy().to_string();
    if root_s.len() + prefix.len() > MAX_ROOT_AND_PREFIX_LEN {
        return Err(IpcError::TooLong {
            root: root_s,
            prefix: prefix.to_string(),
        });
    }
    let mut cfg = Config::default();
    cfg.global.prefix = FileName::new(prefix.as_bytes()).map_err(name_err(prefix))?;
    let path = iceoryx2::prelude::Path::new(root_s.as_bytes()).map_err(name_err(&root_s))?;
    cfg.global.set_root_path(&path);
    // Dead-node cleanup on every service open and node creation scans every node
    // of the run: O(N) per open, O(N^3) for a fleet that opens O(N^2) services
    // (100 agents did not start in 20 s with it). The orchestrator owns a run's
    // lifetime instead: it cleans up after a child it saw die, and purges the
    // run's files at the end.
    // Nor when a node goes (iceoryx2's default): a process leaving after its
    // peers would scan all of them, and the orchestrator, leaving after every
    // child, would scan the whole fleet (minutes at 256 agents).
    cfg.global.service.cleanup_dead_nodes_on_open = false;
    cfg.global.node.cleanup_dead_nodes_on_creation = false;
    cfg.global.node.cleanup_dead_nodes_on_destruction = false;
    // Every subscriber keeps room for the samples it still holds from
    // publishers that went away; iceoryx2's default (128) costs 460 KB of heap
    // per subscriber, and an agent subscribes to every other agent's plans:
    // 47 MB per agent at 100 agents, 4.7 GB for the fleet (measured in
    // /proc/PID/smaps). A subscriber here borrows at most one sample.
    cfg.defaults
        .publish_subscribe
        .subscriber_expired_connection_buffer = EXPIRED_CONNECTION_BUFFER;
    Ok(cfg)
}

/// A node of the run, with iceoryx2's signal handling off: every binary handles
/// SIGINT/SIGTERM itself (signal-hook) and leaves through its normal path.
pub fn node(cfg: &Config, name: &str) -> Result<Node<ipc::Service>, IpcError> {
    let node_name = NodeName::new(name).map_err(name_err(name))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(cfg)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| IpcError::Service {
            what: "creating node",
            name: name.to_string(),
            source: e.into(),
        })
}

/// A WaitSet without iceoryx2's signal handling (see [`node`]).
pub fn waitset() -> Result<WaitSet<ipc::Service>, IpcError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(port_err("creating waitset"))
}

/// A service of the runtime.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endpoint {
    Command,
    Setup,
    Directives,
    Plan(AgentId),
    WakeOrchestrator,
    WakeSupervisor,
    WakeAgent(AgentId),
}

/// Name and QoS limits of one service.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceSpec {
    pub name: String,
    /// Publishers (pub-sub) or notifiers (event).
    pub senders: usize,
    /// Subscribers (pub-sub) or listeners (event).
    pub receivers: usize,
    pub nodes: usize,
    /// Pub-sub only: queue length per subscriber (oldest dropped when full).
    pub buffer: usize,
    /// Pub-sub only: samples a subscriber may hold at once.
    pub borrowed: usize,
    /// Pub-sub only: the newest samples a subscriber that connects late gets
    /// (delivered when the publisher next updates its connections).
    pub history: usize,
}

/// Event ids of the wake-up events: who sent it (`node::WakeId` is the typed
/// form). They select what the woken process drains: an id `AGENT + i` names
/// agent `i`'s plan service; the others name no plan service.
pub mod wake {
    pub const ORCHESTRATOR: usize = 1;
    pub const SUPERVISOR: usize = 3;
    /// A process sending on behalf of agent `i` uses `AGENT + i`.
    pub const AGENT: usize = 16;
    /// Agent `i` asks the woken agent to connect it now and hand it its
    /// history (`i` subscribed late to its plans): `POKE + i`.
    pub const POKE: usize = AGENT + shared_types::MAX_AGENTS;
    pub const MAX: usize = POKE + shared_types::MAX_AGENTS;
}

/// THE service table: the name and limits of every service of a run of `n_agents`.
/// Every process calls it with the same `n_agents`, so creator and openers agree.
pub fn service_spec(ep: Endpoint, n_agents: usize) -> ServiceSpec {
    let n = n_agents.max(1);
    // Every process of the run may hold a port of any service: N agents, the
    // supervisor and the orchestrator.
    let nodes = n + 2;
    let spec = |name: String, senders, receivers, buffer, borrowed| ServiceSpec {
        name,
        senders,
        receivers,
        nodes,
        buffer,
        borrowed,
        history: 0,
    };
    match ep {
        // Tick, lost, stop: a few may queue up while a process computes.
        Endpoint::Command => spec("agv/cmd".into(), 1, n + 1, 8, 1),
        // Published once, before the children start: each gets it as history
        // when it connects (readiness in one round).
        Endpoint::Setup => ServiceSpec {
            history: 1,
            ..spec("agv/setup".into(), 1, n + 1, 1, 1)
        },
        // One batch per update (882 KiB): only the newest matters, and every
        // subscriber gets at most one queued plus one held.
        Endpoint::Directives => spec("agv/directives".into(), 1, n + 1, 1, 1),
        // Up to two messages per update (presumed, final); the readers look for
        // the current update's among the newest. An agent subscribes to a peer
        // only when it comes near (`nodes::receive`'s `listen`); one that subscribes after
        // the peer's presumed trajectory of the update gets it as history (the
        // last two samples: presumed and final).
        Endpoint::Plan(a) => ServiceSpec {
            history: 2,
            ..spec(format!("agv/plan/{}", a.0), 1, n + 1, 4, 1)
        },
        Endpoint::WakeOrchestrator => spec("agv/wake/orchestrator".into(), n + 1, 1, 0, 0),
        Endpoint::WakeSupervisor => spec("agv/wake/supervisor".into(), n + 1, 1, 0, 0),
        Endpoint::WakeAgent(a) => spec(format!("agv/wake/agent/{}", a.0), n + 1, 1, 0, 0),
    }
}

/// The `/dev/shm` a run of `n_agents` may fill, bytes: every sample every
/// publish-subscribe service can hold at once (each receiver's queue and
/// borrowed samples, each sender's loans), from the service table. Measured
/// against the files of live runs: 11.43 MB at 10 agents (estimate 11.7 MB),
/// 58.2 MB at 50; iceoryx2's management segments are small beside them.
pub fn shm_estimate(n_agents: usize) -> u64 {
    let bytes = |ep: Endpoint, payload: usize| {
        let s = service_spec(ep, n_agents);
        let samples = s.receivers * (s.buffer + s.borrowed) + s.senders * (2 + s.history);
        (samples * payload) as u64
    };
    let n = n_agents.max(1);
    bytes(Endpoint::Command, std::mem::size_of::<FleetCommand>())
        + bytes(Endpoint::Setup, std::mem::size_of::<Setup>())
        + bytes(Endpoint::Directives, std::mem::size_of::<DirectiveBatch>())
        + n as u64 * bytes(Endpoint::Plan(AgentId(0)), std::mem::size_of::<AgentMsg>())
}

/// Free bytes in `/dev/shm` for this user (`statvfs`), if it can be read.
pub fn shm_available() -> Option<u64> {
    let mut st = std::mem::MaybeUninit::<libc::statvfs>::zeroed();
    let path = c"/dev/shm";
    // SAFETY: `path` is a nul-terminated string and `st` a writable statvfs.
    let r = unsafe { libc::statvfs(path.as_ptr(), st.as_mut_ptr()) };
    if r != 0 {
        return None;
    }
    // SAFETY: statvfs returned 0, so it filled `st`.
    let st = unsafe { st.assume_init() };
    Some(st.f_bavail.saturating_mul(st.f_frsize))
}

/// Whether this process creates the service (the orchestrator) or opens it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    Create,
    /// Create with one more publisher and subscriber (or notifier and
    /// listener) and two more nodes than the table says: for a fault injector
    /// that sends bad messages on the run's own services (`--inject garbage`),
    /// and for the two nodes of a bridge to other hosts (feature `net`).
    /// Openers still ask for the table's limits, which are lower: allowed.
    CreateWithSpare,
    Open,
}

impl Access {
    fn what(self, kind: &'static str) -> &'static str {
        match (self, kind) {
            (Access::Open, "event") => "opening event",
            (Access::Open, _) => "opening service",
            (_, "event") => "creating event",
            _ => "creating service",
        }
    }
}

pub type PubSub<T> = PubSubFactory<ipc::Service, T, ()>;
pub type Event = EventFactory<ipc::Service>;
pub type Publisher<T> = iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>;
pub type Subscriber<T> = iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>;
pub type Notifier = iceoryx2::port::notifier::Notifier<ipc::Service>;
pub type Listener = iceoryx2::port::listener::Listener<ipc::Service>;

fn service_name(spec: &ServiceSpec) -> Result<ServiceName, IpcError> {
    ServiceName::new(&spec.name).map_err(name_err(&spec.name))
}

fn pubsub<T: Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    ep: Endpoint,
    n_agents: usize,
    access: Access,
) -> Result<PubSub<T>, IpcError> {
    if n_agents > MAX_AGENTS {
        return Err(IpcError::FleetTooLarge(n_agents));
    }
    let spec = service_spec(ep, n_agents);
    let spare = (access == Access::CreateWithSpare) as usize;
    let b = node
        .service_builder(&service_name(&spec)?)
        .publish_subscribe::<T>()
        .max_publishers(spec.senders + spare)
        .max_subscribers(spec.receivers + spare)
        .max_nodes(spec.nodes + 2 * spare)
        .history_size(spec.history)
        .subscriber_max_buffer_size(spec.buffer)
        .subscriber_max_borrowed_samples(spec.borrowed)
        .enable_safe_overflow(true);
    let r: Result<_, Source> = match access {
        Access::Create | Access::CreateWithSpare => b.create().map_err(Into::into),
        Access::Open => b.open().map_err(Into::into),
    };
    r.map_err(|source| IpcError::Service {
        what: access.what("pubsub"),
        name: spec.name,
        source,
    })
}

pub fn command(
    node: &Node<ipc::Service>,
    n: usize,
    access: Access,
) -> Result<PubSub<FleetCommand>, IpcError> {
    pubsub(node, Endpoint::Command, n, access)
}

pub fn setup(
    node: &Node<ipc::Service>,
    n: usize,
    access: Access,
) -> Result<PubSub<Setup>, IpcError> {
    pubsub(node, Endpoint::Setup, n, access)
}

pub fn directives(
    node: &Node<ipc::Service>,
    n: usize,
    access: Access,
) -> Result<PubSub<DirectiveBatch>, IpcError> {
    pubsub(node, Endpoint::Directives, n, access)
}

pub fn plan(
    node: &Node<ipc::Service>,
    agent: AgentId,
    n: usize,
    access: Access,
) -> Result<PubSub<AgentMsg>, IpcError> {
    pubsub(node, Endpoint::Plan(agent), n, access)
}

/// An event service (`WakeOrchestrator`, `WakeSupervisor` or `WakeAgent`).
pub fn event(
    node: &Node<ipc::Service>,
    ep: Endpoint,
    n_agents: usize,
    access: Access,
) -> Result<Event, IpcError> {
    if n_agents > MAX_AGENTS {
        return Err(IpcError::FleetTooLarge(n_agents));
    }
    let spec = service_spec(ep, n_agents);
    let spare = (access == Access::CreateWithSpare) as usize;
    let b = node
        .service_builder(&service_name(&spec)?)
        .event()
        .max_notifiers(spec.senders + spare)
        .max_listeners(spec.receivers + spare)
        .max_nodes(spec.nodes + 2 * spare)
        .event_id_max_value(wake::MAX);
    let r: Result<_, Source> = match access {
        Access::Create | Access::CreateWithSpare => b.create().map_err(Into::into),
        Access::Open => b.open().map_err(Into::into),
    };
    r.map_err(|source| IpcError::Service {
        what: access.what("event"),
        name: spec.name,
        source,
    })
}

pub fn publisher<T: Debug + ZeroCopySend>(f: &PubSub<T>) -> Result<Publisher<T>, IpcError> {
    f.publisher_builder()
        .max_loaned_samples(1)
        .create()
        .map_err(port_err("creating publisher"))
}

pub fn subscriber<T: Debug + ZeroCopySend>(f: &PubSub<T>) -> Result<Subscriber<T>, IpcError> {
    f.subscriber_builder()
        .create()
        .map_err(port_err("creating subscriber"))
}

pub fn notifier(f: &Event, id: usize) -> Result<Notifier, IpcError> {
    f.notifier_builder()
        .default_event_id(EventId::new(id))
        .create()
        .map_err(port_err("creating notifier"))
}

pub fn listener(f: &Event) -> Result<Listener, IpcError> {
    f.listener_builder()
        .create()
        .map_err(port_err("creating listener"))
}

/// Publishes a copy of `value` (small messages); returns the subscribers reached.
pub fn send<T: Debug + ZeroCopySend + Copy>(p: &Publisher<T>, value: T) -> Result<usize, IpcError> {
    p.send_copy(value).map_err(port_err("sending"))
}

/// Publishes a large message written in place: the sample is zeroed in shared
/// memory, `fill` writes it, then it is sent (no stack copy of the payload).
pub fn send_in_place<T: Debug + ZeroCopySend + FromZeros>(
    p: &Publisher<T>,
    fill: impl FnOnce(&mut T),
) -> Result<usize, IpcError> {
    let mut s = p.loan_uninit().map_err(port_err("loaning"))?;
    // SAFETY: `T: FromZeros` (zerocopy's derive, checked by the compiler)
    // guarantees the all-zero pattern is a valid `T`, so
    // after `write_bytes(0, 1)` the payload is initialized.
    let mut s = unsafe {
        s.payload_mut().as_mut_ptr().write_bytes(0, 1);
        s.assume_init()
    };
    fill(s.payload_mut());
    s.send().map_err(port_err("sending"))
}

/// Wakes the listener of an event service.
pub fn notify(n: &Notifier) -> Result<(), IpcError> {
    n.notify().map(|_| ()).map_err(port_err("notifying"))
}

/// Notifies with event id `id` instead of the notifier's own.
pub fn notify_id(n: &Notifier, id: usize) -> Result<(), IpcError> {
    n.notify_with_custom_event_id(EventId::new(id))
        .map(|_| ())
        .map_err(port_err("notifying"))
}

/// Connects the subscribers that came since the last send, and hands each
/// the publisher's history (a late subscriber's missed samples). A send does
/// it too; an idle publisher calls this when woken.
pub fn refresh<T: Debug + ZeroCopySend>(p: &Publisher<T>) -> Result<(), IpcError> {
    use iceoryx2::port::update_connections::UpdateConnections;
    p.update_connections()
        .map_err(port_err("updating connections"))
}

/// Drains a listener without blocking (a WaitSet wakes again at once otherwise).
pub fn drain(l: &Listener) {
    let _ = l.try_wait(|_| {});
}

/// The prefix of a run: the configured base (which should end in `_`) and a
/// unique run id without `_`, then `_`, so that one run's prefix is never the
/// beginning of another's.
pub fn run_prefix(base: &str, run_id: &str) -> String {
    let base = if base.ends_with('_') {
        base.to_string()
    } else {
        format!("{base}_")
    };
    format!("{base}{}_", run_id.replace('_', ""))
}

/// A run id `<pid>t<time>`: this process's id in decimal and the current time
/// in microseconds modulo 36^6 (about 36 min) in base 36, no `_`: short (the
/// socket path limit) and unique among the runs alive on a machine.
pub fn run_id() -> String {
    let micros = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros())
        .unwrap_or(0);
    // The pid in decimal: the separator `t` is a base-36 digit, so only a part
    // without letters can be split off it unambiguously.
    format!(
        "{}t{}",
        std::process::id(),
        base36((micros % 2_176_782_336) as u64)
    )
}

fn base36(mut x: u64) -> String {
    let digits = b"0123456789abcdefghijklmnopqrstuvwxyz";
    let mut out = Vec::new();
    loop {
        out.push(digits[(x % 36) as usize]);
        x /= 36;
        if x == 0 {
            break;
        }
    }
    out.reverse();
    String::from_utf8_lossy(&out).to_string()
}

/// The directory of a run: `/dev/shm/<prefix>d/`, on tmpfs (iceoryx2's many
/// small node and service files cost no disk writes) and named by the prefix (so
/// [`purge`] and [`leftovers`] see it with the run's shared-memory files). It
/// holds the iceoryx2 root (`x/`) and the children's stderr (`logs/`).
pub fn run_dir(prefix: &str) -> PathBuf {
    PathBuf::from("/dev/shm").join(format!("{prefix}d"))
}

/// The shared-memory files (and the run directory) a run left (`/dev/shm/<prefix>*`).
pub fn leftovers(prefix: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir("/dev/shm") {
        for e in rd.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) {
                out.push(e.path());
            }
        }
    }
    out
}

/// Removes everything a run left: `/dev/shm/<prefix>*` (files and the run
/// directory) and the iceoryx2 root `root` if it lies elsewhere.
/// Call only when no process of the run is alive. Refuses a prefix that does not
/// end in `_` or is too short to be a run's. Returns how many entries went.
pub fn purge(prefix: &str, root: &Path) -> std::io::Result<usize> {
    if prefix.len() < 8 || !prefix.ends_with('_') || prefix.contains('/') {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("refusing to purge with prefix {prefix:?}"),
        ));
    }
    let mut n = 0;
    for p in leftovers(prefix) {
        let r = if p.is_dir() {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
        match r {
            Ok(()) => n += 1,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
    }
    match std::fs::remove_dir_all(root) {
        Ok(()) => n += 1,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    Ok(n)
}

/// The nodes of a run as iceoryx2's dead-node detection sees them (a liveness
/// lock per node: a killed process shows as dead at once): `(name, alive)` for
/// every alive or dead node with readable details, and how many other nodes
/// there are (inaccessible, undefined, in transition: they may be anyone). One
/// scan of the run's node directory.
pub fn node_liveness(cfg: &Config) -> Result<(Vec<(String, bool)>, usize), IpcError> {
    let mut out = Vec::new();
    let mut unknown = 0;
    Node::<ipc::Service>::list(cfg, |state| {
        let entry = match &state {
            NodeState::Alive(v) => v.details().as_ref().map(|d| (d.name().to_string(), true)),
            NodeState::Dead(v) => v.details().as_ref().map(|d| (d.name().to_string(), false)),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => None,
        };
        match entry {
            Some(e) => out.push(e),
            None => unknown += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(port_err("listing nodes"))?;
    Ok((out, unknown))
}

/// Whether a process with this pid exists (`kill(pid, 0)`; EPERM: it exists but
/// is someone else's).
fn pid_alive(pid: u32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return false;
    };
    if pid <= 0 {
        return false;
    }
    // SAFETY: signal 0 only checks that the process exists; nothing is sent.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// The orchestrator pid encoded in a run id (`<pid decimal>t<time base 36>`).
fn run_id_pid(run_id: &str) -> Option<u32> {
    let (pid, time) = run_id.split_once('t')?;
    let digits = !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit());
    let base36 = !time.is_empty()
        && time
            .bytes()
            .all(|b| b.is_ascii_digit() || b.is_ascii_lowercase());
    if !(digits && base36) {
        return None;
    }
    pid.parse().ok()
}

/// Removes the leftovers of dead runs of this prefix base: a run whose
/// orchestrator was killed (SIGKILL: no cleanup) leaves its `/dev/shm/<prefix>*`
/// files and, until iceoryx2 cleans them, its dead nodes. A run counts as dead
/// only when its orchestrator's pid (in the run id) no longer exists AND
/// iceoryx2's node list of the run shows no alive node (an orphaned child that
/// still runs keeps the run's files); the run's files are then purged. Returns the
/// prefixes of the runs removed. Entries that are not a run of this base (no run
/// id after it) are never touched.
pub fn clean_stale_runs(base: &str) -> Vec<String> {
    let base = if base.ends_with('_') {
        base.to_string()
    } else {
        format!("{base}_")
    };
    let mut runs: Vec<String> = Vec::new();
    if let Ok(rd) = std::fs::read_dir("/dev/shm") {
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            let Some(rest) = name.strip_prefix(&base) else {
                continue;
            };
            let Some((id, _)) = rest.split_once('_') else {
                continue;
            };
            let prefix = format!("{base}{id}_");
            if !runs.contains(&prefix) && run_id_pid(id).is_some_and(|p| !pid_alive(p)) {
                runs.push(prefix);
            }
        }
    }
    let mut removed = Vec::new();
    for prefix in runs {
        let root = run_dir(&prefix).join("x");
        if let Ok(cfg) = config(&prefix, &root) {
            let alive = root.is_dir()
                && node_liveness(&cfg).is_ok_and(|(nodes, _)| nodes.iter().any(|(_, a)| *a));
            if alive {
                continue;
            }
        }
        // Nothing of the run is alive: its files go as they are. iceoryx2's own
        // stale-resource removal first would visit every dead node's ports in
        // every service (minutes for a 256-agent run), and a node it cannot
        // read (one half removed when its orchestrator was killed) is no sign
        // of life.
        if purge(&prefix, &root).is_ok() {
            removed.push(prefix);
        }
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_id_names_its_orchestrator() {
        let id = run_id();
        assert_eq!(run_id_pid(&id), Some(std::process::id()));
        // Pids whose base-36 form holds a `t` (12726 = "9ti") parse back too.
        for pid in [12726u32, 29, 1045, 4_194_303] {
            assert_eq!(run_id_pid(&format!("{pid}t3kz9")), Some(pid));
        }
        assert!(pid_alive(std::process::id()));
        assert_eq!(run_id_pid("x"), None);
        assert_eq!(run_id_pid("ab_t1"), None);
    }

    #[test]
    fn prefixes_end_in_an_underscore_and_never_nest() {
        assert_eq!(run_prefix("agvfleet_", "p1t2"), "agvfleet_p1t2_");
        assert_eq!(run_prefix("agv", "p_1"), "agv_p1_");
        let a = run_prefix("x_", "p12t3");
        let b = run_prefix("x_", "p12t34");
        assert!(!b.starts_with(&a) && !a.starts_with(&b));
    }

    #[test]
    fn the_expired_connection_buffer_holds_what_a_subscriber_may_borrow() {
        for ep in [
            Endpoint::Command,
            Endpoint::Setup,
            Endpoint::Directives,
            Endpoint::Plan(AgentId(0)),
        ] {
            assert!(service_spec(ep, 128).borrowed <= EXPIRED_CONNECTION_BUFFER);
        }
    }

    #[test]
    fn every_process_gets_the_same_limits() {
        for ep in [
            Endpoint::Command,
            Endpoint::Directives,
            Endpoint::Plan(AgentId(3)),
            Endpoint::WakeAgent(AgentId(3)),
        ] {
            assert_eq!(service_spec(ep, 100), service_spec(ep, 100));
            assert!(service_spec(ep, 100).nodes >= 102);
        }
        assert_ne!(
            service_spec(Endpoint::Plan(AgentId(1)), 4).name,
            service_spec(Endpoint::Plan(AgentId(2)), 4).name
        );
    }

    /// The stale-run cleanup removes a run only when its orchestrator's pid is
    /// gone: a run that is starting (its directory made, no node yet) or whose
    /// orchestrator is stopped (SIGSTOP: the pid exists) is never touched.
    #[test]
    fn the_stale_run_cleanup_never_removes_a_live_run() {
        let base = format!("agvst{}_", std::process::id() % 10_000);
        let dead_pid = {
            let mut c = std::process::Command::new("true")
                .spawn()
                .expect("spawn true");
            let pid = c.id();
            let _ = c.wait();
            pid
        };
        let live = run_prefix(&base, &format!("{}t1a", std::process::id()));
        let dead = run_prefix(&base, &format!("{dead_pid}t1b"));
        for p in [&live, &dead] {
            std::fs::create_dir_all(run_dir(p).join("logs")).expect("run dir");
        }
        let removed = clean_stale_runs(&base);
        assert_eq!(removed, vec![dead.clone()], "only the dead run goes");
        assert!(run_dir(&live).is_dir(), "the live (starting) run stays");
        assert!(!run_dir(&dead).exists());
        assert!(purge(&live, &run_dir(&live).join("x")).is_ok());
        assert!(leftovers(&live).is_empty());
    }

    #[test]
    fn purge_refuses_a_short_prefix() {
        assert!(purge("a_", Path::new("/nonexistent")).is_err());
    }
}
