//! Agents on other hosts: where each agent runs (`[[hosts]]`). The run split
//! over hosts through zenoh (feature `net`) is `engines::hosts`: `serve` is
//! `orchestrator host --listen` (a host that runs the agents placed on it),
//! `link` the orchestrator's side of it (ARCHITECTURE.md, "Hosts").
//!
//! ```toml
//! [[hosts]]
//! name = "server"                  # the first: orchestrator, supervisor, every agent not placed elsewhere
//! [[hosts]]
//! name = "agv-b"
//! endpoint = "tcp/192.0.2.7:7448"  # where `orchestrator host --listen` listens
//! agents = "6-10"                  # A6..A10; or "round-robin", or "rest"
//! ```
//!
//! Placement: agents named in a list go to that host; the others go in turn
//! to the hosts that say `round-robin`, or, when none does, to the first.

use serde::Deserialize;
use shared_types::MAX_AGENTS;

use crate::check::Check;

/// `[[hosts]]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawHost {
    pub name: String,
    #[serde(default)]
    pub endpoint: Option<String>,
    #[serde(default)]
    pub agents: Option<String>,
}

/// Which agents a host runs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum HostAgents {
    /// Those no other host takes (the first host's default).
    Rest,
    /// Every k-th of those not named in a list, over the round-robin hosts.
    RoundRobin,
    /// These agents (0-based; written 1-based as in the reports, `"1-5,9"`).
    List(Vec<usize>),
}

/// A validated host.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HostSpec {
    pub name: String,
    /// zenoh endpoint: where this host listens (`tcp/HOST:PORT`); the first
    /// host's is optional (the orchestrator connects to the others).
    pub endpoint: Option<String>,
    pub agents: HostAgents,
}

/// The most hosts of a run.
pub const MAX_HOSTS: usize = 16;

/// `"1-5,9"` as 0-based agent indexes.
fn parse_list(s: &str) -> Result<Vec<usize>, String> {
    let mut out = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let one = |t: &str| -> Result<usize, String> {
            let t = t.trim().trim_start_matches(['A', 'a']);
            match t.parse::<usize>() {
                Ok(v) if (1..=MAX_AGENTS).contains(&v) => Ok(v - 1),
                Ok(v) if v > MAX_AGENTS => Err(format!(
                    "{part:?}: agent {v} is beyond the largest fleet ({MAX_AGENTS} agents)"
                )),
                _ => Err(format!("{part:?} is not an agent number (1-based, as A1)")),
            }
        };
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (one(a)?, one(b)?);
                if a > b {
                    return Err(format!("{part:?} is an empty range"));
                }
                out.extend(a..=b);
            }
            None => out.push(one(part)?),
        }
    }
    if out.is_empty() {
        return Err("names no agent".into());
    }
    Ok(out)
}

/// A host name: 1 to 32 letters, digits or `-`.
pub fn check_name(name: &str) -> Result<(), String> {
    let ok = !name.is_empty()
        && name.len() <= 32
        && name
            .chars()
            .all(|ch| ch.is_ascii_alphanumeric() || ch == '-');
    if ok {
        Ok(())
    } else {
        Err("1 to 32 letters, digits or '-'".into())
    }
}

/// A zenoh endpoint this build speaks: `tcp/HOST:PORT`.
pub fn check_endpoint(ep: &str) -> Result<(), String> {
    let rest = ep
        .strip_prefix("tcp/")
        .ok_or_else(|| format!("{ep:?}: only tcp/HOST:PORT endpoints are built in"))?;
    match rest.rsplit_once(':') {
        Some((h, p)) if !h.is_empty() && p.parse::<u16>().is_ok_and(|p| p > 0) => Ok(()),
        _ => Err(format!("{ep:?}: expected tcp/HOST:PORT")),
    }
}

/// Checks `[[hosts]]`.
pub(crate) fn check(raw: &[RawHost], c: &mut Check) -> Vec<HostSpec> {
    if raw.len() > MAX_HOSTS {
        c.err("hosts", format!("{} hosts, at most {MAX_HOSTS}", raw.len()));
    }
    let mut out = Vec::with_capacity(raw.len());
    for (k, h) in raw.iter().enumerate() {
        let at = |f: &str| format!("hosts[{k}].{f}");
        if let Err(e) = check_name(&h.name) {
            c.err(at("name"), format!("{:?}: {e}", h.name));
        }
        if raw[..k].iter().any(|o| o.name == h.name) {
            c.err(at("name"), format!("{:?} is given twice", h.name));
        }
        match &h.endpoint {
            Some(ep) => {
                if let Err(e) = check_endpoint(ep) {
                    c.err(at("endpoint"), e);
                }
            }
            None if k > 0 => c.err(
                at("endpoint"),
                "missing: where `orchestrator host --listen` listens on that host (tcp/HOST:PORT)",
            ),
            None => {}
        }
        let agents = match h.agents.as_deref().map(str::trim) {
            None | Some("rest") => HostAgents::Rest,
            Some("round-robin") => HostAgents::RoundRobin,
            Some(list) => match parse_list(list) {
                Ok(v) => HostAgents::List(v),
                Err(e) => {
                    c.err(at("agents"), e);
                    HostAgents::Rest
                }
            },
        };
        if k > 0 && agents == HostAgents::Rest {
            c.err(
                at("agents"),
                "only the first host takes the rest: give a list (\"6-10\") or \"round-robin\"",
            );
        }
        out.push(HostSpec {
            name: h.name.clone(),
            endpoint: h.endpoint.clone(),
            agents,
        });
    }
    if out.len() == 1 {
        c.err(
            "hosts",
            "one host is the default: give at least two, or no [[hosts]]",
        );
    }
    out
}

/// The host of every agent of a fleet of `n` (index into `hosts`), or what
/// is wrong with the placement for this fleet.
pub fn place(hosts: &[HostSpec], n: usize) -> Result<Vec<u8>, String> {
    let mut at: Vec<Option<u8>> = vec![None; n];
    for (k, h) in hosts.iter().enumerate() {
        if let HostAgents::List(list) = &h.agents {
            for &i in list {
                match at.get_mut(i) {
                    None => {
                        return Err(format!(
                            "hosts[{k}].agents: A{} is beyond the fleet of {n} agents",
                            i + 1
                        ))
                    }
                    Some(Some(o)) => {
                        return Err(format!(
                            "hosts[{k}].agents: A{} is placed on {} already",
                            i + 1,
                            hosts[*o as usize].name
                        ))
                    }
                    Some(slot) => *slot = Some(k as u8),
                }
            }
        }
    }
    let rr: Vec<u8> = (0..hosts.len())
        .filter(|&k| hosts[k].agents == HostAgents::RoundRobin)
        .map(|k| k as u8)
        .collect();
    let mut turn = 0;
    for slot in at.iter_mut().filter(|s| s.is_none()) {
        *slot = Some(if rr.is_empty() {
            0
        } else {
            turn += 1;
            rr[(turn - 1) % rr.len()]
        });
    }
    let placed: Vec<u8> = at.into_iter().map(|s| s.unwrap_or(0)).collect();
    for (k, h) in hosts.iter().enumerate().skip(1) {
        if !placed.contains(&(k as u8)) {
            return Err(format!(
                "hosts[{k}] ({}) runs no agent of the fleet of {n}",
                h.name
            ));
        }
    }
    Ok(placed)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn host(name: &str, agents: HostAgents) -> HostSpec {
        HostSpec {
            name: name.into(),
            endpoint: Some("tcp/127.0.0.1:7448".into()),
            agents,
        }
    }

    /// Ranges are bounded by the largest fleet before anything is
    /// allocated (issue 32: `1-10000000000` allocated 80 GB, the largest
    /// `u64` overflowed).
    #[test]
    fn agent_lists_stop_at_the_largest_fleet() {
        assert_eq!(parse_list("1-3,A5").ok(), Some(vec![0, 1, 2, 4]));
        assert_eq!(parse_list("1-256").map(|v| v.len()).ok(), Some(256));
        for bad in [
            "1-257",
            "1-10000000000",
            "1-18446744073709551615",
            "999999999999999999999",
        ] {
            let e = parse_list(bad).expect_err(bad);
            assert!(e.contains(bad), "{bad}: {e}");
        }
    }

    #[test]
    fn lists_round_robin_and_the_rest_place_every_agent_once() {
        let hs = [
            host("a", HostAgents::Rest),
            host("b", HostAgents::List(vec![0, 4])),
        ];
        assert_eq!(place(&hs, 5), Ok(vec![1, 0, 0, 0, 1]));
        let hs = [
            host("a", HostAgents::RoundRobin),
            host("b", HostAgents::RoundRobin),
            host("c", HostAgents::List(vec![1])),
        ];
        assert_eq!(place(&hs, 5), Ok(vec![0, 2, 1, 0, 1]));
        assert!(place(&hs, 1)
            .expect_err("A2 is beyond")
            .contains("A2 is beyond"));
        let hs = [
            host("a", HostAgents::Rest),
            host("b", HostAgents::RoundRobin),
        ];
        // Round-robin over b alone: b takes everyone not listed.
        assert_eq!(place(&hs, 3), Ok(vec![1, 1, 1]));
    }

    #[test]
    fn bad_hosts_are_named_with_their_field_and_value() {
        let with = |hosts: &str| {
            let text = format!("{}\n{hosts}", crate::config::DEFAULT_CONFIG);
            match crate::config::parse(&text, "t") {
                Ok(_) => String::new(),
                Err(e) => e.to_string(),
            }
        };
        let ok = "[[hosts]]\nname = \"a\"\n[[hosts]]\nname = \"b\"\nendpoint = \"tcp/10.0.0.2:7448\"\nagents = \"1-3\"\n";
        assert_eq!(with(ok), "");
        let e = with("[[hosts]]\nname = \"a\"\n");
        assert!(e.contains("hosts: one host is the default"), "{e}");
        let e = with(&ok.replace("tcp/10.0.0.2:7448", "udp/x:1"));
        assert!(e.contains("hosts[1].endpoint: \"udp/x:1\""), "{e}");
        let e = with(&ok.replace("\"1-3\"", "\"3-1\""));
        assert!(
            e.contains("hosts[1].agents: \"3-1\" is an empty range"),
            "{e}"
        );
        let e = with(&ok.replace("name = \"b\"", "name = \"a\""));
        assert!(e.contains("hosts[1].name: \"a\" is given twice"), "{e}");
        let e = with(&ok.replace("agents = \"1-3\"\n", ""));
        assert!(
            e.contains("hosts[1].agents: only the first host takes the rest"),
            "{e}"
        );
        let e = with(&ok.replace("endpoint = \"tcp/10.0.0.2:7448\"\n", ""));
        assert!(e.contains("hosts[1].endpoint: missing"), "{e}");
        let e = with(&ok.replace("name = \"b\"", "name = \"b c\""));
        assert!(e.contains("hosts[1].name: \"b c\""), "{e}");
    }

    #[test]
    fn agent_lists_are_one_based_ranges() {
        assert_eq!(parse_list("1-3, 9"), Ok(vec![0, 1, 2, 8]));
        assert_eq!(parse_list("A2"), Ok(vec![1]));
        assert!(parse_list("0").is_err());
        assert!(parse_list("5-2").is_err());
        assert!(parse_list("").is_err());
        assert!(check_endpoint("tcp/127.0.0.1:7448").is_ok());
        assert!(check_endpoint("udp/127.0.0.1:7448").is_err());
        assert!(check_endpoint("tcp/127.0.0.1").is_err());
    }
}
