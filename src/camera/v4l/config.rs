//! How to open a V4L2 camera, and the `v4l:` camera spec that says so.

use std::path::PathBuf;
use std::time::Duration;

use super::controls::ManualRequest;
use crate::camera::convert::PixelFormat;
use crate::camera::spec;
use crate::{Error, Result};

/// How to open a camera.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct V4lConfig {
    /// Formats to negotiate, best first.
    pub formats: Vec<PixelFormat>,
    /// Frame size; `None` takes the largest the chosen format offers.
    pub size: Option<(u32, u32)>,
    /// Frame rate to ask for; `None` keeps the driver's.
    pub fps: Option<u32>,
    /// mmap buffers to stream into. Fewer buffers mean fewer stale frames to drain
    /// after a light change; too few and the driver drops frames.
    pub buffers: u32,
    /// Manual values to fix when opening.
    pub manual: ManualRequest,
    /// Longest a grab may take before it fails with a time-out.
    pub grab_timeout: Duration,
    /// Stream restarts a single grab may make after dequeue failures.
    pub stream_restarts: u32,
}

impl Default for V4lConfig {
    fn default() -> Self {
        Self {
            formats: PixelFormat::DEFAULT_PREFERENCE.to_vec(),
            size: None,
            fps: None,
            buffers: 4,
            manual: ManualRequest::default(),
            grab_timeout: Duration::from_secs(5),
            stream_restarts: 2,
        }
    }
}

/// Parse the part of a camera spec after `v4l:`: a device path, optionally followed
/// by `?key=value&key=value`. Keys: `format` (comma-separated preference, e.g.
/// `YUYV,MJPG`), `size` (`1280x720`), `fps`, `buffers`, `exposure_us`, `gain`,
/// `wb_k` (white balance in kelvin), `focus`, `timeout_ms`.
///
/// ```
/// # #[cfg(all(target_os = "linux", feature = "v4l"))] {
/// let (path, config) = rgbn::camera::v4l::parse_spec("/dev/video2?format=Y16,GREY&size=752x480&exposure_us=8000").unwrap();
/// assert_eq!(path, std::path::Path::new("/dev/video2"));
/// assert_eq!(config.size, Some((752, 480)));
/// assert_eq!(config.manual.exposure_us, Some(8000));
/// # }
/// ```
pub fn parse_spec(spec: &str) -> Result<(PathBuf, V4lConfig)> {
    let (path, options) = spec::split(spec)?;
    if path.is_empty() {
        return Err(Error::Invalid(format!(
            "camera spec {spec:?} names no device (e.g. v4l:/dev/video0)"
        )));
    }
    let mut config = V4lConfig::default();
    for o in options {
        match o.key {
            "format" => config.formats = o.formats()?,
            "size" => config.size = Some(o.size()?),
            "fps" => config.fps = Some(o.u32("frames per second")?),
            "buffers" => config.buffers = o.u32("a buffer count")?.clamp(2, 32),
            "exposure_us" => config.manual.exposure_us = Some(o.u32("microseconds")?),
            "gain" => config.manual.gain = Some(o.i64("an integer")?),
            "wb_k" => config.manual.white_balance_k = Some(o.i64("kelvin")?),
            "focus" => config.manual.focus = Some(o.i64("an integer")?),
            "timeout_ms" => config.grab_timeout = Duration::from_millis(u64::from(o.u32("milliseconds")?)),
            _ => return Err(o.unknown("format, size, fps, buffers, exposure_us, gain, wb_k, focus or timeout_ms")),
        }
    }
    Ok((PathBuf::from(path), config))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bare_path_gets_the_defaults() {
        let (path, config) = parse_spec("/dev/video0").unwrap();
        assert_eq!(path, PathBuf::from("/dev/video0"));
        assert_eq!(config, V4lConfig::default());
    }

    #[test]
    fn every_option_is_parsed() {
        let (_, c) = parse_spec(
            "/dev/video4?format=mjpg,yuyv&size=1920x1080&fps=15&buffers=3&exposure_us=12000&gain=-2&wb_k=5600&focus=30&timeout_ms=800",
        )
        .unwrap();
        assert_eq!(c.formats, vec![PixelFormat::Mjpg, PixelFormat::Yuyv]);
        assert_eq!(c.size, Some((1920, 1080)));
        assert_eq!(c.fps, Some(15));
        assert_eq!(c.buffers, 3);
        assert_eq!(
            c.manual,
            ManualRequest {
                exposure_us: Some(12_000),
                gain: Some(-2),
                white_balance_k: Some(5600),
                focus: Some(30),
            }
        );
        assert_eq!(c.grab_timeout, Duration::from_millis(800));
    }

    #[test]
    fn bad_options_are_named() {
        for (spec, needle) in [
            ("", "names no device"),
            ("?size=1x1", "names no device"),
            ("/dev/video0?size=big", "WIDTHxHEIGHT"),
            ("/dev/video0?format=H264", "H264"),
            ("/dev/video0?iso=100", "unknown camera option \"iso\""),
            ("/dev/video0?fps", "not key=value"),
            ("/dev/video0?exposure_us=-5", "microseconds"),
        ] {
            let err = parse_spec(spec).unwrap_err().to_string();
            assert!(err.contains(needle), "{spec}: {err}");
        }
    }
}
