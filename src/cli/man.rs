//! `accom man [--out DIR]`: the manual pages, one per command and subcommand, from the
//! same definitions as `--help` (so they cannot drift from it).

use std::path::PathBuf;

use clap::{Args, CommandFactory};

use super::{Cli, CliError};

#[derive(Debug, Args)]
pub(super) struct ManArgs {
    /// The folder the pages go to (`accom.1`, `accom-run.1`, `accom-stimuli-build.1`, …).
    /// Install, e.g.: `accom man --out ~/.local/share/man/man1`, then `man accom-run`.
    #[arg(long, value_name = "DIR", default_value = ".")]
    out: PathBuf,
}

/// `command`'s page and its subcommands' pages, named `accom-SUB-SUBSUB`.
fn pages(
    command: clap::Command,
    name: String,
    into: &mut Vec<(String, Vec<u8>)>,
) -> std::io::Result<()> {
    let command = command.name(name.clone()).bin_name(name.replace('-', " "));
    let mut page = Vec::new();
    clap_mangen::Man::new(command.clone()).render(&mut page)?;
    into.push((name.clone(), page));
    for sub in command.get_subcommands().filter(|s| s.get_name() != "help") {
        pages(sub.clone(), format!("{name}-{}", sub.get_name()), into)?;
    }
    Ok(())
}

pub(super) fn run(args: ManArgs) -> Result<(), CliError> {
    let mut made = Vec::new();
    let mut command = Cli::command();
    command.build();
    pages(command, "accom".into(), &mut made)
        .map_err(|e| CliError::failed(format!("cannot render the manual pages: {e}")))?;
    for (name, page) in &made {
        let path = args.out.join(format!("{name}.1"));
        accom::base::atomic_file::write(&path, page)
            .map_err(|e| CliError::failed(format!("cannot write {}: {e}", path.display())))?;
    }
    say!(
        "wrote {} manual pages to {}",
        made.len(),
        args.out.display()
    );
    Ok(())
}
