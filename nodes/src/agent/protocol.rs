//! The agent protocol: what one agent does with the messages it receives, over
//! any [`Receive`] and [`Publish`] (iceoryx2 in the process, a script in the
//! tests below).
//!
//! Realtime clock: the tick carries monotonic deadlines for step 1 and step 2;
//! planning runs with an anytime budget ending a margin before each; a step that
//! still ends (or would start) past its deadline is a miss, and the agent stops
//! where it is for the update (its resource back to what it was, through
//! `AgentCore::checkpoint` / `stop`). A higher-priority neighbour whose
//! presumed trajectory has not come by the step-1 deadline stops too: it is one
//! of the bodies every plan keeps `d_safe` from.
//!
//! The tick says where this agent is (the orchestrator's record: it plays the
//! vehicles), and every update starts from there: a final trajectory published
//! after its period was not executed, and the agent takes it back.
//!
//! Faults: an agent that was stalled (stopped, swapped out) past whole updates
//! takes the newest tick; it stood still meanwhile (an agent without a plan
//! stops), which is what the orchestrator recorded, so it rejoins at the right
//! update and place. Agents the supervisor lists as dead
//! become fixed obstacles at their last known position. Every message is
//! validated, and a message of an older update than one already received from
//! its sender (a stale or replayed one) is dropped and counted like an invalid
//! one (`wire::node::Gatekeeper`).

use std::time::Duration;

use anyhow::Context;

use agent::budget::Budget;
use agent::AgentCore;
use shared_types::{AgentId, Directive, Obstacle, Trajectory};
use wire::ipc::IpcError;
use wire::msg::{
    AgentMsg, AgentMsgKind, BatchKind, CommandKind, DirectiveBatch, FinalReport, FleetCommand,
    LostAgent, Setup,
};
use wire::node::{Deliver, Intake};
use wire::process::Leave;

use crate::budget::step_budget;
use crate::receive::{next, Receive, POLL};
use crate::settings::solver_config;

/// Realtime: the anytime budget of a step ends this share of its window before
/// the step's deadline (what is left covers the last solver iteration and the
/// safety gate).
pub const BUDGET_MARGIN_FRAC: f64 = 0.1;

/// Who a publication wakes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake<'a> {
    Orchestrator,
    Agents(&'a [AgentId]),
}

/// The agent protocol's send side: its plan service. Scripted senders need
/// only `publish`: everything is delivered, nobody subscribes late.
pub trait Publish {
    /// Publishes on this agent's plan service (stamped now), then wakes `wake`.
    fn publish(&mut self, m: AgentMsg, wake: Wake<'_>) -> Result<(), IpcError>;
    /// Makes agent `peer` wakeable now, so that waking it later opens nothing.
    fn reach(&mut self, _peer: AgentId) -> Result<(), IpcError> {
        Ok(())
    }
    /// Wakes `peer` to connect this agent (`answer = false`: a poke, this
    /// agent subscribed late to its plans), or to say that it did
    /// (`answer = true`: drain my plans).
    fn poke(&mut self, _peer: AgentId, _answer: bool) -> Result<(), IpcError> {
        Ok(())
    }
    /// Connects the subscribers that came since the last send and hands them
    /// the plan service's history.
    fn refresh(&mut self) -> Result<(), IpcError> {
        Ok(())
    }
    /// Tells the orchestrator that this agent's ports are up (it then hands
    /// over the setup).
    fn announce(&mut self) -> Result<(), IpcError> {
        Ok(())
    }
}

/// The agents whose plans this one subscribes to before it needs them: those
/// within `r_com + 2 v_max T_c + d_safe` of it now (`peers_radius_m`). A
/// neighbour of the next update (within `r_com` then) is within it now, as
/// neither moves more than `v_max T_c` in a period; one that appears otherwise
/// (a resource's output, a release) is subscribed to at the directive and
/// poked for its history.
pub fn near<'a>(
    me: AgentId,
    at: shared_types::Vec2,
    positions: impl Iterator<Item = (AgentId, shared_types::Vec2)> + 'a,
    radius_m: f64,
) -> impl Iterator<Item = AgentId> + 'a {
    positions
        .filter(move |&(j, p)| j != me && p.dist(at) <= radius_m)
        .map(|(j, _)| j)
}

/// The radius of [`near`] for the run's parameters.
pub fn peers_radius_m(p: &shared_types::PlanningParams) -> f64 {
    p.r_com_m + 2.0 * p.v_max_mps * p.t_c_s + p.d_safe_m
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

/// Everything received and not yet used. The receive side hands it the
/// messages its gatekeepers admitted.
pub struct Mailbox {
    me: AgentId,
    /// The sizes received messages are checked against (resources: from the
    /// setup), and the drops so far (reported in every final).
    pub intake: Intake,
    /// The newest tick not yet run (44 KiB: copied once, out of shared memory).
    tick: Option<Box<FleetCommand>>,
    tick_latency_ns: u64,
    stop: bool,
    lost: Vec<bool>,
    setup: Option<Box<Setup>>,
    directive: Option<MyDirective>,
    presumed: Vec<Option<Presumed>>,
    /// Agents that poked this one since the last pump.
    pokes: Vec<AgentId>,
}

impl Mailbox {
    pub fn new(me: AgentId, n: usize) -> Self {
        Self {
            me,
            intake: Intake::new(n),
            tick: None,
            tick_latency_ns: 0,
            stop: false,
            lost: vec![false; n],
            setup: None,
            directive: None,
            presumed: vec![None; n],
            pokes: Vec::new(),
        }
    }

    /// Whether every agent of `hp` sent its presumed trajectory of `cycle` (or is lost).
    fn has_presumed_of(&self, hp: &[AgentId], cycle: u64) -> bool {
        hp.iter().all(|h| {
            self.lost.get(h.index()).copied().unwrap_or(true)
                || self
                    .presumed
                    .get(h.index())
                    .copied()
                    .flatten()
                    .is_some_and(|p| p.cycle == cycle)
        })
    }
}

impl Deliver for Mailbox {
    fn intake(&mut self) -> &mut Intake {
        &mut self.intake
    }

    fn command(&mut self, c: &FleetCommand, latency_ns: u64) {
        for (i, _) in c.lost_agents() {
            if let Some(l) = self.lost.get_mut(i) {
                *l = true;
            }
        }
        match c.command() {
            Ok(CommandKind::Tick) => {
                // A newer tick replaces one not yet run (a stall): it says
                // where this agent is now.
                self.tick = Some(Box::new(*c));
                self.tick_latency_ns = latency_ns;
            }
            Ok(CommandKind::Stop) => self.stop = true,
            Ok(CommandKind::Lost) | Err(_) => {}
        }
    }

    fn setup(&mut self, s: &Setup) {
        self.setup = Some(Box::new(*s));
    }

    fn batch(&mut self, b: &DirectiveBatch, latency_ns: u64) {
        if b.batch() != Ok(BatchKind::Directives) {
            return;
        }
        let me = self.me;
        let ds = b.directives.as_slice();
        let Some(mine) = ds.get(me.index()) else {
            self.intake.invalid += 1;
            return;
        };
        let dependents = ds
            .iter()
            .filter(|d| d.hp.iter().any(|h| h.agent == me))
            .map(|d| d.agent)
            .collect();
        self.directive = Some(MyDirective {
            cycle: b.cycle,
            directive: *mine,
            dependents,
            lost: b.lost.as_slice().to_vec(),
            latency_ns,
        });
    }

    fn poked(&mut self, j: usize) {
        if j < self.lost.len() {
            self.pokes.push(AgentId(j as u16));
        }
    }

    fn plan(&mut self, j: usize, m: &AgentMsg, latency_ns: u64) {
        if m.msg() == Ok(AgentMsgKind::Presumed) {
            if let Some(p) = self.presumed.get_mut(j) {
                *p = Some(Presumed {
                    cycle: m.cycle,
                    trajectory: (m.has_trajectory != 0).then_some(m.trajectory),
                    latency_ns,
                });
            }
        }
    }
}

/// How a wait ended early.
enum Interrupt {
    Leave(Leave),
    /// A newer tick arrived (realtime: this update is over).
    Superseded,
}

impl From<Leave> for Interrupt {
    fn from(l: Leave) -> Self {
        Interrupt::Leave(l)
    }
}

/// The agent's life over `rx` and `tx`: ports up, setup, updates until stop.
pub fn run<R: Receive, P: Publish>(
    mut rx: R,
    mut tx: P,
    me: AgentId,
    n: usize,
) -> anyhow::Result<Leave> {
    let mut mail = Mailbox::new(me, n);
    tx.announce().context("announcing the ports")?;
    let setup = match next(&mut rx, &mut mail, |m| m.stop, |m| m.setup.take()) {
        Ok(s) => s,
        Err(l) => return Ok(l),
    };
    let spec = setup.specs.as_slice()[me.index()];
    let resources = setup.resources.as_slice();
    mail.intake.size.resources = resources.len().max(1);
    rx.configured();
    let core = AgentCore::new(
        spec,
        setup.params,
        resources,
        setup.obstacles.as_slice(),
        solver_config(&setup.solver),
        setup.run_seed,
    );
    let mut a = AgentNode {
        rx,
        tx,
        mail,
        core,
        obstacle_for: vec![false; n],
        d_safe_m: setup.params.d_safe_m,
        t_c_s: setup.params.t_c_s,
        wall_budget_ms: (setup.wall_budget_ms > 0.0).then_some(setup.wall_budget_ms),
        cycle: 0,
        radius_m: peers_radius_m(&setup.params),
        opened_in: vec![BEFORE_THE_RUN; n],
    };
    let starts = setup.specs.as_slice().iter().map(|s| (s.agent, s.start));
    if a.meet(spec.start, starts, BEFORE_THE_RUN).is_err() {
        anyhow::bail!("subscribing to the peers near the start");
    }
    drop(setup);
    a.tx.publish(
        AgentMsg::new(AgentMsgKind::Configured, me, 0),
        Wake::Orchestrator,
    )
    .context("announcing configured")?;
    Ok(a.run())
}

struct AgentNode<R: Receive, P: Publish> {
    rx: R,
    tx: P,
    mail: Mailbox,
    core: AgentCore,
    /// Dead agents already added as obstacles.
    obstacle_for: Vec<bool>,
    d_safe_m: f64,
    t_c_s: f64,
    wall_budget_ms: Option<f64>,
    /// The update in progress (or the last one).
    cycle: u64,
    /// Of [`near`].
    radius_m: f64,
    /// The update in which this agent subscribed to each peer's plans
    /// ([`BEFORE_THE_RUN`]: at the setup, or never).
    opened_in: Vec<u64>,
}

/// `AgentNode::opened_in` of a peer subscribed to at the setup (or not at all).
const BEFORE_THE_RUN: u64 = u64::MAX;

/// What an update keeps of its tick: when it was sent, its deadlines (0 in
/// lockstep) and `tau_k`.
#[derive(Debug, Clone, Copy)]
struct TickTimes {
    stamp_ns: u64,
    step1_deadline_ns: u64,
    step2_deadline_ns: u64,
    tau_s: f64,
}

/// One update as it goes: its tick, what it will report, and where to go back
/// to on a miss.
struct Update {
    cycle: u64,
    tick: TickTimes,
    realtime: bool,
    waits: Vec<f64>,
    t_next: f64,
    report: FinalReport,
    back_to: agent::Checkpoint,
}

impl<R: Receive, P: Publish> AgentNode<R, P> {
    fn run(&mut self) -> Leave {
        loop {
            let tick = loop {
                if self.mail.stop {
                    return Leave::Stop;
                }
                if let Some(t) = self.mail.tick.take() {
                    break t;
                }
                if let Err(Interrupt::Leave(l)) = self.pump(POLL) {
                    return l;
                }
            };
            match self.update(&tick) {
                Ok(()) | Err(Interrupt::Superseded) => {}
                Err(Interrupt::Leave(l)) => return l,
            }
        }
    }

    fn now_ns(&self) -> u64 {
        (self.rx.clock())()
    }

    /// One wait for messages; then the send side connects whoever subscribed
    /// meanwhile and answers the pokes.
    fn pump(&mut self, timeout: Duration) -> Result<(), Interrupt> {
        self.rx.pump(timeout, &mut self.mail)?;
        self.tx.refresh().map_err(|e| self.gone(e))?;
        for j in std::mem::take(&mut self.mail.pokes) {
            self.tx.poke(j, true).map_err(|e| self.gone(e))?;
        }
        Ok(())
    }

    /// An error of the shared memory: the run is over.
    fn gone(&self, e: IpcError) -> Interrupt {
        eprintln!("agent {}: {e}", self.mail.me);
        Interrupt::Leave(Leave::Orphaned)
    }

    /// Subscribes to the plans of, and makes wakeable, every agent [`near`]
    /// `at`, in update `cycle`.
    fn meet(
        &mut self,
        at: shared_types::Vec2,
        positions: impl Iterator<Item = (AgentId, shared_types::Vec2)>,
        cycle: u64,
    ) -> Result<(), Interrupt> {
        for j in near(self.mail.me, at, positions, self.radius_m) {
            self.listen(j, cycle)?;
            if j.index() < self.opened_in.len() {
                self.tx.reach(j).map_err(|e| self.gone(e))?;
            }
        }
        Ok(())
    }

    /// Subscribes to `peer`'s plans if not yet, in update `cycle`.
    fn listen(&mut self, peer: AgentId, cycle: u64) -> Result<(), Interrupt> {
        if peer.index() >= self.opened_in.len() {
            return Ok(());
        }
        if self.rx.listen(peer).map_err(|e| self.gone(e))? {
            self.opened_in[peer.index()] = cycle;
        }
        Ok(())
    }

    /// One update. Ends early (`Superseded`) only on the realtime clock, after
    /// having stopped for it and reported the stop.
    fn update(&mut self, tick: &FleetCommand) -> Result<(), Interrupt> {
        let mut u = self.begin(tick)?;
        let Some(d) = self.await_directive(&mut u)? else {
            return self.stop_here(&u, true, &[]);
        };
        let dir = d.directive;
        if !(self.core.active && dir.active != 0) {
            if !d.dependents.is_empty() {
                self.send_presumed(u.cycle, None, &d.dependents)?;
            }
            return self.send_final(u.cycle, None, u.report);
        }
        // Step 1.
        let window = (u.tick.stamp_ns, u.tick.step1_deadline_ns);
        let mut budget = self.budget(u.realtime.then(|| budget_end(window.0, window.1)));
        u.report.step1_start_ns = self.now_ns();
        let r1 = self.core.step1(&dir, &u.waits, budget.as_mut());
        u.report.step1_us = self.now_ns().saturating_sub(u.report.step1_start_ns) / 1000;
        u.report.searched_step1 = (r1.solves > 0) as u8;
        if self.late(&u, u.tick.step1_deadline_ns) {
            return self.stop_here(&u, true, &d.dependents);
        }
        let presumed = self.core.presumed().copied();
        self.send_presumed(u.cycle, presumed, &d.dependents)?;
        // A presumed trajectory published after the step-1 deadline may not have
        // been seen by the neighbours, who then took this agent to stop: it does.
        if self.late(&u, u.tick.step1_deadline_ns) {
            return self.stop_here(&u, false, &[]);
        }
        let neighbours = self.await_neighbours(&mut u, &dir)?;
        // Step 2.
        if u.realtime && self.now_ns() >= u.tick.step2_deadline_ns {
            return self.stop_here(&u, false, &[]);
        }
        let window = (u.tick.step1_deadline_ns, u.tick.step2_deadline_ns);
        let mut budget = self.budget(u.realtime.then(|| budget_end(window.0, window.1)));
        u.report.step2_start_ns = self.now_ns();
        let r2 = self
            .core
            .step2(&dir, &u.waits, &neighbours, budget.as_mut());
        u.report.step2_us = self.now_ns().saturating_sub(u.report.step2_start_ns) / 1000;
        // A step 2 that overran its deadline is taken back: the agent stops, as
        // when step 2 could not start in time.
        if self.late(&u, u.tick.step2_deadline_ns) {
            return self.stop_here(&u, false, &[]);
        }
        let arrival = self.core.advance(u.t_next);
        let r = &mut u.report;
        r.has_report = 1;
        r.searched_step2 = r2.searched as u8;
        r.resource = self.core.resource;
        r.neighbours = r2.neighbours as u32;
        r.violation = r2.violation;
        r.stopped = r2.stopped.is_some() as u8;
        r.has_arrival = arrival.is_some() as u8;
        r.arrival_s = arrival.unwrap_or(0.0);
        self.send_final(u.cycle, Some(r2.plan.trajectory), u.report)
    }

    fn late(&self, u: &Update, deadline_ns: u64) -> bool {
        u.realtime && self.now_ns() > deadline_ns
    }

    /// The start of an update: this agent as the orchestrator recorded it
    /// (`AgentCore::adopt`: a release, also one missed while stalled; a final
    /// trajectory published too late to be executed is void).
    fn begin(&mut self, tick: &FleetCommand) -> Result<Update, Interrupt> {
        let cycle = tick.cycle;
        self.cycle = cycle;
        let me = self.mail.me;
        let waits: Vec<f64> = tick.waits().to_vec();
        // A new leg's spec comes with its release (a shift); then the state.
        if let Some(spec) = tick.specs.get(me.index()) {
            self.core.assign(*spec);
        }
        if let Some(s) = tick.states.get(me.index()) {
            self.core.adopt(s);
            let states = tick.states.as_slice().iter();
            self.meet(s.position, states.map(|s| (s.agent, s.position)), cycle)?;
        }
        let state = self.core.state(cycle);
        Ok(Update {
            cycle,
            tick: TickTimes {
                stamp_ns: tick.stamp_ns,
                step1_deadline_ns: tick.step1_deadline_ns,
                step2_deadline_ns: tick.step2_deadline_ns,
                tau_s: tick.tau_s,
            },
            realtime: tick.step1_deadline_ns != 0,
            waits,
            t_next: tick.tau_s + self.t_c_s,
            report: FinalReport {
                tick_latency_ns: self.mail.tick_latency_ns,
                resource_before: state.resource,
                resource: state.resource,
                ..Default::default()
            },
            back_to: self.core.checkpoint(),
        })
    }

    /// This update's directive (`None`: not by the step-1 deadline), with the
    /// dead agents it lists made obstacles.
    fn await_directive(&mut self, u: &mut Update) -> Result<Option<MyDirective>, Interrupt> {
        let cycle = u.cycle;
        let got = self.wait_for(
            |m| m.directive.as_ref().is_some_and(|d| d.cycle == cycle),
            u.realtime.then_some(u.tick.step1_deadline_ns),
        );
        let d = match got {
            Ok(true) => self.mail.directive.take(),
            Ok(false) => None,
            Err(Interrupt::Superseded) => {
                self.stop_here(u, true, &[])?;
                return Err(Interrupt::Superseded);
            }
            Err(e) => return Err(e),
        };
        let Some(d) = d else {
            return Ok(None);
        };
        // A neighbour subscribed to in this very update may have published
        // before: poked, it hands over its history.
        for h in d.directive.hp.iter() {
            self.listen(h.agent, cycle)?;
            if self.opened_in.get(h.agent.index()) == Some(&cycle) {
                self.tx.poke(h.agent, false).map_err(|e| self.gone(e))?;
            }
        }
        u.report.directive_latency_ns = d.latency_ns;
        u.report.sch = d.directive.sch;
        u.report.conflicts = d.directive.conflicts.len() as u32;
        for l in &d.lost {
            let j = l.agent.index();
            if j != self.mail.me.index() && !self.obstacle_for[j] {
                self.obstacle_for[j] = true;
                self.mail.lost[j] = true;
                // A disc of d_safe / 2: OPT1 keeps d_safe / 2 + xi off its edge.
                self.core.add_obstacle(Obstacle {
                    center: l.position,
                    radius_m: self.d_safe_m / 2.0,
                });
            }
        }
        Ok(Some(d))
    }

    /// The presumed trajectories of the higher-priority neighbours, in `hp`
    /// order; a neighbour late past the step-1 deadline (realtime) stops, one
    /// of the bodies every plan keeps `d_safe` from.
    fn await_neighbours(
        &mut self,
        u: &mut Update,
        dir: &Directive,
    ) -> Result<Vec<(AgentId, Trajectory)>, Interrupt> {
        let cycle = u.cycle;
        let hp: Vec<AgentId> = dir.hp.iter().map(|h| h.agent).collect();
        self.rx.awaiting(&hp);
        let waited = self.wait_for(
            |m| m.has_presumed_of(&hp, cycle),
            u.realtime.then_some(u.tick.step1_deadline_ns),
        );
        if let Ok(false) = waited {
            // Past the step-1 deadline: whatever was published by then is in
            // the queues now.
            self.rx.drain_plans(&mut self.mail);
        }
        self.rx.awaiting(&[]);
        match waited {
            Ok(_) => {}
            Err(Interrupt::Superseded) => {
                self.stop_here(u, false, &[])?;
                return Err(Interrupt::Superseded);
            }
            Err(e) => return Err(e),
        }
        let mut neighbours = Vec::with_capacity(hp.len());
        for h in &hp {
            if let Some(p) = self.mail.presumed.get(h.index()).copied().flatten() {
                if p.cycle == cycle {
                    u.report.presumed_latency_ns = u.report.presumed_latency_ns.max(p.latency_ns);
                    if let Some(tr) = p.trajectory {
                        neighbours.push((*h, tr));
                    }
                }
            }
        }
        Ok(neighbours)
    }

    /// A missed step: the agent stops where it is for this update, heading to
    /// the resource it headed to before (the choice of this update is void),
    /// and says so; a miss in step 1 also sends the stop as its presumed.
    fn stop_here(
        &mut self,
        u: &Update,
        step1: bool,
        dependents: &[AgentId],
    ) -> Result<(), Interrupt> {
        let mut report = u.report;
        if !self.core.active {
            if step1 && !dependents.is_empty() {
                self.send_presumed(u.cycle, None, dependents)?;
            }
            return self.send_final(u.cycle, None, report);
        }
        let stop = self.core.stop(u.tick.tau_s, u.back_to);
        if step1 && !dependents.is_empty() {
            // What it will really do is what its neighbours must avoid.
            self.send_presumed(u.cycle, Some(stop), dependents)?;
        }
        self.core.advance(u.t_next);
        report.has_report = 1;
        report.missed_step1 = step1 as u8;
        report.missed_step2 = (!step1) as u8;
        report.stopped = 1;
        report.resource = self.core.resource;
        self.send_final(u.cycle, Some(stop), report)
    }

    /// The final message: the trajectory followed from this update and the
    /// report (`None`: the agent was not navigating), with the next state.
    fn send_final(
        &mut self,
        cycle: u64,
        trajectory: Option<Trajectory>,
        mut report: FinalReport,
    ) -> Result<(), Interrupt> {
        report.invalid_messages = self.mail.intake.invalid;
        let mut m = AgentMsg::new(AgentMsgKind::Final, self.mail.me, cycle);
        if let Some(t) = trajectory {
            m.has_trajectory = 1;
            m.trajectory = t;
        } else {
            report.has_report = 0;
        }
        m.state = self.core.state(cycle + 1);
        m.report = report;
        self.send(m, Wake::Orchestrator)
    }

    fn send_presumed(
        &mut self,
        cycle: u64,
        trajectory: Option<Trajectory>,
        dependents: &[AgentId],
    ) -> Result<(), Interrupt> {
        let mut m = AgentMsg::new(AgentMsgKind::Presumed, self.mail.me, cycle);
        if let Some(t) = trajectory {
            m.has_trajectory = 1;
            m.trajectory = t;
        }
        self.send(m, Wake::Agents(dependents))
    }

    /// Sending fails only when the shared memory is gone: the run is over.
    fn send(&mut self, m: AgentMsg, wake: Wake<'_>) -> Result<(), Interrupt> {
        self.tx.publish(m, wake).map_err(|e| self.gone(e))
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
                    let now = self.now_ns();
                    if now >= d {
                        return Ok(false);
                    }
                    Duration::from_nanos(d - now).min(POLL)
                }
                None => POLL,
            };
            self.pump(timeout)?;
            if self.mail.stop {
                return Err(Interrupt::Leave(Leave::Stop));
            }
            if self
                .mail
                .tick
                .as_ref()
                .is_some_and(|t| t.cycle > self.cycle)
            {
                return Err(Interrupt::Superseded);
            }
        }
    }

    /// The budget of one step: the solver's wall budget (as in-process) and, on
    /// the realtime clock, the step's deadline.
    fn budget(&self, deadline_ns: Option<u64>) -> Box<dyn Budget> {
        step_budget(self.wall_budget_ms, deadline_ns, self.rx.clock())
    }
}

/// The end of a step's anytime budget: a margin before its deadline.
fn budget_end(window_start_ns: u64, deadline_ns: u64) -> u64 {
    let window = deadline_ns.saturating_sub(window_start_ns);
    deadline_ns.saturating_sub((window as f64 * BUDGET_MARGIN_FRAC) as u64)
}

#[cfg(test)]
mod tests;
