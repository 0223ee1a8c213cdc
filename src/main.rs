//! `ctr-control`: the command line of the concentric tube robot stack.
//!
//! Subcommands: `fk` (batch forward kinematics of joint configurations, with branch following
//! along the rows as a robot moves).

mod fk;

use clap::{Parser, Subcommand};

/// Real-time steering of concentric tube robots.
#[derive(Parser, Debug)]
#[command(name = "ctr-control", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Forward kinematics (BVP) of the joint configurations in a CSV file.
    Fk(fk::FkArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Fk(args) => fk::run(&args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
