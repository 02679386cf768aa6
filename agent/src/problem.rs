//! OPT1 and OPT2 as functions of a decision vector.
//!
//! Decision vector `x = [P_2, ..., P_{n-3}, T]` (interior control points, then the
//! duration): `P_0 = p_i` (15), `P_1 = p_i + v_i T delta_0` so that
//! `q'(tau_k) = v_i` (16), `P_{n-2} = P_{n-1} = p_b` (17)-(18). The speed bound (14)
//! is kept exact by projection: a candidate whose derivative control points exceed
//! `v_max` has its duration stretched until they do not ([`Layout::project_speed`]).
//!
//! Constraints checked on samples are made safe between samples by a margin
//! (algorithm.md §6): with relative speed at most `2 v_max`, a sample spacing `h`
//! adds `v_max h` to every distance bound between two moving agents and
//! `v_max h / 2` against a fixed obstacle.

use shared_types::{Conflict, Obstacle, PlanningParams, StraightLine, Trajectory, Vec2};

use crate::score::Score;

/// Where a decision vector's free and fixed control points go.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Layout {
    pub n: usize,
    pub t0: f64,
    pub p0: Vec2,
    pub v0: Vec2,
    pub goal: Vec2,
}

impl Layout {
    pub fn dim(&self) -> usize {
        2 * (self.n - 4) + 1
    }

    pub fn duration_index(&self) -> usize {
        self.dim() - 1
    }

    /// The trajectory a decision vector stands for.
    pub fn build(&self, x: &[f64]) -> Trajectory {
        let n = self.n;
        let t = x[self.duration_index()];
        let mut tr = Trajectory::hold(self.p0, self.t0);
        tr.n_points = n as u32;
        tr.duration_s = t;
        tr.points[0] = self.p0;
        tr.points[1] = self.p0 + self.v0 * (t * shared_types::spline::delta(n, 0));
        for k in 0..n - 4 {
            tr.points[2 + k] = Vec2::new(x[2 * k], x[2 * k + 1]);
        }
        tr.points[n - 2] = self.goal;
        tr.points[n - 1] = self.goal;
        tr
    }

    /// The decision vector of a trajectory with the same layout.
    pub fn encode(&self, tr: &Trajectory, x: &mut [f64]) {
        for k in 0..self.n - 4 {
            x[2 * k] = tr.points[2 + k].x;
            x[2 * k + 1] = tr.points[2 + k].y;
        }
        x[self.duration_index()] = tr.duration_s;
    }

    /// Stretches the duration (never shortens it) to the least value at which the
    /// speed bound holds; returns the projected trajectory.
    ///
    /// With the interior points fixed, `|Q_i| / T` falls as `1 / T` for `i >= 2`;
    /// `Q_1` also depends on `P_1 = p_i + v_i T / (3 (n-3))`, and `|a / T - c| <= v_max`
    /// (`a = (P_2 - p_i) / delta_1`, `c = v_i delta_0 / delta_1`, `|c| <= |v_i|`) is a
    /// quadratic inequality in `1 / T`. `Q_0 = v_i` needs `|v_i| <= v_max`.
    /// (`delta_i = (u_{i+4} - u_{i+1}) / 3`, see `shared_types::spline::delta`.)
    pub fn project_speed(&self, x: &mut [f64], v_max: f64) -> Trajectory {
        use shared_types::spline::delta;
        let n = self.n;
        let ti = self.duration_index();
        let mut t_min: f64 = 1e-3;
        let tr = self.build(x);
        let pts = tr.control_points();
        for i in 2..n - 1 {
            t_min = t_min.max((pts[i + 1] - pts[i]).norm() / (delta(n, i) * v_max));
        }
        let d1 = delta(n, 1);
        let a = (pts[2] - self.p0) / d1;
        let c = self.v0 * (delta(n, 0) / d1);
        let qa = a.norm_sq();
        let qb = -2.0 * a.dot(c);
        let qc = c.norm_sq() - v_max * v_max;
        if qa > 0.0 {
            let disc = qb * qb - 4.0 * qa * qc;
            if disc >= 0.0 {
                let u_max = (-qb + disc.sqrt()) / (2.0 * qa);
                if u_max > 0.0 {
                    t_min = t_min.max(1.0 / u_max);
                }
            }
        }
        x[ti] = x[ti].max(t_min * (1.0 + 1e-12));
        let mut tr = self.build(x);
        // Rounding guard: the closed form is exact up to a few ulps.
        for _ in 0..8 {
            let b = tr.speed_bound();
            if b <= v_max {
                break;
            }
            x[ti] *= (b / v_max) * (1.0 + 1e-9);
            tr = self.build(x);
        }
        tr
    }

    /// The straight reference: interior points on the segment from `P_1` to the
    /// goal, spaced so that every interior derivative control point has the same
    /// length, and the shortest duration that respects `v_max`.
    pub fn straight(&self, v_max: f64, x: &mut [f64]) -> Trajectory {
        let n = self.n;
        let d0 = shared_types::spline::delta(n, 0);
        let inner: f64 = (1..n - 2).map(|i| shared_types::spline::delta(n, i)).sum();
        let mut t = (self.goal.dist(self.p0) / (v_max * inner)).max(1e-3);
        for _ in 0..8 {
            let p1 = self.p0 + self.v0 * (t * d0);
            t = (self.goal.dist(p1) / (v_max * inner)).max(1e-3);
        }
        let p1 = self.p0 + self.v0 * (t * d0);
        let mut acc = 0.0;
        for k in 0..n - 4 {
            acc += shared_types::spline::delta(n, k + 1);
            let p = p1.lerp(self.goal, acc / inner);
            x[2 * k] = p.x;
            x[2 * k + 1] = p.y;
        }
        x[self.duration_index()] = t;
        self.project_speed(x, v_max)
    }
}

/// Control points outside the floor (the trajectory stays inside the hull).
fn floor_violation(tr: &Trajectory, p: &PlanningParams) -> f64 {
    let mut v = 0.0;
    for q in tr.control_points() {
        v += (p.floor_min.x - q.x).max(0.0) + (q.x - p.floor_max.x).max(0.0);
        v += (p.floor_min.y - q.y).max(0.0) + (q.y - p.floor_max.y).max(0.0);
    }
    v
}

/// Sampling and weights of the planning problems.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sampling {
    /// Samples along the whole trajectory (objective (13), obstacles, soft parts).
    pub path_samples: usize,
    /// Samples over each conflict interval (20).
    pub conflict_samples: usize,
    /// Samples over the guaranteed window `[tau_k, tau_k + T_p]` of (22)-(23).
    pub window_samples: usize,
    /// Weight of lateness past the due date (19), m of deviation per s late.
    pub due_weight: f64,
    /// Weight of the relaxed (after `T_p`) parts of (22)-(23), per m.
    pub relaxed_weight: f64,
    /// Passing side \[extension\]: OPT1's deviation to the left of the
    /// guess costs this much more than to its right (per m s), so that two
    /// agents meeting head-on both detour to their right and pass, as traffic
    /// keeps right (docs/liveness.md). 0: the paper's symmetric objective (13).
    pub pass_side_weight: f64,
}

impl Default for Sampling {
    fn default() -> Self {
        Self {
            path_samples: 32,
            conflict_samples: 10,
            window_samples: 24,
            due_weight: 1.0,
            relaxed_weight: 10.0,
            pass_side_weight: 1.0,
        }
    }
}

/// OPT1's samples of the known intentions, each at `t0, t0 + 0.2 s, ...` up
/// to the horizon or its end: the same times for every candidate, evaluated
/// once per problem. [`Opt1::score`] reads them when given and evaluates the
/// intentions itself otherwise: the same positions, bit for bit.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct IntentionSamples {
    /// Every intention's samples, one after the other.
    at: Vec<Vec2>,
    /// Where intention `j`'s samples begin in `at` (and, at `j + 1`, end).
    from: Vec<usize>,
}

impl IntentionSamples {
    pub fn new(t0: f64, intentions: &[Trajectory]) -> Self {
        let mut at = Vec::new();
        let mut from = vec![0];
        for nb in intentions {
            // The times `Opt1::score` steps through, up to its widest `until`.
            let until = (t0 + INTENTION_HORIZON_S).min(nb.t_end());
            let mut t = t0;
            while t <= until {
                at.push(nb.position(t));
                t += INTENTION_STEP_S;
            }
            from.push(at.len());
        }
        Self { at, from }
    }

    /// Intention `j`'s samples, if given for `n` intentions.
    fn of(&self, j: usize, n: usize) -> Option<&[Vec2]> {
        if self.from.len() != n + 1 {
            return None;
        }
        self.at.get(*self.from.get(j)?..*self.from.get(j + 1)?)
    }
}

/// Everything OPT1 needs for one candidate resource.
pub struct Opt1<'a> {
    pub layout: Layout,
    pub params: &'a PlanningParams,
    pub sampling: &'a Sampling,
    /// Initial guess `q*_ib` (objective (13)).
    pub guess: StraightLine,
    /// Conflicts for this resource (20).
    pub conflicts: &'a [Conflict],
    /// Obstacles that may matter (24).
    pub obstacles: &'a [Obstacle],
    /// Presumed trajectories of the current higher-priority neighbours as received
    /// at the previous update (their latest known intentions) \[extension\].
    pub intentions: &'a [Trajectory],
    /// Where the other agents within stopping reach are at `tau_k`: kept
    /// `d_safe` off over the coming period (stop-safe rule, docs/safety.md).
    pub bodies: &'a [Vec2],
    /// Completion offset: `ct = t0 + T + tail_s` (waits plus processing).
    pub tail_s: f64,
    pub due_s: f64,
    /// Earliest allowed arrival (absolute time): after every higher-priority
    /// neighbour presumed at the same resource, by `delta` ((10) on plans).
    pub arrive_after_s: f64,
    /// `IntentionSamples::new` of this problem, or empty.
    pub seen: IntentionSamples,
    /// The shortest path to the goal around the obstacles, when the straight
    /// segment is not clear (`roadmap`; empty otherwise): one more start.
    pub path: &'a [Vec2],
}

/// Violation of the arrival order: arriving before `after`.
fn early(t_end: f64, after: f64) -> f64 {
    (after - t_end).max(0.0)
}

/// The earliest arrival at `goal` that respects the arrival order (10) behind the
/// given higher-priority trajectories that end there too.
pub fn arrival_bound(goal: Vec2, others: &[Trajectory], gap_s: f64) -> f64 {
    others
        .iter()
        .filter(|t| t.end().dist(goal) < 1e-6)
        .map(|t| t.t_end() + gap_s)
        .fold(f64::NEG_INFINITY, f64::max)
}

impl Opt1<'_> {
    pub fn score(&self, tr: &Trajectory) -> Score {
        let p = self.params;
        let s = self.sampling;
        let t0 = self.layout.t0;
        let dur = tr.duration_s;
        let m = s.path_samples;
        let h = dur / m as f64;
        let mut obj = 0.0;
        let mut viol = floor_violation(tr, p) + early(t0 + dur, self.arrive_after_s);
        let clear = p.d_safe_m / 2.0 + p.xi_m + p.v_max_mps * h / 2.0;
        let left = self.guess.velocity().normalized().perp();
        for k in 0..m {
            let t = t0 + (k as f64 + 0.5) * h;
            let q = tr.position(t);
            let e = q - self.guess.position(t);
            obj += e.norm() * h + s.pass_side_weight * e.dot(left).max(0.0) * h;
            for o in self.obstacles {
                viol += (o.radius_m + clear - q.dist(o.center)).max(0.0);
            }
        }
        for c in self.conflicts {
            let a = c.from_s.max(t0);
            let b = c.to_s.min(t0 + dur);
            if b < a {
                continue;
            }
            let kc = s.conflict_samples.max(2);
            let hc = (b - a) / (kc - 1) as f64;
            let need = c.degree as f64 * p.d_safe_m + p.v_max_mps * hc;
            for k in 0..kc {
                let t = a + hc * k as f64;
                viol += (need - tr.position(t).dist(c.guess.position(t))).max(0.0);
            }
        }
        viol += body_violation(tr, self.bodies, p, t0, s.window_samples);
        // Known intentions: keep d_safe + 2 xi (one xi for their own tube, one for
        // their being one update old) over the near future.
        let need = p.d_safe_m + 2.0 * p.xi_m;
        let n = self.intentions.len();
        for (j, nb) in self.intentions.iter().enumerate() {
            let until = (t0 + INTENTION_HORIZON_S).min(t0 + dur).min(nb.t_end());
            let seen = self.seen.of(j, n).unwrap_or(&[]);
            let mut t = t0;
            let mut k = 0;
            while t <= until {
                let o = seen.get(k).copied().unwrap_or_else(|| nb.position(t));
                viol += (need - tr.position(t).dist(o)).max(0.0);
                t += INTENTION_STEP_S;
                k += 1;
            }
        }
        let late = (t0 + dur + self.tail_s - self.due_s).max(0.0);
        obj += s.due_weight * late;
        Score {
            objective: obj,
            violation: viol,
        }
    }
}

/// Extra clearance the planners keep from bodies beyond `d_safe`, m: the safety
/// gate proves `d_safe` exactly, so a plan on the bound would be refused.
pub const BODY_SLACK_M: f64 = 0.02;

/// Samples of the stop-safe rule over `[t0, t0 + T_c]`, at fixed absolute times.
pub fn body_times(t0: f64, p: &PlanningParams, samples: usize) -> impl Iterator<Item = f64> {
    let k = samples.max(2);
    let h = p.t_c_s / (k - 1) as f64;
    (0..k).map(move |j| t0 + h * j as f64)
}

/// The margin a sample spacing of [`body_times`] needs against a fixed point.
pub fn body_margin(p: &PlanningParams, samples: usize) -> f64 {
    let k = samples.max(2);
    p.v_max_mps * (p.t_c_s / (k - 1) as f64) / 2.0 + BODY_SLACK_M
}

/// Violation of the stop-safe rule: `d_safe` from every body over the period.
fn body_violation(tr: &Trajectory, bodies: &[Vec2], p: &PlanningParams, t0: f64, k: usize) -> f64 {
    if bodies.is_empty() {
        return 0.0;
    }
    let need = p.d_safe_m + body_margin(p, k);
    let mut v = 0.0;
    for t in body_times(t0, p, k) {
        let q = tr.position(t);
        for b in bodies {
            v += (need - q.dist(*b)).max(0.0);
        }
    }
    v
}

/// Violation of (24) for a final trajectory: `r_o + d_safe / 2` (the promised
/// margin) on `m` samples over the whole plan.
fn obstacle_violation(
    tr: &Trajectory,
    obstacles: &[Obstacle],
    p: &PlanningParams,
    m: usize,
) -> f64 {
    if obstacles.is_empty() {
        return 0.0;
    }
    let m = m.max(1);
    let h = tr.duration_s / m as f64;
    let clear = p.d_safe_m / 2.0 + p.v_max_mps * h / 2.0 + BODY_SLACK_M;
    let mut v = 0.0;
    for k in 0..=m {
        let q = tr.position(tr.t0_s + h * k as f64);
        for o in obstacles {
            v += (o.radius_m + clear - q.dist(o.center)).max(0.0);
        }
    }
    v
}

/// How far ahead OPT1 keeps clear of known intentions, s.
pub const INTENTION_HORIZON_S: f64 = 4.0;
/// Sampling step of that check, s.
pub const INTENTION_STEP_S: f64 = 0.2;
/// Weight of (23) against (22) in OPT2's violation: when both cannot hold, the
/// lower-priority agent leaves its own tube rather than close in on a
/// higher-priority one.
pub const YIELD_WEIGHT: f64 = 4.0;

/// OPT2's guaranteed-window samples of the presumed trajectory and of every
/// neighbour, at `t0 + k T_p / (K - 1)` (`K = window_samples`): the same times
/// for every candidate that lasts at least `T_p`, so evaluated once per
/// problem instead of once per candidate. [`Opt2::score`] reads them when they
/// fit and evaluates the trajectories itself otherwise (a shorter candidate, or
/// none given): the same positions, bit for bit.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WindowSamples {
    /// Sample `k`: the presumed trajectory's position at `k * stride`, then each
    /// neighbour's.
    at: Vec<Vec2>,
    stride: usize,
}

impl WindowSamples {
    pub fn new(
        t0: f64,
        p: &PlanningParams,
        s: &Sampling,
        presumed: &Trajectory,
        neighbours: &[Trajectory],
    ) -> Self {
        let kw = s.window_samples.max(2);
        // As `Opt2::score` computes it when `w_end = t0 + T_p`.
        let hw = ((t0 + p.t_p_s) - t0) / (kw - 1) as f64;
        let stride = 1 + neighbours.len();
        let mut at = Vec::with_capacity(kw * stride);
        for k in 0..kw {
            let t = t0 + hw * k as f64;
            at.push(presumed.position(t));
            at.extend(neighbours.iter().map(|nb| nb.position(t)));
        }
        Self { at, stride }
    }

    /// Sample `k`: the presumed position and the neighbours'.
    fn get(&self, k: usize) -> Option<(Vec2, &[Vec2])> {
        let (&at, others) = self
            .at
            .get(k * self.stride..(k + 1) * self.stride)?
            .split_first()?;
        Some((at, others))
    }
}

/// Everything OPT2 needs.
pub struct Opt2<'a> {
    pub layout: Layout,
    pub params: &'a PlanningParams,
    pub sampling: &'a Sampling,
    /// The agent's own presumed trajectory `q~_i` (22).
    pub presumed: &'a Trajectory,
    /// Presumed trajectories of the higher-priority neighbours (23).
    pub neighbours: &'a [Trajectory],
    /// Where the other agents within stopping reach are at `tau_k` (stop-safe
    /// rule, hard over the coming period).
    pub bodies: &'a [Vec2],
    /// Obstacles, hard over the whole plan at `r_o + d_safe / 2` (24).
    pub obstacles: &'a [Obstacle],
    pub tail_s: f64,
    pub due_s: f64,
    /// Earliest allowed arrival, as in [`Opt1::arrive_after_s`].
    pub arrive_after_s: f64,
    /// `WindowSamples::new` of this problem, or empty.
    pub window: WindowSamples,
}

impl Opt2<'_> {
    /// Relaxation of (22) after the guaranteed window: `f(t) = v_max (t - tau_k - T_p)+`.
    fn relax(&self, t: f64) -> f64 {
        self.params.v_max_mps * (t - self.layout.t0 - self.params.t_p_s).max(0.0)
    }

    pub fn score(&self, tr: &Trajectory) -> Score {
        let p = self.params;
        let s = self.sampling;
        let t0 = self.layout.t0;
        let dur = tr.duration_s;
        let mut viol = floor_violation(tr, p)
            + early(t0 + dur, self.arrive_after_s)
            + body_violation(tr, self.bodies, p, t0, s.window_samples)
            + obstacle_violation(tr, self.obstacles, p, s.path_samples);
        let mut obj = dur;
        // Guaranteed window: hard.
        let w_end = (t0 + p.t_p_s).min(t0 + dur);
        let kw = s.window_samples.max(2);
        let hw = (w_end - t0) / (kw - 1) as f64;
        let margin = p.v_max_mps * hw;
        // The window's times are the sampled ones when it is whole.
        let sampled = w_end == t0 + p.t_p_s && self.window.stride == 1 + self.neighbours.len();
        for k in 0..kw {
            let t = t0 + hw * k as f64;
            let q = tr.position(t);
            let (at, others) = match self.window.get(k).filter(|_| sampled) {
                Some(s) => s,
                None => (self.presumed.position(t), &[][..]),
            };
            viol += (q.dist(at) + margin - p.xi_m).max(0.0);
            for (j, nb) in self.neighbours.iter().enumerate() {
                if t <= nb.t_end() {
                    let o = others.get(j).copied().unwrap_or_else(|| nb.position(t));
                    viol += YIELD_WEIGHT * (p.d_safe_m + p.xi_m + margin - q.dist(o)).max(0.0);
                }
            }
        }
        // After the window: relaxed, as a penalty.
        if t0 + dur > w_end {
            let m = s.path_samples;
            let h = (t0 + dur - w_end) / m as f64;
            for k in 0..m {
                let t = w_end + (k as f64 + 0.5) * h;
                let q = tr.position(t);
                let dev = q.dist(self.presumed.position(t)) - p.xi_m - self.relax(t);
                obj += s.relaxed_weight * dev.max(0.0) * h;
                for nb in self.neighbours {
                    if t <= nb.t_end() {
                        let gap = p.d_safe_m + p.xi_m - q.dist(nb.position(t));
                        obj += s.relaxed_weight * gap.max(0.0) * h;
                    }
                }
            }
        }
        let late = (t0 + dur + self.tail_s - self.due_s).max(0.0);
        obj += s.due_weight * late;
        Score {
            objective: obj,
            violation: viol,
        }
    }

    /// Violation of the hard part of (22)-(23), checked densely (every `dt`) without
    /// sampling margins: what a plan must pass to be accepted.
    pub fn dense_violation(&self, tr: &Trajectory, dt: f64) -> f64 {
        let p = self.params;
        let t0 = self.layout.t0;
        if tr.t_end() < self.arrive_after_s - 1e-9 {
            return YIELD_WEIGHT * p.d_safe_m;
        }
        let w_end = (t0 + p.t_p_s).min(tr.t_end());
        let steps = ((w_end - t0) / dt).ceil().max(1.0) as usize;
        let mut viol = 0.0f64;
        for k in 0..=steps {
            let t = t0 + (w_end - t0) * k as f64 / steps as f64;
            let q = tr.position(t);
            viol = viol.max(q.dist(self.presumed.position(t)) - p.xi_m);
            for nb in self.neighbours {
                if t <= nb.t_end() {
                    viol = viol.max(YIELD_WEIGHT * (p.d_safe_m + p.xi_m - q.dist(nb.position(t))));
                }
            }
        }
        viol.max(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn layout(p0: Vec2, v0: Vec2, goal: Vec2, n: usize) -> Layout {
        Layout {
            n,
            t0: 2.0,
            p0,
            v0,
            goal,
        }
    }

    proptest! {
        #[test]
        fn built_trajectories_meet_end_conditions_and_speed(
            px in 0.0f64..30.0, py in 0.0f64..30.0, gx in 0.0f64..30.0, gy in 0.0f64..30.0,
            vx in -1.0f64..1.0, vy in -1.0f64..1.0, n in 4usize..=16,
            noise in proptest::collection::vec(-3.0f64..3.0, 26)
        ) {
            let v_max = 1.5;
            let l = layout(Vec2::new(px, py), Vec2::new(vx, vy), Vec2::new(gx, gy), n);
            let mut x = vec![0.0; l.dim()];
            let straight = l.straight(v_max, &mut x);
            prop_assert!(straight.respects_speed(v_max));
            for (xi, e) in x.iter_mut().zip(&noise) { *xi += e; }
            let tr = l.project_speed(&mut x, v_max);
            prop_assert!(tr.respects_speed(v_max));
            prop_assert!(tr.position(l.t0).dist(l.p0) < 1e-9);
            prop_assert!(tr.velocity(l.t0).dist(l.v0) < 1e-6);
            prop_assert!(tr.position(tr.t_end()).dist(l.goal) < 1e-9);
            prop_assert!(tr.velocity(tr.t_end()).norm() < 1e-9);
        }
    }

    /// A trajectory through `k` random points from `a`, starting at `t0`.
    fn wander(t0: f64, a: Vec2, steps: &[f64], dur: f64) -> Trajectory {
        let pts: Vec<Vec2> = (0..6)
            .map(|i| a + Vec2::new(steps[2 * i], steps[2 * i + 1]))
            .collect();
        Trajectory::from_points(t0, dur, &pts).expect("valid trajectory")
    }

    proptest! {
        /// The samples evaluated once per problem change no score, by a bit,
        /// for candidates longer or shorter than the window, neighbours that
        /// end inside it or not.
        #[test]
        fn sampled_once_scores_as_evaluated_each_time(
            gx in 0.5f64..30.0, gy in 0.0f64..30.0, vx in -1.0f64..1.0,
            noise in proptest::collection::vec(-2.0f64..2.0, 12),
            steps in proptest::collection::vec(-4.0f64..4.0, 24),
            durs in proptest::collection::vec(0.3f64..8.0, 2),
            stretch in 0.5f64..3.0,
        ) {
            let p = PlanningParams::default();
            let s = Sampling::default();
            let l = layout(Vec2::new(5.0, 5.0), Vec2::new(vx, 0.0), Vec2::new(gx, gy), 8);
            let mut x = vec![0.0; l.dim()];
            let presumed = l.straight(p.v_max_mps, &mut x);
            for (xi, e) in x.iter_mut().zip(&noise) { *xi += e; }
            let ti = l.duration_index();
            x[ti] *= stretch;
            let tr = l.project_speed(&mut x, p.v_max_mps);
            let others = [
                wander(l.t0 - 0.5, Vec2::new(6.0, 4.0), &steps[..12], durs[0]),
                wander(l.t0, Vec2::new(4.0, 6.0), &steps[12..], durs[1]),
            ];
            let opt2 = |window| Opt2 {
                layout: l, params: &p, sampling: &s, presumed: &presumed, neighbours: &others,
                bodies: &[], obstacles: &[], tail_s: 1.0, due_s: l.t0 + 10.0,
                arrive_after_s: f64::NEG_INFINITY, window,
            };
            let sampled = opt2(WindowSamples::new(l.t0, &p, &s, &presumed, &others)).score(&tr);
            let each = opt2(WindowSamples::default()).score(&tr);
            prop_assert_eq!(sampled.objective.to_bits(), each.objective.to_bits());
            prop_assert_eq!(sampled.violation.to_bits(), each.violation.to_bits());
            let opt1 = |seen| Opt1 {
                layout: l, params: &p, sampling: &s,
                guess: StraightLine::fastest(l.p0, l.goal, l.t0, p.v_max_mps),
                conflicts: &[], obstacles: &[], intentions: &others, bodies: &[],
                tail_s: 1.0, due_s: l.t0 + 10.0, arrive_after_s: f64::NEG_INFINITY, seen,
                path: &[],
            };
            let sampled = opt1(IntentionSamples::new(l.t0, &others)).score(&tr);
            let each = opt1(IntentionSamples::default()).score(&tr);
            prop_assert_eq!(sampled.objective.to_bits(), each.objective.to_bits());
            prop_assert_eq!(sampled.violation.to_bits(), each.violation.to_bits());
        }
    }

    #[test]
    fn straight_reference_is_collinear_from_rest() {
        let l = layout(Vec2::new(6.0, 11.0), Vec2::ZERO, Vec2::new(5.0, 0.0), 10);
        let mut x = vec![0.0; l.dim()];
        let tr = l.straight(1.5, &mut x);
        let dir = (l.goal - l.p0).normalized();
        for k in 0..=200 {
            let q = tr.position(tr.t0_s + tr.duration_s * k as f64 / 200.0);
            assert!((q - l.p0).dot(dir.perp()).abs() < 1e-9);
        }
        // At most 1 / (1 - delta_0 - delta_{n-2}) slower than the straight guess.
        let tt = l.p0.dist(l.goal) / 1.5;
        let d = shared_types::spline::delta;
        assert!(tr.duration_s <= tt / (1.0 - d(10, 0) - d(10, 8)) * (1.0 + 1e-6));
    }
}
