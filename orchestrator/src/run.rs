//! Plays a scenario on an engine: releases agents (M.O.R.M.), publishes waiting
//! times, runs the updates, follows the agents to their resources, records
//! everything and measures it.

use std::sync::atomic::{AtomicBool, Ordering};

use shared_types::distance::min_distance;
use shared_types::{AgentId, ResourceId, StraightLine, Trajectory, Vec2};

/// How far ahead M.O.R.M. checks that no navigating agent's plan passes the start
/// of an agent it releases, s.
pub const RELEASE_LOOKAHEAD_S: f64 = 3.0;

use crate::config::Scenario;
use crate::engine::Dropped;
use crate::engine::{AgentReport, CycleInput, Engine};
use crate::metrics::{
    closest_approaches, floor_margin, obstacle_margins, Digest, Encounter, Margin, Segment,
};
use crate::morm::Morm;
use crate::specs::Fleet;

/// Pairs that come within `d_safe` plus this are near misses, m.
pub const NEAR_MISS_M: f64 = 0.1;

/// Keeps, per key, the item of least value: replaces a same-keyed one only when
/// lower, adds it otherwise.
fn keep_least<T: Copy>(
    list: &mut Vec<T>,
    x: T,
    same: impl Fn(&T, &T) -> bool,
    value: impl Fn(&T) -> f64,
) {
    match list.iter_mut().find(|y| same(y, &x)) {
        Some(y) if value(y) <= value(&x) => {}
        Some(y) => *y = x,
        None => list.push(x),
    }
}

/// One update as recorded.
#[derive(Debug, Clone)]
pub struct CycleRecord {
    pub cycle: u64,
    pub tau_s: f64,
    pub supervisor_us: u64,
    pub cycle_us: u64,
    pub agents: Vec<AgentReport>,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ResourceChange {
    pub cycle: u64,
    pub tau_s: f64,
    pub from: u8,
    pub to: u8,
}

/// How the run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    /// Every agent arrived (or failed).
    Done,
    /// The scenario's time limit came first.
    TimeLimit,
    /// Stopped by a signal.
    Interrupted,
    /// The supervisor died: every agent stopped where it was.
    SupervisorLost,
}

/// Everything observed in a run.
#[derive(Debug, Clone)]
pub struct RunRecord {
    pub fleet: Fleet,
    pub cycles: Vec<CycleRecord>,
    pub ending: Ending,
    pub release_s: Vec<Option<f64>>,
    /// Ideal completion time `ct_bar` (25), computed at release.
    pub ideal_completion_s: Vec<Option<f64>>,
    pub arrival_s: Vec<Option<f64>>,
    pub completion_s: Vec<Option<f64>>,
    pub final_resource: Vec<Option<ResourceId>>,
    pub first_resource: Vec<Option<ResourceId>>,
    pub resource_changes: Vec<Vec<ResourceChange>>,
    /// Closest approach per colliding pair (distance below `d_safe`).
    pub collisions: Vec<Encounter>,
    pub min_separation: Option<Encounter>,
    /// Closest approach per pair that came within `d_safe + NEAR_MISS_M`.
    pub near_misses: Vec<Encounter>,
    /// The least distance of any navigating agent to an obstacle's edge.
    pub min_obstacle_margin: Option<Margin>,
    /// Per (agent, obstacle) pair closer than the promised `d_safe / 2`: the least.
    pub obstacle_violations: Vec<Margin>,
    /// The least distance of any navigating agent to the floor's boundary.
    pub min_floor_margin: Option<Margin>,
    /// Per agent that left the floor: the least (negative) margin.
    pub floor_violations: Vec<Margin>,
    /// What did not fit in directives, over the run.
    pub dropped: Dropped,
    pub failed: Vec<(AgentId, u64)>,
    pub latencies_us: Vec<u64>,
    pub invalid_messages: u64,
    pub digest: Digest,
}

/// Observes progress (a progress bar, or nothing).
pub trait Progress {
    fn update(&mut self, _cycle: u64, _tau_s: f64, _done: usize, _total: usize) {}
}

pub struct Silent;
impl Progress for Silent {}

pub fn play(
    sc: &Scenario,
    fleet: &Fleet,
    engine: &mut dyn Engine,
    stop: &AtomicBool,
    progress: &mut dyn Progress,
) -> anyhow::Result<RunRecord> {
    let n = fleet.specs.len();
    let p = sc.params;
    let mut morm = Morm::new(sc.queue, &fleet.initial_wait_s);
    let mut rec = RunRecord {
        fleet: fleet.clone(),
        cycles: Vec::new(),
        ending: Ending::Done,
        release_s: vec![None; n],
        ideal_completion_s: vec![None; n],
        arrival_s: vec![None; n],
        completion_s: vec![None; n],
        final_resource: vec![None; n],
        first_resource: vec![None; n],
        resource_changes: vec![Vec::new(); n],
        collisions: Vec::new(),
        min_separation: None,
        near_misses: Vec::new(),
        min_obstacle_margin: None,
        obstacle_violations: Vec::new(),
        min_floor_margin: None,
        floor_violations: Vec::new(),
        dropped: Dropped::default(),
        failed: Vec::new(),
        latencies_us: Vec::new(),
        invalid_messages: 0,
        digest: Digest::default(),
    };
    // Where each navigating agent is at the current update, and the trajectory it
    // follows from there.
    let mut on_floor: Vec<Option<Vec2>> = vec![None; n];
    let mut following: Vec<Option<Trajectory>> = vec![None; n];
    let mut finished = vec![false; n];
    // Faults (issue 5, docs/reliability.md): an agent whose process died while on
    // the floor stays there, stopped at its last known position, for the rest of
    // the run: a stationary body in the collision check and the release check.
    let mut dead_at: Vec<Option<Vec2>> = vec![None; n];
    let mut waits = Vec::new();
    let mut release = Vec::new();
    let mut cycle: u64 = 0;
    loop {
        let tau = cycle as f64 * p.t_c_s;
        let done = finished.iter().filter(|&&f| f).count();
        progress.update(cycle, tau, done, n);
        if done == n {
            rec.ending = Ending::Done;
            break;
        }
        if tau > sc.time_limit_s {
            rec.ending = Ending::TimeLimit;
            break;
        }
        if stop.load(Ordering::Relaxed) {
            rec.ending = Ending::Interrupted;
            break;
        }
        morm.waits(tau, &mut waits);
        // Release: at the first update at or after T_init when the start is clear
        // now and of every navigating agent's plan for the next few seconds.
        release.clear();
        for (i, s) in fleet.specs.iter().enumerate() {
            if rec.release_s[i].is_none() && !finished[i] && s.t_init_s <= tau + 1e-9 {
                let still = StraightLine::fastest(s.start, s.start, tau, p.v_max_mps);
                let clear = on_floor
                    .iter()
                    .zip(&following)
                    .all(|(q, tr)| match (q, tr) {
                        (Some(q), _) if q.dist(s.start) < p.d_safe_m + p.xi_m => false,
                        (Some(_), Some(tr)) => {
                            min_distance(tr, &still, tau, tau + RELEASE_LOOKAHEAD_S, 0.05).1
                                >= p.d_safe_m + p.xi_m + p.v_max_mps * 0.05
                        }
                        _ => true,
                    });
                if clear {
                    release.push(AgentId(i as u16));
                    rec.release_s[i] = Some(tau);
                    on_floor[i] = Some(s.start);
                    // Ideal completion (25): a straight drive at v_max from T_init
                    // into the queue as it stands at release.
                    let ideal = s
                        .candidates
                        .iter()
                        .enumerate()
                        .map(|(k, &b)| {
                            let t_a = s.t_init_s
                                + s.start.dist(sc.resources[b.index()].input) / p.v_max_mps;
                            morm.completion_if_arriving(b.index(), t_a, s.opt_s[k])
                        })
                        .fold(f64::INFINITY, f64::min);
                    rec.ideal_completion_s[i] = Some(ideal);
                }
            }
        }
        let out = engine.cycle(&CycleInput {
            cycle,
            tau_s: tau,
            waits_s: &waits,
            release: &release,
        })?;
        let supervisor_lost = out.supervisor_lost;
        rec.latencies_us.extend_from_slice(&out.latencies_us);
        rec.invalid_messages += out.invalid_messages;
        rec.dropped.add(out.dropped);
        for &f in &out.failed {
            if !finished[f.index()] {
                finished[f.index()] = true;
                dead_at[f.index()] = on_floor[f.index()];
                rec.failed.push((f, cycle));
            }
        }
        let t_next = tau + p.t_c_s;
        let mut reports = out.agents;
        reports.sort_by_key(|r| r.agent);
        let mut segments = Vec::with_capacity(reports.len());
        for r in &reports {
            let i = r.agent.index();
            if i >= n || finished[i] {
                continue;
            }
            rec.digest.u64(cycle);
            rec.digest.u64(i as u64);
            rec.digest.trajectory(&r.trajectory);
            if rec.first_resource[i].is_none() {
                rec.first_resource[i] = Some(r.resource_before);
            }
            if r.resource != r.resource_before {
                rec.resource_changes[i].push(ResourceChange {
                    cycle,
                    tau_s: tau,
                    from: r.resource_before.0,
                    to: r.resource.0,
                });
            }
            rec.final_resource[i] = Some(r.resource);
            let end = r.arrival_s.unwrap_or(t_next).min(t_next);
            segments.push(Segment {
                agent: i as u16,
                trajectory: r.trajectory,
                from_s: tau,
                to_s: end,
            });
            if let Some(ta) = r.arrival_s {
                let k = fleet.specs[i]
                    .candidates
                    .iter()
                    .position(|&c| c == r.resource)
                    .unwrap_or(0);
                rec.arrival_s[i] = Some(ta);
                rec.completion_s[i] =
                    Some(morm.arrive(r.resource.index(), ta, fleet.specs[i].opt_s[k]));
                finished[i] = true;
                on_floor[i] = None;
                following[i] = None;
            } else {
                on_floor[i] = Some(r.state_after.position);
                following[i] = Some(r.trajectory);
            }
        }
        let same_place = |a: &Margin, b: &Margin| a.agent == b.agent && a.obstacle == b.obstacle;
        let margin = |m: &Margin| m.margin_m;
        let promised = p.d_safe_m / 2.0;
        for seg in &segments {
            obstacle_margins(seg, &sc.obstacles, p.d_safe_m, |m| {
                if rec
                    .min_obstacle_margin
                    .is_none_or(|x| m.margin_m < x.margin_m)
                {
                    rec.min_obstacle_margin = Some(m);
                }
                if m.margin_m < promised {
                    keep_least(&mut rec.obstacle_violations, m, same_place, margin);
                }
            });
            let m = floor_margin(seg, p.floor_min, p.floor_max);
            if rec.min_floor_margin.is_none_or(|x| m.margin_m < x.margin_m) {
                rec.min_floor_margin = Some(m);
            }
            if m.margin_m < 0.0 {
                keep_least(&mut rec.floor_violations, m, same_place, margin);
            }
        }
        for (i, q) in dead_at.iter().enumerate() {
            if let Some(q) = *q {
                segments.push(Segment {
                    agent: i as u16,
                    trajectory: Trajectory::hold(q, tau),
                    from_s: tau,
                    to_s: t_next,
                });
            }
        }
        closest_approaches(
            &segments,
            p.v_max_mps,
            p.r_com_m.max(2.0 * p.d_safe_m),
            |e| {
                if rec
                    .min_separation
                    .is_none_or(|m| e.distance_m < m.distance_m)
                {
                    rec.min_separation = Some(e);
                }
                for (limit, list) in [
                    (p.d_safe_m, &mut rec.collisions),
                    (p.d_safe_m + NEAR_MISS_M, &mut rec.near_misses),
                ] {
                    if e.distance_m < limit {
                        keep_least(list, e, |x, y| x.a == y.a && x.b == y.b, |x| x.distance_m);
                    }
                }
            },
        );
        for (i, f) in finished.iter().enumerate() {
            if *f {
                on_floor[i] = dead_at[i];
                following[i] = dead_at[i].map(|q| Trajectory::hold(q, t_next));
            }
        }
        rec.cycles.push(CycleRecord {
            cycle,
            tau_s: tau,
            supervisor_us: out.supervisor_us,
            cycle_us: out.cycle_us,
            agents: reports,
        });
        cycle += 1;
        if supervisor_lost {
            rec.ending = Ending::SupervisorLost;
            break;
        }
    }
    engine.shutdown()?;
    Ok(rec)
}
