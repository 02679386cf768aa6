//! Bad configs: a clear error naming the field and value, exit code 2, nothing run.

use std::time::Duration;

use tests::{config, orchestrator, run_with_watchdog, stderr, Scratch};

fn check(text: &str, expect: &[&str]) {
    let dir = Scratch::new("cfg");
    let path = dir.path("bad.toml");
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("write: {e}"));
    let out = dir.path("out");
    let o = run_with_watchdog(
        orchestrator(&[
            "run",
            path.to_str().unwrap_or_default(),
            "--engine",
            "inprocess",
            "--out",
            out.to_str().unwrap_or_default(),
        ]),
        Duration::from_secs(60),
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "stderr: {err}");
    for e in expect {
        assert!(err.contains(e), "expected {e:?} in: {err}");
    }
    assert!(!out.exists(), "a bad config must not produce results");
}

fn base() -> String {
    std::fs::read_to_string(config("navigation-4.toml")).unwrap_or_default()
}

#[test]
fn config_errors_name_the_field() {
    // Wrong type.
    check(
        &base().replace("t_c_s = 0.5", "t_c_s = \"fast\""),
        &["planning.t_c_s"],
    );
    // Unknown key.
    check(
        &base().replace("t_c_s = 0.5", "t_c_s = 0.5\nspeed = 3"),
        &["planning", "speed"],
    );
    // Missing field.
    check(
        &base().replace("v_max_mps = 1.5\n", ""),
        &["planning", "v_max_mps"],
    );
    // Semantic errors, all reported at once.
    check(
        &base()
            .replace("t_p_s = 0.6", "t_p_s = 0.4")
            .replace("d_safe_m = 0.3", "d_safe_m = -1.0")
            .replace(
                "candidates = [\"R2\", \"R3\"]",
                "candidates = [\"R2\", \"R9\"]",
            ),
        &[
            "planning.t_p_s",
            "0.4",
            "planning.d_safe_m",
            "-1",
            "agents[3].candidates[1]",
            "R9",
        ],
    );
    // Resource outside the floor.
    check(
        &base().replace("input = [8.0, 0.25]", "input = [80.0, 0.25]"),
        &["resources[2].input", "80"],
    );
    // Not a file at all.
    let o = run_with_watchdog(
        orchestrator(&["check", "/nonexistent/agv.toml"]),
        Duration::from_secs(30),
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("/nonexistent/agv.toml"));
}

#[test]
fn every_shipped_config_is_valid() {
    for entry in std::fs::read_dir(tests::root().join("configs"))
        .into_iter()
        .flatten()
        .flatten()
    {
        let p = entry.path();
        if p.extension().is_some_and(|e| e == "toml") {
            let o = run_with_watchdog(
                orchestrator(&["check", p.to_str().unwrap_or_default()]),
                Duration::from_secs(30),
            );
            assert_eq!(o.status.code(), Some(0), "{}: {}", p.display(), stderr(&o));
        }
    }
}
