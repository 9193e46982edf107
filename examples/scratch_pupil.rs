use accom::extract::detect::{detect_tracked, DetectorOptions};
use accom::extract::pupil::{fit_pupil, Candidate, Reach, SearchRange};
use accom::extract::ellipse::Circle;
use accom::extract::view::FrameView;
use accom::hardware::sim::eye_clip::script_clip;
use accom::hardware::sim::family::SimInstrument;
use accom::hardware::sim::AutorefractorSim;
fn main() {
    let seed: u64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(3);
    let frame: usize = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(70);
    let _ = DetectorOptions::default();
    let fam = SimInstrument::draw(seed);
    let k = 1u64;
    let eye = fam.hard_subject(seed * 1000 + 10 + k);
    let sim = AutorefractorSim::new(fam.instrument.clone(), eye.clone());
    let clip = script_clip(&fam.hard_subject_clip(300, seed * 1000 + 10 + k), &eye);
    let f = &clip[frame];
    let img = sim.render(&f.eye, frame as u64);
    let t = sim.truth(&f.eye);
    let view = FrameView::new(&img, fam.instrument.pixel_aspect, None);
    println!("truth pupil ({:.1},{:.1}) d {:.1}; levels pupil {:.2} iris {:.2} skin {:.2}", t.pupil_x_px, t.pupil_y_px, t.pupil_diameter_px, eye.pupil_level, eye.iris_level, eye.skin_level);
    let c = Candidate { circle: Circle { cx: t.pupil_x_px, cy: t.pupil_y_px, r: t.pupil_diameter_px / 2.0 }, score: 0.1, contrast: (eye.iris_level - eye.pupil_level) as f32, inside_level: eye.pupil_level as f32, outside_level: eye.iris_level as f32 };
    let range = SearchRange { min_radius_px: 20.0, max_radius_px: 300.0, min_score: 0.03 };
    for reach in [Reach::Candidate, Reach::Previous] {
        println!("{:?}: {:?}", reach, fit_pupil(&view, &c, 60, &range, 60, reach).map(|p| (p.ellipse, p.lid.map(|l| l.cover_fraction))));
    }
    let d = detect_tracked(&view, &DetectorOptions::default(), None);
    println!("search: {:?} {:?} cand {:?}", d.pupil.map(|p| p.ellipse), d.pupil_failure, d.candidate);
    let cal = accom::extract::calibration::Calibration::load(std::path::Path::new(&format!("/tmp/simc/{seed}/cal.toml"))).unwrap();
    let opts = accom::extract::pipeline::ExtractOptions::calibrated(cal);
    let mut prev = None;
    for i in frame - 3..frame + 3 {
        let img = sim.render(&clip[i].eye, i as u64);
        let view = FrameView::new(&img, fam.instrument.pixel_aspect, None);
        let d = detect_tracked(&view, &opts.detector, prev.as_ref());
        println!("{i}: {:?} {:?} cand {:?}", d.pupil.map(|p| (p.ellipse.cx, p.ellipse.cy, p.ellipse.mean_diameter())), d.pupil_failure, d.candidate.map(|c| c.circle));
        prev = d.pupil;
    }
}
