//! The station file: what a fixed rig knows about itself, so that calibration does not
//! have to rediscover it every session (`calib/station-example.json`).
//!
//! * `camera`: focal length and principal point in pixels (a pinhole view ray for
//!   off-axis spheres).
//! * `spheres`: pinned circles (`[x, y, r]` in pixels, the calibration's circle
//!   convention, see `view`) with their kind and diameter in millimetres.
//! * `dome`: the lights' nominal positions (mm, camera axes, origin at the scene centre
//!   on the object plane) or directions, in frame order. They are used when no mirror
//!   sphere is in view, and otherwise reported beside the measured directions so that a
//!   drifting or swapped light shows up.
//!
//! Command-line flags override the file.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::geom::Circle;
use crate::geom::{self, Vec3};
use crate::{Error, Result};

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationFile {
    /// Free text naming the rig.
    #[serde(default)]
    pub name: String,
    #[serde(default)]
    pub camera: Option<CameraSpec>,
    #[serde(default)]
    pub spheres: Vec<SphereEntry>,
    #[serde(default)]
    pub dome: Option<DomeSpec>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    pub focal_px: Option<f64>,
    /// Principal point (col, row); default the image centre.
    #[serde(default)]
    pub principal_px: Option<[f64; 2]>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SphereKind {
    Mirror,
    White,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SphereEntry {
    pub kind: SphereKind,
    /// `[x, y, r]` in pixels; absent = find it automatically.
    #[serde(default)]
    pub circle: Option<[f64; 3]>,
    #[serde(default)]
    pub diameter_mm: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DomeSpec {
    #[serde(default)]
    pub name: String,
    pub lights: Vec<DomeLight>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DomeLight {
    /// Position in mm (camera axes, origin at the scene centre).
    #[serde(default)]
    pub position_mm: Option<Vec3>,
    /// Direction towards the light (used when there is no position).
    #[serde(default)]
    pub direction: Option<Vec3>,
}

impl DomeLight {
    /// Unit direction from the scene centre towards the light.
    pub fn unit_direction(&self) -> Option<Vec3> {
        self.direction.or(self.position_mm).and_then(geom::normalize)
    }
}

impl SphereEntry {
    pub fn circle(&self) -> Option<Circle> {
        self.circle.map(|[x, y, r]| Circle { x, y, r })
    }
}

impl StationFile {
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io("cannot read station file", path, e))?;
        let s: Self = serde_json::from_str(&text)
            .map_err(|e| Error::format(format!("not a station file: {e}"), path, Some(e.line())))?;
        s.validate().map_err(|m| Error::format(m, path, None))?;
        Ok(s)
    }

    fn validate(&self) -> std::result::Result<(), String> {
        if let Some(c) = &self.camera {
            if let Some(f) = c.focal_px {
                if !(f.is_finite() && f > 0.0) {
                    return Err(format!("camera.focal_px must be positive, got {f}"));
                }
            }
        }
        for (k, s) in self.spheres.iter().enumerate() {
            if let Some([x, y, r]) = s.circle {
                if !(x.is_finite() && y.is_finite() && r.is_finite() && r > 0.0) {
                    return Err(format!("spheres[{k}].circle must be [x, y, r] with r > 0"));
                }
            }
            if let Some(d) = s.diameter_mm {
                if !(d.is_finite() && d > 0.0) {
                    return Err(format!("spheres[{k}].diameter_mm must be positive"));
                }
            }
        }
        if let Some(d) = &self.dome {
            for (k, l) in d.lights.iter().enumerate() {
                if l.unit_direction().is_none() {
                    return Err(format!("dome.lights[{k}] needs a non-zero position_mm or direction"));
                }
            }
        }
        if self.spheres.iter().filter(|s| s.kind == SphereKind::White).count() > 1 {
            return Err("at most one white sphere".into());
        }
        Ok(())
    }

    pub fn mirrors(&self) -> impl Iterator<Item = &SphereEntry> {
        self.spheres.iter().filter(|s| s.kind == SphereKind::Mirror)
    }

    pub fn white(&self) -> Option<&SphereEntry> {
        self.spheres.iter().find(|s| s.kind == SphereKind::White)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_example_in_the_repo_reads() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("calib/station-example.json");
        let s = StationFile::read(&p).unwrap();
        assert_eq!(s.mirrors().count(), 2);
        assert!(s.white().is_some());
        assert!(s.dome.as_ref().is_some_and(|d| !d.lights.is_empty()));
    }

    #[test]
    fn bad_values_name_the_field() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("s.json");
        std::fs::write(&p, r#"{"spheres": [{"kind": "mirror", "circle": [1, 2, -3]}]}"#).unwrap();
        let e = StationFile::read(&p).unwrap_err().to_string();
        assert!(e.contains("spheres[0].circle"), "{e}");
        std::fs::write(&p, r#"{"sphere": []}"#).unwrap();
        let e = StationFile::read(&p).unwrap_err().to_string();
        assert!(e.contains("unknown field"), "{e}");
    }
}
