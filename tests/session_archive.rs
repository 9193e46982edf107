//! Sessions on other media: a read-only copy is extracted, exported and replayed to
//! `--out` without its lock; an archived session (`accom archive`) reads as before.

mod common;
use common::frame_files;
use common::lab::{Lab, accom, run_ok};
use std::path::{Path, PathBuf};
use std::process::Command;

/// A copy of `session` on a medium this process cannot write: a read-only tmpfs for root
/// (which write permissions do not stop), a copy without write permission otherwise.
struct ReadOnlyCopy {
    dir: PathBuf,
    mount: Option<PathBuf>,
}

impl ReadOnlyCopy {
    fn of(session: &Path, at: &Path) -> ReadOnlyCopy {
        std::fs::create_dir_all(at).unwrap();
        let dir = at.join("archived");
        let sh = |script: &str| {
            let status = Command::new("sh").args(["-c", script]).status().unwrap();
            assert!(status.success(), "{script}");
        };
        // SAFETY: geteuid has no preconditions.
        let root = unsafe { libc::geteuid() } == 0;
        let (s, a, d) = (session.display(), at.display(), dir.display());
        if root {
            sh(&format!(
                "mount -t tmpfs none '{a}' && cp -r '{s}' '{d}' && mount -o remount,ro '{a}'"
            ));
        } else {
            sh(&format!("cp -r '{s}' '{d}' && chmod -R a-w '{d}'"));
        }
        ReadOnlyCopy {
            dir,
            mount: root.then(|| at.to_path_buf()),
        }
    }
}

impl Drop for ReadOnlyCopy {
    fn drop(&mut self) {
        match &self.mount {
            Some(at) => drop(Command::new("umount").arg(at).status()),
            None => drop(
                Command::new("chmod")
                    .arg("-R")
                    .arg("u+w")
                    .arg(&self.dir)
                    .status(),
            ),
        }
    }
}

#[test]
fn a_read_only_session_is_extracted_exported_and_replayed_to_out() {
    let lab = Lab::new(1, 0.5);
    run_ok(&mut lab.run(&[]));
    let session = lab.session_dir();
    run_ok(accom().arg("extract").arg(&session));
    let archive = ReadOnlyCopy::of(&session, &lab.dir.path().join("archive"));
    let copy = &archive.dir;
    assert!(
        std::fs::write(copy.join("probe"), "x").is_err(),
        "the copy can be written"
    );
    let out = lab.dir.path().join("out");
    let note = "is read without its lock";
    let frames = out.join("frames.csv");
    for (args, made) in [
        (
            vec!["extract", "--out", frames.to_str().unwrap()],
            frames.clone(),
        ),
        (
            vec!["export", "--out", out.join("export").to_str().unwrap()],
            out.join("export/trials.csv"),
        ),
        (
            vec![
                "replay",
                "--sim",
                "--out",
                out.join("replay").to_str().unwrap(),
            ],
            out.join("replay/report.md"),
        ),
    ] {
        let done = run_ok(accom().args(&args).arg(copy));
        let stderr = String::from_utf8_lossy(&done.stderr);
        assert!(stderr.contains(note), "{args:?}: {stderr}");
        assert!(made.is_file(), "{args:?}: no {}", made.display());
    }
    // The same rows as from the writable original.
    let original = std::fs::read_to_string(session.join("derived/frames.csv")).unwrap();
    assert_eq!(std::fs::read_to_string(&frames).unwrap(), original);
    // Without --out the results would go inside the session: refused, saying so.
    for command in ["extract", "export"] {
        let refused = accom().arg(command).arg(copy).output().unwrap();
        assert_eq!(refused.status.code(), Some(2), "{command}");
        assert!(String::from_utf8_lossy(&refused.stderr).contains("--out"));
    }
    archived_sessions_read_as_before(&session, &original, &lab.dir.path().join("out"));
}

/// `accom archive`: a damaged archive is packed again and no frame file is removed
/// until every page equals its file; the archived session (files removed) extracts to
/// the same rows, exports and replays.
fn archived_sessions_read_as_before(session: &Path, frames_csv: &str, out: &Path) {
    let frames = frame_files(session);
    let archive = session.join("frames.tiff");
    run_ok(accom().arg("archive").arg(session));
    assert!(archive.is_file());
    assert_eq!(
        frame_files(session),
        frames,
        "without --remove-frames the files stay"
    );
    // Damage a page's data in the middle of the file: the next run finds it, packs
    // again from the files, and only then removes them.
    let mut bytes = std::fs::read(&archive).unwrap();
    let middle = bytes.len() / 2;
    for b in &mut bytes[middle..middle + 64] {
        *b ^= 0x5a;
    }
    std::fs::write(&archive, bytes).unwrap();
    let done = run_ok(accom().args(["archive", "--remove-frames"]).arg(session));
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert!(
        stderr.contains(&format!("packed {frames} frames")),
        "{stderr}"
    );
    assert_eq!(frame_files(session), 0);
    let again = run_ok(accom().args(["archive", "--remove-frames"]).arg(session));
    assert!(String::from_utf8_lossy(&again.stderr).contains("already holds"));
    run_ok(accom().arg("extract").arg(session));
    let from_archive = std::fs::read_to_string(session.join("derived/frames.csv")).unwrap();
    assert_eq!(from_archive, frames_csv, "the same rows from the archive");
    run_ok(
        accom()
            .args(["export", "--out"])
            .arg(out.join("archived"))
            .arg(session),
    );
    run_ok(accom().args(["replay", "--sim"]).arg(session));
    // Not a session: said so, exit 2.
    let refused = accom().arg("archive").arg(out).output().unwrap();
    assert_eq!(refused.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&refused.stderr).contains("not a session folder"));
}
