//! The run's report: `summary.json`, `timings.csv`, `trajectories.csv` and the
//! human summary printed at the end.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

use anyhow::Context;
use serde::Serialize;

use crate::metrics::{percentiles, Encounter, Percentiles};
use crate::run::{Ending, ResourceChange, RunRecord};
pub use crate::tally::{Load, Tally};
use scenario::config::Scenario;

#[derive(Debug, Clone, Serialize)]
pub struct AgentSummary {
    pub agent: u16,
    pub released_s: Option<f64>,
    pub due_s: f64,
    pub ideal_completion_s: Option<f64>,
    pub arrival_s: Option<f64>,
    pub completion_s: Option<f64>,
    pub p_percent: Option<f64>,
    pub late: bool,
    pub first_resource: Option<String>,
    pub final_resource: Option<String>,
    /// Resources numbered from 1, as everywhere in the reports.
    pub resource_changes: Vec<ResourceChange>,
    /// Time navigating without moving, s, and seen stalled by the
    /// supervisor, s (docs/liveness.md).
    pub stood_still_s: f64,
    pub stalled_s: f64,
    /// Yields it was given.
    pub yields: u32,
}

#[derive(Debug, Clone, Serialize)]
pub struct FailedAgent {
    pub agent: u16,
    pub cycle: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// [`crate::provenance::SCHEMA_VERSION`].
    pub schema_version: u32,
    pub scenario: String,
    pub engine: String,
    pub clock: String,
    pub solver: String,
    /// Cores and scheduler of the processes (`[runtime]`; "" when the OS
    /// chooses, and always with the in-process engine).
    pub placement: String,
    pub agents: usize,
    pub seed: u64,
    pub cycles: usize,
    pub simulated_s: f64,
    pub ending: Ending,
    pub t_c_ms: f64,
    pub completed: usize,
    pub late: usize,
    pub p_percent_mean: Option<f64>,
    pub p_percent_min: Option<f64>,
    pub p_percent_max: Option<f64>,
    pub p_percent_per_agent: Vec<Option<f64>>,
    pub collisions: usize,
    pub collision_pairs: Vec<Encounter>,
    pub min_separation_m: Option<f64>,
    pub d_safe_m: f64,
    /// Pairs that came within `d_safe + near_miss_margin_m` (collisions included).
    pub near_misses: usize,
    pub near_miss_margin_m: f64,
    /// The least distance of a navigating agent to an obstacle's edge, m.
    pub min_obstacle_margin_m: Option<f64>,
    /// (agent, obstacle) pairs closer than the promised `d_safe / 2`.
    pub obstacle_violations: usize,
    /// The least distance of a navigating agent to the floor's boundary, m
    /// (negative: off the floor).
    pub min_floor_margin_m: Option<f64>,
    /// Agents that left the floor.
    pub floor_violations: usize,
    /// Entries that did not fit in directives over the run (docs/safety.md).
    pub conflicts_dropped: u64,
    pub neighbours_dropped: u64,
    pub bodies_dropped: u64,
    pub max_conflicts_step1: u32,
    pub max_neighbours_step2: u32,
    /// Step 1 compute time per agent per update, over the steps that searched
    /// (OPT1 solved); the others are counted in `step1_without_search`.
    pub step1_ms: Percentiles,
    /// Step 1s where every candidate's straight line was feasible: no search.
    pub step1_without_search: u64,
    /// Step 2 compute time, over the steps that searched (OPT2 solved).
    pub step2_ms: Percentiles,
    /// Step 2s that kept the presumed trajectory as it was: no search.
    pub step2_without_search: u64,
    pub supervisor_ms: Percentiles,
    pub cycle_ms: Percentiles,
    pub latency_us: Percentiles,
    /// A run split over hosts (`[[hosts]]`): the latencies of the messages
    /// that crossed hosts (ticks and directives to, finals from, agents on
    /// other hosts), us. The bridge moves a message's instants onto the
    /// receiving host's clock by the least-delay offset, so this is what a
    /// message took beyond the least one-way delay, whatever the clocks.
    pub latency_remote_us: Percentiles,
    /// The network round trip from the orchestrator's host to the others,
    /// measured on its own clock by the bridges' echo, us.
    pub network_round_trip_us: Percentiles,
    pub deadline_misses: u64,
    /// Agent steps (step 1 or 2) that missed their deadline (realtime clock).
    pub step_deadline_misses: u64,
    pub fits_t_c: bool,
    /// Stalls, deadlocks and yields, and why the run did not complete
    /// (docs/liveness.md).
    pub liveness: crate::liveness::LivenessSummary,
    /// How many agents the run really planned for at once.
    pub load: Load,
    pub safety_stops: u64,
    pub max_violation_m: f64,
    pub invalid_messages: u64,
    pub failed_agents: Vec<FailedAgent>,
    /// Faults injected with `--inject` (docs/reliability.md) and carried out.
    pub injected: Vec<String>,
    /// Faults given with `--inject` that did not happen (their update never
    /// came, or their target had already exited).
    pub injected_not_done: Vec<String>,
    pub trajectory_digest: String,
    pub chosen_resource_per_agent: Vec<Option<String>>,
    pub per_agent: Vec<AgentSummary>,
    pub warnings: Vec<String>,
    /// Machine, build, command line and config of the run.
    pub provenance: crate::provenance::Provenance,
    /// The run log's size and the time writing it took (`None`: `--no-log`).
    pub run_log: Option<Cost>,
    /// A shift's production metrics (`None`: one operation per agent; then
    /// `per_agent` is each agent's job; in a shift it is its latest leg).
    pub production: Option<factory::production::ProductionSummary>,
    /// Process engine: spawn to every process ready and configured, ms.
    pub startup_ms: Option<f64>,
}

/// What writing the log took, for summary.json (`run_log`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Cost {
    pub bytes: u64,
    pub records: u64,
    /// Encoding and writing, summed over the run, ms.
    pub write_ms: f64,
    /// Bytes per agent per update.
    pub bytes_per_agent_update: f64,
}

/// Each agent's line of the summary, and its P% (25).
fn per_agent(sc: &Scenario, rec: &RunRecord) -> (Vec<AgentSummary>, Vec<Option<f64>>) {
    let n = rec.fleet.specs.len();
    let name = |r: shared_types::ResourceId| sc.resource_name(r).to_string();
    let mut per_agent = Vec::with_capacity(n);
    let mut ps = Vec::with_capacity(n);
    for (i, s) in rec.fleet.specs.iter().enumerate() {
        let ct = rec.completion_s[i];
        let p = match (ct, rec.ideal_completion_s[i]) {
            // (25), with |odd - ct_bar| below so that lateness is always negative
            // even when the due date was out of reach from the start.
            (Some(ct), Some(bar)) if (s.due_s - bar).abs() > 1e-12 => {
                Some(100.0 * (s.due_s - ct) / (s.due_s - bar).abs())
            }
            _ => None,
        };
        ps.push(p);
        per_agent.push(AgentSummary {
            agent: i as u16 + 1,
            released_s: rec.release_s[i],
            due_s: s.due_s,
            ideal_completion_s: rec.ideal_completion_s[i],
            arrival_s: rec.arrival_s[i],
            completion_s: ct,
            p_percent: p,
            late: ct.is_some_and(|c| c > s.due_s),
            first_resource: rec.first_resource[i].map(name),
            final_resource: rec.final_resource[i].map(name),
            resource_changes: rec.resource_changes[i]
                .iter()
                .map(|c| ResourceChange {
                    from: c.from + 1,
                    to: c.to + 1,
                    ..*c
                })
                .collect(),
            stood_still_s: rec.liveness.stood_still_s.get(i).copied().unwrap_or(0.0),
            stalled_s: rec.liveness.stalled_s.get(i).copied().unwrap_or(0.0),
            yields: rec.liveness.yields.get(i).map_or(0, |y| y.iter().sum()),
        });
    }
    (per_agent, ps)
}

/// The liveness summary of `rec`: who did not complete (a run stopped by a
/// signal or by a lost supervisor is not judged).
fn liveness_of(sc: &Scenario, rec: &RunRecord) -> crate::liveness::LivenessSummary {
    let judged = matches!(rec.ending, Ending::Done | Ending::TimeLimit);
    let failed = |i: usize| rec.failed.iter().any(|&(a, _)| a.index() == i);
    let not_done: Vec<usize> = match &rec.production {
        Some(_) => Vec::new(),
        None => (0..rec.fleet.specs.len())
            .filter(|&i| judged && rec.completion_s[i].is_none() && !failed(i))
            .collect(),
    };
    let released: Vec<bool> = rec.release_s.iter().map(|r| r.is_some()).collect();
    let changes: Vec<usize> = rec.resource_changes.iter().map(Vec::len).collect();
    // A dead agent within reach of where the agent last stood.
    let reach = sc.params.d_safe_m + supervisor::liveness::BLOCK_GAP_M;
    let last_at = |i: usize| {
        rec.cycles.last().and_then(|c| {
            c.agents
                .iter()
                .find(|a| a.agent.index() == i)
                .map(|a| a.state_after.position)
        })
    };
    // The dead among the agents at rest (the others are parked).
    let dead: Vec<shared_types::Vec2> = rec
        .cycles
        .last()
        .map(|c| {
            c.resting
                .iter()
                .filter(|(a, _)| rec.failed.iter().any(|(f, _)| f == a))
                .map(|&(_, q)| q)
                .collect()
        })
        .unwrap_or_default();
    let dead_near = |i: usize| last_at(i).is_some_and(|p| dead.iter().any(|q| q.dist(p) < reach));
    // No way to any candidate past the obstacles and the dead, keeping the
    // clearances every plan keeps (docs/liveness.md, "What a run proves
    // impossible"); an agent never released is judged from its start.
    let p = &sc.params;
    let half = p.d_safe_m / 2.0;
    let mut discs: Vec<(shared_types::Vec2, f64)> = sc
        .obstacles
        .iter()
        .map(|o| (o.center, o.radius_m + half + p.xi_m))
        .collect();
    discs.extend(dead.iter().map(|&q| (q, p.d_safe_m)));
    let inset = shared_types::Vec2::new(half, half);
    let reach = (!dead.is_empty() && !not_done.is_empty())
        .then(|| {
            shared_types::roadmap::Reach::new(p.floor_min + inset, p.floor_max - inset, &discs)
        })
        .flatten();
    let no_way = |i: usize| {
        let (Some(spec), Some(reach)) = (rec.fleet.specs.get(i), &reach) else {
            return false;
        };
        let from = last_at(i).unwrap_or(spec.start);
        spec.candidates.iter().all(|c| {
            sc.resources
                .get(c.index())
                .is_some_and(|r| reach.apart(from, r.input))
        })
    };
    let mut s = crate::liveness::summarize(
        &rec.liveness,
        &not_done,
        &released,
        &changes,
        &dead_near,
        &no_way,
    );
    if let (Some(p), true) = (&rec.production, judged) {
        let (delivered, total) = p.delivered();
        if delivered < total && rec.ending == Ending::TimeLimit {
            s.incomplete = Some(crate::liveness::Incomplete {
                reason: "time_limit",
                agents: Vec::new(),
                stalled: Vec::new(),
                impossible: Vec::new(),
                text: format!("{} of {total} products not delivered", total - delivered),
            });
        }
    }
    s
}

/// Everything the summary says, computed from the record.
pub fn summarize(
    sc: &Scenario,
    rec: &RunRecord,
    engine: &str,
    clock: &str,
    seed: u64,
    deadline_misses_engine: u64,
) -> Summary {
    let n = rec.fleet.specs.len();
    let name = |r: shared_types::ResourceId| sc.resource_name(r).to_string();
    let (per_agent, ps) = per_agent(sc, rec);
    let done: Vec<f64> = ps.iter().flatten().copied().collect();
    let mean = (!done.is_empty()).then(|| done.iter().sum::<f64>() / done.len() as f64);
    let t = &rec.tally;
    let (s1, s2, sup, cyc) = (&t.step1_us, &t.step2_us, &t.supervisor_us, &t.cycle_us);
    let (maxc, maxn, safety_stops, misses) =
        (t.max_conflicts, t.max_neighbours, t.safety_stops, t.misses);
    let (step_misses, max_violation) = (t.step_misses, t.max_violation_m);
    // Lockstep: updates that took longer than T_c. Realtime: also every agent
    // step that missed its deadline (the agent kept its previous trajectory).
    let deadline_misses = misses + step_misses + deadline_misses_engine;
    Summary {
        schema_version: crate::provenance::SCHEMA_VERSION,
        scenario: sc.name.clone(),
        engine: engine.to_string(),
        clock: clock.to_string(),
        solver: sc.solver_name.clone(),
        placement: match engine {
            "processes" => sc.runtime.placement.describe(),
            _ => String::new(),
        },
        agents: n,
        seed,
        cycles: t.updates as usize,
        simulated_s: t.updates as f64 * sc.params.t_c_s,
        ending: rec.ending,
        t_c_ms: sc.params.t_c_s * 1e3,
        completed: rec.completion_s.iter().flatten().count(),
        late: per_agent.iter().filter(|a| a.late).count(),
        p_percent_mean: mean,
        p_percent_min: done.iter().copied().reduce(f64::min),
        p_percent_max: done.iter().copied().reduce(f64::max),
        p_percent_per_agent: ps,
        collisions: rec.collisions.len(),
        // Agents numbered from 1, as everywhere in the reports.
        collision_pairs: rec
            .collisions
            .iter()
            .map(|e| Encounter {
                a: e.a + 1,
                b: e.b + 1,
                ..*e
            })
            .collect(),
        min_separation_m: rec.min_separation.map(|e| e.distance_m),
        d_safe_m: sc.params.d_safe_m,
        near_misses: rec.near_misses.len(),
        near_miss_margin_m: crate::run::NEAR_MISS_M,
        min_obstacle_margin_m: rec.min_obstacle_margin.map(|m| m.margin_m),
        obstacle_violations: rec.obstacle_violations.len(),
        min_floor_margin_m: rec.min_floor_margin.map(|m| m.margin_m),
        floor_violations: rec.floor_violations.len(),
        conflicts_dropped: rec.dropped.conflicts,
        neighbours_dropped: rec.dropped.neighbours,
        bodies_dropped: rec.dropped.bodies,
        max_conflicts_step1: maxc,
        max_neighbours_step2: maxn,
        step1_ms: percentiles(s1, 1e3),
        step1_without_search: t.step1_idle,
        step2_ms: percentiles(s2, 1e3),
        step2_without_search: t.step2_idle,
        supervisor_ms: percentiles(sup, 1e3),
        cycle_ms: percentiles(cyc, 1e3),
        latency_us: rec.latencies_us.percentiles(1.0),
        latency_remote_us: rec.remote_latencies_us.percentiles(1.0),
        network_round_trip_us: rec.round_trips_us.percentiles(1.0),
        deadline_misses,
        step_deadline_misses: step_misses,
        fits_t_c: deadline_misses == 0,
        liveness: liveness_of(sc, rec),
        load: Load {
            navigating_p50: t.navigating.percentiles(1.0).p50 as u32,
            ..t.load
        },
        safety_stops,
        max_violation_m: max_violation,
        invalid_messages: rec.invalid_messages,
        failed_agents: rec
            .failed
            .iter()
            .map(|&(a, c)| FailedAgent {
                agent: a.0 + 1,
                cycle: c,
            })
            .collect(),
        injected: Vec::new(),
        injected_not_done: Vec::new(),
        trajectory_digest: rec.digest.hex(),
        chosen_resource_per_agent: rec.final_resource.iter().map(|r| r.map(name)).collect(),
        per_agent,
        warnings: sc.warnings.clone(),
        provenance: crate::provenance::Provenance::here(&sc.source_toml),
        run_log: None,
        startup_ms: None,
        production: rec.production.as_ref().map(|p| {
            p.summary(
                sc,
                rec.tally.updates as f64 * sc.params.t_c_s,
                &rec.breakdowns,
            )
        }),
    }
}

/// The human summary.
pub fn human(s: &Summary) -> String {
    let mut o = String::new();
    human_outcome(&mut o, s);
    if let Some(p) = &s.production {
        human_production(&mut o, p);
    }
    human_timing(&mut o, s);
    human_table(&mut o, s);
    human_notes(&mut o, s);
    o
}

/// A shift's production: throughput, flow times, tardiness, utilization.
fn human_production(o: &mut String, p: &factory::production::ProductionSummary) {
    let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.0}"));
    let _ = writeln!(
        o,
        "shift {:.0} s: {} products released, {} delivered ({} in the shift, {} lost), throughput {:.1} / h, WIP mean {:.1} max {}",
        p.shift_s, p.released, p.delivered, p.delivered_in_shift, p.lost, p.throughput_per_h, p.wip_mean, p.wip_max
    );
    for t in &p.per_type {
        let _ = writeln!(
            o,
            "  {:<10} {:>3} of {:>3} delivered, flow mean {} / max {} s, tardiness mean {} / max {} s, earliness mean {} s, late {}, P% mean {}",
            t.name,
            t.delivered,
            t.released,
            f(t.flow_mean_s),
            f(t.flow_max_s),
            f(t.tardiness_mean_s),
            f(t.tardiness_max_s),
            f(t.earliness_mean_s),
            t.late,
            t.p_percent_mean.map_or("-".into(), |v| format!("{v:.1}")),
        );
    }
    let _ = writeln!(
        o,
        "  operations: {} legs, {} late, P% mean {} (min {})",
        p.legs,
        p.late_legs,
        p.p_percent_operations_mean
            .map_or("-".into(), |v| format!("{v:.1}")),
        p.p_percent_operations_min
            .map_or("-".into(), |v| format!("{v:.1}")),
    );
    let util: Vec<String> = p
        .utilization
        .iter()
        .map(|u| {
            let down = if u.down_s > 0.0 {
                format!(" (down {:.0} s)", u.down_s)
            } else {
                String::new()
            };
            format!("{} {:.0}%{down}", u.name, 100.0 * u.utilization)
        })
        .collect();
    let _ = writeln!(o, "  utilization: {}", util.join(", "));
}

/// What happened: the run, completion and P%, collisions and margins.
fn human_outcome(o: &mut String, s: &Summary) {
    let pct = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1}"));
    let _ = writeln!(
        o,
        "scenario {} | engine {} | clock {} | solver {} | {} agents | seed {}",
        s.scenario, s.engine, s.clock, s.solver, s.agents, s.seed
    );
    if !s.placement.is_empty() {
        let _ = writeln!(o, "placement: {}", s.placement);
    }
    let _ = writeln!(
        o,
        "{} updates ({:.1} s simulated), ended: {}",
        s.cycles,
        s.simulated_s,
        match s.ending {
            Ending::Done if s.production.is_some() => "shift over, every product delivered",
            Ending::Done => "all agents done",
            Ending::TimeLimit => "time limit reached",
            Ending::Interrupted => "interrupted",
            Ending::SupervisorLost => "the supervisor died, every agent stopped where it was",
            Ending::SharedMemoryLost => {
                "the run's shared memory vanished, every agent stopped where it was"
            }
        }
    );
    if s.production.is_none() {
        let _ = writeln!(
            o,
            "completed {}/{}, late {}, P% mean {} (min {}, max {})",
            s.completed,
            s.agents,
            s.late,
            pct(s.p_percent_mean),
            pct(s.p_percent_min),
            pct(s.p_percent_max)
        );
    }
    let l = &s.liveness;
    let total: u32 = l.yields.values().sum();
    if total > 0 || l.agents_stalled > 0 || l.incomplete.is_some() {
        let kinds: Vec<String> = l
            .yields
            .iter()
            .filter(|(_, &n)| n > 0)
            .map(|(k, n)| format!("{k} {n}"))
            .collect();
        let _ = writeln!(
            o,
            "liveness: {} agents stalled at some update, {} deadlocks resolved, {total} yields{}, longest standstill {:.1} s",
            l.agents_stalled,
            l.deadlocks_resolved,
            if kinds.is_empty() { String::new() } else { format!(" ({})", kinds.join(", ")) },
            l.stood_still_max_s
        );
    }
    if let Some(i) = &l.incomplete {
        let _ = writeln!(o, "NOT COMPLETE ({}): {}", i.reason, i.text);
    }
    let _ = writeln!(
        o,
        "collisions {}, min separation {} (d_safe {:.2} m), near misses {} (within {:.2} m)",
        s.collisions,
        s.min_separation_m
            .map_or("-".to_string(), |d| format!("{d:.3} m")),
        s.d_safe_m,
        s.near_misses,
        s.d_safe_m + s.near_miss_margin_m,
    );
    let m = |v: Option<f64>| v.map_or("-".to_string(), |d| format!("{d:.3} m"));
    let _ = writeln!(
        o,
        "obstacle margin min {} (promised {:.2} m), violations {}; floor margin min {}, exits {}",
        m(s.min_obstacle_margin_m),
        s.d_safe_m / 2.0,
        s.obstacle_violations,
        m(s.min_floor_margin_m),
        s.floor_violations,
    );
    if s.conflicts_dropped + s.neighbours_dropped + s.bodies_dropped > 0 {
        let _ = writeln!(
            o,
            "dropped from directives: {} conflicts, {} neighbours, {} bodies (docs/safety.md)",
            s.conflicts_dropped, s.neighbours_dropped, s.bodies_dropped
        );
    }
}

/// Timing: the steps, the supervisor, messages, and the verdict on `T_c`.
fn human_timing(o: &mut String, s: &Summary) {
    let p = |p: &Percentiles| {
        format!(
            "p50 {:.3} / p99 {:.3} / max {:.3} ms (n {})",
            p.p50, p.p99, p.max, p.n
        )
    };
    if let Some(ms) = s.startup_ms {
        let _ = writeln!(
            o,
            "startup {:.2} s: {} processes spawned, ready and configured",
            ms / 1e3,
            s.agents + 1
        );
    }
    let _ = writeln!(
        o,
        "step 1 per agent per update, searches: {} (max {} conflicts); {} without search",
        p(&s.step1_ms),
        s.max_conflicts_step1,
        s.step1_without_search
    );
    let _ = writeln!(
        o,
        "step 2 per agent per update, searches: {} (max {} neighbours); {} without search",
        p(&s.step2_ms),
        s.max_neighbours_step2,
        s.step2_without_search
    );
    let l = &s.load;
    let _ = writeln!(
        o,
        "load: at most {} of {} agents navigating at once (median {}), at most {} searching in step 1, {} in step 2",
        l.navigating_peak, s.agents, l.navigating_p50, l.searching_step1_peak, l.searching_step2_peak
    );
    let _ = writeln!(o, "supervisor {}", p(&s.supervisor_ms));
    if s.latency_us.n > 0 {
        let _ = writeln!(
            o,
            "message latency p50 {:.0} / p99 {:.0} / max {:.0} us (n {})",
            s.latency_us.p50, s.latency_us.p99, s.latency_us.max, s.latency_us.n
        );
    }
    if s.network_round_trip_us.n > 0 {
        let (l, r) = (&s.latency_remote_us, &s.network_round_trip_us);
        let _ = writeln!(
            o,
            "across hosts: message latency p50 {:.0} / p99 {:.0} / max {:.0} us (n {}); network round trip p50 {:.0} / p99 {:.0} / max {:.0} us (n {})",
            l.p50, l.p99, l.max, l.n, r.p50, r.p99, r.max, r.n
        );
    }
    let _ = writeln!(
        o,
        "fits T_c = {:.0} ms: {}, cycle p50 {:.3} / p99 {:.3} / max {:.3} ms, {} misses in {} cycles",
        s.t_c_ms,
        if s.fits_t_c { "yes" } else { "NO" },
        s.cycle_ms.p50,
        s.cycle_ms.p99,
        s.cycle_ms.max,
        s.deadline_misses,
        s.cycles
    );
}

/// Table IV of the paper, for small fleets.
fn human_table(o: &mut String, s: &Summary) {
    if s.per_agent.len() <= 12 {
        // Table IV of the paper: final (arrival) time, completion time, due date.
        let _ = writeln!(
            o,
            "agent  resource  released    final  completion      due      P%"
        );
        let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
        for a in &s.per_agent {
            let _ = writeln!(
                o,
                "A{:<5} {:<9} {:>8} {:>8} {:>11} {:>8.2} {:>7}{}",
                a.agent,
                a.final_resource.as_deref().unwrap_or("-"),
                f(a.released_s),
                f(a.arrival_s),
                f(a.completion_s),
                a.due_s,
                a.p_percent.map_or("-".to_string(), |p| format!("{p:.1}")),
                if a.resource_changes.is_empty() {
                    String::new()
                } else {
                    format!("  ({} resource changes)", a.resource_changes.len())
                }
            );
        }
    }
}

/// Safety stops, failures, injected faults, warnings.
fn human_notes(o: &mut String, s: &Summary) {
    if s.safety_stops > 0 {
        let _ = writeln!(
            o,
            "safety stops (a plan the safety gate could not prove; the agent stopped for the period): {}",
            s.safety_stops
        );
    }
    for f in &s.failed_agents {
        let _ = writeln!(o, "FAILED: agent A{} at update {}", f.agent, f.cycle);
    }
    if !s.injected.is_empty() {
        let _ = writeln!(
            o,
            "injected: {}; invalid messages dropped: {}, step deadline misses: {}",
            s.injected.join(" "),
            s.invalid_messages,
            s.step_deadline_misses
        );
    }
    if !s.injected_not_done.is_empty() {
        let _ = writeln!(
            o,
            "not carried out (the run ended first, or the target had already exited): {}",
            s.injected_not_done.join(" ")
        );
    }
    for w in &s.warnings {
        let _ = writeln!(o, "warning: {w}");
    }
}

/// Writes `summary.json`, `timings.csv` (a row per agent per update),
/// `cycles.csv` (a row per update) and `trajectories.csv` into `dir`.
pub fn write_all(dir: &Path, s: &Summary, rec: &RunRecord) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let json = serde_json::to_string_pretty(s).context("serializing the summary")?;
    std::fs::write(dir.join("summary.json"), json + "\n")
        .with_context(|| format!("writing {}", dir.join("summary.json").display()))?;
    if let Some(p) = &rec.production {
        p.write_csvs(dir)?;
    }
    match rec.streamed {
        // Written as the run went.
        true => Ok(()),
        false => write_csvs(dir, rec),
    }
}

/// Writes `timings.csv`, `cycles.csv` and `trajectories.csv` of `rec` into
/// `dir` (also `orchestrator replay`, from a run log).
pub fn write_csvs(dir: &Path, rec: &RunRecord) -> anyhow::Result<()> {
    let mut w = CsvStreams::create(dir, rec.t_c_s)?;
    for (k, c) in rec.cycles.iter().enumerate() {
        let t_next = rec
            .cycles
            .get(k + 1)
            .map_or(c.tau_s + rec.t_c_s, |x| x.tau_s);
        w.push(c, t_next)?;
    }
    w.finish()
}

/// `timings.csv`, `cycles.csv` and `trajectories.csv` as they are written, a
/// row (or rows) per update: at the end of a run, or as it goes (a shift).
pub struct CsvStreams {
    timings: std::io::BufWriter<std::fs::File>,
    cycles: std::io::BufWriter<std::fs::File>,
    trajectories: std::io::BufWriter<std::fs::File>,
    t_c_us: u64,
    /// The first write that failed (the run goes on; its summary warns).
    pub error: Option<String>,
}

impl CsvStreams {
    pub fn create(dir: &Path, t_c_s: f64) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let open = |name: &str| -> anyhow::Result<std::io::BufWriter<std::fs::File>> {
            let path = dir.join(name);
            Ok(std::io::BufWriter::new(
                std::fs::File::create(&path)
                    .with_context(|| format!("creating {}", path.display()))?,
            ))
        };
        let mut w = Self {
            timings: open("timings.csv")?,
            cycles: open("cycles.csv")?,
            trajectories: open("trajectories.csv")?,
            t_c_us: (t_c_s * 1e6).round() as u64,
            error: None,
        };
        writeln!(w.timings, "cycle,tau_s,agent,step1_ms,step2_ms,supervisor_ms,cycle_ms,sch,conflicts,neighbours,resource,violation_m,stopped,missed_step1,missed_step2,searched_step1,searched_step2")?;
        writeln!(
            w.cycles,
            "cycle,tau_s,cycle_ms,supervisor_ms,agents,over_t_c"
        )?;
        writeln!(w.trajectories, "t_s,agent,x_m,y_m,resource")?;
        Ok(w)
    }

    /// The rows of update `c`, whose period ends at `t_next`.
    pub fn push(&mut self, c: &crate::run::CycleRecord, t_next: f64) -> anyhow::Result<()> {
        let f = &mut self.timings;
        for a in &c.agents {
            writeln!(
                f,
                "{},{:.3},{},{:.3},{:.3},{:.3},{:.3},{},{},{},{},{:.4},{},{},{},{},{}",
                c.cycle,
                c.tau_s,
                a.agent.0 + 1,
                a.step1_us as f64 / 1e3,
                a.step2_us as f64 / 1e3,
                c.supervisor_us as f64 / 1e3,
                c.cycle_us as f64 / 1e3,
                a.sch as u8,
                a.conflicts,
                a.neighbours,
                a.resource.0 + 1,
                a.violation,
                a.stopped as u8,
                a.missed_step1 as u8,
                a.missed_step2 as u8,
                a.searched_step1 as u8,
                a.searched_step2 as u8
            )?;
        }
        writeln!(
            self.cycles,
            "{},{:.3},{:.3},{:.3},{},{}",
            c.cycle,
            c.tau_s,
            c.cycle_us as f64 / 1e3,
            c.supervisor_us as f64 / 1e3,
            c.agents.len(),
            (c.cycle_us > self.t_c_us) as u8
        )?;
        let f = &mut self.trajectories;
        for (t, a, q) in crate::run::samples_of(c, t_next, 0.1) {
            writeln!(
                f,
                "{:.2},{},{:.4},{:.4},{}",
                t,
                a.agent.0 + 1,
                q.x,
                q.y,
                a.resource.0 + 1
            )?;
        }
        // Each update reaches the files as it is recorded, as run.bin's
        // record does: a kill -9 loses at most the update in flight.
        self.timings.flush()?;
        self.cycles.flush()?;
        self.trajectories.flush()?;
        Ok(())
    }

    /// [`CsvStreams::push`] as a run goes: the first error is kept, and
    /// nothing more is written.
    pub fn push_logged(&mut self, c: &crate::run::CycleRecord, t_next: f64) {
        if self.error.is_none() {
            if let Err(e) = self.push(c, t_next) {
                self.error = Some(format!("{e:#}"));
            }
        }
    }

    pub fn finish(mut self) -> anyhow::Result<()> {
        self.timings.flush()?;
        self.cycles.flush()?;
        self.trajectories.flush()?;
        Ok(())
    }
}
