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

/// A real dome (serial, or the controller behind a pseudo-terminal) that the simulated
/// camera follows: each switch the dome accepts also tells the [`SimWorld`] which light
/// is on, so the simulated frames show the light the controller lit, and the whole
/// serial path runs from the command line without a camera.
pub struct Followed {
    inner: Box<dyn Dome>,
    world: Arc<SimWorld>,
}

impl Followed {
    pub fn new(inner: Box<dyn Dome>, world: Arc<SimWorld>) -> Self {
        Self { inner, world }
    }
}

impl Dome for Followed {
    fn info(&self) -> DomeInfo {
        self.inner.info()
    }

    fn light_on(&mut self, channel: usize, level: u16) -> Result<()> {
        self.inner.light_on(channel, level)?;
        // A channel the simulated rig has no light for shows as dark.
        self.world
            .set_active((channel < self.world.lights.len()).then_some(channel));
        Ok(())
    }

    fn all_off(&mut self) -> Result<()> {
        self.inner.all_off()?;
        self.world.set_active(None);
        Ok(())
    }

    fn settle_us(&self) -> u32 {
        self.inner.settle_us()
    }

    fn confirm(&mut self) -> Result<bool> {
        self.inner.confirm()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::SimConfig;

    /// A dome with six channels that accepts every switch.
    struct Six;

    impl Dome for Six {
        fn info(&self) -> DomeInfo {
            DomeInfo {
                backend: "test".into(),
                name: "six".into(),
                channels: 6,
                firmware: None,
                protocol_version: None,
            }
        }
        fn light_on(&mut self, _channel: usize, _level: u16) -> Result<()> {
            Ok(())
        }
        fn all_off(&mut self) -> Result<()> {
            Ok(())
        }
    }

    #[test]
    fn the_world_follows_what_the_real_dome_switches() {
        let world = SimWorld::new(SimConfig {
            width: 32,
            height: 24,
            lights: 4,
            ..Default::default()
        });
        let mut dome = Followed::new(Box::new(Six), world.clone());
        dome.light_on(2, 65535).unwrap();
        assert_eq!(world.active_light(), Some(2));
        dome.light_on(5, 65535).unwrap();
        assert_eq!(world.active_light(), None, "a channel the rig has no light for is dark");
        dome.light_on(1, 65535).unwrap();
        dome.all_off().unwrap();
        assert_eq!(world.active_light(), None);
        assert_eq!(dome.info().channels, 6);
    }
}
