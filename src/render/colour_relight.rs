//! Colour relighting (Lopez-Moreno et al. 2011, §5, eqs. 2–4): the albedo under the depth
//! lights, Lambertian, each light multiplied by its visibility over the depth (cast
//! shadows), with point lights' directions varying over the image. The normals are the
//! solve's or those of the depth; the albedo may be flattened towards a constant
//! lightness in Lab (the paper's "middle constant", L* = 50), which leaves clamped pixels
//! (albedo black or at the white point) as they are.

use rayon::prelude::*;

use super::ambient::NormalSource;
use super::canvas::{display_albedo, dot3, paint_masked, Canvas};
use super::Ctx;
use crate::rgbn::lab::{lab_from_linear_rgb, linear_rgb_from_lab};

crate::style_params! {
    pub struct ColourRelightParams {
        /// Normals: ps (the solve's) or depth (of Z').
        normals: NormalSource = NormalSource::Ps,
        /// Mix of the Lab-flattened albedo (0: the albedo, 1: constant lightness).
        flatten: f32 = 0.0,
        /// Lightness L* of the flattened albedo.
        lightness: f32 = 50.0,
        /// Ambient light (fraction of the albedo).
        ambient: f32 = 0.08,
        /// Cast shadows from the depth (false: attached shading only).
        shadows: bool = true,
        /// Exposure multiplier before display.
        exposure: f32 = 1.0,
    }
}

/// The albedo with its lightness moved towards `lightness` by `mix`; clamped pixels
/// (every channel 0, or any channel at the white point) are returned unchanged.
pub fn flatten_albedo(albedo: [f32; 3], lightness: f32, mix: f32) -> [f32; 3] {
    let clamped = albedo.iter().all(|&v| v <= 0.0) || albedo.iter().any(|&v| v >= 1.0);
    if clamped || mix <= 0.0 {
        return albedo;
    }
    let lab = lab_from_linear_rgb(albedo);
    let flat =
        linear_rgb_from_lab([lightness, lab[1], lab[2]]).map(|v| if v.is_finite() { v.clamp(0.0, 1.0) } else { 0.0 });
    let m = mix.min(1.0);
    [0, 1, 2].map(|k| albedo[k] + (flat[k] - albedo[k]) * m)
}

/// Linear radiance of every pixel (black outside the mask), before exposure clamping.
pub fn radiance(ctx: &Ctx<'_>, p: &ColourRelightParams) -> Vec<[f32; 3]> {
    let rgbn = ctx.rgbn;
    let w = rgbn.width;
    let lights = ctx.depth_lights();
    let z = ctx.depth_px();
    let vis: Vec<Option<Vec<bool>>> = lights
        .par_iter()
        .map(|l| p.shadows.then(|| ctx.visible_from(l)))
        .collect();
    let normals = match p.normals {
        NormalSource::Ps => &rgbn.normal[..],
        NormalSource::Depth => ctx.depth_normals(),
    };
    let albedo = display_albedo(&rgbn.albedo, &rgbn.mask, ctx.white);
    (0..rgbn.pixels())
        .into_par_iter()
        .map(|i| {
            if !rgbn.mask[i] {
                return [0.0; 3];
            }
            let a = flatten_albedo(albedo[i], p.lightness, p.flatten);
            let (col, row) = ((i % w) as f32, (i / w) as f32);
            let mut e = [p.ambient; 3];
            for (l, v) in lights.iter().zip(&vis) {
                if v.as_ref().is_some_and(|v| !v[i]) {
                    continue;
                }
                let ndl = dot3(normals[i], l.direction_at(col, row, z.data[i]));
                if ndl > 0.0 {
                    for k in 0..3 {
                        e[k] += l.rgb[k] * ndl;
                    }
                }
            }
            [0, 1, 2].map(|k| {
                let v = p.exposure * a[k] * e[k];
                if v.is_finite() {
                    v.max(0.0)
                } else {
                    0.0
                }
            })
        })
        .collect()
}

pub fn colour_relight(ctx: &Ctx<'_>, p: &ColourRelightParams) -> Canvas {
    let lit = radiance(ctx, p);
    paint_masked(ctx.rgbn, ctx.paper, |i| lit[i])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flattening_sets_the_lightness_and_keeps_the_hue() {
        for a in [[0.6f32, 0.2, 0.1], [0.1, 0.3, 0.7], [0.05, 0.4, 0.1], [0.3, 0.3, 0.3]] {
            let f = flatten_albedo(a, 50.0, 1.0);
            let (la, lf) = (lab_from_linear_rgb(a), lab_from_linear_rgb(f));
            assert!((lf[0] - 50.0).abs() <= 0.5, "{a:?}: L* {}", lf[0]);
            if la[1].hypot(la[2]) >= 5.0 {
                let hue = |l: [f32; 3]| l[2].atan2(l[1]).to_degrees();
                let d = (hue(la) - hue(lf) + 540.0) % 360.0 - 180.0;
                assert!(d.abs() <= 0.5, "{a:?}: hue moved {d}°");
            }
        }
        // Clamped pixels are untouched, bit for bit; mix 0 is the albedo.
        for a in [[0.0f32; 3], [1.0, 0.4, 0.2], [0.2, 1.0, 1.0]] {
            assert_eq!(flatten_albedo(a, 50.0, 1.0), a);
        }
        assert_eq!(flatten_albedo([0.2, 0.5, 0.1], 50.0, 0.0), [0.2, 0.5, 0.1]);
    }
}
