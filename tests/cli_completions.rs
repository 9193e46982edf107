//! `accom completions`: the scripts load in their shell, and an unknown shell is refused.

use std::process::Command;

fn accom(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_accom"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn the_bash_script_registers_completion_for_accom() {
    let script = accom(&["completions", "bash"]);
    assert!(script.status.success());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("accom.bash");
    std::fs::write(&path, &script.stdout).unwrap();
    // Source it in a non-interactive bash and ask bash what completes `accom`.
    let out = Command::new("bash")
        .arg("-c")
        .arg(format!("source {} && complete -p accom", path.display()))
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && said.contains("_accom"), "{said}");
    // Every subcommand is offered.
    let text = String::from_utf8_lossy(&script.stdout);
    for sub in [
        "run",
        "extract",
        "export",
        "replay",
        "stimuli",
        "completions",
    ] {
        assert!(text.contains(sub), "{sub}");
    }
}

#[test]
fn an_unknown_shell_is_bad_input() {
    let out = accom(&["completions", "cmd.exe"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("possible values"));
}

#[test]
fn the_manual_pages_cover_every_subcommand_with_its_options() {
    let dir = tempfile::tempdir().unwrap();
    let out = accom(&["man", "--out", dir.path().to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for (page, option) in [
        ("accom.1", "archive"),
        ("accom-run.1", "resume"),
        ("accom-stimuli-build.1", "exact"),
        ("accom-lens-set-power.1", "POWER_D"),
        ("accom-archive.1", "remove\\-frames"),
    ] {
        let text = std::fs::read_to_string(dir.path().join(page)).unwrap();
        assert!(
            text.starts_with(".ie") || text.contains(".TH"),
            "{page}: not roff"
        );
        assert!(text.contains(option), "{page} lacks {option}");
    }
}
