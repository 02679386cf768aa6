//! `supervisor`: the supervisor process of a fleet run, started by the
//! orchestrator (see `nodes::supervisor`).

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = nodes::supervisor::Args::parse();
    match nodes::supervisor::run(&args) {
        Ok(leave) => ExitCode::from(leave.exit_code()),
        Err(e) => {
            eprintln!("supervisor: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
