//! Felzenszwalb–Huttenlocher graph segmentation (IJCV 2004) on colour and normal.
//!
//! Pixels are graph nodes, 8-connected inside the mask; an edge weighs
//! `sqrt((w_c ΔE)² + (w_n |Δn|)²)` with ΔE the CIE L*a*b* distance of the pre-smoothed
//! albedo and |Δn| the chord between pre-smoothed unit normals. Edges are taken in
//! increasing weight and two components merge when the edge is no heavier than either
//! one's internal difference plus `k / size`. Components smaller than `min_size` are then
//! merged along the lightest remaining edges. Labels are numbered by decreasing size, so
//! label 0 is the largest region, which keeps `--segment-style 0=...` stable.

use std::collections::HashMap;

use rayon::prelude::*;

use super::counting_sort::bucket_by;
use super::filter::{gradient_of_normal, normal_of_gradient, NZ_MIN};
use super::lab::lab_from_linear_rgb_each;
use super::plane::gaussian_taps;
use super::Rgbn;

/// Label of pixels outside the mask.
pub const NO_SEGMENT: u32 = u32::MAX;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentParams {
    /// Gaussian pre-smoothing of colour and normals, pixels.
    pub sigma_px: f32,
    /// Weight of one ΔE of colour difference.
    pub colour_weight: f32,
    /// Weight of a unit chord between normals (0.52 is 30°).
    pub normal_weight: f32,
    /// Scale of the merge threshold, in weight units × pixels: larger k, larger regions.
    pub k: f32,
    /// Regions smaller than this many pixels are merged into a neighbour.
    pub min_size: usize,
}

impl Default for SegmentParams {
    fn default() -> Self {
        Self {
            sigma_px: 0.8,
            colour_weight: 1.0,
            normal_weight: 40.0,
            k: 400.0,
            min_size: 200,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Segmentation {
    pub width: usize,
    pub height: usize,
    /// Per pixel: 0 = the largest region, ...; [`NO_SEGMENT`] outside the mask.
    pub labels: Vec<u32>,
    /// Pixel count per label.
    pub sizes: Vec<usize>,
}

/// Buckets of the counting sort: edge weights by the top bits of their f32 pattern
/// (which for non-negative floats orders like the value), 2^(23 - SHIFT_MANTISSA)
/// buckets per octave from 2^-8 to 2^8; bucket 0 also takes every lighter edge and the
/// last bucket every heavier one. Buckets only split the sort: edges are then sorted by
/// their exact weight inside each bucket. Merging on quantised weights is not an option:
/// a large component's threshold exceeds its last merged weight by only k/|C| (0.001 at
/// 300 000 px), so with any step above that, ties decide which regions grow (at 1/64,
/// 159 regions on the demo scene instead of 96).
const BUCKET_SHIFT: u32 = 15;
/// Bucket index of weight 2^-8.
const FIRST_BUCKET: u32 = (119 << 23) >> BUCKET_SHIFT;
/// Buckets `0..LEVELS - 1` cover weights up to 2^8; heavier edges share the last.
const LEVELS: usize = ((16 << 23) >> BUCKET_SHIFT) + 1;

/// The counting-sort bucket of an edge with weight bits `bits`.
#[inline]
fn bucket_of(bits: u32) -> usize {
    (((bits >> BUCKET_SHIFT).saturating_sub(FIRST_BUCKET)) as usize).min(LEVELS - 1)
}

/// Sort one inner bucket (every weight in it shares all but the low `BUCKET_SHIFT` bits)
/// by weight, ties in their present order: two stable counting passes over the low bits
/// (bits 32.. of an edge record), in cache, instead of a comparison sort.
fn sort_by_low_weight_bits(b: &mut [u64], tmp: &mut Vec<u64>) {
    if b.len() <= 64 {
        // Records are distinct (each has its own slot), so unstable is exact.
        b.sort_unstable();
        return;
    }
    const LO: u32 = 8;
    const HI: u32 = BUCKET_SHIFT - LO;
    let mut lo = [0usize; 1 << LO];
    let mut hi = [0usize; 1 << HI];
    for &e in b.iter() {
        lo[((e >> 32) & ((1 << LO) - 1)) as usize] += 1;
        hi[((e >> (32 + LO)) & ((1 << HI) - 1)) as usize] += 1;
    }
    let offsets = |c: &mut [usize]| {
        let mut acc = 0;
        for v in c.iter_mut() {
            let n = *v;
            *v = acc;
            acc += n;
        }
    };
    offsets(&mut lo);
    offsets(&mut hi);
    tmp.clear();
    tmp.resize(b.len(), 0);
    for &e in b.iter() {
        let k = ((e >> 32) & ((1 << LO) - 1)) as usize;
        tmp[lo[k]] = e;
        lo[k] += 1;
    }
    for &e in tmp.iter() {
        let k = ((e >> (32 + LO)) & ((1 << HI) - 1)) as usize;
        b[hi[k]] = e;
        hi[k] += 1;
    }
}

/// Weight bits of an edge slot that is not an edge (a neighbour outside the image or
/// the mask); no non-negative f32 has this bit pattern.
const NO_EDGE: u32 = u32::MAX;
/// The four edges each pixel owns (right, down, down-right, up-right): 8-connectivity
/// as in the authors' code. Edge slot = pixel · 4 + direction.
const OFFSETS: [(isize, isize); 4] = [(1, 0), (0, 1), (1, 1), (1, -1)];

/// Flag of a root's link word; the other bits hold the component's size.
const ROOT: u32 = 1 << 31;

/// Union-find over pixels, with path halving and union by size.
///
/// The merge loop takes the edges in weight order, i.e. all over the image, so nearly
/// every access misses the cache; what it costs is the size of the array it reads at
/// random. `find` reads only `link` (4 bytes a pixel: the parent, or for a root the
/// flag and the size), and a root's threshold is read only when the size alone cannot
/// decide (see [`Forest::accepts`]). Both live in memory lent by the caller (the edge
/// weights' buffer, once the edges are sorted): fresh pages are slow to fault in.
struct Forest<'a> {
    link: &'a mut [u32],
    /// Bits of Int(C) + k/|C| of the component each root stands for.
    thresh: &'a mut [u32],
    k: f32,
}

impl<'a> Forest<'a> {
    /// Every pixel its own component, in `link` and `thresh` (of equal length).
    fn new(link: &'a mut [u32], thresh: &'a mut [u32], k: f32) -> Self {
        link.par_iter_mut().for_each(|l| *l = ROOT | 1);
        thresh.par_iter_mut().for_each(|t| *t = k.to_bits());
        Self { link, thresh, k }
    }

    /// Root of `x` and its size, halving the path on the way.
    #[inline]
    fn find(&mut self, mut x: u32) -> (u32, u32) {
        loop {
            let p = self.link[x as usize];
            if p & ROOT != 0 {
                return (x, p & !ROOT);
            }
            let gp = self.link[p as usize];
            if gp & ROOT != 0 {
                return (p, gp & !ROOT);
            }
            self.link[x as usize] = gp;
            x = gp;
        }
    }

    /// Whether an edge of weight `wgt` is no heavier than the threshold of the root
    /// `root` of `size` pixels. The threshold is Int(C) + k/|C| rounded, and Int(C) ≥ 0,
    /// so it is never below k/|C| rounded: when `wgt` is below that the answer is yes
    /// without reading the threshold (small components, most of the early edges).
    #[inline]
    fn accepts(&self, root: u32, size: u32, wgt: f32) -> bool {
        wgt <= self.k / size as f32 || wgt <= f32::from_bits(self.thresh[root as usize])
    }

    /// Join two roots, the smaller under the larger; returns the new root and its size.
    #[inline]
    fn join(&mut self, (a, sa): (u32, u32), (b, sb): (u32, u32)) -> (u32, u32) {
        let (a, b) = if sa < sb { (b, a) } else { (a, b) };
        self.link[b as usize] = a;
        self.link[a as usize] = ROOT | (sa + sb);
        (a, sa + sb)
    }
}

/// Root of `x` in a forest's `link`, read-only, for parallel readers.
#[inline]
fn root_in(link: &[u32], mut x: u32) -> u32 {
    loop {
        let p = link[x as usize];
        if p & ROOT != 0 {
            return x;
        }
        x = p;
    }
}

/// Pixel-index step of each direction in [`OFFSETS`] for an image `w` pixels wide, as a
/// wrapping `u32` addend (the up-right step is negative).
fn steps(w: usize) -> [u32; 4] {
    OFFSETS.map(|(dx, dy)| (dy * w as isize + dx) as u32)
}

/// The two pixels of edge slot `slot`, with `step` from [`steps`].
#[inline]
fn endpoints(slot: u32, step: &[u32; 4]) -> (u32, u32) {
    let i = slot >> 2;
    (i, i.wrapping_add(step[(slot & 3) as usize]))
}

/// Pixel rows per task of the edge weights; each task also filters `2r + 2` rows around
/// its band, so taller bands waste less.
const BAND_ROWS: usize = 64;

/// Weight bits of every edge slot ([`NO_EDGE`] where there is no edge): the Euclidean
/// distance of the two pixels' pre-smoothed features `(w_c L*, w_c a*, w_c b*, w_n n)`.
///
/// The features are one weighted Gaussian (normalised convolution over the mask) of the
/// five planes L*, a*, b*, p, q, the normals foreshortening-corrected as in `filter.rs`.
/// Each task takes a band of rows and streams through it: convert a row to L*a*b*,
/// filter it horizontally into a ring of `2r + 1` rows, filter the ring vertically into a
/// ring of three feature rows, and weigh the edges of the middle row. Every buffer stays
/// in cache and no full-image feature plane is ever written. Rows are filtered as flat
/// `f32` runs (six channels interleaved, the row padded with `r` zero pixels), so the
/// taps vectorise; padding adds exact zeros, so the sums are the same as with the
/// neighbourhood clipped at the image border.
fn edge_weights(rgbn: &Rgbn, params: &SegmentParams, white: f32) -> Vec<u32> {
    let (w, h) = (rgbn.width, rgbn.height);
    let taps = gaussian_taps(params.sigma_px);
    let r = taps.len() / 2;
    let span = 2 * r + 1;
    let inv = 1.0 / white.max(1e-6);
    let (cw, nw) = (params.colour_weight, params.normal_weight);
    // Masked L*, a*, b*, p, q and the weight of one row, into `src` past its `r` zero
    // pixels of padding; the row's colours are converted to L*a*b* together.
    let raw_row = |y: usize, lab: &mut [[f32; 3]], src: &mut [f32]| {
        let row = y * w..(y + 1) * w;
        let albedo = &rgbn.albedo[row.clone()];
        lab_from_linear_rgb_each(lab, |x| albedo[x].map(|v| if v.is_finite() { v * inv } else { 0.0 }));
        for (x, i) in row.enumerate() {
            let f = if rgbn.mask[i] {
                let [l, a, b] = lab[x];
                let (p, q) = gradient_of_normal(rgbn.normal[i], NZ_MIN);
                [l, a, b, p, q, 1.0]
            } else {
                [0.0; 6]
            };
            src[6 * (x + r)..6 * (x + r + 1)].copy_from_slice(&f);
        }
    };
    let dist = |f: &[f32; 6], g: &[f32; 6]| -> u32 {
        let d = (0..6).map(|c| (f[c] - g[c]).powi(2)).sum::<f32>().sqrt();
        if d.is_finite() {
            d.to_bits()
        } else {
            f32::MAX.to_bits()
        }
    };
    let mut weights = vec![NO_EDGE; 4 * w * h];
    if w == 0 {
        return weights;
    }
    weights
        .par_chunks_mut(4 * w * BAND_ROWS)
        .enumerate()
        .for_each(|(band, out)| {
            let (y0, y1) = (band * BAND_ROWS, (band * BAND_ROWS + BAND_ROWS).min(h));
            // Feature rows y0 - 1 ..= y1: the up-right edges of row y0 and the downward
            // edges of row y1 - 1 reach one row out.
            let (fa, fb) = (y0.saturating_sub(1), (y1 + 1).min(h));
            let mut src = vec![0.0f32; 6 * (w + 2 * r)];
            let mut lab_row = vec![[0.0f32; 3]; w];
            let mut horiz = vec![0.0f32; 6 * w * span];
            let mut acc = vec![0.0f32; 6 * w];
            let mut feat = vec![[0.0f32; 6]; 3 * w];
            let mut next = fa.saturating_sub(r);
            let emit = |yw: usize, feat: &[[f32; 6]], out: &mut [u32]| {
                let row = |y: usize| &feat[(y % 3) * w..(y % 3 + 1) * w];
                let here = row(yw);
                let dst = &mut out[4 * (yw - y0) * w..4 * (yw - y0 + 1) * w];
                let up = yw.checked_sub(1).map(row);
                let down = (yw + 1 < h).then(|| row(yw + 1));
                let mrow = |y: usize| &rgbn.mask[y * w..(y + 1) * w];
                let (m_here, m_up, m_down) = (
                    mrow(yw),
                    yw.checked_sub(1).map(mrow),
                    (yw + 1 < h).then(|| mrow(yw + 1)),
                );
                for x in 0..w {
                    if !m_here[x] {
                        continue;
                    }
                    let f = &here[x];
                    let e = &mut dst[4 * x..4 * x + 4];
                    if x + 1 < w && m_here[x + 1] {
                        e[0] = dist(f, &here[x + 1]);
                    }
                    if let (Some(dn), Some(md)) = (down, m_down) {
                        if md[x] {
                            e[1] = dist(f, &dn[x]);
                        }
                        if x + 1 < w && md[x + 1] {
                            e[2] = dist(f, &dn[x + 1]);
                        }
                    }
                    if let (Some(upr), Some(mu)) = (up, m_up) {
                        if x + 1 < w && mu[x + 1] {
                            e[3] = dist(f, &upr[x + 1]);
                        }
                    }
                }
            };
            for y in fa..fb {
                // Horizontal pass of every row the vertical taps of row y reach.
                while next <= (y + r).min(h - 1) {
                    raw_row(next, &mut lab_row, &mut src);
                    let dst = &mut horiz[(next % span) * 6 * w..(next % span + 1) * 6 * w];
                    dst.fill(0.0);
                    for (t, &tap) in taps.iter().enumerate() {
                        for (o, &v) in dst.iter_mut().zip(&src[6 * t..6 * t + 6 * w]) {
                            *o += tap * v;
                        }
                    }
                    next += 1;
                }
                acc.fill(0.0);
                for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
                    let tap = taps[yy + r - y];
                    let row = &horiz[(yy % span) * 6 * w..(yy % span + 1) * 6 * w];
                    for (a, &v) in acc.iter_mut().zip(row) {
                        *a += tap * v;
                    }
                }
                let frow = &mut feat[(y % 3) * w..(y % 3 + 1) * w];
                for (x, (o, a)) in frow.iter_mut().zip(acc.chunks_exact(6)).enumerate() {
                    if !rgbn.mask[y * w + x] || a[5] <= 1e-6 {
                        *o = [0.0; 6];
                        continue;
                    }
                    let s = 1.0 / a[5];
                    let n = normal_of_gradient(a[3] * s, a[4] * s);
                    *o = [
                        cw * a[0] * s,
                        cw * a[1] * s,
                        cw * a[2] * s,
                        nw * n[0],
                        nw * n[1],
                        nw * n[2],
                    ];
                }
                if let Some(yw) = y.checked_sub(1).filter(|yw| (y0..y1).contains(yw)) {
                    emit(yw, &feat, out);
                }
            }
            if fb == h && (y0..y1).contains(&(h - 1)) {
                emit(h - 1, &feat, out);
            }
        });
    weights
}

/// Segment `rgbn` with albedo white point `white`.
pub fn segment(rgbn: &Rgbn, params: &SegmentParams, white: f32) -> Segmentation {
    let (w, h) = (rgbn.width, rgbn.height);
    let n = w * h;
    let weights = edge_weights(rgbn, params, white);
    // Buckets of increasing weight, each then sorted by exact weight (for non-negative
    // floats the bit pattern orders like the value), ties by slot: the edges in the order
    // Felzenszwalb and Huttenlocher prescribe.
    let mut edges = bucket_by(&weights, LEVELS, |bits| (bits != NO_EDGE).then(|| bucket_of(bits)));
    let last = edges.levels() - 1;
    edges
        .split_mut()
        .into_par_iter()
        .enumerate()
        .for_each_init(Vec::new, |tmp, (k, b)| {
            if k == 0 || k == last {
                b.sort_unstable();
            } else {
                sort_by_low_weight_bits(b, tmp);
            }
        });
    let edges = edges.items;
    let slot_of = |e: u64| e as u32;
    let step = steps(w);
    // The weights are in `edges` now; their buffer (4n words) holds the forest's
    // thresholds (later the labels), its links, and a bit per edge slot.
    let mut buf = weights;
    let (thresh, rest) = buf.split_at_mut(n);
    let (link, rest) = rest.split_at_mut(n);
    let crossing = &mut rest[..n.div_ceil(8)];
    let mut forest = Forest::new(link, thresh, params.k);
    for &e in &edges {
        let wgt = f32::from_bits((e >> 32) as u32);
        let (a, b) = endpoints(slot_of(e), &step);
        let (ra, rb) = (forest.find(a), forest.find(b));
        if ra.0 != rb.0 && forest.accepts(ra.0, ra.1, wgt) && forest.accepts(rb.0, rb.1, wgt) {
            let (r, size) = forest.join(ra, rb);
            forest.thresh[r as usize] = (wgt + params.k / size as f32).to_bits();
        }
    }
    // Small components merge along the lightest edges between components, in the same
    // order. An edge inside one component now stays inside one, so only the edges that
    // cross components after the first pass need to be visited. Mark them in slot order
    // (a bit per slot, 32 slots a word: 8 rows of slots make `w` words), then keep the
    // marked ones of the sorted edges.
    {
        let link: &[u32] = forest.link;
        crossing.par_chunks_mut(w.max(1)).enumerate().for_each(|(band, words)| {
            words.fill(0);
            let (y0, y1) = (8 * band, (8 * band + 8).min(h));
            let ya = y0.saturating_sub(1);
            let yb = (y1 + 1).min(h);
            let roots: Vec<u32> = (ya * w..yb * w).map(|i| root_in(link, i as u32)).collect();
            let root = |x: usize, y: usize| roots[(y - ya) * w + x];
            for y in y0..y1 {
                for x in 0..w {
                    let here = root(x, y);
                    for (d, &(dx, dy)) in OFFSETS.iter().enumerate() {
                        let (xx, yy) = (x as isize + dx, y as isize + dy);
                        if xx >= w as isize || yy < 0 || yy >= h as isize {
                            continue;
                        }
                        if root(xx as usize, yy as usize) != here {
                            let bit = 4 * ((y - y0) * w + x) + d;
                            words[bit / 32] |= 1 << (bit % 32);
                        }
                    }
                }
            }
        });
    }
    let crossing: &[u32] = crossing;
    let across: Vec<u64> = edges
        .par_iter()
        .copied()
        .filter(|&e| {
            let s = slot_of(e) as usize;
            crossing[s / 32] & (1 << (s % 32)) != 0
        })
        .collect();
    drop(edges);
    let min_size = params.min_size;
    for &e in &across {
        let (a, b) = endpoints(slot_of(e), &step);
        let (ra, rb) = (forest.find(a), forest.find(b));
        if ra.0 != rb.0 && ((ra.1 as usize) < min_size || (rb.1 as usize) < min_size) {
            forest.join(ra, rb);
        }
    }
    // Number roots by decreasing size, ties by the component's first pixel in scan order.
    let Forest { link, thresh, .. } = forest;
    let firsts = {
        let link: &[u32] = link;
        rgbn.mask
            .par_chunks(1 << 16)
            .enumerate()
            .fold(HashMap::new, |mut firsts: HashMap<u32, u32>, (c, chunk)| {
                let mut prev = NO_SEGMENT;
                for (k, _) in chunk.iter().enumerate().filter(|(_, &m)| m) {
                    let i = ((c << 16) + k) as u32;
                    let r = root_in(link, i);
                    if r != prev {
                        firsts.entry(r).or_insert(i);
                        prev = r;
                    }
                }
                firsts
            })
            .reduce(HashMap::new, |mut a, b| {
                for (r, i) in b {
                    let f = a.entry(r).or_insert(i);
                    *f = (*f).min(i);
                }
                a
            })
    };
    let mut roots: Vec<(u32, u32, u32)> = firsts
        .into_iter()
        .map(|(r, i)| (link[r as usize] & !ROOT, i, r))
        .collect();
    roots.sort_unstable_by_key(|&(size, first, _)| (std::cmp::Reverse(size), first));
    // Each root's link now holds its label (still flagged as a root).
    for (k, &(_, _, r)) in roots.iter().enumerate() {
        link[r as usize] = ROOT | k as u32;
    }
    let link: &[u32] = link;
    thresh
        .par_iter_mut()
        .zip(&rgbn.mask)
        .enumerate()
        .for_each(|(i, (l, &m))| {
            *l = if m {
                link[root_in(link, i as u32) as usize] & !ROOT
            } else {
                NO_SEGMENT
            };
        });
    let mut labels = buf;
    labels.truncate(n);
    labels.shrink_to_fit();
    let sizes = roots.iter().map(|&(s, _, _)| s as usize).collect();
    Segmentation {
        width: w,
        height: h,
        labels,
        sizes,
    }
}

impl Segmentation {
    pub fn count(&self) -> usize {
        self.sizes.len()
    }

    /// Mean of `values` (e.g. albedo) over each segment.
    pub fn mean_per_segment(&self, values: &[[f32; 3]]) -> Vec<[f32; 3]> {
        let mut acc = vec![[0.0f64; 3]; self.count()];
        for (i, &l) in self.labels.iter().enumerate() {
            if l != NO_SEGMENT {
                for c in 0..3 {
                    acc[l as usize][c] += f64::from(values[i][c]);
                }
            }
        }
        acc.iter()
            .zip(&self.sizes)
            .map(|(a, &s)| a.map(|v| (v / s.max(1) as f64) as f32))
            .collect()
    }

    /// Whether pixel `i` touches a different segment (4-neighbourhood): region outlines.
    pub fn is_boundary(&self, i: usize) -> bool {
        let l = self.labels[i];
        if l == NO_SEGMENT {
            return false;
        }
        let (x, y) = (i % self.width, i / self.width);
        (x + 1 < self.width && self.labels[i + 1] != l) || (y + 1 < self.height && self.labels[i + self.width] != l)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rgbn::synthetic;

    /// The same segmentation the plain way: one comparison sort of all edges, a
    /// textbook union-find, min-size merging over all edges, labels by size then first
    /// pixel. The fast path must give exactly these labels.
    fn reference(rgbn: &Rgbn, params: &SegmentParams, white: f32) -> Segmentation {
        let (w, h) = (rgbn.width, rgbn.height);
        let n = w * h;
        let weights = edge_weights(rgbn, params, white);
        let mut edges: Vec<u64> = (0..weights.len())
            .filter(|&s| weights[s] != NO_EDGE)
            .map(|s| (u64::from(weights[s]) << 32) | s as u64)
            .collect();
        edges.sort_unstable();
        let mut parent: Vec<usize> = (0..n).collect();
        let mut size = vec![1usize; n];
        let mut thresh = vec![params.k; n];
        fn find(parent: &mut [usize], mut x: usize) -> usize {
            while parent[x] != x {
                parent[x] = parent[parent[x]];
                x = parent[x];
            }
            x
        }
        let ends = |e: u64| {
            let s = e as u32 as usize;
            let (i, (dx, dy)) = (s / 4, OFFSETS[s % 4]);
            let j = ((i / w) as isize + dy) as usize * w + ((i % w) as isize + dx) as usize;
            (i, j)
        };
        for &e in &edges {
            let wgt = f32::from_bits((e >> 32) as u32);
            let (a, b) = ends(e);
            let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
            if ra != rb && wgt <= thresh[ra] && wgt <= thresh[rb] {
                parent[rb] = ra;
                size[ra] += size[rb];
                thresh[ra] = wgt + params.k / size[ra] as f32;
            }
        }
        for &e in &edges {
            let (a, b) = ends(e);
            let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
            if ra != rb && (size[ra] < params.min_size || size[rb] < params.min_size) {
                parent[rb] = ra;
                size[ra] += size[rb];
            }
        }
        let mut order: Vec<usize> = Vec::new();
        let mut label = vec![NO_SEGMENT; n];
        let mut root_label = HashMap::new();
        for i in (0..n).filter(|&i| rgbn.mask[i]) {
            let r = find(&mut parent, i);
            root_label.entry(r).or_insert_with(|| {
                order.push(r);
                0
            });
        }
        order.sort_by_key(|&r| std::cmp::Reverse(size[r]));
        for (k, &r) in order.iter().enumerate() {
            root_label.insert(r, k as u32);
        }
        for i in (0..n).filter(|&i| rgbn.mask[i]) {
            label[i] = root_label[&find(&mut parent, i)];
        }
        Segmentation {
            width: w,
            height: h,
            labels: label,
            sizes: order.iter().map(|&r| size[r]).collect(),
        }
    }

    #[test]
    fn matches_the_plain_algorithm_exactly() {
        // The box has long runs of exactly equal weights (ties are broken by slot), the
        // noisy demo a spread of weights over many buckets; k and min_size vary the
        // mix of merges.
        let mut demo = synthetic::demo(160, 120);
        synthetic::add_normal_noise(&mut demo, 0.035, 1);
        let mut sphere = synthetic::sphere(90, 70, 30.0);
        synthetic::add_normal_noise(&mut sphere, 0.3, 5);
        for (s, k, min_size) in [
            (&demo, 400.0, 20),
            (&demo, 50.0, 5),
            (&synthetic::box_with_step(80, 60), 400.0, 20),
            (&sphere, 50.0, 30),
        ] {
            let p = SegmentParams {
                k,
                min_size,
                ..SegmentParams::default()
            };
            let fast = segment(s, &p, 1.0);
            assert!(fast.count() > 1);
            assert_eq!(fast, reference(s, &p, 1.0));
        }
    }

    #[test]
    fn low_bit_sort_matches_a_comparison_sort() {
        // One inner bucket: weights sharing their top bits, many equal, slots increasing.
        let base = (FIRST_BUCKET + 700) << BUCKET_SHIFT;
        let mut b: Vec<u64> = (0..5000u64)
            .map(|s| {
                let low = (s.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 50) as u32 % 3000;
                (u64::from(base | low) << 32) | s
            })
            .collect();
        assert!(b.iter().all(|&e| bucket_of((e >> 32) as u32) == 700));
        let mut expect = b.clone();
        expect.sort_unstable();
        sort_by_low_weight_bits(&mut b, &mut Vec::new());
        assert_eq!(b, expect);
    }

    #[test]
    fn box_scene_splits_box_from_plane() {
        let s = synthetic::box_with_step(80, 60);
        let seg = segment(
            &s,
            &SegmentParams {
                min_size: 20,
                ..SegmentParams::default()
            },
            1.0,
        );
        assert!(seg.count() >= 2 && seg.count() <= 12, "{} segments", seg.count());
        let centre = seg.labels[30 * 80 + 40];
        let corner = seg.labels[2 * 80 + 2];
        assert_ne!(centre, corner);
        assert_eq!(seg.sizes.iter().sum::<usize>(), s.mask.iter().filter(|&&m| m).count());
        assert!(seg.sizes.windows(2).all(|p| p[0] >= p[1]));
    }

    #[test]
    fn min_size_leaves_no_small_region_and_outside_is_unlabelled() {
        let mut s = synthetic::sphere(64, 64, 28.0);
        synthetic::add_normal_noise(&mut s, 0.3, 5);
        let seg = segment(
            &s,
            &SegmentParams {
                k: 50.0,
                min_size: 30,
                ..SegmentParams::default()
            },
            1.0,
        );
        assert!(seg.sizes.iter().all(|&z| z >= 30));
        assert_eq!(seg.labels[0], NO_SEGMENT);
    }

    #[test]
    fn normal_weight_separates_faces_of_equal_colour() {
        // Same albedo everywhere; only the bevel's normals differ from the flat faces.
        let mut s = synthetic::box_with_step(80, 60);
        s.albedo.iter_mut().for_each(|a| *a = [0.5; 3]);
        let none = segment(
            &s,
            &SegmentParams {
                normal_weight: 0.0,
                min_size: 10,
                ..SegmentParams::default()
            },
            1.0,
        );
        let with = segment(
            &s,
            &SegmentParams {
                min_size: 10,
                ..SegmentParams::default()
            },
            1.0,
        );
        assert_eq!(none.count(), 1);
        assert!(with.count() > 1);
    }
}
