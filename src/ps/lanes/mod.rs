//! The vector engine: eight pixels in the lanes of one vector. This file holds the lane
//! type every lane-wise solver is written in: each operation is a fixed 8-element loop
//! that the compiler turns into one vector instruction (one AVX2 register, or two SSE
//! ones), so kernels read as scalar formulas on whole lanes and stay free of `unsafe`
//! intrinsics. The solvers are [`block`] (a tile of both methods) and [`ls`] (`ls` in one
//! pass), built from [`gather`], [`normal_eq`], [`passes`] and [`fit`].

pub(crate) mod block;
pub(crate) mod fit;
pub(crate) mod gather;
pub(crate) mod ls;
pub(crate) mod normal_eq;
pub(crate) mod passes;

/// Pixels per lane block: eight f32 fill one AVX2 register.
pub const L: usize = 8;

pub type V = [f32; L];
pub const Z: V = [0.0; L];

/// Eight f32 lanes. Every operation is a fixed 8-element loop the compiler turns into one
/// vector instruction (one AVX2 register, or two SSE ones), so the kernels below read
/// as scalar formulas on whole lanes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct F8(pub V);

impl F8 {
    #[inline(always)]
    pub fn splat(v: f32) -> Self {
        Self([v; L])
    }
    #[inline(always)]
    pub fn zip(self, o: Self, f: impl Fn(f32, f32) -> f32) -> Self {
        let mut r = [0.0; L];
        for l in 0..L {
            r[l] = f(self.0[l], o.0[l]);
        }
        Self(r)
    }
    /// `self * b + c`, fused when `FMA`.
    #[inline(always)]
    pub fn mad<const FMA: bool>(self, b: Self, c: Self) -> Self {
        let mut r = [0.0; L];
        for l in 0..L {
            r[l] = mad::<FMA>(self.0[l], b.0[l], c.0[l]);
        }
        Self(r)
    }
    #[inline(always)]
    pub fn max(self, o: Self) -> Self {
        self.zip(o, |a, b| if a > b { a } else { b })
    }
    #[inline(always)]
    pub fn min(self, o: Self) -> Self {
        self.zip(o, |a, b| if a < b { a } else { b })
    }
    #[inline(always)]
    pub fn sqrt(self) -> Self {
        self.zip(self, |a, _| a.sqrt())
    }
    #[inline(always)]
    pub fn abs(self) -> Self {
        let mut r = [0.0; L];
        for l in 0..L {
            r[l] = self.0[l].abs();
        }
        Self(r)
    }
    /// Lane-wise `if self > o { a } else { b }`.
    #[inline(always)]
    pub fn gt_select(self, o: Self, a: Self, b: Self) -> Self {
        let mut r = [0.0; L];
        for l in 0..L {
            r[l] = if self.0[l] > o.0[l] { a.0[l] } else { b.0[l] };
        }
        Self(r)
    }
    /// Lane-wise `if self >= o { a } else { b }`.
    #[inline(always)]
    pub fn ge_select(self, o: Self, a: Self, b: Self) -> Self {
        let mut r = [0.0; L];
        for l in 0..L {
            r[l] = if self.0[l] >= o.0[l] { a.0[l] } else { b.0[l] };
        }
        Self(r)
    }
}

/// Bit `l` set where `flags[l]` (at most [`L`] flags). A full block's eight flags are
/// read as one word: each `bool` byte is 0 or 1, and the multiply moves byte `l`'s low
/// bit to bit `56 + l` with no two partial products on one bit (so no carries); the
/// loop over the bytes was a load, a shift and an `or` per lane.
#[inline(always)]
pub fn lane_bits(flags: &[bool]) -> u32 {
    if let Ok(full) = <&[bool; L]>::try_from(flags) {
        let word = u64::from_le_bytes(full.map(u8::from));
        (word.wrapping_mul(0x0102_0408_1020_4080) >> 56) as u32
    } else {
        let mut m = 0u32;
        for (l, &f) in flags.iter().enumerate().take(L) {
            m |= u32::from(f) << l;
        }
        m
    }
}

/// Bit `l` set where `a > b` in lane `l` (false for NaN), so that lane tests combine
/// with `&` on one integer. On x86-64 two SSE compares and their sign masks (baseline
/// instructions, so the portable kernels have them too): the compiler made the loop a
/// compare, a flag and a shift per lane, 25 instructions.
#[inline(always)]
pub fn gt_bits(a: F8, b: F8) -> u32 {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{__m128, _mm_cmpgt_ps, _mm_movemask_ps};
        // SAFETY: `[f32; 8]` and two `__m128` have the same size, and every bit pattern
        // is valid for both; SSE is part of the x86-64 baseline, so every x86-64 CPU
        // runs the two intrinsics.
        #[allow(unsafe_code)]
        let (lo, hi) = unsafe {
            let a = std::mem::transmute::<V, [__m128; 2]>(a.0);
            let b = std::mem::transmute::<V, [__m128; 2]>(b.0);
            (
                _mm_movemask_ps(_mm_cmpgt_ps(a[0], b[0])),
                _mm_movemask_ps(_mm_cmpgt_ps(a[1], b[1])),
            )
        };
        (lo | hi << 4).cast_unsigned()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let mut m = 0u32;
        for l in 0..L {
            m |= u32::from(a.0[l] > b.0[l]) << l;
        }
        m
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

impl std::ops::Div for F8 {
    type Output = Self;
    #[inline(always)]
    fn div(self, o: Self) -> Self {
        self.zip(o, |a, b| a / b)
    }
}

/// `x·a + y·b + z·c` lane-wise.
#[inline(always)]
pub fn dot3<const FMA: bool>(a: [F8; 3], x: F8, y: F8, z: F8) -> F8 {
    a[2].mad::<FMA>(z, a[1].mad::<FMA>(y, a[0] * x))
}

pub const ZF: F8 = F8(Z);

/// Eight copies of one per-light constant, aligned, so that the explicit-vector loops
/// take it straight from memory as an operand: a broadcast per constant, light and
/// block was a fifth of a loop's instructions.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(32))]
pub struct Splat(pub V);

impl Splat {
    pub fn new(v: f32) -> Self {
        Self([v; L])
    }
}

/// Lanes of `N` values as [`F8`]s. These loops stand in for array `map`s, which in the
/// large kernel functions the compiler sometimes leaves out of line: a call in a pass
/// over the lights clobbers every vector register, and which `map`s it keeps inline
/// changes with unrelated code.
#[inline(always)]
pub fn f8s<const N: usize>(v: [V; N]) -> [F8; N] {
    let mut out = [ZF; N];
    for i in 0..N {
        out[i] = F8(v[i]);
    }
    out
}

/// [`F8`]s as plain lanes (see [`f8s`]).
#[inline(always)]
pub fn vs<const N: usize>(v: [F8; N]) -> [V; N] {
    let mut out = [Z; N];
    for i in 0..N {
        out[i] = v[i].0;
    }
    out
}

/// Every constant of `c` in all lanes (see [`f8s`]).
#[inline(always)]
pub fn splats<const N: usize>(c: [f32; N]) -> [F8; N] {
    let mut out = [ZF; N];
    for i in 0..N {
        out[i] = F8::splat(c[i]);
    }
    out
}

pub const ONE: F8 = F8([1.0; L]);

#[inline(always)]
pub fn mad<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// The 24 interleaved RGB samples of the block of eight pixels that starts at sample
/// `at`, or `None` past the end.
#[inline(always)]
pub fn rgb_block(s: &[u16], at: usize) -> Option<&[u16; 3 * L]> {
    s.get(at..at + 3 * L).and_then(|b| b.try_into().ok())
}

/// [`rgb_block`] with no check, for the explicit-vector loops over every light's frame:
/// they check the block once against the shortest frame ([`shortest`]) before the loop.
/// A check per light was an eighth of the gather's instructions, and a panic inside the
/// loop, cold or not, is a call that clobbers every vector register (and a second path
/// through the loop, e.g. a `continue` past the end, made the register allocator move
/// every accumulator from register to register on each light: a fifth more
/// instructions in `ls`).
///
/// # Safety
/// `at + 3 * L <= s.len()`.
#[inline(always)]
#[allow(unsafe_code)]
pub unsafe fn rgb_block_unchecked(s: &[u16], at: usize) -> &[u16; 3 * L] {
    debug_assert!(at + 3 * L <= s.len());
    // SAFETY: the caller guarantees that the 24 samples from `at` are in `s`, and
    // `[u16; 24]` has the alignment of `u16`.
    unsafe { &*s.as_ptr().add(at).cast::<[u16; 3 * L]>() }
}

/// The length of the shortest of some frames' samples (0 for none): a block that ends
/// within it is in every one of them.
pub fn shortest<'a>(frames: impl IntoIterator<Item = &'a [u16]>) -> usize {
    frames.into_iter().map(<[u16]>::len).min().unwrap_or(0)
}

/// Panics unless the block of 24 samples at `at` ends within `shortest`: the one check
/// of an explicit-vector loop over the lights, made before the loop.
#[inline(always)]
pub fn check_block(at: usize, shortest: usize) {
    assert!(
        at.checked_add(3 * L).is_some_and(|end| end <= shortest),
        "block at sample {at} is past the end of a frame ({shortest} samples)"
    );
}

/// Eight pixels of one frame as three lanes of f32 samples (R, G, B): `src` holds the
/// pixels' interleaved samples (`channels` per pixel, 1 or 3), `lanes` of them real and
/// the rest read as zero. `SIMD` (the AVX2 kernels) de-interleaves a full block of RGB
/// with blends and byte shuffles; the compiler's own code for it inserts one sample at a
/// time, which costs more than the whole solve around it.
#[inline(always)]
pub fn load_rgb<const SIMD: bool>(src: &[u16], channels: usize, lanes: usize) -> [F8; 3] {
    if channels == 3 {
        let mut pad = [0u16; 3 * L];
        let s: &[u16; 3 * L] = match src.get(..3 * L).filter(|_| lanes == L) {
            Some(s) => s.try_into().expect("3L samples"),
            None => {
                pad[..3 * lanes].copy_from_slice(&src[..3 * lanes]);
                &pad
            }
        };
        #[cfg(target_arch = "x86_64")]
        if SIMD {
            return deinterleave_avx2(s);
        }
        let mut out = [Z; 3];
        for l in 0..L {
            out[0][l] = f32::from(s[3 * l]);
            out[1][l] = f32::from(s[3 * l + 1]);
            out[2][l] = f32::from(s[3 * l + 2]);
        }
        f8s(out)
    } else {
        let mut g = Z;
        for (o, &v) in g.iter_mut().zip(&src[..lanes]) {
            *o = f32::from(v);
        }
        [F8(g); 3]
    }
}

/// Byte-shuffle masks that put channel `c`'s eight samples in order once the three
/// 8-sample registers are blended so that sample `l` of channel `c` sits in the word
/// `(3l + c) mod 8` (every word holds exactly one of them).
#[cfg(target_arch = "x86_64")]
const fn order_mask(c: usize) -> [u8; 16] {
    let mut m = [0u8; 16];
    let mut l = 0;
    while l < L {
        let word = ((3 * l + c) % L) as u8;
        m[2 * l] = 2 * word;
        m[2 * l + 1] = 2 * word + 1;
        l += 1;
    }
    m
}

/// Words of register `r` (0, 1, 2: samples 0–7, 8–15, 16–23) that hold channel `c`, as
/// a blend mask.
#[cfg(target_arch = "x86_64")]
const fn blend_mask(c: usize, r: usize) -> i32 {
    let mut m = 0;
    let mut l = 0;
    while l < L {
        let i = 3 * l + c;
        if i / L == r {
            m |= 1 << (i % L);
        }
        l += 1;
    }
    m
}

/// Channel `c`'s eight samples of a 24-sample RGB block, in order, as u16 words.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
#[allow(unsafe_code)]
fn channel_words(r: [std::arch::x86_64::__m128i; 3], c: usize) -> std::arch::x86_64::__m128i {
    use std::arch::x86_64::*;
    const MASKS: [[u8; 16]; 3] = [order_mask(0), order_mask(1), order_mask(2)];
    // SAFETY: reads the 16 bytes of one `MASKS` row (unaligned load).
    let mask = unsafe { _mm_loadu_si128(MASKS[c].as_ptr().cast::<__m128i>()) };
    let x = match c {
        0 => _mm_blend_epi16::<{ blend_mask(0, 2) }>(_mm_blend_epi16::<{ blend_mask(0, 1) }>(r[0], r[1]), r[2]),
        1 => _mm_blend_epi16::<{ blend_mask(1, 2) }>(_mm_blend_epi16::<{ blend_mask(1, 1) }>(r[0], r[1]), r[2]),
        _ => _mm_blend_epi16::<{ blend_mask(2, 2) }>(_mm_blend_epi16::<{ blend_mask(2, 1) }>(r[0], r[1]), r[2]),
    };
    _mm_shuffle_epi8(x, mask)
}

/// Eight u16 words as eight f32.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn widen(w: std::arch::x86_64::__m128i) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    _mm256_cvtepi32_ps(_mm256_cvtepu16_epi32(w))
}

/// A 24-sample RGB block as three vectors of eight f32 (R, G, B).
///
/// # Safety
/// Callers outside AVX2 code must have checked that the CPU has AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
#[allow(unsafe_code)]
pub fn rgb_avx2(s: &[u16; 3 * L]) -> [std::arch::x86_64::__m256; 3] {
    use std::arch::x86_64::*;
    let p = s.as_ptr().cast::<__m128i>();
    // SAFETY: the three unaligned loads read exactly the 48 bytes of `s`.
    let r = unsafe { [_mm_loadu_si128(p), _mm_loadu_si128(p.add(1)), _mm_loadu_si128(p.add(2))] };
    // Written out, not with an array `map`: the closure is not always inlined, and a
    // call in the solvers' loops clobbers every vector register.
    [
        widen(channel_words(r, 0)),
        widen(channel_words(r, 1)),
        widen(channel_words(r, 2)),
    ]
}

/// [`rgb_avx2`] as lanes.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
#[allow(unsafe_code)]
fn deinterleave_avx2(s: &[u16; 3 * L]) -> [F8; 3] {
    // SAFETY: only the AVX2 kernels (`SIMD`, compiled inside `block::run_avx2`, which
    // runs after a run-time AVX2 + FMA check) get here.
    let v = unsafe { rgb_avx2(s) };
    f8s(lanes_of(v))
}

/// An AVX vector as lanes.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
#[allow(unsafe_code)]
pub fn to_lanes(x: std::arch::x86_64::__m256) -> V {
    // SAFETY: `__m256` and `[f32; 8]` have the same size, and every bit pattern is a
    // valid f32.
    unsafe { std::mem::transmute::<std::arch::x86_64::__m256, V>(x) }
}

/// AVX vectors as lanes (see [`f8s`]).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub fn lanes_of<const N: usize>(x: [std::arch::x86_64::__m256; N]) -> [V; N] {
    let mut out = [Z; N];
    for i in 0..N {
        out[i] = to_lanes(x[i]);
    }
    out
}

/// Lanes as an AVX vector.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
#[allow(unsafe_code)]
pub fn from_lanes(v: V) -> std::arch::x86_64::__m256 {
    // SAFETY: `[f32; 8]` and `__m256` have the same size, and every bit pattern is a
    // valid `__m256`.
    unsafe { std::mem::transmute::<V, std::arch::x86_64::__m256>(v) }
}

/// Ask for the cache line holding `s[at]` ahead of its use (`at` may be past the end:
/// the hint is then wasted, never wrong). A solve reads every light's frame at once,
/// dozens of streams that advance a few dozen bytes per block each: more than the
/// hardware prefetchers follow, so without this the loads wait on memory.
#[inline(always)]
#[allow(unsafe_code)]
pub fn prefetch(s: &[u16], at: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        // The address is only computed (wrapping, no dereference), so no bounds check
        // and no branch are needed in the hot loops.
        let p = s.as_ptr().wrapping_add(at).cast::<i8>();
        // SAFETY: a prefetch is a hint: it never faults, whatever the address, and
        // reads nothing into the program's state.
        unsafe { _mm_prefetch::<_MM_HINT_T0>(p) };
    }
}

#[cfg(test)]
mod tests {
    use crate::ps::lanes::{gt_bits, lane_bits, F8, L};
    use proptest::prelude::*;

    /// Any f32, with NaN, both zeros and the infinities drawn often.
    fn lane() -> impl Strategy<Value = f32> {
        prop_oneof![
            any::<f32>(),
            Just(f32::NAN),
            Just(0.0),
            Just(-0.0),
            Just(f32::INFINITY),
            Just(f32::NEG_INFINITY),
            -2.0f32..2.0,
        ]
    }

    proptest! {
        /// The word trick gives the flags' bits, for full blocks and short ones.
        #[test]
        fn lane_bits_are_the_flags(flags in prop::collection::vec(any::<bool>(), 0..=L)) {
            let mut want = 0u32;
            for (l, &f) in flags.iter().enumerate() {
                want |= u32::from(f) << l;
            }
            prop_assert_eq!(lane_bits(&flags), want);
        }

        /// The mask is the lane-by-lane `>`, bit `l` for lane `l`, NaN never greater.
        #[test]
        fn gt_bits_is_the_lane_test(a in prop::array::uniform8(lane()), b in prop::array::uniform8(lane())) {
            let mut want = 0u32;
            for l in 0..L {
                if a[l] > b[l] {
                    want |= 1 << l;
                }
            }
            prop_assert_eq!(gt_bits(F8(a), F8(b)), want);
        }
    }
}
