//! How the simulated eye reads its retinal image (`retina`) as a focus error: three cues,
//! each read the way the same signal of a sharp natural scene would mean it, each weighed
//! by how reliable it is on this image and by the subject's share for it
//! (`[subject.cues]`).
//!
//! - **Blur (even error).** Blur says how far from focus the image is, not which way. The
//!   eye gets the way from its own microfluctuations (Charman & Heron 1988, Ophthalmic
//!   Physiol. Opt. 8:153; the hill-climbing account Kruger et al. 1993 test): it compares
//!   the luminance contrast one probe (the subject's microfluctuation RMS) nearer and one
//!   farther, and reads the log-contrast slope as an error. It is as reliable as the
//!   contrast change that probe produces against the subject's contrast threshold: strong
//!   off focus on a sharp image, weak near focus and on an image already blurred on the
//!   screen (nothing the eye does sharpens it), absent without microfluctuations.
//! - **S against L+M, L against M (odd error).** Each is read relative to where the eye's
//!   luminance focus lies for a natural scene, so all three cues agree there: the eye's
//!   white-light focus is its luminance peak (near the green primary, by the primaries'
//!   luminance shares), not where blue and red are equally sharp. Each is as reliable as
//!   its usable contrast against the threshold (none when one of its images is black, as
//!   in monochromatic light) times how informative it is: how much it changes as the
//!   eye's focus fluctuates, against a natural scene's change (none with the LCA
//!   neutralised, where the comparison is the same at every focus).
//!
//! The error the eye acts on is the cues' readings averaged with weights share ×
//! reliability. The look's evidence is the cues' shares × how informative each is, against
//! the same for a sharp natural scene at that error (1 at most), and the response is as
//! much slower than its time constant: a missing or uninformative cue leaves the eye slower
//! to follow, so that accommodation in monochromatic light or with the LCA neutralised is
//! reduced, not abolished, at the frequencies a moving target asks for (Kruger et al.
//! 1993; Aggarwala et al. 1995, IOVS 36:2695), and reversed LCA pulls against the blur
//! cue. The luminance contrast's reliability `c/(c + threshold)` scales the response toward
//! the tonic level, so a uniform field leaves the eye at rest.

use std::collections::BTreeMap;

use super::retina::{RetinalImage, RetinalSignal, null_of};
use crate::hardware::rig::subject::CueWeights;

/// The range searched for a natural scene's focus, D.
const SEARCH_D: f64 = 3.0;
/// Step of the natural scene's slopes, D.
const GRID_STEP_D: f64 = 0.02;
/// The least change, as a fraction of a natural scene's at focus, that makes a chromatic
/// signal fully informative.
const NATURAL_CHANGE_FLOOR: f64 = 0.25;
/// Pupils are read with the natural scene of the nearest 0.1 mm.
const PUPIL_BUCKETS_PER_MM: f64 = 10.0;

/// A natural scene's signal inverted over its monotonic range around its null.
struct Table {
    /// The focus error of the signal's null.
    null_d: f64,
    /// (signal, focus error − null), signal strictly increasing.
    points: Vec<(f64, f64)>,
}

impl Table {
    /// None if the signal does not cross zero rising within ±SEARCH_D.
    fn new(signal: impl Fn(f64) -> f64) -> Option<Table> {
        let null_d = null_of(SEARCH_D, &signal)?;
        let side = |direction: f64| {
            let mut points: Vec<(f64, f64)> = Vec::new();
            let mut e = direction * GRID_STEP_D;
            while e.abs() < SEARCH_D {
                let s = signal(null_d + e);
                let last = points.last().map_or(0.0, |p| p.0);
                if (s - last) * direction <= 0.0 {
                    break;
                }
                points.push((s, e));
                e += direction * GRID_STEP_D;
            }
            points
        };
        let mut points = side(-1.0);
        points.reverse();
        points.push((0.0, 0.0));
        points.extend(side(1.0));
        Some(Table { null_d, points })
    }

    /// The focus error that `signal` means for a natural scene (clamped to the table's
    /// range: a saturated signal gives the sign and part of the way).
    fn read(&self, signal: f64) -> f64 {
        let t = &self.points;
        let (first, last) = (t[0], t[t.len() - 1]);
        let beyond_null = if t.len() == 1 || signal <= first.0 {
            first.1
        } else if signal >= last.0 {
            last.1
        } else {
            let i = t.partition_point(|p| p.0 < signal);
            let (a, b) = (t[i - 1], t[i]);
            a.1 + (b.1 - a.1) * (signal - a.0) / (b.0 - a.0)
        };
        self.null_d + beyond_null
    }
}

/// A quantity of the natural scene sampled every GRID_STEP_D over ±SEARCH_D.
struct Grid(Vec<f64>);

impl Grid {
    /// The natural scene's looks at each grid point, taken once for every quantity.
    fn looks(
        natural: &RetinalImage,
        pupil_mm: f64,
        luminance: [f64; 3],
        probe_d: f64,
    ) -> Vec<Look> {
        let n = (2.0 * SEARCH_D / GRID_STEP_D).round() as usize;
        (0..=n)
            .map(|i| {
                let e = -SEARCH_D + i as f64 * GRID_STEP_D;
                Look::new(natural, e, pupil_mm, luminance, probe_d)
            })
            .collect()
    }

    fn of(looks: &[Look], f: impl Fn(&Look) -> f64) -> Grid {
        Grid(looks.iter().map(f).collect())
    }

    fn at(&self, focus_error_d: f64) -> f64 {
        let i = ((focus_error_d + SEARCH_D) / GRID_STEP_D).round().max(0.0) as usize;
        self.0[i.min(self.0.len() - 1)]
    }
}

/// The retinal signal at a focus error and one probe nearer and farther (none without
/// microfluctuations).
struct Look {
    at: RetinalSignal,
    probes: Option<(RetinalSignal, RetinalSignal)>,
}

impl Look {
    fn new(
        image: &RetinalImage,
        focus_error_d: f64,
        pupil_mm: f64,
        luminance: [f64; 3],
        probe_d: f64,
    ) -> Look {
        if probe_d > 0.0 {
            let e = focus_error_d;
            let [nearer, at, farther] =
                image.signals([e - probe_d, e, e + probe_d], pupil_mm, luminance);
            Look {
                at,
                probes: Some((nearer, farther)),
            }
        } else {
            Look {
                at: image.signal(focus_error_d, pupil_mm, luminance),
                probes: None,
            }
        }
    }

    /// The blur cue's signal: the log-contrast slope against accommodation across the
    /// probes (positive: more accommodation sharpens), 0 without probes.
    fn blur_slope(&self, probe_d: f64) -> f64 {
        match self.probes {
            Some((nearer, farther)) if nearer.contrast > 0.0 && farther.contrast > 0.0 => {
                (nearer.contrast.ln() - farther.contrast.ln()) / (2.0 * probe_d)
            }
            _ => 0.0,
        }
    }

    /// The larger luminance contrast change of the two probes, relative to the contrast.
    fn relative_contrast_change(&self) -> f64 {
        if self.at.contrast > 0.0 {
            self.contrast_change() / self.at.contrast
        } else {
            0.0
        }
    }

    /// The larger luminance contrast change of the two probes.
    fn contrast_change(&self) -> f64 {
        self.probes.map_or(0.0, |(nearer, farther)| {
            let c = self.at.contrast;
            (c - nearer.contrast)
                .abs()
                .max((c - farther.contrast).abs())
        })
    }

    /// How much a chromatic signal changes across the probes (None without them).
    fn change(&self, pick: fn(&RetinalSignal) -> f64) -> Option<f64> {
        self.probes
            .map(|(nearer, farther)| (pick(&farther) - pick(&nearer)).abs())
    }
}

/// A chromatic cue as the eye has learned it on natural scenes: the signal's inverse, and
/// how much the signal changes across the eye's probes at each focus error (none without
/// microfluctuations).
struct Chromatic {
    pick: fn(&RetinalSignal) -> f64,
    table: Table,
    natural_change: Option<Grid>,
    /// The change at the white-light focus.
    focus_change: f64,
}

impl Chromatic {
    /// `looks`: the natural scene's on the grid (none without microfluctuations).
    fn new(
        natural: &RetinalImage,
        pupil_mm: f64,
        luminance: [f64; 3],
        looks: Option<&[Look]>,
        focus_d: f64,
        pick: fn(&RetinalSignal) -> f64,
    ) -> Option<Chromatic> {
        let table = Table::new(|e| pick(&natural.signal(e, pupil_mm, luminance)))?;
        let natural_change =
            looks.map(|looks| Grid::of(looks, |look| look.change(pick).unwrap_or(0.0)));
        let focus_change = natural_change.as_ref().map_or(0.0, |g| g.at(focus_d));
        Some(Chromatic {
            pick,
            table,
            natural_change,
            focus_change,
        })
    }

    /// How informative a change across the probes is at `focus_error_d`: against the
    /// natural scene's change there, but where that signal has flattened against a
    /// quarter of its change at focus, so a nearly constant signal stays uninformative.
    fn informativeness(&self, change: f64, focus_error_d: f64) -> f64 {
        let Some(natural) = &self.natural_change else {
            return 1.0;
        };
        let reference = natural
            .at(focus_error_d)
            .max(NATURAL_CHANGE_FLOOR * self.focus_change);
        if reference > 0.0 {
            (change / reference).min(1.0)
        } else {
            1.0
        }
    }

    /// How informative the natural scene's own signal is at `focus_error_d`.
    fn natural_informativeness(&self, focus_error_d: f64) -> f64 {
        let change = self
            .natural_change
            .as_ref()
            .map_or(0.0, |g| g.at(focus_error_d));
        self.informativeness(change, focus_error_d)
    }

    /// How informative the cue is in this look, and the focus error it reads as a natural
    /// scene's signal (with the sign the eye learned: with the LCA reversed it reads the
    /// error the wrong way). A comparison that does not change as the eye's focus
    /// fluctuates (the LCA neutralised) says nothing of focus. Without microfluctuations
    /// the eye cannot tell, and takes the signal at face value.
    fn read(&self, look: &Look, focus_error_d: f64) -> (f64, f64) {
        let read_d = self.table.read((self.pick)(&look.at));
        let informativeness = look
            .change(self.pick)
            .map_or(1.0, |change| self.informativeness(change, focus_error_d));
        (informativeness, read_d)
    }
}

/// What the eye has learned for one pupil.
struct Readers {
    /// Where a natural scene's luminance contrast peaks (focus error, D).
    focus_d: f64,
    /// The log-contrast slope's inverse and the relative contrast change across the
    /// probes at each error (none without microfluctuations).
    blur: Option<(Table, Grid)>,
    s_vs_lm: Option<Chromatic>,
    l_vs_m: Option<Chromatic>,
}

impl Readers {
    fn new(primary_nm: [f64; 3], pupil_mm: f64, luminance: [f64; 3], probe_d: f64) -> Readers {
        let Ok(natural) = RetinalImage::natural(primary_nm) else {
            return Readers {
                focus_d: 0.0,
                blur: None,
                s_vs_lm: None,
                l_vs_m: None,
            };
        };
        let focus_d = peak_d(|e| natural.signal(e, pupil_mm, luminance).contrast);
        let looks = (probe_d > 0.0).then(|| Grid::looks(&natural, pupil_mm, luminance, probe_d));
        let blur = looks.as_deref().and_then(|looks| {
            let table = Table::new(|e| {
                Look::new(&natural, e, pupil_mm, luminance, probe_d).blur_slope(probe_d)
            })?;
            Some((table, Grid::of(looks, Look::relative_contrast_change)))
        });
        let chromatic = |pick| {
            Chromatic::new(
                &natural,
                pupil_mm,
                luminance,
                looks.as_deref(),
                focus_d,
                pick,
            )
        };
        Readers {
            focus_d,
            blur,
            s_vs_lm: chromatic(|s| s.s_vs_lm.signal),
            l_vs_m: chromatic(|s| s.l_vs_m.signal),
        }
    }
}

/// Where `f` peaks over ±SEARCH_D (0.01 D scan, refined by a parabola through the best
/// sample and its neighbours).
fn peak_d(f: impl Fn(f64) -> f64) -> f64 {
    let step = 0.01;
    let n = (2.0 * SEARCH_D / step).round() as usize;
    let at = |i: usize| -SEARCH_D + i as f64 * step;
    let values: Vec<f64> = (0..=n).map(|i| f(at(i))).collect();
    let best = (0..=n)
        .max_by(|a, b| values[*a].total_cmp(&values[*b]))
        .unwrap_or(n / 2);
    if best == 0 || best == n {
        return at(best);
    }
    let (l, c, r) = (values[best - 1], values[best], values[best + 1]);
    let curvature = l - 2.0 * c + r;
    let shift = if curvature < 0.0 {
        0.5 * (l - r) / curvature
    } else {
        0.0
    };
    at(best) + shift * step
}

/// One look's reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// The focus error the cues signal together (their readings averaged with weights
    /// share × reliability), relative to the eye's white-light focus, D.
    pub error_d: f64,
    /// How much of a sharp natural scene's evidence the look carries (the cues' shares ×
    /// how informative each is, against the same for a natural scene at this error; 1 at
    /// most). The response is that much slower than its time constant.
    pub evidence: f64,
    /// How strongly the image holds accommodation against the tonic level: the luminance
    /// contrast's `c/(c + threshold)`.
    pub confidence: f64,
}

/// The simulated eye's reading of its retinal images, for one display's primaries.
pub struct Observer {
    primary_nm: [f64; 3],
    weights: CueWeights,
    probe_d: f64,
    contrast_threshold: f64,
    readers: BTreeMap<i64, Readers>,
}

impl Observer {
    /// An observer for primaries at `primary_nm` with cue `weights`, microfluctuations of
    /// `probe_d` RMS and a retinal contrast threshold.
    pub fn new(
        primary_nm: [f64; 3],
        weights: CueWeights,
        probe_d: f64,
        contrast_threshold: f64,
    ) -> Observer {
        Observer {
            primary_nm,
            weights,
            probe_d,
            contrast_threshold,
            readers: BTreeMap::new(),
        }
    }

    /// The primaries it reads.
    pub fn primary_nm(&self) -> [f64; 3] {
        self.primary_nm
    }

    fn readers(&mut self, pupil_mm: f64) -> &Readers {
        let bucket = (pupil_mm * PUPIL_BUCKETS_PER_MM).round() as i64;
        let (primary_nm, luminance, probe_d) =
            (self.primary_nm, self.weights.luminance, self.probe_d);
        self.readers.entry(bucket).or_insert_with(|| {
            Readers::new(
                primary_nm,
                bucket as f64 / PUPIL_BUCKETS_PER_MM,
                luminance,
                probe_d,
            )
        })
    }

    /// Where a sharp natural scene is best focused through a `pupil_mm` pupil (focus error
    /// of the luminance peak, D): the eye's white-light focus.
    pub fn white_light_focus_d(&mut self, pupil_mm: f64) -> f64 {
        self.readers(pupil_mm).focus_d
    }

    /// Reads `image` with the screen `focus_error_d` nearer than the eye's focus through a
    /// `pupil_mm` pupil: the error relative to the white-light focus that the cues signal.
    pub fn read(&mut self, image: &RetinalImage, focus_error_d: f64, pupil_mm: f64) -> Reading {
        let (weights, probe_d, threshold) = (self.weights, self.probe_d, self.contrast_threshold);
        let reliable = |c: f64| c / (c + threshold);
        let look = Look::new(image, focus_error_d, pupil_mm, weights.luminance, probe_d);
        let readers = self.readers(pupil_mm);
        // Every cue reads relative to the white-light focus: for a sharp natural scene
        // all agree (the blur cue's null is the luminance peak).
        let focus_d = readers.focus_d;
        // Each cue: (share, weight in the average, reading, how informative it is and
        // how informative a natural scene's is here).
        let blur = readers
            .blur
            .as_ref()
            .map_or((0.0, 0.0, 0.0, 0.0), |(table, natural)| {
                let informativeness = match natural.at(focus_error_d) {
                    n if n > 0.0 => (look.relative_contrast_change() / n).min(1.0),
                    _ => 1.0,
                };
                (
                    reliable(look.contrast_change()),
                    table.read(look.blur_slope(probe_d)) - focus_d,
                    informativeness,
                    1.0,
                )
            });
        let chromatic = |reader: &Option<Chromatic>, contrast: f64| {
            reader.as_ref().map_or((0.0, 0.0, 0.0, 0.0), |c| {
                let (informativeness, read_d) = c.read(&look, focus_error_d);
                (
                    reliable(contrast) * informativeness,
                    read_d - focus_d,
                    informativeness,
                    c.natural_informativeness(focus_error_d),
                )
            })
        };
        let cues = [
            (weights.blur, blur),
            (
                weights.s_vs_lm,
                chromatic(&readers.s_vs_lm, look.at.s_vs_lm.contrast),
            ),
            (
                weights.l_vs_m,
                chromatic(&readers.l_vs_m, look.at.l_vs_m.contrast),
            ),
        ];
        let weight: f64 = cues.iter().map(|(w, (r, ..))| w * r).sum();
        let informative: f64 = cues.iter().map(|(w, (_, _, i, _))| w * i).sum();
        let natural: f64 = cues.iter().map(|(w, (.., n))| w * n).sum();
        Reading {
            error_d: if weight > 0.0 {
                cues.iter().map(|(w, (r, e, ..))| w * r * e).sum::<f64>() / weight
            } else {
                0.0
            },
            evidence: if natural > 0.0 {
                (informative / natural).min(1.0)
            } else {
                0.0
            },
            confidence: reliable(look.at.contrast),
        }
    }
}
