//! `orchestrator stress`: the safety stress suite (docs/safety.md). Generates
//! random factory layouts of several kinds, random job specs on them, and plays
//! each case to the end on an engine, a clock and a solver drawn for it, with and
//! without injected faults; every executed segment is checked densely for
//! separation, obstacle margins and the floor (`run::play`). Every case is
//! written as a config file with the command that reruns it.
//!
//! Case `i` of seed `S` depends on `(S, i)` only, so `--first i --runs 1`
//! replays it.

// The doc comments of the clap arguments below are `--help` text, not rustdoc:
// `<seed>` there is a placeholder, not an HTML tag.
#![allow(rustdoc::invalid_html_tags)]

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;

use anyhow::Context;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

use engines::inject;
use engines::launch::{self, ClockKind, EngineKind};
use factory::specs;
use record::report::{self, Summary};
use record::run::{self, Ending, Silent};
use scenario::config::{self, Scenario};

/// Layout kinds of the generator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// Two rows of machines facing each other across an aisle, pillars behind.
    Rows,
    /// Machine cells: groups of three machines around a walled centre.
    Cells,
    /// An open floor with a grid of pillars, machines on the walls.
    Pillars,
    /// Machines on a circle, every agent bound for the far side (RVO2/ORCA's
    /// antipodal test).
    Circle,
    /// Two halls joined by a narrow corridor between walls of discs.
    Corridor,
    /// Two halls joined by a corridor 2-3 d_safe wide (one agent at a time),
    /// declared a one-way passage; head-on traffic through it.
    Narrow,
    /// Dead-end alcoves off a hall, a machine at the back of each (in and
    /// out the same way), machines on the opposite wall.
    Alcove,
    /// Machines whose inputs and outputs lie on the floor's edge (1 mm inside
    /// the body's margin, the closest `check` allows), two in corners.
    Edge,
    /// A `corridor` or `narrow` layout with an agent killed inside its
    /// corridor (processes, lockstep): the others go round the body, or the
    /// run proves they cannot.
    Deadpass,
}

impl Kind {
    pub const ALL: [Kind; 9] = [
        Kind::Rows,
        Kind::Cells,
        Kind::Pillars,
        Kind::Circle,
        Kind::Corridor,
        Kind::Narrow,
        Kind::Alcove,
        Kind::Edge,
        Kind::Deadpass,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Kind::Rows => "rows",
            Kind::Cells => "cells",
            Kind::Pillars => "pillars",
            Kind::Circle => "circle",
            Kind::Corridor => "corridor",
            Kind::Narrow => "narrow",
            Kind::Alcove => "alcove",
            Kind::Edge => "edge",
            Kind::Deadpass => "deadpass",
        }
    }
}

/// What a case injects (processes engine only).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum FaultKind {
    None,
    Kill,
    Stall,
    /// A kill of the first agent found inside the layout's corridor: a
    /// lockstep run without the fault finds who and when (the engines agree
    /// step for step), then the case is played with that kill.
    KillInPassage,
}

/// Everything drawn for one case.
#[derive(Debug, Clone, Serialize)]
pub struct Case {
    pub index: u64,
    pub kind: Kind,
    pub agents: usize,
    pub d_safe_m: f64,
    pub solver: String,
    pub engine: String,
    pub clock: String,
    pub fault: FaultKind,
    /// `--inject` values.
    pub inject: Vec<String>,
    pub seed: u64,
    /// The config file of the case.
    pub config: PathBuf,
    /// The command that reruns it.
    pub command: String,
    /// The corridor a `KillInPassage` kills in (min x, min y, max x, max y).
    pub zone: Option<[f64; 4]>,
}

/// The outcome of one case.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    pub case: Case,
    pub ending: Option<Ending>,
    pub completed: usize,
    pub collisions: usize,
    pub min_separation_m: Option<f64>,
    pub near_misses: usize,
    pub obstacle_violations: usize,
    pub min_obstacle_margin_m: Option<f64>,
    pub floor_violations: usize,
    pub min_floor_margin_m: Option<f64>,
    pub safety_stops: u64,
    pub deadline_misses: u64,
    pub failed_agents: usize,
    pub p_percent_mean: Option<f64>,
    pub wall_s: f64,
    /// Yields the supervisor gave (docs/liveness.md).
    pub yields: u32,
    /// Why the run did not complete, if it did not.
    pub incomplete: Option<record::liveness::Incomplete>,
    /// A runtime error (the case could not be played), if any.
    pub error: Option<String>,
}

impl Outcome {
    /// A safety failure: a collision, an obstacle margin or the floor broken,
    /// or a case that could not be played.
    pub fn unsafe_(&self) -> bool {
        self.collisions > 0
            || self.obstacle_violations > 0
            || self.floor_violations > 0
            || self.error.is_some()
    }

    /// A liveness failure: agents that did not complete. An agent lost to an
    /// injected fault is not counted (it failed, it did not deadlock), nor a
    /// run that proves its agents have no way left (`impossible`).
    pub fn incomplete(&self) -> bool {
        self.incomplete
            .as_ref()
            .is_some_and(|i| i.reason != "impossible")
    }

    /// A run that did not complete and proves it could not.
    pub fn impossible(&self) -> bool {
        self.incomplete
            .as_ref()
            .is_some_and(|i| i.reason == "impossible")
    }

    /// What failed, in one line.
    pub fn failure(&self) -> String {
        if self.unsafe_() {
            format!(
                "UNSAFE, {} collisions, {} obstacle, {} floor{}",
                self.collisions,
                self.obstacle_violations,
                self.floor_violations,
                self.error
                    .as_ref()
                    .map(|e| format!(", error: {e}"))
                    .unwrap_or_default()
            )
        } else {
            match &self.incomplete {
                Some(i) if i.reason == "impossible" => format!("IMPOSSIBLE, {}", i.text),
                Some(i) => format!("INCOMPLETE, {}", i.text),
                None => "ok".into(),
            }
        }
    }

    /// The case fails the suite: unsafe, or incomplete.
    pub fn fails(&self) -> bool {
        self.unsafe_() || self.incomplete()
    }
}

/// Cases of one sweep at most: every case is drawn and its config written
/// before the first is played.
pub const MAX_RUNS: u64 = 100_000;

/// What to sweep (the `stress` command line).
#[derive(Debug, Clone, clap::Args)]
pub struct Plan {
    /// Number of cases.
    #[arg(long, default_value_t = 50)]
    pub runs: u64,
    /// Master seed: case i depends on (seed, i) only.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// First case index (with --runs 1, replays one case).
    #[arg(long, default_value_t = 0)]
    pub first: u64,
    /// Layout kinds, comma separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "rows,cells,pillars,circle,corridor,narrow,alcove,edge,deadpass"
    )]
    pub kinds: Vec<Kind>,
    /// Fleet sizes drawn from (uniformly, repeats weigh), comma separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "5,6,8,10,10,12,12,16,16,20,25,25,32,40,50,64,80,128"
    )]
    pub sizes: Vec<usize>,
    /// Share of cases on the process engine (the others in-process).
    #[arg(long, default_value_t = 0.25)]
    pub processes_share: f64,
    /// Share of process cases on the realtime clock.
    #[arg(long, default_value_t = 0.25)]
    pub realtime_share: f64,
    /// Share of process cases with an injected kill or stall.
    #[arg(long, default_value_t = 0.6)]
    pub fault_share: f64,
    /// Largest fleet of a realtime case (its wall time is its simulated time).
    #[arg(long, default_value_t = 25)]
    pub realtime_max_agents: usize,
    /// Simulated time limit of every case, s (a realtime case takes as much
    /// wall time when its fleet does not finish).
    #[arg(long = "time-limit", default_value_t = 240.0)]
    pub time_limit_s: f64,
    /// Output directory; default results/stress-s<seed>, never an existing
    /// one (-2, -3, ... appended).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

impl Plan {
    /// The command line's values in range, or what is not.
    pub fn validate(&self) -> Result<(), String> {
        if self.runs == 0 || self.kinds.is_empty() || self.sizes.is_empty() {
            return Err("--runs, --kinds and --sizes must not be empty".into());
        }
        if self.runs > MAX_RUNS {
            return Err(format!(
                "--runs: {} is more than {MAX_RUNS} (every case is drawn and written first)",
                self.runs
            ));
        }
        if self.first.checked_add(self.runs).is_none() {
            return Err(format!(
                "--first: {} plus --runs {} is past the last case index",
                self.first, self.runs
            ));
        }
        if let Some(n) = self
            .sizes
            .iter()
            .find(|&&n| n == 0 || n > shared_types::MAX_AGENTS)
        {
            return Err(format!(
                "--sizes: {n} is out of range 1..={}",
                shared_types::MAX_AGENTS
            ));
        }
        for (name, v) in [
            ("--processes-share", self.processes_share),
            ("--realtime-share", self.realtime_share),
            ("--fault-share", self.fault_share),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("{name}: {v} is not in [0, 1]"));
            }
        }
        let t = self.time_limit_s;
        if !(1.0..=scenario::config::MAX_TIME_S).contains(&t) {
            return Err(format!(
                "--time-limit: {t} s is not in [1, {}] s",
                scenario::config::MAX_TIME_S
            ));
        }
        Ok(())
    }

    /// Where the sweep writes.
    pub fn out_dir(&self) -> PathBuf {
        self.out
            .clone()
            .unwrap_or_else(|| PathBuf::from("results").join(format!("stress-s{}", self.seed)))
    }
}

fn pick<T: Copy>(rng: &mut ChaCha8Rng, v: &[T]) -> T {
    v[rng.random_range(0..v.len())]
}

/// A point with a small random offset.
fn jit(rng: &mut ChaCha8Rng, x: f64, y: f64, j: f64) -> (f64, f64) {
    (x + rng.random_range(-j..=j), y + rng.random_range(-j..=j))
}

/// A generated floor: size, resources (input, output), disc obstacles.
struct Layout {
    floor: (f64, f64),
    resources: Vec<((f64, f64), (f64, f64))>,
    obstacles: Vec<((f64, f64), f64)>,
    /// Circle: every agent goes to the resource opposite its start.
    antipodal: bool,
    /// One-way passages (min, max).
    passages: Vec<((f64, f64), (f64, f64))>,
    /// The corridor (min, max), where there is one.
    zone: Option<((f64, f64), (f64, f64))>,
    /// Every agent goes to the other hall (resources alternate between the
    /// halls: even indices on one side, odd on the other).
    cross: bool,
}

fn layout(kind: Kind, rng: &mut ChaCha8Rng, d_safe: f64) -> Layout {
    let mut l = Layout {
        floor: (30.0, 30.0),
        resources: Vec::new(),
        obstacles: Vec::new(),
        antipodal: false,
        passages: Vec::new(),
        zone: None,
        cross: false,
    };
    match kind {
        Kind::Narrow => narrow(&mut l, rng, d_safe),
        Kind::Alcove => alcove(&mut l, rng, d_safe),
        Kind::Edge => edge(&mut l, rng, d_safe),
        Kind::Corridor => corridor(&mut l, rng),
        Kind::Deadpass => {
            l.cross = true;
            if rng.random_bool(0.5) {
                narrow(&mut l, rng, d_safe);
            } else {
                corridor(&mut l, rng);
            }
        }
        Kind::Rows => {
            // Aisle of 6 m at y = 10 between two rows of 5 machines (discs of
            // 1.2 m); inputs and outputs on the aisle side; pillars behind.
            let aisle = rng.random_range(5.0..7.0);
            l.floor = (32.0, 20.0 + aisle - 6.0);
            let yc = l.floor.1 / 2.0;
            for k in 0..5 {
                let x = 4.0 + 6.0 * k as f64;
                for side in [-1.0, 1.0] {
                    let my = yc + side * (aisle / 2.0 + 1.2);
                    let (mx, my) = jit(rng, x, my, 0.2);
                    l.obstacles.push(((mx, my), 1.2));
                    let ry = my - side * 2.3;
                    l.resources.push(((mx - 1.3, ry), (mx + 1.3, ry)));
                }
            }
            for k in 0..3 {
                let x = 7.0 + 9.0 * k as f64;
                l.obstacles.push((jit(rng, x, 1.5, 0.3), 0.5));
                l.obstacles.push((jit(rng, x, l.floor.1 - 1.5, 0.3), 0.5));
            }
        }
        Kind::Cells => {
            // Four cells; each a walled centre (disc 1.5 m) with three machines
            // around it, inputs and outputs facing out.
            l.floor = (34.0, 34.0);
            for (cx, cy) in [(9.0, 9.0), (25.0, 9.0), (9.0, 25.0), (25.0, 25.0)] {
                let (cx, cy) = jit(rng, cx, cy, 0.5);
                l.obstacles.push(((cx, cy), 1.5));
                let a0 = rng.random_range(0.0..std::f64::consts::TAU);
                for m in 0..3 {
                    let a = a0 + m as f64 * std::f64::consts::TAU / 3.0;
                    let (ux, uy) = (a.cos(), a.sin());
                    let (mx, my) = (cx + 3.6 * ux, cy + 3.6 * uy);
                    l.obstacles.push(((mx, my), 0.9));
                    let (px, py) = (cx + 5.8 * ux, cy + 5.8 * uy);
                    let (tx, ty) = (-uy, ux);
                    l.resources.push((
                        (px - 1.2 * tx, py - 1.2 * ty),
                        (px + 1.2 * tx, py + 1.2 * ty),
                    ));
                }
            }
            // 16: the capacity these layouts were generated for (kept as they were).
            l.resources.truncate(16);
        }
        Kind::Pillars => {
            // A 3 x 3 grid of pillars every 7 m; 10 machines on the walls.
            l.floor = (30.0, 30.0);
            for i in 0..3 {
                for j in 0..3 {
                    let r = rng.random_range(0.3..0.7);
                    let c = jit(rng, 8.0 + 7.0 * i as f64, 8.0 + 7.0 * j as f64, 0.8);
                    l.obstacles.push((c, r));
                }
            }
            for k in 0..5 {
                let x = 3.0 + 6.0 * k as f64;
                l.resources.push(((x, 1.5), (x + 2.0, 1.5)));
                l.resources.push(((x + 2.0, 28.5), (x, 28.5)));
            }
        }
        Kind::Circle => {
            // 12 machines on a circle of 11 m; agents cross the centre.
            l.floor = (30.0, 30.0);
            l.antipodal = true;
            let m = 12;
            let a0 = rng.random_range(0.0..1.0);
            for k in 0..m {
                let a = a0 + k as f64 * std::f64::consts::TAU / m as f64;
                let (ux, uy) = (a.cos(), a.sin());
                let (tx, ty) = (-uy, ux);
                let (px, py) = (15.0 + 11.0 * ux, 15.0 + 11.0 * uy);
                l.resources.push((
                    (px - 0.8 * tx, py - 0.8 * ty),
                    (px + 0.8 * tx, py + 0.8 * ty),
                ));
            }
        }
    }
    l
}

/// Two halls 14 m wide joined by a corridor 4-6 m wide and 10 m long, walled
/// by discs; machines on the far walls of the halls.
fn corridor(l: &mut Layout, rng: &mut ChaCha8Rng) {
    let w = rng.random_range(4.0..6.0);
    l.floor = (38.0, 20.0);
    let yc = 10.0;
    for k in 0..4 {
        let x = 15.0 + 2.7 * k as f64;
        l.obstacles.push(((x, yc + w / 2.0 + 1.4), 1.4));
        l.obstacles.push(((x, yc - w / 2.0 - 1.4), 1.4));
    }
    l.zone = Some(((15.0, yc - w / 2.0), (15.0 + 2.7 * 3.0, yc + w / 2.0)));
    for k in 0..4 {
        let y = 3.0 + 4.6 * k as f64;
        let (x, y) = jit(rng, 1.5, y, 0.2);
        l.resources.push(((x, y), (x + 2.5, y + 1.0)));
        let (x2, y2) = jit(rng, 36.5, 3.0 + 4.6 * k as f64, 0.2);
        l.resources.push(((x2, y2), (x2 - 2.5, y2 + 1.0)));
    }
}

/// Five dead-end alcoves along the top of a hall, 4-6 m deep and wide enough
/// for two agents to pass (`max(3-4 d_safe, 2 d_safe + 2 xi + 1 m)`), walled
/// by small discs; a machine at the back of each (its input and output both
/// inside), four machines on the bottom wall. Agents released at an alcove's
/// output come out the way the next ones go in.
fn alcove(l: &mut Layout, rng: &mut ChaCha8Rng, d_safe: f64) {
    let xi = 0.25 * d_safe;
    let w = (d_safe * rng.random_range(3.0..4.0)).max(2.0 * d_safe + 2.0 * xi + 1.0);
    let depth = rng.random_range(4.0..6.0);
    let n = 5;
    let pitch = w + 3.0;
    l.floor = (pitch * n as f64 + 4.0, depth + 16.0);
    let top = l.floor.1;
    let mouth = top - depth;
    let small = 0.4;
    let steps = (depth / 0.6).ceil() as usize;
    for k in 0..n {
        let xc = 2.0 + pitch * (k as f64 + 0.5);
        for st in 0..=steps {
            let y = mouth + depth * st as f64 / steps as f64;
            for side in [-1.0, 1.0] {
                l.obstacles
                    .push(((xc + side * (0.5 * w + small), y), small));
            }
        }
        let y = top - d_safe / 2.0 - 0.3;
        l.resources.push(((xc - 0.25 * w, y), (xc + 0.25 * w, y)));
    }
    for k in 0..4 {
        let x = l.floor.0 * (k as f64 + 0.5) / 4.0;
        let (x, y) = jit(rng, x, 1.5, 0.3);
        l.resources.push(((x - 1.0, y), (x + 1.0, y)));
    }
}

/// An open floor with a few pillars and machines on all four edges, their
/// inputs and outputs 1 mm more than the body (`d_safe / 2`) from the edge,
/// the closest `check` allows; two of them in corners.
fn edge(l: &mut Layout, rng: &mut ChaCha8Rng, d_safe: f64) {
    let m = d_safe / 2.0 + 0.001;
    let (fx, fy) = (rng.random_range(24.0..32.0), rng.random_range(18.0..26.0));
    l.floor = (fx, fy);
    for k in 1..=3 {
        let x = fx * k as f64 / 4.0;
        l.resources.push(((x - 1.0, m), (x + 1.0, m)));
        l.resources.push(((x + 1.0, fy - m), (x - 1.0, fy - m)));
    }
    l.resources.push(((m, 0.5 * fy - 1.0), (m, 0.5 * fy + 1.0)));
    l.resources
        .push(((fx - m, 0.5 * fy + 1.0), (fx - m, 0.5 * fy - 1.0)));
    l.resources.push(((m, m), (m + 1.5, m)));
    l.resources.push(((fx - m, fy - m), (fx - m, fy - m - 1.5)));
    for i in 1..=2 {
        for j in 1..=2 {
            let c = jit(rng, fx * i as f64 / 3.0, fy * j as f64 / 3.0, 1.0);
            l.obstacles.push((c, rng.random_range(0.3..0.8)));
        }
    }
}

/// Two halls joined by a corridor 2-3 `d_safe` wide and 8-12 m long: walls
/// of small discs along it, big discs behind them to the floor's edge, four
/// machines on each hall's far wall; the corridor is a one-way passage.
/// At least `d_safe + 2 xi + 0.8 m` wide: the planners keep their sampling
/// margin (`v_max h / 2`, about 0.3 m on a 14 s plan) from walls, so a
/// narrower corridor, which the safety gate would allow, they do not plan
/// through (docs/liveness.md, "What cannot be done").
fn narrow(l: &mut Layout, rng: &mut ChaCha8Rng, d_safe: f64) {
    let xi = 0.25 * d_safe;
    let w = (d_safe * rng.random_range(2.0..3.0)).max(d_safe + 2.0 * xi + 0.8);
    let len = rng.random_range(8.0..12.0);
    let (x0, x1) = (14.0, 14.0 + len);
    let half = 0.5 * w + 6.0;
    l.floor = (x1 + 14.0, 2.0 * half);
    let yc = half;
    let small = 0.5;
    let steps = ((x1 - x0) / 0.75).round() as usize;
    for k in 0..=steps {
        let x = x0 + (x1 - x0) * k as f64 / steps as f64;
        for side in [-1.0, 1.0] {
            l.obstacles
                .push(((x, yc + side * (0.5 * w + small)), small));
        }
    }
    let big = 2.5;
    let bigs = ((x1 - x0) / 2.0).ceil() as usize;
    for k in 0..=bigs {
        let x = x0 + (x1 - x0) * k as f64 / bigs as f64;
        for side in [-1.0, 1.0] {
            l.obstacles
                .push(((x, yc + side * (0.5 * w + 1.0 + big)), big));
        }
    }
    l.passages
        .push(((x0 - small, yc - 0.5 * w), (x1 + small, yc + 0.5 * w)));
    l.zone = Some(((x0, yc - 0.5 * w), (x1, yc + 0.5 * w)));
    let rows = 4;
    for k in 0..rows {
        let y = 1.5 + (l.floor.1 - 3.0) * (k as f64 + 0.5) / rows as f64;
        let (x, y) = jit(rng, 1.5, y, 0.2);
        l.resources.push(((x, y), (x + 2.5, y)));
        let (x2, y2) = jit(rng, l.floor.0 - 1.5, y, 0.2);
        l.resources.push(((x2, y2), (x2 - 2.5, y2)));
    }
}

/// The config file of a case (a valid scenario: it goes through `config::parse`).
fn config_text(
    kind: Kind,
    rng: &mut ChaCha8Rng,
    agents: usize,
    d_safe: f64,
    time_limit_s: f64,
) -> (String, Option<[f64; 4]>) {
    let l = layout(kind, rng, d_safe);
    let zone = l.zone.map(|(lo, hi)| [lo.0, lo.1, hi.0, hi.1]);
    let xi = 0.25 * d_safe;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "# Generated by `orchestrator stress` (layout kind {}).\n\n[scenario]\nname = \"stress-{}\"\nseed = 1\ntime_limit_s = {time_limit_s:?}\n",
        kind.name(),
        kind.name()
    );
    let _ = writeln!(
        t,
        "[planning]\nt_c_s = 0.5\nt_p_s = 1.0\nv_max_mps = 1.5\nd_safe_m = {d_safe}\nxi_m = {xi}\nr_com_m = 5.0\ncontrol_points = 10\nanticipation = true\n"
    );
    let _ = writeln!(
        t,
        "[floor]\nmin = [0.0, 0.0]\nmax = [{:.3}, {:.3}]\n",
        l.floor.0, l.floor.1
    );
    for (k, (i, o)) in l.resources.iter().enumerate() {
        let _ = writeln!(
            t,
            "[[resources]]\nname = \"R{}\"\ninput = [{:.3}, {:.3}]\noutput = [{:.3}, {:.3}]\nwait_s = {:.2}\nopt_s = {:.2}\n",
            k + 1,
            i.0,
            i.1,
            o.0,
            o.1,
            rng.random_range(0.0..5.0),
            rng.random_range(2.0..5.0)
        );
    }
    for (c, r) in &l.obstacles {
        let _ = writeln!(
            t,
            "[[obstacles]]\ncenter = [{:.3}, {:.3}]\nradius_m = {r:.3}\n",
            c.0, c.1
        );
    }
    for (lo, hi) in &l.passages {
        let _ = writeln!(
            t,
            "[[passages]]\nmin = [{:.3}, {:.3}]\nmax = [{:.3}, {:.3}]\n",
            lo.0, lo.1, hi.0, hi.1
        );
    }
    if l.antipodal || l.cross {
        // Explicit specs: start at an output, go to the opposite machine (or a
        // neighbour of it), or to two machines of the other hall; agents
        // sharing an output leave 3 s apart.
        let m = l.resources.len();
        let mut count = vec![0usize; m];
        for _ in 0..agents {
            let s = rng.random_range(0..m);
            let t_init = 3.0 * count[s] as f64;
            count[s] += 1;
            let (opp, alt) = if l.cross {
                // Two of the other hall's machines (the other parity).
                let a = (s + 1 + 2 * rng.random_range(0..m / 2)) % m;
                (a, (a + 2) % m)
            } else {
                ((s + m / 2) % m, (s + m / 2 + 1) % m)
            };
            let (o, i) = (l.resources[s].1, l.resources[opp].0);
            let due = t_init + ((o.0 - i.0).hypot(o.1 - i.1)) / 1.5 + 20.0 + 3.0 * count[s] as f64;
            let _ = writeln!(
                t,
                "[[agents]]\nstart = [{:.3}, {:.3}]\nt_init_s = {t_init:.1}\ndue_s = {due:.1}\ncandidates = [\"R{}\", \"R{}\"]\n",
                o.0,
                o.1,
                opp + 1,
                alt + 1
            );
        }
    } else {
        let _ = writeln!(
            t,
            "[random]\nagents = {agents}\nrelease_gap_s = 3.0\ncandidates_min = 2\ncandidates_max = 3\nopt_s = [2.0, 5.0]\ninitial_wait_s = [0.0, 5.0]\ndue_slack_s = [10.0, 30.0]"
        );
    }
    (t, zone)
}

/// Draws case `index` of the plan and writes its config file.
/// The first draws of case `index`: its generator after them, its layout
/// kind, and whether it runs on the process engine (known before the case
/// is drawn whole and written).
fn head(plan: &Plan, index: u64) -> (ChaCha8Rng, Kind, bool) {
    let mut rng = ChaCha8Rng::seed_from_u64(agent::mix_seed(&[plan.seed, index, 0x5757]));
    let kind = pick(&mut rng, &plan.kinds);
    let processes = rng.random_bool(plan.processes_share.clamp(0.0, 1.0)) || kind == Kind::Deadpass;
    (rng, kind, processes)
}

pub fn case(plan: &Plan, index: u64) -> anyhow::Result<(Case, Scenario)> {
    let (mut rng, kind, processes) = head(plan, index);
    let deadpass = kind == Kind::Deadpass;
    let realtime = processes && rng.random_bool(plan.realtime_share.clamp(0.0, 1.0)) && !deadpass;
    let sizes: Vec<usize> = if realtime {
        let small: Vec<usize> = plan
            .sizes
            .iter()
            .copied()
            .filter(|&n| n <= plan.realtime_max_agents)
            .collect();
        if small.is_empty() {
            vec![plan.realtime_max_agents.max(1)]
        } else {
            small
        }
    } else {
        plan.sizes.clone()
    };
    let agents = pick(&mut rng, &sizes);
    let d_safe = pick(&mut rng, &[0.6, 0.8, 1.0, 1.0]);
    let solver = if rng.random_bool(0.5) { "pso" } else { "panoc" };
    let fault = if deadpass {
        FaultKind::KillInPassage
    } else if processes && rng.random_bool(plan.fault_share.clamp(0.0, 1.0)) {
        if rng.random_bool(0.5) {
            FaultKind::Kill
        } else {
            FaultKind::Stall
        }
    } else {
        FaultKind::None
    };
    let seed = rng.random_range(1..1_000_000u64);
    let (text, zone) = config_text(kind, &mut rng, agents, d_safe, plan.time_limit_s);
    let victim = rng.random_range(1..=agents);
    let at = rng.random_range(2..25u64);
    let inject = match fault {
        FaultKind::None | FaultKind::KillInPassage => Vec::new(),
        FaultKind::Kill => vec![format!("kill:agent={victim},cycle={at}")],
        FaultKind::Stall => vec![format!(
            "stall:agent={victim},cycle={at},ms={}",
            rng.random_range(300..2000u64)
        )],
    };
    let dir = plan.out_dir().join("cases");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join(format!("{index:04}-{}-n{agents}.toml", kind.name()));
    std::fs::write(&path, &text).with_context(|| format!("writing {}", path.display()))?;
    let mut sc = config::parse(&text, &path.display().to_string())
        .map_err(|e| anyhow::anyhow!("generated case {index} is not a valid config: {e}"))?;
    let kindsolver = if solver == "panoc" {
        agent::solver::SolverKind::Panoc
    } else {
        agent::solver::SolverKind::Pso
    };
    sc.solver.kind = kindsolver;
    sc.solver_name = solver.to_string();
    let engine = if processes { "processes" } else { "inprocess" };
    let clock = if realtime { "realtime" } else { "lockstep" };
    let mut command = format!(
        "orchestrator run {} --seed {seed} --engine {engine} --clock {clock} --solver {solver}",
        path.display()
    );
    for f in &inject {
        let _ = write!(command, " --inject {f}");
    }
    Ok((
        Case {
            index,
            kind,
            agents,
            d_safe_m: d_safe,
            solver: solver.to_string(),
            engine: engine.to_string(),
            clock: clock.to_string(),
            fault,
            inject,
            seed,
            config: path,
            command,
            zone,
        },
        sc,
    ))
}

/// Watches a lockstep run for the first agent inside `zone`'s middle half
/// (along its longer side), then stops it.
struct Watch {
    zone: [f64; 4],
    found: Option<(u16, u64)>,
    stop: Arc<AtomicBool>,
}

impl run::Progress for Watch {
    fn recorded(&mut self, rec: &run::RunRecord) {
        let Some(c) = rec.cycles.last().filter(|_| self.found.is_none()) else {
            return;
        };
        let [x0, y0, x1, y1] = self.zone;
        let (qx, qy) = (0.25 * (x1 - x0), 0.25 * (y1 - y0));
        let (qx, qy) = if qx >= qy { (qx, 0.0) } else { (0.0, qy) };
        let inside = |q: shared_types::Vec2| {
            q.x >= x0 + qx && q.x <= x1 - qx && q.y >= y0 + qy && q.y <= y1 - qy
        };
        if let Some(a) = c.agents.iter().find(|a| inside(a.state_after.position)) {
            self.found = Some((a.agent.0 + 1, c.cycle + 1));
            self.stop.store(true, Ordering::Relaxed);
        }
    }
}

/// A `KillInPassage` case made concrete: the kill of the first agent found
/// inside the corridor, at the update it stands there, by a lockstep run
/// in-process without the fault (the process engine then plays the same
/// steps up to the kill). No agent ever inside: no fault.
fn kill_in_passage(case: &mut Case, sc: &Scenario) -> anyhow::Result<()> {
    let Some(zone) = case.zone else {
        return Ok(());
    };
    let fleet = specs::fleet(sc, case.seed);
    let mut watch = Watch {
        zone,
        found: None,
        stop: Arc::new(AtomicBool::new(false)),
    };
    let stop = watch.stop.clone();
    let mut eng = launch::make_engine(
        EngineKind::Inprocess,
        ClockKind::Lockstep,
        sc,
        &fleet,
        case.seed,
        &stop,
        &[],
    )?;
    run::play(sc, &fleet, eng.as_mut(), &stop, &mut watch)?;
    if let Some((agent, cycle)) = watch.found {
        let f = format!("kill:agent={agent},cycle={cycle}");
        let _ = write!(case.command, " --inject {f}");
        case.inject.push(f);
    }
    Ok(())
}

/// Plays one case.
pub fn play(mut case: Case, sc: &Scenario, stop: &Arc<AtomicBool>) -> Outcome {
    let started = std::time::Instant::now();
    let result = (|| -> anyhow::Result<Summary> {
        if case.fault == FaultKind::KillInPassage {
            kill_in_passage(&mut case, sc)?;
        }
        let n = sc.agent_count();
        let faults = case
            .inject
            .iter()
            .map(|v| inject::parse(v, n).map_err(|e| anyhow::anyhow!("{e}")))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let (engine, clock) = match (case.engine.as_str(), case.clock.as_str()) {
            ("processes", "realtime") => (EngineKind::Processes, ClockKind::Realtime),
            ("processes", _) => (EngineKind::Processes, ClockKind::Lockstep),
            _ => (EngineKind::Inprocess, ClockKind::Lockstep),
        };
        let fleet = specs::fleet(sc, case.seed);
        let mut eng = launch::make_engine(engine, clock, sc, &fleet, case.seed, stop, &faults)?;
        let rec = run::play(sc, &fleet, eng.as_mut(), stop, &mut Silent)?;
        Ok(report::summarize(
            sc,
            &rec,
            engine.name(),
            clock.name(),
            case.seed,
            0,
        ))
    })();
    let wall_s = started.elapsed().as_secs_f64();
    match result {
        Ok(s) => Outcome {
            case,
            ending: Some(s.ending),
            completed: s.completed,
            collisions: s.collisions,
            min_separation_m: s.min_separation_m,
            near_misses: s.near_misses,
            obstacle_violations: s.obstacle_violations,
            min_obstacle_margin_m: s.min_obstacle_margin_m,
            floor_violations: s.floor_violations,
            min_floor_margin_m: s.min_floor_margin_m,
            safety_stops: s.safety_stops,
            deadline_misses: s.deadline_misses,
            failed_agents: s.failed_agents.len(),
            p_percent_mean: s.p_percent_mean,
            wall_s,
            yields: s.liveness.yields.values().sum(),
            incomplete: s.liveness.incomplete.clone(),
            error: None,
        },
        Err(e) => Outcome {
            case,
            ending: None,
            completed: 0,
            collisions: 0,
            min_separation_m: None,
            near_misses: 0,
            obstacle_violations: 0,
            min_obstacle_margin_m: None,
            floor_violations: 0,
            min_floor_margin_m: None,
            safety_stops: 0,
            deadline_misses: 0,
            failed_agents: 0,
            p_percent_mean: None,
            wall_s,
            yields: 0,
            incomplete: None,
            error: Some(format!("{e:#}")),
        },
    }
}

/// Draws and plays every case of the plan: in-process cases in parallel, then
/// process cases one at a time (each is a whole fleet of processes, and a
/// realtime one must not share the machine with another fleet).
pub fn run(
    plan: &Plan,
    stop: &Arc<AtomicBool>,
    on_done: &(dyn Fn(usize, usize, &Outcome) + Sync),
) -> anyhow::Result<Vec<Outcome>> {
    // Each case is drawn whole (and its file written) when it starts: a
    // long sweep stopped early wrote only the cases it ran (issue 32).
    let total = plan.runs as usize;
    let done = AtomicUsize::new(0);
    let (procs, local): (Vec<u64>, Vec<u64>) =
        (plan.first..plan.first + plan.runs).partition(|&i| head(plan, i).2);
    // Every outcome is appended as it comes, so an interrupted sweep keeps
    // what it had.
    let lines = plan.out_dir().join("stress.jsonl");
    let log = std::sync::Mutex::new(
        std::fs::File::create(&lines).with_context(|| format!("creating {}", lines.display()))?,
    );
    let finish = |o: Outcome| {
        if let (Ok(mut f), Ok(line)) = (log.lock(), serde_json::to_string(&o)) {
            use std::io::Write as _;
            let _ = writeln!(f, "{line}");
        }
        on_done(done.fetch_add(1, Ordering::Relaxed) + 1, total, &o);
        o
    };
    let played: Vec<anyhow::Result<Outcome>> = local
        .into_par_iter()
        .filter_map(|i| {
            if stop.load(Ordering::Relaxed) {
                return None;
            }
            Some(case(plan, i).map(|(c, sc)| finish(play(c, &sc, stop))))
        })
        .collect();
    let mut out = played.into_iter().collect::<anyhow::Result<Vec<_>>>()?;
    for i in procs {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let (c, sc) = case(plan, i)?;
        out.push(finish(play(c, &sc, stop)));
    }
    out.sort_by_key(|o| o.case.index);
    Ok(out)
}

/// The table of a stress run (markdown): per layout kind and size band, then the
/// failing cases with their commands.
pub fn table(outcomes: &[Outcome]) -> String {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "| layout | agents | runs | processes | realtime | faults | PANOC | collisions | obstacle violations | floor exits | errors | min separation / d_safe | min obstacle margin, m | near misses | incomplete | proven impossible |"
    );
    let _ = writeln!(
        t,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    let bands: [(usize, usize); 4] = [(1, 10), (11, 30), (31, 64), (65, usize::MAX)];
    let mut kinds: Vec<Kind> = outcomes.iter().map(|o| o.case.kind).collect();
    kinds.sort_by_key(|k| k.name());
    kinds.dedup();
    let mut all = Vec::new();
    for k in &kinds {
        for &(lo, hi) in &bands {
            let rows: Vec<&Outcome> = outcomes
                .iter()
                .filter(|o| o.case.kind == *k && o.case.agents >= lo && o.case.agents <= hi)
                .collect();
            if rows.is_empty() {
                continue;
            }
            let band = if hi == usize::MAX {
                format!("{lo}+")
            } else {
                format!("{lo}-{hi}")
            };
            row(&mut t, k.name(), &band, &rows);
            all.extend(rows);
        }
    }
    row(&mut t, "all", "", &all);
    let bad: Vec<&Outcome> = outcomes.iter().filter(|o| o.fails()).collect();
    let proven: Vec<&Outcome> = outcomes.iter().filter(|o| o.impossible()).collect();
    for (head, list) in [
        ("Failing cases", bad),
        ("Proven impossible (not failing)", proven),
    ] {
        if list.is_empty() {
            continue;
        }
        let _ = writeln!(t, "\n{head}:\n");
        for o in list {
            let _ = writeln!(
                t,
                "- case {}: {}: `{}`",
                o.case.index,
                o.failure(),
                o.case.command
            );
        }
    }
    t
}

fn row(t: &mut String, kind: &str, band: &str, rows: &[&Outcome]) {
    let count = |f: &dyn Fn(&Outcome) -> bool| rows.iter().filter(|o| f(o)).count();
    let sum = |f: &dyn Fn(&Outcome) -> usize| rows.iter().map(|o| f(o)).sum::<usize>();
    let min_ratio = rows
        .iter()
        .filter_map(|o| o.min_separation_m.map(|m| m / o.case.d_safe_m))
        .fold(f64::INFINITY, f64::min);
    let min_obs = rows
        .iter()
        .filter_map(|o| o.min_obstacle_margin_m)
        .fold(f64::INFINITY, f64::min);
    let fmt = |v: f64| {
        if v.is_finite() {
            format!("{v:.3}")
        } else {
            "-".into()
        }
    };
    let _ = writeln!(
        t,
        "| {kind} | {band} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
        rows.len(),
        count(&|o| o.case.engine == "processes"),
        count(&|o| o.case.clock == "realtime"),
        count(&|o| o.case.fault != FaultKind::None),
        count(&|o| o.case.solver == "panoc"),
        sum(&|o| o.collisions),
        sum(&|o| o.obstacle_violations),
        sum(&|o| o.floor_violations),
        count(&|o| o.error.is_some()),
        fmt(min_ratio),
        fmt(min_obs),
        sum(&|o| o.near_misses),
        count(&|o| o.incomplete()),
        count(&|o| o.impossible()),
    );
}

/// Writes `stress.json` (every outcome) and `stress.md` (the table);
/// `stress.jsonl` (one outcome a line) is written as the cases end.
pub fn write(dir: &Path, outcomes: &[Outcome]) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let json = serde_json::to_string_pretty(outcomes)?;
    std::fs::write(dir.join("stress.json"), json)
        .with_context(|| format!("writing {}", dir.join("stress.json").display()))?;
    std::fs::write(dir.join("stress.md"), table(outcomes))
        .with_context(|| format!("writing {}", dir.join("stress.md").display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(kinds: &[Kind], out: &Path) -> Plan {
        Plan {
            runs: 1,
            seed: 11,
            first: 0,
            kinds: kinds.to_vec(),
            sizes: vec![6, 12, 40],
            processes_share: 0.25,
            realtime_share: 0.25,
            fault_share: 0.6,
            realtime_max_agents: 25,
            time_limit_s: 240.0,
            out: Some(out.to_path_buf()),
        }
    }

    /// Every kind draws valid configs (`case` parses what it writes); the
    /// new layouts have what they are for: resources 1 mm inside the body's
    /// margin from the edge, alcoves with their machine inside, a corridor
    /// to kill in on the process engine, lockstep.
    #[test]
    fn every_kind_draws_valid_cases_with_what_it_is_for() {
        let out = std::env::temp_dir().join(format!("agv-stress-unit-{}", std::process::id()));
        for kind in Kind::ALL {
            let p = plan(&[kind], &out);
            for i in 0..12 {
                let (c, sc) = case(&p, i).unwrap_or_else(|e| panic!("{kind:?} {i}: {e:#}"));
                let d = sc.params.d_safe_m;
                let edge = |q: shared_types::Vec2| {
                    let (lo, hi) = (sc.params.floor_min, sc.params.floor_max);
                    (q.x - lo.x).min(hi.x - q.x).min(q.y - lo.y).min(hi.y - q.y)
                };
                match kind {
                    Kind::Edge => {
                        let near = sc
                            .resources
                            .iter()
                            .filter(|r| edge(r.input) < d / 2.0 + 0.0011);
                        assert!(near.count() >= 8, "{i}");
                    }
                    Kind::Alcove => assert!(sc.resources.len() == 9 && !sc.obstacles.is_empty()),
                    Kind::Deadpass => {
                        assert_eq!(
                            (c.fault, c.engine.as_str(), c.clock.as_str()),
                            (FaultKind::KillInPassage, "processes", "lockstep")
                        );
                        assert!(c.zone.is_some() && c.inject.is_empty());
                    }
                    _ => {}
                }
            }
        }
        let _ = std::fs::remove_dir_all(&out);
    }

    /// The watch finds the first agent standing in the corridor's middle
    /// half, and the kill is at the next update.
    #[test]
    fn a_kill_in_passage_is_found_by_a_lockstep_run() {
        let out = std::env::temp_dir().join(format!("agv-stress-kip-{}", std::process::id()));
        let mut p = plan(&[Kind::Deadpass], &out);
        p.sizes = vec![6];
        let (mut c, sc) = case(&p, 0).unwrap_or_else(|e| panic!("{e:#}"));
        kill_in_passage(&mut c, &sc).unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(c.inject.len(), 1, "{}", c.command);
        assert!(c.inject[0].starts_with("kill:agent=") && c.command.ends_with(&c.inject[0]));
        let _ = std::fs::remove_dir_all(&out);
    }
}
