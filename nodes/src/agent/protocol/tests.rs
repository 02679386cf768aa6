//! The agent protocol on scripted message sequences, without processes: each
//! pump of the scripted link delivers the next step of the script through the
//! same gatekeepers as the real link; an empty step is a wait that times out
//! (the fake clock moves on by the timeout); the end of the script is a stop.

use std::collections::VecDeque;

use shared_types::Vec2;
use wire::msg::{AgentMsgKind, CommandKind};
use wire::node::Gatekeeper;

use super::*;
use crate::testkit::{self, advance, batch, command, plan, tick};

#[allow(clippy::large_enum_variant)] // test scripts: clarity over size
enum In {
    Cmd(Box<FleetCommand>),
    Setup(Box<Setup>),
    Batch(Box<DirectiveBatch>),
    /// A message on agent `.0`'s plan service.
    Plan(usize, AgentMsg),
}

struct Script {
    steps: VecDeque<Vec<In>>,
    sent: Vec<(AgentMsg, String)>,
    cmd: Gatekeeper,
    setup: Gatekeeper,
    batch: Gatekeeper,
    plans: Vec<Gatekeeper>,
}

impl Script {
    fn new(n: usize, steps: Vec<Vec<In>>) -> Self {
        Self {
            steps: steps.into(),
            sent: Vec::new(),
            cmd: Gatekeeper::new(None),
            setup: Gatekeeper::new(None),
            batch: Gatekeeper::new(None),
            plans: (0..n)
                .map(|j| Gatekeeper::new(Some(AgentId(j as u16))))
                .collect(),
        }
    }
}

impl Link for &mut Script {
    fn pump(&mut self, timeout: Duration, mail: &mut Mailbox) -> Result<(), Leave> {
        let Some(step) = self.steps.pop_front() else {
            return Err(Leave::Stop);
        };
        if step.is_empty() {
            advance(timeout.as_nanos() as u64);
        }
        let (size, inv) = (mail.size, &mut 0u64);
        for m in step {
            match m {
                In::Cmd(c) if self.cmd.admit(&*c, size, inv) => mail.on_command(&c, 1),
                In::Setup(s) if self.setup.admit(&*s, size, inv) => mail.on_setup(&s),
                In::Batch(b) if self.batch.admit(&*b, size, inv) => mail.on_batch(&b, 1),
                In::Plan(j, m) if self.plans[j].admit(&m, size, inv) => mail.on_plan(j, &m, 1),
                _ => {}
            }
        }
        mail.invalid += *inv;
        Ok(())
    }

    fn drain_plans(&mut self, _: &mut Mailbox) {}

    fn publish(&mut self, m: AgentMsg, wake: Wake<'_>) -> Result<(), IpcError> {
        self.sent.push((m, format!("{wake:?}")));
        Ok(())
    }

    fn clock(&self) -> fn() -> u64 {
        testkit::now
    }
}

/// Runs agent `me` of `n` on the script; what it sent.
fn drive(me: u16, n: usize, steps: Vec<Vec<In>>) -> (Leave, Vec<(AgentMsg, String)>) {
    let mut s = Script::new(n, steps);
    let leave = run(&mut s, AgentId(me), n).expect("the scripted link never fails");
    (leave, s.sent)
}

fn kinds(sent: &[(AgentMsg, String)]) -> Vec<(AgentMsgKind, u64)> {
    sent.iter()
        .map(|(m, _)| (m.msg().expect("a kind the agent sends"), m.cycle))
        .collect()
}

fn finals(sent: &[(AgentMsg, String)]) -> Vec<AgentMsg> {
    sent.iter()
        .map(|(m, _)| *m)
        .filter(|m| m.msg() == Ok(AgentMsgKind::Final))
        .collect()
}

use AgentMsgKind::{Configured, Final, Presumed, Ready, State};

#[test]
fn a_lockstep_update_sends_state_presumed_then_final() {
    let (leave, sent) = drive(
        0,
        2,
        vec![
            vec![In::Setup(testkit::setup(2))],
            vec![In::Cmd(Box::new(tick(0, &[0], None)))],
            vec![In::Batch(batch(0, &[&[], &[0]]))],
        ],
    );
    assert_eq!(leave, Leave::Stop);
    assert_eq!(
        kinds(&sent),
        vec![
            (Ready, 0),
            (Configured, 0),
            (State, 0),
            (Presumed, 0),
            (Final, 0)
        ]
    );
    // The presumed trajectory wakes agent 1, whose hp list holds agent 0.
    assert_eq!(sent[3].1, "Agents([AgentId(1)])");
    assert_eq!(sent[4].1, "Orchestrator");
    let f = finals(&sent)[0];
    assert_eq!((f.has_trajectory, f.report.has_report), (1, 1));
    assert_eq!(f.report.stopped, 0, "a free path passes the safety gate");
    assert!(
        f.state.position.dist(Vec2::new(2.0, 10.0)) > 0.1,
        "it moved"
    );
    assert_eq!(f.state.cycle, 1);
}

#[test]
fn it_waits_for_its_neighbours_presumed_and_plans_against_it() {
    // Agent 1 has agent 0 above it; 0's presumed comes one step later.
    let presumed = {
        let mut m = plan(Presumed, 0, 0);
        m.has_trajectory = 1;
        m.trajectory = shared_types::Trajectory::hold(Vec2::new(2.0, 10.0), 0.0);
        m
    };
    let (_, sent) = drive(
        1,
        2,
        vec![
            vec![In::Setup(testkit::setup(2))],
            vec![In::Cmd(Box::new(tick(0, &[1], None)))],
            vec![In::Batch(batch(0, &[&[], &[0]]))],
            vec![In::Plan(0, presumed)],
        ],
    );
    let f = finals(&sent);
    assert_eq!(f.len(), 1, "the final comes after the neighbour's presumed");
    assert_eq!(f[0].report.neighbours, 1);
    // Without the neighbour's presumed, lockstep waits: no final.
    let (_, sent) = drive(
        1,
        2,
        vec![
            vec![In::Setup(testkit::setup(2))],
            vec![In::Cmd(Box::new(tick(0, &[1], None)))],
            vec![In::Batch(batch(0, &[&[], &[0]]))],
        ],
    );
    assert!(finals(&sent).is_empty());
}

#[test]
fn a_lost_neighbour_is_not_waited_for() {
    let (_, sent) = drive(
        1,
        2,
        vec![
            vec![In::Setup(testkit::setup(2))],
            vec![In::Cmd(Box::new(tick(0, &[1], None)))],
            vec![In::Batch(batch(0, &[&[], &[0]]))],
            vec![In::Cmd(Box::new(command(
                CommandKind::Lost,
                &[(0, Vec2::new(2.0, 10.0))],
            )))],
        ],
    );
    let f = finals(&sent);
    assert_eq!(f.len(), 1);
    assert_eq!(f[0].report.neighbours, 0);
}

#[test]
fn a_newer_tick_supersedes_the_update_and_the_agent_stops_for_it() {
    let far = Some((10_000_000_000, 20_000_000_000));
    let (_, sent) = drive(
        0,
        2,
        vec![
            vec![In::Setup(testkit::setup(2))],
            vec![In::Cmd(Box::new(tick(0, &[0], far)))],
            // No batch for update 0: update 1's tick comes first.
            vec![In::Cmd(Box::new(tick(1, &[], far)))],
            vec![In::Batch(batch(1, &[&[], &[]]))],
        ],
    );
    let f = finals(&sent);
    assert_eq!(f.len(), 2, "{:?}", kinds(&sent));
    assert_eq!(
        (f[0].cycle, f[0].report.stopped, f[0].report.missed_step1),
        (0, 1, 1)
    );
    // It stopped where it was released: update 1 starts from there.
    assert_eq!(f[0].state.position, Vec2::new(2.0, 10.0));
    assert_eq!((f[1].cycle, f[1].report.missed_step1), (1, 0));
}

#[test]
fn a_directive_missing_at_the_step1_deadline_is_a_miss() {
    let (_, sent) = drive(
        0,
        2,
        vec![
            vec![In::Setup(testkit::setup(2))],
            vec![In::Cmd(Box::new(tick(
                0,
                &[0],
                Some((50_000_000, 80_000_000)),
            )))],
            vec![],
            vec![],
        ],
    );
    let f = finals(&sent);
    assert_eq!(f.len(), 1);
    let r = f[0].report;
    assert_eq!((r.stopped, r.missed_step1, r.missed_step2), (1, 1, 0));
    assert_eq!(f[0].trajectory.end(), Vec2::new(2.0, 10.0), "a stop");
}

#[test]
fn garbage_and_replays_are_dropped_counted_and_never_run() {
    let garbage = FleetCommand {
        kind: 99,
        ..Default::default()
    };
    // A message on agent 1's service claiming to be agent 0's.
    let forged = plan(Presumed, 0, 0);
    let (_, sent) = drive(
        0,
        2,
        vec![
            vec![In::Setup(testkit::setup(2))],
            vec![
                In::Cmd(Box::new(tick(0, &[0], None))),
                In::Cmd(Box::new(garbage)),
            ],
            vec![In::Plan(1, forged), In::Cmd(Box::new(tick(0, &[0], None)))],
            vec![In::Batch(batch(0, &[&[], &[]]))],
        ],
    );
    assert_eq!(
        kinds(&sent).iter().filter(|(k, _)| *k == State).count(),
        1,
        "the replayed tick did not run update 0 twice"
    );
    let f = finals(&sent);
    assert_eq!(f.len(), 1);
    assert_eq!(f[0].report.invalid_messages, 3);
}

#[test]
fn a_stop_before_the_setup_leaves_at_once() {
    let (leave, sent) = drive(
        0,
        2,
        vec![vec![In::Cmd(Box::new(command(CommandKind::Stop, &[])))]],
    );
    assert_eq!(leave, Leave::Stop);
    assert_eq!(kinds(&sent), vec![(Ready, 0)]);
}
