//! `orchestrator sweep`: `table.md` and `sweep.json` agree, and every run is in.

use std::time::Duration;

use tests::{orchestrator, run_with_watchdog, stderr, Scratch};

#[test]
fn sweep_table_and_json_agree() {
    let dir = Scratch::new("sweep");
    let out = dir.path("sweep");
    let o = run_with_watchdog(
        orchestrator(&[
            "sweep",
            "--agents",
            "3,4",
            "--seeds",
            "2",
            "--compare-anticipation",
            "--out",
            out.to_str().unwrap_or_default(),
        ]),
        Duration::from_secs(600),
    );
    assert_eq!(o.status.code(), Some(0), "stderr: {}", stderr(&o));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap_or_default())
            .unwrap_or_default();
    let table = std::fs::read_to_string(out.join("table.md")).unwrap_or_default();
    assert!(out.join("p_percent.svg").exists());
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
            let line = table
                .lines()
                .find(|l| l.starts_with(&row))
                .unwrap_or_else(|| panic!("no row {row:?} in table.md:\n{table}"));
            let cells: Vec<&str> = line.split('|').map(str::trim).collect();
            assert_eq!(cells[12], collisions.to_string(), "collisions in {line}");
        }
    }
    assert!(table.contains("Anticipation (section V.C)"));
}
