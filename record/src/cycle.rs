//! One update as recorded: what every agent reported, when the update's
//! parts happened, what M.O.R.M. published, and the positions executed over
//! it.

use engines::engine::{AgentReport, Decision, Stamps};
use shared_types::{AgentId, Trajectory, Vec2};

/// One update as recorded.
#[derive(Debug, Clone)]
pub struct CycleRecord {
    pub cycle: u64,
    pub tau_s: f64,
    pub supervisor_us: u64,
    pub cycle_us: u64,
    pub agents: Vec<AgentReport>,
    /// When the update's parts happened (monotonic clock, ns).
    pub stamps: Stamps,
    /// The orchestrator's own work on the update's output (recording, the
    /// safety checks), monotonic ns.
    pub checks_ns: (u64, u64),
    /// The waiting times M.O.R.M. published for this update, s.
    pub waits_s: Vec<f64>,
    /// Agents released onto the floor at this update.
    pub released: Vec<AgentId>,
    /// The supervisor's decisions, and the presumed trajectories seen.
    pub decisions: Vec<Decision>,
    pub presumed: Vec<(AgentId, Trajectory)>,
    /// Dead agents at rest on the floor over this update, where.
    pub resting: Vec<(AgentId, Vec2)>,
    /// Agents lost in this update.
    pub failed: Vec<AgentId>,
    /// What each navigating agent executed of its final trajectory: `[from, to)`.
    pub executed: Vec<(AgentId, f64, f64)>,
    /// A run split over hosts: this update's longest network round trip and
    /// longest latency of a message that crossed hosts, us (0: none).
    pub network_us: (u64, u64),
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ResourceChange {
    pub cycle: u64,
    pub tau_s: f64,
    pub from: u8,
    pub to: u8,
}

/// The executed positions every `dt_s` of one update `c` whose period ends at
/// `t_next` (what `RunRecord::samples` gives for it).
pub fn samples_of(
    c: &CycleRecord,
    t_next: f64,
    dt_s: f64,
) -> impl Iterator<Item = (f64, &AgentReport, Vec2)> + '_ {
    c.agents.iter().flat_map(move |a| {
        let end = a.arrival_s.unwrap_or(t_next).min(t_next);
        span_samples(a, c.tau_s, end, dt_s)
    })
}

pub(crate) fn span_samples(
    a: &AgentReport,
    from: f64,
    end: f64,
    dt_s: f64,
) -> impl Iterator<Item = (f64, &AgentReport, Vec2)> + '_ {
    let steps = ((end - from) / dt_s).round().max(0.0) as usize;
    let along = (0..steps).map(move |k| {
        let t = from + k as f64 * dt_s;
        (t, a, a.trajectory.position(t))
    });
    along.chain(a.arrival_s.map(|ta| (ta, a, a.trajectory.end())))
}
