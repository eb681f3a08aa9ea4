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

use super::kernel::LUMA;
use super::lights::light_rows;
use crate::calib::Lights;
use crate::rgbn::DepthEdges;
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
/// 80 KB at 612 columns, so it stays in L2 while the light's steps read it): one pass
/// over the stack in all, where one pass per light over whole-image planes reread
/// 1.25 MB per light from memory and cost two thread-pool dispatches per light.
const BAND_ROWS: usize = 32;

/// Rows above and below a band whose ratios its steps read: the 8-neighbour one row
/// away, and the bilinear sample two pixels down the ray (rows up to 2 away, plus the
/// row below for the interpolation).
const HALO: usize = 3;

/// Grey of row `row` of `img` (LUMA of the samples times the light's 1/intensity), into `out`.
fn grey_row(img: &Image16, inv: [f32; 3], row: usize, out: &mut [f32]) {
    let grey = |p: [u16; 3]| -> f32 {
        LUMA[0] * f32::from(p[0]) * inv[0] + LUMA[1] * f32::from(p[1]) * inv[1] + LUMA[2] * f32::from(p[2]) * inv[2]
    };
    let w = out.len();
    let ch = img.channels;
    let samples = &img.data[row * w * ch..(row + 1) * w * ch];
    if ch == 1 {
        for (o, &v) in out.iter_mut().zip(samples) {
            *o = grey([v, v, v]);
        }
    } else {
        for (o, p) in out.iter_mut().zip(samples.chunks_exact(ch)) {
            *o = grey([p[0], p[1], p[2]]);
        }
    }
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
        let (c0, r0) = (col.floor() as usize, row.floor() as usize);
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
        let mut top = vec![[0.0f32; 2]; w];
        let mut grey = vec![0.0f32; w];
        for j in 0..rows.len() {
            grey_row(frame(j), rows.inv_rgb[j], row, &mut grey);
            for (t, &v) in top.iter_mut().zip(&grey) {
                if v > t[0] {
                    *t = [v, t[0]];
                } else if v > t[1] {
                    t[1] = v;
                }
            }
        }
        for (o, t) in out.iter_mut().zip(&top) {
            *o = t[1];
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
    let band = BAND_ROWS * w;
    best.par_chunks_mut(band)
        .zip(acc.par_chunks_mut(band))
        .enumerate()
        .for_each(|(b, (bst, ac))| {
            let r0 = b * BAND_ROWS;
            let r1 = (r0 + BAND_ROWS).min(h);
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
    use super::*;

    #[test]
    fn hysteresis_keeps_weak_pixels_only_when_connected() {
        let (w, h) = (6, 1);
        let s = [0.5, 0.2, 0.2, 0.0, 0.2, 0.2];
        let k = hysteresis(&s, w, h, 0.3, 0.1);
        assert_eq!(k, vec![true, true, true, false, false, false]);
    }
}
