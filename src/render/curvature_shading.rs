//! Multi-scale mean-curvature shading (Toler-Franklin et al. 2007, eq. 10).
//!
//! At each scale σ_i the mean curvature H_i is made dimensionless by σ_i (a bump of the
//! size of the scale gives σ_i·H_i ≈ 1 whatever its size in pixels), weighted by k_i and
//! summed: `t = tanh(gain · Σ k_i σ_i H_i / Σ k_i)`. Convex (t > 0) lightens towards white,
//! concave (t < 0) darkens towards black, each scaled by `contrast`; `light` and `dark`
//! modes keep only one of the two, like an accessibility or a highlight pass.

use rayon::prelude::*;

use super::canvas::{display_albedo, lerp3, paint_masked, Canvas};
use super::params::{Numbers, ToneMode};
use super::Ctx;
use crate::rgbn::curvature::CurvatureField;
use crate::rgbn::filter::{Gradient, NZ_MIN};
use crate::rgbn::plane::{upsample, Plane};
use crate::rgbn::pyramid::{geometric_sigmas, ScaleSpace};

crate::style_params! {
    pub struct CurvatureParams {
        /// Number of scales.
        scales: usize = 5,
        /// Finest scale, Gaussian sigma in pixels.
        sigma0_px: f32 = 1.0,
        /// Ratio between successive scales.
        ratio: f32 = 2.0,
        /// Per-scale weights k_i, fine to coarse (empty: all equal).
        weights: Numbers = Numbers(Vec::new()),
        /// Gain before the tanh.
        gain: f32 = 4.0,
        /// How far convex/concave move towards white/black (0..1).
        contrast: f32 = 0.8,
        /// both, light (lighten convex only) or dark (darken concave only).
        mode: ToneMode = ToneMode::Both,
        /// Shade the albedo (false: a mid-grey base).
        albedo: bool = true,
    }
}

/// Σ k_i σ_i H_i / Σ k_i at full resolution.
pub fn multiscale_mean_curvature(ctx: &Ctx<'_>, p: &CurvatureParams) -> Plane {
    let (w, h) = (ctx.rgbn.width, ctx.rgbn.height);
    let sigmas = geometric_sigmas(p.sigma0_px, p.ratio, p.scales.max(1));
    let ss = ScaleSpace::from_gradient(&Gradient::from_rgbn(ctx.rgbn, NZ_MIN), &sigmas);
    let mut acc = Plane::new(w, h);
    let mut total = 0.0f32;
    for (i, level) in ss.levels.iter().enumerate() {
        let k = p
            .weights
            .0
            .get(i)
            .copied()
            .unwrap_or(if p.weights.0.is_empty() { 1.0 } else { 0.0 });
        if k == 0.0 {
            continue;
        }
        total += k;
        let mut hm = CurvatureField::mean_of_smoothed(&level.smoothed);
        // The finest scale still gets σ ≥ 1 px so that σ·H stays a shape measure.
        let scale = level.sigma_px.max(1.0) * k;
        hm.data.par_iter_mut().for_each(|v| *v *= scale);
        let s = &level.smoothed;
        let up = upsample(std::slice::from_ref(&hm), &s.weight, s.factor, w, h);
        if let Some(u) = up.first() {
            acc.data
                .par_iter_mut()
                .zip(u.data.par_iter())
                .for_each(|(a, b)| *a += b);
        }
    }
    if total.abs() > 0.0 {
        acc.data.iter_mut().for_each(|v| *v /= total);
    }
    acc
}

pub fn curvature_shading(ctx: &Ctx<'_>, p: &CurvatureParams) -> Canvas {
    let hsum = multiscale_mean_curvature(ctx, p);
    let albedo = display_albedo(&ctx.rgbn.albedo, &ctx.rgbn.mask, ctx.white);
    paint_masked(ctx.rgbn, ctx.paper, |i| {
        let t = (p.gain * hsum.data[i]).tanh();
        let t = if t.is_finite() { t } else { 0.0 };
        // Without albedo: mid grey when both ways, white paper to darken, grey to lighten.
        let grey = match p.mode {
            ToneMode::Both => 0.21,
            ToneMode::Dark => 0.9,
            ToneMode::Light => 0.1,
        };
        let base = if p.albedo { albedo[i] } else { [grey; 3] };
        let lighten = matches!(p.mode, ToneMode::Both | ToneMode::Light);
        let darken = matches!(p.mode, ToneMode::Both | ToneMode::Dark);
        if t > 0.0 && lighten {
            lerp3(base, [1.0; 3], p.contrast * t)
        } else if t < 0.0 && darken {
            lerp3(base, [0.0; 3], -p.contrast * t)
        } else {
            base
        }
    })
}
