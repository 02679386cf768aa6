//! The gradient-based solver: PANOC (crate `optimization_engine`) on the smooth
//! penalized problem ([`crate::smooth`]) over the search box (projected exactly
//! by the crate's `Rectangle`), with a penalty continuation and multiple starts.
//!
//! Per solve: every structured start is screened by its smooth cost at the first
//! penalty weight; PANOC runs from the best `starts` of them, in that (stable,
//! seed-independent) order, one after the other. Each run is a few rounds of
//! PANOC with a growing penalty weight, each warm-started from the last; after
//! every round the iterate is projected onto the speed bound
//! (`Layout::project_speed`) and judged by the exact score with Deb's rules,
//! and the rounds stop once it is feasible and no longer improving, or, while
//! infeasible, once a round no longer halves the violation. The start itself
//! is judged too, so the result is never worse than the best structured start.
//!
//! No clock is read for any decision: the budget is asked between rounds (the
//! crate times its own solve for its status report, which we ignore). Buffers
//! (the PANOC cache, iterates, the screening order) live in [`Panoc`] and are
//! reused; the crate allocates one small Lipschitz-estimate workspace per
//! PANOC call.

use std::cell::Cell;

use optimization_engine::constraints::Rectangle;
use optimization_engine::panoc::{PANOCCache, PANOCOptimizer};
use optimization_engine::{Problem, SolverError};

use crate::budget::Budget;
use crate::score::{Score, SolveStats, FEASIBLE_TOL};
use crate::smooth::{Planning, SmoothCache, Smoothing};
use crate::starts::{SearchBox, Starts};

/// Settings of the gradient-based solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PanocConfig {
    /// Starts PANOC runs from (the best by smooth cost), per solve.
    pub starts: usize,
    /// PANOC iterations per penalty round.
    pub iterations: usize,
    /// Penalty rounds per start (weight grows by `weight_growth` each round).
    pub rounds: usize,
    /// First penalty weight, per m^2.
    pub weight: f64,
    pub weight_growth: f64,
    /// PANOC's tolerance on the fixed-point residual `|x - T_gamma(x)|` (the
    /// length of its projected gradient step, in the decision vector's units, m
    /// and s) in the first penalty round: 0.1 mm / 0.1 ms by default, far below
    /// what the exact score's sampling resolves. Later rounds divide it by
    /// `sqrt(weight / first weight)` ([`round_tolerance`]).
    pub tolerance: f64,
    /// L-BFGS memory.
    pub lbfgs_memory: usize,
    /// Tightening of hard distance constraints in the smooth problem, m.
    pub margin_m: f64,
    /// Weight of the proximal term `mu/2 |x - x_round|^2` (per m^2, s^2): gives
    /// PANOC's Lipschitz estimate a floor where the cost is locally linear.
    pub proximal: f64,
    /// When no start leads to a feasible plan, search again with PSO.
    pub rescue: bool,
}

/// The share of the violation an infeasible round must remove, after an
/// infeasible one, for the rounds of a start to go on. Measured (`orchestrator
/// sweep configs/performance.toml --agents 25 --seeds 20 --compare-solvers`):
/// a half took PANOC's pooled step 1 + step 2 p99 from 0.17 to 0.10 of PSO's,
/// with P% 75.95 against 75.05 (a tenth: 0.12); on the 256-agent warehouse
/// (lockstep) median P% 65.5 against 64.1 and 47 safety stops against 19 (42
/// before the tolerance of [`round_tolerance`]).
pub const STALL_DROP: f64 = 0.5;

impl Default for PanocConfig {
    fn default() -> Self {
        Self {
            starts: 2,
            iterations: 30,
            rounds: 6,
            weight: 100.0,
            weight_growth: 10.0,
            tolerance: 1e-4,
            lbfgs_memory: 8,
            margin_m: 0.1,
            proximal: 0.5,
            rescue: true,
        }
    }
}

/// PANOC's reusable state.
#[derive(Default)]
pub struct Panoc {
    cache: Option<(usize, PANOCCache<f64>)>,
    x: Vec<f64>,
    cand: Vec<f64>,
    centre: Vec<f64>,
    smooth: SmoothCache,
    order: Vec<(f64, usize)>,
}

impl std::fmt::Debug for Panoc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Panoc")
            .field("dim", &self.cache.as_ref().map(|(d, _)| *d))
            .finish_non_exhaustive()
    }
}

impl Clone for Panoc {
    /// Buffers are scratch: a clone starts with fresh ones.
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl Panoc {
    /// Minimizes `problem` from `starts` over `bounds`; the best projected
    /// candidate goes to `best`.
    pub fn minimize(
        &mut self,
        cfg: &PanocConfig,
        problem: &dyn Planning,
        bounds: &SearchBox,
        starts: &Starts,
        budget: &mut dyn Budget,
        best: &mut Vec<f64>,
    ) -> (Score, SolveStats) {
        let layout = problem.layout();
        let v_max = problem.v_max_mps();
        let dim = layout.dim();
        let mut stats = SolveStats::default();
        best.clear();
        best.resize(dim, 0.0);
        self.x.resize(dim, 0.0);
        self.cand.resize(dim, 0.0);
        if !matches!(&self.cache, Some((d, _)) if *d == dim) {
            let memory = cfg.lbfgs_memory.max(1);
            self.cache = Some((dim, PANOCCache::new(dim, cfg.tolerance, memory)));
        }
        let base = Smoothing {
            weight: cfg.weight,
            margin_m: cfg.margin_m,
            ..Smoothing::default()
        };

        problem.prepare(&base, &mut self.smooth);

        let mut best_score = self.screen_starts(problem, bounds, starts, &base, &mut stats, best);
        let Some((_, cache)) = self.cache.as_mut() else {
            return (best_score, stats);
        };

        let rect = Rectangle::new(Some(&bounds.lo), Some(&bounds.hi));
        let evaluations = Cell::new(0u32);
        let rounds = Rounds {
            cfg,
            problem,
            rect: &rect,
            evaluations: &evaluations,
            smooth: &self.smooth,
        };
        'starts: for &(_, k) in self.order.iter().take(cfg.starts.max(1)) {
            self.x.copy_from_slice(starts.get(k));
            bounds.clamp(&mut self.x);
            let mut sm = base;
            let mut last = Score::WORST;
            for _ in 0..cfg.rounds.max(1) {
                if budget.exhausted() {
                    stats.cut_short = true;
                    break 'starts;
                }
                // A failed round keeps the last good iterate.
                if !rounds.run(
                    &sm,
                    cache,
                    &mut self.x,
                    &mut self.cand,
                    &mut self.centre,
                    &mut stats,
                ) {
                    break;
                }
                let tr = layout.project_speed(&mut self.cand, v_max);
                let sc = problem.score(&tr);
                if sc.better_than(&best_score) {
                    best_score = sc;
                    best.copy_from_slice(&self.cand);
                }
                // Feasible: go on from here (the proximal centre moves) while it
                // still improves; infeasible: raise the penalty weight.
                if sc.violation <= FEASIBLE_TOL {
                    if last.violation <= FEASIBLE_TOL
                        && sc.objective > last.objective - 1e-3 * (1.0 + last.objective.abs())
                    {
                        break;
                    }
                } else {
                    // Still infeasible after a heavier round that did not cut
                    // the violation by `STALL_DROP`: heavier rounds will not
                    // make it feasible either (the next start, or the rescue).
                    if last.violation > FEASIBLE_TOL
                        && last.violation.is_finite()
                        && sc.violation > (1.0 - STALL_DROP) * last.violation
                    {
                        break;
                    }
                    sm.weight *= cfg.weight_growth;
                }
                last = sc;
            }
        }
        stats.evaluations += evaluations.get();
        (best_score, stats)
    }

    /// Screens the starts by smooth cost at weight `base` into `self.order`
    /// (best first) and judges each start as it is (clamped, speed-projected):
    /// returns the best score, whose point goes to `best`.
    fn screen_starts(
        &mut self,
        problem: &dyn Planning,
        bounds: &SearchBox,
        starts: &Starts,
        base: &Smoothing,
        stats: &mut SolveStats,
        best: &mut [f64],
    ) -> Score {
        let layout = problem.layout();
        let v_max = problem.v_max_mps();
        let mut best_score = Score::WORST;
        // Screen the starts by smooth cost; judge each start as it is.
        self.order.clear();
        for k in 0..starts.len() {
            self.x.copy_from_slice(starts.get(k));
            bounds.clamp(&mut self.x);
            let c = problem.smooth_cost(&self.x, base, &self.smooth, None);
            stats.evaluations += 1;
            self.order
                .push((if c.is_finite() { c } else { f64::INFINITY }, k));
            let tr = layout.project_speed(&mut self.x, v_max);
            let sc = problem.score(&tr);
            if sc.better_than(&best_score) {
                best_score = sc;
                best.copy_from_slice(&self.x);
            }
        }
        self.order
            .sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        best_score
    }
}

/// What every PANOC round of one solve reads.
struct Rounds<'a> {
    cfg: &'a PanocConfig,
    problem: &'a dyn Planning,
    rect: &'a Rectangle<'a>,
    /// Cost and gradient evaluations, counted by the closures PANOC calls.
    evaluations: &'a Cell<u32>,
    smooth: &'a SmoothCache,
}

impl Rounds<'_> {
    /// One PANOC round from `x` at penalty weights `sm`, with the proximal
    /// centre at `x`: on success the new iterate goes to `x` and `cand` and it
    /// returns `true`; a failed round leaves `x` as it was and returns `false`.
    fn run(
        &self,
        sm: &Smoothing,
        cache: &mut PANOCCache<f64>,
        x: &mut [f64],
        cand: &mut [f64],
        centre: &mut Vec<f64>,
        stats: &mut SolveStats,
    ) -> bool {
        let cfg = self.cfg;
        let problem = self.problem;
        let evaluations = self.evaluations;
        centre.clear();
        centre.extend_from_slice(x);
        let centre = &*centre;
        let smooth = self.smooth;
        let mu = cfg.proximal;
        let cost = |u: &[f64], c: &mut f64| {
            evaluations.set(evaluations.get() + 1);
            *c = problem.smooth_cost(u, sm, smooth, None) + proximal(mu, centre, u, None);
            if c.is_finite() {
                Ok(())
            } else {
                Err(SolverError::Cost("non-finite smooth cost"))
            }
        };
        let grad = |u: &[f64], g: &mut [f64]| {
            evaluations.set(evaluations.get() + 1);
            let c = problem.smooth_cost(u, sm, smooth, Some(g)) + proximal(mu, centre, u, Some(g));
            if c.is_finite() && g.iter().all(|v| v.is_finite()) {
                Ok(())
            } else {
                Err(SolverError::Cost("non-finite smooth gradient"))
            }
        };
        let pb = Problem::new(self.rect, grad, cost);
        let mut opt = PANOCOptimizer::new(pb, cache)
            .with_tolerance(round_tolerance(cfg, sm.weight))
            .with_max_iter(cfg.iterations.max(1));
        cand.copy_from_slice(x);
        match opt.solve(cand) {
            Ok(status) => {
                stats.iterations += status.iterations() as u32;
                x.copy_from_slice(cand);
                true
            }
            Err(_) => false,
        }
    }
}

/// The tolerance of a round at penalty weight `weight`. The step PANOC measures
/// is `gamma` times its gradient mapping, and `gamma` shrinks like `1 / weight`
/// once the penalties dominate the Lipschitz constant: a fixed tolerance would
/// stop the stiff last rounds, the ones that make a plan feasible, long before
/// they converge (measured: 770 safety stops on the 256-agent warehouse against
/// 42 with the old 1e-8), and a tolerance divided by the whole weight ratio
/// (a fixed tolerance on the gradient mapping) costs the tail (step 1 + step 2
/// p99 at 25 agents 5.8 against 5.4 ms). Dividing by its square root keeps
/// both: 19 safety stops there, and the 25-agent tail of docs/performance.md.
pub fn round_tolerance(cfg: &PanocConfig, weight: f64) -> f64 {
    cfg.tolerance * (cfg.weight / weight).sqrt()
}

/// `mu/2 |u - centre|^2`, adding its gradient to `grad` when given.
fn proximal(mu: f64, centre: &[f64], u: &[f64], grad: Option<&mut [f64]>) -> f64 {
    let mut c = 0.0;
    match grad {
        Some(g) => {
            for ((gi, ui), ci) in g.iter_mut().zip(u).zip(centre) {
                let d = ui - ci;
                c += d * d;
                *gi += mu * d;
            }
        }
        None => {
            for (ui, ci) in u.iter().zip(centre) {
                let d = ui - ci;
                c += d * d;
            }
        }
    }
    0.5 * mu * c
}
