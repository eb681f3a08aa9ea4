//! Analytic RGBN scenes (sphere, cylinder, box with a step, and a composite demo scene)
//! with exact normals and depth edges: the inputs of the numeric tests, the golden images,
//! the benchmarks and the style gallery, so that every one of them is reproducible without
//! a capture.

use super::{DepthEdges, Rgbn};

/// What a scene function says about one image point: which object (for deciding where
/// finite differences must not cross), its depth towards the camera (pixels) and albedo.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    pub object: u32,
    pub depth_px: f32,
    pub albedo: [f32; 3],
}

/// Image-plane coordinates of a pixel centre: origin at the image centre, x right, y up.
#[inline]
pub fn centred_xy(col: usize, row: usize, width: usize, height: usize) -> (f32, f32) {
    (
        col as f32 - (width as f32 - 1.0) * 0.5,
        (height as f32 - 1.0) * 0.5 - row as f32,
    )
}

/// A sphere of radius `radius_px` centred in the image, normals exact.
pub fn sphere(width: usize, height: usize, radius_px: f32) -> Rgbn {
    let mut out = Rgbn::empty(width, height);
    for row in 0..height {
        for col in 0..width {
            let (x, y) = centred_xy(col, row, width, height);
            let r2 = x * x + y * y;
            if r2 < radius_px * radius_px {
                let i = out.index(col, row);
                let z = (radius_px * radius_px - r2).sqrt();
                out.normal[i] = [x / radius_px, y / radius_px, z / radius_px];
                out.mask[i] = true;
                let band = ((y / radius_px * 2.5 + 3.0).floor() as i32).rem_euclid(2);
                out.albedo[i] = if band == 0 {
                    [0.75, 0.32, 0.18]
                } else {
                    [0.85, 0.70, 0.35]
                };
                out.confidence[i] = 1.0;
                out.inliers[i] = 8;
            }
        }
    }
    out
}

/// A vertical cylinder of radius `radius_px` through the whole image height.
pub fn cylinder(width: usize, height: usize, radius_px: f32) -> Rgbn {
    let mut out = Rgbn::empty(width, height);
    for row in 0..height {
        for col in 0..width {
            let (x, _) = centred_xy(col, row, width, height);
            if x.abs() < radius_px {
                let i = out.index(col, row);
                let z = (radius_px * radius_px - x * x).sqrt();
                out.normal[i] = [x / radius_px, 0.0, z / radius_px];
                out.mask[i] = true;
                out.albedo[i] = [0.30, 0.45, 0.75];
                out.confidence[i] = 1.0;
                out.inliers[i] = 8;
            }
        }
    }
    out
}

/// A bevelled box standing on a plane: flat faces, 45° bevels, and a depth step between
/// the box and the plane that the depth-edge map records.
pub fn box_with_step(width: usize, height: usize) -> Rgbn {
    let half = [width as f32 * 0.28, height as f32 * 0.28];
    let bevel = (width.min(height) as f32 * 0.06).max(2.0);
    from_height_field(width, height, 3.0, |x, y| {
        let dx = half[0] - x.abs();
        let dy = half[1] - y.abs();
        let d = dx.min(dy);
        if d > 0.0 {
            let top = 0.25 * width.min(height) as f32;
            Some(Sample {
                object: 1,
                depth_px: top + d.min(bevel),
                albedo: [0.35, 0.62, 0.38],
            })
        } else {
            Some(Sample {
                object: 0,
                depth_px: 0.03 * x + 0.02 * y,
                albedo: [0.82, 0.78, 0.70],
            })
        }
    })
}

/// The demo scene: a grooved, gently waving plate carrying a striped sphere, a lying
/// cylinder, a stepped box and a dimpled dome. It has every feature a style draws:
/// silhouettes, depth steps, ridges, valleys, saddles and colour edges.
pub fn demo(width: usize, height: usize) -> Rgbn {
    let s = width.min(height) as f32;
    let (w, h) = (width as f32, height as f32);
    from_height_field(width, height, 0.02 * s, move |x, y| {
        let mut best: Option<Sample> = None;
        let mut consider = |c: Sample| {
            if best.is_none_or(|b| c.depth_px > b.depth_px) {
                best = Some(c);
            }
        };
        // Plate: low waves plus two carved grooves (valleys) and a raised rib (ridge).
        let groove = |u: f32, c: f32, wdt: f32| -(-((u - c) / wdt).powi(2)).exp();
        let plate = 0.015 * s * ((x / s * 7.0).sin() * (y / s * 5.0).cos())
            + 0.04 * s * groove(y, -0.36 * h, 0.025 * s)
            + 0.04 * s * groove(x, 0.40 * w, 0.02 * s)
            - 0.035 * s * groove(x, -0.05 * w, 0.015 * s);
        let stripe = ((x + 0.5 * y) / (0.06 * s)).floor() as i32 % 5 == 0;
        consider(Sample {
            object: 0,
            depth_px: plate,
            albedo: if stripe { [0.70, 0.62, 0.50] } else { [0.86, 0.82, 0.74] },
        });
        // Sphere with latitude stripes.
        let (sx, sy, sr) = (-0.27 * w, 0.10 * h, 0.22 * s);
        let r2 = (x - sx).powi(2) + (y - sy).powi(2);
        if r2 < sr * sr {
            let band = (((y - sy) / sr * 3.0 + 4.0).floor() as i32).rem_euclid(2);
            consider(Sample {
                object: 1,
                depth_px: 0.05 * s + (sr * sr - r2).sqrt(),
                albedo: if band == 0 {
                    [0.78, 0.25, 0.16]
                } else {
                    [0.92, 0.74, 0.32]
                },
            });
        }
        // A cylinder lying along x.
        let (cy0, cr) = (-0.18 * h, 0.10 * s);
        if (y - cy0).abs() < cr && x > -0.05 * w && x < 0.45 * w {
            consider(Sample {
                object: 2,
                depth_px: 0.02 * s + (cr * cr - (y - cy0).powi(2)).sqrt(),
                albedo: [0.22, 0.40, 0.72],
            });
        }
        // A two-step box.
        let (bx, by, bw, bh) = (0.20 * w, 0.22 * h, 0.14 * s, 0.12 * s);
        if (x - bx).abs() < bw && (y - by).abs() < bh {
            let upper = x > bx;
            consider(Sample {
                object: if upper { 4 } else { 3 },
                depth_px: if upper { 0.22 * s } else { 0.12 * s },
                albedo: [0.30, 0.58, 0.34],
            });
        }
        // A dome with a dimple: a saddle ring where suggestive contours live.
        let (dx0, dy0, dr) = (-0.05 * w, -0.30 * h, 0.13 * s);
        let d2 = ((x - dx0).powi(2) + (y - dy0).powi(2)) / (dr * dr);
        if d2 < 1.0 {
            let dome = 0.6 * dr * (1.0 - d2) * (1.0 - d2) - 0.25 * dr * (-d2 * 12.0).exp();
            if dome > plate {
                consider(Sample {
                    object: 0,
                    depth_px: dome.max(plate),
                    albedo: [0.80, 0.60, 0.52],
                });
            }
        }
        best
    })
}

/// Build an RGBN image from a height field: normals by central differences of `scene`
/// (never across objects), depth edges where a neighbour is nearer by more than
/// `step_px`, pointing at it.
pub fn from_height_field(
    width: usize,
    height: usize,
    step_px: f32,
    scene: impl Fn(f32, f32) -> Option<Sample>,
) -> Rgbn {
    let mut out = Rgbn::empty(width, height);
    let mut depth = vec![f32::NEG_INFINITY; width * height];
    const EPS: f32 = 0.01;
    for row in 0..height {
        for col in 0..width {
            let (x, y) = centred_xy(col, row, width, height);
            let Some(c) = scene(x, y) else { continue };
            let i = out.index(col, row);
            let slope = |dx: f32, dy: f32| -> f32 {
                let plus = scene(x + dx, y + dy).filter(|s| s.object == c.object);
                let minus = scene(x - dx, y - dy).filter(|s| s.object == c.object);
                let e = dx.abs() + dy.abs();
                match (plus, minus) {
                    (Some(a), Some(b)) => (a.depth_px - b.depth_px) / (2.0 * e),
                    (Some(a), None) => (a.depth_px - c.depth_px) / e,
                    (None, Some(b)) => (c.depth_px - b.depth_px) / e,
                    (None, None) => 0.0,
                }
            };
            let (p, q) = (slope(EPS, 0.0), slope(0.0, EPS));
            let inv = 1.0 / (1.0 + p * p + q * q).sqrt();
            out.normal[i] = [-p * inv, -q * inv, inv];
            out.albedo[i] = c.albedo;
            out.mask[i] = true;
            out.confidence[i] = 1.0;
            out.inliers[i] = 8;
            depth[i] = c.depth_px;
        }
    }
    let mut strength = vec![0.0f32; width * height];
    let mut dir = vec![[0.0f32; 2]; width * height];
    for row in 0..height {
        for col in 0..width {
            let i = out.index(col, row);
            if !out.mask[i] {
                continue;
            }
            let mut d = [0.0f32; 2];
            for (dc, dr) in [(1i32, 0i32), (-1, 0), (0, 1), (0, -1)] {
                let (c2, r2) = (col as i32 + dc, row as i32 + dr);
                if c2 < 0 || r2 < 0 || c2 >= width as i32 || r2 >= height as i32 {
                    continue;
                }
                let j = out.index(c2 as usize, r2 as usize);
                if out.mask[j] && depth[j] - depth[i] > step_px {
                    d[0] += dc as f32;
                    d[1] -= dr as f32;
                }
            }
            let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
            if len > 0.0 {
                strength[i] = 1.0;
                dir[i] = [d[0] / len, d[1] / len];
            }
        }
    }
    out.edges = Some(DepthEdges {
        strength,
        occluder_dir: dir,
    });
    out
}

/// Deterministic per-pixel noise in -1..1 (an integer hash), for adding sensor-like noise
/// to synthetic normals without a random-number generator.
#[inline]
pub fn hash_noise(i: u64, seed: u64) -> f32 {
    let mut z = i.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ seed.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 40) as f32 / (1u64 << 23) as f32 - 1.0
}

/// Perturb the normals by about `sigma_rad` radians of noise (renormalised), like a
/// photometric-stereo solve would.
pub fn add_normal_noise(rgbn: &mut Rgbn, sigma_rad: f32, seed: u64) {
    for i in 0..rgbn.pixels() {
        if !rgbn.mask[i] {
            continue;
        }
        let n = rgbn.normal[i];
        let k = i as u64 * 3;
        // Sum of two uniforms has σ = sqrt(2/3) for unit half-width.
        let s = sigma_rad / (2.0f32 / 3.0).sqrt();
        let e = [0, 1, 2].map(|c| s * 0.5 * (hash_noise(k + c, seed) + hash_noise(k + c, seed ^ 0xABCD)));
        let m = [n[0] + e[0], n[1] + e[1], n[2] + e[2]];
        let len = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
        if len > 1e-6 {
            rgbn.normal[i] = m.map(|v| v / len);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_records_its_step_pointing_at_the_box() {
        let b = box_with_step(80, 60);
        let e = b.edges.as_ref().unwrap();
        // Left of the box, on the plane, the occluder is to the right.
        let row = 30;
        let col = (0..80).find(|&c| e.strength[row * 80 + c] > 0.0).unwrap();
        assert!(col < 40);
        assert_eq!(e.occluder_dir[row * 80 + col], [1.0, 0.0]);
        assert!(b.normal.iter().all(|n| n.iter().all(|v| v.is_finite())));
    }

    #[test]
    fn noise_is_centred_and_bounded() {
        let v: Vec<f32> = (0..10000).map(|i| hash_noise(i, 7)).collect();
        let mean = v.iter().sum::<f32>() / v.len() as f32;
        assert!(mean.abs() < 0.03);
        assert!(v.iter().all(|x| (-1.0..=1.0).contains(x)));
    }
}
