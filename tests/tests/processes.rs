//! The multi-process runtime (`--engine processes`), through the real binaries:
//! the same trajectories as the in-process reference, concurrent runs that do not
//! see each other, the realtime clock, a clean stop on SIGINT and SIGTERM, and nothing left in
//! `/dev/shm` or the process table afterwards. Every test has its own shared-memory
//! prefix; no test asserts a timing.

use std::process::Stdio;
use std::time::{Duration, Instant};

use tests::{
    assert_clean, await_children, digest, run_args, signal, wait_child, with_prefix, LIMIT,
};
use tests::{orchestrator, run_with_watchdog, stderr, summary, Scratch};

/// Runs scenario C with `n` agents on both engines (lockstep) and compares.
fn same_digest(n: &str, prefix: &str) {
    same_digest_with(n, prefix, &[]);
}

fn same_digest_with(n: &str, prefix: &str, extra: &[&str]) {
    same_digest_on("performance.toml", n, prefix, extra);
}

fn same_digest_on(config: &str, n: &str, prefix: &str, extra: &[&str]) {
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, config, prefix);
    let mut digests = Vec::new();
    for engine in ["inprocess", "processes"] {
        let out = dir.path(engine);
        let mut flags = vec!["--agents", n, "--seed", "5", "--clock", "lockstep"];
        flags.extend_from_slice(extra);
        let args = run_args(&cfg, &out, engine, &flags);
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

/// The largest fleet, 256 agent processes on the large floor: each subscribes
/// only to the agents near it (and late ones through a poke), yet plans
/// exactly what the in-process reference plans.
#[test]
fn processes_match_inprocess_with_256_agents_on_the_warehouse() {
    same_digest_on("warehouse.toml", "256", "agvt256_", &["--solver", "panoc"]);
}

/// The gradient solver's settings travel in the setup message: same digest too.
#[test]
fn processes_match_inprocess_with_the_gradient_solver() {
    same_digest_with("8", "agvtpn_", &["--solver", "panoc"]);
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
    assert!(s["latency_us"]["n"].as_u64().unwrap_or(0) > 0);
    assert_exact_statistics(&out, &s);
    assert_clean(prefix);
}

/// The summary's percentiles are the nearest-rank order statistics of the
/// CSVs, to the microsecond: steps over the rows that searched
/// (timings.csv), cycles and the supervisor over every update (cycles.csv).
fn assert_exact_statistics(out: &std::path::Path, s: &serde_json::Value) {
    let column = |file: &str, name: &str, only: Option<&str>| -> Vec<u64> {
        let text = std::fs::read_to_string(out.join(file)).unwrap_or_default();
        let mut lines = text.lines();
        let head: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
        let at = |n: &str| {
            head.iter()
                .position(|h| *h == n)
                .unwrap_or_else(|| panic!("{file}: no {n}"))
        };
        let (i, keep) = (at(name), only.map(at));
        lines
            .map(|l| l.split(',').collect::<Vec<_>>())
            .filter(|f| keep.is_none_or(|k| f[k] == "1"))
            .map(|f| (f[i].parse::<f64>().unwrap_or(f64::NAN) * 1e3).round() as u64)
            .collect()
    };
    let rank = |mut v: Vec<u64>, p: usize| -> u64 {
        v.sort_unstable();
        v[(p * v.len()).div_ceil(100).max(1) - 1]
    };
    for (key, file, col, only) in [
        (
            "step1_ms",
            "timings.csv",
            "step1_ms",
            Some("searched_step1"),
        ),
        (
            "step2_ms",
            "timings.csv",
            "step2_ms",
            Some("searched_step2"),
        ),
        ("cycle_ms", "cycles.csv", "cycle_ms", None),
        ("supervisor_ms", "cycles.csv", "supervisor_ms", None),
    ] {
        let v = column(file, col, only);
        let p = &s[key];
        assert_eq!(p["n"].as_u64(), Some(v.len() as u64), "{key}: n");
        if v.is_empty() {
            continue;
        }
        for (q, field) in [(50, "p50"), (99, "p99"), (100, "max")] {
            let want = rank(v.clone(), q);
            let got = (p[field].as_f64().unwrap_or(f64::NAN) * 1e3).round() as u64;
            assert_eq!(got, want, "{key}.{field}: summary {got} us, CSV {want} us");
        }
    }
    let rows = column("timings.csv", "step1_ms", None).len() as u64;
    let idle = s["step1_without_search"].as_u64().unwrap_or(u64::MAX);
    assert_eq!(s["step1_ms"]["n"].as_u64().unwrap_or(0) + idle, rows);
}

/// A signal mid-run: the fleet stops, what was recorded is written, exit 130,
/// and nothing is left behind. Prints the measured stop time (signal to exit of
/// the orchestrator, which has then waited for every child): a watchdog guards
/// against a hang, the time itself is not asserted (docs/reliability.md).
fn signal_stops_the_fleet_cleanly(sig: &str, prefix: &str) {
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
    await_children(prefix, 5);
    std::thread::sleep(Duration::from_millis(1500));
    let t = Instant::now();
    signal(child.id(), sig);
    let o = wait_child(&mut child, LIMIT);
    eprintln!(
        "SIG{sig}: the fleet stopped {:?} after the signal",
        t.elapsed()
    );
    assert_eq!(o.0, Some(130), "stderr: {}", o.1);
    let s = summary(&out);
    assert_eq!(s["ending"], "interrupted");
    assert!(s["cycles"].as_u64().unwrap_or(0) > 0, "partial results");
    assert!(out.join("trajectories.csv").is_file());
    assert_clean(prefix);
}

#[test]
fn sigint_stops_the_fleet_cleanly() {
    signal_stops_the_fleet_cleanly("INT", "agvti_");
}

#[test]
fn sigterm_stops_the_fleet_cleanly() {
    signal_stops_the_fleet_cleanly("TERM", "agvtt_");
}

/// `trace.json` of a 25-agent realtime run: a valid Chrome trace (the JSON
/// object form: the fields each phase needs, spans nested or apart on every
/// track), one track per process, its step spans those of timings.csv to the
/// microsecond, and one clock for all processes (a step begins after its
/// update's tick and ends before the update's last final arrived).
#[test]
fn the_trace_is_a_chrome_trace_that_matches_the_timings() {
    let prefix = "agvttr_";
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "performance.toml", prefix);
    let out = dir.path("trace");
    let flags = ["--agents", "25", "--seed", "2", "--clock", "realtime"];
    let o = run_with_watchdog(
        orchestrator(&run_args(&cfg, &out, "processes", &flags)),
        LIMIT,
    );
    assert!(
        matches!(o.status.code(), Some(0) | Some(3)),
        "exit {:?}, stderr: {}",
        o.status.code(),
        stderr(&o)
    );
    let text = std::fs::read_to_string(out.join("trace.json")).unwrap_or_default();
    let trace: serde_json::Value = serde_json::from_str(&text).expect("trace.json is JSON");
    let events = trace["traceEvents"].as_array().expect("traceEvents");
    let mut names = std::collections::BTreeMap::new();
    let mut spans: std::collections::BTreeMap<u64, Vec<(f64, f64, String, u64)>> =
        Default::default();
    let mut ticks = std::collections::BTreeMap::new();
    for e in events {
        let name = e["name"].as_str().expect("name");
        let ph = e["ph"].as_str().expect("ph");
        let ts = e["ts"].as_f64().expect("ts");
        let pid = e["pid"].as_u64().expect("pid");
        assert_eq!(e["tid"].as_u64(), Some(pid), "{e}");
        assert!(ts >= 0.0, "{e}");
        let cycle = e["args"]["cycle"].as_u64().unwrap_or(u64::MAX);
        match ph {
            "M" => {
                assert!(
                    ["process_name", "process_sort_index", "thread_name"].contains(&name),
                    "{e}"
                );
                if name == "process_name" {
                    names.insert(pid, e["args"]["name"].as_str().expect("a name").to_string());
                }
            }
            "X" => {
                let dur = e["dur"].as_f64().expect("a span's dur");
                assert!(dur >= 0.0, "{e}");
                spans
                    .entry(pid)
                    .or_default()
                    .push((ts, dur, name.to_string(), cycle));
            }
            "i" => {
                assert!(
                    ["g", "p", "t"].contains(&e["s"].as_str().unwrap_or("")),
                    "{e}"
                );
                if name == "tick" {
                    ticks.insert(cycle, ts);
                }
            }
            _ => panic!("unknown phase {ph}: {e}"),
        }
    }
    assert_eq!(names.get(&1).map(String::as_str), Some("orchestrator"));
    assert_eq!(names.get(&2).map(String::as_str), Some("supervisor"));
    for i in 1..=25u64 {
        assert_eq!(names.get(&(2 + i)), Some(&format!("A{i}")));
    }
    // Spans on one track are nested or apart (what the viewers require).
    for (pid, v) in &mut spans {
        v.sort_by(|a, b| a.0.total_cmp(&b.0).then(b.1.total_cmp(&a.1)));
        let mut open: Vec<f64> = Vec::new();
        for (ts, dur, name, _) in v.iter() {
            while open.last().is_some_and(|&end| end <= *ts + 1e-3) {
                open.pop();
            }
            if let Some(&end) = open.last() {
                assert!(
                    ts + dur <= end + 1e-3,
                    "track {pid}: {name} at {ts} overlaps"
                );
            }
            open.push(ts + dur);
        }
    }
    // Step spans against timings.csv, to the microsecond.
    let timings = std::fs::read_to_string(out.join("timings.csv")).unwrap_or_default();
    let mut rows = std::collections::BTreeMap::new();
    for l in timings.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        let us = |k: usize| (f[k].parse::<f64>().unwrap_or(f64::NAN) * 1e3).round() as i64;
        let key = (
            f[0].parse::<u64>().unwrap_or(0),
            f[2].parse::<u64>().unwrap_or(0),
        );
        rows.insert(key, (us(3), us(4)));
    }
    let cycle_end: std::collections::BTreeMap<u64, f64> = spans[&1]
        .iter()
        .filter(|s| s.2 == "cycle")
        .map(|s| (s.3, s.0 + s.1))
        .collect();
    let cycles = std::fs::read_to_string(out.join("cycles.csv")).unwrap_or_default();
    assert_eq!(
        cycle_end.len(),
        cycles.lines().count() - 1,
        "a cycle span per update"
    );
    assert_eq!(ticks.len(), cycle_end.len(), "a tick per update");
    let mut steps = [0usize; 2];
    for i in 1..=25u64 {
        for (ts, dur, name, cycle) in spans.get(&(2 + i)).into_iter().flatten() {
            let k = match name.as_str() {
                "step 1" => 0,
                "step 2" => 1,
                _ => continue,
            };
            let row = rows
                .get(&(*cycle, i))
                .unwrap_or_else(|| panic!("no row {cycle},{i}"));
            let want = if k == 0 { row.0 } else { row.1 };
            assert_eq!(dur.round() as i64, want, "A{i} update {cycle} {name}");
            assert!(
                *ts >= ticks[cycle],
                "A{i} update {cycle}: {name} before its tick"
            );
            assert!(
                ts + dur <= cycle_end[cycle] + 1.0,
                "A{i} update {cycle}: {name} after its end"
            );
            steps[k] += 1;
        }
    }
    let planned = |k: usize| {
        rows.values()
            .filter(|r| if k == 0 { r.0 } else { r.1 } > 0)
            .count()
    };
    assert!(
        steps[0] >= planned(0) && steps[0] > 0,
        "step 1 spans {steps:?}"
    );
    assert!(
        steps[1] >= planned(1) && steps[1] > 0,
        "step 2 spans {steps:?}"
    );
    assert_clean(prefix);
}

/// The cores this test may use, first and last (`Cpus_allowed_list`).
fn allowed_cores() -> (String, String) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let list = status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .unwrap_or("0")
        .trim()
        .to_string();
    let nums: Vec<&str> = list.split([',', '-']).collect();
    let first = nums.first().copied().unwrap_or("0").to_string();
    let last = nums.last().copied().unwrap_or("0").to_string();
    (first, last)
}

/// Pinned processes (agents round-robin over two cores, the supervisor on
/// one): the same trajectories as the in-process reference, and the summary
/// says where they ran.
#[test]
fn pinned_processes_plan_the_same() {
    let (first, last) = allowed_cores();
    let agents = format!("runtime.cpu_affinity.agents=[{first}, {last}]");
    let sup = format!("runtime.cpu_affinity.supervisor=[{first}]");
    same_digest_with("5", "agvtpin_", &["--set", &agents, "--set", &sup]);
    let prefix = "agvtpin2_";
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "navigation-4.toml", prefix);
    let out = dir.path("pinned");
    let o = run_with_watchdog(
        orchestrator(&run_args(&cfg, &out, "processes", &["--set", &agents])),
        LIMIT,
    );
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let placement = summary(&out)["placement"]
        .as_str()
        .unwrap_or_default()
        .to_string();
    assert!(
        placement.starts_with("agents round-robin over cores"),
        "{placement}"
    );
    assert_clean(prefix);
}

/// A realtime priority the OS refuses (no CAP_SYS_NICE, RLIMIT_RTPRIO 0):
/// exit 2 naming `runtime.realtime_priority`, before anything of the run
/// exists (no results, no shared memory, no process).
#[test]
fn a_refused_realtime_priority_is_a_clear_error() {
    let prefix = "agvtprio_";
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "navigation-4.toml", prefix);
    let out = dir.path("refused");
    let mut c = std::process::Command::new("prlimit");
    c.arg("--rtprio=0:0");
    let root = std::fs::read_to_string("/proc/self/status")
        .unwrap_or_default()
        .lines()
        .any(|l| l.starts_with("Uid:") && l.split_whitespace().nth(2) == Some("0"));
    if root {
        c.args([
            "setpriv",
            "--bounding-set",
            "-sys_nice",
            "--inh-caps",
            "-sys_nice",
        ]);
    }
    c.arg(tests::bin("orchestrator")).current_dir(tests::root());
    let args = run_args(
        &cfg,
        &out,
        "processes",
        &["--set", "runtime.realtime_priority=20"],
    );
    c.args(&args);
    let o = run_with_watchdog(c, LIMIT);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("runtime.realtime_priority") && err.contains("CAP_SYS_NICE"),
        "{err}"
    );
    assert!(!out.join("summary.json").exists());
    assert_clean(prefix);
}
