//! The supervisor protocol: what the supervisor does with the messages it
//! receives, over any [`Receive`] and [`PublishBatch`] (iceoryx2 in the process,
//! a script in the tests below).
//!
//! Every update starts from the tick: it carries every agent's state as the
//! orchestrator, which plays the vehicles, recorded it at `tau_k`, so the
//! supervisor computes at once, waits for nobody, and sees exactly where
//! everyone is (a just-released agent, a late one and a stalled one included:
//! docs/safety.md, A3).
//!
//! Dead agents: an agent is lost when the orchestrator says so (`lost` in a
//! command: it saw the process exit). A lost agent gets no more directives
//! (`active = 0`), leaves the priority order, the neighbour lists and the
//! resource queues of the supervisor, and every batch lists it with where it
//! rests: the others keep `d_safe` from it (a body) and avoid it as a fixed
//! obstacle.

use anyhow::Context;

use shared_types::{AgentId, AgentState, Directive, JobSpec, Vec2};
use supervisor::Supervisor;
use wire::ipc::IpcError;
use wire::msg::{AgentMsg, BatchKind, CommandKind, DirectiveBatch, FleetCommand, LostAgent, Setup};
use wire::node::{Deliver, Intake};

use crate::receive::{next, Receive};
use wire::process::Leave;

/// The supervisor protocol's send side: the directive batches.
pub trait PublishBatch {
    /// Publishes one batch written in place by `fill` (stamped now), wakes the
    /// orchestrator, then the agents `wake` in that order.
    fn publish(
        &mut self,
        fill: &mut dyn FnMut(&mut DirectiveBatch),
        wake: &[AgentId],
    ) -> Result<(), IpcError>;
    /// Tells the orchestrator that the supervisor's ports are up (it then
    /// hands over the setup).
    fn announce(&mut self) -> Result<(), IpcError> {
        Ok(())
    }
}

/// Everything received and not yet used.
pub struct Mailbox {
    /// The sizes received messages are checked against (resources: from the
    /// setup), and the drops so far (reported in every batch).
    pub intake: Intake,
    tick: Option<FleetCommand>,
    stop: bool,
    lost: Vec<bool>,
    /// Agents some tick showed on the floor: a lost agent never released
    /// rests nowhere (its start is no body and no obstacle).
    on_floor: Vec<bool>,
    setup: Option<Box<Setup>>,
}

impl Mailbox {
    pub fn new(n: usize) -> Self {
        Self {
            intake: Intake::new(n),
            tick: None,
            stop: false,
            lost: vec![false; n],
            on_floor: vec![false; n],
            setup: None,
        }
    }
}

impl Deliver for Mailbox {
    fn intake(&mut self) -> &mut Intake {
        &mut self.intake
    }

    fn command(&mut self, c: &FleetCommand, _latency_ns: u64) {
        let n = self.lost.len();
        for (i, _) in c.lost_agents().filter(|&(i, _)| i < n) {
            self.lost[i] = true;
        }
        match c.command() {
            Ok(CommandKind::Tick) => {
                for (f, s) in self.on_floor.iter_mut().zip(c.states(n)) {
                    *f |= s.active != 0;
                }
                self.tick = Some(*c);
            }
            Ok(CommandKind::Stop) => self.stop = true,
            Ok(CommandKind::Lost) | Err(_) => {}
        }
    }

    fn setup(&mut self, s: &Setup) {
        self.setup = Some(Box::new(*s));
    }

    fn plan(&mut self, _: usize, _: &AgentMsg, _: u64) {}
}

/// The states `Supervisor::update` gets at one update, and the batch's lists.
#[derive(Debug, Clone, Default)]
pub struct Placement {
    pub states: Vec<AgentState>,
    /// The dead agents not arrived, where they rest.
    pub lost: Vec<LostAgent>,
}

/// Where every agent is at update `tick`: as the orchestrator recorded it; a
/// lost agent (`lost`, also one the tick does not list yet) rests there,
/// stopped and out of the plans, if it was ever on the floor (`on_floor`)
/// and did not arrive: one killed before its release, or after it arrived,
/// rests nowhere (a stress case had everyone avoid the start of an agent
/// killed before it left, among them the agent released there next, which
/// never moved).
pub fn place(tick: &FleetCommand, lost: &[bool], on_floor: &[bool]) -> Placement {
    let mut p = Placement::default();
    for (i, s) in tick.states(lost.len()).iter().enumerate() {
        let mut s = *s;
        if lost[i] {
            s.active = 0;
            s.velocity = Vec2::ZERO;
            if s.arrived == 0 && on_floor.get(i).copied().unwrap_or(false) {
                p.lost.push(LostAgent {
                    agent: AgentId(i as u16),
                    reserved: [0; 6],
                    position: s.position,
                });
            }
        }
        p.states.push(s);
    }
    p
}

/// The supervisor's life over `rx` and `tx`: ports up, setup, updates until stop.
pub fn run<R: Receive, P: PublishBatch>(mut rx: R, mut tx: P, n: usize) -> anyhow::Result<Leave> {
    let mut mail = Mailbox::new(n);
    tx.announce().context("announcing the ports")?;
    let setup = match next(&mut rx, &mut mail, |m| m.stop, |m| m.setup.take()) {
        Ok(s) => s,
        Err(l) => return Ok(l),
    };
    mail.intake.size.resources = setup.resources.len().max(1);
    let specs: Vec<JobSpec> = setup.specs.as_slice().to_vec();
    let mut supervisor = Supervisor::new(setup.params, setup.resources.as_slice(), n);
    supervisor.set_floor(setup.passages.as_slice(), setup.obstacles.as_slice());
    let mut node = SupervisorNode {
        supervisor,
        specs,
        n,
        directives: Vec::with_capacity(n),
        wake: Vec::with_capacity(n),
        rx,
        tx,
        mail,
    };
    drop(setup);
    node.tx
        .publish(&mut |b| header(b, BatchKind::Configured, n), &[])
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
    n: usize,
    directives: Vec<Directive>,
    /// The agents a batch wakes, in order ([`wake_order`]).
    wake: Vec<AgentId>,
}

impl<R: Receive, P: PublishBatch> SupervisorNode<R, P> {
    fn run(&mut self) -> Leave {
        loop {
            let tick = match next(&mut self.rx, &mut self.mail, |m| m.stop, |m| m.tick.take()) {
                Ok(t) => t,
                Err(l) => return l,
            };
            if let Err(e) = self.update(&tick) {
                eprintln!("supervisor: {e}");
                return Leave::Orphaned;
            }
        }
    }

    /// `Supervisor::update` on where everybody is, and the batch out.
    fn update(&mut self, tick: &FleetCommand) -> Result<(), IpcError> {
        let cycle = tick.cycle;
        let p = place(tick, &self.mail.lost, &self.mail.on_floor);
        // Bodies at rest: the dead, and the parked (a shift).
        let parked = tick
            .resting
            .iter()
            .filter(|a| !self.mail.lost.get(a.index()).copied().unwrap_or(true))
            .filter_map(|a| p.states.get(a.index()).map(|s| s.position));
        let resting: Vec<Vec2> = p.lost.iter().map(|l| l.position).chain(parked).collect();
        // Every tick carries each agent's current spec (a shift's legs).
        self.specs.clear();
        self.specs.extend_from_slice(tick.specs(self.n));
        let down: Vec<bool> = tick.down().collect();
        let start_ns = wire::monotonic_ns();
        self.supervisor.update(
            cycle,
            tick.tau_s,
            &p.states,
            &self.specs,
            supervisor::Published {
                waits_s: tick.waits(),
                down: &down,
            },
            &resting,
            &mut self.directives,
        );
        let supervisor_us = wire::monotonic_ns().saturating_sub(start_ns) / 1000;
        let invalid = self.mail.intake.invalid;
        let n = self.n;
        wake_order(&self.directives, &mut self.wake);
        let directives = &self.directives;
        self.tx.publish(
            &mut |b| {
                header(b, BatchKind::Directives, n);
                b.cycle = cycle;
                b.supervisor_us = supervisor_us;
                b.supervisor_start_ns = start_ns;
                b.invalid_messages = invalid;
                for d in directives {
                    b.directives.push(*d);
                }
                for l in &p.lost {
                    b.lost.push(*l);
                }
            },
            &self.wake,
        )
    }
}

/// Who a batch wakes, in order: the navigating agents by priority (the highest
/// first: the others wait for its presumed trajectory), then everyone else.
/// Every agent is woken, but a woken process that only answers "not
/// navigating" no longer runs before those that plan: at 100 agents the first
/// step 1 began about 3 ms after the batch when they were woken by index.
pub fn wake_order(directives: &[Directive], out: &mut Vec<AgentId>) {
    out.clear();
    out.extend(directives.iter().map(|d| d.agent));
    // Directives are indexed by agent (the supervisor writes one per agent).
    out.sort_by_key(|&a| {
        directives
            .get(a.index())
            .map_or((true, u16::MAX, a.0), |d| (d.active == 0, d.rank, a.0))
    });
}

#[cfg(test)]
mod tests;
