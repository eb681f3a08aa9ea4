//! Suggestive contours (DeCarlo, Finkelstein, Rusinkiewicz, Santella 2003).
//!
//! * Object space: zero crossings of the radial curvature where its derivative along the
//!   view direction's tangent image `w` is positive. We use `κ_r sin²θ` (see
//!   `rgbn::curvature`), which has the same zeros and stays defined facing the camera.
//!   The derivative test is made dimensionless with the feature size like rtsc:
//!   `τ = D_w(κ_r sin²θ) · feature²`, kept when `τ > threshold`, opacity `x / (x + fade)`
//!   with `x = τ - threshold`.
//! * Image space (§4 of the paper): valleys of `n·v` (= n_z here). A pixel is on a valley
//!   when at least a fraction `s` (default 1 − 1/r) of the disc of radius r around it is
//!   strictly brighter and the brightest pixel exceeds it by more than `d`. All counts are
//!   real-valued fractions of the true (masked) disc population — the public shaders'
//!   integer division (`count / (r*r)` → 0) and square-window normalisation are exactly
//!   what this avoids.

use rayon::prelude::*;

use super::strokes::{crossing, LineSample};
use crate::render::canvas::smoothstep;
use crate::rgbn::curvature::CurvatureField;
use crate::rgbn::Rgbn;

/// Below this sin θ the view direction has no usable tangent image (facing the camera).
const MIN_SIN: f32 = 0.05;

/// Object-space suggestive contours from a full-resolution curvature field and the
/// normals of the same scale.
pub fn object_space(
    rgbn: &Rgbn,
    curv: &CurvatureField,
    normals: &[[f32; 3]],
    feature_px: f32,
    threshold: f32,
    fade: f32,
) -> Vec<LineSample> {
    let (w, h) = (rgbn.width, rgbn.height);
    let kr = &curv.radial.data;
    let valid = |i: usize| rgbn.mask[i] && curv.weight.data[i] > 0.5;
    // D_w(kr) by central differences (y up), along ŵ = -(n_x, n_y)/|.|.
    let dw: Vec<f32> = (0..w * h)
        .into_par_iter()
        .map(|i| {
            if !valid(i) {
                return 0.0;
            }
            let n = normals[i];
            let sin = (n[0] * n[0] + n[1] * n[1]).sqrt();
            if sin < MIN_SIN {
                return 0.0;
            }
            let (x, y) = (i % w, i / w);
            let at = |xx: usize, yy: usize| {
                let j = yy * w + xx;
                if valid(j) {
                    kr[j]
                } else {
                    kr[i]
                }
            };
            let gx = 0.5 * (at((x + 1).min(w - 1), y) - at(x.saturating_sub(1), y));
            let gy = 0.5 * (at(x, y.saturating_sub(1)) - at(x, (y + 1).min(h - 1)));
            (-n[0] * gx - n[1] * gy) / sin
        })
        .collect();
    let f2 = feature_px * feature_px;
    let rows: Vec<Vec<LineSample>> = (0..h)
        .into_par_iter()
        .map(|y| {
            let mut out = Vec::new();
            for x in 0..w {
                let i = y * w + x;
                if !valid(i) {
                    continue;
                }
                for (j, horizontal) in [(i + 1, true), (i + w, false)] {
                    if (horizontal && x + 1 >= w) || (!horizontal && y + 1 >= h) || !valid(j) {
                        continue;
                    }
                    let Some(t) = crossing(kr[i], kr[j]) else {
                        continue;
                    };
                    let tau = f2 * (dw[i] + t * (dw[j] - dw[i]));
                    let excess = tau - threshold;
                    if excess > 0.0 {
                        let (sx, sy) = if horizontal {
                            (x as f32 + t, y as f32)
                        } else {
                            (x as f32, y as f32 + t)
                        };
                        out.push(LineSample {
                            x: sx,
                            y: sy,
                            alpha: excess / (excess + fade.max(1e-9)),
                        });
                    }
                }
            }
            out
        })
        .collect();
    rows.into_iter().flatten().collect()
}

/// Image-space suggestive contours on `n_z` (already smoothed by the caller).
pub fn image_space(rgbn: &Rgbn, nz: &[f32], radius_px: f32, brighter_fraction: f32, depth: f32) -> Vec<LineSample> {
    let (w, h) = (rgbn.width, rgbn.height);
    let r = radius_px.max(1.0);
    let s = if brighter_fraction > 0.0 {
        brighter_fraction
    } else {
        1.0 - 1.0 / r
    };
    let ri = r.ceil() as isize;
    let disc: Vec<(isize, isize)> = (-ri..=ri)
        .flat_map(|dy| (-ri..=ri).map(move |dx| (dx, dy)))
        .filter(|&(dx, dy)| (dx * dx + dy * dy) as f32 <= r * r && (dx, dy) != (0, 0))
        .collect();
    // Two exact shortcuts: the disc's maximum is at most the square's, so where the
    // square (a separable max filter) is not `depth` above the centre no disc can be; and
    // the scan stops once more pixels are not brighter than the fraction test allows.
    let sq_max = square_max(nz, &rgbn.mask, w, h, ri.max(0) as usize);
    let max_not_brighter = ((1.0 - s).max(0.0) * disc.len() as f32).floor() as u32 + 1;
    let rows: Vec<Vec<LineSample>> = (0..h)
        .into_par_iter()
        .map(|y| {
            let mut out = Vec::new();
            for x in 0..w {
                let i = y * w + x;
                if !rgbn.mask[i] {
                    continue;
                }
                let v = nz[i];
                if sq_max[i] - v <= depth {
                    continue;
                }
                let (mut total, mut brighter, mut max) = (0u32, 0u32, v);
                for &(dx, dy) in &disc {
                    if total - brighter > max_not_brighter {
                        break;
                    }
                    let (xx, yy) = (x as isize + dx, y as isize + dy);
                    if xx < 0 || yy < 0 || xx >= w as isize || yy >= h as isize {
                        continue;
                    }
                    let j = yy as usize * w + xx as usize;
                    if !rgbn.mask[j] {
                        continue;
                    }
                    total += 1;
                    if nz[j] > v {
                        brighter += 1;
                    }
                    max = max.max(nz[j]);
                }
                // Too many not brighter: the full disc would fail the fraction test too.
                if total == 0 || total - brighter > max_not_brighter {
                    continue;
                }
                let frac = brighter as f32 / total as f32;
                let drop = max - v;
                if frac >= s && drop > depth {
                    out.push(LineSample {
                        x: x as f32,
                        y: y as f32,
                        alpha: smoothstep(depth, 2.0 * depth, drop).max(0.25),
                    });
                }
            }
            out
        })
        .collect();
    rows.into_iter().flatten().collect()
}

/// Maximum of `v` over the masked pixels of the (2r+1)² square around each pixel
/// (−∞ where there are none), rows then columns.
fn square_max(v: &[f32], mask: &[bool], w: usize, h: usize, r: usize) -> Vec<f32> {
    let masked: Vec<f32> = v
        .iter()
        .zip(mask)
        .map(|(&x, &m)| if m { x } else { f32::NEG_INFINITY })
        .collect();
    let mut rows = vec![f32::NEG_INFINITY; w * h];
    rows.par_chunks_mut(w.max(1)).enumerate().for_each(|(y, out)| {
        let src = &masked[y * w..(y + 1) * w];
        for (x, o) in out.iter_mut().enumerate() {
            let (lo, hi) = (x.saturating_sub(r), (x + r).min(w - 1));
            *o = src[lo..=hi].iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
        }
    });
    let mut out = vec![f32::NEG_INFINITY; w * h];
    out.par_chunks_mut(w.max(1)).enumerate().for_each(|(y, o)| {
        let (lo, hi) = (y.saturating_sub(r), (y + r).min(h - 1));
        for yy in lo..=hi {
            for (a, &b) in o.iter_mut().zip(&rows[yy * w..(yy + 1) * w]) {
                *a = a.max(b);
            }
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rgbn::curvature::CurvatureField;
    use crate::rgbn::filter::{Gradient, NZ_MIN};
    use crate::rgbn::synthetic::{self, Sample};

    /// A sinusoidal corrugation z = A sin(x/λ): its inflections facing away from the view
    /// direction are suggestive contours, half of its inflections.
    fn corrugation() -> Rgbn {
        synthetic::from_height_field(120, 60, 1e9, |x, _| {
            Some(Sample {
                object: 0,
                depth_px: 8.0 * (x / 9.0).sin(),
                albedo: [0.5; 3],
            })
        })
    }

    #[test]
    fn sphere_has_none_and_corrugation_has_some() {
        let sph = synthetic::sphere(100, 100, 40.0);
        let g = Gradient::from_rgbn(&sph, NZ_MIN);
        let c = CurvatureField::from_smoothed(&g.smooth(1.0)).full(100, 100);
        let n = g.smooth_full(1.0).normals(&sph.mask);
        assert!(object_space(&sph, &c, &n, 5.0, 0.01, 0.01).is_empty());

        let cor = corrugation();
        let g = Gradient::from_rgbn(&cor, NZ_MIN);
        let c = CurvatureField::from_smoothed(&g.smooth(1.0)).full(120, 60);
        let n = g.smooth_full(1.0).normals(&cor.mask);
        let lines = object_space(&cor, &c, &n, 5.0, 0.01, 0.01);
        assert!(!lines.is_empty());
        // Inflections of 8 sin(x/9) are at x = kπ·9; the line must sit on them.
        for l in &lines {
            let x = l.x - 59.5;
            let k = (x / (9.0 * std::f32::consts::PI)).round();
            assert!((x - k * 9.0 * std::f32::consts::PI).abs() < 1.0, "x = {x}");
        }
    }

    #[test]
    fn image_space_finds_the_dark_valleys_of_ndotv() {
        let cor = corrugation();
        let nz: Vec<f32> = cor.normal.iter().map(|n| n[2]).collect();
        let lines = image_space(&cor, &nz, 4.0, 0.0, 0.02);
        assert!(!lines.is_empty());
        // n_z is darkest at the steepest slope, i.e. at the inflections.
        for l in &lines {
            let x = l.x - 59.5;
            let k = (x / (9.0 * std::f32::consts::PI)).round();
            assert!((x - k * 9.0 * std::f32::consts::PI).abs() < 2.0, "x = {x}");
        }
        let flat = synthetic::box_with_step(60, 40);
        let nz: Vec<f32> = flat.normal.iter().map(|n| n[2]).collect();
        assert!(image_space(&flat, &nz, 4.0, 0.0, 0.02).len() < 40);
    }
}
