//! `orchestrator sweep`: every (agent count, seed) combination of a scenario,
//! optionally with and without the supervisor's anticipation on the same specs (the
//! comparison of the paper's section V.C), or with each solver (`--compare-solvers`:
//! PSO and PANOC on the same specs, their step times pooled side by side); writes
//! `sweep.json` (every run's summary) and `table.md` (laid out like the paper's
//! Table III, with its numbers beside ours), and `p_percent.svg`.

use std::fmt::Write as _;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use anyhow::Context;
use rayon::prelude::*;
use serde::Serialize;

use agent::solver::SolverKind;

use engines::engine::Engine;
use factory::specs::{self, Fleet};
use record::metrics::{percentiles, Percentiles};
use record::report::{self, Summary};
use record::run::{self, Silent};
use scenario::config::Scenario;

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
    /// Step 1 + step 2 of every agent report (one per navigating agent per
    /// update), us: what the solver comparison pools (empty unless the sweep
    /// compares solvers).
    #[serde(skip)]
    pub steps_us: Vec<u64>,
    /// The same, of the reports where either step searched.
    #[serde(skip)]
    pub searched_steps_us: Vec<u64>,
}

/// What a sweep runs besides each (agent count, seed) as configured.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Modes {
    /// Also without the supervisor's anticipation.
    pub anticipation: bool,
    /// With PSO and with PANOC (instead of the configured solver).
    pub solvers: bool,
}

impl Modes {
    /// Runs per (agent count, seed).
    pub fn per_combination(self) -> usize {
        if self.anticipation || self.solvers {
            2
        } else {
            1
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Sweep {
    pub scenario: String,
    pub engine: String,
    pub clock: String,
    pub agents: Vec<usize>,
    pub seeds: Vec<u64>,
    pub compared_anticipation: bool,
    pub compared_solvers: bool,
    pub runs: Vec<SweepRun>,
}

/// One row of the table: aggregates over the seeds of one agent count and mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Row {
    pub agents: usize,
    pub anticipation: bool,
    /// The solver, when the sweep compared them.
    pub solver: Option<&'static str>,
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
    modes: Modes,
    parallel: bool,
    engine_name: &str,
    clock: &str,
    make_engine: &EngineFactory<'_>,
    stop: &AtomicBool,
    on_done: &(dyn Fn(usize, usize) + Sync),
) -> anyhow::Result<Sweep> {
    // (agents, seed, anticipation, solver: None = as configured)
    let mut jobs: Vec<(usize, u64, bool, Option<SolverKind>)> = Vec::new();
    for &n in agents {
        for &seed in seeds {
            if modes.solvers {
                for kind in SolverKind::ALL {
                    jobs.push((n, seed, true, Some(kind)));
                }
                continue;
            }
            jobs.push((n, seed, true, None));
            if modes.anticipation {
                jobs.push((n, seed, false, None));
            }
        }
    }
    let total = jobs.len();
    let done = AtomicUsize::new(0);
    let one = |&(n, seed, anticipation, solver): &(usize, u64, bool, Option<SolverKind>)| -> anyhow::Result<SweepRun> {
        let mut sc = base
            .clone()
            .with_agents(n)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        if !anticipation {
            sc.params.anticipation = 0;
        }
        if let Some(kind) = solver {
            sc.set_solver(kind);
        }
        // Same specs for both modes: they depend on the seed only.
        let fleet = specs::fleet(&sc, seed);
        let mut eng = make_engine(&sc, &fleet, seed)
            .with_context(|| format!("starting the engine for {n} agents, seed {seed}"))?;
        let mut rec = run::play(&sc, &fleet, eng.as_mut(), stop, &mut Silent)?;
        let summary = report::summarize(&sc, &rec, engine_name, clock, seed, 0);
        on_done(done.fetch_add(1, Ordering::Relaxed) + 1, total);
        let (steps_us, searched_steps_us) = if solver.is_some() {
            let t = &mut rec.tally;
            (std::mem::take(&mut t.reports_us), std::mem::take(&mut t.steps_us))
        } else {
            Default::default()
        };
        Ok(SweepRun {
            agents: n,
            seed,
            anticipation,
            summary,
            steps_us,
            searched_steps_us,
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
        compared_anticipation: modes.anticipation,
        compared_solvers: modes.solvers,
        runs,
    })
}

/// One solver's runs of one agent count, pooled (`--compare-solvers`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SolverRow {
    pub agents: usize,
    pub solver: &'static str,
    pub runs: usize,
    pub p_mean: f64,
    /// Step 1 + step 2 per agent per update, every report of every run, ms.
    pub steps_ms: Percentiles,
    /// The same over the reports where either step searched.
    pub searched_steps_ms: Percentiles,
    pub collisions: usize,
    pub safety_stops: u64,
    pub incomplete: usize,
}

/// Per (agent count, solver), PSO first.
pub fn solver_rows(s: &Sweep) -> Vec<SolverRow> {
    let mut out = Vec::new();
    for &n in &s.agents {
        for kind in SolverKind::ALL {
            let runs: Vec<&SweepRun> = s
                .runs
                .iter()
                .filter(|r| r.agents == n && r.summary.solver == kind.name())
                .collect();
            if runs.is_empty() {
                continue;
            }
            let pool = |f: fn(&SweepRun) -> &Vec<u64>| {
                let v: Vec<u64> = runs.iter().flat_map(|r| f(r).iter().copied()).collect();
                percentiles(&v, 1e3)
            };
            let ps: Vec<f64> = runs
                .iter()
                .filter_map(|r| r.summary.p_percent_mean)
                .collect();
            out.push(SolverRow {
                agents: n,
                solver: kind.name(),
                runs: runs.len(),
                p_mean: ps.iter().sum::<f64>() / ps.len().max(1) as f64,
                steps_ms: pool(|r| &r.steps_us),
                searched_steps_ms: pool(|r| &r.searched_steps_us),
                collisions: runs.iter().map(|r| r.summary.collisions).sum(),
                safety_stops: runs.iter().map(|r| r.summary.safety_stops).sum(),
                incomplete: runs
                    .iter()
                    .map(|r| r.summary.agents - r.summary.completed)
                    .sum(),
            });
        }
    }
    out
}

/// Aggregates per (agent count, mode), in the sweep's order.
pub fn rows(s: &Sweep) -> Vec<Row> {
    let mut out = Vec::new();
    let mut modes: Vec<(bool, Option<&'static str>)> = vec![(true, None)];
    if s.compared_anticipation {
        modes.push((false, None));
    }
    if s.compared_solvers {
        modes = SolverKind::ALL
            .iter()
            .map(|k| (true, Some(k.name())))
            .collect();
    }
    for &n in &s.agents {
        for &(mode, solver) in &modes {
            let runs: Vec<&Summary> = s
                .runs
                .iter()
                .filter(|r| r.agents == n && r.anticipation == mode)
                .filter(|r| solver.is_none_or(|k| r.summary.solver == k))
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
                solver,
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
            match (r.anticipation, r.solver) {
                (true, Some(k)) => format!("yes ({k})"),
                (true, None) => "yes".into(),
                (false, _) => "no".into(),
            },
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
    if s.compared_solvers {
        solver_table(&mut o, s);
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

/// The solvers side by side: pooled step times, P%, and PANOC's p99 as a
/// share of PSO's.
fn solver_table(o: &mut String, s: &Sweep) {
    let rows = solver_rows(s);
    let _ = writeln!(
        o,
        "\n## Solvers side by side\n\nThe same specs (same seeds) planned by each solver, the runs one after the other. Step 1 + step 2 of the same agent and update, pooled over the runs: every report (one per navigating agent per update), and the reports where either step searched.\n"
    );
    let _ = writeln!(
        o,
        "| agents | solver | runs | P% mean | steps p50 / p99 / max ms | searched: p50 / p99 / max ms | p99 / PSO's | searched p99 / PSO's | collisions | safety stops | incomplete |"
    );
    let _ = writeln!(
        o,
        "|---:|:---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for r in &rows {
        let pso = rows
            .iter()
            .find(|p| p.agents == r.agents && p.solver == SolverKind::Pso.name());
        let ratio = |f: fn(&SolverRow) -> f64| match pso {
            Some(p) if f(p) > 0.0 => format!("{:.3}", f(r) / f(p)),
            _ => "-".into(),
        };
        let _ = writeln!(
            o,
            "| {} | {} | {} | {:.2} | {:.2} / {:.2} / {:.2} | {:.2} / {:.2} / {:.2} | {} | {} | {} | {} | {} |",
            r.agents,
            r.solver,
            r.runs,
            r.p_mean,
            r.steps_ms.p50,
            r.steps_ms.p99,
            r.steps_ms.max,
            r.searched_steps_ms.p50,
            r.searched_steps_ms.p99,
            r.searched_steps_ms.max,
            ratio(|x| x.steps_ms.p99),
            ratio(|x| x.searched_steps_ms.p99),
            r.collisions,
            r.safety_stops,
            r.incomplete
        );
    }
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
    let mut modes = vec![
        ((true, None), "with anticipation".to_string()),
        ((false, None), "without anticipation".to_string()),
    ];
    if s.compared_solvers {
        modes = SolverKind::ALL
            .iter()
            .map(|k| ((true, Some(k.name())), k.name().to_string()))
            .collect();
    }
    for ((mode, solver), name) in modes {
        let v: record::plot::PSeries = rows
            .iter()
            .filter(|r| r.anticipation == mode && r.solver == solver && r.p_mean.is_finite())
            .map(|r| (r.agents, r.p_min, r.p_mean, r.p_max))
            .collect();
        if !v.is_empty() {
            series.push((name, v));
        }
    }
    record::plot::p_percent(
        &dir.join("p_percent.svg"),
        &format!("{}: P% against agent count", s.scenario),
        &series,
    )
}
