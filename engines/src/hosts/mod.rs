//! Agents on other hosts (`[[hosts]]`): the orchestrator's side of the link
//! and the `orchestrator host` process.

pub mod link;
pub mod serve;
