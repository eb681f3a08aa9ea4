//! Single-channel f32 planes and the weighted (normalised-convolution) Gaussian that every
//! RGBN filter is built on.
//!
//! Masks are handled by normalised convolution: a channel is multiplied by a weight
//! (the mask, or a confidence), both are blurred, and the blurred channel is divided by the
//! blurred weight. Pixels outside the mask therefore never bleed into the object, and the
//! image border behaves like a mask edge. Large blurs are computed on a 2×2-decimated
//! pyramid and interpolated back, so a Gaussian costs about the same at σ = 2 and σ = 64.

use rayon::prelude::*;

/// A row-major single-channel image, row 0 at the top.
#[derive(Debug, Clone, PartialEq)]
pub struct Plane {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Plane {
    pub fn new(width: usize, height: usize) -> Self {
        Self::filled(width, height, 0.0)
    }

    pub fn filled(width: usize, height: usize, value: f32) -> Self {
        Self {
            width,
            height,
            data: vec![value; width * height],
        }
    }

    pub fn from_fn(width: usize, height: usize, f: impl Fn(usize) -> f32 + Sync + Send) -> Self {
        let data = (0..width * height).into_par_iter().map(f).collect();
        Self { width, height, data }
    }

    /// A new plane of `f(value, other[i])` at every pixel, in parallel.
    pub fn map_with<T: Sync>(&self, other: &[T], f: impl Fn(f32, &T) -> f32 + Sync + Send) -> Self {
        Self {
            width: self.width,
            height: self.height,
            data: self
                .data
                .par_iter()
                .zip(other.par_iter())
                .map(|(&v, o)| f(v, o))
                .collect(),
        }
    }

    #[inline]
    pub fn at(&self, col: usize, row: usize) -> f32 {
        self.data[row * self.width + col]
    }

    /// Bilinear sample at continuous pixel coordinates (pixel centres at integers),
    /// clamped to the plane.
    #[inline]
    pub fn bilinear(&self, x: f32, y: f32) -> f32 {
        let (i0, i1, fx) = lerp_index(x, self.width);
        let (j0, j1, fy) = lerp_index(y, self.height);
        let a = self.at(i0, j0) * (1.0 - fx) + self.at(i1, j0) * fx;
        let b = self.at(i0, j1) * (1.0 - fx) + self.at(i1, j1) * fx;
        a * (1.0 - fy) + b * fy
    }

    pub fn is_finite(&self) -> bool {
        self.data.iter().all(|v| v.is_finite())
    }
}

/// Neighbouring integer indices and the fraction between them, clamped to `0..n`.
#[inline]
pub fn lerp_index(x: f32, n: usize) -> (usize, usize, f32) {
    let last = n.saturating_sub(1) as f32;
    let x = if x.is_finite() { x.clamp(0.0, last) } else { 0.0 };
    let i0 = x.floor() as usize;
    let i1 = (i0 + 1).min(n.saturating_sub(1));
    (i0, i1, x - i0 as f32)
}

/// Normalised 1-D Gaussian taps with radius ⌈3σ⌉ (σ in pixels); a single tap for σ ≈ 0.
pub fn gaussian_taps(sigma_px: f32) -> Vec<f32> {
    if sigma_px.is_nan() || sigma_px <= 0.05 {
        return vec![1.0];
    }
    let r = (3.0 * sigma_px).ceil() as i32;
    let mut t: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma_px * sigma_px)).exp())
        .collect();
    let s: f32 = t.iter().sum();
    t.iter_mut().for_each(|v| *v /= s);
    t
}

/// Convolve rows then columns with `taps`, treating everything outside the plane as 0.
pub fn convolve_separable(p: &Plane, taps: &[f32]) -> Plane {
    if taps.len() <= 1 {
        return p.clone();
    }
    let (w, h) = (p.width, p.height);
    let r = (taps.len() / 2) as isize;
    let mut tmp = vec![0.0f32; w * h];
    tmp.par_chunks_mut(w.max(1))
        .zip(p.data.par_chunks(w.max(1)))
        .for_each(|(out, row)| convolve_row(row, taps, out));
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w.max(1)).enumerate().for_each(|(y, orow)| {
        let lo = (y as isize - r).max(0) as usize;
        let hi = ((y as isize + r) as usize).min(h - 1);
        // The first row is stored, not added: reading a freshly allocated zero page
        // before writing it costs a second page fault and a TLB shootdown on every core.
        let tap = |yy: usize| taps[(yy as isize - y as isize + r) as usize];
        let (k0, src0) = (tap(lo), &tmp[lo * w..(lo + 1) * w]);
        for (o, s) in orow.iter_mut().zip(src0) {
            *o = k0 * s;
        }
        for yy in lo + 1..=hi {
            let k = tap(yy);
            let src = &tmp[yy * w..(yy + 1) * w];
            for (o, s) in orow.iter_mut().zip(src) {
                *o += k * s;
            }
        }
    });
    Plane {
        width: w,
        height: h,
        data: out,
    }
}

/// One row convolved with `taps` (zero outside the row) into `out`. The interior is
/// accumulated one tap at a time over the whole row (an axpy of a shifted slice), which
/// vectorises; a dot product per pixel would not, because a float sum may not be
/// reordered. The first tap is stored, not added (see the column pass).
fn convolve_row(row: &[f32], taps: &[f32], out: &mut [f32]) {
    let w = row.len();
    let r = taps.len() / 2;
    if w > 2 * r {
        let interior = &mut out[r..w - r];
        let n = interior.len();
        for (o, &v) in interior.iter_mut().zip(&row[..n]) {
            *o = taps[0] * v;
        }
        for (k, &t) in taps.iter().enumerate().skip(1) {
            let src = &row[k..k + interior.len()];
            for (o, &v) in interior.iter_mut().zip(src) {
                *o += t * v;
            }
        }
    }
    // The pixels whose window leaves the row: both ends, or all of a short row.
    let edges = if w > 2 * r {
        (0..r).chain(w - r..w)
    } else {
        (0..w).chain(0..0)
    };
    for x in edges {
        let lo = x.saturating_sub(r);
        let hi = (x + r).min(w - 1);
        let mut acc = 0.0;
        for xx in lo..=hi {
            acc += row[xx] * taps[xx + r - x];
        }
        out[x] = acc;
    }
}

/// Weighted 2×2 decimation: each coarse value is the weight-averaged value of its four
/// fine pixels, and the coarse weight is their mean weight.
pub fn downsample2(channels: &[Plane], weight: &Plane) -> (Vec<Plane>, Plane) {
    let (w, h) = (weight.width, weight.height);
    let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
    let mut coarse_w = Plane::new(cw, ch);
    let mut out: Vec<Plane> = channels.iter().map(|_| Plane::new(cw, ch)).collect();
    let mut per_row: Vec<(&mut [f32], Vec<&mut [f32]>)> = coarse_w
        .data
        .chunks_mut(cw.max(1))
        .map(|r| (r, Vec::with_capacity(channels.len())))
        .collect();
    for p in out.iter_mut() {
        for (y, r) in p.data.chunks_mut(cw.max(1)).enumerate() {
            per_row[y].1.push(r);
        }
    }
    per_row.par_iter_mut().enumerate().for_each(|(cy, (wrow, outs))| {
        let (y0, y1) = (2 * cy, (2 * cy + 1).min(h - 1));
        let (wr0, wr1) = (&weight.data[y0 * w..(y0 + 1) * w], &weight.data[y1 * w..(y1 + 1) * w]);
        for cx in 0..cw {
            let (x0, x1) = (2 * cx, (2 * cx + 1).min(w - 1));
            wrow[cx] = (wr0[x0] + wr0[x1] + wr1[x0] + wr1[x1]) / 4.0;
        }
        for (c, o) in channels.iter().zip(outs.iter_mut()) {
            let (r0, r1) = (&c.data[y0 * w..(y0 + 1) * w], &c.data[y1 * w..(y1 + 1) * w]);
            for cx in 0..cw {
                let (x0, x1) = (2 * cx, (2 * cx + 1).min(w - 1));
                let s = wr0[x0] * r0[x0] + wr0[x1] * r0[x1] + wr1[x0] * r1[x0] + wr1[x1] * r1[x1];
                let sw = wr0[x0] + wr0[x1] + wr1[x0] + wr1[x1];
                o[cx] = if sw > 0.0 { s / sw } else { 0.0 };
            }
        }
    });
    (out, coarse_w)
}

/// Continuous coarse coordinate of fine pixel `x` for a decimation by `factor`.
#[inline]
pub fn fine_to_coarse(x: usize, factor: usize) -> f32 {
    (x as f32 - (factor as f32 - 1.0) * 0.5) / factor as f32
}

/// Bilinear, weight-aware interpolation of a coarse level back to `width × height`: coarse
/// pixels with zero weight (outside the mask) do not pull the result towards zero.
///
/// Separable: the weighted bilinear `Σ b·w·c / Σ b·w` is the bilinear of `w·c` over the
/// bilinear of `w`, so each fine row interpolates two coarse rows once and then every fine
/// pixel blends two coarse columns (the same value as [`sample_weighted`], in a few flops).
pub fn upsample(coarse: &[Plane], coarse_w: &Plane, factor: usize, width: usize, height: usize) -> Vec<Plane> {
    if factor == 1 {
        return coarse.to_vec();
    }
    let mut out: Vec<Plane> = coarse.iter().map(|_| Plane::new(width, height)).collect();
    // Row y of every output channel, gathered so one task fills one fine row of all.
    let mut per_row: Vec<Vec<&mut [f32]>> = (0..height).map(|_| Vec::with_capacity(coarse.len())).collect();
    for p in out.iter_mut() {
        for (y, r) in p.data.chunks_mut(width.max(1)).enumerate() {
            per_row[y].push(r);
        }
    }
    let cols = ColumnTaps::new(width, factor, coarse_w.width);
    per_row.par_iter_mut().enumerate().for_each_init(
        || UpsampleScratch::new(coarse.len(), coarse_w.width),
        |scratch, (y, outs)| {
            scratch.interpolate_row(coarse, coarse_w, fine_to_coarse(y, factor));
            for (c, o) in outs.iter_mut().enumerate() {
                scratch.blend_columns(&cols, c, o);
            }
        },
    );
    out
}

/// For every fine column: the two coarse columns it lies between and the fraction.
#[derive(Debug, Clone)]
pub struct ColumnTaps {
    pub i0: Vec<u32>,
    pub i1: Vec<u32>,
    pub fx: Vec<f32>,
}

impl ColumnTaps {
    pub fn new(width: usize, factor: usize, coarse_width: usize) -> Self {
        let mut t = Self {
            i0: Vec::with_capacity(width),
            i1: Vec::with_capacity(width),
            fx: Vec::with_capacity(width),
        };
        for x in 0..width {
            let (i0, i1, fx) = lerp_index(fine_to_coarse(x, factor), coarse_width);
            t.i0.push(i0 as u32);
            t.i1.push(i1 as u32);
            t.fx.push(fx);
        }
        t
    }
}

/// One coarse row interpolated vertically: `w·c` per channel and `w`.
#[derive(Debug, Clone)]
pub struct UpsampleScratch {
    pub wc: Vec<Vec<f32>>,
    pub w: Vec<f32>,
}

impl UpsampleScratch {
    pub fn new(channels: usize, coarse_width: usize) -> Self {
        Self {
            wc: vec![vec![0.0; coarse_width]; channels],
            w: vec![0.0; coarse_width],
        }
    }

    /// Interpolate coarse rows around coarse coordinate `v`.
    pub fn interpolate_row(&mut self, coarse: &[Plane], coarse_w: &Plane, v: f32) {
        let cw = coarse_w.width;
        let (j0, j1, fy) = lerp_index(v, coarse_w.height);
        let (a, b) = (1.0 - fy, fy);
        let w0 = &coarse_w.data[j0 * cw..(j0 + 1) * cw];
        let w1 = &coarse_w.data[j1 * cw..(j1 + 1) * cw];
        for i in 0..cw {
            self.w[i] = a * w0[i] + b * w1[i];
        }
        for (c, p) in coarse.iter().enumerate() {
            let r0 = &p.data[j0 * cw..(j0 + 1) * cw];
            let r1 = &p.data[j1 * cw..(j1 + 1) * cw];
            let out = &mut self.wc[c];
            for i in 0..cw {
                out[i] = a * w0[i] * r0[i] + b * w1[i] * r1[i];
            }
        }
    }

    /// Fine row of channel `c` from the interpolated coarse row.
    pub fn blend_columns(&self, cols: &ColumnTaps, c: usize, out: &mut [f32]) {
        let wc = &self.wc[c];
        for (x, o) in out.iter_mut().enumerate() {
            let (i0, i1, fx) = (cols.i0[x] as usize, cols.i1[x] as usize, cols.fx[x]);
            let sw = (1.0 - fx) * self.w[i0] + fx * self.w[i1];
            let acc = (1.0 - fx) * wc[i0] + fx * wc[i1];
            *o = if sw > 1e-12 { acc / sw } else { 0.0 };
        }
    }

    /// Fine row of channels 0 and 1 together (one weight blend for both).
    pub fn blend_pair(&self, cols: &ColumnTaps, out0: &mut [f32], out1: &mut [f32]) {
        let (a0, a1) = (&self.wc[0], &self.wc[1]);
        for x in 0..out0.len() {
            let (i0, i1, fx) = (cols.i0[x] as usize, cols.i1[x] as usize, cols.fx[x]);
            let sw = (1.0 - fx) * self.w[i0] + fx * self.w[i1];
            if sw > 1e-12 {
                let inv = 1.0 / sw;
                out0[x] = ((1.0 - fx) * a0[i0] + fx * a0[i1]) * inv;
                out1[x] = ((1.0 - fx) * a1[i0] + fx * a1[i1]) * inv;
            } else {
                out0[x] = 0.0;
                out1[x] = 0.0;
            }
        }
    }
}

/// Weight-normalised bilinear sample of several channels at coarse coordinates (u, v).
#[inline]
pub fn sample_weighted(coarse: &[Plane], coarse_w: &Plane, u: f32, v: f32) -> [f32; 4] {
    let (i0, i1, fx) = lerp_index(u, coarse_w.width);
    let (j0, j1, fy) = lerp_index(v, coarse_w.height);
    let taps = [
        (i0, j0, (1.0 - fx) * (1.0 - fy)),
        (i1, j0, fx * (1.0 - fy)),
        (i0, j1, (1.0 - fx) * fy),
        (i1, j1, fx * fy),
    ];
    let mut acc = [0.0f32; 4];
    let mut sw = 0.0;
    for (x, y, b) in taps {
        let wt = b * coarse_w.at(x, y);
        sw += wt;
        for (c, p) in coarse.iter().enumerate().take(4) {
            acc[c] += wt * p.at(x, y);
        }
    }
    if sw > 1e-12 {
        acc.iter_mut().for_each(|a| *a /= sw);
    } else {
        acc = [0.0; 4];
    }
    acc
}

/// A Gaussian-smoothed level kept at its decimated resolution: `channels` are already
/// normalised by `weight` (0 where the weight vanished), pixel spacing `factor` fine px.
#[derive(Debug, Clone)]
pub struct Smoothed {
    pub factor: usize,
    pub channels: Vec<Plane>,
    pub weight: Plane,
}

/// The decimation that keeps the residual blur ≥ 1.5 coarse pixels, so that bilinear
/// interpolation back to full resolution is invisible.
pub fn factor_for_sigma(sigma_px: f32) -> usize {
    let mut f = 1usize;
    while sigma_px / (2 * f) as f32 >= 1.5 && f < 64 {
        f *= 2;
    }
    f
}

/// Weighted Gaussian of several channels at σ (fine pixels), on the pyramid level that
/// `factor_for_sigma` picks. `weight` is typically the mask as 0/1.
pub fn smooth_weighted(channels: &[Plane], weight: &Plane, sigma_px: f32) -> Smoothed {
    let factor = factor_for_sigma(sigma_px);
    let mut ch = channels.to_vec();
    let mut wt = weight.clone();
    let mut f = 1;
    while f < factor {
        let (c, w) = downsample2(&ch, &wt);
        ch = c;
        wt = w;
        f *= 2;
    }
    blur_decimated(&ch, &wt, factor, sigma_px)
}

/// The raw (unblurred) decimations of `channels` at factors 1, 2, 4, ..., `max_factor`,
/// so that several blurs can share them (each [`smooth_weighted`] would decimate again).
pub fn decimations(channels: &[Plane], weight: &Plane, max_factor: usize) -> Vec<(Vec<Plane>, Plane)> {
    let mut out = vec![(channels.to_vec(), weight.clone())];
    let mut f = 1;
    while f < max_factor {
        let (c, w) = {
            let (c, w) = &out[out.len() - 1];
            downsample2(c, w)
        };
        out.push((c, w));
        f *= 2;
    }
    out
}

/// [`smooth_weighted`] from a precomputed decimation list ([`decimations`]).
pub fn smooth_weighted_from(decimated: &[(Vec<Plane>, Plane)], sigma_px: f32) -> Smoothed {
    let factor = factor_for_sigma(sigma_px);
    let k = (factor.trailing_zeros() as usize).min(decimated.len() - 1);
    let (ch, wt) = &decimated[k];
    blur_decimated(ch, wt, 1 << k, sigma_px)
}

/// The Gaussian blur of already-decimated channels (`factor` fine pixels per sample).
fn blur_decimated(ch: &[Plane], wt: &Plane, factor: usize, sigma_px: f32) -> Smoothed {
    // The 2×2 boxes already blurred by variance (f²-1)/12 fine px².
    let box_var = ((factor * factor) as f32 - 1.0) / 12.0;
    let sigma_c = ((sigma_px * sigma_px - box_var).max(0.0)).sqrt() / factor as f32;
    let taps = gaussian_taps(sigma_c);
    let mut planes: Vec<Plane> = ch
        .iter()
        .map(|c| {
            let mut p = c.clone();
            p.data.iter_mut().zip(&wt.data).for_each(|(v, w)| *v *= w);
            p
        })
        .collect();
    planes.push(wt.clone());
    let mut blurred: Vec<Plane> = planes.iter().map(|p| convolve_separable(p, &taps)).collect();
    let sw = blurred.pop().unwrap_or_else(|| Plane::new(wt.width, wt.height));
    let channels = blurred
        .into_iter()
        .map(|mut p| {
            p.data.par_iter_mut().zip(sw.data.par_iter()).for_each(|(v, w)| {
                *v = if *w > 1e-6 { *v / w } else { 0.0 };
            });
            p
        })
        .collect();
    Smoothed {
        factor,
        channels,
        weight: sw,
    }
}

impl Smoothed {
    /// The smoothed channels at full resolution.
    pub fn full(&self, width: usize, height: usize) -> Vec<Plane> {
        upsample(&self.channels, &self.weight, self.factor, width, height)
    }
}

/// Transpose a plane (rows become columns), so column passes can run as row passes.
pub fn transpose(p: &Plane) -> Plane {
    let mut out = Plane {
        width: 0,
        height: 0,
        data: Vec::new(),
    };
    transpose_into(p, &mut out);
    out
}

/// [`transpose`] into `out`, reusing its buffer when it is already the right size: a
/// filter that transposes back and forth then touches fresh memory (page faults and
/// kernel zeroing, as costly as the copy itself) only once.
pub fn transpose_into(p: &Plane, out: &mut Plane) {
    transpose_cells(&p.data, p.width, p.height, &mut out.data);
    out.width = p.height;
    out.height = p.width;
}

/// Transpose a `width`×`height` row-major image of any cell type into `out` (resized only
/// when its length differs), in 32×32 blocks so that both sides stay in cache.
pub fn transpose_cells<T: Copy + Default + Send + Sync>(src: &[T], width: usize, height: usize, out: &mut Vec<T>) {
    let (w, h) = (width, height);
    const B: usize = 32;
    if out.len() != w * h {
        *out = vec![T::default(); w * h];
    }
    out.par_chunks_mut(h.max(1) * B).enumerate().for_each(|(bx, chunk)| {
        let x0 = bx * B;
        let x1 = (x0 + B).min(w);
        for y0 in (0..h).step_by(B) {
            let y1 = (y0 + B).min(h);
            for x in x0..x1 {
                for y in y0..y1 {
                    chunk[(x - x0) * h + y] = src[y * w + x];
                }
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taps_sum_to_one_and_match_variance() {
        let t = gaussian_taps(2.0);
        let s: f32 = t.iter().sum();
        assert!((s - 1.0).abs() < 1e-5);
        let r = (t.len() / 2) as f32;
        let var: f32 = t.iter().enumerate().map(|(i, v)| v * (i as f32 - r).powi(2)).sum();
        assert!((var - 4.0).abs() < 0.05, "{var}");
    }

    #[test]
    fn weighted_blur_ignores_masked_out_pixels() {
        // Left half 1 inside the mask, right half garbage outside it.
        let (w, h) = (40, 20);
        let v = Plane::from_fn(w, h, |i| if i % w < 20 { 1.0 } else { 1000.0 });
        let m = Plane::from_fn(w, h, |i| if i % w < 20 { 1.0 } else { 0.0 });
        for sigma in [1.0, 5.0, 12.0] {
            let s = smooth_weighted(std::slice::from_ref(&v), &m, sigma);
            let full = s.full(w, h);
            for y in 0..h {
                for x in 0..18 {
                    assert!((full[0].at(x, y) - 1.0).abs() < 1e-4, "σ={sigma} {x},{y}");
                }
            }
        }
    }

    #[test]
    fn pyramid_blur_matches_direct_blur() {
        let (w, h) = (96, 64);
        let v = Plane::from_fn(w, h, |i| (((i % w) as f32) * 0.2).sin() + ((i / w) as f32 * 0.05).cos());
        let m = Plane::filled(w, h, 1.0);
        let sigma = 7.0;
        let fast = smooth_weighted(std::slice::from_ref(&v), &m, sigma);
        assert!(fast.factor > 1);
        let fast = fast.full(w, h);
        let taps = gaussian_taps(sigma);
        let num = convolve_separable(&v, &taps);
        let den = convolve_separable(&m, &taps);
        let mut err = 0.0f32;
        for y in 10..h - 10 {
            for x in 10..w - 10 {
                let d = num.at(x, y) / den.at(x, y);
                err = err.max((fast[0].at(x, y) - d).abs());
            }
        }
        // The signal spans 4 units; interpolating the decimated level costs ~1% of that.
        assert!(err < 0.05, "max err {err}");
    }

    #[test]
    fn transpose_round_trips() {
        let p = Plane::from_fn(37, 53, |i| i as f32);
        let t = transpose(&p);
        assert_eq!(t.at(5, 7), p.at(7, 5));
        assert_eq!(transpose(&t), p);
    }
}
