//! Synthetic stacks generated directly in memory, for benchmarks of any size: a grid of
//! hemispheres on a ground plane, with coloured albedo, a Blinn-Phong lobe on the domes,
//! attached shadows and the shadows each dome casts on the ground, and ±0.5% noise.
//! Cheap (analytic, no ray marching) yet with the outliers a real stack has, so the
//! robust solver's timing includes its reweighting work. Nothing is allocated beyond
//! the frames themselves, so peak memory measures the solver, not the generator.

use rayon::prelude::*;

use super::lights::dome_directions;
use crate::geom::{self, Vec3};
use crate::stack::{session, Frame, FrameKind, FrameMeta, Image16, Stack};
use crate::stack::{LightSource, Lights};
use crate::Result;

/// Grid cell of the dome pattern, pixels.
pub const CELL_PX: f64 = 64.0;
/// Dome radius as a fraction of the cell.
const DOME_FRAC: f64 = 0.38;

/// Surface at pixel (col, row): height, unit normal, cell index.
fn surface(col: usize, row: usize) -> (f64, Vec3, (i64, i64)) {
    let (x, y) = (col as f64 + 0.5, row as f64 + 0.5);
    let cell = ((x / CELL_PX).floor() as i64, (y / CELL_PX).floor() as i64);
    let (cx, cy) = ((cell.0 as f64 + 0.5) * CELL_PX, (cell.1 as f64 + 0.5) * CELL_PX);
    let r = DOME_FRAC * CELL_PX;
    let (dx, dy) = (x - cx, -(y - cy));
    let q = dx * dx + dy * dy;
    if q < r * r {
        let z = (r * r - q).sqrt();
        (z, [dx / r, dy / r, z / r], cell)
    } else {
        (0.0, [0.0, 0.0, 1.0], cell)
    }
}

/// Does the dome of `cell` block the ray from ground point (x, y_up, 0) towards `l`?
fn blocked(cell: (i64, i64), x: f64, y_up: f64, l: Vec3) -> bool {
    let (cx, cy) = ((cell.0 as f64 + 0.5) * CELL_PX, -(cell.1 as f64 + 0.5) * CELL_PX);
    let r = DOME_FRAC * CELL_PX;
    let oc = [x - cx, y_up - cy, 0.0];
    let b = geom::dot(oc, l);
    let c = geom::dot(oc, oc) - r * r;
    // A ray starting outside the sphere (c > 0) hits it ahead when b < 0 and disc ≥ 0.
    c > 0.0 && b < 0.0 && b * b - c >= 0.0
}

fn hash(mut v: u64) -> u64 {
    v ^= v >> 33;
    v = v.wrapping_mul(0xff51_afd7_ed55_8ccd);
    v ^= v >> 33;
    v = v.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
    v ^ (v >> 33)
}

fn albedo(cell: (i64, i64), on_dome: bool) -> [f64; 3] {
    let h = hash((cell.0 as u64).wrapping_mul(7919) ^ (cell.1 as u64).wrapping_mul(104_729));
    let t = |s: u32| 0.35 + 0.5 * ((h >> s) & 0xff) as f64 / 255.0;
    if on_dome {
        [t(0), t(8), t(16)]
    } else {
        [0.55, 0.5, 0.45]
    }
}

/// One 16-bit RGB frame of the synthetic scene under light direction `l`.
pub fn frame(width: usize, height: usize, l: Vec3, seed: u64) -> Image16 {
    let mut img = Image16::new(width, height, 3);
    let white = 65535.0;
    img.data.par_chunks_mut(width * 3).enumerate().for_each(|(row, out)| {
        for col in 0..width {
            let (z, n, cell) = surface(col, row);
            let on_dome = z > 0.0;
            let a = albedo(cell, on_dome);
            let ndl = geom::dot(n, l);
            let mut shade = [0.0; 3];
            let lit = ndl > 0.0
                && (on_dome || {
                    let (x, y) = (col as f64 + 0.5, -(row as f64 + 0.5));
                    let sx = if l[0] >= 0.0 { 1 } else { -1 };
                    let sy = if l[1] >= 0.0 { -1 } else { 1 };
                    let near = [(0, 0), (sx, 0), (0, sy), (sx, sy)];
                    !near
                        .iter()
                        .any(|&(dc, dr)| blocked((cell.0 + dc, cell.1 + dr), x, y, l))
                });
            if lit {
                let spec = if on_dome {
                    let hv = geom::normalize(geom::add(l, [0.0, 0.0, 1.0])).unwrap_or([0.0, 0.0, 1.0]);
                    0.4 * geom::dot(n, hv).max(0.0).powi(30)
                } else {
                    0.0
                };
                for c in 0..3 {
                    shade[c] = a[c] * ndl + spec;
                }
            }
            let i = (row * width + col) as u64;
            for c in 0..3 {
                let u = (hash(seed ^ (i * 3 + c as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)) >> 11) as f64
                    / (1u64 << 53) as f64;
                let noise = 1.0 + 0.01 * (u - 0.5);
                out[col * 3 + c] = (shade[c] * noise * 0.8 * white).round().clamp(0.0, white) as u16;
            }
        }
    });
    img
}

/// A `lights`-light synthetic stack with its (exact) lights.
pub fn stack(width: usize, height: usize, lights: usize, seed: u64) -> Result<(Stack, Lights)> {
    stack_lit_by(width, height, &dome_directions(lights, 12.0, 60.0), seed)
}

/// [`stack`] under the light directions `dirs` (unit, towards the lights).
pub fn stack_lit_by(width: usize, height: usize, dirs: &[Vec3], seed: u64) -> Result<(Stack, Lights)> {
    let files: Vec<String> = (0..dirs.len()).map(session::light_file_name).collect();
    let frames = dirs
        .iter()
        .enumerate()
        .map(|(k, &l)| Frame {
            meta: FrameMeta {
                file: files[k].clone(),
                kind: FrameKind::Light,
                light_id: Some(k),
                exposure_us: 0,
                timestamp_us: 0,
            },
            image: frame(width, height, l, seed.wrapping_add(k as u64)),
        })
        .collect();
    let stack = Stack::new(frames, 65535)?;
    let lights = Lights::from_directions(&files, dirs, LightSource::Sim)?;
    Ok((stack, lights))
}

/// The exact normals of the synthetic scene (for accuracy checks of the same stack).
pub fn normals(width: usize, height: usize) -> Vec<[f32; 3]> {
    (0..width * height)
        .map(|i| {
            let (_, n, _) = surface(i % width, i / width);
            [n[0] as f32, n[1] as f32, n[2] as f32]
        })
        .collect()
}
