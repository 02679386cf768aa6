//! Helpers shared by the multi-process test files: a config copy with its own
//! prefix, what a run left in `/dev/shm` and the process table, run arguments.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use tests::{config, summary, Scratch};

pub const LIMIT: Duration = Duration::from_secs(600);

/// A copy of a shipped config with its own `global.prefix` (at most 11 characters:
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

/// Sends `sig` (a `kill` signal name) to `pid`.
pub fn signal(pid: u32, sig: &str) {
    let st = std::process::Command::new("kill")
        .args([&format!("-{sig}"), &pid.to_string()])
        .status();
    assert!(st.is_ok_and(|s| s.success()), "kill -{sig} {pid} failed");
}
