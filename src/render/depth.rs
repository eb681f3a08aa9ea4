//! Depth from the normals (masked Poisson integration) as a picture: a hypsometric tint
//! from far (cool, dark) to near (warm, light), lightly hill-shaded so the shape reads,
//! with iso-depth lines. The same depth feeds the PLY/OBJ export (`rgbn::mesh`).

use super::canvas::{dot3, lerp3, paint_masked, Canvas};
use super::Ctx;
use crate::rgbn::integrate::depth_from_normals;

crate::style_params! {
    pub struct DepthParams {
        /// Number of iso-depth lines across the depth range (0: none).
        isolines: usize = 12,
        /// Opacity of the iso-depth lines.
        isoline_alpha: f32 = 0.35,
        /// Hill-shading amount (0: flat tint).
        hillshade: f32 = 0.35,
    }
}

pub fn depth(ctx: &Ctx<'_>, p: &DepthParams) -> Canvas {
    let rgbn = ctx.rgbn;
    let (w, h) = (rgbn.width, rgbn.height);
    let z = depth_from_normals(rgbn);
    let mut inside: Vec<f32> = (0..w * h).filter(|&i| rgbn.mask[i]).map(|i| z.data[i]).collect();
    if inside.is_empty() {
        return paint_masked(rgbn, ctx.paper, |_| [0.0; 3]);
    }
    // The 1st and 99th percentiles by selection (two partial partitions, not a sort of
    // every depth in the mask).
    let (i_lo, i_hi) = (inside.len() / 100, (inside.len() * 99) / 100);
    let (_, &mut hi, _) = inside.select_nth_unstable_by(i_hi, f32::total_cmp);
    let (_, &mut lo, _) = inside[..=i_hi].select_nth_unstable_by(i_lo, f32::total_cmp);
    let range = (hi - lo).max(1e-3);
    let far = [0.10, 0.16, 0.30];
    let near = [0.98, 0.86, 0.62];
    let t_of = |i: usize| ((z.data[i] - lo) / range).clamp(0.0, 1.0);
    paint_masked(rgbn, ctx.paper, |i| {
        let t = t_of(i);
        let shade = 1.0 - p.hillshade + p.hillshade * dot3(rgbn.normal[i], ctx.light).max(0.0);
        let mut c = lerp3(far, near, t).map(|v| v * shade);
        if p.isolines > 0 {
            let k = p.isolines as f32;
            let (x, y) = (i % w, i / w);
            let band = |j: usize| (t_of(j) * k).floor();
            let edge = (x + 1 < w && rgbn.mask[i + 1] && band(i + 1) != band(i))
                || (y + 1 < h && rgbn.mask[i + w] && band(i + w) != band(i));
            if edge {
                c = lerp3(c, [0.02; 3], p.isoline_alpha);
            }
        }
        c
    })
}
