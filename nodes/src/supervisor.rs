//! The supervisor process: [`Supervisor::update`] driven over iceoryx2. The only
//! module of this crate that touches iceoryx2, the clock or the outside world.
//!
//! Per update: tick -> the state of every agent at this update (navigating or not,
//! exactly the `AgentCore::state` the in-process engine passes) -> `update` -> one
//! directive batch for everybody (a single zero-copy sample) -> wake every agent
//! and the orchestrator. It sleeps on its wake-up event between messages.
//!
//! Realtime clock: states that have not arrived when a share of the step-1 window
//! is gone are taken as last known (the agent is late and will miss anyway).
//!
//! Dead agents: an agent is lost when the orchestrator says so (`lost` in a
//! command: it saw the process exit) or when the supervisor, waiting for its
//! state, finds its node dead or gone in iceoryx2's node list (checked every
//! [`LIVENESS_EVERY`] of waiting). A lost agent gets no more directives
//! (`active = 0`), leaves the priority order, the neighbour lists and the
//! resource queues of the supervisor, and every batch lists it with its last
//! known position, which the surviving agents avoid as a fixed obstacle.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::Parser;
use iceoryx2::prelude::{ipc::Service as Ipc, CallbackProgression, Node, WaitSet};

use shared_types::{AgentId, AgentState, Directive, JobSpec, MAX_AGENTS};
use wire::ipc::{self, wake, Access, Endpoint, Listener, Notifier, Publisher, Subscriber};
use wire::monotonic_ns;
use wire::msg::{
    AgentMsg, AgentMsgKind, BatchKind, CommandKind, CycleGate, DirectiveBatch, FleetCommand,
    LostAgent, Setup,
};
use wire::process::{follow_parent, parent_alive, Leave};

use supervisor::Supervisor;

/// How long a wait lasts at most before the process checks its parent, signals
/// and every subscriber again.
const POLL: Duration = Duration::from_millis(100);

/// Realtime: the supervisor waits for states at most this share of the step-1
/// window (tick to step-1 deadline).
pub const STATE_WAIT_FRAC: f64 = 0.2;

/// While states are missing, how often the supervisor asks iceoryx2 which agent
/// nodes are dead (one scan of the run's node directory).
pub const LIVENESS_EVERY: Duration = Duration::from_millis(200);

#[derive(Debug, Parser)]
#[command(
    name = "supervisor",
    about = "The supervisor of a fleet run (started by the orchestrator)"
)]
pub struct Args {
    /// The run's shared-memory prefix (ends in `_`).
    #[arg(long)]
    pub prefix: String,
    /// The run's iceoryx2 root directory.
    #[arg(long)]
    pub root: std::path::PathBuf,
    /// Fleet size (sizes the services).
    #[arg(long)]
    pub agents: usize,
    /// The orchestrator's pid: the supervisor leaves when it is gone.
    #[arg(long)]
    pub parent_pid: u32,
}

struct Ports {
    cmd: Subscriber<FleetCommand>,
    setup: Subscriber<Setup>,
    plans: Vec<Subscriber<AgentMsg>>,
    directives: Publisher<DirectiveBatch>,
    to_orchestrator: Notifier,
    to_agents: Vec<Notifier>,
}

impl Ports {
    fn open(node: &Node<Ipc>, n: usize) -> anyhow::Result<Self> {
        let o = Access::Open;
        let mut plans = Vec::with_capacity(n);
        let mut to_agents = Vec::with_capacity(n);
        for j in 0..n {
            let a = AgentId(j as u16);
            plans.push(ipc::subscriber(&ipc::plan(node, a, n, o)?)?);
            to_agents.push(ipc::notifier(
                &ipc::event(node, Endpoint::WakeAgent(a), n, o)?,
                wake::DIRECTIVES,
            )?);
        }
        Ok(Self {
            cmd: ipc::subscriber(&ipc::command(node, n, o)?)?,
            setup: ipc::subscriber(&ipc::setup(node, n, o)?)?,
            plans,
            directives: ipc::publisher(&ipc::directives(node, n, o)?)?,
            to_orchestrator: ipc::notifier(
                &ipc::event(node, Endpoint::WakeOrchestrator, n, o)?,
                wake::DIRECTIVES,
            )?,
            to_agents,
        })
    }
}

/// A state as received for an update.
#[derive(Clone, Copy)]
struct Received {
    state: AgentState,
    latency_ns: u64,
}

struct Io<'w> {
    n: usize,
    ports: Ports,
    wake: &'w Listener,
    ws: &'w WaitSet<Ipc>,
    signal: Arc<AtomicBool>,
    parent_pid: u32,
    tick: Option<FleetCommand>,
    stop: bool,
    lost: Vec<bool>,
    /// Where the orchestrator says each lost agent rests (what it records).
    lost_at: Vec<Option<shared_types::Vec2>>,
    setup: Option<Box<Setup>>,
    states: Vec<Option<Received>>,
    /// The state each agent announced in its last final message (where it is at
    /// the next update): the last known position of an agent that then dies.
    final_states: Vec<Option<AgentState>>,
    /// Per agent: drops messages of an older update than one already received.
    plan_gates: Vec<CycleGate>,
    /// Drops a tick that is not newer than every tick received.
    tick_gate: CycleGate,
    n_resources: usize,
    invalid: u64,
    ids: Vec<usize>,
    /// When the process last became ready to receive (the start of its wait).
    ready_ns: u64,
}

/// The process's whole life: ports, ready, setup, updates until stop.
pub fn run(args: &Args) -> anyhow::Result<Leave> {
    let signal = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&signal))
            .context("installing the signal handler")?;
    }
    follow_parent(args.parent_pid)?;
    let n = args.agents;
    if n == 0 || n > MAX_AGENTS {
        bail!("fleet of {n} agents: out of range 1..={MAX_AGENTS}");
    }
    let cfg = ipc::config(&args.prefix, &args.root)?;
    let node = ipc::node(&cfg, "supervisor")?;
    let ports = Ports::open(&node, n).context("supervisor: opening ports")?;
    let wake_l = ipc::listener(&ipc::event(
        &node,
        Endpoint::WakeSupervisor,
        n,
        Access::Open,
    )?)?;
    let ws = ipc::waitset()?;
    let _guard = ws
        .attach_notification(&wake_l)
        .map_err(|e| anyhow::anyhow!("attaching the wake-up listener: {e:?}"))?;
    let mut io = Io {
        n,
        ports,
        wake: &wake_l,
        ws: &ws,
        signal,
        parent_pid: args.parent_pid,
        tick: None,
        stop: false,
        lost: vec![false; n],
        lost_at: vec![None; n],
        setup: None,
        states: vec![None; n],
        final_states: vec![None; n],
        plan_gates: vec![CycleGate::default(); n],
        tick_gate: CycleGate::default(),
        n_resources: 0,
        invalid: 0,
        ids: Vec::new(),
        ready_ns: 0,
    };
    io.send_header(BatchKind::Ready)?;
    let setup = loop {
        if let Some(s) = io.setup.take() {
            break s;
        }
        if let Some(l) = io.pump(POLL) {
            return Ok(l);
        }
    };
    io.n_resources = setup.resources.len();
    let specs: Vec<JobSpec> = setup.specs.as_slice().to_vec();
    let mut sup = Supervisor::new(setup.params, setup.resources.as_slice(), n);
    // Before its first report, an agent is where its spec starts it, not
    // navigating, heading to its first candidate (`AgentCore::new`).
    let mut known: Vec<AgentState> = specs
        .iter()
        .map(|s| AgentState {
            agent: s.agent,
            resource: s.candidates.as_slice().first().copied().unwrap_or_default(),
            position: s.start,
            ..Default::default()
        })
        .collect();
    drop(setup);
    io.send_header(BatchKind::Configured)?;
    let mut directives: Vec<Directive> = Vec::with_capacity(n);
    let mut states: Vec<AgentState> = Vec::with_capacity(n);
    let mut latency = [0u64; MAX_AGENTS];
    let mut lost: Vec<LostAgent> = Vec::with_capacity(n);
    loop {
        let tick = loop {
            if io.stop {
                return Ok(Leave::Stop);
            }
            if let Some(t) = io.tick.take() {
                break t;
            }
            if let Some(l) = io.pump(POLL) {
                return Ok(l);
            }
        };
        let cycle = tick.cycle;
        let realtime = tick.step1_deadline_ns != 0;
        let state_deadline = realtime.then(|| {
            let window = tick.step1_deadline_ns.saturating_sub(tick.stamp_ns);
            tick.stamp_ns + (window as f64 * STATE_WAIT_FRAC) as u64
        });
        // The state of every agent at this update.
        let mut last_liveness = Instant::now();
        loop {
            let missing =
                (0..n).any(|i| !io.lost[i] && io.states[i].is_none_or(|r| r.state.cycle != cycle));
            if !missing || io.tick.is_some_and(|t| t.cycle > cycle) {
                break;
            }
            if last_liveness.elapsed() >= LIVENESS_EVERY {
                last_liveness = Instant::now();
                io.find_dead_agents(&cfg, cycle);
                continue;
            }
            let timeout = match state_deadline {
                Some(d) => {
                    let now = monotonic_ns();
                    if now >= d {
                        break;
                    }
                    Duration::from_nanos(d - now).min(POLL)
                }
                None => POLL,
            };
            if let Some(l) = io.pump(timeout) {
                return Ok(l);
            }
        }
        if io.tick.is_some_and(|t| t.cycle > cycle) {
            continue;
        }
        // Whatever the agents published by now (a silent agent's last final
        // says where it stands).
        for j in 0..n {
            io.receive_plan(j);
        }
        states.clear();
        latency.fill(0);
        lost.clear();
        for i in 0..n {
            match io.states[i] {
                Some(r) if r.state.cycle == cycle && !io.lost[i] => {
                    known[i] = r.state;
                    latency[i] = r.latency_ns.max(1);
                }
                _ => {
                    if io.lost[i] {
                        // Stopped where it was last known to be: its newest
                        // state, or where its last final trajectory took it.
                        if let Some(r) = io.states[i] {
                            if r.state.cycle >= known[i].cycle {
                                known[i] = r.state;
                            }
                        }
                        if let Some(f) = io.final_states[i] {
                            if f.cycle >= known[i].cycle {
                                known[i] = f;
                            }
                        }
                        if let Some(q) = io.lost_at[i] {
                            known[i].position = q;
                        }
                        known[i].active = 0;
                        known[i].velocity = shared_types::Vec2::ZERO;
                        if known[i].arrived == 0 {
                            lost.push(LostAgent {
                                agent: AgentId(i as u16),
                                reserved: [0; 6],
                                position: known[i].position,
                            });
                        }
                    } else if let Some(f) = io.final_states[i] {
                        // Silent (realtime): it stands where its last final
                        // trajectory took it (an agent without a plan stops).
                        if f.cycle > known[i].cycle {
                            known[i] = f;
                            known[i].velocity = shared_types::Vec2::ZERO;
                        }
                    }
                    known[i].cycle = cycle;
                }
            }
            states.push(known[i]);
        }
        let resting: Vec<shared_types::Vec2> = lost.iter().map(|l| l.position).collect();
        let t = Instant::now();
        sup.update(
            cycle,
            tick.tau_s,
            &states,
            &specs,
            tick.waits(),
            &resting,
            &mut directives,
        );
        let supervisor_us = t.elapsed().as_micros() as u64;
        let invalid = io.invalid;
        let sent = ipc::send_in_place(&io.ports.directives, |b| {
            b.kind = BatchKind::Directives as u32;
            b.n_agents = n as u32;
            b.cycle = cycle;
            b.supervisor_us = supervisor_us;
            b.invalid_messages = invalid;
            b.state_latency_ns = latency;
            for d in &directives {
                b.directives.push(*d);
            }
            for l in &lost {
                b.lost.push(*l);
            }
            b.stamp_ns = monotonic_ns();
        });
        if let Err(e) = sent {
            eprintln!("supervisor: {e}");
            return Ok(Leave::Orphaned);
        }
        let _ = ipc::notify(&io.ports.to_orchestrator);
        for nt in &io.ports.to_agents {
            let _ = ipc::notify(nt);
        }
    }
}

impl Io<'_> {
    /// iceoryx2's dead-node detection: every agent whose node is dead or gone
    /// (the orchestrator cleans up dead nodes it saw) is lost from now on.
    fn find_dead_agents(&mut self, cfg: &iceoryx2::prelude::Config, cycle: u64) {
        let Ok((nodes, unknown)) = ipc::node_liveness(cfg) else {
            return;
        };
        for i in 0..self.n {
            if self.lost[i] {
                continue;
            }
            let name = format!("agent-{i}");
            let entry = nodes.iter().find(|(nm, _)| *nm == name);
            // Dead, or gone while every node of the list could be read.
            let dead = match entry {
                Some((_, alive)) => !alive,
                None => unknown == 0,
            };
            if dead {
                eprintln!("supervisor: agent {i} is dead (node list) at update {cycle}: no more directives");
                self.lost[i] = true;
            }
        }
    }

    fn send_header(&mut self, kind: BatchKind) -> anyhow::Result<()> {
        let n = self.n as u32;
        ipc::send_in_place(&self.ports.directives, |b| {
            b.kind = kind as u32;
            b.n_agents = n;
            b.stamp_ns = monotonic_ns();
        })?;
        ipc::notify(&self.ports.to_orchestrator)?;
        Ok(())
    }

    /// Sleeps until a wake-up event or `timeout`, then takes in what arrived.
    fn pump(&mut self, timeout: Duration) -> Option<Leave> {
        self.ready_ns = monotonic_ns();
        let mut woken = false;
        let res = self.ws.wait_and_process_once_with_timeout(
            |_| {
                woken = true;
                CallbackProgression::Continue
            },
            timeout,
        );
        if res.is_err() {
            std::thread::sleep(timeout.min(Duration::from_millis(10)));
        }
        if self.signal.load(Ordering::Relaxed) {
            return Some(Leave::Signal);
        }
        if !parent_alive(self.parent_pid) {
            return Some(Leave::Orphaned);
        }
        let mut ids = std::mem::take(&mut self.ids);
        ids.clear();
        let _ = self.wake.try_wait(|a| {
            let id = a.id.as_value();
            if id >= wake::AGENT {
                ids.push(id - wake::AGENT);
            }
        });
        self.receive_commands();
        self.receive_setup();
        if woken {
            for &j in &ids {
                self.receive_plan(j);
            }
        } else {
            for j in 0..self.n {
                self.receive_plan(j);
            }
        }
        self.ids = ids;
        self.stop.then_some(Leave::Stop)
    }

    fn receive_commands(&mut self) {
        loop {
            let c = match self.ports.cmd.receive() {
                Ok(Some(s)) => *s.payload(),
                Ok(None) | Err(_) => return,
            };
            if c.validate(self.n).is_err() {
                self.invalid += 1;
                continue;
            }
            if c.command() == Ok(CommandKind::Tick) && self.tick_gate.admit_newer(c.cycle).is_err()
            {
                // A replayed or stale tick: never run an update twice.
                self.invalid += 1;
                continue;
            }
            for a in &c.lost {
                self.lost[a.index()] = true;
                self.lost_at[a.index()] = Some(c.lost_at[a.index()]);
            }
            match c.command() {
                Ok(CommandKind::Tick) => self.tick = Some(c),
                Ok(CommandKind::Stop) => self.stop = true,
                Ok(CommandKind::Lost) | Err(_) => {}
            }
        }
    }

    fn receive_setup(&mut self) {
        while let Ok(Some(s)) = self.ports.setup.receive() {
            let setup = s.payload();
            if setup.validate(self.n).is_err() {
                self.invalid += 1;
                continue;
            }
            self.setup = Some(Box::new(*setup));
        }
    }

    fn receive_plan(&mut self, j: usize) {
        let Some(sub) = self.ports.plans.get(j) else {
            return;
        };
        let sender = AgentId(j as u16);
        while let Ok(Some(s)) = sub.receive() {
            let now = monotonic_ns();
            let m = s.payload();
            if m.validate(sender, self.n, self.n_resources.max(1)).is_err()
                || self.plan_gates[j].admit(m.cycle).is_err()
            {
                self.invalid += 1;
                continue;
            }
            if m.msg() == Ok(AgentMsgKind::Final) && m.report.has_report != 0 {
                self.final_states[j] = Some(m.state);
            }
            if m.msg() == Ok(AgentMsgKind::State) {
                self.states[j] = Some(Received {
                    state: m.state,
                    latency_ns: now.saturating_sub(m.stamp_ns.max(self.ready_ns)).max(1),
                });
            }
        }
    }
}
