//! The in-process reference engine, run through the real `orchestrator` binary.

use std::time::Duration;

use tests::{config, orchestrator, run_with_watchdog, stderr, summary, trajectories, Scratch};

const LIMIT: Duration = Duration::from_secs(300);

/// Scenario A (the paper's Fig. 6): everyone arrives, no collision, agent 3 keeps
/// the straight line, agent 4 starts towards R2 and switches to R3.
#[test]
fn navigation_4_tells_the_papers_story() {
    let dir = Scratch::new("nav4");
    let out = dir.path("run");
    let cfg = config("navigation-4.toml");
    let o = run_with_watchdog(
        orchestrator(&[
            "run",
            "--report-only",
            cfg.to_str().unwrap_or_default(),
            "--engine",
            "inprocess",
            "--out",
            out.to_str().unwrap_or_default(),
        ]),
        LIMIT,
    );
    assert_eq!(o.status.code(), Some(0), "stderr: {}", stderr(&o));
    let s = summary(&out);
    assert_eq!(s["completed"], 4);
    assert_eq!(s["collisions"], 0);
    assert!(s["min_separation_m"].as_f64().unwrap_or(0.0) >= s["d_safe_m"].as_f64().unwrap_or(1.0));

    // Agent 3: from (6, 11) to R2's input (5, 0), on the line, except where the
    // stop-safe rule (docs/safety.md) makes it keep d_safe from the spot where a
    // lower-priority agent stands as it crosses ahead (A4 near t = 3.5 s).
    let (a, b) = ((6.0f64, 11.0f64), (5.0f64, 0.0f64));
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len = dx.hypot(dy);
    let pts: Vec<_> = trajectories(&out)
        .into_iter()
        .filter(|r| r.1 == 3)
        .collect();
    assert!(pts.len() > 20);
    for (t, _, x, y) in pts {
        let off = ((x - a.0) * dy - (y - a.1) * dx).abs() / len;
        assert!(
            off < 0.35,
            "agent 3 leaves the straight line by {off} m at t = {t}"
        );
    }

    // Agent 4: first R2, ends at R3, switched after it started moving
    // (resources numbered from 1, as everywhere in the reports).
    let a4 = &s["per_agent"][3];
    assert_eq!(a4["first_resource"], "R2");
    assert_eq!(a4["final_resource"], "R3");
    let changes = a4["resource_changes"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    assert!(
        changes
            .iter()
            .any(|c| c["from"] == 2 && c["to"] == 3 && c["cycle"].as_u64().unwrap_or(0) >= 1),
        "agent 4 changes: {changes:?}"
    );
}

/// The same config and seed give the same trajectories; another seed does not.
#[test]
fn a_seed_fixes_the_run() {
    let dir = Scratch::new("seed");
    let cfg = config("performance.toml");
    let digest = |seed: &str, tag: &str| {
        let out = dir.path(tag);
        let o = run_with_watchdog(
            orchestrator(&[
                "run",
                "--report-only",
                cfg.to_str().unwrap_or_default(),
                "--engine",
                "inprocess",
                "--agents",
                "8",
                "--seed",
                seed,
                "--out",
                out.to_str().unwrap_or_default(),
            ]),
            LIMIT,
        );
        assert!(
            matches!(o.status.code(), Some(0) | Some(3)),
            "stderr: {}",
            stderr(&o)
        );
        let s = summary(&out);
        assert_eq!(s["completed"], 8);
        s["trajectory_digest"]
            .as_str()
            .unwrap_or_default()
            .to_string()
    };
    let a = digest("11", "a");
    let b = digest("11", "b");
    let c = digest("12", "c");
    assert_eq!(a, b);
    assert_ne!(a, c);
}

/// The embedded default runs without a config file.
#[test]
fn embedded_default_runs() {
    let dir = Scratch::new("default");
    let out = dir.path("run");
    let o = run_with_watchdog(
        orchestrator(&[
            "run",
            "--report-only",
            "--engine",
            "inprocess",
            "--agents",
            "3",
            "--out",
            out.to_str().unwrap_or_default(),
        ]),
        LIMIT,
    );
    assert!(
        matches!(o.status.code(), Some(0) | Some(3)),
        "stderr: {}",
        stderr(&o)
    );
    let s = summary(&out);
    assert_eq!(s["scenario"], "performance");
    assert_eq!(s["agents"], 3);
    for key in [
        "engine",
        "seed",
        "cycles",
        "t_c_ms",
        "completed",
        "late",
        "p_percent_mean",
        "p_percent_per_agent",
        "collisions",
        "min_separation_m",
        "d_safe_m",
        "max_conflicts_step1",
        "max_neighbours_step2",
        "step1_ms",
        "step2_ms",
        "supervisor_ms",
        "trajectory_digest",
        "chosen_resource_per_agent",
    ] {
        assert!(s.get(key).is_some(), "summary.json lacks {key}");
    }
    assert!(out.join("timings.csv").exists());
    assert!(out.join("trajectories.csv").exists());
}

/// A run that cannot complete says why and exits 7 (README, "Exit codes"): at
/// a 3 s time limit scenario A's agents are still on their way.
#[test]
fn an_incomplete_run_says_why_and_exits_7() {
    let dir = Scratch::new("incomplete");
    let out = dir.path("run");
    let cfg = config("navigation-4.toml");
    let o = run_with_watchdog(
        orchestrator(&[
            "run",
            cfg.to_str().unwrap_or_default(),
            "--engine",
            "inprocess",
            "--set",
            "scenario.time_limit_s=3",
            "--out",
            out.to_str().unwrap_or_default(),
        ]),
        LIMIT,
    );
    let printed = tests::stdout(&o);
    assert_eq!(o.status.code(), Some(7), "{printed}{}", stderr(&o));
    assert!(
        printed.contains("NOT COMPLETE (time_limit): still on their way"),
        "{printed}"
    );
    let s = summary(&out);
    let i = &s["liveness"]["incomplete"];
    assert_eq!(i["reason"], "time_limit", "{s}");
    let agents = i["agents"].as_array().cloned().unwrap_or_default();
    assert_eq!(
        agents.len() as u64,
        4 - s["completed"].as_u64().unwrap_or(0),
        "{i}"
    );
    assert!(
        agents
            .iter()
            .all(|a| (1..=4).contains(&a.as_u64().unwrap_or(0))),
        "{i}"
    );
    for key in [
        "yields",
        "deadlocks_resolved",
        "agents_stalled",
        "stood_still_max_s",
    ] {
        assert!(!s["liveness"][key].is_null(), "{key}: {s}");
    }
    assert!(s["per_agent"][0]["stood_still_s"].is_number(), "{s}");
}

/// configs/corridor.toml: twelve agents head-on through a corridor one agent
/// wide, declared a one-way passage (docs/liveness.md): with both solvers
/// every agent arrives, nobody collides, and the agents bound the other way
/// waited for the passage (the summary counts the waits). Without the
/// passage no solver got all twelve through.
#[test]
fn the_corridor_is_crossed_one_way_at_a_time_and_everyone_arrives() {
    let dir = Scratch::new("corridor");
    let cfg = config("corridor.toml");
    for solver in ["pso", "panoc"] {
        let out = dir.path(solver);
        let o = run_with_watchdog(
            orchestrator(&[
                "run",
                "--report-only",
                "--quiet",
                cfg.to_str().unwrap_or_default(),
                "--engine",
                "inprocess",
                "--solver",
                solver,
                "--out",
                out.to_str().unwrap_or_default(),
            ]),
            LIMIT,
        );
        let s = summary(&out);
        assert_eq!(o.status.code(), Some(0), "{solver}: {s}{}", stderr(&o));
        assert_eq!(s["completed"], 12, "{solver}");
        assert_eq!(s["collisions"], 0, "{solver}");
        let waits = s["liveness"]["yields"]["passage"].as_u64().unwrap_or(0);
        assert!(waits > 0, "{solver}: nobody waited for the passage: {s}");
    }
}
