//! The runtime against what is done to it from outside (issue 10): its shared
//! memory deleted mid-run, its supervisor killed while the orchestrator is
//! frozen, one of its children SIGSTOPped by someone else, bad `--out` and
//! non-regular config files. Each test has its own prefix and checks that
//! nothing is left. No test asserts a timing (docs/reliability.md has them).

use std::time::{Duration, Instant};

use tests::*;

fn code(o: &std::process::Output) -> Option<i32> {
    o.status.code()
}

/// A realtime fleet of 6 agents on `performance.toml` with its own prefix, up
/// and running: the scratch directory (kept alive by the caller) and the
/// orchestrator.
fn realtime_fleet(prefix: &str, tag: &str) -> (Scratch, std::process::Child) {
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "performance.toml", prefix);
    let out = dir.path(tag);
    let args = run_args(
        &cfg,
        &out,
        "processes",
        &["--agents", "6", "--clock", "realtime"],
    );
    let child = spawn_orchestrator(&args);
    await_children(prefix, 7);
    (dir, child)
}

/// Waits until `done()` (watchdog 60 s).
fn until(what: &str, done: impl Fn() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < Duration::from_secs(60), "{what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The run's shared memory deleted mid-run: the run ends with a clear error,
/// exit 4, a partial summary, and nothing left (no process, no file).
/// Realtime: a lockstep run of 12 agents can end within the half second the
/// test waits (CI saw it: no child left to name the prefix).
#[test]
fn a_run_whose_shared_memory_vanishes_ends_with_exit_4() {
    let prefix = "agvrv_";
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "performance.toml", prefix);
    let out = dir.path("vanish");
    let args = run_args(
        &cfg,
        &out,
        "processes",
        &["--agents", "12", "--clock", "realtime"],
    );
    let mut child = spawn_orchestrator(&args);
    await_children(prefix, 13);
    std::thread::sleep(Duration::from_millis(500));
    // Only this run's files: the prefix its children were given.
    let run_prefix = live_children(prefix)
        .iter()
        .find_map(|c| {
            let mut it = c.split_whitespace();
            it.find(|w| *w == "--prefix")
                .and_then(|_| it.next().map(str::to_string))
        })
        .expect("a child names its run prefix");
    for f in shm_leftovers(&run_prefix) {
        let p = std::path::Path::new("/dev/shm").join(&f);
        let _ = if p.is_dir() {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
    }
    let (code, err) = wait_child(&mut child, LIMIT);
    assert_eq!(code, Some(4), "stderr: {err}");
    assert!(
        err.contains("the run's shared memory vanished"),
        "stderr: {err}"
    );
    let s = summary(&out);
    assert_eq!(s["ending"], "shared_memory_lost");
    assert!(!s["failed_agents"]
        .as_array()
        .cloned()
        .unwrap_or_default()
        .is_empty());
    assert_clean(prefix);
}

/// The orchestrator frozen (SIGSTOP) and the supervisor killed: nobody tells the
/// agents, and they stop by themselves (iceoryx2's node list, exit code 4 for
/// that reason). When the orchestrator continues, the run ends with exit 4, says
/// why the agents left, and leaves nothing.
#[test]
fn agents_stop_by_themselves_when_the_supervisor_dies_unannounced() {
    let prefix = "agvrs_";
    let (_dir, mut child) = realtime_fleet(prefix, "sup");
    std::thread::sleep(Duration::from_millis(1500));
    signal(child.id(), "STOP");
    let sup = pid_of(prefix, "supervisor --prefix").expect("the supervisor runs");
    signal(sup, "KILL");
    let agents = || {
        live_children(prefix)
            .iter()
            .filter(|c| c.contains("--agent "))
            .count()
    };
    until("the agents did not stop by themselves", || agents() == 0);
    signal(child.id(), "CONT");
    let (code, err) = wait_child(&mut child, LIMIT);
    assert_eq!(code, Some(4), "stderr: {err}");
    // Their exits say why: no agent "died".
    assert!(err.contains("stopped by themselves"), "stderr: {err}");
    assert!(!err.contains("exit status"), "stderr: {err}");
    assert_clean(prefix);
}

/// A child SIGSTOPped by someone else, then Ctrl-C: the orchestrator continues
/// it (SIGCONT) before asking it to stop, so every process leaves by itself (no
/// SIGKILL), exit 130, nothing left. Meanwhile the run's `/dev/shm` files, its
/// directory and the children's logs are owner-only.
#[test]
fn a_foreign_sigstop_does_not_hold_up_the_shutdown() {
    let prefix = "agvrf_";
    let (_dir, mut child) = realtime_fleet(prefix, "stop");
    std::thread::sleep(Duration::from_millis(1000));
    let agent = pid_of(prefix, "--agent 2").expect("agent 2 runs");
    // The run's files, its directory and its logs are the owner's only.
    for f in shm_leftovers(prefix) {
        use std::os::unix::fs::PermissionsExt;
        let p = std::path::Path::new("/dev/shm").join(&f);
        let mode = std::fs::metadata(&p)
            .map(|m| m.permissions().mode())
            .unwrap_or(0);
        assert_eq!(mode & 0o077, 0, "{} is {mode:o}", p.display());
        if p.is_dir() {
            let logs = std::fs::read_dir(p.join("logs")).map(|rd| rd.flatten().count());
            assert!(logs.is_ok_and(|n| n > 0), "{} has its logs", p.display());
            for e in std::fs::read_dir(p.join("logs"))
                .into_iter()
                .flatten()
                .flatten()
            {
                let m = e.metadata().map(|m| m.permissions().mode()).unwrap_or(0);
                assert_eq!(m & 0o077, 0, "{} is {m:o}", e.path().display());
            }
        }
    }
    signal(agent, "STOP");
    std::thread::sleep(Duration::from_millis(300));
    signal(child.id(), "INT");
    let (code, err) = wait_child(&mut child, LIMIT);
    assert_eq!(code, Some(130), "stderr: {err}");
    assert!(
        !err.contains("were killed"),
        "a stopped child had to be killed: {err}"
    );
    assert_clean(prefix);
}

/// `--out` that cannot hold the results and configs that are not regular files
/// are refused before anything starts: exit 2, no process, no file.
#[test]
fn bad_out_and_non_regular_configs_are_refused_before_anything_runs() {
    let prefix = "agvro_";
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "navigation-4.toml", prefix);
    let file = dir.path("a-file");
    std::fs::write(&file, "x").unwrap_or_else(|e| panic!("{e}"));
    let below = file.join("out");
    for out in [
        file.as_path(),
        below.as_path(),
        std::path::Path::new("/proc/agv"),
    ] {
        let o = run_with_watchdog(orchestrator(&run_args(&cfg, out, "processes", &[])), LIMIT);
        assert_eq!(code(&o), Some(2), "--out {}: {}", out.display(), stderr(&o));
        assert!(stderr(&o).contains("--out"), "{}", stderr(&o));
    }
    let fifo = dir.path("fifo.toml");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    assert!(made.is_ok_and(|s| s.success()), "mkfifo");
    for args in [
        vec!["check", fifo.to_str().unwrap_or_default()],
        vec!["run", fifo.to_str().unwrap_or_default()],
        vec!["check", dir.0.to_str().unwrap_or_default()],
    ] {
        let o = run_with_watchdog(orchestrator(&args), LIMIT);
        assert_eq!(code(&o), Some(2), "{args:?}: {}", stderr(&o));
    }
    assert_clean(prefix);
}
