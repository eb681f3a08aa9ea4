//! The devices the daemon owns and the station calibration it loads at start-up.
//!
//! Devices are opened once, through `station::open`, and moved into the capture stage's
//! thread: nothing else in the process can touch them. The calibration files are read
//! here too, so a bad file stops the daemon at start-up with one clear line instead of
//! failing every session later.

use std::path::Path;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::config::StationConfig;
use crate::calib::view::ViewModel;
use crate::calib::{CalibOptions, FoundSphere, SphereSpec};
use crate::camera::{Camera, CameraInfo};
use crate::dome::{Dome, DomeInfo};
use crate::geom::Circle;
use crate::geom::Vec3;
use crate::sim::SimWorld;
use crate::stack::input;
use crate::stack::Lights;
use crate::{Error, Result};

/// Devices as the capture stage drives them.
pub struct OwnedDevices {
    pub camera: Box<dyn Camera>,
    pub dome: Box<dyn Dome>,
    /// The simulated world, when the camera is `sim` (its ground truth goes beside the frames).
    pub sim_world: Option<Arc<SimWorld>>,
    /// What the camera reported when opened (format, control read-backs), for manifests.
    pub camera_settings: Option<serde_json::Value>,
}

impl std::fmt::Debug for OwnedDevices {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OwnedDevices")
            .field("camera", &self.camera.info())
            .field("dome", &self.dome.info())
            .finish()
    }
}

/// What `GET /api/devices` reports.
#[derive(Debug, Clone, Serialize)]
pub struct DeviceSummary {
    pub camera_backend: String,
    pub dome_backend: String,
    pub camera: CameraInfo,
    pub dome: DomeInfo,
    pub settle_us: u32,
    /// The simulated scene, when simulated.
    pub sim: Option<serde_json::Value>,
}

/// Where the live preview gets each frame's light direction from.
#[derive(Debug, Clone)]
pub enum PreviewLights {
    /// The dome file: direction and RGB intensity per channel.
    Dome(Vec<(Vec3, Vec3)>),
    /// The highlight on the mirror sphere, located in each frame as it lands.
    Mirror { circle: Circle, view: ViewModel },
    /// No source; the reason is shown to the operator.
    Unavailable(String),
}

/// The station calibration, loaded once.
#[derive(Debug, Clone)]
pub struct StationCalibration {
    /// Options for `calib::calibrate` (spheres pinned when the spheres file says so).
    pub calib: CalibOptions,
    /// Per-channel lights from the dome file.
    pub dome: Option<Lights>,
    pub preview: PreviewLights,
    /// Sphere circles, left out of the preview.
    pub spheres: Vec<Circle>,
}

/// `spheres.json` as `rgbn calibrate` writes it.
#[derive(Debug, Clone, Deserialize)]
struct SpheresFile {
    #[serde(default)]
    mirrors: Vec<FoundSphere>,
    #[serde(default)]
    white: Option<FoundSphere>,
}

/// A dome whose settle time is at least the station's, for LEDs (or a simulated rig)
/// that need longer than the backend claims.
struct Paced {
    inner: Box<dyn Dome>,
    settle_us: u32,
}

impl Dome for Paced {
    fn info(&self) -> DomeInfo {
        self.inner.info()
    }
    fn light_on(&mut self, channel: usize, level: u16) -> Result<()> {
        self.inner.light_on(channel, level)
    }
    fn all_off(&mut self) -> Result<()> {
        self.inner.all_off()
    }
    fn settle_us(&self) -> u32 {
        self.inner.settle_us().max(self.settle_us)
    }
}

/// Open the configured devices and load the calibration files.
pub fn open(cfg: &StationConfig) -> Result<(OwnedDevices, DeviceSummary, StationCalibration)> {
    let sim_cfg = if cfg.uses_sim() {
        cfg.sim_config()?
    } else {
        crate::sim::SimConfig::default()
    };
    let dev = crate::station::open(&cfg.camera.backend, &cfg.dome.backend, &sim_cfg)?;
    let mut dome = dev.dome;
    // Every light off before the first session, whatever the dome was doing before.
    dome.all_off()?;
    let dome: Box<dyn Dome> = Box::new(Paced {
        inner: dome,
        settle_us: cfg.dome.settle_us,
    });
    let camera_info = dev.camera.info();
    let dome_info = dome.info();
    let summary = DeviceSummary {
        camera_backend: cfg.camera.backend.clone(),
        dome_backend: cfg.dome.backend.clone(),
        camera: camera_info.clone(),
        dome: dome_info.clone(),
        settle_us: dome.settle_us(),
        sim: cfg.uses_sim().then(|| {
            serde_json::json!({
                "scene": cfg.sim.scene, "size": cfg.sim.size, "lights": cfg.sim.lights,
                "seed": cfg.sim.seed, "rig": cfg.sim.rig, "bits": cfg.sim.bits, "noise": cfg.sim.noise,
            })
        }),
    };
    let sim_world = (cfg.camera.backend == "sim").then(|| dev.world.clone()).flatten();
    let cal = load_calibration(cfg, &camera_info, dome_info.channels, sim_world.as_deref())?;
    Ok((
        OwnedDevices {
            camera: dev.camera,
            dome,
            sim_world,
            camera_settings: dev.camera_settings,
        },
        summary,
        cal,
    ))
}

fn read_spheres(path: &Path) -> Result<SpheresFile> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io("cannot read spheres file", path, e))?;
    serde_json::from_str(&text).map_err(|e| Error::format(format!("not a spheres.json: {e}"), path, Some(e.line())))
}

fn load_calibration(
    cfg: &StationConfig,
    cam: &CameraInfo,
    channels: usize,
    world: Option<&SimWorld>,
) -> Result<StationCalibration> {
    let c = &cfg.calibration;
    let mut calib = CalibOptions {
        focal_px: c.focal_px,
        allow_missing: c.allow_missing,
        ..Default::default()
    };
    let mut mirror = None;
    let mut spheres = Vec::new();
    if let Some(p) = &c.spheres {
        let s = read_spheres(p)?;
        if let Some(m) = s.mirrors.first() {
            calib.mirror = SphereSpec::Circle(m.circle);
            mirror = Some(m.circle);
        }
        if let Some(w) = s.white {
            calib.white = SphereSpec::Circle(w.circle);
        }
        spheres.extend(s.mirrors.iter().map(|m| m.circle));
        spheres.extend(s.white.map(|w| w.circle));
    } else if let Some(w) = world {
        // The simulator knows where its spheres are, as a station knows from its
        // spheres file; the preview uses that, the calibration still finds them itself.
        for s in crate::sim::truth::truth(w).spheres {
            if s.kind == "mirror" && mirror.is_none() {
                mirror = Some(s.circle);
            }
            spheres.push(s.circle);
        }
    }
    let dome = match &c.dome_lights {
        Some(p) => {
            let names: Vec<String> = (0..channels).map(|k| format!("channel {k}")).collect();
            Some(
                input::read_lights_file(p, &names)
                    .map_err(|e| Error::Invalid(format!("dome_lights: {e} (the dome has {channels} channels)")))?,
            )
        }
        None => None,
    };
    let preview = match (&dome, mirror) {
        (Some(d), _) => PreviewLights::Dome(d.lights.iter().map(|l| (l.direction, l.intensity)).collect()),
        (None, Some(circle)) => PreviewLights::Mirror {
            circle,
            view: ViewModel {
                focal_px: c.focal_px.or(cam.focal_px),
                principal: (cam.width as f64 / 2.0, cam.height as f64 / 2.0),
            },
        },
        (None, None) => PreviewLights::Unavailable(
            "no live normal preview: give calibration.spheres or calibration.dome_lights in the station config".into(),
        ),
    };
    Ok(StationCalibration {
        calib,
        dome,
        preview,
        spheres,
    })
}
