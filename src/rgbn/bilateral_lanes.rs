//! The exact joint bilateral, eight pixels of a row at a time, for the pixels where the
//! domain transform is not close enough to it (across moderate guide steps, where the
//! geodesic distance of the domain transform and the Gaussian range weight of the
//! bilateral disagree; see `bilateral.rs`).
//!
//! Eight consecutive pixels of a row share every window offset, so each tap reads eight
//! contiguous values of each padded plane (guide dimensions, channels, weight) and the
//! whole tap — guide distance, one exponential for the spatial and range weight together,
//! accumulation — runs in vector lanes. The sums are the reference's
//! (`joint_bilateral_brute`: window radius ⌈3σ_s⌉, weight times exp(−r²/2σ_s² − |ΔG|²/2))
//! in f32 with a polynomial exponential (relative error ≈ 3·10⁻⁶).

use rayon::prelude::*;

use super::bilateral::Guide;
use super::plane::Plane;
use super::reuse::FLOATS;

/// Pixels per block: one AVX2 vector of f32.
const LANES: usize = 8;

/// Largest guide dimension and channel count the kernels are stamped for.
const MAX_DIMS: usize = 6;
const MAX_CHANNELS: usize = 3;

/// Planes padded by the window radius on every side (zero weight there), so that no tap
/// needs a bounds check, and the padded width rounded up so that the last block of a row
/// reads inside the row.
struct Padded {
    radius: usize,
    width: usize,
    guide: Vec<Vec<f32>>,
    channels: Vec<Vec<f32>>,
    weight: Vec<f32>,
}

impl Padded {
    fn new(channels: &[Plane], weight: &Plane, guide: &Guide, radius: usize) -> Self {
        let (w, h) = (weight.width, weight.height);
        let width = w.div_ceil(LANES) * LANES + 2 * radius;
        let rows = h + 2 * radius;
        let d = guide.dims;
        // Plane k < d is guide dimension k, then the channels, then the weight.
        let mut planes: Vec<Vec<f32>> = (0..d + channels.len() + 1).map(|_| Vec::new()).collect();
        // The padded planes (9 × 13 MB at 2048×1536 with the 6-D guide) are kept from
        // one filter to the next.
        for out in &mut planes {
            *out = FLOATS.take(width * rows);
        }
        planes.par_iter_mut().enumerate().for_each(|(k, out)| {
            if out.is_empty() {
                *out = vec![0.0f32; width * rows];
            } else {
                // A kept buffer: only the border has to be cleared, the inside is
                // written below.
                let (top, rest) = out.split_at_mut(radius * width);
                top.fill(0.0);
                let (inside, bottom) = rest.split_at_mut(h * width);
                bottom.fill(0.0);
                for row in inside.chunks_mut(width) {
                    row[..radius].fill(0.0);
                    row[radius + w..].fill(0.0);
                }
            }
            for (y, row) in out.chunks_mut(width).skip(radius).take(h).enumerate() {
                let dst = &mut row[radius..radius + w];
                let wt = &weight.data[y * w..(y + 1) * w];
                if k < d {
                    let g = &guide.data[y * w * d..(y + 1) * w * d];
                    for (x, o) in dst.iter_mut().enumerate() {
                        *o = if wt[x] > 0.0 { g[x * d + k] } else { 0.0 };
                    }
                } else if k < d + channels.len() {
                    let c = &channels[k - d].data[y * w..(y + 1) * w];
                    for ((o, &v), &m) in dst.iter_mut().zip(c).zip(wt) {
                        *o = if m > 0.0 && v.is_finite() { v } else { 0.0 };
                    }
                } else {
                    for (o, &m) in dst.iter_mut().zip(wt) {
                        *o = m.max(0.0);
                    }
                }
            }
        });
        let weight = planes.pop().unwrap_or_default();
        let channels = planes.split_off(d);
        Self {
            radius,
            width,
            guide: planes,
            channels,
            weight,
        }
    }
}

impl Drop for Padded {
    fn drop(&mut self) {
        for v in self.guide.drain(..).chain(self.channels.drain(..)) {
            FLOATS.keep(v);
        }
        FLOATS.keep(std::mem::take(&mut self.weight));
    }
}

/// `exp(-e)` for `e ≥ 0` lane-wise: 2^t split into an integer power (exponent bits) and
/// a degree-5 polynomial on [−½, ½]; clamped at 2^−126 (≈ 10⁻³⁸) beyond e ≈ 87.
#[inline(always)]
fn exp_neg(e: [f32; LANES]) -> [f32; LANES] {
    const ROUND: f32 = 12_582_912.0; // 1.5·2^23: adding it rounds to an integer.
    let mut out = [0.0f32; LANES];
    for l in 0..LANES {
        let t = (-e[l] * std::f32::consts::LOG2_E).max(-126.0);
        let z = t + ROUND;
        let n = z - ROUND;
        let f = t - n;
        let p = 1.0
            + f * (std::f32::consts::LN_2
                + f * (0.240_226_5 + f * (0.055_504_11 + f * (0.009_618_129 + f * 0.001_333_355))));
        let k = (z.to_bits() as i32).wrapping_sub(0x4B40_0000);
        out[l] = p * f32::from_bits((k.wrapping_add(127) as u32) << 23);
    }
    out
}

/// One block: the exact bilateral at the `LANES` pixels starting at column `x0` of row
/// `y`, written into `out` (channel-major, `LANES` values each).
#[inline(always)]
fn block<const D: usize, const C: usize>(
    p: &Padded,
    inv2s: f32,
    y: usize,
    x0: usize,
    out: &mut [[f32; LANES]; MAX_CHANNELS],
) {
    let r = p.radius;
    let pw = p.width;
    let centre = (y + r) * pw + x0 + r;
    let mut gc = [[0.0f32; LANES]; D];
    for (k, g) in gc.iter_mut().enumerate() {
        g.copy_from_slice(&p.guide[k][centre..centre + LANES]);
    }
    let mut sw = [0.0f32; LANES];
    let mut acc = [[0.0f32; LANES]; C];
    let ri = r as isize;
    for dy in -ri..=ri {
        let sy = (dy * dy) as f32 * inv2s;
        let row0 = (y as isize + ri + dy) as usize * pw + x0;
        for dx in 0..=2 * r {
            let o = row0 + dx;
            let ddx = dx as f32 - r as f32;
            let mut e = [sy + ddx * ddx * inv2s; LANES];
            for k in 0..D {
                let g: &[f32; LANES] = p.guide[k][o..o + LANES].try_into().unwrap_or(&[0.0; LANES]);
                for l in 0..LANES {
                    let d = g[l] - gc[k][l];
                    e[l] += 0.5 * d * d;
                }
            }
            let wt_in: &[f32; LANES] = p.weight[o..o + LANES].try_into().unwrap_or(&[0.0; LANES]);
            let ex = exp_neg(e);
            let mut wt = [0.0f32; LANES];
            for l in 0..LANES {
                wt[l] = ex[l] * wt_in[l];
                sw[l] += wt[l];
            }
            for c in 0..C {
                let v: &[f32; LANES] = p.channels[c][o..o + LANES].try_into().unwrap_or(&[0.0; LANES]);
                for l in 0..LANES {
                    acc[c][l] += wt[l] * v[l];
                }
            }
        }
    }
    for c in 0..C {
        for l in 0..LANES {
            out[c][l] = if sw[l] > 0.0 { acc[c][l] / sw[l] } else { 0.0 };
        }
    }
}

/// The blocks of one row that hold a selected pixel, exact; returns (x0, values) pairs.
#[inline(always)]
fn row_blocks<const D: usize, const C: usize>(
    p: &Padded,
    inv2s: f32,
    y: usize,
    selected: &[bool],
) -> Vec<(usize, [[f32; LANES]; MAX_CHANNELS])> {
    let mut out = Vec::new();
    for (b, sel) in selected.chunks(LANES).enumerate() {
        if sel.iter().any(|&s| s) {
            let mut v = [[0.0f32; LANES]; MAX_CHANNELS];
            block::<D, C>(p, inv2s, y, b * LANES, &mut v);
            out.push((b * LANES, v));
        }
    }
    out
}

type RowFn = fn(&Padded, f32, usize, &[bool]) -> Vec<(usize, [[f32; LANES]; MAX_CHANNELS])>;

/// The same block in AVX2 + FMA registers: the guide centre, sums and exponential stay in
/// named vectors (the portable version's arrays were split into 128-bit halves and
/// spilled), and the planes are read through raw pointers so that the tap loop has no
/// bounds checks.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
    use std::arch::x86_64::*;

    use super::{Padded, LANES, MAX_CHANNELS};

    /// `exp(-e)` per lane as 2^t with t = -e·log2(e) clamped at -126 (so the result
    /// stays a normal float): the integer part of t goes into the exponent bits, its
    /// fraction through a degree-5 polynomial.
    ///
    /// # Safety
    /// The CPU must support AVX2 and FMA; callers are `target_feature(enable = "avx2,fma")`
    /// functions reached only after `cpu::avx2_available`.
    #[inline(always)]
    unsafe fn exp_neg(e: __m256) -> __m256 {
        let t = _mm256_max_ps(
            _mm256_mul_ps(e, _mm256_set1_ps(-std::f32::consts::LOG2_E)),
            _mm256_set1_ps(-126.0),
        );
        let round = _mm256_set1_ps(12_582_912.0);
        let z = _mm256_add_ps(t, round);
        let n = _mm256_sub_ps(z, round);
        let f = _mm256_sub_ps(t, n);
        let mut p = _mm256_set1_ps(0.001_333_355);
        p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(0.009_618_129));
        p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(0.055_504_11));
        p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(0.240_226_5));
        p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(std::f32::consts::LN_2));
        p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(1.0));
        let k = _mm256_sub_epi32(_mm256_castps_si256(z), _mm256_set1_epi32(0x4B40_0000));
        let scale = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(k, _mm256_set1_epi32(127))));
        _mm256_mul_ps(p, scale)
    }

    /// # Safety
    /// The CPU must support AVX2 and FMA; `y` is a row of the unpadded image.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn rows<const D: usize, const C: usize>(
        p: &Padded,
        inv2s: f32,
        y: usize,
        selected: &[bool],
    ) -> Vec<(usize, [[f32; LANES]; MAX_CHANNELS])> {
        let r = p.radius;
        let pw = p.width;
        let side = 2 * r + 1;
        let spatial: Vec<f32> = (0..side * side)
            .map(|i| {
                let (dy, dx) = ((i / side) as f32 - r as f32, (i % side) as f32 - r as f32);
                (dy * dy + dx * dx) * inv2s
            })
            .collect();
        let g: [*const f32; D] = std::array::from_fn(|k| p.guide[k].as_ptr());
        let ch: [*const f32; C] = std::array::from_fn(|c| p.channels[c].as_ptr());
        let wp = p.weight.as_ptr();
        let half = _mm256_set1_ps(0.5);
        let mut out = Vec::new();
        for (b, sel) in selected.chunks(LANES).enumerate() {
            if !sel.iter().any(|&s| s) {
                continue;
            }
            let x0 = b * LANES;
            let centre = (y + r) * pw + x0 + r;
            // SAFETY (every read below): the planes are `pw × (h + 2r)` with `pw ≥
            // x0 + LANES + 2r` for every block, and rows y .. y + 2r exist.
            let gc: [__m256; D] = std::array::from_fn(|k| _mm256_loadu_ps(g[k].add(centre)));
            let mut sw = _mm256_setzero_ps();
            let mut acc = [_mm256_setzero_ps(); C];
            for dy in 0..side {
                let row0 = (y + dy) * pw + x0;
                let sp = &spatial[dy * side..(dy + 1) * side];
                for (dx, &s) in sp.iter().enumerate() {
                    let o = row0 + dx;
                    let mut d2 = _mm256_setzero_ps();
                    for k in 0..D {
                        let d = _mm256_sub_ps(_mm256_loadu_ps(g[k].add(o)), gc[k]);
                        d2 = _mm256_fmadd_ps(d, d, d2);
                    }
                    let e = _mm256_fmadd_ps(d2, half, _mm256_set1_ps(s));
                    let wt = _mm256_mul_ps(exp_neg(e), _mm256_loadu_ps(wp.add(o)));
                    sw = _mm256_add_ps(sw, wt);
                    for c in 0..C {
                        acc[c] = _mm256_fmadd_ps(wt, _mm256_loadu_ps(ch[c].add(o)), acc[c]);
                    }
                }
            }
            let mut v = [[0.0f32; LANES]; MAX_CHANNELS];
            let live = _mm256_cmp_ps::<_CMP_GT_OQ>(sw, _mm256_setzero_ps());
            let safe = _mm256_blendv_ps(_mm256_set1_ps(1.0), sw, live);
            for c in 0..C {
                let q = _mm256_and_ps(_mm256_div_ps(acc[c], safe), live);
                _mm256_storeu_ps(v[c].as_mut_ptr(), q);
            }
            out.push((x0, v));
        }
        out
    }
}

macro_rules! stamp {
    ($name:ident, $d:literal, $c:literal) => {
        #[allow(unsafe_code)]
        fn $name(p: &Padded, inv2s: f32, y: usize, selected: &[bool]) -> Vec<(usize, [[f32; LANES]; MAX_CHANNELS])> {
            #[cfg(target_arch = "x86_64")]
            if crate::cpu::avx2_available() {
                // SAFETY: `avx2_available` has checked AVX2 and FMA at run time.
                return unsafe { avx2::rows::<$d, $c>(p, inv2s, y, selected) };
            }
            row_blocks::<$d, $c>(p, inv2s, y, selected)
        }
    };
}

stamp!(rows_3_2, 3, 2);
stamp!(rows_3_3, 3, 3);
stamp!(rows_6_2, 6, 2);
stamp!(rows_6_3, 6, 3);
stamp!(rows_0_2, 0, 2);
stamp!(rows_0_3, 0, 3);

/// Guide distance (in range σ) between neighbours, after a 3×3 binomial blur of the
/// guide, from which a pixel counts as near a step: the domain transform and the
/// bilateral agree on smooth guides and across steps far above σ_r, and disagree by up to
/// several percent near steps of a fraction of σ_r to a few σ_r (measured in
/// `bilateral.rs`). The blur keeps sensor noise in the guide from counting as steps.
const STEP_SIGMAS: f32 = 0.3;

/// How far from a step, in σ_s, the exact sum is taken.
const BAND_SIGMAS: f32 = 1.5;

/// A joint bilateral problem with every plane padded for lane-wise windows: it picks the
/// pixels that need the exact sum and computes it there.
pub struct Windowed {
    padded: Padded,
    rows: RowFn,
    w: usize,
    h: usize,
    dims: usize,
    channels: usize,
    inv2s: f32,
    sigma_spatial_px: f32,
}

impl Windowed {
    /// `None` for shapes the kernels are not stamped for (guide dimensions other than 0,
    /// 3 or 6; channel counts other than 2 or 3).
    pub fn new(channels: &[Plane], weight: &Plane, guide: &Guide, sigma_spatial_px: f32) -> Option<Self> {
        let rows: RowFn = match (guide.dims, channels.len()) {
            (0, 2) => rows_0_2,
            (0, 3) => rows_0_3,
            (3, 2) => rows_3_2,
            (3, 3) => rows_3_3,
            (6, 2) => rows_6_2,
            (6, 3) => rows_6_3,
            _ => return None,
        };
        let radius = (3.0 * sigma_spatial_px).ceil().max(0.0) as usize;
        Some(Self {
            padded: Padded::new(channels, weight, guide, radius),
            rows,
            w: weight.width,
            h: weight.height,
            dims: guide.dims,
            channels: channels.len(),
            inv2s: 1.0 / (2.0 * sigma_spatial_px * sigma_spatial_px).max(1e-12),
            sigma_spatial_px,
        })
    }

    /// Pixels with weight within `BAND_SIGMAS` σ_s of a neighbour step of at least
    /// `STEP_SIGMAS` in the blurred guide.
    pub fn near_steps(&self) -> Vec<bool> {
        let (w, h, r) = (self.w, self.h, self.padded.radius);
        let p = &self.padded;
        let pw = p.width;
        let at = |y: usize, x: usize| (y + r) * pw + x + r;
        let t2 = STEP_SIGMAS * STEP_SIGMAS;
        // Blurred guide rows y and y + 1 for every dimension, normalised by the blurred
        // mask (the guide is 0 outside it) so that the mask edge is not a step; then the
        // steps right and down.
        fn blur_row(plane: &[f32], first: usize, pw: usize, value: impl Fn(f32) -> f32, out: &mut [f32]) {
            for (x, o) in out.iter_mut().enumerate() {
                let mut acc = 0.0;
                for (dy, ky) in [(0usize, 1.0f32), (1, 2.0), (2, 1.0)] {
                    let i = first + dy * pw + x;
                    acc += ky * (value(plane[i]) + 2.0 * value(plane[i + 1]) + value(plane[i + 2]));
                }
                *o = acc;
            }
        }
        // Index of the top-left neighbour of pixel (y, 0).
        let first = |y: usize| at(y, 0) - pw - 1;
        let live = |v: f32| if v > 0.0 { 1.0 } else { 0.0 };
        let mut step = vec![false; w * h];
        step.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            let mut right = vec![0.0f32; w];
            let mut down = vec![0.0f32; w];
            let (mut wt0, mut wt1) = (vec![0.0f32; w], vec![0.0f32; w]);
            let (mut g0, mut g1) = (vec![0.0f32; w], vec![0.0f32; w]);
            // The padding rows below the image are zero weight, so row h reads as empty.
            blur_row(&p.weight, first(y), pw, live, &mut wt0);
            blur_row(&p.weight, first(y + 1), pw, live, &mut wt1);
            for g in &p.guide {
                blur_row(g, first(y), pw, |v| v, &mut g0);
                blur_row(g, first(y + 1), pw, |v| v, &mut g1);
                for x in 0..w {
                    let a = g0[x] / wt0[x].max(1e-6);
                    if x + 1 < w {
                        let b = g0[x + 1] / wt0[x + 1].max(1e-6);
                        right[x] += (b - a) * (b - a);
                    }
                    let c = g1[x] / wt1[x].max(1e-6);
                    down[x] += (c - a) * (c - a);
                }
            }
            for x in 0..w {
                let live = |yy: usize, xx: usize| p.weight[at(yy, xx)] > 0.0;
                row[x] = live(y, x)
                    && ((x + 1 < w && live(y, x + 1) && right[x] >= t2)
                        || (y + 1 < h && live(y + 1, x) && down[x] >= t2));
            }
        });
        // Dilation by 1.5σ_s, along rows, then along columns with row sweeps: the
        // domain transform's error falls off quickly away from a step (demo scene: 0.14%
        // normals RMS with 1.5σ_s, 0.06% with the whole 3σ_s window, at half the pixels).
        let band = (BAND_SIGMAS * self.sigma_spatial_px).ceil() as usize;
        let mut near = vec![false; w * h];
        near.par_chunks_mut(w)
            .zip(step.par_chunks(w))
            .for_each(|(o, s)| near_1d(s, o, band));
        let mut out = vec![false; w * h];
        out.par_chunks_mut(w).enumerate().for_each(|(y, o)| {
            let (lo, hi) = (y.saturating_sub(band), (y + band).min(h - 1));
            o.copy_from_slice(&near[lo * w..(lo + 1) * w]);
            for yy in lo + 1..=hi {
                for (a, &b) in o.iter_mut().zip(&near[yy * w..(yy + 1) * w]) {
                    *a |= b;
                }
            }
            for (x, a) in o.iter_mut().enumerate() {
                *a &= p.weight[at(y, x)] > 0.0;
            }
        });
        out
    }

    /// Overwrite `out` with the exact joint bilateral at every block of `LANES` pixels
    /// that holds a `selected` pixel (the rest of a block comes along: exact values are
    /// never worse). Pixels with zero weight are set to 0.
    pub fn exact_at(&self, selected: &[bool], out: &mut [Plane]) {
        let (w, h) = (self.w, self.h);
        debug_assert!(self.dims <= MAX_DIMS && self.channels <= MAX_CHANNELS);
        let f = self.rows;
        let rows: Vec<Vec<(usize, [[f32; LANES]; MAX_CHANNELS])>> = (0..h)
            .into_par_iter()
            .map(|y| f(&self.padded, self.inv2s, y, &selected[y * w..(y + 1) * w]))
            .collect();
        let r = self.padded.radius;
        for (y, blocks) in rows.into_iter().enumerate() {
            for (x0, v) in blocks {
                for l in 0..LANES.min(w - x0) {
                    let i = y * w + x0 + l;
                    let live = self.padded.weight[(y + r) * self.padded.width + x0 + l + r] > 0.0;
                    for (c, o) in out.iter_mut().enumerate().take(self.channels) {
                        o.data[i] = if live { v[c][l] } else { 0.0 };
                    }
                }
            }
        }
    }
}

/// `out[i]` = some `s[j]` with |i − j| ≤ radius.
fn near_1d(s: &[bool], out: &mut [bool], radius: usize) {
    let mut last = usize::MAX;
    for (i, (&v, o)) in s.iter().zip(out.iter_mut()).enumerate() {
        if v {
            last = i;
        }
        *o = last != usize::MAX && i - last <= radius;
    }
    let mut next = usize::MAX;
    for i in (0..s.len()).rev() {
        if s[i] {
            next = i;
        }
        if next != usize::MAX && next - i <= radius {
            out[i] = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rgbn::bilateral::{joint_bilateral_brute, BilateralParams};
    use crate::rgbn::filter::mask_plane;
    use crate::rgbn::synthetic;

    #[test]
    fn polynomial_exponential_is_close() {
        for k in 0..2000 {
            let e = k as f32 * 0.05;
            let got = exp_neg([e; LANES])[0];
            let want = (-e).exp();
            assert!((got - want).abs() <= 1e-5 * want + 1e-37, "e = {e}: {got} vs {want}");
        }
        assert!(exp_neg([1e4; LANES])[0] < 1e-37);
    }

    #[test]
    fn selects_the_window_around_a_moderate_step_and_nothing_on_a_flat_guide() {
        let (w, h) = (64, 20);
        let weight = Plane::filled(w, h, 1.0);
        let ch = vec![Plane::filled(w, h, 0.5); 2];
        let guide = |step: f32| Guide {
            dims: 3,
            data: (0..w * h)
                .flat_map(|i| [if i % w >= 30 { step } else { 0.0 }, 0.2, 0.1])
                .collect(),
        };
        let flat = Windowed::new(&ch, &weight, &guide(0.0), 2.0).expect("stamped shape");
        assert!(!flat.near_steps().iter().any(|&s| s));
        let win = Windowed::new(&ch, &weight, &guide(1.0), 2.0).expect("stamped shape");
        let sel = win.near_steps();
        // Blurred, the step is 0.25, 0.5, 0.25 σ between columns 28..31: only 29 → 30
        // counts, and the band is ⌈1.5 σ_s⌉ = 3 px.
        for y in 0..h {
            for x in 0..w {
                let expect = (26..=32).contains(&x);
                assert_eq!(sel[y * w + x], expect, "({x}, {y})");
            }
        }
    }

    #[test]
    fn matches_the_reference_everywhere_selected() {
        let mut s = synthetic::demo(61, 43);
        synthetic::add_normal_noise(&mut s, 0.05, 3);
        let params = BilateralParams::default();
        let guide = Guide::new(&s, &params, 1.0);
        let (w, h) = (s.width, s.height);
        let weight = mask_plane(w, h, &s.mask);
        let ch: Vec<Plane> = (0..3)
            .map(|c| Plane::from_fn(w, h, |i| s.albedo[i][c].max(0.0)))
            .collect();
        let want = joint_bilateral_brute(&ch, &weight, &guide, 2.0);
        let mut got: Vec<Plane> = (0..3).map(|_| Plane::new(w, h)).collect();
        let win = Windowed::new(&ch, &weight, &guide, 2.0).expect("stamped shape");
        win.exact_at(&vec![true; w * h], &mut got);
        for c in 0..3 {
            for i in 0..w * h {
                if s.mask[i] {
                    assert!((got[c].data[i] - want[c].data[i]).abs() < 1e-4, "{c} {i}");
                } else {
                    assert_eq!(got[c].data[i], 0.0);
                }
            }
        }
    }
}
