//! The lane-wise solvers: the same arithmetic as [`crate::ps::pixel`], run on [`L`] pixels at
//! once with the pixels in the vector lanes and the lights as the outer loop. Every pass
//! over the lights is then straight-line vector code (one accumulator register per sum,
//! no horizontal sums, no per-light branches), and the 3x3 solves are done lane-wise in
//! f32 between passes ([`crate::ps::lanes::fit`]).
//!
//! A tile of [`TILE_PX`] pixels is gathered once from the native-depth frames into f32
//! planes `[light][lane]` per block of [`L`] pixels (grey, RGB), in L1/L2. For `robust`
//! a clipped sample's grey is stored as −1: every weight of the solver is 0 on such a
//! sample, so "usable" and "unshadowed" are tests on the grey against a threshold
//! (−0.5, the shadow floor) and need no planes of their own.
//!
//! `robust` runs in two phases. Phase 1 (every block of the tile): the first fit over the
//! usable samples, the shadow floor, the fit over the unshadowed samples and, in one fused
//! pass, the residual statistics of the "looks like noise" test together with the colour
//! albedo sums — a clean pixel (about 70%) is finished there. Phase 2 ([`irls`]): the
//! blocks with pixels that need reweighting take their IRLS rounds in place, on the tile's
//! own planes, two passes a round.
//!
//! The kernels are `#[inline(always)]` and generic over `FMA`, so that [`dispatch`]
//! compiles them twice: portable (the x86-64 baseline, SSE) and with AVX2 + FMA behind a
//! run-time CPU check.

use crate::cpu::avx2_available;
use crate::ps::lanes::fit::{self as lane_fit, Fit, Unit, DZ};
use crate::ps::lanes::gather::GatherLights;
#[cfg(target_arch = "x86_64")]
use crate::ps::lanes::gather::{gather_block_avx2, gather_block_avx512, BlockPlanes};
use crate::ps::lanes::ls::{self as ls_lanes, LsLights};
use crate::ps::lanes::normal_eq::{above_eq_any, normal_eq_any, outer_products, NormalEq, Products, Weights};
use crate::ps::lanes::passes::{base_pass, BaseConsts};
use crate::ps::lanes::{dot3, f8s, lane_bits, load_rgb, prefetch, splats, vs, F8, L, ONE, V, Z, ZF};
use crate::ps::lights::LightRows;
use crate::ps::pixel::few_lit;
use crate::ps::pixel::kernel::LUMA;
use crate::ps::pixel::{PixelResult, CLEAN_MAX_SIGMA, CLEAN_RMS, DARK_ALBEDO, FLOOR_FRAC, MIN_OFF_PLANE, SCALE_FLOOR};
use crate::ps::row_out::{LaneValues, RowOut, Span};
use crate::ps::tile::NearGeometry;
pub use crate::ps::tile::TILE_PX;
pub use irls::IrlsPlanes;
use irls::{irls_start, Reweight};

mod irls;
use crate::geom::{self, Vec3};
use crate::stack::Stack;

/// The grey threshold of a usable sample: clipped samples are stored as −1.
const USABLE: f32 = -0.5;

const BLOCKS: usize = TILE_PX / L;
const _: () = assert!(TILE_PX.is_multiple_of(L), "a tile is whole blocks of lanes");

/// A tile: `BLOCKS` blocks of [`L`] pixels, each plane indexed `block * lights + light`.
#[derive(Debug, Clone)]
pub struct LaneTile {
    k: usize,
    len: usize,
    /// BT.601 grey of the RGB planes; −1 for a clipped sample (robust only).
    grey: Vec<V>,
    rgb: [Vec<V>; 3],
    /// Light directions: `k` entries (broadcast, distant lights) or one plane per block.
    dir: [Vec<V>; 3],
    near: bool,
    /// Shared lights' products for [`crate::ps::lanes::normal_eq::normal_eq_shared`] (empty for near
    /// lights).
    outer: Vec<Products>,
    /// Per block, from the gather (distant lights only): the pseudo-inverse projection
    /// of the grey samples, and their maximum (ls) or the least stored grey (robust: −1
    /// where some sample is clipped, so it also says whether every sample is usable).
    proj: [[V; 3]; BLOCKS],
    gmax: [V; BLOCKS],
    gmin: [V; BLOCKS],
    /// The one-pass ls's sums over a chunk of a row, kept from row to row (an array on
    /// the stack was zeroed for every row).
    ls_acc: ls_lanes::ChunkSums,
}

impl LaneTile {
    /// `rows.soa` gives the shared directions; `near` tiles get per-pixel ones.
    pub fn new(rows: &LightRows, near: bool) -> Self {
        let k = rows.len();
        let plane = vec![Z; k * BLOCKS];
        let dir = if near {
            [plane.clone(), plane.clone(), plane.clone()]
        } else {
            let d = &rows.dir;
            [0, 1, 2].map(|a| d.iter().map(|v| [v[a] as f32; L]).collect())
        };
        Self {
            k,
            len: 0,
            grey: plane.clone(),
            rgb: [plane.clone(), plane.clone(), plane],
            dir,
            near,
            outer: if near { Vec::new() } else { outer_products(rows) },
            proj: [[Z; 3]; BLOCKS],
            gmax: [Z; BLOCKS],
            gmin: [Z; BLOCKS],
            ls_acc: ls_lanes::ChunkSums::default(),
        }
    }

    fn dirs(&self, b: usize) -> [&[V]; 3] {
        dirs_of(&self.dir, self.near, self.k, b)
    }

    fn range(&self, b: usize) -> std::ops::Range<usize> {
        b * self.k..(b + 1) * self.k
    }

    /// Near lights: per-pixel directions from the pixel's surface point and samples scaled
    /// by r²/r₀² (the same arithmetic as [`crate::ps::tile::Tile::apply_near`]).
    pub fn apply_near(&mut self, geo: &NearGeometry<'_>, width: usize, i0: usize) {
        let k = self.k;
        for p in 0..self.len {
            let (b, l) = (p / L, p % L);
            let i = i0 + p;
            let (col, row) = (i % width, i / width);
            let x: Vec3 = [col as f64 + 0.5, -(row as f64 + 0.5), f64::from(geo.depth[i])];
            for (j, &pos) in geo.positions.iter().enumerate() {
                let d = geom::sub(pos, x);
                let r2 = geom::dot(d, d).max(1e-9);
                let r0 = geom::sub(pos, geo.reference);
                let gain = (r2 / geom::dot(r0, r0).max(1e-9)) as f32;
                let inv_r = 1.0 / r2.sqrt();
                let o = b * k + j;
                for a in 0..3 {
                    self.dir[a][o][l] = (d[a] * inv_r) as f32;
                    self.rgb[a][o][l] *= gain;
                }
                // A clipped sample keeps its mark.
                let g = self.grey[o][l];
                self.grey[o][l] = if g < 0.0 { g } else { g * gain };
            }
        }
    }
}

/// Block `b`'s light directions in the planes `dir`.
fn dirs_of(dir: &[Vec<V>; 3], near: bool, k: usize, b: usize) -> [&[V]; 3] {
    let r = if near { b * k..(b + 1) * k } else { 0..k };
    [&dir[0][r.clone()], &dir[1][r.clone()], &dir[2][r]]
}

/// Gather pixels `i0 .. i0 + n` of one row (`n ≤ TILE_PX`): RGB times 1/intensity and
/// grey (BT.601 of those), which without `clamp` (robust) is −1 where a channel is at
/// `clip` or above. Lanes past `n` are zero.
/// With `pinv` (distant lights), the all-lights least-squares projection of the grey
/// (clamped at 1 when `clamp`) is accumulated on the way, so it costs no extra pass.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn gather<const FMA: bool>(
    t: &mut LaneTile,
    stack: &Stack,
    rows: &LightRows,
    gl: &GatherLights<'_>,
    i0: usize,
    n: usize,
    clip: u16,
    pinv: Option<&[[f32; 3]]>,
    clamp: bool,
) {
    debug_assert!(n <= TILE_PX);
    t.len = n;
    let k = t.k;
    let nb = n.div_ceil(L);
    let clipf = F8::splat(f32::from(clip));
    let mut proj = [[Z; 3]; BLOCKS];
    let mut gmax = [Z; BLOCKS];
    let mut gmin = [Z; BLOCKS];
    // Block-outer, so that the projection sums stay in registers (with the lights outer
    // they lived in memory, and LLVM made the running maximum a masked store, which is
    // microcoded on AMD cores: it cost a tenth of the whole solve).
    #[cfg(target_arch = "x86_64")]
    let avx512 = FMA && crate::cpu::avx512_available();
    for b in 0..nb {
        let lanes = (n - b * L).min(L);
        #[cfg(target_arch = "x86_64")]
        if FMA && !clamp && gl.rgb && lanes == L {
            let r = b * k..(b + 1) * k;
            let [r0, r1, r2] = &mut t.rgb;
            let planes = BlockPlanes {
                grey: &mut t.grey[r.clone()],
                rgb: [&mut r0[r.clone()], &mut r1[r.clone()], &mut r2[r]],
            };
            let (at, ahead, clip) = ((i0 + b * L) * 3, TILE_PX * 3, f32::from(clip));
            // SAFETY: `FMA` kernels are compiled only inside `run_avx2` / `run_avx512`,
            // which run after a run-time AVX2 + FMA check; `gather_block_avx512` only
            // where the CPU has AVX-512F and VL as well (checked above).
            #[allow(unsafe_code)]
            let sums = unsafe {
                if avx512 {
                    gather_block_avx512(gl, at, ahead, clip, planes)
                } else {
                    gather_block_avx2(gl, at, ahead, clip, planes)
                }
            };
            proj[b] = sums.proj;
            gmin[b] = sums.gmin;
            continue;
        }
        let mut pb = [ZF; 3];
        let mut gm = ZF;
        let mut gn = F8::splat(f32::INFINITY);
        for (j, &f) in rows.frame.iter().enumerate() {
            let img = &stack.frames[f].image;
            let inv = rows.inv_rgb[j];
            let iv = splats(inv);
            let lw = splats([LUMA[0] * inv[0], LUMA[1] * inv[1], LUMA[2] * inv[2]]);
            let ch = img.channels;
            let at = (i0 + b * L) * ch;
            // The same block of the next tile, so that its lines are in by then.
            prefetch(&img.data, at + TILE_PX * ch);
            let x = load_rgb::<FMA>(&img.data[at..(i0 + n) * ch], ch, lanes);
            let o = b * k + j;
            t.rgb[0][o] = (x[0] * iv[0]).0;
            t.rgb[1][o] = (x[1] * iv[1]).0;
            t.rgb[2][o] = (x[2] * iv[2]).0;
            let gr = dot3::<FMA>(lw, x[0], x[1], x[2]);
            // ls uses every sample: no marks.
            if clamp {
                t.grey[o] = gr.0;
            } else {
                let u = x[0].max(x[1]).max(x[2]).ge_select(clipf, ZF, ONE);
                let marked = u.gt_select(ZF, gr, F8::splat(-1.0));
                t.grey[o] = marked.0;
                gn = gn.min(marked);
            }
            if let Some(p) = pinv {
                let gv = if clamp { gr.min(ONE) } else { gr };
                let pj = splats(p[j]);
                pb[0] = pj[0].mad::<FMA>(gv, pb[0]);
                pb[1] = pj[1].mad::<FMA>(gv, pb[1]);
                pb[2] = pj[2].mad::<FMA>(gv, pb[2]);
                gm = gm.max(gv);
            }
        }
        proj[b] = vs(pb);
        gmax[b] = gm.0;
        gmin[b] = gn.0;
    }
    t.proj = proj;
    t.gmax = gmax;
    t.gmin = gmin;
}

/// Per-lane finish sums: colour albedo numerators, Σ w·s², Σ w, Σ w·r², inliers.
#[derive(Debug, Clone, Copy)]
pub(super) struct Finish {
    pub num: [V; 3],
    pub den: V,
    pub wsum: V,
    pub res2: V,
    pub inliers: V,
}

/// Every lane's result from its finish sums: the albedo per channel, the confidence and the
/// inlier count, lane-wise (as [`crate::ps::pixel`]'s `finish`, in f32 vectors instead of f64
/// per lane: that was 166 instructions per block; masked where the lane has no normal).
#[inline(always)]
fn results(f: &Finish, u: &Unit) -> Results {
    let den = F8(f.den);
    let inliers = F8(f.inliers);
    let rho = F8(u.rho_f32()).max(F8::splat(1e-9));
    let rel_rms = (F8(f.res2) / F8(f.wsum).max(F8::splat(1e-12))).sqrt() / rho;
    let coverage = (inliers / F8::splat(6.0)).min(ONE);
    let conf = (ONE - rel_rms / F8::splat(0.2)).max(ZF).min(ONE) * coverage;
    let mut r = Results {
        good: [false; L],
        albedo: [Z; 3],
        conf: conf.0,
        inliers: [0; L],
    };
    for c in 0..3 {
        r.albedo[c] = (F8(f.num[c]) / den).max(ZF).0;
    }
    let big = F8::splat(f32::from(u16::MAX));
    let inl = inliers.min(big).0;
    for l in 0..L {
        r.good[l] = u.ok[l] & (f.inliers[l] >= 3.0) & (f.den[l] > 1e-12);
        r.inliers[l] = inl[l] as u16;
    }
    r
}

/// A block's results, lane-wise. They are stored straight into the row
/// ([`Results::put`]): building a [`PixelResult`] per lane first, to be taken apart
/// again by the store, was about 3% of robust.
#[derive(Debug, Clone, Copy)]
struct Results {
    good: [bool; L],
    albedo: [V; 3],
    conf: V,
    inliers: [u16; L],
}

impl Results {
    /// Lane `l` into column `col` of `out` (nothing for a refused lane).
    #[inline(always)]
    fn put(&self, out: &mut RowOut<'_>, col: usize, u: &Unit, l: usize, iterations: u8) {
        if self.good[l] {
            let albedo = [self.albedo[0][l], self.albedo[1][l], self.albedo[2][l]];
            out.put_solved(col, u.lane(l), albedo, self.conf[l], self.inliers[l], iterations);
        }
    }
}

/// Finish sums for weights `w` (or all ones when `None`) and clamped grey (`ls`).
#[inline(always)]
fn finish_pass<const FMA: bool>(
    d: [&[V]; 3],
    g: &[V],
    rgb: [&[V]; 3],
    w: Option<&[V]>,
    clamp_one: bool,
    n: [V; 3],
    rho: V,
) -> Finish {
    #[cfg(target_arch = "x86_64")]
    if let (true, Some(w), false) = (FMA, w, clamp_one) {
        // SAFETY: `FMA` kernels are compiled only inside `run_avx2` and `run_avx512`,
        // which run after a run-time AVX2 + FMA check.
        #[allow(unsafe_code)]
        let [n0, n1, n2, den, wsum, res2, inliers] =
            unsafe { crate::ps::lanes::passes::weighted_finish_avx2(d, g, rgb, w, n, rho) };
        return Finish {
            num: [n0, n1, n2],
            den,
            wsum,
            res2,
            inliers,
        };
    }
    let k = g.len();
    let (xs, ys, zs) = (&d[0][..k], &d[1][..k], &d[2][..k]);
    let (rr, gg, bb) = (&rgb[0][..k], &rgb[1][..k], &rgb[2][..k]);
    let n = f8s(n);
    let rho = F8(rho);
    let mut num = [ZF; 3];
    let (mut den, mut wsum, mut res2, mut inl) = (ZF, ZF, ZF, ZF);
    let one_f = F8::splat(1.0);
    let half = F8::splat(0.5);
    for j in 0..k {
        let wj = match w {
            Some(w) => F8(w[j]),
            None => ONE,
        };
        let gv = if clamp_one { F8(g[j]).min(one_f) } else { F8(g[j]) };
        let dot = dot3::<FMA>(n, F8(xs[j]), F8(ys[j]), F8(zs[j]));
        let s = dot.max(ZF);
        let r = gv - rho * dot;
        let ws = wj * s;
        num[0] = ws.mad::<FMA>(F8(rr[j]), num[0]);
        num[1] = ws.mad::<FMA>(F8(gg[j]), num[1]);
        num[2] = ws.mad::<FMA>(F8(bb[j]), num[2]);
        den = ws.mad::<FMA>(s, den);
        wsum = wsum + wj;
        res2 = (wj * r).mad::<FMA>(r, res2);
        inl = inl + wj.gt_select(half, ONE, ZF);
    }
    Finish {
        num: vs(num),
        den: den.0,
        wsum: wsum.0,
        res2: res2.0,
        inliers: inl.0,
    }
}

/// Inputs to a tile solve.
#[derive(Debug, Clone, Copy)]
pub struct TileJob<'a> {
    pub stack: &'a Stack,
    pub rows: &'a LightRows,
    /// (LᵀL)⁻¹Lᵀ rows per light (distant lights only).
    pub pinv: Option<&'a [[f32; 3]]>,
    /// Each light's samples and constants for the gather.
    pub gather: &'a GatherLights<'a>,
    pub near: Option<&'a NearGeometry<'a>>,
    /// The one-pass least-squares constants (distant lights, `ls`).
    pub ls: Option<&'a LsLights>,
    pub clip: u16,
    pub keep_dark: bool,
}

/// Gather pixels `i0 .. i0 + n` and solve them by least squares (the DiLiGenT baseline):
/// `out[p]` for each `p` with `want[p]`.
#[inline(always)]
fn ls_tile<const FMA: bool>(job: &TileJob<'_>, t: &mut LaneTile, span: Span<'_>, out: &mut RowOut<'_>) {
    let Span {
        i0,
        n,
        want,
        col0: slot0,
    } = span;
    gather::<FMA>(t, job.stack, job.rows, job.gather, i0, n, job.clip, job.pinv, true);
    if let Some(geo) = job.near {
        t.apply_near(geo, job.stack.width, i0);
    }
    let k = t.k;
    for blk in 0..n.div_ceil(L) {
        let lanes = (n - blk * L).min(L);
        if !(0..lanes).any(|l| want[blk * L + l]) {
            continue;
        }
        let r = t.range(blk);
        let g = &t.grey[r.clone()];
        let d = t.dirs(blk);
        let (any, mut fit) = match job.pinv {
            // Projected during the gather.
            Some(_) => (t.gmax[blk], Fit::from_f32(&t.proj[blk])),
            None => {
                let mut acc = NormalEq::new();
                let mut an = ZF;
                for j in 0..k {
                    let gv = F8(g[j]).min(ONE);
                    an = an.max(gv);
                    acc.add::<FMA>(F8(d[0][j]), F8(d[1][j]), F8(d[2][j]), gv, ONE);
                }
                let (a, bv, _) = acc.out();
                (an.0, lane_fit::solve(&a, &bv))
            }
        };
        for l in 0..L {
            fit.ok[l] &= any[l] > 0.0;
        }
        let u = fit.unit();
        let rgb = [&t.rgb[0][r.clone()], &t.rgb[1][r.clone()], &t.rgb[2][r.clone()]];
        let f = finish_pass::<FMA>(d, g, rgb, None, true, u.n, u.rho_f32());
        let res = results(&f, &u);
        for l in 0..lanes {
            let p = blk * L + l;
            if want[p] {
                res.put(out, slot0 + p, &u, l, 0);
            }
        }
    }
}

/// Robust on a gathered tile: phase 1 on every block (clean pixels into `out`), then
/// phase 2 ([`irls::reweight_tile`]) on the blocks with pixels that need reweighting.
#[inline(always)]
fn robust_tile<const FMA: bool>(
    job: &TileJob<'_>,
    t: &mut LaneTile,
    span: Span<'_>,
    planes: &mut IrlsPlanes,
    out: &mut RowOut<'_>,
) {
    let Span {
        i0,
        n,
        want,
        col0: slot0,
    } = span;
    gather::<FMA>(t, job.stack, job.rows, job.gather, i0, n, job.clip, job.pinv, false);
    if let Some(geo) = job.near {
        t.apply_near(geo, job.stack.width, i0);
    }
    let k = t.k;
    let nb = n.div_ceil(L);
    // The three stages run over every block of the tile in turn, not block by block:
    // each stage ends in a serial chain (a 3x3 solve, square roots, divisions) that the
    // next stage of the same block waits on, and with the blocks in between the
    // out-of-order core runs the next block's pass while the chain completes.
    let mut live = [[false; L]; BLOCKS];
    let mut floor = [[f32::INFINITY; L]; BLOCKS];
    let mut all_usable = [false; BLOCKS];
    // Each block's wanted lanes as bits: a loop over the block's `lanes` flags stays
    // scalar.
    let mut wanted = [0u32; BLOCKS];
    for blk in 0..nb {
        let lanes = (n - blk * L).min(L);
        let live = &mut live[blk];
        wanted[blk] = lane_bits(&want[blk * L..blk * L + lanes]);
        if wanted[blk] == 0 {
            continue;
        }
        for l in 0..L {
            live[l] = wanted[blk] >> l & 1 == 1;
        }
        // Pass 1: the first fit over every usable sample: the projection from the gather
        // where nothing is clipped (the common case), else the normal equations.
        // Branch-free over the lanes (`&`, `|`), as the loops between the passes are.
        let mut usable_all = job.pinv.is_some();
        for l in 0..L {
            usable_all &= !live[l] | (t.gmin[blk][l] > USABLE);
        }
        all_usable[blk] = usable_all;
        let (sol, cnt) = if usable_all {
            (Fit::from_f32(&t.proj[blk]), [k as f32; L])
        } else {
            let d = t.dirs(blk);
            let usable = Weights::Above([USABLE; L]);
            let (a, bv, cnt) = normal_eq_any::<FMA>(&t.outer, d, &t.grey[t.range(blk)], usable);
            (lane_fit::solve(&a, &bv), cnt)
        };
        for l in 0..L {
            let [x, y, z] = [sol.b[0][l], sol.b[1][l], sol.b[2][l]];
            let rho0 = (x * x + y * y + z * z).sqrt();
            let dark = !job.keep_dark && rho0 < DARK_ALBEDO;
            live[l] = live[l] & (cnt[l] >= 3.0) & sol.ok[l] & !dark;
            // A value select, not a store under a branch (which stayed scalar).
            let f = (FLOOR_FRAC * rho0 as f32).max(1e-5);
            floor[blk][l] = if live[l] { f } else { f32::INFINITY };
        }
    }
    // Pass 2: the fit over the base samples (usable and above the shadow floor).
    // Where every live lane keeps every sample (nothing clipped, nothing under the
    // floor: the least stored grey is above the floor) the base fit is the all-lights
    // fit of pass 1, already in hand.
    let mut fits = [Fit {
        b: [DZ; 3],
        ok: [false; L],
    }; BLOCKS];
    let mut counts = [Z; BLOCKS];
    // Σ g over the base samples, from pass 2 (`None` where it took the projection).
    let mut gsums = [None; BLOCKS];
    // Per block, the lanes with only one or two base samples, or with base samples in
    // one plane (a singular fit) ([`few_lit`]).
    let mut few = [0u32; BLOCKS];
    for blk in 0..nb {
        if !live[blk].iter().any(|&v| v) {
            continue;
        }
        let mut kept_all = true;
        for l in 0..L {
            kept_all &= !live[blk][l] | (t.gmin[blk][l] > floor[blk][l]);
        }
        let (mut fit, cnt) = if all_usable[blk] && kept_all {
            (Fit::from_f32(&t.proj[blk]), [k as f32; L])
        } else {
            let d = dirs_of(&t.dir, t.near, k, blk);
            let ((a, bv, cnt), gsum) = above_eq_any::<FMA>(&t.outer, d, &t.grey[t.range(blk)], floor[blk]);
            gsums[blk] = Some(gsum);
            let (mut fit, spread) = lane_fit::solve_with_spread(&a, &bv);
            for l in 0..L {
                fit.ok[l] &= f64::from(spread[l]) >= MIN_OFF_PLANE;
            }
            (fit, cnt)
        };
        for l in 0..L {
            let lacking = (cnt[l] < 2.5) | !fit.ok[l];
            few[blk] |= u32::from(live[blk][l] & (cnt[l] >= 0.5) & lacking) << l;
            fit.ok[l] &= live[blk][l] & (cnt[l] >= 3.0);
        }
        fits[blk] = fit;
        counts[blk] = cnt;
    }
    let mut reweight = [Reweight::IDLE; BLOCKS];
    let mut waiting = 0;
    for blk in 0..nb {
        let lanes = (n - blk * L).min(L);
        if wanted[blk] == 0 {
            continue;
        }
        let (fit, cnt, floor) = (&fits[blk], counts[blk], floor[blk]);
        let r = t.range(blk);
        // Every plane sliced to exactly `k`, so that the passes index them unchecked.
        let d = t.dirs(blk);
        let d = [&d[0][..k], &d[1][..k], &d[2][..k]];
        let g = &t.grey[r.clone()][..k];
        let u = fit.unit();
        // Pass 3, fused: residual statistics for the clean test and the finish sums.
        let rgb = [
            &t.rgb[0][r.clone()][..k],
            &t.rgb[1][r.clone()][..k],
            &t.rgb[2][r.clone()][..k],
        ];
        // The base weights are pass 2's (`g > floor`, or every sample where every one is
        // kept), so their sum is its count, and the inliers are that count too.
        let consts = BaseConsts {
            n: u.n,
            rho: u.rho_f32(),
            floor,
        };
        let sums = base_pass::<FMA>(d, g, rgb, &consts);
        let f = Finish {
            num: sums.num,
            den: sums.den,
            wsum: cnt,
            res2: sums.res2,
            inliers: cnt,
        };
        let worst = sums.worst;
        let mut clean = [false; L];
        for l in 0..L {
            let rhof = u.rho[l] as f32;
            let wsum = f64::from(f.wsum[l]).max(1e-12);
            let rms = (f64::from(f.res2[l]) / wsum).sqrt() as f32;
            let sigma = rms.max(SCALE_FLOOR * rhof);
            clean[l] = (rms <= CLEAN_RMS * rhof) & (worst[l] <= CLEAN_MAX_SIGMA * sigma);
        }
        let res = results(&f, &u);
        // The finished lanes in one store per block; the others wait for an IRLS lane,
        // from a start taken here for the block's lanes together.
        let done = !lane_bits(&u.ok) | lane_bits(&clean);
        let keep = wanted[blk] & done & lane_bits(&res.good);
        let waits = wanted[blk] & !done;
        if waits != 0 {
            // Where pass 2 took the projection every sample is a base sample.
            let gsum = gsums[blk].unwrap_or_else(|| grey_sum(g));
            let mut mean = Z;
            for l in 0..L {
                mean[l] = (f64::from(gsum[l]) / f64::from(cnt[l]).max(1e-12)) as f32;
            }
            let start = irls_start::<FMA>(t, blk, fit, floor, mean, cnt, f.res2);
            // A start with no normal ends the pixel unsolved.
            let mut queued = [false; L];
            for l in 0..L {
                queued[l] = (waits >> l & 1 == 1) & start.unit.ok[l];
            }
            reweight[waiting] = Reweight::new(blk, &start, queued, floor, cnt);
            waiting += 1;
        }
        out.put_block::<FMA>(
            slot0 + blk * L,
            keep,
            lanes,
            LaneValues {
                normal: &u.n,
                albedo: &res.albedo,
                conf: &res.conf,
                inliers: &res.inliers,
            },
        );
        let mut rest = few[blk] & wanted[blk];
        while rest != 0 {
            let l = rest.trailing_zeros() as usize;
            rest &= rest - 1;
            out.put(slot0 + blk * L + l, &few_lit_lane(t, blk, l, floor[l]));
        }
    }
    irls::reweight_tile::<FMA>(t, &mut reweight[..waiting], planes, slot0, out);
}

/// [`few_lit::solve`] on lane `l` of block `blk`, from the tile's planes.
fn few_lit_lane(t: &LaneTile, blk: usize, l: usize, floor: f32) -> PixelResult {
    let (d, r) = (t.dirs(blk), t.range(blk));
    let (grey, rgb) = (
        &t.grey[r.clone()],
        [&t.rgb[0][r.clone()], &t.rgb[1][r.clone()], &t.rgb[2][r]],
    );
    let sample = |j: usize| {
        (grey[j][l] > USABLE).then(|| few_lit::Sample {
            dir: [d[0][j][l], d[1][j][l], d[2][j][l]],
            grey: grey[j][l],
            rgb: [rgb[0][j][l], rgb[1][j][l], rgb[2][j][l]],
        })
    };
    few_lit::solve(t.k, sample, floor)
}

/// Σ g over a block's samples, per lane.
#[inline(always)]
fn grey_sum(g: &[V]) -> V {
    let mut sum = ZF;
    for gv in g {
        sum = sum + F8(*gv);
    }
    sum.0
}

/// What to run on a tile.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Op {
    Ls,
    /// `ls` in one pass over a whole row segment (needs [`TileJob::ls`]).
    LsOnePass,
    /// Robust: both phases, on the tile.
    Robust,
}

#[inline(always)]
fn run_generic<const FMA: bool>(
    op: Op,
    job: &TileJob<'_>,
    t: &mut LaneTile,
    span: Span<'_>,
    planes: &mut IrlsPlanes,
    out: &mut RowOut<'_>,
) {
    match op {
        Op::Ls => ls_tile::<FMA>(job, t, span, out),
        Op::LsOnePass => match job.ls {
            Some(ll) => ls_lanes::solve::<FMA>(job.stack, job.rows, ll, &mut t.ls_acc, span, out),
            None => ls_tile::<FMA>(job, t, span, out),
        },
        Op::Robust => robust_tile::<FMA>(job, t, span, planes, out),
    }
}

/// One build of the generic kernels for a set of CPU features.
macro_rules! kernel_build {
    ($(#[$doc:meta])* $name:ident, $features:literal) => {
        $(#[$doc])*
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        #[allow(unsafe_code)]
        unsafe fn $name(
            op: Op,
            job: &TileJob<'_>,
            t: &mut LaneTile,
            span: Span<'_>,
            planes: &mut IrlsPlanes,
            out: &mut RowOut<'_>,
        ) {
            run_generic::<true>(op, job, t, span, planes, out);
        }
    };
}

kernel_build!(
    /// The generic kernels compiled for AVX2 + FMA.
    ///
    /// # Safety
    /// The CPU must support AVX2 and FMA.
    run_avx2,
    "avx2,fma"
);

kernel_build!(
    /// The generic kernels compiled with AVX-512F and VL as well: still eight lanes, but
    /// 32 vector registers instead of 16, so the passes over the lights spill less.
    ///
    /// # Safety
    /// The CPU must support AVX2, FMA, AVX-512F and AVX-512VL.
    run_avx512,
    "avx2,fma,avx512f,avx512vl"
);

/// Run `op` on pixels `i0 .. i0 + n` of the tile (`want[p]`: solve pixel `p`); results
/// land in `out[slot0 + p]`.
/// `portable` forces the baseline kernels.
#[allow(unsafe_code)]
pub fn dispatch(
    op: Op,
    portable: bool,
    job: &TileJob<'_>,
    t: &mut LaneTile,
    span: Span<'_>,
    planes: &mut IrlsPlanes,
    out: &mut RowOut<'_>,
) {
    #[cfg(target_arch = "x86_64")]
    if !portable && avx2_available() && crate::cpu::avx512_available() {
        // SAFETY: `run_avx512` needs AVX2, FMA, AVX-512F and VL, all checked at run time
        // by `avx2_available` and `avx512_available` (is_x86_feature_detected).
        unsafe { run_avx512(op, job, t, span, planes, out) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if !portable && avx2_available() {
        // SAFETY: `run_avx2` only needs the CPU to support AVX2 and FMA, which
        // `avx2_available` has just checked at run time (is_x86_feature_detected).
        unsafe { run_avx2(op, job, t, span, planes, out) };
        return;
    }
    run_generic::<false>(op, job, t, span, planes, out);
}

#[cfg(test)]
mod tests {
    use crate::geom;
    use crate::ps::solve::{self, Pass};
    use crate::ps::tile::NearGeometry;
    use crate::ps::{light_rows, LightRows, Method};
    use crate::rgbn::Rgbn;
    use crate::sim::synth;
    use crate::stack::Stack;

    /// The lane-wise solvers (AVX2 + FMA where the CPU has them, and the portable ones)
    /// give the per-pixel reference's answers on a stack with shadows, speculars and
    /// clipping, row widths that leave partial tiles and blocks included, and `ls` with
    /// near lights as well. The second stack's rows span two of ls's chunks (the second
    /// partial), and its 33 lights end in a group of one.
    #[test]
    fn lanes_match_the_per_pixel_reference() {
        for (w, h, k) in [(83, 41, 20), (301, 9, 33)] {
            lanes_match_on(w, h, k);
        }
    }

    /// Every pixel of `stack`, no mask, nothing excluded.
    fn whole_image<'a>(
        stack: &'a Stack,
        rows: &'a LightRows,
        method: Method,
        near: Option<NearGeometry<'a>>,
    ) -> Pass<'a> {
        Pass {
            stack,
            rows,
            mask: None,
            exclude: &[],
            method,
            near,
        }
    }

    /// Twelve lights from above only (elevations 20° to 90°, azimuths spread over 50°–130°
    /// out of order, so that no lit subset lies in one plane), as psmImages' are: the
    /// domes' undersides see one or two lights above the floor, and so does the ground in
    /// their cast shadows. The lane-wise solver and the per-pixel reference solve the same
    /// pixels; the undersides come out nearer their true normals than the baseline's, and
    /// the cast-shadowed ground is refused.
    #[test]
    fn pixels_seen_by_one_or_two_lights_are_solved_alike_and_better_than_ls() {
        let dirs: Vec<geom::Vec3> = (0..12)
            .map(|i| {
                let az = (50.0 + 80.0 * ((i * 5) % 12) as f64 / 11.0).to_radians();
                let el = (20.0 + 70.0 * i as f64 / 11.0).to_radians();
                [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()]
            })
            .collect();
        let (w, h) = (320, 192);
        let truth = synth::normals(w, h);
        let Solved { reference, lanes, ls } = solve_lit_by(w, h, &dirs);
        let few: Vec<usize> = (0..w * h)
            .filter(|&i| reference.mask[i] && reference.inliers[i] <= 2)
            .collect();
        let (mut robust_err, mut ls_err) = (0.0, 0.0);
        for &i in &few {
            // The flat ground in the domes' cast shadows would be turned away from the
            // hidden lights (79° off): it is refused by its albedo, four times its
            // neighbours'.
            assert!(truth[i][2] < 0.999, "a cast-shadowed ground pixel {i} was kept");
            assert!(geom::angle_deg_f32(lanes.normal[i], reference.normal[i]) < 0.05);
            assert!(reference.confidence[i] <= 1.0 / 3.0 + 1e-6);
            robust_err += geom::angle_deg_f32(reference.normal[i], truth[i]);
            ls_err += geom::angle_deg_f32(ls.normal[i], truth[i]);
        }
        // 255 pixels on the domes' undersides: 13.5° against ls's 39.1°.
        assert!(few.len() > 100, "{} pixels seen by one or two lights", few.len());
        let n = few.len() as f64;
        eprintln!(
            "{} pixels: robust {:.2}°, ls {:.2}°",
            few.len(),
            robust_err / n,
            ls_err / n
        );
        assert!(
            robust_err < 0.5 * ls_err,
            "robust {} vs ls {}",
            robust_err / n,
            ls_err / n
        );
    }

    /// Robust by the per-pixel reference and by the lanes, and ls, on a
    /// [`synth::stack_lit_by`] stack.
    struct Solved {
        reference: Rgbn,
        lanes: Rgbn,
        ls: Rgbn,
    }

    /// [`Solved`] for `dirs`; the reference and the lanes refuse the same pixels.
    fn solve_lit_by(w: usize, h: usize, dirs: &[geom::Vec3]) -> Solved {
        let (stack, lights) = synth::stack_lit_by(w, h, dirs, 5).unwrap();
        let rows = light_rows(&stack, &lights).unwrap();
        let solve_with = |method| {
            let pass = whole_image(&stack, &rows, method, None);
            let mut reference = Rgbn::empty(w, h);
            solve::run_reference(&pass, &mut reference);
            let mut lanes = Rgbn::empty(w, h);
            solve::run_lanes(&pass, &mut lanes, false);
            (reference, lanes)
        };
        let (reference, lanes) = solve_with(Method::Robust);
        let (_, ls) = solve_with(Method::Ls);
        for i in 0..w * h {
            assert_eq!(lanes.mask[i], reference.mask[i], "mask at {i}");
        }
        Solved { reference, lanes, ls }
    }

    /// Lights on three meridian arcs (azimuths 0°, 90° and 200°, elevations 15° to 75°)
    /// and one at the pole: a dome's underside facing one arc sees only that arc's lights
    /// and the pole, all in one plane through the point, so they fix two of the normal's
    /// components however many they are. Such pixels are solved from their shadows too
    /// (before, refused, or solved from the rounding of the lights' directions), nearer
    /// the truth than the baseline. On the flat ground in the domes' cast shadows the same
    /// fit cannot put the hidden lights at grazing (its relative residual is over 0.2), and
    /// those pixels are refused. The same with each light's azimuth moved by up to 0.2°:
    /// lights nearly in one plane, which the plain fit solved with the noise blown up
    /// (ground pixels kept 20° and more off), and where the lanes' f32 and the
    /// reference's f64 went different ways.
    #[test]
    fn pixels_whose_lit_lights_lie_in_one_plane_are_solved_from_their_shadows() {
        for jitter_deg in [0.0, 0.1] {
            let mut dirs: Vec<geom::Vec3> = Vec::new();
            for (arc, az) in [0.0f64, 90.0, 200.0].into_iter().enumerate() {
                for (step, el) in [15.0f64, 30.0, 45.0, 60.0, 75.0].into_iter().enumerate() {
                    let moved = jitter_deg * (((arc * 5 + step) * 7 % 5) as f64 - 2.0);
                    let (a, e) = ((az + moved).to_radians(), el.to_radians());
                    dirs.push([e.cos() * a.cos(), e.cos() * a.sin(), e.sin()]);
                }
            }
            dirs.push([0.0, 0.0, 1.0]);
            let (w, h) = (320, 192);
            let truth = synth::normals(w, h);
            let Solved { reference, lanes, ls } = solve_lit_by(w, h, &dirs);
            // Three or more inliers at the few-lit fit's confidence (at most 1/3).
            let planar: Vec<usize> = (0..w * h)
                .filter(|&i| {
                    reference.mask[i] && reference.inliers[i] >= 3 && reference.confidence[i] <= 1.0 / 3.0 + 1e-6
                })
                .collect();
            let (mut robust_err, mut ls_err) = (0.0, 0.0);
            for &i in &planar {
                robust_err += geom::angle_deg_f32(reference.normal[i], truth[i]);
                ls_err += geom::angle_deg_f32(ls.normal[i], truth[i]);
            }
            for i in (0..w * h).filter(|&i| reference.mask[i]) {
                let apart = geom::angle_deg_f32(lanes.normal[i], reference.normal[i]);
                assert!(apart < 1.0, "lanes and reference {apart}° apart at {i}");
                let err = geom::angle_deg_f32(reference.normal[i], truth[i]);
                assert!(truth[i][2] < 0.999 || err < 20.0, "ground pixel {i} kept {err}° off");
            }
            let refused = (0..w * h).filter(|&i| !reference.mask[i]).count();
            let n = planar.len() as f64;
            // 216 pixels: 13.5° (13.1° moved) against ls's 23.1°; 135 ground pixels refused.
            eprintln!(
                "jitter {jitter_deg}°: {} pixels: robust {:.2}°, ls {:.2}°; {refused} refused",
                planar.len(),
                robust_err / n,
                ls_err / n
            );
            assert!(
                planar.len() > 150,
                "{} pixels with a lit set in one plane",
                planar.len()
            );
            assert!(
                robust_err < 0.75 * ls_err,
                "robust {} vs ls {}",
                robust_err / n,
                ls_err / n
            );
            assert!((100..200).contains(&refused), "{refused} refused");
        }
    }

    fn lanes_match_on(w: usize, h: usize, k: usize) {
        let (stack, lights) = synth::stack(w, h, k, 3).unwrap();
        let rows = light_rows(&stack, &lights).unwrap();
        // The same lights placed three image widths from the centre, for the tile path
        // of near lights (`ls` has no one-pass solve there).
        let reference_px = [w as f64 / 2.0, -(h as f64) / 2.0, 0.0];
        let reach = 3.0 * w as f64;
        let positions: Vec<geom::Vec3> = rows
            .dir
            .iter()
            .map(|d| {
                [
                    reference_px[0] + reach * d[0],
                    reference_px[1] + reach * d[1],
                    reach * d[2],
                ]
            })
            .collect();
        let depth = vec![0.0f32; w * h];
        let geo = NearGeometry {
            positions: &positions,
            depth: &depth,
            reference: reference_px,
        };
        for (method, near) in [(Method::Ls, None), (Method::Robust, None), (Method::Ls, Some(geo))] {
            let pass = whole_image(&stack, &rows, method, near);
            let mut reference = Rgbn::empty(stack.width, stack.height);
            solve::run_reference(&pass, &mut reference);
            for portable in [false, true] {
                let mut lanes = Rgbn::empty(stack.width, stack.height);
                solve::run_lanes(&pass, &mut lanes, portable);
                let mut worst = 0.0f64;
                let mut sum = 0.0;
                let mut n = 0usize;
                for i in 0..lanes.pixels() {
                    assert_eq!(lanes.mask[i], reference.mask[i], "{method:?} mask at {i}");
                    if lanes.mask[i] {
                        let e = geom::angle_deg_f32(lanes.normal[i], reference.normal[i]);
                        worst = worst.max(e);
                        sum += e;
                        n += 1;
                        if method == Method::Ls {
                            // The one-pass ls takes its residual from sums (Σg² − bᵀMb), not
                            // per sample; the near lights' tile path sums it per sample.
                            let tol = if near.is_some() { 2e-3 } else { 0.02 };
                            let (a, b) = (lanes.confidence[i], reference.confidence[i]);
                            assert!((a - b).abs() <= tol, "ls confidence {a} vs {b}");
                        }
                        for c in 0..3 {
                            let (a, b) = (lanes.albedo[i][c], reference.albedo[i][c]);
                            assert!((a - b).abs() <= 1e-3 + 1e-2 * b.abs(), "{method:?} albedo {a} vs {b}");
                        }
                    }
                }
                let mean = sum / n.max(1) as f64;
                eprintln!("{method:?} portable={portable}: mean {mean:.2e}°, worst {worst:.2e}° over {n}");
                assert!(n > 1000);
                // f32 sums in a different order: IRLS may settle a hair apart.
                assert!(mean < 1e-3, "{method:?} mean {mean}");
                if method == Method::Ls {
                    assert!(worst < 1e-2, "ls worst {worst}");
                }
            }
        }
    }
}
