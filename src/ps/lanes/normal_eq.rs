//! The weighted normal equations of a block of lanes: Σ w·l·lᵀ (upper triangle), Σ w·g·l
//! and the count of w > 0, per lane. Every fit of the robust solver and the IRLS
//! rounds are one of these, so they are a large part of its time.

use crate::ps::lanes::fit::D;
use crate::ps::lanes::{vs, Splat, F8, L, ONE, V, Z, ZF};
use crate::ps::lights::LightRows;

/// The packed sums: a (xx, xy, xz, yy, yz, zz), b, count.
pub type Sums = ([V; 6], [V; 3], V);

/// The weights of one set of normal equations: a plane of weights, one per light, or
/// 1 where the grey is above a per-lane threshold and 0 elsewhere, or 1 where it is
/// above one threshold and not above another. The robust solver's fits over the usable
/// and the unshadowed samples are the second kind (see [`crate::ps::lanes::block`]: unusable
/// samples carry a grey of −1), and its darker-half start the third, so they need no
/// plane of their own.
#[derive(Debug, Clone, Copy)]
pub enum Weights<'a> {
    Plane(&'a [V]),
    Above(V),
    Band { above: V, upto: V },
}

impl Weights<'_> {
    /// The weight of the sample with grey `g` at position `j`.
    #[inline(always)]
    fn at(&self, j: usize, g: F8) -> F8 {
        match self {
            Weights::Plane(w) => F8(w[j]),
            Weights::Above(t) => g.gt_select(F8(*t), ONE, ZF),
            Weights::Band { above, upto } => g.gt_select(F8(*upto), ZF, g.gt_select(F8(*above), ONE, ZF)),
        }
    }
}

/// Σ w·l·lᵀ (upper triangle), Σ w·g·l and the count of w > 0, per lane.
#[inline(always)]
pub fn normal_eq<const FMA: bool>(d: [&[V]; 3], g: &[V], w: Weights<'_>) -> Sums {
    let k = g.len();
    let (xs, ys, zs) = (&d[0][..k], &d[1][..k], &d[2][..k]);
    let mut acc = NormalEq::new();
    for j in 0..k {
        let gv = F8(g[j]);
        acc.add::<FMA>(F8(xs[j]), F8(ys[j]), F8(zs[j]), gv, w.at(j, gv));
    }
    acc.out()
}

/// One shared light's products: the upper triangle of l·lᵀ (xx, xy, xz, yy, yz, zz),
/// then l, each in all lanes, so that every multiply-add of [`normal_eq_shared`] takes
/// its constant straight from memory (a broadcast per product was a third of the loop).
pub type Products = [Splat; 9];

/// Per shared light, its [`Products`].
pub fn outer_products(rows: &LightRows) -> Vec<Products> {
    rows.dir
        .iter()
        .map(|d| {
            let [x, y, z] = d.map(|v| v as f32);
            [x * x, x * y, x * z, y * y, y * z, z * z, x, y, z].map(Splat::new)
        })
        .collect()
}

/// [`normal_eq`] for lights shared by every lane, from their precomputed products: two
/// vectors per light (w and w·g) and the ten sums, which fit in AVX2's sixteen
/// registers. Forming w·x, w·y and w·z per light instead needs eighteen, and sums that
/// spill to memory make every light wait for the previous one's store.
#[inline(always)]
pub fn normal_eq_shared<const FMA: bool>(outer: &[Products], g: &[V], w: Weights<'_>) -> Sums {
    #[cfg(target_arch = "x86_64")]
    if FMA {
        // SAFETY: `FMA` kernels are compiled only inside `block::run_avx2` and
        // `block::run_avx512`, which run after a run-time AVX2 + FMA check.
        #[allow(unsafe_code)]
        return unsafe {
            match w {
                Weights::Plane(w) => shared_avx2::<PLANE>(outer, g, w, [0.0; 8], [0.0; 8]).0,
                Weights::Above(t) => with_trace_count(shared_avx2::<ABOVE>(outer, g, g, t, [0.0; 8]).0),
                Weights::Band { above, upto } => with_trace_count(shared_avx2::<BAND>(outer, g, g, above, upto).0),
            }
        };
    }
    shared_portable::<FMA>(outer, g, w, |w, _, _, cnt| cnt + w.gt_select(ZF, ONE, ZF))
}

/// The portable loop of the shared lights' normal equations, with a fourth sum that
/// `more(w, w·g, g, sum)` adds to per light (the count, or a threshold mode's extra sum).
#[inline(always)]
fn shared_portable<const FMA: bool>(
    outer: &[Products],
    g: &[V],
    w: Weights<'_>,
    more: impl Fn(F8, F8, F8, F8) -> F8,
) -> Sums {
    let mut a = [ZF; 6];
    let mut b = [ZF; 3];
    let mut fourth = ZF;
    for (j, (c, &g)) in outer.iter().zip(g).enumerate() {
        let w = w.at(j, F8(g));
        let wg = w * F8(g);
        for i in 0..6 {
            a[i] = F8(c[i].0).mad::<FMA>(w, a[i]);
        }
        for i in 0..3 {
            b[i] = F8(c[6 + i].0).mad::<FMA>(wg, b[i]);
        }
        fourth = more(w, wg, F8(g), fourth);
    }
    (vs(a), vs(b), fourth.0)
}

/// [`normal_eq_shared`] where the lights are shared (`outer` not empty), else
/// [`normal_eq`] on the per-lane directions `d`.
#[inline(always)]
pub fn normal_eq_any<const FMA: bool>(outer: &[Products], d: [&[V]; 3], g: &[V], w: Weights<'_>) -> Sums {
    if outer.is_empty() {
        normal_eq::<FMA>(d, g, w)
    } else {
        normal_eq_shared::<FMA>(outer, g, w)
    }
}

/// The normal equations of the base samples (grey above `above`, per lane) and, per
/// lane, Σ w·g over them: the mean base grey that the IRLS start's darker half is cut
/// at, without a pass of its own.
#[inline(always)]
pub fn above_eq_any<const FMA: bool>(outer: &[Products], d: [&[V]; 3], g: &[V], above: V) -> (Sums, V) {
    threshold_eq::<FMA, ABOVE>(outer, d, g, above, [f32::INFINITY; L])
}

/// The normal equations of the band `above < g ≤ upto` (the IRLS start's darker half)
/// and, per lane, Σ w·g² over it. With the fit b of these equations the start's residual
/// scale is Q(b) = Σ w·g² − 2·b·Σ w·g·l + bᵀ(Σ w·l·lᵀ)b ([`band_squares`]), so the start
/// needs no residual pass of its own. The cancellation leaves Q good to a few millionths of Σ w·g² (the
/// f32 sums' rounding); the scale is floored at 1% of the albedo, where Q is still
/// 3e-4 to 1e-3 of Σ w·g², so the scale is good to about 1% at the worst.
#[inline(always)]
pub fn band_eq_any<const FMA: bool>(outer: &[Products], d: [&[V]; 3], g: &[V], above: V, upto: V) -> (Sums, V) {
    threshold_eq::<FMA, BAND>(outer, d, g, above, upto)
}

/// The normal equations of 0/1 weights (`MODE`: [`ABOVE`] or [`BAND`]) and their extra
/// sum: Σ w·g for [`ABOVE`], Σ w·g² for [`BAND`].
///
/// With shared lights the count is the trace of Σ w·l·lᵀ (unit directions, 0/1 weights),
/// rounded: a count accumulator as well is an eleventh sum, and with eleven sums and the
/// three constants the compiler rotates the sums through the registers on every light
/// (twice the instructions).
#[inline(always)]
fn threshold_eq<const FMA: bool, const MODE: u8>(
    outer: &[Products],
    d: [&[V]; 3],
    g: &[V],
    above: V,
    upto: V,
) -> (Sums, V) {
    let w = Weights::Band { above, upto };
    let extra = |wg: F8, gv: F8, acc: F8| if MODE == BAND { wg.mad::<FMA>(gv, acc) } else { acc + wg };
    if outer.is_empty() {
        let k = g.len();
        let (xs, ys, zs) = (&d[0][..k], &d[1][..k], &d[2][..k]);
        let mut acc = NormalEq::new();
        let mut e = ZF;
        for j in 0..k {
            let gv = F8(g[j]);
            let wj = w.at(j, gv);
            acc.add::<FMA>(F8(xs[j]), F8(ys[j]), F8(zs[j]), gv, wj);
            e = extra(wj * gv, gv, e);
        }
        return (acc.out(), e.0);
    }
    #[cfg(target_arch = "x86_64")]
    if FMA {
        // SAFETY: as in `normal_eq_shared`.
        #[allow(unsafe_code)]
        return unsafe {
            let (sums, e) = shared_avx2::<MODE>(outer, g, g, above, upto);
            (with_trace_count(sums), e)
        };
    }
    let (a, b, e) = shared_portable::<FMA>(outer, g, w, |_, wg, gv, e| extra(wg, gv, e));
    (with_trace_count((a, b, Z)), e)
}

/// `sums` with the count of their 0/1 weights from Σ w·l·lᵀ with unit directions: its
/// trace, rounded.
#[inline(always)]
fn with_trace_count(sums: Sums) -> Sums {
    let (a, b, _) = sums;
    (a, b, trace_count(&a))
}

/// The count of 0/1 weights from their Σ w·l·lᵀ with unit directions: its trace, rounded.
#[inline(always)]
fn trace_count(a: &[V; 6]) -> V {
    let mut cnt = Z;
    for l in 0..L {
        cnt[l] = (a[0][l] + a[3][l] + a[5][l]).round();
    }
    cnt
}

/// Q(b) = Σ w·(g − b·l)² per lane from the weighted sums: `a` = Σ w·l·lᵀ (upper
/// triangle), `c` = Σ w·g·l and `g2` = Σ w·g², as Σ w·g² − 2·b·c + bᵀa·b. At an exact
/// fit bᵀa·b = b·c, but the fit is solved in f32 (`lane_fit::solve`): the whole
/// quadratic is Q at the b in hand. Never below 0 (see [`band_eq_any`]).
#[inline(always)]
pub fn band_squares(a: &[V; 6], c: &[V; 3], g2: V, b: &[D; 3]) -> V {
    let mut q = Z;
    for l in 0..L {
        let [x, y, z] = [b[0][l], b[1][l], b[2][l]];
        let h = |i: usize| f64::from(a[i][l]);
        let quad = h(0) * x * x + h(3) * y * y + h(5) * z * z + 2.0 * (h(1) * x * y + h(2) * x * z + h(4) * y * z);
        let bc = x * f64::from(c[0][l]) + y * f64::from(c[1][l]) + z * f64::from(c[2][l]);
        q[l] = (f64::from(g2[l]) - 2.0 * bc + quad).max(0.0) as f32;
    }
    q
}

/// Lane-wise accumulators of the weighted normal equations.
#[derive(Debug, Clone, Copy)]
pub(super) struct NormalEq {
    a: [F8; 6],
    b: [F8; 3],
    cnt: F8,
}

impl NormalEq {
    #[inline(always)]
    pub fn new() -> Self {
        Self {
            a: [ZF; 6],
            b: [ZF; 3],
            cnt: ZF,
        }
    }
    #[inline(always)]
    pub fn add<const FMA: bool>(&mut self, x: F8, y: F8, z: F8, g: F8, w: F8) {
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
    pub fn out(self) -> Sums {
        (vs(self.a), vs(self.b), self.cnt.0)
    }
}

/// How [`shared_avx2`] weighs a sample: by `w` (and counts the weights above 0), or 1
/// where `g > thr` (and `w` is not read; sums Σ w·g in place of the count), or 1 where
/// `thr < g ≤ upto` (sums Σ w·g² in place of the count). See [`threshold_eq`] for why the
/// threshold modes count nothing.
const PLANE: u8 = 0;
const ABOVE: u8 = 1;
const BAND: u8 = 2;

/// [`normal_eq_shared`] with explicit AVX2 vectors: the ten sums are named registers (on
/// the lane type the compiler splits some into 128-bit halves and keeps them on the
/// stack). `MODE`: [`PLANE`], [`ABOVE`] or [`BAND`], with the threshold modes' extra sum
/// (zero for [`PLANE`]) and their count left at zero.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline(never)]
fn shared_avx2<const MODE: u8>(outer: &[Products], g: &[V], w: &[V], thr: V, upto: V) -> (Sums, V) {
    use crate::ps::lanes::{from_lanes, lanes_of, to_lanes};
    use std::arch::x86_64::*;
    let z = _mm256_setzero_ps();
    let one = _mm256_set1_ps(1.0);
    let thr = from_lanes(thr);
    let upto = from_lanes(upto);
    let (mut xx, mut xy, mut xz, mut yy, mut yz, mut zz) = (z, z, z, z, z, z);
    let (mut bx, mut by, mut bz) = (z, z, z);
    // The count ([`PLANE`]), or the threshold modes' extra sum.
    let (mut cnt, mut extra) = (z, z);
    for ((c, &g), &w) in outer.iter().zip(g).zip(w) {
        let w = match MODE {
            ABOVE => _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(from_lanes(g), thr), one),
            // The darker-half start's weights (as `block::start_weight`): above the
            // floor and not above the mean.
            BAND => _mm256_andnot_ps(
                _mm256_cmp_ps::<_CMP_GT_OQ>(from_lanes(g), upto),
                _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(from_lanes(g), thr), one),
            ),
            _ => from_lanes(w),
        };
        let wg = _mm256_mul_ps(w, from_lanes(g));
        macro_rules! k {
            ($i:literal) => {
                from_lanes(c[$i].0)
            };
        }
        xx = _mm256_fmadd_ps(k!(0), w, xx);
        xy = _mm256_fmadd_ps(k!(1), w, xy);
        xz = _mm256_fmadd_ps(k!(2), w, xz);
        yy = _mm256_fmadd_ps(k!(3), w, yy);
        yz = _mm256_fmadd_ps(k!(4), w, yz);
        zz = _mm256_fmadd_ps(k!(5), w, zz);
        bx = _mm256_fmadd_ps(k!(6), wg, bx);
        by = _mm256_fmadd_ps(k!(7), wg, by);
        bz = _mm256_fmadd_ps(k!(8), wg, bz);
        match MODE {
            ABOVE => extra = _mm256_add_ps(extra, wg),
            BAND => extra = _mm256_fmadd_ps(wg, from_lanes(g), extra),
            _ => cnt = _mm256_add_ps(cnt, _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(w, z), one)),
        }
    }
    (
        (
            lanes_of([xx, xy, xz, yy, yz, zz]),
            lanes_of([bx, by, bz]),
            to_lanes(cnt),
        ),
        to_lanes(extra),
    )
}

#[cfg(test)]
mod tests {
    use crate::ps::lanes::normal_eq::*;
    use crate::ps::pixel::SCALE_FLOOR;
    use proptest::prelude::*;

    /// Per lane, the band's count and Q(b) at its fit, summed sample by sample in f64.
    fn direct(dirs: &[[f32; 3]], g: &[V], above: V, upto: V, b: &[D; 3]) -> (V, [f64; L]) {
        let mut cnt = Z;
        let mut q = [0.0; L];
        for (d, gv) in dirs.iter().zip(g) {
            for l in 0..L {
                if gv[l] > above[l] && gv[l] <= upto[l] {
                    cnt[l] += 1.0;
                    let r = f64::from(gv[l]) - (0..3).map(|a| b[a][l] * f64::from(d[a])).sum::<f64>();
                    q[l] += r * r;
                }
            }
        }
        (cnt, q)
    }

    proptest! {
        /// The band's count (a rounded trace) matches a count taken sample by sample, and
        /// the scale from its squares at the fit (Σ w·g² − 2·b·c + bᵀA·b) matches the one from a sum
        /// of squares taken sample by sample to 1%, in the portable build and in the AVX2
        /// one.
        #[test]
        fn the_band_count_and_squares_follow_from_its_sums(
            lights in proptest::collection::vec((-1.0f32..1.0, -1.0f32..1.0, 0.1f32..1.0), 3..100),
            grey in proptest::collection::vec(proptest::collection::vec(0.0f32..1.0, L), 100),
            above in 0.0f32..0.3,
            width in 0.2f32..1.0,
        ) {
            let dirs: Vec<[f32; 3]> = lights
                .iter()
                .map(|&(x, y, z)| {
                    let n = (x * x + y * y + z * z).sqrt();
                    [x / n, y / n, z / n]
                })
                .collect();
            let outer: Vec<Products> = dirs
                .iter()
                .map(|&[x, y, z]| [x * x, x * y, x * z, y * y, y * z, z * z, x, y, z].map(Splat::new))
                .collect();
            let g: Vec<V> = grey[..dirs.len()].iter().map(|v| std::array::from_fn(|l| v[l])).collect();
            let (above, upto) = ([above; L], [above + width; L]);
            let mut builds = vec![false];
            if crate::cpu::avx2_available() {
                builds.push(true);
            }
            for fma in builds {
                let ((a, c, cnt), g2) = if fma {
                    band_eq_any::<true>(&outer, [&[], &[], &[]], &g, above, upto)
                } else {
                    band_eq_any::<false>(&outer, [&[], &[], &[]], &g, above, upto)
                };
                let fit = crate::ps::lanes::fit::solve(&a, &c);
                let q = band_squares(&a, &c, g2, &fit.b);
                let (want_cnt, want_q) = direct(&dirs, &g, above, upto, &fit.b);
                for l in 0..L {
                    prop_assert_eq!(cnt[l], want_cnt[l], "lane {} count (fma {})", l, fma);
                    if fit.ok[l] && cnt[l] > 0.0 {
                        // What the start takes from Q: the scale, floored at 1% of the
                        // albedo (`block::irls::tukey_scale`). Q itself is off by the f32
                        // sums' rounding times the fit's size, which for an ill-posed band
                        // (near-parallel lights) is far above its few millionths of Σ w·g²,
                        // but the floor grows with the fit.
                        let rho = (0..3).map(|a| fit.b[a][l] * fit.b[a][l]).sum::<f64>().sqrt();
                        let n = f64::from(cnt[l]);
                        let floor = f64::from(SCALE_FLOOR) * rho;
                        let got = (f64::from(q[l]) / n).sqrt().max(floor);
                        let want = (want_q[l] / n).sqrt().max(floor);
                        prop_assert!((got - want).abs() <= 0.01 * want + 1e-9, "lane {l}: scale {got} vs {want} (Q {} vs {})", q[l], want_q[l]);
                    }
                }
            }
        }
    }
}
