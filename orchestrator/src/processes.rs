//! The multi-process engine: the supervisor and every agent as separate
//! processes exchanging fixed-layout messages over iceoryx2 shared memory. The
//! only module of the orchestrator that touches iceoryx2 or spawns processes.
//!
//! Life of a run: create every service of the run (`wire::ipc`, per-run
//! prefix and root) -> spawn `supervisor` and N `agent` processes -> wait until each
//! reports ready, against `runtime.startup_timeout_s`, polling `try_wait()` -> inject
//! the setup (world, parameters, job specs) and wait until each is configured ->
//! one tick per update -> stop -> wait for every child (then kill what is left) ->
//! remove the run's `/dev/shm/<prefix>*` files and root directory. `Drop` does the
//! stop and cleanup too, so error paths leave nothing behind either.
//!
//! Clocks: `Lockstep` ticks as soon as every agent has published its final
//! trajectory; `Realtime` ticks every `T_c` of wall time, with step deadlines at
//! `runtime.step1_deadline_frac` / `step2_deadline_frac` of `T_c`; an agent whose
//! final trajectory has not arrived when the period ends is reported as having
//! missed step 2 and following its previous final trajectory (what it does).
//!
//! Faults: a child that exits mid-run is found within one poll (`try_wait`),
//! reported in `CycleOutput.failed`, its dead iceoryx2 node cleaned up, and
//! announced to the others (`Lost`); a dead supervisor fails every agent and
//! ends the run. Before it creates anything, a run removes the leftovers of dead
//! runs of its prefix base (`ipc::clean_stale_runs`: orchestrators killed with
//! SIGKILL). Injected faults (`crate::inject`) are carried out at the start of
//! their update, before its tick. Every message received is validated and gated
//! against stale updates; `invalid_messages` counts the drops of every process.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use iceoryx2::prelude::{ipc::Service as Ipc, Node};

use shared_types::{AgentId, AgentState, FixedVec, Trajectory, Vec2, MAX_AGENTS, MAX_RESOURCES};
use wire::ipc::{self, wake, Access, Endpoint, Listener, Notifier, Publisher, Subscriber};
use wire::monotonic_ns;
use wire::msg::{
    AgentMsg, AgentMsgKind, BatchKind, CommandKind, DirectiveBatch, FleetCommand, Setup,
};

use crate::config::Scenario;
use crate::engine::{AgentReport, CycleInput, CycleOutput, Engine};
use crate::inject::{self, Fault, Target};
use crate::specs::Fleet;
use wire::msg::CycleGate;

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

/// How to start a child: its program and the arguments before its own.
#[derive(Debug, Clone)]
pub struct Launcher {
    pub agent: (PathBuf, Vec<String>),
    pub supervisor: (PathBuf, Vec<String>),
}

/// Where the `supervisor` and `agent` binaries are: `$AGV_BIN_DIR`, else next to
/// this executable, else one directory up (`target/release/deps/` for benches and
/// tests). Without them (`cargo run -p orchestrator` builds only the
/// orchestrator), the `orchestrator` binary itself plays both roles through its
/// hidden `agent` and `supervisor` subcommands.
pub fn launcher() -> anyhow::Result<Launcher> {
    let exe = std::env::current_exe().context("locating this executable")?;
    let found = |d: &Path| d.join("agent").is_file() && d.join("supervisor").is_file();
    let mut dir = std::env::var_os("AGV_BIN_DIR").map(PathBuf::from);
    if dir.is_none() {
        let mut d = exe.parent().map(Path::to_path_buf);
        while let Some(p) = d {
            if found(&p) {
                dir = Some(p);
                break;
            }
            if p.ends_with("target") {
                break;
            }
            d = p.parent().map(Path::to_path_buf);
        }
    }
    if let Some(d) = dir {
        return Ok(Launcher {
            agent: (d.join("agent"), Vec::new()),
            supervisor: (d.join("supervisor"), Vec::new()),
        });
    }
    if exe.file_name().is_some_and(|n| n == "orchestrator") {
        return Ok(Launcher {
            agent: (exe.clone(), vec!["agent".into()]),
            supervisor: (exe, vec!["supervisor".into()]),
        });
    }
    bail!(
        "the agent and supervisor binaries are not next to {}: build the workspace \
         (cargo build --release --workspace) or set AGV_BIN_DIR",
        exe.display()
    )
}

struct Ports {
    cmd: Publisher<FleetCommand>,
    setup: Publisher<Setup>,
    directives: Subscriber<DirectiveBatch>,
    plans: Vec<Subscriber<AgentMsg>>,
    wake: Listener,
    to_supervisor: Notifier,
    to_agents: Vec<Notifier>,
    /// `--inject garbage`: a second publisher on `directives` and on agent 1's
    /// plan service, sending bad messages as if it were them.
    spare: Option<(Publisher<DirectiveBatch>, Publisher<AgentMsg>)>,
    // The orchestrator creates every service; it keeps their factories until the
    // end so that no service disappears while a child restarts a port.
    _factories: Factories,
}

struct Factories {
    _pubsub_cmd: ipc::PubSub<FleetCommand>,
    _pubsub_setup: ipc::PubSub<Setup>,
    _pubsub_directives: ipc::PubSub<DirectiveBatch>,
    _pubsub_plans: Vec<ipc::PubSub<AgentMsg>>,
    _events: Vec<ipc::Event>,
}

impl Ports {
    fn create(node: &Node<Ipc>, n: usize, spare: bool) -> anyhow::Result<Self> {
        let c = Access::Create;
        let cs = if spare { Access::CreateWithSpare } else { c };
        let cmd_f = ipc::command(node, n, c)?;
        let setup_f = ipc::setup(node, n, c)?;
        let dir_f = ipc::directives(node, n, cs)?;
        let mut plan_f = Vec::with_capacity(n);
        let mut plans = Vec::with_capacity(n);
        let mut events = Vec::with_capacity(n + 2);
        let mut to_agents = Vec::with_capacity(n);
        for j in 0..n {
            let a = AgentId(j as u16);
            let f = ipc::plan(node, a, n, if j == 0 { cs } else { c })?;
            plans.push(ipc::subscriber(&f)?);
            plan_f.push(f);
            let e = ipc::event(node, Endpoint::WakeAgent(a), n, c)?;
            to_agents.push(ipc::notifier(&e, wake::COMMAND)?);
            events.push(e);
        }
        let wake_f = ipc::event(node, Endpoint::WakeOrchestrator, n, c)?;
        let sup_f = ipc::event(node, Endpoint::WakeSupervisor, n, c)?;
        let spare = if spare {
            Some((ipc::publisher(&dir_f)?, ipc::publisher(&plan_f[0])?))
        } else {
            None
        };
        let ports = Self {
            spare,
            cmd: ipc::publisher(&cmd_f)?,
            setup: ipc::publisher(&setup_f)?,
            directives: ipc::subscriber(&dir_f)?,
            plans,
            wake: ipc::listener(&wake_f)?,
            to_supervisor: ipc::notifier(&sup_f, wake::COMMAND)?,
            to_agents,
            _factories: Factories {
                _pubsub_cmd: cmd_f,
                _pubsub_setup: setup_f,
                _pubsub_directives: dir_f,
                _pubsub_plans: plan_f,
                _events: {
                    events.push(wake_f);
                    events.push(sup_f);
                    events
                },
            },
        };
        Ok(ports)
    }
}

/// One child process.
struct Proc {
    name: String,
    child: Child,
    log: PathBuf,
    exited: Option<std::process::ExitStatus>,
}

impl Proc {
    /// The end of the child's stderr, for error messages.
    fn stderr_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let t = text.trim();
        let start = t.len().saturating_sub(2000);
        let start = (start..t.len())
            .find(|&i| t.is_char_boundary(i))
            .unwrap_or(0);
        if t.is_empty() {
            "(no stderr)".into()
        } else {
            t[start..].to_string()
        }
    }

    fn poll_exit(&mut self) -> Option<std::process::ExitStatus> {
        if self.exited.is_none() {
            if let Ok(Some(s)) = self.child.try_wait() {
                self.exited = Some(s);
            }
        }
        self.exited
    }
}

/// What the engine knows of each agent across updates.
#[derive(Clone, Copy)]
struct Known {
    navigating: bool,
    lost: bool,
    state: AgentState,
    last_final: Option<Trajectory>,
}

pub struct ProcessEngine {
    n: usize,
    prefix: String,
    run_dir: PathBuf,
    iox_root: PathBuf,
    clock: Clock,
    t_c_s: f64,
    step1_frac: f64,
    step2_frac: f64,
    stop: Arc<AtomicBool>,
    // Ports before the node: fields drop in order.
    ports: Option<Ports>,
    node: Option<Node<Ipc>>,
    supervisor: Option<Proc>,
    agents: Vec<Proc>,
    known: Vec<Known>,
    /// Realtime: monotonic time of update 0's tick.
    t0_ns: Option<u64>,
    /// Messages this process dropped, not yet reported.
    invalid: u64,
    /// The drop counts the supervisor and each agent reported last (cumulative).
    invalid_supervisor: u64,
    invalid_agents: Vec<u64>,
    /// Stale-message filters: the directive batches, each agent's plan service.
    batch_gate: CycleGate,
    plan_gates: Vec<CycleGate>,
    faults: Vec<Fault>,
    /// Agents stopped by a `stall` fault, and when to continue them.
    stalled: Vec<(usize, Instant)>,
    /// When the last `kill` fault was carried out (to report the detection time).
    killed_at: Option<Instant>,
    shut_down: bool,
    /// Startup time: spawn to every process configured.
    pub startup: Duration,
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
        std::fs::create_dir_all(run_dir.join("logs"))
            .with_context(|| format!("creating {}", run_dir.display()))?;
        let mut eng = Self {
            n,
            prefix,
            run_dir,
            iox_root,
            clock,
            t_c_s: sc.params.t_c_s,
            step1_frac: sc.runtime.step1_deadline_frac,
            step2_frac: sc.runtime.step2_deadline_frac,
            stop,
            ports: None,
            node: None,
            supervisor: None,
            agents: Vec::with_capacity(n),
            known: fleet
                .specs
                .iter()
                .map(|s| Known {
                    navigating: false,
                    lost: false,
                    state: AgentState {
                        agent: s.agent,
                        position: s.start,
                        resource: s.candidates.as_slice().first().copied().unwrap_or_default(),
                        ..Default::default()
                    },
                    last_final: None,
                })
                .collect(),
            t0_ns: None,
            invalid: 0,
            invalid_supervisor: 0,
            invalid_agents: vec![0; n],
            batch_gate: CycleGate::default(),
            plan_gates: vec![CycleGate::default(); n],
            faults: faults.to_vec(),
            stalled: Vec::new(),
            killed_at: None,
            shut_down: false,
            startup: Duration::ZERO,
        };
        let t = Instant::now();
        eng.start(sc, fleet, run_seed, &bins)?;
        eng.startup = t.elapsed();

        Ok(eng)
    }

    /// The run's shared-memory prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    fn start(
        &mut self,
        sc: &Scenario,
        fleet: &Fleet,
        run_seed: u64,
        bins: &Launcher,
    ) -> anyhow::Result<()> {
        let n = self.n;
        let cfg = ipc::config(&self.prefix, &self.iox_root)?;
        let node = ipc::node(&cfg, "orchestrator")?;
        let spare = self
            .faults
            .iter()
            .any(|f| matches!(f, Fault::Garbage { .. }));
        self.ports = Some(Ports::create(&node, n, spare).context("creating the run's services")?);
        self.node = Some(node);
        let pid = std::process::id().to_string();
        let ns = n.to_string();
        let common = |c: &mut Command| {
            c.arg("--prefix")
                .arg(&self.prefix)
                .arg("--root")
                .arg(&self.iox_root)
                .arg("--agents")
                .arg(&ns)
                .arg("--parent-pid")
                .arg(&pid);
        };
        let spawn = |name: String, mut c: Command, run_dir: &Path| -> anyhow::Result<Proc> {
            let log = run_dir.join("logs").join(format!("{name}.log"));
            let err = File::create(&log).with_context(|| format!("creating {}", log.display()))?;
            // Own process group: a Ctrl-C on the terminal reaches only the
            // orchestrator, which then stops the fleet in order.
            use std::os::unix::process::CommandExt;
            c.stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::from(err))
                .process_group(0);
            let child = c.spawn().with_context(|| format!("spawning {name}"))?;
            Ok(Proc {
                name,
                child,
                log,
                exited: None,
            })
        };
        let mut c = Command::new(&bins.supervisor.0);
        c.args(&bins.supervisor.1);
        common(&mut c);
        self.supervisor = Some(spawn("supervisor".into(), c, &self.run_dir)?);
        for i in 0..n {
            let mut c = Command::new(&bins.agent.0);
            c.args(&bins.agent.1);
            common(&mut c);
            c.arg("--agent").arg(i.to_string());
            let p = spawn(format!("agent-{i}"), c, &self.run_dir)?;
            self.agents.push(p);
        }
        let deadline = Instant::now() + Duration::from_secs_f64(sc.runtime.startup_timeout_s);
        self.await_all(BatchKind::Ready, AgentMsgKind::Ready, deadline, "ready")?;

        let mut setup = Setup {
            run_seed,
            stamp_ns: 0,
            wall_budget_ms: sc.wall_budget_ms.unwrap_or(0.0),
            n_agents: n as u32,
            realtime: (self.clock == Clock::Realtime) as u32,
            params: sc.params,
            solver: nodes::agent::solver_settings(&sc.solver),
            ..Default::default()
        };
        let (r, dropped) = FixedVec::from_slice_truncated(&sc.resources);
        setup.resources = r;
        let (o, dropped_o) = FixedVec::from_slice_truncated(&sc.obstacles);
        setup.obstacles = o;
        let (s, dropped_s) = FixedVec::from_slice_truncated(&fleet.specs);
        setup.specs = s;
        if dropped + dropped_o + dropped_s > 0 {
            bail!("the scenario exceeds a message capacity (resources, obstacles or agents)");
        }
        setup.stamp_ns = monotonic_ns();
        let ports = self.ports()?;
        ipc::send(&ports.setup, setup)?;
        self.wake_all(wake::SETUP);
        self.await_all(
            BatchKind::Configured,
            AgentMsgKind::Configured,
            deadline,
            "configured",
        )
    }

    fn ports(&self) -> anyhow::Result<&Ports> {
        self.ports.as_ref().context("the fleet is stopped")
    }

    fn wake_all(&self, _id: usize) {
        if let Some(p) = &self.ports {
            let _ = ipc::notify(&p.to_supervisor);
            for (i, nt) in p.to_agents.iter().enumerate() {
                if !self.known[i].lost {
                    let _ = ipc::notify(nt);
                }
            }
        }
    }

    /// Startup: waits until the supervisor and every agent said `what`, against
    /// the deadline, watching for children that exit.
    fn await_all(
        &mut self,
        sup_kind: BatchKind,
        agent_kind: AgentMsgKind,
        deadline: Instant,
        what: &str,
    ) -> anyhow::Result<()> {
        let n = self.n;
        let mut sup_ok = false;
        let mut ok = vec![false; n];
        loop {
            {
                let ports = self.ports()?;
                let _ = ports.wake.timed_wait(
                    |_| {},
                    POLL.min(deadline.saturating_duration_since(Instant::now())),
                );
                while let Ok(Some(s)) = ports.directives.receive() {
                    if s.payload().batch() == Ok(sup_kind) {
                        sup_ok = true;
                    }
                }
                for (j, sub) in ports.plans.iter().enumerate() {
                    while let Ok(Some(s)) = sub.receive() {
                        let m = s.payload();
                        if m.validate(AgentId(j as u16), n, MAX_RESOURCES).is_ok()
                            && m.msg() == Ok(agent_kind)
                        {
                            ok[j] = true;
                        }
                    }
                }
            }
            if sup_ok && ok.iter().all(|&b| b) {
                return Ok(());
            }
            for p in self.supervisor.iter_mut().chain(self.agents.iter_mut()) {
                if let Some(st) = p.poll_exit() {
                    bail!(
                        "{} exited during startup ({st}) before it was {what}: {}",
                        p.name,
                        p.stderr_tail()
                    );
                }
            }
            if self.stop.load(Ordering::Relaxed) {
                bail!("interrupted during startup");
            }
            if Instant::now() >= deadline {
                let mut late: Vec<String> = Vec::new();
                if !sup_ok {
                    late.push("supervisor".into());
                }
                late.extend(
                    ok.iter()
                        .enumerate()
                        .filter(|(_, &b)| !b)
                        .map(|(i, _)| format!("agent-{i}")),
                );
                let first = if !sup_ok {
                    self.supervisor.as_ref()
                } else {
                    ok.iter().position(|&b| !b).and_then(|i| self.agents.get(i))
                };
                let tail = first
                    .map(|p| format!("; stderr of {}: {}", p.name, p.stderr_tail()))
                    .unwrap_or_default();
                bail!(
                    "startup timeout: {} of {} processes not {what} after runtime.startup_timeout_s ({}){tail}",
                    late.len(),
                    n + 1,
                    late.iter().take(8).cloned().collect::<Vec<_>>().join(", "),
                );
            }
        }
    }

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
                c.lost_at[i] = k.state.position;
            }
        }
        fill(&mut c);
        c.stamp_ns = monotonic_ns();
        ipc::send(&self.ports()?.cmd, c)?;
        self.wake_all(wake::COMMAND);
        Ok(())
    }

    /// Checks every child; returns the agents that died since the last check and
    /// whether the supervisor died.
    fn reap(&mut self) -> (Vec<AgentId>, bool) {
        let mut died = Vec::new();
        for (i, p) in self.agents.iter_mut().enumerate() {
            if !self.known[i].lost && p.poll_exit().is_some() {
                self.known[i].lost = true;
                self.known[i].navigating = false;
                died.push(AgentId(i as u16));
            }
        }
        let sup = self
            .supervisor
            .as_mut()
            .is_some_and(|p| p.poll_exit().is_some());
        (died, sup)
    }

    /// Carries out the faults due at the start of update `cycle`.
    fn inject(&mut self, cycle: u64) -> anyhow::Result<()> {
        let signal = |p: &mut Proc, sig: libc::c_int| {
            if p.poll_exit().is_none() {
                // SAFETY: kill(2) on the pid of our own unreaped child (it
                // cannot have been recycled before we wait for it).
                unsafe { libc::kill(p.child.id() as libc::pid_t, sig) };
            }
        };
        for f in self.faults.clone() {
            match f {
                Fault::Kill { target, cycle: c } if c == cycle => {
                    let p = match target {
                        Target::Agent(a) => self.agents.get_mut(a.index()),
                        Target::Supervisor => self.supervisor.as_mut(),
                    };
                    if let Some(p) = p {
                        eprintln!("inject: {f}: SIGKILL to {}", p.name);
                        signal(p, libc::SIGKILL);
                        self.killed_at = Some(Instant::now());
                    }
                }
                Fault::Stall {
                    agent,
                    cycle: c,
                    ms,
                } if c == cycle => {
                    if let Some(p) = self.agents.get_mut(agent.index()) {
                        eprintln!("inject: {f}: SIGSTOP to {} for {ms} ms", p.name);
                        signal(p, libc::SIGSTOP);
                        self.stalled
                            .push((agent.index(), Instant::now() + Duration::from_millis(ms)));
                    }
                }
                Fault::Garbage { cycle: c }
                    if (c..c + inject::GARBAGE_UPDATES).contains(&cycle) =>
                {
                    self.send_garbage(cycle - c, cycle)?;
                }
                _ => {}
            }
        }
        Ok(())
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
        self.wake_all(wake::COMMAND);
        Ok(())
    }

    /// Continues the stalled agents whose time is up (all of them with `all`).
    fn resume_stalled(&mut self, all: bool) {
        let now = Instant::now();
        let agents = &mut self.agents;
        self.stalled.retain(|&(i, at)| {
            if !all && now < at {
                return true;
            }
            if let Some(p) = agents.get_mut(i) {
                if p.poll_exit().is_none() {
                    // SAFETY: as in `inject`: our own unreaped child.
                    unsafe { libc::kill(p.child.id() as libc::pid_t, libc::SIGCONT) };
                }
            }
            false
        });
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

    fn lost_all(&mut self, out: &mut CycleOutput) {
        out.supervisor_lost = true;
        for (i, k) in self.known.iter_mut().enumerate() {
            if !k.lost {
                k.lost = true;
                k.navigating = false;
                out.failed.push(AgentId(i as u16));
            }
        }
    }
}

impl Engine for ProcessEngine {
    fn name(&self) -> &'static str {
        "processes"
    }

    fn cycle(&mut self, input: &CycleInput<'_>) -> anyhow::Result<CycleOutput> {
        let n = self.n;
        let mut out = CycleOutput::default();
        let t_c_ns = (self.t_c_s * 1e9) as u64;
        // Realtime: tick k at t0 + k T_c (at once when late).
        let mut deadlines = (0, 0);
        if self.clock == Clock::Realtime {
            let t0 = *self.t0_ns.get_or_insert_with(monotonic_ns);
            let at = t0 + input.cycle * t_c_ns;
            loop {
                self.resume_stalled(false);
                let now = monotonic_ns();
                if now >= at || self.stop.load(Ordering::Relaxed) {
                    break;
                }
                std::thread::sleep(Duration::from_nanos(at - now).min(POLL));
            }
        }
        self.resume_stalled(false);
        self.inject(input.cycle)?;
        for a in input.release {
            if let Some(k) = self.known.get_mut(a.index()) {
                k.navigating = !k.lost;
            }
        }
        let tick_ns = monotonic_ns();
        if self.clock == Clock::Realtime {
            deadlines = (
                tick_ns + (t_c_ns as f64 * self.step1_frac) as u64,
                tick_ns + (t_c_ns as f64 * self.step2_frac) as u64,
            );
        }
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
            for &a in input.release {
                c.release.push(a);
            }
        })?;

        // Collect the batch and every final trajectory of this update.
        let cycle = input.cycle;
        let period_end = (self.clock == Clock::Realtime).then_some(tick_ns + t_c_ns);
        let mut finals: Vec<Option<AgentMsg>> = vec![None; n];
        let mut batch_seen = false;
        let mut last_rx_ns = tick_ns;
        let mut last_progress = Instant::now();
        let mut last_reap = Instant::now();
        let mut ids: Vec<usize> = Vec::new();
        let mut sup_invalid: Option<u64> = None;
        loop {
            self.resume_stalled(false);
            let done = batch_seen && (0..n).all(|i| self.known[i].lost || finals[i].is_some());
            if done {
                break;
            }
            if self.stop.load(Ordering::Relaxed) {
                break;
            }
            let now = monotonic_ns();
            if period_end.is_some_and(|e| now >= e) {
                break;
            }
            let timeout = match period_end {
                Some(e) => Duration::from_nanos(e - now).min(POLL),
                None => POLL,
            };
            ids.clear();
            let mut woken = false;
            // Latencies count from when this process was ready to receive.
            let ready_ns = monotonic_ns();
            {
                let ports = self.ports.as_ref().context("the fleet is stopped")?;
                let invalid = &mut self.invalid;
                let batch_gate = &mut self.batch_gate;
                let plan_gates = &mut self.plan_gates;
                if let Ok(c) = ports.wake.timed_wait(
                    |a| {
                        let id = a.id.as_value();
                        if id >= wake::AGENT {
                            ids.push(id - wake::AGENT);
                        }
                    },
                    timeout,
                ) {
                    woken = c > 0;
                }
                while let Ok(Some(s)) = ports.directives.receive() {
                    let rx = monotonic_ns();
                    let b = s.payload();
                    if b.validate(n, MAX_RESOURCES).is_err() || batch_gate.admit(b.cycle).is_err() {
                        *invalid += 1;
                        continue;
                    }
                    if b.batch() == Ok(BatchKind::Directives) {
                        sup_invalid = Some(sup_invalid.unwrap_or(0).max(b.invalid_messages));
                    }
                    if b.batch() == Ok(BatchKind::Directives) && b.cycle == cycle {
                        batch_seen = true;
                        last_progress = Instant::now();
                        out.supervisor_us = b.supervisor_us;
                        out.dropped = crate::engine::Dropped::of(b.directives.as_slice());
                        out.latencies_us
                            .push(rx.saturating_sub(b.stamp_ns.max(ready_ns)) / 1000);
                        out.latencies_us.extend(
                            b.state_latency_ns[..n]
                                .iter()
                                .filter(|&&l| l > 0)
                                .map(|&l| l / 1000),
                        );
                    }
                }
                let all: Vec<usize>;
                let which: &[usize] = if woken {
                    &ids
                } else {
                    all = (0..n).collect();
                    &all
                };
                for &j in which {
                    let Some(sub) = ports.plans.get(j) else {
                        continue;
                    };
                    while let Ok(Some(s)) = sub.receive() {
                        let rx = monotonic_ns();
                        let m = s.payload();
                        if m.validate(AgentId(j as u16), n, MAX_RESOURCES).is_err()
                            || plan_gates[j].admit(m.cycle).is_err()
                        {
                            *invalid += 1;
                            continue;
                        }
                        if m.msg() == Ok(AgentMsgKind::Final) && m.cycle == cycle {
                            out.latencies_us
                                .push(rx.saturating_sub(m.stamp_ns.max(ready_ns)) / 1000);
                            finals[j] = Some(*m);
                            last_rx_ns = rx;
                            last_progress = Instant::now();
                        }
                    }
                }
            }
            if last_reap.elapsed() >= POLL || !woken {
                last_reap = Instant::now();
                let (died, sup_died) = self.reap();
                if sup_died {
                    let since = self
                        .killed_at
                        .map(|t| format!(", {:?} after the injected kill", t.elapsed()))
                        .unwrap_or_default();
                    let why = self
                        .supervisor
                        .as_ref()
                        .map(|p| {
                            format!(
                                "{}{since}; stderr: {}",
                                p.exited.map(|s| s.to_string()).unwrap_or_default(),
                                p.stderr_tail()
                            )
                        })
                        .unwrap_or_default();
                    eprintln!(
                        "error: the supervisor died during update {cycle} ({why}): no agent can plan \
                         without it, so every agent stops where it is and the run ends here"
                    );
                    self.lost_all(&mut out);
                    self.count_reported_invalid(sup_invalid, None);
                    out.invalid_messages += std::mem::take(&mut self.invalid);
                    return Ok(out);
                }
                if !died.is_empty() {
                    let since = self
                        .killed_at
                        .map(|t| format!(", {:?} after the injected kill", t.elapsed()))
                        .unwrap_or_default();
                    for a in &died {
                        if let Some(p) = self.agents.get(a.index()) {
                            eprintln!(
                                "error: {} died during update {cycle} ({}{since}): lost, it stops where it is",
                                p.name,
                                p.exited.map(|s| s.to_string()).unwrap_or_default(),
                            );
                        }
                    }
                    if let Some(node) = &self.node {
                        let _ = node.try_cleanup_dead_nodes();
                    }
                    out.failed.extend_from_slice(&died);
                    self.send_command(CommandKind::Lost, |c| c.cycle = cycle)?;
                }
            }
            if period_end.is_none() && last_progress.elapsed() > LOCKSTEP_STALL {
                // Hang guard: whoever is still silent is lost.
                for (i, (k, f)) in self.known.iter_mut().zip(&finals).enumerate() {
                    if !k.lost && f.is_none() {
                        k.lost = true;
                        k.navigating = false;
                        if let Some(p) = self.agents.get_mut(i) {
                            let _ = p.child.kill();
                        }
                        out.failed.push(AgentId(i as u16));
                    }
                }
                if !batch_seen {
                    self.lost_all(&mut out);
                    return Ok(out);
                }
                self.send_command(CommandKind::Lost, |c| c.cycle = cycle)?;
            }
        }
        out.cycle_us = last_rx_ns.saturating_sub(tick_ns) / 1000;
        if period_end.is_some_and(|e| monotonic_ns() >= e) {
            out.cycle_us = out.cycle_us.max(t_c_ns / 1000 + 1);
        }
        self.count_reported_invalid(sup_invalid, None);
        for (i, f) in finals.iter().enumerate() {
            if let Some(m) = f {
                self.count_reported_invalid(None, Some((i, m.report.invalid_messages)));
            }
        }
        for (i, (k, f)) in self.known.iter_mut().zip(&finals).enumerate() {
            if k.lost {
                continue;
            }
            match *f {
                Some(m) => {
                    let r = &m.report;
                    for l in [
                        r.tick_latency_ns,
                        r.directive_latency_ns,
                        r.presumed_latency_ns,
                    ] {
                        if l > 0 {
                            out.latencies_us.push(l / 1000);
                        }
                    }
                    k.state = m.state;
                    if r.has_report == 0 {
                        continue;
                    }
                    k.last_final = Some(m.trajectory);
                    if r.has_arrival != 0 {
                        k.navigating = false;
                    }
                    out.agents.push(AgentReport {
                        agent: AgentId(i as u16),
                        trajectory: m.trajectory,
                        resource_before: r.resource_before,
                        resource: r.resource,
                        sch: r.sch != 0,
                        conflicts: r.conflicts,
                        neighbours: r.neighbours,
                        step1_us: r.step1_us,
                        step2_us: r.step2_us,
                        violation: r.violation,
                        stopped: r.stopped != 0,
                        missed_step1: r.missed_step1 != 0,
                        missed_step2: r.missed_step2 != 0,
                        arrival_s: (r.has_arrival != 0).then_some(r.arrival_s),
                        state_after: m.state,
                    });
                }
                None if k.navigating && !self.stop.load(Ordering::Relaxed) => {
                    // Realtime, silent for the whole period: an agent without a
                    // plan for the period stops where it is (docs/safety.md).
                    let tr = Trajectory::hold(k.state.position, input.tau_s);
                    let mut after = k.state;
                    after.cycle = cycle + 1;
                    after.velocity = Vec2::ZERO;
                    k.state = after;
                    out.agents.push(AgentReport {
                        agent: AgentId(i as u16),
                        trajectory: tr,
                        resource_before: after.resource,
                        resource: after.resource,
                        sch: false,
                        conflicts: 0,
                        neighbours: 0,
                        step1_us: 0,
                        step2_us: 0,
                        violation: 0.0,
                        stopped: true,
                        missed_step1: false,
                        missed_step2: true,
                        arrival_s: None,
                        state_after: after,
                    });
                }
                None => {}
            }
        }
        out.invalid_messages += std::mem::take(&mut self.invalid);
        Ok(out)
    }

    fn shutdown(&mut self) -> anyhow::Result<()> {
        if self.shut_down {
            return Ok(());
        }
        self.shut_down = true;
        // A stopped (stalled) process would not see the stop nor SIGTERM.
        self.resume_stalled(true);
        if self.ports.is_some() {
            let _ = self.send_command(CommandKind::Stop, |_| {});
        }
        // Wait for every child; SIGTERM those that did not see the stop (a child
        // still opening its ports has no subscriber yet), then kill what is left.
        let start = Instant::now();
        let mut termed = false;
        loop {
            let alive = self
                .supervisor
                .iter_mut()
                .chain(self.agents.iter_mut())
                .map(|p| p.poll_exit().is_none() as usize)
                .sum::<usize>();
            if alive == 0 || start.elapsed() >= STOP_GRACE {
                break;
            }
            if !termed && start.elapsed() >= TERM_AFTER {
                termed = true;
                for p in self.supervisor.iter_mut().chain(self.agents.iter_mut()) {
                    if p.poll_exit().is_none() {
                        // SAFETY: kill(2) on the pid of our own unreaped child
                        // (it cannot have been recycled before we wait for it).
                        unsafe { libc::kill(p.child.id() as libc::pid_t, libc::SIGTERM) };
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let mut killed = Vec::new();
        for p in self.supervisor.iter_mut().chain(self.agents.iter_mut()) {
            if p.poll_exit().is_none() {
                let _ = p.child.kill();
                let _ = p.child.wait();
                killed.push(p.name.clone());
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

impl Drop for ProcessEngine {
    fn drop(&mut self) {
        if let Err(e) = self.shutdown() {
            eprintln!("error: stopping the fleet: {e:#}");
        }
    }
}
