//! PSO and PANOC side by side on the same recorded planning problems.
//!
//! Fleets of 5, 25 and 100 agents on the performance floor (and 25 agents with
//! three obstacles) are planned with PSO for 10 s (20 updates) from random
//! starts; every OPT1 and OPT2 problem of updates 10-19 (5 agents: of all 20
//! updates, over ten fleets, seeds 7-16; the others: seed 7) is recorded (inputs,
//! generator state, warm start) and then solved again by each solver, one after
//! the other, with no wall-clock budget. Per group: per-solve time p50/p99/max,
//! share of feasible results (Deb's rules' violation 0), and on the problems both
//! solved feasibly, the mean objective and the share where PANOC's is at most
//! PSO's, and the share of PANOC solves where PSO ran too (the OPT2 rescue).
//! A third row solves every problem with PSO again from other random numbers:
//! the share where PSO itself, with other draws, is at most PSO's cost is what
//! "at most PSO's" can mean against a stochastic search.
//! Prints a markdown table (docs/performance.md, "## Solvers").
//!
//! Run: `cargo bench -p agent --bench solvers` (`SOLVER_BENCH_SETS=5,25` to
//! pick sets: 5, 25, 100, 25o; `SOLVER_BENCH_DUMP=1` lists every problem's
//! result on stderr).

mod common;

use std::time::Instant;

use agent::budget::Unlimited;
use agent::record::{Inputs, Recorded};
use agent::score::{Score, FEASIBLE_TOL};
use agent::solver::{SolverKind, Workspace};
use agent::SolverConfig;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

struct Outcome {
    ms: f64,
    score: Score,
    iterations: u32,
    evaluations: u32,
    rescued: bool,
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i]
}

fn feasible(s: &Score) -> bool {
    s.violation <= FEASIBLE_TOL
}

/// The rows of a table: PSO, PANOC, and PSO again from other random numbers
/// (the same swarm on the same problem, another generator state): how often a
/// solver as good as PSO, differing only in its draws, is at most PSO's cost.
const ROWS: [(&str, SolverKind); 3] = [
    ("pso", SolverKind::Pso),
    ("panoc", SolverKind::Panoc),
    ("pso, other draws", SolverKind::Pso),
];

/// One table row per solver for the problems `idx`; "<= PSO" on the problems
/// both that row's solver and PSO solved feasibly (the mean objectives of the
/// PSO and PANOC rows on those both of them solved, as before).
fn rows(set: &str, group: &str, idx: &[usize], res: &[Vec<Outcome>; 3]) {
    if idx.is_empty() {
        return;
    }
    let both = |k: usize| -> Vec<usize> {
        idx.iter()
            .copied()
            .filter(|&i| feasible(&res[0][i].score) && feasible(&res[k][i].score))
            .collect()
    };
    for (k, (name, _)) in ROWS.iter().enumerate() {
        let pair = both(k.max(1));
        let mut t: Vec<f64> = idx.iter().map(|&i| res[k][i].ms).collect();
        t.sort_by(f64::total_cmp);
        let feas = idx.iter().filter(|&&i| feasible(&res[k][i].score)).count();
        let mean_obj = if pair.is_empty() {
            f64::NAN
        } else {
            pair.iter().map(|&i| res[k][i].score.objective).sum::<f64>() / pair.len() as f64
        };
        let better = pair
            .iter()
            .filter(|&&i| res[k][i].score.objective <= res[0][i].score.objective + 1e-9)
            .count();
        let better_col = if k > 0 && !pair.is_empty() {
            format!("{:.0}%", 100.0 * better as f64 / pair.len() as f64)
        } else {
            String::new()
        };
        let rescued = idx.iter().filter(|&&i| res[k][i].rescued).count();
        let rescued_col = if k == 1 {
            format!("{:.1}%", 100.0 * rescued as f64 / idx.len() as f64)
        } else {
            String::new()
        };
        println!(
            "| {set} | {group} | {} | {name} | {:.2} | {:.2} | {:.2} | {:.1}% | {:.3} | {better_col} | {rescued_col} |",
            idx.len(),
            percentile(&t, 0.5),
            percentile(&t, 0.99),
            t.last().copied().unwrap_or(f64::NAN),
            100.0 * feas as f64 / idx.len() as f64,
            mean_obj,
        );
    }
}

fn main() {
    let wanted = std::env::var("SOLVER_BENCH_SETS").unwrap_or_else(|_| "5,25,100,25o".into());
    // (name, agents, obstacles, seeds, first recorded update, key)
    let sets: Vec<(&str, usize, bool, std::ops::Range<u64>, u64)> = [
        ("5 agents", 5, false, 7..17, 0, "5"),
        ("25 agents", 25, false, 7..8, 10, "25"),
        ("100 agents", 100, false, 7..8, 10, "100"),
        ("25 agents, obstacles", 25, true, 7..8, 10, "25o"),
    ]
    .into_iter()
    .filter(|s| wanted.split(',').any(|w| w.trim() == s.5))
    .map(|s| (s.0, s.1, s.2, s.3, s.4))
    .collect();
    println!("| situations | problems | n | solver | p50 ms | p99 ms | max ms | feasible | mean objective (both feasible) | <= PSO | PSO rescue |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for (name, n, with_obstacles, seeds, record_from) in sets {
        let obstacles = if with_obstacles {
            common::obstacles()
        } else {
            Vec::new()
        };
        let t = Instant::now();
        let mut recorded: Vec<Recorded> = Vec::new();
        for seed in seeds {
            let s = common::situation(
                n,
                seed,
                &obstacles,
                SolverConfig::default(),
                20,
                Some(record_from),
            );
            recorded.extend(s.recorded);
        }
        eprintln!(
            "{name}: {} problems recorded in {:.1} s",
            recorded.len(),
            t.elapsed().as_secs_f64()
        );
        let mut res: [Vec<Outcome>; 3] = [Vec::new(), Vec::new(), Vec::new()];
        for (k, (_, kind)) in ROWS.into_iter().enumerate() {
            let cfg = SolverConfig {
                kind,
                ..SolverConfig::default()
            };
            let mut work = Workspace::default();
            for (i, rec) in recorded.iter().enumerate() {
                let mut other;
                let rec = if k == 2 {
                    other = rec.clone();
                    other.rng = ChaCha8Rng::seed_from_u64(0x07e5_5eed ^ i as u64);
                    &other
                } else {
                    rec
                };
                let t = Instant::now();
                let plan = rec.solve(&mut work, &cfg, &mut Unlimited);
                let ms = t.elapsed().as_secs_f64() * 1e3;
                res[k].push(Outcome {
                    ms,
                    score: plan.score,
                    iterations: plan.stats.iterations,
                    evaluations: plan.stats.evaluations,
                    rescued: plan.stats.rescued,
                });
            }
        }
        if std::env::var("SOLVER_BENCH_DUMP").is_ok() {
            for (i, rec) in recorded.iter().enumerate() {
                let (a, b) = (&res[0][i], &res[1][i]);
                eprintln!(
                    "{i} step{} pso {:.3}/{:.2e} {:.2}ms panoc {:.3}/{:.2e} {:.2}ms it {} ev {}",
                    rec.step(),
                    a.score.objective,
                    a.score.violation,
                    a.ms,
                    b.score.objective,
                    b.score.violation,
                    b.ms,
                    b.iterations,
                    b.evaluations
                );
            }
        }
        let step1: Vec<usize> = (0..recorded.len())
            .filter(|&i| recorded[i].step() == 1)
            .collect();
        let crossing: Vec<usize> = step1
            .iter()
            .copied()
            .filter(|&i| matches!(&recorded[i].inputs, Inputs::Opt1 { conflicts, .. } if !conflicts.is_empty()))
            .collect();
        let near_obstacle: Vec<usize> = step1
            .iter()
            .copied()
            .filter(|&i| matches!(&recorded[i].inputs, Inputs::Opt1 { obstacles, .. } if !obstacles.is_empty()))
            .collect();
        let step2: Vec<usize> = (0..recorded.len())
            .filter(|&i| recorded[i].step() == 2)
            .collect();
        rows(name, "OPT1 all", &step1, &res);
        rows(name, "OPT1 with conflicts", &crossing, &res);
        if with_obstacles {
            rows(name, "OPT1 near obstacles", &near_obstacle, &res);
        }
        rows(name, "OPT2 all", &step2, &res);
    }
}
