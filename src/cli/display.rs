//! `accom display monitors`, `accom display test --rig FILE` and
//! `accom display lut --rig FILE`: check and calibrate the stimulus display.

use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use clap::{Args, Subcommand};

use accom::hardware::clock::{Clock, MonotonicClock};
use accom::hardware::display::encoding::{DisplayEncoding, fit_gamma, table_csv};
use accom::hardware::display::frame::FrameComposer;
use accom::hardware::display::monitors::monitors;
use accom::hardware::display::patterns::{Pattern, lut_codes};
use accom::hardware::display::window::{FlipStats, StimulusWindow, WindowKeys, WindowSettings};
use accom::hardware::display::{Awaiting, Keys, SubjectKey};
use accom::hardware::rig::{DisplaySpec, MonitorChoice, PresenterKind, Rig};

use super::CliError;

#[derive(Debug, Args)]
pub(super) struct DisplayArgs {
    #[command(subcommand)]
    action: DisplayAction,
}

#[derive(Debug, Subcommand)]
enum DisplayAction {
    /// List the X server's monitors (index, name, position, size).
    Monitors,
    /// Show test patterns through the rig's transfer function (grey steps per primary, a
    /// grating at the Nyquist frequency beside 50 % grey, the photodiode patch toggling
    /// every second) and print the frame-interval statistics. Space: next pattern;
    /// Escape: stop.
    Test {
        #[command(flatten)]
        check: super::DeviceCheck,
        /// Only this pattern: steps or grating.
        #[arg(long)]
        pattern: Option<String>,
        /// Steps per primary in the steps pattern.
        #[arg(long, default_value_t = 8, value_parser = super::count_within(2, 256))]
        steps: usize,
        /// Side of the photodiode patch (default: the rig's, else 64).
        #[arg(long, value_parser = super::count_within(1, 2000))]
        patch_px: Option<usize>,
        /// Photodiode timing check: a grey screen whose patch toggles at every refresh
        /// (each frame queued for the next refresh), for --seconds; every flip's refresh
        /// counter and display-system time go to --out, so a sensor on a scope or a sound
        /// card can be lined up with them.
        #[arg(long)]
        photodiode: bool,
        /// With --photodiode: hold every Nth frame back by 2.5 refreshes, to see that a
        /// missed refresh is detected (0: never).
        #[arg(long, default_value_t = 0, value_parser = super::count_within(0, 100000))]
        slow_every: usize,
        /// With --photodiode: the flip table to write (one row per frame).
        #[arg(long, default_value = "photodiode-flips.csv")]
        out: PathBuf,
    },
    /// Show full-field levels one by one (each primary alone at each code) and record
    /// the photometer readings typed in; write the table and fit a gamma per primary.
    Lut {
        /// The rig whose [display] the table is for.
        #[arg(long)]
        rig: PathBuf,
        /// Codes measured per primary, evenly from 0 to 255.
        #[arg(long, default_value_t = 17, value_parser = super::count_within(2, 256))]
        levels: usize,
        /// The table to write (default: display-lut.csv beside the rig file).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

pub(super) fn run(args: DisplayArgs) -> Result<(), CliError> {
    match args.action {
        DisplayAction::Monitors => {
            for (i, m) in monitors()?.iter().enumerate() {
                println!(
                    "{i}\t{}\t{}×{}+{}+{}{}",
                    m.name,
                    m.width_px,
                    m.height_px,
                    m.x,
                    m.y,
                    if m.primary { "\tprimary" } else { "" }
                );
            }
            Ok(())
        }
        DisplayAction::Test {
            check,
            photodiode: true,
            patch_px,
            slow_every,
            out,
            ..
        } => photodiode(&check.rig, check.seconds, patch_px, slow_every, &out),
        DisplayAction::Test {
            check,
            pattern,
            steps,
            patch_px,
            ..
        } => test(
            &check.rig,
            check.seconds,
            pattern.as_deref(),
            steps,
            patch_px,
        ),
        DisplayAction::Lut { rig, levels, out } => lut(&rig, levels, out),
    }
}

fn display_of(rig_path: &Path) -> Result<(DisplaySpec, MonitorChoice, Option<usize>), CliError> {
    let rig = Rig::load(rig_path)?;
    let display = rig.display.ok_or_else(|| {
        CliError::bad_input(format!(
            "{} has no [display] table; add the display's size, pitch and primaries",
            rig_path.display()
        ))
    })?;
    let (monitor, patch) = match &display.presenter {
        PresenterKind::Window {
            monitor,
            photodiode_px,
        } => (monitor.clone(), *photodiode_px),
        PresenterKind::Headless => (MonitorChoice::Primary, None),
    };
    Ok((display, monitor, patch))
}

fn open(
    display: &DisplaySpec,
    monitor: MonitorChoice,
    first: Vec<u32>,
    clock: Arc<dyn Clock>,
) -> Result<(StimulusWindow, WindowKeys), CliError> {
    let settings = WindowSettings {
        monitor,
        width_px: display.width_px,
        height_px: display.height_px,
        refresh_hz: display.refresh_hz,
        title: "accom display".into(),
    };
    Ok(StimulusWindow::open(
        &settings,
        clock,
        Arc::new(first),
        None,
    )?)
}

/// Frames of the display's size on a 50 % background, with the photodiode patch
/// (`patch_px`, else 64 pixels).
fn composer(
    display: &DisplaySpec,
    encoding: &DisplayEncoding,
    patch_px: Option<usize>,
) -> FrameComposer {
    FrameComposer::new(
        display.width_px,
        display.height_px,
        encoding,
        0.5,
        Some(patch_px.unwrap_or(64)),
    )
}

fn print_stats(s: &FlipStats) {
    println!(
        "frame intervals: {} ticks, mean {:.3} ms, SD {:.3} ms, min {:.3} ms, max {:.3} ms \
         (refresh period {:.3} ms); {} late (> 1.5 periods); {} flips, blit mean {:.3} ms, \
         max {:.3} ms; sync {} (measured period {:.3} ms), {} flips missed their refresh",
        s.intervals,
        s.mean_ms,
        s.sd_ms,
        s.min_ms,
        s.max_ms,
        s.period_ms,
        s.late,
        s.flips,
        s.blit_mean_ms,
        s.blit_max_ms,
        s.sync,
        s.measured_period_ms,
        s.missed_flips
    );
}

/// One row of the photodiode check's flip table.
#[derive(serde::Serialize)]
struct FlipRow {
    frame: usize,
    patch: u8,
    target_msc: u64,
    msc: u64,
    missed_refreshes: u64,
    held_back: u8,
    t_s: String,
    interval_ms: String,
}

const FLIP_COLUMNS: &[accom::base::columns::Column] = {
    use accom::base::columns::Column;
    &[
        Column::plain("frame", "Frame number, from 0."),
        Column::levels(
            "patch",
            "The photodiode patch in this frame.",
            &[("1", "white"), ("0", "black")],
        ),
        Column::plain(
            "target_msc",
            "The display's refresh counter the frame was queued for.",
        ),
        Column::plain("msc", "The refresh counter at which it reached the screen."),
        Column::plain(
            "missed_refreshes",
            "msc minus target_msc: refreshes the frame was late by (0: on time).",
        ),
        Column::levels(
            "held_back",
            "Whether the frame was deliberately held back (--slow-every).",
            &[("1", "held back 2.5 refreshes"), ("0", "queued at once")],
        ),
        Column::with_units(
            "t_s",
            "s",
            "The refresh's time as the X server reported it (CLOCK_MONOTONIC, from the check's start).",
        ),
        Column::with_units("interval_ms", "ms", "t_s minus the previous frame's."),
    ]
};

fn photodiode(
    rig_path: &Path,
    seconds: f64,
    patch_px: Option<usize>,
    slow_every: usize,
    out: &Path,
) -> Result<(), CliError> {
    let (display, monitor, rig_patch) = display_of(rig_path)?;
    let encoding = display
        .encoding
        .clone()
        .unwrap_or(DisplayEncoding::Gamma([2.2; 3]));
    let composer = composer(&display, &encoding, patch_px.or(rig_patch));
    let frames: Vec<Arc<Vec<u32>>> = [false, true]
        .map(|on| {
            let mut frame = composer.uniform(0.5, false);
            composer.draw_patch(&mut frame, on);
            Arc::new(frame)
        })
        .into();
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::starting_at(0));
    let (mut window, mut keys) = open(&display, monitor, frames[0].to_vec(), clock.clone())?;
    let stats = window.stats();
    if !stats.frame_locked() {
        return Err(CliError::failed(format!(
            "frames cannot be locked to the refresh on this X server ({}); the photodiode \
             check needs the Present extension",
            stats.sync
        )));
    }
    let period_ns = (stats.measured_period_ms * 1e6).round() as u64;
    say!(
        "photodiode check on monitor {}: refresh {:.3} ms measured ({:.3} ms in the rig), \
         {seconds} s; escape: stop",
        window.monitor.name,
        stats.measured_period_ms,
        stats.period_ms
    );
    let interrupt = super::interrupt_flag();
    let end_ns = clock.now_ns() + (seconds * 1e9) as u64;
    let mut rows: Vec<FlipRow> = Vec::new();
    let mut last_ns: Option<u64> = None;
    while clock.now_ns() < end_ns {
        if interrupt.load(std::sync::atomic::Ordering::SeqCst)
            || keys.poll(clock.now_ns(), Awaiting::Continue).map(|k| k.key)
                == Some(SubjectKey::Abort)
        {
            break;
        }
        let frame = rows.len();
        let held = slow_every > 0 && frame % slow_every == slow_every - 1;
        let at_ns = last_ns.map_or(clock.now_ns(), |t| t + period_ns);
        let flipped = window.present_held(
            frames[frame % 2].clone(),
            at_ns,
            if held { period_ns * 5 / 2 } else { 0 },
        )?;
        let refresh = flipped.refresh.ok_or_else(|| {
            CliError::failed("the window gave no refresh counter for a flip".to_string())
        })?;
        rows.push(FlipRow {
            frame,
            patch: (frame % 2) as u8,
            target_msc: refresh.target_msc,
            msc: refresh.msc,
            missed_refreshes: refresh.missed(),
            held_back: u8::from(held),
            t_s: format!("{:.6}", flipped.visible_ns as f64 * 1e-9),
            interval_ms: last_ns.map_or(String::new(), |t| {
                format!("{:.3}", (flipped.visible_ns as f64 - t as f64) * 1e-6)
            }),
        });
        last_ns = Some(flipped.visible_ns);
    }
    let stats = window.close();
    let csv = accom::base::table::write_rows(&rows);
    let write = |path: &Path, text: &str| {
        accom::base::atomic_file::write(path, text.as_bytes())
            .map_err(|e| CliError::failed(format!("writing {}: {e}", path.display())))
    };
    write(out, &csv)?;
    write(
        &accom::base::columns::sidecar_path(out),
        &accom::base::columns::sidecar_json(&csv, FLIP_COLUMNS),
    )?;
    let intervals: Vec<f64> = rows
        .iter()
        .filter(|r| r.missed_refreshes == 0)
        .filter_map(|r| r.interval_ms.parse().ok())
        .collect();
    let n = intervals.len().max(1) as f64;
    let mean = intervals.iter().sum::<f64>() / n;
    let sd =
        (intervals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
    let missed: Vec<usize> = rows
        .iter()
        .filter(|r| r.missed_refreshes > 0)
        .map(|r| r.frame)
        .collect();
    println!("{}", out.display());
    println!(
        "{} frames; on-time intervals mean {mean:.3} ms, SD {sd:.3} ms; {} missed their \
         refresh{} ({} refreshes in all)",
        rows.len(),
        missed.len(),
        if missed.is_empty() {
            String::new()
        } else {
            format!(" (frames {missed:?})")
        },
        stats.missed_refreshes
    );
    Ok(())
}

fn test(
    rig_path: &Path,
    seconds: f64,
    only: Option<&str>,
    steps: usize,
    patch_px: Option<usize>,
) -> Result<(), CliError> {
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(CliError::bad_input("--seconds must be a positive number"));
    }
    if !(2..=256).contains(&steps) {
        return Err(CliError::bad_input("--steps must be 2 to 256"));
    }
    let patterns = match only {
        None => Pattern::ALL.to_vec(),
        Some(name) => vec![Pattern::parse(name).ok_or_else(|| {
            CliError::bad_input(format!("--pattern {name:?}: use steps or grating"))
        })?],
    };
    let (display, monitor, rig_patch) = display_of(rig_path)?;
    let encoding = display.encoding.clone().ok_or_else(|| {
        CliError::bad_input(format!(
            "{}: the display has no transfer function; give display.gamma or display.lut \
             (`accom display lut --rig {}` measures one)",
            rig_path.display(),
            rig_path.display()
        ))
    })?;
    let composer = composer(&display, &encoding, patch_px.or(rig_patch));
    let frames: Vec<(Pattern, Vec<u32>)> = patterns
        .iter()
        .map(|p| {
            let image = p.image(display.width_px, display.height_px, steps);
            (*p, composer.compose(&image, 1.0, false))
        })
        .collect();
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::starting_at(0));
    let (mut window, mut keys) = open(&display, monitor, frames[0].1.clone(), clock.clone())?;
    say!(
        "on monitor {} ({}×{}); space: next pattern, escape: stop",
        window.monitor.name,
        display.width_px,
        display.height_px
    );
    let interrupt = super::interrupt_flag();
    'patterns: for (pattern, frame) in &frames {
        say!("pattern {}", pattern.name());
        let start = clock.now_ns();
        let end = start + (seconds * 1e9) as u64;
        let mut second = 0u64;
        while clock.now_ns() < end {
            // The patch toggles every second, so a sensor sees a 0.5 Hz square wave.
            let mut shown = frame.clone();
            composer.draw_patch(&mut shown, second % 2 == 1);
            let at = start + second * 1_000_000_000;
            window.present(Arc::new(shown), at)?;
            second += 1;
            let next = (start + second * 1_000_000_000).min(end);
            while clock.now_ns() < next {
                if interrupt.load(std::sync::atomic::Ordering::SeqCst) {
                    break 'patterns;
                }
                match keys.poll(clock.now_ns(), Awaiting::Continue).map(|k| k.key) {
                    Some(SubjectKey::Abort) => break 'patterns,
                    Some(SubjectKey::Continue) => continue 'patterns,
                    _ => clock.sleep_until(clock.now_ns() + 10_000_000),
                }
            }
        }
    }
    print_stats(&window.close());
    Ok(())
}

fn lut(rig_path: &Path, levels: usize, out: Option<PathBuf>) -> Result<(), CliError> {
    if !(2..=256).contains(&levels) {
        return Err(CliError::bad_input("--levels must be 2 to 256"));
    }
    let (display, monitor, _) = display_of(rig_path)?;
    let out = out.unwrap_or_else(|| {
        rig_path
            .parent()
            .unwrap_or(Path::new("."))
            .join("display-lut.csv")
    });
    let n = display.width_px * display.height_px;
    // Raw codes: the table measures the display itself, with no encoding in between.
    let field = |primary: usize, code: u8| vec![u32::from(code) << (8 * (2 - primary)); n];
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::starting_at(0));
    let (mut window, _keys) = open(&display, monitor, field(0, 0), clock.clone())?;
    let codes = lut_codes(levels);
    say!(
        "{} codes × 3 primaries on monitor {}: type the photometer's reading (any unit) \
         after each prompt and press Enter",
        codes.len(),
        window.monitor.name
    );
    let stdin = std::io::stdin();
    let mut lines = stdin.lock().lines();
    let mut readings = Vec::with_capacity(codes.len());
    for &code in &codes {
        let mut row = [0.0; 3];
        for (primary, name) in ["R", "G", "B"].iter().enumerate() {
            window.present(Arc::new(field(primary, code)), clock.now_ns())?;
            row[primary] = loop {
                eprint!("{name} at code {code}: ");
                let line = lines.next().ok_or_else(|| {
                    CliError::failed(format!(
                        "input ended before every level was read; nothing written to {}",
                        out.display()
                    ))
                })?;
                let line = line.map_err(|e| CliError::failed(format!("reading stdin: {e}")))?;
                match line.trim().parse::<f64>() {
                    Ok(v) if v.is_finite() && v >= 0.0 => break v,
                    _ => say!("  {:?} is not a reading; type a number ≥ 0", line.trim()),
                }
            };
        }
        readings.push(row);
    }
    let stats = window.close();
    let text = table_csv(&codes, &readings);
    // Refuse a table the rig could not load (readings that do not rise with the code).
    let encoding = DisplayEncoding::parse_table(&out, &text)
        .map_err(|e| CliError::failed(format!("{e}; nothing written")))?;
    accom::base::atomic_file::write(&out, text.as_bytes())
        .map_err(|e| CliError::failed(format!("writing {}: {e}", out.display())))?;
    println!("{}", out.display());
    let curves = encoding
        .curves()
        .expect("a parsed table is measured curves");
    let gammas: Vec<String> = curves
        .iter()
        .zip(["R", "G", "B"])
        .map(|(c, name)| match fit_gamma(c) {
            Some(g) => format!("{name} {g:.3}"),
            None => format!("{name} (no fit)"),
        })
        .collect();
    println!("fitted gamma: {}", gammas.join(", "));
    say!(
        "use it: in {}'s [display] table, put lut = \"{}\" (and remove gamma)",
        rig_path.display(),
        out.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    );
    print_stats(&stats);
    Ok(())
}
