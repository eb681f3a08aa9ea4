//! `--method ls` with distant lights in one pass over the samples.
//!
//! The baseline (see [`crate::ps::pixel::solve_ls`]) is a projection of the clamped grey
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

use crate::ps::lanes::{dot3, gt_bits, lane_bits, load_rgb, prefetch, Splat, F8, L, ONE, V, Z, ZF};
use crate::ps::lights::LightRows;
use crate::ps::pixel::kernel::LUMA;
use crate::ps::row_out::{LaneValues, RowOut, Span};
use crate::stack::Stack;

#[cfg(target_arch = "x86_64")]
mod finish_avx2;

/// How far ahead of the block being solved each frame's samples are fetched, in pixels.
const PREFETCH_PX: usize = 64;

/// How many lights' samples are summed over a chunk of the row before the next ones.
/// Eight frames read in turn stream at the memory's full rate; 32 do not.
const GROUP: usize = 8;

/// The pixels of a row summed together, one [`GROUP`] of lights at a time (their sums
/// stay in L1: 32 blocks of 11 vectors, 11 KiB).
const CHUNK_PX: usize = 32 * L;

/// Per-light constants of the one-pass solve: the grey weights `LUMA_c / e_c` (3) and
/// `l_j / e_c` per channel (9).
const NC: usize = 12;

/// Per-light constants of the one-pass solve, and the lights' cone.
#[derive(Debug, Clone)]
pub struct LsLights {
    consts: Vec<[Splat; NC]>,
    /// Rows of the pseudo-inverse (LᵀL)⁻¹Lᵀ, for the blocks whose grey clips.
    pinv: Vec<[f32; 3]>,
    /// LᵀL and its inverse, packed upper triangles (xx, xy, xz, yy, yz, zz).
    m: [f32; 6],
    m_inv: [f32; 6],
    /// Unit axis of the lights' cone and the least `n·axis` at which every light is
    /// in front of the surface (> 1 when no such normal exists).
    axis: [f32; 3],
    min_cos: f32,
    /// The lights, widest from the axis first (see [`Wide`]).
    wide: Vec<Wide>,
    /// `cos θ` of each of `wide`, ascending.
    wide_cos: Vec<f32>,
    /// The constants above that the AVX2 finish reads, pre-broadcast.
    #[cfg(target_arch = "x86_64")]
    fin: finish_avx2::FinishConsts,
}

/// A light as the test for lights behind the surface reads it. A light at angle θ from
/// the axis can be behind a normal at angle φ from it only if θ + φ > 90°; with the
/// lights sorted by θ, a block tests only the lights wider than 90° − φ of its most
/// tilted normal, not every light.
#[derive(Debug, Clone, Copy)]
struct Wide {
    j: usize,
    theta: f32,
    /// The direction and 1/intensity per channel, stored pre-broadcast (see
    /// [`Splat`]): with a broadcast each, the test of a light took 14 instructions, not 11.
    dir: [Splat; 3],
    inv: [Splat; 3],
}

impl LsLights {
    pub fn new(rows: &LightRows, pinv: &[[f32; 3]]) -> Self {
        let dir: Vec<[f32; 3]> = rows.dir.iter().map(|d| d.map(|v| v as f32)).collect();
        let inv = rows.inv_rgb.clone();
        let consts = (0..dir.len())
            .map(|j| {
                let mut c = [Splat::new(0.0); NC];
                for ch in 0..3 {
                    c[ch] = Splat::new(LUMA[ch] * inv[j][ch]);
                    for a in 0..3 {
                        c[3 + 3 * ch + a] = Splat::new(inv[j][ch] * dir[j][a]);
                    }
                }
                c
            })
            .collect();
        let mut m = [0.0f64; 6];
        let mut m_inv = [0.0f64; 6];
        let mut sum = [0.0f64; 3];
        // (LᵀL)⁻¹ = PPᵀ for P = (LᵀL)⁻¹Lᵀ: the inverse that matches the rows given.
        for (d, p) in rows.dir.iter().zip(pinv) {
            add_outer(&mut m, *d);
            add_outer(&mut m_inv, p.map(f64::from));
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
        let mut wide: Vec<Wide> = rows
            .dir
            .iter()
            .enumerate()
            .map(|(j, d)| {
                let c = crate::geom::dot(*d, axis) / crate::geom::norm(*d).max(1e-12);
                Wide {
                    j,
                    theta: c.clamp(-1.0, 1.0).acos() as f32,
                    dir: dir[j].map(Splat::new),
                    inv: inv[j].map(Splat::new),
                }
            })
            .collect();
        wide.sort_by(|a, b| b.theta.total_cmp(&a.theta));
        let wide_cos = wide.iter().map(|w| w.theta.cos()).collect();
        let (m, m_inv, axis) = (m.map(|v| v as f32), m_inv.map(|v| v as f32), axis.map(|v| v as f32));
        Self {
            wide,
            wide_cos,
            consts,
            pinv: pinv.to_vec(),
            m,
            m_inv,
            axis,
            min_cos,
            #[cfg(target_arch = "x86_64")]
            fin: finish_avx2::FinishConsts::new(LUMA, m, m_inv, axis, min_cos, dir.len()),
        }
    }

    pub fn len(&self) -> usize {
        self.consts.len()
    }

    /// The lights that may be behind a normal whose `n·axis` is `least` (the most tilted
    /// of a block's): those wider than 90° − φ from the axis (φ = acos(least)), widest
    /// first: cos θ < sin φ, with a margin for the f32 normal that covers 1e-3 rad
    /// (sin(φ + δ) ≤ sin φ + δ), and every light once φ is near 90°. A count, not a
    /// binary search and an `acos`: they were 5% of ls's time.
    #[inline(always)]
    fn wide_of(&self, least: f32) -> &[Wide] {
        let wide = if least > 1e-3 {
            let thr = (1.0 - least * least).max(0.0).sqrt() + 1e-3;
            self.wide_cos.iter().map(|&c| usize::from(c < thr)).sum()
        } else {
            self.wide.len()
        };
        &self.wide[..wide]
    }
}

/// `m += vvᵀ` for the packed upper triangle `m` (xx, xy, xz, yy, yz, zz).
fn add_outer(m: &mut [f64; 6], v: [f64; 3]) {
    let [x, y, z] = v;
    for (e, p) in m.iter_mut().zip([x * x, x * y, x * z, y * y, y * z, z * z]) {
        *e += p;
    }
}

/// `vᵀMv` lane-wise for the packed symmetric `m`.
#[inline(always)]
fn quad<const FMA: bool>(m: &[f32; 6], v: [F8; 3]) -> F8 {
    let s = |i: usize| F8::splat(m[i]);
    let [x, y, z] = v;
    let diag = dot3::<FMA>([s(0), s(3), s(5)], x * x, y * y, z * z);
    let off = dot3::<FMA>([s(1), s(2), s(4)], x * y, x * z, y * z);
    off.mad::<FMA>(F8::splat(2.0), diag)
}

/// `Mv` lane-wise for the packed symmetric `m`.
#[inline(always)]
fn sym_mul<const FMA: bool>(m: &[f32; 6], v: [F8; 3]) -> [F8; 3] {
    let s = |i: usize| F8::splat(m[i]);
    let [x, y, z] = v;
    [
        dot3::<FMA>([s(0), s(1), s(2)], x, y, z),
        dot3::<FMA>([s(1), s(3), s(4)], x, y, z),
        dot3::<FMA>([s(2), s(4), s(5)], x, y, z),
    ]
}

/// Block `p0`'s samples under light `j` (`srcs`: each light's row segment and channels).
#[inline(always)]
fn sample<const SIMD: bool>(srcs: &[(&[u16], usize)], j: usize, p0: usize, lanes: usize) -> [F8; 3] {
    let (s, ch) = srcs[j];
    load_rgb::<SIMD>(&s[p0 * ch..], ch, lanes)
}

/// The grey of one light's samples, unclipped: `Σ_c (LUMA_c / e_c)·x_c`.
#[inline(always)]
fn grey<const FMA: bool>(c: &[Splat; NC], x: [F8; 3]) -> F8 {
    dot3::<FMA>([F8(c[0].0), F8(c[1].0), F8(c[2].0)], x[0], x[1], x[2])
}

/// A block's sums of the one-pass solve: `A_r`, `A_g`, `A_b` (3 each), `Σ min(g, 1)²`
/// and the largest unclipped grey (which says whether [`clipped`] is needed).
///
/// The projection `b = Σ min(g, 1)·p_j` is not summed: where no grey clips it is
/// `(LᵀL)⁻¹ Σ_c LUMA_c·A_c`, since the grey is linear in the channels. That leaves
/// eleven accumulators, which with the constants read from memory fit AVX2's sixteen
/// registers with the samples: thirteen spilled two every light.
type Sums = [V; 11];

/// The [`Sums`] of a chunk's blocks, `CHUNK_PX / L` of them, reused from row to row.
#[derive(Debug, Clone)]
pub struct ChunkSums(Vec<Sums>);

impl Default for ChunkSums {
    fn default() -> Self {
        Self(vec![[Z; 11]; CHUNK_PX / L])
    }
}

/// [`Sums`] of block `p0` (`lanes` real pixels), portable.
#[inline(always)]
fn sums<const FMA: bool>(srcs: &[(&[u16], usize)], consts: &[[Splat; NC]], p0: usize, lanes: usize) -> Sums {
    let mut s = [ZF; 10];
    let mut gmax = ZF;
    for (j, c) in consts.iter().enumerate() {
        let x = sample::<FMA>(srcs, j, p0, lanes);
        let g = grey::<FMA>(c, x);
        gmax = gmax.max(g);
        let g = g.min(ONE);
        s[9] = g.mad::<FMA>(g, s[9]);
        for ch in 0..3 {
            for a in 0..3 {
                s[3 * ch + a] = F8(c[3 + 3 * ch + a].0).mad::<FMA>(x[ch], s[3 * ch + a]);
            }
        }
    }
    let mut out = [Z; 11];
    for (o, v) in out.iter_mut().zip(s) {
        *o = v.0;
    }
    out[10] = gmax.0;
    out
}

/// What the clip of the grey at 1 takes out of the projection: `Σ max(g − 1, 0)·p_j`.
/// Only blocks where some grey clips get here, so it reads their samples again (from
/// cache) on the lane type.
#[inline(always)]
fn clipped<const FMA: bool>(srcs: &[(&[u16], usize)], ll: &LsLights, p0: usize, lanes: usize) -> [F8; 3] {
    let mut c = [ZF; 3];
    for (j, (k, p)) in ll.consts.iter().zip(&ll.pinv).enumerate() {
        let over = (grey::<FMA>(k, sample::<FMA>(srcs, j, p0, lanes)) - ONE).max(ZF);
        for a in 0..3 {
            c[a] = F8::splat(p[a]).mad::<FMA>(over, c[a]);
        }
    }
    c
}

/// The lights `consts` (a [`GROUP`]) added to the [`Sums`] `acc[b]` of full RGB block
/// `p0 + b·L` wherever `simd[b]`, with explicit vectors, stamped out per instruction set.
/// The accumulators must stay in registers, or every light waits for the previous one's
/// store: so they are named vectors (on the lane type the compiler keeps them on the
/// stack). A call takes the blocks of a whole chunk: one per block cost 130 instructions
/// more per group.
macro_rules! block_sums {
    ($name:ident, $features:literal) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        #[inline(never)]
        fn $name(
            srcs: &[(&[u16], usize)],
            shortest: usize,
            consts: &[[Splat; NC]],
            c0: usize,
            simd: &[bool],
            sums: &mut [Sums],
        ) {
            use crate::ps::lanes::{check_block, from_lanes, rgb_avx2, rgb_block_unchecked, to_lanes};
            use std::arch::x86_64::*;
            let one = _mm256_set1_ps(1.0);
            for (b, (acc, _)) in sums.iter_mut().zip(simd).enumerate().filter(|(_, (_, &s))| s) {
                let p0 = c0 + b * L;
                // Written out, not with a closure (see `lanes::rgb_avx2`).
                let f = from_lanes;
                let (mut rx, mut ry, mut rz) = (f(acc[0]), f(acc[1]), f(acc[2]));
                let (mut gx, mut gy, mut gz) = (f(acc[3]), f(acc[4]), f(acc[5]));
                let (mut bx, mut by, mut bz) = (f(acc[6]), f(acc[7]), f(acc[8]));
                let (mut g2, mut gmax) = (f(acc[9]), f(acc[10]));
                check_block(p0 * 3, shortest);
                for (&(s, _), c) in srcs.iter().zip(consts) {
                    prefetch(s, (p0 + PREFETCH_PX) * 3);
                    // No call may sit in this loop, not even a cold panic (see
                    // `lanes::rgb_block_unchecked`).
                    // SAFETY: the block ends within the shortest frame (checked above).
                    #[allow(unsafe_code)]
                    let block = unsafe { rgb_block_unchecked(s, p0 * 3) };
                    let [xr, xg, xb] = rgb_avx2(block);
                    macro_rules! k {
                        ($i:literal) => {
                            from_lanes(c[$i].0)
                        };
                    }
                    let g = _mm256_fmadd_ps(k!(2), xb, _mm256_fmadd_ps(k!(1), xg, _mm256_mul_ps(k!(0), xr)));
                    gmax = _mm256_max_ps(gmax, g);
                    let g = _mm256_min_ps(g, one);
                    g2 = _mm256_fmadd_ps(g, g, g2);
                    rx = _mm256_fmadd_ps(k!(3), xr, rx);
                    ry = _mm256_fmadd_ps(k!(4), xr, ry);
                    rz = _mm256_fmadd_ps(k!(5), xr, rz);
                    gx = _mm256_fmadd_ps(k!(6), xg, gx);
                    gy = _mm256_fmadd_ps(k!(7), xg, gy);
                    gz = _mm256_fmadd_ps(k!(8), xg, gz);
                    bx = _mm256_fmadd_ps(k!(9), xb, bx);
                    by = _mm256_fmadd_ps(k!(10), xb, by);
                    bz = _mm256_fmadd_ps(k!(11), xb, bz);
                }
                // Written out, not with an array `map` (see `lanes::rgb_avx2`).
                let t = to_lanes;
                *acc = [t(rx), t(ry), t(rz), t(gx), t(gy), t(gz), t(bx), t(by), t(bz), t(g2), t(gmax)];
            }
        }
    };
}

/// The lights behind some lane's surface (n·l < 0), taken out of the albedo sums:
/// returns the corrections to `[num_r, num_g, num_b, den]`. `live` has bit `l` set for
/// the lanes to consider. A light in front of every lane costs a dot product and a
/// mask test; only the others read their samples again.
macro_rules! behind_lights {
    ($name:ident, $features:literal) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        #[inline(never)]
        fn $name(srcs: &[(&[u16], usize)], lights: &[Wide], p0: usize, nv: [V; 3], live: u32) -> [V; 4] {
            use crate::ps::lanes::{from_lanes, rgb_avx2, rgb_block, to_lanes};
            use std::arch::x86_64::*;
            let z = _mm256_setzero_ps();
            let [nx, ny, nz] = [from_lanes(nv[0]), from_lanes(nv[1]), from_lanes(nv[2])];
            let (mut cr, mut cg, mut cb, mut cd) = (z, z, z, z);
            for w in lights {
                let (d, inv) = (&w.dir, &w.inv);
                let dot = _mm256_fmadd_ps(
                    from_lanes(d[2].0),
                    nz,
                    _mm256_fmadd_ps(from_lanes(d[1].0), ny, _mm256_mul_ps(from_lanes(d[0].0), nx)),
                );
                let behind = _mm256_min_ps(dot, z);
                if _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(behind, z)).cast_unsigned() & live == 0 {
                    continue;
                }
                let Some(block) = srcs.get(w.j).and_then(|&(s, _)| rgb_block(s, p0 * 3)) else {
                    continue;
                };
                let [xr, xg, xb] = rgb_avx2(block);
                cd = _mm256_fmadd_ps(behind, behind, cd);
                cr = _mm256_fmadd_ps(behind, _mm256_mul_ps(xr, from_lanes(inv[0].0)), cr);
                cg = _mm256_fmadd_ps(behind, _mm256_mul_ps(xg, from_lanes(inv[1].0)), cg);
                cb = _mm256_fmadd_ps(behind, _mm256_mul_ps(xb, from_lanes(inv[2].0)), cb);
            }
            [to_lanes(cr), to_lanes(cg), to_lanes(cb), to_lanes(cd)]
        }
    };
}

block_sums!(sums_avx2, "avx2,fma");
behind_lights!(behind_avx2, "avx2,fma");
behind_lights!(behind_avx512, "avx2,fma,avx512f,avx512vl");
block_sums!(sums_avx512, "avx2,fma,avx512f,avx512vl");

/// [`behind_avx2`] on the lane type, for partial blocks and the portable kernels.
#[inline(always)]
fn behind_portable<const FMA: bool>(
    srcs: &[(&[u16], usize)],
    lights: &[Wide],
    p0: usize,
    lanes: usize,
    nv: [F8; 3],
) -> [F8; 4] {
    let mut c = [ZF; 4];
    for w in lights {
        let d = [F8(w.dir[0].0), F8(w.dir[1].0), F8(w.dir[2].0)];
        let behind = dot3::<FMA>(nv, d[0], d[1], d[2]).min(ZF);
        if behind.0.iter().all(|&b| b >= 0.0) {
            continue;
        }
        let x = sample::<FMA>(srcs, w.j, p0, lanes);
        c[3] = behind.mad::<FMA>(behind, c[3]);
        for ch in 0..3 {
            c[ch] = behind.mad::<FMA>(x[ch] * F8(w.inv[ch].0), c[ch]);
        }
    }
    c
}

/// Solve the pixels of `span` (one row segment) into `out`.
#[inline(always)]
pub fn solve<const FMA: bool>(
    stack: &Stack,
    rows: &LightRows,
    ll: &LsLights,
    chunk_sums: &mut ChunkSums,
    span: Span<'_>,
    out: &mut RowOut<'_>,
) {
    let Span { i0, n, want, col0 } = span;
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
    let rgb = srcs.iter().all(|&(_, ch)| ch == 3);
    let shortest = crate::ps::lanes::shortest(srcs.iter().map(|&(s, _)| s));
    #[cfg(target_arch = "x86_64")]
    let avx512 = FMA && crate::cpu::avx512_available();
    // The samples are summed a chunk of the row at a time, [`GROUP`] lights at a
    // time: with every light's frame read for each block in turn, 32 frames each gave
    // 48 bytes per visit, and the memory system served them at about half the rate of
    // a plain stream (see `docs/solver.md`). `acc` is set for every wanted block of a
    // chunk before it is read.
    let acc = &mut chunk_sums.0[..];
    for c0 in (0..n).step_by(CHUNK_PX) {
        let blocks = (c0..n.min(c0 + CHUNK_PX)).step_by(L);
        let mut wanted = [0u32; CHUNK_PX / L];
        let mut simd = [false; CHUNK_PX / L];
        for (b, p0) in blocks.clone().enumerate() {
            let lanes = (n - p0).min(L);
            wanted[b] = lane_bits(&want[p0..p0 + lanes]);
            simd[b] = wanted[b] != 0 && FMA && rgb && lanes == L && cfg!(target_arch = "x86_64");
            if simd[b] {
                acc[b] = [Z; 11];
            } else if wanted[b] != 0 {
                acc[b] = sums::<FMA>(&srcs, &ll.consts, p0, lanes);
            }
        }
        #[cfg(target_arch = "x86_64")]
        for g0 in (0..k).step_by(GROUP) {
            let g = g0..(g0 + GROUP).min(k);
            let (s, c) = (&srcs[g.clone()], &ll.consts[g]);
            // SAFETY: `FMA` kernels are compiled only inside `block::run_avx2`, which
            // runs after a run-time AVX2 + FMA check (`simd` is false without `FMA`).
            // `sums_avx512` only where the CPU has AVX-512F and VL (checked above).
            #[allow(unsafe_code)]
            unsafe {
                if avx512 {
                    sums_avx512(s, shortest, c, c0, &simd, acc);
                } else {
                    sums_avx2(s, shortest, c, c0, &simd, acc);
                }
            }
        }
        for (b, p0) in blocks.enumerate() {
            if wanted[b] == 0 {
                continue;
            }
            #[cfg(target_arch = "x86_64")]
            if simd[b] {
                // SAFETY: as for the block sums above (`simd` is false without `FMA`).
                #[allow(unsafe_code)]
                unsafe {
                    if avx512 {
                        finish_avx2::finish_avx512(&srcs, ll, p0, &acc[b], wanted[b], col0, out);
                    } else {
                        finish_avx2::finish_avx2(&srcs, ll, p0, &acc[b], wanted[b], col0, out);
                    }
                }
                continue;
            }
            let lanes = (n - p0).min(L);
            let at = BlockAt {
                p0,
                lanes,
                want: wanted[b],
                col: col0 + p0,
            };
            finish::<FMA>(&srcs, ll, at, &acc[b], out);
        }
    }
}

/// Where a block sits: pixel `p0` of the row segment, with `lanes` live lanes of which
/// `want` are solved (bit `l` for lane `l`), stored from column `col` of the output row.
#[derive(Debug, Clone, Copy)]
struct BlockAt {
    p0: usize,
    lanes: usize,
    want: u32,
    col: usize,
}

/// A block's normal, albedo and confidence from its [`Sums`], into `out` where wanted.
#[inline(always)]
fn finish<const FMA: bool>(srcs: &[(&[u16], usize)], ll: &LsLights, at: BlockAt, sums: &Sums, out: &mut RowOut<'_>) {
    let BlockAt { p0, lanes, want, .. } = at;
    let k = ll.len();
    let [rx, ry, rz, gx, gy, gz, bx, by, bz, g2, gmax] = *sums;
    let [rx, ry, rz, gx, gy, gz, bx, by, bz, g2, gmax] = [
        F8(rx),
        F8(ry),
        F8(rz),
        F8(gx),
        F8(gy),
        F8(gz),
        F8(bx),
        F8(by),
        F8(bz),
        F8(g2),
        F8(gmax),
    ];
    let acc = [[rx, ry, rz], [gx, gy, gz], [bx, by, bz]];
    // b = (LᵀL)⁻¹ Σ g·l_j, with Σ g·l_j = Σ_c LUMA_c·A_c; then what the clip takes out.
    let luma = [F8::splat(LUMA[0]), F8::splat(LUMA[1]), F8::splat(LUMA[2])];
    let gl = [
        dot3::<FMA>(luma, acc[0][0], acc[1][0], acc[2][0]),
        dot3::<FMA>(luma, acc[0][1], acc[1][1], acc[2][1]),
        dot3::<FMA>(luma, acc[0][2], acc[1][2], acc[2][2]),
    ];
    let mut pb = sym_mul::<FMA>(&ll.m_inv, gl);
    if gt_bits(gmax, ONE) != 0 {
        let c = clipped::<FMA>(srcs, ll, p0, lanes);
        pb = [pb[0] - c[0], pb[1] - c[1], pb[2] - c[2]];
    }
    // The unit normal per lane; a lane with no light on it (Σ g² = 0) or no normal
    // is refused. Branch-free over the lanes (`&`, selects), so it vectorises.
    let rho2 = dot3::<FMA>(pb, pb[0], pb[1], pb[2]);
    let r = rho2.sqrt();
    // Good where Σ g² > 0 and 0 < r < ∞ (NaN fails every test); then 1/r > 0.
    let finite = F8::splat(f32::INFINITY).gt_select(r, ONE / r, ZF);
    let ir = g2.gt_select(ZF, r.gt_select(ZF, finite, ZF), ZF);
    // The lanes' tests as bit masks: as loops over `[bool; L]` they stayed scalar, 130
    // instructions a block.
    let real = if lanes == L { u32::MAX } else { (1 << lanes) - 1 };
    let ok = gt_bits(ir, ZF) & real;
    // Written out, not with array `map`s: in the large kernel functions the compiler
    // may leave a closure out of line, compiled without FMA (a call to `fmaf` per
    // multiply-add).
    let nv = [pb[0] * ir, pb[1] * ir, pb[2] * ir];
    let mut num = [
        dot3::<FMA>(nv, acc[0][0], acc[0][1], acc[0][2]),
        dot3::<FMA>(nv, acc[1][0], acc[1][1], acc[1][2]),
        dot3::<FMA>(nv, acc[2][0], acc[2][1], acc[2][2]),
    ];
    let mut den = quad::<FMA>(&ll.m, nv);
    let res2 = (g2 - quad::<FMA>(&ll.m, pb)).max(ZF);
    // Lanes whose normal may face away from some light: take those lights out of
    // the albedo sums.
    let ax = [F8::splat(ll.axis[0]), F8::splat(ll.axis[1]), F8::splat(ll.axis[2])];
    let facing = dot3::<FMA>(ax, nv[0], nv[1], nv[2]);
    let min_cos = F8::splat(ll.min_cos);
    let live = ok & gt_bits(min_cos, facing);
    if live != 0 {
        // The least `facing` of the live lanes (the others read as 1; lanes past the
        // block's end have Σ g² = 0, so no normal).
        let live_facing = ir.gt_select(ZF, min_cos.gt_select(facing, facing, ONE), ONE);
        let least = live_facing.0.iter().fold(1.0f32, |m, &v| m.min(v));
        let [cr, cg, cb, cd] = behind_portable::<FMA>(srcs, ll.wide_of(least), p0, lanes, nv);
        // The corrections are Σ b·x̃ and Σ b² over the lights behind (b = n·l < 0).
        den = den - cd;
        num = [num[0] - cr, num[1] - cg, num[2] - cb];
    }
    // The finish of `block::results`: albedo, and confidence from the
    // relative rms residual (every light is an inlier of `ls`).
    let inv_den = den.gt_select(F8::splat(1e-12), ONE / den, ZF);
    let albedo = [
        (num[0] * inv_den).max(ZF),
        (num[1] * inv_den).max(ZF),
        (num[2] * inv_den).max(ZF),
    ];
    let coverage = (k as f32 / 6.0).min(1.0);
    let inv_k = 1.0 / k as f32;
    let rel_rms = (res2 * F8::splat(inv_k)).sqrt() * ir;
    let conf = ((ONE - rel_rms * F8::splat(5.0)).max(ZF).min(ONE) * F8::splat(coverage)).0;
    let inliers = k.min(usize::from(u16::MAX)) as u16;
    let kept = if k >= 3 {
        want & ok & gt_bits(den, F8::splat(1e-12))
    } else {
        0
    };
    let nv = [nv[0].0, nv[1].0, nv[2].0];
    let albedo = [albedo[0].0, albedo[1].0, albedo[2].0];
    let inliers = [inliers; L];
    let values = LaneValues {
        normal: &nv,
        albedo: &albedo,
        conf: &conf,
        inliers: &inliers,
    };
    out.put_block::<FMA>(at.col, kept, at.lanes, values);
}
