//! The agent process: one [`AgentCore`] driven over iceoryx2. The only module of
//! this crate that touches iceoryx2, the clock or the outside world.
//!
//! Per update it does exactly what the in-process engine does with the same
//! library calls, so a lockstep run gives the same trajectories:
//! tick (released now: `activate`) -> state to the supervisor -> directive batch ->
//! `step1` -> presumed trajectory to the agents that have this one in their
//! higher-priority list -> presumed trajectories of its own `hp` list (in `hp`
//! order) -> `step2` -> `advance` -> final trajectory and report to the
//! orchestrator. It sleeps on its wake-up event between messages (WaitSet), never
//! spins.
//!
//! Realtime clock: the tick carries monotonic deadlines for step 1 and step 2;
//! planning runs with an anytime budget ending a margin before each; a step that
//! still ends (or would start) past its deadline is a miss, and the agent keeps
//! its previous final trajectory for the update. A higher-priority neighbour
//! whose presumed trajectory has not come by the step-1 deadline is taken to
//! follow its last final trajectory (what a late agent does).
//!
//! Faults: an agent that was stalled (stopped, swapped out) past whole updates
//! takes the newest tick, first follows its previous final trajectory to that
//! update's time (what the orchestrator recorded for the updates it missed),
//! and takes any release it missed: it rejoins at the right update and place.
//! Agents the supervisor lists as dead become fixed obstacles at their last
//! known position. Every message is validated, and a message of an older update
//! than one already received from its sender (a stale or replayed one) is
//! dropped and counted like an invalid one.

use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::Parser;

use shared_types::{AgentId, Directive, Obstacle, Trajectory, MAX_AGENTS};
use wire::ipc::{self, Access, Endpoint, Listener, Notifier, Publisher, Subscriber};
use wire::monotonic_ns;
use wire::msg::{
    AgentMsg, AgentMsgKind, BatchKind, CommandKind, CycleGate, DirectiveBatch, FinalReport,
    FleetCommand, LostAgent, Setup, SolverSettings,
};
use wire::process::{follow_parent, parent_alive, Leave};

use agent::budget::{Budget, Unlimited};
use agent::panoc::PanocConfig;
use agent::problem::Sampling;
use agent::pso::PsoConfig;
use agent::solver::SolverKind;
use agent::{AgentCore, SolverConfig};

use wire::ipc::wake::AGENT as AGENT_EVENT_BASE;

/// How long a wait lasts at most before the process checks its parent, signals
/// and every subscriber again.
const POLL: Duration = Duration::from_millis(100);

/// Realtime: the anytime budget of a step ends this share of its window before
/// the step's deadline (what is left covers the last solver iteration and the
/// dense safety re-check).
const BUDGET_MARGIN_FRAC: f64 = 0.1;

#[derive(Debug, Parser)]
#[command(
    name = "agent",
    about = "One AGV planner of a fleet run (started by the orchestrator)"
)]
pub struct Args {
    /// The run's shared-memory prefix (ends in `_`).
    #[arg(long)]
    pub prefix: String,
    /// The run's iceoryx2 root directory.
    #[arg(long)]
    pub root: std::path::PathBuf,
    /// This agent's id, 0-based.
    #[arg(long)]
    pub agent: u16,
    /// Fleet size (sizes the services).
    #[arg(long)]
    pub agents: usize,
    /// The orchestrator's pid: the agent leaves when it is gone.
    #[arg(long)]
    pub parent_pid: u32,
}

/// `SolverConfig` as it travels in the setup (every field: adding one to the
/// solver's config fails to compile here until it travels too).
///
/// Interim (issue 6): the solver kind travels in the spare `u32` of
/// `SolverSettings` (0: PSO, 1: PANOC) and PANOC's own settings do not travel
/// yet (processes use `PanocConfig::default()`), until `SolverSettings` gets
/// named fields for them.
pub fn solver_settings(c: &SolverConfig) -> SolverSettings {
    let SolverConfig {
        kind,
        panoc,
        pso:
            PsoConfig {
                particles,
                iterations,
                inertia,
                cognitive,
                social,
            },
        sampling:
            Sampling {
                path_samples,
                conflict_samples,
                window_samples,
                due_weight,
                relaxed_weight,
            },
    } = *c;
    SolverSettings {
        particles: particles as u32,
        iterations: iterations as u32,
        path_samples: path_samples as u32,
        conflict_samples: conflict_samples as u32,
        window_samples: window_samples as u32,
        kind: match kind {
            SolverKind::Pso => 0,
            SolverKind::Panoc => 1,
        },
        inertia,
        cognitive,
        social,
        due_weight,
        relaxed_weight,
        panoc_starts: panoc.starts as u32,
        panoc_iterations: panoc.iterations as u32,
        panoc_rounds: panoc.rounds as u32,
        panoc_lbfgs_memory: panoc.lbfgs_memory as u32,
        panoc_rescue: panoc.rescue as u32,
        reserved: 0,
        panoc_weight: panoc.weight,
        panoc_weight_growth: panoc.weight_growth,
        panoc_tolerance: panoc.tolerance,
        panoc_margin_m: panoc.margin_m,
        panoc_proximal: panoc.proximal,
    }
}

/// The inverse of [`solver_settings`].
pub fn solver_config(s: &SolverSettings) -> SolverConfig {
    SolverConfig {
        kind: if s.kind == 1 {
            SolverKind::Panoc
        } else {
            SolverKind::Pso
        },
        panoc: PanocConfig {
            starts: s.panoc_starts as usize,
            iterations: s.panoc_iterations as usize,
            rounds: s.panoc_rounds as usize,
            weight: s.panoc_weight,
            weight_growth: s.panoc_weight_growth,
            tolerance: s.panoc_tolerance,
            lbfgs_memory: s.panoc_lbfgs_memory as usize,
            margin_m: s.panoc_margin_m,
            proximal: s.panoc_proximal,
            rescue: s.panoc_rescue != 0,
        },
        pso: PsoConfig {
            particles: s.particles as usize,
            iterations: s.iterations as usize,
            inertia: s.inertia,
            cognitive: s.cognitive,
            social: s.social,
        },
        sampling: Sampling {
            path_samples: s.path_samples as usize,
            conflict_samples: s.conflict_samples as usize,
            window_samples: s.window_samples as usize,
            due_weight: s.due_weight,
            relaxed_weight: s.relaxed_weight,
        },
    }
}

/// The process's whole life: ports, ready, setup, updates until stop.
pub fn run(args: &Args) -> anyhow::Result<Leave> {
    let signal = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, std::sync::Arc::clone(&signal))
            .context("installing the signal handler")?;
    }
    follow_parent(args.parent_pid)?;
    let n = args.agents;
    if n == 0 || n > MAX_AGENTS || args.agent as usize >= n {
        bail!("agent {} of a fleet of {n}: out of range", args.agent);
    }
    let me = AgentId(args.agent);
    let cfg = ipc::config(&args.prefix, &args.root)?;
    let node = ipc::node(&cfg, &format!("agent-{}", me.0))?;
    let ports = Ports::open(&node, me, n).with_context(|| format!("agent {me}: opening ports"))?;
    let wake = ipc::listener(&ipc::event(
        &node,
        Endpoint::WakeAgent(me),
        n,
        Access::Open,
    )?)?;
    let ws = ipc::waitset()?;
    let _guard = ws
        .attach_notification(&wake)
        .map_err(|e| anyhow::anyhow!("attaching the wake-up listener: {e:?}"))?;
    let mut io = Io {
        me,
        n,
        ports,
        wake: &wake,
        ws: &ws,
        signal,
        parent_pid: args.parent_pid,
        mail: Mailbox::new(n),
        n_resources: 0,
        cycle: 0,
        ready_ns: 0,
    };
    io.send(AgentMsg::new(AgentMsgKind::Ready, me, 0))?;
    ipc::notify(&io.ports.to_orchestrator)?;
    let setup = loop {
        if let Some(s) = io.mail.setup.take() {
            break s;
        }
        if let Err(Interrupt::Leave(l)) = io.pump(POLL, false) {
            return Ok(l);
        }
    };
    let spec = setup.specs.as_slice()[me.index()];
    let resources = setup.resources.as_slice();
    io.n_resources = resources.len();
    let core = AgentCore::new(
        spec,
        setup.params,
        resources,
        setup.obstacles.as_slice(),
        solver_config(&setup.solver),
        setup.run_seed,
    );
    let mut a = Agent {
        io,
        core,
        last_cycle: None,
        obstacle_for: vec![false; n],
        d_safe_m: setup.params.d_safe_m,
        t_c_s: setup.params.t_c_s,
        wall_budget_ms: (setup.wall_budget_ms > 0.0).then_some(setup.wall_budget_ms),
    };
    drop(setup);
    a.io.send(AgentMsg::new(AgentMsgKind::Configured, me, 0))?;
    ipc::notify(&a.io.ports.to_orchestrator)?;
    a.run()
}

struct Ports {
    cmd: Subscriber<FleetCommand>,
    setup: Subscriber<Setup>,
    directives: Subscriber<DirectiveBatch>,
    /// The plan services of the other agents (None: this agent's own).
    plans: Vec<Option<Subscriber<AgentMsg>>>,
    plan: Publisher<AgentMsg>,
    to_orchestrator: Notifier,
    to_supervisor: Notifier,
    to_agents: Vec<Option<Notifier>>,
}

impl Ports {
    fn open(
        node: &iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
        me: AgentId,
        n: usize,
    ) -> anyhow::Result<Self> {
        let o = Access::Open;
        let id = AGENT_EVENT_BASE + me.index();
        let mut plans = Vec::with_capacity(n);
        let mut to_agents = Vec::with_capacity(n);
        let mut plan = None;
        for j in 0..n {
            let a = AgentId(j as u16);
            let svc = ipc::plan(node, a, n, o)?;
            let ev = ipc::event(node, Endpoint::WakeAgent(a), n, o)?;
            if a == me {
                plan = Some(ipc::publisher(&svc)?);
                plans.push(None);
                to_agents.push(None);
            } else {
                plans.push(Some(ipc::subscriber(&svc)?));
                to_agents.push(Some(ipc::notifier(&ev, id)?));
            }
        }
        Ok(Self {
            cmd: ipc::subscriber(&ipc::command(node, n, o)?)?,
            setup: ipc::subscriber(&ipc::setup(node, n, o)?)?,
            directives: ipc::subscriber(&ipc::directives(node, n, o)?)?,
            plans,
            plan: plan.context("own plan service")?,
            to_orchestrator: ipc::notifier(
                &ipc::event(node, Endpoint::WakeOrchestrator, n, o)?,
                id,
            )?,
            to_supervisor: ipc::notifier(&ipc::event(node, Endpoint::WakeSupervisor, n, o)?, id)?,
            to_agents,
        })
    }
}

/// My directive of an update, and who waits for my presumed trajectory.
struct MyDirective {
    cycle: u64,
    directive: Directive,
    dependents: Vec<AgentId>,
    /// The agents the supervisor knows to be dead, where they stopped.
    lost: Vec<LostAgent>,
    latency_ns: u64,
}

/// A neighbour's presumed trajectory of an update, as received.
#[derive(Clone, Copy)]
struct Presumed {
    cycle: u64,
    trajectory: Option<Trajectory>,
    latency_ns: u64,
}

/// Everything received and not yet used.
struct Mailbox {
    tick: Option<FleetCommand>,
    tick_latency_ns: u64,
    stop: bool,
    lost: Vec<bool>,
    setup: Option<Box<Setup>>,
    directive: Option<MyDirective>,
    presumed: Vec<Option<Presumed>>,
    /// This agent was in the release list of a tick it never ran (a stall).
    released: bool,
    invalid: u64,
    /// Agents whose plan service to drain (notified since the last drain).
    notified: Vec<usize>,
    /// Stale-message filters: ticks, directive batches, each agent's plan service.
    tick_gate: CycleGate,
    batch_gate: CycleGate,
    plan_gates: Vec<CycleGate>,
}

impl Mailbox {
    fn new(n: usize) -> Self {
        Self {
            tick: None,
            tick_latency_ns: 0,
            stop: false,
            lost: vec![false; n],
            setup: None,
            directive: None,
            presumed: vec![None; n],
            released: false,
            invalid: 0,
            notified: Vec::new(),
            tick_gate: CycleGate::default(),
            batch_gate: CycleGate::default(),
            plan_gates: vec![CycleGate::default(); n],
        }
    }
}

/// The process's ports and what it received.
struct Io<'w> {
    me: AgentId,
    n: usize,
    ports: Ports,
    wake: &'w Listener,
    ws: &'w iceoryx2::prelude::WaitSet<iceoryx2::prelude::ipc::Service>,
    signal: std::sync::Arc<std::sync::atomic::AtomicBool>,
    parent_pid: u32,
    mail: Mailbox,
    n_resources: usize,
    /// The update in progress (or the last one).
    cycle: u64,
    /// When the process last became ready to receive (the start of its wait).
    ready_ns: u64,
}

struct Agent<'w> {
    io: Io<'w>,
    core: AgentCore,
    /// The last update this agent ran.
    last_cycle: Option<u64>,
    /// Dead agents already added as obstacles.
    obstacle_for: Vec<bool>,
    d_safe_m: f64,
    t_c_s: f64,
    wall_budget_ms: Option<f64>,
}

/// How a wait ended early.
enum Interrupt {
    Leave(Leave),
    /// A newer tick arrived (realtime: this update is over).
    Superseded,
}

/// A wall-clock budget: the later of a `Instant` (the solver's own wall budget)
/// and a monotonic deadline (the realtime step deadline), whichever comes first.
struct StepBudget {
    wall: Option<Instant>,
    deadline_ns: Option<u64>,
}

impl Budget for StepBudget {
    fn exhausted(&mut self) -> bool {
        self.wall.is_some_and(|w| Instant::now() >= w)
            || self.deadline_ns.is_some_and(|d| monotonic_ns() >= d)
    }
}

impl Agent<'_> {
    fn run(&mut self) -> anyhow::Result<Leave> {
        loop {
            let tick = loop {
                if self.io.mail.stop {
                    return Ok(Leave::Stop);
                }
                if let Some(t) = self.io.mail.tick.take() {
                    break t;
                }
                if let Err(Interrupt::Leave(l)) = self.io.pump(POLL, false) {
                    return Ok(l);
                }
            };
            match self.update(&tick) {
                Ok(()) | Err(Interrupt::Superseded) => {}
                Err(Interrupt::Leave(l)) => return Ok(l),
            }
        }
    }

    /// One update. Ends early (`Superseded`) only on the realtime clock, after
    /// having followed the previous final trajectory and reported the miss.
    fn update(&mut self, tick: &FleetCommand) -> Result<(), Interrupt> {
        let cycle = tick.cycle;
        self.io.cycle = cycle;
        let tick_latency_ns = self.io.mail.tick_latency_ns;
        let realtime = tick.step1_deadline_ns != 0;
        let waits: Vec<f64> = tick.waits().to_vec();
        let me = self.io.me;
        let t_next = tick.tau_s + self.t_c_s;
        // Back from a stall that skipped updates: it stood still meanwhile (an
        // agent without a plan for a period stops), which is what the
        // orchestrator recorded; its position is unchanged.
        self.last_cycle = Some(cycle);
        let released = std::mem::take(&mut self.io.mail.released);
        if (released || tick.release.iter().any(|&a| a == me))
            && !self.core.active
            && !self.core.arrived
        {
            self.core.activate(&waits);
        }
        let state = self.core.state(cycle);
        let mut m = AgentMsg::new(AgentMsgKind::State, me, cycle);
        m.state = state;
        self.io.send_or_leave(m)?;
        self.io.notify_supervisor();

        let mut report = FinalReport {
            tick_latency_ns,
            resource_before: state.resource,
            resource: state.resource,
            ..Default::default()
        };
        // The directive batch.
        let got = self.io.wait_for(
            |m| m.directive.as_ref().is_some_and(|d| d.cycle == cycle),
            realtime.then_some(tick.step1_deadline_ns),
        );
        let d = match got {
            Ok(true) => self.io.mail.directive.take(),
            Ok(false) => None,
            Err(Interrupt::Superseded) => {
                self.stop_here(cycle, t_next, report, true, &[], state.resource)?;
                return Err(Interrupt::Superseded);
            }
            Err(e) => return Err(e),
        };
        let Some(d) = d else {
            return self.stop_here(cycle, t_next, report, true, &[], state.resource);
        };
        report.directive_latency_ns = d.latency_ns;
        for l in &d.lost {
            let j = l.agent.index();
            if j != me.index() && !self.obstacle_for[j] {
                self.obstacle_for[j] = true;
                self.io.mail.lost[j] = true;
                // A disc of d_safe / 2: OPT1 keeps d_safe / 2 + xi off its edge.
                self.core.add_obstacle(Obstacle {
                    center: l.position,
                    radius_m: self.d_safe_m / 2.0,
                });
            }
        }
        let dir = d.directive;
        report.sch = dir.sch;
        report.conflicts = dir.conflicts.len() as u32;
        if !(self.core.active && dir.active != 0) {
            if !d.dependents.is_empty() {
                self.io.send_presumed(cycle, None, &d.dependents)?;
            }
            return self.send_final(cycle, None, report);
        }

        // Step 1.
        let resource_before = self.core.resource;
        let mut budget = self
            .budget(realtime.then(|| step_budget_deadline(tick.stamp_ns, tick.step1_deadline_ns)));
        let t = Instant::now();
        self.core.step1(&dir, &waits, budget.as_mut());
        report.step1_us = t.elapsed().as_micros() as u64;
        if realtime && monotonic_ns() > tick.step1_deadline_ns {
            return self.stop_here(cycle, t_next, report, true, &d.dependents, resource_before);
        }
        let presumed = self.core.presumed().copied();
        self.io.send_presumed(cycle, presumed, &d.dependents)?;
        // A presumed trajectory published after the step-1 deadline may not have
        // been seen by the neighbours, who then took this agent to stop: it does.
        if realtime && monotonic_ns() > tick.step1_deadline_ns {
            return self.stop_here(cycle, t_next, report, false, &[], resource_before);
        }

        // The presumed trajectories of the higher-priority neighbours.
        let hp: Vec<AgentId> = dir.hp.iter().map(|h| h.agent).collect();
        let have_all = |m: &Mailbox| {
            hp.iter().all(|h| {
                m.lost.get(h.index()).copied().unwrap_or(true)
                    || m.presumed
                        .get(h.index())
                        .copied()
                        .flatten()
                        .is_some_and(|p| p.cycle == cycle)
            })
        };
        match self
            .io
            .wait_for(have_all, realtime.then_some(tick.step1_deadline_ns))
        {
            Ok(true) => {}
            Ok(false) => {
                // Past the step-1 deadline: whatever was published by then is
                // in the queues now; a neighbour still missing stops.
                self.io.drain_plans();
            }
            Err(Interrupt::Superseded) => {
                self.stop_here(cycle, t_next, report, false, &[], resource_before)?;
                return Err(Interrupt::Superseded);
            }
            Err(e) => return Err(e),
        }
        let mut neighbours = Vec::with_capacity(hp.len());
        for h in &hp {
            match self.io.mail.presumed.get(h.index()).copied().flatten() {
                Some(p) if p.cycle == cycle => {
                    report.presumed_latency_ns = report.presumed_latency_ns.max(p.latency_ns);
                    if let Some(tr) = p.trajectory {
                        neighbours.push((*h, tr));
                    }
                }
                // Realtime, late neighbour: it stops where it is, one of the
                // bodies every plan keeps d_safe from.
                _ => {}
            }
        }

        // Step 2.
        if realtime && monotonic_ns() >= tick.step2_deadline_ns {
            return self.stop_here(cycle, t_next, report, false, &[], resource_before);
        }
        let mut budget = self.budget(
            realtime.then(|| step_budget_deadline(tick.step1_deadline_ns, tick.step2_deadline_ns)),
        );
        let t = Instant::now();
        let r2 = self.core.step2(&dir, &waits, &neighbours, budget.as_mut());
        report.step2_us = t.elapsed().as_micros() as u64;
        // A step 2 that overran its deadline is taken back: the agent stops, as
        // when step 2 could not start in time.
        if realtime && monotonic_ns() > tick.step2_deadline_ns {
            return self.stop_here(cycle, t_next, report, false, &[], resource_before);
        }
        let arrival = self.core.advance(t_next);
        report.has_report = 1;
        report.resource = self.core.resource;
        report.neighbours = r2.neighbours as u32;
        report.violation = r2.violation;
        report.stopped = r2.stopped.is_some() as u8;
        report.has_arrival = arrival.is_some() as u8;
        report.arrival_s = arrival.unwrap_or(0.0);
        self.send_final(cycle, Some(r2.plan.trajectory), report)
    }

    /// A missed step: the agent stops where it is for this update, keeps
    /// heading to `resource` (the choice of this update is void), and says so.
    #[allow(clippy::too_many_arguments)]
    fn stop_here(
        &mut self,
        cycle: u64,
        t_next: f64,
        mut report: FinalReport,
        step1: bool,
        dependents: &[AgentId],
        resource: shared_types::ResourceId,
    ) -> Result<(), Interrupt> {
        let tau = t_next - self.t_c_s;
        let navigating = self.core.active;
        if !navigating {
            if step1 && !dependents.is_empty() {
                self.io.send_presumed(cycle, None, dependents)?;
            }
            return self.send_final(cycle, None, report);
        }
        let stop = self.core.stop(tau, resource);
        if step1 && !dependents.is_empty() {
            // What it will really do is what its neighbours must avoid.
            self.io.send_presumed(cycle, Some(stop), dependents)?;
        }
        self.core.advance(t_next);
        report.has_report = 1;
        report.missed_step1 = step1 as u8;
        report.missed_step2 = (!step1) as u8;
        report.stopped = 1;
        report.resource = self.core.resource;
        self.send_final(cycle, Some(stop), report)
    }

    /// The final message: the trajectory followed from this update and the
    /// report (`None`: the agent was not navigating), with the next state.
    fn send_final(
        &mut self,
        cycle: u64,
        trajectory: Option<Trajectory>,
        mut report: FinalReport,
    ) -> Result<(), Interrupt> {
        report.invalid_messages = self.io.mail.invalid;
        let mut m = AgentMsg::new(AgentMsgKind::Final, self.io.me, cycle);
        if let Some(t) = trajectory {
            m.has_trajectory = 1;
            m.trajectory = t;
        } else {
            report.has_report = 0;
        }
        m.state = self.core.state(cycle + 1);
        m.report = report;
        self.io.send_or_leave(m)?;
        self.io.notify_orchestrator();
        Ok(())
    }

    /// The budget of one step: the solver's wall budget (as in-process) and, on
    /// the realtime clock, the step's deadline.
    fn budget(&self, deadline_ns: Option<u64>) -> Box<dyn Budget> {
        if self.wall_budget_ms.is_none() && deadline_ns.is_none() {
            return Box::new(Unlimited);
        }
        Box::new(StepBudget {
            wall: self
                .wall_budget_ms
                .map(|ms| Instant::now() + Duration::from_secs_f64(ms / 1000.0)),
            deadline_ns,
        })
    }
}

impl Io<'_> {
    fn send(&self, mut m: AgentMsg) -> anyhow::Result<()> {
        m.stamp_ns = monotonic_ns();
        ipc::send(&self.ports.plan, m)?;
        Ok(())
    }

    /// Sending fails only when the shared memory is gone: the run is over.
    fn send_or_leave(&mut self, m: AgentMsg) -> Result<(), Interrupt> {
        self.send(m).map_err(|e| {
            eprintln!("agent {}: {e:#}", self.me);
            Interrupt::Leave(Leave::Orphaned)
        })
    }

    fn notify_supervisor(&self) {
        // A lost wake-up costs at most one poll period.
        let _ = ipc::notify(&self.ports.to_supervisor);
    }

    fn notify_orchestrator(&self) {
        let _ = ipc::notify(&self.ports.to_orchestrator);
    }

    fn send_presumed(
        &mut self,
        cycle: u64,
        trajectory: Option<Trajectory>,
        dependents: &[AgentId],
    ) -> Result<(), Interrupt> {
        let mut m = AgentMsg::new(AgentMsgKind::Presumed, self.me, cycle);
        if let Some(t) = trajectory {
            m.has_trajectory = 1;
            m.trajectory = t;
        }
        self.send_or_leave(m)?;
        for j in dependents {
            if let Some(Some(nt)) = self.ports.to_agents.get(j.index()) {
                let _ = ipc::notify(nt);
            }
        }
        Ok(())
    }

    /// Takes in whatever every plan service holds now.
    fn drain_plans(&mut self) {
        for j in 0..self.n {
            self.receive_plan(j);
        }
    }

    /// Waits until `done(mailbox)` or, with a deadline, until the deadline
    /// (`Ok(false)`).
    fn wait_for(
        &mut self,
        done: impl Fn(&Mailbox) -> bool,
        deadline_ns: Option<u64>,
    ) -> Result<bool, Interrupt> {
        loop {
            if done(&self.mail) {
                return Ok(true);
            }
            let timeout = match deadline_ns {
                Some(d) => {
                    let now = monotonic_ns();
                    if now >= d {
                        return Ok(false);
                    }
                    Duration::from_nanos(d - now).min(POLL)
                }
                None => POLL,
            };
            self.pump(timeout, true)?;
        }
    }

    /// Sleeps until a wake-up event or `timeout`, then takes in every message
    /// that arrived. With `in_update`, a newer tick interrupts the update.
    fn pump(&mut self, timeout: Duration, in_update: bool) -> Result<(), Interrupt> {
        self.ready_ns = monotonic_ns();
        let mut woken = false;
        let res = self.ws.wait_and_process_once_with_timeout(
            |_| {
                woken = true;
                iceoryx2::prelude::CallbackProgression::Continue
            },
            timeout,
        );
        if res.is_err() {
            // The WaitSet itself failed: do not spin on it.
            std::thread::sleep(timeout.min(Duration::from_millis(10)));
        }
        if self.signal.load(std::sync::atomic::Ordering::Relaxed) {
            return Err(Interrupt::Leave(Leave::Signal));
        }
        if !parent_alive(self.parent_pid) {
            return Err(Interrupt::Leave(Leave::Orphaned));
        }
        let mut ids = std::mem::take(&mut self.mail.notified);
        ids.clear();
        let _ = self.wake.try_wait(|a| {
            let id = a.id.as_value();
            if id >= AGENT_EVENT_BASE {
                ids.push(id - AGENT_EVENT_BASE);
            }
        });
        self.receive_commands();
        self.receive_setup();
        self.receive_directives();
        if woken {
            for &j in &ids {
                self.receive_plan(j);
            }
        } else {
            // A timeout: drain every plan service, in case a wake-up was lost.
            self.drain_plans();
        }
        self.mail.notified = ids;
        if self.mail.stop {
            return Err(Interrupt::Leave(Leave::Stop));
        }
        if in_update && self.mail.tick.is_some_and(|t| t.cycle > self.cycle) {
            return Err(Interrupt::Superseded);
        }
        Ok(())
    }

    fn receive_commands(&mut self) {
        loop {
            let c = match self.ports.cmd.receive() {
                Ok(Some(s)) => *s.payload(),
                Ok(None) | Err(_) => return,
            };
            if c.validate(self.n).is_err() {
                self.mail.invalid += 1;
                continue;
            }
            if c.command() == Ok(CommandKind::Tick)
                && self.mail.tick_gate.admit_newer(c.cycle).is_err()
            {
                // A replayed or stale tick: never run an update twice.
                self.mail.invalid += 1;
                continue;
            }
            for a in &c.lost {
                self.mail.lost[a.index()] = true;
            }
            match c.command() {
                Ok(CommandKind::Tick) => {
                    // A newer tick replaces one not yet run (a stall): keep its
                    // release.
                    if let Some(old) = self.mail.tick {
                        self.mail.released |= old.release.iter().any(|&a| a == self.me);
                    }
                    self.mail.tick = Some(c);
                    self.mail.tick_latency_ns = latency(monotonic_ns(), c.stamp_ns, self.ready_ns);
                }
                Ok(CommandKind::Stop) => self.mail.stop = true,
                Ok(CommandKind::Lost) | Err(_) => {}
            }
        }
    }

    fn receive_setup(&mut self) {
        while let Ok(Some(s)) = self.ports.setup.receive() {
            let setup = s.payload();
            if setup.validate(self.n).is_err() {
                self.mail.invalid += 1;
                continue;
            }
            self.mail.setup = Some(Box::new(*setup));
        }
    }

    fn receive_directives(&mut self) {
        while let Ok(Some(s)) = self.ports.directives.receive() {
            let now = monotonic_ns();
            let b = s.payload();
            if b.validate(self.n, self.n_resources.max(1)).is_err()
                || self.mail.batch_gate.admit(b.cycle).is_err()
            {
                self.mail.invalid += 1;
                continue;
            }
            if b.batch() != Ok(BatchKind::Directives) {
                continue;
            }
            let me = self.me;
            let ds = b.directives.as_slice();
            let Some(mine) = ds.get(me.index()) else {
                self.mail.invalid += 1;
                continue;
            };
            let dependents = ds
                .iter()
                .filter(|d| d.hp.iter().any(|h| h.agent == me))
                .map(|d| d.agent)
                .collect();
            self.mail.directive = Some(MyDirective {
                cycle: b.cycle,
                directive: *mine,
                dependents,
                lost: b.lost.as_slice().to_vec(),
                latency_ns: latency(now, b.stamp_ns, self.ready_ns),
            });
        }
    }

    fn receive_plan(&mut self, j: usize) {
        let Some(Some(sub)) = self.ports.plans.get(j) else {
            return;
        };
        let sender = AgentId(j as u16);
        while let Ok(Some(s)) = sub.receive() {
            let now = monotonic_ns();
            let m = s.payload();
            if m.validate(sender, self.n, self.n_resources.max(1)).is_err()
                || self.mail.plan_gates[j].admit(m.cycle).is_err()
            {
                self.mail.invalid += 1;
                continue;
            }
            if m.msg() == Ok(AgentMsgKind::Presumed) {
                self.mail.presumed[j] = Some(Presumed {
                    cycle: m.cycle,
                    trajectory: (m.has_trajectory != 0).then_some(m.trajectory),
                    latency_ns: latency(now, m.stamp_ns, self.ready_ns),
                });
            }
        }
    }
}

/// The end of a step's anytime budget: a margin before its deadline.
fn step_budget_deadline(window_start_ns: u64, deadline_ns: u64) -> u64 {
    let window = deadline_ns.saturating_sub(window_start_ns);
    deadline_ns.saturating_sub((window as f64 * BUDGET_MARGIN_FRAC) as u64)
}

/// Publish-to-receive latency of a message, counted from when the receiver was
/// ready: a message that arrives while its receiver computes waits for the
/// computation, which is not communication.
pub fn latency(rx_ns: u64, stamp_ns: u64, ready_ns: u64) -> u64 {
    rx_ns.saturating_sub(stamp_ns.max(ready_ns)).max(1)
}
