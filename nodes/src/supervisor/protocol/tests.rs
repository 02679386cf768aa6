//! The supervisor protocol on scripted message sequences, without processes
//! (`testkit::Script`).

use wire::msg::{boxed_zeroed, CommandKind};

use super::*;
use crate::testkit::{self, command, plan, tick, In, Script};

/// Every batch published, and whether it woke the agents.
#[derive(Default)]
struct Batches(Vec<(Box<DirectiveBatch>, bool)>);

impl PublishBatch for &mut Batches {
    fn publish(
        &mut self,
        fill: &mut dyn FnMut(&mut DirectiveBatch),
        wake_agents: bool,
    ) -> Result<(), IpcError> {
        let mut b: Box<DirectiveBatch> = boxed_zeroed();
        fill(&mut b);
        self.0.push((b, wake_agents));
        Ok(())
    }
}

fn drive(n: usize, steps: Vec<Vec<In>>) -> Vec<(Box<DirectiveBatch>, bool)> {
    let (mut rx, mut tx) = (Script::new(n, steps), Batches::default());
    let leave = run(&mut rx, &mut tx, n).expect("the scripted link never fails");
    assert_eq!(leave, Leave::Stop);
    tx.0
}

/// The batches of directives published (not the ready / configured headers).
fn batches(sent: &[(Box<DirectiveBatch>, bool)]) -> Vec<&DirectiveBatch> {
    sent.iter()
        .filter(|(b, _)| b.batch() == Ok(BatchKind::Directives))
        .map(|(b, _)| &**b)
        .collect()
}

/// The state of agent `a` at update `cycle`, where its spec starts it.
fn state(a: u16, cycle: u64, active: bool) -> AgentMsg {
    let setup = testkit::setup(2);
    let mut m = plan(AgentMsgKind::State, a, cycle);
    m.state = AgentState::initial(&setup.specs.as_slice()[a as usize]);
    m.state.cycle = cycle;
    m.state.active = active as u8;
    m
}

#[test]
fn every_state_in_one_batch_out_to_everybody() {
    let sent = drive(
        2,
        vec![
            vec![In::Setup(testkit::setup(2))],
            vec![In::Cmd(tick(0, &[0, 1], None))],
            vec![In::Plan(0, state(0, 0, true))],
            vec![In::Plan(1, state(1, 0, true))],
        ],
    );
    let kinds: Vec<_> = sent.iter().map(|(b, w)| (b.batch(), *w)).collect();
    assert_eq!(
        kinds,
        vec![
            (Ok(BatchKind::Ready), false),
            (Ok(BatchKind::Configured), false),
            (Ok(BatchKind::Directives), true)
        ]
    );
    let b = batches(&sent)[0];
    assert_eq!((b.cycle, b.directives.len()), (0, 2));
    assert!(b.directives.iter().all(|d| d.active == 1));
    assert!(b.state_latency_ns[..2].iter().all(|&l| l > 0));
}

#[test]
fn a_superseded_update_is_skipped() {
    let sent = drive(
        2,
        vec![
            vec![In::Setup(testkit::setup(2))],
            vec![In::Cmd(tick(0, &[0, 1], None))],
            vec![In::Plan(0, state(0, 0, true))],
            vec![In::Cmd(tick(1, &[], None))],
            vec![
                In::Plan(0, state(0, 1, true)),
                In::Plan(1, state(1, 1, true)),
            ],
        ],
    );
    let b = batches(&sent);
    assert_eq!(b.len(), 1);
    assert_eq!(b[0].cycle, 1);
}

#[test]
fn a_lost_agent_rests_where_the_orchestrator_says() {
    let at = shared_types::Vec2::new(7.0, 7.0);
    let mut t = tick(0, &[0, 1], None);
    t.lost.push(AgentId(1));
    t.lost_at[1] = at;
    let sent = drive(
        2,
        vec![
            vec![In::Setup(testkit::setup(2))],
            vec![In::Cmd(t)],
            // Only agent 0 reports: the lost one is not waited for.
            vec![In::Plan(0, state(0, 0, true))],
        ],
    );
    let b = batches(&sent)[0];
    assert_eq!(b.lost.len(), 1);
    assert_eq!(
        (b.lost.as_slice()[0].agent, b.lost.as_slice()[0].position),
        (AgentId(1), at)
    );
    assert_eq!(
        b.directives.as_slice()[1].active,
        0,
        "no more directives for it"
    );
}

#[test]
fn a_dead_node_is_found_while_waiting_and_stops_the_wait() {
    let mut s = Script::new(
        2,
        vec![
            vec![In::Setup(testkit::setup(2))],
            vec![In::Cmd(tick(0, &[0, 1], None))],
            vec![In::Plan(0, state(0, 0, true))],
        ],
    );
    s.dead = vec![AgentId(1)];
    // Lockstep waits for agent 1's state until the liveness check (every
    // LIVENESS_EVERY on the link's clock) finds its node dead; each empty step
    // is one wait that times out.
    for _ in 0..3 {
        s.steps.push_back(Vec::new());
    }
    let mut tx = Batches::default();
    let leave = run(&mut s, &mut tx, 2).expect("the scripted link never fails");
    assert_eq!(leave, Leave::Stop);
    let b = batches(&tx.0);
    assert_eq!(b.len(), 1, "the update went on without the dead agent");
    assert_eq!(b[0].lost.len(), 1);
}

#[test]
fn garbage_is_counted_in_the_next_batch() {
    let mut wrong_cycle = state(1, 0, true);
    wrong_cycle.state.cycle = 5;
    let sent = drive(
        2,
        vec![
            vec![In::Setup(testkit::setup(2))],
            vec![
                In::Cmd(tick(0, &[0, 1], None)),
                In::Cmd(FleetCommand {
                    kind: 42,
                    ..Default::default()
                }),
            ],
            vec![In::Plan(0, state(0, 0, true)), In::Plan(1, wrong_cycle)],
            // Agent 0's state on agent 1's service: a forgery.
            vec![In::Plan(1, state(0, 0, true))],
            vec![In::Plan(1, state(1, 0, true))],
        ],
    );
    let b = batches(&sent)[0];
    assert_eq!(b.invalid_messages, 3);
}

#[test]
fn a_silent_agent_stands_where_its_last_final_put_it() {
    let setup = testkit::setup(2);
    let mut known: Vec<AgentState> = setup.specs.iter().map(AgentState::initial).collect();
    let mut mail = Mailbox::new(2);
    let mut f = plan(AgentMsgKind::Final, 1, 0);
    f.report.has_report = 1;
    f.state = known[1];
    f.state.cycle = 1;
    f.state.position = shared_types::Vec2::new(9.0, 9.0);
    f.state.velocity = shared_types::Vec2::new(1.0, 0.0);
    mail.plan(1, &f, 1);
    mail.plan(0, &state(0, 1, true), 1);
    let p = place(&mut known, &mail, 1);
    assert_eq!(p.states[1].position, shared_types::Vec2::new(9.0, 9.0));
    assert_eq!(p.states[1].velocity, shared_types::Vec2::ZERO, "it stopped");
    assert_eq!((p.latency_ns[0] > 0, p.latency_ns[1]), (true, 0));
    assert!(p.lost.is_empty());
    // Lost: it rests where the orchestrator says, and is listed.
    let mut lost = command(CommandKind::Lost, &[(1, shared_types::Vec2::new(3.0, 3.0))]);
    lost.cycle = 1;
    mail.command(&lost, 1);
    let p = place(&mut known, &mail, 1);
    assert_eq!(p.lost.len(), 1);
    assert_eq!(p.states[1].position, shared_types::Vec2::new(3.0, 3.0));
    assert_eq!(p.states[1].active, 0);
}
