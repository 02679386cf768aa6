//! Measures of a run: separation between navigating agents (checked densely over
//! every executed segment, not only at update instants), percentiles, the
//! trajectory digest.

use shared_types::distance::{box_gap, min_distance};
use shared_types::Trajectory;

/// Sampling step of the collision check, s. With relative speed at most
/// `2 v_max`, the sampled minimum overestimates the true one by at most
/// `v_max * dt` before refinement; every local minimum is then refined.
pub const COLLISION_DT_S: f64 = 0.01;

/// One executed segment: an agent on the floor over `[from_s, to_s]`.
#[derive(Debug, Clone, Copy)]
pub struct Segment {
    pub agent: u16,
    pub trajectory: Trajectory,
    pub from_s: f64,
    pub to_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Encounter {
    pub a: u16,
    pub b: u16,
    pub t_s: f64,
    pub distance_m: f64,
}

/// The closest approach of every pair of segments that could matter, calling
/// `f` for each: every pair measured unless it provably stays farther apart
/// than both `near_m` and the least distance measured so far (starting from
/// `least_m`). A pair skipped can therefore change neither the least distance
/// nor the list of pairs within `near_m`: the answers are those of measuring
/// every pair, at a fraction of the cost (docs/performance.md).
///
/// The proof that a pair stays apart is a lower bound of its distance over
/// the overlap of the two segments: the larger of the gap between their
/// control-point boxes (the convex-hull property) and the start distance less
/// what `v_max` lets them close.
pub fn closest_approaches(
    segs: &[Segment],
    v_max: f64,
    near_m: f64,
    mut least_m: f64,
    mut f: impl FnMut(Encounter),
) {
    let boxes: Vec<_> = segs
        .iter()
        .map(|s| s.trajectory.bounds(s.from_s, s.to_s))
        .collect();
    for i in 0..segs.len() {
        for j in i + 1..segs.len() {
            let (a, b) = (&segs[i], &segs[j]);
            let from = a.from_s.max(b.from_s);
            let to = a.to_s.min(b.to_s);
            if to < from {
                continue;
            }
            let reach = near_m.max(least_m);
            if box_gap(boxes[i], boxes[j]) > reach {
                continue;
            }
            let d0 = a
                .trajectory
                .position(from)
                .dist(b.trajectory.position(from));
            if d0 - 2.0 * v_max * (to - from) > reach {
                continue;
            }
            let (t, d) = min_distance(&a.trajectory, &b.trajectory, from, to, COLLISION_DT_S);
            least_m = least_m.min(d);
            f(Encounter {
                a: a.agent.min(b.agent),
                b: a.agent.max(b.agent),
                t_s: t,
                distance_m: d,
            });
        }
    }
}

/// `{p50, p99, max}` of a sample by exact order statistics (nearest rank: the
/// p-th percentile is the smallest value with at least p % of the sample at or
/// below it), in the unit of the input divided by `scale`, and the sample size
/// `n` they stand on (with fewer than 100 samples, p99 is the max).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
    pub n: u64,
}

pub fn percentiles(values_us: &[u64], scale: f64) -> Percentiles {
    let mut v = values_us.to_vec();
    v.sort_unstable();
    let rank = |p: u64| {
        // ceil(p / 100 * n), 1-based, as integers: exact for every n.
        let r = (p * v.len() as u64).div_ceil(100).max(1);
        v[(r - 1) as usize] as f64 / scale
    };
    match v.last() {
        None => Percentiles::default(),
        Some(&max) => Percentiles {
            p50: rank(50),
            p99: rank(99),
            max: max as f64 / scale,
            n: v.len() as u64,
        },
    }
}

/// Values counted by value: the exact percentiles of [`percentiles`] in memory
/// bounded by the number of distinct values, not of values (a run's message
/// latencies over a whole shift).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counts {
    by_value: std::collections::BTreeMap<u64, u64>,
    n: u64,
}

impl Counts {
    pub fn extend(&mut self, values: &[u64]) {
        for &v in values {
            *self.by_value.entry(v).or_insert(0) += 1;
        }
        self.n += values.len() as u64;
    }

    pub fn len(&self) -> u64 {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Nearest-rank p50, p99 and max, as [`percentiles`] gives them.
    pub fn percentiles(&self, scale: f64) -> Percentiles {
        let Some((&max, _)) = self.by_value.last_key_value() else {
            return Percentiles::default();
        };
        let rank = |p: u64| {
            let r = (p * self.n).div_ceil(100).max(1);
            let mut seen = 0;
            for (&v, &c) in &self.by_value {
                seen += c;
                if seen >= r {
                    return v as f64 / scale;
                }
            }
            max as f64 / scale
        };
        Percentiles {
            p50: rank(50),
            p99: rank(99),
            max: max as f64 / scale,
            n: self.n,
        }
    }
}

/// FNV-1a, 64 bit: a stable hash for comparing runs for identity.
#[derive(Debug, Clone, Copy)]
pub struct Digest(u64);

impl Default for Digest {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Digest {
    pub fn bytes(&mut self, b: &[u8]) {
        for &x in b {
            self.0 ^= x as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }

    pub fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }

    pub fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }

    pub fn trajectory(&mut self, t: &Trajectory) {
        self.f64(t.t0_s);
        self.f64(t.duration_s);
        self.u64(t.n_points as u64);
        for p in t.control_points() {
            self.f64(p.x);
            self.f64(p.y);
        }
    }

    pub fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::Strategy;
    use shared_types::Vec2;

    #[test]
    fn percentiles_are_nearest_ranks() {
        let v: Vec<u64> = (1..=1000).rev().collect();
        let p = percentiles(&v, 1000.0);
        assert_eq!((p.p50, p.p99, p.max, p.n), (0.5, 0.99, 1.0, 1000));
        // 17 samples: p50 is the 9th, p99 the 17th (the max).
        let v: Vec<u64> = (1..=17).map(|k| k * 10).collect();
        let p = percentiles(&v, 1.0);
        assert_eq!((p.p50, p.p99, p.max, p.n), (90.0, 170.0, 170.0, 17));
        assert_eq!(percentiles(&[384_610], 1000.0).max, 384.61);
        assert_eq!(percentiles(&[], 1.0), Percentiles::default());
    }

    #[test]
    fn crossing_agents_are_seen_between_update_instants() {
        // Two agents cross at t = 0.25 s, between samples at 0 and 0.5 s.
        let a = Trajectory::from_points(
            0.0,
            1.0,
            &[
                Vec2::new(-1.0, 0.0),
                Vec2::new(-0.5, 0.0),
                Vec2::new(0.0, 0.0),
                Vec2::new(0.5, 0.0),
                Vec2::new(1.0, 0.0),
            ],
        )
        .unwrap();
        let b = Trajectory::from_points(
            0.0,
            1.0,
            &[
                Vec2::new(0.0, -1.0),
                Vec2::new(0.0, -0.5),
                Vec2::new(0.0, 0.0),
                Vec2::new(0.0, 0.5),
                Vec2::new(0.0, 1.0),
            ],
        )
        .unwrap();
        let segs = [
            Segment {
                agent: 0,
                trajectory: a,
                from_s: 0.0,
                to_s: 1.0,
            },
            Segment {
                agent: 1,
                trajectory: b,
                from_s: 0.0,
                to_s: 1.0,
            },
        ];
        let mut seen = Vec::new();
        closest_approaches(&segs, 1.5, 1.0, f64::INFINITY, |e| seen.push(e));
        assert_eq!(seen.len(), 1);
        assert!(seen[0].distance_m < 1e-3, "{:?}", seen[0]);
    }

    fn segment_strategy() -> impl Strategy<Value = Segment> {
        (
            proptest::collection::vec((0.0f64..12.0, 0.0f64..12.0), 4..10),
            0.5f64..8.0,
            0.0f64..2.0,
            0.0f64..1.0,
        )
            .prop_map(|(pts, dur, from, len)| {
                let pts: Vec<Vec2> = pts.into_iter().map(|(x, y)| Vec2::new(x, y)).collect();
                Segment {
                    agent: 0,
                    trajectory: Trajectory::from_points(0.0, dur, &pts).unwrap_or_default(),
                    from_s: from,
                    to_s: from + len,
                }
            })
    }

    proptest::proptest! {
        /// Counting by value gives the percentiles of every value, in any
        /// number of batches.
        #[test]
        fn counts_give_the_exact_percentiles(
            v in proptest::collection::vec(0u64..400, 0..300),
            cut in 0usize..300,
        ) {
            let mut c = Counts::default();
            let cut = cut.min(v.len());
            c.extend(&v[..cut]);
            c.extend(&v[cut..]);
            proptest::prop_assert_eq!(c.percentiles(1e3), percentiles(&v, 1e3));
            proptest::prop_assert_eq!(c.len(), v.len() as u64);
        }

        /// Pruning changes nothing: the least distance and every pair within
        /// `near_m` are those of measuring every pair (brute force).
        #[test]
        fn pruned_pairs_give_what_every_pair_gives(
            mut segs in proptest::collection::vec(segment_strategy(), 2..24),
            near_m in 0.2f64..2.0,
        ) {
            for (k, s) in segs.iter_mut().enumerate() {
                s.agent = k as u16;
            }
            let mut every = Vec::new();
            for i in 0..segs.len() {
                for j in i + 1..segs.len() {
                    let (a, b) = (&segs[i], &segs[j]);
                    let (from, to) = (a.from_s.max(b.from_s), a.to_s.min(b.to_s));
                    if to >= from {
                        let (_, d) = min_distance(&a.trajectory, &b.trajectory, from, to, COLLISION_DT_S);
                        every.push((a.agent, b.agent, d));
                    }
                }
            }
            // Speeds are not bounded here: the start-distance bound must not prune.
            let mut seen = Vec::new();
            closest_approaches(&segs, 1e9, near_m, f64::INFINITY, |e| seen.push(e));
            let least = |v: &mut dyn Iterator<Item = f64>| v.fold(f64::INFINITY, f64::min);
            proptest::prop_assert_eq!(
                least(&mut every.iter().map(|e| e.2)),
                least(&mut seen.iter().map(|e| e.distance_m))
            );
            let near: Vec<_> = every.iter().filter(|e| e.2 < near_m).map(|e| (e.0, e.1)).collect();
            let seen_near: Vec<_> = seen.iter().filter(|e| e.distance_m < near_m).map(|e| (e.a, e.b)).collect();
            proptest::prop_assert_eq!(near, seen_near);
        }
    }

    #[test]
    fn digest_tells_trajectories_apart() {
        let t = Trajectory::hold(Vec2::new(1.0, 2.0), 0.0);
        let mut a = Digest::default();
        a.trajectory(&t);
        let mut b = Digest::default();
        b.trajectory(&t.shifted(1e-12));
        assert_ne!(a.hex(), b.hex());
    }
}

/// The least value of a margin function of time over `[from, to]`: dense
/// samples every [`COLLISION_DT_S`], then the smallest refined by golden-section
/// search on the neighbouring steps.
fn least(from: f64, to: f64, f: impl Fn(f64) -> f64) -> (f64, f64) {
    if to <= from {
        return (from, f(from));
    }
    let steps = ((to - from) / COLLISION_DT_S).ceil().max(1.0) as usize;
    let h = (to - from) / steps as f64;
    let (mut kb, mut vb) = (0, f64::INFINITY);
    for k in 0..=steps {
        let v = f(from + h * k as f64);
        if v < vb {
            (kb, vb) = (k, v);
        }
    }
    let mut a = from + h * kb.saturating_sub(1) as f64;
    let mut b = (from + h * (kb + 1) as f64).min(to);
    let g = 0.618_033_988_749_895;
    for _ in 0..40 {
        let (x1, x2) = (b - g * (b - a), a + g * (b - a));
        if f(x1) < f(x2) {
            b = x2;
        } else {
            a = x1;
        }
    }
    let t = 0.5 * (a + b);
    let v = f(t);
    if v < vb {
        (t, v)
    } else {
        (from + h * kb as f64, vb)
    }
}

/// How close one agent came to something fixed: an obstacle's edge or the
/// floor's boundary (negative: inside the obstacle, off the floor).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Margin {
    pub agent: u16,
    /// The obstacle (0-based, in config order), or `None` for the floor.
    pub obstacle: Option<u16>,
    pub t_s: f64,
    pub margin_m: f64,
}

/// The least distance of a segment to the edge of each obstacle, calling `f`
/// for each obstacle it comes within `reach_m` of.
pub fn obstacle_margins(
    seg: &Segment,
    obstacles: &[shared_types::Obstacle],
    reach_m: f64,
    mut f: impl FnMut(Margin),
) {
    let tr = &seg.trajectory;
    for (k, o) in obstacles.iter().enumerate() {
        let edge = |t: f64| tr.position(t).dist(o.center) - o.radius_m;
        let span = tr.speed_bound() * (seg.to_s - seg.from_s);
        if edge(seg.from_s) - span > reach_m {
            continue;
        }
        let (t, m) = least(seg.from_s, seg.to_s, edge);
        f(Margin {
            agent: seg.agent,
            obstacle: Some(k as u16),
            t_s: t,
            margin_m: m,
        });
    }
}

/// The least distance of a segment to the floor's boundary (negative: outside).
pub fn floor_margin(seg: &Segment, min: shared_types::Vec2, max: shared_types::Vec2) -> Margin {
    let tr = &seg.trajectory;
    let inside = |t: f64| {
        let q = tr.position(t);
        (q.x - min.x)
            .min(max.x - q.x)
            .min(q.y - min.y)
            .min(max.y - q.y)
    };
    let (t, m) = least(seg.from_s, seg.to_s, inside);
    Margin {
        agent: seg.agent,
        obstacle: None,
        t_s: t,
        margin_m: m,
    }
}
