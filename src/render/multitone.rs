//! Multitone (Lopez-Moreno et al. 2011, §5): the mean of the visibility of K lights, so
//! K lights give the K+1 grey levels 0, 1/K, …, 1. The lights are listed, or the first
//! depth light and K−1 copies jittered around it (seeded): point lights uniformly in a
//! ball of `spread_px` (default 5% of the image diagonal), directional lights by the same
//! ball around the point one diagonal away along their direction.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::canvas::{paint_masked, Canvas};
use super::params::{Light, Lights};
use super::Ctx;

crate::style_params! {
    pub struct MultitoneParams {
        /// Lights (empty: the first depth light and count−1 jittered copies).
        lights: Lights = Lights(Vec::new()),
        /// Number of lights K when they are jittered.
        count: usize = 4,
        /// Jitter radius, pixels (0: 5% of the image diagonal).
        spread_px: f32 = 0.0,
        /// Seed of the jitter.
        seed: u64 = 1,
    }
}

/// The K lights of the multitone.
pub fn multitone_lights(ctx: &Ctx<'_>, p: &MultitoneParams) -> Vec<Light> {
    let (w, h) = (ctx.rgbn.width, ctx.rgbn.height);
    if !p.lights.0.is_empty() {
        return p.lights.for_image(w, h);
    }
    let key = ctx.depth_lights()[0];
    let diag = ((w * w + h * h) as f32).sqrt();
    let spread = if p.spread_px > 0.0 { p.spread_px } else { 0.05 * diag };
    let mut rng = ChaCha8Rng::seed_from_u64(p.seed);
    let mut out = vec![key];
    while out.len() < p.count.max(1) {
        // Uniform in the unit ball by rejection.
        let v: [f32; 3] = loop {
            let v = [0, 1, 2].map(|_| rng.random_range(-1.0f32..1.0));
            if v[0] * v[0] + v[1] * v[1] + v[2] * v[2] <= 1.0 {
                break v;
            }
        };
        out.push(match key.position_px {
            Some([c, r, z]) => Light::point([c + spread * v[0], r + spread * v[1], z + spread * v[2]], key.rgb, w, h),
            None => {
                // The direction as a point one diagonal away (y up), jittered, made unit.
                let d = [0, 1, 2].map(|k| key.dir[k] * diag + spread * v[k]);
                let d = [d[0], d[1], d[2].max(1e-3 * diag)];
                Light::directional(d, key.rgb).unwrap_or(key)
            }
        });
    }
    out
}

pub fn multitone(ctx: &Ctx<'_>, p: &MultitoneParams) -> Canvas {
    let lights = multitone_lights(ctx, p);
    let k = lights.len() as u32;
    let z = ctx.depth_px();
    let bias = ctx.params.depthlit.bias_px;
    let layers: Vec<Vec<bool>> = lights
        .par_iter()
        .map(|l| super::scene_depth::visible(ctx.rgbn, z, l, bias))
        .collect();
    let paper = ctx.paper;
    paint_masked(ctx.rgbn, paper, |i| {
        let n = layers.iter().filter(|v| v[i]).count() as u32;
        // Exactly n/K: the K+1 levels and nothing between them.
        let t = n as f32 / k as f32;
        paper.map(|c| c * t)
    })
}

#[cfg(test)]
mod tests {
    use crate::render::{render_linear, RenderOptions};
    use crate::rgbn::synthetic;

    #[test]
    fn k_lights_give_only_k_plus_one_levels() {
        let r = synthetic::demo(96, 72);
        for k in [2usize, 3, 5] {
            let mut o = RenderOptions::default();
            o.params.multitone.count = k;
            o.params.multitone.spread_px = 30.0;
            let c = render_linear(&r, "multitone", &o).unwrap();
            let levels: Vec<f32> = (0..=k).map(|n| n as f32 / k as f32).collect();
            let mut seen = vec![false; k + 1];
            for (i, px) in c.rgb.iter().enumerate() {
                if r.mask[i] {
                    let n = levels
                        .iter()
                        .position(|&l| l == px[0])
                        .unwrap_or_else(|| panic!("{k}: {px:?}"));
                    seen[n] = true;
                }
            }
            assert!(seen.iter().filter(|&&s| s).count() >= 3, "{k}: levels {seen:?}");
        }
    }

    #[test]
    fn lights_at_one_place_give_the_halftone() {
        let r = synthetic::demo(96, 72);
        let mut o = RenderOptions::default();
        o.params.depthlit.lights = "pos:20,10,40".parse().unwrap();
        o.params.multitone.lights = "pos:20,10,40;pos:20,10,40;pos:20,10,40".parse().unwrap();
        let (m, h) = (
            render_linear(&r, "multitone", &o).unwrap(),
            render_linear(&r, "halftone", &o).unwrap(),
        );
        assert_eq!(m, h);
        assert!(h.rgb.iter().any(|p| p[0] == 0.0) && h.rgb.iter().any(|p| p[0] == 1.0));
        // Jittered lights are seeded: the same seed, the same picture.
        let mut j = RenderOptions::default();
        j.params.multitone.seed = 9;
        let (a, b) = (
            render_linear(&r, "multitone", &j).unwrap(),
            render_linear(&r, "multitone", &j).unwrap(),
        );
        assert_eq!(a, b);
    }
}
