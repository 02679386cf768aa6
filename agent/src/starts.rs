//! Where a search starts, and its search box: structured starting points shared by
//! both solvers, built into buffers that are reused across solves.
//!
//! OPT1: the straight reference, sine detours to either side of the path (one and
//! two conflict radii), slowed-down copies; these are PSO's first particles (its
//! others are random perturbations of the reference, [`Starts::fill`]). The
//! gradient solver also gets a detour to either side of each conflict and each
//! obstacle, localized at its time on the reference, and a warm start: the
//! previous cycle's plan re-timed onto this cycle's layout.
//! OPT2: the presumed trajectory and time-scaled copies (PSO's first particles);
//! the gradient solver also gets lateral shifts inside the `xi` tube and the
//! previous final trajectory as a warm start.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use shared_types::spline::knot;
use shared_types::{PlanningParams, Trajectory, Vec2, MAX_CONTROL_POINTS};

use crate::problem::{Layout, Opt1, Opt2};
use crate::roadmap;

/// Greville abscissae (where each control point "sits" in normalized time).
pub fn greville(n: usize) -> [f64; MAX_CONTROL_POINTS] {
    let mut g = [0.0; MAX_CONTROL_POINTS];
    for (i, gi) in g.iter_mut().enumerate().take(n) {
        *gi = (knot(n, i + 1) + knot(n, i + 2) + knot(n, i + 3)) / 3.0;
    }
    g
}

/// The search box: control points on the floor; duration from a little under the
/// reference (and not before the arrival bound) to three times it.
#[derive(Debug, Clone, Default)]
pub struct SearchBox {
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
}

impl SearchBox {
    pub fn set(&mut self, layout: &Layout, p: &PlanningParams, t_ref: f64, arrive_after_s: f64) {
        let dim = layout.dim();
        self.lo.resize(dim, 0.0);
        self.hi.resize(dim, 0.0);
        for j in 0..layout.n - 4 {
            self.lo[2 * j] = p.floor_min.x;
            self.hi[2 * j] = p.floor_max.x;
            self.lo[2 * j + 1] = p.floor_min.y;
            self.hi[2 * j + 1] = p.floor_max.y;
        }
        let t_min = arrive_after_s - layout.t0;
        self.lo[dim - 1] = (0.7 * t_ref).max(1e-3).max(t_min);
        self.hi[dim - 1] = (3.0 * t_ref + 10.0).max(self.lo[dim - 1] + 10.0);
    }

    /// Clamps `x` into the box.
    pub fn clamp(&self, x: &mut [f64]) {
        for ((v, lo), hi) in x.iter_mut().zip(&self.lo).zip(&self.hi) {
            *v = v.clamp(*lo, *hi);
        }
    }
}

/// How PSO's particles beyond the structured starts are drawn.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
enum Jitter {
    #[default]
    None,
    /// OPT1: random lateral offsets up to 1.5 radius (sine-weighted), slowed by
    /// a factor in [1, 1.6).
    Detour { radius: f64 },
    /// OPT2: noise up to `xi` on every point, time scale in [0.9, 1.5).
    Tube { xi: f64 },
}

/// Structured starting points of one solve.
#[derive(Debug, Clone, Default)]
pub struct Starts {
    dim: usize,
    n: usize,
    xs: Vec<f64>,
    count: usize,
    /// The first `base` starts are PSO's structured particles.
    base: usize,
    t_ref: f64,
    dir: Vec2,
    jitter: Jitter,
}

/// OPT1's structured starts: (lateral side in radii, slow-down factor).
const OPT1_BASE: [(f64, f64); 7] = [
    (0.0, 1.0),
    (1.0, 1.0),
    (-1.0, 1.0),
    (2.0, 1.1),
    (-2.0, 1.1),
    (0.0, 1.3),
    (0.0, 1.6),
];

/// OPT2's structured starts: time scales of the presumed trajectory.
const OPT2_BASE: [f64; 5] = [1.0, 0.95, 1.1, 1.25, 1.5];

impl Starts {
    /// Number of structured starts.
    pub fn len(&self) -> usize {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Number of the starts PSO uses before random ones.
    pub fn base_len(&self) -> usize {
        self.base
    }

    /// Duration of the reference (start 0), s.
    pub fn t_ref(&self) -> f64 {
        self.t_ref
    }

    pub fn get(&self, k: usize) -> &[f64] {
        &self.xs[k * self.dim..(k + 1) * self.dim]
    }

    fn reset(&mut self, layout: &Layout) {
        self.dim = layout.dim();
        self.n = layout.n;
        self.count = 0;
        self.base = 0;
    }

    /// Appends a copy of start `from` and returns it for editing.
    fn push_copy(&mut self, from: usize) -> &mut [f64] {
        let d = self.dim;
        let at = self.count * d;
        if self.xs.len() < at + d {
            self.xs.resize(at + d, 0.0);
        }
        self.xs.copy_within(from * d..(from + 1) * d, at);
        self.count += 1;
        &mut self.xs[at..at + d]
    }

    /// Appends the reference (start 0) from `write`.
    fn push_reference(&mut self, write: impl FnOnce(&mut [f64])) {
        let d = self.dim;
        if self.xs.len() < d {
            self.xs.resize(d, 0.0);
        }
        write(&mut self.xs[..d]);
        self.count = 1;
    }

    /// OPT1's starts; `warm` is the previous plan, used when it ends at this goal.
    pub fn opt1(&mut self, problem: &Opt1<'_>, warm: Option<&Trajectory>, extra: bool) {
        let p = problem.params;
        let layout = problem.layout;
        self.reset(&layout);
        let v_max = p.v_max_mps;
        self.push_reference(|x| {
            layout.straight(v_max, x);
        });
        let ti = self.dim - 1;
        self.t_ref = self.xs[ti];
        let radius = problem
            .conflicts
            .iter()
            .map(|c| c.degree as f64 * p.d_safe_m)
            .chain(problem.obstacles.iter().map(|o| o.radius_m + p.d_safe_m))
            .fold(p.d_safe_m, f64::max);
        self.dir = (layout.goal - layout.p0).normalized().perp();
        self.jitter = Jitter::Detour { radius };
        let g = greville(layout.n);
        let (dir, t_ref, n) = (self.dir, self.t_ref, self.n);
        for (k, &(side, slow)) in OPT1_BASE.iter().enumerate() {
            let x = if k == 0 {
                &mut self.xs[..self.dim]
            } else {
                self.push_copy(0)
            };
            for j in 0..n - 4 {
                let bump = (std::f64::consts::PI * g[j + 2]).sin();
                let off = dir * (side * radius * bump);
                x[2 * j] += off.x;
                x[2 * j + 1] += off.y;
            }
            x[ti] = t_ref * slow;
        }
        // Along the shortest path around the obstacles, when it bends.
        if problem.path.len() > 2 {
            self.push_path(&layout, problem.path, v_max);
        }
        self.base = self.count;
        if !extra {
            return;
        }
        if let Some(w) = warm {
            self.push_warm(&layout, w);
        }
        // Waiting longer.
        for slow in [2.0, 2.6] {
            self.push_copy(0)[ti] = t_ref * slow;
        }
        // Localized detours: a bump centred where the conflict (or the closest
        // approach to the obstacle) happens on the reference.
        let reference = layout.build(self.get(0));
        for c in problem.conflicts {
            let a = c.from_s.max(layout.t0);
            let b = c.to_s.min(layout.t0 + t_ref).max(a);
            let mid = (0.5 * (a + b) - layout.t0) / t_ref;
            let width = ((b - a) / t_ref).max(0.15);
            let amp = (c.degree as f64 + 0.5) * p.d_safe_m;
            for side in [1.0, -1.0] {
                self.push_bump(0, &g, mid, width, dir * (side * amp), 1.0);
            }
        }
        for o in problem.obstacles {
            let mut best = (f64::INFINITY, 0.5);
            for k in 0..=32 {
                let s = k as f64 / 32.0;
                let d = reference.position(layout.t0 + s * t_ref).dist(o.center);
                if d < best.0 {
                    best = (d, s);
                }
            }
            let clear = o.radius_m + p.d_safe_m / 2.0 + p.xi_m + 0.3;
            let amp = (clear - best.0).max(0.0) + clear;
            let width = (2.0 * clear / (v_max * t_ref)).max(0.15);
            for side in [1.0, -1.0] {
                self.push_bump(0, &g, best.1, width, dir * (side * amp), 1.05);
            }
        }
        // Around the bodies standing in the way (an agent face to face with
        // another in open space: the straight start runs into it, and the
        // symmetric bumps peak too late to pass it).
        for &b in problem.bodies {
            let mut best = (f64::INFINITY, 0.5);
            for k in 0..=32 {
                let s = k as f64 / 32.0;
                let d = reference.position(layout.t0 + s * t_ref).dist(b);
                if d < best.0 {
                    best = (d, s);
                }
            }
            let clear = p.d_safe_m + 2.0 * p.xi_m + 0.3;
            if best.0 >= clear {
                continue;
            }
            let amp = (clear - best.0) + 0.5 * clear;
            let width = (2.0 * clear / (v_max * t_ref)).max(0.15);
            for side in [1.0, -1.0] {
                self.push_bump(0, &g, best.1, width, dir * (side * amp), 1.1);
            }
        }
    }

    /// Appends start `from` plus a Gaussian bump of `offset` centred at normalized
    /// time `mid`, with its duration scaled by `slow`.
    fn push_bump(
        &mut self,
        from: usize,
        g: &[f64; MAX_CONTROL_POINTS],
        mid: f64,
        width: f64,
        offset: Vec2,
        slow: f64,
    ) {
        let n = self.n;
        let t_ref = self.t_ref;
        let ti = self.dim - 1;
        let x = self.push_copy(from);
        for j in 0..n - 4 {
            let z = (g[j + 2] - mid) / width;
            let bump = (-z * z).exp();
            x[2 * j] += offset.x * bump;
            x[2 * j + 1] += offset.y * bump;
        }
        x[ti] = t_ref * slow;
    }

    /// Appends a start along `path` (a polyline from `P_0` to the goal): the
    /// interior points at the arc lengths that [`Layout::straight`] gives them
    /// on a segment, the duration its length at `v_max`.
    fn push_path(&mut self, layout: &Layout, path: &[Vec2], v_max: f64) {
        use shared_types::spline::delta;
        let n = layout.n;
        let inner: f64 = (1..n - 2).map(|i| delta(n, i)).sum();
        let len = roadmap::length(path);
        let t = (len / (v_max * inner)).max(1e-3);
        let x = self.push_copy(0);
        let mut acc = 0.0;
        for k in 0..n - 4 {
            acc += delta(n, k + 1);
            let q = roadmap::at_length(path, len * acc / inner);
            x[2 * k] = q.x;
            x[2 * k + 1] = q.y;
        }
        x[layout.duration_index()] = t;
        layout.project_speed(x, v_max);
    }

    /// Appends the previous plan re-timed onto `layout`: its remaining part
    /// sampled at this layout's Greville abscissae.
    fn push_warm(&mut self, layout: &Layout, prev: &Trajectory) {
        let remaining = prev.t_end() - layout.t0;
        if prev.end().dist(layout.goal) > 1e-6 || remaining <= 1e-3 {
            return;
        }
        let g = greville(layout.n);
        let x = self.push_copy(0);
        for k in 0..layout.n - 4 {
            let q = prev.position(layout.t0 + g[k + 2] * remaining);
            x[2 * k] = q.x;
            x[2 * k + 1] = q.y;
        }
        x[layout.duration_index()] = remaining;
    }

    /// OPT2's starts; `warm` is the previous final trajectory.
    pub fn opt2(&mut self, problem: &Opt2<'_>, warm: Option<&Trajectory>, extra: bool) {
        let p = problem.params;
        let layout = problem.layout;
        self.reset(&layout);
        let presumed = *problem.presumed;
        self.push_reference(|x| {
            if presumed.n() == layout.n {
                layout.encode(&presumed, x);
            } else {
                layout.straight(p.v_max_mps, x);
            }
        });
        let ti = self.dim - 1;
        self.t_ref = self.xs[ti];
        self.dir = (layout.goal - layout.p0).normalized().perp();
        self.jitter = Jitter::Tube { xi: p.xi_m };
        let t_ref = self.t_ref;
        for (k, &scale) in OPT2_BASE.iter().enumerate() {
            let x = if k == 0 {
                &mut self.xs[..self.dim]
            } else {
                self.push_copy(0)
            };
            x[ti] = t_ref * scale;
        }
        self.base = self.count;
        if !extra {
            return;
        }
        if let Some(w) = warm {
            self.push_warm(&layout, w);
        }
        // Waiting longer.
        for scale in [2.0, 2.6] {
            self.push_copy(0)[ti] = t_ref * scale;
        }
        // Direct: the presumed trajectory over the guaranteed window, then
        // straight to the goal, as fast as the speed bound and the arrival
        // order allow (after the window, deviations are only penalized).
        let w_end = layout.t0 + p.t_p_s;
        let from = presumed.position(w_end);
        let t_lo = (problem.arrive_after_s - layout.t0).max(0.7 * t_ref);
        let g = greville(layout.n);
        for slow in [1.15, 1.5] {
            let t = (p.t_p_s + from.dist(layout.goal) / p.v_max_mps * slow).max(t_lo);
            let x = self.push_copy(0);
            for k in 0..layout.n - 4 {
                let tk = layout.t0 + g[k + 2] * t;
                let q = if tk <= w_end {
                    presumed.position(tk)
                } else {
                    from.lerp(layout.goal, ((tk - w_end) / (t - p.t_p_s)).min(1.0))
                };
                x[2 * k] = q.x;
                x[2 * k + 1] = q.y;
            }
            x[ti] = t;
        }
        // After the window, a detour to either side of each neighbour that comes
        // close to the presumed trajectory (where it comes closest).
        let near = p.d_safe_m + p.xi_m;
        let dir = self.dir;
        for nb in problem.neighbours {
            let mut best = (f64::INFINITY, 0.0);
            for k in 0..=24 {
                let t = w_end + (presumed.t_end() - w_end).max(0.0) * k as f64 / 24.0;
                let d = presumed.position(t).dist(nb.position(t));
                if d < best.0 {
                    best = (d, (t - layout.t0) / t_ref);
                }
            }
            if best.0 < near + 0.5 {
                for side in [1.2, -1.2] {
                    self.push_bump(0, &g, best.1, 0.2, dir * (side * near), 1.0);
                }
            }
        }
        // Lateral shifts inside the tube, on time and slowed.
        for (side, slow) in [(0.5, 1.0), (-0.5, 1.0), (0.5, 1.25), (-0.5, 1.25)] {
            self.push_bump(0, &g, 0.5, 10.0, dir * (side * p.xi_m), slow);
        }
    }

    /// PSO's particle `k`: a structured start, then random perturbations of the
    /// reference.
    pub fn fill(&self, k: usize, rng: &mut ChaCha8Rng, x: &mut [f64]) {
        if k < self.base {
            x.copy_from_slice(self.get(k));
            return;
        }
        x.copy_from_slice(self.get(0));
        let ti = self.dim - 1;
        match self.jitter {
            Jitter::None => {}
            Jitter::Detour { radius } => {
                let slow = rng.random_range(1.0..1.6);
                let g = greville(self.n);
                for j in 0..self.n - 4 {
                    let bump = (std::f64::consts::PI * g[j + 2]).sin();
                    let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                    let r: f64 = radius * 1.5 * rng.random::<f64>().sqrt();
                    let off = Vec2::new(a.cos(), a.sin()) * (r * bump);
                    x[2 * j] += off.x;
                    x[2 * j + 1] += off.y;
                }
                x[ti] = self.t_ref * slow;
            }
            Jitter::Tube { xi } => {
                let scale = rng.random_range(0.9..1.5);
                for v in x[..ti].iter_mut() {
                    *v += rng.random_range(-xi..xi);
                }
                x[ti] = self.t_ref * scale;
            }
        }
    }
}
