//! The liveness rule (docs/liveness.md): the supervisor watches every
//! navigating agent's progress towards its goal, finds the agents that stand
//! waiting for one another, and has one of them give way, back along the way
//! it came, so that the others can pass.
//!
//! - **Stalled**: an agent that has not come [`PROGRESS_M`] closer to its
//!   goal than ever before (since the goal was set) for [`STALL_S`]. Closer
//!   along the way around the obstacles (`shared_types::roadmap`), not as
//!   the crow flies: an agent that drives out of a dead-end alcove to reach
//!   the next one first moves away from its goal, and is not stalled.
//! - **Waits for**: a stalled agent waits for every agent on the floor
//!   (navigating, or at rest: dead or parked) within `d_safe +`
//!   [`BLOCK_GAP_M`] of it and ahead of it (towards its goal).
//! - **Deadlock**: a set of stalled agents whose waits-for edges all stay
//!   inside the set, or end at agents at rest (a sink of the waits-for graph):
//!   nobody in it will move unless one of them does. A sink of two or more is
//!   a cycle (a deadlock proper); a sink of one waits only for agents at rest
//!   (dead) or for nothing (its planner finds no way on).
//! - **Giving way**: in each sink one agent yields (on a cycle of the sink if
//!   there is one, else its head; the one that yielded most before, then the
//!   lowest priority, then the highest id: deterministic): it plans to a point
//!   [`YIELD_BACK_M`] back along its own trail (where it drove, so clear of
//!   the static obstacles), doubled each time it yields again before
//!   arriving, and holds it for the time to get there plus [`YIELD_HOLD_S`]
//!   (an agent with no trail left steps aside, [`ASIDE_M`] beyond `d_safe`
//!   square to its way, right then left). Every agent it
//!   backs towards when it begins yields in turn, each asked once (a
//!   cascade: a column backs up as a whole); a retreat under way asks nobody
//!   new.
//!
//! The safety gate is untouched: a yielding agent plans and is checked as any
//! other (docs/safety.md); only its goal changes. The state is the agents'
//! past positions, kept here; everything is a function of the updates' inputs,
//! so the same run gives the same yields in both engines.

use shared_types::roadmap::Roadmap;
use shared_types::{AgentState, Directive, Obstacle, PlanningParams, ResourceSite, Vec2, Yield};

use crate::priority::input_of;

/// Progress: this much closer to the goal than ever since it was set, m.
pub const PROGRESS_M: f64 = 0.25;
/// Cells of the grid progress is measured on, m.
const PROGRESS_CELL_M: f64 = 0.2;
/// An agent without progress for this long is stalled, s.
pub const STALL_S: f64 = 5.0;
/// A stalled agent waits for the agents within `d_safe` plus this of it, m.
pub const BLOCK_GAP_M: f64 = 1.0;
/// The first retreat, along the agent's own trail, m.
pub const YIELD_BACK_M: f64 = 3.0;
/// A step aside (no trail to back along) goes this far beyond `d_safe`, m.
pub const ASIDE_M: f64 = 1.0;
/// A retreat is held this long after the time needed to drive it, s.
pub const YIELD_HOLD_S: f64 = 4.0;
/// Retreats double up to this many times.
const MAX_DOUBLINGS: u32 = 3;
/// Trail points: one each time the agent is this far from the last, m.
const TRAIL_STEP_M: f64 = 0.25;
/// Trail points kept per agent (the oldest go first).
const TRAIL_POINTS: usize = 256;

/// One agent's watch.
#[derive(Debug, Clone, Default)]
struct Watch {
    /// The goal its progress is measured to (`None`: not navigating).
    goal: Option<Vec2>,
    /// The least distance to `goal` so far, m, and when it was reached.
    best_m: f64,
    since_s: f64,
    /// Where it drove, oldest first.
    trail: std::collections::VecDeque<Vec2>,
    /// Giving way: why, to where, until when.
    yielding: Option<(Yield, Vec2, f64)>,
    /// When it last began to give way, s.
    began_s: f64,
    /// How often it gave way since it was released.
    yields: u32,
    /// Where it stood when it last began to give way.
    yielded_at: Option<Vec2>,
}

/// The liveness state of every agent, kept between updates.
#[derive(Debug, Clone, Default)]
pub struct Liveness {
    watch: Vec<Watch>,
    /// The ways around the floor's obstacles (`None`: a floor without any,
    /// where the way is the straight line).
    roadmap: Option<Roadmap>,
}

/// What the rule decided in one update, for reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LivenessStats {
    /// Navigating agents stalled.
    pub stalled: usize,
    /// Sinks of the waits-for graph found (each resolved by a yield).
    pub deadlocks: usize,
    /// Agents that began to give way.
    pub new_yields: usize,
    /// Agents waiting for a one-way passage (`passage`).
    pub waiting: usize,
}

impl Liveness {
    pub fn new(n_agents: usize) -> Self {
        Self {
            watch: vec![Watch::default(); n_agents],
            roadmap: None,
        }
    }

    /// Measures progress along the ways around `obstacles` (one distance
    /// field per resource input, computed when first needed). The ways keep
    /// less than the planners' clearance from the discs, so that every place
    /// the safety gate lets an agent stand (`d_safe / 2` from a disc) lies in
    /// a free cell of the grid: a way is never shorter than the straight
    /// line, and no longer than the planners' shortest but for the
    /// 8-neighbour grid's few per cent.
    pub fn set_obstacles(&mut self, obstacles: &[Obstacle], resources: usize, p: &PlanningParams) {
        let clear = (p.d_safe_m / 2.0 - PROGRESS_CELL_M).max(0.0);
        self.roadmap = (!obstacles.is_empty()).then(|| {
            Roadmap::keeping_clear(obstacles, p, clear, PROGRESS_CELL_M).keeping(resources + 1)
        });
    }

    /// The length of the way from `q` to `goal`, m (straight where there is
    /// no obstacle in between, or no way at all).
    fn way_m(&mut self, q: Vec2, goal: Vec2) -> f64 {
        self.roadmap
            .as_mut()
            .and_then(|r| r.distance(q, goal))
            .unwrap_or_else(|| q.dist(goal))
    }

    /// Watches the update at `tau_s`: marks each active agent's directive
    /// `stalled` and, for those that give way, `yielding` and `yield_goal`.
    /// `rank` is the priority rank by agent (0 highest); `resting` the agents
    /// at rest on the floor; `held` the agents waiting for a passage
    /// (`passage`): they wait on purpose, are not stalled, and are not asked
    /// to give way.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        tau_s: f64,
        states: &[AgentState],
        resources: &[ResourceSite],
        rank: &[u16],
        resting: &[Vec2],
        held: &[bool],
        p: &PlanningParams,
        out: &mut [Directive],
    ) -> LivenessStats {
        let n = states.len().min(self.watch.len()).min(out.len());
        let mut stats = LivenessStats::default();
        let held = |i: usize| held.get(i).copied().unwrap_or(false);
        for (i, st) in states.iter().enumerate().take(n) {
            let goal = input_of(resources, st.resource);
            let way_m = if st.is_active() {
                self.way_m(st.position, goal)
            } else {
                0.0
            };
            self.watch[i].observe(tau_s, st, goal, way_m);
            if held(i) {
                self.watch[i].wait(tau_s, st.position);
            }
        }
        let stalled: Vec<bool> = (0..n)
            .map(|i| {
                let w = &self.watch[i];
                w.goal.is_some() && w.yielding.is_none() && tau_s - w.since_s >= STALL_S - 1e-9
            })
            .collect();
        stats.stalled = stalled.iter().filter(|&&s| s).count();
        let reach = p.d_safe_m + BLOCK_GAP_M;
        let (waits, on_rest) = self.waits_for(states, &stalled, resting, reach);
        let sink = sinks(&stalled, &waits);
        let given = self.resolve_sinks(&waits, &sink, &on_rest, rank, tau_s, p);
        stats.deadlocks = given;
        stats.new_yields = given + self.cascade(states, &held, reach, tau_s, p);
        for (i, d) in out.iter_mut().enumerate().take(n) {
            d.stalled = stalled[i] as u8;
            if held(i) {
                continue;
            }
            if let Some((why, goal, _)) = self.watch[i].yielding {
                d.yielding = why as u8;
                d.yield_goal = goal;
            }
        }
        stats
    }

    /// Waits-for: each stalled agent's list of the agents within `reach`
    /// ahead of it, and whether an agent at rest is among them.
    fn waits_for(
        &self,
        states: &[AgentState],
        stalled: &[bool],
        resting: &[Vec2],
        reach: f64,
    ) -> (Vec<Vec<usize>>, Vec<bool>) {
        let n = stalled.len();
        let ahead = |i: usize, q: Vec2| {
            let pi = states[i].position;
            let to_goal = self.watch[i].goal.unwrap_or(pi) - pi;
            pi.dist(q) < reach && (q - pi).dot(to_goal) > 0.0
        };
        let mut waits: Vec<Vec<usize>> = vec![Vec::new(); n];
        let mut on_rest = vec![false; n];
        for i in (0..n).filter(|&i| stalled[i]) {
            for j in (0..n).filter(|&j| j != i && self.watch[j].goal.is_some()) {
                if ahead(i, states[j].position) {
                    waits[i].push(j);
                }
            }
            on_rest[i] = resting.iter().any(|&q| ahead(i, q));
        }
        (waits, on_rest)
    }

    /// One yield per connected group of the sinks' agents; returns how many
    /// were given.
    fn resolve_sinks(
        &mut self,
        waits: &[Vec<usize>],
        sink: &[bool],
        on_rest: &[bool],
        rank: &[u16],
        tau_s: f64,
        p: &PlanningParams,
    ) -> usize {
        let n = sink.len();
        let mut given = 0;
        let mut seen = vec![false; n];
        for start in 0..n {
            if !sink[start] || seen[start] {
                continue;
            }
            let mut group = vec![start];
            seen[start] = true;
            let mut k = 0;
            while k < group.len() {
                let i = group[k];
                k += 1;
                for j in 0..n {
                    let linked = waits[i].contains(&j) || waits[j].contains(&i);
                    if sink[j] && !seen[j] && linked {
                        seen[j] = true;
                        group.push(j);
                    }
                }
            }
            // The one to give way: on a cycle of the group if there is one,
            // else a head of it (waiting for no stalled agent).
            let on_cycle = |i: usize| reaches(waits, sink, i, i);
            let heads = |i: usize| waits[i].iter().all(|&j| !sink[j]);
            let cyclic: Vec<usize> = group.iter().copied().filter(|&i| on_cycle(i)).collect();
            let pool: Vec<usize> = if cyclic.is_empty() {
                group.iter().copied().filter(|&i| heads(i)).collect()
            } else {
                cyclic
            };
            // Not one whose last retreat got it nowhere (its gate kept it
            // where it stood: a higher-priority plan claims the room around
            // it, and only the other side can make it), then the one that
            // gave way most before (a side that yields keeps yielding,
            // further each time, rather than taking turns), then the lowest
            // priority, then the highest id.
            let Some(&victim) = pool.iter().max_by(|&&a, &&b| {
                let (wa, wb) = (&self.watch[a], &self.watch[b]);
                (!wa.yield_went_nowhere())
                    .cmp(&!wb.yield_went_nowhere())
                    .then(wa.yields.cmp(&wb.yields))
                    .then(rank.get(a).cmp(&rank.get(b)))
                    .then(a.cmp(&b))
            }) else {
                continue;
            };
            let why = if on_cycle(victim) {
                Yield::Deadlock
            } else if on_rest[victim] {
                Yield::DeadAgent
            } else {
                Yield::Stuck
            };
            given += self.give_way(victim, why, tau_s, p);
        }
        given
    }

    /// The cascade: whoever an agent giving way backs towards makes room,
    /// each agent asked once. Returns the yields it gave.
    fn cascade(
        &mut self,
        states: &[AgentState],
        held: &impl Fn(usize) -> bool,
        reach: f64,
        tau_s: f64,
        p: &PlanningParams,
    ) -> usize {
        let n = states.len().min(self.watch.len());
        let mut given = 0;
        let mut asked = vec![false; n];
        loop {
            let mut more = Vec::new();
            for j in 0..n {
                // Only a retreat that begins now asks others (a retreat
                // already under way asked when it began).
                let Some((_, goal, _)) = self.watch[j].yielding else {
                    continue;
                };
                if self.watch[j].began_s < tau_s - 1e-9 {
                    continue;
                }
                let pj = states[j].position;
                let back = goal - pj;
                for k in 0..n {
                    let w = &self.watch[k];
                    let pk = states[k].position;
                    if k != j
                        && !asked[k]
                        && !held(k)
                        && w.goal.is_some()
                        && w.yielding.is_none()
                        && pk.dist(pj) < reach
                        && (pk - pj).dot(back) > 0.0
                        && !more.contains(&k)
                    {
                        more.push(k);
                    }
                }
            }
            if more.is_empty() {
                return given;
            }
            for k in more {
                asked[k] = true;
                given += self.give_way(k, Yield::Cascade, tau_s, p);
            }
        }
    }

    /// Agent `i` gives way from `tau_s`: back along its trail, further each
    /// time. Returns 1 (a new yield).
    fn give_way(&mut self, i: usize, why: Yield, tau_s: f64, p: &PlanningParams) -> usize {
        let w = &mut self.watch[i];
        let back_m = YIELD_BACK_M * f64::from(1u32 << w.yields.min(MAX_DOUBLINGS));
        let Some(here) = w.trail.back().copied() else {
            return 0;
        };
        let back = w.back_along_trail(back_m).unwrap_or(here);
        // No trail left to back along (at its start, or backed up to it):
        // a step aside instead.
        let goal = match back.dist(here) < p.d_safe_m {
            true => w.aside(here, p),
            false => back,
        };
        let until = tau_s + here.dist(goal) / p.v_max_mps + YIELD_HOLD_S;
        w.yielding = Some((why, goal, until));
        w.began_s = tau_s;
        w.yields += 1;
        w.yielded_at = Some(here);
        1
    }
}

impl Watch {
    /// Whether it still stands where it last began to give way.
    fn yield_went_nowhere(&self) -> bool {
        match (self.yielded_at, self.trail.back()) {
            (Some(at), Some(&here)) => at.dist(here) < PROGRESS_M,
            _ => false,
        }
    }

    /// Waiting for a passage at `tau_s`, at `q`: no retreat, and its progress
    /// counts afresh from here.
    fn wait(&mut self, tau_s: f64, q: Vec2) {
        self.yielding = None;
        if let Some(g) = self.goal {
            self.best_m = q.dist(g);
        }
        self.since_s = tau_s;
    }

    /// Records the agent's state at `tau_s`, heading to `goal`, `way_m` from
    /// it.
    fn observe(&mut self, tau_s: f64, st: &AgentState, goal: Vec2, way_m: f64) {
        if !st.is_active() {
            *self = Watch::default();
            return;
        }
        let q = st.position;
        if self.goal != Some(goal) {
            // A new goal: its progress counts from here; the trail stays (it
            // is still where the agent drove), and so do the count of its
            // yields and the time since its last progress while it navigates
            // (a resource change is no fresh start: an agent switching
            // between two resources every few updates stood at a corridor's
            // mouth for ever, never stalled).
            let (yields, since_s) = match self.goal {
                Some(_) => (self.yields, self.since_s),
                None => (0, tau_s),
            };
            let trail = std::mem::take(&mut self.trail);
            *self = Watch {
                goal: Some(goal),
                best_m: way_m,
                since_s,
                trail,
                yielding: None,
                began_s: 0.0,
                yields,
                yielded_at: self.yielded_at,
            };
        }
        // Its way back is not recorded: a second retreat goes on further back.
        let moved = self.trail.back().is_none_or(|&l| l.dist(q) >= TRAIL_STEP_M);
        if moved && self.yielding.is_none() {
            if self.trail.len() == TRAIL_POINTS {
                self.trail.pop_front();
            }
            self.trail.push_back(q);
        }
        let d = way_m;
        if d < self.best_m - PROGRESS_M {
            self.best_m = d;
            self.since_s = tau_s;
        }
        if let Some((_, _, until)) = self.yielding {
            if tau_s >= until - 1e-9 {
                // Back on its way: it gets the full time again before it
                // counts as stalled, measured from here.
                self.yielding = None;
                self.best_m = d;
                self.since_s = tau_s;
            }
        }
    }

    /// A step [`ASIDE_M`] beyond `d_safe` square to the agent's way to its
    /// goal: to its right the first time, then to the other side each time
    /// (one side may be a wall); kept `d_safe / 2 + xi` inside the floor.
    fn aside(&self, here: Vec2, p: &PlanningParams) -> Vec2 {
        let ahead = self
            .goal
            .map_or(Vec2::new(1.0, 0.0), |g| (g - here).normalized());
        let ahead = if ahead.norm() > 0.0 {
            ahead
        } else {
            Vec2::new(1.0, 0.0)
        };
        let side = if self.yields.is_multiple_of(2) {
            -1.0
        } else {
            1.0
        };
        let q = here + ahead.perp() * (side * (p.d_safe_m + ASIDE_M));
        let m = p.d_safe_m / 2.0 + p.xi_m;
        Vec2::new(
            q.x.clamp(
                p.floor_min.x + m,
                (p.floor_max.x - m).max(p.floor_min.x + m),
            ),
            q.y.clamp(
                p.floor_min.y + m,
                (p.floor_max.y - m).max(p.floor_min.y + m),
            ),
        )
    }

    /// The point `back_m` back along the trail from its newest point (the
    /// oldest point when the trail is shorter); the trail is cut there, so
    /// that a later retreat goes on further back.
    fn back_along_trail(&mut self, back_m: f64) -> Option<Vec2> {
        let mut left = back_m;
        while let Some(last) = self.trail.pop_back() {
            let Some(&prev) = self.trail.back() else {
                self.trail.push_back(last);
                return Some(last);
            };
            let step = last.dist(prev);
            if step > left {
                let q = last.lerp(prev, left / step);
                self.trail.push_back(q);
                return Some(q);
            }
            left -= step;
        }
        None
    }
}

/// Sinks: stalled agents all of whose waits lead to stalled agents
/// (transitively) or to agents at rest. Anyone waiting for a moving or
/// yielding agent may still get through.
fn sinks(stalled: &[bool], waits: &[Vec<usize>]) -> Vec<bool> {
    let mut sink = stalled.to_vec();
    loop {
        let before = sink.clone();
        for (i, w) in waits.iter().enumerate() {
            if sink[i] && w.iter().any(|&j| !before[j]) {
                sink[i] = false;
            }
        }
        if sink == before {
            return sink;
        }
    }
}

/// Whether `to` is reachable from `from` by one or more waits-for edges
/// among the agents of `sink`.
fn reaches(waits: &[Vec<usize>], sink: &[bool], from: usize, to: usize) -> bool {
    let mut seen = vec![false; waits.len()];
    let mut stack: Vec<usize> = waits[from].iter().copied().filter(|&j| sink[j]).collect();
    while let Some(j) = stack.pop() {
        if j == to {
            return true;
        }
        if !std::mem::replace(&mut seen[j], true) {
            stack.extend(waits[j].iter().copied().filter(|&k| sink[k]));
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::{AgentId, ResourceId};

    fn state(i: u16, x: f64, y: f64, r: u8) -> AgentState {
        AgentState {
            agent: AgentId(i),
            active: 1,
            arrived: 0,
            resource: ResourceId(r),
            reserved: [0; 3],
            cycle: 0,
            position: Vec2::new(x, y),
            velocity: Vec2::ZERO,
        }
    }

    fn sites() -> Vec<ResourceSite> {
        [(0.0, 0.0), (30.0, 0.0)]
            .iter()
            .enumerate()
            .map(|(k, &(x, y))| ResourceSite {
                reserved: [0; 7],
                id: ResourceId(k as u8),
                input: Vec2::new(x, y),
                output: Vec2::new(x, y),
            })
            .collect()
    }

    /// Runs `updates` updates of 0.5 s of agents moving by `step` (x per
    /// update) from `x0` until they stop at `stop` (or yield: then they stand).
    fn directives(live: &mut Liveness, states: &[AgentState], tau: f64) -> Vec<Directive> {
        let p = PlanningParams::default();
        let mut out = vec![Directive::default(); states.len()];
        let rank: Vec<u16> = (0..states.len() as u16).collect();
        live.update(tau, states, &sites(), &rank, &[], &[], &p, &mut out);
        out
    }

    /// Two agents face to face 1.5 m apart in a corridor, each bound past the
    /// other: after `STALL_S` both are stalled, they wait for each other, and
    /// the one of lower priority (the higher rank) backs off along the way it
    /// came; the other does not.
    #[test]
    fn a_head_on_pair_is_a_deadlock_and_the_lower_priority_backs_off() {
        let mut live = Liveness::new(2);
        // A1 drives from x = 5 to 14.25 bound for x = 30; A2 from 25 to 15.75
        // bound for x = 0; then both stand.
        let mut tau = 0.0;
        let mut out = Vec::new();
        for k in 0..40 {
            let a = (5.0 + 0.75 * k as f64).min(14.25);
            let b = (25.0 - 0.75 * k as f64).max(15.75);
            out = directives(&mut live, &[state(0, a, 5.0, 1), state(1, b, 5.0, 0)], tau);
            if out[1].yielding != 0 {
                break;
            }
            tau += 0.5;
        }
        assert_eq!(out[1].yields(), Some(Yield::Deadlock), "{:?}", out[1]);
        assert_eq!(out[0].yielding, 0);
        // Back 3 m along its own trail: towards where it came from.
        let g = out[1].yield_goal;
        assert!(
            (g.x - 18.75).abs() < 1e-9 && (g.y - 5.0).abs() < 1e-9,
            "{g:?}"
        );
        assert!(tau >= STALL_S);
    }

    /// The head-on pair again, but the one that gives way cannot move (its
    /// gate keeps it: the other's plan claims the room around it, stress
    /// case 352): when its retreat ends where it began, the deadlock comes
    /// back and the other one gives way.
    #[test]
    fn when_a_retreat_goes_nowhere_the_other_side_gives_way() {
        let mut live = Liveness::new(2);
        let mut tau = 0.0;
        let mut first = None;
        for k in 0..200 {
            let a = (5.0 + 0.75 * k as f64).min(14.25);
            let b = (25.0 - 0.75 * k as f64).max(15.75);
            let out = directives(&mut live, &[state(0, a, 5.0, 1), state(1, b, 5.0, 0)], tau);
            tau += 0.5;
            let yielding: Vec<usize> = (0..2).filter(|&i| out[i].yielding != 0).collect();
            match (first, yielding.as_slice()) {
                (None, [i]) => first = Some(*i),
                (Some(f), [i]) if *i != f => return,
                _ => {}
            }
        }
        panic!("the other side never gave way (first: {first:?})");
    }

    /// An agent that keeps coming closer is never stalled, and nobody waits
    /// for an agent behind it or beside it out of reach.
    #[test]
    fn progress_and_agents_behind_are_no_deadlock() {
        let mut live = Liveness::new(2);
        for k in 0..40 {
            let tau = 0.5 * k as f64;
            let a = 5.0 + 0.3 * k as f64;
            // A2 stands still 1 m behind A1's start: it is behind, not ahead.
            let out = directives(
                &mut live,
                &[state(0, a, 5.0, 1), state(1, 4.0, 5.0, 1)],
                tau,
            );
            assert_eq!(out[0].stalled, 0, "update {k}");
            assert_eq!(out[0].yielding, 0);
            // A2 is stalled (no progress) but waits for nobody ahead once A1
            // has moved on: it gets a fresh start (stuck), never a deadlock.
            assert_ne!(out[1].yields(), Some(Yield::Deadlock));
        }
    }

    /// Agents with no trail behind them (released into a jam) step aside,
    /// square to their way, when they give way, and the update returns (an
    /// early version, which refused them, looped here for ever in the
    /// cascade).
    #[test]
    fn an_agent_with_no_trail_steps_aside() {
        let mut live = Liveness::new(3);
        let mut deadlock = false;
        for k in 0..60 {
            let tau = 0.5 * k as f64;
            let b = (25.0 - 0.75 * k as f64).max(15.75);
            // A1 and A3 stand where they were released; A2 drives up to A1.
            let st = [
                state(0, 14.25, 5.0, 1),
                state(1, b, 5.0, 0),
                state(2, 17.25, 5.0, 0),
            ];
            let out = directives(&mut live, &st, tau);
            for (i, (d, s)) in out.iter().zip(&st).enumerate() {
                if d.yields() == Some(Yield::Deadlock) {
                    deadlock = true;
                }
                // No trail behind A1 and A3: giving way, they step aside,
                // square to their way to their input, d_safe + ASIDE_M.
                if d.yielding != 0 && i != 1 {
                    let step = d.yield_goal - s.position;
                    let way = sites()[s.resource.index()].input - s.position;
                    let p = PlanningParams::default();
                    assert!(step.dot(way).abs() < 1e-9, "update {k}: {:?}", d.yield_goal);
                    assert!(
                        (step.norm() - p.d_safe_m - ASIDE_M).abs() < 1e-9,
                        "update {k}: {:?}",
                        d.yield_goal
                    );
                }
            }
        }
        assert!(deadlock, "the face-off is found");
    }

    /// A column backs up as a whole: the agent behind the one giving way, in
    /// the way of its retreat, gives way too.
    #[test]
    fn the_agent_behind_a_retreat_gives_way_in_turn() {
        let mut live = Liveness::new(3);
        let mut out = Vec::new();
        for k in 0..40 {
            let tau = 0.5 * k as f64;
            let a = (5.0 + 0.75 * k as f64).min(14.25);
            let b = (25.0 - 0.75 * k as f64).max(15.75);
            let c = (27.0 - 0.75 * k as f64).max(17.25);
            out = directives(
                &mut live,
                &[
                    state(0, a, 5.0, 1),
                    state(1, b, 5.0, 0),
                    state(2, c, 5.0, 0),
                ],
                tau,
            );
            if out[1].yielding != 0 {
                break;
            }
        }
        assert_eq!(out[1].yields(), Some(Yield::Deadlock));
        assert_eq!(out[2].yields(), Some(Yield::Cascade));
        assert_eq!(out[0].yielding, 0);
    }

    /// A retreat asks whom it backs towards when it begins, not later: an
    /// agent released behind it while it backs up is not asked (asked at
    /// every update, the cascade recruited nearly a whole crowd: 1,131
    /// cascade yields in one 80-agent run of the stress suite).
    #[test]
    fn a_retreat_under_way_asks_nobody_new() {
        let mut live = Liveness::new(3);
        let mut out = Vec::new();
        let mut began = None;
        for k in 0..60 {
            let tau = 0.5 * k as f64;
            let a = (5.0 + 0.75 * k as f64).min(14.25);
            let b = (25.0 - 0.75 * k as f64).max(15.75);
            let mut c = state(2, 17.5, 5.0, 0);
            c.active = began.is_some() as u8;
            out = directives(
                &mut live,
                &[state(0, a, 5.0, 1), state(1, b, 5.0, 0), c],
                tau,
            );
            match began {
                None if out[1].yielding != 0 => began = Some(k),
                Some(k0) if k > k0 + 2 => break,
                _ => {}
            }
        }
        assert!(began.is_some());
        assert_eq!(out[1].yields(), Some(Yield::Deadlock), "{:?}", out[1]);
        assert_eq!(out[2].yielding, 0, "{:?}", out[2]);
    }

    /// An agent that must first move away from its goal to get round a wall
    /// (out of a dead-end alcove) comes closer along the way round it and is
    /// not stalled; measured as the crow flies (no obstacles known), it is
    /// (stress case 74: an agent left its alcove, was stalled at the mouth,
    /// backed into it again, 21 times in 240 s).
    #[test]
    fn progress_counts_along_the_way_round_the_obstacles() {
        let wall: Vec<Obstacle> = (0..=16)
            .map(|k| Obstacle {
                center: Vec2::new(0.5 * k as f64, 2.0),
                radius_m: 0.4,
            })
            .collect();
        let route = [
            Vec2::new(3.0, 4.0),
            Vec2::new(10.0, 4.0),
            Vec2::new(10.0, 0.6),
            Vec2::new(1.0, 0.6),
        ];
        let stalled = |live: &mut Liveness| {
            (0..24).any(|k| {
                let q = shared_types::roadmap::at_length(&route, 0.6 * k as f64);
                directives(live, &[state(0, q.x, q.y, 0)], 0.5 * k as f64)[0].stalled != 0
            })
        };
        let mut crow = Liveness::new(1);
        assert!(stalled(&mut crow));
        let mut around = Liveness::new(1);
        around.set_obstacles(&wall, 2, &PlanningParams::default());
        assert!(!stalled(&mut around));
    }
}
