//! `run.bin`: the run log, every update recorded exactly as the run goes
//! (docs/runlog.md has the format). The file is the magic `AGVLOG01`, then
//! records, each a little-endian `u32` payload length, a `u32` CRC-32 of the
//! payload, and the payload: one [`Record`] in bincode (serde, fixed-width
//! little-endian integers). The first record is the [`Header`] (the run's
//! world, every job spec as drawn, the knot vectors), then one
//! [`Record::Update`] per update, then [`Record::End`] when the run ended in
//! order. A run killed mid-way leaves a log readable up to its last whole
//! record; [`read`] detects a cut or corrupted tail and says where it stopped.

use std::io::{BufWriter, Write};
use std::path::Path;

use anyhow::Context;
use serde::{Deserialize, Serialize};

use shared_types::{Trajectory, Vec2, MAX_CONTROL_POINTS};

pub use crate::report::Cost;
use crate::run::{CycleRecord, Progress, RunRecord, Status};
use factory::specs::Fleet;
use scenario::config::Scenario;

pub const MAGIC: [u8; 8] = *b"AGVLOG01";
/// The layout of the records: raised whenever a field changes.
pub const LOG_VERSION: u32 = 2;
/// A record longer than this is corruption, not data.
const MAX_RECORD: u32 = 256 << 20;

/// Largest run log read, bytes: it is read whole.
pub const MAX_LOG_BYTES: u64 = 4 << 30;
/// Most bytes one record may claim while it decodes (its strings and
/// sequences): a length field that asks for more is corruption, refused
/// before anything is allocated.
const MAX_DECODED: usize = 64 << 20;

fn config() -> impl bincode::config::Config {
    bincode::config::standard()
        .with_fixed_int_encoding()
        .with_little_endian()
}

fn decode_config() -> impl bincode::config::Config {
    bincode::config::standard()
        .with_fixed_int_encoding()
        .with_little_endian()
        .with_limit::<MAX_DECODED>()
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Record {
    Header(Box<Header>),
    Update(Box<UpdateRec>),
    End(EndRec),
}

/// The run as it started. Agents and resources are numbered from 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub log_version: u32,
    pub scenario: String,
    pub engine: String,
    pub clock: String,
    pub solver: String,
    pub seed: u64,
    pub created_utc: String,
    pub host: String,
    pub version: String,
    pub command_line: Vec<String>,
    /// The resolved config (after `--set`).
    pub config_toml: String,
    pub t_c_s: f64,
    pub t_p_s: f64,
    pub v_max_mps: f64,
    pub d_safe_m: f64,
    pub xi_m: f64,
    pub r_com_m: f64,
    pub floor_min: [f64; 2],
    pub floor_max: [f64; 2],
    pub resources: Vec<ResourceRec>,
    pub obstacles: Vec<ObstacleRec>,
    pub specs: Vec<SpecRec>,
    /// M.O.R.M.'s initial waiting time per resource, s.
    pub initial_wait_s: Vec<f64>,
    /// `knots[n]`: the clamped knot vector (`n + 4` values in [0, 1]) of a
    /// trajectory with `n` control points (empty below 4).
    pub knots: Vec<Vec<f64>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResourceRec {
    pub name: String,
    pub input: [f64; 2],
    pub output: [f64; 2],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObstacleRec {
    pub center: [f64; 2],
    pub radius_m: f64,
}

/// One agent's job spec as drawn.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpecRec {
    pub agent: u16,
    pub start: [f64; 2],
    pub t_init_s: f64,
    pub due_s: f64,
    /// Candidate resources (1-based) and the processing time at each, s.
    pub candidates: Vec<u8>,
    pub opt_s: Vec<f64>,
}

/// A trajectory exactly: start, duration, control points (the knots are the
/// header's `knots[points.len()]`, over normalized time `(t - t0) / T`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajRec {
    pub t0_s: f64,
    pub duration_s: f64,
    pub points: Vec<[f64; 2]>,
}

impl TrajRec {
    pub fn of(t: &Trajectory) -> Self {
        Self {
            t0_s: t.t0_s,
            duration_s: t.duration_s,
            points: t.control_points().iter().map(|p| [p.x, p.y]).collect(),
        }
    }

    /// The trajectory again: its start, duration and control points bit for
    /// bit (unused slots are zero); `None` when the record is not one.
    pub fn trajectory(&self) -> Option<Trajectory> {
        let n = self.points.len();
        let valid = (4..=MAX_CONTROL_POINTS).contains(&n)
            && self.duration_s.is_finite()
            && self.duration_s > 0.0
            && self.t0_s.is_finite();
        if !valid {
            return None;
        }
        let mut t = Trajectory::hold(Vec2::ZERO, self.t0_s);
        t.duration_s = self.duration_s;
        t.n_points = n as u32;
        for (k, p) in self.points.iter().enumerate() {
            t.points[k] = Vec2::new(p[0], p[1]);
        }
        Some(t)
    }
}

/// One navigating agent in one update.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentRec {
    pub agent: u16,
    pub resource_before: u8,
    pub resource: u8,
    /// The supervisor's decision: priority rank (0 highest), scheduling
    /// permission, conflicts, higher-priority neighbours (1-based agents).
    pub rank: u16,
    pub sch: bool,
    /// The liveness rule (docs/liveness.md): seen stalled, and why it gives
    /// way (`shared_types::Yield` as an integer; 0: it does not).
    pub stalled: bool,
    pub yielding: u8,
    pub conflicts: Vec<u16>,
    pub hp: Vec<u16>,
    /// The report's counts: conflicts seen in step 1, neighbours avoided in
    /// step 2 (timings.csv's `conflicts`, `neighbours`).
    pub n_conflicts: u32,
    pub n_neighbours: u32,
    pub step1_us: u64,
    pub step2_us: u64,
    pub step1_start_ns: u64,
    pub step2_start_ns: u64,
    pub searched_step1: bool,
    pub searched_step2: bool,
    pub violation_m: f64,
    pub stopped: bool,
    pub missed_step1: bool,
    pub missed_step2: bool,
    pub arrival_s: Option<f64>,
    /// The final trajectory, executed over `[from_s, to_s)` (to the next
    /// update, or to the arrival; `None`: not executed, the agent was done).
    pub final_trajectory: TrajRec,
    pub executed: Option<[f64; 2]>,
    pub presumed: Option<TrajRec>,
}

/// One update.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UpdateRec {
    pub cycle: u64,
    pub tau_s: f64,
    pub supervisor_us: u64,
    pub cycle_us: u64,
    /// Monotonic clock, ns: the tick and the last final (trace.json's times).
    pub tick_ns: u64,
    pub end_ns: u64,
    /// M.O.R.M.: the waiting times published, the agents released, the
    /// arrivals (agent, time, resource), the agents lost.
    pub waits_s: Vec<f64>,
    pub released: Vec<u16>,
    pub agents: Vec<AgentRec>,
    /// Dead agents at rest over the update: (agent, where).
    pub resting: Vec<(u16, [f64; 2])>,
    pub failed: Vec<u16>,
    /// M.O.R.M.'s queues: each arrival in this update joins its resource's
    /// queue: (agent, resource, arrival s, completion s).
    pub queued: Vec<(u16, u8, f64, f64)>,
}

/// How the run ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EndRec {
    pub ending: String,
    pub cycles: u64,
    pub trajectory_digest: String,
    /// The faults injected with `--inject` and carried out: (update, fault).
    pub faults: Vec<(u64, String)>,
}

/// The header of a run of `sc` with `fleet`.
pub fn header(sc: &Scenario, fleet: &Fleet, engine: &str, clock: &str, seed: u64) -> Header {
    let p = crate::provenance::Provenance::here(&sc.source_toml);
    let pr = &sc.params;
    let xy = |v: Vec2| [v.x, v.y];
    Header {
        log_version: LOG_VERSION,
        scenario: sc.name.clone(),
        engine: engine.into(),
        clock: clock.into(),
        solver: sc.solver_name.clone(),
        seed,
        created_utc: p.created_utc,
        host: p.host,
        version: p.version,
        command_line: p.command_line,
        config_toml: p.config_toml,
        t_c_s: pr.t_c_s,
        t_p_s: pr.t_p_s,
        v_max_mps: pr.v_max_mps,
        d_safe_m: pr.d_safe_m,
        xi_m: pr.xi_m,
        r_com_m: pr.r_com_m,
        floor_min: xy(pr.floor_min),
        floor_max: xy(pr.floor_max),
        resources: sc
            .resources
            .iter()
            .enumerate()
            .map(|(k, r)| ResourceRec {
                name: sc
                    .resource_name(shared_types::ResourceId(k as u8))
                    .to_string(),
                input: xy(r.input),
                output: xy(r.output),
            })
            .collect(),
        obstacles: sc
            .obstacles
            .iter()
            .map(|o| ObstacleRec {
                center: xy(o.center),
                radius_m: o.radius_m,
            })
            .collect(),
        specs: fleet
            .specs
            .iter()
            .map(|s| SpecRec {
                agent: s.agent.0 + 1,
                start: xy(s.start),
                t_init_s: s.t_init_s,
                due_s: s.due_s,
                candidates: s.candidates.iter().map(|c| c.0 + 1).collect(),
                opt_s: s.opt_s[..s.candidates.len()].to_vec(),
            })
            .collect(),
        initial_wait_s: fleet.initial_wait_s.clone(),
        knots: (0..=MAX_CONTROL_POINTS)
            .map(|n| match n {
                0..=3 => Vec::new(),
                _ => (0..n + 4)
                    .map(|j| shared_types::spline::knot(n, j))
                    .collect(),
            })
            .collect(),
    }
}

/// The record of one update; `completion_s` per agent (the record's) gives
/// the queue entries of its arrivals.
pub fn update(c: &CycleRecord, completion_s: &[Option<f64>]) -> UpdateRec {
    let one = |a: shared_types::AgentId| a.0 + 1;
    UpdateRec {
        cycle: c.cycle,
        tau_s: c.tau_s,
        supervisor_us: c.supervisor_us,
        cycle_us: c.cycle_us,
        tick_ns: c.stamps.tick_ns,
        end_ns: c.stamps.end_ns,
        waits_s: c.waits_s.clone(),
        released: c.released.iter().map(|&a| one(a)).collect(),
        agents: c
            .agents
            .iter()
            .map(|r| {
                let d = c.decisions.iter().find(|d| d.agent == r.agent);
                let presumed = c.presumed.iter().find(|(a, _)| *a == r.agent);
                AgentRec {
                    agent: one(r.agent),
                    resource_before: r.resource_before.0 + 1,
                    resource: r.resource.0 + 1,
                    rank: d.map_or(u16::MAX, |d| d.rank),
                    sch: r.sch,
                    stalled: d.is_some_and(|d| d.stalled),
                    yielding: d.and_then(|d| d.yielding).map_or(0, |y| y as u8),
                    conflicts: d.map_or(Vec::new(), |d| {
                        d.conflicts.iter().map(|&a| one(a)).collect()
                    }),
                    hp: d.map_or(Vec::new(), |d| d.hp.iter().map(|&a| one(a)).collect()),
                    n_conflicts: r.conflicts,
                    n_neighbours: r.neighbours,
                    step1_us: r.step1_us,
                    step2_us: r.step2_us,
                    step1_start_ns: r.step1_start_ns,
                    step2_start_ns: r.step2_start_ns,
                    searched_step1: r.searched_step1,
                    searched_step2: r.searched_step2,
                    violation_m: r.violation,
                    stopped: r.stopped,
                    missed_step1: r.missed_step1,
                    missed_step2: r.missed_step2,
                    arrival_s: r.arrival_s,
                    final_trajectory: TrajRec::of(&r.trajectory),
                    executed: c
                        .executed
                        .iter()
                        .find(|(a, _, _)| *a == r.agent)
                        .map(|&(_, from, to)| [from, to]),
                    presumed: presumed.map(|(_, t)| TrajRec::of(t)),
                }
            })
            .collect(),
        resting: c
            .resting
            .iter()
            .map(|&(a, q)| (one(a), [q.x, q.y]))
            .collect(),
        failed: c.failed.iter().map(|&a| one(a)).collect(),
        queued: c
            .agents
            .iter()
            .filter_map(|r| {
                let ta = r.arrival_s?;
                let ct = completion_s.get(r.agent.index()).copied().flatten()?;
                Some((one(r.agent), r.resource.0 + 1, ta, ct))
            })
            .collect(),
    }
}

/// A run's observer that also streams the log: each update's record is
/// written as soon as the update is recorded.
pub struct Logging<'a> {
    pub inner: &'a mut dyn Progress,
    pub log: Option<&'a mut Writer>,
    /// A streamed run's CSVs (a shift), written as each update is recorded.
    pub csv: Option<&'a mut crate::report::CsvStreams>,
}

impl Progress for Logging<'_> {
    fn update(&mut self, s: &Status) {
        self.inner.update(s);
    }

    fn recorded(&mut self, rec: &RunRecord) {
        self.inner.recorded(rec);
        if let (Some(w), Some(c)) = (self.log.as_mut(), rec.cycles.last()) {
            w.append(&Record::Update(Box::new(update(c, &rec.completion_s))));
        }
        if let (Some(w), Some(c)) = (self.csv.as_mut(), rec.cycles.last()) {
            // The next update's time, exactly as the run computes it.
            w.push_logged(c, (c.cycle + 1) as f64 * rec.t_c_s);
        }
    }
}

/// Writes records as the run goes; the first error stops the log (the run
/// goes on) and is kept for the end of the run.
pub struct Writer {
    w: Option<BufWriter<std::fs::File>>,
    pub error: Option<String>,
    pub bytes: u64,
    pub records: u64,
    /// Time spent encoding and writing, over the run.
    pub busy: std::time::Duration,
}

impl Writer {
    pub fn create(path: &Path, h: Header) -> anyhow::Result<Self> {
        let f =
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut w = Writer {
            w: Some(BufWriter::new(f)),
            error: None,
            bytes: 0,
            records: 0,
            busy: std::time::Duration::ZERO,
        };
        if let Some(b) = w.w.as_mut() {
            b.write_all(&MAGIC)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        w.bytes = MAGIC.len() as u64;
        w.append(&Record::Header(Box::new(h)));
        if let Some(e) = &w.error {
            anyhow::bail!("writing {}: {e}", path.display());
        }
        Ok(w)
    }

    pub fn append(&mut self, r: &Record) {
        let Some(w) = self.w.as_mut() else {
            return;
        };
        let started = std::time::Instant::now();
        let res = (|| -> anyhow::Result<u64> {
            let payload = bincode::serde::encode_to_vec(r, config())?;
            let len = u32::try_from(payload.len()).context("a record over 4 GiB")?;
            w.write_all(&len.to_le_bytes())?;
            w.write_all(&crc32fast::hash(&payload).to_le_bytes())?;
            w.write_all(&payload)?;
            // Each record reaches the file as it is recorded (docs/runlog.md):
            // a kill -9 of the orchestrator loses at most the update in flight.
            w.flush()?;
            Ok(8 + payload.len() as u64)
        })();
        self.busy += started.elapsed();
        match res {
            Ok(n) => {
                self.bytes += n;
                self.records += 1;
            }
            Err(e) => {
                self.error = Some(format!("{e:#}"));
                self.w = None;
            }
        }
    }

    /// Flushes; the log is complete on disk after this.
    pub fn finish(&mut self, end: EndRec) -> Option<String> {
        self.append(&Record::End(end));
        let started = std::time::Instant::now();
        if let Some(w) = self.w.as_mut() {
            if let Err(e) = w.flush() {
                self.error = Some(e.to_string());
            }
        }
        self.busy += started.elapsed();
        self.w = None;
        self.error.clone()
    }
}

/// A log as read: its header, every whole update, its end if written, and
/// where and why reading stopped early.
#[derive(Debug, Clone)]
pub struct Log {
    pub header: Header,
    pub updates: Vec<UpdateRec>,
    pub end: Option<EndRec>,
    /// `Some((offset, why))` when the file ends in a cut or corrupted record.
    pub stopped: Option<(u64, String)>,
}

/// Reads `path`: an error only when not even the header can be read.
pub fn read(path: &Path) -> anyhow::Result<Log> {
    let bytes = scenario::files::read_regular(path, MAX_LOG_BYTES, "a run log")
        .map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?;
    parse(&bytes).with_context(|| format!("reading {}", path.display()))
}

/// [`read`] on bytes.
pub fn parse(bytes: &[u8]) -> anyhow::Result<Log> {
    if bytes.len() < MAGIC.len() || bytes[..MAGIC.len()] != MAGIC {
        anyhow::bail!("not a run log (no AGVLOG01 at its start)");
    }
    let mut at = MAGIC.len();
    let next = |at: &mut usize| -> Result<Option<Record>, String> {
        let rest = &bytes[*at..];
        if rest.is_empty() {
            return Ok(None);
        }
        if rest.len() < 8 {
            return Err(format!(
                "a record cut in its length and checksum ({} bytes)",
                rest.len()
            ));
        }
        let len = u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]);
        let crc = u32::from_le_bytes([rest[4], rest[5], rest[6], rest[7]]);
        if len > MAX_RECORD {
            return Err(format!("a record length of {len} bytes (corrupted)"));
        }
        let Some(payload) = rest.get(8..8 + len as usize) else {
            return Err(format!(
                "a record cut short: {} of its {len} bytes",
                rest.len() - 8
            ));
        };
        if crc32fast::hash(payload) != crc {
            return Err("a record whose checksum does not match (corrupted)".into());
        }
        let (r, used) = bincode::serde::decode_from_slice::<Record, _>(payload, decode_config())
            .map_err(|e| match e {
                bincode::error::DecodeError::LimitExceeded => format!(
                    "a record whose lengths claim more than {MAX_DECODED} bytes (corrupted)"
                ),
                e => format!("a record that does not decode ({e})"),
            })?;
        if used != payload.len() {
            return Err("a record with bytes left over (corrupted)".into());
        }
        *at += 8 + len as usize;
        Ok(Some(r))
    };
    let header = match next(&mut at) {
        Ok(Some(Record::Header(h))) => *h,
        Ok(_) => anyhow::bail!("the first record is not the header"),
        Err(e) => anyhow::bail!("the header: {e}"),
    };
    if header.log_version != LOG_VERSION {
        anyhow::bail!(
            "log version {} (this orchestrator reads {LOG_VERSION})",
            header.log_version
        );
    }
    let mut log = Log {
        header,
        updates: Vec::new(),
        end: None,
        stopped: None,
    };
    loop {
        let offset = at as u64;
        match next(&mut at) {
            Ok(None) => break,
            Ok(Some(Record::Update(u))) if log.end.is_none() => log.updates.push(*u),
            Ok(Some(Record::End(e))) if log.end.is_none() => log.end = Some(e),
            Ok(Some(_)) => {
                log.stopped = Some((offset, "a record out of place".into()));
                break;
            }
            Err(why) => {
                log.stopped = Some((offset, why));
                break;
            }
        }
    }
    Ok(log)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A header of the embedded default and one update of it.
    pub(crate) fn sample() -> (Header, UpdateRec) {
        let sc = scenario::config::parse_with(
            scenario::config::DEFAULT_CONFIG,
            scenario::config::DEFAULT_CONFIG_NAME,
            &[],
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let fleet = factory::specs::fleet(&sc, 1);
        let h = header(&sc, &fleet, "inprocess", "lockstep", 1);
        let tr = Trajectory::hold(Vec2::new(1.0, 2.0), 0.5);
        let u = UpdateRec {
            cycle: 1,
            tau_s: 0.5,
            supervisor_us: 10,
            cycle_us: 20,
            tick_ns: 1,
            end_ns: 2,
            waits_s: vec![1.0, 2.0],
            released: vec![1, 2],
            agents: vec![AgentRec {
                agent: 1,
                resource_before: 1,
                resource: 2,
                rank: 0,
                sch: true,
                stalled: true,
                yielding: 2,
                conflicts: vec![2],
                hp: vec![],
                n_conflicts: 1,
                n_neighbours: 0,
                step1_us: 5,
                step2_us: 6,
                step1_start_ns: 7,
                step2_start_ns: 8,
                searched_step1: true,
                searched_step2: false,
                violation_m: 0.0,
                stopped: false,
                missed_step1: false,
                missed_step2: false,
                arrival_s: Some(0.7),
                final_trajectory: TrajRec::of(&tr),
                executed: Some([0.5, 0.7]),
                presumed: None,
            }],
            resting: vec![(3, [4.0, 5.0])],
            failed: vec![3],
            queued: vec![(1, 2, 0.7, 3.7)],
        };
        (h, u)
    }

    fn bytes_of(records: &[Record]) -> Vec<u8> {
        let mut b = MAGIC.to_vec();
        for r in records {
            let p = bincode::serde::encode_to_vec(r, config()).unwrap_or_default();
            b.extend_from_slice(&(p.len() as u32).to_le_bytes());
            b.extend_from_slice(&crc32fast::hash(&p).to_le_bytes());
            b.extend_from_slice(&p);
        }
        b
    }

    /// What is written is read back exactly, trajectories bit for bit.
    #[test]
    fn records_read_back_exactly() {
        let (h, u) = sample();
        let end = EndRec {
            ending: "done".into(),
            cycles: 2,
            trajectory_digest: "x".into(),
            faults: vec![(3, "kill:agent=2,cycle=3".into())],
        };
        let b = bytes_of(&[
            Record::Header(Box::new(h.clone())),
            Record::Update(Box::new(u.clone())),
            Record::End(end.clone()),
        ]);
        let log = parse(&b).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(log.header, h);
        assert_eq!(log.updates, vec![u.clone()]);
        assert_eq!(log.end, Some(end));
        assert!(log.stopped.is_none());
        let t = u.agents[0].final_trajectory.trajectory();
        let want = Trajectory::hold(Vec2::new(1.0, 2.0), 0.5);
        let t = t.unwrap_or_else(|| panic!("no trajectory"));
        assert_eq!(t.control_points(), want.control_points());
        assert_eq!((t.t0_s, t.duration_s), (want.t0_s, want.duration_s));
        assert_eq!(h.knots[10].len(), 14);
    }

    /// Cut anywhere, a log never panics: the header is an error, the rest
    /// stops at the last whole record.
    #[test]
    fn a_log_cut_anywhere_reads_to_its_last_whole_record() {
        let (h, u) = sample();
        let b = bytes_of(&[
            Record::Header(Box::new(h)),
            Record::Update(Box::new(u.clone())),
            Record::Update(Box::new(u)),
        ]);
        let whole = parse(&b).map(|l| l.updates.len()).unwrap_or(0);
        assert_eq!(whole, 2);
        for cut in 0..b.len() {
            if let Ok(log) = parse(&b[..cut]) {
                assert!(log.updates.len() < 2);
                assert!(log.stopped.is_some() || log.updates.len() < 2);
            }
        }
    }
}
