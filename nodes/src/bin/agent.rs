//! `agent`: one AGV planner process of a fleet run, started by the orchestrator
//! (see `nodes::agent`).

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = nodes::agent::Args::parse();
    match nodes::agent::run(&args) {
        Ok(leave) => ExitCode::from(leave.exit_code()),
        Err(e) => {
            eprintln!("agent {}: error: {e:#}", args.agent);
            ExitCode::FAILURE
        }
    }
}
