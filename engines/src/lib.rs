//! The engines that run one update of the fleet: the in-process reference,
//! separate supervisor and agent processes over iceoryx2, agents on other
//! hosts (`net`); fault injection and the launch of a run's engine.

pub mod children;
pub mod engine;
#[cfg(feature = "net")]
pub mod hosts;
pub mod inject;
pub mod inprocess;
pub mod launch;
pub mod processes;
