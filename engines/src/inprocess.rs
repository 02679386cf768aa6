//! The reference engine: supervisor and agents as library calls in one process,
//! agents in parallel with rayon. Results do not depend on thread scheduling: each
//! agent's computation reads only the update's inputs and its own seeded RNG.

use rayon::prelude::*;

use agent::budget::Budget;
use agent::AgentCore;
use shared_types::{AgentState, Directive, Trajectory};
use supervisor::Supervisor;
use wire::monotonic_ns;

use crate::engine::{AgentReport, CycleInput, CycleOutput, Engine};
use factory::specs::Fleet;
use scenario::config::Scenario;

pub struct InProcess {
    supervisor: Supervisor,
    agents: Vec<AgentCore>,
    specs: Vec<shared_types::JobSpec>,
    directives: Vec<Directive>,
    wall_budget_ms: Option<f64>,
}

impl InProcess {
    pub fn new(sc: &Scenario, fleet: &Fleet, run_seed: u64) -> Self {
        let agents = fleet
            .specs
            .iter()
            .map(|s| {
                AgentCore::new(
                    *s,
                    sc.params,
                    &sc.resources,
                    &sc.obstacles,
                    sc.solver,
                    run_seed,
                )
            })
            .collect();
        Self {
            supervisor: {
                let mut s = Supervisor::new(sc.params, &sc.resources, fleet.specs.len());
                s.set_floor(&sc.passages, &sc.obstacles);
                s
            },
            agents,
            specs: fleet.specs.clone(),
            directives: Vec::new(),
            wall_budget_ms: sc.wall_budget_ms,
        }
    }
}

/// The solver's wall budget of one step, as the agent process has it.
fn budget(ms: Option<f64>) -> Box<dyn Budget> {
    nodes::budget::step_budget(ms, None, wire::monotonic_ns)
}

impl InProcess {
    /// The supervisor's update on the agents' states: when it started and
    /// how long it took, us.
    fn supervise(&mut self, input: &CycleInput<'_>, states: &[AgentState]) -> (u64, u64) {
        let resting: Vec<_> = input.resting.iter().map(|&(_, q)| q).collect();
        let supervisor_start_ns = monotonic_ns();
        self.supervisor.update(
            input.cycle,
            input.tau_s,
            states,
            &self.specs,
            supervisor::Published {
                waits_s: input.waits_s,
                down: input.down,
            },
            &resting,
            &mut self.directives,
        );
        let supervisor_us = monotonic_ns().saturating_sub(supervisor_start_ns) / 1000;
        (supervisor_start_ns, supervisor_us)
    }

    /// The update's new jobs and releases, given to the agents.
    fn admit(&mut self, input: &CycleInput<'_>) {
        for spec in input.assign {
            if let Some(a) = self.agents.get_mut(spec.agent.index()) {
                a.assign(*spec);
                self.specs[spec.agent.index()] = *spec;
            }
        }
        for id in input.release {
            if let Some(a) = self.agents.get_mut(id.index()) {
                a.activate(input.waits_s);
            }
        }
    }
}

impl Engine for InProcess {
    fn name(&self) -> &'static str {
        "inprocess"
    }

    fn cycle(&mut self, input: &CycleInput<'_>) -> anyhow::Result<CycleOutput> {
        let tick_ns = monotonic_ns();
        self.admit(input);
        let states: Vec<_> = self.agents.iter().map(|a| a.state(input.cycle)).collect();
        let (supervisor_start_ns, supervisor_us) = self.supervise(input, &states);

        let directives = &self.directives;
        let states = &states;
        let waits = input.waits_s;
        let wall = self.wall_budget_ms;
        // Step 1, every active agent in parallel.
        let step1: Vec<Option<Step1Done>> = self
            .agents
            .par_iter_mut()
            .map(|a| {
                let d = &directives[a.id.index()];
                if !a.active || d.active == 0 {
                    return None;
                }
                let start_ns = monotonic_ns();
                let r = a.step1(d, waits, budget(wall).as_mut());
                Some(Step1Done {
                    start_ns,
                    us: monotonic_ns().saturating_sub(start_ns) / 1000,
                    conflicts: r.conflicts as u32,
                    sch: d.sch != 0,
                    searched: r.solves > 0,
                })
            })
            .collect();
        // Exchange: presumed trajectories by agent id.
        let presumed: Vec<Option<Trajectory>> = self
            .agents
            .iter()
            .zip(&step1)
            .map(|(a, s)| s.and(a.presumed().copied()))
            .collect();
        let presumed_seen: Vec<(shared_types::AgentId, Trajectory)> = self
            .agents
            .iter()
            .zip(&presumed)
            .filter_map(|(a, p)| p.map(|t| (a.id, t)))
            .collect();
        // Step 2.
        let t_next = input.t_next_s();
        let reports: Vec<Option<AgentReport>> = self
            .agents
            .par_iter_mut()
            .zip(step1.par_iter())
            .map(|(a, s1)| {
                let s1 = (*s1)?;
                let resource_before = states[a.id.index()].resource;
                let d = &directives[a.id.index()];
                let neighbours: Vec<(shared_types::AgentId, Trajectory)> =
                    d.hp.iter()
                        .filter_map(|h| {
                            presumed
                                .get(h.agent.index())
                                .copied()
                                .flatten()
                                .map(|t| (h.agent, t))
                        })
                        .collect();
                let step2_start_ns = monotonic_ns();
                let r = a.step2(d, waits, &neighbours, budget(wall).as_mut());
                let step2_us = monotonic_ns().saturating_sub(step2_start_ns) / 1000;
                let arrival_s = a.advance(t_next);
                Some(AgentReport {
                    agent: a.id,
                    trajectory: r.plan.trajectory,
                    resource_before,
                    resource: a.resource,
                    sch: s1.sch,
                    conflicts: s1.conflicts,
                    neighbours: r.neighbours as u32,
                    step1_us: s1.us,
                    step2_us,
                    step1_start_ns: s1.start_ns,
                    step2_start_ns,
                    searched_step1: s1.searched,
                    searched_step2: r.searched,
                    violation: r.violation,
                    stopped: r.stopped.is_some(),
                    missed_step1: false,
                    missed_step2: false,
                    arrival_s,
                    state_after: a.state(input.cycle + 1),
                })
            })
            .collect();
        let end_ns = monotonic_ns();
        Ok(CycleOutput {
            agents: reports.into_iter().flatten().collect(),
            supervisor_us,
            dropped: crate::engine::Dropped::of(&self.directives),
            decisions: crate::engine::Decision::of(&self.directives),
            presumed: presumed_seen,
            cycle_us: end_ns.saturating_sub(tick_ns) / 1000,
            stamps: crate::engine::Stamps {
                tick_ns,
                end_ns,
                supervisor_start_ns,
                ..Default::default()
            },
            ..Default::default()
        })
    }

    fn shutdown(&mut self) -> anyhow::Result<()> {
        Ok(())
    }
}

/// What step 1 of one agent left for step 2 and the report.
#[derive(Debug, Clone, Copy)]
struct Step1Done {
    start_ns: u64,
    us: u64,
    conflicts: u32,
    sch: bool,
    searched: bool,
}
