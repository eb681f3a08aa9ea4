//! Speckle repair for the robust solver. With few lights (12 in psmImages), a pixel near a
//! shadow boundary can settle in a different local minimum of the robust cost than its
//! neighbours (one light more or less rejected), which shows as isolated flipped pixels.
//! Each such pixel — far (> 10°) from the mean of 8 solved neighbours that agree with one
//! another — is solved again starting from the neighbours' normal, and the new answer is
//! kept only if it explains the pixel's own samples about as well (robust cost at most 15%
//! higher at a shared scale). Pixels at true creases or depth edges, whose neighbours
//! disagree, are never touched, and the data always has the last word.

use rayon::prelude::*;

use super::kernel::LUMA;
use super::lights::DirSoa;
use super::pixel::{self, Scratch};
use super::solve::{pseudo_inverse, Pass};
use super::tile::Tile;
use crate::geom::{self, Vec3};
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
    let len = (acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2]).sqrt();
    if len < 8.0 * CONSENSUS as f32 {
        return None;
    }
    let n = r.normal[i];
    if n[0] * acc[0] + n[1] * acc[1] + n[2] * acc[2] >= cos_speckle * len {
        return None;
    }
    geom::normalize(acc.map(f64::from))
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
        // column and row (the scan went from 6.4% to 5.6% of the robust solve).
        None if out.width < 3 => Vec::new(),
        None => {
            let (w, h) = (out.width, out.height);
            let out = &*out;
            (1..h.saturating_sub(1))
                .into_par_iter()
                .flat_map_iter(|row| {
                    (row * w + 1..(row + 1) * w - 1)
                        .filter_map(move |i| speckle_inside(out, i, cos_speckle).map(|m| (i, m)))
                })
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
