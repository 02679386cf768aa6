//! Fault injection (`orchestrator run --inject FAULT`, repeatable): what to break,
//! at which update, parsed and validated before anything starts. [`Injector`]
//! carries the kills and stalls out on the process engine's children at the
//! start of their update (the engine sends the garbage on its own ports); the
//! summary lists them (`injected`).
//!
//! | fault | what the engine does at the start of update `cycle`, before its tick |
//! |---|---|
//! | `kill:agent=A,cycle=K` | SIGKILL to agent A's process (A is 1-based, as in the reports) |
//! | `kill:supervisor,cycle=K` | SIGKILL to the supervisor |
//! | `stall:agent=A,cycle=K,ms=M` | SIGSTOP to agent A, SIGCONT M ms later: the process is frozen (not scheduled, swapped out), as a real stall |
//! | `garbage:cycle=K` | from update K on, one bad message per update on each of `cmd`, `directives` and `plan/1` (unknown kind, ids out of range, counts over capacity, NaN numbers, stale updates), sent by a spare publisher the orchestrator holds on the run's own services |
//!
//! A stall is a signal rather than a sleep inside the agent: the agent binary has
//! no test hook, and the frozen process is indistinguishable from one the machine
//! did not schedule.

use std::fmt;
use std::time::{Duration, Instant};

use scenario::config::MAX_TIME_S;
use shared_types::{AgentId, Directive, Trajectory, Vec2, MAX_AGENTS};
use wire::msg::{AgentMsg, AgentMsgKind, BatchKind, CommandKind, DirectiveBatch, FleetCommand};

/// The fleet's processes, as the injector signals them.
pub trait Processes {
    /// Sends `sig` to the process of `target` if it still runs; its name.
    fn signal(&mut self, target: Target, sig: libc::c_int) -> Option<String>;
}

/// The faults of a run, carried out at the start of their update.
#[derive(Debug, Clone, Default)]
pub struct Injector {
    faults: Vec<Fault>,
    /// Agents stopped by a `stall`, and when to continue them.
    stalled: Vec<(AgentId, Instant)>,
    /// When the last `kill` was carried out (to report the detection time).
    killed_at: Option<Instant>,
    /// The faults carried out so far, as given.
    done: Vec<Fault>,
}

impl Injector {
    pub fn new(faults: &[Fault]) -> Self {
        Self {
            faults: faults.to_vec(),
            ..Default::default()
        }
    }

    /// Whether the orchestrator must hold spare publishers (`garbage`).
    pub fn needs_spare_publishers(&self) -> bool {
        self.faults
            .iter()
            .any(|f| matches!(f, Fault::Garbage { .. }))
    }

    /// Carries out the kills and stalls due at the start of update `cycle`;
    /// returns the round of garbage to send now (`k` of `GARBAGE_UPDATES`),
    /// which takes the run's ports.
    pub fn at_update(&mut self, cycle: u64, p: &mut impl Processes) -> Option<u64> {
        let mut garbage = None;
        for f in self.faults.clone() {
            match f {
                Fault::Kill { target, cycle: c } if c == cycle => {
                    if let Some(name) = p.signal(target, libc::SIGKILL) {
                        eprintln!("inject: {f}: SIGKILL to {name}");
                        self.killed_at = Some(Instant::now());
                        self.done.push(f);
                    }
                }
                Fault::Stall {
                    agent,
                    cycle: c,
                    ms,
                } if c == cycle => {
                    if let Some(name) = p.signal(Target::Agent(agent), libc::SIGSTOP) {
                        eprintln!("inject: {f}: SIGSTOP to {name} for {ms} ms");
                        let until = Instant::now() + Duration::from_millis(ms);
                        self.stalled.push((agent, until));
                        self.done.push(f);
                    }
                }
                Fault::Garbage { cycle: c } if (c..c + GARBAGE_UPDATES).contains(&cycle) => {
                    garbage = Some(cycle - c);
                    if !self.done.contains(&f) {
                        self.done.push(f);
                    }
                }
                _ => {}
            }
        }
        garbage
    }

    /// Continues the stalled agents whose time is up (every one with `all`:
    /// a stopped process would see neither the stop nor SIGTERM).
    pub fn resume(&mut self, p: &mut impl Processes, all: bool) {
        let now = Instant::now();
        self.stalled.retain(|&(a, until)| {
            if !all && now < until {
                return true;
            }
            p.signal(Target::Agent(a), libc::SIGCONT);
            false
        });
    }

    /// The faults carried out so far (a fault whose update never came, or whose
    /// target had already exited, is not among them).
    pub fn done(&self) -> &[Fault] {
        &self.done
    }

    /// `", 23ms after the injected kill"`, when a kill was injected.
    pub fn since_kill(&self) -> String {
        self.killed_at
            .map(|t| format!(", {:?} after the injected kill", t.elapsed()))
            .unwrap_or_default()
    }
}

/// Updates over which `garbage` spreads its bad messages (one per service and
/// update, so no queue overflows and every one is seen).
pub const GARBAGE_UPDATES: u64 = 5;

/// What a `kill` hits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    Agent(AgentId),
    Supervisor,
}

/// One injected fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    Kill { target: Target, cycle: u64 },
    Stall { agent: AgentId, cycle: u64, ms: u64 },
    Garbage { cycle: u64 },
}

impl Fault {
    pub fn cycle(&self) -> u64 {
        match *self {
            Fault::Kill { cycle, .. } | Fault::Stall { cycle, .. } | Fault::Garbage { cycle } => {
                cycle
            }
        }
    }
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Fault::Kill {
                target: Target::Agent(a),
                cycle,
            } => write!(f, "kill:agent={},cycle={cycle}", a.0 + 1),
            Fault::Kill {
                target: Target::Supervisor,
                cycle,
            } => write!(f, "kill:supervisor,cycle={cycle}"),
            Fault::Stall { agent, cycle, ms } => {
                write!(f, "stall:agent={},cycle={cycle},ms={ms}", agent.0 + 1)
            }
            Fault::Garbage { cycle } => write!(f, "garbage:cycle={cycle}"),
        }
    }
}

/// Why an `--inject` value was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("--inject {value:?}: {reason}")]
pub struct InjectError {
    pub value: String,
    pub reason: String,
}

/// Parses `breakdown:resource=R,at=S,for=S` (M.O.R.M.'s, not a process
/// fault: it works on both engines). `Ok(None)`: another kind of fault.
pub fn parse_breakdown(
    value: &str,
    sc: &scenario::config::Scenario,
) -> Result<Option<scenario::shift::Breakdown>, InjectError> {
    let err = |reason: String| InjectError {
        value: value.to_string(),
        reason,
    };
    let Some(rest) = value.strip_prefix("breakdown:") else {
        return Ok(None);
    };
    let (mut resource, mut at, mut dur) = (None, None, None);
    for part in rest.split(',') {
        if part.is_empty() {
            return Err(err("an empty part (two commas, or one at an end)".into()));
        }
        let Some((key, v)) = part.split_once('=') else {
            return Err(err(format!("expected key=value, got {part:?}")));
        };
        let num = || {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && (0.0..=MAX_TIME_S).contains(x))
                .ok_or_else(|| {
                    err(format!(
                        "{key}: expected seconds (a number in 0..={MAX_TIME_S}, as [[breakdowns]]), got {v:?}"
                    ))
                })
        };
        let dup = match key {
            "resource" => resource.replace(v.to_string()).is_some(),
            "at" => at.replace(num()?).is_some(),
            "for" => dur.replace(num()?).is_some(),
            _ => return Err(err(format!("unknown key {key:?} (resource, at, for)"))),
        };
        if dup {
            return Err(err(format!("{key} given twice")));
        }
    }
    let resource = resource.ok_or_else(|| err("resource=NAME is missing".into()))?;
    let at_s = at.ok_or_else(|| err("at=S is missing".into()))?;
    let for_s = dur.ok_or_else(|| err("for=S is missing".into()))?;
    if for_s <= 0.0 {
        return Err(err(format!("for: must be positive, got {for_s}")));
    }
    if sc.queue != scenario::config::QueueMode::Fifo {
        return Err(err("a breakdown needs queue.mode = \"fifo\"".into()));
    }
    let Some(b) = sc.resource_names.iter().position(|n| *n == resource) else {
        return Err(err(format!(
            "resource: no resource {resource:?} (this floor has {})",
            sc.resource_names.join(", ")
        )));
    };
    if sc.kinds.get(b) == Some(&scenario::shift::ResourceKind::Parking) {
        return Err(err(format!("resource: {resource:?} is a parking place")));
    }
    Ok(Some(scenario::shift::Breakdown {
        resource: shared_types::ResourceId(b as u8),
        at_s,
        for_s,
    }))
}

/// Parses one `--inject` value for a fleet of `n_agents`.
pub fn parse(value: &str, n_agents: usize) -> Result<Fault, InjectError> {
    let err = |reason: String| InjectError {
        value: value.to_string(),
        reason,
    };
    let (kind, rest) = value.split_once(':').unwrap_or((value, ""));
    let mut agent: Option<u64> = None;
    let mut cycle: Option<u64> = None;
    let mut ms: Option<u64> = None;
    let mut supervisor = false;
    let parts = match rest.is_empty() {
        true => Vec::new(),
        false => rest.split(',').collect(),
    };
    for part in parts {
        if part.is_empty() {
            return Err(err("an empty part (two commas, or one at an end)".into()));
        }
        if part == "supervisor" {
            if std::mem::replace(&mut supervisor, true) {
                return Err(err("supervisor given twice".into()));
            }
            continue;
        }
        let Some((key, v)) = part.split_once('=') else {
            return Err(err(format!("expected key=value, got {part:?}")));
        };
        // Digits only: no sign, no spaces (`u64::from_str` takes a `+`).
        let num = Some(v)
            .filter(|v| !v.is_empty() && v.bytes().all(|b| b.is_ascii_digit()))
            .and_then(|v| v.parse::<u64>().ok())
            .ok_or_else(|| err(format!("{key}: expected a non-negative integer, got {v:?}")))?;
        let slot = match key {
            "agent" => &mut agent,
            "cycle" => &mut cycle,
            "ms" => &mut ms,
            _ => return Err(err(format!("unknown key {key:?} (agent, cycle, ms)"))),
        };
        if slot.replace(num).is_some() {
            return Err(err(format!("{key} given twice")));
        }
    }
    let cycle = cycle.ok_or_else(|| err("cycle=K is missing".into()))?;
    let agent_id = |a: Option<u64>| -> Result<AgentId, InjectError> {
        let a = a.ok_or_else(|| err("agent=A is missing".into()))?;
        if a == 0 || a as usize > n_agents {
            return Err(err(format!(
                "agent: expected 1..={n_agents} (agents are numbered from 1), got {a}"
            )));
        }
        Ok(AgentId((a - 1) as u16))
    };
    let no = |what: &str, present: bool| -> Result<(), InjectError> {
        if present {
            Err(err(format!("{what} does not apply to {kind}")))
        } else {
            Ok(())
        }
    };
    match kind {
        "kill" => {
            no("ms", ms.is_some())?;
            let target = match (supervisor, agent) {
                (true, None) => Target::Supervisor,
                (true, Some(_)) => return Err(err("kill either agent=A or supervisor".into())),
                (false, a) => Target::Agent(agent_id(a)?),
            };
            Ok(Fault::Kill { target, cycle })
        }
        "stall" => {
            no("supervisor", supervisor)?;
            let ms = ms.ok_or_else(|| err("ms=M is missing".into()))?;
            if ms == 0 || ms > 600_000 {
                return Err(err(format!("ms: expected 1..=600000, got {ms}")));
            }
            Ok(Fault::Stall {
                agent: agent_id(agent)?,
                cycle,
                ms,
            })
        }
        "garbage" => {
            no("agent", agent.is_some())?;
            no("ms", ms.is_some())?;
            no("supervisor", supervisor)?;
            if cycle < 2 {
                return Err(err(format!(
                    "cycle: expected >= 2 (the stale messages replay older updates), got {cycle}"
                )));
            }
            Ok(Fault::Garbage { cycle })
        }
        _ => Err(err(format!(
            "unknown fault {kind:?} (kill, stall, garbage)"
        ))),
    }
}

/// The bad command of garbage update `k` (0-based) at update `cycle`.
pub fn bad_command(k: u64, cycle: u64, n_agents: usize) -> FleetCommand {
    let mut c = FleetCommand {
        kind: CommandKind::Tick as u32,
        cycle,
        ..Default::default()
    };
    match k {
        0 => c.kind = 99,
        1 => c.lost.set_raw_len(MAX_AGENTS as u32 + 7),
        2 => c.states[0].position = Vec2::new(f64::NAN, 1.0),
        3 => {
            c.lost.push(AgentId(n_agents as u16 + 40));
        }
        // A well-formed tick of an update already run (a replay).
        _ => c.cycle = cycle.saturating_sub(1),
    }
    c
}

/// Fills the bad directive batch of garbage update `k` at update `cycle`.
pub fn bad_batch(k: u64, cycle: u64, n_agents: usize, b: &mut DirectiveBatch) {
    b.kind = BatchKind::Directives as u32;
    b.n_agents = n_agents as u32;
    b.cycle = cycle;
    for i in 0..n_agents {
        b.directives.push(Directive {
            agent: AgentId(i as u16),
            cycle,
            ..Default::default()
        });
    }
    match k {
        0 => b.kind = 42,
        1 => b.directives.set_raw_len(n_agents as u32 + 3),
        2 => b.directives.as_mut_slice()[0].tau_s = f64::NAN,
        3 => b.directives.as_mut_slice()[0].current_resource = shared_types::ResourceId(250),
        // Well-formed, of an older update (a replay).
        _ => {
            let stale = cycle.saturating_sub(2);
            b.cycle = stale;
            for d in b.directives.as_mut_slice() {
                d.cycle = stale;
            }
        }
    }
}

/// The bad message of garbage update `k` on the plan service of agent 1.
pub fn bad_plan(k: u64, cycle: u64, n_agents: usize) -> AgentMsg {
    let me = AgentId(0);
    let mut m = AgentMsg::new(AgentMsgKind::Final, me, cycle);
    m.report.has_report = 1;
    m.has_trajectory = 1;
    m.trajectory = Trajectory::hold(Vec2::new(1.0, 1.0), 0.0);
    m.state.agent = me;
    m.state.cycle = cycle;
    match k {
        0 => m.kind = 77,
        1 => m.state.position = Vec2::new(f64::NAN, 1.0),
        2 => m.state.agent = AgentId(n_agents as u16 + 9),
        3 => {
            m.kind = AgentMsgKind::Presumed as u32;
            m.has_trajectory = 1;
            m.trajectory = Trajectory::hold(Vec2::new(1.0, 1.0), 0.0);
            m.trajectory.duration_s = f64::INFINITY;
        }
        // Well-formed, of an older update (a replay).
        _ => {
            let stale = cycle.saturating_sub(2);
            m.cycle = stale;
            m.state.cycle = stale;
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use wire::msg::RunSize;

    #[test]
    fn faults_parse_and_print_back() {
        for s in [
            "kill:agent=3,cycle=10",
            "kill:supervisor,cycle=4",
            "stall:agent=2,cycle=5,ms=800",
            "garbage:cycle=5",
        ] {
            assert_eq!(parse(s, 4).map(|f| f.to_string()), Ok(s.to_string()));
        }
    }

    #[test]
    fn bad_values_are_named() {
        for (s, needle) in [
            ("kill:agent=0,cycle=3", "got 0"),
            ("kill:agent=5,cycle=3", "1..=4"),
            ("kill:agent=x,cycle=3", "\"x\""),
            ("kill:agent=1", "cycle"),
            ("stall:agent=1,cycle=2", "ms"),
            ("boom:cycle=1", "boom"),
            ("garbage:cycle=1", ">= 2"),
            ("kill:agent=1,cycle=2,speed=3", "speed"),
            // Loose syntax is refused, not read generously (issue 32).
            ("kill:agent=+1,cycle=2", "\"+1\""),
            (
                "kill:supervisor,supervisor,cycle=1",
                "supervisor given twice",
            ),
            ("kill:agent=1,,cycle=1", "empty part"),
            ("kill:agent=1,cycle=1,", "empty part"),
            ("kill:agent= 1,cycle=1", "\" 1\""),
        ] {
            let e = parse(s, 4).expect_err(s).to_string();
            assert!(e.contains(needle) && e.contains(s), "{s}: {e}");
        }
    }

    #[test]
    fn every_bad_message_is_rejected() {
        for k in 0..GARBAGE_UPDATES {
            assert!(
                bad_command(k, 6, 4)
                    .validate(RunSize {
                        agents: 4,
                        resources: 3
                    })
                    .is_err()
                    || k == 4,
                "command {k}"
            );
            let m = bad_plan(k, 6, 4);
            assert!(m.validate(AgentId(0), 4, 3).is_err() || k == 4, "plan {k}");
        }
    }
}
