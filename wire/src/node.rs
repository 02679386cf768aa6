//! The node runtime: what every process of a run (orchestrator, supervisor,
//! agents) does around its own protocol, written once.
//!
//! - [`Role`]: who a process is: its iceoryx2 node name, its wake-up service,
//!   the event id it sends with ([`WakeId`]), and back from a node name (the
//!   supervisor's liveness check).
//! - [`Gatekeeper`]: receive-validate-filter-count for one service, the same
//!   rule for every receiver: a message is checked against the run's sizes
//!   ([`Message::check`]), gated against stale updates ([`CycleGate`]), and
//!   counted when dropped. Pure, so protocols are tested with it on scripted
//!   messages.
//! - [`Inbox`]: a subscriber behind its gatekeeper, with publish-to-receive
//!   latencies counted from when the receiver was ready ([`latency_ns`]).
//! - [`Waker`]: the process's wake-up listener: sleeps until an event or a
//!   timeout and says which agents' plan services to drain ([`Woken`]).
//! - [`Watch`]: a child's reasons to leave: SIGINT/SIGTERM, its parent gone.
//! - [`Node`]: a child's context: config, node, waker, watch, the run's sizes.
//! - [`Inboxes`] and [`Deliver`]: a child's inboxes, pumped into its protocol's
//!   mailbox.

use std::fmt::Debug;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use iceoryx2::prelude::{Config, ZeroCopySend};

use shared_types::AgentId;

use crate::clock::monotonic_ns;
use crate::ipc::{self, Access, Endpoint, IpcError, Listener, Subscriber};
use crate::msg::{AgentMsg, CycleGate, DirectiveBatch, FleetCommand, Message, RunSize, Setup};
use crate::process::{follow_parent, parent_alive, Leave, ParentError};

/// A process of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Orchestrator,
    Supervisor,
    Agent(AgentId),
}

impl Role {
    /// Its iceoryx2 node name (what the liveness check looks for).
    pub fn node_name(self) -> String {
        match self {
            Role::Orchestrator => "orchestrator".into(),
            Role::Supervisor => "supervisor".into(),
            // Numbered from 1 like every report (A1..AN).
            Role::Agent(a) => format!("A{}", a.0 as u32 + 1),
        }
    }

    /// The event service that wakes this process.
    pub fn wake_endpoint(self) -> Endpoint {
        match self {
            Role::Orchestrator => Endpoint::WakeOrchestrator,
            Role::Supervisor => Endpoint::WakeSupervisor,
            Role::Agent(a) => Endpoint::WakeAgent(a),
        }
    }
}

/// The event id of a wake-up: who sent it. A process woken by agent `i`
/// drains only agent `i`'s plan service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WakeId(pub Role);

impl From<WakeId> for usize {
    fn from(w: WakeId) -> usize {
        match w.0 {
            Role::Orchestrator => ipc::wake::ORCHESTRATOR,
            Role::Supervisor => ipc::wake::SUPERVISOR,
            Role::Agent(a) => ipc::wake::AGENT + a.index(),
        }
    }
}

impl WakeId {
    /// The sender of an event id (`None`: not an id of the runtime).
    pub fn of(id: usize) -> Option<WakeId> {
        match id {
            ipc::wake::ORCHESTRATOR => Some(WakeId(Role::Orchestrator)),
            ipc::wake::SUPERVISOR => Some(WakeId(Role::Supervisor)),
            i if (ipc::wake::AGENT..ipc::wake::POKE).contains(&i) => {
                Some(WakeId(Role::Agent(AgentId((i - ipc::wake::AGENT) as u16))))
            }
            _ => None,
        }
    }
}

/// Publish-to-receive latency of a message, counted from when the receiver was
/// ready (`ready_ns`, the start of its wait): a message that arrives while its
/// receiver computes waits for the computation, which is not communication.
/// At least 1 ns, so that 0 can mean "none".
pub fn latency_ns(rx_ns: u64, stamp_ns: u64, ready_ns: u64) -> u64 {
    rx_ns.saturating_sub(stamp_ns.max(ready_ns)).max(1)
}

/// Receive-validate-filter-count for one service: every receiver of the
/// runtime admits messages through one of these.
#[derive(Debug, Clone, Copy, Default)]
pub struct Gatekeeper {
    /// The agent that owns the service (plan services), checked as the sender.
    sender: Option<AgentId>,
    gate: CycleGate,
}

impl Gatekeeper {
    pub fn new(sender: Option<AgentId>) -> Self {
        Self {
            sender,
            gate: CycleGate::default(),
        }
    }

    /// Whether `m` may be used: well formed for the run and not older than
    /// what its sender already sent. A dropped message counts in `invalid`.
    pub fn admit<T: Message>(&mut self, m: &T, size: RunSize, invalid: &mut u64) -> bool {
        let ok = m.check(size, self.sender).is_ok() && self.gate.admit_order(m.order()).is_ok();
        if !ok {
            *invalid += 1;
        }
        ok
    }

    /// The newest update admitted so far.
    pub fn newest(&self) -> Option<u64> {
        self.gate.newest()
    }
}

/// A subscriber behind its [`Gatekeeper`].
pub struct Inbox<T: Debug + ZeroCopySend + 'static> {
    sub: Subscriber<T>,
    keeper: Gatekeeper,
}

impl<T: Debug + ZeroCopySend + Message + 'static> Inbox<T> {
    pub fn new(sub: Subscriber<T>, sender: Option<AgentId>) -> Self {
        Self {
            sub,
            keeper: Gatekeeper::new(sender),
        }
    }

    /// Takes every message queued now: `f(message, latency)` for each one
    /// admitted (read in place in shared memory, no copy), the others counted
    /// in `invalid`. A receive error ends the drain (the next one retries).
    pub fn drain(
        &mut self,
        size: RunSize,
        ready_ns: u64,
        invalid: &mut u64,
        mut f: impl FnMut(&T, u64),
    ) {
        while let Ok(Some(s)) = self.sub.receive() {
            let rx = monotonic_ns();
            let m = s.payload();
            if self.keeper.admit(m, size, invalid) {
                f(m, latency_ns(rx, m.stamp_ns(), ready_ns));
            }
        }
    }
}

/// Which plan services a wake-up asks to drain.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Woken<'a> {
    /// Woken by these agents: drain theirs.
    Agents(&'a [usize]),
    /// A timeout: drain every one (an agent's inboxes: every awaited one,
    /// [`Inboxes::awaited`]), in case a wake-up was lost. A lost wake-up costs
    /// one wait, never a hang.
    All,
}

impl<'a> Woken<'a> {
    /// The agents whose plan services to drain, of a fleet of `n`.
    pub fn agents(self, n: usize) -> impl Iterator<Item = usize> + 'a {
        let (list, all): (&[usize], bool) = match self {
            Woken::Agents(a) => (a, false),
            Woken::All => (&[], true),
        };
        (0..if all { n } else { 0 }).chain(list.iter().copied().filter(move |&j| j < n))
    }
}

/// Drains the plan services `which` asks for: `f(agent, message, latency)`.
pub fn drain_plans<T: Debug + ZeroCopySend + Message + 'static>(
    plans: &mut [Option<Inbox<T>>],
    which: Woken<'_>,
    size: RunSize,
    ready_ns: u64,
    invalid: &mut u64,
    mut f: impl FnMut(usize, &T, u64),
) {
    let n = plans.len();
    for j in which.agents(n) {
        if let Some(Some(inbox)) = plans.get_mut(j) {
            inbox.drain(size, ready_ns, invalid, |m, l| f(j, m, l));
        }
    }
}

/// The wake-up listener of a process.
pub struct Waker {
    listener: Listener,
    woken: Vec<usize>,
    /// The agents that poked this one in the last wait (`ipc::wake::POKE`).
    pub pokes: Vec<usize>,
}

impl Waker {
    pub fn new(listener: Listener) -> Self {
        Self {
            listener,
            woken: Vec::new(),
            pokes: Vec::new(),
        }
    }

    /// Sleeps until a wake-up or `timeout`; returns which plan services to
    /// drain (and keeps the pokes in `pokes`). A failing listener (its shared
    /// memory gone) sleeps a little instead of spinning.
    pub fn wait(&mut self, timeout: Duration) -> Woken<'_> {
        self.woken.clear();
        self.pokes.clear();
        let woken = &mut self.woken;
        let pokes = &mut self.pokes;
        let mut any = false;
        let r = self.listener.timed_wait(
            |a| {
                any = true;
                let id = a.id.as_value();
                if let Some(WakeId(Role::Agent(j))) = WakeId::of(id) {
                    woken.push(j.index());
                } else if (ipc::wake::POKE..ipc::wake::MAX).contains(&id) {
                    pokes.push(id - ipc::wake::POKE);
                }
            },
            timeout,
        );
        if r.is_err() {
            std::thread::sleep(timeout.min(Duration::from_millis(10)));
        }
        if any {
            Woken::Agents(&self.woken)
        } else {
            Woken::All
        }
    }
}

/// A child's reasons to leave, checked after every wait.
pub struct Watch {
    signal: Arc<AtomicBool>,
    parent_pid: u32,
    /// The run's iceoryx2 root: when it is gone, so is the run.
    root: PathBuf,
}

/// Why a child could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("installing the signal handler")]
    Signal(#[source] std::io::Error),
    #[error("watching the orchestrator")]
    Parent(#[source] ParentError),
    #[error("fleet of {n} agents{}: out of range 1..={max}", agent.map(|a| format!(", agent {a}")).unwrap_or_default())]
    Size {
        n: usize,
        agent: Option<AgentId>,
        max: usize,
    },
    #[error("opening the run's services")]
    Ipc(#[from] IpcError),
}

impl Watch {
    /// SIGINT/SIGTERM set a flag (the process leaves through its normal path),
    /// and the kernel sends SIGTERM when the parent dies.
    pub fn start(parent_pid: u32, root: &Path) -> Result<Self, StartError> {
        let signal = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(sig, Arc::clone(&signal)).map_err(StartError::Signal)?;
        }
        follow_parent(parent_pid).map_err(StartError::Parent)?;
        Ok(Self {
            signal,
            parent_pid,
            root: root.to_path_buf(),
        })
    }

    /// Why the process must leave now, if it must.
    pub fn leave(&self) -> Option<Leave> {
        if self.signal.load(Ordering::Relaxed) {
            Some(Leave::Signal)
        } else if !parent_alive(self.parent_pid) {
            Some(Leave::Orphaned)
        } else if !self.root.is_dir() {
            Some(Leave::RunGone)
        } else {
            None
        }
    }
}

/// How a wait ended: what to drain, and when the process became ready.
#[derive(Debug, Clone, Copy)]
pub struct Wait<'a> {
    pub woken: Woken<'a>,
    pub ready_ns: u64,
}

/// A child of a run: its iceoryx2 node, its wake-up, its watch, the run's sizes.
pub struct Node {
    pub cfg: Config,
    /// Shared with the process's send side, which opens notifiers as peers
    /// come near.
    pub node: Rc<iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>>,
    pub waker: Waker,
    pub watch: Watch,
    pub size: RunSize,
    pub role: Role,
    /// When the process last became ready to receive (the start of its wait).
    pub ready_ns: u64,
}

impl Node {
    /// Watch, config, node and wake-up listener of `role` in the run of
    /// `prefix` / `root` with `n_agents` agents. Resources are unknown until
    /// the setup (`size.resources` = 1: no resource id is accepted before).
    pub fn start(
        prefix: &str,
        root: &Path,
        n_agents: usize,
        role: Role,
        parent_pid: u32,
    ) -> Result<Self, StartError> {
        let watch = Watch::start(parent_pid, root)?;
        let agent = match role {
            Role::Agent(a) => Some(a),
            _ => None,
        };
        let max = shared_types::MAX_AGENTS;
        if n_agents == 0 || n_agents > max || agent.is_some_and(|a| a.index() >= n_agents) {
            return Err(StartError::Size {
                n: n_agents,
                agent,
                max,
            });
        }
        let cfg = ipc::config(prefix, root)?;
        let node = Rc::new(ipc::node(&cfg, &role.node_name())?);
        let wake = ipc::event(&node, role.wake_endpoint(), n_agents, Access::Open)?;
        let waker = Waker::new(ipc::listener(&wake)?);
        Ok(Self {
            cfg,
            node,
            waker,
            watch,
            size: RunSize {
                agents: n_agents,
                resources: 1,
            },
            role,
            ready_ns: 0,
        })
    }

    /// Sleeps until a wake-up or `timeout`: which plan services to drain and
    /// when the wait began (latencies count from there), or why the process
    /// must leave.
    pub fn wait(&mut self, timeout: Duration) -> Result<Wait<'_>, Leave> {
        let ready_ns = monotonic_ns();
        self.ready_ns = ready_ns;
        let woken = self.waker.wait(timeout);
        match self.watch.leave() {
            Some(l) => Err(l),
            None => Ok(Wait { woken, ready_ns }),
        }
    }
}

/// What every receiver keeps about what it admits: the sizes received
/// messages are checked against, and how many it dropped so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Intake {
    pub size: RunSize,
    pub invalid: u64,
}

impl Intake {
    /// A fleet of `agents`; resources unknown until the setup (1: no resource
    /// id is accepted before).
    pub fn new(agents: usize) -> Self {
        Self {
            size: RunSize {
                agents,
                resources: 1,
            },
            invalid: 0,
        }
    }
}

/// Where a child's protocol takes the messages its gatekeepers admitted.
pub trait Deliver {
    fn intake(&mut self) -> &mut Intake;
    fn command(&mut self, c: &FleetCommand, latency_ns: u64);
    fn setup(&mut self, s: &Setup);
    fn batch(&mut self, _b: &DirectiveBatch, _latency_ns: u64) {}
    fn plan(&mut self, agent: usize, m: &AgentMsg, latency_ns: u64);
    /// Agent `agent` subscribed late to this one's plans and asks to be
    /// connected now (`ipc::wake::POKE`).
    fn poked(&mut self, _agent: usize) {}
}

/// A child's inboxes: commands, the setup, the directive batches (agents
/// only) and the plan services of the agents it listens to.
pub struct Inboxes {
    pub cmd: Inbox<FleetCommand>,
    pub setup: Inbox<Setup>,
    pub directives: Option<Inbox<DirectiveBatch>>,
    pub plans: Vec<Option<Inbox<AgentMsg>>>,
    /// The plan services a wait that named no agent (a timeout: a wake-up may
    /// have been lost) drains: `None`, every one; an agent sets the ones it
    /// waits on ([`Inboxes::awaiting`]), none between its waits. Draining all
    /// of a dense fleet's (up to N - 1 each, every 100 ms) was 13 % of the
    /// agents' CPU at 256 agents.
    pub awaited: Option<Vec<usize>>,
}

impl Inboxes {
    /// Sleeps until a wake-up or `timeout`, then delivers what arrived: every
    /// command, setup and batch, and the plan services the wake-up names.
    pub fn pump(
        &mut self,
        node: &mut Node,
        timeout: Duration,
        to: &mut impl Deliver,
    ) -> Result<(), Leave> {
        let w = node.wait(timeout)?;
        self.deliver(w.woken, w.ready_ns, to);
        for &p in &node.waker.pokes {
            to.poked(p);
        }
        Ok(())
    }

    /// From now on a wait that names no agent drains the plan services of
    /// `agents` only (see [`Inboxes::awaited`]).
    pub fn awaiting(&mut self, agents: impl IntoIterator<Item = usize>) {
        let a = self.awaited.get_or_insert_with(Vec::new);
        a.clear();
        a.extend(agents);
    }

    /// Delivers the awaited plan services' messages now, without waiting.
    pub fn drain_plans(&mut self, ready_ns: u64, to: &mut impl Deliver) {
        self.deliver_plans(Woken::All, ready_ns, to);
    }

    fn deliver(&mut self, woken: Woken<'_>, ready: u64, to: &mut impl Deliver) {
        let size = to.intake().size;
        let mut invalid = 0;
        self.cmd
            .drain(size, ready, &mut invalid, |c, l| to.command(c, l));
        self.setup
            .drain(size, ready, &mut invalid, |s, _| to.setup(s));
        if let Some(d) = &mut self.directives {
            d.drain(size, ready, &mut invalid, |b, l| to.batch(b, l));
        }
        to.intake().invalid += invalid;
        self.deliver_plans(woken, ready, to);
    }

    fn deliver_plans(&mut self, woken: Woken<'_>, ready: u64, to: &mut impl Deliver) {
        let woken = match (woken, &self.awaited) {
            (Woken::All, Some(a)) => Woken::Agents(a),
            (w, _) => w,
        };
        let size = to.intake().size;
        let mut invalid = 0;
        drain_plans(
            &mut self.plans,
            woken,
            size,
            ready,
            &mut invalid,
            |j, m, l| to.plan(j, m, l),
        );
        to.intake().invalid += invalid;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{AgentMsg, AgentMsgKind, CommandKind, FleetCommand};

    #[test]
    fn wake_ids_go_both_ways() {
        for r in [
            Role::Orchestrator,
            Role::Supervisor,
            Role::Agent(AgentId(0)),
            Role::Agent(AgentId(127)),
        ] {
            assert_eq!(WakeId::of(usize::from(WakeId(r))), Some(WakeId(r)));
        }
        assert_eq!(WakeId::of(ipc::wake::MAX), None);
    }

    #[test]
    fn the_gatekeeper_drops_garbage_and_replays_and_counts_them() {
        let size = RunSize {
            agents: 4,
            resources: 2,
        };
        let mut k = Gatekeeper::new(None);
        let mut invalid = 0;
        let tick = |c| FleetCommand {
            kind: CommandKind::Tick as u32,
            cycle: c,
            ..Default::default()
        };
        assert!(k.admit(&tick(3), size, &mut invalid));
        assert!(!k.admit(&tick(3), size, &mut invalid), "a replayed tick");
        assert!(!k.admit(&tick(2), size, &mut invalid), "a stale tick");
        let garbage = FleetCommand {
            kind: 99,
            ..Default::default()
        };
        assert!(!k.admit(&garbage, size, &mut invalid));
        assert_eq!(invalid, 3);
        // A plan message on another agent's service.
        let mut k = Gatekeeper::new(Some(AgentId(1)));
        let m = AgentMsg::new(AgentMsgKind::Presumed, AgentId(2), 0);
        assert!(!k.admit(&m, size, &mut invalid));
        let m = AgentMsg::new(AgentMsgKind::Presumed, AgentId(1), 0);
        assert!(k.admit(&m, size, &mut invalid));
        assert_eq!(invalid, 4);
    }

    /// What a protocol under test was handed: the plan messages, by sender.
    struct Handed {
        intake: Intake,
        plans: Vec<usize>,
    }

    impl Deliver for Handed {
        fn intake(&mut self) -> &mut Intake {
            &mut self.intake
        }
        fn command(&mut self, _: &FleetCommand, _: u64) {}
        fn setup(&mut self, _: &Setup) {}
        fn plan(&mut self, agent: usize, _: &AgentMsg, _: u64) {
            self.plans.push(agent);
        }
    }

    /// A wait that names no agent (a timeout: wake-ups may have been lost)
    /// drains the plan services awaited, none between the waits, every one
    /// when nothing was said; over real iceoryx2 services.
    #[test]
    fn a_timeout_drains_only_the_awaited_plan_services() {
        let prefix = ipc::run_prefix("agvtw_", &ipc::run_id());
        let root = ipc::run_dir(&prefix).join("x");
        let handed = (|| -> Result<Vec<Vec<usize>>, IpcError> {
            let n = 3;
            let cfg = ipc::config(&prefix, &root)?;
            let node = ipc::node(&cfg, &Role::Agent(AgentId(0)).node_name())?;
            let c = Access::Create;
            let cmd = ipc::command(&node, n, c)?;
            let setup = ipc::setup(&node, n, c)?;
            let plans = [1u16, 2].map(|j| ipc::plan(&node, AgentId(j), n, c));
            let [p1, p2] = plans;
            let (p1, p2) = (p1?, p2?);
            let mut inboxes = Inboxes {
                cmd: Inbox::new(ipc::subscriber(&cmd)?, None),
                setup: Inbox::new(ipc::subscriber(&setup)?, None),
                directives: None,
                plans: vec![
                    None,
                    Some(Inbox::new(ipc::subscriber(&p1)?, Some(AgentId(1)))),
                    Some(Inbox::new(ipc::subscriber(&p2)?, Some(AgentId(2)))),
                ],
                awaited: Some(Vec::new()),
            };
            let mut to = Handed {
                intake: Intake::new(n),
                plans: Vec::new(),
            };
            // Both neighbours publish; neither wake-up arrives.
            let tx = [ipc::publisher(&p1)?, ipc::publisher(&p2)?];
            for (j, p) in tx.iter().enumerate() {
                let m = AgentMsg::new(AgentMsgKind::Presumed, AgentId(j as u16 + 1), 0);
                assert_eq!(ipc::send(p, m)?, 1);
            }
            let mut seen = Vec::new();
            for awaited in [Some(vec![]), Some(vec![2]), None] {
                inboxes.awaited = awaited;
                inboxes.deliver(Woken::All, 0, &mut to);
                seen.push(std::mem::take(&mut to.plans));
            }
            // A wake-up by agent 1 drains agent 1's, whatever is awaited.
            let m = AgentMsg::new(AgentMsgKind::Presumed, AgentId(1), 1);
            ipc::send(&tx[0], m)?;
            inboxes.awaited = Some(vec![2]);
            inboxes.deliver(Woken::Agents(&[1]), 0, &mut to);
            seen.push(std::mem::take(&mut to.plans));
            assert_eq!(to.intake.invalid, 0);
            Ok(seen)
        })();
        let purged = ipc::purge(&prefix, &root);
        assert_eq!(
            handed.expect("services of the test run"),
            vec![vec![], vec![2], vec![1], vec![1]],
            "between waits nothing, then the awaited agent 2, then all that is left; a wake-up by 1"
        );
        assert!(purged.is_ok() && ipc::leftovers(&prefix).is_empty());
    }

    #[test]
    fn woken_names_what_to_drain() {
        let all: Vec<usize> = Woken::All.agents(3).collect();
        assert_eq!(all, vec![0, 1, 2]);
        let some: Vec<usize> = Woken::Agents(&[2, 7]).agents(3).collect();
        assert_eq!(some, vec![2]);
        assert_eq!(latency_ns(10, 12, 0), 1);
        assert_eq!(latency_ns(100, 10, 40), 60);
    }
}
