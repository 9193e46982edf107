//! The simulated subject's parameters: its eye, its accommodation response, its pupil,
//! blinks and saccades, its breaks and forced choices. The simulated twin owns them; the
//! rig file's `[subject]` section fills them (`rig::subject`).

/// A validated simulated subject.
#[derive(Debug, Clone, PartialEq)]
pub struct SubjectParams {
    /// Spherical equivalent at zero accommodation.
    pub refraction_d: f64,
    pub cylinder_d: f64,
    pub axis_deg: f64,
    pub tonic_d: f64,
    pub gain: f64,
    pub latency_s: (f64, f64),
    pub tau_s: (f64, f64),
    /// Retinal contrast at which the colour signal has half its weight.
    pub contrast_threshold: f64,
    pub microfluctuation_rms_d: f64,
    pub microfluctuation_per_d: f64,
    pub pupil_mm: f64,
    pub pupil_mm_per_d: f64,
    pub hippus_mm: f64,
    pub blinks_per_min: f64,
    pub blink_s: (f64, f64),
    pub saccades_per_min: f64,
    pub blank_tau_s: f64,
    pub break_rest_s: f64,
    /// Forced-choice strengths of conventional, chromablur and reverse.
    pub depth_strength: [f64; 3],
    pub choice_s: f64,
}
