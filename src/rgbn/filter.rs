//! Foreshortening-corrected filtering of normal maps (Toler-Franklin et al. 2007, §3.1).
//!
//! Averaging unit normals directly over-weights the steep parts of a surface (they cover
//! few pixels but swing the normal a lot) and shrinks the result. Instead we filter the
//! depth gradient `(p, q) = (-n_x/n_z, -n_y/n_z)`: a linear filter on `(p, q)` is the same
//! filter applied to the (unknown) height field, so the result stays integrable and
//! smoothing a sphere gives a (slightly blunter) sphere, not a flattened disc. Near
//! silhouettes `n_z → 0` and `(p, q)` explodes, so `n_z` is clamped to `nz_min` first.

use rayon::prelude::*;

use super::plane::{smooth_weighted, Plane, Smoothed};
use super::Rgbn;

/// Default lower clamp on `n_z` before dividing: a slope of at most ~84°, so one grazing
/// pixel at the rim cannot outweigh a hundred frontal ones.
pub const NZ_MIN: f32 = 0.1;

/// The depth gradient `(p, q)` of a normal map, in depth units per pixel, y up.
#[derive(Debug, Clone)]
pub struct Gradient {
    /// ∂z/∂x (x to the right).
    pub p: Plane,
    /// ∂z/∂y (y up, i.e. minus the derivative along rows).
    pub q: Plane,
    /// 1 inside the mask, 0 outside; the normalised-convolution weight.
    pub weight: Plane,
}

/// `(p, q)` from a camera-frame unit normal, with `n_z` clamped to `nz_min`.
#[inline]
pub fn gradient_of_normal(n: [f32; 3], nz_min: f32) -> (f32, f32) {
    let nz = if n[2].is_finite() { n[2].max(nz_min) } else { nz_min };
    let px = if n[0].is_finite() { -n[0] / nz } else { 0.0 };
    let py = if n[1].is_finite() { -n[1] / nz } else { 0.0 };
    (px, py)
}

/// The unit normal of a surface with depth gradient `(p, q)`.
#[inline]
pub fn normal_of_gradient(p: f32, q: f32) -> [f32; 3] {
    let p = if p.is_finite() { p } else { 0.0 };
    let q = if q.is_finite() { q } else { 0.0 };
    let inv = 1.0 / (1.0 + p * p + q * q).sqrt();
    [-p * inv, -q * inv, inv]
}

impl Gradient {
    pub fn from_rgbn(rgbn: &Rgbn, nz_min: f32) -> Self {
        Self::from_normals(rgbn.width, rgbn.height, &rgbn.normal, &rgbn.mask, nz_min)
    }

    pub fn from_normals(width: usize, height: usize, normal_cam: &[[f32; 3]], mask: &[bool], nz_min: f32) -> Self {
        let g = |i: usize| {
            if mask[i] {
                gradient_of_normal(normal_cam[i], nz_min)
            } else {
                (0.0, 0.0)
            }
        };
        let (p, q): (Vec<f32>, Vec<f32>) = (0..width * height).into_par_iter().map(g).unzip();
        let plane = |data| Plane { width, height, data };
        Self {
            p: plane(p),
            q: plane(q),
            weight: mask_plane(width, height, mask),
        }
    }

    pub fn width(&self) -> usize {
        self.p.width
    }

    pub fn height(&self) -> usize {
        self.p.height
    }

    /// Unit normals, zero outside the mask (`mask` is the full-resolution mask).
    pub fn normals(&self, mask: &[bool]) -> Vec<[f32; 3]> {
        (0..self.p.data.len())
            .into_par_iter()
            .map(|i| {
                if mask[i] {
                    normal_of_gradient(self.p.data[i], self.q.data[i])
                } else {
                    [0.0; 3]
                }
            })
            .collect()
    }

    /// The foreshortening-corrected Gaussian at σ (pixels), kept at the decimated
    /// resolution the pyramid chose (channels `p`, `q`).
    pub fn smooth(&self, sigma_px: f32) -> Smoothed {
        smooth_weighted(&[self.p.clone(), self.q.clone()], &self.weight, sigma_px)
    }

    /// The foreshortening-corrected Gaussian at σ, at full resolution.
    pub fn smooth_full(&self, sigma_px: f32) -> Gradient {
        self.full_of(&self.smooth(sigma_px))
    }

    /// A smoothing of this gradient ([`Gradient::smooth`]) at full resolution and zero
    /// outside its mask, for callers that need both the decimated and the full field.
    pub fn full_of(&self, s: &Smoothed) -> Gradient {
        let mut full = s.full(self.width(), self.height()).into_iter();
        let zero = || Plane::new(self.width(), self.height());
        let mut p = full.next().unwrap_or_else(zero);
        let mut q = full.next().unwrap_or_else(zero);
        p.data
            .par_iter_mut()
            .zip(q.data.par_iter_mut())
            .zip(self.weight.data.par_iter())
            .for_each(|((p, q), &w)| {
                if w <= 0.0 {
                    *p = 0.0;
                    *q = 0.0;
                }
            });
        Gradient {
            p,
            q,
            weight: self.weight.clone(),
        }
    }
}

/// 1.0 inside the mask, 0.0 outside.
pub fn mask_plane(width: usize, height: usize, mask: &[bool]) -> Plane {
    Plane::from_fn(width, height, |i| if mask[i] { 1.0 } else { 0.0 })
}

/// Normals smoothed by the foreshortening-corrected Gaussian at σ (pixels).
pub fn smooth_normals(rgbn: &Rgbn, sigma_px: f32) -> Vec<[f32; 3]> {
    Gradient::from_rgbn(rgbn, NZ_MIN)
        .smooth_full(sigma_px)
        .normals(&rgbn.mask)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rgbn::synthetic;

    #[test]
    fn gradient_round_trips_and_clamps() {
        let n = [0.3f32, -0.4, (1.0f32 - 0.25).sqrt()];
        let (p, q) = gradient_of_normal(n, NZ_MIN);
        let back = normal_of_gradient(p, q);
        for c in 0..3 {
            assert!((back[c] - n[c]).abs() < 1e-5);
        }
        let (p, _) = gradient_of_normal([1.0, 0.0, 0.0], NZ_MIN);
        assert!((p + 10.0).abs() < 1e-5);
        let (p, q) = gradient_of_normal([f32::NAN, 0.0, 0.0], NZ_MIN);
        assert!(p.is_finite() && q.is_finite());
    }

    #[test]
    fn smoothing_a_sphere_keeps_it_a_sphere_inside() {
        // A plain average of unit normals flattens a sphere towards the rim; the
        // gradient-domain filter keeps the normal within a fraction of a degree inside.
        let s = synthetic::sphere(128, 128, 50.0);
        let sm = smooth_normals(&s, 2.0);
        let (cx, cy) = (63.5f32, 63.5f32);
        let mut worst = 0.0f64;
        for row in 0..128 {
            for col in 0..128 {
                let (x, y) = (col as f32 - cx, cy - row as f32);
                if (x * x + y * y).sqrt() < 0.7 * 50.0 {
                    let i = row * 128 + col;
                    worst = worst.max(crate::geom::angle_deg_f32(sm[i], s.normal[i]));
                }
            }
        }
        assert!(worst < 0.5, "worst {worst}°");
    }
}
