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
//!   rectangle (mirror-extended at its borders), for full-frame normal maps without a
//!   mask and for the near-light solver's coarse depth.
//!
//! Depth is in pixels towards the camera (y up), up to an additive constant per
//! connected component; [`poisson`] sets the mean over each solve to zero.

use std::borrow::Cow;

use rayon::prelude::*;
use rustfft::num_complex::Complex64;

use super::filter::{Gradient, NZ_MIN};
use super::plane::Plane;
use super::Rgbn;

/// Depth by masked Poisson integration of the normals of `rgbn` (n_z clamped at `NZ_MIN`).
pub fn depth_from_normals(rgbn: &Rgbn) -> Plane {
    poisson(&Gradient::from_rgbn(rgbn, NZ_MIN), &rgbn.mask)
}

/// One level of the cascade: gradients in depth-px per coarse pixel, and mask. The finest
/// level borrows the caller's planes.
struct Problem<'a> {
    w: usize,
    h: usize,
    p: Cow<'a, [f32]>,
    q: Cow<'a, [f32]>,
    mask: Cow<'a, [bool]>,
}

impl Problem<'_> {
    fn coarsen(&self) -> Problem<'static> {
        let (w, h) = (self.w.div_ceil(2), self.h.div_ceil(2));
        let mut p = vec![0.0; w * h];
        let mut q = vec![0.0; w * h];
        let mut mask = vec![false; w * h];
        // Rows of the coarse level are independent.
        let row = |y: usize, pr: &mut [f32], qr: &mut [f32], mr: &mut [bool]| {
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
                    mr[x] = true;
                    pr[x] = 2.0 * sp / n as f32;
                    qr[x] = 2.0 * sq / n as f32;
                }
            }
        };
        p.par_chunks_mut(w)
            .zip(q.par_chunks_mut(w))
            .zip(mask.par_chunks_mut(w))
            .enumerate()
            .for_each(|(y, ((pr, qr), mr))| row(y, pr, qr, mr));
        Problem {
            w,
            h,
            p: Cow::Owned(p),
            q: Cow::Owned(q),
            mask: Cow::Owned(mask),
        }
    }

    /// Per-pixel in-mask neighbours as bits (1 left, 2 right, 4 up, 8 down, 16 the pixel
    /// itself); 0 outside the mask.
    fn neighbour_bits(&self) -> Vec<u8> {
        let (w, h, mask) = (self.w, self.h, &self.mask);
        let mut bits = vec![0u8; w * h];
        bits.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            for (x, b) in row.iter_mut().enumerate() {
                let i = y * w + x;
                if mask[i] {
                    *b = 16
                        | u8::from(x > 0 && mask[i - 1])
                        | u8::from(x + 1 < w && mask[i + 1]) << 1
                        | u8::from(y > 0 && mask[i - w]) << 2
                        | u8::from(y + 1 < h && mask[i + w]) << 3;
                }
            }
        });
        bits
    }

    /// Right-hand side of the normal equations L z = b at pixel `i` (with bits `b`):
    /// each in-mask pair's mean slope, gathered in the order a raster scatter adds it.
    fn rhs_at(&self, i: usize, b: u8) -> f64 {
        let w = self.w;
        // Going down a row is going -1 in y.
        let g_down = |j: usize| -0.5 * f64::from(self.q[j] + self.q[j + w]);
        let g_right = |j: usize| 0.5 * f64::from(self.p[j] + self.p[j + 1]);
        let mut s = 0.0;
        if b & 4 != 0 {
            s += g_down(i - w);
        }
        if b & 1 != 0 {
            s += g_right(i - 1);
        }
        if b & 2 != 0 {
            s -= g_right(i);
        }
        if b & 8 != 0 {
            s -= g_down(i);
        }
        s
    }
}

/// Keeps each connected component's constant mode well posed without biasing the shape.
const EPS: f64 = 1e-7;

/// Vector kernels of the solver: parallel only where the grid is big enough to pay for
/// rayon's synchronisation (the coarse levels run thousands of tiny iterations).
const PAR_MIN: usize = 1 << 16;

/// Rows per task of the fused stencil pass: big enough to amortise the two halo rows, small
/// enough that the block's new direction is still in cache when A·d reads it.
const BLOCK_PX: usize = 16 * 1024;

/// Jacobi preconditioner 1 / (degree + ε) by neighbour bits; 0 outside the mask (bits 0).
/// A table, not a division per pixel and pass (the division dominated the vector passes).
const INV_DIAG: [f32; 32] = {
    let mut t = [0.0f32; 32];
    let mut b = 16;
    while b < 32 {
        let deg = (b & 1) + ((b >> 1) & 1) + ((b >> 2) & 1) + ((b >> 3) & 1);
        t[b] = (1.0 / (deg as f64 + EPS)) as f32;
        b += 1;
    }
    t
};

#[inline(always)]
fn inv_diag(b: u8) -> f32 {
    INV_DIAG[usize::from(b & 31)]
}

/// Σ a·b in f64 over 8 independent lanes (so the loop vectorises).
fn dot_lanes(a: &[f32], b: &[f32]) -> f64 {
    let mut acc = [0.0f64; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += f64::from(x[k]) * f64::from(y[k]);
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| f64::from(*x) * f64::from(*y)).sum();
    acc.iter().sum::<f64>() + tail
}

/// One row of `(L + εI) c`: `up`/`dn` are the rows above and below (any row where there
/// is none: the bits mask them out). Outside the mask `c` is 0, so is the result.
fn stencil_row(bits: &[u8], up: &[f32], c: &[f32], dn: &[f32], out: &mut [f32]) {
    let w = c.len();
    let eps = EPS as f32;
    let m = |b: u8, k: u32| f32::from((b >> k) & 1);
    let one = |b: u8, ci: f32, l: f32, r: f32, u: f32, d: f32| {
        eps * ci + m(b, 0) * (ci - l) + m(b, 1) * (ci - r) + m(b, 2) * (ci - u) + m(b, 3) * (ci - d)
    };
    if w == 1 {
        out[0] = one(bits[0], c[0], 0.0, 0.0, up[0], dn[0]);
        return;
    }
    out[0] = one(bits[0], c[0], 0.0, c[1], up[0], dn[0]);
    out[w - 1] = one(bits[w - 1], c[w - 1], c[w - 2], 0.0, up[w - 1], dn[w - 1]);
    let n = w - 2;
    let (l, cc, r) = (&c[..n], &c[1..=n], &c[2..]);
    let (u, d, b, o) = (&up[1..=n], &dn[1..=n], &bits[1..=n], &mut out[1..=n]);
    for k in 0..n {
        o[k] = one(b[k], cc[k], l[k], r[k], u[k], d[k]);
    }
}

/// The rows of a plane just outside a block of rows (none at the grid's edge).
#[derive(Clone, Copy)]
struct Halo<'a> {
    above: Option<&'a [f32]>,
    below: Option<&'a [f32]>,
}

/// `out = (L + εI) c` over rows `y0..y0 + out.len() / w` of the grid, with the rows
/// of `c` just outside the block given by `halo`, and returns `c·out`.
fn stencil_block(bits: &[u8], w: usize, h: usize, y0: usize, c: &[f32], halo: Halo<'_>, out: &mut [f32]) -> f64 {
    let Halo { above, below } = halo;
    let rows = out.len() / w;
    let mut s = 0.0;
    for (k, o) in out.chunks_mut(w).enumerate() {
        let y = y0 + k;
        let cur = &c[k * w..(k + 1) * w];
        let up = if k > 0 {
            &c[(k - 1) * w..k * w]
        } else {
            above.unwrap_or(cur)
        };
        let dn = if k + 1 < rows {
            &c[(k + 1) * w..(k + 2) * w]
        } else {
            below.unwrap_or(cur)
        };
        debug_assert!(y < h);
        stencil_row(&bits[y * w..(y + 1) * w], up, cur, dn, o);
        s += dot_lanes(cur, o);
    }
    s
}

/// The new search direction `M⁻¹r + βd` of one row.
fn direction_row(bits: &[u8], r: &[f32], d: &[f32], beta: f32, out: &mut [f32]) {
    for (((o, b), r), d) in out.iter_mut().zip(bits).zip(r).zip(d) {
        *o = inv_diag(*b) * r + beta * d;
    }
}

fn rows_per_block(w: usize) -> usize {
    (BLOCK_PX / w).max(1)
}

/// Runs `f` over matching row blocks of the three mutable planes (parallel on big grids)
/// and sums its results.
fn blocks3<F>(n: usize, w: usize, a: &mut [f32], b: &mut [f32], c: &mut [f32], f: F) -> f64
where
    F: Fn(usize, &mut [f32], &mut [f32], &mut [f32]) -> f64 + Sync,
{
    let ch = rows_per_block(w) * w;
    if n >= PAR_MIN {
        a.par_chunks_mut(ch)
            .zip(b.par_chunks_mut(ch))
            .zip(c.par_chunks_mut(ch))
            .enumerate()
            .map(|(k, ((a, b), c))| f(k * ch / w, a, b, c))
            .sum()
    } else {
        a.chunks_mut(ch)
            .zip(b.chunks_mut(ch))
            .zip(c.chunks_mut(ch))
            .enumerate()
            .map(|(k, ((a, b), c))| f(k * ch / w, a, b, c))
            .sum()
    }
}

/// Jacobi-preconditioned conjugate gradients from the initial guess `z`.
///
/// Vectors are f32 (the depth itself is f32, and the few tens of iterations per level
/// are far from f32's rounding floor), all sums are f64. Each iteration is two passes
/// over memory: (1) r −= α·Ad with the sums for β and the stopping test, and (2) z += αd
/// of the previous direction, the new direction d' = M⁻¹r + βd and A·d' with d'·Ad',
/// block by block, so A·d' reads d' from cache. d' goes to a second buffer because a
/// block's A·d' needs the rows next to it, which another thread is rewriting; those two
/// rows are recomputed locally from r and d.
fn cg(pr: &Problem<'_>, z: &mut [f32], max_iter: usize, rel_tol: f64) {
    let (w, h) = (pr.w, pr.h);
    let n = w * h;
    let bits = pr.neighbour_bits();
    let mut r = vec![0.0f32; n];
    let mut d = vec![0.0f32; n];
    // r = b − A z, d = M⁻¹ r; sums b·b, r·M⁻¹r, r·r.
    let init = |y: usize, rr_: &mut [f32], dd: &mut [f32]| -> [f64; 3] {
        let mut s = [0.0f64; 3];
        for x in 0..w {
            let i = y * w + x;
            let b = bits[i];
            if b == 0 {
                continue;
            }
            let rhs = pr.rhs_at(i, b);
            let zi = f64::from(z[i]);
            // The neighbours' indices are only used where their bit is set.
            let nb = |bit: u8, j: usize| if b & bit != 0 { zi - f64::from(z[j]) } else { 0.0 };
            let az = EPS * zi + nb(1, i.wrapping_sub(1)) + nb(2, i + 1) + nb(4, i.wrapping_sub(w)) + nb(8, i + w);
            let ri = (rhs - az) as f32;
            rr_[x] = ri;
            dd[x] = inv_diag(b) * ri;
            s[0] += rhs * rhs;
            s[1] += f64::from(ri) * f64::from(dd[x]);
            s[2] += f64::from(ri) * f64::from(ri);
        }
        s
    };
    let add3 = |a: [f64; 3], b: [f64; 3]| [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
    let [bb, mut rz, mut rr] = r
        .par_chunks_mut(w)
        .zip(d.par_chunks_mut(w))
        .enumerate()
        .map(|(y, (a, b))| init(y, a, b))
        .reduce(|| [0.0; 3], add3);
    let bnorm = bb.sqrt().max(1e-30);
    let mut ad = vec![0.0f32; n];
    let mut d2 = vec![0.0f32; n];
    let rpb = rows_per_block(w);
    // A·d of the first direction.
    let mut dad = {
        let ch = rpb * w;
        let f = |(k, o): (usize, &mut [f32])| {
            let y0 = k * rpb;
            let y1 = y0 + o.len() / w;
            let above = (y0 > 0).then(|| &d[(y0 - 1) * w..y0 * w]);
            let below = (y1 < h).then(|| &d[y1 * w..(y1 + 1) * w]);
            stencil_block(&bits, w, h, y0, &d[y0 * w..y1 * w], Halo { above, below }, o)
        };
        if n >= PAR_MIN {
            ad.par_chunks_mut(ch).enumerate().map(f).sum()
        } else {
            ad.chunks_mut(ch).enumerate().map(f).sum::<f64>()
        }
    };
    for it in 0..max_iter {
        if rr.sqrt() <= rel_tol * bnorm {
            break;
        }
        if dad.is_nan() || dad <= 0.0 {
            break;
        }
        let alpha = rz / dad;
        let a32 = alpha as f32;
        // r −= α·Ad; r·M⁻¹r and r·r.
        let upd_r = |(rc, (adc, bc)): (&mut [f32], (&[f32], &[u8]))| -> (f64, f64) {
            let mut s_rz = [0.0f64; 8];
            let mut s_rr = [0.0f64; 8];
            let mut one = |k: usize, r: &mut f32, a: f32, b: u8| {
                *r -= a32 * a;
                let rv = f64::from(*r);
                s_rr[k] += rv * rv;
                s_rz[k] += rv * rv * f64::from(inv_diag(b));
            };
            let mut rch = rc.chunks_exact_mut(8);
            let (ach, bch) = (adc.chunks_exact(8), bc.chunks_exact(8));
            let (ar, br) = (ach.remainder(), bch.remainder());
            for ((r8, a8), b8) in (&mut rch).zip(ach).zip(bch) {
                for k in 0..8 {
                    one(k, &mut r8[k], a8[k], b8[k]);
                }
            }
            for (k, r) in rch.into_remainder().iter_mut().enumerate() {
                one(k, r, ar[k], br[k]);
            }
            (s_rz.iter().sum(), s_rr.iter().sum())
        };
        const CH: usize = 8192;
        let (rz_new, rr_new) = if n >= PAR_MIN {
            r.par_chunks_mut(CH)
                .zip(ad.par_chunks(CH).zip(bits.par_chunks(CH)))
                .map(upd_r)
                .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1))
        } else {
            r.chunks_mut(CH)
                .zip(ad.chunks(CH).zip(bits.chunks(CH)))
                .map(upd_r)
                .fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1))
        };
        let beta = rz_new / rz.max(1e-300);
        rz = rz_new;
        rr = rr_new;
        if it + 1 == max_iter || rr.sqrt() <= rel_tol * bnorm {
            // Last step: only z += αd is left.
            let upd = |(zc, dc): (&mut [f32], &[f32])| {
                for (z, d) in zc.iter_mut().zip(dc) {
                    *z += a32 * d;
                }
            };
            if n >= PAR_MIN {
                z.par_chunks_mut(CH).zip(d.par_chunks(CH)).for_each(upd);
            } else {
                z.chunks_mut(CH).zip(d.chunks(CH)).for_each(upd);
            }
            return;
        }
        let b32 = beta as f32;
        // z += αd; d' = M⁻¹r + βd; Ad'; d'·Ad'.
        let (dd, rr_, bits_) = (&d, &r, &bits);
        dad = blocks3(n, w, z, &mut d2, &mut ad, |y0, zc, dc, oc| {
            let rows = dc.len() / w;
            let y1 = y0 + rows;
            let lo = y0 * w;
            let m = zc.len();
            for (z, d) in zc.iter_mut().zip(&dd[lo..lo + m]) {
                *z += a32 * d;
            }
            for k in 0..rows {
                let s = (y0 + k) * w..(y0 + k + 1) * w;
                direction_row(
                    &bits_[s.clone()],
                    &rr_[s.clone()],
                    &dd[s],
                    b32,
                    &mut dc[k * w..(k + 1) * w],
                );
            }
            let halo = |y: usize| {
                let mut row = vec![0.0f32; w];
                let s = y * w..(y + 1) * w;
                direction_row(&bits_[s.clone()], &rr_[s.clone()], &dd[s], b32, &mut row);
                row
            };
            let above = (y0 > 0).then(|| halo(y0 - 1));
            let below = (y1 < h).then(|| halo(y1));
            let halo = Halo {
                above: above.as_deref(),
                below: below.as_deref(),
            };
            stencil_block(bits_, w, h, y0, dc, halo, oc)
        });
        std::mem::swap(&mut d, &mut d2);
    }
    // max_iter == 0 or converged before the first step: nothing to add.
}

/// Masked least-squares integration of a gradient field (see the module docs).
pub fn poisson(g: &Gradient, mask: &[bool]) -> Plane {
    let (w, h) = (g.width(), g.height());
    let mut levels = vec![Problem {
        w,
        h,
        p: Cow::Borrowed(&g.p.data),
        q: Cow::Borrowed(&g.q.data),
        mask: Cow::Borrowed(mask),
    }];
    while levels.last().is_some_and(|l| l.w.max(l.h) > 48) {
        let next = levels.last().map(Problem::coarsen);
        if let Some(n) = next {
            levels.push(n);
        }
    }
    let mut z: Vec<f32> = Vec::new();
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
    let (s, n) = z
        .par_chunks(8192)
        .zip(mask.par_chunks(8192))
        .map(|(zc, mc)| {
            zc.iter()
                .zip(mc)
                .filter(|(_, m)| **m)
                .fold((0.0f64, 0usize), |(s, n), (z, _)| (s + f64::from(*z), n + 1))
        })
        .reduce(|| (0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    let mean = s / n.max(1) as f64;
    Plane {
        width: w,
        height: h,
        data: z
            .par_iter()
            .zip(mask.par_iter())
            .map(|(z, m)| if *m { (f64::from(*z) - mean) as f32 } else { 0.0 })
            .collect(),
    }
}

/// Bilinear interpolation of a coarse depth to the next finer level (depth units are the
/// same at every level, so no rescaling), using only coarse pixels inside the mask. The
/// taps and weights of a fine column (row) are the same down the column (along the row),
/// so they are computed once per column and per row.
fn prolong(zc: &[f32], cw: usize, ch: usize, cmask: &[bool], fine: &Problem<'_>) -> Vec<f32> {
    // Coarse taps (t0, t1) and the weight of t1 for fine coordinate `x` on an axis with
    // `n` coarse samples.
    let taps = |x: usize, n: usize| {
        let u = ((x as f64 - 0.5) / 2.0).clamp(0.0, (n - 1) as f64);
        let t0 = u.floor() as usize;
        (t0, (t0 + 1).min(n - 1), u - t0 as f64)
    };
    let cols: Vec<(usize, usize, f64)> = (0..fine.w).map(|x| taps(x, cw)).collect();
    let mut out = vec![0.0f32; fine.w * fine.h];
    out.par_chunks_mut(fine.w).enumerate().for_each(|(y, row)| {
        let (y0, y1, fy) = taps(y, ch);
        let mrow = &fine.mask[y * fine.w..(y + 1) * fine.w];
        for ((o, &m), &(x0, x1, fx)) in row.iter_mut().zip(mrow).zip(&cols) {
            if !m {
                continue;
            }
            let (mut s, mut sw) = (0.0, 0.0);
            for (xx, yy, wt) in [
                (x0, y0, (1.0 - fx) * (1.0 - fy)),
                (x1, y0, fx * (1.0 - fy)),
                (x0, y1, (1.0 - fx) * fy),
                (x1, y1, fx * fy),
            ] {
                let j = yy * cw + xx;
                if cmask[j] {
                    s += wt * f64::from(zc[j]);
                    sw += wt;
                }
            }
            if sw > 0.0 {
                *o = (s / sw) as f32;
            }
        }
    });
    out
}

/// Frankot–Chellappa: the least-squares depth z (row-major, `w` x `h`, unit grid) whose
/// gradient is closest to `p` = ∂z/∂col and `q` = ∂z/∂row in the Fourier sense; the mean
/// of z is 0.
///
/// The gradient field is extended by mirror symmetry (even in depth, so odd in the
/// gradient across each border) to twice the size, which makes the Fourier solution
/// consistent with the image borders instead of wrapping the left edge onto the right.
pub fn frankot_chellappa(p: &[f64], q: &[f64], w: usize, h: usize) -> Vec<f64> {
    let (w2, h2) = (2 * w, 2 * h);
    let mut pe = vec![Complex64::new(0.0, 0.0); w2 * h2];
    let mut qe = pe.clone();
    for y in 0..h2 {
        let (sy, fy) = if y < h { (y, 1.0) } else { (h2 - 1 - y, -1.0) };
        for x in 0..w2 {
            let (sx, fx) = if x < w { (x, 1.0) } else { (w2 - 1 - x, -1.0) };
            pe[y * w2 + x].re = fx * p[sy * w + sx];
            qe[y * w2 + x].re = fy * q[sy * w + sx];
        }
    }
    super::fft::fft2(&mut pe, w2, h2, false);
    super::fft::fft2(&mut qe, w2, h2, false);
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
                let num = pe[i] * Complex64::new(0.0, -wu) + qe[i] * Complex64::new(0.0, -wv);
                num / d
            } else {
                Complex64::new(0.0, 0.0)
            };
        }
    }
    super::fft::fft2(&mut pe, w2, h2, true);
    let scale = 1.0 / (w2 * h2) as f64;
    let mut z = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            z[y * w + x] = pe[y * w2 + x].re * scale;
        }
    }
    z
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
        let g = Gradient::from_rgbn(&s, NZ_MIN);
        // The gradient is along y (up); the rows go down.
        let p: Vec<f64> = g.p.data.iter().map(|&v| f64::from(v)).collect();
        let q: Vec<f64> = g.q.data.iter().map(|&v| -f64::from(v)).collect();
        let z = frankot_chellappa(&p, &q, w, h);
        let mut d = Vec::new();
        for row in 0..h {
            for col in 0..w {
                let (x, y) = synthetic::centred_xy(col, row, w, h);
                d.push(z[row * w + col] as f32 - bump(x, y));
            }
        }
        let off = d.iter().sum::<f32>() / d.len() as f32;
        let worst = d.iter().map(|v| (v - off).abs()).fold(0.0f32, f32::max);
        assert!(worst < 0.12, "worst {worst} (bump height 12)");
    }

    #[test]
    fn frankot_chellappa_recovers_a_paraboloid_to_its_borders() {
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
