//! Near-light positions from two (or more) mirror spheres.
//!
//! Each mirror sphere's highlight is a point on that sphere's surface and the reflected
//! ray from it points at the light; with two spheres the light sits where the rays
//! (nearly) meet. The point closest to all rays in the least-squares sense is taken, and
//! the rays' closest approach and the angle between them say how well it is pinned.
//!
//! Frames and units:
//! * orthographic camera: the image frame in pixels, `x = col`, `y = -row`, `z` towards
//!   the camera, with `z = 0` on the plane of the sphere centres (orthography cannot see
//!   depth, so the spheres are taken to stand on one plane); millimetres instead when
//!   the mirror's diameter is known;
//! * pinhole camera: the camera frame (camera at the origin, looking down `-z`), in
//!   radii of the first mirror sphere (spheres of unknown size are taken to be equal),
//!   or millimetres when the diameters are known.

use serde::Serialize;

use super::view::ViewModel;
use crate::geom::Circle;
use crate::geom::{self, Vec3};

/// A triangulated light position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Triangulated {
    pub position: Vec3,
    /// Largest distance from the position to any ray (same units as the position).
    pub miss: f64,
    /// Largest angle between any two rays (degrees): near zero, the light is effectively
    /// at infinity and its distance is not determined.
    pub baseline_deg: f64,
}

/// A mirror sphere as seen, with its physical radius in output units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MirrorGeom {
    pub circle: Circle,
    /// Physical radius in output units (mm, or 1 for "sphere radii" under a pinhole).
    pub radius: f64,
}

/// The ray (origin, unit direction) reflected towards the light at highlight (x, y).
pub fn reflected_ray(view: &ViewModel, m: MirrorGeom, x: f64, y: f64, per_px: f64) -> Option<(Vec3, Vec3)> {
    let l = view.reflected(m.circle, x, y)?;
    let origin = match view.focal_px {
        None => {
            let n = view.sphere_normal(m.circle, x, y)?;
            // Image frame in pixels, scaled to output units.
            let c = [m.circle.x, -m.circle.y, 0.0];
            geom::scale(geom::add(c, geom::scale(n, m.circle.r)), per_px)
        }
        Some(_) => geom::scale(view.sphere_point(m.circle, x, y)?, m.radius),
    };
    Some((origin, l))
}

/// Highlight centres are good to about this many pixels on real frames.
pub const HIGHLIGHT_PX: f64 = 0.25;

/// The least angle between reflected rays for a distance to mean anything: four times
/// the rays' combined direction noise (a highlight error of `HIGHLIGHT_PX` on a sphere of
/// radius `r` px turns the reflected ray by about `2 · HIGHLIGHT_PX / r`). Below it the
/// light is, within the noise, at infinity, and no position is reported.
pub fn min_baseline_deg(radii_px: &[f64]) -> f64 {
    let noise: f64 = radii_px
        .iter()
        .map(|r| (2.0 * HIGHLIGHT_PX / r.max(1.0)).to_degrees())
        .sum();
    (4.0 * noise).max(1.0)
}

/// The point closest to every ray (least squares), or `None` when the rays are parallel.
pub fn closest_point(rays: &[(Vec3, Vec3)]) -> Option<Triangulated> {
    if rays.len() < 2 {
        return None;
    }
    let mut a = [[0.0; 3]; 3];
    let mut b = [0.0; 3];
    for (o, d) in rays {
        // (I - d dᵀ) projects onto the plane normal to the ray.
        for i in 0..3 {
            for j in 0..3 {
                let p = if i == j { 1.0 } else { 0.0 } - d[i] * d[j];
                a[i][j] += p;
                b[i] += p * o[j];
            }
        }
    }
    let mut baseline: f64 = 0.0;
    for (i, r1) in rays.iter().enumerate() {
        for r2 in &rays[i + 1..] {
            baseline = baseline.max(geom::angle_deg(r1.1, r2.1));
        }
    }
    if baseline < 1e-3 {
        return None;
    }
    let x = geom::solve3(a, b)?;
    let mut miss: f64 = 0.0;
    for (o, d) in rays {
        let v = geom::sub(x, *o);
        let t = geom::dot(v, *d);
        if t <= 0.0 {
            // The rays meet behind the spheres: not a light.
            return None;
        }
        miss = miss.max(geom::norm(geom::sub(v, geom::scale(*d, t))));
    }
    Some(Triangulated {
        position: x,
        miss,
        baseline_deg: baseline,
    })
}

/// Where the ray from `o` along unit `d` leaves the sphere of `radius` about `center`
/// (the ray starts inside it: a light on a dome seen from a sphere under it).
pub fn ray_sphere(o: Vec3, d: Vec3, center: Vec3, radius: f64) -> Option<Vec3> {
    let oc = geom::sub(o, center);
    let b = geom::dot(oc, d);
    let c = geom::dot(oc, oc) - radius * radius;
    let disc = b * b - c;
    if disc < 0.0 {
        return None;
    }
    let t = -b + disc.sqrt();
    (t > 0.0).then(|| geom::add(o, geom::scale(d, t)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_orthographic_mirrors_triangulate_a_near_light() {
        let view = ViewModel::orthographic();
        let a = MirrorGeom {
            circle: Circle {
                x: 100.0,
                y: 200.0,
                r: 40.0,
            },
            radius: 40.0,
        };
        let b = MirrorGeom {
            circle: Circle {
                x: 300.0,
                y: 120.0,
                r: 25.0,
            },
            radius: 25.0,
        };
        let light = [250.0, -100.0, 900.0];
        let mut rays = Vec::new();
        for m in [a, b] {
            let c = [m.circle.x, -m.circle.y, 0.0];
            // Find the highlight by iterating the reflection towards the light from the hit point.
            let mut dir = geom::normalize(geom::sub(light, c)).unwrap();
            let mut xy = (0.0, 0.0);
            for _ in 0..50 {
                xy = view.highlight_position(m.circle, dir).unwrap();
                let n = view.sphere_normal(m.circle, xy.0, xy.1).unwrap();
                let p = geom::add(c, geom::scale(n, m.circle.r));
                dir = geom::normalize(geom::sub(light, p)).unwrap();
            }
            rays.push(reflected_ray(&view, m, xy.0, xy.1, 1.0).unwrap());
        }
        let t = closest_point(&rays).unwrap();
        assert!(geom::norm(geom::sub(t.position, light)) < 1e-6, "{t:?}");
        assert!(t.baseline_deg > 5.0);
    }

    #[test]
    fn parallel_rays_have_no_position() {
        let rays = [([0.0, 0.0, 0.0], [0.0, 0.0, 1.0]), ([5.0, 0.0, 0.0], [0.0, 0.0, 1.0])];
        assert!(closest_point(&rays).is_none());
    }
}
