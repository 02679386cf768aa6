//! The fleet's processes: where the binaries are, spawning, exits, signals,
//! and the end of a child's stderr for error messages.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};

use anyhow::{bail, Context};

use shared_types::AgentId;
use wire::node::Role;
use wire::process::Leave;

use crate::inject::{self, Target};
use scenario::placement::Placement;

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
    if let Some(d) = dir.as_deref().filter(|d| !found(d)) {
        bail!(
            "AGV_BIN_DIR={}: no agent and supervisor binaries there (build the workspace, \
             cargo build --release --workspace, or unset AGV_BIN_DIR)",
            d.display()
        );
    }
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

/// A process another host runs for this run (feature `net`): what its host
/// reports of it.
pub trait Remote {
    /// Its exit status, and in words why, once its host reported it gone (or
    /// the host itself is gone).
    fn exit(&self) -> Option<(ExitStatus, String)>;
    /// Asks its host to send it `sig`.
    fn signal(&self, sig: libc::c_int);
    /// The end of its stderr, as its host sent it.
    fn stderr_tail(&self) -> String;
}

/// One process of the fleet: a child of this process, or run by another host.
pub struct Proc {
    pub name: String,
    kind: Kind,
    exited: Option<ExitStatus>,
    /// A remote process's end in words (its host's report).
    remote_why: Option<String>,
}

enum Kind {
    Local { child: Child, log: PathBuf },
    Remote(Box<dyn Remote>),
}

impl Proc {
    /// Its process id (0 for a remote process).
    pub fn pid(&self) -> u32 {
        match &self.kind {
            Kind::Local { child, .. } => child.id(),
            Kind::Remote(_) => 0,
        }
    }

    /// A process another host runs.
    pub fn remote(name: String, remote: Box<dyn Remote>) -> Proc {
        Proc {
            name,
            kind: Kind::Remote(remote),
            exited: None,
            remote_why: None,
        }
    }

    /// Spawns `program args.. --prefix P --root R --agents N --parent-pid PID
    /// [extra..]` in its own process group (a Ctrl-C on the terminal reaches
    /// only the orchestrator, which then stops the fleet in order), stderr to
    /// `<run dir>/logs/<name>.log`.
    pub fn spawn(
        role: Role,
        program: &(PathBuf, Vec<String>),
        common: &[String],
        run_dir: &Path,
        placement: &Placement,
    ) -> anyhow::Result<Proc> {
        use std::os::unix::process::CommandExt;
        let name = role.node_name();
        let log = run_dir.join("logs").join(format!("{name}.log"));
        let err = {
            use std::os::unix::fs::OpenOptionsExt;
            File::options()
                .write(true)
                .create(true)
                .truncate(true)
                .mode(0o600)
                .open(&log)
        }
        .with_context(|| format!("creating {}", log.display()))?;
        let mut c = Command::new(&program.0);
        c.args(&program.1).args(common);
        if let Role::Agent(a) = role {
            c.arg("--agent").arg(a.0.to_string());
        }
        c.stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::from(err))
            .process_group(0);
        placement.child(role).install(&mut c);
        let child = c.spawn().map_err(|e| match e.raw_os_error() {
            Some(libc::EPERM | libc::EINVAL) if !placement.is_default() => {
                anyhow::anyhow!(placement.refusal(role, &e))
            }
            _ => anyhow::Error::new(e).context(format!("spawning {name}")),
        })?;
        Ok(Proc {
            name,
            kind: Kind::Local { child, log },
            exited: None,
            remote_why: None,
        })
    }

    /// The end of the child's stderr, for error messages.
    pub fn stderr_tail(&self) -> String {
        let log = match &self.kind {
            Kind::Local { log, .. } => log,
            Kind::Remote(r) => return r.stderr_tail(),
        };
        let text = std::fs::read_to_string(log).unwrap_or_default();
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

    /// The exit status once the child has exited (checked without blocking).
    pub fn poll_exit(&mut self) -> Option<ExitStatus> {
        if self.exited.is_none() {
            match &mut self.kind {
                Kind::Local { child, .. } => {
                    if let Ok(Some(s)) = child.try_wait() {
                        self.exited = Some(s);
                    }
                }
                Kind::Remote(r) => {
                    if let Some((s, why)) = r.exit() {
                        self.exited = Some(s);
                        self.remote_why = Some(why);
                    }
                }
            }
        }
        self.exited
    }

    /// `sig` to the child if it still runs.
    pub fn signal(&mut self, sig: libc::c_int) -> bool {
        if self.poll_exit().is_some() {
            return false;
        }
        match &self.kind {
            // SAFETY: kill(2) on the pid of our own unreaped child (it cannot
            // have been recycled before we wait for it).
            Kind::Local { child, .. } => unsafe {
                libc::kill(child.id() as libc::pid_t, sig);
            },
            Kind::Remote(r) => r.signal(sig),
        }
        true
    }

    /// SIGKILL and reap.
    pub fn kill(&mut self) {
        match &mut self.kind {
            Kind::Local { child, .. } => {
                let _ = child.kill();
                let _ = child.wait();
            }
            Kind::Remote(r) => r.signal(libc::SIGKILL),
        }
    }

    /// How an exited child ended (`"exit status: 1"`, `"signal: 9 (SIGKILL)"`,
    /// `"left by itself: the supervisor is dead"`).
    pub fn why(&self) -> String {
        if let Some(w) = &self.remote_why {
            return w.clone();
        }
        match self.left() {
            Some(l) => format!("left by itself: {}", l.reason()),
            None => self.exited.map(|s| s.to_string()).unwrap_or_default(),
        }
    }

    /// Why the child left by itself, when its exit code says.
    pub fn left(&self) -> Option<Leave> {
        self.exited
            .and_then(|s| s.code())
            .and_then(Leave::of_exit_code)
    }
}

/// The supervisor and the agents.
#[derive(Default)]
pub struct Children {
    pub supervisor: Option<Proc>,
    pub agents: Vec<Proc>,
}

impl Children {
    pub fn all(&mut self) -> impl Iterator<Item = &mut Proc> {
        self.supervisor.iter_mut().chain(self.agents.iter_mut())
    }

    pub fn agent(&mut self, a: AgentId) -> Option<&mut Proc> {
        self.agents.get_mut(a.index())
    }

    /// How many still run.
    pub fn alive(&mut self) -> usize {
        self.all().map(|p| p.poll_exit().is_none() as usize).sum()
    }
}

impl inject::Processes for Children {
    fn signal(&mut self, target: Target, sig: libc::c_int) -> Option<String> {
        let p = match target {
            Target::Agent(a) => self.agents.get_mut(a.index()),
            Target::Supervisor => self.supervisor.as_mut(),
        }?;
        p.signal(sig).then(|| p.name.clone())
    }
}
