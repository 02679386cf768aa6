//! A run and its record: the play loop over an engine, the run record and
//! its metrics, the run log (run.bin) and its replay, the report
//! (summary.json, CSVs, the human summary), the trace and the figures.

pub mod cycle;
pub mod liveness;
pub mod logcheck;
pub mod metrics;
pub mod plot;
pub mod provenance;
pub mod replay;
pub mod report;
pub mod run;
pub mod runlog;
pub mod tally;
pub mod trace;
