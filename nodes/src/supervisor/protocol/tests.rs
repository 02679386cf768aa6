//! The supervisor protocol on scripted message sequences, without processes
//! (`testkit::Script`).

use wire::msg::boxed_zeroed;

use super::*;
use shared_types::Vec2;

use crate::testkit::{self, tick, In, Script};

/// Every batch published, and whether it woke the agents.
#[derive(Default)]
struct Batches(Vec<(Box<DirectiveBatch>, bool)>);

impl PublishBatch for &mut Batches {
    fn publish(
        &mut self,
        fill: &mut dyn FnMut(&mut DirectiveBatch),
        wake: &[AgentId],
    ) -> Result<(), IpcError> {
        let mut b: Box<DirectiveBatch> = boxed_zeroed();
        fill(&mut b);
        self.0.push((b, !wake.is_empty()));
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

#[test]
fn a_tick_gives_one_batch_out_to_everybody_at_once() {
    // No agent says anything: the tick carries every state.
    let sent = drive(
        2,
        vec![
            vec![In::Setup(testkit::setup(2))],
            vec![In::Cmd(tick(0, &[0, 1], None))],
        ],
    );
    let kinds: Vec<_> = sent.iter().map(|(b, w)| (b.batch(), *w)).collect();
    assert_eq!(
        kinds,
        vec![
            (Ok(BatchKind::Configured), false),
            (Ok(BatchKind::Directives), true)
        ]
    );
    let b = batches(&sent)[0];
    assert_eq!((b.cycle, b.directives.len()), (0, 2));
    assert!(b.directives.iter().all(|d| d.active == 1));
}

#[test]
fn a_just_released_agent_is_a_body_at_once() {
    // Agent 1 enters 1.5 m from agent 0 (within stopping reach): agent 0 keeps
    // d_safe from where it stands from this very update, whatever agent 1
    // itself has said or not (the case of a collision under load).
    let mut t = tick(0, &[0, 1], None);
    t.states[1].position = Vec2::new(3.5, 10.0);
    let sent = drive(
        2,
        vec![vec![In::Setup(testkit::setup(2))], vec![In::Cmd(t)]],
    );
    let b = batches(&sent)[0];
    let d0 = &b.directives.as_slice()[0];
    assert_eq!(d0.bodies.as_slice(), &[Vec2::new(3.5, 10.0)]);
}

#[test]
fn a_superseded_update_is_skipped() {
    let sent = drive(
        2,
        vec![
            vec![In::Setup(testkit::setup(2))],
            vec![
                In::Cmd(tick(0, &[0, 1], None)),
                In::Cmd(tick(1, &[0, 1], None)),
            ],
        ],
    );
    let b = batches(&sent);
    assert_eq!(b.len(), 1);
    assert_eq!(b[0].cycle, 1);
}

#[test]
fn a_lost_agent_rests_where_the_orchestrator_says() {
    let at = Vec2::new(7.0, 7.0);
    let mut t = tick(0, &[0, 1], None);
    t.lost.push(AgentId(1));
    t.states[1].position = at;
    let sent = drive(
        2,
        vec![vec![In::Setup(testkit::setup(2))], vec![In::Cmd(t)]],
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
fn garbage_is_counted_in_the_next_batch() {
    let mut not_finite = tick(0, &[0, 1], None);
    not_finite.states[1].position = Vec2::new(f64::NAN, 0.0);
    let mut misplaced = tick(0, &[0, 1], None);
    misplaced.states[1].agent = AgentId(0);
    let sent = drive(
        2,
        vec![
            vec![In::Setup(testkit::setup(2))],
            vec![
                In::Cmd(FleetCommand {
                    kind: 42,
                    ..Default::default()
                }),
                In::Cmd(not_finite),
                In::Cmd(misplaced),
                In::Cmd(tick(0, &[0, 1], None)),
            ],
        ],
    );
    let b = batches(&sent);
    assert_eq!(b.len(), 1);
    assert_eq!(b[0].invalid_messages, 3);
}

#[test]
fn place_takes_the_record_and_rests_the_lost() {
    let mut t = tick(1, &[0, 1, 2], None);
    t.states[1].velocity = Vec2::new(1.0, 0.0);
    t.states[2].arrived = 1;
    t.states[2].active = 0;
    let floor = [true, true, true];
    let p = place(&t, &[false, false, false], &floor);
    assert_eq!(p.states.len(), 3);
    assert_eq!(p.states[1], t.states[1], "where it was recorded, as it was");
    assert!(p.lost.is_empty());
    // Lost: at rest where recorded, out of the plans; an arrived one is off
    // the floor and not listed.
    let p = place(&t, &[false, true, true], &floor);
    assert_eq!((p.states[1].active, p.states[1].velocity), (0, Vec2::ZERO));
    assert_eq!(p.lost.len(), 1);
    assert_eq!(
        (p.lost[0].agent, p.lost[0].position),
        (AgentId(1), t.states[1].position)
    );
    // Lost before it was ever on the floor: it rests nowhere.
    let p = place(&t, &[false, true, true], &[true, false, true]);
    assert!(p.lost.is_empty(), "{:?}", p.lost);
}

#[test]
fn a_batch_wakes_the_navigating_agents_first_by_priority() {
    let d = |agent: u16, active: u8, rank: u16| Directive {
        agent: AgentId(agent),
        active,
        rank,
        ..Default::default()
    };
    let directives = [d(0, 0, 0), d(1, 1, 2), d(2, 1, 0), d(3, 0, 0), d(4, 1, 1)];
    let mut wake = Vec::new();
    wake_order(&directives, &mut wake);
    assert_eq!(wake, [2, 4, 1, 0, 3].map(AgentId));
}
