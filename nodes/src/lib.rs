//! The processes around the cores: [`agent`] drives one `agent::AgentCore`,
//! [`supervisor`] drives `supervisor::Supervisor`, each over the wire's node
//! runtime (`wire::node`). The binaries `agent` and `supervisor` are thin
//! `main`s over [`agent::run`] and [`supervisor::run`]; the orchestrator's
//! hidden subcommands call the same functions.

pub mod agent;
pub mod supervisor;
