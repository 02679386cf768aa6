//! What an engine does each update, whatever runs the supervisor and the agents:
//! the orchestrator hands it the update time, the published waiting times and the
//! agents to release, and gets back each agent's final trajectory with timings.

use shared_types::{AgentId, AgentState, JobSpec, ResourceId, Trajectory, Vec2};

/// One update's input.
#[derive(Debug, Clone, Copy)]
pub struct CycleInput<'a> {
    pub cycle: u64,
    /// Update time `tau_k`, s.
    pub tau_s: f64,
    /// The update period `T_c`, s: the next update is at `tau_k + T_c`
    /// ([`CycleInput::t_next_s`]). Carried here only, never by an engine.
    pub t_c_s: f64,
    pub waits_s: &'a [f64],
    /// Agents M.O.R.M. releases onto the floor at this update.
    pub release: &'a [AgentId],
    /// The new specs of released agents that start another leg (a shift's
    /// next operation, unload or parking: algorithm.md §10); empty otherwise.
    pub assign: &'a [JobSpec],
    /// Live agents at rest on the floor (parked), where they stand: bodies
    /// every plan avoids.
    pub resting: &'a [(AgentId, Vec2)],
    /// Which resources are down (a breakdown), by resource id; empty: none.
    pub down: &'a [bool],
}

impl CycleInput<'_> {
    /// The next update time `tau_k + T_c`, s.
    pub fn t_next_s(&self) -> f64 {
        self.tau_s + self.t_c_s
    }
}

/// What one agent did in one update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentReport {
    pub agent: AgentId,
    /// The final trajectory it follows from `tau_k`.
    pub trajectory: Trajectory,
    /// The resource it headed to at the start of the update (`cr_{i(k-1)}`).
    pub resource_before: ResourceId,
    /// The resource it heads to after this update's choice.
    pub resource: ResourceId,
    pub sch: bool,
    pub conflicts: u32,
    pub neighbours: u32,
    pub step1_us: u64,
    pub step2_us: u64,
    /// When step 1 and step 2 began, on the machine's monotonic clock, ns (0:
    /// the step did not run).
    pub step1_start_ns: u64,
    pub step2_start_ns: u64,
    /// Step 1 searched (OPT1 for some candidate); `false`: every straight line
    /// was feasible as it is.
    pub searched_step1: bool,
    /// Step 2 searched (OPT2); `false`: the presumed trajectory was kept.
    pub searched_step2: bool,
    /// Dense violation of (22)-(23) of the plan made (before the safety gate).
    pub violation: f64,
    /// The agent stopped for this period: the safety gate refused its plan, or
    /// (realtime) it missed a step.
    pub stopped: bool,
    pub missed_step1: bool,
    pub missed_step2: bool,
    /// Arrival time at the resource input, if reached before the next update.
    pub arrival_s: Option<f64>,
    /// State at the next update.
    pub state_after: AgentState,
}

/// One update's output.
#[derive(Debug, Clone, Default)]
pub struct CycleOutput {
    /// Reports of the agents that were navigating in this update.
    pub agents: Vec<AgentReport>,
    pub supervisor_us: u64,
    /// Wall time from the start of the update to the last final trajectory.
    pub cycle_us: u64,
    /// When the update's parts happened, on the monotonic clock.
    pub stamps: Stamps,
    /// Publish-to-receive latencies observed (process engine), us.
    pub latencies_us: Vec<u64>,
    /// A run split over hosts: those of `latencies_us` that crossed hosts
    /// (ticks and directives to, finals from, agents on other hosts), us.
    pub remote_latencies_us: Vec<u64>,
    /// A run split over hosts: the network round trips to the other hosts
    /// measured during this update (the bridges' echo), us.
    pub round_trips_us: Vec<u64>,
    /// Agents the engine lost (process died or fell silent) in this update.
    pub failed: Vec<AgentId>,
    /// Messages received and dropped as invalid.
    pub invalid_messages: u64,
    /// The supervisor is gone: no agent can plan any more, the run ends.
    pub supervisor_lost: bool,
    /// The run's shared memory is gone: no process can reach another, the run ends.
    pub shared_memory_lost: bool,
    /// What did not fit in this update's directives (docs/safety.md).
    pub dropped: Dropped,
    /// What the supervisor decided for each navigating agent (the run log).
    pub decisions: Vec<Decision>,
    /// The presumed trajectories of step 1 that were seen (the run log).
    pub presumed: Vec<(AgentId, Trajectory)>,
}

/// The supervisor's decision for one agent in one update.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub agent: AgentId,
    /// Position in the priority order, 0 = highest.
    pub rank: u16,
    /// Scheduling permission: may choose its resource now.
    pub sch: bool,
    /// The agents it is in scheduling conflict with.
    pub conflicts: Vec<AgentId>,
    /// Its higher-priority neighbours (whose presumed trajectories it avoids).
    pub hp: Vec<AgentId>,
    /// The liveness rule (docs/liveness.md): stalled, and why it gives way.
    pub stalled: bool,
    pub yielding: Option<shared_types::Yield>,
    /// Where it gives way to (meaningful when `yielding` is some).
    pub yield_goal: shared_types::Vec2,
}

impl Decision {
    /// The decisions of the active directives.
    pub fn of(directives: &[shared_types::Directive]) -> Vec<Decision> {
        directives
            .iter()
            .filter(|d| d.active != 0)
            .map(|d| Decision {
                agent: d.agent,
                rank: d.rank,
                sch: d.sch != 0,
                conflicts: d.conflicts.iter().map(|c| c.other).collect(),
                hp: d.hp.iter().map(|h| h.agent).collect(),
                stalled: d.stalled != 0,
                yielding: d.yields(),
                yield_goal: d.yield_goal,
            })
            .collect()
    }
}

/// When an update's parts happened, on the machine's monotonic clock
/// (`wire::monotonic_ns`, shared by every process), ns; 0 where unknown.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stamps {
    /// The tick: the update began.
    pub tick_ns: u64,
    /// The last final trajectory arrived.
    pub end_ns: u64,
    pub supervisor_start_ns: u64,
    /// The realtime clock's step deadlines (0 in lockstep).
    pub step1_deadline_ns: u64,
    pub step2_deadline_ns: u64,
}

/// Entries the supervisor could not fit in directives, summed over an update.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Dropped {
    pub conflicts: u64,
    pub neighbours: u64,
    pub bodies: u64,
}

impl Dropped {
    /// The sums over a set of directives.
    pub fn of(directives: &[shared_types::Directive]) -> Self {
        let mut d = Self::default();
        for x in directives {
            d.conflicts += x.conflicts_dropped as u64;
            d.neighbours += x.hp_dropped as u64;
            d.bodies += x.bodies_dropped as u64;
        }
        d
    }

    pub fn add(&mut self, o: Dropped) {
        self.conflicts += o.conflicts;
        self.neighbours += o.neighbours;
        self.bodies += o.bodies;
    }
}

pub trait Engine {
    fn name(&self) -> &'static str;
    fn cycle(&mut self, input: &CycleInput<'_>) -> anyhow::Result<CycleOutput>;
    /// The injected faults carried out so far.
    fn injected(&self) -> Vec<crate::inject::Fault> {
        Vec::new()
    }
    /// How long the fleet took to start: spawn to every process configured
    /// (`None`: nothing to start, in-process).
    fn startup(&self) -> Option<std::time::Duration> {
        None
    }
    /// Stops every part of the fleet; idempotent.
    fn shutdown(&mut self) -> anyhow::Result<()>;
}
