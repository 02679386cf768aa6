//! The run log (`run.bin`) and `orchestrator replay`: the re-check from the
//! exact splines agrees with the run, the CSVs and figures drawn from the log
//! are the run's, a cut or corrupted log is read up to its last whole record,
//! the Python reader of docs/runlog.md reads it, and bad input exits 2.

use std::path::Path;

use tests::{
    orchestrator, run_args, run_with_watchdog, stderr, stdout, summary, with_prefix, Scratch, LIMIT,
};

/// Runs `config` with `flags` into `out` (exit 0 or 3 expected).
fn run(config: &Path, out: &Path, engine: &str, flags: &[&str]) {
    let o = run_with_watchdog(orchestrator(&run_args(config, out, engine, flags)), LIMIT);
    assert!(
        matches!(o.status.code(), Some(0) | Some(3)),
        "{}",
        stderr(&o)
    );
}

fn replay(target: &Path, check: bool) -> (Option<i32>, String, String) {
    let mut args = vec!["replay", target.to_str().unwrap_or_default()];
    if check {
        args.push("--check");
    }
    let o = run_with_watchdog(orchestrator(&args), LIMIT);
    (o.status.code(), stdout(&o), stderr(&o))
}

/// The least separation a replay printed, m.
fn replayed_separation(text: &str) -> f64 {
    text.split("min separation ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(f64::NAN)
}

/// 25 agents (in-process) and scenario A (processes): `replay --check` agrees
/// with the run's summary (min separation within 1 mm, the same collisions).
#[test]
fn replay_agrees_with_the_run() {
    let dir = Scratch::new("replay");
    let perf = tests::config("performance.toml");
    let out = dir.path("perf25");
    run(&perf, &out, "inprocess", &["--agents", "25", "--seed", "3"]);
    let (code, text, err) = replay(&out, true);
    assert_eq!(code, Some(0), "{text}{err}");
    assert!(text.contains("the re-check agrees"), "{text}");
    let s = summary(&out);
    let said = s["min_separation_m"].as_f64().unwrap_or(f64::NAN);
    assert!(
        (replayed_separation(&text) - said).abs() <= 1e-3,
        "{text} / {said}"
    );
    assert!(
        text.contains(&format!(", {} collisions", s["collisions"])),
        "{text}"
    );
    // A summary that says otherwise is caught: exit 6.
    let mut wrong = s.clone();
    wrong["min_separation_m"] = serde_json::json!(said + 0.01);
    std::fs::write(out.join("summary.json"), wrong.to_string())
        .unwrap_or_else(|e| panic!("write: {e}"));
    let (code, text, _) = replay(&out, true);
    assert_eq!(code, Some(6), "{text}");
    assert!(text.contains("DISAGREES"), "{text}");

    let prefix = "agvtlog_";
    let pdir = Scratch::new(prefix);
    let nav4 = with_prefix(&pdir, "navigation-4.toml", prefix);
    let out = pdir.path("nav4");
    run(&nav4, &out, "processes", &[]);
    let (code, text, err) = replay(&out, true);
    assert_eq!(code, Some(0), "{text}{err}");
    // Drawn again from the log alone: the run's CSVs and figures, byte for byte.
    for f in [
        "timings.csv",
        "cycles.csv",
        "trajectories.csv",
        "trajectories.svg",
        "step_times.svg",
    ] {
        let a = std::fs::read(out.join(f)).unwrap_or_default();
        let b = std::fs::read(out.join("replay").join(f)).unwrap_or_default();
        assert!(
            !a.is_empty() && a == b,
            "{f} differs when drawn from the log"
        );
    }
    tests::assert_clean(prefix);
}

/// A log cut in its last record, and one with a corrupted byte: read up to the
/// last whole record before the damage, and said where it stopped.
#[test]
fn a_damaged_log_is_read_to_its_last_whole_record() {
    let dir = Scratch::new("cutlog");
    let out = dir.path("run");
    run(&tests::config("navigation-4.toml"), &out, "inprocess", &[]);
    let bytes = std::fs::read(out.join("run.bin")).unwrap_or_default();
    assert!(bytes.len() > 1000);
    let (_, whole, _) = replay(&out.join("run.bin"), false);
    let count = |t: &str| -> usize {
        t.split("read ")
            .nth(1)
            .and_then(|t| t.split(' ').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or(usize::MAX)
    };
    let n = count(&whole);
    for (name, damaged) in [
        ("cut", bytes[..bytes.len() - 40].to_vec()),
        ("flipped", {
            let mut b = bytes.clone();
            let k = b.len() / 2;
            b[k] ^= 0x55;
            b
        }),
    ] {
        let path = dir.path(&format!("{name}.bin"));
        std::fs::write(&path, &damaged).unwrap_or_else(|e| panic!("write: {e}"));
        let (code, text, err) = replay(&path, false);
        assert_eq!(code, Some(0), "{name}: {text}{err}");
        assert!(text.contains("stopped at byte"), "{name}: {text}");
        assert!(count(&text) < n + 1, "{name}: {text}");
    }
    // The end record alone was cut: every update is still there.
    let (_, text, _) = replay(&dir.path("cut.bin"), false);
    assert_eq!(count(&text), n, "{text}");
}

/// The Python reader of docs/runlog.md prints the run's minimum separation.
#[test]
fn the_python_reader_reads_the_log() {
    let dir = Scratch::new("pylog");
    let out = dir.path("run");
    run(&tests::config("obstacles.toml"), &out, "inprocess", &[]);
    let o = run_with_watchdog(
        {
            let mut c = std::process::Command::new("python3");
            c.arg(tests::root().join("scripts/runlog.py")).arg(&out);
            c
        },
        LIMIT,
    );
    assert_eq!(
        o.status.code(),
        Some(0),
        "python3 scripts/runlog.py (install python3 if it is missing): {}",
        stderr(&o)
    );
    let text = stdout(&o);
    let got: f64 = text
        .split("min_separation_m ")
        .nth(1)
        .and_then(|t| t.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(f64::NAN);
    let said = summary(&out)["min_separation_m"]
        .as_f64()
        .unwrap_or(f64::NAN);
    assert!((got - said).abs() <= 1e-3, "{text} / {said}");
}

/// `--no-log` writes no run.bin; replay of a directory without a log, or of a
/// file that is not one, exits 2 saying so.
#[test]
fn replay_refuses_what_is_not_a_log() {
    let dir = Scratch::new("nolog");
    let out = dir.path("run");
    run(
        &tests::config("navigation-4.toml"),
        &out,
        "inprocess",
        &["--no-log"],
    );
    assert!(!out.join("run.bin").exists());
    let (code, _, err) = replay(&out, false);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("run.bin"), "{err}");
    let (code, _, err) = replay(&out.join("summary.json"), false);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("not a run log"), "{err}");
}

/// Writes `records` as a run log at `path` (the writer the runs use).
fn write_log(
    path: &Path,
    log: &orchestrator::runlog::Log,
    spoil: impl Fn(&mut orchestrator::runlog::Log),
) {
    use orchestrator::runlog::{Record, Writer};
    let mut l = log.clone();
    spoil(&mut l);
    let mut w = Writer::create(path, l.header.clone()).unwrap_or_else(|e| panic!("{e:#}"));
    for u in &l.updates {
        w.append(&Record::Update(Box::new(u.clone())));
    }
    if let Some(e) = l.end.clone() {
        assert_eq!(w.finish(e), None);
    }
}

/// The first agent report of `l`.
fn first_agent(l: &mut orchestrator::runlog::Log) -> &mut orchestrator::runlog::AgentRec {
    l.updates
        .iter_mut()
        .find_map(|u| u.agents.first_mut())
        .unwrap_or_else(|| panic!("a log with an agent report"))
}

/// A log that decodes but is not the run's own, and files that are not
/// logs at all, are refused before anything is drawn: exit 2 with the
/// reason, never a panic, an abort or a hang (issue 32). A killed run's log
/// without summary.json is judged on its own (exit 0 when safe).
#[test]
fn replay_refuses_a_forged_log_and_judges_a_killed_one_alone() {
    let dir = Scratch::new("forged");
    let out = dir.path("run");
    run(&tests::config("navigation-4.toml"), &out, "inprocess", &[]);
    let log = orchestrator::runlog::read(&out.join("run.bin")).unwrap_or_else(|e| panic!("{e:#}"));
    type Spoil = fn(&mut orchestrator::runlog::Log);
    let cases: [(&str, Spoil, &str); 6] = [
        ("dsafe", |l| l.header.d_safe_m = f64::NAN, "d_safe_m NaN"),
        ("tc", |l| l.header.t_c_s = 1e300, "t_c_s 1e300"),
        (
            "agent0",
            |l| l.header.specs[0].agent = 0,
            "specs[0].agent is 0",
        ),
        (
            "span",
            |l| first_agent(l).executed = Some([0.0, 1e9]),
            "not within its period",
        ),
        (
            "resource",
            |l| first_agent(l).resource = 199,
            "resource 199",
        ),
        (
            "config",
            |l| l.header.config_toml = "[scenario".into(),
            "its config",
        ),
    ];
    for (name, spoil, why) in cases {
        let d = dir.path(name);
        std::fs::create_dir_all(&d).unwrap_or_else(|e| panic!("{e}"));
        write_log(&d.join("run.bin"), &log, spoil);
        let (code, text, err) = replay(&d, true);
        assert_eq!(code, Some(2), "{name}: {text}{err}");
        assert!(
            err.contains("not a valid run log") && err.contains(why),
            "{name}: {err}"
        );
    }
    // Not a regular file: a FIFO would block a reader for ever.
    let fifo = dir.path("fifo");
    std::fs::create_dir_all(&fifo).unwrap_or_else(|e| panic!("{e}"));
    let made = std::process::Command::new("mkfifo")
        .arg(fifo.join("run.bin"))
        .status()
        .is_ok_and(|s| s.success());
    assert!(made, "mkfifo");
    let (code, _, err) = replay(&fifo, true);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("a FIFO"), "{err}");
    // A killed run: the log without its end and without summary.json.
    let killed = dir.path("killed");
    std::fs::create_dir_all(&killed).unwrap_or_else(|e| panic!("{e}"));
    write_log(&killed.join("run.bin"), &log, |l| {
        l.updates.truncate(3);
        l.end = None;
    });
    let (code, text, err) = replay(&killed, true);
    assert_eq!(code, Some(0), "{text}{err}");
    assert!(text.contains("nothing to compare with"), "{text}");
}

/// A headless Chromium (scripts/test-deps.sh installs the distribution's):
/// a missing one fails the test, which never skips.
fn chromium() -> String {
    ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find(|b| {
            std::process::Command::new("sh")
                .args(["-c", &format!("command -v {b}")])
                .output()
                .is_ok_and(|o| o.status.success())
        })
        .map(str::to_string)
        .unwrap_or_else(|| panic!("no headless Chromium: run scripts/test-deps.sh (as root)"))
}

/// replay.html in a real headless Chromium: at a few times, the agents it draws
/// are those on the floor in the log, where the log's exact splines put them
/// (within 1 mm); no request leaves the file (its Content Security Policy
/// blocks any, and none was blocked); no address of another place is in it.
#[test]
fn replay_html_draws_the_log_in_a_browser() {
    let dir = Scratch::new("html");
    let out = dir.path("run");
    let perf = tests::config("performance.toml");
    run(
        &perf,
        &out,
        "inprocess",
        &["--agents", "25", "--seed", "1", "--replay"],
    );
    let page = out.join("replay.html");
    let html = std::fs::read_to_string(&page).unwrap_or_default();
    for far in ["http://", "https://", "src=", "href="] {
        assert!(!html.contains(far), "replay.html contains {far}");
    }
    let times = [3.0, 10.25, 20.5];
    let url = format!(
        "file://{}?probe={}",
        page.display(),
        times.map(|t| t.to_string()).join(",")
    );
    // The DOM (the page with its data, ~0.4 MB) goes to a file: a pipe
    // nobody reads before the exit would fill and stall the browser.
    let dom_path = dir.path("dom.html");
    let file = std::fs::File::create(&dom_path).unwrap_or_else(|e| panic!("create: {e}"));
    let mut child = std::process::Command::new(chromium())
        .args(["--headless", "--no-sandbox", "--disable-gpu", "--dump-dom"])
        .arg(&url)
        .stdout(file)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("chromium: {e}"));
    let (code, _) = tests::wait_child(&mut child, LIMIT);
    assert_eq!(code, Some(0), "chromium");
    let dom = std::fs::read_to_string(&dom_path).unwrap_or_default();
    let probe = dom
        .split("<pre id=\"probe\" style=\"display:none\">")
        .nth(1)
        .and_then(|t| t.split("</pre>").next())
        .unwrap_or_default();
    let got: serde_json::Value =
        serde_json::from_str(probe).unwrap_or_else(|e| panic!("no probe in the page ({e})"));
    assert_eq!(got["violations"], serde_json::json!([]), "blocked requests");
    let log = orchestrator::runlog::read(&out.join("run.bin")).unwrap_or_else(|e| panic!("{e:#}"));
    for (k, &t) in times.iter().enumerate() {
        let u = log
            .updates
            .iter()
            .rev()
            .find(|u| u.tau_s <= t + 1e-9)
            .unwrap_or_else(|| panic!("no update at {t}"));
        let mut want: Vec<(u64, f64, f64)> = u
            .agents
            .iter()
            .filter(|a| {
                a.executed
                    .is_some_and(|[f, e]| t >= f - 1e-9 && t <= e + 1e-9)
            })
            .filter_map(|a| {
                let q = a.final_trajectory.trajectory()?.position(t);
                Some((u64::from(a.agent), q.x, q.y))
            })
            .chain(u.resting.iter().map(|&(a, q)| (u64::from(a), q[0], q[1])))
            .collect();
        want.sort_by_key(|w| w.0);
        let drawn = got["times"][k]["agents"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        let mut drawn: Vec<(u64, f64, f64)> = drawn
            .iter()
            .map(|a| {
                let f = |i: usize| a[i].as_f64().unwrap_or(f64::NAN);
                (a[0].as_u64().unwrap_or(0), f(1), f(2))
            })
            .collect();
        drawn.sort_by_key(|d| d.0);
        assert!(!want.is_empty(), "nobody on the floor at {t}");
        assert_eq!(
            drawn.iter().map(|d| d.0).collect::<Vec<_>>(),
            want.iter().map(|w| w.0).collect::<Vec<_>>(),
            "agents drawn at {t}"
        );
        for (d, w) in drawn.iter().zip(&want) {
            let off = (d.1 - w.1).hypot(d.2 - w.2);
            assert!(off <= 1e-3, "A{} at {t}: drawn {d:?}, log {w:?}", d.0);
        }
    }
}
