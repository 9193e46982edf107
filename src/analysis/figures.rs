//! The export's figures: the study's Fig. 8/9 (median and single trials per change and
//! condition), Fig. 10 (conditions overlaid) and Fig. 11 (gain against simulated pixel
//! size) layouts, drawn from the cells `export::summarize` makes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::AnalysisError;
use super::cells::CellSummary;
use super::traces::{change_label, condition_rank, title_of};
use crate::plot::{Panel, Series, XScale, grid_panels};

fn colour_of(condition: &str) -> plotters::style::RGBColor {
    match condition {
        "real-change" => plotters::style::RGBColor(20, 20, 20),
        "defocus-only" => plotters::style::RGBColor(200, 60, 40),
        "defocus-plus-lca" => plotters::style::RGBColor(30, 100, 200),
        _ => plotters::style::RGBColor(40, 150, 70),
    }
}

/// The changes of `cells`, nearest first, and their conditions in the figures' order.
fn layout(cells: &[&CellSummary]) -> (Vec<f64>, Vec<String>) {
    let mut conditions: Vec<String> = cells.iter().map(|c| c.condition.clone()).collect();
    conditions.sort_by_key(|c| condition_rank(c));
    conditions.dedup();
    let mut deltas: Vec<f64> = cells.iter().map(|c| c.delta_d).collect();
    deltas.sort_by(|a, b| b.total_cmp(a));
    deltas.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    (deltas, conditions)
}

/// The y range that shows every point and band of `series` and the change, with margins.
fn y_range_of(panels: &[Panel], deltas: &[f64]) -> (f64, f64) {
    let mut range = (-0.5f64, 0.5f64);
    for s in panels.iter().flat_map(|p| &p.series) {
        for v in s
            .points
            .iter()
            .map(|p| p.1)
            .chain(s.band.iter().flat_map(|b| [b.1, b.2]))
        {
            range = (range.0.min(v), range.1.max(v));
        }
    }
    for d in deltas {
        range = (range.0.min(d.min(0.0) - 0.2), range.1.max(d.max(0.0) + 0.2));
    }
    range
}

fn points(c: &CellSummary, values: &[Option<f64>]) -> Vec<(f64, f64)> {
    c.times_s
        .iter()
        .zip(values)
        .filter_map(|(t, v)| v.map(|v| (*t, v)))
        .collect()
}

/// The cell's median trace, with its MAD band unless the individual traces are drawn.
fn median_series(c: &CellSummary, label: String, with_band: bool) -> Series {
    let mut median = Series::line(label, points(c, &c.median_d), colour_of(&c.condition));
    if with_band {
        median.band = c
            .times_s
            .iter()
            .zip(c.median_d.iter().zip(&c.mad_d))
            .filter_map(|(t, (m, d))| m.zip(*d).map(|(m, d)| (*t, m - d, m + d)))
            .collect();
    }
    median
}

/// The stimulus step, dashed: 0 before onset, the change while shown, 0 after.
fn stimulus_series(c: &CellSummary) -> Series {
    let (t0, t1) = (c.times_s[0], *c.times_s.last().unwrap_or(&0.0));
    let delta = c.delta_d;
    let mut stimulus = Series::line(
        "stimulus",
        vec![
            (t0, 0.0),
            (0.0, 0.0),
            (0.0, delta),
            (c.stimulus_s, delta),
            (c.stimulus_s, 0.0),
            (t1, 0.0),
        ],
        plotters::style::RGBColor(120, 120, 120),
    );
    stimulus.dashed = true;
    stimulus
}

const TIME_AXIS: &str = "time from stimulus onset (s)";
const ACCOMMODATION_AXIS: &str = "accommodation (D), nearer positive";

/// The sizes of the changes, smallest first, each with its changes (nearer first): the
/// rows of the Fig. 9 layout, where a panel holds the responses to +Δ and −Δ.
fn rows_by_size(deltas: &[f64]) -> Vec<Vec<f64>> {
    let mut rows: Vec<Vec<f64>> = Vec::new();
    let mut by_size = deltas.to_vec();
    by_size.sort_by(|a, b| a.abs().total_cmp(&b.abs()).then(b.total_cmp(a)));
    for d in by_size {
        match rows.last_mut() {
            Some(row) if (row[0].abs() - d.abs()).abs() < 1e-9 => row.push(d),
            _ => rows.push(vec![d]),
        }
    }
    rows
}

/// `colour` halfway to white: the response to a farther (negative) change beside the
/// nearer one's in the same panel.
fn tint(colour: plotters::style::RGBColor) -> plotters::style::RGBColor {
    let half = |c: u8| c + (255 - c) / 2;
    plotters::style::RGBColor(half(colour.0), half(colour.1), half(colour.2))
}

/// One subject and protocol, columns the conditions. Median (`individual` false): the
/// study's Fig. 9 layout, rows the sizes of the change (smallest first) with the median
/// traces and MAD bands of +Δ and −Δ in one panel (−Δ in a lighter tint). Trials
/// (`individual`): the Fig. 8 layout, rows the changes (nearest first) with every trial's
/// smoothed trace under the median. The stimulus steps dashed.
pub fn plot_grid(
    path: &Path,
    cells: &[&CellSummary],
    individual: bool,
) -> Result<Vec<PathBuf>, AnalysisError> {
    let (deltas, conditions) = layout(cells);
    let rows = if individual {
        deltas.iter().map(|&d| vec![d]).collect()
    } else {
        rows_by_size(&deltas)
    };
    let mut panels = Vec::new();
    for row in &rows {
        for condition in &conditions {
            let mut series = Vec::new();
            let mut stimuli = Vec::new();
            for &delta in row {
                let Some(c) = cells
                    .iter()
                    .find(|c| c.condition == *condition && (c.delta_d - delta).abs() < 1e-9)
                else {
                    continue;
                };
                if individual {
                    for (k, s) in c.smoothed.iter().enumerate() {
                        let label = match k {
                            0 => format!("single trials ({})", c.smoothed.len()),
                            _ => String::new(),
                        };
                        let mut line = Series::line(
                            label,
                            points(c, s),
                            plotters::style::RGBColor(150, 150, 150),
                        );
                        line.thin = true;
                        series.push(line);
                    }
                    series.push(median_series(c, format!("median of {}", c.trials), false));
                } else {
                    let mut median = median_series(
                        c,
                        format!("{}: median of {} ± MAD", change_label(delta), c.trials),
                        true,
                    );
                    if delta < 0.0 {
                        median.colour = tint(median.colour);
                    }
                    series.push(median);
                }
                let mut stimulus = stimulus_series(c);
                if !stimuli.is_empty() {
                    stimulus.label.clear();
                }
                stimuli.push(stimulus);
            }
            series.extend(stimuli);
            let change = match row.as_slice() {
                [d] => change_label(*d),
                _ => format!("±{}", change_label(row[0].abs()).trim_start_matches('+')),
            };
            panels.push(Panel {
                title: format!("{} {change}", title_of(condition)),
                series,
            });
        }
    }
    let y_range = y_range_of(&panels, &deltas);
    Ok(grid_panels(
        path,
        &panels,
        conditions.len(),
        TIME_AXIS,
        ACCOMMODATION_AXIS,
        y_range,
        XScale::Linear,
    )?)
}

/// The study's Fig. 10 layout (the persistence experiment), useful for any protocol: one
/// panel per change with every condition's median trace and MAD band overlaid, so the
/// conditions are compared over the whole stimulus.
pub fn plot_conditions(path: &Path, cells: &[&CellSummary]) -> Result<Vec<PathBuf>, AnalysisError> {
    let (deltas, conditions) = layout(cells);
    let panels: Vec<Panel> = deltas
        .iter()
        .map(|&delta| {
            let at: Vec<&&CellSummary> = conditions
                .iter()
                .filter_map(|cond| {
                    cells
                        .iter()
                        .find(|c| c.condition == *cond && (c.delta_d - delta).abs() < 1e-9)
                })
                .collect();
            let mut series: Vec<Series> = at
                .iter()
                .map(|c| {
                    median_series(
                        c,
                        format!("{} ({}) ± MAD", title_of(&c.condition), c.trials),
                        true,
                    )
                })
                .collect();
            series.extend(at.first().map(|c| stimulus_series(c)));
            Panel {
                title: format!("change {}: median and MAD", change_label(delta)),
                series,
            }
        })
        .collect();
    let y_range = y_range_of(&panels, &deltas);
    Ok(grid_panels(
        path,
        &panels,
        deltas.len().min(3),
        TIME_AXIS,
        ACCOMMODATION_AXIS,
        y_range,
        XScale::Linear,
    )?)
}

/// The study's Fig. 11 layout (the resolution experiment): per change, the mean gain
/// (± its standard error over trials) of each rendered condition against its simulated
/// pixel size on a log axis, with the conditions shown at native pixels only (Real
/// Change) drawn as dashed reference lines; Real Change at simulated pixels is a curve.
pub fn plot_resolution(
    path: &Path,
    cells: &[&CellSummary],
    pixel_arcmin: &BTreeMap<String, f64>,
) -> Result<Vec<PathBuf>, AnalysisError> {
    let (deltas, conditions) = layout(cells);
    let gain_of = |c: &CellSummary| -> Option<(f64, f64)> {
        let gain = c.gain?;
        let sem = c
            .sd_response_d
            .filter(|_| c.responses > 1)
            .map_or(0.0, |sd| sd / c.delta_d.abs() / (c.responses as f64).sqrt());
        Some((gain, sem))
    };
    let sizes: Vec<f64> = pixel_arcmin.values().copied().collect();
    let (x0, x1) = sizes
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    let mut y_range = (0.0f64, 1.1f64);
    let panels: Vec<Panel> = deltas
        .iter()
        .map(|&delta| {
            let at = |cond: &str| {
                cells
                    .iter()
                    .find(|c| c.condition == cond && (c.delta_d - delta).abs() < 1e-9)
            };
            // Rendered conditions grouped by their name without the pixel-size suffix.
            let mut rendered: BTreeMap<String, Vec<(f64, f64, f64)>> = BTreeMap::new();
            let mut series = Vec::new();
            for cond in &conditions {
                let Some((gain, sem)) = at(cond).and_then(|c| gain_of(c)) else {
                    continue;
                };
                y_range = (
                    y_range.0.min(gain - sem - 0.1),
                    y_range.1.max(gain + sem + 0.1),
                );
                match pixel_arcmin.get(cond) {
                    Some(&size) => {
                        let family = cond
                            .rsplit_once("-px")
                            .map_or(cond.as_str(), |(head, _)| head);
                        rendered
                            .entry(family.to_string())
                            .or_default()
                            .push((size, gain, sem));
                    }
                    None => {
                        let mut line = Series::line(
                            format!("{} at native pixels {gain:.2}", title_of(cond)),
                            vec![(x0, gain), (x1, gain)],
                            colour_of(cond),
                        );
                        line.dashed = true;
                        series.push(line);
                    }
                }
            }
            for (family, mut points) in rendered {
                points.sort_by(|a, b| a.0.total_cmp(&b.0));
                let mut s = Series::line(
                    title_of(&family),
                    points.iter().map(|p| (p.0, p.1)).collect(),
                    colour_of(&family),
                );
                s.markers = true;
                s.band = points.iter().map(|p| (p.0, p.1 - p.2, p.1 + p.2)).collect();
                series.push(s);
            }
            Panel {
                title: format!("change {}: gain ± SE", change_label(delta)),
                series,
            }
        })
        .collect();
    Ok(grid_panels(
        path,
        &panels,
        deltas.len().clamp(1, 3),
        "simulated pixel size (arcmin)",
        "gain (response / change)",
        y_range,
        XScale::Log2,
    )?)
}
