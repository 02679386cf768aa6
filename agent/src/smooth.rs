//! Smooth penalized versions of OPT1 and OPT2 with analytic gradients, for the
//! gradient-based solver (algorithm.md §10).
//!
//! The exact scores of [`crate::problem`] count violations with hinges and take
//! distances, which a gradient method cannot use as they are. Here every hard
//! constraint `g <= 0` becomes a penalty `w max(0, g + margin)^2` (C^1), tightened
//! by `margin_m` so that the penalized optimum, which violates a constraint by
//! O(1/w), still satisfies the untightened one. The objective's distance
//! `|q - q*|` becomes `sqrt(|q - q*|^2 + eps^2) - eps` and the due-date hinge a
//! Huber hinge. The speed bound (14) is a penalty on the derivative control
//! points here; the exact projection ([`Layout::project_speed`]) is applied to
//! every result before the exact score judges it.
//!
//! Gradients, with `x = [P_2..P_{n-3}, T]`: a position at normalized time `s` is
//! `q(s) = sum_i N_i(s) P_i` (cubic B-spline basis on the graded knots), so
//! `dq/dP_i = N_i(s)`. At an absolute time `t`, `s = (t - t0) / T` and
//! `dq/dT = -q_s(s) s / T` (`q_s`: derivative in normalized time). `P_1 = p_i +
//! v_i T delta_0` adds `N_1(s) v_i delta_0` to `dq/dT`. Every term accumulates
//! `dC/dP_i` over all points and its explicit `dC/dT`; the chain through `P_1` is
//! applied once at the end. Checked against finite differences in the tests.

use std::cell::Cell;

use shared_types::spline::{delta, eval_derivative, knot, knot_inverse, DEGREE};
use shared_types::{Obstacle, PlanningParams, StraightLine, Trajectory, Vec2, MAX_CONTROL_POINTS};

use crate::problem::{
    Layout, Opt1, Opt2, Sampling, INTENTION_HORIZON_S, INTENTION_STEP_S, YIELD_WEIGHT,
};
use crate::score::Score;

/// How a problem is smoothed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Smoothing {
    /// Penalty weight `w` of hard constraints, per m^2.
    pub weight: f64,
    /// Tightening of every hard distance constraint, m.
    pub margin_m: f64,
    /// `eps` of the smoothed distance in OPT1's objective, m.
    pub eps_m: f64,
    /// Width of the Huber hinges of soft terms (lateness s, relaxed parts m).
    pub hinge_width: f64,
    /// Samples along the whole plan (the exact score uses
    /// `Sampling::path_samples`; the smooth problem may use fewer).
    pub path_samples: usize,
}

impl Default for Smoothing {
    fn default() -> Self {
        Self {
            weight: 100.0,
            margin_m: 0.02,
            eps_m: 0.05,
            hinge_width: 0.05,
            path_samples: 16,
        }
    }
}

/// The nonzero cubic B-spline basis functions at normalized time `s` (clamped to
/// [0, 1]) on the graded knots of `n` control points: `(i0, N)` with
/// `q(s) = sum_r N[r] P_{i0 + r}` (Cox-de Boor).
pub fn basis(n: usize, s: f64) -> (usize, [f64; 4]) {
    let s = s.clamp(0.0, 1.0);
    let mut l = DEGREE;
    while l < n - 1 && s >= knot(n, l + 1) {
        l += 1;
    }
    let mut nb = [0.0; 4];
    let mut left = [0.0; 4];
    let mut right = [0.0; 4];
    nb[0] = 1.0;
    for j in 1..=DEGREE {
        left[j] = s - knot(n, l + 1 - j);
        right[j] = knot(n, l + j) - s;
        let mut saved = 0.0;
        for r in 0..j {
            // right[r + 1] + left[j - r] = u_{l+r+1} - u_{l+r+1-j}.
            let temp = nb[r] * knot_inverse(n, l + r + 1, j);
            nb[r] = saved + right[r + 1] * temp;
            saved = left[j - r] * temp;
        }
        nb[j] = saved;
    }
    (l - DEGREE, nb)
}

/// A position of the candidate with what its gradient needs.
#[derive(Debug, Clone)]
struct Sample {
    q: Vec2,
    i0: usize,
    n: [f64; 4],
    /// The normalized time of a sample at a fixed absolute time (`None`: at a
    /// fixed normalized time, or past the end), for `dq/dT`.
    s: Option<f64>,
    /// `dq/dT` at fixed absolute time, without the route through `P_1`:
    /// computed when a gradient first needs it (most samples carry no
    /// penalty, and a cost-only evaluation needs none).
    q_t: Cell<Option<Vec2>>,
}

/// The candidate `x` as control points, with gradient accumulators.
struct Candidate {
    n: usize,
    t0: f64,
    duration_s: f64,
    pts: [Vec2; MAX_CONTROL_POINTS],
    grad_points: [Vec2; MAX_CONTROL_POINTS],
    grad_t: f64,
}

impl Candidate {
    fn new(layout: &Layout, x: &[f64]) -> Self {
        let tr = layout.build(x);
        Self {
            n: layout.n,
            t0: layout.t0,
            duration_s: tr.duration_s,
            pts: tr.points,
            grad_points: [Vec2::ZERO; MAX_CONTROL_POINTS],
            grad_t: 0.0,
        }
    }

    fn points(&self) -> &[Vec2] {
        &self.pts[..self.n]
    }

    /// At a fixed normalized time (depends on `T` only through `P_1`).
    fn at_s(&self, s: f64) -> Sample {
        self.with_basis(basis(self.n, s))
    }

    fn with_basis(&self, (i0, n): (usize, [f64; 4])) -> Sample {
        let mut q = Vec2::ZERO;
        for (r, w) in n.iter().enumerate() {
            q += self.pts[i0 + r] * *w;
        }
        Sample {
            q,
            i0,
            n,
            s: None,
            q_t: Cell::new(None),
        }
    }

    /// At an absolute time `t >= t0` (after the end: at the goal, no gradient).
    fn at_t(&self, t: f64) -> Sample {
        let s = (t - self.t0) / self.duration_s;
        if s >= 1.0 {
            return Sample {
                q: self.pts[self.n - 1],
                i0: self.n - 4,
                n: [0.0, 0.0, 0.0, 1.0],
                s: None,
                q_t: Cell::new(None),
            };
        }
        let s = s.max(0.0);
        let mut sm = self.at_s(s);
        sm.s = Some(s);
        sm
    }

    /// Adds `g . dq` (for `dq/dP` and the explicit `dq/dT`) of a sample.
    fn add(&mut self, sm: &Sample, g: Vec2) {
        for (r, w) in sm.n.iter().enumerate() {
            self.grad_points[sm.i0 + r] += g * *w;
        }
        let q_t = match (sm.q_t.get(), sm.s) {
            (Some(q_t), _) => q_t,
            (None, None) => Vec2::ZERO,
            (None, Some(s)) => {
                let q_t = eval_derivative(self.points(), s) * (-s / self.duration_s);
                sm.q_t.set(Some(q_t));
                q_t
            }
        };
        self.grad_t += g.dot(q_t);
    }

    /// Writes `dC/dx` (chain through `P_1 = p_i + v_i T delta_0`).
    fn write(&self, layout: &Layout, grad: &mut [f64]) {
        let n = self.n;
        for k in 0..n - 4 {
            grad[2 * k] = self.grad_points[2 + k].x;
            grad[2 * k + 1] = self.grad_points[2 + k].y;
        }
        let dp1_dt = layout.v0 * delta(n, 0);
        grad[layout.duration_index()] = self.grad_t + self.grad_points[1].dot(dp1_dt);
    }
}

/// `max(0, z)^2` and its derivative.
#[inline]
fn sq_hinge(z: f64) -> (f64, f64) {
    if z > 0.0 {
        (z * z, 2.0 * z)
    } else {
        (0.0, 0.0)
    }
}

/// Huber-smoothed `max(0, z)` of width `w` and its derivative.
#[inline]
fn soft_hinge(z: f64, w: f64) -> (f64, f64) {
    if z <= 0.0 {
        (0.0, 0.0)
    } else if z < w {
        (z * z / (2.0 * w), z / w)
    } else {
        (z - w / 2.0, 1.0)
    }
}

/// `|e|` and its gradient (zero at `e = 0`).
#[inline]
fn norm_and_unit(e: Vec2) -> (f64, Vec2) {
    let d = e.norm();
    if d > 1e-12 {
        (d, e / d)
    } else {
        (d, Vec2::ZERO)
    }
}

/// Penalties shared by both problems: the speed bound on the derivative control
/// points `Q_1..Q_{n-2}` (`Q_0 = v_i` is given) and `P_1` on the floor (the other
/// free points are kept there by the search box).
fn common_penalties(c: &mut Candidate, v_max: f64, floor: (Vec2, Vec2), w: f64, want: bool) -> f64 {
    let n = c.n;
    let mut cost = 0.0;
    for i in 1..n - 1 {
        let dp = c.pts[i + 1] - c.pts[i];
        let d = delta(n, i);
        let (len, u) = norm_and_unit(dp);
        let (pv, dv) = sq_hinge(len / d - v_max * c.duration_s);
        if pv > 0.0 {
            cost += w * pv;
            if want {
                let g = u * (w * dv / d);
                c.grad_points[i + 1] += g;
                c.grad_points[i] -= g;
                c.grad_t -= w * dv * v_max;
            }
        }
    }
    let p1 = c.pts[1];
    let (lo, hi) = floor;
    for (z, g) in [
        (lo.x - p1.x, Vec2::new(-1.0, 0.0)),
        (p1.x - hi.x, Vec2::new(1.0, 0.0)),
        (lo.y - p1.y, Vec2::new(0.0, -1.0)),
        (p1.y - hi.y, Vec2::new(0.0, 1.0)),
    ] {
        let (pv, dv) = sq_hinge(z);
        if pv > 0.0 {
            cost += w * pv;
            if want {
                c.grad_points[1] += g * (w * dv);
            }
        }
    }
    cost
}

/// Velocity of a straight guess at `t` (zero outside its motion).
/// Stop-safe rule (docs/safety.md): `d_safe` (plus sampling and smoothing
/// margins) from every body at fixed absolute times over the coming period.
fn body_penalty(
    c: &mut Candidate,
    bodies: &[Vec2],
    p: &PlanningParams,
    s: &Sampling,
    sm: &Smoothing,
    t_end: f64,
    want: bool,
) -> f64 {
    if bodies.is_empty() {
        return 0.0;
    }
    let w = sm.weight;
    let need = p.d_safe_m + crate::problem::body_margin(p, s.window_samples) + sm.margin_m;
    let mut cost = 0.0;
    for t in crate::problem::body_times(c.t0, p, s.window_samples) {
        if t > t_end {
            break;
        }
        let smp = c.at_t(t);
        for b in bodies {
            let (d, u) = norm_and_unit(smp.q - *b);
            let (pv, dv) = sq_hinge(need - d);
            if pv > 0.0 {
                cost += w * pv;
                if want {
                    c.add(&smp, u * (-w * dv));
                }
            }
        }
    }
    cost
}

/// Obstacles (24) at one path sample: `r_o + clear` off each centre, where
/// `clear` grows with the duration by `dclear_dt` (the sampling margin).
fn obstacle_penalty(
    c: &mut Candidate,
    smp: &Sample,
    obstacles: &[Obstacle],
    (clear, dclear_dt): (f64, f64),
    w: f64,
    want: bool,
) -> f64 {
    let mut cost = 0.0;
    for o in obstacles {
        let (d, u) = norm_and_unit(smp.q - o.center);
        let (pv, dv) = sq_hinge(o.radius_m + clear - d);
        if pv > 0.0 {
            cost += w * pv;
            if want {
                c.add(smp, u * (-w * dv));
                c.grad_t += w * dv * dclear_dt;
            }
        }
    }
    cost
}

fn guess_velocity(g: &StraightLine, t: f64) -> Vec2 {
    if t > g.t0_s && t < g.t_end() {
        g.velocity()
    } else {
        Vec2::ZERO
    }
}

/// A planning problem as the solvers see it: an exact score of a (projected)
/// trajectory, and a smooth penalized cost of a decision vector with its gradient.
pub trait Planning {
    fn layout(&self) -> Layout;
    fn v_max_mps(&self) -> f64;
    /// Exact score (Deb's rules judge it); `tr` must respect the speed bound.
    fn score(&self, tr: &Trajectory) -> Score;
    /// Fills `cache` with what does not depend on `x` (once per solve).
    fn prepare(&self, sm: &Smoothing, cache: &mut SmoothCache);
    /// Smooth cost at `x`; writes `dC/dx` into `grad` when given. `cache` must
    /// have been prepared for this problem with the same `sm.path_samples`.
    fn smooth_cost(
        &self,
        x: &[f64],
        sm: &Smoothing,
        cache: &SmoothCache,
        grad: Option<&mut [f64]>,
    ) -> f64;
}

/// What the smooth cost of one problem needs at every evaluation but does not
/// depend on the decision vector: the basis at the path samples (fixed
/// normalized times) and the other agents' positions at fixed absolute times.
#[derive(Debug, Clone, Default)]
pub struct SmoothCache {
    path: Vec<(usize, [f64; 4])>,
    /// OPT1: the known intentions at their sample times (row per intention);
    /// OPT2: the presumed trajectory, then each neighbour, at the window times.
    fixed: Vec<Vec2>,
    /// Samples per row of `fixed`.
    row: usize,
}

impl SmoothCache {
    fn path_basis(&mut self, n: usize, m: usize) {
        self.path.clear();
        for k in 0..m {
            self.path.push(basis(n, (k as f64 + 0.5) / m as f64));
        }
    }
}

impl Planning for Opt1<'_> {
    fn layout(&self) -> Layout {
        self.layout
    }

    fn v_max_mps(&self) -> f64 {
        self.params.v_max_mps
    }

    fn score(&self, tr: &Trajectory) -> Score {
        Opt1::score(self, tr)
    }

    fn prepare(&self, sm: &Smoothing, cache: &mut SmoothCache) {
        cache.path_basis(self.layout.n, sm.path_samples.max(1));
        let t0 = self.layout.t0;
        let rows = ((INTENTION_HORIZON_S / INTENTION_STEP_S) as usize) + 2;
        cache.row = rows;
        cache.fixed.clear();
        for nb in self.intentions {
            let mut t = t0;
            for _ in 0..rows {
                cache.fixed.push(nb.position(t));
                t += INTENTION_STEP_S;
            }
        }
    }

    fn smooth_cost(
        &self,
        x: &[f64],
        sm: &Smoothing,
        cache: &SmoothCache,
        grad: Option<&mut [f64]>,
    ) -> f64 {
        let p = self.params;
        let s = self.sampling;
        let l = &self.layout;
        let want = grad.is_some();
        let mut c = Candidate::new(l, x);
        let t0 = l.t0;
        let dur = c.duration_s;
        let w = sm.weight;
        let mut cost = 0.0;

        // Objective (13) and obstacles (24) on samples at fixed normalized times.
        let m = cache.path.len().max(1);
        let mf = m as f64;
        let h = dur / mf;
        let clear = p.d_safe_m / 2.0 + p.xi_m + p.v_max_mps * h / 2.0 + sm.margin_m;
        let dclear_dt = p.v_max_mps / (2.0 * mf);
        let eps = sm.eps_m;
        let left = self.guess.velocity().normalized().perp();
        let wl = s.pass_side_weight;
        for k in 0..m {
            let sk = (k as f64 + 0.5) / mf;
            let tk = t0 + sk * dur;
            let smp = c.with_basis(cache.path[k]);
            let e = smp.q - self.guess.position(tk);
            let r = (e.norm_sq() + eps * eps).sqrt();
            cost += h * (r - eps);
            // The passing side: the guess's velocity is along its line, so the
            // lateral offset does not move with the duration but through `h`.
            let (lv, dl) = soft_hinge(e.dot(left), eps);
            cost += wl * h * lv;
            if want {
                let u = e / r;
                c.add(&smp, u * h + left * (wl * h * dl));
                let gv = guess_velocity(&self.guess, tk);
                c.grad_t += (r - eps) / mf - h * u.dot(gv) * sk + wl * lv / mf;
            }
            cost += obstacle_penalty(&mut c, &smp, self.obstacles, (clear, dclear_dt), w, want);
        }

        // Conflicts (20) at fixed absolute times over each interval.
        for cf in self.conflicts {
            let a = cf.from_s.max(t0);
            let b = cf.to_s;
            if b < a {
                continue;
            }
            let kc = s.conflict_samples.max(2);
            let hc = (b - a) / (kc - 1) as f64;
            let need = cf.degree as f64 * p.d_safe_m + p.v_max_mps * hc + sm.margin_m;
            for j in 0..kc {
                let t = a + hc * j as f64;
                if t > t0 + dur {
                    break;
                }
                let smp = c.at_t(t);
                let (d, u) = norm_and_unit(smp.q - cf.guess.position(t));
                let (pv, dv) = sq_hinge(need - d);
                if pv > 0.0 {
                    cost += w * pv;
                    if want {
                        c.add(&smp, u * (-w * dv));
                    }
                }
            }
        }

        // Known intentions [extension].
        let need = p.d_safe_m + 2.0 * p.xi_m + sm.margin_m;
        for (i, nb) in self.intentions.iter().enumerate() {
            let until = (t0 + INTENTION_HORIZON_S).min(t0 + dur).min(nb.t_end());
            let mut t = t0;
            let mut j = 0;
            while t <= until && j < cache.row {
                let smp = c.at_t(t);
                let (d, u) = norm_and_unit(smp.q - cache.fixed[i * cache.row + j]);
                j += 1;
                let (pv, dv) = sq_hinge(need - d);
                if pv > 0.0 {
                    cost += w * pv;
                    if want {
                        c.add(&smp, u * (-w * dv));
                    }
                }
                t += INTENTION_STEP_S;
            }
        }

        cost += body_penalty(&mut c, self.bodies, p, s, sm, t0 + dur, want);

        cost += common_penalties(&mut c, p.v_max_mps, (p.floor_min, p.floor_max), w, want);

        // Soft due date (19).
        let (late, dlate) = soft_hinge(t0 + dur + self.tail_s - self.due_s, sm.hinge_width);
        cost += s.due_weight * late;
        if let Some(g) = grad {
            c.grad_t += s.due_weight * dlate;
            c.write(l, g);
        }
        cost
    }
}

impl Planning for Opt2<'_> {
    fn layout(&self) -> Layout {
        self.layout
    }

    fn v_max_mps(&self) -> f64 {
        self.params.v_max_mps
    }

    fn score(&self, tr: &Trajectory) -> Score {
        Opt2::score(self, tr)
    }

    fn prepare(&self, sm: &Smoothing, cache: &mut SmoothCache) {
        cache.path_basis(self.layout.n, sm.path_samples.max(1));
        let kw = self.sampling.window_samples.max(2);
        let hw = self.params.t_p_s / (kw - 1) as f64;
        let t0 = self.layout.t0;
        cache.row = kw;
        cache.fixed.clear();
        for tr in std::iter::once(self.presumed).chain(self.neighbours) {
            for j in 0..kw {
                cache.fixed.push(tr.position(t0 + hw * j as f64));
            }
        }
    }

    fn smooth_cost(
        &self,
        x: &[f64],
        sm: &Smoothing,
        cache: &SmoothCache,
        grad: Option<&mut [f64]>,
    ) -> f64 {
        let p = self.params;
        let s = self.sampling;
        let l = &self.layout;
        let want = grad.is_some();
        let mut c = Candidate::new(l, x);
        let t0 = l.t0;
        let dur = c.duration_s;
        let w = sm.weight;
        // Objective (21).
        let mut cost = dur;
        c.grad_t += 1.0;

        // Guaranteed window: (22) and (23) hard, at fixed absolute times.
        let kw = s.window_samples.max(2);
        let hw = p.t_p_s / (kw - 1) as f64;
        let sample_margin = p.v_max_mps * hw + sm.margin_m;
        for j in 0..kw {
            let t = t0 + hw * j as f64;
            if t > t0 + dur {
                break;
            }
            let smp = c.at_t(t);
            let (d, u) = norm_and_unit(smp.q - cache.fixed[j]);
            let (pv, dv) = sq_hinge(d + sample_margin - p.xi_m);
            if pv > 0.0 {
                cost += w * pv;
                if want {
                    c.add(&smp, u * (w * dv));
                }
            }
            for (i, nb) in self.neighbours.iter().enumerate() {
                if t > nb.t_end() {
                    continue;
                }
                let (d, u) = norm_and_unit(smp.q - cache.fixed[(i + 1) * kw + j]);
                let (pv, dv) = sq_hinge(p.d_safe_m + p.xi_m + sample_margin - d);
                if pv > 0.0 {
                    cost += YIELD_WEIGHT * w * pv;
                    if want {
                        c.add(&smp, u * (-YIELD_WEIGHT * w * dv));
                    }
                }
            }
        }

        // Relaxed (22)-(23) over the whole plan, at fixed normalized times; inside
        // the window the relaxation is zero, so the term is continuous in T.
        let m = cache.path.len().max(1);
        let mf = m as f64;
        let h = dur / mf;
        let rw = s.relaxed_weight;
        let hwid = sm.hinge_width;
        let w_end = t0 + p.t_p_s;
        // Obstacles (24), hard over the whole plan at the promised margin.
        let obstacle_clear = (
            p.d_safe_m / 2.0 + p.v_max_mps * h / 2.0 + crate::problem::BODY_SLACK_M + sm.margin_m,
            p.v_max_mps / (2.0 * mf),
        );
        for k in 0..m {
            let sk = (k as f64 + 0.5) / mf;
            let tk = t0 + sk * dur;
            let smp = c.with_basis(cache.path[k]);
            cost += obstacle_penalty(&mut c, &smp, self.obstacles, obstacle_clear, w, want);
            let (relax, drelax_dt) = if tk > w_end {
                (p.v_max_mps * (tk - w_end), p.v_max_mps * sk)
            } else {
                (0.0, 0.0)
            };
            let (d, u) = norm_and_unit(smp.q - self.presumed.position(tk));
            let (pv, dv) = soft_hinge(d - p.xi_m - relax, hwid);
            if pv > 0.0 {
                cost += rw * h * pv;
                if want {
                    c.add(&smp, u * (rw * h * dv));
                    let pres_v = self.presumed.velocity(tk);
                    c.grad_t += rw * pv / mf + rw * h * dv * (-u.dot(pres_v) * sk - drelax_dt);
                }
            }
            for nb in self.neighbours {
                if tk > nb.t_end() {
                    continue;
                }
                let (d, u) = norm_and_unit(smp.q - nb.position(tk));
                let (pv, dv) = soft_hinge(p.d_safe_m + p.xi_m - d, hwid);
                if pv > 0.0 {
                    cost += rw * h * pv;
                    if want {
                        c.add(&smp, u * (-rw * h * dv));
                        let nb_v = nb.velocity(tk);
                        c.grad_t += rw * pv / mf + rw * h * dv * u.dot(nb_v) * sk;
                    }
                }
            }
        }

        cost += body_penalty(&mut c, self.bodies, p, s, sm, t0 + dur, want);

        cost += common_penalties(&mut c, p.v_max_mps, (p.floor_min, p.floor_max), w, want);

        let (late, dlate) = soft_hinge(t0 + dur + self.tail_s - self.due_s, sm.hinge_width);
        cost += s.due_weight * late;
        if let Some(g) = grad {
            c.grad_t += s.due_weight * dlate;
            c.write(l, g);
        }
        cost
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problem::Sampling;
    use proptest::prelude::*;
    use shared_types::spline::eval_position;
    use shared_types::{AgentId, Conflict, Obstacle, PlanningParams, ResourceId};

    fn layout(n: usize) -> Layout {
        Layout {
            n,
            t0: 3.0,
            p0: Vec2::new(4.0, 10.0),
            v0: Vec2::new(0.8, -0.3),
            goal: Vec2::new(20.0, 12.0),
        }
    }

    /// A decision vector near the straight line, perturbed.
    fn point(l: &Layout, noise: &[f64], stretch: f64) -> Vec<f64> {
        let mut x = vec![0.0; l.dim()];
        l.straight(1.5, &mut x);
        let ti = l.duration_index();
        for (v, e) in x[..ti].iter_mut().zip(noise) {
            *v += e;
        }
        x[ti] *= stretch;
        x
    }

    /// Central differences of `f` at `x`, compared with `grad`.
    /// A cost with an optional gradient output.
    type CostFn<'a> = dyn Fn(&[f64], Option<&mut [f64]>) -> f64 + 'a;

    fn check(f: &CostFn<'_>, x: &[f64]) -> Result<(), String> {
        let mut g = vec![0.0; x.len()];
        let c0 = f(x, Some(&mut g));
        if (c0 - f(x, None)).abs() > 1e-9 * (1.0 + c0.abs()) {
            return Err("cost differs with and without gradient".into());
        }
        for i in 0..x.len() {
            let h = 1e-6 * (1.0 + x[i].abs());
            let mut a = x.to_vec();
            let mut b = x.to_vec();
            a[i] += h;
            b[i] -= h;
            let (fa, fb) = (f(&a, None), f(&b, None));
            let fd = (fa - fb) / (2.0 * h);
            // Rounding (costs grow with the penalty weight) and truncation of the
            // central difference.
            let tol = 1e-4 * (1.0 + fd.abs().max(g[i].abs())) + 1e-13 * c0.abs() / h;
            // Where a penalty switches on within the step (the penalties are C^1,
            // not C^2), the one-sided differences bracket the derivative.
            let (fwd, bwd) = ((fa - c0) / h, (c0 - fb) / h);
            let bracketed = fwd.min(bwd) - tol <= g[i] && g[i] <= fwd.max(bwd) + tol;
            if (fd - g[i]).abs() > tol && !bracketed {
                return Err(format!("d/dx[{i}]: analytic {} vs finite {fd}", g[i]));
            }
        }
        Ok(())
    }

    fn conflict(from_s: f64, to_s: f64) -> Conflict {
        Conflict {
            reserved: 0,
            other: AgentId(1),
            resource: ResourceId(0),
            degree: 2,
            from_s,
            to_s,
            guess: StraightLine::fastest(Vec2::new(12.0, 2.0), Vec2::new(11.0, 25.0), 2.0, 1.5),
        }
    }

    fn crossing(t0: f64) -> Trajectory {
        Trajectory::from_points(
            t0,
            9.0,
            &[
                Vec2::new(10.0, 4.0),
                Vec2::new(10.2, 6.0),
                Vec2::new(10.5, 9.0),
                Vec2::new(10.0, 12.0),
                Vec2::new(9.0, 16.0),
                Vec2::new(9.0, 16.0),
            ],
        )
        .expect("valid trajectory")
    }

    #[test]
    fn basis_matches_de_boor_and_sums_to_one() {
        for n in 4..=MAX_CONTROL_POINTS {
            let pts: Vec<Vec2> = (0..n)
                .map(|i| Vec2::new(i as f64 * 1.3, ((i * i) % 7) as f64))
                .collect();
            for k in 0..=200 {
                let s = k as f64 / 200.0;
                let (i0, w) = basis(n, s);
                assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
                let mut q = Vec2::ZERO;
                for (r, wr) in w.iter().enumerate() {
                    q += pts[i0 + r] * *wr;
                }
                assert!(q.dist(eval_position(&pts, s)) < 1e-9, "n {n} s {s}");
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn opt1_gradient_matches_finite_differences(
            n in 6usize..=12,
            noise in proptest::collection::vec(-2.5f64..2.5, 16),
            stretch in 0.8f64..1.6,
            weight in prop_oneof![Just(100.0), Just(1e4)],
        ) {
            let l = layout(n);
            let p = PlanningParams::default();
            let s = Sampling::default();
            let conflicts = [conflict(4.0, 9.0)];
            let obstacles = [Obstacle { center: Vec2::new(13.0, 11.5), radius_m: 1.2 }];
            let intentions = [crossing(2.5)];
            let guess = StraightLine::fastest(l.p0, l.goal, l.t0, 1.5);
            let pb = Opt1 {
                layout: l,
                params: &p,
                sampling: &s,
                guess,
                conflicts: &conflicts,
                obstacles: &obstacles,
                intentions: &intentions,
                bodies: &[l.p0 + Vec2::new(0.7, 0.5)],
                tail_s: 4.0,
                due_s: l.t0 + 12.0,
                arrive_after_s: f64::NEG_INFINITY,
                seen: Default::default(),
                path: &[],
            };
            let sm = Smoothing { weight, ..Smoothing::default() };
            let x = point(&l, &noise, stretch);
            let mut cache = SmoothCache::default();
            pb.prepare(&sm, &mut cache);
            let f = |x: &[f64], g: Option<&mut [f64]>| pb.smooth_cost(x, &sm, &cache, g);
            prop_assert!(check(&f, &x).is_ok(), "{:?}", check(&f, &x));
        }

        #[test]
        fn opt2_gradient_matches_finite_differences(
            n in 6usize..=12,
            noise in proptest::collection::vec(-1.0f64..1.0, 16),
            stretch in 0.8f64..1.6,
            weight in prop_oneof![Just(100.0), Just(1e4)],
        ) {
            let l = layout(n);
            let p = PlanningParams::default();
            let s = Sampling::default();
            let mut xp = vec![0.0; l.dim()];
            let presumed = l.straight(1.5, &mut xp);
            // One crossing later, one coming head-on inside the window.
            let a = Vec2::new(7.0, 9.0);
            let b = Vec2::new(3.0, 11.5);
            let pts: Vec<Vec2> = (0..6).map(|i| a.lerp(b, (i.min(4) as f64) / 4.0)).collect();
            let head_on = Trajectory::from_points(l.t0, 4.0, &pts).expect("valid trajectory");
            let neighbours = [crossing(l.t0 - 1.0), head_on];
            let pb = Opt2 {
                layout: l,
                params: &p,
                sampling: &s,
                presumed: &presumed,
                neighbours: &neighbours,
                bodies: &[l.p0 + Vec2::new(0.7, 0.5)],
                obstacles: &[Obstacle { center: Vec2::new(13.0, 11.5), radius_m: 1.2 }],
                tail_s: 4.0,
                due_s: l.t0 + 12.0,
                arrive_after_s: f64::NEG_INFINITY,
                window: Default::default(),
            };
            let sm = Smoothing { weight, ..Smoothing::default() };
            let x = point(&l, &noise, stretch);
            let mut cache = SmoothCache::default();
            pb.prepare(&sm, &mut cache);
            let f = |x: &[f64], g: Option<&mut [f64]>| pb.smooth_cost(x, &sm, &cache, g);
            prop_assert!(check(&f, &x).is_ok(), "{:?}", check(&f, &x));
        }
    }
}
