//! Situations on the performance scenario's floor (scenario C: 30 x 33 m, Table
//! II's resources) for the benchmarks: a fleet from random starts planned with
//! Supervisor + AgentCore for a number of updates, optionally with obstacles, and
//! optionally recording every planning problem the agents solve.

#![allow(dead_code)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use agent::budget::Unlimited;
use agent::record::Recorded;
use agent::{AgentCore, SolverConfig};
use shared_types::{
    AgentId, Directive, FixedVec, JobSpec, Obstacle, PlanningParams, ResourceId, ResourceSite,
    Trajectory, Vec2, MAX_CANDIDATES,
};
use supervisor::Supervisor;

pub fn resources() -> Vec<ResourceSite> {
    [
        ((13.0, 30.0), (16.0, 30.0)),
        ((3.0, 16.0), (3.0, 19.0)),
        ((27.0, 16.0), (27.0, 19.0)),
        ((3.0, 3.0), (3.0, 6.0)),
        ((27.0, 4.0), (27.0, 7.0)),
    ]
    .iter()
    .enumerate()
    .map(|(k, &(i, o))| ResourceSite {
        reserved: [0; 7],
        id: ResourceId(k as u8),
        input: Vec2::new(i.0, i.1),
        output: Vec2::new(o.0, o.1),
    })
    .collect()
}

/// Three discs in the traffic between the resources.
pub fn obstacles() -> Vec<Obstacle> {
    [((15.0, 16.5), 1.5), ((9.0, 9.0), 1.0), ((21.0, 23.0), 1.0)]
        .iter()
        .map(|&((x, y), r)| Obstacle {
            center: Vec2::new(x, y),
            radius_m: r,
        })
        .collect()
}

/// One update's inputs for every agent, just before step 1.
pub struct Situation {
    pub agents: Vec<AgentCore>,
    pub directives: Vec<Directive>,
    pub waits: Vec<f64>,
    /// Presumed trajectories of this update, for step 2.
    pub presumed: Vec<Option<Trajectory>>,
    /// Problems solved during updates `record_from..updates` (when asked for).
    pub recorded: Vec<Recorded>,
}

/// `n` agents from random starts (seeded), planned for `updates` updates.
pub fn situation(
    n: usize,
    seed: u64,
    obstacles: &[Obstacle],
    solver: SolverConfig,
    updates: u64,
    record_from: Option<u64>,
) -> Situation {
    let params = PlanningParams::default();
    let res = resources();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut starts: Vec<Vec2> = Vec::new();
    while starts.len() < n {
        let p = Vec2::new(rng.random_range(2.0..28.0), rng.random_range(2.0..31.0));
        let clear_of_obstacles = obstacles
            .iter()
            .all(|o| o.center.dist(p) > o.radius_m + params.d_safe_m);
        if clear_of_obstacles && starts.iter().all(|q| q.dist(p) > 2.0 * params.d_safe_m) {
            starts.push(p);
        }
    }
    let specs: Vec<JobSpec> = starts
        .iter()
        .enumerate()
        .map(|(i, &p)| {
            let mut s = JobSpec {
                reserved: [0; 6],
                reserved_2: [0; 4],
                agent: AgentId(i as u16),
                start: p,
                t_init_s: 0.0,
                due_s: rng.random_range(30.0..60.0),
                candidates: FixedVec::new(),
                opt_s: [3.0; MAX_CANDIDATES],
            };
            let a = rng.random_range(0..5u8);
            s.candidates.push(ResourceId(a));
            s.candidates
                .push(ResourceId((a + rng.random_range(1..5u8)) % 5));
            s
        })
        .collect();
    let waits = vec![2.0; 5];
    let mut agents: Vec<AgentCore> = specs
        .iter()
        .map(|s| AgentCore::new(*s, params, &res, obstacles, solver, seed))
        .collect();
    for a in &mut agents {
        a.activate(&waits);
    }
    let mut sup = Supervisor::new(params, &res, n);
    let mut directives = Vec::new();
    let plan = |agents: &mut Vec<AgentCore>, directives: &[Directive]| {
        let mut presumed = vec![None; agents.len()];
        for (i, a) in agents.iter_mut().enumerate() {
            if a.active {
                a.step1(&directives[i], &waits, &mut Unlimited);
                presumed[i] = a.presumed().copied();
            }
        }
        presumed
    };
    let mut recorded = Vec::new();
    for k in 0..updates {
        if record_from == Some(k) {
            agents.iter_mut().for_each(|a| a.record_problems(true));
        }
        let states: Vec<_> = agents.iter().map(|a| a.state(k)).collect();
        sup.update(
            k,
            k as f64 * params.t_c_s,
            &states,
            &specs,
            supervisor::Published::waits(&waits),
            &[],
            &mut directives,
        );
        let presumed = plan(&mut agents, &directives);
        for (i, a) in agents.iter_mut().enumerate() {
            if a.active {
                let nb = neighbours(&directives[i], &presumed);
                a.step2(&directives[i], &waits, &nb, &mut Unlimited);
                a.advance((k + 1) as f64 * params.t_c_s);
            }
        }
        for a in &mut agents {
            recorded.extend(a.take_recorded());
        }
    }
    agents.iter_mut().for_each(|a| a.record_problems(false));
    let k = updates;
    let states: Vec<_> = agents.iter().map(|a| a.state(k)).collect();
    sup.update(
        k,
        k as f64 * params.t_c_s,
        &states,
        &specs,
        supervisor::Published::waits(&waits),
        &[],
        &mut directives,
    );
    let mut after = agents.clone();
    let presumed = plan(&mut after, &directives);
    Situation {
        agents,
        directives,
        waits,
        presumed,
        recorded,
    }
}

pub fn neighbours(d: &Directive, presumed: &[Option<Trajectory>]) -> Vec<(AgentId, Trajectory)> {
    d.hp.iter()
        .filter_map(|h| presumed[h.agent.index()].map(|t| (h.agent, t)))
        .collect()
}
