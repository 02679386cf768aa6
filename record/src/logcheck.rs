//! A run log read as untrusted input: [`read`] is [`runlog::read`] (a regular
//! file, bounded in size and in what a record may claim) and then the
//! header validated like a config and every update bounded, so that what
//! the re-check walks is finite and every number in it names something of
//! the run. A log that is not valid is refused whole, with the first reason.

use std::path::Path;

use shared_types::{MAX_AGENTS, MAX_CANDIDATES, MAX_CONTROL_POINTS, MAX_RESOURCES};

use crate::runlog::{self, Header, Log, TrajRec, UpdateRec};
use scenario::config::MAX_TIME_S;

/// Slack of an executed span beyond its update's period, s.
const SPAN_SLACK_S: f64 = 1e-6;

/// Reads and validates the run log at `path`.
pub fn read(path: &Path) -> anyhow::Result<Log> {
    let log = runlog::read(path)?;
    validate(&log)
        .map_err(|e| anyhow::anyhow!("reading {}: not a valid run log: {e}", path.display()))?;
    Ok(log)
}

/// Why `log` is not a valid run log, if it is not.
pub fn validate(log: &Log) -> Result<(), String> {
    let h = &log.header;
    header(h).map_err(|e| format!("its header: {e}"))?;
    let mut last: Option<&UpdateRec> = None;
    for (k, u) in log.updates.iter().enumerate() {
        update(h, u, last).map_err(|e| format!("update {k} (cycle {}): {e}", u.cycle))?;
        last = Some(u);
    }
    Ok(())
}

fn finite(v: f64, what: &str) -> Result<(), String> {
    match v.is_finite() {
        true => Ok(()),
        false => Err(format!("{what} is {v}")),
    }
}

fn time(v: f64, what: &str) -> Result<(), String> {
    match v.is_finite() && (0.0..=MAX_TIME_S).contains(&v) {
        true => Ok(()),
        false => Err(format!("{what} is {v} s, not in [0, {MAX_TIME_S}]")),
    }
}

fn point(p: [f64; 2], what: &str) -> Result<(), String> {
    finite(p[0], what).and(finite(p[1], what))
}

/// An id of `1..=n`.
fn id(v: u64, n: usize, what: &str) -> Result<(), String> {
    match (1..=n as u64).contains(&v) {
        true => Ok(()),
        false => Err(format!("{what} {v} is not one of 1..={n}")),
    }
}

/// The header: its config parses and validates, and the world it records is
/// that config's exactly (the re-check measures against these numbers).
fn header(h: &Header) -> Result<(), String> {
    let sc = scenario::config::parse_with(&h.config_toml, &h.scenario, &[])
        .map_err(|e| format!("its config: {e}"))?;
    let p = &sc.params;
    let fields = [
        ("t_c_s", h.t_c_s, p.t_c_s),
        ("t_p_s", h.t_p_s, p.t_p_s),
        ("v_max_mps", h.v_max_mps, p.v_max_mps),
        ("d_safe_m", h.d_safe_m, p.d_safe_m),
        ("xi_m", h.xi_m, p.xi_m),
        ("r_com_m", h.r_com_m, p.r_com_m),
        ("floor_min.x", h.floor_min[0], p.floor_min.x),
        ("floor_min.y", h.floor_min[1], p.floor_min.y),
        ("floor_max.x", h.floor_max[0], p.floor_max.x),
        ("floor_max.y", h.floor_max[1], p.floor_max.y),
    ];
    for (name, got, want) in fields {
        if got.to_bits() != want.to_bits() {
            return Err(format!("{name} {got:?} is not its config's {want:?}"));
        }
    }
    let same_sites = h.resources.len() == sc.resources.len()
        && h.resources.iter().zip(&sc.resources).all(|(r, s)| {
            r.input == [s.input.x, s.input.y] && r.output == [s.output.x, s.output.y]
        });
    if !same_sites {
        return Err("its resources are not its config's".into());
    }
    let same_obstacles = h.obstacles.len() == sc.obstacles.len()
        && h.obstacles.iter().zip(&sc.obstacles).all(|(o, s)| {
            o.center == [s.center.x, s.center.y] && o.radius_m.to_bits() == s.radius_m.to_bits()
        });
    if !same_obstacles {
        return Err("its obstacles are not its config's".into());
    }
    knots(&h.knots)?;
    specs(h)
}

/// The knot vectors are the clamped ones the splines use.
fn knots(k: &[Vec<f64>]) -> Result<(), String> {
    if k.len() != MAX_CONTROL_POINTS + 1 {
        return Err(format!(
            "{} knot vectors, not {}",
            k.len(),
            MAX_CONTROL_POINTS + 1
        ));
    }
    for (n, v) in k.iter().enumerate() {
        let want: Vec<f64> = match n {
            0..=3 => Vec::new(),
            _ => (0..n + 4)
                .map(|j| shared_types::spline::knot(n, j))
                .collect(),
        };
        if *v != want {
            return Err(format!(
                "the knot vector of {n} control points is not the clamped one"
            ));
        }
    }
    Ok(())
}

/// One spec per agent, numbered 1..=N in order, on candidate resources.
fn specs(h: &Header) -> Result<(), String> {
    let (n, r) = (h.specs.len(), h.resources.len());
    if !(1..=MAX_AGENTS).contains(&n) {
        return Err(format!("{n} agents, not 1..={MAX_AGENTS}"));
    }
    if !(1..=MAX_RESOURCES).contains(&r) {
        return Err(format!("{r} resources, not 1..={MAX_RESOURCES}"));
    }
    if h.initial_wait_s.len() != r {
        return Err(format!(
            "{} initial waits for {r} resources",
            h.initial_wait_s.len()
        ));
    }
    for (k, w) in h.initial_wait_s.iter().enumerate() {
        time(*w, &format!("initial_wait_s[{k}]"))?;
    }
    for (k, s) in h.specs.iter().enumerate() {
        let what = format!("specs[{k}]");
        if usize::from(s.agent) != k + 1 {
            return Err(format!("{what}.agent is {}, not {}", s.agent, k + 1));
        }
        point(s.start, &format!("{what}.start"))?;
        time(s.t_init_s, &format!("{what}.t_init_s"))?;
        finite(s.due_s, &format!("{what}.due_s"))?;
        let c = s.candidates.len();
        if !(1..=MAX_CANDIDATES).contains(&c) || s.opt_s.len() != c {
            return Err(format!(
                "{what}: {c} candidates and {} processing times",
                s.opt_s.len()
            ));
        }
        for (j, &b) in s.candidates.iter().enumerate() {
            id(b.into(), r, &format!("{what}.candidates[{j}]: resource"))?;
            time(s.opt_s[j], &format!("{what}.opt_s[{j}]"))?;
        }
    }
    Ok(())
}

/// A trajectory the re-check can evaluate: as many points as a spline may
/// have, finite, starting and lasting within the longest run.
fn trajectory(t: &TrajRec, what: &str) -> Result<(), String> {
    let n = t.points.len();
    if !(4..=MAX_CONTROL_POINTS).contains(&n) {
        return Err(format!(
            "{what}: {n} control points, not 4..={MAX_CONTROL_POINTS}"
        ));
    }
    time(t.t0_s, &format!("{what}.t0_s"))?;
    time(t.duration_s, &format!("{what}.duration_s"))?;
    if t.duration_s <= 0.0 {
        return Err(format!("{what}.duration_s is {}", t.duration_s));
    }
    t.points
        .iter()
        .try_for_each(|p| point(*p, &format!("{what}'s control point")))
}

/// One update: after the one before, within the run's agents and
/// resources, every executed span within the update's period.
fn update(h: &Header, u: &UpdateRec, last: Option<&UpdateRec>) -> Result<(), String> {
    let (n, r) = (h.specs.len(), h.resources.len());
    time(u.tau_s, "tau_s")?;
    if let Some(l) = last {
        if u.cycle <= l.cycle || u.tau_s < l.tau_s {
            return Err(format!("after cycle {} at {} s", l.cycle, l.tau_s));
        }
    }
    if u.agents.len() > n {
        return Err(format!("{} agents reported of {n}", u.agents.len()));
    }
    if u.waits_s.len() > r {
        return Err(format!("{} waits for {r} resources", u.waits_s.len()));
    }
    u.waits_s.iter().try_for_each(|w| finite(*w, "a wait"))?;
    let mut seen = vec![false; n + 1];
    for a in &u.agents {
        id(a.agent.into(), n, "agent")?;
        let i = usize::from(a.agent);
        if std::mem::replace(&mut seen[i], true) {
            return Err(format!("agent {i} reported twice"));
        }
        let what = format!("agent {i}");
        id(
            a.resource_before.into(),
            r,
            &format!("{what}'s resource before"),
        )?;
        id(a.resource.into(), r, &format!("{what}'s resource"))?;
        for &j in a.conflicts.iter().chain(&a.hp) {
            id(j.into(), n, &format!("{what}'s neighbour"))?;
        }
        trajectory(&a.final_trajectory, &format!("{what}'s final"))?;
        if let Some(p) = &a.presumed {
            trajectory(p, &format!("{what}'s presumed"))?;
        }
        if let Some(t) = a.arrival_s {
            time(t, &format!("{what}'s arrival"))?;
        }
        finite(a.violation_m, &format!("{what}'s violation"))?;
        if let Some([from, to]) = a.executed {
            let end = u.tau_s + h.t_c_s + SPAN_SLACK_S;
            let within = from.is_finite()
                && to.is_finite()
                && u.tau_s - SPAN_SLACK_S <= from
                && from <= to
                && to <= end;
            if !within {
                return Err(format!(
                    "{what} executed [{from}, {to}], not within its period [{}, {}]",
                    u.tau_s,
                    u.tau_s + h.t_c_s
                ));
            }
        }
    }
    for &a in u.released.iter().chain(&u.failed) {
        id(a.into(), n, "a released or failed agent")?;
    }
    for (a, q) in &u.resting {
        id((*a).into(), n, "a resting agent")?;
        point(*q, "where an agent rests")?;
    }
    for (a, b, at, done) in &u.queued {
        id((*a).into(), n, "a queued agent")?;
        id((*b).into(), r, "a queue's resource")?;
        time(*at, "an arrival")?;
        finite(*done, "a completion")?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn log() -> Log {
        let (header, u) = crate::runlog::tests::sample();
        Log {
            header,
            updates: vec![u],
            end: None,
            stopped: None,
        }
    }

    #[test]
    fn a_header_that_is_not_its_configs_is_refused() {
        assert_eq!(validate(&log()), Ok(()));
        type Spoil = fn(&mut Header);
        let cases: [(&str, Spoil); 8] = [
            ("d_safe_m NaN", |h| h.d_safe_m = f64::NAN),
            ("d_safe_m 0", |h| h.d_safe_m = 0.0),
            ("t_c_s 1e300", |h| h.t_c_s = 1e300),
            ("no resources", |h| h.resources.clear()),
            ("agent id 0", |h| h.specs[0].agent = 0),
            ("agent id 65535", |h| h.specs[0].agent = 65535),
            ("broken knots", |h| h.knots[10][3] = 0.7),
            ("a config that does not parse", |h| {
                h.config_toml = "[scenario".into()
            }),
        ];
        for (what, spoil) in cases {
            let mut l = log();
            spoil(&mut l.header);
            let e = validate(&l).expect_err(what);
            assert!(e.starts_with("its header"), "{what}: {e}");
        }
    }

    #[test]
    fn an_update_beyond_the_run_is_refused() {
        type Spoil = fn(&mut UpdateRec);
        let cases: [(&str, Spoil); 7] = [
            ("executed [0, 1e9]", |u| {
                u.agents[0].executed = Some([0.0, 1e9])
            }),
            ("resource 199", |u| u.agents[0].resource = 199),
            ("agent 2000", |u| u.agents[0].agent = 2000),
            ("the same agent twice", |u| {
                let a = u.agents[0].clone();
                u.agents.push(a);
            }),
            ("tau NaN", |u| u.tau_s = f64::NAN),
            ("a final of 2 points", |u| {
                u.agents[0].final_trajectory.points.truncate(2)
            }),
            ("a queue at resource 0", |u| u.queued[0].1 = 0),
        ];
        for (what, spoil) in cases {
            let mut l = log();
            spoil(&mut l.updates[0]);
            let e = validate(&l).expect_err(what);
            assert!(e.starts_with("update 0"), "{what}: {e}");
        }
        // Two thousand agents in one update: more than the run has.
        let mut l = log();
        let a = l.updates[0].agents[0].clone();
        l.updates[0].agents = vec![a; 2000];
        assert!(validate(&l).is_err());
    }
}
