//! The multi-process runtime (`--engine processes`), through the real binaries:
//! the same trajectories as the in-process reference, concurrent runs that do not
//! see each other, the realtime clock, a clean stop on SIGINT, and nothing left in
//! `/dev/shm` or the process table afterwards. Every test has its own shared-memory
//! prefix; no test asserts a timing.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use tests::{config, orchestrator, run_with_watchdog, stderr, summary, Scratch};

const LIMIT: Duration = Duration::from_secs(600);

/// A copy of a shipped config with its own `global.prefix` (at most 11 characters:
/// the run id and the iceoryx2 root must still fit a unix socket path).
fn with_prefix(dir: &Scratch, name: &str, prefix: &str) -> PathBuf {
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
fn shm_leftovers(prefix: &str) -> Vec<String> {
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
fn live_children(prefix: &str) -> Vec<String> {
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

fn assert_clean(prefix: &str) {
    let left = shm_leftovers(prefix);
    assert!(left.is_empty(), "/dev/shm leftovers of {prefix}: {left:?}");
    let alive = live_children(prefix);
    assert!(
        alive.is_empty(),
        "processes of {prefix} still alive: {alive:?}"
    );
}

fn run_args<'a>(cfg: &'a Path, out: &'a Path, engine: &'a str, rest: &[&'a str]) -> Vec<&'a str> {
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

fn digest(out: &Path) -> String {
    summary(out)["trajectory_digest"]
        .as_str()
        .unwrap_or_default()
        .to_string()
}

/// Runs scenario C with `n` agents on both engines (lockstep) and compares.
fn same_digest(n: &str, prefix: &str) {
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "performance.toml", prefix);
    let mut digests = Vec::new();
    for engine in ["inprocess", "processes"] {
        let out = dir.path(engine);
        let args = run_args(
            &cfg,
            &out,
            engine,
            &["--agents", n, "--seed", "5", "--clock", "lockstep"],
        );
        let o = run_with_watchdog(orchestrator(&args), LIMIT);
        assert!(
            matches!(o.status.code(), Some(0) | Some(3)),
            "{engine}: exit {:?}, stderr: {}",
            o.status.code(),
            stderr(&o)
        );
        let s = summary(&out);
        assert_eq!(s["engine"], engine);
        assert_eq!(s["agents"].as_u64(), n.parse::<u64>().ok());
        digests.push(digest(&out));
    }
    assert!(!digests[0].is_empty());
    assert_eq!(
        digests[0], digests[1],
        "processes and inprocess differ with {n} agents"
    );
    assert_clean(prefix);
}

#[test]
fn processes_match_inprocess_with_5_agents() {
    same_digest("5", "agvt5_");
}

#[test]
fn processes_match_inprocess_with_25_agents() {
    same_digest("25", "agvt25_");
}

/// Two fleets started at the same moment, same config and prefix base: each gets
/// its own run prefix, and each gives exactly its in-process reference.
#[test]
fn two_runs_at_once_do_not_interfere() {
    let prefix = "agvtc_";
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "performance.toml", prefix);
    let spawn = |seed: &str, tag: &str| {
        let out = dir.path(tag);
        let args = run_args(&cfg, &out, "processes", &["--agents", "8", "--seed", seed]);
        let child = orchestrator(&args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn: {e}"));
        (child, out)
    };
    let (a, out_a) = spawn("21", "a");
    let (b, out_b) = spawn("22", "b");
    for (c, tag) in [(a, "a"), (b, "b")] {
        let o = c
            .wait_with_output()
            .unwrap_or_else(|e| panic!("wait {tag}: {e}"));
        assert!(
            matches!(o.status.code(), Some(0) | Some(3)),
            "run {tag}: exit {:?}, stderr: {}",
            o.status.code(),
            stderr(&o)
        );
    }
    for (seed, out) in [("21", &out_a), ("22", &out_b)] {
        let reference = dir.path(&format!("ref{seed}"));
        let args = run_args(
            &cfg,
            &reference,
            "inprocess",
            &["--agents", "8", "--seed", seed],
        );
        let o = run_with_watchdog(orchestrator(&args), LIMIT);
        assert!(
            matches!(o.status.code(), Some(0) | Some(3)),
            "stderr: {}",
            stderr(&o)
        );
        assert_eq!(digest(out), digest(&reference), "seed {seed}");
    }
    assert_ne!(digest(&out_a), digest(&out_b));
    assert_clean(prefix);
}

/// The realtime clock runs scenario A to the end and reports its verdict.
#[test]
fn realtime_clock_runs_to_the_end() {
    let prefix = "agvtrt_";
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "navigation-4.toml", prefix);
    let out = dir.path("rt");
    let args = run_args(&cfg, &out, "processes", &["--clock", "realtime"]);
    let o = run_with_watchdog(orchestrator(&args), LIMIT);
    assert!(
        matches!(o.status.code(), Some(0) | Some(3)),
        "exit {:?}, stderr: {}",
        o.status.code(),
        stderr(&o)
    );
    let s = summary(&out);
    assert_eq!(s["clock"], "realtime");
    assert_eq!(s["engine"], "processes");
    assert_eq!(s["completed"], 4);
    for key in [
        "cycle_ms",
        "latency_us",
        "deadline_misses",
        "step_deadline_misses",
        "fits_t_c",
    ] {
        assert!(s.get(key).is_some(), "summary.json lacks {key}");
    }
    assert!(s["latency_us"]["count"].as_u64().unwrap_or(0) > 0);
    assert_clean(prefix);
}

/// SIGINT mid-run: the fleet stops, what was recorded is written, exit 130, and
/// nothing is left behind.
#[test]
fn sigint_stops_the_fleet_cleanly() {
    let prefix = "agvti_";
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "navigation-4.toml", prefix);
    let out = dir.path("int");
    // Realtime: the run lasts its simulated time (~8 s), long enough to interrupt.
    let args = run_args(&cfg, &out, "processes", &["--clock", "realtime"]);
    let mut child = orchestrator(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("spawn: {e}"));
    // Wait until the fleet is up (its children exist), then interrupt.
    let start = Instant::now();
    while live_children(prefix).len() < 5 && start.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(1500));
    let pid = child.id().to_string();
    let killed = Command::new("kill").args(["-INT", &pid]).status();
    assert!(killed.is_ok_and(|s| s.success()), "kill -INT failed");
    let o = run_with_watchdog_child(&mut child);
    assert_eq!(o.0, Some(130), "stderr: {}", o.1);
    let s = summary(&out);
    assert_eq!(s["ending"], "interrupted");
    assert_clean(prefix);
}

fn run_with_watchdog_child(child: &mut std::process::Child) -> (Option<i32>, String) {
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
            Ok(None) if start.elapsed() > LIMIT => {
                let _ = child.kill();
                panic!("watchdog: interrupted run still alive after {LIMIT:?}");
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => panic!("wait: {e}"),
        }
    }
}
