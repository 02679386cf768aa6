//! The bridge between the iceoryx2 domains of one run split over hosts
//! (the orchestrator's feature `net`; agents and the supervisor never link
//! it): every host has its own domain (prefix and root), and one
//! bridge per host stands in, inside that domain, for every process that runs
//! elsewhere. Transport-agnostic: frames go out through a [`Link`] and come in
//! as [`Input`]s ([`net`] carries them over zenoh).
//!
//! For every process `X` on another host, the bridge of host `H`:
//!
//! - publishes `X`'s services in `H`'s domain (a *mirror*: `cmd` and `setup`
//!   for the orchestrator, `directives` for the supervisor, `plan/i` for agent
//!   `i`), with the samples that come from `X`'s host, so that `H`'s processes
//!   subscribe, get history and drain exactly as they would from `X`;
//! - listens on `X`'s wake-up service in `H`'s domain: a local process that
//!   wakes `X` wakes the bridge, which sends the event id along with the new
//!   samples of the local services in the same frame; the receiving bridge
//!   publishes the samples first and then raises the same event id on `X`'s
//!   own wake-up service. Events never cross alone, except when the samples
//!   went in an earlier frame.
//!
//! Every sample of a local service goes to every other host (a mirror there
//! holds it for whoever reads it); a sample travels as its bytes without the
//! trailing zeros (a `DirectiveBatch` is 878 KiB, a batch of 10 agents uses
//! 35 KiB of it) and is validated on receipt like any message (by the
//! receiving processes' gatekeepers; the bridge checks only the frame).
//! Pokes and announcements (a local process that subscribed late to a mirror)
//! make the receiving side refresh its mirrors, which connects the late
//! subscriber and hands it the mirror's history.

#[cfg(feature = "net")]
pub mod net;

use std::fmt::Debug;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::Duration;

use iceoryx2::prelude::{ipc::Service as Ipc, CallbackProgression, Node, ZeroCopySend};

use shared_types::AgentId;

use wire::ipc::{self, Access, Endpoint, IpcError, Notifier, Publisher, Subscriber};
use wire::monotonic_ns;
use wire::msg::{AgentMsg, DirectiveBatch, FleetCommand, Setup};
use wire::node::Role;
use zerocopy::{FromBytes, Immutable, IntoBytes};

/// Which host runs which process: the orchestrator and the supervisor on host
/// 0, agent `i` on `agents[i]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Hosts {
    pub agents: Vec<u8>,
    pub count: u8,
}

impl Hosts {
    pub fn of(&self, r: Role) -> u8 {
        match r {
            Role::Orchestrator | Role::Supervisor => 0,
            Role::Agent(a) => self.agents.get(a.index()).copied().unwrap_or(0),
        }
    }

    pub fn n_agents(&self) -> usize {
        self.agents.len()
    }

    /// Every process of the run.
    pub fn roles(&self) -> impl Iterator<Item = Role> + '_ {
        [Role::Orchestrator, Role::Supervisor]
            .into_iter()
            .chain((0..self.agents.len()).map(|i| Role::Agent(AgentId(i as u16))))
    }

    /// The agents of `host`.
    pub fn agents_on(&self, host: u8) -> Vec<AgentId> {
        (0..self.agents.len())
            .filter(|&i| self.agents[i] == host)
            .map(|i| AgentId(i as u16))
            .collect()
    }
}

/// A publish-subscribe service that crosses hosts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    Command,
    Setup,
    Directives,
    Plan(AgentId),
}

impl Source {
    /// The process that publishes on it.
    pub fn owner(self) -> Role {
        match self {
            Source::Command | Source::Setup => Role::Orchestrator,
            Source::Directives => Role::Supervisor,
            Source::Plan(a) => Role::Agent(a),
        }
    }

    /// The services `r` publishes.
    fn of(r: Role) -> &'static [Source] {
        match r {
            Role::Orchestrator => &[Source::Command, Source::Setup],
            Role::Supervisor => &[Source::Directives],
            Role::Agent(_) => &[],
        }
    }

    fn payload_len(self) -> usize {
        match self {
            Source::Command => std::mem::size_of::<FleetCommand>(),
            Source::Setup => std::mem::size_of::<Setup>(),
            Source::Directives => std::mem::size_of::<DirectiveBatch>(),
            Source::Plan(_) => std::mem::size_of::<AgentMsg>(),
        }
    }

    fn code(self) -> (u8, u16) {
        match self {
            Source::Command => (0, 0),
            Source::Setup => (1, 0),
            Source::Directives => (2, 0),
            Source::Plan(a) => (3, a.0),
        }
    }
}

/// Every service process `r` publishes.
pub fn sources_of(r: Role) -> Vec<Source> {
    match r {
        Role::Agent(a) => vec![Source::Plan(a)],
        r => Source::of(r).to_vec(),
    }
}

/// One item of a frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Item<'a> {
    /// A sample of `source`, its bytes without the trailing zeros.
    Sample { source: Source, bytes: &'a [u8] },
    /// Raise event `id` on `to`'s wake-up service.
    Wake { to: Role, id: u32 },
}

/// What went wrong with a frame received (it is dropped whole and counted).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("frame too short ({0} bytes)")]
    Short(usize),
    #[error("not a bridge frame (magic {0:#x})")]
    Magic(u32),
    #[error("bridge frame version {0}, this build speaks {VERSION}")]
    Version(u16),
    #[error("host {0} is not in the run")]
    Host(u8),
    #[error("item {0}: unknown kind {1}")]
    Kind(usize, u8),
    #[error("item {0}: agent {1} outside the fleet")]
    Agent(usize, u16),
    #[error("item {0}: {1} bytes exceed the payload's {2}")]
    Length(usize, usize, usize),
    #[error("item {0}: event id {1} out of range")]
    EventId(usize, u32),
}

const MAGIC: u32 = 0x4256_4741; // "AGVB" little-endian
pub const VERSION: u16 = 1;
const HEADER: usize = 36;

/// A frame's header beyond its sender: the sender's clock when it sent the
/// frame, and the round-trip echo (the `sent_ns` of the last frame it got
/// from host 0, and how long it held it): host 0 measures the network's round
/// trip to every other host on its own clock.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stamp {
    pub sent_ns: u64,
    pub echo_ns: u64,
    pub held_ns: u64,
}

/// Builds one frame.
#[derive(Debug, Default)]
pub struct Encoder {
    buf: Vec<u8>,
    items: u32,
}

impl Encoder {
    pub fn start(&mut self, from: u8, stamp: Stamp) {
        self.buf.clear();
        self.items = 0;
        self.buf.extend_from_slice(&MAGIC.to_le_bytes());
        self.buf.extend_from_slice(&VERSION.to_le_bytes());
        self.buf.push(from);
        self.buf.push(0);
        self.buf.extend_from_slice(&0u32.to_le_bytes());
        for v in [stamp.sent_ns, stamp.echo_ns, stamp.held_ns] {
            self.buf.extend_from_slice(&v.to_le_bytes());
        }
    }

    pub fn is_empty(&self) -> bool {
        self.items == 0
    }

    pub fn sample(&mut self, source: Source, bytes: &[u8]) {
        let used = bytes.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
        let (kind, agent) = source.code();
        self.buf.push(1);
        self.buf.push(kind);
        self.buf.extend_from_slice(&agent.to_le_bytes());
        self.buf.extend_from_slice(&(used as u32).to_le_bytes());
        self.buf.extend_from_slice(&bytes[..used]);
        self.items += 1;
    }

    pub fn wake(&mut self, to: Role, id: u32) {
        let (kind, agent) = match to {
            Role::Orchestrator => (0u8, 0u16),
            Role::Supervisor => (1, 0),
            Role::Agent(a) => (2, a.0),
        };
        self.buf.push(2);
        self.buf.push(kind);
        self.buf.extend_from_slice(&agent.to_le_bytes());
        self.buf.extend_from_slice(&id.to_le_bytes());
        self.items += 1;
    }

    /// The frame, with its item count.
    pub fn finish(&mut self) -> &[u8] {
        let n = self.items.to_le_bytes();
        self.buf[8..12].copy_from_slice(&n);
        &self.buf
    }
}

/// A frame as received.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame<'a> {
    pub from: u8,
    pub stamp: Stamp,
    pub items: Vec<Item<'a>>,
}

/// A frame's sender, stamp and items, checked against the run (`n_agents`,
/// `hosts`).
pub fn decode(frame: &[u8], n_agents: usize, hosts: u8) -> Result<Frame<'_>, FrameError> {
    if frame.len() < HEADER {
        return Err(FrameError::Short(frame.len()));
    }
    let u16_at = |i: usize| u16::from_le_bytes([frame[i], frame[i + 1]]);
    let u32_at =
        |i: usize| u32::from_le_bytes([frame[i], frame[i + 1], frame[i + 2], frame[i + 3]]);
    let magic = u32_at(0);
    if magic != MAGIC {
        return Err(FrameError::Magic(magic));
    }
    let version = u16_at(4);
    if version != VERSION {
        return Err(FrameError::Version(version));
    }
    let from = frame[6];
    if from >= hosts {
        return Err(FrameError::Host(from));
    }
    let count = u32_at(8) as usize;
    let u64_at = |i: usize| u64::from(u32_at(i)) | (u64::from(u32_at(i + 4)) << 32);
    let stamp = Stamp {
        sent_ns: u64_at(12),
        echo_ns: u64_at(20),
        held_ns: u64_at(28),
    };
    let mut items = Vec::with_capacity(count.min(4096));
    let mut at = HEADER;
    for k in 0..count {
        if frame.len() < at + 8 {
            return Err(FrameError::Short(frame.len()));
        }
        let (tag, kind, agent) = (frame[at], frame[at + 1], u16_at(at + 2));
        let value = u32_at(at + 4);
        at += 8;
        if (tag == 1 && kind == 3 || tag == 2 && kind == 2) && agent as usize >= n_agents {
            return Err(FrameError::Agent(k, agent));
        }
        match tag {
            1 => {
                let source = match kind {
                    0 => Source::Command,
                    1 => Source::Setup,
                    2 => Source::Directives,
                    3 => Source::Plan(AgentId(agent)),
                    _ => return Err(FrameError::Kind(k, kind)),
                };
                let len = value as usize;
                if len > source.payload_len() {
                    return Err(FrameError::Length(k, len, source.payload_len()));
                }
                if frame.len() < at + len {
                    return Err(FrameError::Short(frame.len()));
                }
                items.push(Item::Sample {
                    source,
                    bytes: &frame[at..at + len],
                });
                at += len;
            }
            2 => {
                let to = match kind {
                    0 => Role::Orchestrator,
                    1 => Role::Supervisor,
                    2 => Role::Agent(AgentId(agent)),
                    _ => return Err(FrameError::Kind(k, kind)),
                };
                if value as usize > wire::ipc::wake::MAX {
                    return Err(FrameError::EventId(k, value));
                }
                items.push(Item::Wake { to, id: value });
            }
            _ => return Err(FrameError::Kind(k, tag)),
        }
    }
    Ok(Frame { from, stamp, items })
}

/// Where frames go: every other host of the run.
pub trait Link: Send + Sync {
    fn send(&self, frame: &[u8]);
}

/// What the receiving side of a bridge is given.
#[derive(Debug)]
pub enum Input {
    /// A frame from another host.
    Frame(Vec<u8>),
    /// A local process subscribed late to a mirror: connect it.
    Refresh,
}

/// What a bridge shares with its owner: when each host was last heard from,
/// frames dropped, and the stop flag.
#[derive(Debug)]
pub struct Shared {
    pub last_heard_ns: Vec<AtomicU64>,
    pub bad_frames: AtomicU64,
    pub frames_in: AtomicU64,
    pub frames_out: AtomicU64,
    pub stop: AtomicBool,
    /// The last frame from host 0: its `sent_ns` and when it came (this
    /// host's clock), echoed by the sending half.
    pub echo_of_0: (AtomicU64, AtomicU64),
    /// Host 0: round trips measured since the last take, (host, ns).
    pub round_trips: std::sync::Mutex<Vec<(u8, u64)>>,
}

impl Shared {
    pub fn new(hosts: u8) -> Arc<Self> {
        let now = monotonic_ns();
        Arc::new(Self {
            last_heard_ns: (0..hosts).map(|_| AtomicU64::new(now)).collect(),
            bad_frames: AtomicU64::new(0),
            frames_in: AtomicU64::new(0),
            frames_out: AtomicU64::new(0),
            stop: AtomicBool::new(false),
            echo_of_0: (AtomicU64::new(0), AtomicU64::new(0)),
            round_trips: std::sync::Mutex::new(Vec::new()),
        })
    }

    /// The round trips measured since the last call (host 0), (host, ns).
    pub fn take_round_trips(&self) -> Vec<(u8, u64)> {
        self.round_trips
            .lock()
            .map(|mut v| std::mem::take(&mut *v))
            .unwrap_or_default()
    }

    /// Nanoseconds since `host` was last heard from.
    pub fn silent_ns(&self, host: u8) -> u64 {
        self.last_heard_ns.get(host as usize).map_or(0, |t| {
            monotonic_ns().saturating_sub(t.load(Ordering::Relaxed))
        })
    }
}

/// How often a bridge sends a frame when nothing else went: the heartbeat the
/// other hosts judge it alive by.
pub const HEARTBEAT: Duration = Duration::from_millis(50);

/// The run a bridge belongs to, on its own host.
#[derive(Debug, Clone)]
pub struct Run {
    /// The run's id (its zenoh keys), the same on every host.
    pub id: String,
    pub prefix: String,
    pub root: std::path::PathBuf,
    pub hosts: Hosts,
    /// This host.
    pub me: u8,
}

/// Every service of a run, created in one host's domain (by the
/// orchestrator's `Ports` on the first host, by this on the others), with
/// room for the bridge's two nodes; kept until the end.
pub struct Services {
    _cmd: ipc::PubSub<FleetCommand>,
    _setup: ipc::PubSub<Setup>,
    _directives: ipc::PubSub<DirectiveBatch>,
    _plans: Vec<ipc::PubSub<AgentMsg>>,
    _events: Vec<ipc::Event>,
}

impl Services {
    pub fn create(node: &Node<Ipc>, n: usize) -> Result<Self, IpcError> {
        let c = Access::CreateWithSpare;
        let mut events = Vec::with_capacity(n + 2);
        for ep in [Endpoint::WakeOrchestrator, Endpoint::WakeSupervisor]
            .into_iter()
            .chain((0..n).map(|i| Endpoint::WakeAgent(AgentId(i as u16))))
        {
            events.push(ipc::event(node, ep, n, c)?);
        }
        Ok(Self {
            _cmd: ipc::command(node, n, c)?,
            _setup: ipc::setup(node, n, c)?,
            _directives: ipc::directives(node, n, c)?,
            _plans: (0..n)
                .map(|i| ipc::plan(node, AgentId(i as u16), n, c))
                .collect::<Result<_, _>>()?,
            _events: events,
        })
    }
}

/// A message's instants on the monotonic clock of the host that sent it,
/// moved by `by` ns onto this host's (0 stays 0: "none").
pub trait Clocked {
    fn shift(&mut self, by: i64);
}

fn shift(t: &mut u64, by: i64) {
    if *t != 0 {
        *t = t.saturating_add_signed(by);
    }
}

impl Clocked for FleetCommand {
    fn shift(&mut self, by: i64) {
        shift(&mut self.stamp_ns, by);
        shift(&mut self.step1_deadline_ns, by);
        shift(&mut self.step2_deadline_ns, by);
    }
}

impl Clocked for Setup {
    fn shift(&mut self, by: i64) {
        shift(&mut self.stamp_ns, by);
    }
}

impl Clocked for DirectiveBatch {
    fn shift(&mut self, by: i64) {
        shift(&mut self.stamp_ns, by);
        shift(&mut self.supervisor_start_ns, by);
    }
}

impl Clocked for AgentMsg {
    fn shift(&mut self, by: i64) {
        shift(&mut self.stamp_ns, by);
        shift(&mut self.report.step1_start_ns, by);
        shift(&mut self.report.step2_start_ns, by);
    }
}

/// This host's monotonic clock minus another host's, estimated as the least
/// `receive - send` of its frames over the last 5 to 10 s: the true offset
/// plus the least one-way delay (monotonic clocks count from each machine's
/// boot; on one machine the estimate is that least delay). Windows follow
/// the clocks' drift.
#[derive(Debug, Clone, Copy)]
pub struct Offset {
    cur: i64,
    prev: i64,
    window_start_ns: u64,
}

impl Default for Offset {
    fn default() -> Self {
        Self {
            cur: i64::MAX,
            prev: i64::MAX,
            window_start_ns: 0,
        }
    }
}

impl Offset {
    const WINDOW_NS: u64 = 5_000_000_000;

    /// Takes one frame (`sent_ns` on its sender's clock, `rx_ns` on ours) and
    /// returns the estimate.
    pub fn observe(&mut self, rx_ns: u64, sent_ns: u64) -> i64 {
        let d = (i128::from(rx_ns) - i128::from(sent_ns)).clamp(i64::MIN as i128, i64::MAX as i128)
            as i64;
        if rx_ns.saturating_sub(self.window_start_ns) > Self::WINDOW_NS {
            self.prev = self.cur;
            self.cur = i64::MAX;
            self.window_start_ns = rx_ns;
        }
        self.cur = self.cur.min(d);
        self.prev.min(self.cur)
    }
}

/// Publishes `bytes` (a sample without its trailing zeros) as a `T`: the sample
/// is zeroed in shared memory and the bytes copied over it, then its instants
/// moved onto this host's clock (`by`). Every bit pattern is a `T`
/// (`FromBytes`, proven by zerocopy's derive).
fn publish_bytes<T: Debug + ZeroCopySend + FromBytes + IntoBytes + Clocked>(
    p: &Publisher<T>,
    bytes: &[u8],
    by: i64,
) -> Result<(), IpcError> {
    let n = bytes.len().min(std::mem::size_of::<T>());
    ipc::send_in_place(p, |t| {
        t.as_mut_bytes()[..n].copy_from_slice(&bytes[..n]);
        t.shift(by);
    })
    .map(|_| ())
}

/// A subscriber to a local process's service.
enum Tap {
    Command(Subscriber<FleetCommand>),
    Setup(Subscriber<Setup>),
    Directives(Subscriber<DirectiveBatch>),
    Plan(AgentId, Subscriber<AgentMsg>),
}

fn drain<T: Debug + ZeroCopySend + IntoBytes + Immutable>(
    s: &Subscriber<T>,
    src: Source,
    out: &mut Encoder,
) {
    while let Ok(Some(sample)) = s.receive() {
        out.sample(src, sample.payload().as_bytes());
    }
}

impl Tap {
    fn open(node: &Node<Ipc>, src: Source, n: usize) -> Result<Self, IpcError> {
        let o = Access::Open;
        Ok(match src {
            Source::Command => Tap::Command(ipc::subscriber(&ipc::command(node, n, o)?)?),
            Source::Setup => Tap::Setup(ipc::subscriber(&ipc::setup(node, n, o)?)?),
            Source::Directives => Tap::Directives(ipc::subscriber(&ipc::directives(node, n, o)?)?),
            Source::Plan(a) => Tap::Plan(a, ipc::subscriber(&ipc::plan(node, a, n, o)?)?),
        })
    }

    fn drain(&self, out: &mut Encoder) {
        match self {
            Tap::Command(s) => drain(s, Source::Command, out),
            Tap::Setup(s) => drain(s, Source::Setup, out),
            Tap::Directives(s) => drain(s, Source::Directives, out),
            Tap::Plan(a, s) => drain(s, Source::Plan(*a), out),
        }
    }
}

/// A local stand-in publisher for a remote process's service.
enum Mirror {
    Command(Publisher<FleetCommand>),
    Setup(Publisher<Setup>),
    Directives(Publisher<DirectiveBatch>),
    Plan(Publisher<AgentMsg>),
}

impl Mirror {
    fn open(node: &Node<Ipc>, src: Source, n: usize) -> Result<Self, IpcError> {
        let o = Access::Open;
        Ok(match src {
            Source::Command => Mirror::Command(ipc::publisher(&ipc::command(node, n, o)?)?),
            Source::Setup => Mirror::Setup(ipc::publisher(&ipc::setup(node, n, o)?)?),
            Source::Directives => {
                Mirror::Directives(ipc::publisher(&ipc::directives(node, n, o)?)?)
            }
            Source::Plan(a) => Mirror::Plan(ipc::publisher(&ipc::plan(node, a, n, o)?)?),
        })
    }

    fn publish(&self, bytes: &[u8], by: i64) -> Result<(), IpcError> {
        match self {
            Mirror::Command(p) => publish_bytes(p, bytes, by),
            Mirror::Setup(p) => publish_bytes(p, bytes, by),
            Mirror::Directives(p) => publish_bytes(p, bytes, by),
            Mirror::Plan(p) => publish_bytes(p, bytes, by),
        }
    }

    fn refresh(&self) -> Result<(), IpcError> {
        match self {
            Mirror::Command(p) => ipc::refresh(p),
            Mirror::Setup(p) => ipc::refresh(p),
            Mirror::Directives(p) => ipc::refresh(p),
            Mirror::Plan(p) => ipc::refresh(p),
        }
    }
}

/// The sending half of a bridge, on its own thread: waits on the wake-up
/// services of every remote process in this domain; on a wake-up (or every
/// [`HEARTBEAT`]) sends the new samples of every local service and the
/// events, in one frame. `refresh` asks the receiving half to refresh its
/// mirrors when a wake-up came (a late subscriber's poke or announcement).
pub fn send_loop(
    run: &Run,
    link: &dyn Link,
    refresh: &std::sync::mpsc::Sender<Input>,
    shared: &Shared,
) -> Result<(), IpcError> {
    let n = run.hosts.n_agents();
    let cfg = ipc::config(&run.prefix, &run.root)?;
    let node = ipc::node(&cfg, &format!("bridge-out-{}", run.me))?;
    let mut taps = Vec::new();
    let mut listeners = Vec::new();
    // Factories outlive their ports.
    let mut events = Vec::new();
    for r in run.hosts.roles() {
        if run.hosts.of(r) == run.me {
            for s in sources_of(r) {
                taps.push(Tap::open(&node, s, n)?);
            }
        } else {
            let e = ipc::event(&node, r.wake_endpoint(), n, Access::Open)?;
            listeners.push((r, ipc::listener(&e)?));
            events.push(e);
        }
    }
    let ws = ipc::waitset()?;
    let mut guards = Vec::with_capacity(listeners.len());
    for (_, l) in &listeners {
        guards.push(ws.attach_notification(l).map_err(|e| IpcError::Port {
            what: "attaching a listener",
            source: format!("{e:?}").into(),
        })?);
    }
    let mut out = Encoder::default();
    let mut hit = vec![false; listeners.len()];
    let mut wakes: Vec<(Role, u32)> = Vec::new();
    let mut last_sent = monotonic_ns();
    while !shared.stop.load(Ordering::Relaxed) {
        hit.iter_mut().for_each(|h| *h = false);
        let _ = ws.wait_and_process_once_with_timeout(
            |id| {
                for (k, g) in guards.iter().enumerate() {
                    if id.has_event_from(g) {
                        hit[k] = true;
                    }
                }
                CallbackProgression::Continue
            },
            HEARTBEAT,
        );
        wakes.clear();
        for (k, (r, l)) in listeners.iter().enumerate() {
            if hit[k] {
                let _ = l.try_wait(|id| wakes.push((*r, id.id.as_value() as u32)));
            }
        }
        if !wakes.is_empty() {
            let _ = refresh.send(Input::Refresh);
        }
        let now = monotonic_ns();
        let stamp = if run.me == 0 {
            Stamp {
                sent_ns: now,
                ..Stamp::default()
            }
        } else {
            let echo_ns = shared.echo_of_0.0.load(Ordering::Relaxed);
            let rx_ns = shared.echo_of_0.1.load(Ordering::Relaxed);
            Stamp {
                sent_ns: now,
                echo_ns,
                held_ns: now.saturating_sub(rx_ns),
            }
        };
        out.start(run.me, stamp);
        for t in &taps {
            t.drain(&mut out);
        }
        for &(r, id) in &wakes {
            out.wake(r, id);
        }
        if !out.is_empty() || now.saturating_sub(last_sent) >= HEARTBEAT.as_nanos() as u64 {
            link.send(out.finish());
            shared.frames_out.fetch_add(1, Ordering::Relaxed);
            last_sent = now;
        }
    }
    Ok(())
}

/// The receiving half of a bridge, on its own thread: publishes the samples
/// of every frame on their mirrors, then raises its events on the local
/// processes' wake-up services; refreshes the mirrors when asked.
pub fn receive_loop(run: &Run, input: &Receiver<Input>, shared: &Shared) -> Result<(), IpcError> {
    let n = run.hosts.n_agents();
    let cfg = ipc::config(&run.prefix, &run.root)?;
    let node = ipc::node(&cfg, &format!("bridge-in-{}", run.me))?;
    let mut mirrors: Vec<(Source, Mirror)> = Vec::new();
    let mut notifiers: Vec<(Role, Notifier)> = Vec::new();
    let mut events = Vec::new();
    for r in run.hosts.roles() {
        if run.hosts.of(r) == run.me {
            let e = ipc::event(&node, r.wake_endpoint(), n, Access::Open)?;
            notifiers.push((r, ipc::notifier(&e, ipc::wake::ORCHESTRATOR)?));
            events.push(e);
        } else {
            for s in sources_of(r) {
                mirrors.push((s, Mirror::open(&node, s, n)?));
            }
        }
    }
    // The last echo counted per host (one round trip per frame of host 0).
    let mut echoed = vec![0u64; run.hosts.count as usize];
    let mut offsets = vec![Offset::default(); run.hosts.count as usize];
    let mirror = |s: Source| mirrors.iter().find(|(m, _)| *m == s).map(|(_, m)| m);
    let notifier = |r: Role| notifiers.iter().find(|(m, _)| *m == r).map(|(_, m)| m);
    while !shared.stop.load(Ordering::Relaxed) {
        let first = match input.recv_timeout(HEARTBEAT) {
            Ok(i) => i,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        let mut refresh = false;
        for i in std::iter::once(first).chain(input.try_iter()) {
            match i {
                Input::Refresh => refresh = true,
                Input::Frame(f) => match decode(&f, n, run.hosts.count) {
                    Ok(Frame { from, stamp, items }) => {
                        shared.frames_in.fetch_add(1, Ordering::Relaxed);
                        let now = monotonic_ns();
                        if let Some(t) = shared.last_heard_ns.get(from as usize) {
                            t.store(now, Ordering::Relaxed);
                        }
                        let by = offsets
                            .get_mut(from as usize)
                            .map_or(0, |o| o.observe(now, stamp.sent_ns));
                        if from == 0 {
                            shared.echo_of_0.0.store(stamp.sent_ns, Ordering::Relaxed);
                            shared.echo_of_0.1.store(now, Ordering::Relaxed);
                        } else if run.me == 0
                            && stamp.echo_ns != 0
                            && echoed.get(from as usize) != Some(&stamp.echo_ns)
                        {
                            if let Some(e) = echoed.get_mut(from as usize) {
                                *e = stamp.echo_ns;
                            }
                            let rtt = now
                                .saturating_sub(stamp.echo_ns)
                                .saturating_sub(stamp.held_ns);
                            if let Ok(mut v) = shared.round_trips.lock() {
                                if v.len() < 100_000 {
                                    v.push((from, rtt));
                                }
                            }
                        }
                        for it in items {
                            match it {
                                Item::Sample { source, bytes } => {
                                    if let Some(m) = mirror(source) {
                                        let _ = m.publish(bytes, by);
                                    }
                                }
                                Item::Wake { to, id } => {
                                    if let Some(nt) = notifier(to) {
                                        let _ = ipc::notify_id(nt, id as usize);
                                    }
                                }
                            }
                        }
                    }
                    Err(_) => {
                        shared.bad_frames.fetch_add(1, Ordering::Relaxed);
                    }
                },
            }
        }
        if refresh {
            for (_, m) in &mirrors {
                let _ = m.refresh();
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_decodes_to_what_was_encoded_without_trailing_zeros() {
        let mut e = Encoder::default();
        let stamp = Stamp {
            sent_ns: 5,
            echo_ns: u64::MAX - 1,
            held_ns: 1 << 40,
        };
        e.start(1, stamp);
        let mut payload = vec![0u8; std::mem::size_of::<AgentMsg>()];
        payload[..3].copy_from_slice(&[7, 0, 9]);
        e.sample(Source::Plan(AgentId(4)), &payload);
        e.wake(Role::Agent(AgentId(2)), 21);
        e.wake(Role::Orchestrator, 1);
        let f = e.finish().to_vec();
        let Frame {
            from,
            stamp: got,
            items,
        } = decode(&f, 5, 2).expect("a good frame");
        assert_eq!(from, 1);
        assert_eq!(got, stamp);
        assert_eq!(
            items,
            vec![
                Item::Sample {
                    source: Source::Plan(AgentId(4)),
                    bytes: &[7, 0, 9]
                },
                Item::Wake {
                    to: Role::Agent(AgentId(2)),
                    id: 21
                },
                Item::Wake {
                    to: Role::Orchestrator,
                    id: 1
                },
            ]
        );
    }

    #[test]
    fn bad_frames_are_refused_with_the_reason() {
        let mut e = Encoder::default();
        e.start(0, Stamp::default());
        e.sample(Source::Plan(AgentId(9)), &[1, 2, 3]);
        let f = e.finish().to_vec();
        assert_eq!(decode(&f, 5, 2), Err(FrameError::Agent(0, 9)));
        assert_eq!(decode(&f, 10, 0), Err(FrameError::Host(0)));
        assert_eq!(
            decode(&f[..f.len() - 1], 10, 2),
            Err(FrameError::Short(f.len() - 1))
        );
        assert_eq!(decode(&f[..5], 10, 2), Err(FrameError::Short(5)));
        let mut g = f.clone();
        g[0] ^= 1;
        assert!(matches!(decode(&g, 10, 2), Err(FrameError::Magic(_))));
        let mut g = f.clone();
        g[4] = 9;
        assert_eq!(decode(&g, 10, 2), Err(FrameError::Version(9)));
        // A sample longer than its payload type.
        let mut e = Encoder::default();
        e.start(0, Stamp::default());
        let big = vec![1u8; std::mem::size_of::<AgentMsg>() + 1];
        e.sample(Source::Plan(AgentId(0)), &big);
        let f = e.finish().to_vec();
        assert!(matches!(
            decode(&f, 10, 2),
            Err(FrameError::Length(0, _, _))
        ));
        // An event id beyond the runtime's.
        let mut e = Encoder::default();
        e.start(0, Stamp::default());
        e.wake(Role::Supervisor, wire::ipc::wake::MAX as u32 + 1);
        let f = e.finish().to_vec();
        assert!(matches!(decode(&f, 10, 2), Err(FrameError::EventId(0, _))));
    }

    #[test]
    fn the_offset_is_the_least_delay_and_follows_the_windows() {
        let s = 1_000_000_000u64;
        let mut o = Offset::default();
        // This host's clock is 100 s ahead; one-way delays 3, 1, 2 ms.
        let ahead = 100 * s;
        assert_eq!(
            o.observe(ahead + 10 * s + 3_000_000, 10 * s),
            (ahead + 3_000_000) as i64
        );
        assert_eq!(
            o.observe(ahead + 11 * s + 1_000_000, 11 * s),
            (ahead + 1_000_000) as i64
        );
        assert_eq!(
            o.observe(ahead + 12 * s + 2_000_000, 12 * s),
            (ahead + 1_000_000) as i64
        );
        // Two windows later the 1 ms frame is forgotten.
        o.observe(ahead + 17 * s + 2_000_000, 17 * s);
        assert_eq!(
            o.observe(ahead + 23 * s + 2_000_000, 23 * s),
            (ahead + 2_000_000) as i64
        );
        // A clock behind ours: negative.
        let mut o = Offset::default();
        assert_eq!(o.observe(5 * s, 105 * s), -(100 * s as i64));
        let mut m = AgentMsg::new(wire::msg::AgentMsgKind::Final, AgentId(0), 3);
        m.stamp_ns = 10;
        m.report.step1_start_ns = 20;
        m.shift(-5);
        assert_eq!(
            (m.stamp_ns, m.report.step1_start_ns, m.report.step2_start_ns),
            (5, 15, 0)
        );
    }

    #[test]
    fn hosts_place_the_orchestrator_and_supervisor_first() {
        let h = Hosts {
            agents: vec![0, 1, 1, 0],
            count: 2,
        };
        assert_eq!(h.of(Role::Supervisor), 0);
        assert_eq!(h.of(Role::Agent(AgentId(2))), 1);
        assert_eq!(h.agents_on(1), vec![AgentId(1), AgentId(2)]);
        assert_eq!(h.roles().count(), 6);
    }
}
