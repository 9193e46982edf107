//! A real rig's camera in a session: which camera the rig names, opening it, and the
//! capture loop ([`LiveCapture`], in `hardware::camera::capture`) as the runner's
//! [`Capture`].

use std::path::PathBuf;

use super::error::SessionError;
use super::runner::Capture;
use crate::hardware::DeviceError;
use crate::hardware::camera::capture::{FrameDrop, LiveCapture};
use crate::hardware::camera::live::{CaptureRequest, ClipGrabber, Grabber};
use crate::hardware::clock::host_monotonic_ns;
use crate::hardware::rig::CameraSource;
use crate::hardware::sim::autorefractor::Instrument;

impl Capture for LiveCapture {
    fn captured(&self) -> u64 {
        LiveCapture::captured(self)
    }

    fn advance_to(&mut self, _t_ns: u64) -> Result<Vec<FrameDrop>, DeviceError> {
        // The camera runs on its own clock; the runner's sleep is the waiting.
        self.take_drops()
    }

    fn sync(&mut self) -> Result<u64, DeviceError> {
        LiveCapture::sync(self)
    }

    fn finish(&mut self) -> Result<u64, DeviceError> {
        LiveCapture::finish(self)
    }
}

/// What a live camera said about itself when opened, for the journal.
type CameraFacts = Vec<(&'static str, serde_json::Value)>;

/// A camera captured live (not the simulated autorefractor).
#[derive(Debug, Clone, PartialEq)]
pub enum LiveCamera {
    /// A V4L2 capture device.
    Device {
        path: PathBuf,
        request: CaptureRequest,
    },
    /// Recorded frames played at the camera's rate.
    Clip { dir: PathBuf },
}

/// A rig's camera: live, or the simulated autorefractor.
pub enum CameraPlan<'a> {
    Live(LiveCamera),
    Simulated {
        instrument: &'a Instrument,
        appearance_seed: u64,
    },
}

impl<'a> CameraPlan<'a> {
    pub fn of(source: &'a CameraSource) -> Self {
        match source {
            CameraSource::Device { path, request } => CameraPlan::Live(LiveCamera::Device {
                path: path.clone(),
                request: request.clone(),
            }),
            CameraSource::Clip { dir } => CameraPlan::Live(LiveCamera::Clip { dir: dir.clone() }),
            CameraSource::Simulated {
                instrument,
                appearance_seed,
            } => CameraPlan::Simulated {
                instrument,
                appearance_seed: *appearance_seed,
            },
        }
    }
}

impl LiveCamera {
    /// A V4L2 camera needs the `v4l2` feature.
    pub fn check_built_in(&self) -> Result<(), SessionError> {
        if let LiveCamera::Device { .. } = self
            && !cfg!(feature = "v4l2")
        {
            return Err(v4l2_not_built_in());
        }
        Ok(())
    }
}

/// Why this build cannot capture from a V4L2 device, and what to do.
fn v4l2_not_built_in() -> SessionError {
    SessionError::Unsupported(
        "this accom was built without the `v4l2` feature; rebuild with \
         `cargo build --release --features v4l2` (needs apt package libclang1-14) \
         to capture from a camera"
            .into(),
    )
}

/// Opens the rig's live camera: a V4L2 device, or a clip played as one.
pub fn open_grabber(
    camera: &LiveCamera,
    fps: f64,
) -> Result<(Box<dyn Grabber>, String, CameraFacts), SessionError> {
    match camera {
        LiveCamera::Clip { dir } => {
            let grabber = ClipGrabber::open(dir, fps, host_monotonic_ns)?;
            Ok((
                Box::new(grabber),
                format!("clip {}", dir.display()),
                vec![("fps", fps.into())],
            ))
        }
        #[cfg(feature = "v4l2")]
        LiveCamera::Device { path, request } => {
            let grabber = crate::hardware::camera::v4l2::V4l2Grabber::open(path, request)?;
            let f = grabber.format().clone();
            if f.fps > 0.0 && (f.fps - fps).abs() > 0.01 * fps {
                return Err(SessionError::Unsupported(format!(
                    "{} runs at {:.3} frames/s, the rig says [camera] fps = {fps}; set fps to what the device delivers",
                    path.display(),
                    f.fps
                )));
            }
            let facts = vec![
                ("card", f.card.clone().into()),
                ("driver", f.driver.clone().into()),
                ("width_px", f.width_px.into()),
                ("height_px", f.height_px.into()),
                (
                    "pixel_format",
                    String::from_utf8_lossy(&f.layout.fourcc()).trim().into(),
                ),
                ("field_order", f.field_order.clone().into()),
                ("fps", f.fps.into()),
            ];
            Ok((Box::new(grabber), path.display().to_string(), facts))
        }
        #[cfg(not(feature = "v4l2"))]
        LiveCamera::Device { .. } => Err(v4l2_not_built_in()),
    }
}
