use accom::extract::detect::{detect, DetectorOptions};
use accom::extract::view::FrameView;
use accom::hardware::sim::family::SimInstrument;
use accom::hardware::sim::{AutorefractorSim, EyeState};
fn main() {
    let seed: u64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(3);
    let fam = SimInstrument::draw(seed);
    let base = fam.subject(seed * 1000 + 10);
    for (blur, ring, noise, q) in [(0.5, 1.0, 1.0, None), (1.0, 1.0, 1.0, None), (2.0, 1.0, 1.0, None), (3.0, 1.0, 1.0, None), (3.0, 0.5, 1.0, None), (3.0, 0.5, 1.8, None), (3.0, 0.5, 1.8, Some(25u8)), (0.5,1.0,1.0,Some(25u8))] {
        let mut a = base.clone();
        a.blur_px = blur; a.ring_level *= ring; a.noise *= noise; a.capture.compression_quality = q; a.fundus_glow = 0.0; a.crescent = 0.0; if let Ok(drop) = std::env::var("DROP") { let _ = &drop; if drop.contains("cap") { a.capture = accom::hardware::sim::capture_effects::CaptureEffects::none(); } if drop.contains("gaps") { a.ring_gaps = 0.0; } if drop.contains("beads") { a.ring_beads = 0; } if drop.contains("glints") { a.glints = 0; } if drop.contains("osd") { a.overlay = false; } if drop.contains("jit") { a.line_jitter = 0.0; } if drop.contains("vig") { a.vignetting = 0.0; } if drop.contains("tex") { a.iris_texture = 0.0; } if drop.contains("noise") { a.noise = 0.0001; } if drop.contains("defocus") { a.ring_defocus_sigma_px_per_d = 0.0; } }
 if std::env::var_os("PLAIN").is_some() { let keep = std::env::var("KEEP").unwrap_or_default(); let b = base.clone(); a.capture = accom::hardware::sim::capture_effects::CaptureEffects::none(); a.ring_gaps = 0.0; a.ring_beads = 0; a.glints = 0; a.overlay = false; a.line_jitter = 0.0; a.vignetting=0.0; a.iris_texture = 0.0; a.noise = 0.0001; a.ring_defocus_sigma_px_per_d = 0.0;
 if keep.contains("cap") { a.capture = b.capture.clone(); a.capture.compression_quality = q; } if keep.contains("gaps") { a.ring_gaps = b.ring_gaps; } if keep.contains("beads") { a.ring_beads = b.ring_beads; a.bead_depth = b.bead_depth; } if keep.contains("glints") { a.glints = b.glints; } if keep.contains("osd") { a.overlay = b.overlay; } if keep.contains("jit") { a.line_jitter = b.line_jitter; } if keep.contains("vig") { a.vignetting = b.vignetting; } if keep.contains("tex") { a.iris_texture = b.iris_texture; } if keep.contains("noise") { a.noise = b.noise * noise; } if keep.contains("defocus") { a.ring_defocus_sigma_px_per_d = b.ring_defocus_sigma_px_per_d; } }
        let sim = AutorefractorSim::new(fam.instrument.clone(), a.clone());
        let mut errs = Vec::new();
        for k in 0..20 {
            let eye = EyeState { pupil_mm: 5.0, sphere_d: -1.0, cylinder_d: std::env::var("CYL").ok().and_then(|c| c.parse().ok()).unwrap_or(-0.5), axis_deg: 30.0, ..EyeState::steady(0.0) };
            let truth = sim.truth(&eye);
            let f = sim.render(&eye, k);
            let d = detect(&FrameView::new(&f, fam.instrument.pixel_aspect, None), &DetectorOptions::default());
            if let Some(r) = d.ring { if k==0 { println!("  width {:.2} se {:.3} ellipse {:?} truth {:?}", r.width_px, r.diameter_se_px, r.ellipse, truth); } errs.push(r.ellipse.mean_diameter() - 0.5*(truth.ring_axis_diameter_px + truth.ring_cross_diameter_px)); }
        }
        let m = errs.iter().sum::<f64>() / errs.len().max(1) as f64;
        println!("blur {blur} ring x{ring} noise x{noise} q {q:?}: n {} mean diameter error {m:+.3} px ({:+.3} D) ring sigma {:.2}", errs.len(), m / fam.instrument.ring_slope_px_per_d, a.ring_sigma_px);
    }
}
