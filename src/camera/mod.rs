//! The camera seam. Backends: `sim` (the simulated station). Real backends (V4L2,
//! replay) implement the same trait, so the capture runner never knows which it drives.

pub mod convert;
pub mod list;
#[cfg(feature = "nokhwa")]
pub mod nokhwa;
pub mod replay;
pub mod sim;
#[cfg(all(target_os = "linux", feature = "v4l"))]
pub mod v4l;

use crate::stack::Image16;
use crate::Result;

/// What a camera is and what it delivers.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CameraInfo {
    pub backend: String,
    pub name: String,
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    /// Full scale of the samples the camera delivers (already linear).
    pub white_level: u16,
    /// Focal length in pixels, when known; `None` means treat as orthographic.
    pub focal_px: Option<f64>,
}

/// One delivered frame.
#[derive(Debug, Clone)]
pub struct Grab {
    pub image: Image16,
    /// The device's frame counter, to detect stale or repeated frames.
    pub sequence: u64,
    /// When the exposure started, in microseconds on the session clock.
    pub timestamp_us: u64,
    /// The exposure the device really used.
    pub exposure_us: u32,
}

/// A camera that delivers linear frames on request.
pub trait Camera: Send {
    fn info(&self) -> CameraInfo;

    /// Ask for an exposure; returns what the device really chose (drivers clamp).
    fn set_exposure_us(&mut self, exposure_us: u32) -> Result<u32>;

    /// A frame whose exposure started at or after `not_before_us` on the session clock.
    /// Backends with queued buffers drop older frames: a frame exposed before the light
    /// settled must never be attributed to that light.
    fn grab(&mut self, not_before_us: u64) -> Result<Grab>;
}
