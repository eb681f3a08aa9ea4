//! The lights as the pixel kernels want them: in solve order, matched to frames, with
//! directions as structure-of-arrays f32 padded to a multiple of [`LANES`] so that every
//! kernel loop runs over whole chunks (padding lights have zero direction and are never
//! usable, so they add nothing to any sum).

use crate::geom::{self, Vec3};
use crate::stack::Lights;
use crate::stack::Stack;
use crate::{Error, Result};

/// Width of the kernels' accumulator chunks. Four f32 lanes fill one SSE register, the
/// baseline every x86-64 has, and keep the nine normal-equation accumulators in registers.
pub const LANES: usize = 4;

/// `k` rounded up to a whole number of chunks.
pub fn padded(k: usize) -> usize {
    k.div_ceil(LANES) * LANES
}

/// Light directions, one array per axis, padded with zeros.
#[derive(Debug, Clone, PartialEq)]
pub struct DirSoa {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub z: Vec<f32>,
}

impl DirSoa {
    pub fn new(dirs: &[Vec3]) -> Self {
        let kp = padded(dirs.len());
        let mut s = Self {
            x: vec![0.0; kp],
            y: vec![0.0; kp],
            z: vec![0.0; kp],
        };
        for (j, d) in dirs.iter().enumerate() {
            s.x[j] = d[0] as f32;
            s.y[j] = d[1] as f32;
            s.z[j] = d[2] as f32;
        }
        s
    }

    pub fn view(&self) -> Dirs<'_> {
        Dirs {
            x: &self.x,
            y: &self.y,
            z: &self.z,
        }
    }
}

/// A borrowed set of padded light directions (shared by a tile, or one pixel's own for
/// near lights).
#[derive(Debug, Clone, Copy)]
pub struct Dirs<'a> {
    pub x: &'a [f32],
    pub y: &'a [f32],
    pub z: &'a [f32],
}

/// Per-light data the solvers need, in solve order.
#[derive(Debug, Clone)]
pub struct LightRows {
    /// Unit directions towards each light (from the scene centre for near lights).
    pub dir: Vec<Vec3>,
    pub soa: DirSoa,
    /// 1 / intensity per channel, premultiplied by 1 / white level: a sample times this
    /// is the shading relative to the light's strength, as a fraction of full scale.
    pub inv_rgb: Vec<[f32; 3]>,
    /// Frame index of each light.
    pub frame: Vec<usize>,
    /// Near-light positions (camera frame, pixel units), when every light has one.
    pub position: Option<Vec<Vec3>>,
}

impl LightRows {
    pub fn len(&self) -> usize {
        self.frame.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frame.is_empty()
    }

    /// Padded light count.
    pub fn padded(&self) -> usize {
        padded(self.len())
    }
}

/// Match lights to frames: by file name whenever every light names a frame of the stack
/// (so a reordered or thinned `lights.json` still lands on the right frames); otherwise,
/// with one light per frame, in order (lights calibrated on another folder taken under
/// the same dome, e.g. psmImages `chrome/` for `cat/`).
pub fn light_rows(stack: &Stack, lights: &Lights) -> Result<LightRows> {
    lights.validate()?;
    let by_name = |l: &crate::stack::Light| stack.frames.iter().position(|f| f.meta.file == l.file);
    let frame: Vec<usize> = if let Some(v) = lights.lights.iter().map(by_name).collect::<Option<Vec<_>>>() {
        v
    } else if lights.len() == stack.len() {
        (0..stack.len()).collect()
    } else {
        lights
            .lights
            .iter()
            .map(|l| {
                stack.frames.iter().position(|f| f.meta.file == l.file).ok_or_else(|| {
                    Error::Invalid(format!(
                        "light {} names frame {:?}, which is not in the stack",
                        l.id, l.file
                    ))
                })
            })
            .collect::<Result<_>>()?
    };
    if frame.len() < 3 {
        return Err(Error::Invalid(format!(
            "photometric stereo needs at least 3 lights, got {}",
            frame.len()
        )));
    }
    if frame.len() > u16::MAX as usize {
        return Err(Error::Invalid(format!("too many lights: {}", frame.len())));
    }
    let white = f64::from(stack.white_level.max(1));
    let dir: Vec<Vec3> = lights
        .lights
        .iter()
        .map(|l| geom::normalize(l.direction).unwrap_or([0.0, 0.0, 1.0]))
        .collect();
    let position = lights
        .lights
        .iter()
        .map(|l| l.position.filter(|p| p.iter().all(|v| v.is_finite())))
        .collect::<Option<Vec<_>>>();
    Ok(LightRows {
        soa: DirSoa::new(&dir),
        dir,
        inv_rgb: lights
            .lights
            .iter()
            .map(|l| l.intensity.map(|e| (1.0 / (e * white)) as f32))
            .collect(),
        frame,
        position,
    })
}

#[cfg(test)]
mod tests {
    use crate::ps::lights::*;
    use crate::stack::LightSource;
    use crate::stack::{Frame, FrameKind, FrameMeta, Image16};

    fn stack(names: &[&str]) -> Stack {
        let frames = names
            .iter()
            .map(|n| Frame {
                meta: FrameMeta {
                    file: n.to_string(),
                    kind: FrameKind::Light,
                    light_id: None,
                    exposure_us: 0,
                    timestamp_us: 0,
                },
                image: Image16::new(2, 2, 3),
            })
            .collect();
        Stack::new(frames, 255).unwrap()
    }

    fn lights(names: &[&str]) -> Lights {
        let files: Vec<String> = names.iter().map(|n| n.to_string()).collect();
        let dirs = [[0.0, 0.0, 1.0], [0.5, 0.0, 1.0], [0.0, 0.5, 1.0], [-0.5, 0.0, 1.0]];
        Lights::from_directions(&files, &dirs[..names.len()], LightSource::File).unwrap()
    }

    #[test]
    fn lights_land_on_their_named_frames_or_in_order() {
        let s = stack(&["a.png", "b.png", "c.png"]);
        assert_eq!(
            light_rows(&s, &lights(&["c.png", "a.png", "b.png"])).unwrap().frame,
            [2, 0, 1]
        );
        assert_eq!(
            light_rows(&s, &lights(&["x.0", "x.1", "x.2"])).unwrap().frame,
            [0, 1, 2]
        );
        let four = stack(&["a.png", "b.png", "c.png", "d.png"]);
        assert_eq!(
            light_rows(&four, &lights(&["d.png", "a.png", "b.png"])).unwrap().frame,
            [3, 0, 1]
        );
        let err = light_rows(&four, &lights(&["x.0", "a.png", "b.png"]))
            .unwrap_err()
            .to_string();
        assert!(err.contains("x.0"), "{err}");
    }
}
