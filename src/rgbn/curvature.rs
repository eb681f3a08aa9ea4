//! Curvature of the surface seen in a normal map, at any scale.
//!
//! The surface is a height field over the image plane, so the image axes parametrise
//! it. With `(p, q)` the depth gradient, the foreshortening-corrected tangents (the
//! paper's eq. 8) are `t_x = (1, 0, -n_x/n_z) = (1, 0, p)` and `t_y = (0, 1, q)`. Then
//! * first fundamental form `I = [[t_x·t_x, t_x·t_y], [t_y·t_x, t_y·t_y]]`,
//! * second fundamental form `II_ij = ∂_i n · t_j` (symmetrised), from finite
//!   differences of the normal field along the image axes,
//! * principal curvatures and directions from `II v = κ I v`; directions `v` are image
//!   plane vectors (x right, y up) because the parameter space is the image plane.
//!
//! **Sign convention: convex is positive.** Normals point towards the camera, so a bump
//! towards the viewer (a sphere's cap) has κ1, κ2, H > 0 and a dent has them < 0.
//! Curvatures are in 1/pixel (full-resolution pixels at every scale).
//!
//! Radial curvature is stored as `κ_r sin²θ` (rtsc's `kr`), θ the angle between normal and
//! view direction: it equals `II(w, w)` for `w = -n_z (n_x, n_y)`, the image of the view
//! vector's tangential part, and stays finite (and zero) where `n ∥ v`, where κ_r itself is
//! undefined. It has the same zero set as κ_r, which is what suggestive contours need.

use rayon::prelude::*;

use super::filter::normal_of_gradient;
use super::plane::{upsample, Plane, Smoothed};
use super::pyramid::ScaleSpace;

/// Curvature planes at one scale, on a grid of spacing `factor` full-resolution pixels.
#[derive(Debug, Clone)]
pub struct CurvatureField {
    pub width: usize,
    pub height: usize,
    pub factor: usize,
    /// 1 where the level had data, fading to 0 outside the mask.
    pub weight: Plane,
    /// Mean curvature H = (κ1 + κ2)/2.
    pub mean: Plane,
    /// Gaussian curvature K = κ1 κ2.
    pub gauss: Plane,
    /// Larger principal curvature κ1 ≥ κ2.
    pub k1: Plane,
    pub k2: Plane,
    /// Image-plane unit direction of κ1 (x right, y up); κ2's is perpendicular in the
    /// tangent plane, whose image is `(-e1y, e1x)` only for frontal patches, so both
    /// are kept.
    pub e1x: Plane,
    pub e1y: Plane,
    pub e2x: Plane,
    pub e2y: Plane,
    /// κ_r sin²θ (see the module docs).
    pub radial: Plane,
}

/// The per-pixel result of the 2×2 analysis.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Local {
    pub mean: f32,
    pub gauss: f32,
    pub k1: f32,
    pub k2: f32,
    pub e1: [f32; 2],
    pub e2: [f32; 2],
    pub radial: f32,
}

/// Curvatures from the depth gradient `(p, q)`, the fundamental forms' raw material:
/// `dn_dx`, `dn_dy` are derivatives of the unit normal along image x (right) and y (up).
pub fn local_from_derivatives(p: f32, q: f32, dn_dx: [f32; 3], dn_dy: [f32; 3]) -> Local {
    let tx = [1.0, 0.0, p];
    let ty = [0.0, 1.0, q];
    let dot = |a: [f32; 3], b: [f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let (e, f, g) = (dot(tx, tx), dot(tx, ty), dot(ty, ty));
    let l = dot(dn_dx, tx);
    let m = 0.5 * (dot(dn_dx, ty) + dot(dn_dy, tx));
    let n = dot(dn_dy, ty);
    let det_i = (e * g - f * f).max(1e-12);
    let mean = (e * n + g * l - 2.0 * f * m) / (2.0 * det_i);
    let gauss = (l * n - m * m) / det_i;
    let disc = (mean * mean - gauss).max(0.0).sqrt();
    let (k1, k2) = (mean + disc, mean - disc);
    let dir = |k: f32| -> [f32; 2] {
        let a = [-(m - k * f), l - k * e];
        let b = [-(n - k * g), m - k * f];
        let v = if a[0] * a[0] + a[1] * a[1] >= b[0] * b[0] + b[1] * b[1] {
            a
        } else {
            b
        };
        let len = (v[0] * v[0] + v[1] * v[1]).sqrt();
        if len > 1e-12 && len.is_finite() {
            [v[0] / len, v[1] / len]
        } else {
            [1.0, 0.0]
        }
    };
    let e1 = dir(k1);
    // For an umbilic both rows vanish; pick the tangent-plane perpendicular instead.
    let e2 = if disc > 1e-9 {
        dir(k2)
    } else {
        perpendicular_in_metric(e1, e, f, g)
    };
    let nrm = normal_of_gradient(p, q);
    let w = [-nrm[2] * nrm[0], -nrm[2] * nrm[1]];
    let radial = l * w[0] * w[0] + 2.0 * m * w[0] * w[1] + n * w[1] * w[1];
    let fin = |v: f32| if v.is_finite() { v } else { 0.0 };
    Local {
        mean: fin(mean),
        gauss: fin(gauss),
        k1: fin(k1),
        k2: fin(k2),
        e1,
        e2,
        radial: fin(radial),
    }
}

/// The mean curvature of [`local_from_derivatives`] alone.
pub fn mean_from_derivatives(p: f32, q: f32, dn_dx: [f32; 3], dn_dy: [f32; 3]) -> f32 {
    let tx = [1.0, 0.0, p];
    let ty = [0.0, 1.0, q];
    let dot = |a: [f32; 3], b: [f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let (e, f, g) = (dot(tx, tx), dot(tx, ty), dot(ty, ty));
    let l = dot(dn_dx, tx);
    let m = 0.5 * (dot(dn_dx, ty) + dot(dn_dy, tx));
    let n = dot(dn_dy, ty);
    let det_i = (e * g - f * f).max(1e-12);
    let mean = (e * n + g * l - 2.0 * f * m) / (2.0 * det_i);
    if mean.is_finite() {
        mean
    } else {
        0.0
    }
}

/// The image-plane direction whose 3-D tangent is perpendicular to that of `v`.
fn perpendicular_in_metric(v: [f32; 2], e: f32, f: f32, g: f32) -> [f32; 2] {
    // I(v, u) = 0  ⇒  u ∝ (-(f v0 + g v1), e v0 + f v1).
    let u = [-(f * v[0] + g * v[1]), e * v[0] + f * v[1]];
    let len = (u[0] * u[0] + u[1] * u[1]).sqrt();
    if len > 1e-12 {
        [u[0] / len, u[1] / len]
    } else {
        [-v[1], v[0]]
    }
}

/// The unit vector at half the angle of `(c, s)`: `(cos θ/2, sin θ/2)` for
/// `θ = atan2(s, c)`, so cos θ/2 ≥ 0, from the half-angle identities instead of
/// atan2, cos and sin (three transcendental calls per full-resolution pixel).
#[inline]
fn half_angle(c: f32, s: f32) -> [f32; 2] {
    let r = (c * c + s * s).sqrt();
    if !(r > 1e-30 && r.is_finite()) {
        return [1.0, 0.0];
    }
    let cos = c / r;
    let x = (0.5 * (1.0 + cos)).max(0.0).sqrt();
    let y = (0.5 * (1.0 - cos)).max(0.0).sqrt();
    [x, if s < 0.0 { -y } else { y }]
}

/// Minimum level weight for a grid point to take part in finite differences.
const VALID: f32 = 0.05;

impl CurvatureField {
    /// Curvature of one smoothed level (`channels` = p, q). Each row's results go
    /// straight into the nine planes; a full-resolution image of [`Local`]s would be
    /// 36 bytes a pixel of fresh memory written, read and freed again.
    pub fn from_smoothed(s: &Smoothed) -> Self {
        let (w, h) = (s.weight.width, s.weight.height);
        let mut planes: [Vec<f32>; 9] = std::array::from_fn(|_| vec![0.0; w * h]);
        {
            let mut chunks: Vec<_> = planes.iter_mut().map(|p| p.chunks_mut(w.max(1))).collect();
            let rows: Vec<[&mut [f32]; 9]> = (0..if w == 0 { 0 } else { h })
                .map(|_| std::array::from_fn(|k| chunks[k].next().expect("a row of every plane")))
                .collect();
            Self::per_point(s, local_from_derivatives, rows, |row, x, l: Local| {
                let v = [
                    l.mean, l.gauss, l.k1, l.k2, l.e1[0], l.e1[1], l.e2[0], l.e2[1], l.radial,
                ];
                for (r, v) in row.iter_mut().zip(v) {
                    r[x] = v;
                }
            });
        }
        let [mean, gauss, k1, k2, e1x, e1y, e2x, e2y, radial] = planes.map(|data| Plane {
            width: w,
            height: h,
            data,
        });
        Self {
            width: w,
            height: h,
            factor: s.factor,
            weight: s.weight.clone(),
            mean,
            gauss,
            k1,
            k2,
            e1x,
            e1y,
            e2x,
            e2y,
            radial,
        }
    }

    /// Only the mean curvature of one smoothed level (the same values as
    /// `from_smoothed(s).mean`, without the principal directions), on the level's grid.
    pub fn mean_of_smoothed(s: &Smoothed) -> Plane {
        let (w, h) = (s.weight.width, s.weight.height);
        let mut data = vec![0.0f32; w * h];
        let rows: Vec<&mut [f32]> = data.chunks_mut(w.max(1)).collect();
        Self::per_point(s, mean_from_derivatives, rows, |row, x, v| row[x] = v);
        Plane {
            width: w,
            height: h,
            data,
        }
    }

    /// `put(rows[y], x, f(p, q, ∂n/∂x, ∂n/∂y))` at every grid point with data (the
    /// rows start zeroed, and points without data are left so). The unit normals are
    /// computed once per point (each is used by up to five differences), and a point's
    /// validity travels with its normal.
    fn per_point<T, R: Send>(
        s: &Smoothed,
        f: impl Fn(f32, f32, [f32; 3], [f32; 3]) -> T + Sync,
        rows: Vec<R>,
        put: impl Fn(&mut R, usize, T) + Sync,
    ) {
        let (w, h) = (s.weight.width, s.weight.height);
        let (p, q) = (&s.channels[0], &s.channels[1]);
        let spacing = s.factor as f32;
        let normals: Vec<Option<[f32; 3]>> = (0..w * h)
            .into_par_iter()
            .map(|i| (s.weight.data[i] > VALID).then(|| normal_of_gradient(p.data[i], q.data[i])))
            .collect();
        rows.into_par_iter().enumerate().for_each(|(y, mut row)| {
            for x in 0..w {
                let i = y * w + x;
                let Some(c) = normals[i] else {
                    continue;
                };
                // Central difference, one-sided at mask and image edges.
                let diff = |a: Option<[f32; 3]>, b: Option<[f32; 3]>| -> [f32; 3] {
                    match (a, b) {
                        (Some(na), Some(nb)) => [0, 1, 2].map(|k| (na[k] - nb[k]) / (2.0 * spacing)),
                        (Some(na), None) => [0, 1, 2].map(|k| (na[k] - c[k]) / spacing),
                        (None, Some(nb)) => [0, 1, 2].map(|k| (c[k] - nb[k]) / spacing),
                        (None, None) => [0.0; 3],
                    }
                };
                let right = if x + 1 < w { normals[i + 1] } else { None };
                let left = if x > 0 { normals[i - 1] } else { None };
                let up = if y > 0 { normals[i - w] } else { None };
                let down = if y + 1 < h { normals[i + w] } else { None };
                let dn_dx = diff(right, left);
                // y is up: the derivative along y is minus the one along rows.
                let dn_dy = diff(up, down);
                put(&mut row, x, f(p.data[i], q.data[i], dn_dx, dn_dy));
            }
        });
    }

    /// Curvature at level `level` of a scale space.
    pub fn at_level(ss: &ScaleSpace, level: usize) -> Self {
        Self::from_smoothed(&ss.levels[level].smoothed)
    }

    /// The same field at full resolution `width × height`. Principal directions are line
    /// fields (v ≡ -v), so they are interpolated through the doubled angle.
    pub fn full(&self, width: usize, height: usize) -> Self {
        if self.factor == 1 {
            return self.clone();
        }
        let dbl = |x: &Plane, y: &Plane| -> (Plane, Plane) {
            let plane = |f: fn(f32, f32) -> f32| Plane {
                width: self.width,
                height: self.height,
                data: x.data.par_iter().zip(&y.data).map(|(&a, &b)| f(a, b)).collect(),
            };
            (plane(|a, b| a * a - b * b), plane(|a, b| 2.0 * a * b))
        };
        let (c1, s1) = dbl(&self.e1x, &self.e1y);
        let (c2, s2) = dbl(&self.e2x, &self.e2y);
        let scalars = [
            self.mean.clone(),
            self.gauss.clone(),
            self.k1.clone(),
            self.k2.clone(),
            self.radial.clone(),
            c1,
            s1,
            c2,
            s2,
        ];
        let mut up: Vec<Plane> = Vec::new();
        for chunk in scalars.chunks(4) {
            up.extend(upsample(chunk, &self.weight, self.factor, width, height));
        }
        let undouble = |c: &Plane, s: &Plane| -> (Plane, Plane) {
            let half: Vec<[f32; 2]> = c
                .data
                .par_iter()
                .zip(&s.data)
                .map(|(&c, &s)| half_angle(c, s))
                .collect();
            let plane = |k: usize| Plane {
                width,
                height,
                data: half.par_iter().map(|v| v[k]).collect(),
            };
            (plane(0), plane(1))
        };
        let (e1x, e1y) = undouble(&up[5], &up[6]);
        let (e2x, e2y) = undouble(&up[7], &up[8]);
        let weight = upsample(
            std::slice::from_ref(&self.weight),
            &Plane::filled(self.width, self.height, 1.0),
            self.factor,
            width,
            height,
        )
        .pop()
        .unwrap_or_else(|| Plane::new(width, height));
        let mut it = up.into_iter();
        let mut next = || it.next().unwrap_or_else(|| Plane::new(width, height));
        Self {
            width,
            height,
            factor: 1,
            weight,
            mean: next(),
            gauss: next(),
            k1: next(),
            k2: next(),
            radial: next(),
            e1x,
            e1y,
            e2x,
            e2y,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rgbn::filter::{Gradient, NZ_MIN};

    #[test]
    fn half_angle_matches_atan2() {
        for k in 0..3600 {
            let t = (k as f32 - 1800.0) * 0.1f32.to_radians();
            let (c, s) = (2.5 * t.cos(), 2.5 * t.sin());
            let a = 0.5 * s.atan2(c);
            let got = half_angle(c, s);
            // Line fields: v and -v are the same direction.
            let dot = got[0] * a.cos() + got[1] * a.sin();
            assert!(dot.abs() > 1.0 - 1e-5, "θ = {t}: {got:?} vs {a}");
            assert!((got[0] * got[0] + got[1] * got[1] - 1.0).abs() < 1e-5);
        }
        assert_eq!(half_angle(0.0, 0.0), [1.0, 0.0]);
    }
    use crate::rgbn::synthetic;

    fn field(rgbn: &crate::rgbn::Rgbn, sigma: f32) -> CurvatureField {
        let g = Gradient::from_rgbn(rgbn, NZ_MIN);
        CurvatureField::from_smoothed(&g.smooth(sigma))
    }

    #[test]
    fn sphere_curvature_is_one_over_radius_away_from_the_rim() {
        let r = 60.0f32;
        let s = synthetic::sphere(160, 160, r);
        for sigma in [0.0f32, 2.0] {
            let c = field(&s, sigma);
            let mut worst = 0.0f32;
            for row in 0..160 {
                for col in 0..160 {
                    let (x, y) = synthetic::centred_xy(col, row, 160, 160);
                    // Smoothing the slope field blunts the sphere where the slope changes fast.
                    let limit = if sigma > 0.0 { 0.7 } else { 0.8 };
                    if (x * x + y * y).sqrt() > limit * r {
                        continue;
                    }
                    let i = row * 160 + col;
                    for v in [c.k1.data[i], c.k2.data[i], c.mean.data[i]] {
                        worst = worst.max((v * r - 1.0).abs());
                    }
                    worst = worst.max((c.gauss.data[i] * r * r - 1.0).abs());
                }
            }
            assert!(worst < 0.02, "σ={sigma}: worst relative error {worst}");
        }
    }

    #[test]
    fn cylinder_has_one_principal_curvature_across_its_axis() {
        let r = 50.0f32;
        let s = synthetic::cylinder(160, 120, r);
        let c = field(&s, 0.0);
        let mut worst = 0.0f32;
        for row in 5..115 {
            for col in 0..160 {
                let (x, _) = synthetic::centred_xy(col, row, 160, 120);
                if x.abs() > 0.8 * r {
                    continue;
                }
                let i = row * 160 + col;
                worst = worst.max((c.k1.data[i] * r - 1.0).abs());
                worst = worst.max((c.k2.data[i] * r).abs());
                worst = worst.max((c.mean.data[i] * 2.0 * r - 1.0).abs());
                worst = worst.max((c.gauss.data[i] * r * r).abs());
                // κ1 runs across the axis (image x), κ2 along it.
                assert!(c.e1x.data[i].abs() > 0.999, "{}", c.e1x.data[i]);
                assert!(c.e2y.data[i].abs() > 0.999);
            }
        }
        assert!(worst < 0.02, "worst relative error {worst}");
    }

    #[test]
    fn dents_are_negative_and_radial_curvature_vanishes_facing_the_camera() {
        let mut s = synthetic::sphere(120, 120, 50.0);
        for n in s.normal.iter_mut() {
            // Mirror the sphere in depth: a bowl seen from above.
            n[0] = -n[0];
            n[1] = -n[1];
        }
        let c = field(&s, 0.0);
        let centre = 60 * 120 + 60;
        assert!(c.mean.data[centre] < 0.0);
        let sph = field(&synthetic::sphere(120, 120, 50.0), 0.0);
        assert!(sph.mean.data[centre] > 0.0);
        // κ_r sin²θ: 0 facing the camera, x²/R³ at (x, 0) on a sphere.
        assert!(sph.radial.data[59 * 120 + 59].abs() < 1e-4);
        let (x, _) = synthetic::centred_xy(90, 59, 120, 120);
        let want = x * x / 50f32.powi(3);
        assert!((sph.radial.data[59 * 120 + 90] - want).abs() < 0.02 * want);
    }

    #[test]
    fn full_resolution_upsampling_keeps_values() {
        let s = synthetic::sphere(128, 128, 55.0);
        let c = field(&s, 8.0);
        assert!(c.factor > 1);
        let f = c.full(128, 128);
        let i = 64 * 128 + 64;
        assert!((f.mean.data[i] * 55.0 - 1.0).abs() < 0.05, "{}", f.mean.data[i] * 55.0);
    }
}
