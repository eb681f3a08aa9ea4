//! Ground truth of a simulated capture, written to `truth/`: normals, albedo and mask
//! (`rgbn.exr`, `normals.png`, `mask.png`), depth (`depth.exr`), the depth-edge map with
//! occluder direction (in `rgbn.exr` and `edges.png`), lights and sphere circles (`truth.json`).

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::SimWorld;
use crate::geom::Circle;
use crate::rgbn::{exr_io, png_out, DepthEdges, Rgbn};
use crate::stack::{Light, LightSource, Lights};
use crate::{atomic, Result};

/// A height step larger than this between neighbours is a depth discontinuity (px).
pub const EDGE_STEP_PX: f32 = 3.0;

/// Sphere circles and what each is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthSphere {
    pub kind: String,
    pub circle: Circle,
    /// World centre and radius (px units), for near-light checks.
    pub center_world: [f64; 3],
    pub radius_world: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    pub lights: Lights,
    pub spheres: Vec<TruthSphere>,
    pub focal_px: Option<f64>,
    pub edge_step_px: f32,
}

/// The true depth-edge map: object pixels with a lower neighbour more than
/// [`EDGE_STEP_PX`] below; the direction points from the lower side into the occluder.
pub fn depth_edges(world: &SimWorld) -> DepthEdges {
    let s = &world.scene;
    let (w, h) = (s.width, s.height);
    let mut strength = vec![0.0; w * h];
    let mut dir = vec![[0.0f32; 2]; w * h];
    for row in 0..h {
        for col in 0..w {
            let i = row * w + col;
            if !s.object_mask[i] {
                continue;
            }
            let mut acc = [0.0f32; 2];
            for (dc, dr) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                let (c, r) = (col as i64 + dc, row as i64 + dr);
                if c < 0 || r < 0 || c >= w as i64 || r >= h as i64 {
                    continue;
                }
                let j = r as usize * w + c as usize;
                if s.height_px[i] - s.height_px[j] > EDGE_STEP_PX {
                    // From the lower neighbour towards this pixel, in x right / y up.
                    acc[0] -= dc as f32;
                    acc[1] += dr as f32;
                }
            }
            let n = (acc[0] * acc[0] + acc[1] * acc[1]).sqrt();
            if n > 0.0 {
                strength[i] = 1.0;
                dir[i] = [acc[0] / n, acc[1] / n];
            }
        }
    }
    DepthEdges {
        strength,
        occluder_dir: dir,
    }
}

/// The true RGBN image of the object (spheres and background outside the mask).
pub fn rgbn(world: &SimWorld) -> Rgbn {
    let s = &world.scene;
    let mut out = Rgbn::empty(s.width, s.height);
    for i in 0..s.width * s.height {
        if s.object_mask[i] {
            out.mask[i] = true;
            out.normal[i] = s.normal[i];
            out.albedo[i] = s.albedo[i];
            out.confidence[i] = 1.0;
            out.inliers[i] = world.lights.len() as u16;
        }
    }
    out.edges = Some(depth_edges(world));
    out
}

/// The true lights as a [`Lights`] value (intensities relative to the brightest channel).
pub fn lights(world: &SimWorld) -> Lights {
    let max = world
        .lights
        .iter()
        .flat_map(|l| l.intensity)
        .fold(0.0, f64::max)
        .max(1e-12);
    Lights {
        lights: world
            .lights
            .iter()
            .enumerate()
            .map(|(k, l)| Light {
                id: k,
                file: crate::stack::session::light_file_name(k),
                direction: l.direction,
                intensity: l.intensity.map(|v| v / max),
                position: l.position,
                confidence: 1.0,
                source: LightSource::Sim,
                diagnostics: None,
            })
            .collect(),
    }
}

pub fn truth(world: &SimWorld) -> Truth {
    let spheres = world
        .scene
        .spheres
        .iter()
        .enumerate()
        .map(|(k, b)| TruthSphere {
            kind: if b.mirror { "mirror".into() } else { "white".into() },
            circle: world.scene.circle(k),
            center_world: b.center,
            radius_world: b.radius,
        })
        .collect();
    let focal_px = match world.scene.projection {
        super::Projection::Orthographic => None,
        super::Projection::Perspective { focal_px } => Some(focal_px),
    };
    Truth {
        lights: lights(world),
        spheres,
        focal_px,
        edge_step_px: EDGE_STEP_PX,
    }
}

/// Write `truth/` under `dir`.
pub fn write(world: &SimWorld, dir: &Path) -> Result<()> {
    let t = dir.join("truth");
    atomic::create_dir(&t)?;
    let r = rgbn(world);
    exr_io::write_rgbn(&t.join("rgbn.exr"), &r)?;
    png_out::write_normals_png(&t.join("normals.png"), &r)?;
    png_out::write_mask_png(&t.join("mask.png"), &r)?;
    if let Some(e) = &r.edges {
        png_out::write_edges_png(&t.join("edges.png"), r.width, r.height, e)?;
    }
    let depth: Vec<f32> = world.scene.height_px.clone();
    exr_io::write_channels(
        &t.join("depth.exr"),
        world.scene.width,
        world.scene.height,
        &[("Z", &depth)],
    )?;
    let truth = truth(world);
    atomic::write_json(&t.join("truth.json"), &truth)?;
    truth.lights.write_json(&t.join("lights.json"))?;
    Ok(())
}

/// Read `truth/truth.json` back.
pub fn read(dir: &Path) -> Result<Truth> {
    let p = dir.join("truth").join("truth.json");
    let text = std::fs::read_to_string(&p).map_err(|e| crate::Error::io("cannot read truth", &p, e))?;
    serde_json::from_str(&text).map_err(|e| crate::Error::format(format!("bad truth.json: {e}"), &p, None))
}
