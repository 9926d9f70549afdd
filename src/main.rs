//! The `cartpole` binary: parse the command line, then call into the library.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = match cartpole::cli::config::expand_config(
        std::env::args_os().collect(),
        cartpole::cli::SUBCOMMANDS,
    ) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("error: {e:#}");
            return std::process::ExitCode::from(2);
        }
    };
    let cli = cartpole::cli::Cli::parse_from(args);
    cartpole::cli::init_tracing(&cli.log);
    match cartpole::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
