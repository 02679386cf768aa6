//! Faults and bad input through the real binaries (issue 5, docs/reliability.md):
//! a killed agent, a stalled agent, a killed supervisor, a killed orchestrator and
//! the leftovers it leaves, bad configs and `--inject` values, and bad messages on
//! the run's own services. Each test has its own prefix and checks that its runs
//! leave no `/dev/shm` file and no process. Watchdogs guard against hangs; no
//! test asserts a timing (the measured times are printed, see the docs).

use std::process::Stdio;
use std::time::{Duration, Instant};

use tests::{
    assert_clean, await_children, digest, live_children, run_args, shm_leftovers, signal,
    wait_child, with_prefix, LIMIT,
};
use tests::{orchestrator, run_with_watchdog, stderr, summary, trajectories, Scratch};

fn code(o: &std::process::Output) -> Option<i32> {
    o.status.code()
}

/// Rows of `timings.csv`: (cycle, agent 1-based, missed_step1, missed_step2).
fn timings(dir: &std::path::Path) -> Vec<(u64, u32, bool, bool)> {
    let p = dir.join("timings.csv");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("read {}: {e}", p.display()));
    text.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let num = |i: usize| f.get(i).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
            (num(0), num(2) as u32, num(13) == 1, num(14) == 1)
        })
        .collect()
}

/// Item 1: agent 2 of the corridor is SIGKILLed at update 2, on agent 1's
/// straight path. The run records the failure at that update, exits 4, agent 1
/// drives around the stopped agent to the end, and the collision check counts
/// the stopped agent as a body at rest.
#[test]
fn a_killed_agent_is_failed_stopped_and_avoided() {
    let prefix = "agvfk_";
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "faults.toml", prefix);
    let out = dir.path("kill");
    let args = run_args(
        &cfg,
        &out,
        "processes",
        &["--inject", "kill:agent=2,cycle=2"],
    );
    let o = run_with_watchdog(orchestrator(&args), LIMIT);
    assert_eq!(code(&o), Some(4), "stderr: {}", stderr(&o));
    let s = summary(&out);
    assert_eq!(
        s["failed_agents"],
        serde_json::json!([{"agent": 2, "cycle": 2}])
    );
    assert_eq!(s["injected"], serde_json::json!(["kill:agent=2,cycle=2"]));
    assert_eq!(s["ending"], "done");
    assert_eq!(s["completed"], 1, "the survivor runs to the end");
    assert_eq!(s["collisions"], 0);
    // No directive, no plan after its death.
    assert!(timings(&out).iter().all(|r| r.1 != 2 || r.0 < 2));
    // Where it stopped: its last recorded position (within 0.1 s of driving).
    let tr = trajectories(&out);
    let body = tr
        .iter()
        .rev()
        .find(|r| r.1 == 2)
        .map(|r| (r.2, r.3))
        .unwrap_or_else(|| panic!("agent 2 never moved"));
    let d_safe = s["d_safe_m"].as_f64().unwrap_or(1.0);
    let v_dt = 1.5 * 0.1;
    let closest = tr
        .iter()
        .filter(|r| r.1 == 1 && r.0 >= 1.0)
        .map(|r| ((r.2 - body.0).powi(2) + (r.3 - body.1).powi(2)).sqrt())
        .fold(f64::INFINITY, f64::min);
    assert!(
        closest >= d_safe - v_dt - 0.05,
        "agent 1 came {closest:.3} m from the stopped agent 2 at {body:?}"
    );
    // The straight line would have gone through it: agent 1 had to pass it, and
    // the collision check saw it (the run's minimum separation is that pass).
    let min_sep = s["min_separation_m"].as_f64().unwrap_or(f64::INFINITY);
    assert!(
        min_sep <= closest + v_dt + 0.05,
        "min separation {min_sep} does not include the stopped agent (closest pass {closest})"
    );
    assert_clean(prefix);
}

/// Item 2: agent 2 is frozen (SIGSTOP) for 800 ms from the tick of update 4 on
/// the realtime clock: it misses, follows its previous final trajectory, and
/// rejoins at the right update and position. The run does not fit `T_c`:
/// without `--report-only` it exits 5, unless something worse (README, "Exit
/// codes") holds, which the summary then says.
#[test]
fn a_stalled_agent_stops_and_rejoins() {
    let prefix = "agvfs_";
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "navigation-4.toml", prefix);
    let out = dir.path("stall");
    let mut args = run_args(
        &cfg,
        &out,
        "processes",
        &[
            "--clock",
            "realtime",
            "--inject",
            "stall:agent=2,cycle=4,ms=800",
        ],
    );
    args.retain(|a| *a != "--report-only");
    let o = run_with_watchdog(orchestrator(&args), LIMIT);
    let s = summary(&out);
    assert_eq!(s["failed_agents"], serde_json::json!([]));
    assert_eq!(s["fits_t_c"], false, "{s}");
    let worse = s["collisions"] != 0
        || s["obstacle_violations"] != 0
        || s["floor_violations"] != 0
        || s["completed"] != s["agents"];
    let want = if worse { 3 } else { 5 };
    assert_eq!(code(&o), Some(want), "summary {s}\nstderr: {}", stderr(&o));
    assert!(s["step_deadline_misses"].as_u64().unwrap_or(0) >= 1);
    let rows: Vec<_> = timings(&out).into_iter().filter(|r| r.1 == 2).collect();
    // One row per update, in order: the numbering survived the stall.
    for w in rows.windows(2) {
        assert_eq!(w[1].0, w[0].0 + 1, "agent 2's updates: {rows:?}");
    }
    assert!(
        rows.iter().any(|r| (4..=5).contains(&r.0) && (r.2 || r.3)),
        "no miss recorded around the stall: {rows:?}"
    );
    assert!(
        rows.iter().any(|r| r.0 >= 6 && !r.2 && !r.3),
        "agent 2 never planned again after the stall: {rows:?}"
    );
    assert!(
        s["per_agent"][1]["arrival_s"].as_f64().is_some(),
        "agent 2 did not arrive"
    );
    // Its executed path has no jump: it continued from where it really was.
    let mut path: Vec<_> = trajectories(&out)
        .into_iter()
        .filter(|r| r.1 == 2)
        .collect();
    path.sort_by(|a, b| a.0.total_cmp(&b.0));
    for w in path.windows(2) {
        let step = ((w[1].2 - w[0].2).powi(2) + (w[1].3 - w[0].3).powi(2)).sqrt();
        let dt = (w[1].0 - w[0].0).max(0.0);
        assert!(
            step <= 1.5 * dt + 0.02,
            "agent 2 jumps {step:.3} m between t = {} and {}",
            w[0].0,
            w[1].0
        );
    }
    assert_clean(prefix);
}

/// Item 3: the supervisor is SIGKILLed at update 5: the run ends there with a
/// message naming it, a partial summary (every agent failed at update 5) and
/// exit 4, and no process is left.
#[test]
fn a_dead_supervisor_ends_the_run_with_a_partial_summary() {
    let prefix = "agvfv_";
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "performance.toml", prefix);
    let out = dir.path("sup");
    let args = run_args(
        &cfg,
        &out,
        "processes",
        &[
            "--agents",
            "4",
            "--seed",
            "2",
            "--inject",
            "kill:supervisor,cycle=5",
        ],
    );
    let o = run_with_watchdog(orchestrator(&args), LIMIT);
    assert_eq!(code(&o), Some(4), "stderr: {}", stderr(&o));
    assert!(
        stderr(&o).contains("the supervisor died during update 5"),
        "stderr: {}",
        stderr(&o)
    );
    let s = summary(&out);
    let failed = s["failed_agents"].as_array().cloned().unwrap_or_default();
    assert_eq!(failed.len(), 4, "{failed:?}");
    assert!(failed.iter().all(|f| f["cycle"] == 5));
    assert_eq!(s["cycles"], 6, "updates 0..=5 recorded");
    assert_eq!(s["ending"], "supervisor_lost");
    assert!(out.join("trajectories.csv").is_file());
    assert_clean(prefix);
}

/// Items 4 and 8: the orchestrator of run B is SIGKILLed mid-run while run A (same
/// prefix base) is alive. B's children leave on their own; B's log holds every
/// update it recorded, in whole records; B's shared memory stays behind; run C (same base) removes B's leftovers and runs normally, and
/// A, whose files C must not touch, still runs to its end.
#[test]
fn a_killed_orchestrator_leaves_nothing_running_and_the_next_run_cleans_up() {
    let prefix = "agvfo_";
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "navigation-4.toml", prefix);
    let spawn = |tag: &str| {
        let out = dir.path(tag);
        let args = run_args(&cfg, &out, "processes", &["--clock", "realtime"]);
        let child = orchestrator(&args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {tag}: {e}"));
        (child, out)
    };
    let (mut a, out_a) = spawn("a");
    await_children(prefix, 5);
    let (mut b, out_b) = spawn("b");
    await_children(prefix, 10);
    // Mid-run: once B's log holds three updates.
    let updates =
        || orchestrator::runlog::read(&out_b.join("run.bin")).map_or(0, |l| l.updates.len());
    let t = Instant::now();
    while updates() < 3 {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "run B logged nothing"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let b_pid = b.id();
    let b_tag = format!("--parent-pid {b_pid}");
    signal(b_pid, "KILL");
    let _ = b.wait();
    // Nothing lost: each update reached run.bin as it was recorded, so the
    // log ends in a whole record (a buffer cut it mid-record and lost the
    // last few updates).
    let log = orchestrator::runlog::read(&out_b.join("run.bin"))
        .unwrap_or_else(|e| panic!("run B's log: {e:#}"));
    assert_eq!(log.stopped, None, "run B's log ends in a cut record");
    assert!(log.updates.len() >= 3, "{} updates", log.updates.len());
    let t = Instant::now();
    while live_children(prefix).iter().any(|c| c.contains(&b_tag)) {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the children of the killed orchestrator are still alive"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    eprintln!(
        "SIGKILL to the orchestrator: its children were gone {:?} later",
        t.elapsed()
    );
    assert!(
        !shm_leftovers(prefix).is_empty(),
        "a SIGKILLed orchestrator should leave its shared memory (nothing to clean up?)"
    );
    // Run C: lockstep, short.
    let out_c = dir.path("c");
    let o = run_with_watchdog(
        orchestrator(&run_args(&cfg, &out_c, "processes", &[])),
        LIMIT,
    );
    assert!(
        matches!(code(&o), Some(0) | Some(3)),
        "run after the leftovers: exit {:?}, stderr: {}",
        code(&o),
        stderr(&o)
    );
    assert!(
        stderr(&o).contains("removed the shared memory of 1 dead runs"),
        "stderr: {}",
        stderr(&o)
    );
    let (code_a, err_a) = wait_child(&mut a, LIMIT);
    assert!(
        matches!(code_a, Some(0) | Some(3)),
        "the live run A was disturbed: exit {code_a:?}, stderr: {err_a}"
    );
    assert_eq!(summary(&out_a)["failed_agents"], serde_json::json!([]));
    assert_clean(prefix);
}

/// Item 6 (the table of config errors is tests/tests/config_errors.rs): with the
/// process engine, a bad config or a bad `--inject` exits 2 and starts nothing.
#[test]
fn bad_input_spawns_nothing() {
    let prefix = "agvfb_";
    let dir = Scratch::new(prefix);
    let good = with_prefix(&dir, "navigation-4.toml", prefix);
    let text = std::fs::read_to_string(&good).unwrap_or_default();
    let bad = dir.path("bad.toml");
    std::fs::write(&bad, text.replace("t_c_s = 0.5", "t_c_s = -0.5"))
        .unwrap_or_else(|e| panic!("write: {e}"));
    let out = dir.path("out");
    let o = run_with_watchdog(orchestrator(&run_args(&bad, &out, "processes", &[])), LIMIT);
    assert_eq!(code(&o), Some(2), "stderr: {}", stderr(&o));
    assert!(
        stderr(&o).contains("planning.t_c_s"),
        "stderr: {}",
        stderr(&o)
    );
    for (value, needle) in [
        ("kill:agent=9,cycle=3", "1..=4"),
        ("kill:agent=0,cycle=3", "got 0"),
        ("stall:agent=1,cycle=3", "ms=M is missing"),
        ("stall:agent=1,cycle=3,ms=x", "\"x\""),
        ("garbage:cycle=1", ">= 2"),
        ("explode:cycle=3", "unknown fault"),
    ] {
        let o = run_with_watchdog(
            orchestrator(&run_args(&good, &out, "processes", &["--inject", value])),
            LIMIT,
        );
        assert_eq!(code(&o), Some(2), "{value}: stderr: {}", stderr(&o));
        let err = stderr(&o);
        assert!(
            err.contains(value) && err.contains(needle),
            "{value}: {err}"
        );
    }
    assert!(!out.exists(), "nothing ran, nothing was written");
    assert_clean(prefix);
}

/// Item 7: bad messages on `cmd`, `directives` and agent 1's `plan` service
/// (unknown kinds, ids out of range, counts over capacity, NaN, infinite
/// durations, replays of older updates) from update 3 on: every receiver drops
/// and counts them, nothing breaks, and the run is exactly the clean run.
#[test]
fn bad_messages_are_dropped_counted_and_change_nothing() {
    let prefix = "agvfg_";
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "performance.toml", prefix);
    let fleet = ["--agents", "5", "--seed", "5"];
    let clean = dir.path("clean");
    let o = run_with_watchdog(
        orchestrator(&run_args(&cfg, &clean, "processes", &fleet)),
        LIMIT,
    );
    let clean_code = code(&o);
    assert!(matches!(clean_code, Some(0) | Some(3)), "{}", stderr(&o));
    let dirty = dir.path("garbage");
    let mut args = run_args(&cfg, &dirty, "processes", &fleet);
    args.extend_from_slice(&["--inject", "garbage:cycle=3"]);
    let o = run_with_watchdog(orchestrator(&args), LIMIT);
    assert_eq!(code(&o), clean_code, "stderr: {}", stderr(&o));
    let s = summary(&dirty);
    assert_eq!(summary(&clean)["invalid_messages"], 0);
    // The orchestrator alone drops 5 batches and 5 plan messages.
    let invalid = s["invalid_messages"].as_u64().unwrap_or(0);
    assert!(invalid >= 10, "only {invalid} bad messages counted");
    assert_eq!(
        digest(&dirty),
        digest(&clean),
        "the bad messages changed the run"
    );
    assert_eq!(s["failed_agents"], serde_json::json!([]));
    assert_clean(prefix);
}

/// configs/faults.toml with `prefix` and more agents bound for R1, each
/// `(x, t_init_s)`: starting at `[x, 5]`, released then.
fn faults_with(dir: &Scratch, prefix: &str, more: &[(f64, f64)]) -> std::path::PathBuf {
    let mut text = std::fs::read_to_string(tests::config("faults.toml")).unwrap_or_default();
    for (x, t) in more {
        text.push_str(&format!(
            "\n[[agents]]\nstart = [{x:?}, 5.0]\nt_init_s = {t:?}\ndue_s = 60.0\ncandidates = [\"R1\"]\n"
        ));
    }
    text.push_str(&format!("\n[global]\nprefix = \"{prefix}\"\n"));
    let cfg = dir.path("more.toml");
    std::fs::write(&cfg, text).unwrap_or_else(|e| panic!("write {}: {e}", cfg.display()));
    cfg
}

/// A start that a dead agent stands on would never clear: agent 3 is to
/// start where agent 2 stood, 3 s later, and agent 2 dies at update 1 within
/// `d_safe + xi` of that start. Agent 3 is released beside the body instead
/// (docs/liveness.md), keeps `d_safe + xi` from it, and arrives.
#[test]
fn an_agent_whose_start_a_dead_agent_blocks_is_released_beside_it() {
    let prefix = "agvfd_";
    let dir = Scratch::new(prefix);
    let cfg = faults_with(&dir, prefix, &[(5.0, 3.0)]);
    let out = dir.path("run");
    let args = run_args(
        &cfg,
        &out,
        "processes",
        &["--inject", "kill:agent=2,cycle=1"],
    );
    let o = run_with_watchdog(orchestrator(&args), LIMIT);
    assert_eq!(code(&o), Some(4), "stderr: {}", stderr(&o));
    let s = summary(&out);
    assert_eq!(s["completed"], 2, "{s}");
    assert!(s["liveness"]["incomplete"].is_null(), "{s}");
    let t = trajectories(&out);
    let first = |a: u32| t.iter().find(|r| r.1 == a).map(|r| (r.2, r.3));
    let last = |a: u32| t.iter().rev().find(|r| r.1 == a).map(|r| (r.2, r.3));
    let (Some(start), Some(body)) = (first(3), last(2)) else {
        panic!("no trajectory of agents 2 and 3");
    };
    let gap = ((start.0 - body.0).powi(2) + (start.1 - body.1).powi(2)).sqrt();
    assert!(gap >= 1.25, "released {gap:.3} m from the body");
    assert!(
        (start.0 - 5.0).abs() + (start.1 - 5.0).abs() > 1e-6,
        "not moved"
    );
    assert_clean(prefix);
}

/// An agent killed before its release (or after it arrived) was never on
/// the floor there: it rests nowhere. The next agent released at the same
/// start (a stress case: the start of a dead agent that never left was an
/// obstacle and a body to everyone, the agent released there next never
/// moved) completes.
#[test]
fn an_agent_killed_before_its_release_leaves_no_body_at_its_start() {
    let prefix = "agvfr_";
    let dir = Scratch::new(prefix);
    let cfg = faults_with(&dir, prefix, &[(8.0, 3.0), (8.0, 6.0)]);
    let out = dir.path("run");
    let args = run_args(
        &cfg,
        &out,
        "processes",
        &["--inject", "kill:agent=3,cycle=2"],
    );
    let o = run_with_watchdog(orchestrator(&args), LIMIT);
    assert_eq!(code(&o), Some(4), "stderr: {}", stderr(&o));
    let s = summary(&out);
    assert_eq!(s["completed"], 3, "{s}");
    assert!(s["liveness"]["incomplete"].is_null(), "{s}");
    assert_clean(prefix);
}
