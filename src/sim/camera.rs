//! The simulated camera: renders what the sim dome's current light shows.

use std::sync::Arc;

use super::{Projection, SimWorld};
use crate::camera::{Camera, CameraInfo, Grab};
use crate::clock;
use crate::error::DeviceErrorKind;
use crate::{Error, Result};

/// Exposure at which the simulated sensor reaches its nominal scale.
pub const BASE_EXPOSURE_US: u32 = 10_000;
/// The simulated driver clamps exposures to this range, like real ones do.
pub const EXPOSURE_RANGE_US: (u32, u32) = (100, 1_000_000);

#[derive(Debug)]
pub struct SimCamera {
    world: Arc<SimWorld>,
    exposure_us: u32,
    sequence: u64,
    /// Fail every n-th grab with a timeout, to exercise retries (0 = never).
    pub fail_every: u64,
}

impl SimCamera {
    pub fn new(world: Arc<SimWorld>) -> Self {
        Self {
            world,
            exposure_us: BASE_EXPOSURE_US,
            sequence: 0,
            fail_every: 0,
        }
    }
}

impl Camera for SimCamera {
    fn info(&self) -> CameraInfo {
        let c = &self.world.config;
        CameraInfo {
            backend: "sim".into(),
            name: format!("simulated {}-bit sensor", c.bits),
            width: c.width,
            height: c.height,
            channels: 3,
            white_level: self.world.sensor.white_level(),
            focal_px: match c.projection {
                Projection::Orthographic => None,
                Projection::Perspective { focal_px } => Some(focal_px),
            },
        }
    }

    fn set_exposure_us(&mut self, exposure_us: u32) -> Result<u32> {
        self.exposure_us = exposure_us.clamp(EXPOSURE_RANGE_US.0, EXPOSURE_RANGE_US.1);
        Ok(self.exposure_us)
    }

    fn grab(&mut self, not_before_us: u64) -> Result<Grab> {
        self.sequence += 1;
        if self.fail_every > 0 && self.sequence.is_multiple_of(self.fail_every) {
            return Err(Error::device(
                DeviceErrorKind::Timeout,
                format!("simulated timeout on frame {}", self.sequence),
            ));
        }
        let timestamp_us = clock::now_us().max(not_before_us);
        let light = self.world.active_light();
        let exposure = f64::from(self.exposure_us) / f64::from(BASE_EXPOSURE_US);
        let image = self.world.render(light, exposure);
        Ok(Grab {
            image,
            sequence: self.sequence,
            timestamp_us,
            exposure_us: self.exposure_us,
        })
    }
}
