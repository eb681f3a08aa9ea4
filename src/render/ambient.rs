//! Screen-space ambient occlusion (Lopez-Moreno et al. 2011, §5, eq. 5, after the
//! StarCraft II renderer), with the paper's attenuation corrected:
//!
//! * n seeded offsets in the unit ball, reflected per pixel by a unit vector from an 8×8
//!   tiled random texture and flipped into the normal's hemisphere, scaled by the radius;
//! * a sample `s = p + R·o` is buried by `e = (Z(s_x, s_y) − s_z)/R` (the depth map above
//!   the sample, in radii; the paper's `z − Z` has the sign backwards), and occludes by
//!   `occ(e) = 0` for `e < c`, else `min(1, a·e^b)` (the paper's power law is unbounded);
//!   depth that rises more than `range` radii above the pixel is a distant occluder and
//!   does not count;
//! * `V = 1 − Σ occ / n`, then a depth-aware (cross-bilateral, separable) Gaussian removes
//!   the 8×8 tile pattern without blurring across depth steps.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::canvas::{paint_masked, Canvas};
use super::Ctx;
use crate::rgbn::plane::Plane;

crate::style_params! {
    pub struct SsaoParams {
        /// Samples per pixel n.
        samples: usize = 16,
        /// Sampling radius R, pixels (0: 1% of the image diagonal, at least 3).
        radius_px: f32 = 0.0,
        /// Attenuation threshold c (radii): less buried samples do not occlude.
        c: f32 = 0.05,
        /// Attenuation gain a.
        a: f32 = 10.0,
        /// Attenuation exponent b.
        b: f32 = 2.0,
        /// Occluders higher than this many radii above the pixel do not count (0: no limit).
        range: f32 = 4.0,
        /// σ of the depth-aware blur, pixels (0: none).
        blur_sigma_px: f32 = 2.5,
        /// Normals for the hemisphere: ps (the solve's) or depth.
        normals: NormalSource = NormalSource::Ps,
        /// Seed of the offsets and of the 8×8 rotation texture.
        seed: u64 = 7,
    }
}

/// Which normals orient the sampling hemisphere.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NormalSource {
    /// The photometric-stereo normals of the RGBN image.
    Ps,
    /// Normals of the depth `Z'`.
    Depth,
}

impl std::str::FromStr for NormalSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "ps" => Ok(Self::Ps),
            "depth" => Ok(Self::Depth),
            _ => Err("expected ps or depth".into()),
        }
    }
}

impl std::fmt::Display for NormalSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Ps => "ps",
            Self::Depth => "depth",
        })
    }
}

impl SsaoParams {
    /// The sampling radius for an image of `width` × `height` pixels.
    pub fn radius_for(&self, width: usize, height: usize) -> f32 {
        if self.radius_px > 0.0 {
            self.radius_px
        } else {
            (0.01 * ((width * width + height * height) as f32).sqrt()).max(3.0)
        }
    }
}

/// The paper's attenuation, clamped: 0 below `c`, else `min(1, a·e^b)`.
#[inline]
pub fn occlusion(e: f32, c: f32, a: f32, b: f32) -> f32 {
    if e.is_nan() || e < c {
        return 0.0;
    }
    // Whole exponents (the paper's 2, 4, 8) by multiplication: powf is most of the cost
    // of a sample otherwise.
    let p = if b == b.round() && (0.0..=16.0).contains(&b) {
        e.powi(b as i32)
    } else {
        e.powf(b)
    };
    (a * p).clamp(0.0, 1.0)
}

/// The sampling pattern: `n` offsets in the unit ball (lengths spread towards the centre,
/// where occluders matter most) and 64 unit reflection vectors for the 8×8 tile.
#[derive(Debug, Clone)]
pub struct Kernel {
    pub offsets: Vec<[f32; 3]>,
    pub tile: [[f32; 3]; 64],
}

impl Kernel {
    pub fn new(samples: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x55a0);
        let unit = |rng: &mut ChaCha8Rng| loop {
            let v = [0, 1, 2].map(|_| rng.random_range(-1.0f32..1.0));
            let len2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
            if len2 > 1e-4 && len2 <= 1.0 {
                let len = len2.sqrt();
                break v.map(|c| c / len);
            }
        };
        let n = samples.max(1);
        let offsets = (0..n)
            .map(|k| {
                let t = (k as f32 + 0.5) / n as f32;
                let scale = 0.1 + 0.9 * t * t;
                unit(&mut rng).map(|c| c * scale)
            })
            .collect();
        let mut tile = [[0.0; 3]; 64];
        for t in tile.iter_mut() {
            *t = unit(&mut rng);
        }
        Self { offsets, tile }
    }

    /// Offset `k` at pixel (col, row): reflected by the tile's vector, flipped into the
    /// hemisphere of `n`.
    #[inline]
    pub fn offset(&self, k: usize, col: usize, row: usize, n: [f32; 3]) -> [f32; 3] {
        let o = self.offsets[k];
        let r = self.tile[(row & 7) * 8 + (col & 7)];
        let d = 2.0 * (o[0] * r[0] + o[1] * r[1] + o[2] * r[2]);
        let v = [o[0] - d * r[0], o[1] - d * r[1], o[2] - d * r[2]];
        if v[0] * n[0] + v[1] * n[1] + v[2] * n[2] < 0.0 {
            v.map(|c| -c)
        } else {
            v
        }
    }
}

/// Depth at the point a 3-D offset (x right, y up, pixels) from pixel (col, row) lands
/// on: bilinear over the neighbouring pixels inside the mask (so a tilted plane samples as
/// a plane and the background never drags the depth towards it); `None` outside the image
/// or the mask.
#[inline]
pub fn depth_at(z: &Plane, mask: &[bool], col: usize, row: usize, dx: f32, dy: f32) -> Option<f32> {
    let (w, h) = (z.width, z.height);
    let (x, y) = (col as f32 + dx, row as f32 - dy);
    if !(x > -0.5 && y > -0.5 && x < w as f32 - 0.5 && y < h as f32 - 0.5) {
        return None;
    }
    let (c0, r0) = (x.floor(), y.floor());
    let (fx, fy) = (x - c0, y - r0);
    let (mut s, mut sw) = (0.0f32, 0.0f32);
    for (dc, dr, wgt) in [
        (0, 0, (1.0 - fx) * (1.0 - fy)),
        (1, 0, fx * (1.0 - fy)),
        (0, 1, (1.0 - fx) * fy),
        (1, 1, fx * fy),
    ] {
        let (c, r) = (c0 as i64 + dc, r0 as i64 + dr);
        if c < 0 || r < 0 || c >= w as i64 || r >= h as i64 {
            continue;
        }
        let j = r as usize * w + c as usize;
        if mask[j] && wgt > 0.0 {
            s += wgt * z.data[j];
            sw += wgt;
        }
    }
    (sw > 1e-6).then(|| s / sw)
}

/// Unblurred ambient visibility V per pixel (1 outside the mask).
pub fn ambient_raw(z: &Plane, mask: &[bool], normals: &[[f32; 3]], p: &SsaoParams, radius: f32) -> Vec<f32> {
    let (w, h) = (z.width, z.height);
    let kernel = Kernel::new(p.samples, p.seed);
    let n = kernel.offsets.len();
    let range = if p.range > 0.0 { p.range * radius } else { f32::INFINITY };
    (0..w * h)
        .into_par_iter()
        .map(|i| {
            if !mask[i] {
                return 1.0;
            }
            let (col, row) = (i % w, i / w);
            let zp = z.data[i];
            let mut occ = 0.0f32;
            for k in 0..n {
                let o = kernel.offset(k, col, row, normals[i]);
                let Some(zs) = depth_at(z, mask, col, row, radius * o[0], radius * o[1]) else {
                    continue;
                };
                if zs - zp > range {
                    continue;
                }
                let e = (zs - (zp + radius * o[2])) / radius;
                occ += occlusion(e, p.c, p.a, p.b);
            }
            let v = 1.0 - occ / n as f32;
            if v.is_finite() {
                v.clamp(0.0, 1.0)
            } else {
                1.0
            }
        })
        .collect()
}

/// A separable Gaussian of `v` inside `mask` (taps to 2σ), each tap also weighted by how
/// close its depth is to the centre's, `1/(1 + (Δz/σ_z)²)²` (a rational fall-off: an
/// exponential per tap is most of the blur's cost), so that steps in depth stay sharp.
pub fn depth_aware_blur(v: &[f32], z: &Plane, mask: &[bool], sigma_px: f32, sigma_z: f32) -> Vec<f32> {
    if sigma_px <= 0.0 || !sigma_px.is_finite() {
        return v.to_vec();
    }
    let (w, h) = (z.width, z.height);
    let r = (2.0 * sigma_px).ceil() as i64;
    let taps: Vec<f32> = (-r..=r).map(|d| (-0.5 * (d as f32 / sigma_px).powi(2)).exp()).collect();
    let inv_z = 1.0 / (sigma_z.max(1e-3) * sigma_z.max(1e-3));
    let pass = |src: &[f32], horizontal: bool| -> Vec<f32> {
        (0..w * h)
            .into_par_iter()
            .map(|i| {
                if !mask[i] {
                    return src[i];
                }
                let (col, row) = ((i % w) as i64, (i / w) as i64);
                let (mut s, mut sw) = (0.0f32, 0.0f32);
                for (t, &g) in taps.iter().enumerate() {
                    let d = t as i64 - r;
                    let (c, rr) = if horizontal { (col + d, row) } else { (col, row + d) };
                    if c < 0 || rr < 0 || c >= w as i64 || rr >= h as i64 {
                        continue;
                    }
                    let j = rr as usize * w + c as usize;
                    if !mask[j] {
                        continue;
                    }
                    let dz = z.data[j] - z.data[i];
                    let u = 1.0 + dz * dz * inv_z;
                    let wgt = g / (u * u);
                    s += wgt * src[j];
                    sw += wgt;
                }
                if sw > 0.0 {
                    s / sw
                } else {
                    src[i]
                }
            })
            .collect()
    };
    pass(&pass(v, true), false)
}

/// Ambient visibility of the depth-lit scene, blurred.
pub fn ambient_visibility(ctx: &Ctx<'_>, p: &SsaoParams) -> Vec<f32> {
    let rgbn = ctx.rgbn;
    let z = ctx.depth_px();
    let normals = match p.normals {
        NormalSource::Ps => &rgbn.normal[..],
        NormalSource::Depth => ctx.depth_normals(),
    };
    let radius = p.radius_for(rgbn.width, rgbn.height);
    let raw = ambient_raw(z, &rgbn.mask, normals, p, radius);
    depth_aware_blur(&raw, z, &rgbn.mask, p.blur_sigma_px, 0.25 * radius)
}

/// The SSAO style: V in grey on the paper.
pub fn ssao(ctx: &Ctx<'_>, p: &SsaoParams) -> Canvas {
    let v = ambient_visibility(ctx, p);
    let paper = ctx.paper;
    paint_masked(ctx.rgbn, paper, |i| paper.map(|c| c * v[i]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn attenuation_follows_the_table() {
        for (e, want) in [
            (0.04, 0.0),
            (0.1, 0.1),
            (0.2, 0.4),
            (0.3, 0.9),
            (0.4, 1.0),
            (-2.0, 0.0),
            (50.0, 1.0),
        ] {
            let got = occlusion(e, 0.05, 10.0, 2.0);
            assert!((got - want).abs() < 1e-5, "occ({e}) = {got}");
        }
        assert_eq!(occlusion(f32::NAN, 0.05, 10.0, 2.0), 0.0);
    }

    fn flat(w: usize, h: usize, f: impl Fn(usize, usize) -> f32 + Sync + Send) -> (Plane, Vec<[f32; 3]>) {
        let z = Plane::from_fn(w, h, |i| f(i % w, i / w));
        let n = crate::render::scene_depth::normals_of_depth(&z, &vec![true; w * h]);
        (z, n)
    }

    #[test]
    fn a_flat_plane_is_unoccluded() {
        let (w, h) = (48, 40);
        let (z, n) = flat(w, h, |_, _| 3.5);
        let mask = vec![true; w * h];
        let v = ambient_raw(&z, &mask, &n, &SsaoParams::default(), 5.0);
        assert!(v.iter().all(|&x| (x - 1.0).abs() <= 1e-6));
        let b = depth_aware_blur(&v, &z, &mask, 2.5, 1.0);
        assert!(b.iter().all(|&x| (x - 1.0).abs() <= 1e-6));
    }

    /// A V-groove along y with walls of slope `s`: V at the bottom, on the slope, on the crest.
    fn groove(s: f32) -> (f32, f32, f32) {
        let (w, h) = (96, 48);
        let half = 20.0;
        let (z, n) = flat(w, h, |c, _| s * (c as f32 - 48.0).abs().min(half));
        let mask = vec![true; w * h];
        let p = SsaoParams::default();
        let v = ambient_raw(&z, &mask, &n, &p, 6.0);
        let v = depth_aware_blur(&v, &z, &mask, p.blur_sigma_px, 1.5);
        let mean_col = |c: usize| (8..40).map(|r| v[r * w + c]).sum::<f32>() / 32.0;
        (mean_col(48), mean_col(53), mean_col(88))
    }

    #[test]
    fn a_v_groove_is_darkest_at_the_bottom_and_darker_as_it_deepens() {
        let mut last = f32::INFINITY;
        for s in [0.2f32, 0.4, 0.6, 0.9, 1.3] {
            let (bottom, slope, crest) = groove(s);
            assert!(bottom < slope && slope < crest, "slope {s}: {bottom} {slope} {crest}");
            assert!((crest - 1.0).abs() < 1e-6, "slope {s}: crest {crest}");
            assert!(bottom < last, "slope {s}: bottom {bottom} after {last}");
            last = bottom;
        }
    }

    #[test]
    fn the_blur_removes_the_tile_pattern_and_keeps_steps() {
        // A tilted plane: raw V is noisy with the 8×8 tile; blurred it is smooth.
        let (w, h) = (96, 96);
        let (z, n) = flat(w, h, |c, r| 0.3 * c as f32 + 0.2 * r as f32);
        let mask = vec![true; w * h];
        let p = SsaoParams::default();
        let raw = ambient_raw(&z, &mask, &n, &p, 6.0);
        let v = depth_aware_blur(&raw, &z, &mask, p.blur_sigma_px, 1.5);
        let inner: Vec<f32> = (0..w * h)
            .filter(|&i| (12..84).contains(&(i % w)) && (12..84).contains(&(i / w)))
            .map(|i| v[i])
            .collect();
        let mean = inner.iter().sum::<f32>() / inner.len() as f32;
        let sd = (inner.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / inner.len() as f32).sqrt();
        assert!(sd <= 0.02, "std {sd}");
        // Across a step the blur does not mix the two sides.
        let (z2, _) = flat(w, h, |c, _| if c < 48 { 0.0 } else { 30.0 });
        let half: Vec<f32> = (0..w * h).map(|i| if i % w < 48 { 0.2 } else { 1.0 }).collect();
        let b = depth_aware_blur(&half, &z2, &mask, 2.5, 1.5);
        assert!((b[40 * w + 47] - 0.2).abs() < 1e-4 && (b[40 * w + 48] - 1.0).abs() < 1e-4);
    }

    #[test]
    fn the_kernel_is_seeded() {
        let (a, b) = (Kernel::new(16, 3), Kernel::new(16, 3));
        assert_eq!(a.offsets, b.offsets);
        assert_ne!(a.offsets, Kernel::new(16, 4).offsets);
    }
}
