//! The orchestrator's side of a run split over hosts: one zenoh session to
//! every other host, the run's control messages ([`Control`]), the bridge of
//! this host's domain ([`bridge`]) on two threads, and a [`Remote`]
//! handle per agent another host runs, which the process engine keeps among
//! its children.
//!
//! A host is lost when zenoh withdraws its liveliness token (its process
//! ended: at once; its link cut: when zenoh's link lease of 1 s expires), or
//! when it falls silent (no bridge frame, heartbeats included) for the
//! lease, `max(4 T_c, 2 s)` (a host whose bridge cannot run at all; long
//! enough that a fleet starving the cores is not taken for a dead host):
//! every agent it ran counts as dead from then on, exactly like an agent
//! process that died here.

use std::collections::HashMap;
use std::os::unix::process::ExitStatusExt;
use std::process::ExitStatus;
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use serde::{Deserialize, Serialize};

use bridge::net::{self, Session, ZenohLink};
use bridge::{self, Hosts, Input, Run, Shared};
use shared_types::AgentId;

use crate::children::Remote;
use scenario::hosts::HostSpec;

/// The control messages of a run split over hosts (bincode).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Control {
    /// Orchestrator -> host: run these agents of this run.
    Start(Start),
    /// Orchestrator -> host: send `sig` to agent `agent` (fault injection, stop).
    Signal { run: String, agent: u16, sig: i32 },
    /// Orchestrator -> host: the run is over; clean up.
    End { run: String },
    /// Host -> orchestrator: the run's domain is up and its agents spawned.
    Started { host: u8, pid: u32 },
    /// Host -> orchestrator: the run could not start there.
    Failed { host: u8, error: String },
    /// Host -> orchestrator: an agent exited (raw wait status).
    Exited {
        host: u8,
        agent: u16,
        status: i32,
        why: String,
        stderr: String,
    },
    /// Host -> orchestrator: cleaned up (`leftovers`: shared-memory files
    /// that could not be removed).
    Ended { host: u8, leftovers: usize },
}

/// What a host needs to run its part.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Start {
    pub run: String,
    pub host: u8,
    /// The host of every agent (0: the orchestrator's).
    pub placement: Vec<u8>,
    pub hosts: u8,
    pub prefix_base: String,
    pub lock_memory: bool,
    /// Silence after which the orchestrator counts as gone, ms.
    pub lease_ms: u64,
}

pub fn encode(c: &Control) -> Vec<u8> {
    bincode::serde::encode_to_vec(c, bincode::config::standard()).unwrap_or_default()
}

/// A control message, or `None` for bytes that are not one (at most 64 KiB
/// are ever decoded: a message cannot make its reader allocate more).
pub fn decode(b: &[u8]) -> Option<Control> {
    let cfg = bincode::config::standard().with_limit::<65536>();
    bincode::serde::decode_from_slice::<Control, _>(b, cfg)
        .ok()
        .map(|(c, _)| c)
}

#[derive(Debug, Default)]
struct State {
    started: Vec<bool>,
    /// Hosts whose liveliness token was withdrawn.
    closed: Vec<bool>,
    failed: Vec<Option<String>>,
    exits: HashMap<u16, (i32, String, String)>,
    ended: Vec<bool>,
}

struct Inner {
    session: Session,
    run: String,
    names: Vec<String>,
    state: Mutex<State>,
    shared: Arc<Shared>,
    lease_ns: u64,
}

impl Inner {
    fn send(&self, host: u8, c: &Control) {
        if let Some(name) = self.names.get(host as usize) {
            let _ = net::put(&self.session, &net::host_ctl_key(name), encode(c));
        }
    }

    /// Why `host` is gone, if it is.
    fn gone(&self, host: u8) -> Option<String> {
        let name = self.names.get(host as usize)?;
        if let Ok(s) = self.state.lock() {
            if let Some(Some(e)) = s.failed.get(host as usize) {
                return Some(format!("its host {name} failed: {e}"));
            }
            if s.closed.get(host as usize) == Some(&true) {
                return Some(format!(
                    "its host {name} is gone (its zenoh session closed or its link's lease expired)"
                ));
            }
        }
        let silent = self.shared.silent_ns(host);
        (silent > self.lease_ns).then(|| {
            format!(
                "its host {name} is gone (silent for {} ms)",
                silent / 1_000_000
            )
        })
    }
}

/// One agent another host runs.
struct RemoteAgent {
    host: u8,
    agent: u16,
    inner: Arc<Inner>,
}

impl Remote for RemoteAgent {
    fn exit(&self) -> Option<(ExitStatus, String)> {
        if let Ok(s) = self.inner.state.lock() {
            if let Some((status, why, _)) = s.exits.get(&self.agent) {
                return Some((ExitStatus::from_raw(*status), why.clone()));
            }
        }
        self.inner
            .gone(self.host)
            .map(|why| (ExitStatus::from_raw(libc::SIGKILL), why))
    }

    fn signal(&self, sig: libc::c_int) {
        self.inner.send(
            self.host,
            &Control::Signal {
                run: self.inner.run.clone(),
                agent: self.agent,
                sig,
            },
        );
    }

    fn stderr_tail(&self) -> String {
        let name = &self.inner.names[self.host as usize];
        match self.inner.state.lock() {
            Ok(s) => match s.exits.get(&self.agent) {
                Some((_, _, e)) if !e.is_empty() => e.clone(),
                _ => format!("(its stderr is on host {name})"),
            },
            Err(_) => String::new(),
        }
    }
}

/// The orchestrator's link to the other hosts of a run.
pub struct RemoteRun {
    inner: Arc<Inner>,
    hosts: Hosts,
    threads: Vec<JoinHandle<()>>,
    _subscribers: Vec<bridge::net::Subscriber>,
    _alive: bridge::net::LivelinessToken,
}

/// Where this host's domain is, for the bridge.
pub struct Domain<'a> {
    pub prefix: &'a str,
    pub root: &'a std::path::Path,
    pub run_id: &'a str,
}

impl Inner {
    /// Asks every other host to start its part until all have answered
    /// (a put before the connection is up reaches nobody), or fails naming
    /// the host that failed or did not answer by `deadline`.
    fn await_hosts(
        &self,
        specs: &[HostSpec],
        start: &Start,
        deadline: Instant,
    ) -> anyhow::Result<()> {
        let count = start.hosts;
        loop {
            let (all, failed) = match self.state.lock() {
                Ok(s) => (
                    s.started.iter().skip(1).all(|&b| b),
                    s.failed
                        .iter()
                        .enumerate()
                        .find_map(|(k, f)| f.clone().map(|f| (k, f))),
                ),
                Err(_) => bail!("the control state is poisoned"),
            };
            if let Some((k, f)) = failed {
                bail!("host {} could not start its agents: {f}", specs[k].name);
            }
            if all {
                break;
            }
            if Instant::now() >= deadline {
                let late: Vec<&str> = match self.state.lock() {
                    Ok(s) => (1..specs.len())
                        .filter(|&k| !s.started[k])
                        .map(|k| specs[k].name.as_str())
                        .collect(),
                    Err(_) => Vec::new(),
                };
                bail!(
                "no answer from host {} within runtime.startup_timeout_s: is `orchestrator host --listen {}` running there?",
                late.join(", "),
                late.first()
                    .and_then(|n| specs.iter().find(|h| h.name == *n))
                    .and_then(|h| h.endpoint.clone())
                    .unwrap_or_default()
            );
            }
            for k in 1..count {
                let started = self
                    .state
                    .lock()
                    .map(|s| s.started[k as usize])
                    .unwrap_or(true);
                if !started {
                    let to = Start {
                        host: k,
                        ..start.clone()
                    };
                    self.send(k, &Control::Start(to));
                }
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        Ok(())
    }

    /// A control message of another host about this run: who started,
    /// failed, ended, and how its agents exited.
    fn heard(&self, c: Control) {
        let Ok(mut s) = self.state.lock() else {
            return;
        };
        let slot = |v: &mut Vec<bool>, h: u8| {
            if let Some(x) = v.get_mut(h as usize) {
                *x = true;
            }
        };
        match c {
            Control::Started { host, .. } => slot(&mut s.started, host),
            Control::Failed { host, error } => {
                if let Some(f) = s.failed.get_mut(host as usize) {
                    *f = Some(error);
                }
            }
            Control::Exited {
                agent,
                status,
                why,
                stderr,
                ..
            } => {
                s.exits.insert(agent, (status, why, stderr));
            }
            Control::Ended { host, .. } => slot(&mut s.ended, host),
            _ => {}
        }
    }
}

impl RemoteRun {
    /// Connects to every other host, asks each to start its agents, and
    /// starts this host's bridge once all have (or fails naming the host).
    pub fn start(
        specs: &[HostSpec],
        placement: Vec<u8>,
        domain: Domain<'_>,
        prefix_base: &str,
        lock_memory: bool,
        t_c_s: f64,
        timeout: Duration,
    ) -> anyhow::Result<Self> {
        let count = specs.len() as u8;
        let listen: Vec<String> = specs[0].endpoint.iter().cloned().collect();
        let connect: Vec<String> = specs[1..]
            .iter()
            .filter_map(|h| h.endpoint.clone())
            .collect();
        let session = net::open(&listen, &connect).context("opening the zenoh session")?;
        let lease_ms = ((4000.0 * t_c_s) as u64).max(2000);
        let inner = Arc::new(Inner {
            session: session.clone(),
            run: domain.run_id.to_string(),
            names: specs.iter().map(|h| h.name.clone()).collect(),
            state: Mutex::new(State {
                started: vec![false; specs.len()],
                closed: vec![false; specs.len()],
                failed: vec![None; specs.len()],
                ended: vec![false; specs.len()],
                ..State::default()
            }),
            shared: Shared::new(count),
            lease_ns: lease_ms * 1_000_000,
        });
        let answers = {
            let inner = Arc::clone(&inner);
            net::subscribe(&session, &net::run_ctl_key(domain.run_id), move |b| {
                if let Some(c) = decode(&b) {
                    inner.heard(c);
                }
            })?
        };
        let watch = {
            let inner = Arc::clone(&inner);
            net::watch_alive(&session, domain.run_id, move |h| {
                if let Ok(mut s) = inner.state.lock() {
                    if let Some(c) = s.closed.get_mut(h as usize) {
                        *c = true;
                    }
                }
            })?
        };
        let alive = net::declare_alive(&session, domain.run_id, 0)?;
        let hosts = Hosts {
            agents: placement.clone(),
            count,
        };
        let (to_bridge, inputs) = mpsc::channel::<Input>();
        let frames = net::receive_frames(&session, domain.run_id, 0, to_bridge.clone())?;
        // Ask until every host answers (a put before the connection is up
        // reaches nobody).
        let start = Start {
            run: domain.run_id.to_string(),
            host: 0,
            placement: placement.clone(),
            hosts: count,
            prefix_base: prefix_base.to_string(),
            lock_memory,
            lease_ms,
        };
        inner.await_hosts(specs, &start, Instant::now() + timeout)?;
        // Every host was heard from just now.
        for t in &inner.shared.last_heard_ns {
            t.store(wire::monotonic_ns(), Ordering::Relaxed);
        }
        let run = Run {
            id: domain.run_id.to_string(),
            prefix: domain.prefix.to_string(),
            root: domain.root.to_path_buf(),
            hosts: hosts.clone(),
            me: 0,
        };
        let threads = bridge_threads(&session, run, Arc::clone(&inner.shared), to_bridge, inputs)?;
        Ok(Self {
            inner,
            hosts,
            threads,
            _subscribers: vec![answers, frames, watch],
            _alive: alive,
        })
    }

    /// The host of agent `a` (0: this one).
    pub fn host_of(&self, a: AgentId) -> u8 {
        self.hosts.of(wire::node::Role::Agent(a))
    }

    /// The handle of agent `a`, run by another host.
    pub fn agent(&self, a: AgentId) -> Box<dyn Remote> {
        Box::new(RemoteAgent {
            host: self.host_of(a),
            agent: a.0,
            inner: Arc::clone(&self.inner),
        })
    }

    /// Frames the bridge dropped as malformed since the last call.
    pub fn take_bad_frames(&self) -> u64 {
        self.inner.shared.bad_frames.swap(0, Ordering::Relaxed)
    }

    /// The network round trips measured since the last call, us.
    pub fn take_round_trips_us(&self) -> Vec<u64> {
        self.inner
            .shared
            .take_round_trips()
            .into_iter()
            .map(|(_, ns)| ns / 1000)
            .collect()
    }

    /// Tells every host the run is over, waits (a few seconds at most) until
    /// each has cleaned up, and stops the bridge. Returns the hosts that did
    /// not answer.
    pub fn end(mut self) -> Vec<String> {
        let n = self.inner.names.len() as u8;
        let deadline = Instant::now() + Duration::from_secs(6);
        let mut silent = Vec::new();
        'hosts: for k in 1..n {
            loop {
                let ended = self
                    .inner
                    .state
                    .lock()
                    .map(|s| s.ended[k as usize])
                    .unwrap_or(true);
                if ended || self.inner.gone(k).is_some() {
                    continue 'hosts;
                }
                if Instant::now() >= deadline {
                    silent.push(self.inner.names[k as usize].clone());
                    continue 'hosts;
                }
                self.inner.send(
                    k,
                    &Control::End {
                        run: self.inner.run.clone(),
                    },
                );
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        self.stop_bridge();
        silent
    }

    fn stop_bridge(&mut self) {
        self.inner.shared.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for RemoteRun {
    fn drop(&mut self) {
        self.stop_bridge();
    }
}

/// Starts a bridge's two halves on their own threads (each opens its own
/// iceoryx2 node: ports stay on the thread that made them).
pub fn bridge_threads(
    session: &Session,
    run: Run,
    shared: Arc<Shared>,
    to_bridge: mpsc::Sender<Input>,
    inputs: mpsc::Receiver<Input>,
) -> anyhow::Result<Vec<JoinHandle<()>>> {
    let link = ZenohLink::new(session, &run.id, run.me)?;
    let (rx_run, rx_shared) = (run.clone(), Arc::clone(&shared));
    let rx = std::thread::Builder::new()
        .name("bridge-in".into())
        .spawn(move || {
            if let Err(e) = bridge::receive_loop(&rx_run, &inputs, &rx_shared) {
                eprintln!("error: the bridge's receiving half: {e}");
                rx_shared.bad_frames.fetch_add(1, Ordering::Relaxed);
            }
        })
        .context("starting the bridge")?;
    let tx = std::thread::Builder::new()
        .name("bridge-out".into())
        .spawn(move || {
            if let Err(e) = bridge::send_loop(&run, &link, &to_bridge, &shared) {
                eprintln!("error: the bridge's sending half: {e}");
            }
        })
        .context("starting the bridge")?;
    Ok(vec![rx, tx])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_messages_round_trip_and_garbage_is_refused() {
        let c = Control::Start(Start {
            run: "123t4ab".into(),
            host: 1,
            placement: vec![0, 1, 1],
            hosts: 2,
            prefix_base: "agvfleet".into(),
            lock_memory: false,
            lease_ms: 2000,
        });
        assert_eq!(decode(&encode(&c)), Some(c));
        assert_eq!(decode(&[0xff; 7]), None);
        // A length prefix that claims a huge vector is refused, not allocated.
        let mut huge = encode(&Control::End { run: "x".into() });
        huge.truncate(1);
        huge.extend_from_slice(&[0xfd, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x0f]);
        assert_eq!(decode(&huge), None);
    }
}
