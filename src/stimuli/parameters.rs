//! What determines a set's images, as the manifest records it and as each image's cache
//! key hashes it: structured JSON through serde (never `Debug` text), with object keys
//! in sorted order, so the key depends only on the values — not on the folder the set
//! was built from, the order fields are declared in, or how a type prints itself.

use serde::Serialize;
use serde_json::Value;

use super::error::ALGORITHM_VERSION;
use super::scene::Scene;
use super::spec::{Job, StimulusSpec};
use crate::base::hash::sha256_hex;
use crate::hardware::rig::PitchGeometry;
use crate::optics::psf::Spectrum;
use crate::optics::spectral::KernelBudget;
use crate::render::conv::Boundary;
use crate::render::methods::Solver;
use crate::render::tv::TvKind;

/// Of the display, what the images depend on (not its presenter, refresh or encoding).
#[derive(Serialize)]
struct DisplayParameters<'a> {
    width_px: usize,
    height_px: usize,
    pitch_arcmin: f64,
    /// Recorded for a pitch measured at the screen; absent for one measured through the
    /// lenses, so the keys of every set built before it existed stay as they were.
    #[serde(skip_serializing_if = "through_lenses")]
    pitch_geometry: &'a PitchGeometry,
    primaries: &'a [Spectrum; 3],
    reference_primary: usize,
}

fn through_lenses(geometry: &&PitchGeometry) -> bool {
    **geometry == PitchGeometry::ThroughLenses
}

#[derive(Serialize)]
struct SetParameters<'a> {
    display: DisplayParameters<'a>,
    pupil_mm: f64,
    kernel_budget: KernelBudget,
    boundary: Boundary,
    scene: &'a Scene,
    solver: &'a Solver,
    psi: f64,
    tv: TvKind,
}

/// Sorts every object's keys (serde_json keeps them sorted unless a dependency turns on
/// `preserve_order`; this keeps the key canonical either way).
fn canonical(value: Value) -> Value {
    match value {
        Value::Object(map) => {
            let mut entries: Vec<(String, Value)> = map.into_iter().collect();
            entries.sort_by(|a, b| a.0.cmp(&b.0));
            Value::Object(
                entries
                    .into_iter()
                    .map(|(k, v)| (k, canonical(v)))
                    .collect(),
            )
        }
        Value::Array(items) => Value::Array(items.into_iter().map(canonical).collect()),
        other => other,
    }
}

impl StimulusSpec {
    /// What every image of the set shares, as the manifest records it.
    pub(super) fn parameters(&self) -> Value {
        let d = &self.display;
        let parameters = SetParameters {
            display: DisplayParameters {
                width_px: d.width_px,
                height_px: d.height_px,
                pitch_arcmin: d.pitch_arcmin,
                pitch_geometry: &d.pitch_geometry,
                primaries: &d.primaries,
                reference_primary: d.reference_primary,
            },
            pupil_mm: self.pupil_mm,
            kernel_budget: self.kernel_budget,
            boundary: self.boundary,
            scene: &self.scene,
            solver: &self.solver,
            psi: self.psi,
            tv: self.tv,
        };
        // Plain numbers, strings and enums: serialising them cannot fail.
        canonical(serde_json::to_value(parameters).unwrap_or(Value::Null))
    }

    /// The image's key: the hash of the set's parameters, the algorithm version and the
    /// job, in their canonical JSON form.
    pub(super) fn key(&self, job: &Job) -> String {
        let mut description = self.parameters();
        description["algorithm_version"] = ALGORITHM_VERSION.into();
        description["method"] = serde_json::to_value(job.method).unwrap_or_default();
        description["delta_d"] = job.delta_d.into();
        description["pixel_block"] = job.pixel_block.into();
        // Only where they apply.
        if let Some(focus_d) = job.focus_d {
            description["focus_d"] = focus_d.into();
        }
        if (job.contrast - 1.0).abs() > 1e-12 {
            description["contrast"] = job.contrast.into();
        }
        if let Some(eye_focus_d) = job.eye_focus_d {
            description["eye_focus_d"] = eye_focus_d.into();
        }
        sha256_hex(canonical(description).to_string().as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn demo(path: &Path) -> StimulusSpec {
        StimulusSpec::load(path).unwrap()
    }

    #[test]
    fn parameters_are_structured_and_the_key_ignores_where_the_spec_was_named_from() {
        let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
        let direct = demo(&repo.join("stimuli/demo.toml"));
        let roundabout = demo(&repo.join("hardware/../stimuli/./demo.toml"));
        assert_ne!(direct.spec_path, roundabout.spec_path);
        let job = &direct.jobs[0];
        assert_eq!(direct.key(job), roundabout.key(job));
        let p = direct.parameters();
        assert!(p["solver"].is_object(), "{p}");
        assert!(p["display"]["width_px"].is_u64(), "{p}");
        let text = p.to_string();
        assert!(
            !text.contains(" {") && !text.contains("Spec"),
            "Debug text: {text}"
        );
        // A change to what the images depend on changes the key; a change to what they do
        // not (the presenter, the refresh rate) leaves it.
        let mut other = direct.clone();
        other.display.refresh_hz += 60.0;
        assert_eq!(other.key(job), direct.key(job));
        other.pupil_mm += 0.5;
        assert_ne!(other.key(job), direct.key(job));
    }
}
