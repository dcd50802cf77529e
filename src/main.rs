//! The `auvpilot` command line: `sitl` (headless run with a report), `serve` (the service),
//! `sim` (the simulator endpoint).

mod cli;

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = cli::Cli::parse();
    cli::init_logging();
    match cli::run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            // Not eprintln!: a closed stderr must not turn a clean error into a panic.
            auvpilot::runtime::say(format_args!("error: {error:#}"));
            std::process::ExitCode::FAILURE
        }
    }
}
