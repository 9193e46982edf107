//! Subjects drawn from a population: each subject's accommodation parameters drawn
//! uniformly within the ranges the literature gives for young adults, around the rig's
//! subject (what no range is given for is the rig's).
//!
//! A simulated study of several subjects needs subjects who differ as real ones do; one
//! subject with several noise seeds would understate the between-subject variance the
//! paper's group statistics are about.

use crate::base::rng::SplitMix64;
use crate::hardware::rig::subject::SubjectParams;

/// One parameter's population range and where it comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PopulationRange {
    pub parameter: &'static str,
    pub low: f64,
    pub high: f64,
    pub source: &'static str,
}

const fn range(
    parameter: &'static str,
    low: f64,
    high: f64,
    source: &'static str,
) -> PopulationRange {
    PopulationRange {
        parameter,
        low,
        high,
        source,
    }
}

const GAIN: PopulationRange = range(
    "gain",
    0.8,
    0.9,
    "steady-state gain for moderate demands (Labhishetty, Cholewiak, Roorda & Banks \
     2021, J Vis 21(3):21; shared/reference/autorefractor.md §6)",
);
const TONIC: PopulationRange = range(
    "tonic_d",
    0.5,
    1.0,
    "where lags turn to leads, the tonic level (Labhishetty et al. 2021; \
     autorefractor.md §6)",
);
const LATENCY_LOW: PopulationRange = range(
    "latency_low_s",
    0.3,
    0.35,
    "the subject's latencies span 0.05 s from this, within 0.3–0.4 s (Campbell & \
     Westheimer 1960; Heron, Charman & Schor 2001)",
);
const TAU_LOW: PopulationRange = range(
    "tau_low_s",
    0.2,
    0.3,
    "the subject's time constants span 0.1 s from this, within 0.2–0.4 s (Kasthurirangan \
     & Glasser 2005, IOVS 46:3463)",
);
const MICROFLUCTUATION: PopulationRange = range(
    "microfluctuation_rms_d",
    0.1,
    0.2,
    "RMS of the microfluctuations (Winn & Gilmartin 1992, OPO 12:252; Charman & Heron \
     2015, OPO 35:476)",
);
const PUPIL_PER_D: PopulationRange = range(
    "pupil_mm_per_d",
    -0.5,
    -0.3,
    "near-reflex constriction per dioptre (autorefractor.md §6, low confidence)",
);
const HIPPUS: PopulationRange = range(
    "hippus_mm",
    0.12,
    0.34,
    "pupillary unrest, the range of medians (autorefractor.md §6, source 27)",
);
const BLINKS: PopulationRange = range(
    "blinks_per_min",
    8.0,
    21.0,
    "blink rate in primary gaze, 95 % range (Doughty 2001, OVS 78:712)",
);
const BLUR_SHARE: PopulationRange = range(
    "blur_share",
    0.05,
    0.3,
    "assumed: the blur cue's share (the chromatic cues keep their 0.5 : 0.35 ratio); \
     Kruger et al. 1997 (Vision Res. 37:2511) found accommodation in monochromatic light \
     reduced by different amounts in different subjects",
);

/// The ranges each drawn subject's parameters come from (uniform within each).
pub const POPULATION: [PopulationRange; 9] = [
    GAIN,
    TONIC,
    LATENCY_LOW,
    TAU_LOW,
    MICROFLUCTUATION,
    PUPIL_PER_D,
    HIPPUS,
    BLINKS,
    BLUR_SHARE,
];

/// The subject `index` of a population seeded by `seed`: `base` with the parameters of
/// `POPULATION` drawn (the same seed and index give the same subject).
pub fn draw_subject(base: &SubjectParams, seed: u64, index: usize) -> SubjectParams {
    // Each subject's own stream: the state mixed from the seed and the index (states a
    // multiple of SplitMix64's increment apart would give one stream shifted).
    let mixed = SplitMix64::new(seed).next_u64() ^ SplitMix64::new(!(index as u64)).next_u64();
    let mut rng = SplitMix64::new(SplitMix64::new(mixed).next_u64());
    let mut value = |r: PopulationRange| r.low + (r.high - r.low) * rng.uniform();
    let mut p = base.clone();
    p.gain = value(GAIN);
    p.tonic_d = value(TONIC);
    let latency_low_s = value(LATENCY_LOW);
    p.latency_s = (latency_low_s, latency_low_s + 0.05);
    let tau_low_s = value(TAU_LOW);
    p.tau_s = (tau_low_s, tau_low_s + 0.1);
    p.microfluctuation_rms_d = value(MICROFLUCTUATION);
    p.pupil_mm_per_d = value(PUPIL_PER_D);
    p.hippus_mm = value(HIPPUS);
    p.blinks_per_min = value(BLINKS);
    let blur = value(BLUR_SHARE);
    let chromatic = base.cues.s_vs_lm + base.cues.l_vs_m;
    let rest = 1.0 - blur;
    p.cues.blur = blur;
    if chromatic > 0.0 {
        p.cues.s_vs_lm = rest * base.cues.s_vs_lm / chromatic;
        p.cues.l_vs_m = rest * base.cues.l_vs_m / chromatic;
    } else {
        p.cues.s_vs_lm = rest;
        p.cues.l_vs_m = 0.0;
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simulation::observer_tests::params;

    #[test]
    fn drawn_subjects_differ_stay_in_their_ranges_and_repeat_with_the_seed() {
        let base = params(0.1);
        let subjects: Vec<SubjectParams> = (0..50).map(|i| draw_subject(&base, 7, i)).collect();
        assert_eq!(subjects[3], draw_subject(&base, 7, 3));
        assert_ne!(subjects[3], draw_subject(&base, 8, 3));
        for p in &subjects {
            assert!((0.8..=0.9).contains(&p.gain));
            assert!((0.5..=1.0).contains(&p.tonic_d));
            assert!(p.latency_s.0 >= 0.3 && p.latency_s.1 <= 0.4 + 1e-12);
            assert!(p.tau_s.0 >= 0.2 && p.tau_s.1 <= 0.4 + 1e-12);
            assert!((0.05..=0.3).contains(&p.cues.blur));
            let total = p.cues.blur + p.cues.s_vs_lm + p.cues.l_vs_m;
            assert!((total - 1.0).abs() < 1e-12, "shares sum to {total}");
            assert!((p.cues.s_vs_lm / p.cues.l_vs_m - 0.5 / 0.35).abs() < 1e-9);
            // Not drawn: the rig's.
            assert_eq!(
                (p.refraction_d, p.pupil_mm),
                (base.refraction_d, base.pupil_mm)
            );
        }
        // Independent draws: no uniform variate of one subject reappears in another's.
        let values = |p: &SubjectParams| {
            [
                (p.gain - GAIN.low) / (GAIN.high - GAIN.low),
                (p.tonic_d - TONIC.low) / (TONIC.high - TONIC.low),
                (p.microfluctuation_rms_d - MICROFLUCTUATION.low)
                    / (MICROFLUCTUATION.high - MICROFLUCTUATION.low),
                (p.hippus_mm - HIPPUS.low) / (HIPPUS.high - HIPPUS.low),
            ]
        };
        for seed in [1, 7] {
            let drawn: Vec<SubjectParams> = (0..8).map(|i| draw_subject(&base, seed, i)).collect();
            for (i, p) in drawn.iter().enumerate() {
                for q in &drawn[i + 1..] {
                    for v in values(p) {
                        assert!(
                            !values(q).iter().any(|w| (w - v).abs() < 1e-9),
                            "seed {seed}"
                        );
                    }
                }
            }
        }
        // Spread across the ranges, not stuck at one end.
        let gains: Vec<f64> = subjects.iter().map(|p| p.gain).collect();
        let (lo, hi) = gains
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &g| (a.min(g), b.max(g)));
        assert!(lo < 0.82 && hi > 0.88, "gains span {lo}..{hi}");
    }
}
