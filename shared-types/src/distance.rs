//! Distances between timed trajectories.
//!
//! Two kinds of answers: exact intervals where two straight-line guesses come closer
//! than a distance (the supervisor's conflict detection: the relative motion of two
//! constant-speed segments is piecewise linear in time, so each piece is a quadratic
//! inequality), and the minimum distance between any two timed paths over an
//! interval (dense sampling, then a local refinement around each sampled minimum).

use crate::geometry::Vec2;
use crate::line::StraightLine;
use crate::spline::Trajectory;

/// Anything with a position at every time.
pub trait TimedPath {
    fn position_at(&self, t: f64) -> Vec2;
}

impl TimedPath for Trajectory {
    #[inline]
    fn position_at(&self, t: f64) -> Vec2 {
        self.position(t)
    }
}

impl TimedPath for StraightLine {
    #[inline]
    fn position_at(&self, t: f64) -> Vec2 {
        self.position(t)
    }
}

impl<P: TimedPath + ?Sized> TimedPath for &P {
    #[inline]
    fn position_at(&self, t: f64) -> Vec2 {
        (**self).position_at(t)
    }
}

/// A closed time interval, s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interval {
    pub from_s: f64,
    pub to_s: f64,
}

impl Interval {
    pub fn overlaps(&self, o: &Interval) -> bool {
        self.from_s <= o.to_s && o.from_s <= self.to_s
    }
}

/// The maximal time intervals within `[t_from, t_to]` where `|a(t) - b(t)| < d`, for
/// two straight-line guesses. Exact (up to rounding); intervals of zero length
/// (tangency) are dropped.
pub fn close_intervals(
    a: &StraightLine,
    b: &StraightLine,
    d: f64,
    t_from: f64,
    t_to: f64,
    out: &mut Vec<Interval>,
) {
    out.clear();
    if t_to <= t_from {
        return;
    }
    // Breakpoints: where either segment starts or stops moving.
    let mut cuts = [a.t0_s, a.t_end(), b.t0_s, b.t_end(), t_to];
    cuts.sort_by(f64::total_cmp);
    let d2 = d * d;
    let mut lo = t_from;
    for &hi_raw in &cuts {
        let hi = hi_raw.clamp(t_from, t_to);
        if hi <= lo {
            continue;
        }
        let mid = 0.5 * (lo + hi);
        let va = if mid < a.t_end() && mid > a.t0_s {
            a.velocity()
        } else {
            Vec2::ZERO
        };
        let vb = if mid < b.t_end() && mid > b.t0_s {
            b.velocity()
        } else {
            Vec2::ZERO
        };
        let r0 = a.position(lo) - b.position(lo);
        let w = va - vb;
        // |r0 + w (t - lo)|^2 < d^2  <=>  A x^2 + B x + C < 0 with x = t - lo.
        let qa = w.norm_sq();
        let qb = 2.0 * r0.dot(w);
        let qc = r0.norm_sq() - d2;
        let (x0, x1) = if qa <= 1e-18 {
            if qc < 0.0 {
                (0.0, hi - lo)
            } else {
                (1.0, 0.0)
            }
        } else {
            let disc = qb * qb - 4.0 * qa * qc;
            if disc <= 0.0 {
                (1.0, 0.0)
            } else {
                let sq = disc.sqrt();
                ((-qb - sq) / (2.0 * qa), (-qb + sq) / (2.0 * qa))
            }
        };
        let s = lo + x0.max(0.0);
        let e = lo + x1.min(hi - lo);
        if e > s {
            match out.last_mut() {
                Some(last) if (last.to_s - s).abs() <= 1e-9 => last.to_s = e,
                _ => out.push(Interval { from_s: s, to_s: e }),
            }
        }
        lo = hi;
    }
}

/// The least distance between two boxes given by their lower and upper
/// corners (0 when they overlap): a lower bound of the distance between
/// anything inside one and anything inside the other.
pub fn box_gap(a: (Vec2, Vec2), b: (Vec2, Vec2)) -> f64 {
    let dx = (a.0.x - b.1.x).max(b.0.x - a.1.x).max(0.0);
    let dy = (a.0.y - b.1.y).max(b.0.y - a.1.y).max(0.0);
    dx.hypot(dy)
}

/// The time and value of the minimum distance between `a` and `b` over
/// `[t_from, t_to]`, sampled every `dt` at most and refined by golden-section search
/// around every sampled local minimum. For paths whose relative speed is at most
/// `w`, the true minimum is at least `d - w * dt / 2` even without refinement.
pub fn min_distance<A: TimedPath, B: TimedPath>(
    a: &A,
    b: &B,
    t_from: f64,
    t_to: f64,
    dt: f64,
) -> (f64, f64) {
    if t_to <= t_from {
        return (t_from, a.position_at(t_from).dist(b.position_at(t_from)));
    }
    let steps = (((t_to - t_from) / dt).ceil() as usize).max(1);
    let h = (t_to - t_from) / steps as f64;
    // Squared distance: the same minimizer, no square root per sample.
    let f = |t: f64| (a.position_at(t) - b.position_at(t)).norm_sq();
    let mut best = (t_from, f(t_from));
    let mut prev2 = f64::INFINITY;
    let mut prev = best.1;
    for k in 1..=steps {
        let t = t_from + h * k as f64;
        let v = f(t);
        if v < best.1 {
            best = (t, v);
        }
        // Local minimum at the previous sample: refine in its bracket.
        if prev <= prev2 && prev <= v {
            let tm = t - h;
            let r = golden_min(&f, (tm - h).max(t_from), (tm + h).min(t_to));
            if r.1 < best.1 {
                best = r;
            }
        }
        prev2 = prev;
        prev = v;
    }
    if prev <= prev2 {
        let r = golden_min(&f, (t_to - h).max(t_from), t_to);
        if r.1 < best.1 {
            best = r;
        }
    }
    (best.0, best.1.sqrt())
}

fn golden_min(f: &impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> (f64, f64) {
    const G: f64 = 0.618_033_988_749_894_8;
    let mut c = b - G * (b - a);
    let mut d = a + G * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..30 {
        if fc < fd {
            b = d;
            d = c;
            fd = fc;
            c = b - G * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + G * (b - a);
            fd = f(d);
        }
    }
    if fc < fd {
        (c, fc)
    } else {
        (d, fd)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn line_strategy() -> impl Strategy<Value = StraightLine> {
        (
            -10.0f64..10.0,
            -10.0f64..10.0,
            -10.0f64..10.0,
            -10.0f64..10.0,
            0.0f64..2.0,
            0.0f64..10.0,
        )
            .prop_map(|(ax, ay, bx, by, t0, dur)| StraightLine {
                from: Vec2::new(ax, ay),
                to: Vec2::new(bx, by),
                t0_s: t0,
                duration_s: dur,
            })
    }

    /// Brute force: is the dense-sampled distance below `d` at `t`?
    fn close_dense(a: &StraightLine, b: &StraightLine, d: f64, t: f64) -> bool {
        a.position(t).dist(b.position(t)) < d
    }

    proptest! {
        #[test]
        fn close_intervals_symmetric_and_match_dense(a in line_strategy(), b in line_strategy(), d in 0.2f64..3.0) {
            let mut ab = Vec::new();
            let mut ba = Vec::new();
            close_intervals(&a, &b, d, 0.0, 12.0, &mut ab);
            close_intervals(&b, &a, d, 0.0, 12.0, &mut ba);
            prop_assert_eq!(ab.len(), ba.len());
            for (x, y) in ab.iter().zip(&ba) {
                prop_assert!((x.from_s - y.from_s).abs() < 1e-7);
                prop_assert!((x.to_s - y.to_s).abs() < 1e-7);
            }
            // Every dense sample agrees, except within a hair of an interval end.
            for k in 0..=2400 {
                let t = 12.0 * k as f64 / 2400.0;
                let inside = ab.iter().any(|iv| t >= iv.from_s && t <= iv.to_s);
                let near_edge = ab.iter().any(|iv| (t - iv.from_s).abs() < 1e-6 || (t - iv.to_s).abs() < 1e-6);
                if !near_edge {
                    prop_assert_eq!(inside, close_dense(&a, &b, d, t), "t = {}", t);
                }
            }
        }

        #[test]
        fn min_distance_not_above_samples(a in line_strategy(), b in line_strategy()) {
            let dt = 0.05;
            let (_, dmin) = min_distance(&a, &b, 0.0, 12.0, dt);
            let w = a.velocity().norm() + b.velocity().norm();
            for k in 0..=1200 {
                let t = 12.0 * k as f64 / 1200.0;
                prop_assert!(dmin <= a.position(t).dist(b.position(t)) + w * dt / 2.0 + 1e-9);
            }
        }
    }
}
