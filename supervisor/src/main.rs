//! `supervisor`: the supervisor process of a fleet run, started by the
//! orchestrator (see `supervisor::node`).

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = supervisor::node::Args::parse();
    match supervisor::node::run(&args) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("supervisor: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
