//! The small lab the stimulus tests build in: the study's rig with a 96×64 display, so
//! a set builds in seconds.

use std::path::Path;
use std::process::Output;

pub(crate) fn accom(args: &[&str], dir: &Path) -> Output {
    super::accom_in(dir, args)
}

/// A rig like the study's with a 96×64 display.
pub(crate) fn small_rig(dir: &Path) {
    let study = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware/study-rig.toml"),
    )
    .unwrap();
    let small = study
        .replace("width_px = 1920", "width_px = 96")
        .replace("height_px = 1080", "height_px = 64");
    std::fs::create_dir_all(dir.join("hardware")).unwrap();
    std::fs::write(dir.join("hardware/rig.toml"), small).unwrap();
}

/// A temporary lab with the small rig and `spec` as stimuli/small.toml.
pub(crate) fn small_lab(spec: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    small_rig(dir.path());
    std::fs::create_dir_all(dir.path().join("stimuli")).unwrap();
    std::fs::write(dir.path().join("stimuli/small.toml"), spec).unwrap();
    dir
}
