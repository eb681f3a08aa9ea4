//! How to open a nokhwa camera, the `nokhwa:` camera spec that says so, and the pixel
//! formats nokhwa and the station share.

use std::time::Duration;

use ::nokhwa::utils::FrameFormat;

use crate::camera::convert::PixelFormat;
use crate::camera::spec;
use crate::{Error, Result};

/// How to open a nokhwa camera.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NokhwaConfig {
    /// Formats the camera may deliver (nokhwa picks among them by resolution).
    pub formats: Vec<PixelFormat>,
    pub size: Option<(u32, u32)>,
    pub fps: Option<u32>,
    pub exposure_us: Option<u32>,
    /// Accept a camera whose exposure, gain, white balance or focus stays automatic.
    pub allow_auto: bool,
    pub grab_timeout: Duration,
}

impl Default for NokhwaConfig {
    fn default() -> Self {
        Self {
            formats: vec![
                PixelFormat::Yuyv,
                PixelFormat::Grey,
                PixelFormat::Rgb3,
                PixelFormat::Mjpg,
            ],
            size: None,
            fps: None,
            exposure_us: None,
            allow_auto: false,
            grab_timeout: Duration::from_secs(5),
        }
    }
}

/// Parse the part of a camera spec after `nokhwa:`: a camera index, optionally
/// followed by `?format=YUYV,MJPG&size=1280x720&fps=30&exposure_us=10000&allow_auto=1&timeout_ms=3000`.
pub fn parse_spec(spec: &str) -> Result<(u32, NokhwaConfig)> {
    let (index, options) = spec::split(spec)?;
    let index = index
        .parse()
        .map_err(|_| Error::Invalid(format!("camera spec nokhwa:{spec} needs a camera index, e.g. nokhwa:0")))?;
    let mut config = NokhwaConfig::default();
    for o in options {
        match o.key {
            "format" => {
                config.formats = o.formats()?;
                if let Some(f) = config.formats.iter().find(|f| frame_format(**f).is_none()) {
                    return Err(Error::Invalid(format!("nokhwa cannot deliver {f}")));
                }
            }
            "size" => config.size = Some(o.size()?),
            "fps" => config.fps = Some(o.u32("frames per second")?),
            "exposure_us" => config.exposure_us = Some(o.u32("microseconds")?),
            "allow_auto" => config.allow_auto = o.flag(),
            "timeout_ms" => config.grab_timeout = Duration::from_millis(u64::from(o.u32("milliseconds")?)),
            _ => return Err(o.unknown("format, size, fps, exposure_us, allow_auto or timeout_ms")),
        }
    }
    Ok((index, config))
}

/// nokhwa's name for a pixel format the station decodes.
pub fn frame_format(format: PixelFormat) -> Option<FrameFormat> {
    match format {
        PixelFormat::Yuyv => Some(FrameFormat::YUYV),
        PixelFormat::Mjpg => Some(FrameFormat::MJPEG),
        PixelFormat::Grey => Some(FrameFormat::GRAY),
        PixelFormat::Rgb3 => Some(FrameFormat::RAWRGB),
        PixelFormat::Y16 => None,
    }
}

/// The pixel format of a nokhwa frame format, if the station decodes it.
pub fn pixel_format(format: FrameFormat) -> Option<PixelFormat> {
    match format {
        FrameFormat::YUYV => Some(PixelFormat::Yuyv),
        FrameFormat::MJPEG => Some(PixelFormat::Mjpg),
        FrameFormat::GRAY => Some(PixelFormat::Grey),
        FrameFormat::RAWRGB => Some(PixelFormat::Rgb3),
        FrameFormat::NV12 | FrameFormat::RAWBGR => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_reject_what_nokhwa_cannot_do() {
        let (i, c) = parse_spec("2?format=mjpg&size=640x480&fps=15&exposure_us=5000&allow_auto=1").unwrap();
        assert_eq!(i, 2);
        assert_eq!(c.formats, vec![PixelFormat::Mjpg]);
        assert_eq!(
            (c.size, c.fps, c.exposure_us, c.allow_auto),
            (Some((640, 480)), Some(15), Some(5000), true)
        );
        assert_eq!(parse_spec("0").unwrap().1, NokhwaConfig::default());
        assert!(parse_spec("x").unwrap_err().to_string().contains("index"));
        assert!(parse_spec("0?format=Y16")
            .unwrap_err()
            .to_string()
            .contains("cannot deliver Y16"));
        assert!(parse_spec("0?gain=3")
            .unwrap_err()
            .to_string()
            .contains("unknown camera option"));
    }

    #[test]
    fn formats_map_both_ways() {
        for f in [
            PixelFormat::Yuyv,
            PixelFormat::Mjpg,
            PixelFormat::Grey,
            PixelFormat::Rgb3,
        ] {
            assert_eq!(pixel_format(frame_format(f).unwrap()), Some(f));
        }
        assert_eq!(frame_format(PixelFormat::Y16), None);
        assert_eq!(pixel_format(FrameFormat::NV12), None);
    }
}
