//! Shortest paths around the static obstacles \[extension\] (docs/liveness.md,
//! "Paths around obstacles"): a local solver started on the straight line to a
//! goal behind a wall searches only near that line, and PANOC, a local method,
//! then finds no way through a corridor. OPT1 gets one more start along the
//! shortest path to its goal, and the obstacles near that path. The
//! supervisor's liveness rule measures an agent's progress along the same
//! kind of grid (with less clearance: `supervisor::liveness`).
//!
//! The free space is a grid over the floor: a cell is free when its centre is
//! [`Roadmap::clearance`] clear of every obstacle disc and `d_safe / 2` inside
//! the floor. A goal's distance field (Dijkstra, 8 neighbours) is computed once
//! and kept; a path descends the field from the agent's cell and is then
//! shortened by exact line-of-sight tests against the discs, so that where the
//! straight segment is clear the path is that segment and nothing changes.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use crate::line::segment_point_distance;
use crate::{Obstacle, PlanningParams, Vec2};

/// Cells of a grid at most (the cell grows on a large floor).
const MAX_CELLS: usize = 1 << 20;
/// Cell size on a floor small enough, m (at most a quarter of the
/// clearance: a passage barely wider than an agent still has cells).
const CELL_M: f64 = 0.25;
/// Clearance beyond `d_safe / 2 + xi` that a path keeps from a disc, m: the
/// spline through the path's corners cuts them.
const EXTRA_CLEAR_M: f64 = 0.05;
/// Goals whose fields are kept (an agent's candidates, its yield goals).
const KEEP_FIELDS: usize = 16;

/// The free-space grid of one layout and the distance fields computed on it.
#[derive(Debug, Clone, Default)]
pub struct Roadmap {
    obstacles: Vec<Obstacle>,
    clear: f64,
    min: Vec2,
    cell: f64,
    nx: usize,
    ny: usize,
    free: Vec<bool>,
    /// (goal, distance to it per cell; `f32::INFINITY` where unreachable).
    fields: Vec<(Vec2, Vec<f32>)>,
    /// How many fields are kept.
    keep: usize,
}

impl Roadmap {
    /// The grid over `p`'s floor around `obstacles`, its paths keeping the
    /// planners' clearance ([`Self::clearance`]).
    pub fn new(obstacles: &[Obstacle], p: &PlanningParams) -> Self {
        let clear = Self::clearance(p);
        Self::keeping_clear(obstacles, p, clear, CELL_M.min(clear / 4.0))
    }

    /// The grid with cells of `cell_m` (or coarser, on a floor too large),
    /// its paths keeping `clear` from every disc.
    pub fn keeping_clear(
        obstacles: &[Obstacle],
        p: &PlanningParams,
        clear: f64,
        cell_m: f64,
    ) -> Self {
        let edge = p.d_safe_m / 2.0;
        let min = Vec2::new(p.floor_min.x + edge, p.floor_min.y + edge);
        let size = Vec2::new(
            (p.floor_max.x - p.floor_min.x - 2.0 * edge).max(0.0),
            (p.floor_max.y - p.floor_min.y - 2.0 * edge).max(0.0),
        );
        let mut cell = cell_m;
        while ((size.x / cell) as usize + 1) * ((size.y / cell) as usize + 1) > MAX_CELLS {
            cell *= 1.5;
        }
        let nx = (size.x / cell) as usize + 1;
        let ny = (size.y / cell) as usize + 1;
        let mut free = vec![true; nx * ny];
        for o in obstacles {
            let reach = o.radius_m + clear;
            let (i0, j0) = (
                ((o.center.x - reach - min.x) / cell).floor().max(0.0) as usize,
                ((o.center.y - reach - min.y) / cell).floor().max(0.0) as usize,
            );
            let (i1, j1) = (
                (((o.center.x + reach - min.x) / cell).ceil().max(0.0) as usize).min(nx - 1),
                (((o.center.y + reach - min.y) / cell).ceil().max(0.0) as usize).min(ny - 1),
            );
            for j in j0..=j1 {
                for i in i0..=i1 {
                    let c = Vec2::new(min.x + i as f64 * cell, min.y + j as f64 * cell);
                    if c.dist(o.center) < reach {
                        free[j * nx + i] = false;
                    }
                }
            }
        }
        Self {
            obstacles: obstacles.to_vec(),
            clear,
            min,
            cell,
            nx,
            ny,
            free,
            fields: Vec::new(),
            keep: KEEP_FIELDS,
        }
    }

    /// Keeps `n` distance fields instead of 16 (the oldest goes
    /// first): the supervisor keeps one per resource.
    pub fn keeping(mut self, n: usize) -> Self {
        self.keep = n.max(1);
        self
    }

    /// The length of the way from `from` to `goal` around the obstacles, m:
    /// the straight distance where that segment is clear, else the distance
    /// field's value at `from`'s cell plus the step to it (the grid's path,
    /// a few per cent longer than the shortest); `None` when `goal` cannot be
    /// reached from there.
    pub fn distance(&mut self, from: Vec2, goal: Vec2) -> Option<f64> {
        if self.segment_clear(from, goal) {
            return Some(from.dist(goal));
        }
        let f = self.field(goal)?;
        let dist = &self.fields[f].1;
        let k = self.cell_of(from, |k| dist[k].is_finite())?;
        Some(f64::from(dist[k]) + self.centre(k).dist(from))
    }

    /// How far a path keeps its points from a disc's edge: the planners'
    /// obstacle clearance (`d_safe / 2 + xi`) and a little more.
    pub fn clearance(p: &PlanningParams) -> f64 {
        p.d_safe_m / 2.0 + p.xi_m + EXTRA_CLEAR_M
    }

    /// Whether the segment `a`-`b` keeps [`Self::clearance`] from every disc.
    pub fn segment_clear(&self, a: Vec2, b: Vec2) -> bool {
        segment_clear(&self.obstacles, self.clear, a, b)
    }

    fn centre(&self, k: usize) -> Vec2 {
        Vec2::new(
            self.min.x + (k % self.nx) as f64 * self.cell,
            self.min.y + (k / self.nx) as f64 * self.cell,
        )
    }

    /// The free cell nearest to `q` within a few cells, if any (`q` itself
    /// may stand within the clearance of a disc, or off the grid's edge).
    fn cell_of(&self, q: Vec2, usable: impl Fn(usize) -> bool) -> Option<usize> {
        let ci = ((q.x - self.min.x) / self.cell).round() as i64;
        let cj = ((q.y - self.min.y) / self.cell).round() as i64;
        let reach = (2.0 * self.clear / self.cell).ceil() as i64 + 1;
        let mut best: Option<(f64, usize)> = None;
        for j in (cj - reach).max(0)..=(cj + reach).min(self.ny as i64 - 1) {
            for i in (ci - reach).max(0)..=(ci + reach).min(self.nx as i64 - 1) {
                let k = j as usize * self.nx + i as usize;
                if !self.free[k] || !usable(k) {
                    continue;
                }
                let d = self.centre(k).dist(q);
                if best.is_none_or(|(b, _)| d < b) {
                    best = Some((d, k));
                }
            }
        }
        best.map(|(_, k)| k)
    }

    fn neighbours(&self, k: usize) -> impl Iterator<Item = (usize, f32)> + '_ {
        let (i, j) = ((k % self.nx) as i64, (k / self.nx) as i64);
        let diag = (self.cell * std::f64::consts::SQRT_2) as f32;
        let side = self.cell as f32;
        [
            (-1, 0),
            (1, 0),
            (0, -1),
            (0, 1),
            (-1, -1),
            (1, -1),
            (-1, 1),
            (1, 1),
        ]
        .into_iter()
        .filter_map(move |(di, dj)| {
            let (a, b) = (i + di, j + dj);
            if a < 0 || b < 0 || a >= self.nx as i64 || b >= self.ny as i64 {
                return None;
            }
            let n = b as usize * self.nx + a as usize;
            // A diagonal step needs both cells beside it free.
            let corner = di != 0 && dj != 0;
            let beside = |x: i64, y: i64| self.free[y as usize * self.nx + x as usize];
            if !self.free[n] || (corner && !(beside(a, j) && beside(i, b))) {
                return None;
            }
            Some((n, if corner { diag } else { side }))
        })
    }

    /// The distance field of `goal` (computed on first use, then kept).
    fn field(&mut self, goal: Vec2) -> Option<usize> {
        if let Some(f) = self.fields.iter().position(|(g, _)| *g == goal) {
            return Some(f);
        }
        let start = self.cell_of(goal, |_| true)?;
        let mut dist = vec![f32::INFINITY; self.free.len()];
        let mut heap = BinaryHeap::new();
        dist[start] = self.centre(start).dist(goal) as f32;
        heap.push(Reverse((Key(dist[start]), start)));
        while let Some(Reverse((Key(d), k))) = heap.pop() {
            if d > dist[k] {
                continue;
            }
            for (n, step) in self.neighbours(k) {
                let nd = d + step;
                if nd < dist[n] {
                    dist[n] = nd;
                    heap.push(Reverse((Key(nd), n)));
                }
            }
        }
        if self.fields.len() >= self.keep.max(1) {
            self.fields.remove(0);
        }
        self.fields.push((goal, dist));
        Some(self.fields.len() - 1)
    }

    /// The shortest path from `from` to `goal` as a polyline into `out` (both
    /// ends included): the straight segment when it is clear, else the grid's
    /// path shortened by line of sight. Empty when `goal` cannot be reached.
    pub fn path(&mut self, from: Vec2, goal: Vec2, out: &mut Vec<Vec2>) {
        out.clear();
        if self.segment_clear(from, goal) {
            out.extend([from, goal]);
            return;
        }
        let Some(f) = self.field(goal) else {
            return;
        };
        let dist = &self.fields[f].1;
        let Some(mut k) = self.cell_of(from, |k| dist[k].is_finite()) else {
            return;
        };
        let mut cells = vec![self.centre(k)];
        loop {
            let next = self
                .neighbours(k)
                .map(|(n, step)| (dist[n] + step, n))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            match next {
                Some((_, n)) if dist[n] < dist[k] => {
                    k = n;
                    cells.push(self.centre(k));
                }
                _ => break,
            }
        }
        // Line of sight: from each corner, on to the last point still in view.
        out.push(from);
        let mut at = from;
        let mut j = 0;
        while j < cells.len() {
            if self.segment_clear(at, goal) {
                break;
            }
            let mut last = j;
            while last + 1 < cells.len() && self.segment_clear(at, cells[last + 1]) {
                last += 1;
            }
            at = cells[last];
            out.push(at);
            j = last + 1;
        }
        out.push(goal);
    }
}

/// An `f32` distance ordered for the heap (never NaN: sums of cell steps).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Key(f32);

impl Eq for Key {}

impl PartialOrd for Key {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}

impl Ord for Key {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&o.0)
    }
}

/// Whether the segment `a`-`b` keeps `clear` from the edge of every disc
/// (no grid needed: a path is only searched when this fails).
pub fn segment_clear(obstacles: &[Obstacle], clear: f64, a: Vec2, b: Vec2) -> bool {
    obstacles
        .iter()
        .all(|o| segment_point_distance(a, b, o.center) >= o.radius_m + clear)
}

/// Cells of the proof's grid at most (its cell grows past that).
const PROOF_MAX_CELLS: usize = 1 << 22;
/// The proof's cell on a floor small enough, m: its over-approximation
/// opens gaps up to `h / sqrt 2` too narrow on each side.
const PROOF_CELL_M: f64 = 0.02;

/// Where a point moving in a region can get, proven (docs/liveness.md, "What
/// a run proves impossible"): the region `lo`-`hi` that the point may
/// occupy, minus the keep-out discs `(centre, radius)` it may not enter.
/// The grid over-approximates the free space: a square is blocked only
/// when every point of it is, that is when its centre is closer than
/// `radius - h / sqrt 2` to a disc; a continuous way passes through a chain
/// of 8-adjacent unblocked squares, so two points whose squares lie in
/// different components of the unblocked squares have no way between them.
#[derive(Debug, Clone)]
pub struct Reach {
    lo: Vec2,
    h: f64,
    nx: usize,
    ny: usize,
    /// Component of each square (`u32::MAX`: blocked).
    label: Vec<u32>,
}

impl Reach {
    pub fn new(lo: Vec2, hi: Vec2, discs: &[(Vec2, f64)]) -> Option<Self> {
        let (w, ht) = (hi.x - lo.x, hi.y - lo.y);
        if !(w > 0.0 && ht > 0.0) {
            return None;
        }
        let mut h = PROOF_CELL_M;
        while (w / h).ceil() * (ht / h).ceil() > PROOF_MAX_CELLS as f64 {
            h *= 1.25;
        }
        let (nx, ny) = ((w / h).ceil() as usize, (ht / h).ceil() as usize);
        let slack = h * std::f64::consts::FRAC_1_SQRT_2;
        const BLOCKED: u32 = u32::MAX;
        const OPEN: u32 = u32::MAX - 1;
        let mut label = vec![OPEN; nx * ny];
        for &(c, radius) in discs {
            let reach = radius - slack;
            if reach <= 0.0 {
                continue;
            }
            let span = |v: f64, o: f64, n: usize| {
                let a = (((v - reach - o) / h).floor().max(0.0) as usize).min(n - 1);
                let b = (((v + reach - o) / h).ceil().max(0.0) as usize).min(n - 1);
                a..=b
            };
            for j in span(c.y, lo.y, ny) {
                for i in span(c.x, lo.x, nx) {
                    let q = Vec2::new(lo.x + (i as f64 + 0.5) * h, lo.y + (j as f64 + 0.5) * h);
                    if q.dist(c) < reach {
                        label[j * nx + i] = BLOCKED;
                    }
                }
            }
        }
        let mut next = 0u32;
        let mut todo = Vec::new();
        for k0 in 0..label.len() {
            if label[k0] != OPEN {
                continue;
            }
            label[k0] = next;
            todo.push(k0);
            while let Some(k) = todo.pop() {
                let (i, j) = ((k % nx) as i64, (k / nx) as i64);
                for (di, dj) in [
                    (-1, -1),
                    (0, -1),
                    (1, -1),
                    (-1, 0),
                    (1, 0),
                    (-1, 1),
                    (0, 1),
                    (1, 1),
                ] {
                    let (a, b) = (i + di, j + dj);
                    if a < 0 || b < 0 || a >= nx as i64 || b >= ny as i64 {
                        continue;
                    }
                    let n = b as usize * nx + a as usize;
                    if label[n] == OPEN {
                        label[n] = next;
                        todo.push(n);
                    }
                }
            }
            next += 1;
        }
        Some(Self {
            lo,
            h,
            nx,
            ny,
            label,
        })
    }

    /// Whether it is proven that no way leads from `from` to `to`: their
    /// squares lie in different components, or `to`'s is blocked. `false`
    /// (nothing proven) when `from`'s own square is blocked or either point
    /// lies outside the region.
    pub fn apart(&self, from: Vec2, to: Vec2) -> bool {
        let square = |q: Vec2| {
            let (x, y) = ((q.x - self.lo.x) / self.h, (q.y - self.lo.y) / self.h);
            let inside = x >= 0.0 && y >= 0.0 && x <= self.nx as f64 && y <= self.ny as f64;
            inside.then(|| {
                let (i, j) = ((x as usize).min(self.nx - 1), (y as usize).min(self.ny - 1));
                self.label[j * self.nx + i]
            })
        };
        match (square(from), square(to)) {
            (Some(a), Some(b)) => a != u32::MAX && a != b,
            _ => false,
        }
    }
}

/// Length of a polyline.
pub fn length(path: &[Vec2]) -> f64 {
    path.windows(2).map(|w| w[0].dist(w[1])).sum()
}

/// The point at arc length `s` along a polyline (its end beyond its length).
pub fn at_length(path: &[Vec2], mut s: f64) -> Vec2 {
    for w in path.windows(2) {
        let l = w[0].dist(w[1]);
        if s <= l && l > 0.0 {
            return w[0].lerp(w[1], s / l);
        }
        s -= l;
    }
    path.last().copied().unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> PlanningParams {
        PlanningParams {
            floor_min: Vec2::new(0.0, 0.0),
            floor_max: Vec2::new(20.0, 10.0),
            d_safe_m: 1.0,
            xi_m: 0.25,
            ..PlanningParams::default()
        }
    }

    fn wall() -> Vec<Obstacle> {
        // A wall across x = 10 from y = 0 to 7: the way is over its top.
        (0..8)
            .map(|k| Obstacle {
                center: Vec2::new(10.0, k as f64),
                radius_m: 0.6,
            })
            .collect()
    }

    #[test]
    fn a_clear_segment_is_the_path() {
        let mut r = Roadmap::new(&wall(), &params());
        let mut out = Vec::new();
        let (a, b) = (Vec2::new(2.0, 9.0), Vec2::new(18.0, 9.0));
        r.path(a, b, &mut out);
        assert_eq!(out, vec![a, b]);
    }

    #[test]
    fn a_path_goes_around_the_wall_clear_of_it() {
        let p = params();
        let mut r = Roadmap::new(&wall(), &p);
        let mut out = Vec::new();
        let (a, b) = (Vec2::new(5.0, 2.0), Vec2::new(15.0, 2.0));
        r.path(a, b, &mut out);
        assert!(out.len() >= 3, "{out:?}");
        assert_eq!((out[0], *out.last().unwrap_or(&a)), (a, b));
        for w in out.windows(2) {
            assert!(r.segment_clear(w[0], w[1]), "{w:?} in {out:?}");
        }
        // Over the top of the wall (its end at y = 7.6), not through it, and
        // not much longer than the shortest way round.
        assert!(out.iter().any(|q| q.y > 7.6 + Roadmap::clearance(&p) - 0.3));
        let shortest = 2.0 * (5.0f64.powi(2) + 6.7f64.powi(2)).sqrt();
        assert!(length(&out) < shortest * 1.15, "{}", length(&out));
    }

    #[test]
    fn an_unreachable_goal_has_no_path() {
        // The goal inside a closed ring of discs.
        let ring: Vec<Obstacle> = (0..24)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 24.0;
                Obstacle {
                    center: Vec2::new(10.0 + 3.0 * a.cos(), 5.0 + 3.0 * a.sin()),
                    radius_m: 0.6,
                }
            })
            .collect();
        let mut r = Roadmap::new(&ring, &params());
        let mut out = Vec::new();
        r.path(Vec2::new(2.0, 5.0), Vec2::new(10.0, 5.0), &mut out);
        assert!(out.is_empty(), "{out:?}");
    }

    /// A wall across the floor with one gap: open, nothing is proven; a
    /// dead body in the gap closes it; a gap a hair wider than the body
    /// passes, one a little narrower does not.
    #[test]
    fn a_way_is_proven_closed_only_when_it_is() {
        // A body of radius r: the centre keeps r inside the floor, r + 0.5
        // from discs of 0.5 m every metre along x = 10, none at y = 5.
        let apart = |r: f64, dead: Option<Vec2>, a: Vec2, b: Vec2| {
            let mut discs: Vec<(Vec2, f64)> = (0..11)
                .filter(|&k| k != 5)
                .map(|k| (Vec2::new(10.0, k as f64), 0.5 + r))
                .collect();
            discs.extend(dead.map(|q| (q, 2.0 * r)));
            let reach = Reach::new(Vec2::new(r, r), Vec2::new(20.0 - r, 10.0 - r), &discs);
            reach.is_some_and(|m| m.apart(a, b))
        };
        let (a, b) = (Vec2::new(3.0, 5.0), Vec2::new(17.0, 5.0));
        assert!(!apart(0.5, None, a, b));
        assert!(apart(0.5, Some(Vec2::new(10.0, 5.0)), a, b));
        // The gap between the discs at y = 4 and 6 is 1 m.
        assert!(!apart(0.49, None, a, b));
        assert!(apart(0.53, None, a, b));
        // A goal inside a disc's keep-out cannot be reached; a start inside
        // one proves nothing.
        let near = Vec2::new(10.0, 4.2);
        assert!(apart(0.5, None, a, near));
        assert!(!apart(0.5, None, near, a));
    }

    #[test]
    fn arc_length_points_walk_the_polyline() {
        let path = [
            Vec2::new(0.0, 0.0),
            Vec2::new(3.0, 0.0),
            Vec2::new(3.0, 4.0),
        ];
        assert_eq!(length(&path), 7.0);
        assert_eq!(at_length(&path, 1.5), Vec2::new(1.5, 0.0));
        assert_eq!(at_length(&path, 5.0), Vec2::new(3.0, 2.0));
        assert_eq!(at_length(&path, 9.0), Vec2::new(3.0, 4.0));
    }
}
