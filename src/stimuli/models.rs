//! The speed-against-error table of a built set's kernel models (`accom stimuli report
//! --set`): every eye kernel its manifest lists, computed again in one run with the model
//! the build chose and with the full model, so each row says what the choice saved and
//! what it cost in the worst-case retinal-image measure.

use std::collections::BTreeMap;

use rayon::prelude::*;
use serde::Serialize;

use super::error::StimulusError;
use super::manifest::Manifest;
use super::spec::StimulusSpec;
use crate::optics::psf::PrimaryBlur;
use crate::optics::spectral::{KernelBudget, primary_kernel, worst_case_difference};

const PRIMARY_NAMES: [&str; 3] = ["R", "G", "B"];

/// One kernel: the selected and the full model side by side.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KernelModelRow {
    pub primary: String,
    pub delta_d: f64,
    pub lca_scale: f64,
    pub pitch_arcmin: f64,
    /// How many times the set's images use this kernel (a primary of an image may use it twice).
    pub uses: usize,
    pub selected_samples: usize,
    pub full_samples: usize,
    /// The error the selection estimated (what the manifest records), grey levels.
    pub estimated_error_grey: f64,
    /// The selected kernel against the full one, `Σ|ΔK|/2 × 255`, grey levels.
    pub true_error_grey: f64,
    pub selected_s: f64,
    pub full_s: f64,
}

/// A kernel the manifest lists, and how often the images use it.
struct Wanted {
    delta_d: f64,
    lca_scale: f64,
    pitch_arcmin: f64,
    uses: usize,
}

/// The table for `manifest`, a set built from `spec` (its kernels recomputed; in parallel).
pub fn kernel_model_table(
    spec: &StimulusSpec,
    manifest: &Manifest,
) -> Result<Vec<KernelModelRow>, StimulusError> {
    // Distinct kernels, keyed by primary and the bits of what determines them.
    let mut kernels: BTreeMap<(usize, [u64; 3]), Wanted> = BTreeMap::new();
    for image in manifest.images.values() {
        for stats in &image.primaries {
            let Some(p) = PRIMARY_NAMES.iter().position(|n| *n == stats.primary) else {
                continue;
            };
            for k in &stats.kernels {
                let key = (
                    p,
                    [
                        k.delta_d.to_bits(),
                        k.lca_scale.to_bits(),
                        k.pitch_arcmin.to_bits(),
                    ],
                );
                kernels
                    .entry(key)
                    .or_insert(Wanted {
                        delta_d: k.delta_d,
                        lca_scale: k.lca_scale,
                        pitch_arcmin: k.pitch_arcmin,
                        uses: 0,
                    })
                    .uses += 1;
            }
        }
    }
    let viewing = spec.viewing();
    let reference_nm = viewing.reference_nm;
    kernels
        .into_par_iter()
        .map(|((p, _), wanted)| {
            let Wanted {
                delta_d,
                lca_scale,
                pitch_arcmin,
                uses,
            } = wanted;
            let blur = PrimaryBlur {
                pupil_mm: viewing.pupil_mm,
                delta_d,
                reference_nm,
                lca_scale,
                pitch_arcmin,
            };
            let compute = |budget| primary_kernel(blur, &viewing.primaries[p], budget);
            let render_error = |source: crate::optics::OpticsError| StimulusError::Render {
                id: format!("{} kernel at {delta_d} D", PRIMARY_NAMES[p]),
                source: crate::render::RenderError::from(source),
            };
            let (selected, chosen) = compute(spec.kernel_budget).map_err(render_error)?;
            let (full, full_model) = compute(KernelBudget::Exact).map_err(render_error)?;
            Ok(KernelModelRow {
                primary: PRIMARY_NAMES[p].to_string(),
                delta_d,
                lca_scale,
                pitch_arcmin,
                uses,
                selected_samples: chosen.wavelength_samples,
                full_samples: full_model.wavelength_samples,
                estimated_error_grey: chosen.error_grey,
                true_error_grey: worst_case_difference(&selected, &full) * 255.0,
                selected_s: chosen.seconds,
                full_s: full_model.seconds,
            })
        })
        .collect()
}

/// The table as Markdown, with the totals.
pub fn kernel_model_markdown(set: &str, rows: &[KernelModelRow]) -> String {
    let mut out = format!(
        "Kernel models of the set `{set}`: each eye kernel with the wavelength sampling the \
         build chose and with the full model, computed side by side. Errors are the \
         worst-case change of a retinal-image pixel, Σ|ΔK|/2 × 255, in 8-bit grey levels.\n\n\
         | primary | Δ (D) | LCA scale | pitch (arcmin) | uses | samples (chosen / full) \
         | estimated error | true error | time chosen (s) | time full (s) |\n\
         |---|---|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        out.push_str(&format!(
            "| {} | {:+.2} | {} | {} | {} | {} / {} | {:.4} | {:.4} | {:.3} | {:.3} |\n",
            r.primary,
            r.delta_d,
            r.lca_scale,
            r.pitch_arcmin,
            r.uses,
            r.selected_samples,
            r.full_samples,
            r.estimated_error_grey,
            r.true_error_grey,
            r.selected_s,
            r.full_s
        ));
    }
    let chosen: f64 = rows.iter().map(|r| r.selected_s).sum();
    let full: f64 = rows.iter().map(|r| r.full_s).sum();
    let worst = rows.iter().map(|r| r.true_error_grey).fold(0.0, f64::max);
    out.push_str(&format!(
        "\n{} kernels: {chosen:.1} s chosen against {full:.1} s full ({:.1}× faster); worst true \
         error {worst:.4} grey levels.\n",
        rows.len(),
        full / chosen.max(1e-9)
    ));
    out
}
