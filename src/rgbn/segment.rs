//! Felzenszwalb–Huttenlocher graph segmentation (IJCV 2004) on colour and normal.
//!
//! Pixels are graph nodes, 8-connected inside the mask; an edge weighs
//! `sqrt((w_c ΔE)² + (w_n |Δn|)²)` with ΔE the CIE L*a*b* distance of the pre-smoothed
//! albedo and |Δn| the chord between pre-smoothed unit normals. Edges are taken in
//! increasing weight and two components merge when the edge is no heavier than either
//! one's internal difference plus `k / size`. Components smaller than `min_size` are then
//! merged along the lightest remaining edges. Labels are numbered by decreasing size, so
//! label 0 is the largest region, which keeps `--segment-style 0=...` stable.

use rayon::prelude::*;

use super::counting_sort::bucket_by;
use super::filter::{gradient_of_normal, normal_of_gradient, NZ_MIN};
use super::lab::lab_from_linear_rgb;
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

/// Width of one bucket of the counting sort, in weight units (one ΔE at
/// `colour_weight` 1). Buckets only split the sort: edges are then sorted by their exact
/// weight inside each bucket. Merging on quantised weights is not an option: a large
/// component's threshold exceeds its last merged weight by only k/|C| (0.001 at
/// 300 000 px), so with any step above that, ties decide which regions grow (at 1/64,
/// 159 regions on the demo scene instead of 96).
const BUCKET_WIDTH: f32 = 1.0 / 16.0;
/// Buckets `0..OVERFLOW` cover weights `0..256`; all heavier edges share `OVERFLOW`.
const OVERFLOW: u16 = 4095;
/// Weight bits of an edge slot that is not an edge (a neighbour outside the image or
/// the mask); no non-negative f32 has this bit pattern.
const NO_EDGE: u32 = u32::MAX;
/// The four edges each pixel owns (right, down, down-right, up-right): 8-connectivity
/// as in the authors' code. Edge slot = pixel · 4 + direction.
const OFFSETS: [(isize, isize); 4] = [(1, 0), (0, 1), (1, 1), (1, -1)];

/// Union-find over pixels. `find` walks only `parent`, kept apart from the per-root
/// data so that the pointer chase touches a third of the memory.
struct Forest {
    parent: Vec<u32>,
    size: Vec<u32>,
    /// Int(C) + k/|C| of the component each root stands for.
    thresh: Vec<f32>,
}

impl Forest {
    fn new(n: usize, k: f32) -> Self {
        Self {
            parent: (0..n as u32).collect(),
            size: vec![1; n],
            thresh: vec![k; n],
        }
    }

    /// Root of `x`, halving the path on the way.
    #[inline]
    fn find(&mut self, mut x: u32) -> u32 {
        loop {
            let p = self.parent[x as usize];
            if p == x {
                return x;
            }
            let gp = self.parent[p as usize];
            self.parent[x as usize] = gp;
            x = gp;
        }
    }

    /// Join two roots, the smaller under the larger (union by size); returns the new root.
    #[inline]
    fn join(&mut self, a: u32, b: u32) -> u32 {
        let (a, b) = if self.size[a as usize] < self.size[b as usize] {
            (b, a)
        } else {
            (a, b)
        };
        self.parent[b as usize] = a;
        self.size[a as usize] += self.size[b as usize];
        a
    }

    fn size(&self, root: u32) -> u32 {
        self.size[root as usize]
    }
}

/// The two pixels of edge slot `slot` in an image `w` pixels wide.
#[inline]
fn endpoints(slot: u32, w: usize) -> (u32, u32) {
    let i = (slot >> 2) as usize;
    let (dx, dy) = OFFSETS[(slot & 3) as usize];
    let j = ((i / w) as isize + dy) as usize * w + ((i % w) as isize + dx) as usize;
    (i as u32, j as u32)
}

/// Pixel rows per task of the pre-smoothing; each task also filters `2r` rows around its
/// band horizontally, so taller bands waste less and shorter ones stay in cache.
const BAND_ROWS: usize = 32;

/// Every pixel's pre-smoothed `(w_c L*, w_c a*, w_c b*, w_n n)`, so that an edge weight is
/// the Euclidean distance of two features.
///
/// One weighted Gaussian (normalised convolution over the mask) of the five planes L*,
/// a*, b*, p, q, the normals foreshortening-corrected as in `filter.rs`. It is fused
/// into one pass over bands of rows, converting to L*a*b* on the fly: the general
/// `smooth_weighted` takes each plane through separate full-image buffers, which at
/// σ = 0.8 cost more than the filtering itself.
fn features(rgbn: &Rgbn, params: &SegmentParams, white: f32) -> Vec<[f32; 6]> {
    let (w, h) = (rgbn.width, rgbn.height);
    let taps = gaussian_taps(params.sigma_px);
    let r = taps.len() / 2;
    let inv = 1.0 / white.max(1e-6);
    // Masked L*, a*, b*, p, q and the weight.
    let raw = |i: usize| -> [f32; 6] {
        if !rgbn.mask[i] {
            return [0.0; 6];
        }
        let [l, a, b] = lab_from_linear_rgb(rgbn.albedo[i].map(|v| if v.is_finite() { v * inv } else { 0.0 }));
        let (p, q) = gradient_of_normal(rgbn.normal[i], NZ_MIN);
        [l, a, b, p, q, 1.0]
    };
    let (cw, nw) = (params.colour_weight, params.normal_weight);
    let mut out = vec![[0.0f32; 6]; w * h];
    out.par_chunks_mut(BAND_ROWS * w.max(1))
        .enumerate()
        .for_each(|(band, dst)| {
            let (y0, y1) = (band * BAND_ROWS, (band * BAND_ROWS + BAND_ROWS).min(h));
            let (ya, yb) = (y0.saturating_sub(r), (y1 + r).min(h));
            let mut src = vec![[0.0f32; 6]; w];
            let mut horiz = vec![[0.0f32; 6]; (yb - ya) * w];
            for y in ya..yb {
                for (x, s) in src.iter_mut().enumerate() {
                    *s = raw(y * w + x);
                }
                for (x, o) in horiz[(y - ya) * w..(y - ya + 1) * w].iter_mut().enumerate() {
                    let (lo, hi) = (x.saturating_sub(r), (x + r).min(w - 1));
                    let mut acc = [0.0f32; 6];
                    for xx in lo..=hi {
                        let t = taps[xx + r - x];
                        for c in 0..6 {
                            acc[c] += t * src[xx][c];
                        }
                    }
                    *o = acc;
                }
            }
            let mut acc = vec![[0.0f32; 6]; w];
            for y in y0..y1 {
                acc.iter_mut().for_each(|a| *a = [0.0; 6]);
                for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
                    let t = taps[yy + r - y];
                    let row = &horiz[(yy - ya) * w..(yy - ya + 1) * w];
                    for (a, v) in acc.iter_mut().zip(row) {
                        for c in 0..6 {
                            a[c] += t * v[c];
                        }
                    }
                }
                for (x, (o, a)) in dst[(y - y0) * w..(y - y0 + 1) * w].iter_mut().zip(&acc).enumerate() {
                    if !rgbn.mask[y * w + x] || a[5] <= 1e-6 {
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
            }
        });
    out
}

/// Segment `rgbn` with albedo white point `white`.
pub fn segment(rgbn: &Rgbn, params: &SegmentParams, white: f32) -> Segmentation {
    let (w, h) = (rgbn.width, rgbn.height);
    let n = w * h;
    let f = features(rgbn, params, white);
    let dist = |i: usize, j: usize| -> f32 {
        let d = (0..6).map(|c| (f[i][c] - f[j][c]).powi(2)).sum::<f32>().sqrt();
        if d.is_finite() {
            d
        } else {
            f32::MAX
        }
    };
    let mut weights = vec![NO_EDGE; 4 * n];
    weights.par_chunks_mut(4 * w.max(1)).enumerate().for_each(|(y, row)| {
        for x in 0..w {
            let i = y * w + x;
            if !rgbn.mask[i] {
                continue;
            }
            for (d, &(dx, dy)) in OFFSETS.iter().enumerate() {
                let (xx, yy) = (x as isize + dx, y as isize + dy);
                if xx < 0 || yy < 0 || xx >= w as isize || yy >= h as isize {
                    continue;
                }
                let j = yy as usize * w + xx as usize;
                if rgbn.mask[j] {
                    row[4 * x + d] = dist(i, j).to_bits();
                }
            }
        }
    });
    // Buckets of increasing weight, each then sorted by exact weight (for non-negative
    // floats the bit pattern orders like the value), ties by slot: the edges in the order
    // Felzenszwalb and Huttenlocher prescribe.
    let overflow = usize::from(OVERFLOW);
    let mut edges = bucket_by(&weights, overflow + 1, |bits| {
        (bits != NO_EDGE).then(|| ((f32::from_bits(bits) / BUCKET_WIDTH) as usize).min(overflow))
    });
    drop(weights);
    edges.split_mut().par_iter_mut().for_each(|b| b.sort_unstable());
    let edges = edges.items;
    let slot_of = |e: u64| e as u32;
    let mut forest = Forest::new(n, params.k);
    for &e in &edges {
        let wgt = f32::from_bits((e >> 32) as u32);
        let (a, b) = endpoints(slot_of(e), w);
        let (ra, rb) = (forest.find(a), forest.find(b));
        if ra != rb && wgt <= forest.thresh[ra as usize] && wgt <= forest.thresh[rb as usize] {
            let r = forest.join(ra, rb);
            forest.thresh[r as usize] = wgt + params.k / forest.size(r) as f32;
        }
    }
    // Small components merge along the lightest edges between components, in the same
    // order. An edge inside one component now stays inside one, so only the edges that
    // cross components after the first pass need to be visited.
    let root: Vec<u32> = (0..n as u32).map(|i| forest.find(i)).collect();
    let across: Vec<u32> = edges
        .par_iter()
        .map(|&e| slot_of(e))
        .filter(|&s| {
            let (a, b) = endpoints(s, w);
            root[a as usize] != root[b as usize]
        })
        .collect();
    drop(edges);
    let min_size = params.min_size;
    for &slot in &across {
        let (a, b) = endpoints(slot, w);
        let (ra, rb) = (forest.find(a), forest.find(b));
        if ra != rb && ((forest.size(ra) as usize) < min_size || (forest.size(rb) as usize) < min_size) {
            forest.join(ra, rb);
        }
    }
    // Number roots by decreasing size, ties by the component's first pixel in scan order.
    let mut roots: Vec<(u32, u32)> = Vec::new();
    let mut root_of = vec![NO_SEGMENT; n];
    let mut seen = vec![false; n];
    for i in 0..n {
        if rgbn.mask[i] {
            let r = forest.find(i as u32);
            root_of[i] = r;
            if !seen[r as usize] {
                seen[r as usize] = true;
                roots.push((forest.size(r), r));
            }
        }
    }
    // Stable: equal sizes keep the order of their first pixels.
    roots.sort_by_key(|&(size, _)| std::cmp::Reverse(size));
    let mut label_of_root = vec![NO_SEGMENT; n];
    for (k, &(_, r)) in roots.iter().enumerate() {
        label_of_root[r as usize] = k as u32;
    }
    let labels: Vec<u32> = root_of
        .par_iter()
        .map(|&r| {
            if r == NO_SEGMENT {
                NO_SEGMENT
            } else {
                label_of_root[r as usize]
            }
        })
        .collect();
    let sizes = roots.iter().map(|&(s, _)| s as usize).collect();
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
