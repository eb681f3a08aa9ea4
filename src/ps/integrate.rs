//! Depth from normals for the near-light solver: it needs each pixel's surface point, but
//! only roughly (a depth error of δ moves a light at distance D by about δ/D radians),
//! so the normals are averaged onto a coarse grid (at most `max_side` cells on the long
//! side), integrated there by [`frankot_chellappa`] and upsampled bilinearly.

use crate::rgbn::integrate::frankot_chellappa;
use crate::rgbn::Rgbn;

/// Gradients steeper than this (|n_z| < ~0.1) are clamped: at a wall the normal says
/// little about the height step, and an unbounded slope would swamp the solution.
const MAX_SLOPE: f64 = 10.0;

/// Depth (pixel units, towards the camera) of a solved RGBN image, integrated on a grid of
/// at most `max_side` cells and upsampled; the median over the solved pixels is 0 (the
/// object plane, where a dome's intensities are calibrated, passes through the median).
pub fn depth_from_normals(r: &Rgbn, max_side: usize) -> Vec<f32> {
    let (w, h) = (r.width, r.height);
    let s = w.max(h).div_ceil(max_side.max(8)).max(1);
    let (cw, ch) = (w.div_ceil(s), h.div_ceil(s));
    let mut p = vec![0.0; cw * ch];
    let mut q = vec![0.0; cw * ch];
    let mut cnt = vec![0u32; cw * ch];
    for row in 0..h {
        for col in 0..w {
            let i = row * w + col;
            if !r.mask[i] {
                continue;
            }
            let n = r.normal[i].map(f64::from);
            let nz = n[2].max(1e-3);
            let c = (row / s) * cw + col / s;
            // z(col, row): ∂z/∂x = -nx/nz with x = col; y is up, so ∂z/∂row = +ny/nz.
            p[c] += (-n[0] / nz).clamp(-MAX_SLOPE, MAX_SLOPE);
            q[c] += (n[1] / nz).clamp(-MAX_SLOPE, MAX_SLOPE);
            cnt[c] += 1;
        }
    }
    for c in 0..cw * ch {
        if cnt[c] > 0 {
            // Per coarse cell the height changes s times as much.
            p[c] *= s as f64 / f64::from(cnt[c]);
            q[c] *= s as f64 / f64::from(cnt[c]);
        }
    }
    let zc = frankot_chellappa(&p, &q, cw, ch);
    // Bilinear upsampling: coarse cell c covers pixels [c·s, (c+1)·s), centre c·s + s/2.
    let sample = |x: f64, y: f64| -> f64 {
        let fx = (x / s as f64 - 0.5).clamp(0.0, (cw - 1) as f64);
        let fy = (y / s as f64 - 0.5).clamp(0.0, (ch - 1) as f64);
        let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(cw - 1), (y0 + 1).min(ch - 1));
        let (tx, ty) = (fx - x0 as f64, fy - y0 as f64);
        let a = zc[y0 * cw + x0] * (1.0 - tx) + zc[y0 * cw + x1] * tx;
        let b = zc[y1 * cw + x0] * (1.0 - tx) + zc[y1 * cw + x1] * tx;
        a * (1.0 - ty) + b * ty
    };
    let mut z: Vec<f32> = (0..w * h)
        .map(|i| sample((i % w) as f64 + 0.5, (i / w) as f64 + 0.5) as f32)
        .collect();
    let mut inside: Vec<f32> = (0..w * h).filter(|&i| r.mask[i]).map(|i| z[i]).collect();
    if !inside.is_empty() {
        let mid = inside.len() / 2;
        let (_, m, _) = inside.select_nth_unstable_by(mid, f32::total_cmp);
        let m = *m;
        for v in &mut z {
            *v -= m;
        }
    }
    z
}
