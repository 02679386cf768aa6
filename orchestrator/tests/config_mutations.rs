//! Every key of every shipped config, mutated: each mutation is refused by
//! validation with the key's path, or the scenario runs to its end (in-process,
//! a short copy of it) without a panic. The values are the ones that crashed or
//! hung the fleet before (issue 10): zero, negative, tiny, huge, non-finite,
//! beyond 32 and 64 bits, empty, a flag-like string, the wrong type, points of
//! the wrong length.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use orchestrator::config::{self, Scenario};
use orchestrator::inprocess::InProcess;
use orchestrator::run::{self, Silent};
use orchestrator::specs;

const CONFIGS: [&str; 5] = [
    "navigation-4",
    "performance",
    "obstacles",
    "proof-of-concept",
    "faults",
];

/// The bad values tried on every key (TOML literals).
const VALUES: [&str; 17] = [
    "0",
    "-1",
    "1e-300",
    "1e308",
    "-1e308",
    "nan",
    "inf",
    "4294967295",
    "200000000",
    "99999999999999999999",
    "\"\"",
    "\"-\"",
    "true",
    "[]",
    "[1.0, 2.0, 3.0]",
    "[1.0]",
    "{}",
];

/// Every leaf of a TOML value: its dotted path (as validation names it) and a
/// setter for a copy of the document.
fn leaves(v: &toml::Value, path: String, out: &mut Vec<String>) {
    match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                leaves(x, p, out);
            }
        }
        toml::Value::Array(a) if a.iter().all(|x| x.is_table()) && !a.is_empty() => {
            for (i, x) in a.iter().enumerate() {
                leaves(x, format!("{path}[{i}]"), out);
            }
        }
        _ => out.push(path),
    }
}

/// The value at a dotted path with indices, mutably.
fn at<'a>(v: &'a mut toml::Value, path: &str) -> Option<&'a mut toml::Value> {
    let mut cur = v;
    for part in path.split('.') {
        let (key, idx) = match part.split_once('[') {
            Some((k, rest)) => (k, rest.trim_end_matches(']').parse::<usize>().ok()),
            None => (part, None),
        };
        cur = cur.as_table_mut()?.get_mut(key)?;
        if let Some(i) = idx {
            cur = cur.as_array_mut()?.get_mut(i)?;
        }
    }
    Some(cur)
}

/// The shipped config, shortened so that an accepted mutation runs fast: at
/// most 3 random agents and 8 s of simulated time.
fn base(name: &str) -> toml::Value {
    let path = format!("{}/../configs/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let mut v: toml::Value = toml::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"));
    if let Some(t) = at(&mut v, "scenario.time_limit_s") {
        *t = toml::Value::Float(8.0);
    }
    if let Some(a) = at(&mut v, "random.agents") {
        *a = toml::Value::Integer(3);
    }
    v
}

/// Longest a short accepted scenario may take before it counts as a hang.
const HANG: Duration = Duration::from_secs(120);

/// Plays a scenario in-process to its end, in a thread; a panic, an error or
/// no end within [`HANG`] is a failure.
fn plays(sc: &Scenario) -> Result<(), String> {
    let sc = sc.clone();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let fleet = specs::fleet(&sc, sc.seed);
        let stop = AtomicBool::new(false);
        let r = catch_unwind(AssertUnwindSafe(|| {
            let mut eng = InProcess::new(&sc, &fleet, sc.seed);
            run::play(&sc, &fleet, &mut eng, &stop, &mut Silent).map(|_| ())
        }));
        let _ = tx.send(match r {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => Err(format!("{e:#}")),
            Err(p) => Err(p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .map(|m| format!("panic: {m}"))
                .unwrap_or_else(|| "panic".into())),
        });
    });
    rx.recv_timeout(HANG)
        .unwrap_or_else(|_| Err(format!("no end within {HANG:?}")))
}

/// The key path as validation reports it: `agents[0].start` for a key of an
/// array of tables, the table for a missing section.
fn names_key(errors: &str, path: &str) -> bool {
    let top = path.split(['.', '[']).next().unwrap_or(path);
    errors.contains(path) || errors.contains(top)
}

#[test]
fn every_mutation_is_refused_with_its_path_or_runs_to_the_end() {
    let (mut refused, mut accepted) = (0, 0);
    let mut failures = Vec::new();
    for name in CONFIGS {
        let doc = base(name);
        let mut keys = Vec::new();
        leaves(&doc, String::new(), &mut keys);
        for key in &keys {
            for lit in VALUES {
                let mut v = doc.clone();
                let Ok(new) = toml::from_str::<toml::Value>(&format!("x = {lit}")) else {
                    // `99999999999999999999` is refused by the TOML parser
                    // itself: written into the text below instead.
                    continue;
                };
                let Some(slot) = at(&mut v, key) else {
                    continue;
                };
                *slot = new["x"].clone();
                let text = toml::to_string(&v).unwrap_or_default();
                let case = format!("{name}: {key} = {lit}");
                match config::parse(&text, &case) {
                    Err(e) => {
                        refused += 1;
                        let msg = e.to_string();
                        if !names_key(&msg, key) {
                            failures.push(format!("{case}: refused without its path: {msg}"));
                        }
                    }
                    Ok(sc) => {
                        accepted += 1;
                        if let Err(e) = plays(&sc) {
                            failures.push(format!("{case}: accepted, then: {e}"));
                        }
                    }
                }
            }
        }
    }
    eprintln!("{refused} mutations refused, {accepted} accepted and played");
    assert!(refused > 500, "only {refused} mutations were refused");
    assert!(accepted > 20, "only {accepted} mutations were played");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn an_integer_beyond_64_bits_is_refused_with_its_key() {
    for (key, table) in [("seed", "scenario"), ("control_points", "planning")] {
        let path = format!("{}/../configs/performance.toml", env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        let bad: String = text
            .lines()
            .map(|l| {
                if l.trim_start().starts_with(&format!("{key} =")) {
                    format!("{key} = 99999999999999999999")
                } else {
                    l.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join("\n");
        let e = config::parse(&bad, "big").expect_err("refused");
        assert!(e.to_string().contains(&format!("{table}.{key}")), "{e}");
    }
}

/// A config that leaves `planning.switch_margin_s` out gets the default
/// hysteresis, 0.5 s (docs/liveness.md, "Hysteresis on resource changes");
/// one that writes it keeps its value (scenario D: 1 s).
#[test]
fn the_switch_margin_is_on_by_default() {
    let parse = |name: &str| {
        let path = format!("{}/../configs/{name}.toml", env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        config::parse(&text, &path).unwrap_or_else(|e| panic!("{path}: {e}"))
    };
    let text = std::fs::read_to_string(format!(
        "{}/../configs/performance.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap_or_default();
    assert!(!text.contains("switch_margin_s"));
    assert_eq!(parse("performance").params.switch_margin_s, 0.5);
    assert_eq!(parse("proof-of-concept").params.switch_margin_s, 1.0);
}
