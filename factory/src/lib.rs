//! The factory the fleet serves: the M.O.R.M. level (resource queues and
//! waiting times), the job specs of a fleet, and a shift's production
//! (products, operations, breakdowns, parking).

pub mod morm;
pub mod production;
pub mod specs;
