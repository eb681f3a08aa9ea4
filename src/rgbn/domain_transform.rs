//! The fast joint bilateral: Gastal & Oliveira's domain transform (SIGGRAPH 2011), in
//! its normalised-convolution form.
//!
//! Why this and not a permutohedral lattice: our guide has 6 range dimensions (L*a*b* and
//! the normal) and styles must filter 3 Mpx in well under a second on two cores. The
//! domain transform costs O(pixels × channels) per pass regardless of the guide's
//! dimension, and has no hash table. Neighbours whose guide differs by ΔG (in σ_r
//! units) are `sqrt(1 + (σ_s·ΔG)²)` apart: path length in the lifted space
//! `(x, σ_s·G)` that the bilateral measures distances in. Gastal & Oliveira add the two
//! (`1 + σ_s·|ΔG|`, an ℓ1 metric); that makes a smooth ramp of slope g look
//! `(1 + σ_s g)` times longer where the bilateral sees `sqrt(1 + σ_s² g²)`, and it adds
//! up sensor noise to first order. With the ℓ2 step the filter equals the Gaussian
//! bilateral on ramps and differs only across steps (geodesic versus chord distance).
//! Mask edges are infinitely long, so nothing crosses them.
//! Across moderate steps (a fraction of σ_r to a few σ_r) that difference reaches a few
//! percent, so `bilateral.rs` takes exact sums there (`bilateral_lanes.rs`); its tests
//! measure both against the brute-force reference.

use rayon::prelude::*;

use super::plane::{transpose_cells, Plane};
use super::reuse::{self, Pool};

/// Distance across a mask edge: large enough that `a^d` underflows to 0.
const CUT: f32 = 1.0e4;

/// Geodesic distances between horizontal and vertical neighbours, in pixels of the
/// transformed domain: `dh[i]` joins pixel i to its left neighbour, `dv[i]` to the one above.
#[derive(Debug, Clone)]
pub struct DomainDistances {
    pub width: usize,
    pub height: usize,
    pub dh: Vec<f32>,
    pub dv: Vec<f32>,
}

impl DomainDistances {
    /// From a guide of `dims` values per pixel already divided by their range σ, so that
    /// one unit of Euclidean guide distance is one σ_r.
    pub fn new(width: usize, height: usize, guide: &[f32], dims: usize, mask: &[bool], sigma_spatial_px: f32) -> Self {
        let n = width * height;
        let d2 = |i: usize, j: usize| -> f32 {
            let mut s = 0.0;
            for k in 0..dims {
                let d = guide[i * dims + k] - guide[j * dims + k];
                s += d * d;
            }
            s
        };
        let dist = |i: usize, j: usize| -> f32 {
            if !mask[i] || !mask[j] {
                return CUT;
            }
            (1.0 + sigma_spatial_px * sigma_spatial_px * d2(i, j)).sqrt()
        };
        let (mut dh, mut dv) = (reuse::floats(n), reuse::floats(n));
        dh.par_iter_mut()
            .enumerate()
            .for_each(|(i, o)| *o = if i % width == 0 { CUT } else { dist(i, i - 1) });
        dv.par_iter_mut()
            .enumerate()
            .for_each(|(i, o)| *o = if i < width { CUT } else { dist(i, i - width) });
        Self { width, height, dh, dv }
    }
}

impl Drop for DomainDistances {
    fn drop(&mut self) {
        reuse::FLOATS.keep(std::mem::take(&mut self.dh));
        reuse::FLOATS.keep(std::mem::take(&mut self.dv));
    }
}

/// Planes filtered together: four values per pixel, interleaved, so that one pass over a
/// row (window bounds, prefix sums, box sums) and one transposition serve all of them,
/// and the sums run in vector lanes.
type Quad = [f32; 4];

/// Normalised-convolution domain-transform filter (Gastal & Oliveira §5.1) of
/// `channels` with per-pixel `weight`: three passes of a box in the transformed domain
/// (radii falling by halves, variances adding up to σ_s²), rows then columns each time,
/// applied to `weight·value` and to `weight`, and divided at the end. Three boxes make a
/// close Gaussian in smooth regions (the recursive variant's exponential kernel has heavy
/// tails, which made it disagree with the Gaussian bilateral by several percent near
/// silhouettes). Returns the filtered weight, so callers can tell where no data reached.
pub fn filter(channels: &mut [Plane], weight: &Plane, d: &DomainDistances, sigma_spatial_px: f32) -> Plane {
    let (w, h) = (d.width, d.height);
    // Column passes read the vertical distances column by column.
    let mut dv_t = Vec::new();
    transpose_cells(&d.dv, w, h, &mut dv_t);
    // Planes 0..channels are weight·value, the last one is the weight itself. The
    // weight's group (the last) goes first, so that every group divides by it at once.
    let planes = channels.len() + 1;
    let groups: Vec<Vec<usize>> = (0..planes)
        .collect::<Vec<_>>()
        .chunks(4)
        .rev()
        .map(<[usize]>::to_vec)
        .collect();
    let mut sw = Plane::new(0, 0);
    let mut spare = QUADS.take_or(w * h, [0.0; 4]);
    for group in &groups {
        let mut quads = QUADS.take_or(w * h, [0.0; 4]);
        quads.par_iter_mut().enumerate().for_each(|(i, q)| {
            let wt = weight.data[i];
            *q = [0.0; 4];
            for (slot, &p) in q.iter_mut().zip(group) {
                *slot = channels.get(p).map_or(wt, |c| c.data[i] * wt);
            }
        });
        boxes(&mut quads, &mut spare, (w, h), (&d.dh, &dv_t), sigma_spatial_px);
        if sw.data.is_empty() {
            let k = group.len() - 1;
            sw = Plane {
                width: w,
                height: h,
                data: quads.par_iter().map(|q| q[k]).collect(),
            };
        }
        let values = channels.len();
        for (k, &p) in group.iter().enumerate().filter(|&(_, &p)| p < values) {
            channels[p]
                .data
                .par_iter_mut()
                .zip(quads.par_iter())
                .zip(sw.data.par_iter())
                .for_each(|((o, q), s)| {
                    *o = if *s > 1e-9 { q[k] / s } else { 0.0 };
                });
        }
        QUADS.keep(quads);
    }
    QUADS.keep(spare);
    sw
}

/// The filter's two image-sized buffers (100 MiB at 2048×1536), kept for the next call.
static QUADS: Pool<Quad> = Pool::new(512 << 20);

/// The three box passes, rows and columns, of [`filter`] on the row-major `quads` (a
/// `size.0`×`size.1` image; `spare` is the other buffer of the passes that change the
/// layout), with the neighbour distances `dist` along the rows and along the columns
/// (the latter column-major).
fn boxes(quads: &mut Vec<Quad>, spare: &mut Vec<Quad>, size: (usize, usize), dist: (&[f32], &[f32]), sigma_px: f32) {
    const PASSES: usize = 3;
    let (w, h) = size;
    // Gastal & Oliveira's schedule: σ_i = σ_s √3 2^(N−i) / √(4^N − 1), i = 1..N, so the
    // variances add up to σ_s² and the last, narrowest pass evens out the stripes that a
    // wide separable pass leaves along diagonal edges. A box of radius √3 σ_i has
    // variance σ_i².
    // A pass along the lines of the current layout runs in place; a pass across them
    // reads strips of lines and writes them out in the other layout, so the layout
    // changes with no transposition of its own. Even iterations run columns first, so
    // that consecutive passes share a layout.
    let mut column_major = false;
    for it in 1..=PASSES {
        let n = PASSES as i32;
        let sigma_i = sigma_px.max(0.0) * 3f32.sqrt() * 2f32.powi(n - it as i32) / (4f32.powi(n) - 1.0).sqrt();
        let radius = 3f32.sqrt() * sigma_i;
        let order = if it % 2 == 1 { [false, true] } else { [true, false] };
        for columns in order {
            // The current layout's line length and count, and the coordinates along the
            // pass's direction.
            let (len, lines) = if column_major { (h, w) } else { (w, h) };
            let c = if columns { dist.1 } else { dist.0 };
            if columns == column_major {
                box_rows(quads, c, len, radius);
            } else {
                box_across(quads, (len, lines), c, spare, radius);
                std::mem::swap(quads, spare);
                column_major = !column_major;
            }
        }
    }
    if column_major {
        transpose_cells(quads, h, w, spare);
        std::mem::swap(quads, spare);
    }
}

/// Replace every value by its box integral over `[t - radius, t + radius]` in the
/// transformed domain, `t` being its own coordinate. Each pixel owns a cell of width 1
/// around its coordinate and the two boundary cells count by their overlap, so the box
/// has exactly variance radius²/3 in flat regions (a whole-pixel box would be off by up
/// to 30% at σ = 3). The four interleaved planes share the coordinates, so each window
/// is found once for all of them.
fn box_rows(quads: &mut [Quad], dist: &[f32], row_len: usize, radius: f32) {
    let r = f64::from(radius.max(0.5));
    let len = row_len.max(1);
    let avx2 = crate::cpu::avx2_available();
    quads
        .par_chunks_mut(len)
        .zip(dist.par_chunks(len))
        .for_each_init(Scratch::default, |scratch, (row, d)| box_line(avx2, row, d, scratch, r));
}

/// [`box_rows`] across the lines of `src` (`size` = line length, line count): strips of
/// [`STRIP`] columns are gathered into lines of `dst` (which is then the transposed
/// image) and boxed there, in cache; `dist` holds the distances along the columns,
/// column-major.
fn box_across(src: &[Quad], size: (usize, usize), dist: &[f32], dst: &mut Vec<Quad>, radius: f32) {
    /// Columns per strip: two cache lines of every source line.
    const STRIP: usize = 8;
    let (sw, sh) = size;
    let r = f64::from(radius.max(0.5));
    let avx2 = crate::cpu::avx2_available();
    // `filter` hands in a buffer of the image's size; anything else is replaced.
    if dst.len() != src.len() {
        *dst = vec![[0.0; 4]; src.len()];
    }
    if sw == 0 || sh == 0 {
        return;
    }
    dst.par_chunks_mut(STRIP * sh)
        .enumerate()
        .for_each_init(Scratch::default, |scratch, (s, out)| {
            let x0 = s * STRIP;
            let cols = out.len() / sh;
            for (y, line) in src.chunks_exact(sw).enumerate() {
                for (j, &q) in line[x0..x0 + cols].iter().enumerate() {
                    out[j * sh + y] = q;
                }
            }
            for (j, col) in out.chunks_exact_mut(sh).enumerate() {
                let x = x0 + j;
                box_line(avx2, col, &dist[x * sh..(x + 1) * sh], scratch, r);
            }
        });
}

/// [`box_row`] in the build for this CPU.
#[inline(always)]
fn box_line(avx2: bool, row: &mut [Quad], dist: &[f32], scratch: &mut Scratch, r: f64) {
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2` comes from `avx2_available`, which checked AVX2 at run time.
        #[allow(unsafe_code)]
        unsafe {
            box_row_avx2(row, dist, scratch, r)
        };
        return;
    }
    let _ = avx2;
    box_row(row, dist, scratch, r);
}

/// A line's coordinates and prefix sums, reused from one line to the next.
#[derive(Default)]
struct Scratch {
    coord: Vec<f64>,
    prefix: Vec<[f64; 4]>,
}

/// [`box_row`] compiled for AVX2, where a pixel's four f64 sums are one register. The
/// same operations in the same order (no fused multiply-adds), so the results are
/// identical to the portable build's.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(unsafe_code)]
unsafe fn box_row_avx2(row: &mut [Quad], dist: &[f32], scratch: &mut Scratch, r: f64) {
    box_row(row, dist, scratch, r);
}

/// One row of [`box_rows`]: `dist` joins each pixel to the previous one.
#[inline(always)]
fn box_row(row: &mut [Quad], dist: &[f32], scratch: &mut Scratch, r: f64) {
    let norm = 1.0 / (2.0 * r);
    let n = dist.len();
    let Scratch { coord, prefix } = scratch;
    // Transformed-domain coordinates, in f64 so that long rows keep the sub-pixel
    // differences; sized once per line length and written by index.
    coord.resize(n, 0.0);
    let mut t = 0.0f64;
    for (x, (c, &d)) in coord.iter_mut().zip(dist).enumerate() {
        if x > 0 {
            t += f64::from(d);
        }
        *c = t;
    }
    let c = &coord[..];
    prefix.resize(n + 1, [0.0; 4]);
    let mut acc = [0.0f64; 4];
    for (p, v) in prefix[1..].iter_mut().zip(row.iter()) {
        for k in 0..4 {
            acc[k] += f64::from(v[k]);
        }
        *p = acc;
    }
    let prefix = &prefix[..];
    let overlap = |i: usize, a: f64, b: f64| -> f64 { ((c[i] + 0.5).min(b) - (c[i] - 0.5).max(a)).clamp(0.0, 1.0) };
    let (mut lo, mut hi) = (0usize, 0usize);
    for x in 0..n {
        let (a, b) = (c[x] - r, c[x] + r);
        while c[lo] + 0.5 <= a {
            lo += 1;
        }
        if hi < x {
            hi = x;
        }
        while hi + 1 < n && c[hi + 1] - 0.5 < b {
            hi += 1;
        }
        // `(prefix[hi + 1] − prefix[lo])·whole + v[lo]·at_lo + v[hi]·at_hi`, the input
        // values coming back as prefix differences (the row is overwritten).
        let (whole, at_lo, at_hi) = if lo == hi {
            (0.0, overlap(lo, a, b) * norm, 0.0)
        } else {
            (
                norm,
                -(1.0 - overlap(lo, a, b)) * norm,
                -(1.0 - overlap(hi, a, b)) * norm,
            )
        };
        let (p_lo, p_lo1, p_hi, p_hi1) = (prefix[lo], prefix[lo + 1], prefix[hi], prefix[hi + 1]);
        let mut o = [0.0f32; 4];
        for k in 0..4 {
            o[k] = ((p_hi1[k] - p_lo[k]) * whole + (p_lo1[k] - p_lo[k]) * at_lo + (p_hi1[k] - p_hi[k]) * at_hi) as f32;
        }
        row[x] = o;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_stays_constant_and_edges_hold() {
        let (w, h) = (30, 20);
        let mask = vec![true; w * h];
        // Guide: a hard step at x = 15 of 10 σ_r.
        let guide: Vec<f32> = (0..w * h).map(|i| if i % w < 15 { 0.0 } else { 10.0 }).collect();
        let d = DomainDistances::new(w, h, &guide, 1, &mask, 4.0);
        let mut c = vec![
            Plane::filled(w, h, 2.5),
            Plane::from_fn(w, h, |i| if i % w < 15 { 0.0 } else { 1.0 }),
        ];
        filter(&mut c, &Plane::filled(w, h, 1.0), &d, 4.0);
        assert!(c[0].data.iter().all(|v| (v - 2.5).abs() < 1e-4));
        for y in 0..h {
            assert!(c[1].at(14, y) < 0.01 && c[1].at(15, y) > 0.99);
        }
    }

    #[test]
    fn impulse_response_has_the_requested_sigma() {
        let (w, h) = (201, 1);
        let mask = vec![true; w];
        let d = DomainDistances::new(w, h, &vec![0.0; w], 1, &mask, 6.0);
        let mut c = vec![Plane::from_fn(w, h, |i| if i == 100 { 1.0 } else { 0.0 })];
        filter(&mut c, &Plane::filled(w, h, 1.0), &d, 6.0);
        let sum: f32 = c[0].data.iter().sum();
        let var: f32 = c[0]
            .data
            .iter()
            .enumerate()
            .map(|(i, v)| v * (i as f32 - 100.0).powi(2))
            .sum::<f32>()
            / sum;
        assert!((var.sqrt() - 6.0).abs() < 0.1, "σ = {}", var.sqrt());
    }

    /// More planes than one interleaved group holds are filtered group by group, each
    /// exactly as it would be alone (non-square, so that a mixed-up layout shows).
    #[test]
    fn every_group_matches_filtering_alone() {
        let (w, h) = (37, 23);
        let mask: Vec<bool> = (0..w * h).map(|i| (i % w + i / w) % 11 != 0).collect();
        let guide: Vec<f32> = (0..w * h)
            .map(|i| ((i % w) as f32 * 0.3).sin() + (i / w) as f32 * 0.05)
            .collect();
        let d = DomainDistances::new(w, h, &guide, 1, &mask, 2.5);
        let weight = Plane::from_fn(w, h, |i| if mask[i] { 0.5 + (i % 7) as f32 * 0.1 } else { 0.0 });
        let planes: Vec<Plane> = (0..5)
            .map(|k| Plane::from_fn(w, h, |i| ((i * (k + 3)) % 17) as f32 / 17.0))
            .collect();
        let mut together = planes.clone();
        let sw = filter(&mut together, &weight, &d, 2.5);
        for (k, p) in planes.iter().enumerate() {
            let mut alone = vec![p.clone()];
            let sw1 = filter(&mut alone, &weight, &d, 2.5);
            assert_eq!(sw1, sw);
            for i in 0..w * h {
                assert!(
                    (alone[0].data[i] - together[k].data[i]).abs() < 1e-6,
                    "plane {k} at {i}"
                );
            }
        }
    }

    /// Empty images (no rows, or rows of no pixels) come back empty, in every layout.
    #[test]
    fn empty_images_filter_to_nothing() {
        for (w, h) in [(0, 5), (5, 0), (0, 0)] {
            let mask = vec![true; w * h];
            let d = DomainDistances::new(w, h, &[], 0, &mask, 3.0);
            let mut c = vec![Plane::new(w, h)];
            let sw = filter(&mut c, &Plane::new(w, h), &d, 3.0);
            assert!(sw.data.is_empty() && c[0].data.is_empty());
        }
    }
}
