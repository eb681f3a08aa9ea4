//! Sphere geometry under the camera model: the surface normal seen at a pixel, the view
//! direction there, and the light a mirror reflects there, orthographic or pinhole.
//!
//! Frames: image x right, y up, z towards the camera. Under a pinhole the camera sits at
//! the origin looking down -z, with the principal point at `principal` (col, row) and the
//! focal length `focal_px`; sphere positions are then in units of that sphere's radius.
//!
//! What a [`Circle`] means under a pinhole: an off-axis sphere images as an ellipse, so
//! no circle is its outline. We keep the circle as the calibration's interface (flags,
//! `spheres.json`, the simulator's truth) with one exact definition: its centre is the
//! image of the sphere's centre and its radius is `f · R / depth` (the image of the
//! sphere's equator parallel to the image plane). With `d` the unit ray to the centre,
//! `cos α = -d_z` and the half-angle `β` the sphere subtends, `sin β = r · cos α / f`.
//! Under orthography it is simply the outline.

use crate::geom::Circle;
use crate::geom::{self, Vec3};

/// The camera model used to interpret sphere pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewModel {
    /// Focal length in pixels; `None` = orthographic.
    pub focal_px: Option<f64>,
    /// Principal point (col, row), usually the image centre.
    pub principal: (f64, f64),
}

/// A sphere seen by a pinhole camera: the cone of rays that graze it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cone {
    /// Unit ray from the camera to the sphere's centre.
    pub axis: Vec3,
    /// Half-angle the sphere subtends at the camera (radians).
    pub half_angle: f64,
}

impl ViewModel {
    pub fn orthographic() -> Self {
        Self {
            focal_px: None,
            principal: (0.0, 0.0),
        }
    }

    /// Pinhole (when `focal_px` is given) with the principal point at the image centre.
    pub fn for_image(width: usize, height: usize, focal_px: Option<f64>) -> Self {
        Self {
            focal_px,
            principal: (width as f64 / 2.0, height as f64 / 2.0),
        }
    }

    /// Unit ray from the camera into the scene through image position (x, y); under
    /// orthography every ray is (0, 0, -1).
    pub fn ray(&self, x: f64, y: f64) -> Vec3 {
        match self.focal_px {
            None => [0.0, 0.0, -1.0],
            Some(f) => geom::normalize([x - self.principal.0, -(y - self.principal.1), -f]).unwrap_or([0.0, 0.0, -1.0]),
        }
    }

    /// Image position of a camera-frame direction (pinhole only).
    pub fn project(&self, d: Vec3) -> Option<(f64, f64)> {
        let f = self.focal_px?;
        (d[2] < 0.0).then(|| (self.principal.0 + f * d[0] / -d[2], self.principal.1 - f * d[1] / -d[2]))
    }

    /// Unit direction from the scene towards the camera through pixel position (x, y).
    pub fn to_camera(&self, x: f64, y: f64) -> Vec3 {
        geom::scale(self.ray(x, y), -1.0)
    }

    /// The grazing cone of the sphere whose circle is `c` (pinhole only).
    pub fn cone(&self, c: Circle) -> Option<Cone> {
        let f = self.focal_px?;
        let axis = self.ray(c.x, c.y);
        let sin_b = (c.r * -axis[2] / f).clamp(1e-9, 0.999_999);
        Some(Cone {
            axis,
            half_angle: sin_b.asin(),
        })
    }

    /// The circle (in the sense of the module docs) of a sphere with grazing cone `k`.
    pub fn circle_of_cone(&self, k: Cone) -> Option<Circle> {
        let f = self.focal_px?;
        let (x, y) = self.project(k.axis)?;
        Some(Circle {
            x,
            y,
            r: f * k.half_angle.sin() / -k.axis[2],
        })
    }

    /// The sphere centre in camera coordinates, in sphere radii (pinhole only).
    pub fn sphere_center(&self, c: Circle) -> Option<Vec3> {
        let k = self.cone(c)?;
        Some(geom::scale(k.axis, 1.0 / k.half_angle.sin()))
    }

    /// Surface normal of the sphere `c` at image position (x, y), or `None` off the sphere.
    pub fn sphere_normal(&self, c: Circle, x: f64, y: f64) -> Option<Vec3> {
        match self.focal_px {
            None => {
                let (dx, dy) = ((x - c.x) / c.r, -(y - c.y) / c.r);
                let q = dx * dx + dy * dy;
                (q <= 1.0).then(|| [dx, dy, (1.0 - q).sqrt()])
            }
            Some(_) => {
                let center = self.sphere_center(c)?;
                let ray = self.ray(x, y);
                let b = geom::dot(ray, center);
                let disc = b * b - (geom::dot(center, center) - 1.0);
                if disc < 0.0 {
                    return None;
                }
                let p = geom::scale(ray, b - disc.sqrt());
                geom::normalize(geom::sub(p, center))
            }
        }
    }

    /// The surface point of sphere `c` seen at (x, y), camera frame, in sphere radii
    /// (pinhole only; under orthography the depth is unknown).
    pub fn sphere_point(&self, c: Circle, x: f64, y: f64) -> Option<Vec3> {
        let center = self.sphere_center(c)?;
        let n = self.sphere_normal(c, x, y)?;
        Some(geom::add(center, n))
    }

    /// The light direction whose mirror reflection is seen at (x, y) on sphere `c`.
    pub fn reflected(&self, c: Circle, x: f64, y: f64) -> Option<Vec3> {
        let n = self.sphere_normal(c, x, y)?;
        let v = self.to_camera(x, y);
        geom::normalize(geom::sub(geom::scale(n, 2.0 * geom::dot(n, v)), v))
    }

    /// Where on sphere `c` the light in direction `l` is seen in a mirror (the inverse of
    /// [`Self::reflected`]), found by Newton steps from the half-vector guess.
    pub fn highlight_position(&self, c: Circle, l: Vec3) -> Option<(f64, f64)> {
        let guess = |v: Vec3| -> Option<(f64, f64)> {
            let h = geom::normalize(geom::add(l, v))?;
            Some((c.x + c.r * h[0], c.y - c.r * h[1]))
        };
        let (mut x, mut y) = guess(self.to_camera(c.x, c.y))?;
        for _ in 0..30 {
            let r0 = self.reflected(c, x, y)?;
            let e = 1e-3 * c.r.max(1.0);
            let rx = self.reflected(c, x + e, y)?;
            let ry = self.reflected(c, x, y + e)?;
            // 2x2 Gauss–Newton on the tangent-plane error of the reflected direction.
            let jx = geom::scale(geom::sub(rx, r0), 1.0 / e);
            let jy = geom::scale(geom::sub(ry, r0), 1.0 / e);
            let res = geom::sub(l, r0);
            let (a, b, d) = (geom::dot(jx, jx), geom::dot(jx, jy), geom::dot(jy, jy));
            let (g1, g2) = (geom::dot(jx, res), geom::dot(jy, res));
            let det = a * d - b * b;
            if det.abs() < 1e-18 {
                return None;
            }
            let (sx, sy) = ((d * g1 - b * g2) / det, (a * g2 - b * g1) / det);
            x += sx;
            y += sy;
            if sx.hypot(sy) < 1e-9 * c.r.max(1.0) {
                break;
            }
        }
        Some((x, y))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_of_an_orthographic_sphere_reflects_the_camera() {
        let v = ViewModel::orthographic();
        let c = Circle {
            x: 50.0,
            y: 50.0,
            r: 20.0,
        };
        let l = v.reflected(c, 50.0, 50.0).unwrap();
        assert!(geom::angle_deg(l, [0.0, 0.0, 1.0]) < 1e-9);
        // Half-way out along +x: normal at 30°, light at 60° towards +x.
        let l = v.reflected(c, 60.0, 50.0).unwrap();
        assert!((geom::angle_deg(l, [0.0, 0.0, 1.0]) - 60.0).abs() < 1e-9 && l[0] > 0.0);
    }

    #[test]
    fn pinhole_circle_and_cone_are_inverse_and_match_a_traced_sphere() {
        let v = ViewModel {
            focal_px: Some(600.0),
            principal: (256.0, 192.0),
        };
        // A unit sphere at camera position C: its circle per the module's definition.
        let center = [-2.1, 1.3, -9.0];
        let depth = -center[2];
        let c = Circle {
            x: 256.0 + 600.0 * center[0] / depth,
            y: 192.0 - 600.0 * center[1] / depth,
            r: 600.0 / depth,
        };
        let back = v.sphere_center(c).unwrap();
        assert!(geom::norm(geom::sub(back, center)) < 1e-9, "{back:?}");
        let round = v.circle_of_cone(v.cone(c).unwrap()).unwrap();
        assert!((round.x - c.x).abs() < 1e-9 && (round.y - c.y).abs() < 1e-9 && (round.r - c.r).abs() < 1e-9);
        // A pixel's normal is where its ray meets that sphere.
        let (x, y) = (c.x + 0.3 * c.r, c.y - 0.2 * c.r);
        let n = v.sphere_normal(c, x, y).unwrap();
        let p = geom::add(center, n);
        let (px, py) = v.project(geom::normalize(p).unwrap()).unwrap();
        assert!((px - x).abs() < 1e-6 && (py - y).abs() < 1e-6);
    }

    #[test]
    fn highlight_position_inverts_reflection() {
        for v in [
            ViewModel::orthographic(),
            ViewModel {
                focal_px: Some(500.0),
                principal: (200.0, 150.0),
            },
        ] {
            let c = Circle {
                x: 60.0,
                y: 260.0,
                r: 40.0,
            };
            let l = geom::normalize([0.4, -0.3, 0.8]).unwrap();
            let (x, y) = v.highlight_position(c, l).unwrap();
            let back = v.reflected(c, x, y).unwrap();
            assert!(geom::angle_deg(back, l) < 1e-6, "{v:?}");
        }
    }
}
