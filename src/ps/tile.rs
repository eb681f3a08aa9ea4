//! A tile: a run of pixels of one row, gathered from the native-depth frames into small
//! f32 buffers with the lights innermost. Only a tile's worth of samples is ever held as
//! f32 (a few tens of kB, in cache), never the stack. The main solve uses the lane-wise
//! tiles of [`crate::ps::lanes::block`]; this layout serves the speckle repair and the per-pixel
//! reference ([`crate::ps::solve::run_reference`]).

use crate::geom::{self, Vec3};
use crate::ps::lights::{padded, Dirs, LightRows};
use crate::ps::pixel::PixelIn;
use crate::stack::Stack;

/// Pixels per tile, for both engines (a multiple of the vector lanes): 64 pixels x 48
/// lights x 4 planes of f32 is 48 kB, about L1 + a bit.
pub const TILE_PX: usize = 64;

/// Geometry for near lights: where each pixel's surface point is.
#[derive(Debug, Clone, Copy)]
pub struct NearGeometry<'a> {
    /// Light positions, camera frame, pixel units (x = col, y = -row, z up to the camera).
    pub positions: &'a [Vec3],
    /// Surface height per pixel (same units), row-major.
    pub depth: &'a [f32],
    /// The point where the lights' stated intensities hold: the image centre on z = 0.
    pub reference: Vec3,
}

/// Reusable tile buffers.
#[derive(Debug, Clone)]
pub struct Tile {
    kp: usize,
    len: usize,
    rgb: [Vec<f32>; 3],
    usable: Vec<f32>,
    real: Vec<f32>,
    /// Per-pixel light directions, filled only for near lights.
    dir: [Vec<f32>; 3],
}

impl Tile {
    pub fn new(lights: usize) -> Self {
        let kp = padded(lights);
        let plane = vec![0.0f32; kp * TILE_PX];
        let mut real = vec![0.0; kp];
        real[..lights].fill(1.0);
        Self {
            kp,
            len: 0,
            rgb: [plane.clone(), plane.clone(), plane.clone()],
            usable: plane.clone(),
            real,
            dir: [plane.clone(), plane.clone(), plane],
        }
    }

    /// Gather pixels `i0 .. i0 + n` (one row, `n ≤ TILE_PX`): samples times 1/intensity,
    /// clipped samples (any channel at `clip` or above) marked unusable.
    pub fn gather(&mut self, stack: &Stack, rows: &LightRows, i0: usize, n: usize, clip: u16) {
        debug_assert!(n <= TILE_PX);
        self.len = n;
        let kp = self.kp;
        for p in 0..n {
            let o = p * kp;
            for c in 0..3 {
                self.rgb[c][o + rows.len()..o + kp].fill(0.0);
            }
            self.usable[o + rows.len()..o + kp].fill(0.0);
        }
        let [r, g, b] = &mut self.rgb;
        for (j, &f) in rows.frame.iter().enumerate() {
            let img = &stack.frames[f].image;
            let inv = rows.inv_rgb[j];
            if img.channels == 3 {
                let src = &img.data[i0 * 3..(i0 + n) * 3];
                for (p, px) in src.chunks_exact(3).enumerate() {
                    let o = p * kp + j;
                    r[o] = f32::from(px[0]) * inv[0];
                    g[o] = f32::from(px[1]) * inv[1];
                    b[o] = f32::from(px[2]) * inv[2];
                    let m = px[0].max(px[1]).max(px[2]);
                    self.usable[o] = if m >= clip { 0.0 } else { 1.0 };
                }
            } else {
                let src = &img.data[i0..i0 + n];
                for (p, &v) in src.iter().enumerate() {
                    let o = p * kp + j;
                    let s = f32::from(v);
                    r[o] = s * inv[0];
                    g[o] = s * inv[1];
                    b[o] = s * inv[2];
                    self.usable[o] = if v >= clip { 0.0 } else { 1.0 };
                }
            }
        }
    }

    /// After [`Tile::gather`] for near lights: per-pixel directions towards each light
    /// from the pixel's surface point, and samples scaled by r²/r₀² so that they read as
    /// if every light were as strong as at the reference point (inverse-square fall-off).
    pub fn apply_near(&mut self, geo: &NearGeometry<'_>, width: usize, i0: usize) {
        let kp = self.kp;
        for p in 0..self.len {
            let i = i0 + p;
            let (col, row) = (i % width, i / width);
            let x: Vec3 = [col as f64 + 0.5, -(row as f64 + 0.5), f64::from(geo.depth[i])];
            let o = p * kp;
            for (j, &pos) in geo.positions.iter().enumerate() {
                let d = geom::sub(pos, x);
                let r2 = geom::dot(d, d).max(1e-9);
                let r0 = geom::sub(pos, geo.reference);
                let gain = (r2 / geom::dot(r0, r0).max(1e-9)) as f32;
                let inv_r = 1.0 / r2.sqrt();
                self.dir[0][o + j] = (d[0] * inv_r) as f32;
                self.dir[1][o + j] = (d[1] * inv_r) as f32;
                self.dir[2][o + j] = (d[2] * inv_r) as f32;
                for c in 0..3 {
                    self.rgb[c][o + j] *= gain;
                }
            }
        }
    }

    /// Pixel `p` of the tile, with `dirs` for distant lights or its own for near lights.
    pub fn pixel<'a>(&'a self, p: usize, shared: Option<Dirs<'a>>) -> PixelIn<'a> {
        let kp = self.kp;
        let r = p * kp..(p + 1) * kp;
        let dirs = shared.unwrap_or(Dirs {
            x: &self.dir[0][r.clone()],
            y: &self.dir[1][r.clone()],
            z: &self.dir[2][r.clone()],
        });
        PixelIn {
            dirs,
            rgb: [
                &self.rgb[0][r.clone()],
                &self.rgb[1][r.clone()],
                &self.rgb[2][r.clone()],
            ],
            usable: &self.usable[r],
            real: &self.real,
        }
    }
}
