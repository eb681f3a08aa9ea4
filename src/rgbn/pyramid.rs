//! Scale space of a normal map: the foreshortening-corrected Gaussian at a geometric
//! series of σ, each level kept at the decimation that its blur allows.
//!
//! Multi-scale styles (exaggerated shading, multi-scale curvature shading) walk the
//! levels from fine to coarse; coarse levels cost 1/4, 1/16, ... of the fine one, so a
//! ten-level scale space of a 3 Mpx image costs about three full-resolution blurs.

use super::filter::{normal_of_gradient, Gradient, NZ_MIN};
use super::plane::{
    decimations, factor_for_sigma, fine_to_coarse, sample_weighted, smooth_weighted_from, ColumnTaps, Smoothed,
    UpsampleScratch,
};
use super::Rgbn;

/// One level: `smoothed.channels` are `(p, q)` at `smoothed.factor` fine pixels spacing.
#[derive(Debug, Clone)]
pub struct Level {
    pub sigma_px: f32,
    pub smoothed: Smoothed,
}

#[derive(Debug, Clone)]
pub struct ScaleSpace {
    pub width: usize,
    pub height: usize,
    pub levels: Vec<Level>,
}

/// `sigma0 · ratio^i` for i in 0..count (the exaggerated-shading paper uses ratio √2).
pub fn geometric_sigmas(sigma0_px: f32, ratio: f32, count: usize) -> Vec<f32> {
    (0..count).map(|i| sigma0_px * ratio.powi(i as i32)).collect()
}

impl ScaleSpace {
    /// Levels at the given σ (pixels); σ = 0 keeps the input normals.
    pub fn new(rgbn: &Rgbn, sigmas_px: &[f32]) -> Self {
        Self::from_gradient(&Gradient::from_rgbn(rgbn, NZ_MIN), sigmas_px)
    }

    pub fn from_gradient(g: &Gradient, sigmas_px: &[f32]) -> Self {
        // Every level of the same decimation shares one chain of 2×2 reductions.
        let max_factor = sigmas_px.iter().map(|&s| factor_for_sigma(s)).max().unwrap_or(1);
        let dec = decimations(&[g.p.clone(), g.q.clone()], &g.weight, max_factor);
        let levels = sigmas_px
            .iter()
            .map(|&s| Level {
                sigma_px: s,
                smoothed: smooth_weighted_from(&dec, s),
            })
            .collect();
        Self {
            width: g.width(),
            height: g.height(),
            levels,
        }
    }

    /// The level's unit normal at fine pixel (col, row), interpolated from its grid.
    #[inline]
    pub fn normal_at(&self, level: usize, col: usize, row: usize) -> [f32; 3] {
        let s = &self.levels[level].smoothed;
        if s.factor == 1 {
            let i = row * self.width + col;
            return normal_of_gradient(s.channels[0].data[i], s.channels[1].data[i]);
        }
        let u = fine_to_coarse(col, s.factor);
        let v = fine_to_coarse(row, s.factor);
        let pq = sample_weighted(&s.channels, &s.weight, u, v);
        normal_of_gradient(pq[0], pq[1])
    }

    /// Column interpolation tables of every level, for [`ScaleSpace::row_normals`].
    pub fn column_taps(&self) -> Vec<ColumnTaps> {
        self.levels
            .iter()
            .map(|l| ColumnTaps::new(self.width, l.smoothed.factor, l.smoothed.weight.width))
            .collect()
    }

    /// Per-thread scratch for [`ScaleSpace::row_normals`].
    pub fn row_scratch(&self) -> RowScratch {
        RowScratch {
            levels: self
                .levels
                .iter()
                .map(|l| UpsampleScratch::new(2, l.smoothed.weight.width))
                .collect(),
            p: vec![0.0; self.width],
            q: vec![0.0; self.width],
        }
    }

    /// The level's `(p, q)` along fine row `row` (the values that
    /// [`ScaleSpace::normal_at`] turns into normals, interpolated separably: two coarse
    /// rows once, then two taps per pixel). Styles that combine many levels per pixel
    /// work on these rows directly, so their inner loops vectorise.
    pub fn row_gradients(
        &self,
        level: usize,
        row: usize,
        taps: &[ColumnTaps],
        scratch: &mut RowScratch,
        p_out: &mut [f32],
        q_out: &mut [f32],
    ) {
        let s = &self.levels[level].smoothed;
        let w = self.width;
        if s.factor == 1 {
            p_out[..w].copy_from_slice(&s.channels[0].data[row * w..(row + 1) * w]);
            q_out[..w].copy_from_slice(&s.channels[1].data[row * w..(row + 1) * w]);
            return;
        }
        let sc = &mut scratch.levels[level];
        sc.interpolate_row(&s.channels, &s.weight, fine_to_coarse(row, s.factor));
        sc.blend_pair(&taps[level], p_out, q_out);
    }

    /// The level's unit normals along fine row `row` (see [`ScaleSpace::row_gradients`]).
    pub fn row_normals(
        &self,
        level: usize,
        row: usize,
        taps: &[ColumnTaps],
        scratch: &mut RowScratch,
        out: &mut [[f32; 3]],
    ) {
        let (mut p, mut q) = (std::mem::take(&mut scratch.p), std::mem::take(&mut scratch.q));
        self.row_gradients(level, row, taps, scratch, &mut p, &mut q);
        for x in 0..self.width {
            out[x] = normal_of_gradient(p[x], q[x]);
        }
        scratch.p = p;
        scratch.q = q;
    }

    /// The level's normals at full resolution, zero outside `mask`.
    pub fn normals(&self, level: usize, mask: &[bool]) -> Vec<[f32; 3]> {
        use rayon::prelude::*;
        let w = self.width;
        let taps = self.column_taps();
        let mut out = vec![[0.0f32; 3]; w * self.height];
        out.par_chunks_mut(w.max(1)).enumerate().for_each_init(
            || self.row_scratch(),
            |scratch, (y, row)| {
                self.row_normals(level, y, &taps, scratch, row);
                for (o, &m) in row.iter_mut().zip(&mask[y * w..(y + 1) * w]) {
                    if !m {
                        *o = [0.0; 3];
                    }
                }
            },
        );
        out
    }
}

/// Scratch rows for [`ScaleSpace::row_normals`].
#[derive(Debug, Clone)]
pub struct RowScratch {
    levels: Vec<UpsampleScratch>,
    p: Vec<f32>,
    q: Vec<f32>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rgbn::synthetic;

    #[test]
    fn coarse_levels_are_decimated_and_smoother() {
        let mut s = synthetic::sphere(128, 128, 55.0);
        synthetic::add_normal_noise(&mut s, 0.1, 3);
        let ss = ScaleSpace::new(&s, &geometric_sigmas(1.0, 2f32.sqrt(), 8));
        assert_eq!(ss.levels[0].smoothed.factor, 1);
        assert!(ss.levels[7].smoothed.factor >= 4);
        // Noise falls with σ: mean angle to the clean sphere at the centre region.
        let clean = synthetic::sphere(128, 128, 55.0);
        let err_of = |n: &[[f32; 3]]| {
            let mut e = 0.0;
            let mut k = 0;
            for row in 44..84 {
                for col in 44..84 {
                    let i = row * 128 + col;
                    e += crate::geom::angle_deg_f32(n[i], clean.normal[i]);
                    k += 1;
                }
            }
            e / k as f64
        };
        let err = |l: usize| err_of(&ss.normals(l, &s.mask));
        let raw = err_of(&s.normal);
        assert!(err(0) < raw * 0.5, "{} vs {raw}", err(0));
        assert!(err(3) < err(0), "{} vs {}", err(3), err(0));
        // By σ ≈ 11 px the blunting of the sphere dominates, but it is still below the noise.
        assert!(err(7) < raw, "{} vs {raw}", err(7));
    }
}
