//! `orchestrator host --listen ENDPOINT --name NAME`: a host of runs split
//! over machines. It waits for an orchestrator's `Start`, then, for that run:
//! creates the run's services in its own iceoryx2 domain (its own prefix and
//! root), starts the bridge, spawns the agents placed on it (their parent and
//! their supervisor-liveness pid are this process), reports their exits, and
//! at `End`, or when the orchestrator falls silent for the lease, stops them,
//! removes the domain's shared memory and waits for the next run.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;

use bridge::net::{self, Session};
use bridge::{Hosts, Input, Run, Services, Shared};
use shared_types::AgentId;
use wire::ipc;
use wire::node::Role;

use super::link::{bridge_threads, decode, encode, Control, Start};
use crate::children::launcher;
use crate::children::Proc;
use scenario::placement::Placement;

/// Serves runs until `stop` (SIGINT/SIGTERM), or after one run with `once`.
pub fn serve(listen: &str, name: &str, once: bool, stop: &AtomicBool) -> anyhow::Result<()> {
    let session =
        net::open(&[listen.to_string()], &[]).with_context(|| format!("listening on {listen}"))?;
    let (tx, rx) = mpsc::channel::<Control>();
    let tx = Mutex::new(tx);
    let _sub = net::subscribe(&session, &net::host_ctl_key(name), move |b| {
        match decode(&b) {
            Some(c) => {
                if let Ok(t) = tx.lock() {
                    let _ = t.send(c);
                }
            }
            None => eprintln!("host: dropped a control message that does not decode"),
        }
    })?;
    eprintln!("host {name}: listening on {listen}");
    // The last run served, and this host's index in it.
    let mut last = (String::new(), 0u8);
    while !stop.load(Ordering::Relaxed) {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(Control::Start(s)) if s.run != last.0 => {
                last = (s.run.clone(), s.host);
                eprintln!(
                    "host {name}: run {} ({} agents here)",
                    s.run,
                    here(&s).len()
                );
                if let Err(e) = run_one(&session, &s, &rx, stop) {
                    eprintln!("host {name}: run {}: {e:#}", s.run);
                    reply(
                        &session,
                        &s.run,
                        &Control::Failed {
                            host: s.host,
                            error: format!("{e:#}"),
                        },
                    );
                }
                if once {
                    break;
                }
            }
            Ok(Control::End { run }) if run == last.0 => {
                // The run ended here already (its orchestrator fell silent,
                // or the answer was lost): say so again.
                reply(
                    &session,
                    &run,
                    &Control::Ended {
                        host: last.1,
                        leftovers: 0,
                    },
                );
            }
            _ => {}
        }
    }
    Ok(())
}

fn here(s: &Start) -> Vec<AgentId> {
    Hosts {
        agents: s.placement.clone(),
        count: s.hosts,
    }
    .agents_on(s.host)
}

fn reply(session: &Session, run: &str, c: &Control) {
    let _ = net::put(session, &net::run_ctl_key(run), encode(c));
}

/// A start message's fields, checked before anything is created: its
/// prefix and run id name files under /dev/shm and zenoh keys.
fn check_start(s: &Start) -> anyhow::Result<()> {
    let n = s.placement.len();
    if n == 0 || n > shared_types::MAX_AGENTS || s.host == 0 || s.host >= s.hosts {
        anyhow::bail!(
            "a malformed start ({n} agents, host {} of {})",
            s.host,
            s.hosts
        );
    }
    // Both name files under /dev/shm and zenoh keys: what a config's
    // `global.prefix` and a run id may be, nothing else.
    let prefix_ok = !s.prefix_base.is_empty()
        && s.prefix_base.len() <= scenario::config::MAX_PREFIX_LEN
        && s.prefix_base.starts_with(|c: char| c.is_ascii_alphabetic())
        && s.prefix_base
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    let run_ok =
        !s.run.is_empty() && s.run.len() <= 24 && s.run.chars().all(|c| c.is_ascii_alphanumeric());
    if !prefix_ok || !run_ok || s.placement.iter().any(|&h| h >= s.hosts) {
        anyhow::bail!(
            "a malformed start (prefix {:?}, run {:?}, or a host beyond {})",
            s.prefix_base,
            s.run,
            s.hosts
        );
    }
    Ok(())
}

/// Reports this host's agents' exits and obeys the orchestrator's controls
/// until the run ends, this host is stopped, or the orchestrator is gone or
/// silent for longer than `lease`.
#[allow(clippy::too_many_arguments)]
fn serve_until_end(
    session: &Session,
    s: &Start,
    rx: &mpsc::Receiver<Control>,
    stop: &AtomicBool,
    part: &mut Part,
    shared: &Shared,
    lease: Duration,
    orchestrator_gone: &AtomicBool,
) {
    loop {
        for (a, p, reported) in part.agents.iter_mut() {
            if !*reported && p.poll_exit().is_some() {
                *reported = true;
                reply(session, &s.run, &exited(s.host, *a, p));
            }
        }
        match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(Control::End { run }) if run == s.run => break,
            Ok(Control::Start(again)) if again.run == s.run => reply(
                session,
                &s.run,
                &Control::Started {
                    host: s.host,
                    pid: std::process::id(),
                },
            ),
            Ok(Control::Signal { run, agent, sig }) if run == s.run => {
                if let Some((_, p, _)) = part.agents.iter_mut().find(|(a, _, _)| a.0 == agent) {
                    if sig == libc::SIGKILL {
                        p.kill();
                    } else {
                        p.signal(sig);
                    }
                }
            }
            _ => {}
        }
        if stop.load(Ordering::Relaxed) {
            eprintln!("host: interrupted; stopping run {}", s.run);
            break;
        }
        if orchestrator_gone.load(Ordering::Relaxed) {
            eprintln!(
                "host: the orchestrator of run {} is gone (its session closed or its link's lease expired); stopping its agents",
                s.run
            );
            break;
        }
        if Duration::from_nanos(shared.silent_ns(0)) > lease {
            eprintln!(
                "host: the orchestrator of run {} is silent for more than {lease:?}; stopping its agents",
                s.run
            );
            break;
        }
    }
}

/// The command line this host's agents share (this process stands for the
/// parent and the supervisor they watch).
fn agent_args(prefix: &str, root: &std::path::Path, n: usize, lock_memory: bool) -> Vec<String> {
    let me = std::process::id().to_string();
    let mut common: Vec<String> = vec![
        "--prefix".into(),
        prefix.to_string(),
        "--root".into(),
        root.to_string_lossy().into_owned(),
        "--agents".into(),
        n.to_string(),
        "--parent-pid".into(),
        me.clone(),
        "--supervisor-pid".into(),
        me,
    ];
    if lock_memory {
        common.push("--lock-memory".into());
    }
    common
}

/// One run's part on this host.
fn run_one(
    session: &Session,
    s: &Start,
    rx: &mpsc::Receiver<Control>,
    stop: &AtomicBool,
) -> anyhow::Result<()> {
    check_start(s)?;
    let n = s.placement.len();
    let bins = launcher()?;
    // What runs of this base left when this host was killed before.
    let stale = ipc::clean_stale_runs(&s.prefix_base);
    if !stale.is_empty() {
        eprintln!(
            "host: removed the shared memory of {} dead runs",
            stale.len()
        );
    }
    let prefix = ipc::run_prefix(&s.prefix_base, &format!("{}h{}", s.run, s.host));
    let run_dir = ipc::run_dir(&prefix);
    let root = run_dir.join("x");
    for d in [&run_dir, &run_dir.join("logs")] {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let mut part = Part {
        prefix: prefix.clone(),
        root: root.clone(),
        run_dir: run_dir.clone(),
        agents: Vec::new(),
        threads: Vec::new(),
        shared: None,
        _frames: None,
        services: None,
        node: None,
    };
    let cfg = ipc::config(&prefix, &root)?;
    let node = ipc::node(&cfg, &format!("host{}", s.host))?;
    part.services = Some(Services::create(&node, n)?);
    part.node = Some(node);
    let hosts = Hosts {
        agents: s.placement.clone(),
        count: s.hosts,
    };
    let shared = Shared::new(s.hosts);
    part.shared = Some(Arc::clone(&shared));
    let (to_bridge, inputs) = mpsc::channel::<Input>();
    part._frames = Some(net::receive_frames(
        session,
        &s.run,
        s.host,
        to_bridge.clone(),
    )?);
    let run = Run {
        id: s.run.clone(),
        prefix: prefix.clone(),
        root: root.clone(),
        hosts,
        me: s.host,
    };
    part.threads = bridge_threads(session, run, Arc::clone(&shared), to_bridge, inputs)?;
    let common = agent_args(&prefix, &root, n, s.lock_memory);
    let placement = Placement::default();
    for a in here(s) {
        let p = Proc::spawn(Role::Agent(a), &bins.agent, &common, &run_dir, &placement)?;
        part.agents.push((a, p, false));
    }
    reply(
        session,
        &s.run,
        &Control::Started {
            host: s.host,
            pid: std::process::id(),
        },
    );
    let _alive = net::declare_alive(session, &s.run, s.host)?;
    let orchestrator_gone = Arc::new(AtomicBool::new(false));
    let _watch = {
        let gone = Arc::clone(&orchestrator_gone);
        net::watch_alive(session, &s.run, move |h| {
            if h == 0 {
                gone.store(true, Ordering::Relaxed);
            }
        })?
    };
    let lease = Duration::from_millis(s.lease_ms.max(100));
    serve_until_end(
        session,
        s,
        rx,
        stop,
        &mut part,
        &shared,
        lease,
        &orchestrator_gone,
    );
    for (a, p) in part.stop_agents() {
        reply(session, &s.run, &exited(s.host, a, p));
    }
    let leftovers = part.clean_up();
    reply(
        session,
        &s.run,
        &Control::Ended {
            host: s.host,
            leftovers,
        },
    );
    Ok(())
}

fn exited(host: u8, a: AgentId, p: &mut Proc) -> Control {
    use std::os::unix::process::ExitStatusExt;
    Control::Exited {
        host,
        agent: a.0,
        status: p.poll_exit().map_or(libc::SIGKILL, |s| s.into_raw()),
        why: p.why(),
        stderr: p.stderr_tail(),
    }
}

/// What one run left on this host, removed in order whatever happens.
struct Part {
    prefix: String,
    root: PathBuf,
    run_dir: PathBuf,
    /// Each agent, and whether its exit was reported.
    agents: Vec<(AgentId, Proc, bool)>,
    threads: Vec<std::thread::JoinHandle<()>>,
    shared: Option<Arc<Shared>>,
    _frames: Option<net::Subscriber>,
    // Services before the node.
    services: Option<Services>,
    node: Option<iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>>,
}

impl Part {
    /// SIGTERM after a second, SIGKILL after five: the agents not reported
    /// yet, for their exit reports.
    fn stop_agents(&mut self) -> Vec<(AgentId, &mut Proc)> {
        let start = Instant::now();
        let mut termed = false;
        while self
            .agents
            .iter_mut()
            .any(|(_, p, _)| p.poll_exit().is_none())
            && start.elapsed() < Duration::from_secs(5)
        {
            if !termed && start.elapsed() >= Duration::from_secs(1) {
                termed = true;
                for (_, p, _) in &mut self.agents {
                    p.signal(libc::SIGCONT);
                    p.signal(libc::SIGTERM);
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        for (_, p, _) in &mut self.agents {
            if p.poll_exit().is_none() {
                p.kill();
            }
        }
        self.agents
            .iter_mut()
            .filter(|(_, _, r)| !*r)
            .map(|(a, p, r)| {
                *r = true;
                (*a, p)
            })
            .collect()
    }

    /// Stops the bridge, closes the domain and removes its files; returns
    /// how many remain.
    fn clean_up(&mut self) -> usize {
        for (_, p, _) in &mut self.agents {
            if p.poll_exit().is_none() {
                p.kill();
            }
        }
        if let Some(s) = &self.shared {
            s.stop.store(true, Ordering::Relaxed);
        }
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        self._frames = None;
        self.services = None;
        self.node = None;
        let _ = ipc::purge(&self.prefix, &self.root);
        let _ = std::fs::remove_dir_all(&self.run_dir);
        ipc::leftovers(&self.prefix).len()
    }
}

impl Drop for Part {
    fn drop(&mut self) {
        self.stop_agents();
        self.clean_up();
    }
}
