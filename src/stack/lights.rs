//! The lights of a stack, as calibration finds them and as light files give them, with
//! their two file formats: `lights.json` (everything) and the RTI `.lp` file (directions
//! only) that other tools read.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::geom::{self, Vec3};
use crate::{atomic, Error, Result};

/// Where a near light's stated intensity holds: the image centre on the object plane
/// (image x right, y up, in pixels).
pub fn reference_point(width: usize, height: usize) -> [f64; 3] {
    [width as f64 / 2.0, -(height as f64) / 2.0, 0.0]
}

/// How a light's direction (and intensity) was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LightSource {
    /// The highlight on a mirror sphere.
    Mirror,
    /// A Lambertian fit on the white sphere alone.
    White,
    /// A dome geometry file.
    Dome,
    /// Read from a light file (`.lp`, `light_directions.txt`, `lights.json`).
    File,
    /// The simulator's ground truth.
    Sim,
}

/// One light, in frame order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Light {
    pub id: usize,
    /// The frame this light belongs to.
    pub file: String,
    /// Unit vector from the surface towards the light, camera frame.
    pub direction: Vec3,
    /// RGB intensity relative to the brightest light (1 = brightest channel of brightest light).
    pub intensity: Vec3,
    /// Near-light position in the camera frame, when known.
    pub position: Option<Vec3>,
    /// 0..1: how much the calibration trusts this light.
    pub confidence: f64,
    pub source: LightSource,
    /// Anything the calibration wants to report about this light.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diagnostics: Option<serde_json::Value>,
}

/// Every light of a stack, in frame order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lights {
    pub lights: Vec<Light>,
}

impl Lights {
    /// Per-frame lights for `frames` from these per-channel lights (a dome file's): frame
    /// `k` gets the light of the dome channel it was captured under.
    pub fn for_channels_of(&self, frames: &[super::Frame]) -> Result<Lights> {
        let lights = frames
            .iter()
            .enumerate()
            .map(|(k, f)| {
                let ch = f
                    .meta
                    .light_id
                    .ok_or_else(|| Error::Invalid(format!("frame {} has no dome channel", f.meta.file)))?;
                let mut l = self
                    .lights
                    .get(ch)
                    .cloned()
                    .ok_or_else(|| Error::Invalid(format!("the dome file has no channel {ch}")))?;
                l.id = k;
                l.file = f.meta.file.clone();
                l.source = LightSource::Dome;
                Ok(l)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Lights { lights })
    }

    pub fn len(&self) -> usize {
        self.lights.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lights.is_empty()
    }

    /// Lights from bare directions, unit intensity, in the order given.
    pub fn from_directions(files: &[String], directions: &[Vec3], source: LightSource) -> Result<Self> {
        if files.len() != directions.len() {
            return Err(Error::Invalid(format!(
                "{} frames but {} light directions",
                files.len(),
                directions.len()
            )));
        }
        let lights = files
            .iter()
            .zip(directions)
            .enumerate()
            .map(|(id, (file, d))| Light {
                id,
                file: file.clone(),
                direction: *d,
                intensity: [1.0; 3],
                position: None,
                confidence: 1.0,
                source,
                diagnostics: None,
            })
            .collect();
        let out = Self { lights };
        out.validate()?;
        Ok(out)
    }

    /// Check that every direction is finite and non-zero (normalising it) and every intensity finite and positive.
    pub fn validate(&self) -> Result<()> {
        for l in &self.lights {
            if geom::normalize(l.direction).is_none() {
                return Err(Error::Invalid(format!(
                    "light {} ({}) has no valid direction: {:?}",
                    l.id, l.file, l.direction
                )));
            }
            if l.intensity.iter().any(|v| !v.is_finite() || *v <= 0.0) {
                return Err(Error::Invalid(format!(
                    "light {} ({}) has an invalid intensity: {:?}",
                    l.id, l.file, l.intensity
                )));
            }
        }
        Ok(())
    }

    /// Normalise every direction in place (callers validated first).
    pub fn normalized(mut self) -> Result<Self> {
        self.validate()?;
        for l in &mut self.lights {
            l.direction = geom::normalize(l.direction).unwrap_or([0.0, 0.0, 1.0]);
        }
        Ok(self)
    }

    /// Replace intensities with `rgb` lines (the `light_intensities.txt` format).
    pub fn set_intensities(&mut self, rgb: &[Vec3]) -> Result<()> {
        if rgb.len() != self.lights.len() {
            return Err(Error::Invalid(format!(
                "{} lights but {} intensities",
                self.lights.len(),
                rgb.len()
            )));
        }
        for (l, v) in self.lights.iter_mut().zip(rgb) {
            l.intensity = *v;
        }
        self.validate()
    }

    pub fn read_json(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io("cannot read lights", path, e))?;
        let lights: Self = serde_json::from_str(&text)
            .map_err(|e| Error::format(format!("not a lights.json: {e}"), path, Some(e.line())))?;
        lights.normalized()
    }

    pub fn write_json(&self, path: &Path) -> Result<()> {
        atomic::write_json(path, self)
    }

    /// The RTI `.lp` text: count, then `file x y z` per light (x right, y up, z towards the camera).
    pub fn to_lp(&self) -> String {
        let mut s = format!("{}\n", self.lights.len());
        for l in &self.lights {
            s.push_str(&format!(
                "{} {:.9} {:.9} {:.9}\n",
                l.file, l.direction[0], l.direction[1], l.direction[2]
            ));
        }
        s
    }

    pub fn write_lp(&self, path: &Path) -> Result<()> {
        atomic::write(path, self.to_lp().as_bytes())
    }

    /// The `light_intensities.txt` text: one `r g b` line per light.
    pub fn to_intensities_txt(&self) -> String {
        self.lights
            .iter()
            .map(|l| format!("{:.6} {:.6} {:.6}\n", l.intensity[0], l.intensity[1], l.intensity[2]))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_round_trip_keeps_every_field() {
        let mut lights = Lights::from_directions(
            &["001.png".into(), "002.png".into()],
            &[[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]],
            LightSource::Mirror,
        )
        .unwrap();
        lights.lights[1].position = Some([1.0, 2.0, 3.0]);
        lights.lights[1].intensity = [0.9, 1.0, 0.8];
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("lights.json");
        lights.write_json(&p).unwrap();
        assert_eq!(Lights::read_json(&p).unwrap(), lights);
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.contains("\"source\": \"mirror\""));
        assert!(text.contains("\"position\": null"));
    }

    #[test]
    fn nan_direction_is_rejected() {
        let err = Lights::from_directions(&["a".into()], &[[f64::NAN, 0.0, 1.0]], LightSource::File).unwrap_err();
        assert!(err.to_string().contains("no valid direction"));
    }
}
