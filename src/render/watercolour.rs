//! Watercolour: a soft toon over smoothed colour, then Bousseau et al.'s pigment-density
//! model (NPAR 2006): `C' = C (1 - (1 - C)(d - 1))`, where the density `d` rises with
//! paper grain, a low-frequency turbulence (uneven pigment) and the colour gradient
//! (pigment pooling at the edges of a wash). Density above 1 darkens, below 1 dilutes, and
//! white paper stays white, as with real pigment.

use rayon::prelude::*;

use super::canvas::{display_albedo, dot3, smoothstep, Canvas};
use super::toon::ramp;
use super::Ctx;
use crate::rgbn::bilateral::{bilateral_albedo, BilateralParams, Method};
use crate::rgbn::filter::smooth_normals;
use crate::rgbn::plane::{smooth_weighted, Plane};
use crate::rgbn::synthetic::hash_noise;

crate::style_params! {
    pub struct WatercolourParams {
        /// Colour smoothing (domain transform on a colour guide): spatial sigma, pixels.
        colour_sigma_px: f32 = 6.0,
        /// Colour smoothing: CIE Lab ΔE sigma.
        colour_sigma_lab: f32 = 14.0,
        /// Normal smoothing before shading, pixels.
        normal_sigma_px: f32 = 2.0,
        /// Tone bands of the soft toon.
        bands: usize = 2,
        /// Softness of the band transitions (0..1).
        softness: f32 = 0.9,
        /// Darkest tone of the wash.
        ambient: f32 = 0.55,
        /// Pigment pooling at colour edges.
        edge_darkening: f32 = 0.9,
        /// Low-frequency pigment turbulence.
        turbulence: f32 = 0.25,
        /// Paper grain.
        grain: f32 = 0.3,
        /// Size of the turbulence blobs, pixels (0: 4% of the image diagonal).
        turbulence_px: f32 = 0.0,
        /// Seed of the paper and turbulence noise.
        seed: u64 = 7,
    }
}

/// Smooth value noise in -1..1 with features of about `cell_px` pixels.
fn value_noise(x: f32, y: f32, cell_px: f32, seed: u64) -> f32 {
    let (u, v) = (x / cell_px.max(1e-3), y / cell_px.max(1e-3));
    let (i, j) = (u.floor(), v.floor());
    let (fx, fy) = (u - i, v - j);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let h = |a: f32, b: f32| {
        let key = ((a as i64).wrapping_mul(73_856_093) ^ (b as i64).wrapping_mul(19_349_663)) as u64;
        hash_noise(key, seed)
    };
    let top = h(i, j) * (1.0 - sx) + h(i + 1.0, j) * sx;
    let bot = h(i, j + 1.0) * (1.0 - sx) + h(i + 1.0, j + 1.0) * sx;
    top * (1.0 - sy) + bot * sy
}

/// The pigment-density colour transfer.
#[inline]
fn pigment(c: f32, density: f32) -> f32 {
    (c * (1.0 - (1.0 - c) * (density - 1.0))).clamp(0.0, 1.0)
}

pub fn watercolour(ctx: &Ctx<'_>, p: &WatercolourParams) -> Canvas {
    let rgbn = ctx.rgbn;
    let (w, h) = (rgbn.width, rgbn.height);
    let bp = BilateralParams {
        sigma_spatial_px: p.colour_sigma_px,
        sigma_colour_lab: p.colour_sigma_lab,
        sigma_normal: 0.0,
        guide_smooth_px: 0.0,
    };
    // Colour and shading are filtered independently; their serial parts overlap.
    let (albedo, normals) = rayon::join(
        // A wash, not a measurement: the domain transform's edge-preserving smoothing
        // at σ = 6 px, without the exact sums near steps (1369 taps a pixel there).
        || {
            display_albedo(
                &bilateral_albedo(rgbn, &bp, ctx.white, Method::DomainTransform),
                &rgbn.mask,
                1.0,
            )
        },
        || smooth_normals(rgbn, p.normal_sigma_px),
    );
    let wash: Vec<[f32; 3]> = (0..w * h)
        .into_par_iter()
        .map(|i| {
            if !rgbn.mask[i] {
                return ctx.paper;
            }
            let s = dot3(normals[i], ctx.light).max(0.0);
            let t = p.ambient + (1.0 - p.ambient) * ramp(s, p.bands, p.softness);
            // Washes are translucent: lighten towards the paper a little.
            albedo[i].map(|c| 0.85 * c * t + 0.15)
        })
        .collect();
    // Edge strength: gradient of the wash's luminance after a 1.5 px blur.
    let lum = Plane::from_fn(w, h, |i| {
        0.2126 * wash[i][0] + 0.7152 * wash[i][1] + 0.0722 * wash[i][2]
    });
    let blurred = smooth_weighted(std::slice::from_ref(&lum), &Plane::filled(w, h, 1.0), 1.5)
        .full(w, h)
        .pop()
        .unwrap_or(lum);
    let diag = ((w * w + h * h) as f32).sqrt();
    let turb_px = if p.turbulence_px > 0.0 {
        p.turbulence_px
    } else {
        0.04 * diag
    };
    Canvas::from_fn(w, h, |i| {
        let (x, y) = (i % w, i / w);
        let gx = blurred.at((x + 1).min(w - 1), y) - blurred.at(x.saturating_sub(1), y);
        let gy = blurred.at(x, (y + 1).min(h - 1)) - blurred.at(x, y.saturating_sub(1));
        let edge = smoothstep(0.0, 0.12, 0.5 * (gx * gx + gy * gy).sqrt());
        let (fx, fy) = (x as f32, y as f32);
        let grain = 0.6 * value_noise(fx, fy, 2.0, p.seed) + 0.4 * value_noise(fx, fy, 5.0, p.seed + 1);
        let turb = value_noise(fx, fy, turb_px, p.seed + 2) + 0.5 * value_noise(fx, fy, 0.4 * turb_px, p.seed + 3);
        let density = 1.0 + p.grain * 0.5 * grain + p.turbulence * 0.6 * turb + p.edge_darkening * edge;
        let c = wash[i].map(|c| pigment(c, density));
        if rgbn.mask[i] {
            c
        } else {
            // Bare paper keeps only a faint grain.
            ctx.paper
                .map(|v| (v * (1.0 - 0.03 * p.grain * (grain + 1.0))).clamp(0.0, 1.0))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pigment_keeps_white_and_darkens_with_density() {
        assert_eq!(pigment(1.0, 2.0), 1.0);
        assert!(pigment(0.5, 1.5) < 0.5);
        assert!(pigment(0.5, 0.5) > 0.5);
        let n: Vec<f32> = (0..1000)
            .map(|i| value_noise(i as f32 * 0.37, i as f32 * 0.11, 4.0, 3))
            .collect();
        assert!(n.iter().all(|v| v.abs() <= 1.0));
        // Smooth: neighbouring samples differ little.
        assert!((value_noise(10.0, 10.0, 8.0, 1) - value_noise(10.5, 10.0, 8.0, 1)).abs() < 0.3);
    }
}
