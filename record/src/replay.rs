//! `orchestrator replay RUN_DIR`: the run re-checked from its log's exact
//! splines, independently of the checks the run made: every pair of executed
//! segments of every update (no pruning by boxes), sampled every 5 ms and
//! refined by golden section; the speed of every executed trajectory; obstacle
//! and floor margins. It says whether its answers agree with the run's
//! summary.json (`min_separation_m` within 1 mm, the same collisions).

use std::fmt::Write as _;
use std::path::Path;

use shared_types::{Trajectory, Vec2};

use crate::runlog::{Log, UpdateRec};

/// Sampling step of the re-check, s.
const DT_S: f64 = 0.005;
/// Agreement with the run's own minimum separation, m.
pub const AGREE_M: f64 = 1e-3;

/// The closest a pair came.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Approach {
    pub a: u16,
    pub b: u16,
    pub distance_m: f64,
    pub at_s: f64,
}

/// What the re-check found.
#[derive(Debug, Clone, Default)]
pub struct Recheck {
    pub updates: usize,
    pub segments: usize,
    /// The least separation of any two agents within reach (`r_com`, at least
    /// 2 `d_safe`) of each other, as the run counts it.
    pub min_separation: Option<Approach>,
    /// The closest approach of each pair closer than `d_safe`.
    pub collisions: Vec<Approach>,
    pub max_speed_mps: f64,
    pub speed_violations: usize,
    pub min_obstacle_margin_m: Option<f64>,
    pub obstacle_violations: usize,
    pub min_floor_margin_m: Option<f64>,
    pub floor_violations: usize,
}

impl Recheck {
    pub fn is_safe(&self) -> bool {
        self.collisions.is_empty()
            && self.speed_violations == 0
            && self.obstacle_violations == 0
            && self.floor_violations == 0
    }
}

/// One executed piece: agent, trajectory, interval.
struct Piece {
    agent: u16,
    tr: Trajectory,
    from: f64,
    to: f64,
}

fn pieces(u: &UpdateRec, t_c_s: f64) -> Vec<Piece> {
    let mut v: Vec<Piece> = u
        .agents
        .iter()
        .filter_map(|a| {
            let [from, to] = a.executed?;
            Some(Piece {
                agent: a.agent,
                tr: a.final_trajectory.trajectory()?,
                from,
                to,
            })
        })
        .collect();
    for &(agent, q) in &u.resting {
        v.push(Piece {
            agent,
            tr: Trajectory::hold(Vec2::new(q[0], q[1]), u.tau_s),
            from: u.tau_s,
            to: u.tau_s + t_c_s,
        });
    }
    v
}

/// The least of `f` over `[a, b]`: samples every `DT_S`, then golden section
/// around the least sample.
fn least(a: f64, b: f64, f: impl Fn(f64) -> f64) -> (f64, f64) {
    let steps = (((b - a) / DT_S).ceil() as usize).max(1);
    let h = (b - a) / steps as f64;
    let (mut tk, mut fk) = (a, f(a));
    for k in 1..=steps {
        let t = if k == steps { b } else { a + k as f64 * h };
        let v = f(t);
        if v < fk {
            (tk, fk) = (t, v);
        }
    }
    let (mut lo, mut hi) = ((tk - h).max(a), (tk + h).min(b));
    let g = 0.618_033_988_749_895;
    for _ in 0..40 {
        let (m1, m2) = (hi - g * (hi - lo), lo + g * (hi - lo));
        if f(m1) < f(m2) {
            hi = m2;
        } else {
            lo = m1;
        }
    }
    let t = 0.5 * (lo + hi);
    let v = f(t);
    if v < fk {
        (t, v)
    } else {
        (tk, fk)
    }
}

/// Re-checks every update of `log`.
pub fn recheck(log: &Log) -> Recheck {
    let h = &log.header;
    let reach = h.r_com_m.max(2.0 * h.d_safe_m);
    let mut r = Recheck {
        updates: log.updates.len(),
        ..Recheck::default()
    };
    let lo = Vec2::new(h.floor_min[0], h.floor_min[1]);
    let hi = Vec2::new(h.floor_max[0], h.floor_max[1]);
    for u in &log.updates {
        let ps = pieces(u, h.t_c_s);
        r.segments += ps.len();
        for p in &ps {
            let speed = least(p.from, p.to, |t| -p.tr.velocity(t).norm()).1;
            r.max_speed_mps = r.max_speed_mps.max(-speed);
            if -speed > h.v_max_mps * (1.0 + 1e-6) {
                r.speed_violations += 1;
            }
            for o in &h.obstacles {
                let c = Vec2::new(o.center[0], o.center[1]);
                let m = least(p.from, p.to, |t| p.tr.position(t).dist(c)).1 - o.radius_m;
                r.min_obstacle_margin_m = Some(r.min_obstacle_margin_m.map_or(m, |x| x.min(m)));
                if m < h.d_safe_m / 2.0 - shared_types::ROUNDING_M {
                    r.obstacle_violations += 1;
                }
            }
            let edge = |t: f64| {
                let q = p.tr.position(t);
                (q.x - lo.x).min(hi.x - q.x).min(q.y - lo.y).min(hi.y - q.y)
            };
            let m = least(p.from, p.to, edge).1;
            r.min_floor_margin_m = Some(r.min_floor_margin_m.map_or(m, |x| x.min(m)));
            if m < -shared_types::ROUNDING_M {
                r.floor_violations += 1;
            }
        }
        for i in 0..ps.len() {
            for j in i + 1..ps.len() {
                let (p, q) = (&ps[i], &ps[j]);
                let (a, b) = (p.from.max(q.from), p.to.min(q.to));
                if b < a {
                    continue;
                }
                let (t, d) = least(a, b, |t| p.tr.position(t).dist(q.tr.position(t)));
                let (x, y) = (p.agent.min(q.agent), p.agent.max(q.agent));
                let e = Approach {
                    a: x,
                    b: y,
                    distance_m: d,
                    at_s: t,
                };
                if d < reach && r.min_separation.is_none_or(|m| d < m.distance_m) {
                    r.min_separation = Some(e);
                }
                if d < h.d_safe_m - shared_types::ROUNDING_M {
                    match r.collisions.iter_mut().find(|c| c.a == x && c.b == y) {
                        Some(c) if c.distance_m <= d => {}
                        Some(c) => *c = e,
                        None => r.collisions.push(e),
                    }
                }
            }
        }
    }
    r
}

/// What the run's summary.json said, when there is one.
#[derive(Debug, Clone, Copy)]
pub struct Said {
    pub min_separation_m: Option<f64>,
    pub collisions: usize,
}

/// The summary.json beside a log in `run_dir`: `None` when there is none,
/// an error when there is one that is not a run's summary.
pub fn said(run_dir: &Path) -> Result<Option<Said>, String> {
    let path = run_dir.join("summary.json");
    if std::fs::symlink_metadata(&path).is_err() {
        return Ok(None);
    }
    let fail = |e: String| format!("{}: {e}", path.display());
    let bytes =
        scenario::files::read_regular(&path, MAX_SUMMARY_BYTES, "a run summary").map_err(fail)?;
    let v: serde_json::Value =
        serde_json::from_slice(&bytes).map_err(|e| fail(format!("not JSON ({e})")))?;
    let collisions = v["collisions"]
        .as_u64()
        .ok_or_else(|| fail("no collision count: not a run summary".into()))?;
    Ok(Some(Said {
        min_separation_m: v["min_separation_m"].as_f64(),
        collisions: collisions as usize,
    }))
}

/// Largest summary.json read, bytes.
const MAX_SUMMARY_BYTES: u64 = 64 << 20;

/// Whether the re-check agrees with what the run said.
pub fn agrees(r: &Recheck, s: &Said) -> bool {
    let sep = match (r.min_separation, s.min_separation_m) {
        (Some(m), Some(x)) => (m.distance_m - x).abs() <= AGREE_M,
        (None, None) => true,
        _ => false,
    };
    sep && r.collisions.len() == s.collisions
}

/// The human report of a replay.
pub fn report(log: &Log, r: &Recheck, said: Option<&Said>) -> String {
    let mut o = String::new();
    let h = &log.header;
    let _ = writeln!(
        o,
        "run log: scenario {} | engine {} | clock {} | solver {} | {} agents | seed {}",
        h.scenario,
        h.engine,
        h.clock,
        h.solver,
        h.specs.len(),
        h.seed
    );
    let _ = match (&log.stopped, &log.end) {
        (Some((at, why)), _) => writeln!(
            o,
            "read {} updates, then stopped at byte {at}: {why} (the run's last records are missing)",
            log.updates.len()
        ),
        (None, Some(e)) => writeln!(
            o,
            "read {} updates, complete (ended: {})",
            log.updates.len(),
            e.ending
        ),
        (None, None) => writeln!(
            o,
            "read {} updates; the log has no end record (the run did not end in order)",
            log.updates.len()
        ),
    };
    let sep = r.min_separation.map_or("-".to_string(), |m| {
        format!(
            "{:.4} m (A{} and A{} at {:.2} s)",
            m.distance_m, m.a, m.b, m.at_s
        )
    });
    let _ = writeln!(
        o,
        "re-checked from the exact splines ({} segments, every pair, every {} ms): min separation {sep}, {} collisions (d_safe {:.2} m)",
        r.segments,
        DT_S * 1e3,
        r.collisions.len(),
        h.d_safe_m
    );
    for c in &r.collisions {
        let _ = writeln!(
            o,
            "  collision: A{} and A{} at {:.2} s, {:.4} m",
            c.a, c.b, c.at_s, c.distance_m
        );
    }
    let m = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3} m"));
    let _ = writeln!(
        o,
        "speed max {:.4} m/s (v_max {}; {} over), obstacle margin min {} ({} under d_safe/2), floor margin min {} ({} off the floor)",
        r.max_speed_mps,
        h.v_max_mps,
        r.speed_violations,
        m(r.min_obstacle_margin_m),
        r.obstacle_violations,
        m(r.min_floor_margin_m),
        r.floor_violations
    );
    if let Some(e) = &log.end {
        for (cycle, f) in &e.faults {
            let _ = writeln!(o, "fault injected at update {cycle}: {f}");
        }
    }
    let _ = match said {
        None => writeln!(o, "no summary.json beside the log: nothing to compare with"),
        Some(s) => writeln!(
            o,
            "the run said: min separation {}, {} collisions: {}",
            m(s.min_separation_m),
            s.collisions,
            if agrees(r, s) {
                format!("the re-check agrees (within {} mm)", AGREE_M * 1e3)
            } else {
                "the re-check DISAGREES".to_string()
            }
        ),
    };
    o
}

/// A job spec again from the log's (1-based) record.
fn spec_of(s: &crate::runlog::SpecRec) -> shared_types::JobSpec {
    use shared_types::{AgentId, FixedVec, JobSpec, ResourceId};
    let mut candidates = FixedVec::default();
    let mut opt_s = [0.0; shared_types::MAX_CANDIDATES];
    for (k, (&c, &o)) in s.candidates.iter().zip(&s.opt_s).enumerate() {
        candidates.push(ResourceId(c.saturating_sub(1)));
        if let Some(x) = opt_s.get_mut(k) {
            *x = o;
        }
    }
    JobSpec {
        reserved: [0; 6],
        reserved_2: [0; 4],
        agent: AgentId(s.agent.saturating_sub(1)),
        start: Vec2::new(s.start[0], s.start[1]),
        t_init_s: s.t_init_s,
        due_s: s.due_s,
        candidates,
        opt_s,
    }
}

/// An agent's report again from the log's record of one update.
fn report_of(
    i: usize,
    a: &crate::runlog::AgentRec,
    trajectory: shared_types::Trajectory,
    before: shared_types::ResourceId,
    after: shared_types::ResourceId,
) -> engines::engine::AgentReport {
    use shared_types::AgentId;
    engines::engine::AgentReport {
        agent: AgentId(i as u16),
        trajectory,
        resource_before: before,
        resource: after,
        sch: a.sch,
        conflicts: a.n_conflicts,
        neighbours: a.n_neighbours,
        step1_us: a.step1_us,
        step2_us: a.step2_us,
        step1_start_ns: a.step1_start_ns,
        step2_start_ns: a.step2_start_ns,
        searched_step1: a.searched_step1,
        searched_step2: a.searched_step2,
        violation: a.violation_m,
        stopped: a.stopped,
        missed_step1: a.missed_step1,
        missed_step2: a.missed_step2,
        arrival_s: a.arrival_s,
        state_after: shared_types::AgentState::default(),
    }
}

/// The scenario and the record of a run again, from its log: what the CSVs
/// and figures are drawn from (the safety checks of the run are not redone
/// here: [`recheck`] does its own).
pub fn rebuild(log: &Log) -> anyhow::Result<(scenario::config::Scenario, crate::run::RunRecord)> {
    use shared_types::{AgentId, ResourceId};
    let h = &log.header;
    let mut sc = scenario::config::parse_with(&h.config_toml, &h.scenario, &[])
        .map_err(|e| anyhow::anyhow!("the log's config: {e}"))?;
    if sc.agent_count() != h.specs.len() {
        sc = sc
            .with_agents(h.specs.len())
            .map_err(|e| anyhow::anyhow!("the log's config: {e}"))?;
    }
    sc.solver_name = h.solver.clone();
    let specs = h.specs.iter().map(spec_of).collect();
    let fleet = factory::specs::Fleet {
        specs,
        initial_wait_s: h.initial_wait_s.clone(),
        seed: h.seed,
    };
    let mut rec = crate::run::RunRecord::new(&fleet, h.t_c_s);
    let n = fleet.specs.len();
    for u in &log.updates {
        let mut agents = Vec::with_capacity(u.agents.len());
        for a in &u.agents {
            let i = usize::from(a.agent.saturating_sub(1));
            let Some(trajectory) = a.final_trajectory.trajectory() else {
                continue;
            };
            if i >= n {
                continue;
            }
            let (before, after) = (
                ResourceId(a.resource_before - 1),
                ResourceId(a.resource - 1),
            );
            rec.first_resource[i].get_or_insert(before);
            if before != after {
                rec.resource_changes[i].push(crate::run::ResourceChange {
                    cycle: u.cycle,
                    tau_s: u.tau_s,
                    from: before.0,
                    to: after.0,
                });
            }
            rec.final_resource[i] = Some(after);
            if a.arrival_s.is_some() {
                rec.arrival_s[i] = a.arrival_s;
            }
            agents.push(report_of(i, a, trajectory, before, after));
        }
        for &r in &u.released {
            if let Some(x) = rec.release_s.get_mut(usize::from(r.saturating_sub(1))) {
                *x = Some(u.tau_s);
            }
        }
        for &f in &u.failed {
            rec.failed.push((AgentId(f.saturating_sub(1)), u.cycle));
        }
        rec.cycles.push(crate::run::CycleRecord {
            cycle: u.cycle,
            tau_s: u.tau_s,
            supervisor_us: u.supervisor_us,
            cycle_us: u.cycle_us,
            agents,
            stamps: engines::engine::Stamps {
                tick_ns: u.tick_ns,
                end_ns: u.end_ns,
                ..Default::default()
            },
            checks_ns: (0, 0),
            waits_s: u.waits_s.clone(),
            released: u
                .released
                .iter()
                .map(|&r| AgentId(r.saturating_sub(1)))
                .collect(),
            decisions: Vec::new(),
            presumed: Vec::new(),
            resting: Vec::new(),
            failed: Vec::new(),
            executed: Vec::new(),
            network_us: (0, 0),
        });
    }
    rec.tally = crate::tally::Tally::default();
    for c in &rec.cycles {
        rec.tally.add(c, rec.t_c_s);
    }
    Ok((sc, rec))
}

/// Writes the CSVs and figures of the run again, from its log, into `dir`.
pub fn rewrite(log: &Log, dir: &Path) -> anyhow::Result<()> {
    let (sc, rec) = rebuild(log)?;
    crate::report::write_csvs(dir, &rec)?;
    crate::plot::trajectories(&dir.join("trajectories.svg"), &sc, &rec, log.header.seed)?;
    crate::plot::step_times(&dir.join("step_times.svg"), &sc, &rec)?;
    Ok(())
}

/// Rounds to 0.1 mm (positions) or 0.1 us (times): the page's data stays
/// compact, and a drawn position is within 0.1 mm of the log's.
fn r4(v: f64) -> f64 {
    (v * 1e4).round() / 1e4
}

fn traj_json(t: &crate::runlog::TrajRec) -> serde_json::Value {
    let p: Vec<f64> = t.points.iter().flat_map(|q| [r4(q[0]), r4(q[1])]).collect();
    serde_json::json!({ "t0": t.t0_s, "T": t.duration_s, "p": p })
}

/// `replay.html`: one self-contained page (no network: its Content Security
/// Policy forbids every request) with the log's data embedded, drawn on a
/// canvas: the floor, resources with their published waits, obstacles, the
/// agents as discs of `d_safe / 2`, each one's final trajectory ahead (and its
/// presumed one), pairs closer than `d_safe + 0.1 m` in red, resource changes,
/// the cycle time against `T_c` per update; a timeline, play and speed;
/// clicking an agent shows its resource, candidates, due date, P% and step
/// times. `p_percent`: summary.json's per agent, when there is one.
pub fn html(log: &Log, p_percent: Option<&serde_json::Value>) -> String {
    use serde_json::json;
    let h = &log.header;
    let header = json!({
        "scenario": h.scenario, "engine": h.engine, "clock": h.clock, "solver": h.solver,
        "seed": h.seed, "t_c": h.t_c_s, "d_safe": h.d_safe_m,
        "floor_min": h.floor_min, "floor_max": h.floor_max,
        "res": h.resources.iter().map(|r| json!({ "name": r.name, "input": r.input, "output": r.output })).collect::<Vec<_>>(),
        "obstacles": h.obstacles.iter().map(|o| [o.center[0], o.center[1], o.radius_m]).collect::<Vec<_>>(),
        "specs": h.specs.iter().map(|s| json!({ "cand": s.candidates, "t_init": s.t_init_s, "due": s.due_s })).collect::<Vec<_>>(),
        "knots": h.knots,
    });
    let t_c_us = h.t_c_s * 1e6;
    let updates: Vec<serde_json::Value> = log
        .updates
        .iter()
        .map(|u| {
            let agents: Vec<serde_json::Value> = u
                .agents
                .iter()
                .map(|a| {
                    json!({
                        "id": a.agent, "r": a.resource, "rb": a.resource_before, "rank": a.rank,
                        "sch": a.sch, "cf": a.conflicts, "hp": a.hp, "s1": a.step1_us, "s2": a.step2_us,
                        "stall": a.stalled, "yield": shared_types::Yield::from_u8(a.yielding).map(|y| y.name()),
                        "stop": a.stopped, "ex": a.executed,
                        "f": traj_json(&a.final_trajectory),
                        "pr": a.presumed.as_ref().map(traj_json),
                    })
                })
                .collect();
            let miss = u.agents.iter().any(|a| a.missed_step1 || a.missed_step2);
            json!({
                "tau": u.tau_s, "cycle": u.cycle, "cyc": u.cycle_us as f64 / 1e3,
                "miss": miss || u.cycle_us as f64 > t_c_us,
                "waits": u.waits_s.iter().map(|&w| r4(w)).collect::<Vec<_>>(),
                "agents": agents,
                "rest": u.resting.iter().map(|&(a, q)| json!([a, q[0], q[1]])).collect::<Vec<_>>(),
            })
        })
        .collect();
    // M.O.R.M.'s queues: every arrival with its resource and completion.
    let queued: Vec<serde_json::Value> = log
        .updates
        .iter()
        .flat_map(|u| u.queued.iter().map(|&(a, r, ta, ct)| json!([a, r, ta, ct])))
        .collect();
    let data =
        json!({ "header": header, "updates": updates, "queued": queued, "p_percent": p_percent });
    let text = script_safe(&data.to_string());
    include_str!("replay.html").replace("__AGV_REPLAY_DATA__", &text)
}

/// JSON text that can stand inside a `<script>` element: every `<`, `>` and
/// `&` written as its `\u` escape (the same JSON value), so that no `</script`,
/// `<!--` or `<script` in a name can end the element or switch the parser into
/// its double-escaped state (a scenario named `<!--<script>` blanked the page
/// when only `</` was escaped); U+2028 and U+2029 too (line ends to older
/// JavaScript parsers).
fn script_safe(json: &str) -> String {
    let mut out = String::with_capacity(json.len());
    for c in json.chars() {
        match c {
            '<' => out.push_str("\\u003c"),
            '>' => out.push_str("\\u003e"),
            '&' => out.push_str("\\u0026"),
            '\u{2028}' => out.push_str("\\u2028"),
            '\u{2029}' => out.push_str("\\u2029"),
            c => out.push(c),
        }
    }
    out
}

/// Writes `replay.html` of the log into `dir`, with the P% of the summary
/// beside the log (`summary_dir`) when there is one.
pub fn write_html(log: &Log, summary_dir: Option<&Path>, dir: &Path) -> anyhow::Result<()> {
    let p = summary_dir
        .and_then(|d| std::fs::read_to_string(d.join("summary.json")).ok())
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .map(|v| v["p_percent_per_agent"].clone());
    let path = dir.join("replay.html");
    std::fs::write(&path, html(log, p.as_ref()))
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::script_safe;

    /// A name with `<!--<script>` in it neither ends the page's data
    /// element nor changes the JSON it carries.
    #[test]
    fn names_cannot_end_or_escape_the_script_element() {
        let v = serde_json::json!({ "name": "<!--<script></script>&\u{2028}x" });
        let text = script_safe(&v.to_string());
        assert!(!text.contains(['<', '>', '&', '\u{2028}']), "{text}");
        let back: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
        assert_eq!(back, v);
    }
}
