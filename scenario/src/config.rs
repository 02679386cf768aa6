//! Scenario configuration: a TOML file read in two layers, raw (serde, unknown keys
//! rejected, every parse error with its field path) then validated into a
//! [`Scenario`] (every problem reported at once, with its path and value).

use std::collections::HashSet;
use std::fmt;
use std::path::Path;

use serde::Deserialize;

use agent::panoc::PanocConfig;
use agent::problem::Sampling;
use agent::pso::PsoConfig;
use agent::solver::SolverKind;
use agent::SolverConfig;
use shared_types::{
    Obstacle, PlanningParams, ResourceId, ResourceSite, Vec2, MAX_AGENTS, MAX_CANDIDATES,
    MAX_CONTROL_POINTS, MAX_OBSTACLES, MAX_RESOURCES,
};

use crate::check::Check;
pub use crate::check::{ConfigError, MAX_TIME_S};

/// Longest `global.prefix`: the run id and iceoryx2's own names are appended, and
/// listener socket paths must fit 108 bytes.
pub const MAX_PREFIX_LEN: usize = 10;

/// Largest config file read, bytes.
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;
/// Largest coordinate or length, m.
pub const MAX_LENGTH_M: f64 = 1e5;
/// Shortest update period `T_c`, s.
pub const MIN_T_C_S: f64 = 0.01;
/// Most updates a run may have (`time_limit_s / T_c`).
pub const MAX_UPDATES: f64 = 1e6;
/// Most PSO evaluations per solve (`particles x iterations`).
pub const MAX_EVALUATIONS: u64 = 4_000_000;

/// The default scenario, compiled in: what `orchestrator run` plays without a file.
pub const DEFAULT_CONFIG: &str = include_str!("../../configs/performance.toml");
pub const DEFAULT_CONFIG_NAME: &str = "configs/performance.toml (embedded)";

/// All problems found in a config.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct ConfigErrors {
    pub source_name: String,
    pub errors: Vec<ConfigError>,
}

impl fmt::Display for ConfigErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "invalid config {} ({} problem{}):",
            self.source_name,
            self.errors.len(),
            if self.errors.len() == 1 { "" } else { "s" }
        )?;
        for e in &self.errors {
            writeln!(f, "  {e}")?;
        }
        Ok(())
    }
}

// ---------------------------------------------------------------- raw layer

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    pub scenario: RawScenario,
    pub planning: RawPlanning,
    pub floor: RawFloor,
    #[serde(default)]
    pub solver: RawSolver,
    #[serde(default)]
    pub queue: RawQueue,
    pub resources: Vec<RawResource>,
    #[serde(default)]
    pub obstacles: Vec<RawObstacle>,
    #[serde(default)]
    pub passages: Vec<RawPassage>,
    #[serde(default)]
    pub agents: Vec<RawAgent>,
    pub random: Option<RawRandom>,
    #[serde(default)]
    pub global: RawGlobal,
    #[serde(default)]
    pub runtime: RawRuntime,
    /// A shift (algorithm.md §10 \[extension\]): products with routings.
    pub shift: Option<crate::shift::RawShift>,
    #[serde(default)]
    pub products: Vec<crate::shift::RawProduct>,
    #[serde(default)]
    pub breakdowns: Vec<crate::shift::RawBreakdown>,
    /// Agents on other hosts (feature `net`).
    #[serde(default)]
    pub hosts: Vec<crate::hosts::RawHost>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawScenario {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub seed: u64,
    pub time_limit_s: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawPlanning {
    pub t_c_s: f64,
    pub t_p_s: f64,
    pub v_max_mps: f64,
    pub d_safe_m: f64,
    pub xi_m: f64,
    pub r_com_m: f64,
    pub control_points: u32,
    pub anticipation: bool,
    /// IP margin to overtake in the priority order (0: the paper's plain order).
    #[serde(default = "default_hysteresis")]
    pub priority_hysteresis: f64,
    /// Completion-time margin to change resource, s (0: the paper's argmin;
    /// default 0.5, docs/liveness.md "Hysteresis").
    #[serde(default = "default_switch_margin")]
    pub switch_margin_s: f64,
}

/// A point or range: exactly two numbers (serde would drop a third silently).
fn pair<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
    let v: Vec<f64> = Deserialize::deserialize(d)?;
    match v[..] {
        [a, b] => Ok([a, b]),
        _ => Err(serde::de::Error::invalid_length(
            v.len(),
            &"exactly 2 numbers, [x, y] or [lo, hi]",
        )),
    }
}

fn pair_opt<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<[f64; 2]>, D::Error> {
    pair(d).map(Some)
}

fn default_hysteresis() -> f64 {
    PlanningParams::default().priority_hysteresis
}

fn default_switch_margin() -> f64 {
    PlanningParams::default().switch_margin_s
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawFloor {
    #[serde(deserialize_with = "pair")]
    pub min: [f64; 2],
    #[serde(deserialize_with = "pair")]
    pub max: [f64; 2],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawSolver {
    /// `pso` (particle swarm) or `panoc` (gradient-based, algorithm.md §10).
    pub kind: String,
    /// PSO: swarm size.
    pub particles: u32,
    /// PSO: iterations.
    pub iterations: u32,
    /// Wall-clock budget per optimization, ms; 0 = off (a seed fixes the result).
    pub wall_budget_ms: f64,
    pub path_samples: u32,
    pub conflict_samples: u32,
    pub window_samples: u32,
    pub due_weight: f64,
    /// OPT1's passing side: extra cost of deviating left of the guess (per m
    /// s); 0: the paper's symmetric objective (docs/liveness.md).
    pub pass_side_weight: f64,
    /// PANOC: starts optimized per solve (the best by smooth cost).
    pub panoc_starts: u32,
    /// PANOC: iterations per penalty round.
    pub panoc_iterations: u32,
    /// PANOC: penalty rounds per start (weight x10 each).
    pub panoc_rounds: u32,
    /// PANOC: tightening of hard distance constraints in the smooth problem, m.
    pub panoc_margin_m: f64,
}

impl Default for RawSolver {
    fn default() -> Self {
        let p = PsoConfig::default();
        let g = PanocConfig::default();
        let s = Sampling::default();
        Self {
            kind: SolverKind::default().name().into(),
            particles: p.particles as u32,
            iterations: p.iterations as u32,
            wall_budget_ms: 0.0,
            path_samples: s.path_samples as u32,
            conflict_samples: s.conflict_samples as u32,
            window_samples: s.window_samples as u32,
            due_weight: s.due_weight,
            pass_side_weight: s.pass_side_weight,
            panoc_starts: g.starts as u32,
            panoc_iterations: g.iterations as u32,
            panoc_rounds: g.rounds as u32,
            panoc_margin_m: g.margin_m,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawQueue {
    /// `fifo`: each resource processes arrivals in order (algorithm.md §1);
    /// `fixed`: every arrival waits the resource's `wait_s`.
    pub mode: String,
}

impl Default for RawQueue {
    fn default() -> Self {
        Self {
            mode: "fifo".into(),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawResource {
    pub name: String,
    #[serde(deserialize_with = "pair")]
    pub input: [f64; 2],
    #[serde(default, deserialize_with = "pair_opt")]
    pub output: Option<[f64; 2]>,
    /// Initial waiting time (fifo) or fixed waiting time (fixed), s.
    #[serde(default)]
    pub wait_s: f64,
    /// Processing time at this resource when an agent does not give its own, s.
    pub opt_s: Option<f64>,
    /// "machine" (the default), "load" or "unload" (a shift's stations).
    pub kind: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawObstacle {
    #[serde(deserialize_with = "pair")]
    pub center: [f64; 2],
    pub radius_m: f64,
}

/// A one-way passage: a rectangle crossed along its longer side
/// (docs/liveness.md).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawPassage {
    #[serde(deserialize_with = "pair")]
    pub min: [f64; 2],
    #[serde(deserialize_with = "pair")]
    pub max: [f64; 2],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawAgent {
    #[serde(deserialize_with = "pair")]
    pub start: [f64; 2],
    #[serde(default)]
    pub t_init_s: f64,
    pub due_s: f64,
    pub candidates: Vec<String>,
    /// Processing time per candidate (same order); defaults to each resource's.
    pub opt_s: Option<Vec<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawRandom {
    pub agents: u32,
    /// Agents sharing a start (a resource output) are released this far apart, s.
    pub release_gap_s: f64,
    pub candidates_min: u32,
    pub candidates_max: u32,
    #[serde(deserialize_with = "pair")]
    pub opt_s: [f64; 2],
    #[serde(deserialize_with = "pair")]
    pub initial_wait_s: [f64; 2],
    #[serde(deserialize_with = "pair")]
    pub due_slack_s: [f64; 2],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawGlobal {
    /// Prefix of every shared-memory object of a run (a unique suffix is added).
    pub prefix: String,
}

impl Default for RawGlobal {
    fn default() -> Self {
        Self {
            prefix: "agvfleet_".into(),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawRuntime {
    /// How long every process may take to report ready, s.
    pub startup_timeout_s: f64,
    /// Realtime clock: share of `T_c` by which step 1 must be done.
    pub step1_deadline_frac: f64,
    /// Realtime clock: share of `T_c` by which step 2 must be done.
    pub step2_deadline_frac: f64,
    /// Which cores each process may use (absent: the OS chooses).
    pub cpu_affinity: Option<RawAffinity>,
    /// SCHED_FIFO / SCHED_RR priority of the supervisor and the agents, 1..=99
    /// (0: the normal time-sharing scheduler).
    pub realtime_priority: i64,
    /// `fifo` or `rr` (with `realtime_priority`).
    pub realtime_policy: String,
    /// `mlockall` in the supervisor and the agents: no page of theirs is
    /// swapped out or faulted in during a run.
    pub lock_memory: bool,
}

impl Default for RawRuntime {
    fn default() -> Self {
        Self {
            startup_timeout_s: 20.0,
            step1_deadline_frac: 0.45,
            step2_deadline_frac: 0.9,
            cpu_affinity: None,
            realtime_priority: 0,
            realtime_policy: "fifo".into(),
            lock_memory: false,
        }
    }
}

/// `[runtime.cpu_affinity]`: core lists (as `nproc` and `taskset` number them).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawAffinity {
    pub orchestrator: Option<Vec<i64>>,
    pub supervisor: Option<Vec<i64>>,
    pub agents: Option<Vec<i64>>,
    /// `true` (the default): agent `Ai` runs on one core of `agents`,
    /// round-robin; `false`: every agent may use all of them.
    pub spread: Option<bool>,
}

// ---------------------------------------------------------------- validated

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum QueueMode {
    Fifo,
    Fixed,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ExplicitAgent {
    pub start: Vec2,
    pub t_init_s: f64,
    pub due_s: f64,
    pub candidates: Vec<ResourceId>,
    pub opt_s: Vec<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RandomRules {
    pub agents: usize,
    pub release_gap_s: f64,
    pub candidates: (usize, usize),
    pub opt_s: (f64, f64),
    pub initial_wait_s: (f64, f64),
    pub due_slack_s: (f64, f64),
}

#[derive(Debug, Clone, PartialEq)]
pub enum AgentsSpec {
    Explicit(Vec<ExplicitAgent>),
    Random(RandomRules),
    /// A shift's fleet: this many agents, each parked at its place at first.
    Shift(usize),
}

#[derive(Debug, Clone, PartialEq)]
pub struct RuntimeSettings {
    pub startup_timeout_s: f64,
    pub step1_deadline_frac: f64,
    pub step2_deadline_frac: f64,
    pub placement: crate::placement::Placement,
}

/// A validated scenario: everything a run needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    pub seed: u64,
    pub time_limit_s: f64,
    pub params: PlanningParams,
    pub resources: Vec<ResourceSite>,
    pub resource_names: Vec<String>,
    /// Initial (fifo) or fixed waiting time per resource, s.
    pub wait_s: Vec<f64>,
    pub obstacles: Vec<Obstacle>,
    /// One-way passages (`[[passages]]`).
    pub passages: Vec<shared_types::Passage>,
    pub queue: QueueMode,
    pub agents: AgentsSpec,
    pub solver: SolverConfig,
    pub solver_name: String,
    /// Wall-clock budget per optimization, ms (None: off).
    pub wall_budget_ms: Option<f64>,
    pub prefix: String,
    pub runtime: RuntimeSettings,
    /// Problems that do not stop a run (e.g. `R_com` below the safe bound).
    pub warnings: Vec<String>,
    /// The config text this scenario was read from, after `--set`.
    pub source_toml: String,
    /// What each resource is (by resource id): parking places come last.
    pub kinds: Vec<crate::shift::ResourceKind>,
    /// A shift's products and parking (`None`: the paper's one operation per
    /// agent).
    pub shift: Option<crate::shift::Shift>,
    /// Resource breakdowns (`[[breakdowns]]`, `--inject breakdown:...`).
    pub breakdowns: Vec<crate::shift::Breakdown>,
    /// Where the agents run (`[[hosts]]`; empty: all on this machine).
    pub hosts: Vec<crate::hosts::HostSpec>,
}

impl Scenario {
    pub fn agent_count(&self) -> usize {
        match &self.agents {
            AgentsSpec::Explicit(v) => v.len(),
            AgentsSpec::Random(r) => r.agents,
            AgentsSpec::Shift(n) => *n,
        }
    }

    /// Overrides the solver of OPT1/OPT2 (`solver.kind`).
    pub fn set_solver(&mut self, kind: agent::solver::SolverKind) {
        self.solver.kind = kind;
        self.solver_name = kind.name().to_string();
    }

    /// Overrides the agent count (random specs only).
    pub fn with_agents(mut self, n: usize) -> Result<Self, ConfigErrors> {
        let err = |m: String| ConfigErrors {
            source_name: "--agents".into(),
            errors: vec![ConfigError {
                path: "--agents".into(),
                message: m,
            }],
        };
        match &mut self.agents {
            AgentsSpec::Random(r) => {
                if n == 0 || n > MAX_AGENTS {
                    return Err(err(format!("{n} is out of range 1..={MAX_AGENTS}")));
                }
                r.agents = n;
                Ok(self)
            }
            AgentsSpec::Shift(count) => {
                let places = self.shift.as_ref().map_or(0, |s| s.parking.len());
                if n == 0 || n > places {
                    return Err(err(format!(
                        "{n} is out of range 1..={places} (a shift needs a parking place per agent)"
                    )));
                }
                *count = n;
                Ok(self)
            }
            AgentsSpec::Explicit(v) => {
                if n == v.len() {
                    Ok(self)
                } else {
                    Err(err(format!(
                        "{n} given, but this scenario lists its {} agents explicitly (only a [random] section can be resized)",
                        v.len()
                    )))
                }
            }
        }
    }

    pub fn resource_name(&self, r: ResourceId) -> &str {
        self.resource_names
            .get(r.index())
            .map(|s| s.as_str())
            .unwrap_or("?")
    }
}

/// Applies `--set KEY=VALUE` overrides to config text. `KEY` is a dotted path
/// (`planning.t_c_s`, `agents[1].start` for the second `[[agents]]`), created
/// where it is missing; `VALUE` is read as a TOML value (`0.4`, `[2.0, 9.0]`,
/// `"pso"`), a bare word that is not one as a string (`pso`). The result is then
/// validated like any file, with the same field paths.
pub fn with_overrides(
    text: &str,
    sets: &[String],
    source_name: &str,
) -> Result<String, ConfigErrors> {
    if sets.is_empty() {
        return Ok(text.to_string());
    }
    let fail = |path: &str, message: String| ConfigErrors {
        source_name: source_name.to_string(),
        errors: vec![ConfigError {
            path: path.to_string(),
            message,
        }],
    };
    let mut doc: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| fail("", e.message().to_string()))?;
    for set in sets {
        let Some((key, value)) = set.split_once('=') else {
            return Err(fail(set, format!("--set {set:?}: expected KEY=VALUE")));
        };
        let key = key.trim();
        let value = value.trim();
        let parsed = format!("v = {value}")
            .parse::<toml::Table>()
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.to_string()));
        set_key(&mut doc, key, parsed).map_err(|m| fail(key, format!("--set {set:?}: {m}")))?;
    }
    toml::to_string(&doc).map_err(|e| fail("", e.to_string()))
}

/// The deepest key `--set` takes (`products[0].operations[1].candidates` is
/// 3): a deeper one is no key of a config, and would nest tables without end.
const MAX_KEY_DEPTH: usize = 8;

/// Sets `key` (dotted, with `[i]` for arrays of tables) in `doc` to `value`.
fn set_key(doc: &mut toml::Table, key: &str, value: toml::Value) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.len() > MAX_KEY_DEPTH {
        return Err(format!(
            "{} levels deep: no key of a config has more than {MAX_KEY_DEPTH}",
            parts.len()
        ));
    }
    let valid = |p: &str| !p.is_empty() && p.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    let mut table = doc;
    for (k, part) in parts.iter().enumerate() {
        let (name, index) = match part.split_once('[') {
            Some((n, rest)) => {
                let i = rest
                    .strip_suffix(']')
                    .and_then(|i| i.parse::<usize>().ok())
                    .ok_or_else(|| format!("{part:?} is not NAME[INDEX]"))?;
                (n, Some(i))
            }
            None => (*part, None),
        };
        if !valid(name) {
            return Err(format!("{part:?} is not a key"));
        }
        let last = k + 1 == parts.len();
        if last && index.is_none() {
            table.insert(name.to_string(), value);
            return Ok(());
        }
        let entry = table
            .entry(name.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        let next = match (entry, index) {
            (toml::Value::Array(items), Some(i)) => {
                let n = items.len();
                let item = items
                    .get_mut(i)
                    .ok_or_else(|| format!("{name} has {n} entries, [{i}] is not one"))?;
                if last {
                    *item = value;
                    return Ok(());
                }
                item
            }
            (_, Some(_)) => return Err(format!("{name} is not an array")),
            (v, None) => v,
        };
        table = match next {
            toml::Value::Table(t) => t,
            _ => return Err(format!("{name} is a value, not a table")),
        };
    }
    Ok(())
}

/// Reads and validates a config file.
pub fn load(path: &Path) -> Result<Scenario, ConfigErrors> {
    load_with(path, &[])
}

/// Reads a config file, applies `--set` overrides ([`with_overrides`]) and
/// validates the result.
pub fn load_with(path: &Path, sets: &[String]) -> Result<Scenario, ConfigErrors> {
    let name = path.display().to_string();
    let fail = |message: String| ConfigErrors {
        source_name: name.clone(),
        errors: vec![ConfigError {
            path: String::new(),
            message,
        }],
    };
    let bytes = crate::files::read_regular(path, MAX_CONFIG_BYTES, "a config").map_err(fail)?;
    let text = String::from_utf8(bytes).map_err(|_| fail("not UTF-8 text: not a config".into()))?;
    parse_with(&text, &name, sets)
}

/// Parses config text, applies `--set` overrides and validates the result.
pub fn parse_with(
    text: &str,
    source_name: &str,
    sets: &[String],
) -> Result<Scenario, ConfigErrors> {
    let text = with_overrides(text, sets, source_name)?;
    let name = match sets.is_empty() {
        true => source_name.to_string(),
        false => format!("{source_name} with --set {}", sets.join(" --set ")),
    };
    parse(&text, &name)
}

/// Parses and validates config text.
pub fn parse(text: &str, source_name: &str) -> Result<Scenario, ConfigErrors> {
    let fail = |errors| ConfigErrors {
        source_name: source_name.to_string(),
        errors,
    };
    let de = toml::Deserializer::new(text);
    let raw: RawConfig = serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let msg = inner.message().trim().to_string();
        let at = inner
            .span()
            .map(|s| {
                let line = text[..s.start.min(text.len())].matches('\n').count() + 1;
                format!(" (line {line})")
            })
            .unwrap_or_default();
        // A value the TOML parser itself refuses (an integer beyond 64 bits)
        // has no serde path: the key is read off its line.
        let path = match path.as_str() {
            "." => inner
                .span()
                .and_then(|s| key_at(text, s.start))
                .unwrap_or_default(),
            _ => path,
        };
        fail(vec![ConfigError {
            path,
            message: format!("{msg}{at}"),
        }])
    })?;
    let mut sc = validate(raw).map_err(fail)?;
    sc.source_toml = text.to_string();
    Ok(sc)
}

/// The dotted key whose value stands at byte `at` of a TOML text: the key on
/// that line under the nearest table header (`[planning]`, `[[agents]]` with
/// its index).
fn key_at(text: &str, at: usize) -> Option<String> {
    let before = text.get(..at.min(text.len()))?;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let line = text[line_start..].lines().next()?;
    let key = line.split_once('=')?.0.trim().trim_matches('"');
    let mut table = String::new();
    for l in before[..line_start].lines().map(str::trim) {
        if let Some(name) = l.strip_prefix("[[").and_then(|r| r.split_once("]]")) {
            let name = name.0.trim();
            let k = before[..line_start]
                .lines()
                .filter(|x| x.trim().starts_with(&format!("[[{name}]]")))
                .count();
            table = format!("{name}[{}]", k.saturating_sub(1));
        } else if let Some(name) = l.strip_prefix('[').and_then(|r| r.split_once(']')) {
            table = name.0.trim().to_string();
        }
    }
    Some(if table.is_empty() {
        key.to_string()
    } else {
        format!("{table}.{key}")
    })
}

/// Validates a raw config section by section, in file order, collecting every
/// problem before giving up.
fn validate(raw: RawConfig) -> Result<Scenario, Vec<ConfigError>> {
    let mut c = Check {
        errors: Vec::new(),
        warnings: Vec::new(),
    };
    check_scenario(&raw.scenario, &mut c);
    check_planning(&raw.planning, &mut c);
    check_updates(&raw.scenario, &raw.planning, &mut c);
    let (floor_min, floor_max) = floor(&raw.floor, &mut c);
    let params = planning_params(&raw.planning, floor_min, floor_max, &mut c);
    let mut res = resources(&raw.resources, &params, &mut c);
    let obstacles = obstacles(&raw.obstacles, &res.sites, &params, &mut c);
    let passages = passages(&raw.passages, &res.sites, &params, &mut c);
    let kinds = crate::shift::kinds(raw.resources.iter().map(|r| r.kind.as_deref()), &mut c);
    let agents = match &raw.shift {
        None => {
            crate::shift::no_shift(&raw.products, &mut c);
            agents_spec(
                raw.random.as_ref(),
                &raw.agents,
                &res,
                &obstacles,
                &params,
                &mut c,
            )
        }
        Some(_) if raw.random.is_some() || !raw.agents.is_empty() => {
            c.err(
                "shift",
                "a shift brings its own agents: give [shift] agents, not [random] or [[agents]]",
            );
            AgentsSpec::Explicit(Vec::new())
        }
        Some(sh) => AgentsSpec::Shift(sh.agents as usize),
    };
    let mut kinds = kinds;
    let shift = raw.shift.as_ref().map(|sh| {
        let mut places = crate::shift::Places {
            names: &mut res.names,
            sites: &mut res.sites,
            wait_s: &mut res.wait_s,
            opt_s: &mut res.opt_s,
            kinds: &mut kinds,
        };
        crate::shift::shift(sh, &raw.products, &mut places, &obstacles, &params, &mut c)
    });
    let queue_raw = &raw.queue;
    let breakdowns = crate::shift::breakdowns(
        &raw.breakdowns,
        &res.names,
        &kinds,
        queue_raw.mode.as_str(),
        &mut c,
    );
    let (solver, wall_budget_ms) = solver(&raw.solver, &mut c);
    let queue = queue_mode(&raw.queue, &mut c);
    let prefix = global_prefix(&raw.global, &mut c);
    let runtime = runtime_settings(&raw.runtime, &mut c);
    let hosts = crate::hosts::check(&raw.hosts, &mut c);

    if !c.errors.is_empty() {
        return Err(c.errors);
    }
    Ok(Scenario {
        name: raw.scenario.name,
        description: raw.scenario.description,
        seed: raw.scenario.seed,
        time_limit_s: raw.scenario.time_limit_s,
        params,
        resources: res.sites,
        resource_names: res.names,
        wait_s: res.wait_s,
        obstacles,
        passages,
        queue,
        agents,
        solver_name: solver.kind.name().into(),
        solver,
        wall_budget_ms,
        prefix,
        runtime,
        warnings: c.warnings,
        source_toml: String::new(),
        kinds,
        shift,
        breakdowns,
        hosts,
    })
}

/// Checks `[scenario]`: a name and a positive time limit.
fn check_scenario(s: &RawScenario, c: &mut Check) {
    if s.name.trim().is_empty() {
        c.err("scenario.name", "must not be empty");
    } else if !plain_name(&s.name) {
        c.err(
            "scenario.name",
            format!(
                "{:?} is not a plain file name (it names the run's directory): letters, digits, spaces and - _ . ( ), not starting with '.', at most {MAX_NAME_LEN} characters",
                s.name
            ),
        );
    }
    c.positive("scenario.time_limit_s", s.time_limit_s);
    c.at_most(
        "scenario.time_limit_s",
        s.time_limit_s,
        MAX_TIME_S,
        "11.6 days",
    );
}

/// The longest scenario name (it names directories).
pub const MAX_NAME_LEN: usize = 64;

/// A name that can only be one file name in a directory: no separator, no
/// `..`, no hidden name, no control character.
pub fn plain_name(name: &str) -> bool {
    name.chars().count() <= MAX_NAME_LEN
        && !name.starts_with('.')
        && name
            .chars()
            .all(|c| c.is_alphanumeric() || " -_.()".contains(c))
}

/// Checks that the run has at most [`MAX_UPDATES`] updates (`time_limit_s / T_c`).
fn check_updates(s: &RawScenario, pl: &RawPlanning, c: &mut Check) {
    let updates = s.time_limit_s / pl.t_c_s;
    if updates.is_finite() && pl.t_c_s > 0.0 && updates > MAX_UPDATES {
        c.err(
            "scenario.time_limit_s",
            format!(
                "{} s at planning.t_c_s = {} s is {updates:.0} updates, more than {MAX_UPDATES}",
                s.time_limit_s, pl.t_c_s
            ),
        );
    }
}

/// Checks each `[planning]` value on its own and `T_p > T_c`; the checks that need
/// the floor and every other value are in [`planning_params`].
fn check_planning(pl: &RawPlanning, c: &mut Check) {
    c.positive("planning.t_c_s", pl.t_c_s);
    c.positive("planning.t_p_s", pl.t_p_s);
    c.positive("planning.v_max_mps", pl.v_max_mps);
    c.positive("planning.d_safe_m", pl.d_safe_m);
    c.non_negative("planning.xi_m", pl.xi_m);
    if pl.xi_m == 0.0 {
        c.err(
            "planning.xi_m",
            "must be above 0: the tracking tube (OPT2's starts are drawn inside it), got 0",
        );
    }
    c.positive("planning.r_com_m", pl.r_com_m);
    c.non_negative("planning.priority_hysteresis", pl.priority_hysteresis);
    c.non_negative("planning.switch_margin_s", pl.switch_margin_s);
    if pl.t_c_s.is_finite() && pl.t_c_s > 0.0 && pl.t_c_s < MIN_T_C_S {
        c.err(
            "planning.t_c_s",
            format!(
                "must be at least {MIN_T_C_S} s (no process ticks faster), got {}",
                pl.t_c_s
            ),
        );
    }
    for (path, v, max, why) in [
        ("planning.t_c_s", pl.t_c_s, 60.0, "s"),
        ("planning.t_p_s", pl.t_p_s, 600.0, "s"),
        ("planning.v_max_mps", pl.v_max_mps, 50.0, "m/s"),
        ("planning.d_safe_m", pl.d_safe_m, 100.0, "m"),
        ("planning.xi_m", pl.xi_m, 10.0, "m"),
        ("planning.r_com_m", pl.r_com_m, MAX_LENGTH_M, "m"),
        (
            "planning.priority_hysteresis",
            pl.priority_hysteresis,
            100.0,
            "IP units",
        ),
        (
            "planning.switch_margin_s",
            pl.switch_margin_s,
            MAX_TIME_S,
            "s",
        ),
    ] {
        c.at_most(path, v, max, why);
    }
    if pl.t_p_s.is_finite() && pl.t_c_s.is_finite() && pl.t_p_s <= pl.t_c_s {
        c.err(
            "planning.t_p_s",
            format!(
                "must exceed planning.t_c_s ({}) for the safety argument of (22)-(23), got {}",
                pl.t_c_s, pl.t_p_s
            ),
        );
    }
    if !(4..=MAX_CONTROL_POINTS as u32).contains(&pl.control_points) {
        c.err(
            "planning.control_points",
            format!(
                "must be in 4..={MAX_CONTROL_POINTS} (message capacity), got {}",
                pl.control_points
            ),
        );
    }
}

/// Checks `[floor]` (min below max in x and y) and returns its corners, m.
fn floor(f: &RawFloor, c: &mut Check) -> (Vec2, Vec2) {
    let lo = Vec2::new(f.min[0], f.min[1]);
    let hi = Vec2::new(f.max[0], f.max[1]);
    if !(lo.is_finite() && hi.is_finite() && lo.x < hi.x && lo.y < hi.y) {
        c.err(
            "floor",
            format!(
                "min must be below max in x and y, got min [{}, {}], max [{}, {}]",
                lo.x, lo.y, hi.x, hi.y
            ),
        );
    }
    for (path, v) in [("floor.min", lo), ("floor.max", hi)] {
        if v.x.abs().max(v.y.abs()) > MAX_LENGTH_M {
            c.err(
                path,
                format!(
                    "coordinates must be within ±{MAX_LENGTH_M} m, got [{}, {}]",
                    v.x, v.y
                ),
            );
        }
    }
    (lo, hi)
}

/// Builds the [`PlanningParams`] and, when nothing else is wrong so far, checks
/// `R_com` against the safety bounds (an error below `d_safe + 2 v_max T_c`, a
/// warning below `2 v_max T_p + d_safe + 2 xi`).
fn planning_params(
    pl: &RawPlanning,
    floor_min: Vec2,
    floor_max: Vec2,
    c: &mut Check,
) -> PlanningParams {
    let params = PlanningParams {
        reserved_2: 0,
        t_c_s: pl.t_c_s,
        t_p_s: pl.t_p_s,
        v_max_mps: pl.v_max_mps,
        d_safe_m: pl.d_safe_m,
        xi_m: pl.xi_m,
        r_com_m: pl.r_com_m,
        floor_min,
        floor_max,
        n_control_points: pl.control_points,
        anticipation: pl.anticipation as u32,
        reserved: 0,
        priority_hysteresis: pl.priority_hysteresis,
        switch_margin_s: pl.switch_margin_s,
    };
    if c.errors.is_empty() && params.r_com_m < params.interaction_reach_m() {
        // Safety (docs/safety.md): two agents this close can meet within one
        // period, so each must be in the other's neighbourhood.
        c.err(
            "planning.r_com_m",
            format!(
                "{} is below d_safe + 2 v_max T_c = {:.3}: agents out of range could collide within one period",
                params.r_com_m,
                params.interaction_reach_m()
            ),
        );
    } else if c.errors.is_empty() && params.r_com_m < params.min_safe_r_com_m() {
        c.warn(format!(
            "planning.r_com_m = {} is below 2 v_max T_p + d_safe + 2 xi = {:.3}: agents out of range may meet within T_p",
            params.r_com_m,
            params.min_safe_r_com_m()
        ));
    }
    params
}

/// The validated `[[resources]]`, one entry per resource in file order.
struct Resources {
    names: Vec<String>,
    sites: Vec<ResourceSite>,
    /// Initial (fifo) or fixed waiting time, s.
    wait_s: Vec<f64>,
    /// Default processing time for agents that give none, s.
    opt_s: Vec<Option<f64>>,
}

impl Resources {
    /// Index of the first resource with this name.
    fn id(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }
}

/// Checks `[[resources]]`: count, unique non-empty names, input and output on the
/// floor, non-negative waits, positive processing times.
fn resources(raw: &[RawResource], params: &PlanningParams, c: &mut Check) -> Resources {
    if raw.is_empty() || raw.len() > MAX_RESOURCES {
        c.err(
            "resources",
            format!(
                "needs 1..={MAX_RESOURCES} resources (message capacity), got {}",
                raw.len()
            ),
        );
    }
    let mut res = Resources {
        names: Vec::new(),
        sites: Vec::new(),
        wait_s: Vec::new(),
        opt_s: Vec::new(),
    };
    for (k, r) in raw.iter().enumerate() {
        let path = format!("resources[{k}]");
        if r.name.trim().is_empty() {
            c.err(format!("{path}.name"), "must not be empty");
        } else if res.names.contains(&r.name) {
            c.err(
                format!("{path}.name"),
                format!("duplicate resource name {:?}", r.name),
            );
        }
        res.names.push(r.name.clone());
        let input = c.body_point(&format!("{path}.input"), r.input, params);
        let output = match r.output {
            Some(o) => c.body_point(&format!("{path}.output"), o, params),
            None => input,
        };
        c.non_negative(&format!("{path}.wait_s"), r.wait_s);
        c.at_most(&format!("{path}.wait_s"), r.wait_s, MAX_TIME_S, "s");
        if let Some(o) = r.opt_s {
            c.positive(&format!("{path}.opt_s"), o);
            c.at_most(&format!("{path}.opt_s"), o, MAX_TIME_S, "s");
        }
        res.sites.push(ResourceSite {
            reserved: [0; 7],
            id: ResourceId(k as u8),
            input,
            output,
        });
        res.wait_s.push(r.wait_s);
        res.opt_s.push(r.opt_s);
    }
    res
}

/// Checks `[[obstacles]]`: count, centre on the floor, positive radius, and no
/// resource input or output within radius + `d_safe/2 + xi`.
fn obstacles(
    raw: &[RawObstacle],
    sites: &[ResourceSite],
    params: &PlanningParams,
    c: &mut Check,
) -> Vec<Obstacle> {
    if raw.len() > MAX_OBSTACLES {
        c.err(
            "obstacles",
            format!(
                "at most {MAX_OBSTACLES} obstacles (message capacity), got {}",
                raw.len()
            ),
        );
    }
    let mut obstacles = Vec::new();
    for (k, o) in raw.iter().enumerate() {
        let path = format!("obstacles[{k}]");
        let center = c.point(
            &format!("{path}.center"),
            o.center,
            params.floor_min,
            params.floor_max,
        );
        c.positive(&format!("{path}.radius_m"), o.radius_m);
        c.at_most(&format!("{path}.radius_m"), o.radius_m, MAX_LENGTH_M, "m");
        for (ri, r) in sites.iter().enumerate() {
            for (what, p) in [("input", r.input), ("output", r.output)] {
                if p.dist(center) < o.radius_m + params.d_safe_m / 2.0 + params.xi_m {
                    c.err(
                        path.clone(),
                        format!(
                            "covers resources[{ri}].{what} [{}, {}] (radius plus d_safe/2 + xi)",
                            p.x, p.y
                        ),
                    );
                }
            }
        }
        obstacles.push(Obstacle {
            center,
            radius_m: o.radius_m,
        });
    }
    obstacles
}

/// Checks `[[passages]]`: count, corners on the floor, `min` below `max`, and
/// no resource input inside one (an agent bound there would never leave it).
fn passages(
    raw: &[RawPassage],
    sites: &[ResourceSite],
    params: &PlanningParams,
    c: &mut Check,
) -> Vec<shared_types::Passage> {
    use shared_types::MAX_PASSAGES;
    if raw.len() > MAX_PASSAGES {
        c.err(
            "passages",
            format!(
                "at most {MAX_PASSAGES} passages (message capacity), got {}",
                raw.len()
            ),
        );
    }
    let mut out = Vec::new();
    for (k, r) in raw.iter().enumerate().take(MAX_PASSAGES) {
        let path = format!("passages[{k}]");
        let (lo, hi) = (params.floor_min, params.floor_max);
        let min = c.point(&format!("{path}.min"), r.min, lo, hi);
        let max = c.point(&format!("{path}.max"), r.max, lo, hi);
        if !(min.x < max.x && min.y < max.y) {
            c.err(
                format!("{path}.max"),
                format!(
                    "[{}, {}] must be above and right of min [{}, {}]",
                    max.x, max.y, min.x, min.y
                ),
            );
            continue;
        }
        let z = shared_types::Passage { min, max };
        for (ri, s) in sites.iter().enumerate() {
            if z.contains(s.input) {
                c.err(
                    path.clone(),
                    format!(
                        "contains resources[{ri}].input [{}, {}]",
                        s.input.x, s.input.y
                    ),
                );
            }
        }
        out.push(z);
    }
    out
}

/// Checks that exactly one of `[[agents]]` and `[random]` is given and validates it.
fn agents_spec(
    random: Option<&RawRandom>,
    explicit: &[RawAgent],
    res: &Resources,
    obstacles: &[Obstacle],
    params: &PlanningParams,
    c: &mut Check,
) -> AgentsSpec {
    match (random, explicit.is_empty()) {
        (Some(_), false) => {
            c.err("agents", "give either [[agents]] or [random], not both");
            AgentsSpec::Explicit(Vec::new())
        }
        (None, true) => {
            c.err(
                "agents",
                "no agents: give [[agents]] entries or a [random] section",
            );
            AgentsSpec::Explicit(Vec::new())
        }
        (Some(r), true) => AgentsSpec::Random(random_rules(r, res.sites.len(), params, c)),
        (None, false) => AgentsSpec::Explicit(explicit_agents(explicit, res, obstacles, params, c)),
    }
}

/// Checks `[random]`: agent count, release gap (at least `d_safe / v_max`),
/// candidate counts against the other resources, and the time ranges, s.
fn random_rules(
    r: &RawRandom,
    resource_count: usize,
    params: &PlanningParams,
    c: &mut Check,
) -> RandomRules {
    if r.agents == 0 || r.agents as usize > MAX_AGENTS {
        c.err(
            "random.agents",
            format!(
                "must be in 1..={MAX_AGENTS} (message capacity), got {}",
                r.agents
            ),
        );
    }
    c.positive("random.release_gap_s", r.release_gap_s);
    c.at_most("random.release_gap_s", r.release_gap_s, MAX_TIME_S, "s");
    for (path, v) in [
        ("random.opt_s", r.opt_s),
        ("random.initial_wait_s", r.initial_wait_s),
        ("random.due_slack_s", r.due_slack_s),
    ] {
        c.at_most(path, v[1], MAX_TIME_S, "s");
    }
    if r.release_gap_s.is_finite()
        && params.v_max_mps > 0.0
        && r.release_gap_s < params.d_safe_m / params.v_max_mps
    {
        c.err(
            "random.release_gap_s",
            format!(
                "{} s is shorter than d_safe / v_max = {:.3} s: agents released from one output would start too close",
                r.release_gap_s,
                params.d_safe_m / params.v_max_mps
            ),
        );
    }
    let others = resource_count.saturating_sub(1);
    let (cmin, cmax) = (r.candidates_min as usize, r.candidates_max as usize);
    if cmin == 0 || cmin > cmax || cmax > others.min(MAX_CANDIDATES) {
        c.err(
            "random.candidates_min",
            format!(
                "need 1 <= candidates_min <= candidates_max <= {} (other resources, at most {MAX_CANDIDATES}), got {cmin}..{cmax}",
                others.min(MAX_CANDIDATES)
            ),
        );
    }
    let opt = c.range("random.opt_s", r.opt_s);
    if opt.0 <= 0.0 {
        c.err(
            "random.opt_s",
            format!(
                "processing times must be positive, got [{}, {}]",
                r.opt_s[0], r.opt_s[1]
            ),
        );
    }
    RandomRules {
        agents: r.agents as usize,
        release_gap_s: r.release_gap_s,
        candidates: (cmin, cmax),
        opt_s: opt,
        initial_wait_s: c.range("random.initial_wait_s", r.initial_wait_s),
        due_slack_s: c.range("random.due_slack_s", r.due_slack_s),
    }
}

/// Checks `[[agents]]`: the count, each agent, then that no two agents released
/// together start closer than `d_safe`.
fn explicit_agents(
    raw: &[RawAgent],
    res: &Resources,
    obstacles: &[Obstacle],
    params: &PlanningParams,
    c: &mut Check,
) -> Vec<ExplicitAgent> {
    if raw.len() > MAX_AGENTS {
        c.err(
            "agents",
            format!(
                "at most {MAX_AGENTS} agents (message capacity), got {}",
                raw.len()
            ),
        );
    }
    let list: Vec<ExplicitAgent> = raw
        .iter()
        .enumerate()
        .map(|(k, a)| explicit_agent(&format!("agents[{k}]"), a, res, obstacles, params, c))
        .collect();
    check_release_gaps(&list, params, c);
    list
}

/// Checks one `[[agents]]` entry at `path`: start on the floor, release and due
/// times, s, candidates, processing times.
fn explicit_agent(
    path: &str,
    a: &RawAgent,
    res: &Resources,
    obstacles: &[Obstacle],
    params: &PlanningParams,
    c: &mut Check,
) -> ExplicitAgent {
    let start = c.body_point(&format!("{path}.start"), a.start, params);
    for (k, o) in obstacles.iter().enumerate() {
        // The margin the safety gate keeps from obstacles (docs/safety.md), and
        // the tube: a start closer than that violates it from the first instant.
        let keep = o.radius_m + params.d_safe_m / 2.0 + params.xi_m;
        if start.dist(o.center) < keep {
            c.err(
                format!("{path}.start"),
                format!(
                    "[{}, {}] is {:.3} m from obstacles[{k}]'s centre, within its radius plus d_safe/2 + xi = {keep:.3} m",
                    start.x,
                    start.y,
                    start.dist(o.center)
                ),
            );
        }
    }
    c.non_negative(&format!("{path}.t_init_s"), a.t_init_s);
    c.at_most(&format!("{path}.t_init_s"), a.t_init_s, MAX_TIME_S, "s");
    c.at_most(&format!("{path}.due_s"), a.due_s, MAX_TIME_S, "s");
    if !(a.due_s.is_finite() && a.due_s > a.t_init_s) {
        c.err(
            format!("{path}.due_s"),
            format!(
                "must be a number after t_init_s ({}), got {}",
                a.t_init_s, a.due_s
            ),
        );
    }
    let candidates = agent_candidates(path, &a.candidates, res, c);
    let opt_s = agent_opt_s(path, a, &candidates, res, c);
    ExplicitAgent {
        start,
        t_init_s: a.t_init_s,
        due_s: a.due_s,
        candidates,
        opt_s,
    }
}

/// Checks an agent's `candidates` (count, known, no duplicates) and returns the
/// ids of the known ones.
fn agent_candidates(
    path: &str,
    names: &[String],
    res: &Resources,
    c: &mut Check,
) -> Vec<ResourceId> {
    if names.is_empty() || names.len() > MAX_CANDIDATES {
        c.err(
            format!("{path}.candidates"),
            format!(
                "needs 1..={MAX_CANDIDATES} resources (message capacity), got {}",
                names.len()
            ),
        );
    }
    let mut cands = Vec::new();
    let mut seen = HashSet::new();
    for (j, name) in names.iter().enumerate() {
        match res.id(name) {
            Some(id) => {
                if !seen.insert(id) {
                    c.err(
                        format!("{path}.candidates[{j}]"),
                        format!("duplicate candidate {name:?}"),
                    );
                }
                cands.push(ResourceId(id as u8));
            }
            None => c.err(
                format!("{path}.candidates[{j}]"),
                format!(
                    "no resource named {name:?} (known: {})",
                    res.names.join(", ")
                ),
            ),
        }
    }
    cands
}

/// Checks an agent's `opt_s` (one positive time per candidate, s) or, without
/// one, takes each candidate resource's `opt_s`.
fn agent_opt_s(
    path: &str,
    a: &RawAgent,
    cands: &[ResourceId],
    res: &Resources,
    c: &mut Check,
) -> Vec<f64> {
    match &a.opt_s {
        Some(v) => {
            if v.len() != a.candidates.len() {
                c.err(
                    format!("{path}.opt_s"),
                    format!(
                        "needs one processing time per candidate ({}), got {}",
                        a.candidates.len(),
                        v.len()
                    ),
                );
            }
            for (j, &o) in v.iter().enumerate() {
                c.positive(&format!("{path}.opt_s[{j}]"), o);
                c.at_most(&format!("{path}.opt_s[{j}]"), o, MAX_TIME_S, "s");
            }
            v.clone()
        }
        None => cands
            .iter()
            .enumerate()
            .map(|(j, r)| match res.opt_s.get(r.index()).copied().flatten() {
                Some(o) => o,
                None => {
                    c.err(
                        format!("{path}.opt_s"),
                        format!(
                            "missing: candidate {:?} (candidates[{j}]) has no resource opt_s to default to",
                            res.names[r.index()]
                        ),
                    );
                    0.0
                }
            })
            .collect(),
    }
}

/// Checks that no two agents released within `d_safe / v_max` of each other start
/// closer than `d_safe + xi`, m: M.O.R.M. releases an agent only where no other
/// stands within `d_safe + xi` (`run::Player::release`), so a closer start
/// would hold it back silently.
fn check_release_gaps(list: &[ExplicitAgent], params: &PlanningParams, c: &mut Check) {
    let clear = params.d_safe_m + params.xi_m;
    for i in 0..list.len() {
        for j in i + 1..list.len() {
            let (a, b) = (&list[i], &list[j]);
            let gap = a.start.dist(b.start);
            let together = (a.t_init_s - b.t_init_s).abs() * params.v_max_mps < params.d_safe_m;
            if together && gap < clear {
                c.err(
                    format!("agents[{j}].start"),
                    format!(
                        "{gap:.3} m from agents[{i}].start, closer than d_safe + xi = {clear} m at release",
                    ),
                );
            }
        }
    }
}

/// Checks `[solver]` (kind, PSO, sampling and PANOC settings) and returns the
/// solver configuration and the wall-clock budget per optimization, ms (None: off).
fn solver(s: &RawSolver, c: &mut Check) -> (SolverConfig, Option<f64>) {
    let kind = SolverKind::from_name(&s.kind).unwrap_or_else(|| {
        let known: Vec<&str> = SolverKind::ALL.iter().map(|k| k.name()).collect();
        c.err(
            "solver.kind",
            format!("unknown solver {:?} (known: {})", s.kind, known.join(", ")),
        );
        SolverKind::default()
    });
    if s.particles < 2 {
        c.err(
            "solver.particles",
            format!("must be at least 2, got {}", s.particles),
        );
    }
    if s.iterations == 0 {
        c.err("solver.iterations", "must be at least 1, got 0");
    }
    c.count_at_most("solver.particles", s.particles, 4096, "memory per agent");
    c.count_at_most("solver.iterations", s.iterations, 100_000, "time per solve");
    let evaluations = s.particles as u64 * s.iterations as u64;
    if s.particles <= 4096 && s.iterations <= 100_000 && evaluations > MAX_EVALUATIONS {
        c.err(
            "solver.iterations",
            format!(
                "particles x iterations = {evaluations} evaluations per solve, more than {MAX_EVALUATIONS}"
            ),
        );
    }
    c.non_negative("solver.wall_budget_ms", s.wall_budget_ms);
    c.at_most("solver.wall_budget_ms", s.wall_budget_ms, 60_000.0, "ms");
    c.at_most("solver.due_weight", s.due_weight, 1e6, "weight");
    for (name, v) in [
        ("solver.path_samples", s.path_samples),
        ("solver.conflict_samples", s.conflict_samples),
        ("solver.window_samples", s.window_samples),
    ] {
        if !(2..=1000).contains(&v) {
            c.err(name, format!("must be in 2..=1000, got {v}"));
        }
    }
    c.non_negative("solver.due_weight", s.due_weight);
    c.non_negative("solver.pass_side_weight", s.pass_side_weight);
    c.at_most(
        "solver.pass_side_weight",
        s.pass_side_weight,
        100.0,
        "weight",
    );
    for (name, v, max) in [
        ("solver.panoc_starts", s.panoc_starts, 64),
        ("solver.panoc_iterations", s.panoc_iterations, 10_000),
        ("solver.panoc_rounds", s.panoc_rounds, 10),
    ] {
        if !(1..=max).contains(&v) {
            c.err(name, format!("must be in 1..={max}, got {v}"));
        }
    }
    if !(s.panoc_margin_m.is_finite() && (0.0..=1.0).contains(&s.panoc_margin_m)) {
        c.err(
            "solver.panoc_margin_m",
            format!("must be in [0, 1] m, got {}", s.panoc_margin_m),
        );
    }
    let config = SolverConfig {
        kind,
        pso: PsoConfig {
            particles: s.particles as usize,
            iterations: s.iterations as usize,
            ..PsoConfig::default()
        },
        panoc: PanocConfig {
            starts: s.panoc_starts as usize,
            iterations: s.panoc_iterations as usize,
            rounds: s.panoc_rounds as usize,
            margin_m: s.panoc_margin_m,
            ..PanocConfig::default()
        },
        sampling: Sampling {
            path_samples: s.path_samples as usize,
            conflict_samples: s.conflict_samples as usize,
            window_samples: s.window_samples as usize,
            due_weight: s.due_weight,
            pass_side_weight: s.pass_side_weight,
            ..Sampling::default()
        },
    };
    let wall_budget_ms = (s.wall_budget_ms > 0.0).then_some(s.wall_budget_ms);
    (config, wall_budget_ms)
}

/// Checks `[queue]`: `mode` is `fifo` or `fixed`.
fn queue_mode(q: &RawQueue, c: &mut Check) -> QueueMode {
    match q.mode.as_str() {
        "fifo" => QueueMode::Fifo,
        "fixed" => QueueMode::Fixed,
        other => {
            c.err(
                "queue.mode",
                format!("unknown mode {other:?} (known: fifo, fixed)"),
            );
            QueueMode::Fifo
        }
    }
}

/// Checks `[global]`: a prefix of 1..=[`MAX_PREFIX_LEN`] characters of
/// `[A-Za-z0-9_-]`, and returns it.
fn global_prefix(g: &RawGlobal, c: &mut Check) -> String {
    let prefix = g.prefix.clone();
    if prefix.is_empty()
        || prefix.len() > MAX_PREFIX_LEN
        || !prefix
            .chars()
            .all(|ch| ch.is_ascii_alphanumeric() || ch == '_' || ch == '-')
    {
        c.err(
            "global.prefix",
            format!(
                "must be 1..={MAX_PREFIX_LEN} characters of [A-Za-z0-9_-] (a longer one overflows the 108-byte socket path of the run's event listeners), got {prefix:?}"
            ),
        );
    } else if !prefix.starts_with(|ch: char| ch.is_ascii_alphabetic()) {
        c.err(
            "global.prefix",
            format!("must start with a letter (the children's command line would read {prefix:?} as a flag)"),
        );
    }
    prefix
}

/// Checks `[runtime]`: startup timeout, s, step deadlines as shares of `T_c` (step 1
/// before step 2).
fn runtime_settings(rt: &RawRuntime, c: &mut Check) -> RuntimeSettings {
    c.positive("runtime.startup_timeout_s", rt.startup_timeout_s);
    c.at_most(
        "runtime.startup_timeout_s",
        rt.startup_timeout_s,
        600.0,
        "s",
    );
    let t = rt.startup_timeout_s;
    if t.is_finite() && t > 0.0 && t < 0.5 {
        c.err(
            "runtime.startup_timeout_s",
            format!("must be at least 0.5 s (a fleet cannot start faster), got {t}"),
        );
    }
    for (name, v) in [
        ("runtime.step1_deadline_frac", rt.step1_deadline_frac),
        ("runtime.step2_deadline_frac", rt.step2_deadline_frac),
    ] {
        if !(v.is_finite() && v > 0.0 && v <= 1.0) {
            c.err(name, format!("must be in (0, 1], got {v}"));
        } else if v < 0.05 {
            c.err(
                name,
                format!("must be at least 0.05 (a step needs time to run), got {v}"),
            );
        }
    }
    if rt.step1_deadline_frac >= rt.step2_deadline_frac {
        c.err(
            "runtime.step1_deadline_frac",
            format!(
                "must be below runtime.step2_deadline_frac ({}), got {}",
                rt.step2_deadline_frac, rt.step1_deadline_frac
            ),
        );
    }
    RuntimeSettings {
        startup_timeout_s: rt.startup_timeout_s,
        step1_deadline_frac: rt.step1_deadline_frac,
        step2_deadline_frac: rt.step2_deadline_frac,
        placement: placement(rt, c),
    }
}

/// Checks `runtime.cpu_affinity`, `runtime.realtime_priority`,
/// `runtime.realtime_policy`: cores this process may use, a priority the policy
/// has.
fn placement(rt: &RawRuntime, c: &mut Check) -> crate::placement::Placement {
    use crate::placement::{available_cores, Placement, Policy};
    let available = available_cores();
    let mut cores = |name: &str, v: &Option<Vec<i64>>| -> Option<Vec<usize>> {
        let v = v.as_ref()?;
        let path = format!("runtime.cpu_affinity.{name}");
        if v.is_empty() {
            c.err(&path, "must list at least one core, got []");
            return None;
        }
        let mut out = Vec::new();
        for (k, &core) in v.iter().enumerate() {
            match usize::try_from(core) {
                Ok(u) if available.contains(&u) => out.push(u),
                _ => c.err(
                    format!("{path}[{k}]"),
                    format!(
                        "core {core} is not one this process may use (cores {})",
                        crate::placement::list(&available)
                    ),
                ),
            }
        }
        (out.len() == v.len()).then_some(out)
    };
    let a = rt.cpu_affinity.as_ref();
    let orchestrator = a.and_then(|a| cores("orchestrator", &a.orchestrator));
    let supervisor = a.and_then(|a| cores("supervisor", &a.supervisor));
    let agents = a.and_then(|a| cores("agents", &a.agents));
    let policy = match rt.realtime_policy.as_str() {
        "fifo" => Policy::Fifo,
        "rr" => Policy::RoundRobin,
        other => {
            c.err(
                "runtime.realtime_policy",
                format!("must be \"fifo\" or \"rr\", got {other:?}"),
            );
            Policy::Fifo
        }
    };
    let p = rt.realtime_priority;
    if !(0..=99).contains(&p) {
        c.err(
            "runtime.realtime_priority",
            format!("must be 0 (off) or 1..=99 (SCHED_FIFO / SCHED_RR), got {p}"),
        );
    }
    Placement {
        orchestrator,
        supervisor,
        agents,
        spread: a.and_then(|a| a.spread).unwrap_or(true),
        realtime: (1..=99).contains(&p).then_some((policy, p as i32)),
        lock_memory: rt.lock_memory,
    }
}
