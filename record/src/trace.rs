//! `trace.json`: the run as a timeline in the Chrome Trace Event format (the
//! JSON object form), which Perfetto UI (ui.perfetto.dev) and chrome://tracing
//! open. One track per process: the orchestrator, the supervisor and each agent
//! (A1..AN); a span per cycle, supervisor update, step 1, exchange wait and
//! step 2; instant events for ticks, deadlines, misses, faults and losses.
//!
//! Every time comes from `CLOCK_MONOTONIC`, which all processes of a machine
//! share: `ts` is microseconds since the first tick, with nanosecond decimals.
//! A step's `dur` is its `step1_ms` / `step2_ms` of timings.csv, in us.
//! A run split over hosts adds to each cycle span the update's longest
//! network round trip and longest latency across hosts (the agents of
//! another machine stamp on its own clock: their spans line up only when
//! the hosts share one, as emulated hosts do).

use std::io::Write;
use std::path::Path;

use anyhow::Context;
use serde::Serialize;
use serde_json::{json, Value};

use crate::run::RunRecord;
use engines::inject::Fault;

/// Track ids (`pid`, also `tid`): the orchestrator, the supervisor, then agent
/// `Ai` at `AGENT_PID_BASE + i` (1-based `i`).
pub const ORCHESTRATOR_PID: u32 = 1;
pub const SUPERVISOR_PID: u32 = 2;
pub const AGENT_PID_BASE: u32 = 2;

/// One event of the trace.
#[derive(Debug, Serialize)]
struct Event<'a> {
    name: &'a str,
    /// `X` complete span, `i` instant, `M` metadata.
    ph: &'static str,
    ts: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    dur: Option<f64>,
    pid: u32,
    tid: u32,
    /// Instant scope: `p` process, `g` global.
    #[serde(skip_serializing_if = "Option::is_none")]
    s: Option<&'static str>,
    args: Value,
}

/// Writes the events one by one, `ts` relative to `origin_ns`.
struct Trace<W: Write> {
    w: W,
    origin_ns: u64,
    first: bool,
}

impl<W: Write> Trace<W> {
    fn event(&mut self, e: &Event<'_>) -> anyhow::Result<()> {
        if !self.first {
            self.w.write_all(b",\n")?;
        }
        self.first = false;
        serde_json::to_writer(&mut self.w, e)?;
        Ok(())
    }

    fn us(&self, ns: u64) -> f64 {
        // Nanoseconds kept as decimals of the microsecond.
        (ns.saturating_sub(self.origin_ns)) as f64 / 1e3
    }

    fn span(
        &mut self,
        pid: u32,
        name: &str,
        start_ns: u64,
        dur_ns: u64,
        args: Value,
    ) -> anyhow::Result<()> {
        let e = Event {
            name,
            ph: "X",
            ts: self.us(start_ns),
            dur: Some(dur_ns as f64 / 1e3),
            pid,
            tid: pid,
            s: None,
            args,
        };
        self.event(&e)
    }

    fn instant(
        &mut self,
        pid: u32,
        name: &str,
        at_ns: u64,
        global: bool,
        args: Value,
    ) -> anyhow::Result<()> {
        let e = Event {
            name,
            ph: "i",
            ts: self.us(at_ns),
            dur: None,
            pid,
            tid: pid,
            s: Some(if global { "g" } else { "p" }),
            args,
        };
        self.event(&e)
    }

    fn track(&mut self, pid: u32, name: &str) -> anyhow::Result<()> {
        for (meta, args) in [
            ("process_name", json!({ "name": name })),
            ("process_sort_index", json!({ "sort_index": pid })),
            ("thread_name", json!({ "name": name })),
        ] {
            let e = Event {
                name: meta,
                ph: "M",
                ts: 0.0,
                dur: None,
                pid,
                tid: pid,
                s: None,
                args,
            };
            self.event(&e)?;
        }
        Ok(())
    }
}

/// The track of agent `index` (0-based).
pub fn agent_pid(index: usize) -> u32 {
    AGENT_PID_BASE + 1 + index as u32
}

/// Writes `trace.json` of `rec` to `path`; `faults` are the injected faults
/// carried out, `engine` names the engine (in-process: the tracks are threads
/// of one process).
/// Instants on each agent's track where the liveness rule's decisions begin
/// (stalled, a yield and why), given each agent's flags at its last update.
fn liveness_marks<W: Write>(
    t: &mut Trace<W>,
    c: &crate::run::CycleRecord,
    flags: &mut [(bool, Option<shared_types::Yield>)],
    at: &Value,
) -> anyhow::Result<()> {
    let tick = c.stamps.tick_ns;
    for d in &c.decisions {
        let Some(last) = flags.get_mut(d.agent.index()) else {
            continue;
        };
        let pid = agent_pid(d.agent.index());
        if d.stalled && !last.0 {
            t.instant(pid, "stalled", tick, false, at.clone())?;
        }
        if let Some(y) = d.yielding.filter(|&y| last.1 != Some(y)) {
            t.instant(
                pid,
                &format!("yield: {}", y.name()),
                tick,
                false,
                at.clone(),
            )?;
        }
        *last = (d.stalled, d.yielding);
    }
    Ok(())
}

pub fn write(path: &Path, rec: &RunRecord, faults: &[Fault], engine: &str) -> anyhow::Result<()> {
    let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let origin_ns = rec
        .cycles
        .iter()
        .map(|c| c.stamps.tick_ns)
        .find(|&t| t != 0)
        .unwrap_or(0);
    let mut t = Trace {
        w: std::io::BufWriter::new(f),
        origin_ns,
        first: true,
    };
    let t_c_ns = (rec.t_c_s * 1e9).round() as u64;
    t.w.write_all(b"{\"displayTimeUnit\":\"ms\",\"otherData\":")?;
    writeln!(
        t.w,
        "{},\"traceEvents\":[",
        json!({
            "clock": "CLOCK_MONOTONIC",
            "origin_ns": origin_ns,
            "engine": engine,
            "t_c_ms": rec.t_c_s * 1e3,
        })
    )?;
    t.track(ORCHESTRATOR_PID, "orchestrator")?;
    t.track(SUPERVISOR_PID, "supervisor")?;
    for i in 0..rec.fleet.specs.len() {
        t.track(agent_pid(i), &format!("A{}", i + 1))?;
    }
    // The liveness rule's decisions as they begin (docs/liveness.md).
    let mut flags = vec![(false, None); rec.fleet.specs.len()];
    for c in &rec.cycles {
        let s = c.stamps;
        if s.tick_ns == 0 {
            // The update did not start (the fleet failed before its tick).
            continue;
        }
        let at = json!({ "cycle": c.cycle, "tau_s": c.tau_s });
        t.instant(ORCHESTRATOR_PID, "tick", s.tick_ns, false, at.clone())?;
        liveness_marks(&mut t, c, &mut flags, &at)?;
        cycle_events(&mut t, c, t_c_ns, &at)?;
        agent_events(&mut t, c, &at)?;
    }
    let tick_of = |cycle: u64| {
        rec.cycles
            .iter()
            .find(|c| c.cycle == cycle && c.stamps.tick_ns != 0)
            .map(|c| c.stamps.tick_ns)
    };
    for f in faults {
        if let Some(at) = tick_of(f.cycle()) {
            let args = json!({ "fault": f.to_string(), "cycle": f.cycle() });
            t.instant(ORCHESTRATOR_PID, "fault", at, true, args)?;
        }
    }
    for &(a, cycle) in &rec.failed {
        if let Some(at) = tick_of(cycle).or(rec.cycles.last().map(|c| c.stamps.end_ns)) {
            t.instant(
                agent_pid(a.index()),
                "lost",
                at,
                false,
                json!({ "cycle": cycle }),
            )?;
        }
    }
    t.w.write_all(b"\n]}\n")?;
    t.w.flush()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// One update's spans and marks of the orchestrator and the supervisor.
fn cycle_events<W: Write>(
    t: &mut Trace<W>,
    c: &crate::run::CycleRecord,
    t_c_ns: u64,
    at: &Value,
) -> anyhow::Result<()> {
    let s = c.stamps;
    let mut cycle_args = json!({
        "cycle": c.cycle,
        "tau_s": c.tau_s,
        "cycle_ms": c.cycle_us as f64 / 1e3,
        "agents": c.agents.len(),
    });
    if c.network_us != (0, 0) {
        // A run split over hosts: what the network took in this update.
        cycle_args["network_round_trip_us_max"] = json!(c.network_us.0);
        cycle_args["latency_remote_us_max"] = json!(c.network_us.1);
    }
    t.span(
        ORCHESTRATOR_PID,
        "cycle",
        s.tick_ns,
        s.end_ns.saturating_sub(s.tick_ns),
        cycle_args,
    )?;
    let (a, b) = c.checks_ns;
    t.span(
        ORCHESTRATOR_PID,
        "checks",
        a,
        b.saturating_sub(a),
        at.clone(),
    )?;
    if s.supervisor_start_ns != 0 {
        t.span(
            SUPERVISOR_PID,
            "supervisor update",
            s.supervisor_start_ns,
            c.supervisor_us * 1000,
            at.clone(),
        )?;
    }
    if s.step1_deadline_ns != 0 {
        t.instant(
            ORCHESTRATOR_PID,
            "step 1 deadline",
            s.step1_deadline_ns,
            false,
            at.clone(),
        )?;
        t.instant(
            ORCHESTRATOR_PID,
            "step 2 deadline",
            s.step2_deadline_ns,
            false,
            at.clone(),
        )?;
        t.instant(
            ORCHESTRATOR_PID,
            "period end",
            s.tick_ns + t_c_ns,
            false,
            at.clone(),
        )?;
    }
    if c.cycle_us * 1000 > t_c_ns {
        let args = json!({ "cycle": c.cycle, "cycle_ms": c.cycle_us as f64 / 1e3 });
        t.instant(
            ORCHESTRATOR_PID,
            "miss: cycle over T_c",
            s.tick_ns + t_c_ns,
            false,
            args,
        )?;
    }
    Ok(())
}

/// One update's steps and misses of each agent.
fn agent_events<W: Write>(
    t: &mut Trace<W>,
    c: &crate::run::CycleRecord,
    at: &Value,
) -> anyhow::Result<()> {
    let s = c.stamps;
    for r in &c.agents {
        let pid = agent_pid(r.agent.index());
        if r.step1_start_ns != 0 {
            let step1_end = r.step1_start_ns + r.step1_us * 1000;
            t.span(
                pid,
                "step 1",
                r.step1_start_ns,
                r.step1_us * 1000,
                at.clone(),
            )?;
            if r.step2_start_ns != 0 {
                let wait = r.step2_start_ns.saturating_sub(step1_end);
                t.span(pid, "exchange wait", step1_end, wait, at.clone())?;
            }
        }
        if r.step2_start_ns != 0 {
            t.span(
                pid,
                "step 2",
                r.step2_start_ns,
                r.step2_us * 1000,
                at.clone(),
            )?;
        }
        if r.missed_step1 {
            let when = nonzero_or(s.step1_deadline_ns, s.tick_ns);
            t.instant(pid, "miss: step 1", when, false, at.clone())?;
        }
        if r.missed_step2 {
            let when = nonzero_or(s.step2_deadline_ns, s.tick_ns);
            t.instant(pid, "miss: step 2", when, false, at.clone())?;
        }
    }
    Ok(())
}

fn nonzero_or(a: u64, b: u64) -> u64 {
    if a != 0 {
        a
    } else {
        b
    }
}
