//! `agent`: one AGV planner process of a fleet run, started by the orchestrator
//! (see `agent::node`).

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = agent::node::Args::parse();
    match agent::node::run(&args) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("agent {}: error: {e:#}", args.agent);
            ExitCode::FAILURE
        }
    }
}
