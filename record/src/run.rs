//! Plays a scenario on an engine: releases agents (M.O.R.M.), publishes waiting
//! times, runs the updates, follows the agents to their resources, records
//! everything and measures it.

use std::sync::atomic::{AtomicBool, Ordering};

use shared_types::distance::{box_gap, min_distance};
use shared_types::{AgentId, ResourceId, StraightLine, Trajectory, Vec2};

/// How far ahead M.O.R.M. checks that no navigating agent's plan passes the start
/// of an agent it releases, s.
pub const RELEASE_LOOKAHEAD_S: f64 = 3.0;
/// Rings 0.25 m apart searched around a start a dead agent blocks.
const RELEASE_RINGS: usize = 20;

use crate::cycle::span_samples;
pub use crate::cycle::{samples_of, CycleRecord, ResourceChange};
use crate::metrics::{
    closest_approaches, floor_margin, obstacle_margins, Digest, Encounter, Margin, Segment,
};
use engines::engine::{AgentReport, CycleInput, Dropped, Engine};
use factory::morm::Morm;
use factory::specs::Fleet;
use scenario::config::Scenario;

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
    /// The run's shared memory vanished: every agent stopped where it was.
    SharedMemoryLost,
}

/// Everything observed in a run.
#[derive(Debug, Clone)]
pub struct RunRecord {
    pub fleet: Fleet,
    /// The update period `T_c`, s.
    pub t_c_s: f64,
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
    /// Publish-to-receive latencies, us, counted by value.
    pub latencies_us: crate::metrics::Counts,
    /// Of those, the messages that crossed hosts (a run split over hosts).
    pub remote_latencies_us: crate::metrics::Counts,
    /// The network round trips to the other hosts, us.
    pub round_trips_us: crate::metrics::Counts,
    pub invalid_messages: u64,
    pub digest: Digest,
    /// A shift's legs and products (`None`: one operation per agent).
    pub production: Option<factory::production::Production>,
    /// The breakdowns that happened.
    pub breakdowns: Vec<scenario::shift::Breakdown>,
    /// Every update's timings and counts (also those no longer in `cycles`).
    pub tally: crate::tally::Tally,
    /// Only the last update stays in `cycles`: the others went to the run
    /// log and the CSVs as they came (a shift: memory stays flat).
    pub streamed: bool,
    /// Standing still, stalls and yields per agent (docs/liveness.md).
    pub liveness: crate::liveness::Tracker,
}

impl RunRecord {
    /// The record of a run about to start: nothing happened yet.
    pub fn new(fleet: &Fleet, t_c_s: f64) -> Self {
        let n = fleet.specs.len();
        RunRecord {
            fleet: fleet.clone(),
            t_c_s,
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
            latencies_us: crate::metrics::Counts::default(),
            remote_latencies_us: crate::metrics::Counts::default(),
            round_trips_us: crate::metrics::Counts::default(),
            invalid_messages: 0,
            digest: Digest::default(),
            production: None,
            breakdowns: Vec::new(),
            tally: crate::tally::Tally::default(),
            streamed: false,
            liveness: crate::liveness::Tracker::new(n),
        }
    }

    /// What every agent executed in every update: its report and the span
    /// `[tau_k, end)` it followed its final trajectory over (to the next
    /// update, or to its arrival). The one walk along the executed paths of
    /// the CSVs and figures.
    pub fn executed(&self) -> impl Iterator<Item = (&AgentReport, f64, f64)> + '_ {
        self.cycles.iter().enumerate().flat_map(move |(ci, c)| {
            let t_next = self
                .cycles
                .get(ci + 1)
                .map_or(c.tau_s + self.t_c_s, |x| x.tau_s);
            c.agents
                .iter()
                .map(move |a| (a, c.tau_s, a.arrival_s.unwrap_or(t_next).min(t_next)))
        })
    }
}

impl RunRecord {
    /// The executed positions every `dt_s` of every span of [`RunRecord::executed`],
    /// plus the arrival point: `(t, report, position)`.
    pub fn samples(&self, dt_s: f64) -> impl Iterator<Item = (f64, &AgentReport, Vec2)> + '_ {
        self.executed()
            .flat_map(move |(a, from, end)| span_samples(a, from, end, dt_s))
    }
}

/// Where a run stands before an update: for a progress line.
#[derive(Debug, Clone, Copy, Default)]
pub struct Status {
    pub cycle: u64,
    pub tau_s: f64,
    pub done: usize,
    pub total: usize,
    pub t_c_s: f64,
    /// The last update's cycle time and the worst so far, us.
    pub last_cycle_us: Option<u64>,
    pub worst_cycle_us: u64,
    /// Updates longer than `T_c` and agent steps past their deadline so far.
    pub misses: u64,
}

/// Observes progress (a progress bar, or nothing).
pub trait Progress {
    fn update(&mut self, _status: &Status) {}
    /// After each update is recorded (its record is `rec.cycles.last()`):
    /// the run log streams from here.
    fn recorded(&mut self, _rec: &RunRecord) {}
}

pub struct Silent;
impl Progress for Silent {}

/// The run as it goes: the record, M.O.R.M.'s queues, and where every agent is.
struct Player<'a> {
    sc: &'a Scenario,
    morm: Morm,
    rec: RunRecord,
    /// Where each navigating agent is at the current update, and the
    /// trajectory it follows from there.
    on_floor: Vec<Option<Vec2>>,
    following: Vec<Option<Trajectory>>,
    finished: Vec<bool>,
    /// Faults (docs/reliability.md): an agent whose process died while on the
    /// floor stays there, stopped where it was at the start of that update,
    /// for the rest of the run: a body at rest in the collision and release
    /// checks.
    dead_at: Vec<Option<Vec2>>,
    /// Each agent's current leg (the fleet's spec, or a shift's latest).
    specs: Vec<shared_types::JobSpec>,
    /// A leg waits for its release.
    pending: Vec<bool>,
    /// In a resource (queued or processed) until then: (resource, completion).
    inside: Vec<Option<(ResourceId, f64)>>,
    /// Parked (a shift): at rest there, a body every plan avoids.
    parked_at: Vec<Option<Vec2>>,
    /// The breakdowns not yet happened, in time order.
    breakdowns: Vec<scenario::shift::Breakdown>,
    down: Vec<bool>,
    assign: Vec<shared_types::JobSpec>,
}

/// Plays `sc` with `fleet` on `engine` until every agent is done, the time
/// limit, a stop, or the supervisor's loss; then shuts the engine down.
pub fn play(
    sc: &Scenario,
    fleet: &Fleet,
    engine: &mut dyn Engine,
    stop: &AtomicBool,
    progress: &mut dyn Progress,
) -> anyhow::Result<RunRecord> {
    let mut pl = Player::new(sc, fleet);
    let n = fleet.specs.len();
    let t_c_s = sc.params.t_c_s;
    let mut waits = Vec::new();
    let mut release = Vec::new();
    let mut cycle: u64 = 0;
    let mut status = Status {
        total: n,
        t_c_s,
        ..Status::default()
    };
    let t_c_us = (t_c_s * 1e6).round() as u64;
    loop {
        let tau = cycle as f64 * t_c_s;
        pl.before_update(tau);
        let (done, total) = match &pl.rec.production {
            Some(p) => p.delivered(),
            None => (pl.finished.iter().filter(|&&f| f).count(), n),
        };
        status.total = total;
        if let Some(c) = pl.rec.cycles.last() {
            status.last_cycle_us = Some(c.cycle_us);
            status.worst_cycle_us = status.worst_cycle_us.max(c.cycle_us);
            status.misses += (c.cycle_us > t_c_us) as u64
                + c.agents
                    .iter()
                    .filter(|a| a.missed_step1 || a.missed_step2)
                    .count() as u64;
        }
        (status.cycle, status.tau_s, status.done) = (cycle, tau, done);
        progress.update(&status);
        if let Some(e) = pl.ending(done, tau, stop) {
            pl.rec.ending = e;
            break;
        }
        pl.morm.waits(tau, &mut waits);
        pl.release(tau, &mut release);
        let resting: Vec<(AgentId, Vec2)> = pl.parked();
        let (assign, down) = (std::mem::take(&mut pl.assign), std::mem::take(&mut pl.down));
        let input = CycleInput {
            cycle,
            tau_s: tau,
            t_c_s,
            waits_s: &waits,
            release: &release,
            assign: &assign,
            resting: &resting,
            down: &down,
        };
        let out = engine.cycle(&input)?;
        let lost = if out.supervisor_lost {
            Some(Ending::SupervisorLost)
        } else if out.shared_memory_lost {
            Some(Ending::SharedMemoryLost)
        } else {
            None
        };
        pl.record_cycle(&input, out);
        progress.recorded(&pl.rec);
        if pl.rec.streamed && pl.rec.cycles.len() > 1 {
            pl.rec.cycles.drain(..pl.rec.cycles.len() - 1);
        }
        cycle += 1;
        if let Some(e) = lost {
            pl.rec.ending = e;
            break;
        }
    }
    engine.shutdown()?;
    Ok(pl.rec)
}

impl<'a> Player<'a> {
    fn new(sc: &'a Scenario, fleet: &'a Fleet) -> Self {
        let n = fleet.specs.len();
        Self {
            sc,
            morm: Morm::new(sc.queue, &fleet.initial_wait_s),
            rec: RunRecord::new(fleet, sc.params.t_c_s),
            on_floor: vec![None; n],
            following: vec![None; n],
            finished: vec![false; n],
            dead_at: vec![None; n],
            specs: fleet.specs.clone(),
            pending: vec![sc.shift.is_none(); n],
            inside: vec![None; n],
            parked_at: match sc.shift {
                Some(_) => fleet.specs.iter().map(|s| Some(s.start)).collect(),
                None => vec![None; n],
            },
            breakdowns: {
                let mut b = sc.breakdowns.clone();
                b.sort_by(|x, y| x.at_s.total_cmp(&y.at_s).then(x.resource.cmp(&y.resource)));
                b
            },
            down: Vec::new(),
            assign: Vec::new(),
        }
        .with_production(fleet.seed)
    }

    fn with_production(mut self, seed: u64) -> Self {
        if let Some(sh) = &self.sc.shift {
            let n = self.specs.len();
            self.rec.production = Some(factory::production::Production::new(self.sc, sh, n, seed));
            self.rec.streamed = true;
            for (i, q) in self.parked_at.iter().enumerate() {
                self.on_floor[i] = *q;
                self.following[i] = q.map(|q| Trajectory::hold(q, 0.0));
            }
        }
        self
    }

    /// Live agents parked on the floor, where.
    fn parked(&self) -> Vec<(AgentId, Vec2)> {
        self.parked_at
            .iter()
            .enumerate()
            .filter_map(|(i, q)| q.map(|q| (AgentId(i as u16), q)))
            .collect()
    }

    /// M.O.R.M. before update `tau`: breakdowns that began, which resources are
    /// down, and (a shift) products entering, agents leaving a resource for
    /// their next leg, waiting products given to parked agents.
    fn before_update(&mut self, tau: f64) {
        self.assign.clear();
        while self
            .breakdowns
            .first()
            .is_some_and(|b| b.at_s <= tau + 1e-9)
        {
            let b = self.breakdowns.remove(0);
            self.break_down(b);
        }
        let nres = self.sc.resources.len();
        self.down.clear();
        self.down.extend((0..nres).map(|r| {
            self.rec
                .breakdowns
                .iter()
                .any(|b| b.resource.index() == r && b.is_down(tau))
        }));
        if !self.down.iter().any(|&d| d) {
            self.down.clear();
        }
        let Some(prod) = self.rec.production.as_mut() else {
            return;
        };
        prod.enter(tau);
        for i in 0..self.specs.len() {
            match self.inside[i] {
                Some((b, ct)) if ct <= tau + 1e-9 => {
                    self.inside[i] = None;
                    if let Some(spec) = prod.leave(i, b, ct) {
                        self.specs[i] = spec;
                        self.pending[i] = true;
                    }
                }
                _ => {}
            }
        }
        let parked = &self.parked_at;
        let legs = prod.assign_parked(tau, |i| parked[i].unwrap_or_default());
        for spec in legs {
            let i = spec.agent.index();
            self.specs[i] = spec;
            self.pending[i] = true;
        }
    }

    /// Resource `b.resource` broke down: its queue is delayed (M.O.R.M.), and
    /// so is every agent in it.
    fn break_down(&mut self, b: scenario::shift::Breakdown) {
        let r = b.resource;
        self.morm.break_down(r.index(), b.at_s, b.for_s);
        for i in 0..self.specs.len() {
            if let Some((at, ct)) = self.inside[i] {
                if at == r && ct > b.at_s {
                    self.inside[i] = Some((at, ct + b.for_s));
                    if let Some(p) = self.rec.production.as_mut() {
                        p.delayed(i, ct + b.for_s);
                    }
                }
            }
            if self.sc.shift.is_none() && self.rec.final_resource[i] == Some(r) {
                if let Some(ct) = self.rec.completion_s[i].filter(|&ct| ct > b.at_s) {
                    self.rec.completion_s[i] = Some(ct + b.for_s);
                }
            }
        }
        self.rec.breakdowns.push(b);
    }

    /// Why the run ends before update time `tau`, if it does.
    fn ending(&self, done: usize, tau: f64, stop: &AtomicBool) -> Option<Ending> {
        let all_done = match &self.rec.production {
            Some(p) => p.done(tau),
            None => done == self.finished.len(),
        };
        if all_done {
            Some(Ending::Done)
        } else if tau > self.sc.time_limit_s {
            Some(Ending::TimeLimit)
        } else if stop.load(Ordering::Relaxed) {
            Some(Ending::Interrupted)
        } else {
            None
        }
    }

    /// Release: at the first update at or after `T_init` when the start is
    /// clear now and of every navigating agent's plan for the next few seconds.
    fn release(&mut self, tau: f64, release: &mut Vec<AgentId>) {
        let p = self.sc.params;
        release.clear();
        for i in 0..self.specs.len() {
            let s = &self.specs[i];
            if !self.pending[i] || self.finished[i] || s.t_init_s > tau + 1e-9 {
                continue;
            }
            let moved = self.beside_the_dead(i);
            let s = &self.specs[i];
            let still = StraightLine::fastest(s.start, s.start, tau, p.v_max_mps);
            let until = tau + RELEASE_LOOKAHEAD_S;
            let room = p.d_safe_m + p.xi_m;
            // Sampled every 0.05 s, the true minimum may be lower by this much.
            let sampled_room = room + p.v_max_mps * 0.05;
            let clear = self
                .on_floor
                .iter()
                .zip(&self.following)
                .enumerate()
                .filter(|&(j, _)| j != i)
                .all(|(j, (q, tr))| match (q, tr) {
                    (Some(q), _) if q.dist(s.start) < room => false,
                    // A dead agent stands still: its distance is exact, no
                    // sampling margin (a start 1.28 m from one, room 1.25 m,
                    // was never released).
                    (Some(_), _) if self.dead_at[j].is_some() => true,
                    // A plan whose control-point box stays that far is clear
                    // without sampling (the convex-hull property): the same
                    // answer as the samples would give, at a fraction of the cost.
                    (Some(_), Some(tr)) => {
                        box_gap(tr.bounds(tau, until), (s.start, s.start)) >= sampled_room
                            || min_distance(tr, &still, tau, until, 0.05).1 >= sampled_room
                    }
                    _ => true,
                });
            if clear {
                let ideal = self.ideal_completion_s(s);
                let start = s.start;
                release.push(AgentId(i as u16));
                self.pending[i] = false;
                self.rec.release_s[i] = Some(tau);
                self.on_floor[i] = Some(start);
                self.rec.ideal_completion_s[i] = Some(ideal);
                if let Some(p) = self.rec.production.as_mut() {
                    p.released(i, tau, ideal);
                    self.parked_at[i] = None;
                    self.assign.push(self.specs[i]);
                } else if moved {
                    self.assign.push(self.specs[i]);
                }
            }
        }
    }

    /// A start a dead agent stands on (within `d_safe + xi`) would never
    /// clear: the agent is released beside it instead (docs/liveness.md),
    /// at the nearest point of rings around its start that is that far from
    /// every dead agent, clear of the obstacles' margin and inside the floor
    /// by the body. Returns whether the start moved (its spec is then
    /// assigned again, in both engines).
    fn beside_the_dead(&mut self, i: usize) -> bool {
        let p = self.sc.params;
        let room = p.d_safe_m + p.xi_m;
        let start = self.specs[i].start;
        let dead: Vec<Vec2> = self.dead_at.iter().flatten().copied().collect();
        if dead.iter().all(|q| q.dist(start) >= room) {
            return false;
        }
        let edge = p.d_safe_m / 2.0 + p.xi_m;
        let fits = |q: Vec2| {
            dead.iter().all(|d| d.dist(q) >= room + 0.05)
                && q.x >= p.floor_min.x + edge
                && q.x <= p.floor_max.x - edge
                && q.y >= p.floor_min.y + edge
                && q.y <= p.floor_max.y - edge
                && self
                    .sc
                    .obstacles
                    .iter()
                    .all(|o| q.dist(o.center) >= o.radius_m + edge)
        };
        for ring in 1..=RELEASE_RINGS {
            let r = ring as f64 * 0.25;
            for k in 0..16 {
                let a = k as f64 * std::f64::consts::TAU / 16.0;
                let q = start + Vec2::new(a.cos(), a.sin()) * r;
                if fits(q) {
                    self.specs[i].start = q;
                    return true;
                }
            }
        }
        false
    }

    /// Ideal completion (25): a straight drive at `v_max` from `T_init` into
    /// the queue as it stands at release.
    fn ideal_completion_s(&self, s: &shared_types::JobSpec) -> f64 {
        factory::specs::ideal_completion_s(self.sc, &self.morm, s)
    }

    /// Everything an update's output says: failures, reports, arrivals, then
    /// the checks of what was executed over the period.
    fn record_cycle(&mut self, input: &CycleInput<'_>, out: engines::engine::CycleOutput) {
        let checks_start_ns = wire::monotonic_ns();
        let (cycle, tau, t_next) = (input.cycle, input.tau_s, input.t_next_s());
        self.rec.latencies_us.extend(&out.latencies_us);
        self.rec
            .remote_latencies_us
            .extend(&out.remote_latencies_us);
        self.rec.round_trips_us.extend(&out.round_trips_us);
        self.rec.invalid_messages += out.invalid_messages;
        self.rec.dropped.add(out.dropped);
        for &f in &out.failed {
            let i = f.index();
            if i >= self.finished.len() || self.rec.failed.iter().any(|&(a, _)| a == f) {
                continue;
            }
            // A process that dies is a failure even after its agent arrived;
            // only one on the floor stays there as a body.
            self.rec.failed.push((f, cycle));
            if let Some(p) = self.rec.production.as_mut() {
                p.failed(i);
                self.pending[i] = false;
                self.parked_at[i] = None;
            }
            if !self.finished[i] {
                self.finished[i] = true;
                self.dead_at[i] = self.on_floor[i];
            }
        }
        let failed = out.failed.clone();
        let mut reports = out.agents;
        reports.sort_by_key(|r| r.agent);
        let mut segments = Vec::with_capacity(reports.len());
        for r in &reports {
            if let Some(seg) = self.record_report(cycle, tau, t_next, r) {
                segments.push(seg);
            }
        }
        let executed = segments
            .iter()
            .map(|s| (AgentId(s.agent), s.from_s, s.to_s))
            .collect();
        for s in &segments {
            let moved = s
                .trajectory
                .position(s.from_s)
                .dist(s.trajectory.position(s.to_s));
            self.rec
                .liveness
                .executed(AgentId(s.agent), moved, s.from_s, s.to_s);
        }
        for d in &out.decisions {
            self.rec.liveness.decided(
                d.agent,
                d.stalled,
                d.yielding.map(|y| (y, d.yield_goal)),
                input.t_c_s,
            );
        }
        self.check_margins(&segments);
        // Bodies at rest over the period: the dead, and the parked (one that
        // parked in it is already there by its own path).
        let moved: Vec<u16> = segments.iter().map(|s| s.agent).collect();
        let resting: Vec<(AgentId, Vec2)> = self
            .dead_at
            .iter()
            .zip(&self.parked_at)
            .enumerate()
            .filter_map(|(i, (d, p))| {
                d.or(p.filter(|_| !moved.contains(&(i as u16))))
                    .map(|q| (AgentId(i as u16), q))
            })
            .collect();
        for &(a, q) in &resting {
            segments.push(Segment {
                agent: a.0,
                trajectory: Trajectory::hold(q, tau),
                from_s: tau,
                to_s: t_next,
            });
        }
        self.check_separation(&segments);
        for (i, f) in self.finished.iter().enumerate() {
            if *f {
                self.on_floor[i] = self.dead_at[i];
                self.following[i] = self.dead_at[i].map(|q| Trajectory::hold(q, t_next));
            }
        }
        let c = CycleRecord {
            cycle,
            tau_s: tau,
            supervisor_us: out.supervisor_us,
            cycle_us: out.cycle_us,
            agents: reports,
            stamps: out.stamps,
            checks_ns: (checks_start_ns, wire::monotonic_ns()),
            waits_s: input.waits_s.to_vec(),
            released: input.release.to_vec(),
            decisions: out.decisions,
            presumed: out.presumed,
            resting,
            failed,
            executed,
            network_us: (
                out.round_trips_us.iter().copied().max().unwrap_or(0),
                out.remote_latencies_us.iter().copied().max().unwrap_or(0),
            ),
        };
        self.rec.tally.add(&c, self.sc.params.t_c_s);
        self.rec.cycles.push(c);
    }

    /// One agent's report: digest, resource changes, arrival (M.O.R.M. queues
    /// it), where it goes next. Returns what it executed over the period.
    fn record_report(
        &mut self,
        cycle: u64,
        tau: f64,
        t_next: f64,
        r: &AgentReport,
    ) -> Option<Segment> {
        let i = r.agent.index();
        if i >= self.finished.len() || self.finished[i] {
            return None;
        }
        let rec = &mut self.rec;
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
        let parking = rec
            .production
            .as_ref()
            .is_some_and(|p| p.is_parking(r.resource));
        if let (Some(ta), true) = (r.arrival_s, parking) {
            // A shift's agent at its parking place: at rest there.
            rec.arrival_s[i] = Some(ta);
            let q = r.state_after.position;
            self.parked_at[i] = Some(q);
            self.on_floor[i] = Some(q);
            self.following[i] = Some(Trajectory::hold(q, t_next));
            if let Some(p) = rec.production.as_mut() {
                p.parked(i, r.resource, ta);
            }
        } else if let Some(ta) = r.arrival_s {
            let spec = &self.specs[i];
            let k = spec
                .candidates
                .iter()
                .position(|&c| c == r.resource)
                .unwrap_or(0);
            let opt = spec.opt_s[k];
            let ct = self.morm.arrive(r.resource.index(), ta, opt);
            rec.arrival_s[i] = Some(ta);
            rec.completion_s[i] = Some(ct);
            self.on_floor[i] = None;
            self.following[i] = None;
            match rec.production.as_mut() {
                Some(p) => {
                    p.arrived(i, r.resource, ta, ct - opt, ct, opt);
                    self.inside[i] = Some((r.resource, ct));
                }
                None => self.finished[i] = true,
            }
        } else {
            self.on_floor[i] = Some(r.state_after.position);
            self.following[i] = Some(r.trajectory);
        }
        Some(Segment {
            agent: i as u16,
            trajectory: r.trajectory,
            from_s: tau,
            to_s: r.arrival_s.unwrap_or(t_next).min(t_next),
        })
    }

    /// Obstacle and floor margins of what was executed.
    fn check_margins(&mut self, segments: &[Segment]) {
        let p = self.sc.params;
        let rec = &mut self.rec;
        let same_place = |a: &Margin, b: &Margin| a.agent == b.agent && a.obstacle == b.obstacle;
        let margin = |m: &Margin| m.margin_m;
        let promised = p.d_safe_m / 2.0;
        for seg in segments {
            obstacle_margins(seg, &self.sc.obstacles, p.d_safe_m, |m| {
                if rec
                    .min_obstacle_margin
                    .is_none_or(|x| m.margin_m < x.margin_m)
                {
                    rec.min_obstacle_margin = Some(m);
                }
                // The gate's own rounding allowance (shared_types::ROUNDING_M).
                if m.margin_m < promised - shared_types::ROUNDING_M {
                    keep_least(&mut rec.obstacle_violations, m, same_place, margin);
                }
            });
            let m = floor_margin(seg, p.floor_min, p.floor_max);
            if rec.min_floor_margin.is_none_or(|x| m.margin_m < x.margin_m) {
                rec.min_floor_margin = Some(m);
            }
            if m.margin_m < -shared_types::ROUNDING_M {
                keep_least(&mut rec.floor_violations, m, same_place, margin);
            }
        }
    }

    /// Pairwise separation of what was executed (dead agents at rest included):
    /// the minimum, collisions and near misses.
    fn check_separation(&mut self, segments: &[Segment]) {
        let p = self.sc.params;
        let rec = &mut self.rec;
        // The least separation counts pairs within reach of each other (as
        // far as the communication radius); farther ones are not an encounter.
        let reach = p.r_com_m.max(2.0 * p.d_safe_m);
        let least = rec
            .min_separation
            .map_or(reach, |m| m.distance_m.min(reach));
        closest_approaches(
            segments,
            p.v_max_mps,
            p.d_safe_m + NEAR_MISS_M,
            least,
            |e| {
                if rec
                    .min_separation
                    .is_none_or(|m| e.distance_m < m.distance_m)
                {
                    rec.min_separation = Some(e);
                }
                for (limit, list) in [
                    (p.d_safe_m - shared_types::ROUNDING_M, &mut rec.collisions),
                    (p.d_safe_m + NEAR_MISS_M, &mut rec.near_misses),
                ] {
                    if e.distance_m < limit {
                        keep_least(list, e, |x, y| x.a == y.a && x.b == y.b, |x| x.distance_m);
                    }
                }
            },
        );
    }
}
