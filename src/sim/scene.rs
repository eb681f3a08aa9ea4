//! The simulated world: a height-field object (curved surfaces, raised parts with vertical
//! walls, coloured albedo, specular patches) beside a mirror sphere and a white sphere.
//!
//! World units are pixels. World X = col + 0.5, world Y = -(row + 0.5) (y up), Z = height
//! towards the camera. The object is seen orthographically; the spheres are traced with
//! the camera model (orthographic or pinhole) so that off-axis calibration can be tested.

use crate::geom::{self, Circle, Vec3};

/// How the simulated camera projects.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Projection {
    Orthographic,
    /// Pinhole with the principal point at the image centre.
    Perspective {
        focal_px: f64,
    },
}

/// Which scene to build.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneKind {
    /// Object plus mirror and white spheres.
    Default,
    /// Only the calibration spheres, on a dark background.
    Calib,
    /// One Lambertian sphere filling the frame (DiLiGenT-style tests).
    Sphere,
}

impl SceneKind {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "default" => Some(Self::Default),
            "calib" => Some(Self::Calib),
            "sphere" => Some(Self::Sphere),
            _ => None,
        }
    }

    pub const NAMES: &'static [&'static str] = &["default", "calib", "sphere"];
}

/// A calibration sphere in the world (centre in world units, radius).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SphereBody {
    pub center: Vec3,
    pub radius: f64,
    pub mirror: bool,
}

/// Tile side of [`Scene`]'s per-tile height bound, in pixels.
const TILE: usize = 8;

/// Per tile of `TILE`×`TILE` pixels of a `w`×`h` height field, the largest height that
/// [`Scene::height_at`] can return at a point of the tile: the max over the tile's
/// texels and the ring around them (a point samples its texel's row and column and the
/// next ones down and right, after a half-pixel shift), and 0 (outside the field).
fn tile_max(height_px: &[f32], w: usize, h: usize) -> Vec<f32> {
    let (tw, th) = (w.div_ceil(TILE), h.div_ceil(TILE));
    let mut out = vec![0.0f32; tw * th];
    for tr in 0..th {
        let rows = (tr * TILE).saturating_sub(1)..((tr + 1) * TILE + 1).min(h);
        for tc in 0..tw {
            let cols = (tc * TILE).saturating_sub(1)..((tc + 1) * TILE + 1).min(w);
            let mut m = 0.0f32;
            for r in rows.clone() {
                for &v in &height_px[r * w + cols.start..r * w + cols.end] {
                    m = m.max(v);
                }
            }
            out[tr * tw + tc] = m;
        }
    }
    out
}

/// Per-pixel precomputed surface of the height field.
#[derive(Debug, Clone)]
pub struct Scene {
    pub kind: SceneKind,
    pub width: usize,
    pub height: usize,
    pub projection: Projection,
    /// Height of the object surface (world Z) per pixel.
    pub height_px: Vec<f32>,
    pub normal: Vec<[f32; 3]>,
    pub albedo: Vec<[f32; 3]>,
    /// Specular strength (Blinn-Phong) per pixel.
    pub specular: Vec<f32>,
    pub shininess: f32,
    /// Pixels of the object (height field seen directly, not behind a sphere).
    pub object_mask: Vec<bool>,
    /// Bilinear-sampled max of `height_px`, for ray-march termination.
    pub max_height: f32,
    /// Per tile of [`TILE`]×[`TILE`] pixels, the largest height any point of the tile
    /// samples (its texels and the ring of texels around them), so the shadow march
    /// skips the exact height test where no height can reach the ray.
    tile_max: Vec<f32>,
    pub spheres: Vec<SphereBody>,
    /// Pixels any part of which a sphere covers (they are supersampled).
    pub sphere_px: Vec<bool>,
}

/// Height field of the default scene, at world (x, y_row) in pixel units (row down).
fn default_height(w: f64, h: f64, x: f64, y: f64) -> (f64, usize) {
    let sx = w / 512.0;
    let sy = h / 384.0;
    // Ground with gentle ripples.
    let mut z = 3.0 * (x / (23.0 * sx)).sin() * (y / (31.0 * sy)).cos();
    let mut part = 0;
    // A smooth bump (no discontinuity: slope 0 where it meets the ground).
    let (bx, by, ba, bb, bh) = (275.0 * sx, 200.0 * sy, 80.0 * sx, 115.0 * sy, 55.0 * sx.min(sy));
    let q = ((x - bx) / ba).powi(2) + ((y - by) / bb).powi(2);
    if q < 1.0 {
        z += bh * (1.0 - q).powi(2);
        part = 1;
    }
    // A box with vertical walls and a curved top.
    let (x0, x1, y0, y1) = (390.0 * sx, 470.0 * sx, 45.0 * sy, 150.0 * sy);
    if x >= x0 && x < x1 && y >= y0 && y < y1 {
        let cx = 0.5 * (x0 + x1);
        z = 32.0 * sx.min(sy) + 8.0 * (std::f64::consts::PI * (x - cx) / (x1 - x0)).cos();
        part = 2;
    }
    // A disc with vertical walls and a spherical-cap top.
    let (dx, dy, dr) = (430.0 * sx, 275.0 * sy, 52.0 * sx.min(sy));
    let r2 = (x - dx).powi(2) + (y - dy).powi(2);
    if r2 < dr * dr {
        z = 26.0 * sx.min(sy) + 14.0 * (1.0 - r2 / (dr * dr));
        part = 3;
    }
    (z, part)
}

fn default_albedo(x: f64, y: f64, part: usize, sx: f64) -> ([f32; 3], f32) {
    match part {
        1 => {
            let t = (0.5 + 0.5 * (x / (17.0 * sx)).sin() * (y / (13.0 * sx)).cos()) as f32;
            ([0.70 + 0.1 * t, 0.28 + 0.1 * t, 0.22], 0.45)
        }
        2 => ([0.22, 0.33, 0.72], 0.0),
        3 => ([0.30, 0.66, 0.33], 0.55),
        _ => {
            let cell = ((x / (40.0 * sx)).floor() as i64 + (y / (40.0 * sx)).floor() as i64).rem_euclid(2);
            if cell == 0 {
                ([0.58, 0.52, 0.42], 0.0)
            } else {
                ([0.42, 0.50, 0.58], 0.0)
            }
        }
    }
}

impl Scene {
    /// Build a scene of `width` x `height` pixels.
    pub fn build(kind: SceneKind, width: usize, height: usize, projection: Projection, mirrors: usize) -> Self {
        Self::build_placed(kind, width, height, projection, mirrors, 0.0)
    }

    /// [`Self::build`], with the calibration scene's spheres shifted `off_axis` of the
    /// frame width away from the optical axis (the mirror up-left, the white sphere
    /// down-right), to test perspective view rays.
    pub fn build_placed(
        kind: SceneKind,
        width: usize,
        height: usize,
        projection: Projection,
        mirrors: usize,
        off_axis: f64,
    ) -> Self {
        let n = width * height;
        let mut s = Self {
            kind,
            width,
            height,
            projection,
            height_px: vec![0.0; n],
            normal: vec![[0.0, 0.0, 1.0]; n],
            albedo: vec![[0.0; 3]; n],
            specular: vec![0.0; n],
            shininess: 40.0,
            object_mask: vec![false; n],
            max_height: 0.0,
            tile_max: Vec::new(),
            spheres: Vec::new(),
            sphere_px: vec![false; n],
        };
        let (w, h) = (width as f64, height as f64);
        let scale = (w / 512.0).min(h / 384.0);
        match kind {
            SceneKind::Default => {
                let r = 58.0 * scale;
                s.spheres.push(SphereBody {
                    center: [75.0 * scale, -95.0 * scale, 0.0],
                    radius: r,
                    mirror: true,
                });
                s.spheres.push(SphereBody {
                    center: [75.0 * scale, -285.0 * scale, 0.0],
                    radius: r,
                    mirror: false,
                });
                if mirrors >= 2 {
                    // A second mirror sphere far from the first, for near-light triangulation.
                    s.spheres.push(SphereBody {
                        center: [w - 40.0 * scale, -(h - 40.0 * scale), 0.0],
                        radius: 32.0 * scale,
                        mirror: true,
                    });
                }
                for row in 0..height {
                    for col in 0..width {
                        let (x, y) = (col as f64 + 0.5, row as f64 + 0.5);
                        let i = row * width + col;
                        let (z, part) = default_height(w, h, x, y);
                        let e = 0.05;
                        let (zx0, p0) = default_height(w, h, x - e, y);
                        let (zx1, p1) = default_height(w, h, x + e, y);
                        let (zy0, p2) = default_height(w, h, x, y - e);
                        let (zy1, p3) = default_height(w, h, x, y + e);
                        let (dzdx, dzdrow) = if p0 == part && p1 == part && p2 == part && p3 == part {
                            ((zx1 - zx0) / (2.0 * e), (zy1 - zy0) / (2.0 * e))
                        } else {
                            // On a wall: use a one-sided difference within the same part.
                            let gx = if p1 == part { (zx1 - z) / e } else { (z - zx0) / e };
                            let gy = if p3 == part { (zy1 - z) / e } else { (z - zy0) / e };
                            (gx, gy)
                        };
                        // World y is up, so dz/dy = -dz/drow.
                        let nrm = geom::normalize([-dzdx, dzdrow, 1.0]).unwrap_or([0.0, 0.0, 1.0]);
                        s.height_px[i] = z as f32;
                        s.normal[i] = [nrm[0] as f32, nrm[1] as f32, nrm[2] as f32];
                        let (a, ks) = default_albedo(x, y, part, scale);
                        s.albedo[i] = a;
                        s.specular[i] = ks;
                        s.object_mask[i] = x > 150.0 * scale;
                    }
                }
            }
            SceneKind::Calib => {
                let r = 0.2 * w.min(h);
                let (mirror_at, white_at) = if off_axis > 0.0 {
                    (
                        [(0.5 - off_axis) * w, -(0.5 - off_axis / 3.0) * h, 0.0],
                        [(0.5 + off_axis) * w, -(0.5 + off_axis / 3.0) * h, 0.0],
                    )
                } else {
                    ([0.3 * w, -0.5 * h, 0.0], [0.72 * w, -0.5 * h, 0.0])
                };
                s.spheres.push(SphereBody {
                    center: mirror_at,
                    radius: r,
                    mirror: true,
                });
                s.spheres.push(SphereBody {
                    center: white_at,
                    radius: r,
                    mirror: false,
                });
                if mirrors >= 2 {
                    s.spheres.push(SphereBody {
                        center: [0.5 * w, -0.15 * h, 0.0],
                        radius: 0.1 * w.min(h),
                        mirror: true,
                    });
                }
                for a in &mut s.albedo {
                    *a = [0.03, 0.03, 0.03];
                }
            }
            SceneKind::Sphere => {
                let (cx, cy, r) = (0.5 * w, 0.5 * h, 0.45 * w.min(h));
                for row in 0..height {
                    for col in 0..width {
                        let i = row * width + col;
                        let dx = (col as f64 + 0.5 - cx) / r;
                        let dy = -(row as f64 + 0.5 - cy) / r;
                        let q = dx * dx + dy * dy;
                        if q < 1.0 {
                            let nz = (1.0 - q).sqrt();
                            s.normal[i] = [dx as f32, dy as f32, nz as f32];
                            s.height_px[i] = (r * nz) as f32;
                            s.albedo[i] = [0.8, 0.6, 0.5];
                            s.object_mask[i] = true;
                        }
                    }
                }
            }
        }
        s.max_height = s.height_px.iter().copied().fold(0.0, f32::max);
        s.tile_max = tile_max(&s.height_px, width, height);
        // Pixels where a sphere covers the object are not object pixels.
        for row in 0..height {
            for col in 0..width {
                let (px, py) = (col as f64 + 0.5, row as f64 + 0.5);
                let i = row * width + col;
                if s.sphere_at(px, py).is_some() {
                    s.object_mask[i] = false;
                }
                s.sphere_px[i] = [(0.0, 0.0), (-0.5, -0.5), (0.5, 0.5), (-0.5, 0.5), (0.5, -0.5)]
                    .iter()
                    .any(|(dx, dy)| s.sphere_at(px + dx, py + dy).is_some());
            }
        }
        s
    }

    /// The view ray through pixel position (col, row) (continuous), as origin and unit
    /// direction (pointing into the scene) in world units.
    pub fn view_ray(&self, px: f64, py: f64) -> (Vec3, Vec3) {
        match self.projection {
            Projection::Orthographic => ([px, -py, 1.0e4], [0.0, 0.0, -1.0]),
            Projection::Perspective { focal_px } => {
                // The camera sits above the image centre at height `focal_px` (so the
                // ground plane z = 0 is imaged at unit magnification).
                let (cx, cy) = (self.width as f64 / 2.0, self.height as f64 / 2.0);
                let origin = [cx, -cy, focal_px];
                let d = geom::normalize([px - cx, -(py - cy), -focal_px]).unwrap_or([0.0, 0.0, -1.0]);
                (origin, d)
            }
        }
    }

    /// The nearest sphere hit by the ray through (col, row): index, world point, unit normal.
    pub fn sphere_at(&self, px: f64, py: f64) -> Option<(usize, Vec3, Vec3)> {
        let (o, d) = self.view_ray(px, py);
        let mut best: Option<(f64, usize)> = None;
        for (k, s) in self.spheres.iter().enumerate() {
            let oc = geom::sub(o, s.center);
            let b = geom::dot(oc, d);
            let c = geom::dot(oc, oc) - s.radius * s.radius;
            let disc = b * b - c;
            if disc < 0.0 {
                continue;
            }
            let t = -b - disc.sqrt();
            if t > 0.0 && best.is_none_or(|(bt, _)| t < bt) {
                best = Some((t, k));
            }
        }
        let (t, k) = best?;
        let p = geom::add(o, geom::scale(d, t));
        let n = geom::normalize(geom::sub(p, self.spheres[k].center))?;
        Some((k, p, n))
    }

    /// The image circle of sphere `k` (exact for orthographic; for a pinhole camera the
    /// outline is an ellipse and this is the circle through its centre of projection).
    pub fn circle(&self, k: usize) -> Circle {
        let s = self.spheres[k];
        match self.projection {
            Projection::Orthographic => Circle {
                x: s.center[0],
                y: -s.center[1],
                r: s.radius,
            },
            Projection::Perspective { focal_px } => {
                let (cx, cy) = (self.width as f64 / 2.0, self.height as f64 / 2.0);
                let depth = focal_px - s.center[2];
                let x = cx + (s.center[0] - cx) * focal_px / depth;
                let y = cy + (-s.center[1] - cy) * focal_px / depth;
                Circle {
                    x,
                    y,
                    r: s.radius * focal_px / depth,
                }
            }
        }
    }

    /// Bilinear height at world (x, y_row).
    pub fn height_at(&self, x: f64, y_row: f64) -> f32 {
        let fx = x - 0.5;
        let fy = y_row - 0.5;
        if fx < 0.0 || fy < 0.0 {
            return 0.0;
        }
        // Truncation is the floor here (fx, fy ≥ 0), without a libm call.
        let (c0, r0) = (fx as usize, fy as usize);
        if c0 + 1 >= self.width || r0 + 1 >= self.height {
            return 0.0;
        }
        let (tx, ty) = ((fx - c0 as f64) as f32, (fy - r0 as f64) as f32);
        let w = self.width;
        let h00 = self.height_px[r0 * w + c0];
        let h10 = self.height_px[r0 * w + c0 + 1];
        let h01 = self.height_px[(r0 + 1) * w + c0];
        let h11 = self.height_px[(r0 + 1) * w + c0 + 1];
        // Across a wall, bilinear blending would invent a slope; the max keeps walls vertical.
        let lo = h00.min(h10).min(h01).min(h11);
        let hi = h00.max(h10).max(h01).max(h11);
        if hi - lo > 4.0 {
            let nearest = match (tx < 0.5, ty < 0.5) {
                (true, true) => h00,
                (false, true) => h10,
                (true, false) => h01,
                (false, false) => h11,
            };
            return nearest;
        }
        let top = h00 + (h10 - h00) * tx;
        let bot = h01 + (h11 - h01) * tx;
        top + (bot - top) * ty
    }

    /// True when the height field blocks the segment from `p` towards the light.
    pub fn shadowed(&self, p: Vec3, to_light: Vec3, light_pos: Option<Vec3>) -> bool {
        let horiz = (to_light[0] * to_light[0] + to_light[1] * to_light[1]).sqrt();
        if horiz < 1e-9 || to_light[2] <= 0.0 {
            return to_light[2] <= 0.0;
        }
        let step = 0.5 / horiz;
        let max_t = light_pos.map_or(f64::INFINITY, |lp| geom::norm(geom::sub(lp, p)));
        let mut t = step;
        let top = f64::from(self.max_height) + 0.5;
        loop {
            if t >= max_t {
                return false;
            }
            let q = geom::add(p, geom::scale(to_light, t));
            if q[2] > top {
                return false;
            }
            let (x, y_row) = (q[0], -q[1]);
            if x < 0.0 || y_row < 0.0 || x >= self.width as f64 || y_row >= self.height as f64 {
                return false;
            }
            // The height test only where the tile's largest height (plus more than the
            // rounding of a bilinear blend) could reach the ray: the answer is the same,
            // and on the default scene the march was two thirds of `rgbn demo`'s CPU.
            let tile = (y_row as usize / TILE) * self.width.div_ceil(TILE) + x as usize / TILE;
            if f64::from(self.tile_max[tile]) + 1e-3 > q[2] + 0.05 && f64::from(self.height_at(x, y_row)) > q[2] + 0.05
            {
                return true;
            }
            t += step;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The march of [`Scene::shadowed`] with the exact height test at every step.
    fn shadowed_every_step(s: &Scene, p: Vec3, to_light: Vec3, light_pos: Option<Vec3>) -> bool {
        let horiz = (to_light[0] * to_light[0] + to_light[1] * to_light[1]).sqrt();
        if horiz < 1e-9 || to_light[2] <= 0.0 {
            return to_light[2] <= 0.0;
        }
        let step = 0.5 / horiz;
        let max_t = light_pos.map_or(f64::INFINITY, |lp| geom::norm(geom::sub(lp, p)));
        let top = f64::from(s.max_height) + 0.5;
        let mut t = step;
        while t < max_t {
            let q = geom::add(p, geom::scale(to_light, t));
            let (x, y_row) = (q[0], -q[1]);
            if q[2] > top || x < 0.0 || y_row < 0.0 || x >= s.width as f64 || y_row >= s.height as f64 {
                return false;
            }
            if f64::from(s.height_at(x, y_row)) > q[2] + 0.05 {
                return true;
            }
            t += step;
        }
        false
    }

    /// Skipping the tiles no height can reach changes no answer: rays from the default
    /// scene and from pillars towards lights all round, low and high, distant and near.
    #[test]
    fn tile_bounds_give_the_same_shadows() {
        let s = Scene::build(SceneKind::Default, 256, 192, Projection::Orthographic, 1);
        let (lit, dark) = same_shadows(&s, 7);
        assert!(
            dark > 500 && lit > 500,
            "both answers are tested ({dark} shadowed, {lit} lit)"
        );
        // Walls on tile boundaries and one pixel off them, and ramps, where a point
        // samples texels of the next tile.
        let mut s = Scene::build(SceneKind::Sphere, 64, 48, Projection::Orthographic, 1);
        for row in 0..48 {
            for col in 0..64 {
                let pillar = |a: usize, b: usize| (a..b).contains(&col) && (a..b).contains(&row);
                // Ramps too: there a point blends in the next tile's texels.
                let ramp = (0.9 * row as f32 - 10.0).max(0.0)
                    + (1.3 * col as f32 - 40.0).max(0.0)
                    + if row >= 40 { 3.0 } else { 0.0 };
                s.height_px[row * 64 + col] = if pillar(16, 24) || pillar(31, 41) { 20.0 } else { ramp };
            }
        }
        s.max_height = s.height_px.iter().copied().fold(0.0, f32::max);
        s.tile_max = tile_max(&s.height_px, 64, 48);
        let (lit, dark) = same_shadows(&s, 1);
        assert!(
            dark > 500 && lit > 500,
            "both answers are tested ({dark} shadowed, {lit} lit)"
        );
    }

    /// Rays from every `stride`-th pixel of `s` towards lights all round: the count of
    /// (lit, shadowed) answers, each checked against [`shadowed_every_step`].
    fn same_shadows(s: &Scene, stride: usize) -> (usize, usize) {
        let (mut lit, mut dark) = (0, 0);
        for i in (0..s.width * s.height).step_by(stride) {
            let (col, row) = (i % s.width, i / s.width);
            let p = [col as f64 + 0.5, -(row as f64 + 0.5), f64::from(s.height_px[i])];
            for k in 0..12 {
                let az = k as f64 * std::f64::consts::FRAC_PI_6 + 0.1;
                let polar: f64 = [0.3, 0.8, 1.2, 1.45][k % 4];
                let d = [polar.sin() * az.cos(), polar.sin() * az.sin(), polar.cos()];
                let near = (k % 3 == 0).then(|| geom::add(p, geom::scale(d, 300.0)));
                let got = s.shadowed(p, d, near);
                assert_eq!(got, shadowed_every_step(s, p, d, near), "pixel {i}, light {k}");
                if got {
                    dark += 1;
                } else {
                    lit += 1;
                }
            }
        }
        (lit, dark)
    }
}
