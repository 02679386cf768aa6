//! The paper's supervisor (§III.A): at every update it computes the individual
//! performances and priorities, grants scheduling permissions so that no two
//! neighbours choose a resource at the same update, and, resolving agents from the
//! highest priority down, detects the collision conflicts of each agent's
//! straight-line guesses against those of all higher-priority agents.
//!
//! Pure: no I/O, no clock, no iceoryx2. Time is an argument; the state kept
//! between updates is how many updates each agent has waited to schedule, the
//! last priority order, and the liveness watch ([`liveness`]: each agent's
//! progress, trail and yields).

pub mod liveness;
pub mod passage;
pub mod priority;

use shared_types::distance::{close_intervals, Interval};
use shared_types::{
    AgentId, AgentState, Conflict, Directive, HpEntry, JobSpec, PlanningParams, ResourceId,
    ResourceSite, StraightLine, Vec2, MAX_BODIES, MAX_NEIGHBOURS,
};

use priority::{are_neighbours, individual_performance, input_of, priority_order_locked};

/// Per-update statistics (for reports).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UpdateStats {
    pub active: usize,
    pub scheduling: usize,
    pub max_conflicts: usize,
    pub max_hp: usize,
    pub conflicts_dropped: usize,
    /// Higher-priority neighbours that did not fit in a directive (the nearest
    /// are kept).
    pub neighbours_dropped: usize,
    /// Bodies that did not fit in a directive (the nearest are kept).
    pub bodies_dropped: usize,
    /// The liveness rule's findings (docs/liveness.md).
    pub liveness: liveness::LivenessStats,
}

/// An agent resolved earlier in the current update: its guess to its presumed
/// resource.
#[derive(Debug, Clone, Copy)]
struct Resolved {
    agent: usize,
    resource: ResourceId,
    guess: StraightLine,
}

pub struct Supervisor {
    params: PlanningParams,
    resources: Vec<ResourceSite>,
    /// Updates since each agent last had `sch_i = 1`.
    waited: Vec<u32>,
    /// The priority order of the last update.
    order: Vec<usize>,
    /// Whether each agent was navigating at the last update.
    was_active: Vec<bool>,
    /// Progress, trails and yields (docs/liveness.md).
    liveness: liveness::Liveness,
    passages: passage::Passages,
    // Scratch, reused across updates.
    resolved: Vec<Resolved>,
    intervals: Vec<Interval>,
    found: Vec<Conflict>,
}

impl Supervisor {
    pub fn new(params: PlanningParams, resources: &[ResourceSite], n_agents: usize) -> Self {
        Self {
            params,
            resources: resources.to_vec(),
            waited: vec![0; n_agents],
            order: Vec::new(),
            was_active: vec![false; n_agents],
            liveness: liveness::Liveness::new(n_agents),
            passages: passage::Passages::default(),
            resolved: Vec::with_capacity(n_agents),
            intervals: Vec::new(),
            found: Vec::new(),
        }
    }

    /// The floor's static layout: its one-way passages (docs/liveness.md)
    /// and its `obstacles` (where the passages' waiting places may not be,
    /// and around which the liveness rule measures progress).
    pub fn set_floor(
        &mut self,
        zones: &[shared_types::Passage],
        obstacles: &[shared_types::Obstacle],
    ) {
        self.passages = passage::Passages::new(zones, obstacles, &self.params);
        self.liveness
            .set_obstacles(obstacles, self.resources.len(), &self.params);
    }

    pub fn params(&self) -> &PlanningParams {
        &self.params
    }

    /// One update at `tau_s`. `states`, `specs` are indexed by agent id;
    /// `published` by resource id (what M.O.R.M. published: the waits `w_b`,
    /// and which resources are down); `resting` holds where agents that do not
    /// plan (dead, or parked) stand. Writes one directive per agent into `out`
    /// (inactive agents get `active = 0`).
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        cycle: u64,
        tau_s: f64,
        states: &[AgentState],
        specs: &[JobSpec],
        published: Published<'_>,
        resting: &[Vec2],
        out: &mut Vec<Directive>,
    ) -> UpdateStats {
        let inp = Inputs {
            tau_s,
            states,
            specs,
            waits_s: published.waits_s,
            down: published.down,
            resting,
        };
        let active: Vec<bool> = states.iter().map(|s| s.is_active()).collect();

        reset_directives(cycle, tau_s, states, out);
        let ranking = self.priorities(&inp, &active);

        let mut stats = UpdateStats {
            active: ranking.order.len(),
            ..Default::default()
        };
        let held = self
            .passages
            .update(tau_s, states, &self.resources, &ranking.rank, out);
        stats.liveness = self.liveness.update(
            tau_s,
            states,
            &self.resources,
            &ranking.rank,
            resting,
            &held,
            &self.params,
            out,
        );
        stats.liveness.waiting = held.iter().filter(|&&h| h).count();
        self.fill_neighbours_and_bodies(&inp, &ranking, out, &mut stats);

        stats.scheduling = self.grant_permissions(&inp, &ranking, out);
        self.was_active.clone_from(&active);

        self.resolve(&inp, &ranking.order, out, &mut stats);
        stats
    }

    /// Individual performances `ip_i` and the priority order (highest first),
    /// with each agent's rank in it; remembers the order for the next update.
    fn priorities(&mut self, inp: &Inputs, active: &[bool]) -> Ranking {
        let Inputs {
            tau_s,
            states,
            specs,
            ..
        } = *inp;
        let n = states.len();
        let p = self.params;
        let ips: Vec<f64> = (0..n)
            .map(|i| {
                let r = states[i].resource;
                individual_performance(
                    tau_s,
                    &states[i],
                    &specs[i],
                    input_of(&self.resources, r),
                    inp.wait(r),
                    &p,
                )
            })
            .collect();
        // Neighbours heading to the same resource keep their arrival order.
        let order =
            priority_order_locked(&ips, active, &self.order, p.priority_hysteresis, |a, b| {
                states[a].resource == states[b].resource
                    && are_neighbours(&states[a], &states[b], &p)
            });
        self.order.clone_from(&order);
        let mut rank = vec![u16::MAX; n];
        for (k, &i) in order.iter().enumerate() {
            rank[i] = k as u16;
        }
        Ranking { ips, order, rank }
    }

    /// Fills each active agent's directive with its rank, `ip_i`, its
    /// higher-priority neighbours `HP_i` and the bodies within stopping reach.
    fn fill_neighbours_and_bodies(
        &self,
        inp: &Inputs,
        ranking: &Ranking,
        out: &mut [Directive],
        stats: &mut UpdateStats,
    ) {
        let p = self.params;
        let states = inp.states;
        let order = &ranking.order;
        let stop_reach = p.stop_reach_m();
        let mut near: Vec<(f64, usize)> = Vec::new();
        let mut bodies: Vec<(f64, Vec2)> = Vec::new();
        for &i in order {
            let pi = states[i].position;
            let d = &mut out[i];
            fill_hp(inp, ranking, &p, i, &mut near, d, stats);
            // Bodies: every other agent on the floor within stopping reach.
            bodies.clear();
            let others = order
                .iter()
                .filter(|&&j| j != i)
                .map(|&j| states[j].position)
                .chain(inp.resting.iter().copied());
            for q in others {
                let dist = pi.dist(q);
                if dist <= stop_reach {
                    bodies.push((dist, q));
                }
            }
            bodies.sort_by(|a, b| {
                a.0.total_cmp(&b.0)
                    .then(a.1.x.total_cmp(&b.1.x))
                    .then(a.1.y.total_cmp(&b.1.y))
            });
            if bodies.len() > MAX_BODIES {
                d.bodies_dropped = (bodies.len() - MAX_BODIES) as u16;
                d.bodies_dropped_nearest_m = bodies[MAX_BODIES].0;
                stats.bodies_dropped += bodies.len() - MAX_BODIES;
            }
            for &(_, q) in bodies.iter().take(MAX_BODIES) {
                d.bodies.push(q);
            }
        }
    }

    /// Scheduling permissions `sch_i`: longest waiting first, then by priority;
    /// returns how many were granted.
    fn grant_permissions(
        &mut self,
        inp: &Inputs,
        ranking: &Ranking,
        out: &mut [Directive],
    ) -> usize {
        let p = self.params;
        let Inputs { states, specs, .. } = *inp;
        let rank = &ranking.rank;
        // Scheduling conflicts: longest waiting first, then by priority; a
        // permission is granted only if no neighbour got one in this update. The
        // choice made at release counts as a scheduling, so a new agent becomes
        // eligible from its second update.
        let mut eligible: Vec<usize> = ranking
            .order
            .iter()
            .copied()
            .filter(|&i| specs[i].candidates.len() > 1 && self.was_active.get(i) == Some(&true))
            .collect();
        eligible.sort_by(|&a, &b| {
            self.waited[b]
                .cmp(&self.waited[a])
                .then(rank[a].cmp(&rank[b]))
        });
        let mut granted: Vec<usize> = Vec::new();
        // A breakdown [extension, algorithm.md §10]: every agent heading to a
        // resource that is down may choose again now, whatever its neighbours
        // do; they are resolved in priority order below, so each one's
        // fictive wait (12) counts the choices presumed above it.
        let heading_to_down = |i: usize| inp.is_down(states[i].resource);
        for &i in eligible.iter().filter(|&&i| heading_to_down(i)) {
            granted.push(i);
            out[i].sch = 1;
            self.waited[i] = 0;
        }
        for &i in eligible.iter().filter(|&&i| !heading_to_down(i)) {
            if granted
                .iter()
                .all(|&g| !are_neighbours(&states[i], &states[g], &p))
            {
                granted.push(i);
                out[i].sch = 1;
                self.waited[i] = 0;
            } else {
                self.waited[i] = self.waited[i].saturating_add(1);
            }
        }
        granted.len()
    }

    /// Sequential resolution, highest priority first: each agent's presumed
    /// resource and its collision conflicts against the agents resolved before.
    fn resolve(
        &mut self,
        inp: &Inputs,
        order: &[usize],
        out: &mut [Directive],
        stats: &mut UpdateStats,
    ) {
        let p = self.params;
        let Inputs { tau_s, states, .. } = *inp;
        self.resolved.clear();
        for &i in order {
            let st = &states[i];
            self.found.clear();
            let best = match out[i].yields() {
                // Giving way: its guess heads back to where it yields.
                Some(_) => {
                    let g =
                        StraightLine::fastest(st.position, out[i].yield_goal, tau_s, p.v_max_mps);
                    if p.anticipation != 0 {
                        self.collect_conflicts(tau_s, &g, st.resource);
                    }
                    Some((0.0, st.resource, g))
                }
                None => self.best_candidate(inp, i, &mut out[i]),
            };
            let (_, presumed, guess) = best.unwrap_or((
                0.0,
                st.resource,
                StraightLine::fastest(st.position, st.position, tau_s, p.v_max_mps),
            ));
            let d = &mut out[i];
            d.presumed_resource = presumed;
            // Most urgent conflicts first when they do not all fit.
            self.found
                .sort_by(|a, b| a.from_s.total_cmp(&b.from_s).then(a.other.cmp(&b.other)));
            let (conflicts, dropped) = shared_types::FixedVec::from_slice_truncated(&self.found);
            d.conflicts = conflicts;
            d.conflicts_dropped = dropped as u16;
            stats.conflicts_dropped += dropped;
            stats.max_conflicts = stats.max_conflicts.max(self.found.len());
            self.resolved.push(Resolved {
                agent: i,
                resource: presumed,
                guess,
            });
        }
    }

    /// The considered candidate of least heuristic completion time for agent
    /// `i` (its estimate, resource and guess), writing each candidate's guess
    /// duration into `d` and collecting its conflicts into `self.found`.
    fn best_candidate(
        &mut self,
        inp: &Inputs,
        i: usize,
        d: &mut Directive,
    ) -> Option<(f64, ResourceId, StraightLine)> {
        let p = self.params;
        let tau_s = inp.tau_s;
        let spec = &inp.specs[i];
        let st = &inp.states[i];
        let sch = d.sch != 0;
        let mut best: Option<(f64, ResourceId, StraightLine)> = None;
        for (k, &b) in spec.candidates.iter().enumerate() {
            if !sch && b != st.resource {
                continue;
            }
            let input = input_of(&self.resources, b);
            let mut guess = StraightLine::fastest(st.position, input, tau_s, p.v_max_mps);
            let wp = self.deadlock_delay(d, b, &mut guess);
            d.guess_duration_s[k] = guess.duration_s;
            // Collision conflicts against all higher-priority agents.
            let first = self.found.len();
            if p.anticipation != 0 {
                self.collect_conflicts(tau_s, &guess, b);
            }
            let group = &mut self.found[first..];
            conflict_degrees(group);
            // Presumed resource: heuristic completion time.
            let detour: f64 = group
                .iter()
                .map(|c| c.degree as f64 * p.d_safe_m / p.v_max_mps)
                .sum();
            let est = tau_s + guess.duration_s + detour + inp.wait(b) + wp + spec.opt_s[k];
            if best.is_none_or(|(e, _, _)| est < e) {
                best = Some((est, b, guess));
            }
        }
        best
    }

    /// Resource deadlock (10): delays `guess` to arrive after the higher-priority
    /// neighbours in `d.hp` presumed to go to `b`; returns their processing
    /// times summed (`wp`).
    fn deadlock_delay(&self, d: &Directive, b: ResourceId, guess: &mut StraightLine) -> f64 {
        let p = self.params;
        let mut wp = 0.0;
        for h in d.hp.iter() {
            if let Some(r) = self.resolved.iter().find(|r| r.agent == h.agent.index()) {
                if r.resource == b {
                    guess.duration_s = guess
                        .duration_s
                        .max(r.guess.duration_s + p.deadlock_gap_s());
                    wp += h.opt_s;
                }
            }
        }
        wp
    }

    /// Collision conflicts (degree 1 for now) of `guess` to `b` against every
    /// agent resolved so far, appended to `self.found`.
    fn collect_conflicts(&mut self, tau_s: f64, guess: &StraightLine, b: ResourceId) {
        let p = self.params;
        for r in &self.resolved {
            let until = guess.t_end().min(r.guess.t_end());
            close_intervals(
                guess,
                &r.guess,
                p.d_safe_m,
                tau_s,
                until,
                &mut self.intervals,
            );
            for iv in &self.intervals {
                self.found.push(Conflict {
                    reserved: 0,
                    other: AgentId(r.agent as u16),
                    resource: b,
                    degree: 1,
                    from_s: iv.from_s,
                    to_s: iv.to_s,
                    guess: r.guess,
                });
            }
        }
    }
}

/// What M.O.R.M. published for an update, by resource id.
#[derive(Debug, Clone, Copy, Default)]
pub struct Published<'a> {
    /// The waiting times `w_b`, s.
    pub waits_s: &'a [f64],
    /// Resources that are down (a breakdown); empty: none.
    pub down: &'a [bool],
}

impl<'a> Published<'a> {
    /// The waits alone: no resource is down.
    pub fn waits(waits_s: &'a [f64]) -> Self {
        Self { waits_s, down: &[] }
    }
}

/// The inputs of one update, as its steps read them.
#[derive(Clone, Copy)]
struct Inputs<'a> {
    tau_s: f64,
    states: &'a [AgentState],
    specs: &'a [JobSpec],
    waits_s: &'a [f64],
    down: &'a [bool],
    resting: &'a [Vec2],
}

impl Inputs<'_> {
    /// Whether resource `r` is down.
    fn is_down(&self, r: ResourceId) -> bool {
        self.down.get(r.index()).copied().unwrap_or(false)
    }

    /// The published wait `w_b` at resource `r` (0 when unknown).
    fn wait(&self, r: ResourceId) -> f64 {
        self.waits_s.get(r.index()).copied().unwrap_or(0.0)
    }
}

/// Individual performances, the priority order and each agent's rank in it.
struct Ranking {
    /// `ip_i`, by agent id.
    ips: Vec<f64>,
    /// Active agents, highest priority first.
    order: Vec<usize>,
    /// Position in `order`, by agent id (`u16::MAX` when inactive).
    rank: Vec<u16>,
}

/// One blank directive per agent (inactive, presumed at its current resource).
fn reset_directives(cycle: u64, tau_s: f64, states: &[AgentState], out: &mut Vec<Directive>) {
    let n = states.len();
    out.clear();
    out.extend((0..n).map(|i| Directive {
        agent: AgentId(i as u16),
        cycle,
        tau_s,
        current_resource: states[i].resource,
        presumed_resource: states[i].resource,
        ..Default::default()
    }));
}

/// Marks agent `i` active with its rank and `ip_i`, and fills its `HP_i`:
/// higher-priority neighbours, the nearest when they do not all fit, sent in
/// priority order.
fn fill_hp(
    inp: &Inputs,
    ranking: &Ranking,
    p: &PlanningParams,
    i: usize,
    near: &mut Vec<(f64, usize)>,
    d: &mut Directive,
    stats: &mut UpdateStats,
) {
    let Inputs { states, specs, .. } = *inp;
    let rank = &ranking.rank;
    let pi = states[i].position;
    // HP_i, nearest first when they do not all fit; sent in priority order.
    near.clear();
    for &j in &ranking.order[..rank[i] as usize] {
        if are_neighbours(&states[i], &states[j], p) {
            near.push((pi.dist(states[j].position), j));
        }
    }
    if near.len() > MAX_NEIGHBOURS {
        near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        d.hp_dropped = (near.len() - MAX_NEIGHBOURS) as u16;
        d.hp_dropped_nearest_m = near[MAX_NEIGHBOURS].0;
        stats.neighbours_dropped += near.len() - MAX_NEIGHBOURS;
        near.truncate(MAX_NEIGHBOURS);
        near.sort_by_key(|&(_, j)| rank[j]);
    }
    d.active = 1;
    d.rank = rank[i];
    d.ip = ranking.ips[i];
    for &(_, j) in near.iter() {
        d.hp.push(HpEntry {
            reserved: [0; 5],
            agent: AgentId(j as u16),
            resource: states[j].resource,
            opt_s: specs[j].opt_at(states[j].resource).unwrap_or(0.0),
        });
    }
    stats.max_hp = stats.max_hp.max(d.hp.len());
}

/// Conflict degree: 1 + the other agents in conflict at overlapping times,
/// for each conflict of one candidate.
fn conflict_degrees(group: &mut [Conflict]) {
    for a in 0..group.len() {
        let ia = Interval {
            from_s: group[a].from_s,
            to_s: group[a].to_s,
        };
        let mut others: Vec<AgentId> = Vec::new();
        for c in group.iter() {
            let ic = Interval {
                from_s: c.from_s,
                to_s: c.to_s,
            };
            if c.other != group[a].other && ia.overlaps(&ic) && !others.contains(&c.other) {
                others.push(c.other);
            }
        }
        group[a].degree = 1 + others.len() as u32;
    }
}

#[cfg(test)]
mod tests;
