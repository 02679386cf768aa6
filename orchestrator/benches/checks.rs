//! The orchestrator's per-update safety check, side by side in one run: the
//! pairwise separation of every executed segment measured for every pair within
//! the communication range (`every pair in reach`, what the check did before
//! pruning) against the pruned check of `metrics::closest_approaches` (the same
//! answers: least distance and every pair within `d_safe + 0.1`, proved by
//! `pruned_pairs_give_what_every_pair_gives`).
//!
//! The fleet: N agents on a square of density one agent per 4 m^2 (a crowded
//! floor: most agents stopped close to others, as on a busy machine), each at
//! least 1.2 m from the others, half of them driving a 5 s trajectory at up to
//! 1.5 m/s, half at rest; the update's segment is its first 0.5 s.
//!
//! Run: `cargo bench -p orchestrator --bench checks` (`CHECKS_AGENTS=25,100,256`).

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use orchestrator::metrics::{closest_approaches, Segment};
use shared_types::{Trajectory, Vec2};

const V_MAX: f64 = 1.5;
const D_SAFE: f64 = 1.0;
const R_COM: f64 = 5.0;
const NEAR: f64 = D_SAFE + 0.1;

fn fleet(n: usize, seed: u64) -> Vec<Segment> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let side = (4.0 * n as f64).sqrt();
    let mut at: Vec<Vec2> = Vec::with_capacity(n);
    while at.len() < n {
        let p = Vec2::new(rng.random_range(0.0..side), rng.random_range(0.0..side));
        if at.iter().all(|q| q.dist(p) >= 1.2) {
            at.push(p);
        }
    }
    at.iter()
        .enumerate()
        .map(|(k, &p)| {
            let trajectory = if k % 2 == 0 {
                Trajectory::hold(p, 0.0)
            } else {
                let heading: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let d = Vec2::new(heading.cos(), heading.sin()) * (V_MAX * 5.0 / 3.0);
                let pts: Vec<Vec2> = (0..8).map(|i| p + d * (i.min(6) as f64 / 6.0)).collect();
                Trajectory::from_points(0.0, 5.0, &pts).unwrap_or_default()
            };
            Segment {
                agent: k as u16,
                trajectory,
                from_s: 0.0,
                to_s: 0.5,
            }
        })
        .collect()
}

/// Median wall time of `f` over `reps` calls, ms, and what its last call found.
fn time(reps: usize, mut f: impl FnMut() -> (usize, f64)) -> (f64, usize, f64) {
    let mut ms = Vec::with_capacity(reps);
    let mut last = (0, 0.0);
    for _ in 0..reps {
        let t = Instant::now();
        last = f();
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    (ms[reps / 2], last.0, last.1)
}

fn main() {
    let sizes: Vec<usize> = std::env::var("CHECKS_AGENTS")
        .unwrap_or_else(|_| "25,100,256".into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    println!("| agents | every pair in reach: ms (pairs measured) | pruned: ms (pairs measured) | ratio | least distance (both) |");
    println!("|---|---|---|---|---|");
    for n in sizes {
        let segs = fleet(n, 7);
        let run = |near: f64| {
            let mut measured = 0;
            let mut least = f64::INFINITY;
            closest_approaches(&segs, V_MAX, near, f64::INFINITY, |e| {
                measured += 1;
                least = least.min(e.distance_m);
            });
            (measured, least)
        };
        let reps = (2000 / n).max(5);
        let (every_ms, every_pairs, every_least) = time(reps, || run(R_COM));
        let (pruned_ms, pruned_pairs, pruned_least) = time(reps, || run(NEAR));
        assert_eq!(
            every_least, pruned_least,
            "pruning changed the least distance"
        );
        println!(
            "| {n} | {every_ms:.3} ({every_pairs}) | {pruned_ms:.3} ({pruned_pairs}) | {:.1}x | {pruned_least:.3} m |",
            every_ms / pruned_ms
        );
    }
}
