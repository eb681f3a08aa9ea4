//! The simulated dome: switching a light tells the shared [`SimWorld`] which light the sim
//! camera should render.

use std::sync::Arc;

use super::SimWorld;
use crate::dome::{Dome, DomeInfo};
use crate::error::DeviceErrorKind;
use crate::{Error, Result};

#[derive(Debug)]
pub struct SimDome {
    world: Arc<SimWorld>,
}

impl SimDome {
    pub fn new(world: Arc<SimWorld>) -> Self {
        Self { world }
    }
}

impl Dome for SimDome {
    fn info(&self) -> DomeInfo {
        DomeInfo {
            backend: "sim".into(),
            name: "simulated dome".into(),
            channels: self.world.lights.len(),
            firmware: None,
            protocol_version: None,
        }
    }

    fn light_on(&mut self, channel: usize, _level: u16) -> Result<()> {
        if channel >= self.world.lights.len() {
            return Err(Error::device(
                DeviceErrorKind::Refused,
                format!("no light {channel}: the dome has {}", self.world.lights.len()),
            ));
        }
        self.world.set_active(Some(channel));
        Ok(())
    }

    fn all_off(&mut self) -> Result<()> {
        self.world.set_active(None);
        Ok(())
    }
}
