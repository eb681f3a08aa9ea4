//! One-bounce global illumination with colour bleeding (Lopez-Moreno et al. 2011, §5,
//! eqs. 6–7). The colour relighting is the radiance L each surface point sends; with the
//! SSAO sampling pattern, a pixel p gathers from the surface points q under its samples
//!
//! `L_ind(p) = (1/n) Σ L(q) · cos θ_s · cos θ_r · R²/max(s, R/2)²`
//!
//! with θ_s, θ_r the angles between the direction p→q and the sender's and receiver's
//! normals (clamped at 0), s = |q − p| and R the sampling radius: each of the n samples
//! stands for 1/n of the disc of radius R around p, as in a form-factor estimate. The
//! paper's sum is not divided by n and its 1/s² is unbounded; the mean and the floor of
//! R/2 on s keep L_ind below four times the brightest sender whatever the sample count. The picture is
//! `P = ((1 − α) + α·V)·L + β·albedo·L_ind`, V the ambient visibility (see `ambient`); the
//! gathered light is reflected by the receiver's albedo, so a white face next to a red one
//! turns red.

use rayon::prelude::*;

use super::ambient::{self, depth_at, Kernel, NormalSource};
use super::canvas::{display_albedo, dot3, paint_masked, Canvas};
use super::Ctx;

crate::style_params! {
    pub struct GiParams {
        /// Weight α of the ambient occlusion.
        alpha: f32 = 0.5,
        /// Weight β of the indirect light.
        beta: f32 = 1.0,
        /// Samples per pixel n.
        samples: usize = 16,
        /// Gathering radius R, pixels (0: 3% of the image diagonal, at least 4).
        radius_px: f32 = 0.0,
        /// Seed of the sampling pattern.
        seed: u64 = 11,
    }
}

impl GiParams {
    pub fn radius_for(&self, width: usize, height: usize) -> f32 {
        if self.radius_px > 0.0 {
            self.radius_px
        } else {
            (0.03 * ((width * width + height * height) as f32).sqrt()).max(4.0)
        }
    }
}

/// The light one bounce brings to every pixel from the radiance `l` (0 outside the mask).
pub fn indirect(ctx: &Ctx<'_>, l: &[[f32; 3]], normals: &[[f32; 3]], p: &GiParams) -> Vec<[f32; 3]> {
    let rgbn = ctx.rgbn;
    let (w, h) = (rgbn.width, rgbn.height);
    let z = ctx.depth_px();
    let radius = p.radius_for(w, h);
    let kernel = Kernel::new(p.samples, p.seed);
    let n = kernel.offsets.len();
    (0..w * h)
        .into_par_iter()
        .map(|i| {
            if !rgbn.mask[i] {
                return [0.0; 3];
            }
            let (col, row) = (i % w, i / w);
            let np = normals[i];
            let mut sum = [0.0f32; 3];
            for k in 0..n {
                let o = kernel.offset(k, col, row, np);
                let (dx, dy) = (radius * o[0], radius * o[1]);
                // The sender is the surface under the sample, at its pixel.
                let (qc, qr) = ((col as f32 + dx).round(), (row as f32 - dy).round());
                if qc < 0.0 || qr < 0.0 || qc >= w as f32 || qr >= h as f32 {
                    continue;
                }
                let j = qr as usize * w + qc as usize;
                if j == i || !rgbn.mask[j] {
                    continue;
                }
                let Some(zq) = depth_at(z, &rgbn.mask, qc as usize, qr as usize, 0.0, 0.0) else {
                    continue;
                };
                // p → q in the camera frame (y up).
                let t = [qc - col as f32, row as f32 - qr, zq - z.data[i]];
                let s2 = dot3(t, t);
                if s2 <= 0.0 {
                    continue;
                }
                let s = s2.sqrt();
                let t = t.map(|v| v / s);
                let cos_r = dot3(np, t).max(0.0);
                let cos_s = (-dot3(normals[j], t)).max(0.0);
                let g = cos_r * cos_s * (radius * radius / s2).min(4.0);
                if g > 0.0 {
                    for c in 0..3 {
                        sum[c] += g * l[j][c];
                    }
                }
            }
            sum.map(|v| {
                let v = v / n as f32;
                if v.is_finite() {
                    v
                } else {
                    0.0
                }
            })
        })
        .collect()
}

pub fn gi(ctx: &Ctx<'_>, p: &GiParams) -> Canvas {
    let rgbn = ctx.rgbn;
    let cp = &ctx.params.colour;
    let l = super::colour_relight::radiance(ctx, cp);
    let normals = match cp.normals {
        NormalSource::Ps => &rgbn.normal[..],
        NormalSource::Depth => ctx.depth_normals(),
    };
    let v = if p.alpha != 0.0 {
        ambient::ambient_visibility(ctx, &ctx.params.ssao)
    } else {
        Vec::new()
    };
    let ind = if p.beta != 0.0 {
        indirect(ctx, &l, normals, p)
    } else {
        Vec::new()
    };
    let albedo = display_albedo(&rgbn.albedo, &rgbn.mask, ctx.white);
    paint_masked(rgbn, ctx.paper, |i| {
        // α = 0 and β = 0 give L itself, bit for bit.
        let ao = if v.is_empty() {
            1.0
        } else {
            (1.0 - p.alpha) + p.alpha * v[i]
        };
        [0, 1, 2].map(|c| {
            let direct = if ao == 1.0 { l[i][c] } else { ao * l[i][c] };
            if ind.is_empty() {
                direct
            } else {
                direct + p.beta * albedo[i][c] * ind[i][c]
            }
        })
    })
}

#[cfg(test)]
mod tests {
    use crate::render::canvas::Canvas;
    use crate::render::{render_linear, RenderOptions};
    use crate::rgbn::synthetic::{from_height_field, Sample};
    use crate::rgbn::Rgbn;

    /// A V-groove along y, walls of slope 1, the left face red and the right face white.
    fn groove() -> Rgbn {
        from_height_field(96, 64, 100.0, |x, _| {
            Some(Sample {
                object: 0,
                depth_px: x.abs().min(24.0),
                albedo: if x < 0.0 { [0.8, 0.1, 0.1] } else { [0.8, 0.8, 0.8] },
            })
        })
    }

    fn gi(r: &Rgbn, alpha: f32, beta: f32) -> Canvas {
        let mut o = RenderOptions {
            light: [0.0, 0.0, 1.0],
            ..RenderOptions::default()
        };
        o.params.common.white = 1.0;
        o.params.gi.alpha = alpha;
        o.params.gi.radius_px = 10.0;
        o.params.gi.beta = beta;
        render_linear(r, "gi", &o).unwrap()
    }

    #[test]
    fn alpha_and_beta_zero_give_the_relighting() {
        let r = groove();
        let mut o = RenderOptions {
            light: [0.0, 0.0, 1.0],
            ..RenderOptions::default()
        };
        o.params.common.white = 1.0;
        let l = render_linear(&r, "colour-relight", &o).unwrap();
        assert_eq!(gi(&r, 0.0, 0.0), l);
        // α = 1, β = 0: V·L.
        let v = render_linear(&r, "ssao", &o).unwrap();
        let p = gi(&r, 1.0, 0.0);
        for i in 0..l.rgb.len() {
            for c in 0..3 {
                assert!((p.rgb[i][c] - (v.rgb[i][c] * l.rgb[i][c]).min(1.0)).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn a_plane_gathers_no_light() {
        let r = from_height_field(64, 48, 100.0, |_, _| {
            Some(Sample {
                object: 0,
                depth_px: 0.0,
                albedo: [0.5, 0.4, 0.3],
            })
        });
        let (a, b) = (gi(&r, 0.0, 0.0), gi(&r, 0.0, 2.0));
        for (x, y) in a.rgb.iter().zip(&b.rgb) {
            for c in 0..3 {
                assert!((x[c] - y[c]).abs() <= 1e-6);
            }
        }
    }

    #[test]
    fn a_red_face_bleeds_onto_the_white_one() {
        let r = groove();
        let ratio = |c: &Canvas| {
            // The white face within the gathering radius of the red one.
            let (mut red, mut green) = (0.0, 0.0);
            for row in 8..56 {
                for col in 49..52 {
                    let p = c.rgb[row * 96 + col];
                    red += p[0];
                    green += p[1];
                }
            }
            red / green
        };
        let (without, with) = (ratio(&gi(&r, 0.0, 0.0)), ratio(&gi(&r, 0.0, 1.0)));
        assert!(with >= 1.1 * without, "R/G {without} -> {with}");
    }
}
