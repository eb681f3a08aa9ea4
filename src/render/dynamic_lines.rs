//! Dynamic lines (Lopez-Moreno et al. 2011, §5): random object pixels, chosen with
//! probability ∝ 1/(image distance to the light's foot), are lifted by a small depth;
//! each then casts a thin shadow that reads as a line running away from the light. The
//! lines are the pixels the lift shadows that the light reached before, drawn as ink, so
//! the style lays over any picture with `+`. A directional light has no foot: every pixel
//! is equally likely.
//!
//! The paper gives no count, lift or shape; here a lift raises one pixel by
//! `lift × (p99 − p1 of the depth)`, and `count` pixels are drawn with replacement.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::canvas::Ink;
use super::params::{Colour, Light};
use super::Ctx;
use crate::rgbn::plane::Plane;

crate::style_params! {
    pub struct DynamicLinesParams {
        /// Number of lifted pixels.
        count: usize = 300,
        /// Lift as a fraction of the depth range (p1 to p99).
        lift: f32 = 0.1,
        /// Line colour.
        colour: Colour = Colour([0.0, 0.0, 0.0]),
        /// Seed of the selection.
        seed: u64 = 5,
    }
}

/// The selection weight of pixel (col, row) under `light`: 1/d, d the image distance to
/// the light's foot (at least 1 px).
pub fn weight(light: &Light, col: usize, row: usize) -> f64 {
    match light.position_px {
        Some([pc, pr, _]) => {
            let (dc, dr) = (f64::from(pc) - col as f64, f64::from(pr) - row as f64);
            1.0 / (dc * dc + dr * dr).sqrt().max(1.0)
        }
        None => 1.0,
    }
}

/// `count` object pixels drawn with probability ∝ [`weight`], seeded.
pub fn select(mask: &[bool], width: usize, light: &Light, count: usize, seed: u64) -> Vec<usize> {
    let pixels: Vec<usize> = (0..mask.len()).filter(|&i| mask[i]).collect();
    if pixels.is_empty() {
        return Vec::new();
    }
    let mut cdf = Vec::with_capacity(pixels.len());
    let mut total = 0.0f64;
    for &i in &pixels {
        total += weight(light, i % width, i / width);
        cdf.push(total);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..count)
        .map(|_| {
            let u = rng.random_range(0.0..total);
            pixels[cdf.partition_point(|&c| c <= u).min(pixels.len() - 1)]
        })
        .collect()
}

/// The p1 and p99 of the depth inside the mask.
pub fn depth_range(z: &Plane, mask: &[bool]) -> f32 {
    let mut v: Vec<f32> = (0..mask.len()).filter(|&i| mask[i]).map(|i| z.data[i]).collect();
    if v.len() < 2 {
        return 0.0;
    }
    v.sort_unstable_by(f32::total_cmp);
    v[v.len() * 99 / 100] - v[v.len() / 100]
}

pub fn dynamic_lines(ctx: &Ctx<'_>, p: &DynamicLinesParams) -> Ink {
    let rgbn = ctx.rgbn;
    let light = ctx.depth_lights()[0];
    let z = ctx.depth_px();
    let lift = p.lift * depth_range(z, &rgbn.mask);
    let mut lifted = z.clone();
    for i in select(&rgbn.mask, rgbn.width, &light, p.count, p.seed) {
        lifted.data[i] = z.data[i] + lift;
    }
    let bias = ctx.params.depthlit.bias_px;
    let before = super::scene_depth::visible(rgbn, z, &light, bias);
    let after = super::scene_depth::visible(rgbn, &lifted, &light, bias);
    Ink {
        colour: p.colour.0,
        alpha: (0..rgbn.pixels())
            .map(|i| if before[i] && !after[i] { 1.0 } else { 0.0 })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn selection_follows_one_over_distance() {
        // Ten distance bins around a light's foot in the corner of a 200×200 mask: the
        // counts of 10⁵ draws match (pixels in bin)·(1/d) within 3σ.
        let (w, h) = (200usize, 200usize);
        let mask = vec![true; w * h];
        let light = Light::point([0.0, 0.0, 100.0], [1.0; 3], w, h);
        let draws = select(&mask, w, &light, 100_000, 3);
        let bin = |i: usize| ((weight(&light, i % w, i / w).recip() / 283.0 * 10.0) as usize).min(9);
        let mut expected = [0.0f64; 10];
        let mut got = [0.0f64; 10];
        let total: f64 = (0..w * h).map(|i| weight(&light, i % w, i / w)).sum();
        for i in 0..w * h {
            expected[bin(i)] += weight(&light, i % w, i / w) / total * 1e5;
        }
        for &i in &draws {
            got[bin(i)] += 1.0;
        }
        for b in 0..10 {
            let sigma = expected[b].sqrt().max(1.0);
            assert!(
                (got[b] - expected[b]).abs() <= 3.0 * sigma,
                "bin {b}: {} vs {}",
                got[b],
                expected[b]
            );
        }
        assert_eq!(draws, select(&mask, w, &light, 100_000, 3));
    }

    #[test]
    fn a_lifted_pixel_casts_a_line_of_the_similar_triangle_length() {
        // Flat floor, point light at height H over its foot; a pixel at distance d from the
        // foot raised by Δz shadows d·Δz/(H − Δz) pixels behind it, radially.
        let (w, h) = (640usize, 40usize);
        let z = Plane::new(w, h);
        let mask = vec![true; w * h];
        let (foot, row, height, lift, d) = (20.0f32, 20usize, 500.0f32, 50.0f32, 500usize);
        let light = Light::point([foot, row as f32, height], [1.0; 3], w, h);
        let mut lifted = z.clone();
        let q = row * w + foot as usize + d;
        lifted.data[q] = lift;
        let rgbn = crate::rgbn::Rgbn {
            mask: mask.clone(),
            ..crate::rgbn::Rgbn::empty(w, h)
        };
        let vis = crate::render::scene_depth::visible(&rgbn, &lifted, &light, 0.05);
        let len = (q + 1..(row + 1) * w).take_while(|&i| !vis[i]).count() as f32;
        let want = d as f32 * lift / (height - lift);
        assert!((len - want).abs() <= 1.5, "line {len} px, expected {want}");
        // Nothing off the radial row is shadowed.
        assert_eq!(vis.iter().filter(|&&v| !v).count() as f32, len);
    }
}
