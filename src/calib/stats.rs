//! Stack statistics the sphere finder works from, over the grey (BT.601) signal as
//! fractions of full scale: the mean and max composites, and the "static" image (a
//! per-pixel trimmed mean that drops each pixel's brightest frames, so highlights that
//! move with the light vanish while the spheres, which stay put, remain).

use rayon::prelude::*;

use crate::stack::Stack;

/// BT.601 luma weights, the grey used throughout (DiLiGenT's baseline uses the same).
pub const LUMA: [f32; 3] = [0.2989, 0.5870, 0.1140];

/// Grey value of pixel `i` of frame `k` as a fraction of full scale.
#[inline]
pub fn grey(stack: &Stack, k: usize, i: usize) -> f32 {
    let img = &stack.frames[k].image;
    let w = 1.0 / f32::from(stack.white_level.max(1));
    if img.channels == 1 {
        f32::from(img.data[i]) * w
    } else {
        let p = &img.data[i * 3..i * 3 + 3];
        (LUMA[0] * f32::from(p[0]) + LUMA[1] * f32::from(p[1]) + LUMA[2] * f32::from(p[2])) * w
    }
}

/// A grey frame as f32 (one frame at a time: never the whole stack).
pub fn grey_frame(stack: &Stack, k: usize) -> Vec<f32> {
    (0..stack.pixels()).map(|i| grey(stack, k, i)).collect()
}

/// Per-pixel (mean, max) over the stack.
pub fn mean_max(stack: &Stack) -> (Vec<f32>, Vec<f32>) {
    let n = stack.pixels();
    let k = stack.len().max(1) as f32;
    (0..n)
        .into_par_iter()
        .map(|i| {
            let mut s = 0.0;
            let mut m = 0.0f32;
            for f in 0..stack.len() {
                let g = grey(stack, f, i);
                s += g;
                m = m.max(g);
            }
            (s / k, m)
        })
        .unzip()
}

/// Per-pixel (static, max) over the stack. The static image is the mean after dropping
/// each pixel's brightest sixth of the frames (at least one when there are three or more):
/// a highlight visits a pixel in only a few frames, so it is dropped there.
pub fn static_max(stack: &Stack) -> (Vec<f32>, Vec<f32>) {
    let k = stack.len();
    let drop = if k >= 3 { k.div_ceil(6) } else { 0 };
    per_pixel(stack, |vals| {
        // Unstable is the stable order here: values equal under `total_cmp` have the
        // same bits. The mean sums in ascending order, so it keeps the full sort.
        vals.sort_unstable_by(f32::total_cmp);
        let keep = &vals[..k - drop];
        let mean = keep.iter().sum::<f32>() / keep.len().max(1) as f32;
        (mean, vals.last().copied().unwrap_or(0.0))
    })
    .into_iter()
    .unzip()
}

/// Per-pixel median over the stack: the scene without anything that moves with the light.
pub fn median(stack: &Stack) -> Vec<f32> {
    let k = stack.len();
    per_pixel(stack, |vals| {
        if k == 0 {
            return 0.0;
        }
        // A selection, not a sort: the order statistics are the sorted ones exactly, and
        // the full sort per pixel was a tenth of a calibration.
        let (below, &mut mid, _) = vals.select_nth_unstable_by(k / 2, f32::total_cmp);
        if k % 2 == 1 {
            mid
        } else {
            let lower = below.iter().copied().max_by(f32::total_cmp).unwrap_or(mid);
            0.5 * (lower + mid)
        }
    })
}

/// `reduce` applied to each pixel's grey values over the stack, in frame order, in a
/// buffer it may reorder (order statistics are what stay put while highlights move);
/// one buffer per thread.
fn per_pixel<T: Send>(stack: &Stack, reduce: impl Fn(&mut [f32]) -> T + Sync) -> Vec<T> {
    let k = stack.len();
    (0..stack.pixels())
        .into_par_iter()
        .map_init(
            || Vec::with_capacity(k),
            |vals: &mut Vec<f32>, i| {
                vals.clear();
                vals.extend((0..k).map(|f| grey(stack, f, i)));
                reduce(vals)
            },
        )
        .collect()
}

/// Robust noise level of an image: the scaled median absolute difference of horizontal
/// neighbours (edges are a small minority of pixels, so they do not move the median).
pub fn noise_sigma(img: &[f32], w: usize, h: usize) -> f32 {
    let mut d: Vec<f32> = (0..h)
        .flat_map(|y| (0..w.saturating_sub(1)).map(move |x| (y, x)))
        .step_by(3)
        .map(|(y, x)| (img[y * w + x + 1] - img[y * w + x]).abs())
        .collect();
    if d.is_empty() {
        return 0.0;
    }
    let mid = d.len() / 2;
    let (_, m, _) = d.select_nth_unstable_by(mid, f32::total_cmp);
    1.4826 * *m / std::f32::consts::SQRT_2
}

/// `ln(eps + v)`: brings a black sphere's faint rim against a dim wall up to the contrast
/// of a lit one, so one edge detector serves both. `eps` keeps noise in the dark from
/// being amplified without bound.
pub fn log_tone(img: &[f32], eps: f32) -> Vec<f32> {
    img.iter().map(|&v| (eps + v.max(0.0)).ln()).collect()
}

/// Value at quantile `q` (0..1) of `img`.
pub fn quantile(img: &[f32], q: f64) -> f32 {
    if img.is_empty() {
        return 0.0;
    }
    let mut v = img.to_vec();
    let k = ((v.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    let (_, m, _) = v.select_nth_unstable_by(k, f32::total_cmp);
    *m
}

/// Separable box blur of radius `r` (clamped edges).
pub fn box_blur(img: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    if r == 0 {
        return img.to_vec();
    }
    let mut tmp = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r).min(w - 1));
            let s: f32 = img[y * w + a..=y * w + b].iter().sum();
            tmp[y * w + x] = s / (b - a + 1) as f32;
        }
    }
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        for x in 0..w {
            let mut s = 0.0;
            for yy in a..=b {
                s += tmp[yy * w + x];
            }
            out[y * w + x] = s / (b - a + 1) as f32;
        }
    }
    out
}

/// Bilinear sample at continuous pixel position (x = col + 0.5 at a pixel centre).
pub fn bilinear(img: &[f32], w: usize, h: usize, x: f64, y: f64) -> f32 {
    let fx = (x - 0.5).clamp(0.0, (w - 1) as f64);
    let fy = (y - 0.5).clamp(0.0, (h - 1) as f64);
    let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (tx, ty) = ((fx - x0 as f64) as f32, (fy - y0 as f64) as f32);
    let a = img[y0 * w + x0] + (img[y0 * w + x1] - img[y0 * w + x0]) * tx;
    let b = img[y1 * w + x0] + (img[y1 * w + x1] - img[y1 * w + x0]) * tx;
    a + (b - a) * ty
}
