//! The optical chain from the screen to the eye: thin lenses (fixed ones and the tunable
//! lens) at distances from the eye, traced paraxially, so a session asks for "stimulus
//! at 2.1 D" and gets the tunable-lens power that puts it there.
//!
//! Distances are measured from the eye's entrance pupil toward the screen. A stimulus at
//! demand `A` dioptres needs `A` dioptres of accommodation: the light reaching the eye has
//! vergence `−A` (so a positive demand is nearer, as in the study's `delta_d`).

/// A demand the chain cannot present, with the range it can.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "{what} needs the stimulus at {demand_d:.2} D, but this rig reaches {min_d:.2} to \
     {max_d:.2} D; change the protocol's distances or the rig's fixed lenses"
)]
pub struct Unreachable {
    pub what: String,
    pub demand_d: f64,
    pub min_d: f64,
    pub max_d: f64,
}

/// Thin lenses between the screen and the eye.
#[derive(Debug, Clone, PartialEq)]
pub struct OpticalChain {
    pub screen_distance_m: f64,
    pub tunable_distance_m: f64,
    /// Usable tunable-lens power (min, max).
    pub tunable_range_d: (f64, f64),
    /// (power_d, distance_m) of each fixed lens.
    pub fixed_lenses: Vec<(f64, f64)>,
}

/// One element of the chain during a trace.
struct Element {
    distance_m: f64,
    power_d: f64,
}

impl OpticalChain {
    /// Elements ordered from the screen toward the eye, with the tunable lens at `power_d`.
    fn elements(&self, tunable_power_d: f64) -> Vec<Element> {
        let mut elements: Vec<Element> = self
            .fixed_lenses
            .iter()
            .map(|&(power_d, distance_m)| Element {
                distance_m,
                power_d,
            })
            .collect();
        elements.push(Element {
            distance_m: self.tunable_distance_m,
            power_d: tunable_power_d,
        });
        elements.sort_by(|a, b| b.distance_m.total_cmp(&a.distance_m));
        elements
    }

    /// Ray-transfer (ABCD) matrix from the screen to the eye's entrance pupil.
    fn system_matrix(&self, tunable_power_d: f64) -> [[f64; 2]; 2] {
        let multiply = |a: [[f64; 2]; 2], b: [[f64; 2]; 2]| {
            [
                [
                    a[0][0] * b[0][0] + a[0][1] * b[1][0],
                    a[0][0] * b[0][1] + a[0][1] * b[1][1],
                ],
                [
                    a[1][0] * b[0][0] + a[1][1] * b[1][0],
                    a[1][0] * b[0][1] + a[1][1] * b[1][1],
                ],
            ]
        };
        let travel = |d: f64| [[1.0, d], [0.0, 1.0]];
        let lens = |p: f64| [[1.0, 0.0], [-p, 1.0]];
        let mut m = [[1.0, 0.0], [0.0, 1.0]];
        let mut position_m = self.screen_distance_m;
        for element in self.elements(tunable_power_d) {
            m = multiply(travel(position_m - element.distance_m), m);
            m = multiply(lens(element.power_d), m);
            position_m = element.distance_m;
        }
        multiply(travel(position_m), m)
    }

    /// Accommodative demand (D) of the screen seen through the chain.
    ///
    /// A ray leaving a screen point at angle `u` reaches the eye at height `B·u` and angle
    /// `D·u`, as if it came from `B/D` metres in front of the eye: the demand is `D/B`.
    pub fn demand_d(&self, tunable_power_d: f64) -> f64 {
        let m = self.system_matrix(tunable_power_d);
        m[1][1] / m[0][1]
    }

    /// Angular magnification of the screen through the chain, relative to the naked eye.
    /// A chief ray through the pupil centre leaves the screen at angle −y·A/B and reaches
    /// the eye at −y/B (det = 1), so the screen subtends `screen_distance / B` times more.
    pub fn magnification(&self, tunable_power_d: f64) -> f64 {
        self.screen_distance_m / self.system_matrix(tunable_power_d)[0][1]
    }

    /// How much to magnify an image shown at tunable power `to_d` so that its retinal size
    /// is what it was at `from_d` (Real Change trials).
    pub fn retinal_size_scale(&self, from_d: f64, to_d: f64) -> f64 {
        self.magnification(from_d) / self.magnification(to_d)
    }

    /// The demands the rig can present (min, max).
    pub fn reachable_range_d(&self) -> (f64, f64) {
        let (lo, hi) = self.tunable_range_d;
        let (a, b) = (self.demand_d(lo), self.demand_d(hi));
        (a.min(b), a.max(b))
    }

    /// Tunable-lens power that puts the stimulus at `demand_d`, or why it cannot be done.
    /// `what` names the request (e.g. the trial) in the error.
    pub fn tunable_power_for(&self, what: &str, demand_d: f64) -> Result<f64, Unreachable> {
        let (min_d, max_d) = self.reachable_range_d();
        if !demand_d.is_finite() || demand_d < min_d - 1e-9 || demand_d > max_d + 1e-9 {
            return Err(Unreachable {
                what: what.to_string(),
                demand_d,
                min_d,
                max_d,
            });
        }
        // Demand is monotonic in tunable power over the range (checked at validation).
        let (mut lo, mut hi) = self.tunable_range_d;
        let rising = self.demand_d(hi) > self.demand_d(lo);
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            if (self.demand_d(mid) < demand_d) == rising {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Ok(0.5 * (lo + hi))
    }

    /// Checks a list of requests (e.g. every trial of a protocol) before anything runs.
    pub fn check_reachable<'a>(
        &self,
        requests: impl IntoIterator<Item = (&'a str, f64)>,
    ) -> Result<(), Unreachable> {
        for (what, demand_d) in requests {
            self.tunable_power_for(what, demand_d)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain_at_eye(screen_m: f64, fixed: f64) -> OpticalChain {
        OpticalChain {
            screen_distance_m: screen_m,
            tunable_distance_m: 0.0,
            tunable_range_d: (-5.0, 15.0),
            fixed_lenses: vec![(fixed, 0.0)],
        }
    }

    #[test]
    fn lenses_at_the_eye_add_their_powers() {
        // Screen at 1 m, lenses at the eye: demand = 1/s − (P_fixed + P_tunable).
        let chain = chain_at_eye(1.0, -10.0);
        assert!((chain.demand_d(0.0) - 11.0).abs() < 1e-12);
        assert!((chain.demand_d(10.5) - 0.5).abs() < 1e-12);
        assert!((chain.magnification(0.0) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn vergence_propagates_over_distance() {
        // A +5 D lens 0.1 m in front of the eye, screen at 1 m: the screen's vergence at the
        // lens is −1/0.9, after it 5 − 1.111 = 3.889 D, converging to a point 0.2571 m
        // beyond the lens, i.e. 0.1571 m behind the eye: demand −1/0.1571 = −6.364 D.
        let chain = OpticalChain {
            screen_distance_m: 1.0,
            tunable_distance_m: 0.1,
            tunable_range_d: (0.0, 6.0),
            fixed_lenses: vec![],
        };
        let v = 5.0 - 1.0 / 0.9;
        let expected = -v / (1.0 - 0.1 * v);
        assert!((chain.demand_d(5.0) - expected).abs() < 1e-9);
        // Spectacle magnification of a thin lens at distance h: 1/(1 − h·P) over the
        // distance-corrected view; with the screen at finite distance it is s/B.
        let m = chain.magnification(5.0);
        let b = (1.0 - 0.1 * 5.0) * 0.9 + 0.1;
        assert!((m - 1.0 / b).abs() < 1e-9);
    }

    #[test]
    fn tunable_power_inverts_demand() {
        let chain = OpticalChain {
            screen_distance_m: 1.2,
            tunable_distance_m: 0.015,
            tunable_range_d: (-2.0, 14.0),
            fixed_lenses: vec![(-10.0, 0.03)],
        };
        let (min, max) = chain.reachable_range_d();
        for demand in [min, -1.0, 0.0, 1.5, 2.9, max] {
            let p = chain.tunable_power_for("test", demand).unwrap();
            assert!((chain.demand_d(p) - demand).abs() < 1e-9, "{demand}");
        }
    }

    #[test]
    fn unreachable_demand_names_the_request_and_the_range() {
        let chain = chain_at_eye(1.0, -10.0);
        let err = chain
            .check_reachable([("trial 3", 1.0), ("trial 17 (real-change +1.4 D)", 30.0)])
            .unwrap_err();
        let text = err.to_string();
        assert!(text.contains("trial 17 (real-change +1.4 D)"), "{text}");
        assert!(
            text.contains("30.00 D") && text.contains("-4.00 to 16.00 D"),
            "{text}"
        );
    }
}
