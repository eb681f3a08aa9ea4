//! The camera seam. Backends: `v4l` (V4L2), `nokhwa` and `replay` (a recorded session);
//! the simulated camera (`sim::camera`) implements the same trait, so the capture runner
//! never knows which it drives.

pub mod convert;
pub mod list;
#[cfg(feature = "nokhwa")]
pub mod nokhwa;
pub mod replay;
pub mod spec;
#[cfg(all(target_os = "linux", feature = "v4l"))]
pub mod v4l;

pub use crate::stack::devices::CameraInfo;
use crate::stack::Image16;
use crate::Result;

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
