//! Agents on other hosts (feature `net`), without root: two iceoryx2 domains
//! on this machine (the orchestrator's and the one `orchestrator host`
//! creates, each with its own prefix and root) joined by the zenoh transport
//! over 127.0.0.1. The same trajectories as one host; a host that dies loses
//! exactly its agents; nothing left behind. No test asserts a timing.
#![cfg(feature = "net")]

use std::process::{Child, Command, Stdio};
use std::time::Duration;

use tests::{assert_clean, digest, run_args, with_prefix, LIMIT};
use tests::{bin, orchestrator, run_with_watchdog, stderr, summary, Scratch};

/// A port nobody listens on now (bound and released: a small race, fine here).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or(17448)
}

/// `orchestrator host` for host `name`, listening on 127.0.0.1:`port`.
fn host(name: &str, port: u16, dir: &Scratch) -> Child {
    let log = std::fs::File::create(dir.path(&format!("host-{name}.log")))
        .unwrap_or_else(|e| panic!("host log: {e}"));
    Command::new(bin("orchestrator"))
        .args([
            "host",
            "--listen",
            &format!("tcp/127.0.0.1:{port}"),
            "--name",
            name,
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::from(log))
        .spawn()
        .unwrap_or_else(|e| panic!("spawn host {name}: {e}"))
}

fn stop(mut c: Child) {
    let _ = Command::new("kill")
        .args(["-TERM", &c.id().to_string()])
        .status();
    for _ in 0..200 {
        if matches!(c.try_wait(), Ok(Some(_))) {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = c.kill();
    let _ = c.wait();
}

/// performance.toml with its own prefix, split: host b runs `agents`.
fn split_config(dir: &Scratch, prefix: &str, port: u16, agents: &str) -> std::path::PathBuf {
    let p = with_prefix(dir, "performance.toml", prefix);
    let mut text = std::fs::read_to_string(&p).unwrap_or_default();
    text.push_str(&format!(
        "\n[[hosts]]\nname = \"server\"\n\n[[hosts]]\nname = \"b\"\nendpoint = \"tcp/127.0.0.1:{port}\"\nagents = \"{agents}\"\n"
    ));
    let split = dir.path("split.toml");
    std::fs::write(&split, text).unwrap_or_else(|e| panic!("write: {e}"));
    split
}

#[test]
fn two_domains_joined_by_zenoh_plan_what_one_host_plans() {
    let prefix = "agvth_";
    let dir = Scratch::new(prefix);
    let port = free_port();
    let b = host("b", port, &dir);
    let split = split_config(&dir, prefix, port, "2,4,6,8,10");
    let one = with_prefix(&dir, "performance.toml", prefix);
    let flags = ["--agents", "10", "--seed", "5", "--clock", "lockstep"];
    let mut digests = Vec::new();
    for (cfg, engine, tag) in [
        (&one, "processes", "one"),
        (&split, "processes", "two"),
        (&split, "processes", "again"),
    ] {
        let out = dir.path(tag);
        let o = run_with_watchdog(orchestrator(&run_args(cfg, &out, engine, &flags)), LIMIT);
        assert!(
            matches!(o.status.code(), Some(0) | Some(3)),
            "{tag}: exit {:?}, stderr: {}",
            o.status.code(),
            stderr(&o)
        );
        let s = summary(&out);
        assert_eq!(s["collisions"].as_u64(), Some(0), "{tag}");
        assert_eq!(
            s["failed_agents"].as_array().map(Vec::len),
            Some(0),
            "{tag}"
        );
        digests.push(digest(&out));
    }
    stop(b);
    assert!(!digests[0].is_empty());
    assert_eq!(digests[0], digests[1], "two hosts plan otherwise than one");
    assert_eq!(digests[1], digests[2], "a host's second run differs");
    assert_clean(prefix);
}

#[test]
fn a_host_that_dies_mid_run_loses_exactly_its_agents() {
    let prefix = "agvtk_";
    let dir = Scratch::new(prefix);
    let port = free_port();
    let b = host("b", port, &dir);
    let split = split_config(&dir, prefix, port, "2,4,6,8,10");
    let out = dir.path("killed");
    let flags = [
        "--agents",
        "10",
        "--seed",
        "5",
        "--clock",
        "realtime",
        "--set",
        "scenario.time_limit_s=20",
    ];
    let mut run = orchestrator(&run_args(&split, &out, "processes", &flags));
    let mut run = run
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("spawn: {e}"));
    // Mid-run (the run lasts its simulated time, at most 20 s): the whole host
    // goes, its bridge and its agents (they follow their parent).
    std::thread::sleep(Duration::from_secs(6));
    let mut b = b;
    let _ = b.kill();
    let _ = b.wait();
    let (code, err) = tests::wait_child(&mut run, LIMIT);
    assert_eq!(code, Some(4), "stderr: {err}");
    let s = summary(&out);
    let failed: Vec<u64> = s["failed_agents"]
        .as_array()
        .map(|v| v.iter().filter_map(|f| f["agent"].as_u64()).collect())
        .unwrap_or_default();
    assert_eq!(failed, vec![2, 4, 6, 8, 10], "{}", s["failed_agents"]);
    assert_eq!(s["collisions"].as_u64(), Some(0));
    // The survivors planned on to the end (lost agents rest where they were,
    // in everyone's way: not every survivor may reach its resource).
    let cycles = s["cycles"].as_u64().unwrap_or(0);
    assert!(cycles >= 30, "the run ended early: {cycles} updates");
    assert!(
        s["completed"].as_u64().unwrap_or(0) >= 1,
        "{}",
        s["completed"]
    );
    // A host started again cleans what the killed one left, and serves.
    let b = host("b", port, &dir);
    let again = dir.path("again");
    let lockstep = ["--agents", "10", "--seed", "5", "--clock", "lockstep"];
    let o = run_with_watchdog(
        orchestrator(&run_args(&split, &again, "processes", &lockstep)),
        LIMIT,
    );
    assert!(
        matches!(o.status.code(), Some(0) | Some(3)),
        "{}",
        stderr(&o)
    );
    stop(b);
    assert_clean(prefix);
}
