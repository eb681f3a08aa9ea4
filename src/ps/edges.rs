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
use crate::stack::Stack;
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
    /// Unit step (col, row) away from the light.
    Fixed([f64; 2]),
    /// The epipole (col, row) to walk away from.
    From([f64; 2]),
}

impl Walk {
    fn at(&self, col: usize, row: usize) -> Option<[f64; 2]> {
        match *self {
            Walk::Fixed(d) => Some(d),
            Walk::From(e) => {
                let (dc, dr) = (col as f64 + 0.5 - e[0], row as f64 + 0.5 - e[1]);
                let n = dc.hypot(dr);
                (n > 1.0).then(|| [dc / n, dr / n])
            }
        }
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
    let grey_of = |j: usize, i: usize| -> f32 {
        let img = &stack.frames[rows.frame[j]].image;
        let p = img.rgb(i);
        let inv = rows.inv_rgb[j];
        LUMA[0] * f32::from(p[0]) * inv[0] + LUMA[1] * f32::from(p[1]) * inv[1] + LUMA[2] * f32::from(p[2]) * inv[2]
    };
    // Max composite (second brightest), rows in parallel.
    let mut imax = vec![0.0f32; w * h];
    imax.par_chunks_mut(w).enumerate().for_each(|(row, out)| {
        let mut top = vec![[0.0f32; 2]; w];
        for j in 0..rows.len() {
            for (col, t) in top.iter_mut().enumerate() {
                let v = grey_of(j, row * w + col);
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
    let mut best = vec![0.0f32; w * h];
    let mut acc = vec![[0.0f32; 2]; w * h];
    let mut ratio = vec![0.0f32; w * h];
    for j in 0..rows.len() {
        let walk = match &rows.position {
            Some(pos) => {
                // Orthographic view: world (x, y) = (col + 0.5, -(row + 0.5)).
                let p = pos[j];
                Walk::From([p[0], -p[1]])
            }
            None => {
                let d = rows.dir[j];
                let t = d[0].hypot(d[1]);
                if t < MIN_TILT {
                    continue;
                }
                // Away from the light: image x by -dx, image y (up) by -dy, i.e. row by +dy.
                Walk::Fixed([-d[0] / t, d[1] / t])
            }
        };
        ratio.par_iter_mut().enumerate().for_each(|(i, r)| {
            let m = imax[i];
            *r = if m >= opts.min_lit {
                (grey_of(j, i) / m).min(1.5)
            } else {
                0.0
            };
        });
        best.par_chunks_mut(w)
            .zip(acc.par_chunks_mut(w))
            .enumerate()
            .for_each(|(row, (bst, ac))| {
                for col in 0..w {
                    let i = row * w + col;
                    if !mask[i] {
                        continue;
                    }
                    let here = ratio[i];
                    if here < opts.low {
                        continue;
                    }
                    let Some(d) = walk.at(col, row) else { continue };
                    // Step to the 8-neighbour nearest the walk direction.
                    let s = d[0].abs().max(d[1].abs());
                    let (nc, nr) = (
                        col as i64 + (d[0] / s).round() as i64,
                        row as i64 + (d[1] / s).round() as i64,
                    );
                    if nc < 0 || nr < 0 || nc >= w as i64 || nr >= h as i64 {
                        continue;
                    }
                    let ni = nr as usize * w + nc as usize;
                    let next = ratio[ni];
                    if imax[ni] < opts.min_lit || next > opts.shadow_ratio * here {
                        continue;
                    }
                    // The 8-neighbour step deviates from the ray by up to 22.5°, enough
                    // to cross the side of a shadow that runs along the ray. Two pixels
                    // down the exact ray must be in shadow too.
                    let far = bilinear(&ratio, w, h, col as f64 + 2.0 * d[0], row as f64 + 2.0 * d[1]);
                    if far.is_none_or(|v| v > opts.shadow_ratio * here) {
                        continue;
                    }
                    let step = (here - next).min(1.0);
                    if step < opts.low {
                        continue;
                    }
                    // Towards the epipole, in image x right / y up.
                    let u = [-d[0] as f32, d[1] as f32];
                    ac[col][0] += step * u[0];
                    ac[col][1] += step * u[1];
                    bst[col] = bst[col].max(step);
                }
            });
    }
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

/// Bilinear sample of a row-major plane at pixel coordinates (col, row) of pixel centres;
/// `None` outside the image.
fn bilinear(v: &[f32], w: usize, h: usize, col: f64, row: f64) -> Option<f32> {
    if col < 0.0 || row < 0.0 || col > (w - 1) as f64 || row > (h - 1) as f64 {
        return None;
    }
    let (c0, r0) = (col.floor() as usize, row.floor() as usize);
    let (c1, r1) = ((c0 + 1).min(w - 1), (r0 + 1).min(h - 1));
    let (tx, ty) = ((col - c0 as f64) as f32, (row - r0 as f64) as f32);
    let top = v[r0 * w + c0] * (1.0 - tx) + v[r0 * w + c1] * tx;
    let bot = v[r1 * w + c0] * (1.0 - tx) + v[r1 * w + c1] * tx;
    Some(top * (1.0 - ty) + bot * ty)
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
