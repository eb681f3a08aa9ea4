//! Speckle repair for the robust solver. With few lights (12 in psmImages), a pixel near a
//! shadow boundary can settle in a different local minimum of the robust cost than its
//! neighbours (one light more or less rejected), which shows as isolated flipped pixels.
//! Each such pixel — far (> 10°) from the mean of 8 solved neighbours that agree with one
//! another — is solved again starting from the neighbours' normal, and the new answer is
//! kept only if it explains the pixel's own samples about as well (robust cost at most 15%
//! higher at a shared scale). Pixels at true creases or depth edges, whose neighbours
//! disagree, are never touched, and the data always has the last word.

use rayon::prelude::*;

use crate::geom::{self, Vec3};
use crate::ps::lights::DirSoa;
use crate::ps::pixel::kernel::LUMA;
use crate::ps::pixel::{self, Scratch};
use crate::ps::solve::{pseudo_inverse, Pass};
use crate::ps::tile::Tile;
use crate::rgbn::Rgbn;

/// A pixel this far from its neighbours' mean normal is a speckle candidate.
pub const SPECKLE_DEG: f64 = 10.0;
/// The neighbours agree when their mean resultant length is at least this.
pub const CONSENSUS: f64 = 0.94;
/// The re-solve may cost this much more than the original and still win.
pub const PREFER_CONSISTENT: f64 = 1.15;
/// The shared scale for comparing candidates: a fraction of the albedo (about the model
/// error of real Lambertian-ish surfaces).
pub const COST_SCALE: f32 = 0.03;

/// The unit mean of the 8 neighbours of `i` when all are solved, agree with one another
/// (mean resultant ≥ [`CONSENSUS`]) and `i` is more than [`SPECKLE_DEG`] from it (as a
/// cosine, `cos_speckle`): a speckle and the normal to re-solve it from. The scan sums in
/// f32 and normalises only the pixels it flags.
fn speckle(r: &Rgbn, i: usize, cos_speckle: f32) -> Option<Vec3> {
    let (w, h) = (r.width, r.height);
    let (col, row) = (i % w, i / w);
    if col == 0 || row == 0 || col + 1 >= w || row + 1 >= h {
        return None;
    }
    speckle_inside(r, i, cos_speckle)
}

/// [`speckle`] for a pixel `i` that is not on the image border.
#[inline(always)]
fn speckle_inside(r: &Rgbn, i: usize, cos_speckle: f32) -> Option<Vec3> {
    let w = r.width;
    if !r.mask[i] {
        return None;
    }
    let mut acc = [0.0f32; 3];
    for j in [i - w - 1, i - w, i - w + 1, i - 1, i + 1, i + w - 1, i + w, i + w + 1] {
        if !r.mask[j] {
            return None;
        }
        let n = r.normal[j];
        acc[0] += n[0];
        acc[1] += n[1];
        acc[2] += n[2];
    }
    flagged(r.normal[i], acc, cos_speckle * cos_speckle)
}

/// The speckle test on a pixel's normal `n` and the sum `acc` of its 8 solved
/// neighbours, without a square root: the neighbours agree when |acc| ≥ 8·[`CONSENSUS`],
/// and `n` is a speckle when n·acc < cos·|acc|, i.e. unless n·acc ≥ 0 and
/// (n·acc)² ≥ cos²·|acc|². Returns the neighbours' unit mean.
#[inline(always)]
fn flagged(n: [f32; 3], acc: [f32; 3], cos2: f32) -> Option<Vec3> {
    const AGREE2: f32 = (8.0 * CONSENSUS * 8.0 * CONSENSUS) as f32;
    let len2 = acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2];
    let dot = n[0] * acc[0] + n[1] * acc[1] + n[2] * acc[2];
    if len2 < AGREE2 || (dot >= 0.0 && dot * dot >= cos2 * len2) {
        return None;
    }
    geom::normalize(acc.map(f64::from))
}

/// The speckles of interior row `row` into `found`. The 8-neighbour sums come from a
/// window sliding over the sums of three rows per column (three additions per
/// component and pixel instead of eight, and no branch on the neighbours' masks): the
/// scan of every pixel was 8% of the robust solve's time with a square root, eight
/// mask tests and eight bounds checks per pixel.
fn row_speckles(r: &Rgbn, row: usize, cos2: f32, found: &mut Vec<(usize, Vec3)>) {
    let w = r.width;
    let (rows, masks) = (
        &r.normal[(row - 1) * w..(row + 2) * w],
        &r.mask[(row - 1) * w..(row + 2) * w],
    );
    let (up, rest) = rows.split_at(w);
    let (mid, down) = rest.split_at(w);
    let (up_m, rest_m) = masks.split_at(w);
    let (mid_m, down_m) = rest_m.split_at(w);
    let three = Three {
        up,
        mid,
        down,
        up_m,
        mid_m,
        down_m,
    };
    let (mut left, mut here) = (three.column(0), three.column(1));
    for c in 1..w - 1 {
        let right = three.column(c + 1);
        if left.1 & here.1 & right.1 {
            let n = mid[c];
            let mut acc = [0.0f32; 3];
            for a in 0..3 {
                acc[a] = left.0[a] + here.0[a] + right.0[a] - n[a];
            }
            if let Some(m) = flagged(n, acc, cos2) {
                found.push((row * w + c, m));
            }
        }
        (left, here) = (here, right);
    }
}

/// Three rows of normals and masks, for [`row_speckles`].
struct Three<'a> {
    up: &'a [[f32; 3]],
    mid: &'a [[f32; 3]],
    down: &'a [[f32; 3]],
    up_m: &'a [bool],
    mid_m: &'a [bool],
    down_m: &'a [bool],
}

impl Three<'_> {
    /// Column `c`'s sum of the three normals, and whether all three are solved. A plain
    /// function, not a closure: the closure was left out of line, its result passed
    /// through the stack.
    #[inline(always)]
    fn column(&self, c: usize) -> ([f32; 3], bool) {
        let (a, b, d) = (self.up[c], self.mid[c], self.down[c]);
        let sum = [a[0] + b[0] + d[0], a[1] + b[1] + d[1], a[2] + b[2] + d[2]];
        (sum, self.up_m[c] & self.mid_m[c] & self.down_m[c])
    }
}

/// Repair the speckles of a robust solve in place; returns how many pixels changed.
pub fn repair(pass: &Pass<'_>, out: &mut Rgbn) -> usize {
    repair_some(pass, out, None).len()
}

/// The two sweeps of [`repair`]: the second only looks at the neighbourhoods of the
/// pixels the first changed (elsewhere nothing it depends on has changed, so it would
/// flag and reject the same pixels again). Returns how many pixels changed.
pub fn repair_twice(pass: &Pass<'_>, out: &mut Rgbn) -> usize {
    let first = repair_some(pass, out, None);
    if first.is_empty() {
        return 0;
    }
    let (w, h) = (out.width, out.height);
    let mut near = vec![false; w * h];
    for &i in &first {
        let (c, r) = ((i % w) as i64, (i / w) as i64);
        for dr in -1..=1 {
            for dc in -1..=1 {
                let (cc, rr) = (c + dc, r + dr);
                if cc >= 0 && rr >= 0 && (cc as usize) < w && (rr as usize) < h {
                    near[rr as usize * w + cc as usize] = true;
                }
            }
        }
    }
    let cand: Vec<usize> = (0..w * h).filter(|&i| near[i]).collect();
    first.len() + repair_some(pass, out, Some(&cand)).len()
}

/// One sweep over `candidates` (every pixel when `None`); returns the changed pixels.
fn repair_some(pass: &Pass<'_>, out: &mut Rgbn, candidates: Option<&[usize]>) -> Vec<usize> {
    let stack = pass.stack;
    let w = stack.width;
    let clip = (f32::from(stack.white_level) * 0.98) as u16;
    let pinv = if pass.near.is_none() {
        pseudo_inverse(&pass.rows.dir)
    } else {
        None
    };
    let shared = pass.near.is_none().then(|| pass.rows.soa.view());
    let keep_dark = pass.mask.is_some();
    let cos_speckle = SPECKLE_DEG.to_radians().cos() as f32;
    let flagged: Vec<(usize, Vec3)> = match candidates {
        // Row by row, so that no pixel pays `speckle`'s division of its index into
        // column and row, with sliding sums (`row_speckles`).
        None if out.width < 3 => Vec::new(),
        None => {
            let out = &*out;
            let cos2 = cos_speckle * cos_speckle;
            (1..out.height.saturating_sub(1))
                .into_par_iter()
                .fold(Vec::new, |mut found, row| {
                    row_speckles(out, row, cos2, &mut found);
                    found
                })
                .flatten_iter()
                .collect()
        }
        Some(c) => c
            .par_iter()
            .filter_map(|&i| speckle(out, i, cos_speckle).map(|m| (i, m)))
            .collect(),
    };
    let k = pass.rows.len();
    let fixes: Vec<(usize, pixel::PixelResult)> = flagged
        .par_iter()
        .map_init(
            || (Tile::new(k), Scratch::new(pass.rows.padded())),
            |(tile, s), &(i, m)| {
                tile.gather(stack, pass.rows, i, 1, clip);
                if let Some(geo) = &pass.near {
                    tile.apply_near(geo, w, i);
                }
                let px = tile.pixel(0, shared);
                let a = out.albedo[i];
                let rho = f64::from(LUMA[0] * a[0] + LUMA[1] * a[1] + LUMA[2] * a[2]);
                let old = geom::scale(out.normal[i].map(f64::from), rho);
                let new = pixel::solve_robust_from(&px, geom::scale(m, rho), keep_dark, s);
                let nn = new.normal?;
                let na = new.albedo;
                let nrho = f64::from(LUMA[0] * na[0] + LUMA[1] * na[1] + LUMA[2] * na[2]);
                let newb = geom::scale(nn.map(f64::from), nrho);
                let sigma = COST_SCALE * rho as f32;
                let pv = pinv.as_ref().map(DirSoa::view);
                let c_old = pixel::robust_cost(&px, pv, keep_dark, old, sigma, s);
                let c_new = pixel::robust_cost(&px, pv, keep_dark, newb, sigma, s);
                (c_new <= c_old * PREFER_CONSISTENT + 1e-9).then_some((i, new))
            },
        )
        .flatten()
        .collect();
    for (i, r) in &fixes {
        if let Some(n) = r.normal {
            out.normal[*i] = n;
            out.albedo[*i] = r.albedo;
            out.confidence[*i] = r.confidence;
            out.inliers[*i] = r.inliers;
        }
    }
    fixes.into_iter().map(|(i, _)| i).collect()
}

#[cfg(test)]
mod tests {
    use crate::ps::repair::*;
    use proptest::prelude::*;

    /// A field of normals tilted a few degrees at random, with some pixels masked and
    /// some flipped far from their neighbours. Each component is a multiple of 2⁻¹⁰, so
    /// that any sum of nine is exact in f32 whatever its order: the scan and the
    /// per-pixel test then see the same sums, and no pixel can sit on a threshold that
    /// rounding decides.
    fn field(w: usize, h: usize, seed: u64) -> Rgbn {
        let mut r = Rgbn::empty(w, h);
        let mut s = seed | 1;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for i in 0..w * h {
            let (u, v, kind) = (next() - 0.5, next() - 0.5, next());
            let tilt = if kind < 0.1 { 1.2 } else { 0.15 };
            let n = geom::normalize([tilt * u, tilt * v, 1.0]).unwrap();
            r.normal[i] = n.map(|x| ((x * 1024.0).round() / 1024.0) as f32);
            r.mask[i] = kind > 0.03;
        }
        r
    }

    proptest! {
        /// The sliding-window scan flags exactly the pixels the per-pixel test flags, with
        /// the same neighbours' mean.
        #[test]
        fn row_scan_matches_the_per_pixel_test(w in 3usize..40, h in 3usize..12, seed in any::<u64>()) {
            let r = field(w, h, seed);
            let cos = SPECKLE_DEG.to_radians().cos() as f32;
            let mut scan = Vec::new();
            for row in 1..h - 1 {
                row_speckles(&r, row, cos * cos, &mut scan);
            }
            let each: Vec<(usize, Vec3)> =
                (0..w * h).filter_map(|i| speckle(&r, i, cos).map(|m| (i, m))).collect();
            prop_assert_eq!(scan, each);
        }
    }

    /// The random fields of the proptest do hold speckles for it to find.
    #[test]
    fn the_random_fields_hold_speckles() {
        let cos = SPECKLE_DEG.to_radians().cos() as f32;
        let found: usize = (0..20u64)
            .map(|seed| {
                let r = field(40, 12, seed);
                (0..40 * 12).filter(|&i| speckle(&r, i, cos).is_some()).count()
            })
            .sum();
        assert!(found >= 100, "{found}");
    }

    #[test]
    fn a_flipped_pixel_among_agreeing_neighbours_is_a_speckle() {
        let mut r = Rgbn::empty(5, 5);
        for i in 0..25 {
            r.normal[i] = [0.0, 0.0, 1.0];
            r.mask[i] = true;
        }
        r.normal[12] = [0.6, 0.0, 0.8];
        let cos = SPECKLE_DEG.to_radians().cos() as f32;
        let mut found = Vec::new();
        for row in 1..4 {
            row_speckles(&r, row, cos * cos, &mut found);
        }
        // The centre, and none of its neighbours (each has the centre among its eight,
        // which tilts their mean by ~4.6°, under the 10° test).
        assert_eq!(found.len(), 1);
        assert_eq!(found[0].0, 12);
        assert!((found[0].1[2] - 1.0).abs() < 1e-12);
        // Masking one neighbour removes the consensus.
        r.mask[6] = false;
        found.clear();
        for row in 1..4 {
            row_speckles(&r, row, cos * cos, &mut found);
        }
        assert!(found.is_empty());
    }
}
