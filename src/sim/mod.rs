//! The simulated station: a scene, a light rig and a sensor, with exact ground truth.
//!
//! [`SimWorld`] is shared by the sim camera and the sim dome (see `camera::sim`,
//! `dome::sim`): the dome records which light is on, the camera renders what that light
//! shows. Everything is seeded and deterministic.

pub mod camera;
pub mod degrade;
pub mod dome;
pub mod eval;
pub mod frames;
pub mod lights;
pub mod render;
pub mod scene;
pub mod sensor;
pub mod synth;
pub mod truth;

use std::sync::{Arc, Mutex};

pub use degrade::Degrade;
pub use lights::{LightRig, SimLight};
pub use scene::{Projection, Scene, SceneKind};
pub use sensor::Sensor;

/// Everything that defines a simulated capture.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    pub scene: SceneKind,
    pub width: usize,
    pub height: usize,
    pub lights: usize,
    pub rig: LightRig,
    pub seed: u64,
    pub bits: u32,
    pub noise: bool,
    pub projection: Projection,
    /// Mirror spheres in view (1 or 2).
    pub mirrors: usize,
    /// Stamp each frame with its light's signature (see `render::stamp_signature`).
    pub signature: bool,
}

/// Calibration-testing options kept apart from [`SimConfig`] so that its existing users
/// are untouched: both off by default.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SimExtras {
    /// Calibration scene only: shift the spheres this fraction of the frame width away
    /// from the optical axis (0 = the usual placement).
    pub off_axis: f64,
    /// What real photographs do to a mirror sphere.
    pub degrade: Degrade,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            scene: SceneKind::Default,
            width: 512,
            height: 384,
            lights: 32,
            rig: LightRig::Dome,
            seed: 1,
            bits: 16,
            noise: true,
            projection: Projection::Orthographic,
            mirrors: 1,
            signature: false,
        }
    }
}

/// The simulated world, shared by the sim devices.
#[derive(Debug)]
pub struct SimWorld {
    pub config: SimConfig,
    pub extras: SimExtras,
    pub scene: Scene,
    pub lights: Vec<SimLight>,
    pub sensor: Sensor,
    /// The light the dome has on (`None` = all off), set by the sim dome.
    pub active: Mutex<Option<usize>>,
}

impl SimWorld {
    pub fn new(config: SimConfig) -> Arc<Self> {
        Self::with_extras(config, SimExtras::default())
    }

    /// [`Self::new`] with calibration-testing options.
    pub fn with_extras(config: SimConfig, extras: SimExtras) -> Arc<Self> {
        let scene = Scene::build_placed(
            config.scene,
            config.width,
            config.height,
            config.projection,
            config.mirrors,
            extras.off_axis,
        );
        let center = [config.width as f64 / 2.0, -(config.height as f64) / 2.0, 0.0];
        let lights = lights::make_lights(config.lights, config.rig, config.seed, center, config.width as f64);
        let sensor = Sensor::new(config.bits, config.noise);
        Arc::new(Self {
            config,
            extras,
            scene,
            lights,
            sensor,
            active: Mutex::new(None),
        })
    }

    pub fn active_light(&self) -> Option<usize> {
        *self.active.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn set_active(&self, light: Option<usize>) {
        *self.active.lock().unwrap_or_else(|p| p.into_inner()) = light;
    }

    /// Render the frame for `light` (`None` = all off). The noise depends only on the seed
    /// and the light, so a re-taken frame (after a retry, a crash or a resume) is
    /// byte-identical to the first take, which is what crash-safety tests compare.
    pub fn render(&self, light: Option<usize>, exposure: f64) -> crate::stack::Image16 {
        let l = light.and_then(|k| self.lights.get(k));
        let seed = self.config.seed.wrapping_mul(0x5851_F42D_4C95_7F2D)
            ^ light.map_or(0xDA7C, |k| (k as u64 + 1).wrapping_mul(0x2545_F491_4F6C_DD1D));
        let mut img = render::render_frame(&self.scene, l, &self.sensor, exposure, seed);
        degrade::apply(
            &mut img,
            &self.scene,
            l,
            &self.extras.degrade,
            seed,
            self.sensor.white_level(),
        );
        if self.config.signature {
            render::stamp_signature(&mut img, light, self.sensor.white_level());
        }
        img
    }
}
