//! Dome geometry files (`calib/dome-*.json`): where each light of a fixed dome sits, so a
//! session can be solved with near lights without a mirror sphere, or a mirror-sphere
//! calibration can be given positions.
//!
//! ```json
//! { "name": "...", "units": "mm", "px_per_unit": 4.0, "origin_px": [256, 192],
//!   "lights": [ { "position": [x, y, z], "intensity": [r, g, b] }, ... ] }
//! ```
//!
//! Positions are in the dome's frame: x right, y up (towards the image top), z towards
//! the camera, origin on the object plane at image position `origin_px` (col, row;
//! default the image centre), in `units`. `px_per_unit` is the object-plane scale. Lights
//! are listed in frame order; `intensity` (relative RGB, at the image centre on the
//! object plane) is optional.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::geom::{self, Vec3};
use crate::stack::{Light, LightSource, Lights};
use crate::{Error, Result};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DomeLight {
    pub position: Vec3,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intensity: Option<Vec3>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DomeFile {
    #[serde(default)]
    pub name: String,
    #[serde(default)]
    pub units: String,
    pub px_per_unit: f64,
    #[serde(default)]
    pub origin_px: Option<[f64; 2]>,
    pub lights: Vec<DomeLight>,
}

impl DomeFile {
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io("cannot read dome file", path, e))?;
        let d: Self = serde_json::from_str(&text)
            .map_err(|e| Error::format(format!("not a dome file: {e}"), path, Some(e.line())))?;
        if !(d.px_per_unit.is_finite() && d.px_per_unit > 0.0) {
            return Err(Error::format("px_per_unit must be positive", path, None));
        }
        if d.lights.is_empty() {
            return Err(Error::format("the dome has no lights", path, None));
        }
        for (k, l) in d.lights.iter().enumerate() {
            if l.position.iter().any(|v| !v.is_finite()) || l.position[2] <= 0.0 {
                return Err(Error::format(
                    format!("light {k}: position must be finite and above the object plane (z > 0)"),
                    path,
                    None,
                ));
            }
        }
        Ok(d)
    }

    /// Light `k`'s position in the camera frame, pixel units (x = col, y = -row).
    pub fn position_px(&self, k: usize, width: usize, height: usize) -> Vec3 {
        let o = self.origin_px.unwrap_or([width as f64 / 2.0, height as f64 / 2.0]);
        let p = self.lights[k].position;
        let s = self.px_per_unit;
        [o[0] + p[0] * s, -o[1] + p[1] * s, p[2] * s]
    }

    /// Lights for frames `files` (in order) of a `width` x `height` stack. With `base`
    /// (e.g. a calibration), its intensities and files are kept and the dome supplies
    /// positions; directions always point from the image centre to each position.
    pub fn lights(&self, files: &[String], width: usize, height: usize, base: Option<&Lights>) -> Result<Lights> {
        let n = base.map_or(files.len(), Lights::len);
        if n != self.lights.len() {
            return Err(Error::Invalid(format!(
                "the dome has {} lights but the input has {n}",
                self.lights.len()
            )));
        }
        let centre = crate::stack::lights::reference_point(width, height);
        let lights = (0..n)
            .map(|k| {
                let pos = self.position_px(k, width, height);
                let direction = geom::normalize(geom::sub(pos, centre)).unwrap_or([0.0, 0.0, 1.0]);
                match base {
                    Some(b) => Light {
                        direction,
                        position: Some(pos),
                        ..b.lights[k].clone()
                    },
                    None => Light {
                        id: k,
                        file: files[k].clone(),
                        direction,
                        intensity: self.lights[k].intensity.unwrap_or([1.0; 3]),
                        position: Some(pos),
                        confidence: 1.0,
                        source: LightSource::Dome,
                        diagnostics: None,
                    },
                }
            })
            .collect();
        let out = Lights { lights };
        out.validate()?;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_example_dome_parses_and_places_lights_above_the_plane() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("calib/dome-example.json");
        let d = DomeFile::read(&p).unwrap();
        assert_eq!(d.lights.len(), 32);
        let files: Vec<String> = (0..32).map(|k| format!("{k:03}.png")).collect();
        let l = d.lights(&files, 512, 384, None).unwrap();
        for light in &l.lights {
            let pos = light.position.unwrap();
            assert!(pos[2] > 100.0);
            assert!((geom::norm(light.direction) - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn a_light_below_the_plane_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.json");
        std::fs::write(&p, r#"{"px_per_unit": 2, "lights": [{"position": [0, 0, -5]}]}"#).unwrap();
        let e = DomeFile::read(&p).unwrap_err().to_string();
        assert!(e.contains("above the object plane"), "{e}");
    }
}
