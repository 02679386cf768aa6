//! The runtime's own overhead, side by side in one run, for each fleet size:
//!
//! - **barrier**: a bare iceoryx2 tick-and-reply barrier with the same number of
//!   processes (this binary re-spawned as N echo children), over the very services,
//!   payloads and wake-up events of the runtime (`cmd`, `plan/i`, `wake/*`), with no
//!   supervisor and no planning;
//! - **processes**: scenario C in lockstep on the process engine;
//! - **inprocess**: the same run on the in-process engine (same 2 cores, rayon).
//!
//! Both engines compute identical updates (same digest), so per update
//! `overhead = cycle(processes) - cycle(inprocess)` is the process engine's cycle
//! time minus the planning compute; its ratio to the barrier's cycle says how
//! close the runtime comes to bare iceoryx2 with as many processes.
//!
//! `cargo build --release --workspace && cargo bench -p orchestrator --bench overhead -- --agents 5,25,50,100`

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::{Parser, Subcommand};

use orchestrator::config;
use orchestrator::engine::Engine;
use orchestrator::inprocess::InProcess;
use orchestrator::processes::{Clock, ProcessEngine};
use orchestrator::run::{self, Silent};
use orchestrator::specs;
use shared_types::AgentId;
use wire::ipc::{self, wake, Access, Endpoint};
use wire::monotonic_ns;
use wire::msg::{AgentMsg, AgentMsgKind, CommandKind, FleetCommand};

#[derive(Debug, Parser)]
#[command(name = "overhead")]
struct Args {
    #[command(subcommand)]
    role: Option<Role>,
    /// Fleet sizes.
    #[arg(long, value_delimiter = ',', default_value = "5,25,50,100")]
    agents: Vec<usize>,
    /// Barrier rounds per fleet size (after 20 warm-up rounds).
    #[arg(long, default_value_t = 300)]
    rounds: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Passed by `cargo bench`.
    #[arg(long, hide = true)]
    bench: bool,
}

#[derive(Debug, Subcommand)]
enum Role {
    /// A barrier child (internal).
    Echo {
        #[arg(long)]
        prefix: String,
        #[arg(long)]
        root: PathBuf,
        #[arg(long)]
        index: u16,
        #[arg(long)]
        agents: usize,
        #[arg(long)]
        parent_pid: u32,
    },
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if let Some(Role::Echo {
        prefix,
        root,
        index,
        agents,
        parent_pid,
    }) = args.role
    {
        return echo(&prefix, &root, AgentId(index), agents, parent_pid);
    }
    println!(
        "| agents | barrier p50 / p99 (ms) | processes cycle p50 / p99 (ms) | inprocess cycle p50 / p99 (ms) | overhead p50 / p99 (ms) | overhead / barrier (p50) | startup (s) |"
    );
    println!("|---|---|---|---|---|---|---|");
    for &n in &args.agents {
        let barrier = barrier(n, args.rounds)?;
        let (processes, startup) = engine_cycles(n, args.seed, true)?;
        let (inprocess, _) = engine_cycles(n, args.seed, false)?;
        if processes.len() != inprocess.len() {
            bail!(
                "the engines ran different numbers of updates ({} vs {})",
                processes.len(),
                inprocess.len()
            );
        }
        let overhead: Vec<u64> = processes
            .iter()
            .zip(&inprocess)
            .map(|(p, i)| p.saturating_sub(*i))
            .collect();
        let (b, p, i, o) = (
            pct(&barrier),
            pct(&processes),
            pct(&inprocess),
            pct(&overhead),
        );
        println!(
            "| {n} | {:.2} / {:.2} | {:.1} / {:.1} | {:.1} / {:.1} | {:.2} / {:.2} | {:.1} | {:.1} |",
            b.0,
            b.1,
            p.0,
            p.1,
            i.0,
            i.1,
            o.0,
            o.1,
            if b.0 > 0.0 { o.0 / b.0 } else { f64::NAN },
            startup.as_secs_f64(),
        );
    }
    Ok(())
}

/// (p50, p99) in ms of values in us.
fn pct(v: &[u64]) -> (f64, f64) {
    let mut s = v.to_vec();
    s.sort_unstable();
    if s.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let at = |q: f64| s[((s.len() - 1) as f64 * q).round() as usize] as f64 / 1000.0;
    (at(0.5), at(0.99))
}

/// Per-update cycle times (us) of scenario C with `n` agents on one engine.
fn engine_cycles(n: usize, seed: u64, processes: bool) -> anyhow::Result<(Vec<u64>, Duration)> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/performance.toml");
    let sc = config::load(&path)
        .map_err(|e| anyhow::anyhow!("{e}"))?
        .with_agents(n)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let fleet = specs::fleet(&sc, seed);
    let stop = Arc::new(AtomicBool::new(false));
    let (mut eng, startup): (Box<dyn Engine>, Duration) = if processes {
        let e = ProcessEngine::new(&sc, &fleet, seed, Clock::Lockstep, Arc::clone(&stop))?;
        let s = e.startup;
        (Box::new(e), s)
    } else {
        (Box::new(InProcess::new(&sc, &fleet, seed)), Duration::ZERO)
    };
    let rec = run::play(&sc, &fleet, eng.as_mut(), &stop, &mut Silent)?;
    eng.shutdown()?;
    Ok((rec.cycles.iter().map(|c| c.cycle_us).collect(), startup))
}

/// A bare tick-and-reply barrier with `n` echo processes; round times in us.
fn barrier(n: usize, rounds: usize) -> anyhow::Result<Vec<u64>> {
    let run_id = ipc::run_id();
    let prefix = ipc::run_prefix("agvbench_", &run_id);
    let dir = ipc::run_dir(&prefix);
    let root = dir.join("x");
    let cfg = ipc::config(&prefix, &root)?;
    let result = (|| -> anyhow::Result<Vec<u64>> {
        let node = ipc::node(&cfg, "bench")?;
        let c = Access::Create;
        let cmd_f = ipc::command(&node, n, c)?;
        let cmd = ipc::publisher(&cmd_f)?;
        let wake_f = ipc::event(&node, Endpoint::WakeOrchestrator, n, c)?;
        let listener = ipc::listener(&wake_f)?;
        let mut keep = Vec::new();
        let mut subs = Vec::new();
        let mut notifiers = Vec::new();
        for j in 0..n {
            let a = AgentId(j as u16);
            let f = ipc::plan(&node, a, n, c)?;
            subs.push(ipc::subscriber(&f)?);
            let e = ipc::event(&node, Endpoint::WakeAgent(a), n, c)?;
            notifiers.push(ipc::notifier(&e, wake::ORCHESTRATOR)?);
            keep.push((f, e));
        }
        let mut children = Children(Vec::new());
        let exe = std::env::current_exe()?;
        for j in 0..n {
            let child = Command::new(&exe)
                .args(["echo", "--prefix", &prefix, "--root"])
                .arg(&root)
                .args(["--index", &j.to_string(), "--agents", &n.to_string()])
                .args(["--parent-pid", &std::process::id().to_string()])
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .spawn()
                .context("spawning an echo child")?;
            children.0.push(child);
        }
        let mut times = Vec::with_capacity(rounds);
        // Round 0 repeats until everyone answered (the children are starting).
        let mut round: u64 = 0;
        let start = Instant::now();
        while times.len() < rounds {
            let t0 = monotonic_ns();
            let tick = FleetCommand {
                kind: CommandKind::Tick as u32,
                cycle: round,
                stamp_ns: t0,
                ..Default::default()
            };
            ipc::send(&cmd, tick)?;
            for nt in &notifiers {
                ipc::notify(nt)?;
            }
            let mut got = vec![false; n];
            let mut left = n;
            let round_start = Instant::now();
            while left > 0 {
                let mut ids = Vec::new();
                let _ = listener.timed_wait(
                    |a| ids.push(a.id.as_value().saturating_sub(wake::AGENT)),
                    Duration::from_millis(50),
                );
                for (j, s) in subs.iter().enumerate() {
                    if got[j] {
                        continue;
                    }
                    while let Ok(Some(m)) = s.receive() {
                        if m.payload().cycle == round && !got[j] {
                            got[j] = true;
                            left -= 1;
                        }
                    }
                }
                if round == 0 && round_start.elapsed() > Duration::from_millis(200) {
                    break; // resend round 0
                }
                if start.elapsed() > Duration::from_secs(300) {
                    bail!("barrier with {n} processes: no progress");
                }
            }
            if left > 0 {
                continue;
            }
            if round >= 20 {
                times.push((monotonic_ns() - t0) / 1000);
            }
            round += 1;
        }
        let stop = FleetCommand {
            kind: CommandKind::Stop as u32,
            ..Default::default()
        };
        ipc::send(&cmd, stop)?;
        for nt in &notifiers {
            let _ = ipc::notify(nt);
        }
        children.wait(Duration::from_secs(5));
        Ok(times)
    })();
    let _ = ipc::purge(&prefix, &root);
    result
}

/// Echo children, killed on drop if still alive.
struct Children(Vec<Child>);

impl Children {
    fn wait(&mut self, grace: Duration) {
        let end = Instant::now() + grace;
        for c in &mut self.0 {
            while Instant::now() < end {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        }
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for c in &mut self.0 {
            if let Ok(None) = c.try_wait() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

/// A barrier child: on every tick, one reply on its plan service and a wake-up.
fn echo(
    prefix: &str,
    root: &std::path::Path,
    me: AgentId,
    n: usize,
    parent: u32,
) -> anyhow::Result<()> {
    wire::process::follow_parent(parent)?;
    let cfg = ipc::config(prefix, root)?;
    let node = ipc::node(&cfg, &format!("echo-{}", me.0))?;
    let o = Access::Open;
    let cmd = ipc::subscriber(&ipc::command(&node, n, o)?)?;
    let plan = ipc::publisher(&ipc::plan(&node, me, n, o)?)?;
    let to_parent = ipc::notifier(
        &ipc::event(&node, Endpoint::WakeOrchestrator, n, o)?,
        wake::AGENT + me.index(),
    )?;
    let wake_l = ipc::listener(&ipc::event(&node, Endpoint::WakeAgent(me), n, o)?)?;
    let ws = ipc::waitset()?;
    let _guard = ws
        .attach_notification(&wake_l)
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    loop {
        let _ = ws.wait_and_process_once_with_timeout(
            |_| iceoryx2::prelude::CallbackProgression::Continue,
            Duration::from_millis(100),
        );
        ipc::drain(&wake_l);
        if !wire::process::parent_alive(parent) {
            return Ok(());
        }
        while let Ok(Some(s)) = cmd.receive() {
            let c = *s.payload();
            drop(s);
            match c.command() {
                Ok(CommandKind::Stop) => return Ok(()),
                Ok(CommandKind::Tick) => {
                    let mut m = AgentMsg::new(AgentMsgKind::Final, me, c.cycle);
                    m.stamp_ns = monotonic_ns();
                    ipc::send(&plan, m)?;
                    ipc::notify(&to_parent)?;
                }
                _ => {}
            }
        }
    }
}
