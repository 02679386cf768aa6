//! zenoh as the bridge's transport: a session with explicit
//! endpoints only (multicast and gossip scouting off, so a session talks to
//! the endpoints it is given and to nobody else), reliable and blocking under
//! congestion (a frame is never dropped to make room).
//!
//! Key expressions: `agv/host/<name>/ctl` (a host's control input, the
//! orchestrator's run requests), `agv/run/<run>/ctl` (the hosts' answers),
//! `agv/run/<run>/data/<host>` (one bridge's frames; every other bridge of
//! the run subscribes to `agv/run/<run>/data/*`).

use std::sync::mpsc::Sender;

use zenoh::qos::CongestionControl;
use zenoh::Wait;

pub use zenoh::liveliness::LivelinessToken;
pub use zenoh::Session;

/// A zenoh subscriber whose callback runs until it is dropped.
pub type Subscriber = zenoh::pubsub::Subscriber<()>;

use crate::{Input, Link};

/// The transport's errors, with zenoh's message.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    #[error("zenoh endpoint {0:?}: {1}")]
    Endpoint(String, String),
    #[error("zenoh: {0}")]
    Zenoh(String),
}

fn z<E: std::fmt::Display>(e: E) -> NetError {
    NetError::Zenoh(e.to_string())
}

/// Opens a session that listens on `listen` and connects to `connect`, and
/// nothing else (no scouting). A connection that cannot be made is retried
/// by zenoh in the background. The endpoints are checked by the caller
/// (`orchestrator::hosts::check_endpoint`: the config and the command line).
pub fn open(listen: &[String], connect: &[String]) -> Result<Session, NetError> {
    let list = |v: &[String]| {
        format!(
            "[{}]",
            v.iter()
                .map(|e| format!("{e:?}"))
                .collect::<Vec<_>>()
                .join(",")
        )
    };
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| c.insert_json5(k, v).map_err(z);
    set(&mut c, "mode", "\"peer\"")?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    set(&mut c, "listen/endpoints", &list(listen))?;
    set(&mut c, "connect/endpoints", &list(connect))?;
    // Keep-alives four times per second: a cut link is seen by zenoh within
    // a second (the run judges hosts by their bridges' heartbeats, faster).
    set(&mut c, "transport/link/tx/lease", "1000")?;
    zenoh::open(c).wait().map_err(|e| match listen.first() {
        Some(ep) => NetError::Endpoint(ep.clone(), e.to_string()),
        None => z(e),
    })
}

pub fn host_ctl_key(host: &str) -> String {
    format!("agv/host/{host}/ctl")
}

pub fn run_ctl_key(run: &str) -> String {
    format!("agv/run/{run}/ctl")
}

fn data_key(run: &str, host: u8) -> String {
    format!("agv/run/{run}/data/{host}")
}

/// Puts `bytes` on `key`, reliably.
pub fn put(session: &Session, key: &str, bytes: Vec<u8>) -> Result<(), NetError> {
    session
        .put(key, bytes)
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(z)
}

/// Calls `f` with every payload that arrives on `key`, until the returned
/// subscriber is dropped.
pub fn subscribe(
    session: &Session,
    key: &str,
    f: impl Fn(Vec<u8>) + Send + Sync + 'static,
) -> Result<Subscriber, NetError> {
    session
        .declare_subscriber(key.to_string())
        .callback(move |s| f(s.payload().to_bytes().into_owned()))
        .wait()
        .map_err(z)
}

/// A bridge's link over zenoh: its frames on its own data key.
pub struct ZenohLink {
    publisher: zenoh::pubsub::Publisher<'static>,
}

impl ZenohLink {
    pub fn new(session: &Session, run: &str, me: u8) -> Result<Self, NetError> {
        let publisher = session
            .declare_publisher(data_key(run, me))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(z)?;
        Ok(Self { publisher })
    }
}

impl Link for ZenohLink {
    fn send(&self, frame: &[u8]) {
        let _ = self.publisher.put(frame.to_vec()).wait();
    }
}

/// The frames of the other bridges of `run`, into `to`.
pub fn receive_frames(
    session: &Session,
    run: &str,
    me: u8,
    to: Sender<Input>,
) -> Result<Subscriber, NetError> {
    let to = std::sync::Mutex::new(to);
    subscribe(session, &format!("agv/run/{run}/data/*"), move |f| {
        if f.get(6) != Some(&me) {
            if let Ok(t) = to.lock() {
                let _ = t.send(Input::Frame(f));
            }
        }
    })
}

/// While it lives, says that `host` serves run `run` (zenoh withdraws it when
/// the session closes or its link's lease expires).
pub fn declare_alive(session: &Session, run: &str, host: u8) -> Result<LivelinessToken, NetError> {
    session
        .liveliness()
        .declare_token(format!("agv/run/{run}/alive/{host}"))
        .wait()
        .map_err(z)
}

/// Calls `gone(host)` when a host of `run` withdraws its liveliness token
/// (its process ended, or its link's lease expired).
pub fn watch_alive(
    session: &Session,
    run: &str,
    gone: impl Fn(u8) + Send + Sync + 'static,
) -> Result<Subscriber, NetError> {
    session
        .liveliness()
        .declare_subscriber(format!("agv/run/{run}/alive/*"))
        .callback(move |s| {
            if s.kind() == zenoh::sample::SampleKind::Delete {
                let host = s.key_expr().as_str().rsplit('/').next();
                if let Some(h) = host.and_then(|h| h.parse::<u8>().ok()) {
                    gone(h);
                }
            }
        })
        .wait()
        .map_err(z)
}
