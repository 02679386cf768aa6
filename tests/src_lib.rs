//! Harness for the multi-process integration tests: finds the real binaries,
//! makes a scratch directory per test, runs a command with a watchdog, reads what
//! a run wrote, and checks what a run left in `/dev/shm` and the process table.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// A shipped config.
pub fn config(name: &str) -> PathBuf {
    root().join("configs").join(name)
}

/// A binary of this workspace, built in the same profile as the test
/// (`target/<profile>/<name>`); the README's test command builds them first.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap_or_default();
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .unwrap_or_default();
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} not found: build the binaries first (cargo build --release --workspace)",
        path.display()
    );
    path
}

/// A fresh scratch directory, removed on drop.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(tag: &str) -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let dir =
            std::env::temp_dir().join(format!("agvtest-{tag}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("mkdir {}: {e}", dir.display()));
        Self(dir)
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs `cmd` to completion, stopping it after `limit` (a watchdog against
/// hangs, not a timing assertion): SIGINT first, so an orchestrator stops its
/// fleet, cleans up and says how far it got; SIGKILL 10 s later.
pub fn run_with_watchdog(mut cmd: Command, limit: Duration) -> Output {
    cmd.stdout(Stdio::piped()).stderr(Stdio::piped());
    let mut child = cmd.spawn().unwrap_or_else(|e| panic!("spawn {cmd:?}: {e}"));
    let start = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(_)) => break,
            Ok(None) if start.elapsed() > limit => {
                let _ = Command::new("kill")
                    .args(["-INT", &child.id().to_string()])
                    .status();
                let asked = Instant::now();
                while matches!(child.try_wait(), Ok(None)) && asked.elapsed() < GRACE {
                    std::thread::sleep(Duration::from_millis(50));
                }
                let _ = child.kill();
                let out = child.wait_with_output().ok();
                let text = |f: fn(&Output) -> &Vec<u8>| {
                    out.as_ref()
                        .map(|o| String::from_utf8_lossy(f(o)).to_string())
                        .unwrap_or_default()
                };
                panic!(
                    "watchdog: {cmd:?} still running after {limit:?}; stdout after SIGINT: {}\nstderr: {}",
                    text(|o| &o.stdout),
                    text(|o| &o.stderr)
                );
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => panic!("wait {cmd:?}: {e}"),
        }
    }
    child
        .wait_with_output()
        .unwrap_or_else(|e| panic!("output of {cmd:?}: {e}"))
}

/// How long the watchdog waits after its SIGINT before SIGKILL.
const GRACE: Duration = Duration::from_secs(10);

/// `orchestrator` with arguments.
pub fn orchestrator(args: &[&str]) -> Command {
    let mut c = Command::new(bin("orchestrator"));
    c.args(args).current_dir(root());
    c
}

/// Reads a run's `summary.json`.
pub fn summary(dir: &Path) -> serde_json::Value {
    let p = dir.join("summary.json");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("read {}: {e}", p.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parse {}: {e}", p.display()))
}

/// Reads `trajectories.csv` as (t, agent 1-based, x, y).
pub fn trajectories(dir: &Path) -> Vec<(f64, u32, f64, f64)> {
    let p = dir.join("trajectories.csv");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("read {}: {e}", p.display()));
    text.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let num = |i: usize| f[i].parse::<f64>().unwrap_or(f64::NAN);
            (num(0), num(1) as u32, num(2), num(3))
        })
        .collect()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).to_string()
}

// ------------------------------------------------ multi-process runs

pub const LIMIT: Duration = Duration::from_secs(600);

/// A copy of a shipped config with its own `global.prefix` (at most 10 characters:
/// the run id and the iceoryx2 root must still fit a unix socket path).
pub fn with_prefix(dir: &Scratch, name: &str, prefix: &str) -> PathBuf {
    let text = std::fs::read_to_string(config(name)).unwrap_or_default();
    assert!(
        !text.contains("[global]"),
        "{name} already has a [global] section"
    );
    let p = dir.path(&format!("{prefix}{name}"));
    std::fs::write(&p, format!("{text}\n[global]\nprefix = \"{prefix}\"\n"))
        .unwrap_or_else(|e| panic!("write {}: {e}", p.display()));
    p
}

/// Everything in `/dev/shm` that belongs to runs with this prefix.
pub fn shm_leftovers(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.flatten()
                .map(|e| e.file_name().to_string_lossy().to_string())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

/// Processes whose command line names this prefix (children of our runs).
pub fn live_children(prefix: &str) -> Vec<String> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir("/proc") {
        for e in rd.flatten() {
            let cmd = std::fs::read(e.path().join("cmdline")).unwrap_or_default();
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            if cmd.contains("--prefix") && cmd.contains(prefix) {
                out.push(cmd);
            }
        }
    }
    out
}

pub fn assert_clean(prefix: &str) {
    let left = shm_leftovers(prefix);
    assert!(left.is_empty(), "/dev/shm leftovers of {prefix}: {left:?}");
    let alive = live_children(prefix);
    assert!(
        alive.is_empty(),
        "processes of {prefix} still alive: {alive:?}"
    );
}

pub fn run_args<'a>(
    cfg: &'a Path,
    out: &'a Path,
    engine: &'a str,
    rest: &[&'a str],
) -> Vec<&'a str> {
    let mut v = vec![
        "run",
        cfg.to_str().unwrap_or_default(),
        "--engine",
        engine,
        "--report-only",
        "--quiet",
        "--out",
        out.to_str().unwrap_or_default(),
    ];
    v.extend_from_slice(rest);
    v
}

pub fn digest(out: &Path) -> String {
    summary(out)["trajectory_digest"]
        .as_str()
        .unwrap_or_default()
        .to_string()
}

/// Waits (watchdog `limit`) until `child` exits; returns its exit code and stderr.
pub fn wait_child(child: &mut std::process::Child, limit: Duration) -> (Option<i32>, String) {
    let start = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(st)) => {
                let mut err = String::new();
                if let Some(mut e) = child.stderr.take() {
                    use std::io::Read;
                    let _ = e.read_to_string(&mut err);
                }
                return (st.code(), err);
            }
            Ok(None) if start.elapsed() > limit => {
                let _ = child.kill();
                panic!("watchdog: run still alive after {limit:?}");
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(10)),
            Err(e) => panic!("wait: {e}"),
        }
    }
}

/// Waits until the fleet of `prefix` has `n` live processes (watchdog 60 s).
pub fn await_children(prefix: &str, n: usize) {
    let start = Instant::now();
    while live_children(prefix).len() < n {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the fleet of {prefix} did not come up"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The pid of a live process of `prefix` whose command line contains `needle`.
pub fn pid_of(prefix: &str, needle: &str) -> Option<u32> {
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let cmd = std::fs::read(e.path().join("cmdline")).ok()?;
        let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
        let ours = cmd.contains("--prefix") && cmd.contains(prefix) && cmd.contains(needle);
        ours.then(|| e.file_name().to_string_lossy().parse::<u32>().ok())?
    })
}

/// Starts an orchestrator with these arguments, stderr piped (for `wait_child`).
pub fn spawn_orchestrator(args: &[&str]) -> std::process::Child {
    orchestrator(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("spawn orchestrator: {e}"))
}

/// Sends `sig` (a `kill` signal name) to `pid`.
pub fn signal(pid: u32, sig: &str) {
    let st = std::process::Command::new("kill")
        .args([&format!("-{sig}"), &pid.to_string()])
        .status();
    assert!(st.is_ok_and(|s| s.success()), "kill -{sig} {pid} failed");
}

#[cfg(test)]
mod watchdog_tests {
    use super::*;

    #[test]
    #[should_panic(expected = "watchdog")]
    fn the_watchdog_stops_what_overruns() {
        let mut c = Command::new("sleep");
        c.arg("30");
        run_with_watchdog(c, Duration::from_millis(300));
    }
}
