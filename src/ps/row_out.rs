//! One output row, where every solver path stores its pixels.
//!
//! The kernels write each finished pixel straight into the row's slices of the output
//! image. Until session 9 they wrote a row of [`PixelResult`]s that was then copied into
//! the image: about a tenth of `ls`'s time went to that copy and to clearing the row.

use super::lanes::{L, V};
use super::pixel::PixelResult;

/// Counts a pass reports.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PassCounts {
    pub solved: usize,
    /// Pixels that needed reweighting (robust only).
    pub reweighted: usize,
    /// IRLS iterations summed over the reweighted pixels.
    pub iterations: usize,
    /// Speckles re-solved from their neighbours' normal (robust only).
    pub repaired: usize,
}

impl std::ops::Add for PassCounts {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self {
            solved: self.solved + o.solved,
            reweighted: self.reweighted + o.reweighted,
            iterations: self.iterations + o.iterations,
            repaired: self.repaired + o.repaired,
        }
    }
}

/// One output row's slices (indexed by column) and the counts of what was stored.
/// A refused pixel is not stored: the row keeps the empty image's masked pixel.
#[derive(Debug)]
pub struct RowOut<'a> {
    pub normal: &'a mut [[f32; 3]],
    pub albedo: &'a mut [[f32; 3]],
    pub mask: &'a mut [bool],
    pub conf: &'a mut [f32],
    pub inl: &'a mut [u16],
    pub counts: PassCounts,
}

impl RowOut<'_> {
    #[inline(always)]
    pub fn put(&mut self, col: usize, r: &PixelResult) {
        let Some(nv) = r.normal else { return };
        self.put_solved(col, nv, r.albedo, r.confidence, r.inliers, r.iterations);
    }

    /// The pixels `l` of a block (starting at column `col`) where `keep[l]`, none of which
    /// needed reweighting: the row is sliced once, so the stores carry no bounds checks
    /// (stored one by one, each pixel's five checks were about 40 instructions).
    #[inline(always)]
    pub fn put_block(
        &mut self,
        col: usize,
        keep: &[bool],
        normal: &[V; 3],
        albedo: &[V; 3],
        conf: &V,
        inliers: &[u16; L],
    ) {
        let n = keep.len().min(L);
        let nrm = &mut self.normal[col..col + n];
        let alb = &mut self.albedo[col..col + n];
        let mask = &mut self.mask[col..col + n];
        let cf = &mut self.conf[col..col + n];
        let inl = &mut self.inl[col..col + n];
        let mut solved = 0;
        for l in 0..n {
            if keep[l] {
                nrm[l] = [normal[0][l], normal[1][l], normal[2][l]];
                alb[l] = [albedo[0][l], albedo[1][l], albedo[2][l]];
                mask[l] = true;
                cf[l] = conf[l];
                inl[l] = inliers[l];
                solved += 1;
            }
        }
        self.counts.solved += solved;
    }

    /// A solved pixel from the lanes of a block: no [`PixelResult`] to build and take
    /// apart. `iterations` > 0: it was reweighted.
    #[inline(always)]
    pub fn put_solved(
        &mut self,
        col: usize,
        normal: [f32; 3],
        albedo: [f32; 3],
        confidence: f32,
        inliers: u16,
        iterations: u8,
    ) {
        self.normal[col] = normal;
        self.albedo[col] = albedo;
        self.mask[col] = true;
        self.conf[col] = confidence;
        self.inl[col] = inliers;
        self.counts.solved += 1;
        if iterations > 0 {
            self.counts.reweighted += 1;
            self.counts.iterations += usize::from(iterations);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refused_pixels_leave_the_row_as_it_was() {
        let (mut n, mut a, mut m, mut c, mut i) = ([[0.0; 3]; 2], [[0.0; 3]; 2], [false; 2], [0.0; 2], [0u16; 2]);
        let mut row = RowOut {
            normal: &mut n,
            albedo: &mut a,
            mask: &mut m,
            conf: &mut c,
            inl: &mut i,
            counts: PassCounts::default(),
        };
        row.put(0, &PixelResult::masked());
        let solved = PixelResult {
            normal: Some([0.0, 0.0, 1.0]),
            albedo: [0.5; 3],
            confidence: 0.9,
            inliers: 12,
            iterations: 2,
        };
        row.put(1, &solved);
        let counts = row.counts;
        assert_eq!(
            counts,
            PassCounts {
                solved: 1,
                reweighted: 1,
                iterations: 2,
                repaired: 0
            }
        );
        assert_eq!(
            (m, n[1], a[1], c[1], i[1]),
            ([false, true], [0.0, 0.0, 1.0], [0.5; 3], 0.9, 12)
        );
        assert_eq!((n[0], c[0], i[0]), ([0.0; 3], 0.0, 0));
    }
}
