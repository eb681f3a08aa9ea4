//! The robust solver's gather of one full RGB block with explicit AVX2 vectors.
//!
//! The gather turns each light's eight interleaved u16 RGB samples into the tile's f32
//! planes (RGB over the light's intensity, and the BT.601 grey, which is −1 where a
//! channel is clipped: see [`crate::ps::lanes::block`]) and sums the least-squares projection on
//! the way. Written on the lane type, each light cost about
//! a hundred instructions: the light's constants looked up through the stack's frames,
//! bounds checks, the zeroing of a padding buffer for partial blocks and the projection
//! sums spilled to the stack. Here the per-light constants sit in one array, the frames'
//! samples in another, and the four sums stay in registers.

use crate::ps::lanes::{Splat, V};
use crate::ps::lights::LightRows;
use crate::ps::pixel::kernel::LUMA;
use crate::stack::Stack;

/// Per light, what the gather reads: the frame's samples and its constants.
#[derive(Debug, Clone)]
pub struct GatherLights<'a> {
    pub data: Vec<&'a [u16]>,
    /// The length of the shortest of `data` (see [`crate::ps::lanes::check_block`]).
    pub shortest: usize,
    /// `1/e_c` (3), `LUMA_c/e_c` (3) and the pseudo-inverse row (3; zero without one).
    pub consts: Vec<[Splat; 9]>,
    /// Every frame has three channels (the case [`gather_block_avx2`] handles).
    pub rgb: bool,
}

impl<'a> GatherLights<'a> {
    pub fn new(stack: &'a Stack, rows: &LightRows, pinv: Option<&[[f32; 3]]>) -> Self {
        let data: Vec<&[u16]> = rows
            .frame
            .iter()
            .map(|&f| stack.frames[f].image.data.as_slice())
            .collect();
        let shortest = crate::ps::lanes::shortest(data.iter().copied());
        let rgb = rows.frame.iter().all(|&f| stack.frames[f].image.channels == 3);
        let consts = rows
            .inv_rgb
            .iter()
            .enumerate()
            .map(|(j, inv)| {
                let p = pinv.map_or([0.0; 3], |p| p[j]);
                [
                    inv[0],
                    inv[1],
                    inv[2],
                    LUMA[0] * inv[0],
                    LUMA[1] * inv[1],
                    LUMA[2] * inv[2],
                    p[0],
                    p[1],
                    p[2],
                ]
                .map(Splat::new)
            })
            .collect();
        Self {
            data,
            shortest,
            consts,
            rgb,
        }
    }
}

/// One block's planes in a tile, `[light]` each.
#[derive(Debug)]
pub struct BlockPlanes<'t> {
    pub grey: &'t mut [V],
    pub rgb: [&'t mut [V]; 3],
}

/// What the gather sums over a block: the projection and the least stored grey (−1 when
/// some sample is clipped: no count of the usable samples is needed), per lane.
#[derive(Debug, Clone, Copy)]
pub struct BlockSums {
    pub proj: [V; 3],
    pub gmin: V,
}

/// One full RGB block of the gather, stamped out per instruction set. `at` is the
/// block's first sample in every frame; `ahead` samples further on are fetched for a
/// later tile. The arithmetic is the lane-type gather's, operation for operation.
macro_rules! gather_block {
    ($name:ident, $features:literal) => {
        /// One full RGB block of the gather (see the macro `gather_block!` above).
        ///
        /// # Safety
        /// The CPU must support the features it is compiled for.
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        #[inline(never)]
        pub fn $name(gl: &GatherLights<'_>, at: usize, ahead: usize, clip: f32, out: BlockPlanes<'_>) -> BlockSums {
            use crate::ps::lanes::{check_block, from_lanes, lanes_of, prefetch, rgb_avx2, rgb_block_unchecked, to_lanes};
            use std::arch::x86_64::*;
            let z = _mm256_setzero_ps();
            let clipv = _mm256_set1_ps(clip);
            let unusable = _mm256_set1_ps(-1.0);
            let (mut p0, mut p1, mut p2) = (z, z, z);
            let mut gm = _mm256_set1_ps(f32::INFINITY);
            let BlockPlanes {
                grey,
                rgb: [rr, gg, bb],
            } = out;
            check_block(at, gl.shortest);
            let planes = grey.iter_mut().zip(rr.iter_mut()).zip(gg.iter_mut()).zip(bb.iter_mut());
            for ((s, c), (((grey, r), g), b)) in gl.data.iter().zip(&gl.consts).zip(planes) {
                prefetch(s, at + ahead);
                // No call may sit in this loop, not even a cold panic (see
                // `lanes::rgb_block_unchecked`).
                // SAFETY: the block ends within the shortest frame (checked above).
                #[allow(unsafe_code)]
                let block = unsafe { rgb_block_unchecked(s, at) };
                let [xr, xg, xb] = rgb_avx2(block);
                macro_rules! k {
                    ($i:literal) => {
                        from_lanes(c[$i].0)
                    };
                }
                *r = to_lanes(_mm256_mul_ps(xr, k!(0)));
                *g = to_lanes(_mm256_mul_ps(xg, k!(1)));
                *b = to_lanes(_mm256_mul_ps(xb, k!(2)));
                let gv = _mm256_fmadd_ps(k!(5), xb, _mm256_fmadd_ps(k!(4), xg, _mm256_mul_ps(k!(3), xr)));
                let top = _mm256_max_ps(_mm256_max_ps(xr, xg), xb);
                let ok = _mm256_cmp_ps::<_CMP_LT_OQ>(top, clipv);
                let marked = _mm256_blendv_ps(unusable, gv, ok);
                *grey = to_lanes(marked);
                p0 = _mm256_fmadd_ps(k!(6), gv, p0);
                p1 = _mm256_fmadd_ps(k!(7), gv, p1);
                p2 = _mm256_fmadd_ps(k!(8), gv, p2);
                gm = _mm256_min_ps(gm, marked);
            }
            BlockSums {
                proj: lanes_of([p0, p1, p2]),
                gmin: to_lanes(gm),
            }
        }
    };
}

gather_block!(gather_block_avx2, "avx2,fma");
gather_block!(gather_block_avx512, "avx2,fma,avx512f,avx512vl");
