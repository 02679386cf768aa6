//! Timed trajectories as clamped cubic B-splines with graded knots over normalized time.
//!
//! A trajectory starts at `t0_s`, lasts `duration_s` (`T`) and has `n` control points
//! `P_0..P_{n-1}` (4 <= n <= `MAX_CONTROL_POINTS`). With `s = (t - t0) / T` in [0, 1]
//! and a clamped knot vector of degree 3 whose spans grow geometrically
//! ([`KNOT_GRADING`]; a fixed function of `n`, so it never travels in a message),
//!
//! * `q(t0) = P_0` and `q(t0 + T) = P_{n-1}`;
//! * the velocity is a degree-2 B-spline whose control points are the derivative
//!   control points `Q_i = 3 (P_{i+1} - P_i) / (u_{i+4} - u_{i+1}) / T` (m/s);
//!   by the convex-hull property `|q'(t)| <= max_i |Q_i|`, so bounding the `Q_i`
//!   bounds the speed everywhere (paper (14), algorithm.md §6);
//! * `q'(t0) = 3 (P_1 - P_0) / (u_4 T)` and `P_{n-2} = P_{n-1}` gives zero final
//!   velocity (paper (16), (18)).
//!
//! Before `t0` the position is `P_0`, after the end it stays at `P_{n-1}`
//! (algorithm.md §4: "beyond a trajectory's own end its position stays at the end").

#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;
use zerocopy::{FromBytes, Immutable, IntoBytes, KnownLayout};

use crate::geometry::Vec2;
use crate::MAX_CONTROL_POINTS;

/// Spline degree (cubic).
pub const DEGREE: usize = 3;

/// A timed clamped cubic B-spline with at most `MAX_CONTROL_POINTS` control points.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[derive(FromBytes, IntoBytes, KnownLayout, Immutable)]
#[repr(C)]
pub struct Trajectory {
    /// Start time, s (the update time `tau_k` it was planned at).
    pub t0_s: f64,
    /// Duration `T`, s (> 0).
    pub duration_s: f64,
    /// Number of control points in use.
    pub n_points: u32,
    pub reserved: u32,
    pub points: [Vec2; MAX_CONTROL_POINTS],
}

impl Default for Trajectory {
    fn default() -> Self {
        Self::hold(Vec2::ZERO, 0.0)
    }
}

/// Ratio of consecutive knot spans: spans grow geometrically from the start, so
/// the near future (where avoidance happens) is the most agile part of a plan.
/// 1.0 gives the uniform knot vector.
pub const KNOT_GRADING: f64 = GRADING;
const GRADING: f64 = 1.25;
const KNOTS: usize = MAX_CONTROL_POINTS + DEGREE + 1;

const fn knot_table() -> [[f64; KNOTS]; MAX_CONTROL_POINTS + 1] {
    let mut t = [[0.0; KNOTS]; MAX_CONTROL_POINTS + 1];
    let mut n = DEGREE + 1;
    while n <= MAX_CONTROL_POINTS {
        let m = n - DEGREE;
        let mut total = 0.0;
        let mut w = 1.0;
        let mut k = 0;
        while k < m {
            total += w;
            w *= GRADING;
            k += 1;
        }
        let mut acc = 0.0;
        let mut w = 1.0;
        let mut j = 0;
        while j < n + DEGREE + 1 {
            t[n][j] = if j <= DEGREE {
                0.0
            } else if j >= n {
                1.0
            } else {
                acc += w;
                w *= GRADING;
                acc / total
            };
            j += 1;
        }
        n += 1;
    }
    t
}

static KNOT_TABLE: [[f64; KNOTS]; MAX_CONTROL_POINTS + 1] = knot_table();

/// The knot `u_j` of the clamped, graded knot vector for `n` control points.
#[inline]
pub fn knot(n: usize, j: usize) -> f64 {
    KNOT_TABLE[n][j]
}

/// `1 / (u_m - u_{m-w})` for every `n`, `m` and width `w = 1..=DEGREE` (0 for an
/// empty span): the recurrences multiply by it instead of dividing (a
/// division costs several multiplications, and they run for every sample of
/// every candidate).
const fn knot_inverse_table() -> [[[f64; DEGREE + 1]; KNOTS]; MAX_CONTROL_POINTS + 1] {
    let t = knot_table();
    let mut inv = [[[0.0; DEGREE + 1]; KNOTS]; MAX_CONTROL_POINTS + 1];
    let mut n = DEGREE + 1;
    while n <= MAX_CONTROL_POINTS {
        let mut m = 0;
        while m < KNOTS {
            let mut w = 1;
            while w <= DEGREE && w <= m {
                let d = t[n][m] - t[n][m - w];
                if d > 0.0 {
                    inv[n][m][w] = 1.0 / d;
                }
                w += 1;
            }
            m += 1;
        }
        n += 1;
    }
    inv
}

static KNOT_INVERSE: [[[f64; DEGREE + 1]; KNOTS]; MAX_CONTROL_POINTS + 1] = knot_inverse_table();

/// `1 / (u_m - u_{m-w})` of the knots of `n` control points, 0 for an empty
/// span (`w` in `1..=DEGREE`).
#[inline]
pub fn knot_inverse(n: usize, m: usize, w: usize) -> f64 {
    KNOT_INVERSE[n][m][w]
}

/// The knot span containing normalized time `s`: `l` with `u_l <= s < u_{l+1}`
/// (the last span for `s = 1`).
#[inline]
fn span(n: usize, s: f64) -> usize {
    let row = &KNOT_TABLE[n];
    let mut l = DEGREE;
    while l < n - 1 && s >= row[l + 1] {
        l += 1;
    }
    l
}

impl Trajectory {
    /// Builds a trajectory from control points; `None` when the count is out of
    /// range, the duration is not positive or a number is not finite.
    pub fn from_points(t0_s: f64, duration_s: f64, pts: &[Vec2]) -> Option<Self> {
        if pts.len() < DEGREE + 1 || pts.len() > MAX_CONTROL_POINTS {
            return None;
        }
        if !(duration_s > 0.0 && duration_s.is_finite() && t0_s.is_finite()) {
            return None;
        }
        if !pts.iter().all(|p| p.is_finite()) {
            return None;
        }
        let mut points = [Vec2::ZERO; MAX_CONTROL_POINTS];
        points[..pts.len()].copy_from_slice(pts);
        Some(Self {
            t0_s,
            duration_s,
            n_points: pts.len() as u32,
            reserved: 0,
            points,
        })
    }

    /// A trajectory that stays at `p` (an agent at rest).
    pub fn hold(p: Vec2, t0_s: f64) -> Self {
        Self {
            t0_s,
            duration_s: 1.0,
            n_points: (DEGREE + 1) as u32,
            reserved: 0,
            points: [p; MAX_CONTROL_POINTS],
        }
    }

    pub fn n(&self) -> usize {
        (self.n_points as usize).clamp(DEGREE + 1, MAX_CONTROL_POINTS)
    }

    pub fn control_points(&self) -> &[Vec2] {
        &self.points[..self.n()]
    }

    pub fn t_end(&self) -> f64 {
        self.t0_s + self.duration_s
    }

    pub fn start(&self) -> Vec2 {
        self.points[0]
    }

    pub fn end(&self) -> Vec2 {
        self.points[self.n() - 1]
    }

    /// Structural validity, for data that crossed a process boundary.
    pub fn is_valid(&self) -> bool {
        let n = self.n_points as usize;
        (DEGREE + 1..=MAX_CONTROL_POINTS).contains(&n)
            && self.t0_s.is_finite()
            && self.duration_s.is_finite()
            && self.duration_s > 0.0
            && self.points[..n].iter().all(|p| p.is_finite())
    }

    /// Normalized time of `t`, clamped to [0, 1].
    #[inline]
    pub fn s_of(&self, t: f64) -> f64 {
        ((t - self.t0_s) / self.duration_s).clamp(0.0, 1.0)
    }

    /// Position at absolute time `t`.
    #[inline]
    pub fn position(&self, t: f64) -> Vec2 {
        eval_position(self.control_points(), self.s_of(t))
    }

    /// Velocity (m/s) at absolute time `t`; zero outside `[t0, t0 + T]`.
    pub fn velocity(&self, t: f64) -> Vec2 {
        if t < self.t0_s || t > self.t_end() {
            return Vec2::ZERO;
        }
        eval_derivative(self.control_points(), self.s_of(t)) / self.duration_s
    }

    /// Derivative control points in m/s (`n - 1` of them).
    pub fn velocity_control_points(&self) -> ([Vec2; MAX_CONTROL_POINTS], usize) {
        let pts = self.control_points();
        let mut q = [Vec2::ZERO; MAX_CONTROL_POINTS];
        derivative_points(pts, &mut q);
        for v in q.iter_mut().take(pts.len() - 1) {
            *v = *v / self.duration_s;
        }
        (q, pts.len() - 1)
    }

    /// An upper bound of the speed over the whole trajectory: `max_i |Q_i|`.
    pub fn speed_bound(&self) -> f64 {
        let (q, m) = self.velocity_control_points();
        q[..m].iter().map(|v| v.norm()).fold(0.0, f64::max)
    }

    /// Whether `|q'(t)| <= v_max` holds everywhere, checked on the derivative
    /// control points (sufficient by the convex-hull property).
    pub fn respects_speed(&self, v_max_mps: f64) -> bool {
        self.speed_bound() <= v_max_mps * (1.0 + 1e-9)
    }

    /// The smallest box (lower and upper corner) that holds the trajectory over
    /// `[from, to]`: by the convex-hull property, the box of the control points
    /// whose basis functions are not zero somewhere on the interval (before `t0`
    /// the position is `P_0`, after the end `P_{n-1}`, both control points).
    pub fn bounds(&self, from: f64, to: f64) -> (Vec2, Vec2) {
        let n = self.n();
        let (sa, sb) = (self.s_of(from), self.s_of(to.max(from)));
        let mut lo = Vec2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
        for (i, p) in self.control_points().iter().enumerate() {
            if knot(n, i) <= sb && knot(n, i + DEGREE + 1) >= sa {
                lo = Vec2::new(lo.x.min(p.x), lo.y.min(p.y));
                hi = Vec2::new(hi.x.max(p.x), hi.y.max(p.y));
            }
        }
        (lo, hi)
    }

    /// The same trajectory shifted in time by `dt`.
    pub fn shifted(&self, dt: f64) -> Self {
        let mut t = *self;
        t.t0_s += dt;
        t
    }
}

/// `u_{i+4} - u_{i+1}` divided by 3, the weight relating `P_{i+1} - P_i` to `Q_i`
/// (in normalized time): `Q_i = (P_{i+1} - P_i) / delta(n, i)`.
#[inline]
pub fn delta(n: usize, i: usize) -> f64 {
    (knot(n, i + DEGREE + 1) - knot(n, i + 1)) / DEGREE as f64
}

/// Derivative control points (normalized time) into `out[..pts.len() - 1]`.
pub fn derivative_points(pts: &[Vec2], out: &mut [Vec2]) {
    let n = pts.len();
    for i in 0..n - 1 {
        out[i] = (pts[i + 1] - pts[i]) / delta(n, i);
    }
}

/// Evaluates the clamped cubic B-spline at normalized time `s` (de Boor).
#[inline]
pub fn eval_position(pts: &[Vec2], s: f64) -> Vec2 {
    let n = pts.len();
    let l = span(n, s); // s in [u_l, u_{l+1})
    let seg = l - DEGREE;
    let mut d = [pts[seg], pts[seg + 1], pts[seg + 2], pts[seg + 3]];
    for r in 1..=DEGREE {
        for j in (r..=DEGREE).rev() {
            let lo = knot(n, j + l - DEGREE);
            let a = (s - lo) * knot_inverse(n, j + 1 + l - r, 1 + DEGREE - r);
            d[j] = d[j - 1] * (1.0 - a) + d[j] * a;
        }
    }
    d[DEGREE]
}

/// Derivative with respect to normalized time at `s` (degree-2 de Boor over the
/// derivative control points).
pub fn eval_derivative(pts: &[Vec2], s: f64) -> Vec2 {
    let n = pts.len();
    let seg = span(n, s) - DEGREE;
    let q = |i: usize| (pts[i + 1] - pts[i]) / delta(n, i);
    // Degree-2 spline over knots u_1..u_{n+2}; in the shifted indexing its knot j
    // is u_{j+1}, and s lies in [u'_{seg+2}, u'_{seg+3}).
    let l = seg + 2;
    let kn = |j: usize| knot(n, j + 1);
    let mut d = [q(seg), q(seg + 1), q(seg + 2)];
    for r in 1..=2 {
        for j in (r..=2).rev() {
            let lo = kn(j + l - 2);
            // kn(j + 1 + l - r) - lo, in the unshifted indexing.
            let a = (s - lo) * knot_inverse(n, j + 2 + l - r, 3 - r);
            d[j] = d[j - 1] * (1.0 - a) + d[j] * a;
        }
    }
    d[2]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn knot_inverses_are_the_inverse_widths_or_zero() {
        for n in DEGREE + 1..=MAX_CONTROL_POINTS {
            for m in 1..n + DEGREE + 1 {
                for w in 1..=DEGREE.min(m) {
                    let d = knot(n, m) - knot(n, m - w);
                    let inv = knot_inverse(n, m, w);
                    if d > 0.0 {
                        assert!((inv * d - 1.0).abs() < 1e-15, "n {n} m {m} w {w}");
                    } else {
                        assert_eq!(inv, 0.0);
                    }
                }
            }
        }
    }
    use proptest::prelude::*;

    fn pts_strategy() -> impl Strategy<Value = Vec<Vec2>> {
        (4usize..=MAX_CONTROL_POINTS).prop_flat_map(|n| {
            proptest::collection::vec(
                (-20.0f64..20.0, -20.0f64..20.0).prop_map(|(x, y)| Vec2::new(x, y)),
                n,
            )
        })
    }

    #[test]
    fn knots_are_clamped_and_graded() {
        for n in 4..=MAX_CONTROL_POINTS {
            for j in 0..=DEGREE {
                assert_eq!(knot(n, j), 0.0);
                assert_eq!(knot(n, n + j), 1.0);
            }
            for j in DEGREE..n {
                let a = knot(n, j + 1) - knot(n, j);
                assert!(a > 0.0);
                if j > DEGREE {
                    let b = knot(n, j) - knot(n, j - 1);
                    assert!((a / b - KNOT_GRADING).abs() < 1e-9);
                }
            }
            let total: f64 = (0..n - 1).map(|i| delta(n, i)).sum();
            assert!((total - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn straight_collinear_points_stay_on_the_line() {
        let pts: Vec<Vec2> = (0..8)
            .map(|i| Vec2::new(i as f64, 2.0 * i as f64))
            .collect();
        for k in 0..=100 {
            let p = eval_position(&pts, k as f64 / 100.0);
            assert!((p.y - 2.0 * p.x).abs() < 1e-9);
        }
    }

    proptest! {
        #[test]
        fn end_conditions(pts in pts_strategy(), t0 in -5.0f64..5.0, dur in 0.1f64..30.0) {
            let tr = Trajectory::from_points(t0, dur, &pts).unwrap();
            prop_assert!(tr.position(t0).dist(pts[0]) < 1e-9);
            prop_assert!(tr.position(t0 + dur).dist(*pts.last().unwrap()) < 1e-9);
            // Before and after: held.
            prop_assert!(tr.position(t0 - 1.0).dist(tr.position(t0)) < 1e-9);
            prop_assert!(tr.position(t0 + dur + 1.0).dist(tr.position(t0 + dur)) < 1e-9);
            // Initial velocity from P1 - P0, final from P_{n-1} - P_{n-2}.
            let n = pts.len();
            let v0 = (pts[1] - pts[0]) / (delta(n, 0) * dur);
            prop_assert!(tr.velocity(t0).dist(v0) < 1e-6 * (1.0 + v0.norm()));
            let v1 = (pts[n - 1] - pts[n - 2]) / (delta(n, n - 2) * dur);
            prop_assert!(tr.velocity(t0 + dur).dist(v1) < 1e-6 * (1.0 + v1.norm()));
        }

        #[test]
        fn velocity_bounded_by_control_points(pts in pts_strategy(), dur in 0.1f64..30.0) {
            let tr = Trajectory::from_points(0.0, dur, &pts).unwrap();
            let bound = tr.speed_bound();
            for k in 0..=400 {
                let t = dur * k as f64 / 400.0;
                prop_assert!(tr.velocity(t).norm() <= bound * (1.0 + 1e-9) + 1e-12);
            }
        }

        #[test]
        fn velocity_is_derivative_of_position(pts in pts_strategy(), dur in 0.5f64..30.0, s in 0.01f64..0.99) {
            let tr = Trajectory::from_points(0.0, dur, &pts).unwrap();
            let t = s * dur;
            let h = 1e-6 * dur;
            let fd = (tr.position(t + h) - tr.position(t - h)) / (2.0 * h);
            let v = tr.velocity(t);
            prop_assert!(fd.dist(v) < 1e-4 * (1.0 + v.norm()));
        }

        #[test]
        fn position_is_continuous(pts in pts_strategy(), dur in 0.5f64..30.0) {
            let tr = Trajectory::from_points(0.0, dur, &pts).unwrap();
            let bound = tr.speed_bound();
            // Across every knot (and everywhere) a small step moves at most bound * dt.
            let dt = dur * 1e-4;
            let steps = 10_000;
            let mut prev = tr.position(0.0);
            for k in 1..=steps {
                let p = tr.position(dt * k as f64);
                prop_assert!(p.dist(prev) <= bound * dt * (1.0 + 1e-6) + 1e-9);
                prev = p;
            }
        }

        #[test]
        fn bounds_hold_the_trajectory_over_the_interval(
            pts in pts_strategy(),
            dur in 0.5f64..30.0,
            a in -2.0f64..32.0,
            len in 0.0f64..10.0,
        ) {
            let tr = Trajectory::from_points(0.0, dur, &pts).unwrap();
            let (lo, hi) = tr.bounds(a, a + len);
            for k in 0..=200 {
                let q = tr.position(a + len * k as f64 / 200.0);
                prop_assert!(q.x >= lo.x - 1e-9 && q.x <= hi.x + 1e-9, "{q:?} outside {lo:?}..{hi:?}");
                prop_assert!(q.y >= lo.y - 1e-9 && q.y <= hi.y + 1e-9, "{q:?} outside {lo:?}..{hi:?}");
            }
        }
    }
}
