//! `accom`: parse arguments, run the subcommand, map errors to exit codes
//! (0 success, 1 the work failed, 2 bad invocation or bad input; 128 + the signal's number
//! when a termination signal ended the work, after the devices were made safe).

mod cli;

use clap::Parser;

fn main() {
    let args = cli::Cli::parse();
    cli::init_logging(&args);
    let code = match cli::run(args) {
        Ok(()) => 0,
        Err(error) => {
            eprintln!("accom: {}", error.message);
            match cli::interrupted_by() {
                Some((code, signal)) => {
                    eprintln!("accom: ended by {signal}");
                    code
                }
                None => error.code,
            }
        }
    };
    std::process::exit(code);
}
