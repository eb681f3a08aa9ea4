//! Depth edges from the shadows each light casts (Raskar et al. 2004, multi-flash).
//!
//! 1. Every frame is divided by its light's intensity and reduced to grey.
//! 2. The "max composite": per pixel, the second-brightest of those — the brightest
//!    would let one light's specular highlight darken every other light's ratio there.
//! 3. Ratio images R_k = I_k / I_max: about 1 where light k reaches the pixel (albedo and
//!    most shading cancel) and about 0 in its shadow.
//! 4. For each light, walk away from its epipole — the light's projection into the image
//!    (at infinity along the light's image-plane direction for a distant light) — one
//!    pixel at a time. A lit pixel whose next pixel along the walk is in light k's shadow
//!    (R_next ≤ 0.35·R_here) while other lights do reach it (I_max high there: a cast
//!    shadow, not background) is a depth edge: the occluder is on the epipole's side.
//!    The step R_here − R_next is its strength for light k.
//! 5. Strength = the largest step over lights; the occluder direction is the
//!    step-weighted mean of the lights' directions towards their epipoles; two-level
//!    hysteresis (8-connected) keeps weak steps that continue a strong edge.
//!
//! A smooth terminator (attached shadow on a curved surface) never passes step 4: R
//! falls over many pixels, never by 65% in one.

use rayon::prelude::*;

use crate::cpu::avx2_available;
use crate::ps::lanes::{self, L};
use crate::ps::lights::light_rows;
use crate::ps::pixel::kernel::LUMA;
use crate::rgbn::DepthEdges;
use crate::stack::Lights;
use crate::stack::{Image16, Stack};
use crate::{Error, Result};

/// Thresholds of the detector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeOptions {
    /// A step at least this large (in ratio units, 0..1) seeds an edge.
    pub high: f32,
    /// Steps at least this large continue an edge connected to a seed.
    pub low: f32,
    /// The next pixel is in shadow when its ratio is at most this fraction of this pixel's.
    pub shadow_ratio: f32,
    /// Pixels whose max composite is below this (fraction of full scale) are not lit by
    /// any light: background, not shadow.
    pub min_lit: f32,
}

impl Default for EdgeOptions {
    fn default() -> Self {
        Self {
            high: 0.3,
            low: 0.12,
            shadow_ratio: 0.35,
            min_lit: 0.02,
        }
    }
}

/// Lights whose image-plane direction is shorter than this (nearly on the view axis) cast
/// shadows hidden behind their occluders: they are skipped.
const MIN_TILT: f64 = 0.05;

/// How to walk for one light: fixed for a distant light, per pixel for a near one.
#[derive(Debug, Clone, Copy)]
enum Walk {
    /// Unit step (col, row) away from the light, and the 8-neighbour nearest it.
    Fixed([f64; 2], [i64; 2]),
    /// The epipole (col, row) to walk away from.
    From([f64; 2]),
}

impl Walk {
    fn fixed(d: [f64; 2]) -> Self {
        Walk::Fixed(d, neighbour(d))
    }

    /// The unit walk direction at (col, row) and the 8-neighbour step nearest it.
    #[inline]
    fn at(&self, col: usize, row: usize) -> Option<([f64; 2], [i64; 2])> {
        match *self {
            Walk::Fixed(d, n) => Some((d, n)),
            Walk::From(e) => {
                let (dc, dr) = (col as f64 + 0.5 - e[0], row as f64 + 0.5 - e[1]);
                let n = dc.hypot(dr);
                (n > 1.0).then(|| {
                    let d = [dc / n, dr / n];
                    (d, neighbour(d))
                })
            }
        }
    }
}

/// The 8-neighbour step (col, row) nearest the unit direction `d`.
fn neighbour(d: [f64; 2]) -> [i64; 2] {
    let s = d[0].abs().max(d[1].abs());
    [(d[0] / s).round() as i64, (d[1] / s).round() as i64]
}

/// Rows of one band of the image. Each band walks every light over its rows with the
/// ratio image of its rows and [`HALO`] rows either side in a buffer of its own (about
/// 93 KB at 612 columns, so it stays in L2 while the light's steps read it): one pass
/// over the stack in all, where one pass per light over whole-image planes reread
/// 1.25 MB per light from memory and cost two thread-pool dispatches per light.
const BAND_ROWS: usize = 32;

/// Rows above and below a band whose ratios its steps read: the 8-neighbour one row
/// away, and the bilinear sample two pixels down the ray (rows up to 2 away, plus the
/// row below for the interpolation).
const HALO: usize = 3;

/// Grey of row `row` of `img` (LUMA of the samples times the light's 1/intensity), into `out`.
fn grey_row(img: &Image16, inv: [f32; 3], row: usize, out: &mut [f32]) {
    let w = out.len();
    let ch = img.channels;
    let samples = &img.data[row * w * ch..(row + 1) * w * ch];
    #[cfg(target_arch = "x86_64")]
    if ch == 3 && avx2_available() {
        // SAFETY: the CPU has AVX2 (checked just above).
        #[allow(unsafe_code)]
        unsafe {
            grey_rgb_avx2(samples, inv, out)
        };
        return;
    }
    grey_portable(samples, ch, inv, out);
}

/// LUMA·(r, g, b)·inv of one pixel, in the order of operations every path keeps, so
/// that the vector rows give the same bits.
#[inline]
fn grey(p: [u16; 3], inv: [f32; 3]) -> f32 {
    LUMA[0] * f32::from(p[0]) * inv[0] + LUMA[1] * f32::from(p[1]) * inv[1] + LUMA[2] * f32::from(p[2]) * inv[2]
}

/// [`grey_row`] one pixel at a time (`ch` samples per pixel, grey replicated).
fn grey_portable(samples: &[u16], ch: usize, inv: [f32; 3], out: &mut [f32]) {
    if ch == 1 {
        for (o, &v) in out.iter_mut().zip(samples) {
            *o = grey([v, v, v], inv);
        }
    } else {
        for (o, p) in out.iter_mut().zip(samples.chunks_exact(ch)) {
            *o = grey([p[0], p[1], p[2]], inv);
        }
    }
}

/// [`grey_row`] of RGB samples, eight pixels to a vector: the scalar loop was a third of
/// the detector's time (the compiler does not vectorise the stride-3 reads).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn grey_rgb_avx2(samples: &[u16], inv: [f32; 3], out: &mut [f32]) {
    use std::arch::x86_64::*;
    // Written out: closures here do not always inherit AVX2 and would be calls.
    let luma = [
        _mm256_set1_ps(LUMA[0]),
        _mm256_set1_ps(LUMA[1]),
        _mm256_set1_ps(LUMA[2]),
    ];
    let inv8 = [_mm256_set1_ps(inv[0]), _mm256_set1_ps(inv[1]), _mm256_set1_ps(inv[2])];
    let mut blocks = samples.chunks_exact(3 * L);
    let mut outs = out.chunks_exact_mut(L);
    for (s, o) in (&mut blocks).zip(&mut outs) {
        let s: &[u16; 3 * L] = s.try_into().expect("a whole block");
        let [r, g, b] = lanes::rgb_avx2(s);
        let r = _mm256_mul_ps(_mm256_mul_ps(luma[0], r), inv8[0]);
        let g = _mm256_mul_ps(_mm256_mul_ps(luma[1], g), inv8[1]);
        let b = _mm256_mul_ps(_mm256_mul_ps(luma[2], b), inv8[2]);
        let v = _mm256_add_ps(_mm256_add_ps(r, g), b);
        o.copy_from_slice(&lanes::to_lanes(v));
    }
    grey_portable(blocks.remainder(), 3, inv, outs.into_remainder());
}

/// A plane's rows `row0..` (whole rows of an image `w` × `h`).
struct Rows<'a> {
    v: &'a [f32],
    row0: usize,
    w: usize,
    h: usize,
}

impl Rows<'_> {
    #[inline]
    fn at(&self, col: usize, row: usize) -> f32 {
        self.v[(row - self.row0) * self.w + col]
    }

    /// Bilinear sample at pixel coordinates (col, row) of pixel centres; `None` outside
    /// the image.
    fn bilinear(&self, col: f64, row: f64) -> Option<f32> {
        let (w, h) = (self.w, self.h);
        if col < 0.0 || row < 0.0 || col > (w - 1) as f64 || row > (h - 1) as f64 {
            return None;
        }
        // Truncation is the floor here (col, row ≥ 0), without a libm call.
        let (c0, r0) = (col as usize, row as usize);
        let (c1, r1) = ((c0 + 1).min(w - 1), (r0 + 1).min(h - 1));
        let (tx, ty) = ((col - c0 as f64) as f32, (row - r0 as f64) as f32);
        let top = self.at(c0, r0) * (1.0 - tx) + self.at(c1, r0) * tx;
        let bot = self.at(c0, r1) * (1.0 - tx) + self.at(c1, r1) * tx;
        Some(top * (1.0 - ty) + bot * ty)
    }
}

/// The depth-edge map of `stack` under `lights`, restricted to `mask` (edge pixels are
/// always inside it; the shadow side may fall outside).
pub fn depth_edges(stack: &Stack, lights: &Lights, mask: &[bool], opts: &EdgeOptions) -> Result<DepthEdges> {
    banded(stack, lights, mask, opts, BAND_ROWS)
}

/// [`depth_edges`] in bands of `band_rows` rows (any band height gives the same map).
fn banded(stack: &Stack, lights: &Lights, mask: &[bool], opts: &EdgeOptions, band_rows: usize) -> Result<DepthEdges> {
    let rows = light_rows(stack, lights)?;
    let (w, h) = (stack.width, stack.height);
    if mask.len() != w * h {
        return Err(Error::Invalid(format!(
            "edge mask has {} pixels, the frames {}",
            mask.len(),
            w * h
        )));
    }
    let frame = |j: usize| &stack.frames[rows.frame[j]].image;
    // Max composite (second brightest), rows in parallel.
    let mut imax = vec![0.0f32; w * h];
    imax.par_chunks_mut(w).enumerate().for_each(|(row, out)| {
        // Brightest and second brightest so far, as max/min so that the loop vectorises:
        // the second is the larger of itself and the smaller of the new grey and the
        // old brightest.
        let mut first = vec![0.0f32; w];
        let mut grey = vec![0.0f32; w];
        for j in 0..rows.len() {
            grey_row(frame(j), rows.inv_rgb[j], row, &mut grey);
            for ((t0, t1), &v) in first.iter_mut().zip(out.iter_mut()).zip(&grey) {
                *t1 = t1.max(v.min(*t0));
                *t0 = t0.max(v);
            }
        }
    });
    let walks: Vec<(usize, Walk)> = (0..rows.len())
        .filter_map(|j| match &rows.position {
            // Orthographic view: world (x, y) = (col + 0.5, -(row + 0.5)).
            Some(pos) => Some((j, Walk::From([pos[j][0], -pos[j][1]]))),
            None => {
                let d = rows.dir[j];
                let t = d[0].hypot(d[1]);
                // Away from the light: image x by -dx, image y (up) by -dy, i.e. row by +dy.
                (t >= MIN_TILT).then(|| (j, Walk::fixed([-d[0] / t, d[1] / t])))
            }
        })
        .collect();
    let mut best = vec![0.0f32; w * h];
    let mut acc = vec![[0.0f32; 2]; w * h];
    let band = band_rows * w;
    best.par_chunks_mut(band)
        .zip(acc.par_chunks_mut(band))
        .enumerate()
        .for_each(|(b, (bst, ac))| {
            let r0 = b * band_rows;
            let r1 = (r0 + band_rows).min(h);
            let (lo, hi) = (r0.saturating_sub(HALO), (r1 + HALO).min(h));
            let mut ratio = vec![0.0f32; (hi - lo) * w];
            for &(j, walk) in &walks {
                for (row, out) in (lo..hi).zip(ratio.chunks_exact_mut(w)) {
                    grey_row(frame(j), rows.inv_rgb[j], row, out);
                    for (r, &m) in out.iter_mut().zip(&imax[row * w..(row + 1) * w]) {
                        *r = if m >= opts.min_lit { (*r / m).min(1.5) } else { 0.0 };
                    }
                }
                let ratio = Rows {
                    v: &ratio,
                    row0: lo,
                    w,
                    h,
                };
                for row in r0..r1 {
                    let i0 = (row - r0) * w;
                    steps(
                        &ratio,
                        &imax,
                        &mask[row * w..(row + 1) * w],
                        row,
                        walk,
                        opts,
                        &mut bst[i0..i0 + w],
                        &mut ac[i0..i0 + w],
                    );
                }
            }
        });
    let keep = hysteresis(&best, w, h, opts.high, opts.low);
    let mut strength = vec![0.0f32; w * h];
    let mut occluder_dir = vec![[0.0f32; 2]; w * h];
    for i in 0..w * h {
        let n = acc[i][0].hypot(acc[i][1]);
        if keep[i] && n > 0.0 {
            strength[i] = best[i];
            occluder_dir[i] = [acc[i][0] / n, acc[i][1] / n];
        }
    }
    Ok(DepthEdges { strength, occluder_dir })
}

/// One light's lit-to-shadow steps along row `row`, into that row's strongest step
/// (`best`) and step-weighted sum of directions towards the epipole (`acc`).
#[allow(clippy::too_many_arguments)]
fn steps(
    ratio: &Rows<'_>,
    imax: &[f32],
    mask: &[bool],
    row: usize,
    walk: Walk,
    opts: &EdgeOptions,
    best: &mut [f32],
    acc: &mut [[f32; 2]],
) {
    let (w, h) = (ratio.w, ratio.h);
    for col in 0..w {
        if !mask[col] {
            continue;
        }
        let here = ratio.at(col, row);
        if here < opts.low {
            continue;
        }
        let Some((d, step)) = walk.at(col, row) else { continue };
        let (nc, nr) = (col as i64 + step[0], row as i64 + step[1]);
        if nc < 0 || nr < 0 || nc >= w as i64 || nr >= h as i64 {
            continue;
        }
        let (nc, nr) = (nc as usize, nr as usize);
        let next = ratio.at(nc, nr);
        if imax[nr * w + nc] < opts.min_lit || next > opts.shadow_ratio * here {
            continue;
        }
        // The 8-neighbour step deviates from the ray by up to 22.5°, enough to cross
        // the side of a shadow that runs along the ray. Two pixels down the exact ray
        // must be in shadow too.
        let far = ratio.bilinear(col as f64 + 2.0 * d[0], row as f64 + 2.0 * d[1]);
        if far.is_none_or(|v| v > opts.shadow_ratio * here) {
            continue;
        }
        let step = (here - next).min(1.0);
        if step < opts.low {
            continue;
        }
        // Towards the epipole, in image x right / y up.
        let u = [-d[0] as f32, d[1] as f32];
        acc[col][0] += step * u[0];
        acc[col][1] += step * u[1];
        best[col] = best[col].max(step);
    }
}

/// Canny-style two-level hysteresis: pixels ≥ `high`, and pixels ≥ `low` 8-connected to them.
pub fn hysteresis(s: &[f32], w: usize, h: usize, high: f32, low: f32) -> Vec<bool> {
    let mut keep = vec![false; w * h];
    let mut stack: Vec<usize> = (0..w * h).filter(|&i| s[i] >= high).collect();
    for &i in &stack {
        keep[i] = true;
    }
    while let Some(i) = stack.pop() {
        let (c, r) = ((i % w) as i64, (i / w) as i64);
        for dr in -1..=1 {
            for dc in -1..=1 {
                let (cc, rr) = (c + dc, r + dr);
                if cc < 0 || rr < 0 || cc >= w as i64 || rr >= h as i64 {
                    continue;
                }
                let j = rr as usize * w + cc as usize;
                if !keep[j] && s[j] >= low {
                    keep[j] = true;
                    stack.push(j);
                }
            }
        }
    }
    keep
}

#[cfg(test)]
mod tests {
    use crate::ps::edges::*;

    /// Bands see their neighbours' rows through the halo: one band of the whole image
    /// and bands of 1, 2 and 5 rows find the same edges, on a scene with edges in many
    /// directions (a dome's lights all round) and with near lights.
    #[test]
    fn any_band_height_gives_the_same_map() {
        use crate::sim::{frames, truth, LightRig, SimConfig, SimWorld};
        for rig in [LightRig::Dome, LightRig::NearDome { distance_widths: 3.0 }] {
            let world = SimWorld::new(SimConfig {
                rig,
                width: 128,
                height: 96,
                lights: 12,
                ..Default::default()
            });
            let stack = frames::render_stack(&world, true).unwrap();
            let mut lights = truth::lights(&world);
            same_map_in_any_band(&stack, &lights);
            if rig == LightRig::Dome {
                // Lights straight above or below the view walk exactly along a column,
                // where the sample two pixels down the ray reads three rows away.
                for (l, dy) in lights.lights.iter_mut().zip([0.6, -0.6]) {
                    l.direction = crate::geom::normalize([0.0, dy, 0.8]).expect("not zero");
                }
                same_map_in_any_band(&stack, &lights);
            }
        }
    }

    fn same_map_in_any_band(stack: &Stack, lights: &Lights) {
        let mask = vec![true; stack.pixels()];
        let opts = EdgeOptions::default();
        let whole = banded(stack, lights, &mask, &opts, stack.height).unwrap();
        let n = whole.strength.iter().filter(|&&s| s > 0.0).count();
        assert!(n > 50, "the scene has edges to find ({n})");
        for rows in [1, 2, 5] {
            let b = banded(stack, lights, &mask, &opts, rows).unwrap();
            assert_eq!(b.strength, whole.strength, "bands of {rows}");
            assert_eq!(b.occluder_dir, whole.occluder_dir, "bands of {rows}");
        }
    }

    /// The vector grey rows give the scalar formula's bits, tail pixels included.
    #[test]
    fn grey_rows_match_the_scalar_formula() {
        let w = 29;
        let img = Image16 {
            width: w,
            height: 2,
            channels: 3,
            data: (0..w * 2 * 3)
                .map(|k| (k as u32 * 2_654_435_761 % 65_536) as u16)
                .collect(),
        };
        let inv = [1.3e-5, 0.7e-5, 2.1e-5];
        for row in 0..2 {
            let mut out = vec![0.0; w];
            grey_row(&img, inv, row, &mut out);
            for (col, &g) in out.iter().enumerate() {
                let want = grey(img.rgb(row * w + col), inv);
                assert_eq!(g.to_bits(), want.to_bits(), "row {row} col {col}");
            }
        }
    }

    #[test]
    fn hysteresis_keeps_weak_pixels_only_when_connected() {
        let (w, h) = (6, 1);
        let s = [0.5, 0.2, 0.2, 0.0, 0.2, 0.2];
        let k = hysteresis(&s, w, h, 0.3, 0.1);
        assert_eq!(k, vec![true, true, true, false, false, false]);
    }
}
