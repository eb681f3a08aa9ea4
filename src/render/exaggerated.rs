//! Exaggerated shading (Rusinkiewicz, Burns & DeCarlo, SIGGRAPH 2006) on a normal map.
//!
//! Level 0 is the input normal n_0; levels i ≥ 1 are the foreshortening-corrected
//! Gaussian at σ_i = σ_1 · ratio^(i−1). At every point and level the light is projected
//! into the tangent plane of the next-coarser normal, `l_{i+1} = normalize(l − (l·n_{i+1})
//! n_{i+1})`, which puts it at grazing incidence relative to the local overall shape, and
//! `c_i = clamp(a · n_i·l_{i+1}, −1, 1)`; the coarsest level is a plain base coat
//! `c_b = n_b·l`. `shade = ½ + ½ Σ k_i c_i` with `k_i ∝ σ_i^e`, normalised over *all*
//! levels including the base coat (the public shader leaves the base weight unset, 0),
//! and `c_i = 0` where `l ∥ n_{i+1}` (the public shader normalises a zero vector there).
//! With `warm_cool` the base coat picks a Gooch-style colour between cool and warm, and the
//! detail levels modulate its brightness.

use rayon::prelude::*;

use super::canvas::{display_albedo, dot3, lerp3, Canvas};
use super::params::{Colour, Numbers};
use super::Ctx;
use crate::rgbn::filter::{Gradient, NZ_MIN};
use crate::rgbn::pyramid::ScaleSpace;

crate::style_params! {
    pub struct ExaggeratedParams {
        /// Number of smoothed levels b (0: enough to reach 2% of the image diagonal).
        scales: usize = 0,
        /// σ of level 1 in pixels (level 0 is the input).
        sigma1_px: f32 = 1.0,
        /// Ratio between successive σ (the paper suggests √2).
        ratio: f32 = std::f32::consts::SQRT_2,
        /// Exponent e of the weights k_i ∝ σ_i^e.
        weight_exponent: f32 = -0.5,
        /// Explicit per-level weights k_0..k_b (empty: the σ^e rule).
        weights: Numbers = Numbers(Vec::new()),
        /// Weight of the base coat relative to the σ^e rule (1 = the rule; more: the overall light reads more).
        base_weight: f32 = 3.0,
        /// Contrast a of the clamped detail terms.
        contrast: f32 = 12.0,
        /// Darkest output tone.
        low: f32 = 0.0,
        /// Brightest output tone.
        high: f32 = 1.0,
        /// Colour the base coat from cool to warm.
        warm_cool: bool = false,
        /// Colour of the base coat facing away from the light.
        cool: Colour = Colour([0.16, 0.24, 0.48]),
        /// Colour of the base coat facing the light.
        warm: Colour = Colour([0.95, 0.78, 0.42]),
        /// Multiply by the albedo.
        albedo: bool = false,
    }
}

impl ExaggeratedParams {
    /// σ of every level, level 0 being the input (σ = 0).
    pub fn sigmas(&self, width: usize, height: usize) -> Vec<f32> {
        let diag = ((width * width + height * height) as f32).sqrt();
        let ratio = self.ratio.max(1.01);
        let b = if self.scales > 0 {
            self.scales
        } else {
            let target = (0.02 * diag / self.sigma1_px.max(0.1)).max(1.0);
            ((target.ln() / ratio.ln()).ceil() as usize + 1).clamp(4, 14)
        };
        let mut s = vec![0.0];
        s.extend((0..b).map(|i| self.sigma1_px * ratio.powi(i as i32)));
        s
    }

    /// Normalised weights k_0..k_b.
    pub fn level_weights(&self, sigmas: &[f32]) -> Vec<f32> {
        let n = sigmas.len();
        let mut k: Vec<f32> = if self.weights.0.is_empty() {
            sigmas
                .iter()
                .enumerate()
                .map(|(i, &s)| {
                    // Level 0 has σ = 0: give it the σ one step below level 1.
                    let s = if i == 0 {
                        self.sigma1_px / self.ratio.max(1.01)
                    } else {
                        s
                    };
                    s.max(1e-3).powf(self.weight_exponent)
                })
                .collect()
        } else {
            (0..n)
                .map(|i| self.weights.0.get(i).copied().unwrap_or(0.0).max(0.0))
                .collect()
        };
        if let Some(last) = k.last_mut() {
            *last *= self.base_weight.max(0.0);
        }
        let total: f32 = k.iter().sum();
        if total > 0.0 && total.is_finite() {
            k.iter_mut().for_each(|v| *v /= total);
        } else {
            k = vec![0.0; n];
            k[n - 1] = 1.0;
        }
        k
    }
}

/// Light projected into the tangent plane of `n`; None when the light is (nearly) along it.
#[inline]
fn tangent_light(l: [f32; 3], n: [f32; 3]) -> Option<[f32; 3]> {
    let d = dot3(l, n);
    let t = [l[0] - d * n[0], l[1] - d * n[1], l[2] - d * n[2]];
    let len = dot3(t, t).sqrt();
    (len > 1e-6 && len.is_finite()).then(|| t.map(|v| v / len))
}

/// Per-pixel (shade in 0..1, base coat c_b) for the exaggerated-shading formula.
pub fn exaggerated_terms(ctx: &Ctx<'_>, p: &ExaggeratedParams) -> Vec<(f32, f32, f32)> {
    let rgbn = ctx.rgbn;
    let (w, h) = (rgbn.width, rgbn.height);
    let sigmas = p.sigmas(w, h);
    let k = p.level_weights(&sigmas);
    let ss = ScaleSpace::from_gradient(&Gradient::from_rgbn(rgbn, NZ_MIN), &sigmas);
    let b = sigmas.len() - 1;
    let l = ctx.light;
    let detail_total: f32 = k[..b].iter().sum();
    let taps = ss.column_taps();
    let mut out = vec![(1.0f32, 0.0f32, 0.0f32); w * h];
    out.par_chunks_mut(w.max(1)).enumerate().for_each_init(
        || (ss.row_scratch(), vec![vec![[0.0f32; 3]; w]; b + 1]),
        |(scratch, rows), (y, orow)| {
            let mrow = &rgbn.mask[y * w..(y + 1) * w];
            if !mrow.iter().any(|&m| m) {
                return;
            }
            for (lvl, r) in rows.iter_mut().enumerate() {
                ss.row_normals(lvl, y, &taps, scratch, r);
            }
            for x in 0..w {
                if !mrow[x] {
                    continue;
                }
                let mut shade = 0.0;
                let mut detail = 0.0;
                let mut n_i = rows[0][x];
                for lvl in 0..b {
                    let n_next = rows[lvl + 1][x];
                    let c = match tangent_light(l, n_next) {
                        Some(lt) => (p.contrast * dot3(n_i, lt)).clamp(-1.0, 1.0),
                        None => 0.0,
                    };
                    shade += k[lvl] * c;
                    detail += k[lvl] * c;
                    n_i = n_next;
                }
                let cb = dot3(n_i, l).clamp(-1.0, 1.0);
                shade += k[b] * cb;
                let s = 0.5 + 0.5 * shade;
                let d = if detail_total > 0.0 {
                    0.5 + 0.5 * detail / detail_total
                } else {
                    0.5
                };
                orow[x] = (
                    if s.is_finite() { s } else { 0.5 },
                    if cb.is_finite() { cb } else { 0.0 },
                    if d.is_finite() { d } else { 0.5 },
                );
            }
        },
    );
    out
}

/// sRGB-encoded tone to linear light.
pub fn display_to_linear(t: f32) -> f32 {
    let t = t.clamp(0.0, 1.0);
    if t <= 0.04045 {
        t / 12.92
    } else {
        ((t + 0.055) / 1.055).powf(2.4)
    }
}

pub fn exaggerated(ctx: &Ctx<'_>, p: &ExaggeratedParams) -> Canvas {
    let rgbn = ctx.rgbn;
    let terms = exaggerated_terms(ctx, p);
    let albedo = display_albedo(&rgbn.albedo, &rgbn.mask, ctx.white);
    Canvas::from_fn(rgbn.width, rgbn.height, |i| {
        if !rgbn.mask[i] {
            return ctx.paper;
        }
        let (s, cb, d) = terms[i];
        // The formula is a display tone (½ is mid grey), so it is decoded to linear light.
        let mut c = if p.warm_cool {
            let base = lerp3(p.cool.0, p.warm.0, 0.5 + 0.5 * cb);
            let t = (0.25 + 0.75 * d) * (p.high - p.low) + p.low;
            base.map(|v| v * display_to_linear(t))
        } else {
            [display_to_linear(s * (p.high - p.low) + p.low); 3]
        };
        if p.albedo {
            c = [c[0] * albedo[i][0], c[1] * albedo[i][1], c[2] * albedo[i][2]];
        }
        c
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_include_the_base_coat_and_sum_to_one() {
        let p = ExaggeratedParams::default();
        let s = p.sigmas(200, 150);
        assert_eq!(s[0], 0.0);
        let k = p.level_weights(&s);
        assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        assert!(*k.last().unwrap() > 0.0, "base coat weight must be set");
        // e = −0.5: finer levels weigh more.
        assert!(k[1] > k[2]);
    }

    #[test]
    fn light_along_the_normal_has_no_tangent_direction() {
        assert!(tangent_light([0.0, 0.0, 1.0], [0.0, 0.0, 1.0]).is_none());
        let t = tangent_light([1.0, 0.0, 1.0], [0.0, 0.0, 1.0]).unwrap();
        assert!((t[0] - 1.0).abs() < 1e-6 && t[2].abs() < 1e-6);
    }
}
