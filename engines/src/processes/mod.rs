//! The multi-process engine: the supervisor and every agent as separate
//! processes exchanging fixed-layout messages over iceoryx2 shared memory. The
//! only module of the orchestrator that touches iceoryx2 or spawns processes.
//!
//! Life of a run: create every service of the run (`wire::ipc`, per-run prefix
//! and root; `ports`) -> publish the setup (world, parameters, job specs) as
//! the setup service's history -> spawn `supervisor` and N `agent` processes
//! (`children`) -> connect each to that history as its ports come up, and wait
//! until each is configured, against `runtime.startup_timeout_s`, polling
//! `try_wait()` -> one tick per update -> stop -> wait for every child (then kill what is left) -> remove the
//! run's `/dev/shm/<prefix>*` files and root directory. `Drop` does the stop and
//! cleanup too, so error paths leave nothing behind either.
//!
//! An update ([`Engine::cycle`]): pace (realtime) -> faults due (`inject`) ->
//! tick -> collect the batch and every final, reaping children that exit ->
//! assemble the reports.
//!
//! Clocks: `Lockstep` ticks as soon as every agent has published its final
//! trajectory; `Realtime` ticks every `T_c` of wall time, with step deadlines at
//! `runtime.step1_deadline_frac` / `step2_deadline_frac` of `T_c`; an agent whose
//! final trajectory has not arrived when the period ends is recorded stopped
//! where it was (what an agent without a plan does, docs/safety.md).
//!
//! Faults: a child that exits mid-run is found within one poll (`try_wait`),
//! reported in `CycleOutput.failed`, its dead iceoryx2 node cleaned up, and
//! announced to the others (`Lost`, with where it rests); a dead supervisor
//! fails every agent and ends the run. Before it creates anything, a run
//! removes the leftovers of dead runs of its prefix base
//! (`ipc::clean_stale_runs`: orchestrators killed with SIGKILL). Every message
//! received goes through the node runtime's gatekeepers (`wire::node`);
//! `invalid_messages` counts the drops of every process.

mod ports;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use iceoryx2::prelude::{ipc::Service as Ipc, Node};

use shared_types::{
    AgentId, AgentState, FixedVec, JobSpec, ResourceSite, Trajectory, Vec2, MAX_AGENTS,
    MAX_RESOURCES,
};
use wire::ipc;
use wire::monotonic_ns;
use wire::msg::{AgentMsg, AgentMsgKind, BatchKind, CommandKind, FleetCommand, RunSize, Setup};
use wire::node::{drain_plans, Role, Woken};
use wire::process::Leave;

use crate::engine::{AgentReport, CycleInput, CycleOutput, Decision, Dropped, Engine, Stamps};
use crate::inject::{self, Fault, Injector};
use factory::specs::Fleet;
use scenario::config::Scenario;

pub use crate::children::{launcher, Launcher, Remote};
use crate::children::{Children, Proc};
use ports::Ports;

/// How the updates are paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clock {
    /// The next update starts when every agent has published its final trajectory.
    Lockstep,
    /// An update every `T_c` of wall time, with step deadlines.
    Realtime,
}

/// How long the children get to leave after `Stop` before they get SIGTERM, and
/// before they are killed.
const TERM_AFTER: Duration = Duration::from_secs(1);
const STOP_GRACE: Duration = Duration::from_secs(5);
/// Longest sleep of a wait before the engine checks its children and the stop flag.
const POLL: Duration = Duration::from_millis(20);
/// Lockstep: an update with no message at all for this long counts the silent
/// agents as failed (a hang guard, far above any planning time).
const LOCKSTEP_STALL: Duration = Duration::from_secs(120);

/// A failure below the fleet that ends the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum RunFault {
    SupervisorLost,
    /// The run's `/dev/shm` files are gone (deleted by someone else).
    SharedMemoryLost,
}

/// What the engine knows of each agent across updates: the one record of
/// where an agent is, also once it is lost (where it rests).
#[derive(Clone, Copy)]
struct Known {
    navigating: bool,
    lost: bool,
    state: AgentState,
}

/// What the record of a release needs: where each agent heads first.
struct World {
    specs: Vec<JobSpec>,
    resources: Vec<ResourceSite>,
    v_max_mps: f64,
}

pub struct ProcessEngine {
    n: usize,
    prefix: String,
    run_dir: PathBuf,
    iox_root: PathBuf,
    clock: Clock,
    step1_frac: f64,
    step2_frac: f64,
    stop: Arc<AtomicBool>,
    // Ports before the node: fields drop in order.
    ports: Option<Ports>,
    node: Option<Node<Ipc>>,
    children: Children,
    known: Vec<Known>,
    world: World,
    /// Realtime: monotonic time of update 0's tick.
    t0_ns: Option<u64>,
    /// Messages this process dropped, not yet reported.
    invalid: u64,
    /// The drop counts the supervisor and each agent reported last (cumulative).
    invalid_supervisor: u64,
    invalid_agents: Vec<u64>,
    injector: Injector,
    /// Agents found dead and not yet reported in a `CycleOutput`.
    pending_failed: Vec<AgentId>,
    /// What ended the run from below, once found.
    fault: Option<RunFault>,
    shut_down: bool,
    /// Startup time: spawn to every process configured.
    pub startup: Duration,
    /// The host of every agent when the run is split over hosts (`[[hosts]]`).
    placement: Option<Vec<u8>>,
    /// The link to the other hosts (feature `net`); dropped before the ports.
    #[cfg(feature = "net")]
    remote: Option<crate::hosts::link::RemoteRun>,
}

/// What one update's collection gathered.
struct Collected {
    out: CycleOutput,
    finals: Vec<Option<AgentMsg>>,
    batch_seen: bool,
    tick_ns: u64,
    /// The period `T_c`, ns.
    t_c_ns: u64,
    last_rx_ns: u64,
    last_progress: Instant,
    /// The supervisor's cumulative drop count in this update's batches.
    sup_invalid: Option<u64>,
}

impl ProcessEngine {
    /// Creates the run's services, spawns the fleet and waits until every process
    /// is configured. On any error the processes started so far are stopped and
    /// the shared memory removed.
    pub fn new(
        sc: &Scenario,
        fleet: &Fleet,
        run_seed: u64,
        clock: Clock,
        stop: Arc<AtomicBool>,
    ) -> anyhow::Result<Self> {
        Self::with_faults(sc, fleet, run_seed, clock, stop, &[])
    }

    /// [`ProcessEngine::new`], with faults to inject during the run.
    pub fn with_faults(
        sc: &Scenario,
        fleet: &Fleet,
        run_seed: u64,
        clock: Clock,
        stop: Arc<AtomicBool>,
        faults: &[Fault],
    ) -> anyhow::Result<Self> {
        let n = fleet.specs.len();
        if n == 0 || n > MAX_AGENTS {
            bail!("a fleet of {n} agents: the process engine runs 1..={MAX_AGENTS}");
        }
        if sc.resources.len() > MAX_RESOURCES {
            bail!("{} resources exceed MAX_RESOURCES", sc.resources.len());
        }
        let placement = if sc.hosts.is_empty() {
            None
        } else if cfg!(feature = "net") {
            Some(scenario::hosts::place(&sc.hosts, n).map_err(anyhow::Error::msg)?)
        } else {
            bail!(
                "the scenario places agents on other hosts ([[hosts]]), but this orchestrator \
                 was built without the network transport: cargo build --release --features net"
            );
        };
        let bins = launcher()?;
        let stale = ipc::clean_stale_runs(&sc.prefix);
        if !stale.is_empty() {
            eprintln!(
                "note: removed the shared memory of {} dead runs ({})",
                stale.len(),
                stale.join(", ")
            );
        }
        let run_id = ipc::run_id();
        let prefix = ipc::run_prefix(&sc.prefix, &run_id);
        let run_dir = ipc::run_dir(&prefix);
        let iox_root = run_dir.join("x");
        private_dirs(&[&run_dir, &run_dir.join("logs")])
            .with_context(|| format!("creating {}", run_dir.display()))?;
        let mut eng = Self {
            n,
            prefix,
            run_dir,
            iox_root,
            clock,
            step1_frac: sc.runtime.step1_deadline_frac,
            step2_frac: sc.runtime.step2_deadline_frac,
            stop,
            ports: None,
            node: None,
            children: Children::default(),
            known: fleet
                .specs
                .iter()
                .map(|s| Known {
                    navigating: false,
                    lost: false,
                    state: AgentState::initial(s),
                })
                .collect(),
            world: World {
                specs: fleet.specs.clone(),
                resources: sc.resources.clone(),
                v_max_mps: sc.params.v_max_mps,
            },
            t0_ns: None,
            invalid: 0,
            invalid_supervisor: 0,
            invalid_agents: vec![0; n],
            injector: Injector::new(faults),
            pending_failed: Vec::new(),
            fault: None,
            shut_down: false,
            startup: Duration::ZERO,
            placement,
            #[cfg(feature = "net")]
            remote: None,
        };
        let t = Instant::now();
        eng.start(sc, fleet, run_seed, &bins, &run_id)?;
        eng.startup = t.elapsed();
        // iceoryx2 creates one management file world-writable (0666): the
        // run's files are nobody else's (every process of the run is ours).
        for p in ipc::leftovers(&eng.prefix) {
            use std::os::unix::fs::PermissionsExt;
            if let Ok(m) = std::fs::metadata(&p) {
                if m.is_file() && m.permissions().mode() & 0o077 != 0 {
                    let _ = std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600));
                }
            }
        }
        Ok(eng)
    }

    /// The run's shared-memory prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    fn size(&self) -> RunSize {
        RunSize {
            agents: self.n,
            resources: MAX_RESOURCES,
        }
    }

    fn start(
        &mut self,
        sc: &Scenario,
        fleet: &Fleet,
        run_seed: u64,
        bins: &Launcher,
        run_id: &str,
    ) -> anyhow::Result<()> {
        let n = self.n;
        let cfg = ipc::config(&self.prefix, &self.iox_root)?;
        let node = ipc::node(&cfg, &Role::Orchestrator.node_name())?;
        let spare = self.injector.needs_spare_publishers();
        let bridged = self.placement.is_some();
        self.ports =
            Some(Ports::create(&node, n, spare, bridged).context("creating the run's services")?);
        self.node = Some(node);
        // The setup goes out before any child exists: each gets it as the
        // service's history when it connects (readiness in one round).
        let setup = self.setup(sc, fleet, run_seed)?;
        ipc::send(&self.ports()?.setup, setup)?;
        self.connect_hosts(sc, run_id)?;
        let mut common: Vec<String> = [
            "--prefix".into(),
            self.prefix.clone(),
            "--root".into(),
            self.iox_root.to_string_lossy().into_owned(),
            "--agents".into(),
            n.to_string(),
            "--parent-pid".into(),
            std::process::id().to_string(),
        ]
        .into();
        let placement = &sc.runtime.placement;
        if placement.lock_memory {
            common.push("--lock-memory".into());
        }
        placement.pin_orchestrator().map_err(anyhow::Error::msg)?;
        let run_dir = &self.run_dir;
        let sup = Proc::spawn(
            Role::Supervisor,
            &bins.supervisor,
            &common,
            run_dir,
            placement,
        )?;
        common.extend(["--supervisor-pid".into(), sup.pid().to_string()]);
        self.children.supervisor = Some(sup);
        for i in 0..n {
            let role = Role::Agent(AgentId(i as u16));
            let p = match self.remote_agent(AgentId(i as u16)) {
                Some(r) => Proc::remote(role.node_name(), r),
                None => Proc::spawn(role, &bins.agent, &common, &self.run_dir, placement)?,
            };
            self.children.agents.push(p);
        }
        let timeout = Duration::from_secs_f64(sc.runtime.startup_timeout_s);
        self.await_configured(timeout)
    }

    /// A run split over hosts: asks every other host to start its agents and
    /// starts this host's bridge (feature `net`).
    #[cfg(feature = "net")]
    fn connect_hosts(&mut self, sc: &Scenario, run_id: &str) -> anyhow::Result<()> {
        let Some(placement) = self.placement.clone() else {
            return Ok(());
        };
        let domain = crate::hosts::link::Domain {
            prefix: &self.prefix,
            root: &self.iox_root,
            run_id,
        };
        self.remote = Some(crate::hosts::link::RemoteRun::start(
            &sc.hosts,
            placement,
            domain,
            &sc.prefix,
            sc.runtime.placement.lock_memory,
            sc.params.t_c_s,
            Duration::from_secs_f64(sc.runtime.startup_timeout_s),
        )?);
        Ok(())
    }

    #[cfg(not(feature = "net"))]
    fn connect_hosts(&mut self, _sc: &Scenario, _run_id: &str) -> anyhow::Result<()> {
        Ok(())
    }

    /// The handle of agent `a` when another host runs it.
    #[cfg(feature = "net")]
    fn remote_agent(&self, a: AgentId) -> Option<Box<dyn Remote>> {
        let r = self.remote.as_ref()?;
        (r.host_of(a) != 0).then(|| r.agent(a))
    }

    #[cfg(not(feature = "net"))]
    fn remote_agent(&self, _a: AgentId) -> Option<Box<dyn Remote>> {
        None
    }

    /// The setup every child gets: the world, the parameters, every job spec.
    fn setup(&self, sc: &Scenario, fleet: &Fleet, run_seed: u64) -> anyhow::Result<Setup> {
        let mut setup = Setup {
            run_seed,
            stamp_ns: 0,
            wall_budget_ms: sc.wall_budget_ms.unwrap_or(0.0),
            n_agents: self.n as u32,
            realtime: (self.clock == Clock::Realtime) as u32,
            params: sc.params,
            solver: nodes::settings::solver_settings(&sc.solver),
            ..Default::default()
        };
        let (r, dropped) = FixedVec::from_slice_truncated(&sc.resources);
        setup.resources = r;
        let (o, dropped_o) = FixedVec::from_slice_truncated(&sc.obstacles);
        setup.obstacles = o;
        // At most MAX_PASSAGES: config validation refuses more.
        setup.passages = FixedVec::from_slice_truncated(&sc.passages).0;
        let (s, dropped_s) = FixedVec::from_slice_truncated(&fleet.specs);
        setup.specs = s;
        if dropped + dropped_o + dropped_s > 0 {
            bail!("the scenario exceeds a message capacity (resources, obstacles or agents)");
        }
        setup.stamp_ns = monotonic_ns();
        Ok(setup)
    }

    fn ports(&self) -> anyhow::Result<&Ports> {
        self.ports.as_ref().context("the fleet is stopped")
    }

    fn wake_all(&self) {
        if let Some(p) = &self.ports {
            let _ = ipc::notify(&p.to_supervisor);
            for (i, nt) in p.to_agents.iter().enumerate() {
                if !self.known[i].lost {
                    let _ = ipc::notify(nt);
                }
            }
        }
    }

    /// Startup: waits until the supervisor and every agent said it is
    /// configured, watching for children that exit. A child whose ports are
    /// up wakes the orchestrator, which connects it to the setup's history
    /// and wakes it back. The timeout bounds a wait without progress: each
    /// process that reports gives the others `timeout` more, so a busy
    /// machine that starts a large fleet slowly is not taken for a hang, and a
    /// process that never reports still ends the wait.
    fn await_configured(&mut self, timeout: Duration) -> anyhow::Result<()> {
        let mut sup_ok = false;
        let mut ok = vec![false; self.n];
        let size = self.size();
        let mut deadline = Instant::now() + timeout;
        let mut reported = 0;
        loop {
            let ports = self.ports.as_mut().context("the fleet is stopped")?;
            let ready = monotonic_ns();
            let woken = ports
                .waker
                .wait(POLL.min(deadline.saturating_duration_since(Instant::now())));
            // Who came up since the last wait is connected now, and woken
            // (anyone still waiting, on a timeout: a lost wake-up).
            ipc::refresh(&ports.setup)?;
            for j in woken.agents(ok.len()) {
                if let Some(nt) = ports.to_agents.get(j).filter(|_| !ok[j]) {
                    let _ = ipc::notify(nt);
                }
            }
            if !sup_ok {
                let _ = ipc::notify(&ports.to_supervisor);
            }
            let invalid = &mut self.invalid;
            ports.directives.drain(size, ready, invalid, |b, _| {
                sup_ok |= b.batch() == Ok(BatchKind::Configured);
            });
            drain_plans(
                &mut ports.plans,
                Woken::All,
                size,
                ready,
                invalid,
                |j, m, _| {
                    ok[j] |= m.msg() == Ok(AgentMsgKind::Configured);
                },
            );
            if sup_ok && ok.iter().all(|&b| b) {
                return Ok(());
            }
            let now_reported = sup_ok as usize + ok.iter().filter(|&&b| b).count();
            if now_reported > reported {
                reported = now_reported;
                deadline = Instant::now() + timeout;
            }
            for p in self.children.all() {
                if let Some(st) = p.poll_exit() {
                    bail!(
                        "{} exited during startup ({st}) before it was configured: {}",
                        p.name,
                        p.stderr_tail()
                    );
                }
            }
            if self.stop.load(Ordering::Relaxed) {
                bail!("interrupted during startup");
            }
            if Instant::now() >= deadline {
                bail!("{}", self.startup_timeout(sup_ok, &ok));
            }
        }
    }

    fn startup_timeout(&self, sup_ok: bool, ok: &[bool]) -> String {
        let mut late: Vec<String> = Vec::new();
        if !sup_ok {
            late.push(Role::Supervisor.node_name());
        }
        late.extend(
            ok.iter()
                .enumerate()
                .filter(|(_, &b)| !b)
                .map(|(i, _)| Role::Agent(AgentId(i as u16)).node_name()),
        );
        let first = if !sup_ok {
            self.children.supervisor.as_ref()
        } else {
            ok.iter()
                .position(|&b| !b)
                .and_then(|i| self.children.agents.get(i))
        };
        let tail = first
            .map(|p| format!("; stderr of {}: {}", p.name, p.stderr_tail()))
            .unwrap_or_default();
        format!(
            "startup timeout: {} of {} processes not configured, none for runtime.startup_timeout_s ({}){tail}",
            late.len(),
            self.n + 1,
            late.iter().take(8).cloned().collect::<Vec<_>>().join(", "),
        )
    }

    /// Publishes a command (with every agent's recorded state and every lost
    /// agent) and wakes everybody; a tick wakes the supervisor alone. The
    /// agents have nothing to do with a tick before its directives: the
    /// supervisor's batch wakes them, and they drain the tick with it (every
    /// wake-up drains the command service). Woken by the tick too, the agents
    /// shared the two cores with the supervisor's update: at 25 agents the tick
    /// took 173 us (p50, p90 1.7 ms) to reach it, 115 us (p90 153 us) now
    /// (docs/performance.md).
    fn send_command(
        &self,
        kind: CommandKind,
        fill: impl FnOnce(&mut FleetCommand),
    ) -> anyhow::Result<()> {
        let mut c = FleetCommand {
            kind: kind as u32,
            ..Default::default()
        };
        for (i, k) in self.known.iter().enumerate() {
            if k.lost {
                c.lost.push(AgentId(i as u16));
            }
            c.states[i] = k.state;
            c.states[i].active = k.navigating as u8;
        }
        for (c, s) in c.specs.iter_mut().zip(&self.world.specs) {
            *c = *s;
        }
        fill(&mut c);
        for s in &mut c.states[..self.n] {
            s.cycle = c.cycle;
        }
        c.stamp_ns = monotonic_ns();
        let ports = self.ports()?;
        ipc::send(&ports.cmd, c)?;
        if kind == CommandKind::Tick {
            let _ = ipc::notify(&ports.to_supervisor);
        } else {
            self.wake_all();
        }
        Ok(())
    }

    /// Checks every child; returns the agents that died since the last check and
    /// whether the supervisor died.
    fn reap(&mut self) -> (Vec<AgentId>, bool) {
        let mut died = Vec::new();
        for (i, p) in self.children.agents.iter_mut().enumerate() {
            if !self.known[i].lost && p.poll_exit().is_some() {
                died.push(AgentId(i as u16));
            }
        }
        for a in &died {
            self.lose(a.index());
        }
        let sup = self
            .children
            .supervisor
            .as_mut()
            .is_some_and(|p| p.poll_exit().is_some());
        (died, sup)
    }

    /// Agent `i` is lost: it rests where it was recorded at the start of this update.
    fn lose(&mut self, i: usize) {
        self.known[i].lost = true;
        self.known[i].navigating = false;
    }

    /// One bad message on each of `cmd`, `directives` and `plan/1`, then a
    /// wake-up to everybody (they drain what came and drop it).
    fn send_garbage(&mut self, k: u64, cycle: u64) -> anyhow::Result<()> {
        let n = self.n;
        let ports = self.ports()?;
        ipc::send(&ports.cmd, inject::bad_command(k, cycle, n))?;
        if let Some((dir, plan)) = &ports.spare {
            ipc::send_in_place(dir, |b| inject::bad_batch(k, cycle, n, b))?;
            ipc::send(plan, inject::bad_plan(k, cycle, n))?;
        }
        self.wake_all();
        Ok(())
    }

    /// Drop counts reported by the supervisor and the agents are cumulative:
    /// takes the increase.
    fn count_reported_invalid(&mut self, supervisor: Option<u64>, agent: Option<(usize, u64)>) {
        if let Some(v) = supervisor {
            if v > self.invalid_supervisor {
                self.invalid += v - self.invalid_supervisor;
                self.invalid_supervisor = v;
            }
        }
        if let Some((i, v)) = agent {
            if let Some(old) = self.invalid_agents.get_mut(i) {
                if v > *old {
                    self.invalid += v - *old;
                    *old = v;
                }
            }
        }
    }

    /// Every agent not lost yet is lost now (the run cannot go on).
    fn lost_all(&mut self, out: &mut CycleOutput) {
        for i in 0..self.n {
            if !self.known[i].lost {
                self.lose(i);
                out.failed.push(AgentId(i as u16));
            }
        }
    }

    /// Realtime: waits for tick `cycle` at `t0 + cycle T_c` (at once when late),
    /// continuing stalled agents meanwhile; then the faults due.
    fn pace(&mut self, cycle: u64, t_c_ns: u64) -> anyhow::Result<()> {
        if self.clock == Clock::Realtime {
            let t0 = *self.t0_ns.get_or_insert_with(monotonic_ns);
            let at = t0 + cycle * t_c_ns;
            loop {
                self.injector.resume(&mut self.children, false);
                self.detect(cycle)?;
                let now = monotonic_ns();
                if now >= at || self.stop.load(Ordering::Relaxed) || self.fault.is_some() {
                    break;
                }
                std::thread::sleep(Duration::from_nanos(at - now).min(POLL));
            }
        }
        self.injector.resume(&mut self.children, false);
        if let Some(k) = self.injector.at_update(cycle, &mut self.children) {
            self.send_garbage(k, cycle)?;
        }
        Ok(())
    }

    /// The tick of this update: releases, waits, deadlines (realtime).
    fn tick(&mut self, input: &CycleInput<'_>) -> anyhow::Result<Stamps> {
        for spec in input.assign {
            let i = spec.agent.index();
            if let (Some(k), Some(s)) = (self.known.get_mut(i), self.world.specs.get_mut(i)) {
                // A new leg starts where its spec does, like the agent's `assign`.
                *s = *spec;
                k.state = AgentState {
                    cycle: k.state.cycle,
                    ..AgentState::initial(spec)
                };
            }
        }
        for a in input.release {
            let i = a.index();
            let Some(k) = self.known.get_mut(i) else {
                continue;
            };
            k.navigating = !k.lost;
            if k.navigating {
                // The agent heads where its own `activate` would send it.
                k.state.active = 1;
                k.state.resource = agent::first_resource(
                    &self.world.specs[i],
                    &self.world.resources,
                    self.world.v_max_mps,
                    input.waits_s,
                );
            }
        }
        let tick_ns = monotonic_ns();
        let t_c_ns = t_c_ns(input);
        let deadlines = match self.clock {
            Clock::Realtime => (
                tick_ns + (t_c_ns as f64 * self.step1_frac) as u64,
                tick_ns + (t_c_ns as f64 * self.step2_frac) as u64,
            ),
            Clock::Lockstep => (0, 0),
        };
        let waits = input.waits_s;
        self.send_command(CommandKind::Tick, |c| {
            c.cycle = input.cycle;
            c.tau_s = input.tau_s;
            c.step1_deadline_ns = deadlines.0;
            c.step2_deadline_ns = deadlines.1;
            c.n_resources = waits.len().min(MAX_RESOURCES) as u32;
            for (w, &v) in c.waits_s.iter_mut().zip(waits) {
                *w = v;
            }
            for (d, &v) in c.down.iter_mut().zip(input.down) {
                *d = v as u8;
            }
            for &(a, _) in input.resting {
                c.resting.push(a);
            }
        })?;
        Ok(Stamps {
            tick_ns,
            step1_deadline_ns: deadlines.0,
            step2_deadline_ns: deadlines.1,
            ..Stamps::default()
        })
    }

    /// Collects the batch and every final trajectory of update `cycle`, until
    /// all are in (or the period ends, realtime), reaping the children that
    /// exit. `Ok(false)`: the supervisor is gone, the update is over.
    fn collect(&mut self, cycle: u64, c: &mut Collected) -> anyhow::Result<bool> {
        let n = self.n;
        let period_end = (self.clock == Clock::Realtime).then_some(c.tick_ns + c.t_c_ns);
        let mut last_reap = Instant::now();
        loop {
            self.injector.resume(&mut self.children, false);
            let done = c.batch_seen && (0..n).all(|i| self.known[i].lost || c.finals[i].is_some());
            if done || self.stop.load(Ordering::Relaxed) {
                return Ok(true);
            }
            let now = monotonic_ns();
            if period_end.is_some_and(|e| now >= e) {
                return Ok(true);
            }
            let timeout = match period_end {
                Some(e) => Duration::from_nanos(e - now).min(POLL),
                None => POLL,
            };
            let woken = self.receive(cycle, timeout, c)?;
            if last_reap.elapsed() >= POLL || !woken {
                last_reap = Instant::now();
                self.detect(cycle)?;
                if !self.account(&mut c.out) {
                    return Ok(false);
                }
            }
            if period_end.is_none() && c.last_progress.elapsed() > LOCKSTEP_STALL {
                // Hang guard: whoever is still silent is lost.
                for i in 0..n {
                    if !self.known[i].lost && c.finals[i].is_none() {
                        self.lose(i);
                        if let Some(p) = self.children.agent(AgentId(i as u16)) {
                            p.kill();
                        }
                        c.out.failed.push(AgentId(i as u16));
                    }
                }
                if !c.batch_seen {
                    // No batch at all: the supervisor is as good as gone.
                    self.lost_all(&mut c.out);
                    c.out.supervisor_lost = true;
                    return Ok(false);
                }
                self.send_command(CommandKind::Lost, |m| m.cycle = cycle)?;
            }
        }
    }

    /// One wait for messages: this update's batch and finals into `c`.
    /// Returns whether a wake-up came.
    fn receive(
        &mut self,
        cycle: u64,
        timeout: Duration,
        c: &mut Collected,
    ) -> anyhow::Result<bool> {
        let size = self.size();
        let ports = self.ports.as_mut().context("the fleet is stopped")?;
        // Latencies count from when this process was ready to receive.
        let ready = monotonic_ns();
        let woken = ports.waker.wait(timeout);
        let any = woken != Woken::All;
        let invalid = &mut self.invalid;
        let remote: &[u8] = self.placement.as_deref().unwrap_or(&[]);
        ports.directives.drain(size, ready, invalid, |b, l| {
            if b.batch() != Ok(BatchKind::Directives) {
                return;
            }
            c.sup_invalid = Some(c.sup_invalid.unwrap_or(0).max(b.invalid_messages));
            if b.cycle == cycle {
                c.batch_seen = true;
                c.last_progress = Instant::now();
                c.out.supervisor_us = b.supervisor_us;
                c.out.stamps.supervisor_start_ns = b.supervisor_start_ns;
                c.out.dropped = Dropped::of(b.directives.as_slice());
                c.out.decisions = Decision::of(b.directives.as_slice());
                c.out.latencies_us.push(l / 1000);
            }
        });
        drain_plans(&mut ports.plans, woken, size, ready, invalid, |j, m, l| {
            if m.msg() == Ok(AgentMsgKind::Presumed) && m.cycle == cycle && m.has_trajectory != 0 {
                c.out.presumed.push((m.agent, m.trajectory));
            }
            if m.msg() == Ok(AgentMsgKind::Final) && m.cycle == cycle {
                c.out.latencies_us.push(l / 1000);
                if remote.get(j).is_some_and(|&h| h != 0) {
                    c.out.remote_latencies_us.push(l / 1000);
                }
                c.finals[j] = Some(*m);
                c.last_rx_ns = monotonic_ns();
                c.last_progress = Instant::now();
            }
        });
        Ok(any)
    }

    /// Finds what failed since the last look: children that exited (dead
    /// agents are announced at once, `Lost`) and the run's shared memory gone.
    /// Called every poll, also between updates, so a death is seen within one
    /// poll (20 ms); [`ProcessEngine::account`] then reports it.
    fn detect(&mut self, cycle: u64) -> anyhow::Result<()> {
        if self.fault.is_some() {
            return Ok(());
        }
        if !self.iox_root.is_dir() {
            eprintln!(
                "error: the run's shared memory vanished during update {cycle} ({} is gone): \
                 no process can reach another, so every agent stops where it is and the run ends here",
                self.iox_root.display()
            );
            self.fault = Some(RunFault::SharedMemoryLost);
            return Ok(());
        }
        let (died, sup_died) = self.reap();
        let since = self.injector.since_kill();
        let mut left_for_it = 0;
        for a in &died {
            if let Some(p) = self.children.agents.get(a.index()) {
                if sup_died && p.left() == Some(Leave::SupervisorGone) {
                    // Said once, with the supervisor's death below.
                    left_for_it += 1;
                    continue;
                }
                eprintln!(
                    "error: {} died during update {cycle} ({}{since}): lost, it stops where it is",
                    p.name,
                    p.why(),
                );
            }
        }
        self.pending_failed.extend_from_slice(&died);
        if sup_died {
            let why = self
                .children
                .supervisor
                .as_ref()
                .map(|p| format!("{}{since}; stderr: {}", p.why(), p.stderr_tail()))
                .unwrap_or_default();
            let left = match left_for_it {
                0 => String::new(),
                k => format!(" ({k} agents had found it dead and stopped by themselves)"),
            };
            eprintln!(
                "error: the supervisor died during update {cycle} ({why}): no agent can plan \
                 without it, so every agent stops where it is and the run ends here{left}"
            );
            self.fault = Some(RunFault::SupervisorLost);
            return Ok(());
        }
        if !died.is_empty() {
            if let Some(node) = &self.node {
                let _ = node.try_cleanup_dead_nodes();
            }
            self.send_command(CommandKind::Lost, |c| c.cycle = cycle)?;
        }
        Ok(())
    }

    /// Reports what [`ProcessEngine::detect`] found in `out`; `false` when the
    /// run cannot go on (the supervisor or the shared memory is gone: every
    /// agent is then lost).
    fn account(&mut self, out: &mut CycleOutput) -> bool {
        out.failed.append(&mut self.pending_failed);
        match self.fault {
            None => true,
            Some(f) => {
                self.lost_all(out);
                out.supervisor_lost = f == RunFault::SupervisorLost;
                out.shared_memory_lost = f == RunFault::SharedMemoryLost;
                false
            }
        }
    }

    /// The reports of an update from what was collected; an agent silent for
    /// the whole period (realtime) is recorded stopped where it was.
    fn assemble(&mut self, input: &CycleInput<'_>, mut c: Collected) -> CycleOutput {
        #[cfg(feature = "net")]
        if let Some(r) = &self.remote {
            c.out.round_trips_us = r.take_round_trips_us();
            c.out.invalid_messages += r.take_bad_frames();
        }
        let t_c_ns = c.t_c_ns;
        c.out.cycle_us = c.last_rx_ns.saturating_sub(c.tick_ns) / 1000;
        c.out.stamps.end_ns = c.last_rx_ns;
        let period_over = monotonic_ns() >= c.tick_ns + t_c_ns;
        if self.clock == Clock::Realtime && period_over {
            c.out.cycle_us = c.out.cycle_us.max(t_c_ns / 1000 + 1);
        }
        self.count_reported_invalid(c.sup_invalid, None);
        for (i, f) in c.finals.iter().enumerate() {
            if let Some(m) = f {
                self.count_reported_invalid(None, Some((i, m.report.invalid_messages)));
            }
        }
        let stopping = self.stop.load(Ordering::Relaxed);
        for (i, f) in c.finals.iter().enumerate() {
            let k = &mut self.known[i];
            if k.lost {
                continue;
            }
            let report = match *f {
                // A navigating agent's final must start where it was recorded
                // (the agent took back any final not executed) and carry a
                // report; otherwise it is refused and the agent stands still.
                Some(m) if k.navigating && !starts_at(&m, k.state.position, input.tau_s) => {
                    eprintln!(
                        "warning: agent {i}'s final trajectory of update {} does not start \
                         where it was recorded: refused, it stops where it is",
                        input.cycle
                    );
                    self.invalid += 1;
                    let r = silent_stop(AgentId(i as u16), k.state, input);
                    k.state = r.state_after;
                    r
                }
                Some(m) => {
                    let r = &m.report;
                    let ls = [
                        r.tick_latency_ns,
                        r.directive_latency_ns,
                        r.presumed_latency_ns,
                    ];
                    c.out
                        .latencies_us
                        .extend(ls.iter().filter(|&&l| l > 0).map(|&l| l / 1000));
                    let remote = self.placement.as_ref().and_then(|p| p.get(i));
                    if remote.is_some_and(|&h| h != 0) {
                        c.out
                            .remote_latencies_us
                            .extend(ls[..2].iter().filter(|&&l| l > 0).map(|&l| l / 1000));
                    }
                    k.state = m.state;
                    if r.has_report == 0 {
                        continue;
                    }
                    if r.has_arrival != 0 {
                        k.navigating = false;
                    }
                    report_of(AgentId(i as u16), &m)
                }
                None if k.navigating && !stopping => {
                    let r = silent_stop(AgentId(i as u16), k.state, input);
                    k.state = r.state_after;
                    r
                }
                None => continue,
            };
            c.out.agents.push(report);
        }
        c.out.invalid_messages += std::mem::take(&mut self.invalid);
        c.out
    }
}

/// Creates each directory owner-only (0700): the run's files and its
/// children's stderr are nobody else's to read.
fn private_dirs(dirs: &[&std::path::Path]) -> std::io::Result<()> {
    use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
    for d in dirs {
        std::fs::DirBuilder::new()
            .recursive(true)
            .mode(0o700)
            .create(d)?;
        std::fs::set_permissions(d, std::fs::Permissions::from_mode(0o700))?;
    }
    Ok(())
}

/// The update period of `input`, ns.
fn t_c_ns(input: &CycleInput<'_>) -> u64 {
    (input.t_c_s * 1e9) as u64
}

/// An agent's report as its final message carries it.
fn report_of(agent: AgentId, m: &AgentMsg) -> AgentReport {
    let r = &m.report;
    AgentReport {
        agent,
        trajectory: m.trajectory,
        resource_before: r.resource_before,
        resource: r.resource,
        sch: r.sch != 0,
        conflicts: r.conflicts,
        neighbours: r.neighbours,
        step1_us: r.step1_us,
        step2_us: r.step2_us,
        step1_start_ns: r.step1_start_ns,
        step2_start_ns: r.step2_start_ns,
        searched_step1: r.searched_step1 != 0,
        searched_step2: r.searched_step2 != 0,
        violation: r.violation,
        stopped: r.stopped != 0,
        missed_step1: r.missed_step1 != 0,
        missed_step2: r.missed_step2 != 0,
        arrival_s: (r.has_arrival != 0).then_some(r.arrival_s),
        state_after: m.state,
    }
}

/// Whether final message `m` of a navigating agent carries a report and a
/// trajectory starting at `at` at `tau_s` (1 um: the spline's own rounding).
fn starts_at(m: &AgentMsg, at: Vec2, tau_s: f64) -> bool {
    m.report.has_report != 0
        && m.has_trajectory != 0
        && m.trajectory.position(tau_s).dist(at) <= 1e-6
}

/// Realtime, silent for the whole period: an agent without a plan for the
/// period stops where it is (docs/safety.md).
fn silent_stop(agent: AgentId, state: AgentState, input: &CycleInput<'_>) -> AgentReport {
    let mut after = state;
    after.cycle = input.cycle + 1;
    after.velocity = Vec2::ZERO;
    AgentReport {
        agent,
        trajectory: Trajectory::hold(state.position, input.tau_s),
        resource_before: after.resource,
        resource: after.resource,
        sch: false,
        conflicts: 0,
        neighbours: 0,
        step1_us: 0,
        step2_us: 0,
        step1_start_ns: 0,
        step2_start_ns: 0,
        searched_step1: false,
        searched_step2: false,
        violation: 0.0,
        stopped: true,
        missed_step1: false,
        missed_step2: true,
        arrival_s: None,
        state_after: after,
    }
}

impl Engine for ProcessEngine {
    fn name(&self) -> &'static str {
        "processes"
    }

    fn injected(&self) -> Vec<Fault> {
        self.injector.done().to_vec()
    }

    fn startup(&self) -> Option<Duration> {
        Some(self.startup)
    }

    fn cycle(&mut self, input: &CycleInput<'_>) -> anyhow::Result<CycleOutput> {
        self.pace(input.cycle, t_c_ns(input))?;
        self.detect(input.cycle)?;
        let mut early = CycleOutput::default();
        if !self.account(&mut early) {
            // Failed between updates: this update does not start.
            early.invalid_messages += std::mem::take(&mut self.invalid);
            return Ok(early);
        }
        let stamps = self.tick(input)?;
        let tick_ns = stamps.tick_ns;
        early.stamps = stamps;
        let mut c = Collected {
            t_c_ns: t_c_ns(input),
            out: early,
            finals: vec![None; self.n],
            batch_seen: false,
            tick_ns,
            last_rx_ns: tick_ns,
            last_progress: Instant::now(),
            sup_invalid: None,
        };
        if !self.collect(input.cycle, &mut c)? {
            // The supervisor is gone: the update ends here.
            self.count_reported_invalid(c.sup_invalid, None);
            c.out.invalid_messages += std::mem::take(&mut self.invalid);
            return Ok(c.out);
        }
        Ok(self.assemble(input, c))
    }

    fn shutdown(&mut self) -> anyhow::Result<()> {
        if self.shut_down {
            return Ok(());
        }
        self.shut_down = true;
        // A stopped process (our stall, or someone else's SIGSTOP) would see
        // neither the stop nor SIGTERM.
        self.injector.resume(&mut self.children, true);
        for p in self.children.all() {
            p.signal(libc::SIGCONT);
        }
        if self.ports.is_some() {
            let _ = self.send_command(CommandKind::Stop, |_| {});
        }
        let killed = self.await_exits();
        #[cfg(feature = "net")]
        if let Some(r) = self.remote.take() {
            let silent = r.end();
            if !silent.is_empty() {
                eprintln!(
                    "warning: hosts {} did not confirm the end of the run",
                    silent.join(", ")
                );
            }
        }
        self.ports = None;
        self.node = None;
        let purged = ipc::purge(&self.prefix, &self.iox_root);
        let _ = std::fs::remove_dir_all(&self.run_dir);
        purged.with_context(|| format!("removing the run's shared memory ({})", self.prefix))?;
        let left = ipc::leftovers(&self.prefix);
        if !left.is_empty() {
            bail!("{} shared-memory files of the run remain", left.len());
        }
        if !killed.is_empty() {
            eprintln!(
                "warning: {} processes did not stop within {STOP_GRACE:?} and were killed ({})",
                killed.len(),
                killed
                    .iter()
                    .take(5)
                    .cloned()
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        Ok(())
    }
}

impl ProcessEngine {
    /// Waits for every child; SIGTERM those that did not see the stop (a child
    /// still opening its ports has no subscriber yet), then kills what is left.
    /// Returns the names of those killed.
    fn await_exits(&mut self) -> Vec<String> {
        let start = Instant::now();
        let mut termed = false;
        while self.children.alive() > 0 && start.elapsed() < STOP_GRACE {
            if !termed && start.elapsed() >= TERM_AFTER {
                termed = true;
                for p in self.children.all() {
                    p.signal(libc::SIGCONT);
                    p.signal(libc::SIGTERM);
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let mut killed = Vec::new();
        for p in self.children.all() {
            if p.poll_exit().is_none() {
                p.kill();
                killed.push(p.name.clone());
            }
        }
        killed
    }
}

impl Drop for ProcessEngine {
    fn drop(&mut self) {
        if let Err(e) = self.shutdown() {
            eprintln!("error: stopping the fleet: {e:#}");
        }
    }
}
