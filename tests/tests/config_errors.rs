//! Bad configs: a clear error naming the field and value, exit code 2, nothing run.
//! One table covers every kind of mistake a hand-written config can hold.

use std::time::Duration;

use tests::{config, orchestrator, run_with_watchdog, stderr, stdout, Scratch, LIMIT};

fn nav4() -> String {
    std::fs::read_to_string(config("navigation-4.toml")).unwrap_or_default()
}

fn perf() -> String {
    std::fs::read_to_string(config("performance.toml")).unwrap_or_default()
}

/// Writes `text` and runs `orchestrator <cmd> file`; returns (exit code, stderr).
fn orchestrate(cmd: &str, text: &str, extra: &[&str]) -> (Option<i32>, String, bool) {
    let dir = Scratch::new("cfg");
    let path = dir.path("bad.toml");
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("write: {e}"));
    let out = dir.path("out");
    let mut args = vec![cmd, path.to_str().unwrap_or_default()];
    if cmd == "run" {
        args.extend([
            "--report-only",
            "--engine",
            "inprocess",
            "--out",
            out.to_str().unwrap_or_default(),
        ]);
    }
    args.extend(extra);
    let o = run_with_watchdog(orchestrator(&args), Duration::from_secs(60));
    (o.status.code(), stderr(&o) + &stdout(&o), out.exists())
}

#[test]
fn config_error_table() {
    let n = nav4();
    let p = perf();
    // (what, config text, expected substrings of the error)
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        (
            "wrong type",
            n.replace("t_c_s = 0.5", "t_c_s = \"fast\""),
            vec!["planning.t_c_s"],
        ),
        (
            "unknown key",
            n.replace("t_c_s = 0.5", "t_c_s = 0.5\nspeed = 3"),
            vec!["planning", "speed"],
        ),
        (
            "missing field",
            n.replace("v_max_mps = 1.5\n", ""),
            vec!["planning", "v_max_mps"],
        ),
        (
            "missing section",
            n.replace("[floor]", "[floorx]"),
            vec!["floor"],
        ),
        (
            "NaN",
            n.replace("d_safe_m = 0.3", "d_safe_m = nan"),
            vec!["planning.d_safe_m", "NaN"],
        ),
        (
            "negative",
            n.replace("d_safe_m = 0.3", "d_safe_m = -1.0"),
            vec!["planning.d_safe_m", "-1"],
        ),
        (
            "zero",
            n.replace("v_max_mps = 1.5", "v_max_mps = 0.0"),
            vec!["planning.v_max_mps", "0"],
        ),
        (
            "T_p <= T_c",
            n.replace("t_p_s = 0.6", "t_p_s = 0.4"),
            vec!["planning.t_p_s", "0.4"],
        ),
        (
            "a scenario name that is a path",
            n.replace("name = \"navigation-4\"", "name = \"../escaped\""),
            vec!["scenario.name", "../escaped", "plain file name"],
        ),
        (
            "a scenario name that is absolute",
            n.replace("name = \"navigation-4\"", "name = \"/tmp/x\""),
            vec!["scenario.name", "/tmp/x"],
        ),
        (
            "a passage upside down",
            n.replace(
                "[floor]",
                "[[passages]]\nmin = [4.0, 6.0]\nmax = [2.0, 8.0]\n\n[floor]",
            ),
            vec!["passages[0].max", "[2, 8]"],
        ),
        (
            "a passage off the floor",
            n.replace(
                "[floor]",
                "[[passages]]\nmin = [4.0, 6.0]\nmax = [40.0, 8.0]\n\n[floor]",
            ),
            vec!["passages[0].max", "40"],
        ),
        (
            "a resource input in a passage",
            n.replace(
                "[floor]",
                "[[passages]]\nmin = [1.0, 0.0]\nmax = [2.0, 4.0]\n\n[floor]",
            ),
            vec!["passages[0]", "resources[0].input"],
        ),
        (
            "too many control points",
            n.replace("control_points = 10", "control_points = 40"),
            vec!["planning.control_points", "40"],
        ),
        (
            "duplicate resource name",
            n.replace("name = \"R3\"", "name = \"R2\""),
            vec!["resources[2].name", "R2"],
        ),
        (
            "resource outside the floor",
            n.replace("input = [8.0, 0.25]", "input = [80.0, 0.25]"),
            vec!["resources[2].input", "80"],
        ),
        (
            "unknown candidate",
            n.replace(
                "candidates = [\"R2\", \"R3\"]",
                "candidates = [\"R2\", \"R9\"]",
            ),
            vec!["agents[3].candidates[1]", "R9"],
        ),
        (
            "starts closer than d_safe",
            n.replace("start = [4.0, 10.0]", "start = [6.1, 11.0]"),
            vec!["agents[3].start", "d_safe"],
        ),
        (
            "resource input on the floor's edge",
            n.replace("input = [8.0, 0.25]", "input = [8.0, -0.9]"),
            vec!["resources[2].input", "floor's edge", "d_safe / 2"],
        ),
        (
            "start on the floor's edge",
            n.replace("start = [4.0, 10.0]", "start = [0.0, 10.0]"),
            vec!["agents[3].start", "0.000 m from the floor's edge"],
        ),
        (
            "due before release",
            n.replace("due_s = 43.0", "due_s = -3.0"),
            vec!["agents[3].due_s", "-3"],
        ),
        (
            "more agents than the message capacity",
            p.replace("agents = 10\n", "agents = 500\n"),
            vec!["random.agents", "500"],
        ),
        (
            "candidate range",
            p.replace("candidates_max = 3", "candidates_max = 9"),
            vec!["random.candidates_min", "9"],
        ),
        (
            "obstacle over a resource",
            n.replace(
                "[[agents]]",
                "[[obstacles]]\ncenter = [5.0, 0.0]\nradius_m = 1.0\n\n[[agents]]",
            ),
            vec!["obstacles[0]", "resources[1].input"],
        ),
        (
            "unknown solver",
            n.replace("kind = \"pso\"", "kind = \"magic\""),
            vec!["solver.kind", "magic"],
        ),
        (
            "bad queue mode",
            n.replace("mode = \"fixed\"", "mode = \"lifo\""),
            vec!["queue.mode", "lifo"],
        ),
        (
            "bad prefix",
            n.replace("[queue]", "[global]\nprefix = \"a/b\"\n\n[queue]"),
            vec!["global.prefix", "a/b"],
        ),
        ("not TOML", "this is [not toml".to_string(), vec!["line 1"]),
    ];
    for (what, text, expect) in &cases {
        let (code, err, _) = orchestrate("check", text, &[]);
        assert_eq!(code, Some(2), "{what}: exit code; output: {err}");
        for e in expect {
            assert!(err.contains(e), "{what}: expected {e:?} in: {err}");
        }
    }
    // Several problems are reported at once.
    let (code, err, _) = orchestrate(
        "check",
        &n.replace("t_p_s = 0.6", "t_p_s = 0.4")
            .replace("d_safe_m = 0.3", "d_safe_m = -1.0"),
        &[],
    );
    assert_eq!(code, Some(2));
    assert!(
        err.contains("planning.t_p_s") && err.contains("planning.d_safe_m"),
        "{err}"
    );
}

#[test]
fn a_bad_config_runs_nothing() {
    let (code, err, produced) =
        orchestrate("run", &nav4().replace("t_c_s = 0.5", "t_c_s = -0.5"), &[]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("planning.t_c_s"));
    assert!(!produced, "a bad config must not produce results");
}

#[test]
fn bad_command_lines_exit_2() {
    // --agents on a scenario with explicit agents.
    let (code, err, _) = orchestrate("run", &nav4(), &["--agents", "7"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--agents") && err.contains('7'), "{err}");
    // Out of range.
    let (code, err, _) = orchestrate("run", &perf(), &["--agents", "0"]);
    assert_eq!(code, Some(2), "{err}");
    // Not a number (clap).
    let (code, _, _) = orchestrate("run", &perf(), &["--agents", "many"]);
    assert_eq!(code, Some(2));
    // Not a file.
    let o = run_with_watchdog(
        orchestrator(&["check", "/nonexistent/agv.toml"]),
        Duration::from_secs(30),
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("/nonexistent/agv.toml"));
}

#[test]
fn a_small_r_com_is_a_warning_not_an_error() {
    let (code, out, _) = orchestrate("check", &nav4(), &[]);
    assert_eq!(code, Some(0), "{out}");
    assert!(
        out.contains("warning") && out.contains("planning.r_com_m"),
        "{out}"
    );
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

/// README's synopsis names every flag of every subcommand's `--help`, and no
/// flag that `--help` does not know.
#[test]
fn the_readme_synopsis_is_the_help() {
    let readme = std::fs::read_to_string(tests::root().join("README.md")).unwrap_or_default();
    let flags = |text: &str| -> std::collections::BTreeSet<String> {
        text.split(|c: char| !(c.is_ascii_alphanumeric() || c == '-'))
            .filter(|w| w.starts_with("--") && w.len() > 2)
            .map(str::to_string)
            .collect()
    };
    for sub in ["run", "sweep", "stress", "capacity", "replay", "check"] {
        let o = run_with_watchdog(orchestrator(&[sub, "--help"]), Duration::from_secs(30));
        assert_eq!(o.status.code(), Some(0), "{sub} --help");
        let mut help = flags(&stdout(&o));
        help.remove("--help");
        // The synopsis block: `orchestrator SUB ...` and its indented lines.
        let start = format!("orchestrator {sub} ");
        let block: String = readme
            .lines()
            .skip_while(|l| !l.starts_with(&start))
            .enumerate()
            .take_while(|(k, l)| *k == 0 || l.starts_with(' '))
            .map(|(_, l)| format!("{l}\n"))
            .collect();
        assert!(!block.is_empty(), "README has no synopsis of {sub}");
        assert_eq!(
            flags(&block),
            help,
            "README synopsis of {sub} against --help"
        );
    }
}

/// `--set` overrides one key, validated like the file: a bad value exits 2
/// naming the key; a good one shows in the run's summary.
#[test]
fn set_overrides_one_key() {
    let (code, err, _) = orchestrate("check", &nav4(), &["--set", "planning.t_c_s=-1"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("planning.t_c_s"), "{err}");
    let (code, err, _) = orchestrate("check", &nav4(), &["--set", "planning.no_such_key=1"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("no_such_key"), "{err}");
    let (code, err, _) = orchestrate("check", &nav4(), &["--set", "planning.t_c_s"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("KEY=VALUE"), "{err}");
    // A key 5,000 levels deep overflowed the stack (issue 32): refused.
    let deep = format!("{}=1", vec!["a"; 5000].join("."));
    let (code, err, _) = orchestrate("check", &nav4(), &["--set", &deep]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("5000 levels deep"), "{err}");
    let dir = Scratch::new("set");
    let out = dir.path("run");
    let out_arg = out.to_str().unwrap_or_default();
    nav4_inprocess(&["--set", "planning.t_c_s=0.4", "--out", out_arg], None);
    let s = tests::summary(&out);
    assert_eq!(s["t_c_ms"], 400.0);
    assert!(
        s["provenance"]["config_toml"]
            .as_str()
            .is_some_and(|t| t.contains("t_c_s = 0.4")),
        "{}",
        s["provenance"]
    );
}

/// An `--out` that holds a symbolic link is refused before anything runs:
/// its target is never written (issue 32: a planted `summary.json` link had
/// its target overwritten, a planted write probe its target truncated).
#[test]
fn an_out_directory_with_a_planted_link_is_refused() {
    let dir = Scratch::new("planted");
    for name in ["summary.json", ".agv-write-probe"] {
        let out = dir.path(&format!("out-{name}"));
        std::fs::create_dir_all(&out).unwrap_or_else(|e| panic!("{e}"));
        let victim = dir.path(&format!("victim-{name}"));
        std::fs::write(&victim, b"keep me").unwrap_or_else(|e| panic!("{e}"));
        std::os::unix::fs::symlink(&victim, out.join(name)).unwrap_or_else(|e| panic!("{e}"));
        let cfg = config("navigation-4.toml");
        let args = [
            "run",
            cfg.to_str().unwrap_or_default(),
            "--engine",
            "inprocess",
            "--out",
            out.to_str().unwrap_or_default(),
        ];
        let o = run_with_watchdog(orchestrator(&args), Duration::from_secs(120));
        assert_eq!(o.status.code(), Some(2), "{name}: {}", stderr(&o));
        assert!(stderr(&o).contains("symbolic link"), "{}", stderr(&o));
        assert_eq!(
            std::fs::read(&victim).unwrap_or_default(),
            b"keep me",
            "{name}"
        );
    }
}

/// An `AGV_BIN_DIR` without the binaries is named in the error (issue 32: it
/// said "spawning supervisor: No such file or directory" without a path).
#[test]
fn a_wrong_bin_dir_is_named() {
    let dir = Scratch::new("bindir");
    let cfg = config("navigation-4.toml");
    let out = dir.path("out");
    let args = [
        "run",
        cfg.to_str().unwrap_or_default(),
        "--engine",
        "processes",
        "--out",
        out.to_str().unwrap_or_default(),
    ];
    let mut cmd = orchestrator(&args);
    cmd.env("AGV_BIN_DIR", "/nonexistent-agv-bins");
    let o = run_with_watchdog(cmd, Duration::from_secs(120));
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("AGV_BIN_DIR=/nonexistent-agv-bins"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists(), "nothing written");
}

/// Without `--out`, two runs with the same arguments leave two result
/// directories, and `results/latest` points at the second.
#[test]
fn results_are_never_overwritten() {
    let dir = Scratch::new("fresh");
    let work = dir.path("work");
    std::fs::create_dir_all(&work).unwrap_or_else(|e| panic!("mkdir: {e}"));
    let seen: Vec<String> = (0..2)
        .map(|_| stdout(&nav4_inprocess(&[], Some(&work))).trim().to_string())
        .collect();
    let base = "results/navigation-4-inprocess-lockstep-pso-n4-s1";
    assert_eq!(
        seen,
        [
            format!("{base}/summary.json"),
            format!("{base}-2/summary.json")
        ]
    );
    for s in &seen {
        assert!(work.join(s).is_file(), "{s}");
    }
    let latest = std::fs::read_link(work.join("results/latest")).unwrap_or_default();
    assert_eq!(
        latest,
        std::path::PathBuf::from("navigation-4-inprocess-lockstep-pso-n4-s1-2")
    );
}

/// `stress --runs 100000` draws each case when it starts: stopped (SIGINT)
/// once its first cases run, it has written only those (issue 32: every
/// case was drawn and written, 495 MB, before the first ran).
#[test]
fn a_long_stress_sweep_draws_its_cases_as_it_goes() {
    let dir = Scratch::new("lazy");
    let out = dir.path("stress");
    let mut child = tests::spawn_orchestrator(&[
        "stress",
        "--runs",
        "100000",
        "--kinds",
        "rows",
        "--processes-share",
        "0",
        "--out",
        out.to_str().unwrap_or_default(),
    ]);
    let cases = out.join("cases");
    let count = || std::fs::read_dir(&cases).map_or(0, |d| d.count());
    let t = std::time::Instant::now();
    while count() == 0 {
        assert!(t.elapsed() < Duration::from_secs(60), "no case started");
        std::thread::sleep(Duration::from_millis(5));
    }
    tests::signal(child.id(), "INT");
    let (code, err) = tests::wait_child(&mut child, Duration::from_secs(120));
    assert_eq!(code, Some(130), "{err}");
    let n = count();
    assert!(
        (1..100).contains(&n),
        "{n} case files for the cases that ran"
    );
}

/// `stress` refuses a sweep it would draw for ever or whose indices wrap,
/// and two sweeps of one seed write to two directories.
#[test]
fn stress_bounds_its_cases_and_never_reuses_a_directory() {
    for (args, key) in [
        (vec!["--runs", "100000000"], "--runs"),
        (
            vec!["--first", "18446744073709551615", "--runs", "2"],
            "--first",
        ),
    ] {
        let mut all = vec!["stress"];
        all.extend(args);
        let o = run_with_watchdog(orchestrator(&all), Duration::from_secs(30));
        assert_eq!(o.status.code(), Some(2), "{all:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(key), "{}", stderr(&o));
    }
    let dir = Scratch::new("stressdir");
    let work = dir.path("work");
    std::fs::create_dir_all(&work).unwrap_or_else(|e| panic!("mkdir: {e}"));
    let one = [
        "stress",
        "--runs",
        "1",
        "--kinds",
        "pillars",
        "--sizes",
        "5",
        "--processes-share",
        "0",
    ];
    for _ in 0..2 {
        let mut c = orchestrator(&one);
        c.current_dir(&work);
        let o = run_with_watchdog(c, LIMIT);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    }
    for d in ["results/stress-s1", "results/stress-s1-2"] {
        assert!(work.join(d).join("stress.json").is_file(), "{d}");
    }
}

/// `run` of scenario A in-process with `--report-only --quiet` and `extra`,
/// in `cwd`; a run that ended (exit 0 or 3).
fn nav4_inprocess(extra: &[&str], cwd: Option<&std::path::Path>) -> std::process::Output {
    let cfg = config("navigation-4.toml");
    let mut args = vec![
        "run",
        cfg.to_str().unwrap_or_default(),
        "--engine",
        "inprocess",
        "--report-only",
        "--quiet",
    ];
    args.extend_from_slice(extra);
    let mut cmd = orchestrator(&args);
    if let Some(d) = cwd {
        cmd.current_dir(d);
    }
    let o = run_with_watchdog(cmd, Duration::from_secs(120));
    assert!(
        matches!(o.status.code(), Some(0) | Some(3)),
        "{args:?}: {}",
        stderr(&o)
    );
    o
}

/// `[runtime]` placement: a core this machine does not give, a priority no
/// policy has, an unknown policy, an empty core list: exit 2 naming each.
#[test]
fn placement_settings_are_checked() {
    for (set, path) in [
        (
            "runtime.cpu_affinity.agents=[0, 4096]",
            "runtime.cpu_affinity.agents[1]",
        ),
        (
            "runtime.cpu_affinity.supervisor=[]",
            "runtime.cpu_affinity.supervisor",
        ),
        (
            "runtime.cpu_affinity.orchestrator=[-1]",
            "runtime.cpu_affinity.orchestrator[0]",
        ),
        ("runtime.realtime_priority=120", "runtime.realtime_priority"),
        (
            "runtime.realtime_policy=\"idle\"",
            "runtime.realtime_policy",
        ),
    ] {
        let (code, err, _) = orchestrate("check", &nav4(), &["--set", set]);
        assert_eq!(code, Some(2), "{set}: {err}");
        assert!(err.contains(&format!("{path}:")), "{set}: {err}");
    }
    let (code, err, _) = orchestrate(
        "check",
        &nav4(),
        &["--set", "runtime.cpu_affinity.agents=[0]"],
    );
    assert_eq!(code, Some(0), "{err}");
}

fn shift() -> String {
    std::fs::read_to_string(config("shift.toml")).unwrap_or_default()
}

#[test]
fn shift_config_errors() {
    let s = shift();
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        (
            "parking on an input",
            s.replacen("    [10.0, 1.5],", "    [3.0, 13.0],", 1),
            vec!["shift.parking[0]", "L1.input", "block"],
        ),
        (
            "parking too close to another",
            s.replacen("    [12.5, 1.5],", "    [11.0, 1.5],", 1),
            vec!["shift.parking[1]", "shift.parking[0]"],
        ),
        (
            "fewer places than agents",
            s.replace("agents = 20", "agents = 30"),
            vec!["shift.parking", "30 agents"],
        ),
        (
            "unknown machine",
            s.replacen("candidates = [\"M1\", \"M5\"]", "candidates = [\"M1\", \"M9\"]", 1),
            vec!["products[0].operations[0].candidates[1]", "M9"],
        ),
        (
            "a station as a machine",
            s.replacen("candidates = [\"M1\", \"M5\"]", "candidates = [\"M1\", \"L1\"]", 1),
            vec!["products[0].operations[0].candidates[1]", "L1"],
        ),
        (
            "bad kind",
            s.replacen("kind = \"load\"", "kind = \"dock\"", 1),
            vec!["resources[0].kind", "dock"],
        ),
        (
            "no release process",
            s.replacen("rate_per_h = 40.0\n", "", 1),
            vec!["products[0]", "rate_per_h", "schedule_s"],
        ),
        (
            "negative rate",
            s.replacen("rate_per_h = 40.0", "rate_per_h = -3.0", 1),
            vec!["products[0].rate_per_h", "-3"],
        ),
        (
            "times do not match",
            s.replacen("opt_s = [40.0, 40.0]", "opt_s = [40.0]", 1),
            vec!["products[0].operations[0].opt_s", "1 times for 2"],
        ),
        (
            "no operations",
            s.replace("[[products.operations]]", "[[products.operation]]"),
            vec!["operation"],
        ),
        (
            "two product types of one name",
            s.replacen("name = \"shaft\"", "name = \"housing\"", 1),
            vec!["products[1].name", "housing", "products[0]"],
        ),
        (
            "a machine named as a parking place",
            s.replace("\"M8\"", "\"P1\""),
            vec!["resources[11].name", "\"P1\"", "shift.parking[0]"],
        ),
        (
            "a breakdown of an unknown resource",
            format!("{s}\n[[breakdowns]]\nresource = \"M42\"\nat_s = 10.0\nfor_s = 5.0\n"),
            vec!["breakdowns[0].resource", "M42"],
        ),
        (
            "a breakdown without a duration",
            format!("{s}\n[[breakdowns]]\nresource = \"M2\"\nat_s = 10.0\nfor_s = 0.0\n"),
            vec!["breakdowns[0].for_s"],
        ),
        (
            "products without a shift",
            format!(
                "{}\n[[products]]\nname = \"x\"\nrate_per_h = 1.0\ndue_allowance_s = 9.0\n[[products.operations]]\ncandidates = [\"R1\"]\n",
                perf()
            ),
            vec!["products", "[shift]"],
        ),
        (
            "a shift with random agents",
            s.replace("[shift]", "[random]\nagents = 3\nrelease_gap_s = 3.0\ncandidates_min = 2\ncandidates_max = 3\nopt_s = [2.0, 5.0]\ninitial_wait_s = [0.0, 5.0]\ndue_slack_s = [10.0, 30.0]\n\n[shift]"),
            vec!["shift", "[random]"],
        ),
    ];
    for (what, text, expect) in &cases {
        let (code, err, _) = orchestrate("check", text, &[]);
        assert_eq!(code, Some(2), "{what}: exit code; output: {err}");
        for e in expect {
            assert!(err.contains(e), "{what}: expected {e:?} in: {err}");
        }
    }
    // The shipped shift is valid, and bad breakdowns on the command line are
    // refused before anything runs.
    let (code, err, _) = orchestrate("check", &s, &[]);
    assert_eq!(code, Some(0), "{err}");
    for (inject, expect) in [
        ("breakdown:resource=M9,at=1,for=2", "M9"),
        ("breakdown:resource=M1,at=soon,for=2", "at"),
        ("breakdown:resource=M1,at=1", "for=S is missing"),
        ("breakdown:resource=P1,at=1,for=2", "parking"),
        ("breakdown:resource=M1,at=1,for=0", "for"),
        ("breakdown:resource=M1,at=1,for=2,x=3", "unknown key"),
        // Bounded as `[[breakdowns]]` are, and no loose syntax (issue 32).
        ("breakdown:resource=M1,at=1e300,for=10", "0..=1000000"),
        ("breakdown:resource=M1,at=1,for=1e7", "0..=1000000"),
        ("breakdown:resource=M1,,at=1,for=2", "empty part"),
    ] {
        let (code, err, produced) = orchestrate("run", &s, &["--inject", inject]);
        assert_eq!(code, Some(2), "{inject}: {err}");
        assert!(
            err.contains(expect),
            "{inject}: expected {expect:?} in {err}"
        );
        assert!(!produced, "{inject}: nothing may run");
    }
    // --agents beyond the parking places.
    let (code, err, _) = orchestrate("run", &s, &["--agents", "25"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("parking"), "{err}");
}

#[test]
fn a_floor_holds_128_obstacles_not_129() {
    // Small discs on a grid in the middle of scenario C's floor (walls are
    // rows of discs): 128 fit the messages, 129 are refused naming the count.
    let grid = |n: usize| -> String {
        (0..n)
            .map(|k| {
                let (x, y) = (
                    8.0 + 0.9 * (k % 16) as f64,
                    21.0 + 0.9 * (k / 16) as f64 - 12.0,
                );
                format!("\n[[obstacles]]\ncenter = [{x:.2}, {y:.2}]\nradius_m = 0.1\n")
            })
            .collect()
    };
    let with = |n: usize| perf().replace("\n[random]", &format!("{}\n[random]", grid(n)));
    let (code, err, _) = orchestrate("check", &with(128), &[]);
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains("128 obstacles"), "{err}");
    let (code, err, _) = orchestrate("check", &with(129), &[]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("obstacles") && err.contains("129"), "{err}");
}
