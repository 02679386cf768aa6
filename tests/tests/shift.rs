//! A shift (issue 14): configs/shift.toml cut to a few minutes plans the same
//! on both engines, delivers every product and reports the production
//! metrics; a breakdown sends the agents heading to the broken machine to
//! another one within two updates, and nothing collides.

use std::path::Path;

use tests::{
    assert_clean, digest, orchestrator, run_args, run_with_watchdog, stderr, summary, with_prefix,
    Scratch, LIMIT,
};

/// The shipped shift, releasing products for `shift_s` only.
const SHORT: &str = "shift.duration_s=240";

/// timings.csv rows: (cycle, tau_s, agent, sch, resource).
fn timings(dir: &Path) -> Vec<(u64, f64, u32, u32, u32)> {
    let text = std::fs::read_to_string(dir.join("timings.csv")).unwrap_or_default();
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((
                f.first()?.parse().ok()?,
                f.get(1)?.parse().ok()?,
                f.get(2)?.parse().ok()?,
                f.get(7)?.parse().ok()?,
                f.get(10)?.parse().ok()?,
            ))
        })
        .collect()
}

/// The 1-based id of resource `name` in the shipped shift (file order).
fn resource_id(name: &str) -> u32 {
    let text = std::fs::read_to_string(tests::config("shift.toml")).unwrap_or_default();
    let names: Vec<&str> = text
        .split("[[resources]]")
        .skip(1)
        .filter_map(|r| r.lines().find_map(|l| l.strip_prefix("name = ")))
        .map(|n| n.trim_matches('"'))
        .collect();
    names
        .iter()
        .position(|n| *n == name)
        .map_or(0, |k| k as u32 + 1)
}

/// Product names a CSV must quote and a spreadsheet must not run.
const NAMED_BADLY: [&str; 2] = [
    "products[0].name=\"ho,using\"",
    "products[1].name=\"=HYPERLINK(1)\"",
];

#[test]
fn a_shift_plans_the_same_on_both_engines_and_delivers_every_product() {
    let dir = Scratch::new("shift");
    let cfg = with_prefix(&dir, "shift.toml", "tshift");
    let mut digests = Vec::new();
    for engine in ["inprocess", "processes"] {
        let out = dir.path(engine);
        let o = run_with_watchdog(
            orchestrator(&run_args(
                &cfg,
                &out,
                engine,
                &[
                    "--set",
                    SHORT,
                    "--set",
                    NAMED_BADLY[0],
                    "--set",
                    NAMED_BADLY[1],
                ],
            )),
            LIMIT,
        );
        assert_eq!(o.status.code(), Some(0), "{engine}: {}", stderr(&o));
        let s = summary(&out);
        assert_eq!(s["collisions"], 0, "{engine}");
        let p = &s["production"];
        let released = p["released"].as_u64().unwrap_or(0);
        assert!(released >= 5, "{engine}: {p}");
        assert_eq!(p["delivered"].as_u64(), Some(released), "{engine}");
        assert!(p["throughput_per_h"].as_f64().unwrap_or(0.0) > 0.0);
        let types = p["per_type"].as_array().cloned().unwrap_or_default();
        assert_eq!(types.len(), 3);
        for t in &types {
            for k in [
                "flow_mean_s",
                "flow_max_s",
                "tardiness_mean_s",
                "earliness_mean_s",
            ] {
                assert!(t[k].as_f64().is_some() || t["delivered"] == 0, "{k}: {t}");
            }
        }
        let util = p["utilization"].as_array().cloned().unwrap_or_default();
        assert_eq!(util.len(), 12, "8 machines, 2 load and 2 unload stations");
        for f in [
            "gantt.svg",
            "wip.svg",
            "products.csv",
            "legs.csv",
            "timings.csv",
            "run.bin",
        ] {
            assert!(out.join(f).exists(), "{engine}: {f}");
        }
        // Names are quoted and a formula is written as text (issue 32): every
        // row has its 11 fields.
        let products = std::fs::read_to_string(out.join("products.csv")).unwrap_or_default();
        for row in products.lines() {
            let mut quoted = false;
            let fields = 1 + row
                .chars()
                .filter(|&c| {
                    quoted ^= c == '"';
                    c == ',' && !quoted
                })
                .count();
            assert_eq!(fields, 11, "{engine}: {row}");
        }
        assert!(products.contains(",\"ho,using\","), "{products}");
        assert!(products.contains(",'=HYPERLINK(1),"), "{products}");
        // Every product's legs: load, its operations in routing order, unload.
        let legs = std::fs::read_to_string(out.join("legs.csv")).unwrap_or_default();
        let mut by_product: std::collections::BTreeMap<String, Vec<(String, String)>> =
            Default::default();
        for l in legs.lines().skip(1) {
            let f: Vec<&str> = l.split(',').collect();
            if f[1].is_empty() {
                continue;
            }
            by_product
                .entry(f[1].to_string())
                .or_default()
                .push((f[2].to_string(), f[3].to_string()));
        }
        assert_eq!(by_product.len() as u64, released);
        for (k, legs) in &by_product {
            let kinds: Vec<&str> = legs.iter().map(|l| l.0.as_str()).collect();
            assert_eq!(kinds.first(), Some(&"load"), "product {k}");
            assert_eq!(kinds.last(), Some(&"unload"), "product {k}");
            let ops: Vec<&str> = legs[1..legs.len() - 1]
                .iter()
                .map(|l| l.1.as_str())
                .collect();
            let want: Vec<String> = (1..=ops.len()).map(|i| i.to_string()).collect();
            assert_eq!(ops, want, "product {k}: operations in order");
            assert!((2..=4).contains(&ops.len()));
        }
        digests.push(digest(&out));
        // The log re-checks the same: parked agents are bodies, not pairs.
        let o = run_with_watchdog(
            orchestrator(&["replay", out.to_str().unwrap_or_default(), "--check"]),
            LIMIT,
        );
        assert_eq!(
            o.status.code(),
            Some(0),
            "{engine}: replay --check: {}",
            stderr(&o)
        );
    }
    assert_eq!(digests[0], digests[1], "lockstep processes = in-process");
    assert_clean("tshift");
}

#[test]
fn a_breakdown_sends_the_agents_heading_there_elsewhere() {
    let dir = Scratch::new("brk");
    let cfg = with_prefix(&dir, "shift.toml", "tbrk");
    let m8 = resource_id("M8");
    assert!(m8 > 0);
    // Without the breakdown: an update k at which agents head to M8 and go on
    // navigating for two more updates (the run is the same up to k).
    let plain = dir.path("plain");
    let o = run_with_watchdog(
        orchestrator(&run_args(&cfg, &plain, "inprocess", &["--set", SHORT])),
        LIMIT,
    );
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let rows = timings(&plain);
    let navigating = |cycle: u64, agent: u32| rows.iter().any(|r| r.0 == cycle && r.2 == agent);
    let heading = |cycle: u64| -> Vec<u32> {
        rows.iter()
            .filter(|r| r.0 == cycle && r.4 == m8)
            .map(|r| r.2)
            .filter(|&a| (1..=3).all(|d| navigating(cycle + d, a)))
            .collect()
    };
    let k = (120..rows.last().map_or(0, |r| r.0))
        .find(|&c| !heading(c - 1).is_empty())
        .unwrap_or_else(|| panic!("no agent heads to M8 in the plain run"));
    let before = heading(k - 1);
    let tau = rows.iter().find(|r| r.0 == k).map_or(0.0, |r| r.1);
    // The same run, M8 down from update k for 600 s, on the process engine.
    let broken = dir.path("broken");
    let inject = format!("breakdown:resource=M8,at={tau},for=600");
    let o = run_with_watchdog(
        orchestrator(&run_args(
            &cfg,
            &broken,
            "processes",
            &["--set", SHORT, "--inject", &inject],
        )),
        LIMIT,
    );
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let rows = timings(&broken);
    for a in &before {
        let at = |c: u64| rows.iter().find(|r| r.0 == c && r.2 == *a).copied();
        let first = at(k).unwrap_or_else(|| panic!("agent {a} navigates at update {k}"));
        assert_eq!(
            first.3, 1,
            "agent {a}: a scheduling permission at update {k}"
        );
        let changed = [at(k), at(k + 1)].iter().flatten().any(|r| r.4 != m8);
        assert!(
            changed,
            "agent {a} still heads to M8 two updates after it broke down"
        );
    }
    let s = summary(&broken);
    assert_eq!(s["collisions"], 0);
    let p = &s["production"];
    assert_eq!(p["delivered"], p["released"], "every product completed");
    assert_eq!(p["breakdowns"][0]["resource"], "M8");
    let m8_use = p["utilization"]
        .as_array()
        .and_then(|u| u.iter().find(|x| x["name"] == "M8").cloned())
        .unwrap_or_default();
    assert!(m8_use["down_s"].as_f64().unwrap_or(0.0) > 0.0, "{m8_use}");
    assert!(s["injected"].as_array().is_some_and(|v| v
        .iter()
        .any(|x| x.as_str().is_some_and(|x| x.starts_with("breakdown:")))));
    assert_clean("tbrk");
}
