//! The supervisor protocol: what the supervisor does with the messages it
//! receives, over any [`Receive`] and [`PublishBatch`] (iceoryx2 in the process,
//! a script in the tests below).
//!
//! Realtime clock: states that have not arrived when a share of the step-1 window
//! is gone are taken as last known (the agent is late and will miss anyway).
//!
//! Dead agents: an agent is lost when the orchestrator says so (`lost` in a
//! command: it saw the process exit, and says where it rests) or when the
//! supervisor, waiting for its state, finds its node dead or gone in iceoryx2's
//! node list (checked every [`LIVENESS_EVERY`] of waiting). A lost agent gets no
//! more directives (`active = 0`), leaves the priority order, the neighour lists
//! and the resource queues of the supervisor, and every batch lists it with
//! where it rests: the others keep `d_safe` from it (a body) and avoid it as a
//! fixed obstacle.

use std::time::{Duration, Instant};

use anyhow::Context;

use shared_types::{AgentId, AgentState, Directive, JobSpec, Vec2, MAX_AGENTS};
use supervisor::Supervisor;
use wire::ipc::IpcError;
use wire::msg::{
    AgentMsg, AgentMsgKind, BatchKind, CommandKind, DirectiveBatch, FleetCommand, LostAgent, Setup,
};
use wire::node::{Deliver, Intake};

use crate::receive::{next, Receive, POLL};
use wire::process::Leave;

/// Realtime: the supervisor waits for states at most this share of the step-1
/// window (tick to step-1 deadline).
pub const STATE_WAIT_FRAC: f64 = 0.2;

/// While states are missing, how often the supervisor asks iceoryx2 which agent
/// nodes are dead (one scan of the run's node directory).
pub const LIVENESS_EVERY: Duration = Duration::from_millis(200);

/// The supervisor protocol's send side: the directive batches.
pub trait PublishBatch {
    /// Publishes one batch written in place by `fill` (stamped now), wakes the
    /// orchestrator and, with `wake_agents`, every agent.
    fn publish(
        &mut self,
        fill: &mut dyn FnMut(&mut DirectiveBatch),
        wake_agents: bool,
    ) -> Result<(), IpcError>;
}

/// A state as received for an update.
#[derive(Debug, Clone, Copy)]
struct Received {
    state: AgentState,
    latency_ns: u64,
}

/// Everything received and not yet used.
pub struct Mailbox {
    /// The sizes received messages are checked against (resources: from the
    /// setup), and the drops so far (reported in every batch).
    pub intake: Intake,
    tick: Option<FleetCommand>,
    stop: bool,
    lost: Vec<bool>,
    /// Where the orchestrator says each lost agent rests (what it records).
    lost_at: Vec<Option<Vec2>>,
    setup: Option<Box<Setup>>,
    states: Vec<Option<Received>>,
    /// The state each agent announced in its last final message (where it is at
    /// the next update): the last known position of an agent that then dies.
    final_states: Vec<Option<AgentState>>,
}

impl Mailbox {
    pub fn new(n: usize) -> Self {
        Self {
            intake: Intake::new(n),
            tick: None,
            stop: false,
            lost: vec![false; n],
            lost_at: vec![None; n],
            setup: None,
            states: vec![None; n],
            final_states: vec![None; n],
        }
    }

    fn missing_states(&self, cycle: u64) -> bool {
        (0..self.states.len())
            .any(|i| !self.lost[i] && self.states[i].is_none_or(|r| r.state.cycle != cycle))
    }

    fn superseded(&self, cycle: u64) -> bool {
        self.tick.is_some_and(|t| t.cycle > cycle)
    }
}

impl Deliver for Mailbox {
    fn intake(&mut self) -> &mut Intake {
        &mut self.intake
    }

    fn command(&mut self, c: &FleetCommand, _latency_ns: u64) {
        let n = self.lost.len();
        for (i, at) in c.lost_agents().filter(|&(i, _)| i < n) {
            self.lost[i] = true;
            self.lost_at[i] = Some(at);
        }
        match c.command() {
            Ok(CommandKind::Tick) => self.tick = Some(*c),
            Ok(CommandKind::Stop) => self.stop = true,
            Ok(CommandKind::Lost) | Err(_) => {}
        }
    }

    fn setup(&mut self, s: &Setup) {
        self.setup = Some(Box::new(*s));
    }

    fn plan(&mut self, j: usize, m: &AgentMsg, latency_ns: u64) {
        if j >= self.states.len() {
            return;
        }
        if m.msg() == Ok(AgentMsgKind::Final) && m.report.has_report != 0 {
            self.final_states[j] = Some(m.state);
        }
        if m.msg() == Ok(AgentMsgKind::State) {
            self.states[j] = Some(Received {
                state: m.state,
                latency_ns,
            });
        }
    }
}

/// The states `Supervisor::update` gets at one update, and the batch's lists.
#[derive(Debug, Clone, Default)]
pub struct Placement {
    pub states: Vec<AgentState>,
    pub latency_ns: Vec<u64>,
    /// The dead agents not arrived, where they rest.
    pub lost: Vec<LostAgent>,
}

/// Where every agent is at update `cycle`, from what was received (`known`:
/// what was known before, updated here). An agent heard from at this update is
/// where it says; a lost agent rests where the orchestrator recorded it (else
/// where its newest state or last final trajectory put it), stopped; a silent
/// agent (realtime) stands where its last final trajectory took it (an agent
/// without a plan stops).
pub fn place(known: &mut [AgentState], mail: &Mailbox, cycle: u64) -> Placement {
    let mut p = Placement {
        latency_ns: vec![0; known.len()],
        ..Default::default()
    };
    for (i, k) in known.iter_mut().enumerate() {
        match mail.states[i] {
            Some(r) if r.state.cycle == cycle && !mail.lost[i] => {
                *k = r.state;
                p.latency_ns[i] = r.latency_ns.max(1);
            }
            _ if mail.lost[i] => {
                if let Some(r) = mail.states[i] {
                    if r.state.cycle >= k.cycle {
                        *k = r.state;
                    }
                }
                if let Some(f) = mail.final_states[i] {
                    if f.cycle >= k.cycle {
                        *k = f;
                    }
                }
                if let Some(q) = mail.lost_at[i] {
                    k.position = q;
                }
                k.active = 0;
                k.velocity = Vec2::ZERO;
                if k.arrived == 0 {
                    p.lost.push(LostAgent {
                        agent: AgentId(i as u16),
                        reserved: [0; 6],
                        position: k.position,
                    });
                }
                k.cycle = cycle;
            }
            _ => {
                if let Some(f) = mail.final_states[i] {
                    if f.cycle > k.cycle {
                        *k = f;
                        k.velocity = Vec2::ZERO;
                    }
                }
                k.cycle = cycle;
            }
        }
        p.states.push(*k);
    }
    p
}

/// The supervisor's life over `rx` and `tx`: ready, setup, updates until stop.
pub fn run<R: Receive, P: PublishBatch>(mut rx: R, mut tx: P, n: usize) -> anyhow::Result<Leave> {
    let mut mail = Mailbox::new(n);
    tx.publish(&mut |b| header(b, BatchKind::Ready, n), false)
        .context("announcing ready")?;
    let setup = match next(&mut rx, &mut mail, |m| m.stop, |m| m.setup.take()) {
        Ok(s) => s,
        Err(l) => return Ok(l),
    };
    mail.intake.size.resources = setup.resources.len().max(1);
    let specs: Vec<JobSpec> = setup.specs.as_slice().to_vec();
    let mut node = SupervisorNode {
        supervisor: Supervisor::new(setup.params, setup.resources.as_slice(), n),
        known: specs.iter().map(AgentState::initial).collect(),
        specs,
        directives: Vec::with_capacity(n),
        rx,
        tx,
        mail,
    };
    drop(setup);
    node.tx
        .publish(&mut |b| header(b, BatchKind::Configured, n), false)
        .context("announcing configured")?;
    Ok(node.run())
}

fn header(b: &mut DirectiveBatch, kind: BatchKind, n: usize) {
    b.kind = kind as u32;
    b.n_agents = n as u32;
}

struct SupervisorNode<R: Receive, P: PublishBatch> {
    rx: R,
    tx: P,
    mail: Mailbox,
    supervisor: Supervisor,
    specs: Vec<JobSpec>,
    /// Where each agent was last known to be.
    known: Vec<AgentState>,
    directives: Vec<Directive>,
}

impl<R: Receive, P: PublishBatch> SupervisorNode<R, P> {
    fn run(&mut self) -> Leave {
        loop {
            let tick = match next(&mut self.rx, &mut self.mail, |m| m.stop, |m| m.tick.take()) {
                Ok(t) => t,
                Err(l) => return l,
            };
            if let Err(l) = self.collect_states(&tick) {
                return l;
            }
            if self.mail.superseded(tick.cycle) {
                continue;
            }
            if let Err(e) = self.update(&tick) {
                eprintln!("supervisor: {e}");
                return Leave::Orphaned;
            }
        }
    }

    /// Waits for the state of every agent at this update: until all are in,
    /// a newer tick, or (realtime) a share of the step-1 window.
    fn collect_states(&mut self, tick: &FleetCommand) -> Result<(), Leave> {
        let cycle = tick.cycle;
        let now = self.rx.clock();
        let deadline = (tick.step1_deadline_ns != 0).then(|| {
            let window = tick.step1_deadline_ns.saturating_sub(tick.stamp_ns);
            tick.stamp_ns + (window as f64 * STATE_WAIT_FRAC) as u64
        });
        let every_ns = LIVENESS_EVERY.as_nanos() as u64;
        let mut last_liveness = now();
        while self.mail.missing_states(cycle) && !self.mail.superseded(cycle) {
            if now().saturating_sub(last_liveness) >= every_ns {
                last_liveness = now();
                self.find_dead_agents(cycle);
                continue;
            }
            let timeout = match deadline {
                Some(d) if now() >= d => break,
                Some(d) => Duration::from_nanos(d - now()).min(POLL),
                None => POLL,
            };
            self.rx.pump(timeout, &mut self.mail)?;
            if self.mail.stop {
                return Err(Leave::Stop);
            }
        }
        Ok(())
    }

    /// iceoryx2's dead-node detection: every agent whose node is dead or gone
    /// is lost from now on.
    fn find_dead_agents(&mut self, cycle: u64) {
        for a in self.rx.dead_agents().unwrap_or_default() {
            if let Some(l) = self.mail.lost.get_mut(a.index()) {
                if !*l {
                    eprintln!(
                        "supervisor: agent {} is dead (node list) at update {cycle}: no more directives",
                        a.index()
                    );
                    *l = true;
                }
            }
        }
    }

    /// `Supervisor::update` on where everybody is, and the batch out.
    fn update(&mut self, tick: &FleetCommand) -> Result<(), IpcError> {
        let cycle = tick.cycle;
        // Whatever the agents published by now (a silent agent's last final
        // says where it stands).
        self.rx.drain_plans(&mut self.mail);
        let p = place(&mut self.known, &self.mail, cycle);
        let resting: Vec<Vec2> = p.lost.iter().map(|l| l.position).collect();
        let t = Instant::now();
        self.supervisor.update(
            cycle,
            tick.tau_s,
            &p.states,
            &self.specs,
            tick.waits(),
            &resting,
            &mut self.directives,
        );
        let supervisor_us = t.elapsed().as_micros() as u64;
        let invalid = self.mail.intake.invalid;
        let n = self.known.len();
        let directives = &self.directives;
        self.tx.publish(
            &mut |b| {
                header(b, BatchKind::Directives, n);
                b.cycle = cycle;
                b.supervisor_us = supervisor_us;
                b.invalid_messages = invalid;
                b.state_latency_ns[..n.min(MAX_AGENTS)]
                    .copy_from_slice(&p.latency_ns[..n.min(MAX_AGENTS)]);
                for d in directives {
                    b.directives.push(*d);
                }
                for l in &p.lost {
                    b.lost.push(*l);
                }
            },
            true,
        )
    }
}

#[cfg(test)]
mod tests;
