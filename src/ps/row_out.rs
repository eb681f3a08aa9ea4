//! One output row, where every solver path stores its pixels.
//!
//! The kernels write each finished pixel straight into the row's slices of the output
//! image rather than into a row of [`PixelResult`]s copied into the image afterwards:
//! that copy and the clearing of the row would cost about a tenth of `ls`'s time.

use crate::ps::lanes::{L, V};
use crate::ps::pixel::PixelResult;

/// The pixels one kernel call solves: `i0 .. i0 + n` of the image (one row segment),
/// those with `want[p]`, each stored at column `col0 + p` of the output row.
#[derive(Debug, Clone, Copy)]
pub struct Span<'a> {
    pub i0: usize,
    pub n: usize,
    pub want: &'a [bool],
    pub col0: usize,
}

/// A block's solved values, lane by lane.
#[derive(Debug, Clone, Copy)]
pub struct LaneValues<'a> {
    pub normal: &'a [V; 3],
    pub albedo: &'a [V; 3],
    pub conf: &'a V,
    pub inliers: &'a [u16; L],
}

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

/// What a pass's rows leave for the whole-image steps after them.
#[derive(Debug, Default)]
pub struct RowsDone {
    pub counts: PassCounts,
    /// Image indices of the pixels [`crate::ps::pixel::few_lit`] solved.
    pub few_lit: Vec<usize>,
}

impl RowsDone {
    /// Two runs of rows as one (a `reduce` step).
    pub fn merge(mut self, mut o: Self) -> Self {
        self.counts = self.counts + o.counts;
        if self.few_lit.len() < o.few_lit.len() {
            std::mem::swap(&mut self.few_lit, &mut o.few_lit);
        }
        self.few_lit.append(&mut o.few_lit);
        self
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
    /// The columns of the pixels [`crate::ps::pixel::few_lit`] solved, for
    /// [`crate::ps::pixel::few_lit::refuse_implausible`] once the whole image is in.
    pub few_lit: Vec<usize>,
}

impl<'a> RowOut<'a> {
    /// The row's slices, nothing stored yet.
    pub fn new(
        normal: &'a mut [[f32; 3]],
        albedo: &'a mut [[f32; 3]],
        mask: &'a mut [bool],
        conf: &'a mut [f32],
        inl: &'a mut [u16],
    ) -> Self {
        Self {
            normal,
            albedo,
            mask,
            conf,
            inl,
            counts: PassCounts::default(),
            few_lit: Vec::new(),
        }
    }

    /// The row's counts and few-lit pixels, the row starting at image index `i0`.
    pub fn done(self, i0: usize) -> RowsDone {
        RowsDone {
            counts: self.counts,
            few_lit: self.few_lit.into_iter().map(|c| i0 + c).collect(),
        }
    }

    #[inline(always)]
    pub fn put(&mut self, col: usize, r: &PixelResult) {
        let Some(nv) = r.normal else { return };
        self.put_solved(col, nv, r.albedo, r.confidence, r.inliers, r.iterations);
        if r.few_lit {
            self.few_lit.push(col);
        }
    }

    /// The pixels `l < lanes` of a block (starting at column `col`) where bit `l` of
    /// `keep` is set, none of which needed reweighting: the row is sliced once, so the stores carry no bounds checks
    /// (stored one by one, each pixel's five checks were about 40 instructions).
    ///
    /// `FMA`: called from the AVX2 kernels, where a block whose every lane is kept is
    /// stored in whole vectors ([`put_full_avx2`]): lane by lane that was about 130
    /// instructions per block, 7% of `ls`'s instructions and 12% of its time.
    #[inline(always)]
    pub fn put_block<const FMA: bool>(&mut self, col: usize, keep: u32, lanes: usize, values: LaneValues<'_>) {
        let LaneValues {
            normal,
            albedo,
            conf,
            inliers,
        } = values;
        #[cfg(target_arch = "x86_64")]
        if FMA && lanes == L && keep == (1 << L) - 1 {
            let r = col..col + L;
            let out = FullBlock {
                normal: &mut self.normal[r.clone()],
                albedo: &mut self.albedo[r.clone()],
                mask: &mut self.mask[r.clone()],
                conf: &mut self.conf[r.clone()],
                inl: &mut self.inl[r],
            };
            // SAFETY: `FMA` kernels run only after a run-time AVX2 + FMA check (see
            // `block::dispatch`).
            #[allow(unsafe_code)]
            unsafe {
                put_full_avx2(out, normal, albedo, conf, inliers)
            };
            self.counts.solved += L;
            return;
        }
        let n = lanes.min(L);
        let nrm = &mut self.normal[col..col + n];
        let alb = &mut self.albedo[col..col + n];
        let mask = &mut self.mask[col..col + n];
        let cf = &mut self.conf[col..col + n];
        let inl = &mut self.inl[col..col + n];
        let mut solved = 0;
        for l in 0..n {
            if keep >> l & 1 == 1 {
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

/// One block's slices of a row, [`L`] pixels each.
#[cfg(target_arch = "x86_64")]
struct FullBlock<'r> {
    normal: &'r mut [[f32; 3]],
    albedo: &'r mut [[f32; 3]],
    mask: &'r mut [bool],
    conf: &'r mut [f32],
    inl: &'r mut [u16],
}

/// Three lane vectors (x, y, z of eight pixels) as eight interleaved triples: each
/// output vector takes its x, y and z from one shared permutation of the three and two
/// blends (the triples' order repeats every three positions).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn interleave3(v: &[V; 3], out: &mut [[f32; 3]]) {
    use crate::ps::lanes::from_lanes;
    use std::arch::x86_64::*;
    let out = &mut out[..L];
    let (x, y, z) = (from_lanes(v[0]), from_lanes(v[1]), from_lanes(v[2]));
    let idx = [
        _mm256_setr_epi32(0, 0, 0, 1, 1, 1, 2, 2),
        _mm256_setr_epi32(2, 3, 3, 3, 4, 4, 4, 5),
        _mm256_setr_epi32(5, 5, 6, 6, 6, 7, 7, 7),
    ];
    let p = |i: usize| {
        (
            _mm256_permutevar8x32_ps(x, idx[i]),
            _mm256_permutevar8x32_ps(y, idx[i]),
            _mm256_permutevar8x32_ps(z, idx[i]),
        )
    };
    let (px, py, pz) = p(0);
    let o0 = _mm256_blend_ps::<0x24>(_mm256_blend_ps::<0x92>(px, py), pz);
    let (px, py, pz) = p(1);
    let o1 = _mm256_blend_ps::<0x49>(_mm256_blend_ps::<0x24>(px, py), pz);
    let (px, py, pz) = p(2);
    let o2 = _mm256_blend_ps::<0x92>(_mm256_blend_ps::<0x49>(px, py), pz);
    let dst = out.as_mut_ptr().cast::<f32>();
    // SAFETY: `out` holds exactly L triples, 24 f32: the three unaligned stores write
    // its 96 bytes.
    #[allow(unsafe_code)]
    unsafe {
        _mm256_storeu_ps(dst, o0);
        _mm256_storeu_ps(dst.add(8), o1);
        _mm256_storeu_ps(dst.add(16), o2);
    }
}

/// A block whose every pixel is kept, in whole vectors.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline(never)]
fn put_full_avx2(out: FullBlock<'_>, normal: &[V; 3], albedo: &[V; 3], conf: &V, inliers: &[u16; L]) {
    interleave3(normal, out.normal);
    interleave3(albedo, out.albedo);
    out.conf[..L].copy_from_slice(conf);
    out.inl[..L].copy_from_slice(inliers);
    out.mask[..L].fill(true);
}

#[cfg(test)]
mod tests {
    use crate::ps::row_out::*;

    /// A row's buffers of `w` pixels, every value `fill` (masks false, inliers 0).
    #[derive(Debug, Clone, PartialEq)]
    struct Bufs(Vec<[f32; 3]>, Vec<[f32; 3]>, Vec<bool>, Vec<f32>, Vec<u16>);

    impl Bufs {
        fn new(w: usize, fill: f32) -> Self {
            Self(
                vec![[fill; 3]; w],
                vec![[fill; 3]; w],
                vec![false; w],
                vec![fill; w],
                vec![0; w],
            )
        }

        fn row(&mut self) -> RowOut<'_> {
            RowOut::new(&mut self.0, &mut self.1, &mut self.2, &mut self.3, &mut self.4)
        }
    }

    #[test]
    fn refused_pixels_leave_the_row_as_it_was() {
        let mut bufs = Bufs::new(2, 0.0);
        let mut row = bufs.row();
        row.put(0, &PixelResult::masked());
        let solved = PixelResult {
            normal: Some([0.0, 0.0, 1.0]),
            albedo: [0.5; 3],
            confidence: 0.9,
            inliers: 12,
            iterations: 2,
            few_lit: false,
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
        let Bufs(n, a, m, c, i) = bufs;
        assert_eq!(
            (&m[..], n[1], a[1], c[1], i[1]),
            (&[false, true][..], [0.0, 0.0, 1.0], [0.5; 3], 0.9, 12)
        );
        assert_eq!((n[0], c[0], i[0]), ([0.0; 3], 0.0, 0));
    }

    /// The whole-vector store of a fully kept block writes what the lane-by-lane store
    /// writes, and nothing outside the block.
    #[test]
    fn full_blocks_store_as_lane_by_lane() {
        #[cfg(target_arch = "x86_64")]
        if !std::arch::is_x86_feature_detected!("avx2") || !std::arch::is_x86_feature_detected!("fma") {
            return;
        }
        let lanes = |base: f32| -> [V; 3] {
            std::array::from_fn(|a| std::array::from_fn(|l| base + 10.0 * a as f32 + l as f32))
        };
        let (normal, albedo) = (lanes(0.5), lanes(100.25));
        let conf: V = std::array::from_fn(|l| 0.1 * l as f32);
        let inliers: [u16; L] = std::array::from_fn(|l| 3 + l as u16);
        let mut rows = Vec::new();
        for fast in [false, true] {
            let mut bufs = Bufs::new(L + 5, -1.0);
            let mut row = bufs.row();
            let keep = (1 << L) - 1;
            if fast {
                row.put_block::<true>(
                    2,
                    keep,
                    L,
                    LaneValues {
                        normal: &normal,
                        albedo: &albedo,
                        conf: &conf,
                        inliers: &inliers,
                    },
                );
            } else {
                row.put_block::<false>(
                    2,
                    keep,
                    L,
                    LaneValues {
                        normal: &normal,
                        albedo: &albedo,
                        conf: &conf,
                        inliers: &inliers,
                    },
                );
            }
            assert_eq!(row.counts.solved, L);
            rows.push(bufs);
        }
        assert_eq!(rows[0], rows[1]);
        let Bufs(n, _, m, _, _) = &rows[1];
        assert_eq!(n[2 + 3], [3.5, 13.5, 23.5]);
        assert!(!m[1] && m[2] && m[2 + L - 1] && !m[2 + L]);
        // A partial block stores exactly the lanes whose bits are set, below `lanes`.
        let mut bufs = Bufs::new(L + 5, -1.0);
        let mut row = bufs.row();
        row.put_block::<true>(
            2,
            0b1010_0101,
            7,
            LaneValues {
                normal: &normal,
                albedo: &albedo,
                conf: &conf,
                inliers: &inliers,
            },
        );
        assert_eq!(row.counts.solved, 3);
        let Bufs(n, _, m, _, _) = &bufs;
        let stored: Vec<usize> = (0..L + 5).filter(|&c| m[c]).collect();
        assert_eq!(stored, vec![2, 4, 7]);
        assert_eq!(n[4], [2.5, 12.5, 22.5]);
    }
}
