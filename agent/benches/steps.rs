//! Step 1 and step 2 compute time per agent on situations of the performance
//! scenario's floor (scenario C: 30 x 33 m, Table II's resources), at 5 and 25
//! agents. Each situation is reached by planning the fleet for 10 s (20 updates)
//! from random starts; then every agent's step 1 and step 2 of the next update are
//! timed on copies of its state. Run: `cargo bench -p agent --bench steps`.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use agent::budget::Unlimited;
use agent::{AgentCore, SolverConfig};
use shared_types::{
    AgentId, Directive, FixedVec, JobSpec, PlanningParams, ResourceId, ResourceSite, Trajectory,
    Vec2, MAX_CANDIDATES,
};
use supervisor::Supervisor;

fn resources() -> Vec<ResourceSite> {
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
        id: ResourceId(k as u8),
        input: Vec2::new(i.0, i.1),
        output: Vec2::new(o.0, o.1),
    })
    .collect()
}

/// One update's inputs for every agent, just before step 1.
struct Situation {
    agents: Vec<AgentCore>,
    directives: Vec<Directive>,
    waits: Vec<f64>,
    /// Presumed trajectories of this update, for step 2.
    presumed: Vec<Option<Trajectory>>,
}

fn situation(n: usize, seed: u64) -> Situation {
    let params = PlanningParams::default();
    let res = resources();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut starts: Vec<Vec2> = Vec::new();
    while starts.len() < n {
        let p = Vec2::new(rng.random_range(2.0..28.0), rng.random_range(2.0..31.0));
        if starts.iter().all(|q| q.dist(p) > 2.0 * params.d_safe_m) {
            starts.push(p);
        }
    }
    let specs: Vec<JobSpec> = starts
        .iter()
        .enumerate()
        .map(|(i, &p)| {
            let mut s = JobSpec {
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
        .map(|s| AgentCore::new(*s, params, &res, &[], SolverConfig::default(), seed))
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
    for k in 0..20u64 {
        let states: Vec<_> = agents.iter().map(|a| a.state(k)).collect();
        sup.update(
            k,
            k as f64 * params.t_c_s,
            &states,
            &specs,
            &waits,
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
    }
    let k = 20u64;
    let states: Vec<_> = agents.iter().map(|a| a.state(k)).collect();
    sup.update(
        k,
        k as f64 * params.t_c_s,
        &states,
        &specs,
        &waits,
        &mut directives,
    );
    let mut after = agents.clone();
    let presumed = plan(&mut after, &directives);
    Situation {
        agents,
        directives,
        waits,
        presumed,
    }
}

fn neighbours(d: &Directive, presumed: &[Option<Trajectory>]) -> Vec<(AgentId, Trajectory)> {
    d.hp.iter()
        .filter_map(|h| presumed[h.agent.index()].map(|t| (h.agent, t)))
        .collect()
}

fn bench(c: &mut Criterion) {
    for n in [5usize, 25] {
        let s = situation(n, 7);
        let active: Vec<usize> = (0..n).filter(|&i| s.agents[i].active).collect();
        let mut g = c.benchmark_group(format!("agents_{n}"));
        g.sample_size(20);
        // Step 1 of every active agent of the update, one after the other.
        g.bench_function("step1_all_agents", |b| {
            b.iter_batched(
                || s.agents.clone(),
                |mut agents| {
                    for &i in &active {
                        black_box(agents[i].step1(&s.directives[i], &s.waits, &mut Unlimited));
                    }
                },
                BatchSize::LargeInput,
            )
        });
        // Step 2 of every active agent (after its own step 1).
        let mut after1 = s.agents.clone();
        for &i in &active {
            after1[i].step1(&s.directives[i], &s.waits, &mut Unlimited);
        }
        g.bench_function("step2_all_agents", |b| {
            b.iter_batched(
                || after1.clone(),
                |mut agents| {
                    for &i in &active {
                        let nb = neighbours(&s.directives[i], &s.presumed);
                        black_box(agents[i].step2(&s.directives[i], &s.waits, &nb, &mut Unlimited));
                    }
                },
                BatchSize::LargeInput,
            )
        });
        g.finish();
        println!(
            "agents_{n}: {} active agents; divide the times above by it for the mean per agent",
            active.len()
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
