//! `orchestrator sweep`: every (agent count, seed) combination of a scenario,
//! optionally with and without the supervisor's anticipation on the same specs (the
//! comparison of the paper's section V.C); writes `sweep.json` (every run's summary)
//! and `table.md` (laid out like the paper's Table III, with its numbers beside
//! ours), and `p_percent.svg`.

use std::fmt::Write as _;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use anyhow::Context;
use rayon::prelude::*;
use serde::Serialize;

use crate::config::Scenario;
use crate::engine::Engine;
use crate::report::{self, Summary};
use crate::run::{self, Silent};
use crate::specs::{self, Fleet};

/// The paper's Table III: agents, P% min/mean/max, step 1 max s (conflicts), step 2
/// max s (neighbours).
pub const PAPER_TABLE_III: [(usize, [f64; 3], f64, u32, f64, u32); 5] = [
    (5, [96.5, 97.9, 99.3], 1.49, 3, 1.12, 2),
    (10, [86.5, 91.3, 95.4], 1.82, 3, 1.18, 2),
    (15, [76.8, 81.6, 85.3], 2.56, 5, 1.30, 3),
    (20, [71.9, 79.6, 81.9], 2.64, 6, 1.38, 4),
    (25, [58.6, 64.2, 69.8], 2.66, 6, 1.41, 4),
];

/// The paper's 13-agent comparison (section V.C): P% with and without anticipation.
pub const PAPER_ANTICIPATION_13: (f64, f64) = (77.80, 69.24);

#[derive(Debug, Clone, Serialize)]
pub struct SweepRun {
    pub agents: usize,
    pub seed: u64,
    pub anticipation: bool,
    pub summary: Summary,
}

#[derive(Debug, Clone, Serialize)]
pub struct Sweep {
    pub scenario: String,
    pub engine: String,
    pub clock: String,
    pub agents: Vec<usize>,
    pub seeds: Vec<u64>,
    pub compared_anticipation: bool,
    pub runs: Vec<SweepRun>,
}

/// One row of the table: aggregates over the seeds of one agent count and mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Row {
    pub agents: usize,
    pub anticipation: bool,
    pub runs: usize,
    pub p_min: f64,
    pub p_mean: f64,
    pub p_max: f64,
    pub step1_max_ms: f64,
    pub max_conflicts: u32,
    pub step2_max_ms: f64,
    pub max_neighbours: u32,
    pub collisions: usize,
    pub deadline_misses: u64,
    pub late: usize,
    pub incomplete: usize,
}

/// Builds an engine for one run (the CLI decides which).
pub type EngineFactory<'a> =
    dyn Fn(&Scenario, &Fleet, u64) -> anyhow::Result<Box<dyn Engine>> + Sync + 'a;

#[allow(clippy::too_many_arguments)]
pub fn sweep(
    base: &Scenario,
    agents: &[usize],
    seeds: &[u64],
    compare_anticipation: bool,
    parallel: bool,
    engine_name: &str,
    clock: &str,
    make_engine: &EngineFactory<'_>,
    stop: &AtomicBool,
    on_done: &(dyn Fn(usize, usize) + Sync),
) -> anyhow::Result<Sweep> {
    let mut jobs = Vec::new();
    for &n in agents {
        for &seed in seeds {
            jobs.push((n, seed, true));
            if compare_anticipation {
                jobs.push((n, seed, false));
            }
        }
    }
    let total = jobs.len();
    let done = AtomicUsize::new(0);
    let one = |&(n, seed, anticipation): &(usize, u64, bool)| -> anyhow::Result<SweepRun> {
        let mut sc = base
            .clone()
            .with_agents(n)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        if !anticipation {
            sc.params.anticipation = 0;
        }
        // Same specs for both modes: they depend on the seed only.
        let fleet = specs::fleet(&sc, seed);
        let mut eng = make_engine(&sc, &fleet, seed)
            .with_context(|| format!("starting the engine for {n} agents, seed {seed}"))?;
        let rec = run::play(&sc, &fleet, eng.as_mut(), stop, &mut Silent)?;
        let summary = report::summarize(&sc, &rec, engine_name, clock, seed, 0);
        on_done(done.fetch_add(1, Ordering::Relaxed) + 1, total);
        Ok(SweepRun {
            agents: n,
            seed,
            anticipation,
            summary,
        })
    };
    let runs: Vec<SweepRun> = if parallel {
        jobs.par_iter().map(one).collect::<anyhow::Result<_>>()?
    } else {
        jobs.iter().map(one).collect::<anyhow::Result<_>>()?
    };
    Ok(Sweep {
        scenario: base.name.clone(),
        engine: engine_name.to_string(),
        clock: clock.to_string(),
        agents: agents.to_vec(),
        seeds: seeds.to_vec(),
        compared_anticipation: compare_anticipation,
        runs,
    })
}

/// Aggregates per (agent count, mode), in the sweep's order.
pub fn rows(s: &Sweep) -> Vec<Row> {
    let mut out = Vec::new();
    let modes: &[bool] = if s.compared_anticipation {
        &[true, false]
    } else {
        &[true]
    };
    for &n in &s.agents {
        for &mode in modes {
            let runs: Vec<&Summary> = s
                .runs
                .iter()
                .filter(|r| r.agents == n && r.anticipation == mode)
                .map(|r| &r.summary)
                .collect();
            if runs.is_empty() {
                continue;
            }
            let ps: Vec<f64> = runs.iter().filter_map(|r| r.p_percent_mean).collect();
            let mean = if ps.is_empty() {
                f64::NAN
            } else {
                ps.iter().sum::<f64>() / ps.len() as f64
            };
            out.push(Row {
                agents: n,
                anticipation: mode,
                runs: runs.len(),
                p_min: ps.iter().copied().fold(f64::INFINITY, f64::min),
                p_mean: mean,
                p_max: ps.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                step1_max_ms: runs.iter().map(|r| r.step1_ms.max).fold(0.0, f64::max),
                max_conflicts: runs
                    .iter()
                    .map(|r| r.max_conflicts_step1)
                    .max()
                    .unwrap_or(0),
                step2_max_ms: runs.iter().map(|r| r.step2_ms.max).fold(0.0, f64::max),
                max_neighbours: runs
                    .iter()
                    .map(|r| r.max_neighbours_step2)
                    .max()
                    .unwrap_or(0),
                collisions: runs.iter().map(|r| r.collisions).sum(),
                deadline_misses: runs.iter().map(|r| r.deadline_misses).sum(),
                late: runs.iter().map(|r| r.late).sum(),
                incomplete: runs.iter().map(|r| r.agents - r.completed).sum(),
            });
        }
    }
    out
}

/// `table.md`.
pub fn table(s: &Sweep) -> String {
    let rows = rows(s);
    let mut o = String::new();
    let _ = writeln!(
        o,
        "# Sweep: {} ({} engine, {} clock), seeds {:?}\n",
        s.scenario, s.engine, s.clock, s.seeds
    );
    let _ = writeln!(
        o,
        "Global performance P% over the seeds (min / mean / max of each run's mean P%), and the maximum compute time per agent per update with, in parentheses, the maximum number of conflicts (step 1) and of neighbours (step 2), as in the paper's Table III. Paper: Matlab, PSO.\n"
    );
    let _ = writeln!(
        o,
        "| agents | anticipation | runs | P% min | P% mean | P% max | paper P% min / mean / max | step 1 max | paper step 1 | step 2 max | paper step 2 | collisions | deadline misses | late | incomplete |"
    );
    let _ = writeln!(
        o,
        "|---:|:---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for r in &rows {
        let paper = PAPER_TABLE_III.iter().find(|p| p.0 == r.agents);
        let (pp, p1, p2) = match paper {
            Some(p) if r.anticipation => (
                format!("{:.1} / {:.1} / {:.1}", p.1[0], p.1[1], p.1[2]),
                format!("{:.2} s ({})", p.2, p.3),
                format!("{:.2} s ({})", p.4, p.5),
            ),
            _ => ("-".into(), "-".into(), "-".into()),
        };
        let _ = writeln!(
            o,
            "| {} | {} | {} | {:.1} | {:.1} | {:.1} | {} | {:.1} ms ({}) | {} | {:.1} ms ({}) | {} | {} | {} | {} | {} |",
            r.agents,
            if r.anticipation { "yes" } else { "no" },
            r.runs,
            r.p_min,
            r.p_mean,
            r.p_max,
            pp,
            r.step1_max_ms,
            r.max_conflicts,
            p1,
            r.step2_max_ms,
            r.max_neighbours,
            p2,
            r.collisions,
            r.deadline_misses,
            r.late,
            r.incomplete
        );
    }
    if s.compared_anticipation {
        let _ = writeln!(
            o,
            "\n## Anticipation (section V.C)\n\nSame specs (same seeds) with and without the supervisor's global conflict detection. Paper, 13 agents: {:.2} with, {:.2} without.\n",
            PAPER_ANTICIPATION_13.0, PAPER_ANTICIPATION_13.1
        );
        let _ = writeln!(
            o,
            "| agents | P% mean with | P% mean without | difference |"
        );
        let _ = writeln!(o, "|---:|---:|---:|---:|");
        for &n in &s.agents {
            let with = rows.iter().find(|r| r.agents == n && r.anticipation);
            let without = rows.iter().find(|r| r.agents == n && !r.anticipation);
            if let (Some(a), Some(b)) = (with, without) {
                let _ = writeln!(
                    o,
                    "| {} | {:.2} | {:.2} | {:+.2} |",
                    n,
                    a.p_mean,
                    b.p_mean,
                    a.p_mean - b.p_mean
                );
            }
        }
    }
    o
}

/// Writes `sweep.json`, `table.md` and `p_percent.svg` into `dir`.
pub fn write(dir: &Path, s: &Sweep) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let json = serde_json::to_string_pretty(s).context("serializing the sweep")?;
    std::fs::write(dir.join("sweep.json"), json + "\n")
        .with_context(|| format!("writing {}", dir.join("sweep.json").display()))?;
    std::fs::write(dir.join("table.md"), table(s))
        .with_context(|| format!("writing {}", dir.join("table.md").display()))?;
    let rows = rows(s);
    let mut series = Vec::new();
    for (mode, name) in [(true, "with anticipation"), (false, "without anticipation")] {
        let v: crate::plot::PSeries = rows
            .iter()
            .filter(|r| r.anticipation == mode && r.p_mean.is_finite())
            .map(|r| (r.agents, r.p_min, r.p_mean, r.p_max))
            .collect();
        if !v.is_empty() {
            series.push((name.to_string(), v));
        }
    }
    crate::plot::p_percent(
        &dir.join("p_percent.svg"),
        &format!("{}: P% against agent count", s.scenario),
        &series,
    )
}
