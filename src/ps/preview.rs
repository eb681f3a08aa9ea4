//! Live preview during capture: a least-squares normal map that is updated as each frame
//! arrives, so the operator sees normals form while the dome is still firing.
//!
//! Per pixel it keeps the normal equations LᵀL (6 numbers) and Lᵀb for each colour
//! channel (9 numbers): adding a frame is one pass over it, and a normal map can be
//! produced at any time from the sums alone. Least squares is linear, so the order of
//! frames does not matter and the result after the last frame equals a batch solve over
//! the same samples. Clipped samples and samples at the shadow floor are left out (a
//! fixed floor: the albedo is not known while frames arrive).

use std::path::Path;

use rayon::prelude::*;

use crate::geom;
use crate::ps::pixel::kernel::LUMA;
use crate::rgbn::{png_out, Rgbn};
use crate::stack::Image16;
use crate::stack::Light;
use crate::{Error, Result};

/// Samples darker than this fraction of full scale (after dividing by the light's
/// intensity) are taken as shadow and not accumulated.
pub const PREVIEW_FLOOR: f32 = 0.01;

/// Running per-pixel least squares over the frames seen so far.
#[derive(Debug, Clone)]
pub struct IncrementalLs {
    pub width: usize,
    pub height: usize,
    white_level: u16,
    ata: Vec<[f32; 6]>,
    atb: Vec<[[f32; 3]; 3]>,
    count: Vec<u16>,
    frames: usize,
}

impl IncrementalLs {
    pub fn new(width: usize, height: usize, white_level: u16) -> Self {
        let n = width * height;
        Self {
            width,
            height,
            white_level: white_level.max(1),
            ata: vec![[0.0; 6]; n],
            atb: vec![[[0.0; 3]; 3]; n],
            count: vec![0; n],
            frames: 0,
        }
    }

    /// Frames accumulated so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Accumulate one frame (dark-subtracted, native depth) taken under `light`.
    pub fn add_frame(&mut self, img: &Image16, light: &Light) -> Result<()> {
        if img.width != self.width || img.height != self.height {
            return Err(Error::Invalid(format!(
                "preview is {}x{} but frame {} is {}x{}",
                self.width, self.height, light.file, img.width, img.height
            )));
        }
        let Some(d) = geom::normalize(light.direction) else {
            return Err(Error::Invalid(format!("light {} has no direction", light.id)));
        };
        if light.intensity.iter().any(|v| !v.is_finite() || *v <= 0.0) {
            return Err(Error::Invalid(format!("light {} has an invalid intensity", light.id)));
        }
        let white = f64::from(self.white_level);
        let inv = light.intensity.map(|e| (1.0 / (e * white)) as f32);
        let l = [d[0] as f32, d[1] as f32, d[2] as f32];
        let ll = [
            l[0] * l[0],
            l[0] * l[1],
            l[0] * l[2],
            l[1] * l[1],
            l[1] * l[2],
            l[2] * l[2],
        ];
        let clip = (f32::from(self.white_level) * 0.98) as u16;
        let w = self.width;
        self.ata
            .par_chunks_mut(w)
            .zip(self.atb.par_chunks_mut(w))
            .zip(self.count.par_chunks_mut(w))
            .enumerate()
            .for_each(|(row, ((ata, atb), count))| {
                for col in 0..w {
                    let i = row * w + col;
                    let p = img.rgb(i);
                    if p.iter().any(|&s| s >= clip) {
                        continue;
                    }
                    let rgb = [
                        f32::from(p[0]) * inv[0],
                        f32::from(p[1]) * inv[1],
                        f32::from(p[2]) * inv[2],
                    ];
                    let g = LUMA[0] * rgb[0] + LUMA[1] * rgb[1] + LUMA[2] * rgb[2];
                    if g <= PREVIEW_FLOOR {
                        continue;
                    }
                    for (a, v) in ata[col].iter_mut().zip(ll) {
                        *a += v;
                    }
                    for c in 0..3 {
                        for a in 0..3 {
                            atb[col][c][a] += rgb[c] * l[a];
                        }
                    }
                    count[col] = count[col].saturating_add(1);
                }
            });
        self.frames += 1;
        Ok(())
    }

    /// The normal map so far: pixels with at least 3 accumulated samples and a
    /// well-conditioned system are solved; colour albedo is the length of each channel's
    /// solution along the grey normal.
    pub fn rgbn(&self) -> Rgbn {
        let mut out = Rgbn::empty(self.width, self.height);
        let w = self.width;
        out.normal
            .par_chunks_mut(w)
            .zip(out.albedo.par_chunks_mut(w))
            .zip(out.mask.par_chunks_mut(w))
            .zip(out.inliers.par_chunks_mut(w))
            .zip(out.confidence.par_chunks_mut(w))
            .enumerate()
            .for_each(|(row, ((((normal, albedo), mask), inl), conf))| {
                for col in 0..w {
                    let i = row * w + col;
                    if self.count[i] < 3 {
                        continue;
                    }
                    let a = self.ata[i].map(f64::from);
                    let m = [[a[0], a[1], a[2]], [a[1], a[3], a[4]], [a[2], a[4], a[5]]];
                    let Some(inv) = geom::invert3(m) else { continue };
                    let solve = |b: [f32; 3]| {
                        let b = b.map(f64::from);
                        [geom::dot(inv[0], b), geom::dot(inv[1], b), geom::dot(inv[2], b)]
                    };
                    let bc = self.atb[i].map(solve);
                    let grey = [0, 1, 2].map(|a| {
                        f64::from(LUMA[0]) * bc[0][a] + f64::from(LUMA[1]) * bc[1][a] + f64::from(LUMA[2]) * bc[2][a]
                    });
                    let Some(n) = geom::normalize(grey) else { continue };
                    normal[col] = [n[0] as f32, n[1] as f32, n[2] as f32];
                    albedo[col] = bc.map(|b| geom::dot(b, n).max(0.0) as f32);
                    mask[col] = true;
                    inl[col] = self.count[i];
                    conf[col] = (f32::from(self.count[i]) / 6.0).min(1.0);
                }
            });
        out
    }

    /// Write the current normal map as `normals.png` (16-bit, n·0.5+0.5).
    pub fn write_png(&self, path: &Path) -> Result<()> {
        png_out::write_normals_png(path, &self.rgbn())
    }
}

#[cfg(test)]
mod tests {
    use crate::ps::preview::*;
    use crate::sim::lights::dome_directions;
    use crate::stack::LightSource;

    #[test]
    fn converges_to_the_true_normal_as_frames_arrive() {
        let (w, h) = (3, 2);
        let n = geom::normalize([0.3, -0.2, 0.9]).unwrap();
        let mut p = IncrementalLs::new(w, h, 65535);
        for (k, d) in dome_directions(8, 10.0, 50.0).iter().enumerate() {
            let shade = (0.6 * geom::dot(n, *d)).max(0.0);
            let mut img = Image16::new(w, h, 3);
            for v in img.data.iter_mut() {
                *v = (shade * 65535.0).round() as u16;
            }
            let light = Light {
                id: k,
                file: format!("{k}.png"),
                direction: *d,
                intensity: [1.0; 3],
                position: None,
                confidence: 1.0,
                source: LightSource::Sim,
                diagnostics: None,
            };
            p.add_frame(&img, &light).unwrap();
            let r = p.rgbn();
            assert_eq!(r.mask[0], k >= 2, "after {} frames", k + 1);
            if k >= 2 {
                let e = geom::angle_deg_f32(r.normal[4], [n[0] as f32, n[1] as f32, n[2] as f32]);
                assert!(e < 0.05, "{e}° after {} frames", k + 1);
                assert!((r.albedo[4][1] - 0.6).abs() < 1e-3);
            }
        }
        assert_eq!(p.frames(), 8);
    }
}
