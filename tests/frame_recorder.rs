//! The recorder: frames survive a SIGKILL mid-recording, the index is rebuilt by scanning,
//! and a recording continues after a crash.

use std::path::Path;
use std::time::{Duration, Instant};

use accom::hardware::camera::Frame;
use accom::hardware::camera::image_dir::{ImageDir, read_timestamps};
use accom::hardware::camera::recorder::{FrameRecorder, RecorderOptions, rebuild_index};
use accom::hardware::sim::{Appearance, AutorefractorSim, EyeState, Instrument};

fn frame(sim: &AutorefractorSim, sequence: u64) -> std::sync::Arc<Frame> {
    std::sync::Arc::new(Frame {
        sequence,
        t_ns: sequence * 33_366_667,
        image: sim.render(&EyeState::steady(-1.0), sequence),
    })
}

/// Run by `recording_killed_mid_write_is_read_back`: records until killed.
#[test]
#[ignore = "child process of recording_killed_mid_write_is_read_back"]
fn recorder_child() {
    let Ok(dir) = std::env::var("ACCOM_RECORDER_CHILD") else {
        return;
    };
    let sim = AutorefractorSim::new(Instrument::vga(), Appearance::nominal(1));
    let recorder = FrameRecorder::create(Path::new(&dir), RecorderOptions::default()).unwrap();
    for seq in 0.. {
        recorder.push(frame(&sim, seq)).unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn recording_killed_mid_write_is_read_back() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("frames");
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "recorder_child", "--ignored", "--nocapture"])
        .env("ACCOM_RECORDER_CHILD", &dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let started = Instant::now();
    loop {
        let n = std::fs::read_dir(&dir).map(|d| d.count()).unwrap_or(0);
        if n >= 40 || started.elapsed() > Duration::from_secs(60) {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let entries = rebuild_index(&dir).unwrap();
    assert!(entries.len() >= 30, "{} frames recorded", entries.len());
    let frames = ImageDir::open(&dir, None).unwrap();
    assert_eq!(frames.len(), entries.len());
    for (i, e) in frames.entries().iter().enumerate() {
        assert_eq!(e.sequence, i as u64, "no frame lost before the last");
        assert!((e.t_s - i as f64 * 0.033366667).abs() < 1e-6);
        frames.load(i).unwrap();
    }
    assert!(
        std::fs::read_dir(&dir).unwrap().all(|e| !e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .ends_with(".tmp"))
    );
}

#[test]
fn half_written_index_and_temporary_files_are_recovered_and_recording_continues() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("frames");
    let sim = AutorefractorSim::new(Instrument::vga(), Appearance::nominal(2));
    let recorder = FrameRecorder::create(&dir, RecorderOptions::default()).unwrap();
    for seq in 0..10 {
        recorder.push(frame(&sim, seq)).unwrap();
    }
    let stats = recorder.finish().unwrap();
    assert_eq!(
        (stats.written, stats.dropped, stats.frames_on_disk),
        (10, 0, 10)
    );
    // What a crash can leave: a frame in flight, an index row cut short.
    std::fs::write(dir.join(".000000010_0000000333666670.png.tmp"), b"partial").unwrap();
    let index = dir.join("timestamps.csv");
    let text = std::fs::read_to_string(&index).unwrap();
    std::fs::write(&index, &text[..text.len() - 7]).unwrap();
    assert_eq!(
        read_timestamps(&index).unwrap().len(),
        9,
        "the cut row is ignored"
    );
    // Reading copes (the 10th frame takes its time from its name) ...
    let frames = ImageDir::open(&dir, None).unwrap();
    assert_eq!(frames.len(), 10);
    for (index, entry) in frames.entries().iter().enumerate() {
        let t_ns = (entry.t_s * 1e9).round() as u64;
        assert_eq!(t_ns, entry.sequence * 33_366_667);
        frames.load(index).unwrap();
    }
    // ... and reopening the recorder rebuilds the index and appends after it.
    let recorder = FrameRecorder::create(&dir, RecorderOptions::default()).unwrap();
    for seq in 12..15 {
        recorder.push(frame(&sim, seq)).unwrap();
    }
    let stats = recorder.finish().unwrap();
    assert_eq!(stats.frames_on_disk, 13);
    let times = read_timestamps(&index).unwrap();
    assert_eq!(times.len(), 13);
    let frames = ImageDir::open(&dir, None).unwrap();
    let sequences: Vec<u64> = frames.entries().iter().map(|e| e.sequence).collect();
    assert_eq!(
        sequences,
        [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 12, 13, 14],
        "the gap shows two dropped frames"
    );
    assert!(!dir.join(".000000010_0000000333666670.png.tmp").exists());
}

#[test]
fn a_full_queue_drops_and_counts_instead_of_blocking() {
    let tmp = tempfile::tempdir().unwrap();
    let sim = AutorefractorSim::new(Instrument::vga(), Appearance::nominal(3));
    let f = frame(&sim, 0);
    let recorder = FrameRecorder::create(
        &tmp.path().join("frames"),
        RecorderOptions {
            queue_frames: 1,
            ..RecorderOptions::default()
        },
    )
    .unwrap();
    let started = Instant::now();
    let mut dropped = 0;
    for seq in 0..200 {
        let mut f = Frame::clone(&f);
        f.sequence = seq;
        if recorder.push(std::sync::Arc::new(f)).unwrap()
            == accom::hardware::camera::recorder::Pushed::Dropped
        {
            dropped += 1;
        }
    }
    assert!(
        started.elapsed() < Duration::from_secs(5),
        "push must not wait for the disk"
    );
    let stats = recorder.finish().unwrap();
    assert_eq!(stats.dropped, dropped);
    assert_eq!(stats.written + stats.dropped, 200);
    assert!(dropped > 0);
}

#[test]
fn a_timestamps_csv_written_by_another_tool_is_read_by_column_name() {
    // What Python's csv module writes with QUOTE_ALL and its default CRLF line ends, after
    // a spreadsheet added a byte-order mark and a column of its own.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let sim = AutorefractorSim::new(Instrument::vga(), Appearance::nominal(1));
    for k in 0..3u64 {
        let image = &frame(&sim, k).image;
        let png = accom::hardware::camera::recorder::encode_png(image, Default::default()).unwrap();
        std::fs::write(dir.join(format!("eye_{k:03}.png")), png).unwrap();
    }
    std::fs::write(
        dir.join("timestamps.csv"),
        "\u{feff}\"note\",\"frame\",\"t_s\"\r\n\"start, eyes open\",\"0\",\"0.5\"\r\n\
         \"\",\"1\",\"0.5333\"\r\n\"said \"\"blink\"\"\",\"2\",\"0.5667\"\r\n",
    )
    .unwrap();
    let frames = ImageDir::open(dir, None).unwrap();
    let times: Vec<f64> = frames.entries().iter().map(|e| e.t_s).collect();
    assert_eq!(times, [0.5, 0.5333, 0.5667]);
    // A row with a bad time is named by its line.
    std::fs::write(
        dir.join("timestamps.csv"),
        "frame,t_s\r\n0,0.5\r\n1,soon\r\n2,0.6\r\n",
    )
    .unwrap();
    let err = ImageDir::open(dir, None).unwrap_err().to_string();
    assert!(err.contains(":3:") && err.contains("`t_s`"), "{err}");
}
