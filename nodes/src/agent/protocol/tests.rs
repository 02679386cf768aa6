//! The agent protocol on scripted message sequences, without processes
//! (`testkit::Script`).

use shared_types::Vec2;
use wire::msg::{AgentMsgKind, CommandKind};

use super::*;
use crate::testkit::{self, batch, command, plan, tick, In, Script};

/// What the agent published, and whom it woke; its pokes (`true`: an answer).
#[derive(Default)]
struct Sent(Vec<(AgentMsg, String)>, Vec<(AgentId, bool)>);

impl Publish for &mut Sent {
    fn publish(&mut self, m: AgentMsg, wake: Wake<'_>) -> Result<(), IpcError> {
        self.0.push((m, format!("{wake:?}")));
        Ok(())
    }

    fn poke(&mut self, peer: AgentId, answer: bool) -> Result<(), IpcError> {
        self.1.push((peer, answer));
        Ok(())
    }
}

/// Runs agent `me` of `n` on the script; what it sent.
fn drive(me: u16, n: usize, steps: Vec<Vec<In>>) -> (Leave, Vec<(AgentMsg, String)>) {
    let (mut rx, mut tx) = (Script::new(n, steps), Sent::default());
    let leave = run(&mut rx, &mut tx, AgentId(me), n).expect("the scripted link never fails");
    (leave, tx.0)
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

use AgentMsgKind::{Configured, Final, Presumed};

#[test]
fn a_lockstep_update_sends_presumed_then_final() {
    let (leave, sent) = drive(
        0,
        2,
        vec![
            vec![In::Setup(testkit::setup(2))],
            vec![In::Cmd(tick(0, &[0], None))],
            vec![In::Batch(batch(0, &[&[], &[0]]))],
        ],
    );
    assert_eq!(leave, Leave::Stop);
    assert_eq!(
        kinds(&sent),
        vec![(Configured, 0), (Presumed, 0), (Final, 0)]
    );
    // The presumed trajectory wakes agent 1, whose hp list holds agent 0.
    assert_eq!(sent[1].1, "Agents([AgentId(1)])");
    assert_eq!(sent[2].1, "Orchestrator");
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
            vec![In::Cmd(tick(0, &[1], None))],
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
            vec![In::Cmd(tick(0, &[1], None))],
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
            vec![In::Cmd(tick(0, &[1], None))],
            vec![In::Batch(batch(0, &[&[], &[0]]))],
            vec![In::Cmd(command(
                CommandKind::Lost,
                &[(0, Vec2::new(2.0, 10.0))],
            ))],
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
            vec![In::Cmd(tick(0, &[0], far))],
            // No batch for update 0: update 1's tick comes first.
            vec![In::Cmd(tick(1, &[0], far))],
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
            vec![In::Cmd(tick(0, &[0], Some((50_000_000, 80_000_000))))],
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
            vec![In::Cmd(tick(0, &[0], None)), In::Cmd(garbage)],
            vec![In::Plan(1, forged), In::Cmd(tick(0, &[0], None))],
            vec![In::Batch(batch(0, &[&[], &[]]))],
        ],
    );
    assert_eq!(
        kinds(&sent).iter().filter(|(k, _)| *k == Presumed).count(),
        1,
        "the replayed tick did not run update 0 twice"
    );
    let f = finals(&sent);
    assert_eq!(f.len(), 1);
    assert_eq!(f[0].report.invalid_messages, 3);
}

#[test]
fn a_stop_before_the_setup_leaves_at_once() {
    let (leave, sent) = drive(0, 2, vec![vec![In::Cmd(command(CommandKind::Stop, &[]))]]);
    assert_eq!(leave, Leave::Stop);
    assert!(kinds(&sent).is_empty(), "nothing sent before the setup");
}

#[test]
fn a_final_not_executed_is_taken_back() {
    // Update 0: agent 0 moves off its start. The orchestrator did not execute
    // that final (it came after the period): update 1's tick records the agent
    // where it was, and it plans from there, not from where it believed.
    let start = Vec2::new(2.0, 10.0);
    let (_, sent) = drive(
        0,
        1,
        vec![
            vec![In::Setup(testkit::setup(1))],
            vec![In::Cmd(tick(0, &[0], None))],
            vec![In::Batch(batch(0, &[&[]]))],
            vec![In::Cmd(tick(1, &[0], None))],
            vec![In::Batch(batch(1, &[&[]]))],
        ],
    );
    let f = finals(&sent);
    assert_eq!(f.len(), 2);
    assert!(
        f[0].state.position.dist(start) > 0.1,
        "it believed it moved"
    );
    assert!(f[1].trajectory.position(0.5).dist(start) < 1e-9);
    assert_eq!(f[1].report.stopped, 0, "and plans on from there");
}

#[test]
fn a_release_comes_with_the_tick_that_says_so() {
    // Off the floor at update 0 (no plan, no report); navigating at update 1
    // although it never saw a release list: the recorded state says so.
    let (_, sent) = drive(
        0,
        1,
        vec![
            vec![In::Setup(testkit::setup(1))],
            vec![In::Cmd(tick(0, &[], None))],
            vec![In::Batch(batch(0, &[&[]]))],
            vec![In::Cmd(tick(1, &[0], None))],
            vec![In::Batch(batch(1, &[&[]]))],
        ],
    );
    let f = finals(&sent);
    assert_eq!(f.len(), 2);
    assert_eq!((f[0].has_trajectory, f[0].report.has_report), (0, 0));
    assert_eq!((f[1].has_trajectory, f[1].report.has_report), (1, 1));
}

/// Four agents 3 m apart: agent 0 subscribes at the setup to the agents
/// within `r_com + 2 v_max T_c + d_safe` (7.5 m: agents 1 and 2), not agent 3
/// at 9 m. When a directive names agent 3 in its hp list, it subscribes then
/// and pokes it (agent 3 may have published already); a poke it receives is
/// answered after the wait.
#[test]
fn a_far_neighbour_is_subscribed_to_late_and_poked() {
    let radius = peers_radius_m(&shared_types::PlanningParams::default());
    assert!(
        (6.0..9.0).contains(&radius),
        "the test's geometry: {radius}"
    );
    let steps = vec![
        vec![In::Setup(testkit::setup(4))],
        vec![In::Cmd(tick(0, &[0], None))],
        vec![In::Batch(batch(0, &[&[3], &[], &[], &[]])), In::Poke(2)],
        vec![In::Plan(3, plan(AgentMsgKind::Presumed, 3, 0))],
    ];
    let (mut rx, mut tx) = (Script::new(4, steps), Sent::default());
    let leave = run(&mut rx, &mut tx, AgentId(0), 4).expect("the scripted link never fails");
    assert_eq!(leave, Leave::Stop);
    assert_eq!(rx.subscribed, vec![AgentId(1), AgentId(2), AgentId(3)]);
    // The poke that came with the batch is answered after that wait, before
    // the directive is read.
    assert_eq!(tx.1, vec![(AgentId(2), true), (AgentId(3), false)]);
    assert_eq!(
        kinds(&tx.0),
        vec![(Configured, 0), (Presumed, 0), (Final, 0)]
    );
}

#[test]
fn near_is_within_the_radius_and_never_oneself() {
    let at = |x| Vec2::new(x, 0.0);
    let all = [
        (AgentId(0), at(0.0)),
        (AgentId(1), at(2.0)),
        (AgentId(2), at(5.0)),
    ];
    let got: Vec<AgentId> = near(AgentId(0), at(0.0), all.iter().copied(), 2.0).collect();
    assert_eq!(got, vec![AgentId(1)]);
}
