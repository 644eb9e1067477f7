//! Camera frames as the gateway carries them: one JPEG with its capture
//! time, checked before anything else sees it.
//!
//! Frames come from the car (ROS 2 `sensor_msgs/CompressedImage`,
//! `ros2::camera`) or from the simulator's camera. Whatever the source, a
//! frame reaches the dashboard and the recorder only as a [`VideoFrame`]
//! made by [`VideoFrame::checked`]: a JPEG (SOI first, EOI last, a
//! baseline or progressive SOF naming its size) of at most the configured
//! size. Everything else is refused with a [`VideoError`] and counted.

use std::sync::Arc;
use thiserror::Error;

/// The wall clock now, ns since the Unix epoch (0 before it): the clock a
/// frame's capture, arrival and send times are all read from.
pub fn unix_ns_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Largest frame accepted by default, bytes (a 1280×960 JPEG at high quality fits).
pub const DEFAULT_MAX_FRAME_BYTES: usize = 2 * 1024 * 1024;

/// Characters of a refused frame's `format` field quoted in the refusal.
const FORMAT_SHOWN: usize = 32;

/// One camera frame.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VideoFrame {
    /// The source's number for it: the simulator's drawn counter, else a count of frames received.
    pub id: u64,
    /// When the camera took it, ns since the Unix epoch (the source's clock).
    pub capture_unix_ns: u64,
    /// When the gateway got it, ns since the Unix epoch.
    pub received_unix_ns: u64,
    /// Width, px (from the JPEG itself).
    pub width: u16,
    /// Height, px.
    pub height: u16,
    /// The JPEG bytes, shared by every viewer and the recorder.
    pub jpeg: Arc<[u8]>,
}

/// Why a frame was refused.
#[derive(Clone, Debug, Error, PartialEq, Eq)]
pub enum VideoError {
    /// Larger than the limit.
    #[error("frame of {size} bytes is over the {limit}-byte limit")]
    TooBig {
        /// Its size.
        size: usize,
        /// The limit.
        limit: usize,
    },
    /// Not a JPEG (format field, or no SOI/EOI markers).
    #[error("not a JPEG: {0}")]
    NotJpeg(String),
    /// A JPEG without a frame header, or with a zero size.
    #[error("JPEG without a usable frame header")]
    NoSize,
    /// The message carrying it did not decode.
    #[error("malformed message: {0}")]
    Malformed(String),
    /// From a publisher other than the camera's.
    #[error("from another publisher than the camera's: {0}")]
    OtherPublisher(String),
}

/// Where a source hands its frames, and its refusals (to be counted).
pub type FrameSink = Box<dyn FnMut(Result<VideoFrame, VideoError>) + Send>;

impl VideoFrame {
    /// A frame from `jpeg` after the checks of the module doc; `format` is
    /// CompressedImage's field (`"jpeg"`, or `"rgb8; jpeg compressed bgr8"` as
    /// image_transport writes it), `None` for a source that only makes JPEGs.
    pub fn checked(
        id: u64,
        capture_unix_ns: u64,
        received_unix_ns: u64,
        format: Option<&str>,
        jpeg: &[u8],
        max_bytes: usize,
    ) -> Result<Self, VideoError> {
        if jpeg.len() > max_bytes {
            return Err(VideoError::TooBig {
                size: jpeg.len(),
                limit: max_bytes,
            });
        }
        if let Some(f) = format {
            let f = f.to_ascii_lowercase();
            if !(f.contains("jpeg") || f.contains("jpg")) {
                // The car's string goes into /api/video and every viewer's status: a bounded piece of it.
                let shown: String = f.chars().take(FORMAT_SHOWN).collect();
                let more = if f.chars().count() > FORMAT_SHOWN {
                    "…"
                } else {
                    ""
                };
                return Err(VideoError::NotJpeg(format!("format {shown:?}{more}")));
            }
        }
        let (width, height) = jpeg_size(jpeg)?;
        Ok(Self {
            id,
            capture_unix_ns,
            received_unix_ns,
            width,
            height,
            jpeg: Arc::from(jpeg),
        })
    }
}

/// Width and height from a JPEG's frame header (SOFn), walking the marker
/// segments from SOI; also checks the EOI at the end.
pub fn jpeg_size(b: &[u8]) -> Result<(u16, u16), VideoError> {
    if b.len() < 4 || b[0] != 0xFF || b[1] != 0xD8 {
        return Err(VideoError::NotJpeg("no start-of-image marker".into()));
    }
    if b[b.len() - 2] != 0xFF || b[b.len() - 1] != 0xD9 {
        return Err(VideoError::NotJpeg("no end-of-image marker".into()));
    }
    let mut i = 2;
    while i + 4 <= b.len() {
        if b[i] != 0xFF {
            return Err(VideoError::NotJpeg(format!("no marker at byte {i}")));
        }
        let marker = b[i + 1];
        // Fill bytes before a marker.
        if marker == 0xFF {
            i += 1;
            continue;
        }
        let len = usize::from(u16::from_be_bytes([b[i + 2], b[i + 3]]));
        if len < 2 {
            return Err(VideoError::NotJpeg(format!("segment length {len}")));
        }
        // SOF0..SOF15 except DHT (C4), JPG (C8) and DAC (CC).
        let sof = (0xC0..=0xCF).contains(&marker) && !matches!(marker, 0xC4 | 0xC8 | 0xCC);
        if sof {
            if i + 9 > b.len() || len < 7 {
                return Err(VideoError::NoSize);
            }
            let h = u16::from_be_bytes([b[i + 5], b[i + 6]]);
            let w = u16::from_be_bytes([b[i + 7], b[i + 8]]);
            return match (w, h) {
                (0, _) | (_, 0) => Err(VideoError::NoSize),
                _ => Ok((w, h)),
            };
        }
        // Start of scan before any frame header: nothing to size it by.
        if marker == 0xDA {
            return Err(VideoError::NoSize);
        }
        i += 2 + len;
    }
    Err(VideoError::NoSize)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The smallest shape of a baseline JPEG: SOI, APP0, SOF0 (w × h), SOS, EOI.
    fn tiny(w: u16, h: u16) -> Vec<u8> {
        let mut v = vec![0xFF, 0xD8];
        v.extend([0xFF, 0xE0, 0x00, 0x04, 0x00, 0x00]);
        v.extend([0xFF, 0xC0, 0x00, 0x0B, 0x08]);
        v.extend(h.to_be_bytes());
        v.extend(w.to_be_bytes());
        v.extend([0x01, 0x01, 0x11, 0x00]);
        v.extend([0xFF, 0xDA, 0x00, 0x02, 0x12, 0x34]);
        v.extend([0xFF, 0xD9]);
        v
    }

    #[test]
    fn the_size_comes_from_the_frame_header() {
        assert_eq!(jpeg_size(&tiny(320, 240)), Ok((320, 240)));
        let f = VideoFrame::checked(7, 1, 2, Some("jpeg"), &tiny(640, 480), 1 << 20);
        let f = f.map(|f| (f.id, f.width, f.height, f.jpeg.len()));
        assert_eq!(f, Ok((7, 640, 480, tiny(640, 480).len())));
    }

    #[test]
    fn anything_else_is_refused_with_a_reason() {
        let ok = tiny(320, 240);
        let big = VideoFrame::checked(0, 0, 0, None, &ok, 10);
        assert!(matches!(big, Err(VideoError::TooBig { limit: 10, .. })));
        let png = VideoFrame::checked(0, 0, 0, Some("png"), &ok, 1 << 20);
        assert!(matches!(png, Err(VideoError::NotJpeg(_))));
        // A huge format string from the car is quoted only in part.
        let long = "x".repeat(100_000);
        let why = VideoFrame::checked(0, 0, 0, Some(&long), &ok, 1 << 20)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(why.len() < 80 && why.ends_with('…'), "{why}");
        assert!(matches!(
            jpeg_size(b"\x89PNG\r\n"),
            Err(VideoError::NotJpeg(_))
        ));
        assert!(matches!(
            jpeg_size(&ok[..ok.len() - 1]),
            Err(VideoError::NotJpeg(_))
        ));
        assert_eq!(jpeg_size(&tiny(0, 240)), Err(VideoError::NoSize));
        assert_eq!(
            jpeg_size(&[0xFF, 0xD8, 0xFF, 0xD9]),
            Err(VideoError::NoSize)
        );
        // A segment length running past the end.
        let mut cut = vec![0xFF, 0xD8, 0xFF, 0xE0, 0xFF, 0xFF];
        cut.extend([0xFF, 0xD9]);
        assert!(jpeg_size(&cut).is_err());
    }

    #[test]
    fn no_byte_string_panics_the_parser() {
        let mut x: u32 = 1;
        for n in 0..2000usize {
            let mut v = vec![0xFF, 0xD8];
            for _ in 0..(n % 40) {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                v.push((x & 0xFF) as u8);
                if x.is_multiple_of(3) {
                    v.push(0xFF);
                }
            }
            v.extend([0xFF, 0xD9]);
            let _ = jpeg_size(&v);
        }
    }
}
