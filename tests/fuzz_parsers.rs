//! Byte-mutation fuzzing of every parser of outside input (proptest, stable Rust): each
//! starts from a valid file (the shipped protocols, rigs and specs, a recorded session's
//! tables, a lens reply, a `.npy`, a PNG frame) and must answer every mutation of it —
//! flipped, inserted, deleted, duplicated bytes, truncation — with a value or an error,
//! never a panic, a hang or an allocation abort.
//!
//! 48 cases per parser in a normal test run (a few seconds); `ACCOM_FUZZ_CASES=20000` for
//! a long run. A failure prints the minimal input; it becomes a regression test here.

use std::path::{Path, PathBuf};

use proptest::prelude::*;

use accom::hardware::optotune::protocol::Command as LensCommand;

mod common;
use common::{accom_in, ok};

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

fn cases() -> u32 {
    std::env::var("ACCOM_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(48)
}

/// One mutation of a byte string.
#[derive(Debug, Clone)]
enum Edit {
    Flip(usize, u8),
    Insert(usize, Vec<u8>),
    Delete(usize, usize),
    Duplicate(usize, usize),
    Truncate(usize),
}

fn edit() -> impl Strategy<Value = Edit> {
    // Bytes that matter to the formats: separators, quotes, digits, signs, newlines, NUL,
    // a BOM byte and a high byte.
    let special = prop::sample::select(vec![
        b',', b'"', b'\n', b'\r', b'=', b'[', b']', b'{', b'}', b'-', b'9', b'.', b'e', 0, 0xef,
        0xff, b'#', b'\'',
    ]);
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Flip(i, b)),
        (any::<usize>(), special.clone()).prop_map(|(i, b)| Edit::Flip(i, b)),
        (any::<usize>(), prop::collection::vec(special, 1..8))
            .prop_map(|(i, b)| Edit::Insert(i, b)),
        (any::<usize>(), 1usize..64).prop_map(|(i, n)| Edit::Delete(i, n)),
        (any::<usize>(), 1usize..256).prop_map(|(i, n)| Edit::Duplicate(i, n)),
        any::<usize>().prop_map(Edit::Truncate),
    ]
}

fn mutate(seed: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut b = seed.to_vec();
    for e in edits {
        let at = |i: usize, len: usize| if len == 0 { 0 } else { i % (len + 1) };
        match e {
            Edit::Flip(i, v) if !b.is_empty() => {
                let i = i % b.len();
                b[i] = *v;
            }
            Edit::Flip(..) => {}
            Edit::Insert(i, bytes) => {
                let i = at(*i, b.len());
                b.splice(i..i, bytes.iter().copied());
            }
            Edit::Delete(i, n) => {
                let i = at(*i, b.len());
                let end = (i + n).min(b.len());
                b.drain(i..end);
            }
            Edit::Duplicate(i, n) => {
                let i = at(*i, b.len());
                let end = (i + n).min(b.len());
                let copy = b[i..end].to_vec();
                b.splice(end..end, copy);
            }
            Edit::Truncate(i) => {
                let i = at(*i, b.len());
                b.truncate(i);
            }
        }
    }
    b
}

fn mutations() -> impl Strategy<Value = Vec<Edit>> {
    prop::collection::vec(edit(), 1..6)
}

/// Checks that `parse` answers every mutation of `seed` without panicking.
fn fuzz(seed: &[u8], parse: impl Fn(&[u8])) {
    parse(seed);
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases: cases(),
        failure_persistence: None,
        ..ProptestConfig::default()
    });
    runner
        .run(&mutations(), |edits| {
            parse(&mutate(seed, &edits));
            Ok(())
        })
        .unwrap();
}

/// Like [`fuzz`] for a parser that reads a file: each mutation is written to `name` in a
/// temporary directory first.
fn fuzz_file(seed: &[u8], name: &str, parse: impl Fn(&Path)) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    fuzz(seed, |bytes| {
        std::fs::write(&path, bytes).unwrap();
        parse(&path);
    });
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[test]
fn protocols_never_panic() {
    for name in [
        "protocols/demo.toml",
        "protocols/chromablur-accommodation.toml",
        "protocols/perceived-depth.toml",
        "protocols/resolution.toml",
    ] {
        let path = repo(name);
        let seed = std::fs::read(&path).unwrap();
        fuzz(&seed, |b| {
            let _ = accom::record::protocol::Protocol::parse(&path, &text(b));
        });
    }
}

#[test]
fn rigs_never_panic() {
    for name in ["hardware/sim-rig.toml", "hardware/study-rig.toml"] {
        let path = repo(name);
        let seed = std::fs::read(&path).unwrap();
        fuzz(&seed, |b| {
            let _ = accom::hardware::rig::Rig::parse(&path, &text(b));
        });
    }
}

#[test]
fn stimulus_specs_never_panic() {
    let rig = repo("hardware/sim-rig.toml");
    let seed = std::fs::read_to_string(repo("stimuli/demo.toml"))
        .unwrap()
        .replace("../hardware/sim-rig.toml", rig.to_str().unwrap());
    fuzz_file(seed.as_bytes(), "spec.toml", |p| {
        let _ = accom::stimuli::StimulusSpec::load(p);
    });
}

#[test]
fn lens_replies_never_panic() {
    // A focal-power reply and a status reply with their CRCs, as the driver sends them.
    for (command, seed) in [
        (LensCommand::GetFocalPower, &b"PD\x0a\x77\x17\x93\r\n"[..]),
        (LensCommand::Status, &b"S\x00\x00\x00\x00\x00\x00\r\n"[..]),
        (LensCommand::FirmwareType, &b"H\x41\x00\x00\r\n"[..]),
    ] {
        fuzz(seed, |b| {
            let _ = command.decode(b);
        });
    }
}

/// A small finished session of the simulated rig: its tables are the seeds.
fn recorded_session() -> &'static Path {
    static SESSION: std::sync::OnceLock<(tempfile::TempDir, PathBuf)> = std::sync::OnceLock::new();
    &SESSION
        .get_or_init(|| {
            let dir = tempfile::tempdir().unwrap();
            let frames = dir.path().join("frames");
            ok(&accom_in(
                dir.path(),
                &["sim-frames", "--frames", "40", "--out", "frames"],
            ));
            (dir, frames)
        })
        .1
}

#[test]
fn frame_index_and_truth_tables_never_panic() {
    let frames = recorded_session();
    let truth = std::fs::read(frames.join("truth.csv")).unwrap();
    fuzz_file(&truth, "truth.csv", |p| {
        let _ = accom::extract::truth::read_truth(p, Some(100), None);
    });
    let index = std::fs::read(frames.join("timestamps.csv")).unwrap();
    fuzz_file(&index, "timestamps.csv", |p| {
        let _ = accom::hardware::camera::image_dir::read_index(p);
    });
}

#[test]
fn session_tables_and_journals_never_panic() {
    let lut = b"# code,R,G,B\ncode,R,G,B\n0,0.1,0.2,0.1\n128,20,40,10\n255,90,180,40\n";
    fuzz(lut, |b| {
        let _ = accom::hardware::display::encoding::DisplayEncoding::parse_table(
            Path::new("lut.csv"),
            &text(b),
        );
    });
    let journal = b"{\"seq\":0,\"t_ns\":0,\"kind\":\"session_start\",\"trials\":2}\n\
                    {\"seq\":1,\"t_ns\":5,\"kind\":\"trial_start\",\"trial\":1}\n\
                    {\"seq\":2,\"t_ns\":9,\"kind\":\"trial_end\",\"trial\":1,\"stimulus_onset_ns\":7}\n";
    fuzz_file(journal, "events.jsonl", |p| {
        let _ = accom::record::integrity::scan_journal(p);
        let _ = accom::record::journal::read_journal(p);
    });
    let schedule = b"trial,condition,method,delta_d,stimulus,lens_power_d,stimulus_demand_d,fixation_lens_power_d,block,repeat,break_after\n\
                     1,real-change,,1,fixation,8.396189,2.500000,7.396189,1,1,0\n\
                     2,defocus-plus-lca,chromablur,-1,chromablur_-1.0D,7.396189,1.500000,7.396189,1,1,1\n";
    fuzz_file(schedule, "schedule.csv", |p| {
        let _ = accom::record::schedule::read_csv(p);
    });
    let frames_csv =
        b"frame,t_s,pupil_mm,refraction_d,valid,reason\n0,0.0,5.1,-1.2,1,\n1,0.033,,,0,blink\n";
    fuzz_file(frames_csv, "frames.csv", |p| {
        let _ = accom::analysis::traces::read_frames_csv(p);
    });
}

#[test]
fn npy_headers_and_png_frames_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let npy = dir.path().join("seed.npy");
    accom::base::npy::write_npy(
        &npy,
        &accom::base::npy::NpyArray {
            values: ndarray::Array2::from_elem((3, 3), 0.5),
            one_dimensional: false,
        },
    )
    .unwrap();
    fuzz_file(&std::fs::read(&npy).unwrap(), "k.npy", |p| {
        let _ = accom::base::npy::read_npy(p);
    });
    let frames = recorded_session();
    let png = std::fs::read_dir(frames)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "png"))
        .unwrap();
    let seed = std::fs::read(png).unwrap();
    fuzz_file(&seed, "frame.png", |p| {
        let _ = accom::hardware::camera::image_dir::load_gray(p);
    });
}

#[test]
fn calibrations_never_panic() {
    let seed = std::fs::read(repo("hardware/sim-autorefractor-calibration.toml")).unwrap();
    fuzz(&seed, |b| {
        let _ = accom::extract::calibration::Calibration::parse(Path::new("c.toml"), &text(b));
    });
}
