//! The tunable lens as a session uses it: how the rig drives it (focal-power mode, or
//! current through a measured current→power curve with a temperature coefficient), and
//! `CalibratedLens`, the Optotune driver with the rig's calibration, which speaks in
//! stimulus distances.

use std::borrow::BorrowMut;

use super::RigError;
use crate::hardware::optotune::{DriveReading, Optotune};
use crate::hardware::{DeviceError, FocusLens};
use crate::optics::chain::OpticalChain;

#[derive(Debug, Clone, PartialEq)]
pub enum LensDrive {
    /// The driver's focal-power mode (lens EEPROM calibration, temperature compensated).
    FocalPower,
    /// Current mode through a measured current→power curve.
    CurrentCurve(CurrentCurve),
}

/// A measured current→power curve with a temperature coefficient.
#[derive(Debug, Clone, PartialEq)]
pub struct CurrentCurve {
    /// (current_ma, power_d), increasing in current and strictly monotonic in power.
    points: Vec<(f64, f64)>,
    reference_c: f64,
    d_per_c: f64,
}

impl CurrentCurve {
    /// Builds a curve; points must be finite, increasing in current, monotonic in power.
    pub fn new(points: Vec<(f64, f64)>, reference_c: f64, d_per_c: f64) -> Result<Self, String> {
        if points.len() < 2 {
            return Err("needs at least two [current_ma, power_d] points".into());
        }
        if points.iter().any(|(i, p)| !i.is_finite() || !p.is_finite()) {
            return Err("every point must be a finite number".into());
        }
        if !reference_c.is_finite() || !d_per_c.is_finite() {
            return Err("reference_c and d_per_c must be finite".into());
        }
        if points.windows(2).any(|w| w[1].0 <= w[0].0) {
            return Err("currents must increase from point to point".into());
        }
        let rising = points[1].1 > points[0].1;
        if points
            .windows(2)
            .any(|w| (w[1].1 > w[0].1) != rising || w[1].1 == w[0].1)
        {
            return Err(
                "power must change monotonically with current (one current per power)".into(),
            );
        }
        Ok(CurrentCurve {
            points,
            reference_c,
            d_per_c,
        })
    }

    /// Power at a current and lens temperature (linear between measured points).
    pub fn power_d(&self, current_ma: f64, temperature_c: f64) -> f64 {
        interpolate(&self.points, current_ma) + self.d_per_c * (temperature_c - self.reference_c)
    }

    /// Current that gives `power_d` at `temperature_c`.
    pub fn current_ma(&self, power_d: f64, temperature_c: f64) -> Result<f64, RigError> {
        let at_reference = power_d - self.d_per_c * (temperature_c - self.reference_c);
        let swapped: Vec<(f64, f64)> = if self.points[1].1 > self.points[0].1 {
            self.points.iter().map(|&(i, p)| (p, i)).collect()
        } else {
            self.points.iter().rev().map(|&(i, p)| (p, i)).collect()
        };
        let (lo, hi) = (swapped[0].0, swapped[swapped.len() - 1].0);
        if !(lo..=hi).contains(&at_reference) {
            let shift = self.d_per_c * (temperature_c - self.reference_c);
            return Err(RigError::OffCurve {
                power_d,
                min_d: lo + shift,
                max_d: hi + shift,
                temperature_c,
            });
        }
        Ok(interpolate(&swapped, at_reference))
    }
}

/// Piecewise-linear interpolation in a table sorted by x, extrapolating the end segments.
fn interpolate(table: &[(f64, f64)], x: f64) -> f64 {
    let i = table
        .windows(2)
        .position(|w| x <= w[1].0)
        .unwrap_or(table.len() - 2);
    let ((x0, y0), (x1, y1)) = (table[i], table[i + 1]);
    y0 + (y1 - y0) * (x - x0) / (x1 - x0)
}

/// What the rig did to put a stimulus at a distance, for the journal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LensSetting {
    pub demand_d: f64,
    pub tunable_power_d: f64,
    pub reading: DriveReading,
    pub temperature_c: Option<f64>,
    pub magnification: f64,
}

/// The Optotune driver with the rig's calibration: speaks in stimulus distances. Holds
/// the driver owned (a session) or borrowed (a one-off command).
pub struct CalibratedLens<D: BorrowMut<Optotune> = Optotune> {
    driver: D,
    drive: LensDrive,
    chain: OpticalChain,
}

impl<D: BorrowMut<Optotune>> CalibratedLens<D> {
    pub fn new(driver: D, drive: LensDrive, chain: OpticalChain) -> Self {
        CalibratedLens {
            driver,
            drive,
            chain,
        }
    }

    pub fn driver(&mut self) -> &mut Optotune {
        self.driver.borrow_mut()
    }

    pub fn chain(&self) -> &OpticalChain {
        &self.chain
    }

    /// Puts the stimulus at `demand_d` dioptres; `what` names the request in errors.
    pub fn set_stimulus_d(&mut self, what: &str, demand_d: f64) -> Result<LensSetting, RigError> {
        let tunable_power_d = self.chain.tunable_power_for(what, demand_d)?;
        let (reading, temperature_c) = self.drive_tunable(tunable_power_d)?;
        Ok(LensSetting {
            demand_d,
            tunable_power_d,
            reading,
            temperature_c,
            magnification: self.chain.magnification(tunable_power_d),
        })
    }

    fn drive_tunable(&mut self, power_d: f64) -> Result<(DriveReading, Option<f64>), RigError> {
        match &self.drive {
            LensDrive::FocalPower => {
                Ok((self.driver.borrow_mut().set_focal_power_d(power_d)?, None))
            }
            LensDrive::CurrentCurve(curve) => {
                let driver = self.driver.borrow_mut();
                let temperature_c = driver.lens_temperature_c()?;
                let at_c = temperature_c.unwrap_or(curve.reference_c);
                let current_ma = curve.current_ma(power_d, at_c)?;
                let mut reading = driver.set_current_ma(current_ma)?;
                reading.power_d = Some(curve.power_d(reading.current_ma, at_c));
                Ok((reading, temperature_c))
            }
        }
    }
}

impl<D: BorrowMut<Optotune>> FocusLens for CalibratedLens<D> {
    fn set_power_d(&mut self, power_d: f64) -> Result<f64, DeviceError> {
        match self.drive_tunable(power_d) {
            Ok((reading, _)) => Ok(reading.power_d.unwrap_or(power_d)),
            Err(RigError::Device(e)) => Err(e),
            Err(other) => {
                // The range that refused it: the measured curve's at this temperature, else
                // the chain's.
                let (min, max) = match &other {
                    RigError::OffCurve { min_d, max_d, .. } => (*min_d, *max_d),
                    _ => self.chain.tunable_range_d,
                };
                Err(DeviceError::OutOfRange {
                    device: "tunable lens".into(),
                    attempted: other.to_string(),
                    value: power_d,
                    min,
                    max,
                    unit: "D",
                })
            }
        }
    }

    fn temperature_c(&mut self) -> Result<Option<f64>, DeviceError> {
        self.driver().lens_temperature_c()
    }

    fn go_safe(&mut self) -> Result<(), DeviceError> {
        self.driver().go_to_safe_state()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn current_curve_interpolates_and_inverts_with_temperature() {
        let curve =
            CurrentCurve::new(vec![(0.0, 0.0), (100.0, 5.0), (200.0, 9.0)], 30.0, 0.04).unwrap();
        assert!((curve.power_d(50.0, 30.0) - 2.5).abs() < 1e-12);
        assert!((curve.power_d(150.0, 40.0) - 7.4).abs() < 1e-12);
        let i = curve.current_ma(7.4, 40.0).unwrap();
        assert!((i - 150.0).abs() < 1e-9);
        assert!(matches!(
            curve.current_ma(12.0, 30.0),
            Err(RigError::OffCurve { .. })
        ));
        assert!(CurrentCurve::new(vec![(0.0, 0.0), (10.0, 1.0), (20.0, 0.5)], 30.0, 0.0).is_err());
        assert!(CurrentCurve::new(vec![(0.0, 0.0)], 30.0, 0.0).is_err());
        assert!(CurrentCurve::new(vec![(0.0, 0.0), (0.0, 1.0)], 30.0, 0.0).is_err());
    }
}
