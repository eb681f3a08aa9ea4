//! Visibility of a light from a depth map: which pixels a directional or point light
//! reaches without the depth field rising above the straight segment towards it
//! (Lopez-Moreno et al. 2011, §4.2).
//!
//! Coordinates: pixel (col, row) has its centre at (col, row); a point light is given by
//! its image column and row (row down) and its height in depth pixels, the unit of
//! [`integrate`](super::integrate)'s depth. A directional light is a unit vector towards
//! the light in the camera frame (x right, y up, z towards the camera).
//!
//! Both step along a ray one pixel at a time on its major axis (the axis along which the
//! light's image direction changes most) and read the depth where the ray crosses that
//! column or row by linear interpolation between the two pixels it passes between
//! (pixels outside the mask do not count; if only one of the two is inside, its depth is
//! used). Nearest-pixel sampling (Bresenham) would put the ray up to half a pixel
//! sideways, which on a steep smooth surface is depth enough to shadow it by itself.
//!
//! * [`reference()`] marches every pixel's own ray to the image border (or to the foot of
//!   a point light). O(pixels × path length).
//! * [`sweep`] is O(pixels): it visits pixels in order of their distance to the light
//!   (layers along the major axis for a directional light, square rings around the foot
//!   for a point light) and carries a horizon from the layer before. For a directional
//!   light, with `t` the major coordinate towards the light and `s` the ray's rise per
//!   step, a pixel is shadowed iff the highest `h = Z − t·s` ahead of it exceeds its own
//!   `h` plus the bias; the horizon one step ahead is the interpolated depth there and the
//!   interpolated horizon of the two pixels there. For a point light at height `p_z` the
//!   carried value is the least `(p_z − Z_r + bias)/d_r` over the path (`d_r` the
//!   image distance to the foot), and a pixel at distance `d` is lit iff
//!   `(p_z − Z)/d` does not exceed it.
//!
//! For lights along a pixel axis the interpolation weights are 1 and 0, both algorithms
//! compare the same numbers, and they agree bit for bit. Otherwise the sweep's horizon
//! interpolates maxima where the reference takes the maximum of interpolations, which
//! differs where a ray grazes the depth: along the sides of cast shadows, within a pixel
//! (98.5–99.3% of pixels agree on the simulator's scene and on integrated depth). Pixels outside the mask neither block nor
//! receive light (they are reported unlit).

use rayon::prelude::*;

/// A light that casts shadows on a depth map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LightSource {
    /// Unit direction towards the light, camera frame.
    Directional([f32; 3]),
    /// Image column, image row (row down) and height in depth pixels.
    Point([f32; 3]),
}

impl LightSource {
    /// Unit direction from the surface point at (col, row, z) towards the light.
    pub fn direction_at(&self, col: f32, row: f32, z: f32) -> [f32; 3] {
        match *self {
            LightSource::Directional(d) => d,
            LightSource::Point([pc, pr, pz]) => {
                let v = [pc - col, row - pr, pz - z];
                let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                if len > 1e-6 {
                    v.map(|c| c / len)
                } else {
                    [0.0, 0.0, 1.0]
                }
            }
        }
    }
}

/// The depth map and the pixels it holds.
#[derive(Debug, Clone, Copy)]
pub struct DepthMap<'a> {
    pub width: usize,
    pub height: usize,
    /// Depth in pixels towards the camera, row-major.
    pub z: &'a [f32],
    pub mask: &'a [bool],
}

/// How a directional light crosses the image: the axis stepped by whole pixels, the
/// step's sign, the minor-axis change per step (|m| ≤ 1) and the ray's rise per step.
#[derive(Debug, Clone, Copy)]
struct March {
    /// True when the major axis is the column.
    major_col: bool,
    sign: i64,
    minor_per_step: f64,
    rise_per_step: f64,
}

fn march_of(dir: [f32; 3]) -> Option<March> {
    let (dc, dr, dz) = (f64::from(dir[0]), -f64::from(dir[1]), f64::from(dir[2]));
    let (major, minor, major_col) = if dc.abs() >= dr.abs() {
        (dc, dr, true)
    } else {
        (dr, dc, false)
    };
    // Straight overhead (or no direction at all): no ray ever leaves the pixel sideways.
    if major.abs() <= 1e-7 * dz.abs().max(1e-30) || major.abs() < 1e-12 {
        return None;
    }
    Some(March {
        major_col,
        sign: if major > 0.0 { 1 } else { -1 },
        minor_per_step: minor / major.abs(),
        rise_per_step: dz / major.abs(),
    })
}

/// `h = Z − t·s`: the depth relative to a ray's height, with t the major-axis coordinate
/// towards the light.
#[inline]
fn rel_height(z: f64, t: i64, rise: f64) -> f64 {
    z - t as f64 * rise
}

/// The pixel index of (major, minor) coordinates, if inside the image.
#[inline]
fn index_of(map: &DepthMap<'_>, major_col: bool, major: i64, minor: i64) -> Option<usize> {
    let (c, r) = if major_col { (major, minor) } else { (minor, major) };
    (c >= 0 && r >= 0 && (c as usize) < map.width && (r as usize) < map.height)
        .then(|| r as usize * map.width + c as usize)
}

/// The weighted mean of `value` over the two pixels at `major` that the exact minor
/// coordinate `minor` falls between, over those that `value` gives a number for; `None`
/// when neither does.
#[inline]
fn interpolate(
    map: &DepthMap<'_>,
    major_col: bool,
    major: i64,
    minor: f64,
    value: impl Fn(usize) -> Option<f64>,
) -> Option<f64> {
    let m0 = minor.floor();
    let f = minor - m0;
    let (mut s, mut sw) = (0.0f64, 0.0f64);
    for (m, w) in [(m0 as i64, 1.0 - f), (m0 as i64 + 1, f)] {
        if w <= 0.0 {
            continue;
        }
        if let Some(v) = index_of(map, major_col, major, m).and_then(&value) {
            s += w * v;
            sw += w;
        }
    }
    (sw > 0.0).then(|| if sw == 1.0 { s } else { s / sw })
}

/// Which pixels the light reaches, by marching every pixel's own ray (the reference).
/// `bias_px`: how far the depth must rise above the ray to block it.
pub fn reference(map: &DepthMap<'_>, light: LightSource, bias_px: f32) -> Vec<bool> {
    let (w, h) = (map.width, map.height);
    (0..w * h)
        .into_par_iter()
        .map(|i| map.mask[i] && !ray_blocked(map, light, f64::from(bias_px), i % w, i / w))
        .collect()
}

fn ray_blocked(map: &DepthMap<'_>, light: LightSource, bias: f64, col: usize, row: usize) -> bool {
    let zq = f64::from(map.z[row * map.width + col]);
    let depth = |j: usize| map.mask[j].then(|| f64::from(map.z[j]));
    match light {
        LightSource::Directional(dir) => {
            let Some(m) = march_of(dir) else {
                return dir[2] <= 0.0;
            };
            let (q_major, q_minor) = if m.major_col {
                (col as i64, row as i64)
            } else {
                (row as i64, col as i64)
            };
            let hq = rel_height(zq, q_major * m.sign, m.rise_per_step) + bias;
            let limit = if m.major_col { map.width } else { map.height } as i64;
            let mut k = 1i64;
            loop {
                let major = q_major + k * m.sign;
                if major < 0 || major >= limit {
                    return false;
                }
                let minor = q_minor as f64 + k as f64 * m.minor_per_step;
                if minor <= -1.0 || minor >= (if m.major_col { map.height } else { map.width }) as f64 {
                    return false;
                }
                if let Some(z) = interpolate(map, m.major_col, major, minor, depth) {
                    if rel_height(z, major * m.sign, m.rise_per_step) > hq {
                        return true;
                    }
                }
                k += 1;
            }
        }
        LightSource::Point([pc, pr, pz]) => {
            let (fc, fr, pz) = (f64::from(pc), f64::from(pr), f64::from(pz));
            let (dc, dr) = (fc - col as f64, fr - row as f64);
            let dq = (dc * dc + dr * dr).sqrt();
            if dq < 1e-9 {
                return pz <= zq;
            }
            let gq = (pz - zq) / dq;
            let major_col = dc.abs() >= dr.abs();
            let (q_major, q_minor, d_major, d_minor) = if major_col {
                (col as i64, row as f64, dc, dr)
            } else {
                (row as i64, col as f64, dr, dc)
            };
            let sign = if d_major > 0.0 { 1 } else { -1 };
            let steps = d_major.abs().floor() as i64;
            for k in 1..=steps {
                let t = k as f64 / d_major.abs();
                let major = q_major + k * sign;
                let minor = q_minor + t * d_minor;
                if index_of(map, major_col, major, minor.floor() as i64)
                    .or_else(|| index_of(map, major_col, major, minor.floor() as i64 + 1))
                    .is_none()
                {
                    return false;
                }
                if let Some(z) = interpolate(map, major_col, major, minor, depth) {
                    let d = (dq * (1.0 - t)).max(1e-6);
                    if (pz - z + bias) / d < gq {
                        return true;
                    }
                }
            }
            false
        }
    }
}

/// Which pixels the light reaches, in O(pixels) (see the module doc).
pub fn sweep(map: &DepthMap<'_>, light: LightSource, bias_px: f32) -> Vec<bool> {
    match light {
        LightSource::Directional(dir) => match march_of(dir) {
            Some(m) => directional_sweep(map, m, f64::from(bias_px)),
            None => map.mask.iter().map(|&m| m && dir[2] > 0.0).collect(),
        },
        LightSource::Point(p) => point_sweep(map, p, f64::from(bias_px)),
    }
}

fn directional_sweep(map: &DepthMap<'_>, m: March, bias: f64) -> Vec<bool> {
    let (w, h) = (map.width, map.height);
    let (nmaj, nmin) = if m.major_col { (w, h) } else { (h, w) };
    let at = |major: usize, minor: usize| {
        if m.major_col {
            minor * w + major
        } else {
            major * w + minor
        }
    };
    let mut lit = vec![false; w * h];
    // The horizon (highest h ahead, −∞ for none) of the layer just done, per minor index.
    let mut ahead = vec![f64::NEG_INFINITY; nmin];
    let mut here = vec![f64::NEG_INFINITY; nmin];
    let mut h_ahead = vec![f64::NAN; nmin];
    let mut h_here = vec![f64::NAN; nmin];
    let mut lit_here = vec![false; nmin];
    // From the light side: the layer ahead of a pixel comes first.
    let order: Vec<usize> = if m.sign > 0 {
        (0..nmaj).rev().collect()
    } else {
        (0..nmaj).collect()
    };
    for (n, &major) in order.iter().enumerate() {
        let t = major as i64 * m.sign;
        let first = n == 0;
        let mask_of = |minor: usize| map.mask[at(major, minor)];
        (here.par_iter_mut(), h_here.par_iter_mut(), lit_here.par_iter_mut())
            .into_par_iter()
            .enumerate()
            .for_each(|(minor, (hz, hh, lt))| {
                let i = at(major, minor);
                *hh = if mask_of(minor) {
                    rel_height(f64::from(map.z[i]), t, m.rise_per_step)
                } else {
                    f64::NAN
                };
                if first {
                    *hz = f64::NEG_INFINITY;
                    *lt = mask_of(minor);
                    return;
                }
                // Where this pixel's ray crosses the layer ahead.
                let pos = minor as f64 + m.minor_per_step;
                let sample = |v: &[f64], skip_nan: bool| -> Option<f64> {
                    let m0 = pos.floor();
                    let f = pos - m0;
                    let (mut s, mut sw) = (0.0f64, 0.0f64);
                    for (k, wt) in [(m0 as i64, 1.0 - f), (m0 as i64 + 1, f)] {
                        if wt <= 0.0 || k < 0 || k as usize >= nmin {
                            continue;
                        }
                        let x = v[k as usize];
                        if (skip_nan && x.is_nan()) || x == f64::NEG_INFINITY {
                            continue;
                        }
                        s += wt * x;
                        sw += wt;
                    }
                    (sw > 0.0).then(|| if sw == 1.0 { s } else { s / sw })
                };
                // h is constant along a ray, so the h of the layer ahead compares directly.
                let direct = sample(&h_ahead, true).unwrap_or(f64::NEG_INFINITY);
                let beyond = sample(&ahead, false).unwrap_or(f64::NEG_INFINITY);
                *hz = direct.max(beyond);
                *lt = mask_of(minor) && *hz <= *hh + bias;
            });
        for minor in 0..nmin {
            lit[at(major, minor)] = lit_here[minor];
        }
        std::mem::swap(&mut ahead, &mut here);
        std::mem::swap(&mut h_ahead, &mut h_here);
    }
    lit
}

fn point_sweep(map: &DepthMap<'_>, p: [f32; 3], bias: f64) -> Vec<bool> {
    let (w, h) = (map.width as i64, map.height as i64);
    let (fc, fr, pz) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
    // Rings are centred on the pixel nearest the foot (it may lie outside the image).
    let (c0, r0) = (fc.round() as i64, fr.round() as i64);
    let ring_of = |c: i64, r: i64| (c - c0).abs().max((r - r0).abs());
    let d_max = [(0, 0), (w - 1, 0), (0, h - 1), (w - 1, h - 1)]
        .iter()
        .map(|&(c, r)| ring_of(c, r))
        .max()
        .unwrap_or(0);
    let d_min = (0 - c0).max(c0 - (w - 1)).max(0).max((0 - r0).max(r0 - (h - 1)).max(0));
    let idx = |c: i64, r: i64| (r * w + c) as usize;
    // Per pixel: the least block ratio over its path beyond itself (+∞ for none).
    let mut path_min = vec![f64::INFINITY; (w * h) as usize];
    let mut lit = vec![false; (w * h) as usize];
    let depth = |j: usize| map.mask[j].then(|| f64::from(map.z[j]));
    let mut visit = |c: i64, r: i64, path_min: &mut Vec<f64>| {
        let i = idx(c, r);
        let (dc, dr) = (c0 - c, r0 - r);
        let major = dc.abs().max(dr.abs());
        let mut m = f64::INFINITY;
        if major > 0 {
            // One major-axis step towards the foot, on the line to the foot's pixel: the
            // two pixels there lie on the ring before this one.
            let major_col = dc.abs() >= dr.abs();
            let (q_major, q_minor, d_minor) = if major_col {
                (c, r as f64, dr as f64)
            } else {
                (r, c as f64, dc as f64)
            };
            let sign = if major_col { dc.signum() } else { dr.signum() };
            let next = q_major + sign;
            let minor = q_minor + d_minor / major as f64;
            let (sc, sr) = if major_col {
                (next as f64, minor)
            } else {
                (minor, next as f64)
            };
            let d = ((fc - sc).powi(2) + (fr - sr).powi(2)).sqrt().max(1e-6);
            let direct = interpolate(map, major_col, next, minor, depth).map(|z| (pz - z + bias) / d);
            let beyond = interpolate(map, major_col, next, minor, |j| {
                let v = path_min[j];
                v.is_finite().then_some(v)
            });
            m = direct.unwrap_or(f64::INFINITY).min(beyond.unwrap_or(f64::INFINITY));
        }
        path_min[i] = m;
        if map.mask[i] {
            let (ec, er) = (fc - c as f64, fr - r as f64);
            let dq = (ec * ec + er * er).sqrt();
            let zq = f64::from(map.z[i]);
            lit[i] = if dq < 1e-9 { pz > zq } else { m >= (pz - zq) / dq };
        }
    };
    for d in d_min..=d_max {
        if d == 0 {
            if c0 >= 0 && r0 >= 0 && c0 < w && r0 < h {
                visit(c0, r0, &mut path_min);
            }
            continue;
        }
        // The ring's top and bottom rows, then its left and right columns between them.
        for r in [r0 - d, r0 + d] {
            if r < 0 || r >= h {
                continue;
            }
            for c in (c0 - d).max(0)..=(c0 + d).min(w - 1) {
                visit(c, r, &mut path_min);
            }
        }
        for c in [c0 - d, c0 + d] {
            if c < 0 || c >= w {
                continue;
            }
            for r in (r0 - d + 1).max(0)..=(r0 + d - 1).min(h - 1) {
                visit(c, r, &mut path_min);
            }
        }
    }
    lit
}

#[cfg(test)]
mod tests {
    use super::*;

    fn agreement(a: &[bool], b: &[bool], mask: &[bool]) -> f64 {
        let n = mask.iter().filter(|&&m| m).count().max(1);
        let same = (0..a.len()).filter(|&i| mask[i] && a[i] == b[i]).count();
        same as f64 / n as f64
    }

    /// A bumpy height field with walls: hills, a box and noise.
    fn terrain(w: usize, h: usize) -> Vec<f32> {
        (0..w * h)
            .map(|i| {
                let (c, r) = ((i % w) as f32, (i / w) as f32);
                let hill = 14.0 * (-((c - 20.0).powi(2) + (r - 18.0).powi(2)) / 60.0).exp();
                let wall = if (40.0..48.0).contains(&c) && (10.0..30.0).contains(&r) {
                    9.0
                } else {
                    0.0
                };
                hill + wall + 2.0 * (c * 0.7).sin() * (r * 0.45).cos()
            })
            .collect()
    }

    #[test]
    fn sweep_equals_the_reference_bit_for_bit_along_axes() {
        let (w, h) = (64, 40);
        let z = terrain(w, h);
        let mut mask = vec![true; w * h];
        mask[5 * w + 7] = false;
        let map = DepthMap {
            width: w,
            height: h,
            z: &z,
            mask: &mask,
        };
        for dir in [
            [1.0f32, 0.0, 0.6],
            [-1.0, 0.0, 0.3],
            [0.0, 1.0, 0.8],
            [0.0, -1.0, 0.2],
            [0.0, 0.0, 1.0],
        ] {
            let len = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
            let l = LightSource::Directional(dir.map(|v| v / len));
            let (s, r) = (sweep(&map, l, 0.05), reference(&map, l, 0.05));
            assert_eq!(s, r, "{dir:?}");
            assert!(
                s.iter().any(|&v| v) && (dir[2] == 1.0 || s.iter().any(|&v| !v)),
                "{dir:?}"
            );
        }
    }

    /// The worst agreement of sweep and reference over 16 directional and 16 point lights
    /// all round, at elevations from 14° to 60°.
    fn worst_agreement(map: &DepthMap<'_>, bias: f32) -> f64 {
        let (w, h) = (map.width as f32, map.height as f32);
        let mut worst: f64 = 1.0;
        for k in 0..16 {
            let a = k as f32 * 0.39 + 0.1;
            let elev = 0.25 + 0.04 * k as f32;
            let d = [
                a.cos() * (1.0 - elev * elev).sqrt(),
                a.sin() * (1.0 - elev * elev).sqrt(),
                elev,
            ];
            let l = LightSource::Directional(d);
            worst = worst.min(agreement(&sweep(map, l, bias), &reference(map, l, bias), map.mask));
            let p = LightSource::Point([
                a.cos() * 0.7 * w + 0.5 * w,
                a.sin() * 0.7 * h + 0.5 * h,
                0.15 * w + 0.02 * w * k as f32,
            ]);
            worst = worst.min(agreement(&sweep(map, p, bias), &reference(map, p, bias), map.mask));
        }
        worst
    }

    #[test]
    fn sweep_agrees_with_the_reference_at_any_angle() {
        use crate::sim::scene::{Projection, Scene, SceneKind};
        // The simulator's default scene (ripples, a smooth bump, walls) on its true depth.
        let s = Scene::build(SceneKind::Default, 256, 192, Projection::Orthographic, 0);
        let all = vec![true; 256 * 192];
        let map = DepthMap {
            width: 256,
            height: 192,
            z: &s.height_px,
            mask: &all,
        };
        let sim = worst_agreement(&map, 0.5);
        // The integrated depth of the noisy demo scene, masked.
        let mut demo = crate::rgbn::synthetic::demo(160, 120);
        crate::rgbn::synthetic::add_normal_noise(&mut demo, 0.03, 3);
        let z = crate::rgbn::integrate::depth_from_normals(&demo);
        let map = DepthMap {
            width: 160,
            height: 120,
            z: &z.data,
            mask: &demo.mask,
        };
        let integrated = worst_agreement(&map, 0.5);
        // Ripples of 2 px every 9 px under a bias of 0.05 px: grazing rays everywhere,
        // where interpolated maxima and maxima of interpolations part most.
        let (w, h) = (72, 56);
        let z = terrain(w, h);
        let mask = vec![true; w * h];
        let rough = worst_agreement(
            &DepthMap {
                width: w,
                height: h,
                z: &z,
                mask: &mask,
            },
            0.05,
        );
        eprintln!("sweep = reference: sim {sim:.5}, integrated demo {integrated:.5}, rough terrain {rough:.5}");
        // Measured: 0.985 (sim), 0.993 (integrated demo), 0.974 (rough terrain). The walls
        // of the sim scene make long shadow sides along which the two part by a pixel.
        assert!(sim >= 0.98 && integrated >= 0.99, "sim {sim}, integrated {integrated}");
        assert!(rough >= 0.97, "rough terrain {rough}");
    }

    #[test]
    fn a_point_light_over_a_flat_floor_lights_all_of_it() {
        let (w, h) = (30, 20);
        let z = vec![0.0; w * h];
        let mask = vec![true; w * h];
        let map = DepthMap {
            width: w,
            height: h,
            z: &z,
            mask: &mask,
        };
        for p in [[10.0, 5.0, 30.0], [-40.0, 70.0, 5.0]] {
            assert!(sweep(&map, LightSource::Point(p), 0.05).iter().all(|&v| v));
            assert!(reference(&map, LightSource::Point(p), 0.05).iter().all(|&v| v));
        }
        // Below the floor nothing is lit.
        assert!(!sweep(&map, LightSource::Point([10.0, 5.0, -3.0]), 0.05)
            .iter()
            .any(|&v| v));
    }
}
