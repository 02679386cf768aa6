//! Safety (docs/safety.md) through the real binaries: the cases measured in
//! issue 9 (a killed agent in traffic, a realtime stall, 128 agents, 100 agents
//! realtime with PANOC), a slice of the stress suite, and engine identity on a
//! generated layout. Every run must end with no collision, no obstacle-margin
//! violation and no floor exit; no test asserts a timing.

use tests::{assert_clean, config, digest, run_args, with_prefix, LIMIT};
use tests::{orchestrator, run_with_watchdog, stderr, stdout, summary, Scratch};

/// The safety numbers of a run: nothing closer than promised.
fn assert_safe(out: &std::path::Path, what: &str) {
    let s = summary(out);
    assert_eq!(s["collisions"], 0, "{what}: {:?}", s["collision_pairs"]);
    assert_eq!(s["obstacle_violations"], 0, "{what}");
    assert_eq!(s["floor_violations"], 0, "{what}");
    let d = s["d_safe_m"].as_f64().unwrap_or(f64::INFINITY);
    let m = s["min_separation_m"].as_f64().unwrap_or(f64::INFINITY);
    assert!(m >= d, "{what}: min separation {m} below d_safe {d}");
}

/// A kill in traffic: agent 2 of the default config (10 agents) at update 3, and
/// agent 2 of 6 (seed 5) at update 10. The dead agent is a body at rest that
/// everyone avoids.
#[test]
fn killed_agents_in_traffic_are_not_hit() {
    let prefix = "agvsk_";
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "performance.toml", prefix);
    for (tag, extra) in [
        ("default", vec!["--inject", "kill:agent=2,cycle=3"]),
        (
            "six",
            vec![
                "--agents",
                "6",
                "--seed",
                "5",
                "--inject",
                "kill:agent=2,cycle=10",
            ],
        ),
    ] {
        let out = dir.path(tag);
        let o = run_with_watchdog(
            orchestrator(&run_args(&cfg, &out, "processes", &extra)),
            LIMIT,
        );
        assert_eq!(o.status.code(), Some(4), "{tag}: stderr: {}", stderr(&o));
        assert_safe(&out, tag);
        assert_eq!(summary(&out)["failed_agents"][0]["agent"], 2);
    }
    assert_clean(prefix);
}

/// Scenario A on the realtime clock with agent 1 stopped for 1.5 s (SIGSTOP,
/// then SIGCONT): it stands still while silent, and nobody hits it.
#[test]
fn a_stalled_agent_in_realtime_is_not_hit() {
    let prefix = "agvss_";
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "navigation-4.toml", prefix);
    for cycle in ["2", "4"] {
        let out = dir.path(cycle);
        let fault = format!("stall:agent=1,cycle={cycle},ms=1500");
        let o = run_with_watchdog(
            orchestrator(&run_args(
                &cfg,
                &out,
                "processes",
                &["--clock", "realtime", "--inject", &fault],
            )),
            LIMIT,
        );
        assert_eq!(o.status.code(), Some(0), "stderr: {}", stderr(&o));
        assert_safe(&out, &fault);
        assert_eq!(summary(&out)["completed"], 4);
    }
    assert_clean(prefix);
}

/// 128 agents on scenario C's floor (seed 1), in-process.
#[test]
fn one_hundred_twenty_eight_agents_keep_apart() {
    let dir = Scratch::new("s128");
    let out = dir.path("run");
    let cfg = config("performance.toml");
    let o = run_with_watchdog(
        orchestrator(&run_args(
            &cfg,
            &out,
            "inprocess",
            &["--agents", "128", "--seed", "1"],
        )),
        LIMIT,
    );
    assert_eq!(o.status.code(), Some(0), "stderr: {}", stderr(&o));
    assert_safe(&out, "128 agents");
    assert_eq!(summary(&out)["completed"], 128);
}

/// 100 agent processes on the realtime clock with PANOC (seed 1), over at most
/// 150 s of simulated time: the whole run here (65-130 s, busy or not), and no
/// more when agents keep stopping on a busy machine (a realtime update lasts at
/// least `T_c` of wall time).
#[test]
fn one_hundred_agents_realtime_with_panoc_keep_apart() {
    let prefix = "agvsr_";
    let dir = Scratch::new(prefix);
    let cfg = with_prefix(&dir, "performance.toml", prefix);
    let text = std::fs::read_to_string(&cfg).unwrap_or_default();
    let capped = text.replace("time_limit_s = 300.0", "time_limit_s = 150.0");
    assert_ne!(capped, text, "performance.toml sets time_limit_s = 300.0");
    std::fs::write(&cfg, capped).unwrap_or_else(|e| panic!("write {}: {e}", cfg.display()));
    let out = dir.path("run");
    let o = run_with_watchdog(
        orchestrator(&run_args(
            &cfg,
            &out,
            "processes",
            &[
                "--agents", "100", "--seed", "1", "--clock", "realtime", "--solver", "panoc",
            ],
        )),
        LIMIT,
    );
    assert!(
        matches!(o.status.code(), Some(0) | Some(3)),
        "stderr: {}",
        stderr(&o)
    );
    assert_safe(&out, "100 agents realtime PANOC");
    assert_clean(prefix);
}

/// A slice of the stress suite: every layout kind, both engines, both clocks,
/// both solvers, kills and stalls; exit 0 means no unsafe case.
#[test]
fn a_stress_slice_is_safe() {
    let dir = Scratch::new("stress");
    let out = dir.path("stress");
    let o = run_with_watchdog(
        orchestrator(&[
            "stress",
            "--runs",
            "16",
            "--seed",
            "3",
            "--sizes",
            "5,8,12,20",
            "--processes-share",
            "0.5",
            "--realtime-max-agents",
            "8",
            "--time-limit",
            "90",
            "--out",
            out.to_str().unwrap_or_default(),
        ]),
        LIMIT,
    );
    assert_eq!(
        o.status.code(),
        Some(0),
        "stdout: {}\nstderr: {}",
        stdout(&o),
        stderr(&o)
    );
    let text = std::fs::read_to_string(out.join("stress.json")).unwrap_or_default();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
    let runs = v.as_array().cloned().unwrap_or_default();
    assert_eq!(runs.len(), 16);
    let kinds: std::collections::BTreeSet<String> = runs
        .iter()
        .map(|r| r["case"]["kind"].as_str().unwrap_or("").to_string())
        .collect();
    assert!(kinds.len() >= 4, "layout kinds: {kinds:?}");
    assert!(runs.iter().any(|r| r["case"]["engine"] == "processes"));
    assert!(runs.iter().any(|r| r["case"]["fault"] != "none"));
    for r in &runs {
        assert_eq!(r["collisions"], 0, "{}", r["case"]["command"]);
        assert_eq!(r["obstacle_violations"], 0, "{}", r["case"]["command"]);
        assert_eq!(r["floor_violations"], 0, "{}", r["case"]["command"]);
    }
}

/// An agent killed inside a corridor (`--kinds deadpass`): where the body
/// closes the way the run proves it (`impossible`, every agent not done
/// listed, not a failing case); where it leaves room, every other agent
/// goes round it. Both exit 0, safe. Seeds 1 and 4 draw one of each.
#[test]
fn a_dead_agent_in_a_corridor_is_passed_or_proven_in_the_way() {
    let dir = Scratch::new("deadpass");
    let mut reasons = Vec::new();
    for seed in ["1", "4"] {
        let out = dir.path(&format!("s{seed}"));
        let o = run_with_watchdog(
            orchestrator(&[
                "stress",
                "--runs",
                "1",
                "--seed",
                seed,
                "--kinds",
                "deadpass",
                "--sizes",
                "6",
                "--out",
                out.to_str().unwrap_or_default(),
            ]),
            LIMIT,
        );
        assert_eq!(o.status.code(), Some(0), "seed {seed}: {}", stdout(&o));
        let text = std::fs::read_to_string(out.join("stress.json")).unwrap_or_default();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
        let r = &v[0];
        assert_eq!(r["collisions"], 0, "{}", r["case"]["command"]);
        assert_eq!(r["case"]["fault"], "killinpassage");
        assert_eq!(r["failed_agents"], 1, "{}", r["case"]["command"]);
        let inc = &r["incomplete"];
        if inc.is_null() {
            assert_eq!(r["completed"], 5, "{}", r["case"]["command"]);
            reasons.push("passed".to_string());
        } else {
            assert_eq!(inc["reason"], "impossible", "{inc}");
            assert_eq!(inc["agents"], inc["impossible"], "{inc}");
            reasons.push("impossible".to_string());
        }
    }
    assert_eq!(reasons, ["impossible", "passed"]);
}

/// A generated layout (two machine rows and an aisle) gives the same
/// trajectories in-process and as processes (lockstep).
#[test]
fn engines_agree_on_a_generated_layout() {
    let prefix = "agvsg_";
    let dir = Scratch::new(prefix);
    let gen = dir.path("gen");
    let o = run_with_watchdog(
        orchestrator(&[
            "stress",
            "--runs",
            "1",
            "--seed",
            "9",
            "--kinds",
            "rows",
            "--sizes",
            "12",
            "--processes-share",
            "0",
            "--out",
            gen.to_str().unwrap_or_default(),
        ]),
        LIMIT,
    );
    assert_eq!(o.status.code(), Some(0), "stderr: {}", stderr(&o));
    let text = std::fs::read_to_string(gen.join("stress.json")).unwrap_or_default();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
    let case = &v[0]["case"];
    let seed = case["seed"].as_u64().unwrap_or(1).to_string();
    let solver = case["solver"].as_str().unwrap_or("pso").to_string();
    let raw =
        std::fs::read_to_string(case["config"].as_str().unwrap_or_default()).unwrap_or_default();
    let cfg = dir.path("rows.toml");
    std::fs::write(&cfg, format!("{raw}\n[global]\nprefix = \"{prefix}\"\n"))
        .unwrap_or_else(|e| panic!("write {}: {e}", cfg.display()));
    let mut digests = Vec::new();
    for engine in ["inprocess", "processes"] {
        let out = dir.path(engine);
        let o = run_with_watchdog(
            orchestrator(&run_args(
                &cfg,
                &out,
                engine,
                &["--seed", &seed, "--solver", &solver],
            )),
            LIMIT,
        );
        assert!(
            matches!(o.status.code(), Some(0) | Some(3)),
            "{engine}: stderr: {}",
            stderr(&o)
        );
        assert_safe(&out, engine);
        digests.push(digest(&out));
    }
    assert_eq!(digests[0], digests[1]);
    assert_clean(prefix);
}

/// A 12 x 12 m cell with every input and output 0.5 m from a wall: agents skim
/// the walls but never leave the floor (checked densely, exactly).
#[test]
fn agents_stay_on_a_small_floor() {
    let dir = Scratch::new("floor");
    let mut text = String::from(
        "[scenario]\nname = \"cell12\"\nseed = 1\ntime_limit_s = 200.0\n\n\
         [planning]\nt_c_s = 0.5\nt_p_s = 1.0\nv_max_mps = 1.5\nd_safe_m = 1.0\nxi_m = 0.25\n\
         r_com_m = 5.0\ncontrol_points = 10\nanticipation = true\n\n\
         [floor]\nmin = [0.0, 0.0]\nmax = [12.0, 12.0]\n\n\
         [[obstacles]]\ncenter = [6.0, 6.0]\nradius_m = 1.0\n\n\
         [random]\nagents = 12\nrelease_gap_s = 3.0\ncandidates_min = 2\ncandidates_max = 3\n\
         opt_s = [2.0, 5.0]\ninitial_wait_s = [0.0, 5.0]\ndue_slack_s = [10.0, 30.0]\n",
    );
    for (k, (i, o)) in [
        ((0.5, 3.0), (0.5, 5.0)),
        ((11.5, 9.0), (11.5, 7.0)),
        ((3.0, 11.5), (5.0, 11.5)),
        ((9.0, 0.5), (7.0, 0.5)),
    ]
    .iter()
    .enumerate()
    {
        text.push_str(&format!(
            "\n[[resources]]\nname = \"R{}\"\ninput = [{:.1}, {:.1}]\noutput = [{:.1}, {:.1}]\n",
            k + 1,
            i.0,
            i.1,
            o.0,
            o.1
        ));
    }
    let cfg = dir.path("cell12.toml");
    std::fs::write(&cfg, text).unwrap_or_else(|e| panic!("write {}: {e}", cfg.display()));
    for seed in ["2", "5", "6"] {
        let out = dir.path(seed);
        let o = run_with_watchdog(
            orchestrator(&run_args(&cfg, &out, "inprocess", &["--seed", seed])),
            LIMIT,
        );
        assert_eq!(
            o.status.code(),
            Some(0),
            "seed {seed}: stderr: {}",
            stderr(&o)
        );
        assert_safe(&out, seed);
        let m = summary(&out)["min_floor_margin_m"].as_f64().unwrap_or(-1.0);
        assert!(m >= 0.0, "seed {seed}: floor margin {m}");
    }
}
