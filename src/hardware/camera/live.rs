//! Live cameras: a [`Grabber`] waits for the device's next frame and says when the device
//! took it and where it is in the device's count. The capture thread
//! ([`capture`](super::capture)) puts each frame on the session clock, records it and
//! collects the gaps.
//!
//! Implementations: [`V4l2Grabber`](super::v4l2::V4l2Grabber) (feature `v4l2`), and
//! [`ClipGrabber`], which plays a directory of recorded frames at the camera's rate — a
//! rehearsal of the real rig without the autorefractor, and what the tests drive.

use std::path::{Path, PathBuf};
use std::time::Duration;

use super::image_dir::ImageDir;
use super::{GrayFrame, Pixels};
use crate::hardware::DeviceError;

/// One frame as the device delivered it.
#[derive(Debug, Clone, PartialEq)]
pub struct Grabbed {
    /// The device's frame count (extended past the driver's 32-bit wrap); a gap means
    /// the device or driver lost frames.
    pub sequence: u64,
    /// When the device took the frame on the machine's `CLOCK_MONOTONIC`, in ns; `None`
    /// when the driver's timestamps are on another clock (then the frame is stamped when
    /// it was dequeued).
    pub host_t_ns: Option<u64>,
    pub image: GrayFrame,
}

/// A live camera: blocks until the next frame (or a timeout, reported as
/// [`DeviceError::Timeout`]).
pub trait Grabber: Send {
    fn grab(&mut self) -> Result<Grabbed, DeviceError>;
}

/// What to ask a capture device for; `None` keeps the driver's current setting.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CaptureRequest {
    pub width_px: Option<usize>,
    pub height_px: Option<usize>,
    pub layout: Option<PixelLayout>,
    pub fps: Option<f64>,
}

/// Pixel layouts capture cards deliver that carry a grey image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelLayout {
    /// `GREY`: 8-bit luma.
    Grey,
    /// `Y16 `: 16-bit little-endian luma.
    Y16,
    /// `YUYV` (YUY2): luma in even bytes.
    Yuyv,
    /// `UYVY`: luma in odd bytes.
    Uyvy,
}

/// How a buffer holds the two fields of an interlaced frame (V4L2's `field`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FieldStorage {
    /// Rows in picture order: progressive, or both fields woven into one frame.
    #[default]
    Woven,
    /// The top field's rows (picture rows 0, 2, 4, …), then the bottom field's.
    TopThenBottom,
    /// The bottom field's rows (picture rows 1, 3, 5, …), then the top field's.
    BottomThenTop,
}

impl FieldStorage {
    /// The buffer row that holds picture row `y` of a frame `height` rows high.
    fn buffer_row(self, y: usize, height: usize) -> usize {
        let (top_rows, bottom_rows) = (height.div_ceil(2), height / 2);
        match (self, y % 2) {
            (FieldStorage::Woven, _) => y,
            (FieldStorage::TopThenBottom, 0) | (FieldStorage::BottomThenTop, 1) => y / 2,
            (FieldStorage::TopThenBottom, _) => top_rows + y / 2,
            (FieldStorage::BottomThenTop, _) => bottom_rows + y / 2,
        }
    }
}

impl PixelLayout {
    /// The layout of a V4L2 four-character code, if accom can take grey from it.
    pub fn from_fourcc(code: &[u8; 4]) -> Option<Self> {
        match code {
            b"GREY" => Some(PixelLayout::Grey),
            b"Y16 " => Some(PixelLayout::Y16),
            b"YUYV" | b"YUY2" => Some(PixelLayout::Yuyv),
            b"UYVY" => Some(PixelLayout::Uyvy),
            _ => None,
        }
    }

    pub fn fourcc(self) -> [u8; 4] {
        match self {
            PixelLayout::Grey => *b"GREY",
            PixelLayout::Y16 => *b"Y16 ",
            PixelLayout::Yuyv => *b"YUYV",
            PixelLayout::Uyvy => *b"UYVY",
        }
    }

    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelLayout::Grey => 1,
            PixelLayout::Y16 | PixelLayout::Yuyv | PixelLayout::Uyvy => 2,
        }
    }

    /// The grey image in a captured buffer of `stride` bytes per row (`stride` 0: rows
    /// packed), its rows put in picture order from the way `fields` are stored. The
    /// autorefractor's video is monochrome, so luma is the image.
    pub fn to_gray(
        self,
        width: usize,
        height: usize,
        stride: usize,
        fields: FieldStorage,
        data: &[u8],
    ) -> Result<GrayFrame, String> {
        let row_bytes = width * self.bytes_per_pixel();
        let stride = if stride == 0 { row_bytes } else { stride };
        if stride < row_bytes {
            return Err(format!(
                "{stride} bytes per row is less than {width} pixels need ({row_bytes})"
            ));
        }
        let needed = stride * height.saturating_sub(1) + row_bytes;
        if height == 0 || width == 0 || data.len() < needed {
            return Err(format!(
                "a {width}×{height} frame needs {needed} bytes, the buffer holds {}",
                data.len()
            ));
        }
        let rows = (0..height).map(|y| {
            let start = fields.buffer_row(y, height) * stride;
            &data[start..start + row_bytes]
        });
        let pixels = match self {
            PixelLayout::Grey => Pixels::U8(rows.flatten().copied().collect()),
            PixelLayout::Y16 => Pixels::U16(
                rows.flat_map(|r| r.chunks_exact(2))
                    .map(|p| u16::from_le_bytes([p[0], p[1]]))
                    .collect(),
            ),
            PixelLayout::Yuyv => {
                Pixels::U8(rows.flat_map(|r| r.iter().step_by(2)).copied().collect())
            }
            PixelLayout::Uyvy => Pixels::U8(
                rows.flat_map(|r| r.iter().skip(1).step_by(2))
                    .copied()
                    .collect(),
            ),
        };
        Ok(GrayFrame {
            width,
            height,
            pixels,
        })
    }
}

/// Extends a driver's 32-bit frame count to 64 bits across wraps.
#[derive(Debug, Clone, Default)]
pub struct SequenceExtender {
    last: Option<u64>,
}

impl SequenceExtender {
    pub fn extend(&mut self, raw: u32) -> u64 {
        let extended = match self.last {
            None => u64::from(raw),
            Some(last) => {
                let epoch = last & !0xffff_ffff;
                let candidate = epoch | u64::from(raw);
                // A count far below the last one has wrapped (not a restart: a driver that
                // restarts its count is seen as a gap of about 2³² frames, which no
                // session reaches at 30 Hz).
                if candidate + (1 << 31) < last {
                    candidate + (1 << 32)
                } else {
                    candidate
                }
            }
        };
        self.last = Some(extended);
        extended
    }
}

/// Plays recorded frames (a directory docs/design.md §6 describes, e.g. a session's `frames/`)
/// as a live camera at `fps`, looping at the end. Frame numbers continue over loops, and
/// a gap in the recording's own sequence shows as a gap here.
pub struct ClipGrabber {
    dir: ImageDir,
    path: PathBuf,
    period: Duration,
    next_index: usize,
    loops: u64,
    /// The clip's sequence span (last − first + 1), added per loop.
    span: u64,
    first_sequence: u64,
    due_ns: Option<u64>,
    now_ns: fn() -> u64,
}

impl ClipGrabber {
    /// Opens `dir`; frames are delivered on `now_ns` (the machine's monotonic clock).
    pub fn open(dir: &Path, fps: f64, now_ns: fn() -> u64) -> Result<Self, DeviceError> {
        let failed = |reason: String| DeviceError::File {
            device: "clip camera".into(),
            attempted: "opening the clip".into(),
            path: dir.to_path_buf(),
            reason,
        };
        let images = ImageDir::open(dir, Some(fps)).map_err(|e| failed(e.to_string()))?;
        let (first, last) = match (images.entries().first(), images.entries().last()) {
            (Some(f), Some(l)) => (f.sequence, l.sequence),
            _ => return Err(failed("no frames".into())),
        };
        if !(fps.is_finite() && fps > 0.0) {
            return Err(failed(format!("{fps} frames/s is not a frame rate")));
        }
        Ok(ClipGrabber {
            dir: images,
            path: dir.to_path_buf(),
            period: Duration::from_secs_f64(1.0 / fps),
            next_index: 0,
            loops: 0,
            span: last.saturating_sub(first) + 1,
            first_sequence: first,
            due_ns: None,
            now_ns,
        })
    }
}

impl Grabber for ClipGrabber {
    fn grab(&mut self) -> Result<Grabbed, DeviceError> {
        let now = (self.now_ns)();
        let due = *self.due_ns.get_or_insert(now);
        if due > now {
            std::thread::sleep(Duration::from_nanos(due - now));
        }
        self.due_ns = Some(due + self.period.as_nanos() as u64);
        let entry = &self.dir.entries()[self.next_index];
        let image = self
            .dir
            .load(self.next_index)
            .map_err(|e| DeviceError::Protocol {
                device: format!("clip camera {}", self.path.display()),
                attempted: format!("reading {}", entry.path.display()),
                problem: e.to_string(),
            })?;
        let sequence = self.loops * self.span + entry.sequence - self.first_sequence;
        self.next_index += 1;
        if self.next_index == self.dir.len() {
            self.next_index = 0;
            self.loops += 1;
        }
        Ok(Grabbed {
            sequence,
            host_t_ns: Some(due),
            image,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn luma_from_every_layout_with_padded_rows() {
        // 3×2 (odd width), rows padded to a stride beyond the pixels.
        let grey = [1u8, 2, 3, 0, 0, 4, 5, 6, 0, 0];
        let f = PixelLayout::Grey
            .to_gray(3, 2, 5, FieldStorage::Woven, &grey)
            .unwrap();
        assert_eq!(f.pixels, Pixels::U8(vec![1, 2, 3, 4, 5, 6]));
        let yuyv = [1u8, 9, 2, 8, 3, 9, 0, 0, 4, 9, 5, 8, 6, 9, 0, 0];
        let f = PixelLayout::Yuyv
            .to_gray(3, 2, 8, FieldStorage::Woven, &yuyv)
            .unwrap();
        assert_eq!(f.pixels, Pixels::U8(vec![1, 2, 3, 4, 5, 6]));
        let uyvy = [9u8, 1, 8, 2, 9, 3, 9, 4, 8, 5, 9, 6];
        let f = PixelLayout::Uyvy
            .to_gray(3, 2, 0, FieldStorage::Woven, &uyvy)
            .unwrap();
        assert_eq!(f.pixels, Pixels::U8(vec![1, 2, 3, 4, 5, 6]));
        let y16 = [0x01u8, 0x02, 0xff, 0xff, 0x00, 0x80, 0x34, 0x12];
        let f = PixelLayout::Y16
            .to_gray(2, 2, 4, FieldStorage::Woven, &y16)
            .unwrap();
        assert_eq!(f.pixels, Pixels::U16(vec![0x0201, 0xffff, 0x8000, 0x1234]));
    }

    #[test]
    fn fields_stored_one_after_the_other_are_woven_into_picture_order() {
        // Picture rows r0..r4 (odd height: the top field has one row more).
        let picture: Vec<u8> = (0..5).collect();
        let top_then_bottom = [0u8, 2, 4, 1, 3];
        let bottom_then_top = [1u8, 3, 0, 2, 4];
        for (fields, buffer) in [
            (FieldStorage::Woven, &picture[..]),
            (FieldStorage::TopThenBottom, &top_then_bottom[..]),
            (FieldStorage::BottomThenTop, &bottom_then_top[..]),
        ] {
            let f = PixelLayout::Grey.to_gray(1, 5, 1, fields, buffer).unwrap();
            assert_eq!(f.pixels, Pixels::U8(picture.clone()), "{fields:?}");
        }
        // 720×480 YUYV with padded rows: every buffer row lands once.
        let (w, h, stride) = (720, 480, 1536);
        let mut buffer = vec![0u8; stride * h];
        for row in 0..h {
            buffer[row * stride] = (row % 251) as u8;
        }
        let f = PixelLayout::Yuyv
            .to_gray(w, h, stride, FieldStorage::TopThenBottom, &buffer)
            .unwrap();
        let Pixels::U8(px) = f.pixels else { panic!() };
        for y in 0..h {
            let row = if y % 2 == 0 { y / 2 } else { h / 2 + y / 2 };
            assert_eq!(px[y * w], (row % 251) as u8, "picture row {y}");
        }
    }

    #[test]
    fn short_buffers_and_narrow_strides_are_refused() {
        let e = PixelLayout::Yuyv
            .to_gray(720, 480, 1440, FieldStorage::Woven, &[0; 1000])
            .unwrap_err();
        assert!(e.contains("691200 bytes"), "{e}");
        let e = PixelLayout::Grey
            .to_gray(4, 2, 3, FieldStorage::Woven, &[0; 8])
            .unwrap_err();
        assert!(e.contains("less than 4 pixels"), "{e}");
        assert!(
            PixelLayout::Grey
                .to_gray(0, 2, 0, FieldStorage::Woven, &[])
                .is_err()
        );
        // The last row needs only its pixels, not a full stride.
        assert!(
            PixelLayout::Grey
                .to_gray(2, 2, 4, FieldStorage::Woven, &[0; 6])
                .is_ok()
        );
    }

    #[test]
    fn fourcc_round_trip_and_unknown_codes() {
        for layout in [
            PixelLayout::Grey,
            PixelLayout::Y16,
            PixelLayout::Yuyv,
            PixelLayout::Uyvy,
        ] {
            assert_eq!(PixelLayout::from_fourcc(&layout.fourcc()), Some(layout));
        }
        assert_eq!(PixelLayout::from_fourcc(b"MJPG"), None);
    }

    #[test]
    fn sequence_extends_across_the_32_bit_wrap() {
        let mut s = SequenceExtender::default();
        assert_eq!(s.extend(u32::MAX - 1), u64::from(u32::MAX) - 1);
        assert_eq!(s.extend(u32::MAX), u64::from(u32::MAX));
        assert_eq!(s.extend(0), 1 << 32);
        // A gap over the wrap stays a gap.
        assert_eq!(s.extend(3), (1 << 32) + 3);
        // Small steps backwards (a reordered buffer) are not taken for a wrap.
        assert_eq!(s.extend(2), (1 << 32) + 2);
    }
}
