//! The solver interface: one search over a planning problem, from structured
//! starts, inside a box, with a budget. Two implementations, chosen per run
//! (`[solver] kind`): particle swarm ([`crate::pso::Pso`]) and PANOC
//! ([`crate::panoc::Panoc`]).
//!
//! Both return the best decision vector found, already projected onto the speed
//! bound, and its exact score; both are deterministic given the problem, the
//! starts and the generator (PANOC draws nothing), whatever the threads.

use rand_chacha::ChaCha8Rng;

use shared_types::Trajectory;

use crate::budget::Budget;
use crate::panoc::Panoc;
use crate::problem::{Opt1, Opt2};
use crate::pso::Pso;
use crate::score::{Score, SolveStats, FEASIBLE_TOL};
use crate::smooth::Planning;
use crate::starts::{SearchBox, Starts};
use crate::{Plan, SolverConfig};

/// Which solver plans.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SolverKind {
    /// Particle swarm with feasibility rules (the reference).
    #[default]
    Pso,
    /// PANOC on smooth penalties with analytic gradients, multi-start.
    Panoc,
}

impl SolverKind {
    pub const ALL: [SolverKind; 2] = [SolverKind::Pso, SolverKind::Panoc];

    pub fn name(self) -> &'static str {
        match self {
            SolverKind::Pso => "pso",
            SolverKind::Panoc => "panoc",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// Whether the solver uses the starts beyond PSO's structured ones
    /// (localized detours, warm start).
    pub fn wants_extra_starts(self) -> bool {
        self == SolverKind::Panoc
    }
}

/// One search: minimize `problem` from `starts` inside `bounds`.
pub trait Solver {
    #[allow(clippy::too_many_arguments)]
    fn solve(
        &mut self,
        cfg: &SolverConfig,
        problem: &dyn Planning,
        bounds: &SearchBox,
        starts: &Starts,
        rng: &mut ChaCha8Rng,
        budget: &mut dyn Budget,
        best: &mut Vec<f64>,
    ) -> (Score, SolveStats);
}

impl Solver for Pso {
    fn solve(
        &mut self,
        cfg: &SolverConfig,
        problem: &dyn Planning,
        bounds: &SearchBox,
        starts: &Starts,
        rng: &mut ChaCha8Rng,
        budget: &mut dyn Budget,
        best: &mut Vec<f64>,
    ) -> (Score, SolveStats) {
        let layout = problem.layout();
        let v_max = problem.v_max_mps();
        self.minimize(
            &cfg.pso,
            &bounds.lo,
            &bounds.hi,
            rng,
            budget,
            |k, rng, x| starts.fill(k, rng, x),
            |x| {
                let tr = layout.project_speed(x, v_max);
                problem.score(&tr)
            },
            best,
        )
    }
}

impl Solver for Panoc {
    fn solve(
        &mut self,
        cfg: &SolverConfig,
        problem: &dyn Planning,
        bounds: &SearchBox,
        starts: &Starts,
        _rng: &mut ChaCha8Rng,
        budget: &mut dyn Budget,
        best: &mut Vec<f64>,
    ) -> (Score, SolveStats) {
        self.minimize(&cfg.panoc, problem, bounds, starts, budget, best)
    }
}

/// Both solvers with the buffers a solve needs, reused across solves (one per
/// agent).
#[derive(Debug, Clone, Default)]
pub struct Workspace {
    pso: Pso,
    panoc: Panoc,
    starts: Starts,
    search_box: SearchBox,
    best: Vec<f64>,
    rescue: Vec<f64>,
}

impl Workspace {
    /// Solves OPT1 with the configured solver; `warm` is the previous presumed
    /// trajectory (used by the gradient solver when it ends at this goal).
    pub fn opt1(
        &mut self,
        cfg: &SolverConfig,
        problem: &Opt1<'_>,
        warm: Option<&Trajectory>,
        rng: &mut ChaCha8Rng,
        budget: &mut dyn Budget,
    ) -> Plan {
        self.starts
            .opt1(problem, warm, cfg.kind.wants_extra_starts());
        self.search_box.set(
            &problem.layout,
            problem.params,
            self.starts.t_ref(),
            problem.arrive_after_s,
        );
        self.solve(cfg, problem, false, rng, budget)
    }

    /// Solves OPT2 with the configured solver; `warm` is the previous final
    /// trajectory.
    pub fn opt2(
        &mut self,
        cfg: &SolverConfig,
        problem: &Opt2<'_>,
        warm: Option<&Trajectory>,
        rng: &mut ChaCha8Rng,
        budget: &mut dyn Budget,
    ) -> Plan {
        self.starts
            .opt2(problem, warm, cfg.kind.wants_extra_starts());
        self.search_box.set(
            &problem.layout,
            problem.params,
            self.starts.t_ref(),
            problem.arrive_after_s,
        );
        self.solve(cfg, problem, cfg.panoc.rescue, rng, budget)
    }

    /// `rescue`: with PANOC, search again with PSO when nothing feasible was
    /// found (OPT2 only: its feasibility is what keeps agents apart; OPT1's
    /// conflicts are often infeasible for both solvers, and only shape the
    /// presumed trajectory).
    fn solve(
        &mut self,
        cfg: &SolverConfig,
        problem: &dyn Planning,
        rescue: bool,
        rng: &mut ChaCha8Rng,
        budget: &mut dyn Budget,
    ) -> Plan {
        let solver: &mut dyn Solver = match cfg.kind {
            SolverKind::Pso => &mut self.pso,
            SolverKind::Panoc => &mut self.panoc,
        };
        let (mut score, mut stats) = solver.solve(
            cfg,
            problem,
            &self.search_box,
            &self.starts,
            rng,
            budget,
            &mut self.best,
        );
        // A local method can miss the feasible region where it is small or far
        // from every start: then a small swarm searches globally (the rescue),
        // and the better of the two by Deb's rules is kept.
        if cfg.kind == SolverKind::Panoc
            && rescue
            && score.violation > FEASIBLE_TOL
            && !stats.cut_short
        {
            let small = SolverConfig {
                pso: cfg.pso.rescue(),
                ..*cfg
            };
            let (rescue_score, rescue_stats) = self.pso.solve(
                &small,
                problem,
                &self.search_box,
                &self.starts,
                rng,
                budget,
                &mut self.rescue,
            );
            stats.iterations += rescue_stats.iterations;
            stats.evaluations += rescue_stats.evaluations;
            stats.cut_short |= rescue_stats.cut_short;
            stats.rescued = true;
            if rescue_score.better_than(&score) {
                score = rescue_score;
                std::mem::swap(&mut self.best, &mut self.rescue);
            }
        }
        let trajectory = problem
            .layout()
            .project_speed(&mut self.best, problem.v_max_mps());
        Plan {
            trajectory,
            score,
            stats,
            optimized: true,
        }
    }
}
