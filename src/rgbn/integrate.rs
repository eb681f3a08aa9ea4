//! Depth from normals.
//!
//! * [`poisson`]: least-squares integration inside the mask: minimise
//!   Σ (z_j − z_i − g_ij)² over neighbouring pixel pairs that are both in the mask, with
//!   `g_ij` the mean slope of the pair. Nothing outside the mask and nothing across its
//!   holes constrains the result (natural Neumann boundary), so a silhouette never drags
//!   the object's depth towards a made-up background. Solved by cascadic conjugate
//!   gradients: solve on a 2×-decimated problem, interpolate as the starting guess,
//!   refine; a few tens of iterations per level then suffice at 3 Mpx.
//! * [`frankot_chellappa`]: the FFT projection onto integrable gradients over the whole
//!   rectangle (periodic), for full-frame normal maps without a mask.
//!
//! Depth is in pixels towards the camera (y up), up to an additive constant per
//! connected component; [`poisson`] sets the mean over each solve to zero.

use rayon::prelude::*;
use rustfft::num_complex::Complex32;

use super::filter::{Gradient, NZ_MIN};
use super::plane::Plane;
use super::Rgbn;

/// Depth by masked Poisson integration of the normals of `rgbn` (n_z clamped at `NZ_MIN`).
pub fn depth_from_normals(rgbn: &Rgbn) -> Plane {
    poisson(&Gradient::from_rgbn(rgbn, NZ_MIN), &rgbn.mask)
}

/// One level of the cascade: gradients in depth-px per coarse pixel, mask, and spacing.
struct Problem {
    w: usize,
    h: usize,
    p: Vec<f32>,
    q: Vec<f32>,
    mask: Vec<bool>,
}

impl Problem {
    fn coarsen(&self) -> Problem {
        let (w, h) = (self.w.div_ceil(2), self.h.div_ceil(2));
        let mut p = vec![0.0; w * h];
        let mut q = vec![0.0; w * h];
        let mut mask = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                let (mut sp, mut sq, mut n) = (0.0, 0.0, 0);
                for (xx, yy) in [
                    (2 * x, 2 * y),
                    (2 * x + 1, 2 * y),
                    (2 * x, 2 * y + 1),
                    (2 * x + 1, 2 * y + 1),
                ] {
                    if xx < self.w && yy < self.h && self.mask[yy * self.w + xx] {
                        sp += self.p[yy * self.w + xx];
                        sq += self.q[yy * self.w + xx];
                        n += 1;
                    }
                }
                // A coarse pixel is in the mask when most of its fine pixels are; the slope
                // per coarse pixel is twice the slope per fine pixel.
                if n >= 2 {
                    let i = y * w + x;
                    mask[i] = true;
                    p[i] = 2.0 * sp / n as f32;
                    q[i] = 2.0 * sq / n as f32;
                }
            }
        }
        Problem { w, h, p, q, mask }
    }

    /// Right-hand side of the normal equations L z = b.
    fn rhs(&self) -> Vec<f64> {
        let (w, h) = (self.w, self.h);
        let mut b = vec![0.0f64; w * h];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if !self.mask[i] {
                    continue;
                }
                if x + 1 < w && self.mask[i + 1] {
                    let g = 0.5 * f64::from(self.p[i] + self.p[i + 1]);
                    b[i] -= g;
                    b[i + 1] += g;
                }
                if y + 1 < h && self.mask[i + w] {
                    // Going down a row is going -1 in y.
                    let g = -0.5 * f64::from(self.q[i] + self.q[i + w]);
                    b[i] -= g;
                    b[i + w] += g;
                }
            }
        }
        b
    }

    fn degree(&self, i: usize) -> f64 {
        let (w, x, y) = (self.w, i % self.w, i / self.w);
        let mut d = 0;
        if x > 0 && self.mask[i - 1] {
            d += 1;
        }
        if x + 1 < w && self.mask[i + 1] {
            d += 1;
        }
        if y > 0 && self.mask[i - w] {
            d += 1;
        }
        if y + 1 < self.h && self.mask[i + w] {
            d += 1;
        }
        f64::from(d)
    }

    /// (L + εI) z over the mask.
    fn apply(&self, z: &[f64], out: &mut [f64]) {
        let (w, h) = (self.w, self.h);
        let one = |(i, o): (usize, &mut f64)| {
            if !self.mask[i] {
                *o = 0.0;
                return;
            }
            let (x, y) = (i % w, i / w);
            let mut acc = EPS * z[i];
            for (ok, j) in [
                (x > 0, i.wrapping_sub(1)),
                (x + 1 < w, i + 1),
                (y > 0, i.wrapping_sub(w)),
                (y + 1 < h, i + w),
            ] {
                if ok && self.mask[j] {
                    acc += z[i] - z[j];
                }
            }
            *o = acc;
        };
        if out.len() >= PAR_MIN {
            out.par_iter_mut().enumerate().for_each(one);
        } else {
            out.iter_mut().enumerate().for_each(one);
        }
    }
}

/// Keeps each connected component's constant mode well posed without biasing the shape.
const EPS: f64 = 1e-7;

/// Vector kernels of the solver: parallel only where the grid is big enough to pay for
/// rayon's synchronisation (the coarse levels run thousands of tiny iterations).
const PAR_MIN: usize = 1 << 16;

fn dot(a: &[f64], b: &[f64]) -> f64 {
    if a.len() >= PAR_MIN {
        a.par_iter().zip(b).map(|(x, y)| x * y).sum()
    } else {
        a.iter().zip(b).map(|(x, y)| x * y).sum()
    }
}

/// Per-pixel in-mask neighbours as bits (1 left, 2 right, 4 up, 8 down, 16 the pixel
/// itself); 0 outside the mask.
fn neighbour_bits(pr: &Problem) -> Vec<u8> {
    let (w, h) = (pr.w, pr.h);
    (0..w * h)
        .map(|i| {
            if !pr.mask[i] {
                return 0;
            }
            let (x, y) = (i % w, i / w);
            16 | u8::from(x > 0 && pr.mask[i - 1])
                | u8::from(x + 1 < w && pr.mask[i + 1]) << 1
                | u8::from(y > 0 && pr.mask[i - w]) << 2
                | u8::from(y + 1 < h && pr.mask[i + w]) << 3
        })
        .collect()
}

/// `out = (L + εI) z` from the neighbour bits, and returns `z·out` (one pass over memory).
fn apply_dot(bits: &[u8], w: usize, z: &[f64], out: &mut [f64]) -> f64 {
    let row = |(y, o): (usize, &mut [f64])| -> f64 {
        let mut s = 0.0;
        for (x, ov) in o.iter_mut().enumerate() {
            let i = y * w + x;
            let b = bits[i];
            if b == 0 {
                *ov = 0.0;
                continue;
            }
            let zi = z[i];
            let mut acc = EPS * zi;
            if b & 1 != 0 {
                acc += zi - z[i - 1];
            }
            if b & 2 != 0 {
                acc += zi - z[i + 1];
            }
            if b & 4 != 0 {
                acc += zi - z[i - w];
            }
            if b & 8 != 0 {
                acc += zi - z[i + w];
            }
            *ov = acc;
            s += zi * acc;
        }
        s
    };
    if out.len() >= PAR_MIN {
        out.par_chunks_mut(w).enumerate().map(row).sum()
    } else {
        out.chunks_mut(w).enumerate().map(row).sum()
    }
}

/// Chunks of z, r (updated) and d, A·d, M⁻¹ (read) that one CG update pass visits.
type UpdateChunks<'a> = ((&'a mut [f64], &'a mut [f64]), (&'a [f64], (&'a [f64], &'a [f64])));

/// Jacobi-preconditioned conjugate gradients from the initial guess `z`. The vector
/// updates of one iteration are fused into a single pass that also yields the next
/// `r·M⁻¹r` and `r·r`.
fn cg(pr: &Problem, z: &mut [f64], max_iter: usize, rel_tol: f64) {
    let b = pr.rhs();
    let n = z.len();
    let bits = neighbour_bits(pr);
    let inv_diag: Vec<f64> = (0..n)
        .map(|i| if pr.mask[i] { 1.0 / (pr.degree(i) + EPS) } else { 0.0 })
        .collect();
    let mut az = vec![0.0; n];
    pr.apply(z, &mut az);
    let mut r: Vec<f64> = (0..n).map(|i| if pr.mask[i] { b[i] - az[i] } else { 0.0 }).collect();
    let bnorm = dot(&b, &b).sqrt().max(1e-30);
    let zr: Vec<f64> = r.iter().zip(&inv_diag).map(|(r, d)| r * d).collect();
    let mut d = zr;
    let mut rz = dot(&r, &d);
    let mut rr = dot(&r, &r);
    let mut ad = vec![0.0; n];
    for _ in 0..max_iter {
        if rr.sqrt() <= rel_tol * bnorm {
            break;
        }
        let dad = apply_dot(&bits, pr.w, &d, &mut ad);
        if dad.is_nan() || dad <= 0.0 {
            break;
        }
        let alpha = rz / dad;
        // z += αd; r −= α·Ad; and the sums for β and the stopping test.
        let update = |((zc, rc), (dc, (adc, ic))): UpdateChunks<'_>| {
            let (mut s_rz, mut s_rr) = (0.0f64, 0.0f64);
            for k in 0..zc.len() {
                zc[k] += alpha * dc[k];
                rc[k] -= alpha * adc[k];
                s_rz += rc[k] * rc[k] * ic[k];
                s_rr += rc[k] * rc[k];
            }
            (s_rz, s_rr)
        };
        const CH: usize = 8192;
        let (rz_new, rr_new) = if n >= PAR_MIN {
            z.par_chunks_mut(CH)
                .zip(r.par_chunks_mut(CH))
                .zip(d.par_chunks(CH).zip(ad.par_chunks(CH).zip(inv_diag.par_chunks(CH))))
                .map(update)
                .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1))
        } else {
            z.chunks_mut(CH)
                .zip(r.chunks_mut(CH))
                .zip(d.chunks(CH).zip(ad.chunks(CH).zip(inv_diag.chunks(CH))))
                .map(update)
                .fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1))
        };
        let beta = rz_new / rz.max(1e-300);
        rz = rz_new;
        rr = rr_new;
        let upd_d = |(dc, (rc, ic)): (&mut [f64], (&[f64], &[f64]))| {
            for k in 0..dc.len() {
                dc[k] = rc[k] * ic[k] + beta * dc[k];
            }
        };
        if n >= PAR_MIN {
            d.par_chunks_mut(CH)
                .zip(r.par_chunks(CH).zip(inv_diag.par_chunks(CH)))
                .for_each(upd_d);
        } else {
            d.chunks_mut(CH)
                .zip(r.chunks(CH).zip(inv_diag.chunks(CH)))
                .for_each(upd_d);
        }
    }
}

/// Masked least-squares integration of a gradient field (see the module docs).
pub fn poisson(g: &Gradient, mask: &[bool]) -> Plane {
    let (w, h) = (g.width(), g.height());
    let mut levels = vec![Problem {
        w,
        h,
        p: g.p.data.clone(),
        q: g.q.data.clone(),
        mask: mask.to_vec(),
    }];
    while levels.last().is_some_and(|l| l.w.max(l.h) > 48) {
        let next = levels.last().map(Problem::coarsen);
        if let Some(n) = next {
            levels.push(n);
        }
    }
    let mut z: Vec<f64> = Vec::new();
    let top = levels.len() - 1;
    for (k, pr) in levels.iter().enumerate().rev() {
        if z.is_empty() {
            z = vec![0.0; pr.w * pr.h];
        } else {
            let prev = &levels[k + 1];
            z = prolong(&z, prev.w, prev.h, &prev.mask, pr);
        }
        // Coarse levels are cheap: solve them well; fine levels only refine.
        let iters = if k == top { 500 } else { (24usize << k.min(3)).min(200) };
        cg(pr, &mut z, iters, 1e-6);
    }
    let mut out = Plane::new(w, h);
    let (mut s, mut n) = (0.0f64, 0usize);
    for i in 0..w * h {
        if mask[i] {
            s += z[i];
            n += 1;
        }
    }
    let mean = s / n.max(1) as f64;
    for i in 0..w * h {
        out.data[i] = if mask[i] { (z[i] - mean) as f32 } else { 0.0 };
    }
    out
}

/// Bilinear interpolation of a coarse depth to the next finer level (depth units are the
/// same at every level, so no rescaling), using only coarse pixels inside the mask.
fn prolong(zc: &[f64], cw: usize, ch: usize, cmask: &[bool], fine: &Problem) -> Vec<f64> {
    (0..fine.w * fine.h)
        .into_par_iter()
        .map(|i| {
            if !fine.mask[i] {
                return 0.0;
            }
            let (x, y) = (i % fine.w, i / fine.w);
            let u = ((x as f64 - 0.5) / 2.0).clamp(0.0, (cw - 1) as f64);
            let v = ((y as f64 - 0.5) / 2.0).clamp(0.0, (ch - 1) as f64);
            let (x0, y0) = (u.floor() as usize, v.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(cw - 1), (y0 + 1).min(ch - 1));
            let (fx, fy) = (u - x0 as f64, v - y0 as f64);
            let (mut s, mut sw) = (0.0, 0.0);
            for (xx, yy, wt) in [
                (x0, y0, (1.0 - fx) * (1.0 - fy)),
                (x1, y0, fx * (1.0 - fy)),
                (x0, y1, (1.0 - fx) * fy),
                (x1, y1, fx * fy),
            ] {
                let j = yy * cw + xx;
                if cmask[j] {
                    s += wt * zc[j];
                    sw += wt;
                }
            }
            if sw > 0.0 {
                s / sw
            } else {
                0.0
            }
        })
        .collect()
}

/// Frankot–Chellappa: the integrable surface closest to `(p, q)` in the Fourier sense,
/// over the whole rectangle (periodic boundary), mean depth 0.
pub fn frankot_chellappa(g: &Gradient) -> Plane {
    let (w, h) = (g.width(), g.height());
    let mut pf: Vec<Complex32> = g.p.data.iter().map(|&v| Complex32::new(v, 0.0)).collect();
    // Derivative along rows (down) is -q.
    let mut qf: Vec<Complex32> = g.q.data.iter().map(|&v| Complex32::new(-v, 0.0)).collect();
    super::fft::fft2(&mut pf, w, h, false);
    super::fft::fft2(&mut qf, w, h, false);
    let freq = |k: usize, n: usize| -> f32 {
        let k = if k > n / 2 { k as f32 - n as f32 } else { k as f32 };
        2.0 * std::f32::consts::PI * k / n as f32
    };
    let mut z: Vec<Complex32> = (0..w * h)
        .into_par_iter()
        .map(|i| {
            let (u, v) = (freq(i % w, w), freq(i / w, h));
            let d = u * u + v * v;
            if d <= 0.0 {
                return Complex32::new(0.0, 0.0);
            }
            let j = Complex32::new(0.0, 1.0);
            (-j * u * pf[i] - j * v * qf[i]) / d
        })
        .collect();
    super::fft::fft2(&mut z, w, h, true);
    let scale = 1.0 / (w * h) as f32;
    Plane {
        width: w,
        height: h,
        data: z.iter().map(|c| c.re * scale).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rgbn::synthetic;

    #[test]
    fn sphere_depth_within_one_percent_of_radius() {
        let r = 70.0f32;
        let s = synthetic::sphere(200, 180, r);
        let z = depth_from_normals(&s);
        let mut diffs = Vec::new();
        let mut idx = Vec::new();
        for row in 0..180 {
            for col in 0..200 {
                let (x, y) = synthetic::centred_xy(col, row, 200, 180);
                let rr = (x * x + y * y).sqrt();
                if rr < 0.9 * r {
                    let truth = (r * r - rr * rr).sqrt();
                    diffs.push(z.at(col, row) - truth);
                    idx.push((col, row));
                }
            }
        }
        let offset = diffs.iter().sum::<f32>() / diffs.len() as f32;
        let worst = diffs.iter().map(|d| (d - offset).abs()).fold(0.0f32, f32::max);
        eprintln!(
            "sphere integration: worst {worst:.3} px = {:.3}% of R",
            100.0 * worst / r
        );
        assert!(worst < 0.01 * r, "worst {worst} px");
    }

    #[test]
    fn frankot_chellappa_recovers_a_bump() {
        let (w, h) = (96, 80);
        let bump = |x: f32, y: f32| 12.0 * (-(x * x + y * y) / (2.0 * 12.0f32.powi(2))).exp();
        let s = synthetic::from_height_field(w, h, 1e9, |x, y| {
            Some(synthetic::Sample {
                object: 0,
                depth_px: bump(x, y),
                albedo: [0.5; 3],
            })
        });
        let z = frankot_chellappa(&Gradient::from_rgbn(&s, NZ_MIN));
        let mut d = Vec::new();
        for row in 0..h {
            for col in 0..w {
                let (x, y) = synthetic::centred_xy(col, row, w, h);
                d.push(z.at(col, row) - bump(x, y));
            }
        }
        let off = d.iter().sum::<f32>() / d.len() as f32;
        let worst = d.iter().map(|v| (v - off).abs()).fold(0.0f32, f32::max);
        assert!(worst < 0.12, "worst {worst} (bump height 12)");
    }

    #[test]
    fn holes_and_components_stay_finite() {
        let mut s = synthetic::sphere(64, 64, 30.0);
        for i in (0..64 * 64).step_by(7) {
            s.mask[i] = false;
            s.normal[i] = [0.0; 3];
        }
        let z = depth_from_normals(&s);
        assert!(z.is_finite());
    }
}
