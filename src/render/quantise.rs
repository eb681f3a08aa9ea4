//! Toon shading over a quantised palette: the albedo is smoothed by a colour-only
//! edge-aware filter (the domain transform, or the exact-near-steps joint bilateral with
//! `exact_steps`) so that texture noise does not become palette speckle, clustered by
//! k-means in CIE L*a*b* (perceptually even clusters), and each pixel takes its cluster's
//! colour before the toon tone is applied.

use rayon::prelude::*;

use super::canvas::{paint_masked, Canvas};
use super::toon::{toon_normals, toon_tone};
use super::Ctx;
use crate::rgbn::bilateral::{bilateral_albedo, BilateralParams, Method};
use crate::rgbn::lab::{lab_from_linear_rgb, lab_from_linear_rgb_each, linear_rgb_from_lab};
use crate::rgbn::synthetic::hash_noise;

crate::style_params! {
    pub struct QuantiseParams {
        /// Number of palette colours.
        colours: usize = 16,
        /// Colour-only edge-aware smoothing before clustering: spatial sigma, pixels.
        sigma_px: f32 = 4.0,
        /// Colour-only smoothing: colour sigma, CIE Lab ΔE.
        sigma_colour: f32 = 10.0,
        /// Exact bilateral sums near colour steps (off: the domain transform alone, 0.06 ΔE mean difference on the demo scene before the palette snaps it).
        exact_steps: bool = false,
        /// k-means (Lloyd) iterations.
        iterations: usize = 12,
        /// Pixels sampled to fit the palette (all pixels are then assigned).
        sample: usize = 65536,
        /// Seed of the sampling and k-means++ initialisation.
        seed: u64 = 1,
    }
}

#[inline]
fn dist2(a: [f32; 3], b: [f32; 3]) -> f32 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}

fn nearest(c: [f32; 3], centres: &[[f32; 3]]) -> usize {
    let mut best = (f32::MAX, 0);
    for (k, m) in centres.iter().enumerate() {
        let d = dist2(c, *m);
        if d < best.0 {
            best = (d, k);
        }
    }
    best.1
}

/// [`nearest`] for many points: centres in the outer loop and points in the inner one,
/// structure of arrays, so the distance and the running minimum run in vector lanes
/// (the palette assignment visits every pixel).
fn nearest_many(points: &[[f32; 3]], centres: &[[f32; 3]]) -> Vec<u32> {
    let n = points.len();
    let (l, a, b): (Vec<f32>, Vec<f32>, Vec<f32>) = (
        points.iter().map(|p| p[0]).collect(),
        points.iter().map(|p| p[1]).collect(),
        points.iter().map(|p| p[2]).collect(),
    );
    let mut best = vec![f32::MAX; n];
    let mut which = vec![0u32; n];
    for (k, m) in centres.iter().enumerate() {
        for j in 0..n {
            let d = (l[j] - m[0]).powi(2) + (a[j] - m[1]).powi(2) + (b[j] - m[2]).powi(2);
            // Strictly less: ties keep the first centre, as in `nearest`.
            if d < best[j] {
                best[j] = d;
                which[j] = k as u32;
            }
        }
    }
    which
}

/// k-means of `points` into at most `k` centres (k-means++ seeding, deterministic).
pub fn kmeans(points: &[[f32; 3]], k: usize, iterations: usize, seed: u64) -> Vec<[f32; 3]> {
    if points.is_empty() || k == 0 {
        return Vec::new();
    }
    let uniform = |i: u64| 0.5 * (hash_noise(i, seed) + 1.0);
    let mut centres = vec![points[(uniform(0) * (points.len() - 1) as f32) as usize]];
    let mut d2: Vec<f32> = points.iter().map(|p| dist2(*p, centres[0])).collect();
    while centres.len() < k.min(points.len()) {
        let total: f64 = d2.iter().map(|&v| f64::from(v)).sum();
        if total <= 0.0 {
            break;
        }
        let target = f64::from(uniform(centres.len() as u64)) * total;
        let mut acc = 0.0;
        let mut pick = points.len() - 1;
        for (i, &v) in d2.iter().enumerate() {
            acc += f64::from(v);
            if acc >= target {
                pick = i;
                break;
            }
        }
        let c = points[pick];
        centres.push(c);
        d2.par_iter_mut()
            .zip(points.par_iter())
            .for_each(|(d, p)| *d = d.min(dist2(*p, c)));
    }
    for _ in 0..iterations {
        let sums = points
            .par_iter()
            .fold(
                || vec![([0.0f64; 3], 0usize); centres.len()],
                |mut acc, p| {
                    let k = nearest(*p, &centres);
                    for c in 0..3 {
                        acc[k].0[c] += f64::from(p[c]);
                    }
                    acc[k].1 += 1;
                    acc
                },
            )
            .reduce(
                || vec![([0.0f64; 3], 0usize); centres.len()],
                |mut a, b| {
                    for (x, y) in a.iter_mut().zip(b) {
                        for c in 0..3 {
                            x.0[c] += y.0[c];
                        }
                        x.1 += y.1;
                    }
                    a
                },
            );
        for (c, (s, n)) in centres.iter_mut().zip(sums) {
            if n > 0 {
                *c = s.map(|v| (v / n as f64) as f32);
            }
        }
    }
    centres
}

/// Per-pixel palette colour (linear RGB, display-scaled) and the palette itself.
pub fn quantised_albedo(ctx: &Ctx<'_>, p: &QuantiseParams) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let rgbn = ctx.rgbn;
    let smoothed = if p.sigma_px > 0.0 {
        let bp = BilateralParams {
            sigma_spatial_px: p.sigma_px,
            sigma_colour_lab: p.sigma_colour,
            sigma_normal: 0.0,
            guide_smooth_px: 0.0,
        };
        // The smoothing only has to keep texture noise out of the palette: every pixel
        // is then snapped to one of a few colours, so by default the domain transform's
        // few-percent departure from the Gaussian bilateral near moderate steps is not
        // worth the exact sums there (a third of the filter's time).
        let method = if p.exact_steps {
            Method::Fast
        } else {
            Method::DomainTransform
        };
        bilateral_albedo(rgbn, &bp, ctx.white, method)
    } else {
        rgbn.albedo.clone()
    };
    // Lab is needed at the sampled pixels to fit the palette and at every pixel once
    // to assign it, so it is computed where it is used rather than stored.
    let inv_white = 1.0 / ctx.white.max(1e-6);
    let rgb_at = |i: usize| {
        smoothed[i].map(|v| {
            if v.is_finite() {
                (v * inv_white).clamp(0.0, 1.0)
            } else {
                0.0
            }
        })
    };
    let lab_at = |i: usize| lab_from_linear_rgb(rgb_at(i));
    let inside: Vec<usize> = (0..rgbn.pixels()).filter(|&i| rgbn.mask[i]).collect();
    let step = (inside.len() / p.sample.max(1)).max(1);
    let sample: Vec<[f32; 3]> = inside.iter().step_by(step).map(|&i| lab_at(i)).collect();
    let centres = kmeans(&sample, p.colours.max(1), p.iterations, p.seed);
    let palette: Vec<[f32; 3]> = centres.iter().map(|&c| linear_rgb_from_lab(c)).collect();
    let mut out = vec![[0.0f32; 3]; rgbn.pixels()];
    if !centres.is_empty() {
        const CHUNK: usize = 1024;
        out.par_chunks_mut(CHUNK).enumerate().for_each(|(c, o)| {
            let i0 = c * CHUNK;
            let mut lab = vec![[0.0f32; 3]; o.len()];
            lab_from_linear_rgb_each(&mut lab, |j| rgb_at(i0 + j));
            let k = nearest_many(&lab, &centres);
            for (j, px) in o.iter_mut().enumerate() {
                if rgbn.mask[i0 + j] {
                    *px = palette[k[j] as usize];
                }
            }
        });
    }
    (out, palette)
}

pub fn toon_colour(ctx: &Ctx<'_>) -> Canvas {
    let tp = &ctx.params.toon;
    // Colour and shading are filtered independently; their serial parts overlap.
    let ((albedo, _), normals) = rayon::join(|| quantised_albedo(ctx, &ctx.params.quantise), || toon_normals(ctx, tp));
    let tone = toon_tone(&normals, ctx.light, tp);
    paint_masked(ctx.rgbn, ctx.paper, |i| albedo[i].map(|c| (c * tone[i]).min(1.0)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kmeans_finds_well_separated_clusters() {
        let mut pts = Vec::new();
        for i in 0..300 {
            let j = (i % 3) as f32;
            pts.push([j * 30.0 + (i as f32 * 0.01).sin(), 10.0, -5.0]);
        }
        let c = kmeans(&pts, 3, 10, 4);
        let mut xs: Vec<f32> = c.iter().map(|v| v[0]).collect();
        xs.sort_by(f32::total_cmp);
        assert!(
            (xs[0] - 0.0).abs() < 2.0 && (xs[1] - 30.0).abs() < 2.0 && (xs[2] - 60.0).abs() < 2.0,
            "{xs:?}"
        );
        assert!(kmeans(&[], 4, 3, 1).is_empty());
        let many = nearest_many(&pts, &c);
        for (p, k) in pts.iter().zip(&many) {
            assert_eq!(*k as usize, nearest(*p, &c));
        }
        assert_eq!(kmeans(&pts[..2], 16, 3, 1).len(), 2);
    }
}
