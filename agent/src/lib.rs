//! One AGV's planner (§IV of the paper): step 1 plans a presumed trajectory per
//! considered resource (OPT1) and chooses the resource of least completion time
//! (11)-(12); step 2 plans the final trajectory (OPT2) against the presumed
//! trajectories of the higher-priority neighbours.
//!
//! Pure: no I/O, no clock, no iceoryx2. The runtime passes time as an argument, a
//! [`budget::Budget`] to cut a search short, and receives plain values. Every
//! random draw comes from a generator seeded by (run seed, agent, cycle, step,
//! resource), so a seed fixes the result whatever the thread or process layout.

pub mod budget;
pub mod panoc;
pub mod problem;
pub mod pso;
pub mod record;
/// The free-space grid and shortest paths (in `shared-types`: the supervisor's
/// liveness rule measures progress on it too).
pub use shared_types::roadmap;
pub mod safety;
pub mod score;
pub mod smooth;
pub mod solver;
pub mod starts;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use shared_types::{
    AgentId, AgentState, Conflict, Directive, JobSpec, Obstacle, PlanningParams, ResourceId,
    ResourceSite, StraightLine, Trajectory, Vec2, MAX_CANDIDATES,
};

use budget::Budget;
use panoc::PanocConfig;
use problem::{Layout, Opt1, Opt2, Sampling};
use pso::PsoConfig;
use record::Recorded;
use safety::{Breach, Gate};
use score::{Score, SolveStats, FEASIBLE_TOL};
use solver::{SolverKind, Workspace};

/// Times OPT1 is solved again with the obstacles its plan went near that it
/// had not seen (`widen_near`).
const WIDEN_ROUNDS: usize = 2;

/// Solver settings of an agent: which solver plans, the settings of each, and
/// how the problems are sampled.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SolverConfig {
    pub kind: SolverKind,
    pub pso: PsoConfig,
    pub panoc: PanocConfig,
    pub sampling: Sampling,
}

/// The outcome of one optimization (or of a shortcut that needed none).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plan {
    pub trajectory: Trajectory,
    pub score: Score,
    pub stats: SolveStats,
    /// `false` when no search was needed (no conflict, no neighbour).
    pub optimized: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step1Result {
    pub resource: ResourceId,
    pub plan: Plan,
    /// Completion time (11) of each considered candidate, `NaN` where not considered
    /// (same order as the spec's candidates).
    pub completion_s: [f64; MAX_CANDIDATES],
    /// Number of collision conflicts (all considered resources).
    pub conflicts: usize,
    pub solves: usize,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step2Result {
    pub plan: Plan,
    /// Dense violation of (22)-(23) over the guaranteed window of the plan
    /// planned (before the safety gate).
    pub violation: f64,
    /// The safety gate refused the plan: the agent stops where it is for this
    /// period (`plan.trajectory` is the stop), and why.
    pub stopped: Option<Breach>,
    pub neighbours: usize,
    /// OPT2 was searched (`false`: the presumed trajectory was kept as it is,
    /// or there was nothing to plan).
    pub searched: bool,
}

/// Splitmix64 finalizer: a well-mixed 64-bit value from a few integers.
pub fn mix_seed(parts: &[u64]) -> u64 {
    let mut h: u64 = 0x9E37_79B9_7F4A_7C15;
    for &p in parts {
        h ^= p
            .wrapping_add(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(h << 6)
            .wrapping_add(h >> 2);
        let mut z = h;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        h = z ^ (z >> 31);
    }
    h
}

/// The part of an agent's state an update may change before it is void (a
/// missed deadline): [`AgentCore::checkpoint`], [`AgentCore::stop`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Checkpoint {
    resource: ResourceId,
}

/// The resource an agent released now heads to first: the one of least
/// straight-line completion time with the waits published now (the same choice
/// `ct_bar` of (25) is measured against). One function for the agent and for
/// the orchestrator's record of the release.
pub fn first_resource(
    spec: &JobSpec,
    resources: &[ResourceSite],
    v_max_mps: f64,
    waits_s: &[f64],
) -> ResourceId {
    let mut best = (
        f64::INFINITY,
        spec.candidates
            .as_slice()
            .first()
            .copied()
            .unwrap_or_default(),
    );
    for (k, &b) in spec.candidates.iter().enumerate() {
        let input = resources.get(b.index()).map_or(spec.start, |s| s.input);
        let w = waits_s.get(b.index()).copied().unwrap_or(0.0);
        let ct = spec.start.dist(input) / v_max_mps + w + spec.opt_s[k];
        if ct < best.0 {
            best = (ct, b);
        }
    }
    best.1
}

/// One agent: its spec, its state, its last plans and reusable solver buffers.
#[derive(Debug, Clone)]
pub struct AgentCore {
    pub id: AgentId,
    pub spec: JobSpec,
    params: PlanningParams,
    resources: Vec<ResourceSite>,
    obstacles: Vec<Obstacle>,
    solver: SolverConfig,
    run_seed: u64,
    pub position: Vec2,
    pub velocity: Vec2,
    pub resource: ResourceId,
    pub active: bool,
    pub arrived: bool,
    /// Arrival time at the resource input, once arrived.
    pub arrival_s: Option<f64>,
    presumed: Option<Trajectory>,
    last_final: Option<(Trajectory, ResourceId)>,
    /// Presumed trajectories of the higher-priority neighbours at the last update.
    last_intentions: Vec<(AgentId, Trajectory)>,
    intentions: Vec<Trajectory>,
    work: Workspace,
    x: Vec<f64>,
    neighbour_paths: Vec<Trajectory>,
    conflicts: Vec<Conflict>,
    near_obstacles: Vec<Obstacle>,
    /// The resources' inputs (the gate's exits).
    exits: Vec<Vec2>,
    /// Free space around the obstacles, built when a straight line to a goal
    /// is first blocked (`roadmap`), and the last path found on it.
    roadmap: Option<roadmap::Roadmap>,
    path: Vec<Vec2>,
    /// Every planning problem solved, when recording (benchmarks).
    recorded: Option<Vec<Recorded>>,
    /// Step 1 skips the candidates whose lower bound cannot win (on by
    /// default; off only to check that it changes no choice).
    pub prune_candidates: bool,
}

impl AgentCore {
    pub fn new(
        spec: JobSpec,
        params: PlanningParams,
        resources: &[ResourceSite],
        obstacles: &[Obstacle],
        solver: SolverConfig,
        run_seed: u64,
    ) -> Self {
        let initial = AgentState::initial(&spec);
        Self {
            id: spec.agent,
            spec,
            params,
            resources: resources.to_vec(),
            obstacles: obstacles.to_vec(),
            solver,
            run_seed,
            position: initial.position,
            velocity: initial.velocity,
            resource: initial.resource,
            active: false,
            arrived: false,
            arrival_s: None,
            presumed: None,
            last_final: None,
            last_intentions: Vec::new(),
            intentions: Vec::new(),
            work: Workspace::default(),
            x: Vec::new(),
            neighbour_paths: Vec::new(),
            conflicts: Vec::new(),
            near_obstacles: Vec::new(),
            exits: resources.iter().map(|r| r.input).collect(),
            roadmap: None,
            path: Vec::new(),
            recorded: None,
            prune_candidates: true,
        }
    }

    fn input_of(&self, r: ResourceId) -> Vec2 {
        self.resources
            .get(r.index())
            .map(|s| s.input)
            .unwrap_or(self.position)
    }

    /// Release onto the floor, heading to [`first_resource`].
    pub fn activate(&mut self, waits_s: &[f64]) {
        self.active = true;
        self.resource = first_resource(&self.spec, &self.resources, self.params.v_max_mps, waits_s);
    }

    /// The update starts where the orchestrator, which plays the vehicles,
    /// recorded this agent at `tau_k` (a release included: active, heading to
    /// its first resource). The agent's own account differs from the record
    /// only when a final trajectory of it was not executed (published after
    /// its period, realtime) or a release came while it was stalled: the
    /// record is the truth, and a plan it no longer stands on is void.
    pub fn adopt(&mut self, s: &AgentState) {
        if self.position != s.position || self.velocity != s.velocity {
            self.last_final = None;
        }
        self.position = s.position;
        self.velocity = s.velocity;
        self.resource = s.resource;
        self.active = s.active != 0;
        self.arrived = s.arrived != 0;
        if !self.arrived {
            self.arrival_s = None;
        }
    }

    /// A new leg (a shift's next operation, unload or parking; algorithm.md
    /// §10): the agent starts over from `spec.start` with `spec`, nothing of
    /// the last leg's plans kept. A no-op when the spec is the current one.
    pub fn assign(&mut self, spec: JobSpec) {
        if spec == self.spec {
            return;
        }
        let initial = AgentState::initial(&spec);
        self.spec = spec;
        self.position = initial.position;
        self.velocity = initial.velocity;
        self.resource = initial.resource;
        self.active = false;
        self.arrived = false;
        self.arrival_s = None;
        self.presumed = None;
        self.last_final = None;
        self.last_intentions.clear();
    }

    pub fn state(&self, cycle: u64) -> AgentState {
        AgentState {
            agent: self.id,
            active: self.active as u8,
            arrived: self.arrived as u8,
            resource: self.resource,
            reserved: [0; 3],
            cycle,
            position: self.position,
            velocity: self.velocity,
        }
    }

    /// Starts (or stops) keeping a copy of every planning problem this agent
    /// solves; [`AgentCore::take_recorded`] hands them over.
    pub fn record_problems(&mut self, on: bool) {
        self.recorded = on.then(Vec::new);
    }

    pub fn take_recorded(&mut self) -> Vec<Recorded> {
        self.recorded
            .as_mut()
            .map(std::mem::take)
            .unwrap_or_default()
    }

    pub fn presumed(&self) -> Option<&Trajectory> {
        self.presumed.as_ref()
    }

    pub fn last_final(&self) -> Option<&Trajectory> {
        self.last_final.as_ref().map(|(t, _)| t)
    }

    fn layout(&self, tau_s: f64, goal: Vec2) -> Layout {
        Layout {
            n: (self.params.n_control_points as usize).clamp(4, shared_types::MAX_CONTROL_POINTS),
            t0: tau_s,
            p0: self.position,
            v0: self.velocity,
            goal,
        }
    }

    /// What follows the arrival at candidate `k` = `b`, s: the published wait
    /// `w_b`, the fictive wait `wp_ib` of (12) (the processing times of the
    /// higher-priority neighbours heading to `b`), and the own processing time
    /// (11).
    fn tail_s(&self, d: &Directive, waits_s: &[f64], k: usize, b: ResourceId) -> f64 {
        let wp: f64 =
            d.hp.iter()
                .filter(|h| h.resource == b)
                .map(|h| h.opt_s)
                .sum();
        let w = waits_s.get(b.index()).copied().unwrap_or(0.0);
        w + wp + self.spec.opt_s[k]
    }

    fn rng(&self, cycle: u64, step: u64, k: u64) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(mix_seed(&[self.run_seed, self.id.0 as u64, cycle, step, k]))
    }

    /// Step 1: presumed trajectory and resource choice.
    pub fn step1(
        &mut self,
        d: &Directive,
        waits_s: &[f64],
        budget: &mut dyn Budget,
    ) -> Step1Result {
        let tau = d.tau_s;
        let p = self.params;
        let mut completion = [f64::NAN; MAX_CANDIDATES];
        let mut chosen: Option<(Score, f64, ResourceId, Plan)> = None;
        let mut solves = 0;
        let candidates = self.spec.candidates;
        self.keep_intentions(d);
        let intentions = std::mem::take(&mut self.intentions);
        if d.yields().is_some() {
            // Giving way (docs/liveness.md): one plan, back to where the
            // supervisor said; the resource stays chosen.
            let b = self.resource;
            let k = candidates.iter().position(|&c| c == b).unwrap_or(0);
            let (plan, _, solved) = self.plan_to(d, k, b, waits_s, &intentions, budget);
            self.intentions = intentions;
            let plan = self.publishable(d, plan);
            self.presumed = Some(plan.trajectory);
            return Step1Result {
                resource: b,
                plan,
                completion_s: completion,
                conflicts: d.conflicts.len(),
                solves: solved as usize,
            };
        }
        // The current resource keeps a margin (`switch_margin_s`, 0.5 s by
        // default) against dithering.
        let current = self.resource;
        let keep = move |b: ResourceId| {
            if b == current {
                p.switch_margin_s
            } else {
                0.0
            }
        };
        // Candidates in the order of a lower bound of their key's objective
        // (no trajectory beats the straight line at v_max, and the tail does
        // not depend on the plan); a candidate whose bound cannot beat a
        // feasible choice already made is not solved. Ties go to the earlier
        // candidate, as in spec order: the choice is the one every candidate
        // solved would give (`pruning_candidates_chooses_what_solving_all_does`).
        let mut order: Vec<(f64, usize)> = candidates
            .iter()
            .enumerate()
            .filter(|&(_, &b)| d.may_schedule() || b == self.resource)
            .map(|(k, &b)| {
                let fastest = self.position.dist(self.input_of(b)) / p.v_max_mps;
                let bound = tau + fastest * (1.0 - 1e-9) + self.tail_s(d, waits_s, k, b) - keep(b);
                (bound, k)
            })
            .collect();
        order.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
        let mut chosen_k = usize::MAX;
        for (bound, k) in order {
            let b = candidates.as_slice()[k];
            if self.prune_candidates {
                if let Some((s, _, _, _)) = &chosen {
                    let feasible = s.violation <= FEASIBLE_TOL;
                    if feasible && (bound > s.objective || (bound == s.objective && k > chosen_k)) {
                        continue;
                    }
                }
            }
            let (plan, tail, solved) = self.plan_to(d, k, b, waits_s, &intentions, budget);
            if solved {
                solves += 1;
            }
            let ct = tau + plan.trajectory.duration_s + tail;
            completion[k] = ct;
            // Feasible first, then least completion time (less the margin).
            let key = Score {
                objective: ct - keep(b),
                violation: plan.score.violation,
            };
            let wins = chosen.as_ref().is_none_or(|(s, _, _, _)| {
                key.better_than(s) || (!s.better_than(&key) && k < chosen_k)
            });
            if wins {
                chosen = Some((key, ct, b, plan));
                chosen_k = k;
            }
        }
        self.intentions = intentions;
        let (_, _, resource, plan) = chosen.unwrap_or_else(|| {
            let tr = Trajectory::hold(self.position, tau);
            (
                Score::WORST,
                f64::NAN,
                self.resource,
                Plan {
                    trajectory: tr,
                    score: Score::WORST,
                    stats: SolveStats::default(),
                    optimized: false,
                },
            )
        });
        self.resource = resource;
        let plan = self.publishable(d, plan);
        self.presumed = Some(plan.trajectory);
        Step1Result {
            resource,
            plan,
            completion_s: completion,
            conflicts: d.conflicts.len(),
            solves,
        }
    }

    /// The presumed trajectory to publish \[extension\] (docs/safety.md,
    /// "Standing still is a promise"): a plan that the safety gate would
    /// refuse against what is known at `tau_k` already (the bodies, the
    /// obstacles, the floor) is replaced by standing still here, which the
    /// agent then does exactly (step 2), so that its lower-priority
    /// neighbours avoid where it stands, not a way it will not take.
    fn publishable(&self, d: &Directive, plan: Plan) -> Plan {
        let gate = Gate {
            params: &self.params,
            t0: d.tau_s,
            presumed: &plan.trajectory,
            neighbours: &[],
            bodies: d.bodies.as_slice(),
            obstacles: &self.obstacles,
            exits: &self.exits,
            goal: self.input_of(self.resource),
            unchecked: false,
        };
        if gate.check(&plan.trajectory).is_ok() {
            return plan;
        }
        Plan {
            trajectory: Trajectory::hold(self.position, d.tau_s),
            optimized: false,
            ..plan
        }
    }

    /// The last known intentions of the current higher-priority neighbours
    /// (`d.hp`), into `self.intentions`.
    fn keep_intentions(&mut self, d: &Directive) {
        self.intentions.clear();
        for (id, tr) in &self.last_intentions {
            if d.hp.iter().any(|h| h.agent == *id) {
                self.intentions.push(*tr);
            }
        }
    }

    /// OPT1 for candidate `k` (resource `b`): the presumed plan to `b`, its
    /// completion offset `tail` (waits plus processing, (11)) and whether a
    /// search was run.
    fn plan_to(
        &mut self,
        d: &Directive,
        k: usize,
        b: ResourceId,
        waits_s: &[f64],
        intentions: &[Trajectory],
        budget: &mut dyn Budget,
    ) -> (Plan, f64, bool) {
        let tau = d.tau_s;
        let p = self.params;
        // Giving way: to the supervisor's point, no lateness, no queue.
        let yielding = d.yields().is_some();
        let goal = match yielding {
            true => d.yield_goal,
            false => self.input_of(b),
        };
        let layout = self.layout(tau, goal);
        let mut guess = StraightLine::fastest(self.position, goal, tau, p.v_max_mps);
        if !yielding && d.guess_duration_s[k] > guess.duration_s {
            guess.duration_s = d.guess_duration_s[k];
        }
        self.find_path(goal);
        self.gather_near(d, b, &guess);
        let tail = match yielding {
            true => 0.0,
            false => self.tail_s(d, waits_s, k, b),
        };
        let conflicts = std::mem::take(&mut self.conflicts);
        let mut obstacles = std::mem::take(&mut self.near_obstacles);
        let sampling = self.solver.sampling;
        let mut solved = false;
        let mut round = 0;
        let plan = loop {
            let problem = Opt1 {
                layout,
                params: &p,
                sampling: &sampling,
                guess,
                conflicts: &conflicts,
                obstacles: &obstacles,
                intentions,
                bodies: d.bodies.as_slice(),
                tail_s: tail,
                due_s: if yielding {
                    f64::INFINITY
                } else {
                    self.spec.due_s
                },
                arrive_after_s: problem::arrival_bound(goal, intentions, p.deadlock_gap_s()),
                seen: problem::IntentionSamples::new(layout.t0, intentions),
                path: &self.path,
            };
            let mut rng = self.rng(d.cycle, 1, b.0 as u64);
            let straight = (conflicts.is_empty() && obstacles.is_empty() && intentions.is_empty())
                .then(|| {
                    self.x.resize(layout.dim(), 0.0);
                    let tr = layout.straight(p.v_max_mps, &mut self.x);
                    (tr, problem.score(&tr))
                })
                // Bodies near the straight line need a search too.
                .filter(|(_, score)| score.violation <= FEASIBLE_TOL);
            let plan = if let Some((tr, score)) = straight {
                Plan {
                    trajectory: tr,
                    score,
                    stats: SolveStats::default(),
                    optimized: false,
                }
            } else {
                solved = true;
                let warm = self.presumed;
                if let Some(rec) = self.recorded.as_mut() {
                    rec.push(Recorded::opt1(&problem, warm, &rng));
                }
                self.work
                    .opt1(&self.solver, &problem, warm.as_ref(), &mut rng, budget)
            };
            // OPT1 saw the obstacles near its guess and its path only; a plan
            // that went near another is solved again with it (docs/liveness.md,
            // "Obstacles the plan went near").
            round += 1;
            if round > WIDEN_ROUNDS || !self.widen_near(&plan.trajectory, &mut obstacles) {
                break plan;
            }
        };
        self.conflicts = conflicts;
        self.near_obstacles = obstacles;
        (plan, tail, solved)
    }

    /// The shortest path from here to `goal` around the obstacles into
    /// `self.path`, when the straight segment is not clear (else empty).
    fn find_path(&mut self, goal: Vec2) {
        self.path.clear();
        let (obstacles, p) = (&self.obstacles, &self.params);
        let clear = roadmap::Roadmap::clearance(p);
        if roadmap::segment_clear(obstacles, clear, self.position, goal) {
            return;
        }
        // The grid only once a straight line is blocked.
        let map = self
            .roadmap
            .get_or_insert_with(|| roadmap::Roadmap::new(obstacles, p));
        map.path(self.position, goal, &mut self.path);
    }

    /// The directive's conflicts for resource `b` (20) into `self.conflicts`, and
    /// the obstacles that may matter near `guess` (24) or near `self.path`
    /// into `self.near_obstacles`.
    fn gather_near(&mut self, d: &Directive, b: ResourceId, guess: &StraightLine) {
        let p = self.params;
        self.conflicts.clear();
        self.conflicts
            .extend(d.conflicts.iter().filter(|c| c.resource == b));
        let clear = p.d_safe_m / 2.0 + p.xi_m;
        self.near_obstacles.clear();
        for o in &self.obstacles {
            let reach = o.radius_m + clear + p.d_safe_m;
            let near_path = self
                .path
                .windows(2)
                .any(|w| shared_types::line::segment_point_distance(w[0], w[1], o.center) < reach);
            if near_path || guess.distance_to_point(o.center) < reach {
                self.near_obstacles.push(*o);
            }
        }
    }

    /// Appends to `near` the obstacles that `tr` passes within the reach
    /// [`Self::gather_near`] keeps and that `near` lacks; whether any was.
    fn widen_near(&self, tr: &Trajectory, near: &mut Vec<Obstacle>) -> bool {
        let p = self.params;
        let reach = p.d_safe_m / 2.0 + p.xi_m + p.d_safe_m;
        let m = self.solver.sampling.path_samples.max(1);
        // The plan's samples once, then every obstacle against them.
        let samples: Vec<Vec2> = (0..=m)
            .map(|k| tr.position(tr.t0_s + tr.duration_s * k as f64 / m as f64))
            .collect();
        let before = near.len();
        for o in &self.obstacles {
            let close = samples
                .iter()
                .any(|q| q.dist(o.center) < o.radius_m + reach);
            if close && !near.contains(o) {
                near.push(*o);
            }
        }
        near.len() > before
    }

    /// Step 2: final trajectory, given the presumed trajectories of the
    /// higher-priority neighbours (`d.hp` order; missing ones are skipped).
    pub fn step2(
        &mut self,
        d: &Directive,
        waits_s: &[f64],
        neighbours: &[(AgentId, Trajectory)],
        budget: &mut dyn Budget,
    ) -> Step2Result {
        self.last_intentions.clear();
        self.last_intentions.extend_from_slice(neighbours);
        let mut paths = std::mem::take(&mut self.neighbour_paths);
        paths.clear();
        paths.extend(neighbours.iter().map(|(_, t)| *t));
        let result = self.step2_with(d, waits_s, &paths, budget);
        self.neighbour_paths = paths;
        result
    }

    fn step2_with(
        &mut self,
        d: &Directive,
        waits_s: &[f64],
        neighbours: &[Trajectory],
        budget: &mut dyn Budget,
    ) -> Step2Result {
        let p = self.params;
        let tau = d.tau_s;
        let Some(presumed) = self.presumed else {
            let tr = self.stop_trajectory(tau);
            self.last_final = Some((tr, self.resource));
            return Step2Result {
                plan: Plan {
                    trajectory: tr,
                    score: Score::WORST,
                    stats: SolveStats::default(),
                    optimized: false,
                },
                violation: 0.0,
                stopped: Some(Breach::Tube),
                neighbours: 0,
                searched: false,
            };
        };
        let b = self.resource;
        let k = self
            .spec
            .candidates
            .iter()
            .position(|&c| c == b)
            .unwrap_or(0);
        // Giving way (docs/liveness.md) changes step 1's goal only: OPT2 keeps
        // the resource's (the final stays within `xi` of the presumed retreat
        // over the window; ending OPT2 at the yield point measured worse).
        let tail_s = self.tail_s(d, waits_s, k, b);
        let layout = self.layout(tau, self.input_of(b));
        let sampling = self.solver.sampling;
        let problem = Opt2 {
            layout,
            params: &p,
            sampling: &sampling,
            presumed: &presumed,
            neighbours,
            bodies: d.bodies.as_slice(),
            obstacles: &self.obstacles,
            tail_s,
            due_s: self.spec.due_s,
            arrive_after_s: problem::arrival_bound(layout.goal, neighbours, p.deadlock_gap_s()),
            window: problem::WindowSamples::new(layout.t0, &p, &sampling, &presumed, neighbours),
        };
        let direct = Plan {
            trajectory: presumed,
            score: problem.score(&presumed),
            stats: SolveStats::default(),
            optimized: false,
        };
        // No higher-priority neighbour: q = q~, unless the stop-safe rule or an
        // obstacle needs a search.
        // Standing still was promised (`publishable`): kept exactly.
        let searched = !(neighbours.is_empty() && direct.score.violation <= FEASIBLE_TOL)
            && presumed.speed_bound() > 0.0;
        let plan = if !searched {
            direct
        } else {
            let mut rng = self.rng(d.cycle, 2, b.0 as u64);
            let warm = self.last_final.map(|(t, _)| t);
            if let Some(rec) = self.recorded.as_mut() {
                rec.push(Recorded::opt2(&problem, warm, &rng));
            }
            self.work
                .opt2(&self.solver, &problem, warm.as_ref(), &mut rng, budget)
        };
        let violation = problem.dense_violation(&plan.trajectory, 0.01);
        // The safety gate: execute only what is proven over the coming period;
        // otherwise stop here (docs/safety.md).
        let gate = Gate {
            params: &p,
            t0: tau,
            presumed: &presumed,
            neighbours,
            bodies: d.bodies.as_slice(),
            obstacles: &self.obstacles,
            exits: &self.exits,
            goal: self.input_of(self.resource),
            unchecked: d.hp_dropped_nearest_m < p.interaction_reach_m()
                || d.bodies_dropped_nearest_m < p.stop_reach_m(),
        };
        let mut chosen = plan;
        // The plan first; if it cannot be proven, the presumed trajectory and the
        // previous final one (the agent is on it at tau_k), which the gate judges
        // by the same rules; then the stop.
        let mut stopped = None;
        if let Err(breach) = gate.check(&plan.trajectory) {
            let previous = self
                .last_final
                .filter(|(_, r)| *r == self.resource)
                .map(|(t, _)| t)
                .filter(|t| t.position(tau).dist(self.position) < 1e-9);
            let backup = [Some(presumed), previous]
                .into_iter()
                .flatten()
                .find(|t| gate.check(t).is_ok());
            chosen.trajectory = backup.unwrap_or_else(|| {
                stopped = Some(breach);
                self.stop_trajectory(tau)
            });
            chosen.optimized = false;
        }
        self.last_final = Some((chosen.trajectory, self.resource));
        Step2Result {
            plan: chosen,
            violation,
            stopped,
            neighbours: neighbours.len(),
            searched,
        }
    }

    /// Staying where the agent is, from `tau_s`: its safe backup (velocity jumps
    /// are admissible (1)-(2)); long enough never to end within a period.
    pub fn stop_trajectory(&self, tau_s: f64) -> Trajectory {
        let mut tr = Trajectory::hold(self.position, tau_s);
        tr.duration_s = (4.0 * self.params.t_c_s).max(1.0);
        tr
    }

    /// What a missed step goes back to (taken at the start of the update).
    pub fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            resource: self.resource,
        }
    }

    /// A missed step (realtime) or a silent update: the agent stops where it
    /// is for this period, and the update's choice is void: it heads to the
    /// resource of `back_to` again. Returns the stop.
    pub fn stop(&mut self, tau_s: f64, back_to: Checkpoint) -> Trajectory {
        let tr = self.stop_trajectory(tau_s);
        self.resource = back_to.resource;
        self.last_final = Some((tr, back_to.resource));
        tr
    }

    /// Moves along the last final trajectory to `t_next` (perfect tracking).
    /// Returns the arrival time when the agent reaches its resource input.
    pub fn advance(&mut self, t_next: f64) -> Option<f64> {
        let (tr, _) = self.last_final?;
        if !self.active {
            return None;
        }
        if tr.t_end() <= t_next && tr.end().dist(self.input_of(self.resource)) < 1e-9 {
            self.position = tr.end();
            self.velocity = Vec2::ZERO;
            self.active = false;
            self.arrived = true;
            self.arrival_s = Some(tr.t_end());
            return self.arrival_s;
        }
        self.position = tr.position(t_next);
        self.velocity = tr.velocity(t_next);
        None
    }
}

#[cfg(test)]
mod tests;

// ---------------------------------------------------------------------------
// Runtime add-on (issue 5, faults; kept apart from the solver code above): the
// agent process adds the last known position of a dead agent as a fixed disc
// obstacle, which OPT1 then avoids like any obstacle of the scenario.
impl AgentCore {
    /// Adds a fixed obstacle for the rest of the run (a dead agent where it stopped).
    pub fn add_obstacle(&mut self, o: Obstacle) {
        self.obstacles.push(o);
        self.roadmap = None;
    }
}
