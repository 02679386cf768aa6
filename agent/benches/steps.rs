//! Step 1 and step 2 compute time per agent on situations of the performance
//! scenario's floor (scenario C: 30 x 33 m, Table II's resources), at 5 and 25
//! agents, with each solver. Each situation is reached by planning the fleet for
//! 2 s (4 updates) from random starts, so that every agent is still navigating
//! and conflicts are live; then every agent's step 1 and step 2 of the next update
//! are timed on copies of its state. Run: `cargo bench -p agent --bench steps`.

mod common;

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};

use agent::budget::Unlimited;
use agent::solver::SolverKind;
use agent::SolverConfig;
use common::{neighbours, situation};

fn bench(c: &mut Criterion) {
    for (n, kind) in [5usize, 25]
        .into_iter()
        .flat_map(|n| [SolverKind::Pso, SolverKind::Panoc].map(|k| (n, k)))
    {
        let solver = SolverConfig {
            kind,
            ..SolverConfig::default()
        };
        let s = situation(n, 7, &[], solver, 4, None);
        let active: Vec<usize> = (0..n).filter(|&i| s.agents[i].active).collect();
        let mut g = c.benchmark_group(format!("agents_{n}_{}", kind.name()));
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
        let conflicts: usize = active
            .iter()
            .map(|&i| s.directives[i].conflicts.len())
            .sum();
        let hp: usize = active.iter().map(|&i| s.directives[i].hp.len()).sum();
        println!(
            "agents_{n}_{}: {} active agents ({conflicts} conflicts, {hp} higher-priority neighbours in all); divide the times above by it for the mean per agent",
            kind.name(),
            active.len()
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
