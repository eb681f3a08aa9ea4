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

use super::canvas::{display_albedo, lerp3, Canvas};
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

/// One row of one level as unit normals, structure of arrays (so the per-level loops
/// below vectorise); non-finite gradients read as flat, like `normal_of_gradient`.
struct NormalRow {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
}

impl NormalRow {
    fn new(w: usize) -> Self {
        Self {
            x: vec![0.0; w],
            y: vec![0.0; w],
            z: vec![0.0; w],
        }
    }

    fn set_from_gradient(&mut self, p: &[f32], q: &[f32]) {
        for (((nx, ny), nz), (&p, &q)) in self.x.iter_mut().zip(&mut self.y).zip(&mut self.z).zip(p.iter().zip(q)) {
            let p = if p.is_finite() { p } else { 0.0 };
            let q = if q.is_finite() { q } else { 0.0 };
            let inv = 1.0 / (1.0 + p * p + q * q).sqrt();
            *nx = -p * inv;
            *ny = -q * inv;
            *nz = inv;
        }
    }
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
    struct Scratch {
        rows: crate::rgbn::pyramid::RowScratch,
        p: Vec<f32>,
        q: Vec<f32>,
        fine: NormalRow,
        coarse: NormalRow,
        detail: Vec<f32>,
    }
    out.par_chunks_mut(w.max(1)).enumerate().for_each_init(
        || Scratch {
            rows: ss.row_scratch(),
            p: vec![0.0; w],
            q: vec![0.0; w],
            fine: NormalRow::new(w),
            coarse: NormalRow::new(w),
            detail: vec![0.0; w],
        },
        |sc, (y, orow)| {
            let mrow = &rgbn.mask[y * w..(y + 1) * w];
            if !mrow.iter().any(|&m| m) {
                return;
            }
            ss.row_gradients(0, y, &taps, &mut sc.rows, &mut sc.p, &mut sc.q);
            sc.fine.set_from_gradient(&sc.p, &sc.q);
            sc.detail.fill(0.0);
            for (lvl, &k_lvl) in k.iter().enumerate().take(b) {
                ss.row_gradients(lvl + 1, y, &taps, &mut sc.rows, &mut sc.p, &mut sc.q);
                sc.coarse.set_from_gradient(&sc.p, &sc.q);
                // c = clamp(a n_i·t), t the light's unit projection into the tangent plane
                // of n_{i+1}: t = (l − (l·n_{i+1}) n_{i+1}) / sqrt(1 − (l·n_{i+1})²), and
                // 0 where the light is along n_{i+1} (no tangent direction).
                let (f, c) = (&sc.fine, &sc.coarse);
                for x in 0..w {
                    let (nx, ny, nz) = (f.x[x], f.y[x], f.z[x]);
                    let (mx, my, mz) = (c.x[x], c.y[x], c.z[x]);
                    let d = l[0] * mx + l[1] * my + l[2] * mz;
                    let len2 = 1.0 - d * d;
                    let inv_len = if len2 > 1e-12 { 1.0 / len2.sqrt() } else { 0.0 };
                    let n_dot_t = (l[0] * nx + l[1] * ny + l[2] * nz) - d * (nx * mx + ny * my + nz * mz);
                    sc.detail[x] += k_lvl * (p.contrast * n_dot_t * inv_len).clamp(-1.0, 1.0);
                }
                std::mem::swap(&mut sc.fine, &mut sc.coarse);
            }
            for x in 0..w {
                if !mrow[x] {
                    continue;
                }
                let detail = sc.detail[x];
                let cb = (l[0] * sc.fine.x[x] + l[1] * sc.fine.y[x] + l[2] * sc.fine.z[x]).clamp(-1.0, 1.0);
                let s = 0.5 + 0.5 * (detail + k[b] * cb);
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
    use crate::render::canvas::dot3;

    /// Light projected into the tangent plane of `n`; None when the light is (nearly) along it.
    /// The reference for the vectorised rows of [`exaggerated_terms`].
    fn tangent_light(l: [f32; 3], n: [f32; 3]) -> Option<[f32; 3]> {
        let d = dot3(l, n);
        let t = [l[0] - d * n[0], l[1] - d * n[1], l[2] - d * n[2]];
        let len = dot3(t, t).sqrt();
        (len > 1e-6 && len.is_finite()).then(|| t.map(|v| v / len))
    }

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

    /// The row-wise, branch-free formula equals the per-pixel definition.
    #[test]
    fn rows_match_the_per_pixel_definition() {
        let mut s = crate::rgbn::synthetic::demo(96, 72);
        crate::rgbn::synthetic::add_normal_noise(&mut s, 0.05, 2);
        let params = crate::render::StyleParams::default();
        let ctx = Ctx {
            rgbn: &s,
            white: 1.0,
            light: super::super::canvas::unit_light([-0.4, 0.5, 0.8]),
            paper: [1.0; 3],
            params: &params,
            depth: &Default::default(),
        };
        let p = ExaggeratedParams::default();
        let got = exaggerated_terms(&ctx, &p);
        let sigmas = p.sigmas(s.width, s.height);
        let k = p.level_weights(&sigmas);
        let ss = ScaleSpace::new(&s, &sigmas);
        let b = sigmas.len() - 1;
        let mut checked = 0;
        for y in 0..s.height {
            for x in 0..s.width {
                let i = y * s.width + x;
                if !s.mask[i] {
                    continue;
                }
                let mut shade = 0.0;
                for lvl in 0..b {
                    let (n_i, n_next) = (ss.normal_at(lvl, x, y), ss.normal_at(lvl + 1, x, y));
                    if let Some(t) = tangent_light(ctx.light, n_next) {
                        shade += k[lvl] * (p.contrast * dot3(n_i, t)).clamp(-1.0, 1.0);
                    }
                }
                let cb = dot3(ss.normal_at(b, x, y), ctx.light).clamp(-1.0, 1.0);
                let want = 0.5 + 0.5 * (shade + k[b] * cb);
                assert!((got[i].0 - want).abs() < 1e-4, "({x}, {y}): {} vs {want}", got[i].0);
                assert!((got[i].1 - cb).abs() < 1e-5);
                checked += 1;
            }
        }
        assert!(checked > 1000);
    }

    #[test]
    fn light_along_the_normal_has_no_tangent_direction() {
        assert!(tangent_light([0.0, 0.0, 1.0], [0.0, 0.0, 1.0]).is_none());
        let t = tangent_light([1.0, 0.0, 1.0], [0.0, 0.0, 1.0]).unwrap();
        assert!((t[0] - 1.0).abs() < 1e-6 && t[2].abs() < 1e-6);
    }
}
