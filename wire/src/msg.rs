//! The messages of the multi-process runtime, one struct per direction:
//!
//! | message | from -> to | service |
//! |---|---|---|
//! | [`FleetCommand`] | orchestrator -> supervisor, agents | `cmd` (tick, lost agents, stop) |
//! | [`Setup`] | orchestrator -> supervisor, agents | `setup` (world, params, job specs) |
//! | [`DirectiveBatch`] | supervisor -> agents, orchestrator | `directives` (ready, configured, one batch per update) |
//! | [`AgentMsg`] | agent i -> other agents, orchestrator | `plan/i` (ready, configured, state, presumed, final) |
//!
//! Every payload is `#[repr(C)]` and derives zerocopy's byte traits (the
//! compiler proves it has no padding: padding is an explicit `reserved` field,
//! so no uninitialised byte travels), holds fixed arrays plus counts (the core's own
//! `Directive`, `Trajectory`, `JobSpec`, `AgentState`, ... travel unchanged, so floats
//! cross bit-exactly), carries a versioned `type_name` and has its size pinned by a
//! const assert. The assert catches a change of size, not every change of layout
//! (two fields swapped keep the size): whoever changes a payload bumps its
//! `type_name` version, so that processes built from different layouts refuse
//! each other's services (iceoryx2 compares the type names when a port opens).
//! Enumerations travel as integers and are checked on receipt by the `validate`
//! methods, which the receivers call on every message before using it; a
//! [`CycleGate`] per sender then drops messages whose update number goes
//! backwards (a stale or replayed message: every publisher of the runtime sends
//! its updates in order).

use iceoryx2::prelude::ZeroCopySend;
use zerocopy::{FromBytes, FromZeros, Immutable, IntoBytes, KnownLayout};

use shared_types::FixedVec;
use shared_types::{AgentId, ResourceId};
use shared_types::{
    AgentState, Directive, JobSpec, Obstacle, Passage, PlanningParams, ResourceSite, Trajectory,
    Vec2, MAX_AGENTS, MAX_CANDIDATES, MAX_OBSTACLES, MAX_PASSAGES, MAX_RESOURCES,
};

/// Why a received message was dropped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MsgError {
    #[error("unknown message kind {0}")]
    Kind(u32),
    #[error("agent id {id} out of range (fleet of {n})")]
    AgentId { id: u16, n: usize },
    #[error("{field}: count {count} exceeds {limit}")]
    Count {
        field: &'static str,
        count: u32,
        limit: usize,
    },
    #[error("{0}: not a finite number")]
    NotFinite(&'static str),
    #[error("{0}: flag is neither 0 nor 1")]
    Flag(&'static str),
    #[error("{field}: unknown value {value}")]
    Value { field: &'static str, value: u32 },
    #[error("{0}: invalid trajectory")]
    Trajectory(&'static str),
    #[error("resource id {0} out of range")]
    ResourceId(u8),
    #[error("cycle {got}, expected {expected}")]
    Cycle { got: u64, expected: u64 },
    #[error("sender {got} on the service of {expected}")]
    Sender { got: u16, expected: u16 },
    #[error("stale update {got}: update {newest} was already received from this sender")]
    Stale { got: u64, newest: u64 },
}

/// Drops messages whose update number goes backwards. Every publisher of the
/// runtime sends its updates in increasing order (ticks, batches, an agent's
/// state, presumed and final trajectories), so a message older than the newest
/// valid one of its sender is a replay or a lie: the receiver drops and counts it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CycleGate {
    newest: Option<u64>,
}

impl CycleGate {
    /// Admits `cycle` (and remembers it) unless an older update than one already
    /// admitted.
    pub fn admit(&mut self, cycle: u64) -> Result<(), MsgError> {
        match self.newest {
            Some(newest) if cycle < newest => Err(MsgError::Stale { got: cycle, newest }),
            _ => {
                self.newest = Some(cycle);
                Ok(())
            }
        }
    }

    /// Admits only a newer update than every one admitted so far (ticks: the
    /// orchestrator sends each update's tick once, so a repeat is a replay).
    pub fn admit_newer(&mut self, cycle: u64) -> Result<(), MsgError> {
        match self.newest {
            Some(newest) if cycle <= newest => Err(MsgError::Stale { got: cycle, newest }),
            _ => {
                self.newest = Some(cycle);
                Ok(())
            }
        }
    }

    /// The newest update admitted so far.
    pub fn newest(&self) -> Option<u64> {
        self.newest
    }
}

fn agent_ok(a: AgentId, n: usize) -> Result<(), MsgError> {
    if a.index() < n.min(MAX_AGENTS) {
        Ok(())
    } else {
        Err(MsgError::AgentId { id: a.0, n })
    }
}

fn count_ok<T: shared_types::fixed::Slots<N>, const N: usize>(
    v: &FixedVec<T, N>,
    field: &'static str,
    limit: usize,
) -> Result<(), MsgError> {
    let count = v.raw_len();
    if (count as usize) <= limit.min(N) {
        Ok(())
    } else {
        Err(MsgError::Count {
            field,
            count,
            limit: limit.min(N),
        })
    }
}

fn finite(x: f64, field: &'static str) -> Result<(), MsgError> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(MsgError::NotFinite(field))
    }
}

fn flag(x: u8, field: &'static str) -> Result<(), MsgError> {
    if x <= 1 {
        Ok(())
    } else {
        Err(MsgError::Flag(field))
    }
}

fn resource_ok(r: ResourceId, n_resources: usize) -> Result<(), MsgError> {
    if r.index() < n_resources.min(MAX_RESOURCES) {
        Ok(())
    } else {
        Err(MsgError::ResourceId(r.0))
    }
}

fn state_ok(s: &AgentState, n: usize, n_resources: usize) -> Result<(), MsgError> {
    agent_ok(s.agent, n)?;
    flag(s.active, "state.active")?;
    flag(s.arrived, "state.arrived")?;
    resource_ok(s.resource, n_resources)?;
    if !(s.position.is_finite() && s.velocity.is_finite()) {
        return Err(MsgError::NotFinite("state.position"));
    }
    Ok(())
}

/// A job spec of agent `i`: its id, candidates in range, finite numbers.
fn spec_ok(s: &JobSpec, i: usize, n_resources: usize) -> Result<(), MsgError> {
    if s.agent.index() != i {
        return Err(MsgError::Sender {
            got: s.agent.0,
            expected: i as u16,
        });
    }
    count_ok(&s.candidates, "specs.candidates", MAX_CANDIDATES)?;
    for &c in &s.candidates {
        resource_ok(c, n_resources)?;
    }
    if !s.start.is_finite() {
        return Err(MsgError::NotFinite("specs.start"));
    }
    finite(s.t_init_s, "specs.t_init_s")?;
    finite(s.due_s, "specs.due_s")?;
    for &o in &s.opt_s[..s.candidates.len()] {
        finite(o, "specs.opt_s")?;
    }
    Ok(())
}

// ---------------------------------------------------------------- orchestrator -> fleet

/// What a [`FleetCommand`] asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum CommandKind {
    /// Start update `cycle` at `tau_s`.
    Tick = 1,
    /// The agents in `lost` died; stop waiting for them.
    Lost = 2,
    /// Leave: the run is over.
    Stop = 3,
}

impl CommandKind {
    pub fn from_u32(k: u32) -> Result<Self, MsgError> {
        match k {
            1 => Ok(Self::Tick),
            2 => Ok(Self::Lost),
            3 => Ok(Self::Stop),
            _ => Err(MsgError::Kind(k)),
        }
    }
}

/// Orchestrator -> supervisor and agents: the update tick (with M.O.R.M.'s
/// published waiting times and where every agent is), lost agents, stop.
#[derive(
    Debug, Clone, Copy, PartialEq, ZeroCopySend, FromBytes, IntoBytes, KnownLayout, Immutable,
)]
#[repr(C)]
#[type_name("agv::FleetCommand.v5")]
pub struct FleetCommand {
    /// A [`CommandKind`] as an integer.
    pub kind: u32,
    /// Resources in `waits_s`.
    pub n_resources: u32,
    pub cycle: u64,
    /// Update time `tau_k`, s.
    pub tau_s: f64,
    /// `CLOCK_MONOTONIC` at publication, ns.
    pub stamp_ns: u64,
    /// Realtime clock: monotonic deadlines of step 1 and step 2, ns; 0 in lockstep.
    pub step1_deadline_ns: u64,
    pub step2_deadline_ns: u64,
    /// Waiting time `w_b` of every resource published at `tau_k`, s.
    pub waits_s: [f64; MAX_RESOURCES],
    /// Every agent the orchestrator knows to be dead.
    pub lost: FixedVec<AgentId, MAX_AGENTS>,
    pub reserved: u32,
    /// Every agent at `tau_k` as the orchestrator, which plays the vehicles,
    /// recorded it (indexed by agent id): where it is, its resource, whether
    /// it navigates (an agent released now does, heading to its first
    /// resource). Every plan of the update starts from here; a lost agent
    /// rests at its `position` (docs/safety.md, A3).
    pub states: [AgentState; MAX_AGENTS],
    /// Every agent's job spec of its current leg (indexed by agent id): the
    /// setup's, or the one M.O.R.M. gave it with its latest release (a shift's
    /// next operation, unload or parking; docs/algorithm.md §10).
    pub specs: [JobSpec; MAX_AGENTS],
    /// Live agents at rest on the floor (parked): bodies every plan avoids.
    pub resting: FixedVec<AgentId, MAX_AGENTS>,
    /// 1 for each resource that is down (a breakdown) at `tau_k`.
    pub down: [u8; MAX_RESOURCES],
    pub reserved_2: [u8; 4],
}
const _: () = assert!(core::mem::size_of::<FleetCommand>() == 44672);

impl Default for FleetCommand {
    fn default() -> Self {
        Self {
            kind: 0,
            n_resources: 0,
            cycle: 0,
            tau_s: 0.0,
            stamp_ns: 0,
            step1_deadline_ns: 0,
            step2_deadline_ns: 0,
            waits_s: [0.0; MAX_RESOURCES],
            lost: FixedVec::default(),
            reserved: 0,
            states: core::array::from_fn(|i| AgentState {
                agent: AgentId(i as u16),
                ..Default::default()
            }),
            specs: core::array::from_fn(|i| JobSpec {
                agent: AgentId(i as u16),
                ..Default::default()
            }),
            resting: FixedVec::default(),
            down: [0; MAX_RESOURCES],
            reserved_2: [0; 4],
        }
    }
}

impl FleetCommand {
    pub fn command(&self) -> Result<CommandKind, MsgError> {
        CommandKind::from_u32(self.kind)
    }

    /// Every agent the orchestrator knows to be dead, by index, with where it
    /// rests.
    pub fn lost_agents(&self) -> impl Iterator<Item = (usize, Vec2)> + '_ {
        self.lost.iter().map(|a| {
            (
                a.index(),
                self.states[a.index().min(MAX_AGENTS - 1)].position,
            )
        })
    }

    pub fn waits(&self) -> &[f64] {
        &self.waits_s[..(self.n_resources as usize).min(MAX_RESOURCES)]
    }

    /// The recorded states of the run's `n_agents` agents.
    pub fn states(&self, n_agents: usize) -> &[AgentState] {
        &self.states[..n_agents.min(MAX_AGENTS)]
    }

    /// The current job specs of the run's `n_agents` agents.
    pub fn specs(&self, n_agents: usize) -> &[JobSpec] {
        &self.specs[..n_agents.min(MAX_AGENTS)]
    }

    /// Whether each resource is down (a breakdown), by resource id.
    pub fn down(&self) -> impl Iterator<Item = bool> + '_ {
        self.down[..(self.n_resources as usize).min(MAX_RESOURCES)]
            .iter()
            .map(|&d| d != 0)
    }

    pub fn validate(&self, size: RunSize) -> Result<(), MsgError> {
        let n_agents = size.agents;
        self.command()?;
        if self.n_resources as usize > MAX_RESOURCES {
            return Err(MsgError::Count {
                field: "n_resources",
                count: self.n_resources,
                limit: MAX_RESOURCES,
            });
        }
        finite(self.tau_s, "tau_s")?;
        for &w in self.waits() {
            finite(w, "waits_s")?;
        }
        count_ok(&self.lost, "lost", n_agents)?;
        for &a in self.lost.iter() {
            agent_ok(a, n_agents)?;
        }
        for (i, st) in self.states(n_agents).iter().enumerate() {
            state_ok(st, n_agents, size.resources)?;
            if st.agent.index() != i {
                return Err(MsgError::Sender {
                    got: st.agent.0,
                    expected: i as u16,
                });
            }
        }
        if self.command()? == CommandKind::Tick {
            for (i, s) in self.specs(n_agents).iter().enumerate() {
                spec_ok(s, i, size.resources)?;
            }
        }
        count_ok(&self.resting, "resting", n_agents)?;
        for &a in self.resting.iter() {
            agent_ok(a, n_agents)?;
        }
        for &d in &self.down {
            flag(d, "down")?;
        }
        Ok(())
    }
}

/// The agent's solver settings (`agent::SolverConfig` as plain integers and floats).
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    FromBytes,
    IntoBytes,
    KnownLayout,
    Immutable,
)]
#[repr(C)]
pub struct SolverSettings {
    pub particles: u32,
    pub iterations: u32,
    pub path_samples: u32,
    pub conflict_samples: u32,
    pub window_samples: u32,
    /// 0: PSO, 1: PANOC.
    pub kind: u32,
    pub inertia: f64,
    pub cognitive: f64,
    pub social: f64,
    pub due_weight: f64,
    pub relaxed_weight: f64,
    // PANOC (agent::panoc::PanocConfig).
    pub panoc_starts: u32,
    pub panoc_iterations: u32,
    pub panoc_rounds: u32,
    pub panoc_lbfgs_memory: u32,
    /// 1: rescue an infeasible PANOC solve with PSO.
    pub panoc_rescue: u32,
    pub reserved: u32,
    pub panoc_weight: f64,
    pub panoc_weight_growth: f64,
    pub panoc_tolerance: f64,
    pub panoc_margin_m: f64,
    pub panoc_proximal: f64,
    /// OPT1's passing side (agent::problem::Sampling::pass_side_weight).
    pub pass_side_weight: f64,
}
const _: () = assert!(core::mem::size_of::<SolverSettings>() == 136);

/// Orchestrator -> supervisor and agents, once after every process is ready: the
/// world, the method's parameters and every job spec.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    FromBytes,
    IntoBytes,
    KnownLayout,
    Immutable,
)]
#[repr(C)]
#[type_name("agv::Setup.v8")]
pub struct Setup {
    pub run_seed: u64,
    pub stamp_ns: u64,
    /// Wall-clock budget per optimization, ms; 0: off.
    pub wall_budget_ms: f64,
    pub n_agents: u32,
    /// 0: lockstep, 1: realtime.
    pub realtime: u32,
    pub params: PlanningParams,
    pub solver: SolverSettings,
    pub resources: FixedVec<ResourceSite, MAX_RESOURCES>,
    pub obstacles: FixedVec<Obstacle, MAX_OBSTACLES>,
    /// One-way passages (docs/liveness.md).
    pub passages: FixedVec<Passage, MAX_PASSAGES>,
    pub specs: FixedVec<JobSpec, MAX_AGENTS>,
}
const _: () = assert!(core::mem::size_of::<Setup>() == 36920);

impl Setup {
    pub fn validate(&self, n_agents: usize) -> Result<(), MsgError> {
        if self.n_agents as usize != n_agents || self.specs.raw_len() != self.n_agents {
            return Err(MsgError::Count {
                field: "specs",
                count: self.specs.raw_len(),
                limit: n_agents,
            });
        }
        count_ok(&self.specs, "specs", n_agents)?;
        count_ok(&self.resources, "resources", MAX_RESOURCES)?;
        count_ok(&self.obstacles, "obstacles", MAX_OBSTACLES)?;
        count_ok(&self.passages, "passages", MAX_PASSAGES)?;
        flag(self.realtime as u8, "realtime")?;
        finite(self.wall_budget_ms, "wall_budget_ms")?;
        let p = &self.params;
        for (x, f) in [
            (p.t_c_s, "params.t_c_s"),
            (p.t_p_s, "params.t_p_s"),
            (p.v_max_mps, "params.v_max_mps"),
            (p.d_safe_m, "params.d_safe_m"),
            (p.xi_m, "params.xi_m"),
            (p.r_com_m, "params.r_com_m"),
            (p.priority_hysteresis, "params.priority_hysteresis"),
            (p.switch_margin_s, "params.switch_margin_s"),
            (self.solver.inertia, "solver.inertia"),
            (self.solver.cognitive, "solver.cognitive"),
            (self.solver.social, "solver.social"),
            (self.solver.due_weight, "solver.due_weight"),
            (self.solver.relaxed_weight, "solver.relaxed_weight"),
            (self.solver.pass_side_weight, "solver.pass_side_weight"),
            (self.solver.panoc_weight, "solver.panoc_weight"),
            (
                self.solver.panoc_weight_growth,
                "solver.panoc_weight_growth",
            ),
            (self.solver.panoc_tolerance, "solver.panoc_tolerance"),
            (self.solver.panoc_margin_m, "solver.panoc_margin_m"),
            (self.solver.panoc_proximal, "solver.panoc_proximal"),
        ] {
            finite(x, f)?;
        }
        if self.solver.kind > 1 {
            return Err(MsgError::NotFinite("solver.kind"));
        }
        flag(self.solver.panoc_rescue as u8, "solver.panoc_rescue")?;
        if !(p.t_c_s > 0.0 && p.v_max_mps > 0.0) {
            return Err(MsgError::NotFinite("params.t_c_s"));
        }
        let nr = self.resources.len();
        for r in &self.resources {
            if !(r.input.is_finite() && r.output.is_finite()) {
                return Err(MsgError::NotFinite("resources"));
            }
        }
        for o in &self.obstacles {
            if !(o.center.is_finite() && o.radius_m.is_finite()) {
                return Err(MsgError::NotFinite("obstacles"));
            }
        }
        for z in &self.passages {
            if !(z.min.is_finite() && z.max.is_finite()) {
                return Err(MsgError::NotFinite("passages"));
            }
        }
        for (i, s) in self.specs.iter().enumerate() {
            spec_ok(s, i, nr)?;
        }
        Ok(())
    }
}

// ---------------------------------------------------------------- supervisor -> agents

/// What a [`DirectiveBatch`] carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum BatchKind {
    // 1 was "ports up": a bare wake-up of the orchestrator says it now.
    /// The supervisor received the setup.
    Configured = 2,
    /// The directives of update `cycle`.
    Directives = 3,
}

impl BatchKind {
    pub fn from_u32(k: u32) -> Result<Self, MsgError> {
        match k {
            2 => Ok(Self::Configured),
            3 => Ok(Self::Directives),
            _ => Err(MsgError::Kind(k)),
        }
    }
}

/// An agent the supervisor knows to be dead, and where it stopped (its last known
/// position): the surviving agents avoid it as a fixed obstacle.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    FromBytes,
    IntoBytes,
    KnownLayout,
    Immutable,
)]
#[repr(C)]
pub struct LostAgent {
    pub agent: AgentId,
    pub reserved: [u8; 6],
    pub position: Vec2,
}
const _: () = assert!(core::mem::size_of::<LostAgent>() == 24);
shared_types::fixed_slots!(#[derive(ZeroCopySend)] LostAgentSlots: [LostAgent; MAX_AGENTS]);

/// Supervisor -> agents and orchestrator: every directive of an update in one
/// zero-copy sample (one publication per update).
#[derive(
    Debug, Clone, Copy, PartialEq, ZeroCopySend, FromBytes, IntoBytes, KnownLayout, Immutable,
)]
#[repr(C)]
#[type_name("agv::DirectiveBatch.v7")]
pub struct DirectiveBatch {
    /// A [`BatchKind`] as an integer.
    pub kind: u32,
    pub n_agents: u32,
    pub cycle: u64,
    pub stamp_ns: u64,
    /// Compute time of `Supervisor::update`, us, and when it began on the
    /// machine's monotonic clock, ns.
    pub supervisor_us: u64,
    pub supervisor_start_ns: u64,
    /// Messages the supervisor dropped as invalid so far.
    pub invalid_messages: u64,
    /// One directive per agent, indexed by agent id.
    pub directives: FixedVec<Directive, MAX_AGENTS>,
    /// Every agent the supervisor knows to be dead (it gets no more directives:
    /// `active = 0`), with its last known position.
    pub lost: FixedVec<LostAgent, MAX_AGENTS>,
}
const _: () = assert!(core::mem::size_of::<Directive>() == 3504);
const _: () = assert!(core::mem::size_of::<DirectiveBatch>() == 903232);

impl DirectiveBatch {
    pub fn batch(&self) -> Result<BatchKind, MsgError> {
        BatchKind::from_u32(self.kind)
    }

    /// Checks the header and, for a batch of directives, every directive.
    pub fn validate(&self, n_agents: usize, n_resources: usize) -> Result<(), MsgError> {
        if self.batch()? != BatchKind::Directives {
            return Ok(());
        }
        if self.n_agents as usize != n_agents || self.directives.raw_len() != self.n_agents {
            return Err(MsgError::Count {
                field: "directives",
                count: self.directives.raw_len(),
                limit: n_agents,
            });
        }
        for (i, d) in self.directives.iter().enumerate() {
            if d.agent.index() != i {
                return Err(MsgError::Sender {
                    got: d.agent.0,
                    expected: i as u16,
                });
            }
            validate_directive(d, n_agents, n_resources)?;
            if d.cycle != self.cycle {
                return Err(MsgError::Cycle {
                    got: d.cycle,
                    expected: self.cycle,
                });
            }
        }
        count_ok(&self.lost, "lost", n_agents)?;
        for l in &self.lost {
            agent_ok(l.agent, n_agents)?;
            if !l.position.is_finite() {
                return Err(MsgError::NotFinite("lost.position"));
            }
        }
        Ok(())
    }
}

/// A directive as received: ids in range, counts within capacity, finite numbers.
pub fn validate_directive(d: &Directive, n: usize, n_resources: usize) -> Result<(), MsgError> {
    agent_ok(d.agent, n)?;
    flag(d.sch, "directive.sch")?;
    flag(d.active, "directive.active")?;
    flag(d.stalled, "directive.stalled")?;
    if d.yielding != 0 && d.yields().is_none() {
        return Err(MsgError::Value {
            field: "directive.yielding",
            value: d.yielding as u32,
        });
    }
    if !d.yield_goal.is_finite() {
        return Err(MsgError::NotFinite("directive.yield_goal"));
    }
    finite(d.tau_s, "directive.tau_s")?;
    finite(d.ip, "directive.ip")?;
    resource_ok(d.current_resource, n_resources)?;
    resource_ok(d.presumed_resource, n_resources)?;
    for &g in &d.guess_duration_s {
        finite(g, "directive.guess_duration_s")?;
    }
    count_ok(&d.hp, "directive.hp", shared_types::MAX_NEIGHBOURS)?;
    count_ok(
        &d.conflicts,
        "directive.conflicts",
        shared_types::MAX_CONFLICTS,
    )?;
    count_ok(&d.bodies, "directive.bodies", shared_types::MAX_BODIES)?;
    for b in &d.bodies {
        if !b.is_finite() {
            return Err(MsgError::NotFinite("directive.bodies"));
        }
    }
    for v in [d.hp_dropped_nearest_m, d.bodies_dropped_nearest_m] {
        if v.is_nan() || v < 0.0 {
            return Err(MsgError::NotFinite("directive.dropped_nearest_m"));
        }
    }
    for h in &d.hp {
        agent_ok(h.agent, n)?;
        resource_ok(h.resource, n_resources)?;
        finite(h.opt_s, "directive.hp.opt_s")?;
    }
    for c in &d.conflicts {
        agent_ok(c.other, n)?;
        resource_ok(c.resource, n_resources)?;
        finite(c.from_s, "directive.conflicts.from_s")?;
        finite(c.to_s, "directive.conflicts.to_s")?;
        let g = &c.guess;
        if !(g.from.is_finite() && g.to.is_finite() && g.t0_s.is_finite()) {
            return Err(MsgError::NotFinite("directive.conflicts.guess"));
        }
        finite(g.duration_s, "directive.conflicts.guess")?;
    }
    Ok(())
}

// ---------------------------------------------------------------- agent -> fleet

/// What an [`AgentMsg`] carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum AgentMsgKind {
    // 1 was "ports up": a bare wake-up of the orchestrator says it now.
    /// The agent built its planner from the setup.
    Configured = 2,
    // 3 was the agent's state for the supervisor: the tick carries every
    // state now (`FleetCommand::states`).
    /// Its presumed trajectory (step 1), for its lower-priority neighbours;
    /// `has_trajectory = 0`: it has none at this update.
    Presumed = 4,
    /// Its final trajectory (step 2) and report, for the orchestrator;
    /// `report.has_report = 0`: it was not navigating at this update.
    Final = 5,
}

impl AgentMsgKind {
    pub fn from_u32(k: u32) -> Result<Self, MsgError> {
        match k {
            2 => Ok(Self::Configured),
            4 => Ok(Self::Presumed),
            5 => Ok(Self::Final),
            _ => Err(MsgError::Kind(k)),
        }
    }
}

/// What an agent did in one update (the orchestrator's `AgentReport` as plain data).
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    FromBytes,
    IntoBytes,
    KnownLayout,
    Immutable,
)]
#[repr(C)]
pub struct FinalReport {
    /// 1 when the agent was navigating and planned (the rest is meaningful).
    pub has_report: u8,
    pub sch: u8,
    /// 1 when the safety gate refused the plan and the agent stopped.
    pub stopped: u8,
    pub missed_step1: u8,
    pub missed_step2: u8,
    pub has_arrival: u8,
    pub resource_before: ResourceId,
    pub resource: ResourceId,
    pub conflicts: u32,
    pub neighbours: u32,
    pub step1_us: u64,
    pub step2_us: u64,
    /// Dense violation of (22)-(23) of the trajectory kept, m.
    pub violation: f64,
    /// Arrival time at the resource input, s (when `has_arrival`).
    pub arrival_s: f64,
    /// Publish-to-receive latencies this agent observed in this update, ns (0: none):
    /// the tick, the directive batch, the slowest presumed trajectory.
    pub tick_latency_ns: u64,
    pub directive_latency_ns: u64,
    pub presumed_latency_ns: u64,
    /// Messages this agent dropped as invalid so far.
    pub invalid_messages: u64,
    /// 1 when step 1 searched (OPT1 solved for some candidate), 0 when every
    /// candidate's straight line was feasible as it is.
    pub searched_step1: u8,
    /// 1 when step 2 searched (OPT2 solved), 0 when the presumed trajectory
    /// was kept as it is.
    pub searched_step2: u8,
    pub reserved: [u8; 6],
    /// When step 1 and step 2 began, on the machine's monotonic clock, ns
    /// (0: the step did not run): the spans of `trace.json`.
    pub step1_start_ns: u64,
    pub step2_start_ns: u64,
}
const _: () = assert!(core::mem::size_of::<FinalReport>() == 104);

/// Agent i -> the other agents and the orchestrator, on the agent's own
/// `plan/i` service.
#[derive(
    Debug, Clone, Copy, PartialEq, ZeroCopySend, FromBytes, IntoBytes, KnownLayout, Immutable,
)]
#[repr(C)]
#[type_name("agv::AgentMsg.v4")]
pub struct AgentMsg {
    /// An [`AgentMsgKind`] as an integer.
    pub kind: u32,
    pub agent: AgentId,
    /// 1 when `trajectory` is meaningful.
    pub has_trajectory: u8,
    pub reserved: u8,
    pub cycle: u64,
    pub stamp_ns: u64,
    /// `State`: the state at `cycle`; `Final`: the state at the next update.
    pub state: AgentState,
    /// `Presumed`: the presumed trajectory; `Final`: the final one.
    pub trajectory: Trajectory,
    pub report: FinalReport,
}
const _: () = assert!(core::mem::size_of::<AgentMsg>() == 456);

impl AgentMsg {
    pub fn new(kind: AgentMsgKind, agent: AgentId, cycle: u64) -> Self {
        Self {
            kind: kind as u32,
            agent,
            has_trajectory: 0,
            reserved: 0,
            cycle,
            stamp_ns: 0,
            state: AgentState::default(),
            trajectory: Trajectory::default(),
            report: FinalReport::default(),
        }
    }

    pub fn msg(&self) -> Result<AgentMsgKind, MsgError> {
        AgentMsgKind::from_u32(self.kind)
    }

    /// Checks a message received on the service of agent `sender`.
    pub fn validate(
        &self,
        sender: AgentId,
        n_agents: usize,
        n_resources: usize,
    ) -> Result<(), MsgError> {
        let kind = self.msg()?;
        if self.agent != sender {
            return Err(MsgError::Sender {
                got: self.agent.0,
                expected: sender.0,
            });
        }
        agent_ok(self.agent, n_agents)?;
        flag(self.has_trajectory, "has_trajectory")?;
        if self.has_trajectory != 0 && !self.trajectory.is_valid() {
            return Err(MsgError::Trajectory("trajectory"));
        }
        match kind {
            AgentMsgKind::Configured | AgentMsgKind::Presumed => {}
            AgentMsgKind::Final => {
                let r = &self.report;
                for (f, name) in [
                    (r.has_report, "report.has_report"),
                    (r.sch, "report.sch"),
                    (r.stopped, "report.stopped"),
                    (r.missed_step1, "report.missed_step1"),
                    (r.missed_step2, "report.missed_step2"),
                    (r.has_arrival, "report.has_arrival"),
                    (r.searched_step1, "report.searched_step1"),
                    (r.searched_step2, "report.searched_step2"),
                ] {
                    flag(f, name)?;
                }
                if r.has_report != 0 {
                    if self.has_trajectory == 0 {
                        return Err(MsgError::Trajectory("final trajectory missing"));
                    }
                    state_ok(&self.state, n_agents, n_resources)?;
                    resource_ok(r.resource_before, n_resources)?;
                    resource_ok(r.resource, n_resources)?;
                    finite(r.violation, "report.violation")?;
                    if r.has_arrival != 0 {
                        finite(r.arrival_s, "report.arrival_s")?;
                    }
                }
            }
        }
        Ok(())
    }
}

/// The sizes of a run a received message is checked against.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunSize {
    pub agents: usize,
    /// Resources on the floor (before the setup: `MAX_RESOURCES`, or 1 for a
    /// process that must not accept any resource id it cannot know yet).
    pub resources: usize,
}

/// How a message is ordered among those of its sender: what [`CycleGate`] does
/// with it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Order {
    /// Not ordered (the setup, a stop, an announcement of lost agents).
    Any,
    /// Of update `.0`: dropped when older than the newest admitted.
    NotOlder(u64),
    /// Of update `.0`, and sent once per update (a tick): dropped unless newer
    /// than every one admitted.
    Newer(u64),
}

/// What every message of the runtime tells its receiver before it is used: is
/// it well formed for this run ([`Message::check`]), which update it belongs
/// to ([`Message::order`]), and when it was published.
pub trait Message {
    /// Checks the message against the run's sizes; `sender` is the agent that
    /// owns the service it came on, if any.
    fn check(&self, size: RunSize, sender: Option<AgentId>) -> Result<(), MsgError>;
    fn order(&self) -> Order;
    /// `CLOCK_MONOTONIC` at publication, ns.
    fn stamp_ns(&self) -> u64;
}

impl Message for FleetCommand {
    fn check(&self, size: RunSize, _: Option<AgentId>) -> Result<(), MsgError> {
        self.validate(size)
    }
    fn order(&self) -> Order {
        match self.command() {
            Ok(CommandKind::Tick) => Order::Newer(self.cycle),
            _ => Order::Any,
        }
    }
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
}

impl Message for Setup {
    fn check(&self, size: RunSize, _: Option<AgentId>) -> Result<(), MsgError> {
        self.validate(size.agents)
    }
    fn order(&self) -> Order {
        Order::Any
    }
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
}

impl Message for DirectiveBatch {
    fn check(&self, size: RunSize, _: Option<AgentId>) -> Result<(), MsgError> {
        self.validate(size.agents, size.resources)
    }
    fn order(&self) -> Order {
        Order::NotOlder(self.cycle)
    }
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
}

impl Message for AgentMsg {
    fn check(&self, size: RunSize, sender: Option<AgentId>) -> Result<(), MsgError> {
        // A plan message is only ever read from its owner's service.
        let sender = sender.unwrap_or(self.agent);
        self.validate(sender, size.agents, size.resources)
    }
    fn order(&self) -> Order {
        Order::NotOlder(self.cycle)
    }
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
}

impl CycleGate {
    /// Admits a message by its [`Order`].
    pub fn admit_order(&mut self, order: Order) -> Result<(), MsgError> {
        match order {
            Order::Any => Ok(()),
            Order::NotOlder(c) => self.admit(c),
            Order::Newer(c) => self.admit_newer(c),
        }
    }
}

/// A zeroed `T` on the heap, without a stack copy (a `DirectiveBatch` is
/// 882 KiB): for scripted links and tests that build messages outside shared
/// memory. Every message is `FromZeros` (zerocopy's derive proves the zero
/// pattern valid).
pub fn boxed_zeroed<T: FromZeros>() -> Box<T> {
    T::new_box_zeroed()
        .unwrap_or_else(|_| std::alloc::handle_alloc_error(std::alloc::Layout::new::<T>()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every message is a byte view the compiler proved (no padding, every
    /// bit pattern a value): what the bridge sends to other hosts.
    #[test]
    fn every_message_derives_the_byte_traits() {
        fn bytes<T: IntoBytes + FromBytes + KnownLayout + Immutable>() -> usize {
            core::mem::size_of::<T>()
        }
        assert_eq!(bytes::<FleetCommand>(), 44672);
        assert_eq!(bytes::<Setup>(), 36920);
        assert_eq!(bytes::<DirectiveBatch>(), 903232);
        assert_eq!(bytes::<AgentMsg>(), 456);
        let mut m = AgentMsg::new(AgentMsgKind::Final, AgentId(3), 7);
        m.trajectory.duration_s = 2.5;
        let back = AgentMsg::read_from_bytes(m.as_bytes()).expect("as long as a message");
        assert_eq!(back, m);
    }

    #[test]
    fn the_gate_drops_updates_that_go_backwards() {
        let mut g = CycleGate::default();
        assert!(g.admit(3).is_ok());
        assert!(g.admit(3).is_ok(), "several messages of one update");
        assert!(g.admit(4).is_ok());
        assert_eq!(g.admit(2), Err(MsgError::Stale { got: 2, newest: 4 }));
        assert_eq!(g.newest(), Some(4));
    }

    #[test]
    fn a_zeroed_command_is_rejected_for_its_kind() {
        let c = FleetCommand::default();
        assert_eq!(c.validate(size(4)), Err(MsgError::Kind(0)));
    }

    #[test]
    fn counts_beyond_the_fleet_are_rejected() {
        let mut c = FleetCommand {
            kind: CommandKind::Tick as u32,
            ..Default::default()
        };
        c.lost.push(AgentId(3));
        assert!(c.validate(size(4)).is_ok());
        assert!(matches!(c.validate(size(3)), Err(MsgError::AgentId { .. })));
        c.waits_s[0] = f64::NAN;
        c.n_resources = 1;
        assert_eq!(c.validate(size(4)), Err(MsgError::NotFinite("waits_s")));
    }

    fn size(agents: usize) -> RunSize {
        RunSize {
            agents,
            resources: 2,
        }
    }

    #[test]
    fn recorded_states_must_be_whole_and_in_order() {
        let ok = FleetCommand {
            kind: CommandKind::Tick as u32,
            ..Default::default()
        };
        assert!(ok.validate(size(4)).is_ok());
        let mut c = ok;
        c.states[2].position.y = f64::INFINITY;
        assert_eq!(
            c.validate(size(4)),
            Err(MsgError::NotFinite("state.position"))
        );
        let mut c = ok;
        c.states[1].agent = AgentId(2);
        assert!(matches!(c.validate(size(4)), Err(MsgError::Sender { .. })));
        let mut c = ok;
        c.states[3].resource = ResourceId(9);
        assert!(c.validate(size(4)).is_err(), "a resource of another floor");
        assert!(c.validate(size(3)).is_ok(), "beyond the fleet: unread");
    }

    #[test]
    fn an_agent_message_from_the_wrong_sender_is_rejected() {
        let m = AgentMsg::new(AgentMsgKind::Configured, AgentId(2), 0);
        assert!(m.validate(AgentId(2), 4, 1).is_ok());
        assert!(matches!(
            m.validate(AgentId(1), 4, 1),
            Err(MsgError::Sender { .. })
        ));
        let mut bad = m;
        bad.kind = 99;
        assert_eq!(bad.validate(AgentId(2), 4, 1), Err(MsgError::Kind(99)));
        let mut f = AgentMsg::new(AgentMsgKind::Final, AgentId(2), 0);
        f.report.has_report = 1;
        assert!(
            f.validate(AgentId(2), 4, 1).is_err(),
            "a report needs a trajectory"
        );
        f.has_trajectory = 1;
        f.trajectory = Trajectory::hold(shared_types::Vec2::new(1.0, 2.0), 0.0);
        f.state.agent = AgentId(2);
        assert!(f.validate(AgentId(2), 4, 1).is_ok());
        f.trajectory.duration_s = f64::INFINITY;
        assert!(f.validate(AgentId(2), 4, 1).is_err());
    }
}
