//! Opening devices from their command-line / config specs (`sim`, `serial:/dev/ttyACM0`,
//! `manual`, and the camera backends). The simulated camera and dome share
//! one [`SimWorld`] so that the camera sees the light the dome turned on.

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use crate::camera::replay::ReplayCamera;
use crate::camera::Camera;
use crate::capture::{self, CaptureOptions, CaptureReport, FrameEvent};
use crate::dome::serial::{SerialDome, SerialOptions};
use crate::dome::{manual::ManualDome, Dome};
use crate::sim::camera::SimCamera;
use crate::sim::dome::SimDome;
use crate::sim::{SimConfig, SimWorld};
use crate::{Error, Result};

/// An opened camera and dome, plus the sim world when either is simulated.
pub struct Devices {
    pub camera: Box<dyn Camera>,
    pub dome: Box<dyn Dome>,
    pub world: Option<Arc<SimWorld>>,
    /// Whether the camera is the simulator's (its frames then have a ground truth).
    pub sim_camera: bool,
    /// What a real camera reported when it was opened (negotiated format, control
    /// read-backs), for the manifest's `extra`; `None` for backends with nothing to add.
    pub camera_settings: Option<serde_json::Value>,
}

impl std::fmt::Debug for Devices {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Devices")
            .field("camera", &self.camera.info())
            .field("dome", &self.dome.info())
            .finish()
    }
}

/// Open the camera and dome named by `camera` and `dome`.
pub fn open(camera: &str, dome: &str, sim: &SimConfig) -> Result<Devices> {
    let needs_world = camera == "sim" || dome == "sim";
    let world = needs_world.then(|| SimWorld::new(sim.clone()));
    let mut camera_settings = None;
    let cam: Box<dyn Camera> = if camera == "sim" {
        Box::new(SimCamera::new(
            world.clone().ok_or_else(|| Error::Invalid("no sim world".into()))?,
        ))
    } else if let Some(rest) = camera.strip_prefix("v4l:") {
        let (cam, settings) = open_v4l(rest)?;
        camera_settings = Some(settings);
        cam
    } else if let Some(rest) = camera.strip_prefix("nokhwa:") {
        let (cam, settings) = open_nokhwa(rest)?;
        camera_settings = Some(settings);
        cam
    } else if let Some(dir) = camera.strip_prefix("replay:") {
        Box::new(ReplayCamera::open(Path::new(dir))?)
    } else {
        return Err(Error::Invalid(format!(
            "unknown camera {camera:?}; known: sim, v4l:/dev/videoN[?options], nokhwa:N[?options], replay:DIR"
        )));
    };
    let dm: Box<dyn Dome> = match dome {
        "sim" => Box::new(SimDome::new(
            world.clone().ok_or_else(|| Error::Invalid("no sim world".into()))?,
        )),
        // The flash positions are the planned light count; directions come from the spheres.
        "manual" => Box::new(ManualDome::interactive(sim.lights)),
        spec if spec.starts_with("serial:") => {
            Box::new(SerialDome::open(&spec["serial:".len()..], SerialOptions::default())?)
        }
        other => {
            return Err(Error::Invalid(format!(
                "unknown dome {other:?}; known: sim, manual, serial:/dev/PORT"
            )))
        }
    };
    // A simulated camera in front of a real dome renders the light the dome switched on.
    let dm = match (&world, camera == "sim" && dome != "sim") {
        (Some(w), true) => Box::new(crate::sim::dome::Followed::new(dm, w.clone())),
        _ => dm,
    };
    Ok(Devices {
        camera: cam,
        dome: dm,
        world,
        sim_camera: camera == "sim",
        camera_settings,
    })
}

impl Devices {
    /// The camera and dome to capture with, and the world whose truth their frames have.
    pub fn rig(&mut self) -> Rig<'_> {
        Rig {
            camera: self.camera.as_mut(),
            dome: self.dome.as_mut(),
            sim_world: if self.sim_camera { self.world.as_deref() } else { None },
        }
    }
}

/// What a capture runs on.
pub struct Rig<'a> {
    pub camera: &'a mut dyn Camera,
    pub dome: &'a mut dyn Dome,
    /// The simulated world, when the camera is simulated.
    pub sim_world: Option<&'a SimWorld>,
}

/// The capture stage that `rgbn capture`, `rgbn sim` and the daemon all run: a capture
/// (or its resumption) into `dir`. With a simulated camera the manifest also records the
/// simulator's seed and scene, and its ground truth goes beside the frames (`truth/`).
pub fn capture(
    rig: Rig<'_>,
    dir: &Path,
    opts: &CaptureOptions,
    cancel: &AtomicBool,
    on_frame: &mut dyn FnMut(&FrameEvent<'_>),
) -> Result<CaptureReport> {
    let mut opts = opts.clone();
    if let Some(w) = rig.sim_world {
        opts.extra.insert("sim_seed".into(), w.config.seed.into());
        opts.extra.insert(
            "sim_scene".into(),
            format!("{:?}", w.config.scene).to_lowercase().into(),
        );
    }
    let report = capture::run(rig.camera, rig.dome, dir, &opts, cancel, on_frame)?;
    if let Some(w) = rig.sim_world {
        crate::sim::truth::write(w, dir)?;
    }
    Ok(report)
}

/// A V4L2 camera from the part of its spec after `v4l:`, and its settings as JSON.
#[cfg(all(target_os = "linux", feature = "v4l"))]
fn open_v4l(spec: &str) -> Result<(Box<dyn Camera>, serde_json::Value)> {
    let (path, config) = crate::camera::v4l::parse_spec(spec)?;
    let cam = crate::camera::v4l::V4lCamera::open(&path, config)?;
    let settings = serde_json::to_value(cam.settings())
        .map_err(|e| Error::Invalid(format!("cannot record the camera settings: {e}")))?;
    Ok((Box::new(cam), settings))
}

#[cfg(not(all(target_os = "linux", feature = "v4l")))]
fn open_v4l(spec: &str) -> Result<(Box<dyn Camera>, serde_json::Value)> {
    Err(Error::Invalid(format!(
        "cannot open camera v4l:{spec}: rgbn was built without the `v4l` feature (Linux only; build with --features v4l)"
    )))
}

/// A nokhwa camera from the part of its spec after `nokhwa:`, and its settings as JSON.
#[cfg(feature = "nokhwa")]
fn open_nokhwa(spec: &str) -> Result<(Box<dyn Camera>, serde_json::Value)> {
    let (index, config) = crate::camera::nokhwa::parse_spec(spec)?;
    let cam = crate::camera::nokhwa::NokhwaCamera::open(index, config)?;
    let settings = serde_json::to_value(cam.settings())
        .map_err(|e| Error::Invalid(format!("cannot record the camera settings: {e}")))?;
    Ok((Box::new(cam), settings))
}

#[cfg(not(feature = "nokhwa"))]
fn open_nokhwa(spec: &str) -> Result<(Box<dyn Camera>, serde_json::Value)> {
    Err(Error::Invalid(format!(
        "cannot open camera nokhwa:{spec}: rgbn was built without the `nokhwa` feature"
    )))
}
