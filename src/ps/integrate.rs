//! Depth from normals (Frankot–Chellappa), for the near-light solver: it needs each
//! pixel's surface point, but only roughly — a depth error of δ moves a light at distance
//! D by about δ/D radians — so the integration runs on a coarse grid (at most
//! `max_side` cells on the long side) and is upsampled bilinearly.
//!
//! The gradient field is extended by mirror symmetry (even in depth, so odd in the
//! gradient across each border) to twice the size, which makes the Fourier solution
//! consistent with the image borders instead of wrapping the left edge onto the right.

use rustfft::num_complex::Complex;
use rustfft::FftPlanner;

use crate::rgbn::Rgbn;

/// Gradients steeper than this (|n_z| < ~0.1) are clamped: at a wall the normal says
/// little about the height step, and an unbounded slope would swamp the solution.
const MAX_SLOPE: f64 = 10.0;

/// 2-D FFT in place over a `w` x `h` row-major buffer.
fn fft2(data: &mut [Complex<f64>], w: usize, h: usize, inverse: bool) {
    let mut planner = FftPlanner::<f64>::new();
    let (row_fft, col_fft) = if inverse {
        (planner.plan_fft_inverse(w), planner.plan_fft_inverse(h))
    } else {
        (planner.plan_fft_forward(w), planner.plan_fft_forward(h))
    };
    for row in data.chunks_exact_mut(w) {
        row_fft.process(row);
    }
    let mut col = vec![Complex::new(0.0, 0.0); h];
    for x in 0..w {
        for y in 0..h {
            col[y] = data[y * w + x];
        }
        col_fft.process(&mut col);
        for y in 0..h {
            data[y * w + x] = col[y];
        }
    }
}

/// Least-squares depth z (row-major, `w` x `h`, unit grid) whose gradient is closest to
/// `p` = ∂z/∂col and `q` = ∂z/∂row. The mean of z is 0.
pub fn frankot_chellappa(p: &[f64], q: &[f64], w: usize, h: usize) -> Vec<f64> {
    let (w2, h2) = (2 * w, 2 * h);
    let mut pe = vec![Complex::new(0.0, 0.0); w2 * h2];
    let mut qe = pe.clone();
    for y in 0..h2 {
        let (sy, fy) = if y < h { (y, 1.0) } else { (h2 - 1 - y, -1.0) };
        for x in 0..w2 {
            let (sx, fx) = if x < w { (x, 1.0) } else { (w2 - 1 - x, -1.0) };
            pe[y * w2 + x].re = fx * p[sy * w + sx];
            qe[y * w2 + x].re = fy * q[sy * w + sx];
        }
    }
    fft2(&mut pe, w2, h2, false);
    fft2(&mut qe, w2, h2, false);
    let freq = |k: usize, n: usize| {
        let k = if k <= n / 2 { k as f64 } else { k as f64 - n as f64 };
        2.0 * std::f64::consts::PI * k / n as f64
    };
    for v in 0..h2 {
        let wv = freq(v, h2);
        for u in 0..w2 {
            let wu = freq(u, w2);
            let d = wu * wu + wv * wv;
            let i = v * w2 + u;
            pe[i] = if d > 0.0 {
                // Z = (-i·wu·P - i·wv·Q) / (wu² + wv²)
                let num = pe[i] * Complex::new(0.0, -wu) + qe[i] * Complex::new(0.0, -wv);
                num / d
            } else {
                Complex::new(0.0, 0.0)
            };
        }
    }
    fft2(&mut pe, w2, h2, true);
    let scale = 1.0 / (w2 * h2) as f64;
    let mut z = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            z[y * w + x] = pe[y * w2 + x].re * scale;
        }
    }
    z
}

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_paraboloid_from_its_gradient() {
        let (w, h) = (48, 40);
        let z = |x: f64, y: f64| 0.02 * ((x - 20.0).powi(2) + 0.5 * (y - 22.0).powi(2));
        let mut p = vec![0.0; w * h];
        let mut q = vec![0.0; w * h];
        for y in 0..h {
            for x in 0..w {
                p[y * w + x] = 0.04 * (x as f64 - 20.0);
                q[y * w + x] = 0.02 * (y as f64 - 22.0);
            }
        }
        let got = frankot_chellappa(&p, &q, w, h);
        let mean_t: f64 = (0..w * h).map(|i| z((i % w) as f64, (i / w) as f64)).sum::<f64>() / (w * h) as f64;
        let mut worst = 0.0f64;
        for i in 0..w * h {
            let t = z((i % w) as f64, (i / w) as f64) - mean_t;
            worst = worst.max((got[i] - t).abs());
        }
        // Heights span ~0..18; the discrete/continuous derivative mismatch stays small.
        assert!(worst < 0.6, "worst {worst}");
    }
}
