//! The lane-wise solvers: the same arithmetic as [`super::pixel`], run on [`L`] pixels at
//! once with the pixels in the vector lanes and the lights as the outer loop. Every pass
//! over the lights is then straight-line vector code (one accumulator register per sum,
//! no horizontal sums, no per-light branches), and the 3x3 solves are done per lane in
//! f64 between passes.
//!
//! A tile of [`TILE_PX`] pixels is gathered once from the native-depth frames into f32
//! planes `[light][lane]` per block of [`L`] pixels (grey, RGB, usable), in L1/L2.
//!
//! `robust` runs in two phases. Phase 1 (every block of the tile): the first fit over the
//! usable samples, the shadow floor, the fit over the unshadowed samples and, in one fused
//! pass, the residual statistics of the "looks like noise" test together with the colour
//! albedo sums — a clean pixel (about 70%) is finished there. Phase 2: the pixels that
//! need reweighting are packed into blocks of their own (so that no lane is wasted on a
//! pixel that is already done) and reweighted lane-wise until every lane has converged.
//!
//! The kernels are `#[inline(always)]` and generic over `FMA`, so that [`dispatch`]
//! compiles them twice: portable (the x86-64 baseline, SSE) and with AVX2 + FMA behind a
//! run-time CPU check.

use super::kernel::LUMA;
use super::lights::LightRows;
use super::pixel::{
    PixelResult, CLEAN_MAX_SIGMA, CLEAN_RMS, CONVERGED, DARK_ALBEDO, FLOOR_FRAC, MAX_ITERS, MIN_REDUNDANT, MIN_SHADING,
    SCALE_FLOOR, SPECULAR_CONE_COS, TUKEY_C, TUKEY_SPECULAR,
};
use super::tile::NearGeometry;
use crate::geom::{self, Vec3};
use crate::stack::Stack;

/// Pixels per lane block: eight f32 fill one AVX2 register.
pub const L: usize = 8;
/// Pixels per tile (a multiple of [`L`]).
pub const TILE_PX: usize = 64;
const BLOCKS: usize = TILE_PX / L;

pub type V = [f32; L];
const Z: V = [0.0; L];

/// Eight f32 lanes. Every operation is a fixed 8-element loop the compiler turns into one
/// vector instruction (one AVX2 register, or two SSE ones), so the kernels below read
/// as scalar formulas on whole lanes.
#[derive(Debug, Clone, Copy, PartialEq)]
struct F8(V);

impl F8 {
    #[inline(always)]
    fn splat(v: f32) -> Self {
        Self([v; L])
    }
    #[inline(always)]
    fn zip(self, o: Self, f: impl Fn(f32, f32) -> f32) -> Self {
        let mut r = [0.0; L];
        for l in 0..L {
            r[l] = f(self.0[l], o.0[l]);
        }
        Self(r)
    }
    /// `self * b + c`, fused when `FMA`.
    #[inline(always)]
    fn mad<const FMA: bool>(self, b: Self, c: Self) -> Self {
        let mut r = [0.0; L];
        for l in 0..L {
            r[l] = mad::<FMA>(self.0[l], b.0[l], c.0[l]);
        }
        Self(r)
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        self.zip(o, |a, b| if a > b { a } else { b })
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        self.zip(o, |a, b| if a < b { a } else { b })
    }
    #[inline(always)]
    fn abs(self) -> Self {
        let mut r = [0.0; L];
        for l in 0..L {
            r[l] = self.0[l].abs();
        }
        Self(r)
    }
    /// Lane-wise `if self > o { a } else { b }`.
    #[inline(always)]
    fn gt_select(self, o: Self, a: Self, b: Self) -> Self {
        let mut r = [0.0; L];
        for l in 0..L {
            r[l] = if self.0[l] > o.0[l] { a.0[l] } else { b.0[l] };
        }
        Self(r)
    }
    /// Lane-wise `if self >= o { a } else { b }`.
    #[inline(always)]
    fn ge_select(self, o: Self, a: Self, b: Self) -> Self {
        let mut r = [0.0; L];
        for l in 0..L {
            r[l] = if self.0[l] >= o.0[l] { a.0[l] } else { b.0[l] };
        }
        Self(r)
    }
}

impl std::ops::Add for F8 {
    type Output = Self;
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        self.zip(o, |a, b| a + b)
    }
}

impl std::ops::Sub for F8 {
    type Output = Self;
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        self.zip(o, |a, b| a - b)
    }
}

impl std::ops::Mul for F8 {
    type Output = Self;
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        self.zip(o, |a, b| a * b)
    }
}

/// `x·a + y·b + z·c` lane-wise.
#[inline(always)]
fn dot3<const FMA: bool>(a: [F8; 3], x: F8, y: F8, z: F8) -> F8 {
    a[2].mad::<FMA>(z, a[1].mad::<FMA>(y, a[0] * x))
}

const ZF: F8 = F8(Z);
const ONE: F8 = F8([1.0; L]);

#[inline(always)]
fn mad<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// A tile: `BLOCKS` blocks of [`L`] pixels, each plane indexed `block * lights + light`.
#[derive(Debug, Clone)]
pub struct LaneTile {
    k: usize,
    len: usize,
    grey: Vec<V>,
    rgb: [Vec<V>; 3],
    usable: Vec<V>,
    /// Shadow-free base weights (robust phase 1 output).
    base: Vec<V>,
    /// Light directions: `k` entries (broadcast, distant lights) or one plane per block.
    dir: [Vec<V>; 3],
    near: bool,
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
            rgb: [plane.clone(), plane.clone(), plane.clone()],
            usable: plane.clone(),
            base: plane,
            dir,
            near,
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    fn dirs(&self, b: usize) -> [&[V]; 3] {
        dirs_of(&self.dir, self.near, self.k, b)
    }

    fn range(&self, b: usize) -> std::ops::Range<usize> {
        b * self.k..(b + 1) * self.k
    }

    /// Near lights: per-pixel directions from the pixel's surface point and samples scaled
    /// by r²/r₀² (the same arithmetic as [`super::tile::Tile::apply_near`]).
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
                self.grey[o][l] *= gain;
            }
        }
    }
}

/// Block `b`'s light directions in the planes `dir`.
fn dirs_of(dir: &[Vec<V>; 3], near: bool, k: usize, b: usize) -> [&[V]; 3] {
    let r = if near { b * k..(b + 1) * k } else { 0..k };
    [&dir[0][r.clone()], &dir[1][r.clone()], &dir[2][r]]
}

/// Gather pixels `i0 .. i0 + n` of one row (`n ≤ TILE_PX`): RGB times 1/intensity, grey
/// (BT.601 of those), usable = no channel at `clip` or above. Lanes past `n` are zero.
#[inline(always)]
fn gather<const FMA: bool>(t: &mut LaneTile, stack: &Stack, rows: &LightRows, i0: usize, n: usize, clip: u16) {
    debug_assert!(n <= TILE_PX);
    t.len = n;
    let k = t.k;
    let nb = n.div_ceil(L);
    let clipf = F8::splat(f32::from(clip));
    for (j, &f) in rows.frame.iter().enumerate() {
        let img = &stack.frames[f].image;
        let inv = rows.inv_rgb[j];
        let iv = inv.map(F8::splat);
        let lw = [0, 1, 2].map(|c| F8::splat(LUMA[c] * inv[c]));
        let ch = img.channels;
        let src = &img.data[i0 * ch..(i0 + n) * ch];
        // De-interleave into u16 planes first (a plain strided copy), then convert and
        // scale whole lanes: kept apart, the conversion stays vectorised.
        let mut x16 = [[0u16; TILE_PX]; 3];
        if ch == 3 {
            for (p, px) in src.chunks_exact(3).enumerate() {
                x16[0][p] = px[0];
                x16[1][p] = px[1];
                x16[2][p] = px[2];
            }
        } else {
            x16[0][..n].copy_from_slice(src);
            x16[1][..n].copy_from_slice(src);
            x16[2][..n].copy_from_slice(src);
        }
        for b in 0..nb {
            let o = b * k + j;
            let mut x = [Z; 3];
            for c in 0..3 {
                let s16: &[u16; L] = x16[c][b * L..(b + 1) * L].try_into().expect("block");
                for l in 0..L {
                    x[c][l] = f32::from(s16[l]);
                }
            }
            let x = x.map(F8);
            let m = x[0].max(x[1]).max(x[2]);
            t.rgb[0][o] = (x[0] * iv[0]).0;
            t.rgb[1][o] = (x[1] * iv[1]).0;
            t.rgb[2][o] = (x[2] * iv[2]).0;
            t.grey[o] = dot3::<FMA>(lw, x[0], x[1], x[2]).0;
            t.usable[o] = m.ge_select(clipf, ZF, ONE).0;
        }
    }
}

/// Σ w·l·lᵀ (upper triangle), Σ w·g·l and the count of w > 0, per lane.
#[inline(always)]
fn normal_eq<const FMA: bool>(d: [&[V]; 3], g: &[V], w: &[V]) -> ([V; 6], [V; 3], V) {
    let k = g.len();
    let (xs, ys, zs, w) = (&d[0][..k], &d[1][..k], &d[2][..k], &w[..k]);
    let mut acc = NormalEq::new();
    for j in 0..k {
        acc.add::<FMA>(F8(xs[j]), F8(ys[j]), F8(zs[j]), F8(g[j]), F8(w[j]));
    }
    acc.out()
}

/// Lane-wise accumulators of the weighted normal equations.
#[derive(Debug, Clone, Copy)]
struct NormalEq {
    a: [F8; 6],
    b: [F8; 3],
    cnt: F8,
}

impl NormalEq {
    #[inline(always)]
    fn new() -> Self {
        Self {
            a: [ZF; 6],
            b: [ZF; 3],
            cnt: ZF,
        }
    }
    #[inline(always)]
    fn add<const FMA: bool>(&mut self, x: F8, y: F8, z: F8, g: F8, w: F8) {
        let (wx, wy, wz) = (w * x, w * y, w * z);
        self.a[0] = wx.mad::<FMA>(x, self.a[0]);
        self.a[1] = wx.mad::<FMA>(y, self.a[1]);
        self.a[2] = wx.mad::<FMA>(z, self.a[2]);
        self.a[3] = wy.mad::<FMA>(y, self.a[3]);
        self.a[4] = wy.mad::<FMA>(z, self.a[4]);
        self.a[5] = wz.mad::<FMA>(z, self.a[5]);
        self.b[0] = wx.mad::<FMA>(g, self.b[0]);
        self.b[1] = wy.mad::<FMA>(g, self.b[1]);
        self.b[2] = wz.mad::<FMA>(g, self.b[2]);
        self.cnt = self.cnt + w.gt_select(ZF, ONE, ZF);
    }
    #[inline(always)]
    fn out(self) -> ([V; 6], [V; 3], V) {
        (self.a.map(|v| v.0), self.b.map(|v| v.0), self.cnt.0)
    }
}

/// Lane `l`'s 3x3 solve in f64.
fn solve_lane(a: &[V; 6], b: &[V; 3], l: usize) -> Option<Vec3> {
    let a = a.map(|v| f64::from(v[l]));
    let b = b.map(|v| f64::from(v[l]));
    let m = [[a[0], a[1], a[2]], [a[1], a[3], a[4]], [a[2], a[4], a[5]]];
    geom::solve3(m, b)
}

fn f32v(b: Vec3) -> [f32; 3] {
    [b[0] as f32, b[1] as f32, b[2] as f32]
}

/// Per-lane finish sums: colour albedo numerators, Σ w·s², Σ w, Σ w·r², inliers.
#[derive(Debug, Clone, Copy)]
struct Finish {
    num: [V; 3],
    den: V,
    wsum: V,
    res2: V,
    inliers: V,
}

/// The result for lane `l` from its finish sums (as [`super::pixel`]'s `finish`).
fn result(f: &Finish, l: usize, n: [f32; 3], rho: f64, iterations: u8) -> PixelResult {
    let inliers = f.inliers[l] as usize;
    let den = f64::from(f.den[l]);
    if inliers < 3 || den <= 1e-12 {
        return PixelResult::masked();
    }
    let rho = rho.max(1e-9);
    let rel_rms = (f64::from(f.res2[l]) / f64::from(f.wsum[l]).max(1e-12)).sqrt() / rho;
    let coverage = (inliers as f64 / 6.0).min(1.0);
    let confidence = ((1.0 - rel_rms / 0.2).clamp(0.0, 1.0) * coverage) as f32;
    PixelResult {
        normal: Some(n),
        albedo: [0, 1, 2].map(|c| (f64::from(f.num[c][l]) / den).max(0.0) as f32),
        confidence,
        inliers: inliers.min(u16::MAX as usize) as u16,
        iterations,
    }
}

/// Unit normal and its length per lane (zero normal and `None` where it has none).
fn unit(b: &[Option<Vec3>; L]) -> ([[f32; 3]; L], [f64; L], [bool; L]) {
    let mut n = [[0.0f32; 3]; L];
    let mut rho = [0.0f64; L];
    let mut ok = [false; L];
    for l in 0..L {
        if let Some(bv) = b[l] {
            if let Some(u) = geom::normalize(bv) {
                n[l] = f32v(u);
                rho[l] = geom::norm(bv);
                ok[l] = true;
            }
        }
    }
    (n, rho, ok)
}

fn lanes3(v: &[[f32; 3]; L]) -> [V; 3] {
    [0, 1, 2].map(|a| std::array::from_fn(|l| v[l][a]))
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
    let k = g.len();
    let (xs, ys, zs) = (&d[0][..k], &d[1][..k], &d[2][..k]);
    let (rr, gg, bb) = (&rgb[0][..k], &rgb[1][..k], &rgb[2][..k]);
    let n = n.map(F8);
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
        num: num.map(|v| v.0),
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
    pub near: Option<&'a NearGeometry<'a>>,
    pub clip: u16,
    pub keep_dark: bool,
}

/// Gather pixels `i0 .. i0 + n` and solve them by least squares (the DiLiGenT baseline):
/// `out[p]` for each `p` with `want[p]`.
#[inline(always)]
fn ls_tile<const FMA: bool>(
    job: &TileJob<'_>,
    t: &mut LaneTile,
    i0: usize,
    n: usize,
    want: &[bool],
    out: &mut [PixelResult],
) {
    gather::<FMA>(t, job.stack, job.rows, i0, n, job.clip);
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
        let any: V;
        let mut bsol: [Option<Vec3>; L] = [None; L];
        match job.pinv {
            Some(p) => {
                let mut acc = [ZF; 3];
                let mut an = ZF;
                for j in 0..k {
                    let gv = F8(g[j]).min(ONE);
                    an = an.max(gv);
                    let pj = p[j].map(F8::splat);
                    acc[0] = pj[0].mad::<FMA>(gv, acc[0]);
                    acc[1] = pj[1].mad::<FMA>(gv, acc[1]);
                    acc[2] = pj[2].mad::<FMA>(gv, acc[2]);
                }
                any = an.0;
                for l in 0..L {
                    bsol[l] = Some(acc.map(|v| f64::from(v.0[l])));
                }
            }
            None => {
                let mut acc = NormalEq::new();
                let mut an = ZF;
                for j in 0..k {
                    let gv = F8(g[j]).min(ONE);
                    an = an.max(gv);
                    acc.add::<FMA>(F8(d[0][j]), F8(d[1][j]), F8(d[2][j]), gv, ONE);
                }
                any = an.0;
                let (a, bv, _) = acc.out();
                for l in 0..L {
                    bsol[l] = solve_lane(&a, &bv, l);
                }
            }
        }
        for l in 0..L {
            if any[l] <= 0.0 {
                bsol[l] = None;
            }
        }
        let (nn, rho, ok) = unit(&bsol);
        let rhov: V = std::array::from_fn(|l| rho[l] as f32);
        let rgb = [&t.rgb[0][r.clone()], &t.rgb[1][r.clone()], &t.rgb[2][r.clone()]];
        let f = finish_pass::<FMA>(d, g, rgb, None, true, lanes3(&nn), rhov);
        for l in 0..lanes {
            let p = blk * L + l;
            if want[p] {
                out[p] = if ok[l] {
                    result(&f, l, nn[l], rho[l], 0)
                } else {
                    PixelResult::masked()
                };
            }
        }
    }
}

/// A block of pixels that need reweighting, packed from any tiles of a row.
#[derive(Debug, Clone)]
pub struct Packed {
    k: usize,
    /// Filled lanes.
    len: usize,
    /// Where each lane's result goes (the caller's index).
    pub slot: [usize; L],
    b: [Vec3; L],
    mean: [f32; L],
    redundant: [bool; L],
    grey: Vec<V>,
    rgb: [Vec<V>; 3],
    base: Vec<V>,
    dir: [Vec<V>; 3],
    w: Vec<V>,
    next: Vec<V>,
}

impl Packed {
    pub fn new(k: usize) -> Self {
        let p = vec![Z; k];
        Self {
            k,
            len: 0,
            slot: [0; L],
            b: [[0.0; 3]; L],
            mean: [0.0; L],
            redundant: [false; L],
            grey: p.clone(),
            rgb: [p.clone(), p.clone(), p.clone()],
            base: p.clone(),
            dir: [p.clone(), p.clone(), p.clone()],
            w: p.clone(),
            next: p,
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn is_full(&self) -> bool {
        self.len == L
    }

    /// Copy lane `l` of tile block `blk` into the next free lane.
    fn push(&mut self, t: &LaneTile, blk: usize, l: usize, slot: usize, b: Vec3, mean: f32, nbase: f32) {
        let q = self.len;
        let k = self.k;
        let o = blk * k;
        let d = t.dirs(blk);
        for j in 0..k {
            self.grey[j][q] = t.grey[o + j][l];
            self.base[j][q] = t.base[o + j][l];
            for a in 0..3 {
                self.rgb[a][j][q] = t.rgb[a][o + j][l];
                self.dir[a][j][q] = d[a][j][l];
            }
        }
        self.slot[q] = slot;
        self.b[q] = b;
        self.mean[q] = mean;
        self.redundant[q] = nbase as usize >= MIN_REDUNDANT;
        self.len += 1;
    }
}

/// Robust phase 1 on a gathered tile: clean pixels into `out`, the others pushed to
/// `pack` (flushed through `irls_block` into `out` whenever it fills).
#[inline(always)]
fn robust_tile<const FMA: bool>(
    job: &TileJob<'_>,
    t: &mut LaneTile,
    i0: usize,
    n: usize,
    want: &[bool],
    slot0: usize,
    pack: &mut Packed,
    out: &mut [PixelResult],
) {
    gather::<FMA>(t, job.stack, job.rows, i0, n, job.clip);
    if let Some(geo) = job.near {
        t.apply_near(geo, job.stack.width, i0);
    }
    let k = t.k;
    for blk in 0..n.div_ceil(L) {
        let lanes = (n - blk * L).min(L);
        let mut live = [false; L];
        for l in 0..lanes {
            live[l] = want[blk * L + l];
        }
        if !live.iter().any(|&v| v) {
            continue;
        }
        let r = t.range(blk);
        // Pass 1: the first fit over every usable sample.
        let floor = {
            let d = t.dirs(blk);
            let (a, bv, cnt) = normal_eq::<FMA>(d, &t.grey[r.clone()], &t.usable[r.clone()]);
            let mut floor = [f32::INFINITY; L];
            for l in 0..L {
                if !live[l] || cnt[l] < 3.0 {
                    live[l] = false;
                    continue;
                }
                let Some(b0) = solve_lane(&a, &bv, l) else {
                    live[l] = false;
                    continue;
                };
                let rho0 = geom::norm(b0);
                if !job.keep_dark && rho0 < DARK_ALBEDO {
                    live[l] = false;
                    continue;
                }
                floor[l] = (FLOOR_FRAC * rho0 as f32).max(1e-5);
            }
            floor
        };
        // Pass 2: base weights (usable and above the shadow floor) and their fit.
        let fl = F8(floor);
        let mut acc = NormalEq::new();
        let d = dirs_of(&t.dir, t.near, k, blk);
        let (grey, usable, base) = (&t.grey[r.clone()], &t.usable[r.clone()], &mut t.base[r.clone()]);
        for j in 0..k {
            let gv = F8(grey[j]);
            let bw = gv.gt_select(fl, F8(usable[j]), ZF);
            base[j] = bw.0;
            acc.add::<FMA>(F8(d[0][j]), F8(d[1][j]), F8(d[2][j]), gv, bw);
        }
        let (a, bv, cnt) = acc.out();
        let d = t.dirs(blk);
        let g = &t.grey[r.clone()];
        let base = &t.base[r.clone()];
        let mut bsol: [Option<Vec3>; L] = [None; L];
        for l in 0..L {
            if live[l] && cnt[l] >= 3.0 {
                bsol[l] = solve_lane(&a, &bv, l);
            }
        }
        let (nn, rho, ok) = unit(&bsol);
        let nv = lanes3(&nn);
        let rhov: V = std::array::from_fn(|l| rho[l] as f32);
        // Pass 3, fused: residual statistics for the clean test and the finish sums.
        let rgb = [&t.rgb[0][r.clone()], &t.rgb[1][r.clone()], &t.rgb[2][r.clone()]];
        let nv = nv.map(F8);
        let rv = F8(rhov);
        let mut num = [ZF; 3];
        let (mut den, mut wsum, mut res2, mut worst_v, mut gs) = (ZF, ZF, ZF, ZF, ZF);
        for j in 0..k {
            let wj = F8(base[j]);
            let gv = F8(g[j]);
            let dot = dot3::<FMA>(nv, F8(d[0][j]), F8(d[1][j]), F8(d[2][j]));
            let s = dot.max(ZF);
            let rr = gv - rv * dot;
            let ws = wj * s;
            num[0] = ws.mad::<FMA>(F8(rgb[0][j]), num[0]);
            num[1] = ws.mad::<FMA>(F8(rgb[1][j]), num[1]);
            num[2] = ws.mad::<FMA>(F8(rgb[2][j]), num[2]);
            den = ws.mad::<FMA>(s, den);
            wsum = wsum + wj;
            res2 = (wj * rr).mad::<FMA>(rr, res2);
            worst_v = worst_v.max(rr.abs() * wj);
            gs = wj.mad::<FMA>(gv, gs);
        }
        let mut f = Finish {
            num: num.map(|v| v.0),
            den: den.0,
            wsum: wsum.0,
            res2: res2.0,
            inliers: Z,
        };
        let worst = worst_v.0;
        let gsum = gs.0;
        // Base weights are 0/1, so the inliers are their sum.
        f.inliers = f.wsum;
        for l in 0..lanes {
            let p = blk * L + l;
            if !want[p] {
                continue;
            }
            if !ok[l] {
                out[slot0 + p] = PixelResult::masked();
                continue;
            }
            let rhof = rho[l] as f32;
            let rms = (f64::from(f.res2[l]) / f64::from(f.wsum[l]).max(1e-12)).sqrt() as f32;
            let sigma = rms.max(SCALE_FLOOR * rhof);
            if rms <= CLEAN_RMS * rhof && worst[l] <= CLEAN_MAX_SIGMA * sigma {
                out[slot0 + p] = result(&f, l, nn[l], rho[l], 0);
            } else {
                let mean = (f64::from(gsum[l]) / f64::from(f.wsum[l]).max(1e-12)) as f32;
                let b = bsol[l].unwrap_or([0.0; 3]);
                pack.push(t, blk, l, slot0 + p, b, mean, cnt[l]);
                if pack.is_full() {
                    irls_block::<FMA>(pack, out);
                }
            }
        }
    }
}

/// Tukey IRLS on a packed block (the darker-half start, the specular cone, the scale from
/// the current inliers: see [`super::pixel`]), results into `out[slot]`; empties `p`.
#[inline(always)]
fn irls_block<const FMA: bool>(p: &mut Packed, out: &mut [PixelResult]) {
    let n = p.len;
    if n == 0 {
        return;
    }
    let k = p.k;
    let mut active = [false; L];
    active[..n].fill(true);
    let mut b = p.b;
    let redundant = p.redundant;
    let mean = p.mean;
    let spec_cut: [f32; L] = std::array::from_fn(|l| if redundant[l] { TUKEY_SPECULAR } else { TUKEY_C });
    {
        // The darker-half start (with redundancy), else every unshadowed sample.
        let Packed { grey, base, dir, w, .. } = &mut *p;
        let mv = F8(mean);
        let d = [&dir[0][..], &dir[1][..], &dir[2][..]];
        let mut acc = NormalEq::new();
        for j in 0..k {
            let gv = F8(grey[j]);
            let wd = gv.gt_select(mv, ZF, F8(base[j]));
            w[j] = wd.0;
            acc.add::<FMA>(F8(d[0][j]), F8(d[1][j]), F8(d[2][j]), gv, wd);
        }
        let (a, bv, cnt) = acc.out();
        for l in 0..L {
            let mut dark = false;
            if l < n && redundant[l] && cnt[l] >= 3.0 {
                if let Some(bt) = solve_lane(&a, &bv, l) {
                    b[l] = bt;
                    dark = true;
                }
            }
            if !dark {
                for j in 0..k {
                    w[j][l] = base[j][l];
                }
            }
        }
    }
    let mut iterations = [0u8; L];
    for _ in 0..MAX_ITERS {
        if !active.iter().any(|&a| a) {
            break;
        }
        let Packed {
            grey,
            base,
            dir,
            w,
            next,
            ..
        } = &mut *p;
        let (xs, ys, zs) = (&dir[0][..k], &dir[1][..k], &dir[2][..k]);
        let bb = lanes3(&std::array::from_fn(|l| f32v(b[l])));
        // The scale: rms residual of the current inliers (with redundancy), else of every
        // unshadowed sample.
        let bbf = bb.map(F8);
        let red = F8(std::array::from_fn(|l| if redundant[l] { 1.0 } else { 0.0 }));
        let half = F8::splat(0.5);
        let (mut s0, mut s2) = (ZF, ZF);
        for j in 0..k {
            let pred = dot3::<FMA>(bbf, F8(xs[j]), F8(ys[j]), F8(zs[j]));
            let r = F8(grey[j]) - pred;
            let sel = red.gt_select(ZF, F8(w[j]).gt_select(half, ONE, ZF), F8(base[j]));
            s0 = s0 + sel;
            s2 = (sel * r).mad::<FMA>(r, s2);
        }
        let (s0, s2) = (s0.0, s2.0);
        let mut nv = [Z; 3];
        let mut mv = [Z; 3];
        let mut inv_c = Z;
        let mut inv_s = Z;
        let mut floor = Z;
        let mut act = Z;
        let mut rho = [0.0f64; L];
        for l in 0..L {
            if !active[l] {
                continue;
            }
            rho[l] = geom::norm(b[l]);
            let Some(u) = geom::normalize(b[l]) else {
                active[l] = false;
                continue;
            };
            let nf = f32v(u);
            let rhof = rho[l] as f32;
            let sigma = ((f64::from(s2[l]) / f64::from(s0[l]).max(1e-12)).sqrt() as f32)
                .max(SCALE_FLOOR * rhof)
                .max(1e-6);
            // The mirror direction of the view (0, 0, 1) about n.
            let m = [2.0 * nf[2] * nf[0], 2.0 * nf[2] * nf[1], 2.0 * nf[2] * nf[2] - 1.0];
            for a in 0..3 {
                nv[a][l] = nf[a];
                mv[a][l] = m[a];
            }
            inv_c[l] = 1.0 / (TUKEY_C * sigma);
            inv_s[l] = 1.0 / (spec_cut[l] * sigma);
            floor[l] = FLOOR_FRAC * rhof;
            act[l] = 1.0;
        }
        if !active.iter().any(|&a| a) {
            break;
        }
        // Tukey weights (frozen lanes keep theirs) and their normal equations.
        let (nv, mv) = (nv.map(F8), mv.map(F8));
        let (inv_c, inv_s, floor, act) = (F8(inv_c), F8(inv_s), F8(floor), F8(act));
        let (cone, min_sh) = (F8::splat(SPECULAR_CONE_COS), F8::splat(MIN_SHADING));
        let mut acc = NormalEq::new();
        for j in 0..k {
            let (x, y, z) = (F8(xs[j]), F8(ys[j]), F8(zs[j]));
            let shading = dot3::<FMA>(nv, x, y, z);
            let cos_m = dot3::<FMA>(mv, x, y, z);
            let pred = dot3::<FMA>(bbf, x, y, z);
            let gv = F8(grey[j]);
            let r = gv - pred;
            // inv_s only for a positive residual inside the specular cone.
            let ic = r.gt_select(ZF, cos_m.gt_select(cone, inv_s, inv_c), inv_c);
            let u = r * ic;
            let tt = (ONE - u * u).max(ZF);
            // keep: unshadowed base sample, facing the light, above the floor.
            let keep = F8(base[j]).gt_select(ZF, shading.ge_select(min_sh, gv.gt_select(floor, ONE, ZF), ZF), ZF);
            let wn = keep * tt * tt;
            let wv = act.gt_select(ZF, wn, F8(w[j]));
            next[j] = wv.0;
            acc.add::<FMA>(x, y, z, gv, wv);
        }
        let (a, bv, cnt) = acc.out();
        for l in 0..L {
            if !active[l] {
                continue;
            }
            let nb = if cnt[l] < 3.0 { None } else { solve_lane(&a, &bv, l) };
            match nb {
                None => {
                    // Stop with the previous weights.
                    active[l] = false;
                    for j in 0..k {
                        next[j][l] = w[j][l];
                    }
                }
                Some(nb) => {
                    iterations[l] += 1;
                    let moved = geom::norm(geom::sub(nb, b[l])) / rho[l].max(1e-9);
                    b[l] = nb;
                    if moved < CONVERGED {
                        active[l] = false;
                    }
                }
            }
        }
        std::mem::swap(w, next);
    }
    // Finish with the final weights.
    let bo: [Option<Vec3>; L] = std::array::from_fn(|l| (l < n).then_some(b[l]));
    let (nn, rho, ok) = unit(&bo);
    let rhov: V = std::array::from_fn(|l| rho[l] as f32);
    let d = [&p.dir[0][..], &p.dir[1][..], &p.dir[2][..]];
    let rgb = [&p.rgb[0][..], &p.rgb[1][..], &p.rgb[2][..]];
    let f = finish_pass::<FMA>(d, &p.grey, rgb, Some(&p.w), false, lanes3(&nn), rhov);
    for l in 0..n {
        let it = iterations[l].max(1);
        let r = if ok[l] {
            result(&f, l, nn[l], rho[l], it)
        } else {
            PixelResult::masked()
        };
        out[p.slot[l]] = r;
    }
    p.len = 0;
}

/// What to run on a tile.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Op {
    Ls,
    /// Robust, phase 1 (and phase 2 for every packed block that fills).
    Robust,
    /// Robust, phase 2 on whatever is left in the pack.
    Flush,
}

#[inline(always)]
fn run_generic<const FMA: bool>(
    op: Op,
    job: &TileJob<'_>,
    t: &mut LaneTile,
    i0: usize,
    n: usize,
    want: &[bool],
    slot0: usize,
    pack: &mut Packed,
    out: &mut [PixelResult],
) {
    match op {
        Op::Ls => ls_tile::<FMA>(job, t, i0, n, want, &mut out[slot0..]),
        Op::Robust => robust_tile::<FMA>(job, t, i0, n, want, slot0, pack, out),
        Op::Flush => irls_block::<FMA>(pack, out),
    }
}

/// The generic kernels compiled for AVX2 + FMA.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(unsafe_code)]
unsafe fn run_avx2(
    op: Op,
    job: &TileJob<'_>,
    t: &mut LaneTile,
    i0: usize,
    n: usize,
    want: &[bool],
    slot0: usize,
    pack: &mut Packed,
    out: &mut [PixelResult],
) {
    run_generic::<true>(op, job, t, i0, n, want, slot0, pack, out);
}

/// Whether the AVX2 + FMA kernels run on this CPU (`RGBN_PORTABLE=1` forces the portable
/// ones, for comparison).
pub fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static AVX2: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *AVX2.get_or_init(|| {
            std::env::var_os("RGBN_PORTABLE").is_none()
                && std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Run `op` on pixels `i0 .. i0 + n` of the tile (`want[p]`: solve pixel `p`); results
/// land in `out[slot0 + p]` (packed pixels: in `out[slot]` when their block is solved).
/// `portable` forces the baseline kernels.
#[allow(unsafe_code)]
pub fn dispatch(
    op: Op,
    portable: bool,
    job: &TileJob<'_>,
    t: &mut LaneTile,
    i0: usize,
    n: usize,
    want: &[bool],
    slot0: usize,
    pack: &mut Packed,
    out: &mut [PixelResult],
) {
    #[cfg(target_arch = "x86_64")]
    if !portable && avx2_available() {
        // SAFETY: `run_avx2` only needs the CPU to support AVX2 and FMA, which
        // `avx2_available` has just checked at run time (is_x86_feature_detected).
        unsafe { run_avx2(op, job, t, i0, n, want, slot0, pack, out) };
        return;
    }
    run_generic::<false>(op, job, t, i0, n, want, slot0, pack, out);
}
