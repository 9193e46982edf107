//! Live capture from a V4L2 device (feature `v4l2`): a capture card digitising the
//! autorefractor's video, or any grey or YUV camera. Memory-mapped streaming with a few
//! buffers; each frame keeps the driver's sequence number and, when the driver stamps on
//! `CLOCK_MONOTONIC` (all current drivers do), its timestamp.

use std::path::Path;
use std::time::Duration;

use v4l::buffer::{Flags, Type};
use v4l::format::FieldOrder;
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, FourCC};

use super::live::{CaptureRequest, FieldStorage, Grabbed, Grabber, PixelLayout, SequenceExtender};
use crate::hardware::DeviceError;

/// The format the device agreed to.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceFormat {
    pub card: String,
    pub driver: String,
    pub width_px: usize,
    pub height_px: usize,
    pub stride: usize,
    pub layout: PixelLayout,
    /// V4L2's name for the field order, e.g. "interlaced" or "progressive".
    pub field_order: String,
    pub fields: FieldStorage,
    /// The frame interval the driver reports, as frames per second (0 if it reports none).
    pub fps: f64,
}

/// Buffers the driver fills while accom copies one out (4 = 130 ms of slack at 30 Hz).
const BUFFERS: u32 = 4;

/// A V4L2 capture device, streaming.
pub struct V4l2Grabber {
    stream: Stream<'static>,
    // The stream holds the device's handle; the device stays open with it.
    _device: Device,
    format: DeviceFormat,
    sequence: SequenceExtender,
    device_name: String,
}

fn io_error(device: &str, attempted: &str, e: std::io::Error) -> DeviceError {
    if e.kind() == std::io::ErrorKind::TimedOut {
        return DeviceError::Timeout {
            device: device.into(),
            attempted: attempted.into(),
            waited: TIMEOUT,
            received: 0,
        };
    }
    DeviceError::NoDevice {
        device: device.into(),
        attempted: attempted.into(),
        reason: format!(
            "{e}; check that the capture card is plugged in, that this is its /dev/video node \
             (`v4l2-ctl --list-devices`) and that no other program is using it"
        ),
    }
}

/// No frame for this long means the video signal or the card is gone.
const TIMEOUT: Duration = Duration::from_secs(2);

impl V4l2Grabber {
    /// Opens `path`, sets the requested format and rate, and starts streaming.
    pub fn open(path: &Path, request: &CaptureRequest) -> Result<Self, DeviceError> {
        let name = path.display().to_string();
        let device = Device::with_path(path).map_err(|e| io_error(&name, "opening", e))?;
        let caps = device
            .query_caps()
            .map_err(|e| io_error(&name, "querying capabilities", e))?;
        let mut format = device
            .format()
            .map_err(|e| io_error(&name, "reading the capture format", e))?;
        if let Some(w) = request.width_px {
            format.width = w as u32;
        }
        if let Some(h) = request.height_px {
            format.height = h as u32;
        }
        if let Some(layout) = request.layout {
            format.fourcc = FourCC::new(&layout.fourcc());
        }
        // A card set to hand over one field per buffer is asked for whole frames.
        if matches!(
            format.field_order,
            FieldOrder::Alternate | FieldOrder::Top | FieldOrder::Bottom
        ) {
            format.field_order = FieldOrder::Interlaced;
        }
        let agreed = device
            .set_format(&format)
            .map_err(|e| io_error(&name, "setting the capture format", e))?;
        let code = agreed.fourcc.repr;
        let layout = PixelLayout::from_fourcc(&code).ok_or_else(|| DeviceError::Protocol {
            device: name.clone(),
            attempted: "setting the capture format".into(),
            problem: format!(
                "the device delivers {:?}, which accom cannot take grey from; set \
                 [camera] pixel_format to GREY, Y16, YUYV or UYVY",
                String::from_utf8_lossy(&code)
            ),
        })?;
        let fields = match agreed.field_order {
            FieldOrder::SequentialTB => FieldStorage::TopThenBottom,
            FieldOrder::SequentialBT => FieldStorage::BottomThenTop,
            FieldOrder::Alternate | FieldOrder::Top | FieldOrder::Bottom => {
                return Err(DeviceError::Protocol {
                    device: name.clone(),
                    attempted: "setting the capture format".into(),
                    problem: format!(
                        "the device delivers one field per buffer ({}) and refused whole \
                         frames; accom records frames: set the card to interlaced or \
                         progressive frames (`v4l2-ctl -d {name} --set-fmt-video=field=interlaced`)",
                        agreed.field_order
                    ),
                });
            }
            _ => FieldStorage::Woven,
        };
        let mismatch = |what: &str, asked: usize, got: u32| DeviceError::OutOfRange {
            device: name.clone(),
            attempted: format!("setting the capture {what}"),
            value: asked as f64,
            min: f64::from(got),
            max: f64::from(got),
            unit: "px",
        };
        if let Some(w) = request.width_px.filter(|w| *w as u32 != agreed.width) {
            return Err(mismatch("width", w, agreed.width));
        }
        if let Some(h) = request.height_px.filter(|h| *h as u32 != agreed.height) {
            return Err(mismatch("height", h, agreed.height));
        }
        if let Some(fps) = request.fps {
            // Many capture cards fix the rate to the video standard; what they run at is
            // read back below and checked by the caller.
            let _ = device.set_params(&v4l::video::capture::Parameters::new(v4l::Fraction::new(
                1000,
                (fps * 1000.0).round() as u32,
            )));
        }
        let fps = device
            .params()
            .map(|p| {
                if p.interval.numerator == 0 {
                    0.0
                } else {
                    f64::from(p.interval.denominator) / f64::from(p.interval.numerator)
                }
            })
            .unwrap_or(0.0);
        let mut stream = Stream::with_buffers(&device, Type::VideoCapture, BUFFERS)
            .map_err(|e| io_error(&name, "mapping capture buffers", e))?;
        stream.set_timeout(TIMEOUT);
        Ok(V4l2Grabber {
            stream,
            _device: device,
            format: DeviceFormat {
                card: caps.card,
                driver: caps.driver,
                width_px: agreed.width as usize,
                height_px: agreed.height as usize,
                stride: agreed.stride as usize,
                layout,
                field_order: agreed.field_order.to_string(),
                fields,
                fps,
            },
            sequence: SequenceExtender::default(),
            device_name: name,
        })
    }

    pub fn format(&self) -> &DeviceFormat {
        &self.format
    }
}

impl Grabber for V4l2Grabber {
    fn grab(&mut self) -> Result<Grabbed, DeviceError> {
        loop {
            let (data, meta) = self
                .stream
                .next()
                .map_err(|e| io_error(&self.device_name, "capturing a frame", e))?;
            // A buffer the driver marks corrupt is skipped: its number shows as a gap.
            if meta.flags.contains(Flags::ERROR) {
                continue;
            }
            let monotonic =
                (meta.flags & Flags::TIMESTAMP_MASK).bits() == Flags::TIMESTAMP_MONOTONIC.bits();
            let host_t_ns = monotonic.then(|| {
                meta.timestamp.sec as u64 * 1_000_000_000 + meta.timestamp.usec as u64 * 1_000
            });
            let used = (meta.bytesused as usize).min(data.len());
            let f = &self.format;
            let image = f
                .layout
                .to_gray(f.width_px, f.height_px, f.stride, f.fields, &data[..used])
                .map_err(|problem| DeviceError::Protocol {
                    device: self.device_name.clone(),
                    attempted: format!("reading frame {}", meta.sequence),
                    problem,
                })?;
            return Ok(Grabbed {
                sequence: self.sequence.extend(meta.sequence),
                host_t_ns,
                image,
            });
        }
    }
}

/// The V4L2 capture devices on this machine (`/dev/video*` that can capture), with their
/// card names.
pub fn list_devices() -> Vec<(std::path::PathBuf, String)> {
    v4l::context::enum_devices()
        .into_iter()
        .filter_map(|node| {
            let path = node.path().to_path_buf();
            let caps = Device::with_path(&path).ok()?.query_caps().ok()?;
            caps.capabilities
                .contains(v4l::capability::Flags::VIDEO_CAPTURE)
                .then_some((path, caps.card))
        })
        .collect()
}
