//! `orchestrator`: launches, records and reports an AGV fleet. See `--help`.

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = orchestrator::cli::Cli::parse();
    match orchestrator::cli::main_with(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(orchestrator::exit::RUNTIME)
        }
    }
}
