//! Toon shading: n·l through a smoothstep ramp into a few flat bands, on normals denoised
//! by the joint bilateral (so that sensor noise does not fray the band edges while real
//! creases and colour edges stay sharp), times the albedo.

use super::canvas::{display_albedo, dot3, paint_masked, smoothstep, Canvas};
use super::Ctx;
use crate::rgbn::bilateral::{bilateral_normals, BilateralParams, Method};

crate::style_params! {
    pub struct ToonParams {
        /// Number of tone bands.
        bands: usize = 3,
        /// Width of the smoothstep between bands, as a fraction of one band (0 hard, 1 soft).
        softness: f32 = 0.25,
        /// Tone of the darkest band (0 black, 1 white).
        ambient: f32 = 0.35,
        /// Multiply by the albedo (false: grey tones on white).
        albedo: bool = true,
        /// Bilateral spatial sigma for the normals, pixels (0: no denoising).
        sigma_px: f32 = 3.0,
        /// Bilateral normal sigma (chord between unit normals).
        sigma_normal: f32 = 0.25,
        /// Bilateral colour sigma (CIE Lab ΔE; 0 ignores colour).
        sigma_colour: f32 = 12.0,
    }
}

impl ToonParams {
    pub fn bilateral(&self) -> BilateralParams {
        BilateralParams {
            sigma_spatial_px: self.sigma_px,
            sigma_colour_lab: self.sigma_colour,
            sigma_normal: self.sigma_normal,
            ..BilateralParams::default()
        }
    }
}

/// The banded tone for a shading value `s` in 0..1: `bands` flat steps joined by
/// smoothsteps centred on the step boundaries.
pub fn ramp(s: f32, bands: usize, softness: f32) -> f32 {
    let b = bands.max(1) as f32;
    let x = s.clamp(0.0, 1.0) * b;
    let half = (softness.clamp(0.0, 1.0) * 0.5).max(1e-4);
    // Sum of one smoothstep per interior boundary k = 1..b-1, plus the top band.
    let mut tone = 0.0;
    for k in 1..bands.max(1) {
        tone += smoothstep(k as f32 - half, k as f32 + half, x);
    }
    tone / (b - 1.0).max(1.0)
}

/// Normals the toon styles shade with: bilateral-denoised unless `sigma_px` is 0.
pub fn toon_normals(ctx: &Ctx<'_>, p: &ToonParams) -> Vec<[f32; 3]> {
    if p.sigma_px > 0.0 {
        bilateral_normals(ctx.rgbn, &p.bilateral(), ctx.white, Method::Fast)
    } else {
        ctx.rgbn.normal.clone()
    }
}

/// Per-pixel toon tone in `ambient..1`.
pub fn toon_tone(normals: &[[f32; 3]], light: [f32; 3], p: &ToonParams) -> Vec<f32> {
    use rayon::prelude::*;
    normals
        .par_iter()
        .map(|&n| {
            let s = dot3(n, light).max(0.0);
            let t = p.ambient + (1.0 - p.ambient) * ramp(s, p.bands, p.softness);
            if t.is_finite() {
                t
            } else {
                p.ambient
            }
        })
        .collect()
}

pub fn toon(ctx: &Ctx<'_>, p: &ToonParams) -> Canvas {
    let rgbn = ctx.rgbn;
    let normals = toon_normals(ctx, p);
    let tone = toon_tone(&normals, ctx.light, p);
    let albedo = display_albedo(&rgbn.albedo, &rgbn.mask, ctx.white);
    paint_masked(rgbn, ctx.paper, |i| {
        let base = if p.albedo { albedo[i] } else { [0.8; 3] };
        base.map(|c| c * tone[i])
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_is_monotone_banded_and_hits_the_ends() {
        let mut last = -1.0;
        for i in 0..=200 {
            let r = ramp(i as f32 / 200.0, 3, 0.25);
            assert!(r >= last - 1e-6);
            last = r;
        }
        assert!(ramp(0.0, 3, 0.25).abs() < 1e-6);
        assert!((ramp(1.0, 3, 0.25) - 1.0).abs() < 1e-6);
        // Flat in the middle of a band.
        assert!((ramp(0.5, 3, 0.25) - 0.5).abs() < 1e-6);
        assert!((ramp(0.45, 3, 0.25) - ramp(0.55, 3, 0.25)).abs() < 1e-6);
    }
}
