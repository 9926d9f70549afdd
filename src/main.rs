//! The `cartpole` binary: parse the command line, then call into the library.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let (args, ros) = match cartpole::cli::expand_args(std::env::args_os().collect()) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("error: {e:#}");
            return std::process::ExitCode::from(2);
        }
    };
    let cli = cartpole::cli::Cli::parse_from(args);
    cartpole::cli::init_tracing(&ros.log_filter(&cli.log), ros.stdout_logs);
    if let Err(e) = cartpole::ros::ros_args::install(ros) {
        eprintln!("error: {e:#}");
        return std::process::ExitCode::from(2);
    }
    if let Some(m) = cli.middleware
        && let Err(e) = cartpole::ros::middleware::install(m)
    {
        eprintln!("error: {e:#}");
        return std::process::ExitCode::from(2);
    }
    match cartpole::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
