//! `--method ls` with distant lights in one pass over the samples.
//!
//! The baseline (see [`super::pixel::solve_ls`]) is a projection of the clamped grey
//! followed by the per-channel albedo with the normal held fixed, which reads every
//! sample twice. Everything it needs is a sum over the lights that can be taken before
//! the normal is known:
//!
//! - the scaled normal `b = Σ min(g, 1)·p_j` (`p_j`: rows of (LᵀL)⁻¹Lᵀ);
//! - `A_c = Σ x̃_c·l_j` per channel, so that the albedo numerator `Σ x̃_c·(n·l_j)` is
//!   `n·A_c` and the denominator `Σ (n·l_j)²` is `nᵀMn` (M = LᵀL);
//! - `Σ g²`, so that the residual `Σ (g − b·l_j)²` is `Σ g² − bᵀMb` (b minimises it, so
//!   the identity is exact up to second order in b's rounding).
//!
//! The albedo clamps the shading at zero (`max(0, n·l)`), so the identities hold where
//! every light faces the surface. A cone test on the lights settles that for most pixels
//! with one dot product; the others (near the rim) subtract the lights behind them in a
//! second pass over their samples, which are still in cache.

use super::block::{result, Finish};
use super::lanes::{dot3, load_rgb, prefetch, F8, L, ONE, Z, ZF};
use super::kernel::LUMA;
use super::lights::LightRows;
use super::pixel::PixelResult;
use crate::stack::Stack;

/// How far ahead of the block being solved each frame's samples are fetched, in pixels.
const PREFETCH_PX: usize = 64;

/// Per-light constants of the one-pass solve, and the lights' cone.
#[derive(Debug, Clone)]
pub struct LsLights {
    /// Per light: grey weights `LUMA_c / e_c` (3), the pseudo-inverse row (3) and
    /// `l_j / e_c` per channel (9).
    consts: Vec<[f32; 15]>,
    dir: Vec<[f32; 3]>,
    inv: Vec<[f32; 3]>,
    /// LᵀL, packed upper triangle (xx, xy, xz, yy, yz, zz).
    m: [f32; 6],
    /// Unit axis of the lights' cone and the least `n·axis` at which every light is
    /// in front of the surface (> 1 when no such normal exists).
    axis: [f32; 3],
    min_cos: f32,
}

impl LsLights {
    pub fn new(rows: &LightRows, pinv: &[[f32; 3]]) -> Self {
        let dir: Vec<[f32; 3]> = rows.dir.iter().map(|d| d.map(|v| v as f32)).collect();
        let inv = rows.inv_rgb.clone();
        let consts = (0..dir.len())
            .map(|j| {
                let mut c = [0.0f32; 15];
                for ch in 0..3 {
                    c[ch] = LUMA[ch] * inv[j][ch];
                    c[3 + ch] = pinv[j][ch];
                    for a in 0..3 {
                        c[6 + 3 * ch + a] = inv[j][ch] * dir[j][a];
                    }
                }
                c
            })
            .collect();
        let mut m = [0.0f64; 6];
        let mut sum = [0.0f64; 3];
        for d in &rows.dir {
            let [x, y, z] = *d;
            m = [
                m[0] + x * x,
                m[1] + x * y,
                m[2] + x * z,
                m[3] + y * y,
                m[4] + y * z,
                m[5] + z * z,
            ];
            for a in 0..3 {
                sum[a] += d[a];
            }
        }
        let len = crate::geom::norm(sum).max(1e-12);
        let axis = sum.map(|v| v / len);
        // The widest light's angle θ from the axis: every light is in front of a surface
        // whose normal is within 90° − θ of the axis, i.e. n·axis ≥ sin θ. A small margin
        // covers the f32 normal.
        let widest_cos = rows
            .dir
            .iter()
            .map(|d| crate::geom::dot(*d, axis) / crate::geom::norm(*d).max(1e-12))
            .fold(1.0f64, f64::min);
        let min_cos = if widest_cos > 0.0 {
            ((1.0 - widest_cos * widest_cos).max(0.0).sqrt() + 1e-4) as f32
        } else {
            2.0
        };
        Self {
            consts,
            dir,
            inv,
            m: m.map(|v| v as f32),
            axis: axis.map(|v| v as f32),
            min_cos,
        }
    }

    pub fn len(&self) -> usize {
        self.consts.len()
    }

    pub fn is_empty(&self) -> bool {
        self.consts.is_empty()
    }
}

/// `vᵀMv` lane-wise for the packed symmetric `m`.
#[inline(always)]
fn quad<const FMA: bool>(m: &[f32; 6], v: [F8; 3]) -> F8 {
    let s = m.map(F8::splat);
    let [x, y, z] = v;
    let diag = dot3::<FMA>([s[0], s[3], s[5]], x * x, y * y, z * z);
    let off = dot3::<FMA>([s[1], s[2], s[4]], x * y, x * z, y * z);
    off.mad::<FMA>(F8::splat(2.0), diag)
}

/// Block `p0`'s samples under light `j` (`srcs`: each light's row segment and channels).
#[inline(always)]
fn sample<const SIMD: bool>(srcs: &[(&[u16], usize)], j: usize, p0: usize, lanes: usize) -> [F8; 3] {
    let (s, ch) = srcs[j];
    load_rgb::<SIMD>(&s[p0 * ch..], ch, lanes)
}

/// Solve pixels `i0 .. i0 + n` (one row segment) into `out[p]` where `want[p]`.
#[inline(always)]
pub fn solve<const FMA: bool>(
    stack: &Stack,
    rows: &LightRows,
    ll: &LsLights,
    i0: usize,
    n: usize,
    want: &[bool],
    out: &mut [PixelResult],
) {
    let k = ll.len();
    let srcs: Vec<(&[u16], usize)> = rows
        .frame
        .iter()
        .map(|&f| {
            let img = &stack.frames[f].image;
            let ch = img.channels;
            (&img.data[i0 * ch..(i0 + n) * ch], ch)
        })
        .collect();
    for p0 in (0..n).step_by(L) {
        let lanes = (n - p0).min(L);
        if !want[p0..p0 + lanes].iter().any(|&v| v) {
            continue;
        }
        // Thirteen accumulators, named one by one: kept in arrays, the compiler leaves
        // them on the stack and the loop runs at half speed.
        let (mut b0, mut b1, mut b2, mut g2) = (ZF, ZF, ZF, ZF);
        let (mut rx, mut ry, mut rz) = (ZF, ZF, ZF);
        let (mut gx, mut gy, mut gz) = (ZF, ZF, ZF);
        let (mut bx, mut by, mut bz) = (ZF, ZF, ZF);
        for (j, c) in ll.consts.iter().enumerate() {
            let (s, ch) = srcs[j];
            prefetch(s, (p0 + PREFETCH_PX) * ch);
            let [xr, xg, xb] = sample::<FMA>(&srcs, j, p0, lanes);
            let sp = |i: usize| F8::splat(c[i]);
            let g = dot3::<FMA>([sp(0), sp(1), sp(2)], xr, xg, xb).min(ONE);
            b0 = sp(3).mad::<FMA>(g, b0);
            b1 = sp(4).mad::<FMA>(g, b1);
            b2 = sp(5).mad::<FMA>(g, b2);
            g2 = g.mad::<FMA>(g, g2);
            rx = sp(6).mad::<FMA>(xr, rx);
            ry = sp(7).mad::<FMA>(xr, ry);
            rz = sp(8).mad::<FMA>(xr, rz);
            gx = sp(9).mad::<FMA>(xg, gx);
            gy = sp(10).mad::<FMA>(xg, gy);
            gz = sp(11).mad::<FMA>(xg, gz);
            bx = sp(12).mad::<FMA>(xb, bx);
            by = sp(13).mad::<FMA>(xb, by);
            bz = sp(14).mad::<FMA>(xb, bz);
        }
        let pb = [b0, b1, b2];
        let acc = [[rx, ry, rz], [gx, gy, gz], [bx, by, bz]];
        // The unit normal per lane; a lane with no light on it (Σ g² = 0) or no normal
        // is refused.
        let rho2 = dot3::<FMA>(pb, pb[0], pb[1], pb[2]);
        let mut rho = Z;
        let mut inv_rho = Z;
        let mut ok = [false; L];
        for l in 0..lanes {
            let r = rho2.0[l].sqrt();
            if g2.0[l] > 0.0 && r.is_finite() && r > 0.0 {
                ok[l] = true;
                rho[l] = r;
                inv_rho[l] = 1.0 / r;
            }
        }
        let ir = F8(inv_rho);
        let nv = pb.map(|v| v * ir);
        let mut num = acc.map(|a| dot3::<FMA>(nv, a[0], a[1], a[2]));
        let mut den = quad::<FMA>(&ll.m, nv);
        let res2 = (g2 - quad::<FMA>(&ll.m, pb)).max(ZF);
        // Lanes whose normal may face away from some light: take those lights out of
        // the albedo sums.
        let facing = dot3::<FMA>(ll.axis.map(F8::splat), nv[0], nv[1], nv[2]);
        if (0..lanes).any(|l| ok[l] && facing.0[l] < ll.min_cos) {
            for j in 0..k {
                let d = ll.dir[j].map(F8::splat);
                let behind = dot3::<FMA>(nv, d[0], d[1], d[2]).min(ZF);
                den = (ZF - behind).mad::<FMA>(behind, den);
                let x = sample::<FMA>(&srcs, j, p0, lanes);
                for ch in 0..3 {
                    let xt = x[ch] * F8::splat(ll.inv[j][ch]);
                    num[ch] = (ZF - behind).mad::<FMA>(xt, num[ch]);
                }
            }
        }
        let f = Finish {
            num: num.map(|v| v.0),
            den: den.0,
            wsum: [k as f32; L],
            res2: res2.0,
            inliers: [k as f32; L],
        };
        for l in 0..lanes {
            if !want[p0 + l] {
                continue;
            }
            out[p0 + l] = if ok[l] {
                let nl: [f32; 3] = [nv[0].0[l], nv[1].0[l], nv[2].0[l]];
                result(&f, l, nl, f64::from(rho[l]), 0)
            } else {
                PixelResult::masked()
            };
        }
    }
}
