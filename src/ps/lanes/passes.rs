//! The robust solver's passes over the lights that are not normal equations: phase 1's
//! fused pass over the base samples (the clean test's residual statistics and the finish
//! sums), the squares over the base samples (the scale of an IRLS lane with few lights),
//! the IRLS weight pass (B) and the IRLS finish sums. Each is written twice: on the lane
//! type (the portable build; the finish's is `block::finish_pass`) and in explicit AVX2
//! vectors (the AVX2 builds).
//!
//! Written on the lane type only, inside the one large kernel function, the compiler
//! kept the accumulators and constants in the sixteen registers by moving accumulators
//! from register to register on every light (six to ten moves per light, and how many
//! changed with unrelated code), reloaded constants it had spilled, and checked the
//! bounds of pass B's output on every light: 27–33, 48 and 51 instructions per light
//! and block of eight lanes (for the fused pass, a residual pass since removed, and B).
//! Here the constants are read from memory as operands and the accumulators are named
//! registers. Each AVX2 version is its lane-type version operation for operation, up to
//! the fused multiply-adds (`block::tests::lanes_match_the_per_pixel_reference` and
//! `tests/ps_bars.rs::every_kernel_build_gives_the_same_normals` hold them to the
//! per-pixel reference and to the portable build).

use crate::ps::lanes::{dot3, f8s, vs, F8, ONE, V, ZF};

/// Phase 1's fused pass: per-lane constants.
#[derive(Debug, Clone, Copy)]
pub struct BaseConsts {
    /// The base fit's unit normal and albedo.
    pub n: [V; 3],
    pub rho: V,
    /// The shadow floor: the base samples are those with a grey above it.
    pub floor: V,
}

/// Phase 1's fused pass: per lane, over the base samples (weight 0 or 1), Σ s·x_c,
/// Σ s², Σ r² and the largest |r| (s = max(n·l, 0), r = g − ρ·n·l). (Σ g, the IRLS
/// start's mean, comes from the base fit's normal equations.)
#[derive(Debug, Clone, Copy)]
pub struct BaseSums {
    pub num: [V; 3],
    pub den: V,
    pub res2: V,
    pub worst: V,
}

/// Phase 1's fused pass over `k` lights (`dir`, `grey` and `rgb` hold `k` vectors each).
#[inline(always)]
pub fn base_pass<const FMA: bool>(dir: [&[V]; 3], grey: &[V], rgb: [&[V]; 3], c: &BaseConsts) -> BaseSums {
    #[cfg(target_arch = "x86_64")]
    if FMA {
        // SAFETY: `FMA` kernels are compiled only inside `block::run_avx2` and
        // `block::run_avx512`, which run after a run-time AVX2 + FMA check.
        #[allow(unsafe_code)]
        return unsafe { base_pass_avx2(dir, grey, rgb, c) };
    }
    let k = grey.len();
    let d = [&dir[0][..k], &dir[1][..k], &dir[2][..k]];
    let rgb = [&rgb[0][..k], &rgb[1][..k], &rgb[2][..k]];
    let (nv, rv, fl) = (f8s(c.n), F8(c.rho), F8(c.floor));
    let mut num = [ZF; 3];
    let (mut den, mut res2, mut worst) = (ZF, ZF, ZF);
    for j in 0..k {
        let gv = F8(grey[j]);
        let wj = gv.gt_select(fl, ONE, ZF);
        let dot = dot3::<FMA>(nv, F8(d[0][j]), F8(d[1][j]), F8(d[2][j]));
        let s = dot.max(ZF);
        let rr = gv - rv * dot;
        let ws = wj * s;
        num[0] = ws.mad::<FMA>(F8(rgb[0][j]), num[0]);
        num[1] = ws.mad::<FMA>(F8(rgb[1][j]), num[1]);
        num[2] = ws.mad::<FMA>(F8(rgb[2][j]), num[2]);
        den = ws.mad::<FMA>(s, den);
        res2 = (wj * rr).mad::<FMA>(rr, res2);
        worst = worst.max(rr.abs() * wj);
    }
    BaseSums {
        num: vs(num),
        den: den.0,
        res2: res2.0,
        worst: worst.0,
    }
}

/// [`base_pass`] in explicit AVX2 vectors.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline(never)]
pub fn base_pass_avx2(dir: [&[V]; 3], grey: &[V], rgb: [&[V]; 3], c: &BaseConsts) -> BaseSums {
    use crate::ps::lanes::{from_lanes, lanes_of, to_lanes};
    use std::arch::x86_64::*;
    let k = grey.len();
    let (xs, ys, zs) = (&dir[0][..k], &dir[1][..k], &dir[2][..k]);
    let (rr, gg, bb) = (&rgb[0][..k], &rgb[1][..k], &rgb[2][..k]);
    let z = _mm256_setzero_ps();
    let magnitude = _mm256_castsi256_ps(_mm256_set1_epi32(i32::MAX));
    let (n0, n1, n2) = (from_lanes(c.n[0]), from_lanes(c.n[1]), from_lanes(c.n[2]));
    let (rho, floor) = (from_lanes(c.rho), from_lanes(c.floor));
    let (mut num0, mut num1, mut num2) = (z, z, z);
    let (mut den, mut res2, mut worst) = (z, z, z);
    for j in 0..k {
        let g = from_lanes(grey[j]);
        // The 0/1 weight as a mask: a product with it is an `and`, which leaves the two
        // multiply-add pipes to the sums (12 multiplies and multiply-adds a light → 9).
        let base = _mm256_cmp_ps::<_CMP_GT_OQ>(g, floor);
        let l = [xs[j], ys[j], zs[j]].map(from_lanes);
        let (s, r) = shade([n0, n1, n2], rho, l, g);
        let ws = _mm256_and_ps(base, s);
        [num0, num1, num2, den] = albedo_sums([num0, num1, num2, den], ws, s, [rr[j], gg[j], bb[j]]);
        res2 = _mm256_fmadd_ps(_mm256_and_ps(base, r), r, res2);
        worst = _mm256_max_ps(worst, _mm256_and_ps(base, _mm256_and_ps(r, magnitude)));
    }
    BaseSums {
        num: lanes_of([num0, num1, num2]),
        den: to_lanes(den),
        res2: to_lanes(res2),
        worst: to_lanes(worst),
    }
}

/// The squares Σ r² of the scaled normal `b` over the base samples (grey above
/// `floor`): the residual scale of an IRLS lane with too few lights to spare (see
/// `block::irls::Reweight`), which is taken over every base sample, not its weights.
#[inline(always)]
pub fn base_squares_pass<const FMA: bool>(dir: [&[V]; 3], grey: &[V], b: [V; 3], floor: V) -> V {
    #[cfg(target_arch = "x86_64")]
    if FMA {
        // SAFETY: as in `base_pass`.
        #[allow(unsafe_code)]
        return unsafe { base_squares_pass_avx2(dir, grey, b, floor) };
    }
    let k = grey.len();
    let dir = [&dir[0][..k], &dir[1][..k], &dir[2][..k]];
    let (bbf, floor) = (f8s(b), F8(floor));
    let mut s2 = ZF;
    for j in 0..k {
        let (x, y, z) = (F8(dir[0][j]), F8(dir[1][j]), F8(dir[2][j]));
        let gv = F8(grey[j]);
        let r = gv - dot3::<FMA>(bbf, x, y, z);
        let base = gv.gt_select(floor, ONE, ZF);
        s2 = (base * r).mad::<FMA>(r, s2);
    }
    s2.0
}

/// [`base_squares_pass`] in explicit AVX2 vectors.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline(never)]
pub fn base_squares_pass_avx2(dir: [&[V]; 3], grey: &[V], b: [V; 3], floor: V) -> V {
    use crate::ps::lanes::{from_lanes, to_lanes};
    use std::arch::x86_64::*;
    let k = grey.len();
    let (xs, ys, zs) = (&dir[0][..k], &dir[1][..k], &dir[2][..k]);
    let z = _mm256_setzero_ps();
    let one = _mm256_set1_ps(1.0);
    let (b0, b1, b2) = (from_lanes(b[0]), from_lanes(b[1]), from_lanes(b[2]));
    let floor = from_lanes(floor);
    let mut s2 = z;
    for j in 0..k {
        let (x, y, zz) = (from_lanes(xs[j]), from_lanes(ys[j]), from_lanes(zs[j]));
        let g = from_lanes(grey[j]);
        let r = _mm256_sub_ps(g, _mm256_fmadd_ps(b2, zz, _mm256_fmadd_ps(b1, y, _mm256_mul_ps(b0, x))));
        let base = _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(g, floor), one);
        s2 = _mm256_fmadd_ps(_mm256_mul_ps(base, r), r, s2);
    }
    to_lanes(s2)
}

/// Pass B's per-lane constants for one round.
#[derive(Debug, Clone, Copy)]
pub struct WeightConsts {
    /// The unit normal and the albedo: a sample's residual is g − ρ·(n·l).
    pub n: [V; 3],
    pub rho: V,
    /// 2·n_z: a light's cosine to the mirror direction of the view (0, 0, 1) about n is
    /// 2·n_z·(n·l) − l_z, so the specular cone needs no dot product of its own.
    pub two_nz: V,
    /// The larger of phase 1's shadow floor and this round's (a fraction of the current
    /// albedo): a kept sample's grey is above both.
    pub floor: V,
    /// 1/(c·σ) outside the specular cone and 1/(c_spec·σ) inside it.
    pub inv_c: V,
    pub inv_s: V,
    /// 1 for a lane that reweights (Tukey); the others keep their weights.
    pub tukey: V,
    /// The specular cone's cosine and the least shading of a kept sample.
    pub cone: f32,
    pub min_shading: f32,
}

/// Pass B over `k` lights: the new weights into `next` (`k` vectors, as `dir`, `grey`
/// and `w`): Tukey for the reweighting lanes, the old weights for the rest; and, per
/// lane, Σ next·r² with the residuals of the current normal (the weighted squares that
/// the next round's scale starts from: see `block::irls::Reweight`).
#[inline(always)]
pub fn weight_pass<const FMA: bool>(dir: [&[V]; 3], grey: &[V], w: &[V], next: &mut [V], c: &WeightConsts) -> V {
    #[cfg(target_arch = "x86_64")]
    if FMA {
        // SAFETY: as in `base_pass`.
        #[allow(unsafe_code)]
        return unsafe { weight_pass_avx2(dir, grey, w, next, c) };
    }
    let k = grey.len();
    let (w, dir) = (&w[..k], [&dir[0][..k], &dir[1][..k], &dir[2][..k]]);
    let nv = f8s(c.n);
    let (rho, two_nz, floor) = (F8(c.rho), F8(c.two_nz), F8(c.floor));
    let (inv_c, inv_s, tukey) = (F8(c.inv_c), F8(c.inv_s), F8(c.tukey));
    let (cone, min_sh) = (F8::splat(c.cone), F8::splat(c.min_shading));
    let mut q = ZF;
    for j in 0..k {
        let (x, y, z) = (F8(dir[0][j]), F8(dir[1][j]), F8(dir[2][j]));
        let shading = dot3::<FMA>(nv, x, y, z);
        let cos_m = two_nz * shading - z;
        let gv = F8(grey[j]);
        let r = gv - rho * shading;
        // The tighter cut only for a positive residual inside the specular cone.
        let ic = r.gt_select(ZF, cos_m.gt_select(cone, inv_s, inv_c), inv_c);
        let u = r * ic;
        let tt = (ONE - u * u).max(ZF);
        // Kept: above both floors (so unshadowed and usable) and facing the light.
        let keep = gv.gt_select(floor, shading.ge_select(min_sh, ONE, ZF), ZF);
        let wt = keep * tt * tt;
        let wv = tukey.gt_select(ZF, wt, F8(w[j]));
        next[j] = wv.0;
        q = (wv * r).mad::<FMA>(r, q);
    }
    q.0
}

/// [`weight_pass`] in explicit AVX2 vectors.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline(never)]
pub fn weight_pass_avx2(dir: [&[V]; 3], grey: &[V], w: &[V], next: &mut [V], c: &WeightConsts) -> V {
    use crate::ps::lanes::{from_lanes, to_lanes};
    use std::arch::x86_64::*;
    let k = grey.len();
    let (xs, ys, zs) = (&dir[0][..k], &dir[1][..k], &dir[2][..k]);
    let (w, next) = (&w[..k], &mut next[..k]);
    let z = _mm256_setzero_ps();
    let one = _mm256_set1_ps(1.0);
    let cone = _mm256_set1_ps(c.cone);
    let min_sh = _mm256_set1_ps(c.min_shading);
    let tukey = _mm256_cmp_ps::<_CMP_GT_OQ>(from_lanes(c.tukey), z);
    let (n0, n1, n2) = (from_lanes(c.n[0]), from_lanes(c.n[1]), from_lanes(c.n[2]));
    let (rho, two_nz, floor) = (from_lanes(c.rho), from_lanes(c.two_nz), from_lanes(c.floor));
    let (inv_c, inv_s) = (from_lanes(c.inv_c), from_lanes(c.inv_s));
    let mut q = z;
    for j in 0..k {
        let (x, y, zz) = (from_lanes(xs[j]), from_lanes(ys[j]), from_lanes(zs[j]));
        let g = from_lanes(grey[j]);
        let shading = _mm256_fmadd_ps(n2, zz, _mm256_fmadd_ps(n1, y, _mm256_mul_ps(n0, x)));
        let cos_m = _mm256_fmsub_ps(two_nz, shading, zz);
        let r = _mm256_fnmadd_ps(rho, shading, g);
        // The tighter cut only for a positive residual inside the specular cone.
        let specular = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GT_OQ>(r, z),
            _mm256_cmp_ps::<_CMP_GT_OQ>(cos_m, cone),
        );
        let u = _mm256_mul_ps(r, _mm256_blendv_ps(inv_c, inv_s, specular));
        let tt = _mm256_max_ps(_mm256_fnmadd_ps(u, u, one), z);
        // Kept: above both floors (so unshadowed and usable) and facing the light. The
        // weight is 0 or tt² (the lane type's keep·tt·tt with keep 0 or 1).
        let keep = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GT_OQ>(g, floor),
            _mm256_cmp_ps::<_CMP_GE_OQ>(shading, min_sh),
        );
        let wt = _mm256_and_ps(keep, _mm256_mul_ps(tt, tt));
        let wv = _mm256_blendv_ps(from_lanes(w[j]), wt, tukey);
        next[j] = to_lanes(wv);
        q = _mm256_fmadd_ps(_mm256_mul_ps(wv, r), r, q);
    }
    to_lanes(q)
}

/// The IRLS finish sums over the final weights `w` (`block::finish_pass` with weights and
/// no clamp, operation for operation up to the fused multiply-adds) in explicit AVX2
/// vectors: per lane Σ w·s·x_c (3), Σ w·s², Σ w, Σ w·r² and
/// the count of w > ½ (s = max(n·l, 0), r = g − ρ·n·l), in that order. Robust on the
/// bench (256×192×32) runs 0.45 M fewer instructions (1%) than with the lane type here.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline(never)]
pub fn weighted_finish_avx2(dir: [&[V]; 3], grey: &[V], rgb: [&[V]; 3], w: &[V], n: [V; 3], rho: V) -> [V; 7] {
    use crate::ps::lanes::{from_lanes, to_lanes};
    use std::arch::x86_64::*;
    let k = grey.len();
    let (xs, ys, zs) = (&dir[0][..k], &dir[1][..k], &dir[2][..k]);
    let (rr, gg, bb, w) = (&rgb[0][..k], &rgb[1][..k], &rgb[2][..k], &w[..k]);
    let z = _mm256_setzero_ps();
    let one = _mm256_set1_ps(1.0);
    let half = _mm256_set1_ps(0.5);
    let (n0, n1, n2) = (from_lanes(n[0]), from_lanes(n[1]), from_lanes(n[2]));
    let rho = from_lanes(rho);
    let (mut num0, mut num1, mut num2) = (z, z, z);
    let (mut den, mut wsum, mut res2, mut inl) = (z, z, z, z);
    for j in 0..k {
        let (g, wj) = (from_lanes(grey[j]), from_lanes(w[j]));
        let l = [xs[j], ys[j], zs[j]].map(from_lanes);
        let (s, r) = shade([n0, n1, n2], rho, l, g);
        let ws = _mm256_mul_ps(wj, s);
        [num0, num1, num2, den] = albedo_sums([num0, num1, num2, den], ws, s, [rr[j], gg[j], bb[j]]);
        wsum = _mm256_add_ps(wsum, wj);
        res2 = _mm256_fmadd_ps(_mm256_mul_ps(wj, r), r, res2);
        inl = _mm256_add_ps(inl, _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(wj, half), one));
    }
    let t = to_lanes;
    [t(num0), t(num1), t(num2), t(den), t(wsum), t(res2), t(inl)]
}

/// One light's shading s = max(n·l, 0) and residual r = g − ρ·(n·l), per lane: the base
/// pass's and the IRLS finish's.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn shade(
    n: [std::arch::x86_64::__m256; 3],
    rho: std::arch::x86_64::__m256,
    l: [std::arch::x86_64::__m256; 3],
    g: std::arch::x86_64::__m256,
) -> (std::arch::x86_64::__m256, std::arch::x86_64::__m256) {
    use std::arch::x86_64::*;
    let dot = _mm256_fmadd_ps(n[2], l[2], _mm256_fmadd_ps(n[1], l[1], _mm256_mul_ps(n[0], l[0])));
    (_mm256_max_ps(dot, _mm256_setzero_ps()), _mm256_fnmadd_ps(rho, dot, g))
}

/// The colour albedo sums `[Σ ws·x_r, Σ ws·x_g, Σ ws·x_b, Σ ws·s]` with one light's
/// weighted shading `ws`, its shading `s` and its samples `rgb` added.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn albedo_sums(
    acc: [std::arch::x86_64::__m256; 4],
    ws: std::arch::x86_64::__m256,
    s: std::arch::x86_64::__m256,
    rgb: [V; 3],
) -> [std::arch::x86_64::__m256; 4] {
    use crate::ps::lanes::from_lanes;
    use std::arch::x86_64::*;
    [
        _mm256_fmadd_ps(ws, from_lanes(rgb[0]), acc[0]),
        _mm256_fmadd_ps(ws, from_lanes(rgb[1]), acc[1]),
        _mm256_fmadd_ps(ws, from_lanes(rgb[2]), acc[2]),
        _mm256_fmadd_ps(ws, s, acc[3]),
    ]
}
