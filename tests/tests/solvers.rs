//! Both solvers through the real `orchestrator` binary: a seed fixes the run with
//! each of them, and the config selects the solver (`[solver] kind`).

use std::path::Path;
use std::time::Duration;

use tests::{config, orchestrator, run_with_watchdog, stderr, summary, Scratch};

const LIMIT: Duration = Duration::from_secs(300);

/// configs/performance.toml with `[solver] kind` set, written into `dir`.
fn performance_with(dir: &Scratch, kind: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(config("performance.toml")).unwrap_or_default();
    assert!(
        text.contains("kind = \"pso\""),
        "performance.toml sets the solver kind"
    );
    let path = dir.path(&format!("performance-{kind}.toml"));
    let text = text.replace("kind = \"pso\"", &format!("kind = \"{kind}\""));
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("write {}: {e}", path.display()));
    path
}

fn run(cfg: &Path, seed: &str, out: &Path) -> serde_json::Value {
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
    summary(out)
}

fn digest(s: &serde_json::Value) -> String {
    s["trajectory_digest"]
        .as_str()
        .unwrap_or_default()
        .to_string()
}

/// Same seed, same trajectories, with each solver; the solvers plan differently.
#[test]
fn a_seed_fixes_the_run_with_each_solver() {
    let dir = Scratch::new("solvers");
    let mut digests = Vec::new();
    for kind in ["pso", "panoc"] {
        let cfg = performance_with(&dir, kind);
        let a = run(&cfg, "11", &dir.path(&format!("{kind}-a")));
        let b = run(&cfg, "11", &dir.path(&format!("{kind}-b")));
        assert_eq!(a["solver"], kind);
        assert_eq!(a["completed"], 8);
        assert_eq!(a["collisions"], 0, "{kind}");
        assert_eq!(
            digest(&a),
            digest(&b),
            "{kind}: same seed, other trajectories"
        );
        digests.push(digest(&a));
    }
    assert_ne!(digests[0], digests[1]);
}

/// An unknown solver is a config error naming the field and the value.
#[test]
fn unknown_solver_is_a_config_error() {
    let dir = Scratch::new("solver-kind");
    let cfg = performance_with(&dir, "newton");
    let o = run_with_watchdog(
        orchestrator(&["check", cfg.to_str().unwrap_or_default()]),
        LIMIT,
    );
    assert_eq!(o.status.code(), Some(2), "stderr: {}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("solver.kind") && err.contains("\"newton\"") && err.contains("panoc"),
        "{err}"
    );
}
