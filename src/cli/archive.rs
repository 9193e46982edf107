//! `accom archive SESSION [--remove-frames]`: the session's frames packed into
//! `SESSION/frames.tiff`, verified against the frame files, the files removed on request.

use std::path::PathBuf;
use std::time::Instant;

use accom::record::archive::{ArchiveStage, archive_session};
use accom::record::lock::SessionLock;
use accom::record::session_dir::SessionDir;

use super::CliError;
use super::run::session_error;

#[derive(Debug, clap::Args)]
pub(super) struct ArchiveArgs {
    /// A whole session (as `accom run` left it).
    session: PathBuf,
    /// After every page matched its file, remove the frame files (frames/timestamps.csv
    /// stays; extract, replay and export read the archive).
    #[arg(long)]
    remove_frames: bool,
}

fn megabytes(bytes: u64) -> f64 {
    bytes as f64 / 1e6
}

pub(super) fn run(args: ArchiveArgs) -> Result<(), CliError> {
    let session = SessionDir::open(&args.session).map_err(session_error)?;
    let _lock =
        SessionLock::acquire(&session, "archive").map_err(|e| CliError::failed(e.to_string()))?;
    let bar = super::count_bar(0, "frames");
    let started = Instant::now();
    let report = archive_session(&session, args.remove_frames, &|stage, done, of| {
        let message = match stage {
            ArchiveStage::Packing => "packing",
            ArchiveStage::Verifying => "verifying",
            ArchiveStage::Removing => "removing files",
        };
        if bar.length() != Some(of as u64) || bar.message() != message {
            bar.set_length(of as u64);
            bar.set_message(message);
        }
        bar.set_position(done as u64);
    })
    .map_err(session_error)?;
    bar.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    if report.packed {
        say!(
            "packed {} frames ({} files, {:.0} MB) into {} ({:.0} MB) in {seconds:.1} s",
            report.frames,
            report.files,
            megabytes(report.files_bytes),
            report.archive.display(),
            megabytes(report.archive_bytes),
        );
    } else {
        say!(
            "{} already holds the {} frames",
            report.archive.display(),
            report.frames
        );
    }
    say!(
        "verified: every page decodes{}",
        if report.files > 0 {
            format!(" and equals its frame file ({} files)", report.files)
        } else {
            String::new()
        }
    );
    if args.remove_frames {
        say!(
            "removed {} frame files ({:.0} MB); extract, replay and export read the archive",
            report.removed,
            megabytes(report.files_bytes)
        );
    } else if report.files > 0 {
        say!("the frame files stay; --remove-frames removes them");
    }
    println!("{}", report.archive.display());
    Ok(())
}
