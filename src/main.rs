//! `accom`: parse arguments, run the subcommand, map errors to exit codes
//! (0 success, 1 the work failed, 2 bad invocation or bad input).

mod cli;

use clap::Parser;

fn main() {
    let args = cli::Cli::parse();
    cli::init_logging(&args);
    let code = match cli::run(args) {
        Ok(()) => 0,
        Err(error) => {
            eprintln!("accom: {}", error.message);
            error.code
        }
    };
    std::process::exit(code);
}
