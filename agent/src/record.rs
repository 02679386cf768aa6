//! Planning problems as owned values, so that benchmarks can replay the very
//! problems a fleet solved with either solver (`AgentCore::record_problems`).
//! Recording allocates; it is off unless asked for.

use rand_chacha::ChaCha8Rng;

use shared_types::{Conflict, Obstacle, PlanningParams, StraightLine, Trajectory, Vec2};

use crate::budget::Budget;
use crate::problem::{IntentionSamples, Layout, Opt1, Opt2, Sampling, WindowSamples};
use crate::solver::Workspace;
use crate::{Plan, SolverConfig};

/// Which problem, with its own inputs.
#[derive(Debug, Clone, PartialEq)]
pub enum Inputs {
    Opt1 {
        guess: StraightLine,
        conflicts: Vec<Conflict>,
        obstacles: Vec<Obstacle>,
        intentions: Vec<Trajectory>,
        bodies: Vec<Vec2>,
        path: Vec<Vec2>,
    },
    Opt2 {
        presumed: Box<Trajectory>,
        neighbours: Vec<Trajectory>,
        bodies: Vec<Vec2>,
        obstacles: Vec<Obstacle>,
    },
}

/// One planning problem as a solver saw it, with its generator's state and its
/// warm start.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded {
    pub layout: Layout,
    pub params: PlanningParams,
    pub sampling: Sampling,
    pub inputs: Inputs,
    pub tail_s: f64,
    pub due_s: f64,
    pub arrive_after_s: f64,
    pub warm: Option<Trajectory>,
    pub rng: ChaCha8Rng,
}

impl Recorded {
    pub fn opt1(p: &Opt1<'_>, warm: Option<Trajectory>, rng: &ChaCha8Rng) -> Self {
        Self {
            layout: p.layout,
            params: *p.params,
            sampling: *p.sampling,
            inputs: Inputs::Opt1 {
                guess: p.guess,
                conflicts: p.conflicts.to_vec(),
                obstacles: p.obstacles.to_vec(),
                intentions: p.intentions.to_vec(),
                bodies: p.bodies.to_vec(),
                path: p.path.to_vec(),
            },
            tail_s: p.tail_s,
            due_s: p.due_s,
            arrive_after_s: p.arrive_after_s,
            warm,
            rng: rng.clone(),
        }
    }

    pub fn opt2(p: &Opt2<'_>, warm: Option<Trajectory>, rng: &ChaCha8Rng) -> Self {
        Self {
            layout: p.layout,
            params: *p.params,
            sampling: *p.sampling,
            inputs: Inputs::Opt2 {
                presumed: Box::new(*p.presumed),
                neighbours: p.neighbours.to_vec(),
                bodies: p.bodies.to_vec(),
                obstacles: p.obstacles.to_vec(),
            },
            tail_s: p.tail_s,
            due_s: p.due_s,
            arrive_after_s: p.arrive_after_s,
            warm,
            rng: rng.clone(),
        }
    }

    /// 1 for OPT1, 2 for OPT2.
    pub fn step(&self) -> u8 {
        match self.inputs {
            Inputs::Opt1 { .. } => 1,
            Inputs::Opt2 { .. } => 2,
        }
    }

    /// Solves the problem again with `cfg`'s solver (the sampling recorded is
    /// kept), from the recorded generator state.
    pub fn solve(&self, work: &mut Workspace, cfg: &SolverConfig, budget: &mut dyn Budget) -> Plan {
        let mut rng = self.rng.clone();
        match &self.inputs {
            Inputs::Opt1 {
                guess,
                conflicts,
                obstacles,
                intentions,
                bodies,
                path,
            } => {
                let pb = Opt1 {
                    layout: self.layout,
                    params: &self.params,
                    sampling: &self.sampling,
                    guess: *guess,
                    conflicts,
                    obstacles,
                    intentions,
                    bodies,
                    tail_s: self.tail_s,
                    due_s: self.due_s,
                    arrive_after_s: self.arrive_after_s,
                    seen: IntentionSamples::new(self.layout.t0, intentions),
                    path,
                };
                work.opt1(cfg, &pb, self.warm.as_ref(), &mut rng, budget)
            }
            Inputs::Opt2 {
                presumed,
                neighbours,
                bodies,
                obstacles,
            } => {
                let pb = Opt2 {
                    layout: self.layout,
                    params: &self.params,
                    sampling: &self.sampling,
                    presumed,
                    neighbours,
                    bodies,
                    obstacles,
                    tail_s: self.tail_s,
                    due_s: self.due_s,
                    arrive_after_s: self.arrive_after_s,
                    window: WindowSamples::new(
                        self.layout.t0,
                        &self.params,
                        &self.sampling,
                        presumed,
                        neighbours,
                    ),
                };
                work.opt2(cfg, &pb, self.warm.as_ref(), &mut rng, budget)
            }
        }
    }
}
