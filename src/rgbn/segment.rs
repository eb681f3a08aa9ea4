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

use super::filter::{mask_plane, smooth_normals};
use super::lab::lab_from_linear_rgb;
use super::plane::{smooth_weighted, Plane};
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

struct Dsu {
    parent: Vec<u32>,
    rank: Vec<u8>,
    size: Vec<u32>,
    thresh: Vec<f32>,
}

impl Dsu {
    fn find(&mut self, mut x: u32) -> u32 {
        let mut root = x;
        while self.parent[root as usize] != root {
            root = self.parent[root as usize];
        }
        while self.parent[x as usize] != root {
            let next = self.parent[x as usize];
            self.parent[x as usize] = root;
            x = next;
        }
        root
    }

    fn join(&mut self, a: u32, b: u32) -> u32 {
        let (a, b) = if self.rank[a as usize] < self.rank[b as usize] {
            (b, a)
        } else {
            (a, b)
        };
        self.parent[b as usize] = a;
        self.size[a as usize] += self.size[b as usize];
        if self.rank[a as usize] == self.rank[b as usize] {
            self.rank[a as usize] += 1;
        }
        a
    }
}

/// Segment `rgbn` with albedo white point `white`.
pub fn segment(rgbn: &Rgbn, params: &SegmentParams, white: f32) -> Segmentation {
    let (w, h) = (rgbn.width, rgbn.height);
    let n = w * h;
    let inv = 1.0 / white.max(1e-6);
    let lab: Vec<[f32; 3]> = rgbn
        .albedo
        .par_iter()
        .map(|a| lab_from_linear_rgb(a.map(|v| if v.is_finite() { v * inv } else { 0.0 })))
        .collect();
    let planes: Vec<Plane> = (0..3).map(|c| Plane::from_fn(w, h, |i| lab[i][c])).collect();
    let weight = mask_plane(w, h, &rgbn.mask);
    let lab_s = smooth_weighted(&planes, &weight, params.sigma_px).full(w, h);
    let nrm = smooth_normals(rgbn, params.sigma_px);
    let (cw, nw) = (params.colour_weight, params.normal_weight);
    let dist = |i: usize, j: usize| -> f32 {
        let dc: f32 = (0..3).map(|c| (lab_s[c].data[i] - lab_s[c].data[j]).powi(2)).sum();
        let dn: f32 = (0..3).map(|c| (nrm[i][c] - nrm[j][c]).powi(2)).sum();
        let d = (cw * cw * dc + nw * nw * dn).sqrt();
        if d.is_finite() {
            d
        } else {
            f32::MAX
        }
    };
    // Edge id = pixel * 4 + direction (right, down, down-right, up-right); the key packs
    // the weight's bit pattern (monotone for non-negative floats) above the id.
    let offsets: [(isize, isize); 4] = [(1, 0), (0, 1), (1, 1), (1, -1)];
    let mut keys: Vec<u64> = (0..n)
        .into_par_iter()
        .flat_map_iter(|i| {
            let (x, y) = ((i % w) as isize, (i / w) as isize);
            let m = rgbn.mask[i];
            offsets.iter().enumerate().filter_map(move |(d, &(dx, dy))| {
                let (xx, yy) = (x + dx, y + dy);
                if !m || xx < 0 || yy < 0 || xx >= w as isize || yy >= h as isize {
                    return None;
                }
                let j = yy as usize * w + xx as usize;
                rgbn.mask[j].then(|| (u64::from(dist(i, j).to_bits()) << 32) | (i * 4 + d) as u64)
            })
        })
        .collect();
    keys.par_sort_unstable();
    let other = |id: u64| -> (u32, u32) {
        let i = (id >> 2) as usize;
        let (dx, dy) = offsets[(id & 3) as usize];
        let j = ((i / w) as isize + dy) as usize * w + ((i % w) as isize + dx) as usize;
        (i as u32, j as u32)
    };
    let mut dsu = Dsu {
        parent: (0..n as u32).collect(),
        rank: vec![0; n],
        size: vec![1; n],
        thresh: vec![params.k; n],
    };
    for &key in &keys {
        let wgt = f32::from_bits((key >> 32) as u32);
        let (a, b) = other(key & 0xFFFF_FFFF);
        let (ra, rb) = (dsu.find(a), dsu.find(b));
        if ra != rb && wgt <= dsu.thresh[ra as usize] && wgt <= dsu.thresh[rb as usize] {
            let r = dsu.join(ra, rb);
            dsu.thresh[r as usize] = wgt + params.k / dsu.size[r as usize] as f32;
        }
    }
    for &key in &keys {
        let (a, b) = other(key & 0xFFFF_FFFF);
        let (ra, rb) = (dsu.find(a), dsu.find(b));
        if ra != rb
            && ((dsu.size[ra as usize] as usize) < params.min_size
                || (dsu.size[rb as usize] as usize) < params.min_size)
        {
            dsu.join(ra, rb);
        }
    }
    // Number roots by decreasing size (ties by first pixel) for stable labels.
    let mut roots: Vec<(u32, u32)> = Vec::new();
    let mut root_of = vec![NO_SEGMENT; n];
    for i in 0..n {
        if rgbn.mask[i] {
            let r = dsu.find(i as u32);
            root_of[i] = r;
            if r == i as u32 {
                roots.push((dsu.size[r as usize], r));
            }
        }
    }
    // A root is always its own first member, so the loop above saw every root.
    roots.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut label_of_root = vec![NO_SEGMENT; n];
    for (k, &(_, r)) in roots.iter().enumerate() {
        label_of_root[r as usize] = k as u32;
    }
    let labels: Vec<u32> = root_of
        .iter()
        .map(|&r| {
            if r == NO_SEGMENT {
                NO_SEGMENT
            } else {
                label_of_root[r as usize]
            }
        })
        .collect();
    let mut sizes = vec![0usize; roots.len()];
    for &l in &labels {
        if l != NO_SEGMENT {
            sizes[l as usize] += 1;
        }
    }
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
