//! The batch commands: `orchestrator sweep` (`table.md` and `sweep.json` agree,
//! and every run is in) and `orchestrator capacity` (its answer follows from its
//! probes, the bisection's bounds hold, bad options exit 2).

use std::time::Duration;

use tests::{
    assert_clean, orchestrator, run_with_watchdog, stderr, stdout, with_prefix, Scratch, LIMIT,
};

/// Runs `orchestrator sweep ARGS --out DIR` (in its own scratch directory
/// `name`); checks it exits 0 and wrote its plot; returns sweep.json and
/// table.md.
fn sweep_run(name: &str, args: &[&str]) -> (serde_json::Value, String) {
    let dir = Scratch::new(name);
    let out = dir.path("sweep");
    let mut all = vec!["sweep"];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--out", out.to_str().unwrap_or_default()]);
    let o = run_with_watchdog(orchestrator(&all), Duration::from_secs(600));
    assert_eq!(o.status.code(), Some(0), "stderr: {}", stderr(&o));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap_or_default())
            .unwrap_or_default();
    let table = std::fs::read_to_string(out.join("table.md")).unwrap_or_default();
    assert!(out.join("p_percent.svg").exists());
    (json, table)
}

/// The cells of the first row of `table` that starts with `prefix` (cell 0 is
/// the empty one before the first `|`).
fn row_cells<'a>(table: &'a str, prefix: &str) -> Vec<&'a str> {
    let line = table
        .lines()
        .find(|l| l.starts_with(prefix))
        .unwrap_or_else(|| panic!("no row {prefix:?} in table.md:\n{table}"));
    line.split('|').map(str::trim).collect()
}

#[test]
fn sweep_table_and_json_agree() {
    let (json, table) = sweep_run(
        "sweep",
        &["--agents", "3,4", "--seeds", "2", "--compare-anticipation"],
    );
    let runs = json["runs"].as_array().cloned().unwrap_or_default();
    // 2 agent counts x 2 seeds x 2 modes.
    assert_eq!(runs.len(), 8);
    for n in [3u64, 4] {
        for mode in [true, false] {
            let mine: Vec<&serde_json::Value> = runs
                .iter()
                .filter(|r| r["agents"] == n && r["anticipation"] == mode)
                .collect();
            let seeds: Vec<u64> = mine.iter().filter_map(|r| r["seed"].as_u64()).collect();
            assert_eq!(seeds, vec![1, 2], "agents {n} anticipation {mode}");
            let ps: Vec<f64> = mine
                .iter()
                .filter_map(|r| r["summary"]["p_percent_mean"].as_f64())
                .collect();
            assert_eq!(ps.len(), 2);
            let mean = ps.iter().sum::<f64>() / 2.0;
            let min = ps.iter().copied().fold(f64::INFINITY, f64::min);
            let max = ps.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let collisions: u64 = mine
                .iter()
                .filter_map(|r| r["summary"]["collisions"].as_u64())
                .sum();
            let row = format!(
                "| {n} | {} | 2 | {min:.1} | {mean:.1} | {max:.1} |",
                if mode { "yes" } else { "no" }
            );
            let cells = row_cells(&table, &row);
            assert_eq!(cells[12], collisions.to_string(), "collisions in {cells:?}");
        }
    }
    assert!(table.contains("Anticipation (section V.C)"));
}

/// `--compare-solvers`: each combination once per solver; the solver section's
/// rows agree with sweep.json (runs, collisions) and the ratio column is
/// PANOC's pooled p99 over PSO's.
#[test]
fn compare_solvers_pools_both_solvers_side_by_side() {
    let (json, table) = sweep_run(
        "sweepsolvers",
        &["--agents", "6", "--seeds", "2", "--compare-solvers"],
    );
    assert_eq!(json["compared_solvers"], true);
    let runs = json["runs"].as_array().cloned().unwrap_or_default();
    assert!(table.contains("## Solvers side by side"), "{table}");
    let mut p99 = Vec::new();
    for solver in ["pso", "panoc"] {
        let mine: Vec<&serde_json::Value> = runs
            .iter()
            .filter(|r| r["summary"]["solver"] == solver)
            .collect();
        let seeds: Vec<u64> = mine.iter().filter_map(|r| r["seed"].as_u64()).collect();
        assert_eq!(seeds, vec![1, 2], "{solver}");
        let collisions: u64 = mine
            .iter()
            .filter_map(|r| r["summary"]["collisions"].as_u64())
            .sum();
        let row = format!("| 6 | {solver} | 2 |");
        let cells = row_cells(&table, &row);
        let line = cells.join(" | ");
        assert_eq!(cells[9], collisions.to_string(), "collisions in {line}");
        let steps: Vec<f64> = cells[5]
            .split('/')
            .filter_map(|v| v.trim().parse().ok())
            .collect();
        assert_eq!(steps.len(), 3, "{line}");
        assert!(steps[0] <= steps[1] && steps[1] <= steps[2], "{line}");
        p99.push((steps[1], cells[7].to_string()));
    }
    assert_eq!(p99[0].1, "1.000");
    if p99[0].0 > 0.0 && p99[1].0 > 0.0 {
        // The table rounds the times to 0.01 ms and the ratio to 0.001.
        let ratio: f64 = p99[1].1.parse().unwrap_or(f64::NAN);
        let expect = p99[1].0 / p99[0].0;
        let slack = expect * (0.005 / p99[0].0 + 0.005 / p99[1].0) + 5e-4;
        assert!((ratio - expect).abs() <= slack, "{p99:?}");
    }
}

/// Runs `capacity` on scenario C with its own prefix; returns the exit code,
/// stderr and capacity.json.
fn capacity(prefix: &str, extra: &[&str]) -> (Option<i32>, String, serde_json::Value) {
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "performance.toml", prefix);
    let out = dir.path("capacity");
    let mut args = vec![
        "capacity",
        cfg.to_str().unwrap_or_default(),
        "--quiet",
        "--out",
        out.to_str().unwrap_or_default(),
    ];
    args.extend_from_slice(extra);
    let o = run_with_watchdog(orchestrator(&args), LIMIT);
    let text = std::fs::read_to_string(out.join("capacity.json")).unwrap_or_default();
    let json = serde_json::from_str(&text).unwrap_or_default();
    if o.status.code() != Some(2) {
        assert!(out.join("capacity.md").exists() && out.join("capacity.svg").exists());
    }
    assert_clean(prefix);
    (o.status.code(), stderr(&o), json)
}

/// The answer follows from the probes, whatever this machine's timing: the
/// largest size that fit had every seed fit, the smallest that did not had one
/// seed that did not, and the exit code says which. A limit no run can meet
/// (`--margin 1e-9`) fits nothing: exit 5, the smallest size tried named.
#[test]
fn capacity_answers_from_its_probes() {
    let base = [
        "--min",
        "1",
        "--max",
        "3",
        "--seeds",
        "2",
        "--duration",
        "3",
        "--resolution",
        "1",
    ];
    let (code, err, c) = capacity("agvtcap_", &base);
    let probes = c["probes"].as_array().cloned().unwrap_or_default();
    assert!(!probes.is_empty(), "{err}");
    let of = |n: u64| -> Vec<&serde_json::Value> {
        probes.iter().filter(|p| p["agents"] == n).collect()
    };
    for p in &probes {
        let n = p["agents"].as_u64().unwrap_or(0);
        assert!((1..=3).contains(&n), "{p}");
        assert_eq!(p["fits"] == true, p["why"] == "", "{p}");
    }
    match c["largest_fitting"].as_u64() {
        Some(n) => {
            assert_eq!(code, Some(0), "{err}");
            let seeds = of(n);
            assert!(
                seeds.len() == 2 && seeds.iter().all(|p| p["fits"] == true),
                "{c}"
            );
        }
        None => assert_eq!(code, Some(5), "{err}"),
    }
    if let Some(m) = c["smallest_not_fitting"].as_u64() {
        assert!(of(m).iter().any(|p| p["fits"] == false), "{c}");
        if let Some(n) = c["largest_fitting"].as_u64() {
            assert_eq!(m, n + 1, "resolution 1: {c}");
        }
    }

    let mut strict = base.to_vec();
    strict[5] = "1";
    strict.extend(["--margin", "1e-9"]);
    let (code, err, c) = capacity("agvtcap2_", &strict);
    assert_eq!(code, Some(5), "{err}");
    assert!(c["largest_fitting"].is_null(), "{c}");
    assert_eq!(c["smallest_not_fitting"], 1);
    let why = c["probes"][0]["why"]
        .as_str()
        .unwrap_or_default()
        .to_string();
    assert!(why.contains("cycle p99"), "{why}");
}

/// Every probe says the load it carried. By default every agent is released
/// at 0 s from its own spot: the probe reaches full load (all 3 navigating in
/// its first update), and the printed answer and capacity.md say how many
/// navigated and searched at once. Released as scenario C's flow (agents 3 s
/// apart at each output), 8 agents never navigate together in 2 s: the probe
/// is not at full load, and when its timing fits a warning says so, and with
/// `--target moving` it does not fit.
#[test]
fn capacity_states_the_load_it_measured() {
    let dir = Scratch::new("agvtcapl_");
    let cfg = with_prefix(&dir, "performance.toml", "agvtcapl_");
    let out = dir.path("all");
    let args = [
        "capacity",
        cfg.to_str().unwrap_or_default(),
        "--min",
        "3",
        "--max",
        "3",
        "--seeds",
        "1",
        "--duration",
        "3",
        "--out",
        out.to_str().unwrap_or_default(),
    ];
    let o = run_with_watchdog(orchestrator(&args), LIMIT);
    assert_clean("agvtcapl_");
    let c: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("capacity.json")).unwrap_or_default(),
    )
    .unwrap_or_default();
    let p = &c["probes"][0];
    assert_eq!(c["release"], "all", "{c}");
    assert_eq!(
        (p["navigating_peak"].as_u64(), p["full_load"].as_bool()),
        (Some(3), Some(true)),
        "{c}"
    );
    assert!(
        p["searching_step1_peak"].as_u64().is_some_and(|s| s <= 3),
        "{p}"
    );
    assert!(
        p["navigating_p50"]
            .as_u64()
            .is_some_and(|s| (1..=3).contains(&s)),
        "{p}"
    );
    let md = std::fs::read_to_string(out.join("capacity.md")).unwrap_or_default();
    assert!(
        md.contains("| navigating peak (p50) |") && md.contains("| 3 ("),
        "{md}"
    );
    let printed = stdout(&o);
    if p["fits"] == true {
        assert!(
            printed.contains("3 agents (at most 3 navigating at once"),
            "{printed}"
        );
        assert!(
            printed.contains("at full load (every agent navigating at once): 3 agents fit"),
            "{printed}"
        );
        assert!(!printed.contains("warning"), "{printed}");
    }

    for target in ["processes", "moving"] {
        let (code, err, c) = capacity(
            "agvtcapf_",
            &[
                "--release",
                "flow",
                "--target",
                target,
                "--min",
                "8",
                "--max",
                "8",
                "--seeds",
                "1",
                "--duration",
                "2",
            ],
        );
        let p = &c["probes"][0];
        assert_eq!(p["full_load"], false, "{err}{c}");
        assert!(p["navigating_peak"].as_u64().is_some_and(|n| n < 8), "{c}");
        assert!(c["largest_fitting_full_load"].is_null(), "{c}");
        match target {
            "moving" => {
                assert_eq!(p["fits"], false, "{c}");
                assert_eq!(code, Some(5), "{err}");
            }
            _ if p["fits"] == true => {
                let w = c["warnings"][0].as_str().unwrap_or_default();
                assert!(w.contains("not at full load"), "{c}");
            }
            _ => {}
        }
    }
}

/// Bad options and `--set` values exit 2 naming them, before any fleet runs.
#[test]
fn capacity_refuses_bad_options() {
    for (extra, needle) in [
        (vec!["--margin", "2"], "--margin"),
        (vec!["--min", "0"], "--min"),
        (vec!["--min", "9", "--max", "4"], "--min"),
        (vec!["--seeds", "0"], "--seeds"),
        (vec!["--max", "100000"], "agents"),
        (vec!["--t-c=-1"], "planning.t_c_s"),
        (vec!["--set", "planning.t_c_s=-1"], "planning.t_c_s"),
        (vec!["--duration", "0"], "scenario.time_limit_s"),
        // Probes of one update answered "fits" (issue 32).
        (vec!["--duration", "1e-9"], "at least 4"),
        (vec!["--duration", "1.5"], "at least 4"),
        (vec!["--release", "some"], "--release"),
        (vec!["--target", "robots"], "--target"),
        (
            vec!["--set", "planning.d_safe_m=3.0", "--max", "256"],
            "--release all",
        ),
    ] {
        let (code, err, _) = capacity("agvtcapx_", &extra);
        assert_eq!(code, Some(2), "{extra:?}: {err}");
        assert!(err.contains(needle), "{extra:?}: {err}");
    }
}
