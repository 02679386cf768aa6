//! Agents on other hosts (feature `net`), without root: two iceoryx2 domains
//! on this machine (the orchestrator's and the one `orchestrator host`
//! creates, each with its own prefix and root) joined by the zenoh transport
//! over 127.0.0.1. The same trajectories as one host; a host that dies loses
//! exactly its agents; nothing left behind. No test asserts a timing.
#![cfg(feature = "net")]

use std::os::unix::process::CommandExt;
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

/// 10 agents, seed 5, realtime, with `limit` (`scenario.time_limit_s=S`).
fn realtime(limit: &'static str) -> [&'static str; 8] {
    [
        "--agents", "10", "--seed", "5", "--clock", "realtime", "--set", limit,
    ]
}

/// The agents a run lost (1-based), in order.
fn failed(s: &serde_json::Value) -> Vec<u64> {
    s["failed_agents"]
        .as_array()
        .map(|v| v.iter().filter_map(|f| f["agent"].as_u64()).collect())
        .unwrap_or_default()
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
    let flags = realtime("scenario.time_limit_s=20");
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
    assert_eq!(failed(&s), vec![2, 4, 6, 8, 10], "{}", s["failed_agents"]);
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

/// `scripts/netns-hosts.sh ARGS`.
fn netns(args: &[&str]) -> std::process::Output {
    Command::new(tests::root().join("scripts/netns-hosts.sh"))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("netns-hosts.sh {args:?}: {e}"))
}

fn netns_ok(args: &[&str]) {
    let o = netns(args);
    assert!(
        o.status.success(),
        "netns-hosts.sh {args:?}: {}",
        stderr(&o)
    );
}

/// `orchestrator ARGS` on emulated host `h` (its network namespace, its own
/// /dev/shm).
fn on_host(h: &str, args: &[&str]) -> Command {
    let mut c = Command::new(tests::root().join("scripts/netns-hosts.sh"));
    c.args(["exec", h]).arg(bin("orchestrator")).args(args);
    c.current_dir(tests::root());
    c
}

/// Two emulated hosts (network namespaces joined by a veth pair, each with
/// its own /dev/shm): the same digest as one host; with a Wi-Fi-like link
/// (netem 5 ms +- 2 ms, 1 % loss; where the kernel has no netem, the relay of
/// scripts/wifi-relay.py) a realtime run completes and reports the remote
/// latencies and the verdict; cutting host b's link mid-run
/// loses exactly its agents. Needs root: `.ci/run` runs it in its own step
/// (`--ignored`).
#[test]
#[ignore = "needs root (network namespaces): cargo test -p tests --test hosts -- --ignored"]
fn emulated_hosts_over_a_real_link() {
    let prefix = "agvtn_";
    let dir = Scratch::new(prefix);
    let _ = netns(&["down"]);
    netns_ok(&["up"]);
    let mut b = on_host(
        "b",
        &["host", "--listen", "tcp/10.77.0.2:7448", "--name", "b"],
    )
    .stdout(Stdio::null())
    .stderr(Stdio::null())
    .spawn()
    .unwrap_or_else(|e| panic!("host b: {e}"));
    let p = with_prefix(&dir, "performance.toml", prefix);
    let mut text = std::fs::read_to_string(&p).unwrap_or_default();
    text.push_str(
        "\n[[hosts]]\nname = \"a\"\n\n[[hosts]]\nname = \"b\"\nendpoint = \"tcp/10.77.0.2:7448\"\nagents = \"2,4,6,8,10\"\n",
    );
    let split = dir.path("split.toml");
    std::fs::write(&split, text).unwrap_or_else(|e| panic!("write: {e}"));
    let lockstep = ["--agents", "10", "--seed", "5", "--clock", "lockstep"];
    let one = dir.path("one");
    let o = run_with_watchdog(
        orchestrator(&run_args(&p, &one, "processes", &lockstep)),
        LIMIT,
    );
    assert!(
        matches!(o.status.code(), Some(0) | Some(3)),
        "{}",
        stderr(&o)
    );
    let two = dir.path("two");
    let o = run_with_watchdog(
        on_host("a", &run_args(&split, &two, "processes", &lockstep)),
        LIMIT,
    );
    assert!(
        matches!(o.status.code(), Some(0) | Some(3)),
        "{}",
        stderr(&o)
    );
    assert_eq!(
        digest(&one),
        digest(&two),
        "two emulated hosts plan otherwise than one"
    );

    let realtime = realtime("scenario.time_limit_s=20");
    // The Wi-Fi-like link: netem where the kernel has it, else the relay
    // that shapes what TCP shows of such a link (scripts/wifi-relay.py).
    let netem = netns(&["netem", "5ms", "2ms", "1%"]);
    let (wifi_cfg, mut relay) = if netem.status.success() {
        (split.clone(), None)
    } else {
        eprintln!(
            "netem is not available on this kernel ({}): the Wi-Fi-like run goes through scripts/wifi-relay.py",
            stderr(&netem).trim()
        );
        let relay = Command::new(tests::root().join("scripts/netns-hosts.sh"))
            .args(["exec", "b", "python3"])
            .arg(tests::root().join("scripts/wifi-relay.py"))
            .args(["10.77.0.2:7449", "10.77.0.2:7448"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("relay: {e}"));
        let text = std::fs::read_to_string(&split).unwrap_or_default();
        let via = dir.path("via-relay.toml");
        std::fs::write(&via, text.replace("10.77.0.2:7448", "10.77.0.2:7449"))
            .unwrap_or_else(|e| panic!("write: {e}"));
        std::thread::sleep(Duration::from_millis(500));
        (via, Some(relay))
    };
    let wifi = dir.path("wifi");
    let o = run_with_watchdog(
        on_host("a", &run_args(&wifi_cfg, &wifi, "processes", &realtime)),
        LIMIT,
    );
    if let Some(r) = relay.as_mut() {
        let _ = r.kill();
        let _ = r.wait();
    }
    let _ = netns(&["clear"]);
    // 7: a 10 s limit may end the run before every agent arrived.
    assert!(
        matches!(o.status.code(), Some(0) | Some(3) | Some(5) | Some(7)),
        "exit {:?}: {}",
        o.status.code(),
        stderr(&o)
    );
    let s = summary(&wifi);
    assert_eq!(s["collisions"].as_u64(), Some(0));
    assert_eq!(s["failed_agents"].as_array().map(Vec::len), Some(0));
    assert!(s["latency_remote_us"]["n"].as_u64().unwrap_or(0) > 0);
    assert!(s["network_round_trip_us"]["n"].as_u64().unwrap_or(0) > 0);
    assert!(s["fits_t_c"].is_boolean());

    let cut = dir.path("cut");
    let mut run = on_host("a", &run_args(&split, &cut, "processes", &realtime))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("spawn: {e}"));
    std::thread::sleep(Duration::from_secs(6));
    netns_ok(&["cut"]);
    let (code, err) = tests::wait_child(&mut run, LIMIT);
    netns_ok(&["restore"]);
    assert_eq!(code, Some(4), "stderr: {err}");
    let s = summary(&cut);
    assert_eq!(failed(&s), vec![2, 4, 6, 8, 10], "{}", s["failed_agents"]);
    assert_eq!(s["collisions"].as_u64(), Some(0));
    // Host b found its orchestrator silent and stopped its agents by itself.
    let mut gone = false;
    for _ in 0..200 {
        if tests::live_children(prefix).is_empty() {
            gone = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = b.kill();
    let _ = b.wait();
    netns_ok(&["down"]);
    assert!(
        gone,
        "host b's agents outlived their cut link: {:?}",
        tests::live_children(prefix)
    );
    assert_clean(prefix);
}

#[test]
fn bad_hosts_input_is_refused_before_anything_runs() {
    let prefix = "agvtb_";
    let dir = Scratch::new(prefix);
    // Host b would run A12 of a fleet of 10.
    let split = split_config(&dir, prefix, free_port(), "2,12");
    let out = dir.path("bad");
    let o = run_with_watchdog(
        orchestrator(&run_args(&split, &out, "processes", &["--agents", "10"])),
        LIMIT,
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("hosts[1].agents: A12 is beyond the fleet of 10 agents"),
        "{}",
        stderr(&o)
    );
    assert!(!out.join("summary.json").exists());
    // `check` says the same, and shows a good placement.
    let o = run_with_watchdog(
        orchestrator(&["check", split.to_str().unwrap_or_default()]),
        LIMIT,
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let good = split_config(&dir, prefix, 7448, "2,4");
    let o = run_with_watchdog(
        orchestrator(&["check", good.to_str().unwrap_or_default()]),
        LIMIT,
    );
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(
        tests::stdout(&o).contains("host b (tcp/127.0.0.1:7448): 2 agents: A2 A4"),
        "{}",
        tests::stdout(&o)
    );
    // A host that nobody runs: the start fails naming it, within the timeout.
    let lonely = split_config(&dir, prefix, free_port(), "2");
    let out = dir.path("lonely");
    let o = run_with_watchdog(
        orchestrator(&run_args(
            &lonely,
            &out,
            "processes",
            &["--agents", "3", "--set", "runtime.startup_timeout_s=2"],
        )),
        LIMIT,
    );
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("no answer from host b"),
        "{}",
        stderr(&o)
    );
    for args in [
        &["host", "--listen", "udp/127.0.0.1:1", "--name", "b"][..],
        &["host", "--listen", "tcp/127.0.0.1:7448", "--name", "b c"][..],
    ] {
        let o = run_with_watchdog(orchestrator(args), LIMIT);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains("--"), "{}", stderr(&o));
    }
    assert_clean(prefix);
}

/// Host b's monotonic clock 100,000 s ahead of the orchestrator's (a time
/// namespace): the bridge moves every instant onto the receiver's clock, so
/// host b's agents get deadlines on their own clock and their steps line up
/// with the run in trace.json. Without the move they would sit 1e11 us away.
/// Needs root (time namespaces): `.ci/run` runs it in its own step
/// (`--ignored`).
#[test]
#[ignore = "needs root (time namespaces): cargo test -p tests --test hosts -- --ignored"]
fn a_host_whose_clock_differs_plans_on_the_run_s_time() {
    let prefix = "agvtc_";
    let dir = Scratch::new(prefix);
    let port = free_port();
    let log = std::fs::File::create(dir.path("host-b.log")).unwrap_or_else(|e| panic!("{e}"));
    // Its own process group: unshare waits for its child, and the stop below
    // goes to both.
    let mut b = Command::new("unshare")
        .args(["--time", "--monotonic", "100000", "--fork", "--kill-child"])
        .arg(bin("orchestrator"))
        .args([
            "host",
            "--listen",
            &format!("tcp/127.0.0.1:{port}"),
            "--name",
            "b",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::from(log))
        .process_group(0)
        .spawn()
        .unwrap_or_else(|e| panic!("unshare: {e}"));
    let split = split_config(&dir, prefix, port, "2,4,6,8,10");
    let out = dir.path("clock");
    let flags = realtime("scenario.time_limit_s=10");
    let o = run_with_watchdog(
        orchestrator(&run_args(&split, &out, "processes", &flags)),
        LIMIT,
    );
    let _ = Command::new("kill")
        .args(["-TERM", "--", &format!("-{}", b.id())])
        .status();
    let _ = b.wait();
    // 7: a 10 s limit may end the run before every agent arrived.
    assert!(
        matches!(o.status.code(), Some(0) | Some(3) | Some(5) | Some(7)),
        "exit {:?}: {}",
        o.status.code(),
        stderr(&o)
    );
    let s = summary(&out);
    assert_eq!(s["collisions"].as_u64(), Some(0));
    assert_eq!(s["failed_agents"].as_array().map(Vec::len), Some(0));
    let trace: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("trace.json")).unwrap_or_default())
            .unwrap_or_else(|e| panic!("trace.json: {e}"));
    let steps: Vec<f64> = trace["traceEvents"]
        .as_array()
        .map(|v| {
            v.iter()
                .filter(|e| {
                    e["name"] == "step 1" && e["pid"].as_u64().is_some_and(|p| p % 2 == 0 && p > 2)
                })
                .filter_map(|e| e["ts"].as_f64())
                .collect()
        })
        .unwrap_or_default();
    assert!(!steps.is_empty(), "no step of host b's agents in the trace");
    // Every step of host b's agents within the run's 10 s (plus start-up).
    assert!(
        steps.iter().all(|&ts| (-5e6..60e6).contains(&ts)),
        "host b's steps are not on the run's clock: {:?}",
        &steps[..steps.len().min(5)]
    );
    assert_clean(prefix);
}
