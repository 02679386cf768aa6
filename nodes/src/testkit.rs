//! Scripted messages for the protocol tests: a small world, its setup, ticks,
//! batches, a fake monotonic clock (per test thread), and [`Script`], the
//! receive side that delivers them. Each pump delivers the next step of the
//! script through the same gatekeepers as the real inboxes; an empty step is
//! a wait that times out (the fake clock moves on by the timeout); the end of
//! the script is a stop.

use std::cell::Cell;
use std::collections::VecDeque;
use std::time::Duration;

use shared_types::{
    AgentId, AgentState, Directive, FixedVec, JobSpec, PlanningParams, ResourceId, ResourceSite,
    Vec2, MAX_CANDIDATES,
};
use wire::msg::{
    boxed_zeroed, AgentMsg, AgentMsgKind, BatchKind, CommandKind, DirectiveBatch, FleetCommand,
    Setup,
};
use wire::node::{Deliver, Gatekeeper};
use wire::process::Leave;

use crate::receive::Receive;

/// One scripted message.
#[allow(clippy::large_enum_variant)] // test scripts: clarity over size
pub enum In {
    Cmd(FleetCommand),
    Setup(Box<Setup>),
    Batch(Box<DirectiveBatch>),
    /// A message on agent `.0`'s plan service.
    Plan(usize, AgentMsg),
    /// Agent `.0` pokes this one (it subscribed late to its plans).
    Poke(usize),
}

/// A scripted receive side.
pub struct Script {
    pub steps: VecDeque<Vec<In>>,
    cmd: Gatekeeper,
    setup: Gatekeeper,
    batch: Gatekeeper,
    plans: Vec<Gatekeeper>,
    /// The peers subscribed to, in order ([`Receive::listen`]).
    pub subscribed: Vec<AgentId>,
}

impl Script {
    pub fn new(n: usize, steps: Vec<Vec<In>>) -> Self {
        Self {
            steps: steps.into(),
            cmd: Gatekeeper::new(None),
            setup: Gatekeeper::new(None),
            batch: Gatekeeper::new(None),
            plans: (0..n)
                .map(|j| Gatekeeper::new(Some(AgentId(j as u16))))
                .collect(),
            subscribed: Vec::new(),
        }
    }
}

impl Receive for &mut Script {
    fn pump<D: Deliver>(&mut self, timeout: Duration, to: &mut D) -> Result<(), Leave> {
        let Some(step) = self.steps.pop_front() else {
            return Err(Leave::Stop);
        };
        if step.is_empty() {
            advance(timeout.as_nanos() as u64);
        }
        let (size, inv) = (to.intake().size, &mut 0u64);
        for m in step {
            match m {
                In::Cmd(c) if self.cmd.admit(&c, size, inv) => to.command(&c, 1),
                In::Setup(s) if self.setup.admit(&*s, size, inv) => to.setup(&s),
                In::Batch(b) if self.batch.admit(&*b, size, inv) => to.batch(&b, 1),
                In::Plan(j, m) if self.plans[j].admit(&m, size, inv) => to.plan(j, &m, 1),
                In::Poke(j) => to.poked(j),
                _ => {}
            }
        }
        to.intake().invalid += *inv;
        Ok(())
    }

    fn drain_plans<D: Deliver>(&mut self, _: &mut D) {}

    fn listen(&mut self, peer: AgentId) -> Result<bool, wire::ipc::IpcError> {
        let new = !self.subscribed.contains(&peer);
        if new {
            self.subscribed.push(peer);
        }
        Ok(new)
    }

    fn clock(&self) -> fn() -> u64 {
        now
    }
}

thread_local! {
    static NOW: Cell<u64> = const { Cell::new(1_000_000_000) };
}

/// The fake monotonic clock of this test thread, ns.
pub fn now() -> u64 {
    NOW.with(|n| n.get())
}

/// Time passes on the fake clock.
pub fn advance(ns: u64) {
    NOW.with(|n| n.set(n.get() + ns));
}

/// `n` agents in a row at y = 10, two resources at the far side.
pub fn setup(n: usize) -> Box<Setup> {
    let mut s: Box<Setup> = boxed_zeroed();
    s.run_seed = 7;
    s.n_agents = n as u32;
    s.params = PlanningParams::default();
    s.solver = crate::settings::solver_settings(&agent::SolverConfig::default());
    for (i, (x, y)) in [(20.0, 10.0), (10.0, 25.0)].into_iter().enumerate() {
        s.resources.push(ResourceSite {
            reserved: [0; 7],
            id: ResourceId(i as u8),
            input: Vec2::new(x, y),
            output: Vec2::new(x + 2.0, y),
        });
    }
    for i in 0..n {
        let mut spec = JobSpec {
            reserved: [0; 6],
            reserved_2: [0; 4],
            agent: AgentId(i as u16),
            start: Vec2::new(2.0 + 3.0 * i as f64, 10.0),
            t_init_s: 0.0,
            due_s: 60.0,
            candidates: FixedVec::new(),
            opt_s: [2.0; MAX_CANDIDATES],
        };
        spec.candidates.push(ResourceId(0));
        spec.candidates.push(ResourceId(1));
        s.specs.push(spec);
    }
    s.stamp_ns = now();
    s
}

/// Agent `a` of [`setup`]'s world where its spec starts it, at update `cycle`,
/// heading to resource 0.
pub fn state(a: u16, cycle: u64, active: bool) -> AgentState {
    AgentState {
        agent: AgentId(a),
        active: active as u8,
        cycle,
        position: Vec2::new(2.0 + 3.0 * a as f64, 10.0),
        ..Default::default()
    }
}

/// A tick of update `cycle` with the agents of `navigating` on the floor where
/// their specs start them (every other agent off it); with `deadlines_ns`,
/// realtime (step-1 and step-2 deadlines that far from now).
pub fn tick(cycle: u64, navigating: &[u16], deadlines_ns: Option<(u64, u64)>) -> FleetCommand {
    let mut c = FleetCommand {
        kind: CommandKind::Tick as u32,
        cycle,
        tau_s: cycle as f64 * 0.5,
        n_resources: 2,
        stamp_ns: now(),
        ..Default::default()
    };
    for (i, s) in c.states.iter_mut().enumerate() {
        *s = state(i as u16, cycle, navigating.contains(&(i as u16)));
    }
    // Every tick carries each agent's current spec: the setup's.
    let world = setup(c.specs.len());
    for (c, s) in c.specs.iter_mut().zip(world.specs.iter()) {
        *c = *s;
    }
    if let Some((d1, d2)) = deadlines_ns {
        c.step1_deadline_ns = now() + d1;
        c.step2_deadline_ns = now() + d2;
    }
    c
}

pub fn command(kind: CommandKind, lost: &[(u16, Vec2)]) -> FleetCommand {
    let mut c = FleetCommand {
        kind: kind as u32,
        stamp_ns: now(),
        ..Default::default()
    };
    for &(a, at) in lost {
        c.lost.push(AgentId(a));
        c.states[a as usize].position = at;
    }
    c
}

/// A directive batch of update `cycle`: every agent active, `hp[i]` the
/// higher-priority neighbours of agent `i`.
pub fn batch(cycle: u64, hp: &[&[u16]]) -> Box<DirectiveBatch> {
    let mut b: Box<DirectiveBatch> = boxed_zeroed();
    b.kind = BatchKind::Directives as u32;
    b.n_agents = hp.len() as u32;
    b.cycle = cycle;
    b.stamp_ns = now();
    for (i, list) in hp.iter().enumerate() {
        let mut d = Directive {
            agent: AgentId(i as u16),
            cycle,
            active: 1,
            sch: 1,
            tau_s: cycle as f64 * 0.5,
            ..Default::default()
        };
        for &h in list.iter() {
            d.hp.push(shared_types::HpEntry {
                agent: AgentId(h),
                ..Default::default()
            });
        }
        b.directives.push(d);
    }
    b
}

/// A message of agent `a`.
pub fn plan(kind: AgentMsgKind, a: u16, cycle: u64) -> AgentMsg {
    let mut m = AgentMsg::new(kind, AgentId(a), cycle);
    m.stamp_ns = now();
    m
}
