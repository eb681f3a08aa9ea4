//! The finish of a full RGB block of `ls` in explicit AVX2 vectors: the normal, albedo
//! and confidence from the block's [`Sums`].
//!
//! On the lane type, inside the large kernel function, the finish cost about 500
//! instructions a block: the compiler split some of its vectors into 128-bit halves,
//! kept the sums and the products on the stack, and broadcast every constant of LᵀL
//! for each block. At 32 lights that was more than a third of `ls`'s instructions. The
//! arithmetic is [`crate::ps::lanes::ls::finish`]'s, operation for operation, so the two give the same
//! bits (`tests::avx2_matches_the_lane_type`).

use crate::ps::lanes::ls::{behind_avx2, behind_avx512, clipped, LsLights, Sums};
use crate::ps::lanes::{from_lanes, to_lanes, Splat, L, V};
use crate::ps::row_out::{LaneValues, RowOut};
use std::arch::x86_64::*;

/// The finish's constants, stored pre-broadcast (see [`Splat`]) so that every
/// multiply-add reads its constant as a memory operand.
#[derive(Debug, Clone)]
pub(super) struct FinishConsts {
    luma: [Splat; 3],
    m: [Splat; 6],
    m_inv: [Splat; 6],
    axis: [Splat; 3],
    min_cos: Splat,
    /// 1/k, and the confidence's cap for few lights, min(k/6, 1).
    inv_k: Splat,
    coverage: Splat,
}

impl FinishConsts {
    pub(super) fn new(luma: [f32; 3], m: [f32; 6], m_inv: [f32; 6], axis: [f32; 3], min_cos: f32, k: usize) -> Self {
        Self {
            inv_k: Splat::new(1.0 / k as f32),
            coverage: Splat::new((k as f32 / 6.0).min(1.0)),
            luma: luma.map(Splat::new),
            m: m.map(Splat::new),
            m_inv: m_inv.map(Splat::new),
            axis: axis.map(Splat::new),
            min_cos: Splat::new(min_cos),
        }
    }
}

/// `a·x + b·y + c·z` in the order of [`crate::ps::lanes::dot3`].
#[target_feature(enable = "avx2,fma")]
#[inline]
fn dot3(a: [__m256; 3], x: __m256, y: __m256, z: __m256) -> __m256 {
    _mm256_fmadd_ps(a[2], z, _mm256_fmadd_ps(a[1], y, _mm256_mul_ps(a[0], x)))
}

/// A pre-broadcast constant as a vector.
#[inline(always)]
fn k(s: &Splat) -> __m256 {
    from_lanes(s.0)
}

/// `vᵀMv` for the packed symmetric `m`, as [`crate::ps::lanes::ls::quad`].
#[target_feature(enable = "avx2,fma")]
#[inline]
fn quad(m: &[Splat; 6], v: [__m256; 3]) -> __m256 {
    let [x, y, z] = v;
    let diag = dot3(
        [k(&m[0]), k(&m[3]), k(&m[5])],
        _mm256_mul_ps(x, x),
        _mm256_mul_ps(y, y),
        _mm256_mul_ps(z, z),
    );
    let off = dot3(
        [k(&m[1]), k(&m[2]), k(&m[4])],
        _mm256_mul_ps(x, y),
        _mm256_mul_ps(x, z),
        _mm256_mul_ps(y, z),
    );
    _mm256_fmadd_ps(off, _mm256_set1_ps(2.0), diag)
}

/// The least of eight lanes.
#[target_feature(enable = "avx2,fma")]
#[inline]
fn least(v: __m256) -> f32 {
    let m = _mm_min_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
    let m = _mm_min_ps(m, _mm_movehl_ps(m, m));
    let m = _mm_min_ss(m, _mm_shuffle_ps::<0b01>(m, m));
    _mm_cvtss_f32(m)
}

macro_rules! block_finish {
    ($name:ident, $features:literal, $behind:ident) => {
        /// [`crate::ps::lanes::ls::finish`] of the full RGB block `p0` (eight pixels, every frame with
        /// three channels), into column `col0 + p0` of `out` where `want`.
        #[target_feature(enable = $features)]
        #[inline(never)]
        pub(super) fn $name(
            srcs: &[(&[u16], usize)],
            ll: &LsLights,
            p0: usize,
            sums: &Sums,
            want: u32,
            col0: usize,
            out: &mut RowOut<'_>,
        ) {
            let f = &ll.fin;
            let s = |i: usize| from_lanes(sums[i]);
            let (rx, ry, rz, gx, gy, gz, bx, by, bz) = (s(0), s(1), s(2), s(3), s(4), s(5), s(6), s(7), s(8));
            let (g2, gmax) = (s(9), s(10));
            let z = _mm256_setzero_ps();
            let one = _mm256_set1_ps(1.0);
            let luma = [k(&f.luma[0]), k(&f.luma[1]), k(&f.luma[2])];
            let gl = [
                dot3(luma, rx, gx, bx),
                dot3(luma, ry, gy, by),
                dot3(luma, rz, gz, bz),
            ];
            let mi = &f.m_inv;
            let mut pb = [
                dot3([k(&mi[0]), k(&mi[1]), k(&mi[2])], gl[0], gl[1], gl[2]),
                dot3([k(&mi[1]), k(&mi[3]), k(&mi[4])], gl[0], gl[1], gl[2]),
                dot3([k(&mi[2]), k(&mi[4]), k(&mi[5])], gl[0], gl[1], gl[2]),
            ];
            if _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(gmax, one)) != 0 {
                let c = clipped::<true>(srcs, ll, p0, L);
                for a in 0..3 {
                    pb[a] = _mm256_sub_ps(pb[a], from_lanes(c[a].0));
                }
            }
            let rho2 = dot3(pb, pb[0], pb[1], pb[2]);
            let r = _mm256_sqrt_ps(rho2);
            // Good where Σ g² > 0 and 0 < r < ∞ (NaN fails every test); then 1/r > 0.
            let finite = _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_GT_OQ>(_mm256_set1_ps(f32::INFINITY), r),
                _mm256_div_ps(one, r),
            );
            let good = _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_GT_OQ>(g2, z),
                _mm256_cmp_ps::<_CMP_GT_OQ>(r, z),
            );
            let ir = _mm256_and_ps(good, finite);
            let ok = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(ir, z)).cast_unsigned();
            let nv = [
                _mm256_mul_ps(pb[0], ir),
                _mm256_mul_ps(pb[1], ir),
                _mm256_mul_ps(pb[2], ir),
            ];
            let mut num = [dot3(nv, rx, ry, rz), dot3(nv, gx, gy, gz), dot3(nv, bx, by, bz)];
            let mut den = quad(&f.m, nv);
            let res2 = _mm256_max_ps(_mm256_sub_ps(g2, quad(&f.m, pb)), z);
            let ax = [k(&f.axis[0]), k(&f.axis[1]), k(&f.axis[2])];
            let facing = dot3(ax, nv[0], nv[1], nv[2]);
            let min_cos = k(&f.min_cos);
            let below = _mm256_cmp_ps::<_CMP_GT_OQ>(min_cos, facing);
            let live = ok & _mm256_movemask_ps(below).cast_unsigned();
            if live != 0 {
                // The least `facing` of the live lanes (the others read as 1).
                let live_facing = _mm256_blendv_ps(
                    one,
                    facing,
                    _mm256_and_ps(below, _mm256_cmp_ps::<_CMP_GT_OQ>(ir, z)),
                );
                let lights = ll.wide_of(least(live_facing));
                let [cr, cg, cb, cd] = $behind(
                    srcs,
                    lights,
                    p0,
                    [to_lanes(nv[0]), to_lanes(nv[1]), to_lanes(nv[2])],
                    live,
                );
                den = _mm256_sub_ps(den, from_lanes(cd));
                num = [
                    _mm256_sub_ps(num[0], from_lanes(cr)),
                    _mm256_sub_ps(num[1], from_lanes(cg)),
                    _mm256_sub_ps(num[2], from_lanes(cb)),
                ];
            }
            let tiny = _mm256_set1_ps(1e-12);
            let solid = _mm256_cmp_ps::<_CMP_GT_OQ>(den, tiny);
            let inv_den = _mm256_and_ps(solid, _mm256_div_ps(one, den));
            let albedo = [
                _mm256_max_ps(_mm256_mul_ps(num[0], inv_den), z),
                _mm256_max_ps(_mm256_mul_ps(num[1], inv_den), z),
                _mm256_max_ps(_mm256_mul_ps(num[2], inv_den), z),
            ];
            let n = ll.len();
            let rel_rms = _mm256_mul_ps(_mm256_sqrt_ps(_mm256_mul_ps(res2, k(&f.inv_k))), ir);
            let conf = _mm256_mul_ps(
                _mm256_min_ps(
                    _mm256_max_ps(_mm256_sub_ps(one, _mm256_mul_ps(rel_rms, _mm256_set1_ps(5.0))), z),
                    one,
                ),
                k(&f.coverage),
            );
            let inliers = n.min(usize::from(u16::MAX)) as u16;
            let kept = if n >= 3 {
                want & ok & _mm256_movemask_ps(solid).cast_unsigned()
            } else {
                0
            };
            let t = to_lanes;
            let normal: [V; 3] = [t(nv[0]), t(nv[1]), t(nv[2])];
            let albedo: [V; 3] = [t(albedo[0]), t(albedo[1]), t(albedo[2])];
            let (conf, inliers) = (t(conf), [inliers; L]);
            let values = LaneValues {
                normal: &normal,
                albedo: &albedo,
                conf: &conf,
                inliers: &inliers,
            };
            out.put_block::<true>(col0 + p0, kept, L, values);
        }
    };
}

block_finish!(finish_avx2, "avx2,fma", behind_avx2);
block_finish!(finish_avx512, "avx2,fma,avx512f,avx512vl", behind_avx512);

#[cfg(test)]
mod tests {
    use crate::ps::lanes::ls::finish_avx2::finish_avx2;
    use crate::ps::lanes::ls::{finish, sums, BlockAt, LsLights, Sums};
    use crate::ps::light_rows;
    use crate::ps::row_out::RowOut;
    use crate::ps::solve::pseudo_inverse;
    use crate::sim::synth;
    use crate::stack::Stack;

    type Px = ([f32; 3], [f32; 3], f32, bool);

    /// Every pixel's normal, albedo, confidence and mask, the blocks finished by `f` from
    /// the lane type's sums.
    fn finished(
        stack: &Stack,
        ll: &LsLights,
        frames: &[usize],
        f: impl Fn(&[(&[u16], usize)], usize, &Sums, &mut RowOut<'_>),
    ) -> Vec<Px> {
        let w = stack.width;
        let mut all = Vec::new();
        for y in 0..stack.height {
            let srcs: Vec<(&[u16], usize)> = frames
                .iter()
                .map(|&f| (&stack.frames[f].image.data[y * w * 3..(y + 1) * w * 3], 3))
                .collect();
            let (mut n, mut a, mut m) = (vec![[0.0; 3]; w], vec![[0.0; 3]; w], vec![false; w]);
            let (mut c, mut i) = (vec![0.0; w], vec![0u16; w]);
            let mut out = RowOut::new(&mut n, &mut a, &mut m, &mut c, &mut i);
            for p0 in (0..w).step_by(8) {
                let s = sums::<true>(&srcs, &ll.consts, p0, 8);
                f(&srcs, p0, &s, &mut out);
            }
            all.extend((0..w).map(|x| (n[x], a[x], c[x], m[x])));
        }
        all
    }

    /// The explicit-vector finish gives the lane type's bits, on a dome scene with
    /// shadows, speculars, rim blocks whose lights may be behind the surface, and
    /// (with the lights taken 2.5 times dimmer) greys that clip above 1.
    #[test]
    fn avx2_matches_the_lane_type() {
        if !(is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")) {
            eprintln!("no AVX2 + FMA here: nothing to compare");
            return;
        }
        let (stack, lights) = synth::stack(64, 64, 20, 5).unwrap();
        let mut rows = light_rows(&stack, &lights).unwrap();
        let p = pseudo_inverse(&rows.dir).unwrap();
        let pinv: Vec<[f32; 3]> = (0..rows.len()).map(|j| [p.x[j], p.y[j], p.z[j]]).collect();
        for dim in [1.0f32, 2.5] {
            for inv in &mut rows.inv_rgb {
                *inv = inv.map(|v| v * dim);
            }
            let ll = LsLights::new(&rows, &pinv);
            let lane = finished(&stack, &ll, &rows.frame, |srcs, p0, s, out| {
                let at = BlockAt {
                    p0,
                    lanes: 8,
                    want: 0xff,
                    col: p0,
                };
                finish::<true>(srcs, &ll, at, s, out)
            });
            // SAFETY: AVX2 and FMA were checked above.
            #[allow(unsafe_code)]
            let avx2 = finished(&stack, &ll, &rows.frame, |srcs, p0, s, out| unsafe {
                finish_avx2(srcs, &ll, p0, s, 0xff, 0, out)
            });
            let kept = lane.iter().filter(|v| v.3).count();
            assert!(kept > 3000, "only {kept} pixels solved");
            let bits = |v: &Px| (v.0.map(f32::to_bits), v.1.map(f32::to_bits), v.2.to_bits(), v.3);
            for (x, (a, b)) in lane.iter().zip(&avx2).enumerate() {
                assert_eq!(bits(a), bits(b), "dim {dim}, pixel {x}: {a:?} vs {b:?}");
            }
        }
    }
}
