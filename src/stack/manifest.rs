//! `manifest.json`: what a session is (schema version, devices, plan, frames). The
//! journal, not the manifest, is the truth while a capture runs; the manifest's frame list
//! is filled in when the session completes.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::FrameMeta;
use crate::stack::devices::{CameraInfo, DomeInfo};
use crate::{atomic, Error, Result};

/// Bumped whenever a reader of an older manifest would misread a newer one.
pub const SCHEMA_VERSION: u32 = 1;

/// What the operator asked for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CapturePlan {
    /// Dome channels, in capture order.
    pub lights: Vec<usize>,
    pub exposure_us: u32,
    /// Light level 0..=65535.
    pub level: u16,
    /// Take a dark frame (all lights off) first.
    pub dark_frame: bool,
    /// Grab attempts per frame before the session fails.
    pub retries: u32,
}

impl CapturePlan {
    pub fn all_lights(channels: usize, exposure_us: u32) -> Self {
        Self {
            lights: (0..channels).collect(),
            exposure_us,
            level: u16::MAX,
            dark_frame: true,
            retries: 3,
        }
    }
}

/// The session's description on disk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub schema_version: u32,
    pub name: String,
    /// Seconds since the Unix epoch when the session was created.
    pub created_unix_s: u64,
    pub camera: CameraInfo,
    pub dome: DomeInfo,
    pub plan: CapturePlan,
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    /// Full scale of the stored 16-bit samples (the camera's, e.g. 4095 for 12-bit).
    pub white_level: u16,
    /// Focal length in pixels when the camera is perspective and calibrated.
    pub focal_px: Option<f64>,
    /// True once every planned frame has landed.
    pub complete: bool,
    /// Every landed frame (dark first), filled in on completion.
    pub frames: Vec<FrameMeta>,
    /// Free-form facts about the capture (simulator seed, device read-backs, ...).
    #[serde(default)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl Manifest {
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io("cannot read manifest", path, e))?;
        let m: Self = serde_json::from_str(&text)
            .map_err(|e| Error::format(format!("not a session manifest: {e}"), path, Some(e.line())))?;
        if m.schema_version > SCHEMA_VERSION {
            return Err(Error::format(
                format!(
                    "manifest schema {} is newer than this rgbn understands ({SCHEMA_VERSION})",
                    m.schema_version
                ),
                path,
                None,
            ));
        }
        Ok(m)
    }

    pub fn write(&self, path: &Path) -> Result<()> {
        atomic::write_json(path, self)
    }
}
