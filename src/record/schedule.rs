//! The randomized trial list: drawn once from the protocol's seed with ChaCha8, then
//! stored as `schedule.csv` before trial 1. A session (and its resume) always reads the
//! stored order back, so no later change of a random-number crate can change it.

use std::path::Path;

use rand_chacha::ChaCha8Rng;
use rand_core::{RngCore, SeedableRng};

use super::RecordError;
use super::protocol::{Comparison, FIXATION_IMAGE, Order, Protocol};
use crate::base::fields::FieldError;
use crate::optics::chain::OpticalChain;
use crate::optics::method::Method;

/// One trial as scheduled.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    /// 1-based.
    pub trial: usize,
    pub condition: String,
    pub method: Option<Method>,
    pub delta_d: f64,
    /// Image id in the stimulus manifest shown in the stimulus phase.
    pub stimulus: String,
    /// Tunable-lens power in the stimulus phase.
    pub lens_power_d: f64,
    /// Stimulus distance in the stimulus phase (through the lenses).
    pub stimulus_demand_d: f64,
    /// Tunable-lens power in the fixation and blank phases.
    pub fixation_lens_power_d: f64,
    /// 1-based block (the whole session is block 1 for a fully shuffled order).
    pub block: usize,
    /// 1-based repeat of this condition × change.
    pub repeat: usize,
    /// The subject gets a break after this trial.
    pub break_after: bool,
    /// A comparison trial: what else it shows (`stimulus` is the first stimulus).
    pub comparison: Option<Shown>,
    /// The fixation phase's image when it is not the fixation plane: a follow-fixation
    /// condition's scene rendered for the ball at the fixation distance.
    pub fixation_scene: Option<String>,
}

impl Trial {
    /// The image of the fixation phase.
    pub fn fixation_image(&self) -> &str {
        self.fixation_scene.as_deref().unwrap_or(FIXATION_IMAGE)
    }
}

/// The other images of a comparison trial.
#[derive(Debug, Clone, PartialEq)]
pub struct Shown {
    pub second: String,
    /// The low-contrast scene before and after the first stimulus, and after the second.
    pub first_low: String,
    pub second_low: String,
    /// The method of the second stimulus.
    pub second_method: Method,
}

/// Header of `schedule.csv`; the first six columns are binding (docs/design.md §6).
const SCHEDULE_HEADER: &str = "trial,condition,method,delta_d,stimulus,lens_power_d,stimulus_demand_d,fixation_lens_power_d,block,repeat,break_after";

/// Uniform integer in `0..n` from 64 random bits (multiply-shift; the tiny bias is fixed
/// and identical everywhere, which is what reproducibility needs).
fn below(rng: &mut ChaCha8Rng, n: usize) -> usize {
    ((u128::from(rng.next_u64()) * n as u128) >> 64) as usize
}

/// Fisher–Yates, spelled out so the order depends only on the ChaCha8 stream.
fn shuffle<T>(items: &mut [T], rng: &mut ChaCha8Rng) {
    for i in (1..items.len()).rev() {
        let j = below(rng, i + 1);
        items.swap(i, j);
    }
}

/// Row `row` of a balanced Latin square (Williams design) of `n` conditions: every
/// condition appears once in each position, and (for even `n`) follows every other
/// condition equally often across rows.
fn latin_square_row(n: usize, row: usize) -> Vec<usize> {
    let first: Vec<usize> = (0..n)
        .map(|k| {
            if k % 2 == 1 {
                k.div_ceil(2)
            } else {
                (n - k / 2) % n
            }
        })
        .collect();
    first.iter().map(|c| (c + row) % n).collect()
}

/// Draws the schedule of a validated protocol for a rig.
pub fn draw(
    protocol: &Protocol,
    chain: &OpticalChain,
    seed: u64,
) -> Result<Vec<Trial>, RecordError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    if let Some(c) = &protocol.comparison {
        return draw_comparison(protocol, c, chain, &mut rng);
    }
    // Cells in protocol order: (condition index, delta, repeat).
    let per_condition: Vec<Vec<(usize, f64, usize)>> = protocol
        .conditions
        .iter()
        .enumerate()
        .map(|(ci, c)| {
            (1..=c.repeats)
                .flat_map(|r| c.deltas_d.iter().map(move |&d| (ci, d, r)))
                .collect()
        })
        .collect();
    let blocks: Vec<Vec<(usize, f64, usize)>> = match protocol.order {
        Order::Full => {
            let mut all: Vec<_> = per_condition.into_iter().flatten().collect();
            shuffle(&mut all, &mut rng);
            vec![all]
        }
        Order::Blocked | Order::Counterbalanced => {
            let order: Vec<usize> = if protocol.order == Order::Blocked {
                (0..per_condition.len()).collect()
            } else {
                latin_square_row(
                    per_condition.len(),
                    (seed % per_condition.len() as u64) as usize,
                )
            };
            order
                .into_iter()
                .map(|ci| {
                    let mut block = per_condition[ci].clone();
                    shuffle(&mut block, &mut rng);
                    block
                })
                .collect()
        }
    };
    let fixation_lens_power_d = chain
        .tunable_power_for("the fixation distance", protocol.fixation_d)
        .map_err(|e| RecordError::Rig(e.into()))?;
    let total = protocol.trials;
    let mut trials = Vec::with_capacity(total);
    for (bi, block) in blocks.iter().enumerate() {
        for (k, &(ci, delta_d, repeat)) in block.iter().enumerate() {
            let c = &protocol.conditions[ci];
            let n = trials.len() + 1;
            let demand = c.stimulus_demand_d(protocol.fixation_d, delta_d);
            let lens_power_d = chain
                .tunable_power_for(&format!("trial {n}"), demand)
                .map_err(|e| RecordError::Rig(e.into()))?;
            let end_of_block = k + 1 == block.len();
            let break_after = n < total
                && (protocol.break_every.is_some_and(|every| n % every == 0)
                    || (protocol.break_between_blocks && end_of_block));
            trials.push(Trial {
                trial: n,
                condition: c.name.clone(),
                method: c.method(),
                delta_d,
                stimulus: c.stimulus_id(protocol.fixation_d, delta_d),
                lens_power_d,
                stimulus_demand_d: demand,
                fixation_lens_power_d,
                block: bi + 1,
                repeat,
                break_after,
                comparison: None,
                fixation_scene: c.fixation_scene(protocol.fixation_d),
            });
        }
    }
    Ok(trials)
}

/// Every focus × pairing × order × repeat, shuffled together.
fn draw_comparison(
    protocol: &Protocol,
    c: &Comparison,
    chain: &OpticalChain,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<Trial>, RecordError> {
    let mut cells = Vec::new();
    for &focus_d in &c.focus_d {
        for &pair in &c.pairs {
            let orders: &[bool] = if c.both_orders {
                &[false, true]
            } else {
                &[false]
            };
            for &swapped in orders {
                for repeat in 1..=c.repeats {
                    cells.push((focus_d, pair, swapped, repeat));
                }
            }
        }
    }
    shuffle(&mut cells, rng);
    let total = cells.len();
    cells
        .into_iter()
        .enumerate()
        .map(|(i, (focus_d, pair, swapped, repeat))| {
            let n = i + 1;
            let lens_power_d = chain
                .tunable_power_for(&format!("trial {n}"), focus_d)
                .map_err(|e| RecordError::Rig(e.into()))?;
            let (first, second) = if swapped { (pair.1, pair.0) } else { pair };
            Ok(Trial {
                trial: n,
                condition: Comparison::pairing_name(pair),
                method: Some(first),
                delta_d: 0.0,
                stimulus: c.image(first, focus_d, false),
                lens_power_d,
                stimulus_demand_d: focus_d,
                fixation_lens_power_d: lens_power_d,
                block: 1,
                repeat,
                break_after: n < total && protocol.break_every.is_some_and(|every| n % every == 0),
                comparison: Some(Shown {
                    second: c.image(second, focus_d, false),
                    // Between stimuli the scene is rendered conventionally at low
                    // contrast, whichever methods are compared (as the paper did).
                    first_low: c.image(Method::Conventional, focus_d, true),
                    second_low: c.image(Method::Conventional, focus_d, true),
                    second_method: second,
                }),
                fixation_scene: None,
            })
        })
        .collect()
}

/// A `schedule.csv` row as written and read (the comparison columns only in a comparison
/// protocol's schedule).
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct ScheduleRow {
    trial: usize,
    condition: String,
    method: String,
    delta_d: f64,
    stimulus: String,
    lens_power_d: String,
    stimulus_demand_d: String,
    fixation_lens_power_d: String,
    block: usize,
    repeat: usize,
    break_after: u8,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    second_method: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    second_stimulus: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    first_low: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    second_low: Option<String>,
    /// Only in a schedule with a follow-fixation condition (empty: the fixation plane).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    fixation_image: Option<String>,
}

/// `schedule.csv` text.
pub fn to_csv(trials: &[Trial]) -> String {
    let comparison = trials.iter().any(|t| t.comparison.is_some());
    let text = |v: Option<&str>| comparison.then(|| v.unwrap_or_default().to_string());
    let follows = trials.iter().any(|t| t.fixation_scene.is_some());
    crate::base::table::write_rows(trials.iter().map(|t| {
        let shown = t.comparison.as_ref();
        ScheduleRow {
            trial: t.trial,
            condition: t.condition.clone(),
            method: t.method.map_or("", Method::name).into(),
            delta_d: t.delta_d,
            stimulus: t.stimulus.clone(),
            lens_power_d: format!("{:.6}", t.lens_power_d),
            stimulus_demand_d: format!("{:.6}", t.stimulus_demand_d),
            fixation_lens_power_d: format!("{:.6}", t.fixation_lens_power_d),
            block: t.block,
            repeat: t.repeat,
            break_after: u8::from(t.break_after),
            second_method: text(shown.map(|s| s.second_method.name())),
            second_stimulus: text(shown.map(|s| s.second.as_str())),
            first_low: text(shown.map(|s| s.first_low.as_str())),
            second_low: text(shown.map(|s| s.second_low.as_str())),
            fixation_image: follows.then(|| t.fixation_scene.clone().unwrap_or_default()),
        }
    }))
}

/// Reads `schedule.csv` back (what a resumed session runs).
pub fn read_csv(path: &Path) -> Result<Vec<Trial>, RecordError> {
    let text = crate::base::input_file::read_text(path, crate::base::input_file::TABLE_CAP_BYTES)
        .map_err(|source| RecordError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |line: usize, field: &str, problem: String| {
        RecordError::Invalid(FieldError::at(path, line, field, problem))
    };
    let required: Vec<&str> = SCHEDULE_HEADER.split(',').collect();
    let rows = crate::base::table::read_rows::<ScheduleRow>(path, &text, &required)
        .map_err(|e| bad(e.line, "schedule", e.problem))?;
    let mut trials = Vec::with_capacity(rows.len());
    for crate::base::table::Row { line, value: r } in rows {
        let num = |field: &str, v: &str| {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| bad(line, field, format!("{v:?} is not a number")))
        };
        let method_of = |field: &str, name: &str| match name {
            "" => Ok(None),
            other => Method::parse(other)
                .filter(|m| *m != Method::RealChange)
                .map(Some)
                .ok_or_else(|| bad(line, field, format!("unknown method {other:?}"))),
        };
        let fixation_scene = r.fixation_image.filter(|id| !id.is_empty());
        let named = [("condition", &r.condition), ("stimulus", &r.stimulus)];
        for (field, name) in named
            .into_iter()
            .chain(fixation_scene.as_ref().map(|id| ("fixation_image", id)))
        {
            super::protocol_header::check_name(name).map_err(|p| bad(line, field, p))?;
        }
        let comparison = match r.second_method.as_deref() {
            Some(second) if !second.is_empty() => Some(Shown {
                second_method: method_of("second_method", second)?
                    .ok_or_else(|| bad(line, "second_method", "no second method".into()))?,
                second: r.second_stimulus.unwrap_or_default(),
                first_low: r.first_low.unwrap_or_default(),
                second_low: r.second_low.unwrap_or_default(),
            }),
            _ => None,
        };
        if r.trial != trials.len() + 1 {
            return Err(bad(
                line,
                "trial",
                format!("trial {} is out of order", r.trial),
            ));
        }
        if !r.delta_d.is_finite() {
            return Err(bad(line, "delta_d", "is not finite".into()));
        }
        trials.push(Trial {
            trial: r.trial,
            method: method_of("method", &r.method)?,
            condition: r.condition,
            delta_d: r.delta_d,
            stimulus: r.stimulus,
            lens_power_d: num("lens_power_d", &r.lens_power_d)?,
            stimulus_demand_d: num("stimulus_demand_d", &r.stimulus_demand_d)?,
            fixation_lens_power_d: num("fixation_lens_power_d", &r.fixation_lens_power_d)?,
            block: r.block,
            repeat: r.repeat,
            break_after: r.break_after == 1,
            comparison,
            fixation_scene,
        });
    }
    Ok(trials)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latin_square_rows_are_permutations_balanced_by_position() {
        for n in [2, 3, 4, 5] {
            let rows: Vec<Vec<usize>> = (0..n).map(|r| latin_square_row(n, r)).collect();
            for row in &rows {
                let mut sorted = row.clone();
                sorted.sort();
                assert_eq!(sorted, (0..n).collect::<Vec<_>>());
            }
            for pos in 0..n {
                let mut column: Vec<usize> = rows.iter().map(|r| r[pos]).collect();
                column.sort();
                assert_eq!(column, (0..n).collect::<Vec<_>>(), "n {n} position {pos}");
            }
        }
        // Even n: every ordered pair of neighbours appears exactly once.
        let rows: Vec<Vec<usize>> = (0..4).map(|r| latin_square_row(4, r)).collect();
        let mut pairs: Vec<(usize, usize)> = rows
            .iter()
            .flat_map(|r| r.windows(2).map(|w| (w[0], w[1])))
            .collect();
        pairs.sort();
        pairs.dedup();
        assert_eq!(pairs.len(), 12);
    }

    #[test]
    fn the_shuffle_depends_only_on_the_chacha_stream() {
        // Same seed, same permutation (tests/protocol_schedule.rs pins a realized order).
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let mut items: Vec<usize> = (0..10).collect();
        shuffle(&mut items, &mut rng);
        let mut again = ChaCha8Rng::seed_from_u64(42);
        let mut items2: Vec<usize> = (0..10).collect();
        shuffle(&mut items2, &mut again);
        assert_eq!(items, items2);
        let mut sorted = items.clone();
        sorted.sort();
        assert_eq!(sorted, (0..10).collect::<Vec<_>>());
        assert_ne!(items, (0..10).collect::<Vec<_>>());
    }
}
