//! Robust phase 2: Tukey IRLS on the blocks of a tile whose pixels need reweighting, on
//! the tile's own planes.
//!
//! A block reweights where it lies: copying the waiting pixels into lanes of their own
//! (so that no lane idles) costs more per pixel than a round of the IRLS (four planes
//! per pixel, one sample at a time), and such a round needs three passes over the
//! lights: (A) the residual scale and the finish sums, (B) the new weights, then their
//! normal equations. Reweighted in place, a round is two passes: the scale of the next round
//! follows from the sums already in hand (see [`Reweight`]), and the finish sums are
//! taken once per block, at its end. A block runs as many rounds as its slowest pixel
//! (on the bench scene 1.67 times the lane rounds of the streaming lanes), but each round
//! is cheaper and nothing is copied. A converged lane keeps its weights and its normal
//! while its neighbours go on, so every pixel's answer is its own.
//!
//! The blocks of a tile take their rounds in turn, so that one block's passes run while
//! another's 3×3 solve and square roots complete.

use crate::ps::lanes::block::{dirs_of, finish_pass, results, LaneTile, BLOCKS};
use crate::ps::lanes::fit::{self as lane_fit, Fit, Unit, D, DZ};
use crate::ps::lanes::normal_eq::{band_eq_any, band_squares, normal_eq_any, Weights};
use crate::ps::lanes::passes::{base_squares_pass, weight_pass, WeightConsts};
use crate::ps::lanes::{F8, L, ONE, V, Z, ZF};
use crate::ps::pixel::{
    CONVERGED, FLOOR_FRAC, MAX_ITERS, MIN_REDUNDANT, MIN_SHADING, SCALE_FLOOR, SPECULAR_CONE_COS, TUKEY_C,
    TUKEY_SPECULAR,
};
use crate::ps::row_out::RowOut;

/// Where a block's lanes start reweighting: the darker half of the base samples (specular
/// light only ever adds) where there are enough of them and they give a fit, else every
/// base sample from the base fit; and the scale of the residuals there. The block's
/// waiting pixels (usually all eight or none) share one fit, whose sums give the scale.
pub(super) struct Start {
    pub fit: Fit,
    pub unit: Unit,
    /// The start weights' upper bound per lane (see [`start_weight`]).
    upto: V,
    sigma: V,
    /// The lanes with [`MIN_REDUNDANT`] base samples ([`redundant_lanes`]), as 1 or 0.
    redundant: [bool; L],
    red: V,
}

/// The [`Start`] of block `blk`'s lanes from their base fit, shadow floor, mean base
/// grey, base count and the base fit's squares Σ r² over the base samples (phase 1's
/// fused pass). The scale needs no pass: over the darker half it follows from the band's
/// sums ([`band_squares`]), and over every base sample it is phase 1's.
#[inline(always)]
pub(super) fn irls_start<const FMA: bool>(
    t: &LaneTile,
    blk: usize,
    base: &Fit,
    floor: V,
    mean: V,
    nbase: V,
    base_squares: V,
) -> Start {
    let k = t.k;
    let r = t.range(blk);
    let (redundant, red) = redundant_lanes(nbase);
    let mut fit = *base;
    let mut dark = [false; L];
    let mut s2 = base_squares;
    let mut s0 = nbase;
    if redundant.iter().any(|&v| v) {
        let d = dirs_of(&t.dir, t.near, k, blk);
        let ((a, bv, cnt), g2) = band_eq_any::<FMA>(&t.outer, d, &t.grey[r], floor, mean);
        let sol = lane_fit::solve(&a, &bv);
        for l in 0..L {
            dark[l] = redundant[l] & (cnt[l] >= 3.0) & sol.ok[l];
        }
        lane_fit::take_lanes(&mut fit.b, &sol.b, &dark);
        let band = band_squares(&a, &bv, g2, &sol.b);
        for l in 0..L {
            s2[l] = if dark[l] { band[l] } else { s2[l] };
            s0[l] = if dark[l] { cnt[l] } else { s0[l] };
        }
    }
    for l in 0..L {
        fit.ok[l] = true;
    }
    let unit = fit.unit();
    let upto = start_upto(&dark, mean);
    let mut sigma = Z;
    for l in 0..L {
        sigma[l] = tukey_scale(s2[l], s0[l], unit.rho[l]);
    }
    Start {
        fit,
        unit,
        upto,
        sigma,
        redundant,
        red,
    }
}

/// The lanes with at least [`MIN_REDUNDANT`] base samples (counted in `nbase`), as flags
/// and as 1 or 0. (Compared as f32: the count is a whole number, and its conversion to an
/// integer was a hundred scalar instructions a block.)
#[inline(always)]
fn redundant_lanes(nbase: V) -> ([bool; L], V) {
    let mut redundant = [false; L];
    let mut red = Z;
    for l in 0..L {
        redundant[l] = nbase[l] >= MIN_REDUNDANT as f32;
        red[l] = if redundant[l] { 1.0 } else { 0.0 };
    }
    (redundant, red)
}

/// The start weights' upper bound per lane: the mean for a darker-half start, +∞ for a
/// start from every base sample.
fn start_upto(dark: &[bool; L], mean: V) -> V {
    let mut upto = Z;
    for l in 0..L {
        upto[l] = if dark[l] { mean[l] } else { f32::INFINITY };
    }
    upto
}

/// A start weight: 1 for a base sample (above `floor`) not above `upto` (the mean for a
/// darker-half start, +∞ otherwise), as `crate::ps::lanes::block::pixel`'s IRLS forms them.
#[inline(always)]
fn start_weight(g: F8, floor: F8, upto: F8) -> F8 {
    g.gt_select(upto, ZF, g.gt_select(floor, ONE, ZF))
}

/// The Tukey scale: the rms residual over a weight of `s0` with squares summing to `s2`,
/// no less than [`SCALE_FLOOR`] of the albedo `rho`.
#[inline(always)]
fn tukey_scale(s2: f32, s0: f32, rho: f64) -> f32 {
    ((f64::from(s2) / f64::from(s0).max(1e-12)).sqrt() as f32)
        .max(SCALE_FLOOR * rho as f32)
        .max(1e-6)
}

/// [`tukey_scale`] of every lane.
#[inline(always)]
fn tukey_scales(s2: V, s0: V, rho: V) -> V {
    let mut out = Z;
    for l in 0..L {
        out[l] = tukey_scale(s2[l], s0[l], f64::from(rho[l]));
    }
    out
}

/// The weight planes of a tile's reweighting blocks: two per block (the current weights
/// and the next), `k` vectors each.
#[derive(Debug, Clone)]
pub struct IrlsPlanes {
    k: usize,
    a: Vec<V>,
    b: Vec<V>,
}

impl IrlsPlanes {
    /// Planes for `k` lights.
    pub fn new(k: usize) -> Self {
        Self {
            k,
            a: vec![Z; k * BLOCKS],
            b: vec![Z; k * BLOCKS],
        }
    }

    /// Block `blk`'s current weights and its next ones (`flip` swaps the two planes).
    fn pair(&mut self, blk: usize, flip: bool) -> (&mut [V], &mut [V]) {
        let r = blk * self.k..(blk + 1) * self.k;
        let (a, b) = (&mut self.a[r.clone()], &mut self.b[r]);
        if flip {
            (b, a)
        } else {
            (a, b)
        }
    }
}

/// One block's reweighting.
///
/// The scale of a redundant lane (at least [`MIN_REDUNDANT`] base samples) is the
/// weighted rms residual σ² = Σ w·r² / Σ w of the current normal over the weights that
/// gave it (as `crate::ps::lanes::block::pixel`'s IRLS). That needs no pass of its own: the new normal b′
/// minimises the weighted squares Q(b) = Σ w·(g − b·l)², a quadratic with Hessian
/// A = Σ w·l·lᵀ (the normal equations just summed), so Q(b′) = Q(b) − (b′ − b)ᵀA(b′ − b),
/// where Q(b) is summed by the weight pass as it forms w, and Σ w = trace A (unit light
/// directions). Taken from Q(b) and not as Σ w·g² − b′·Σ w·g·l, it loses no digits to
/// cancellation. A lane with fewer base samples takes its scale over all of them with
/// a pass of its own (the 12-light sets: one rejection there must not shrink the scale
/// into the next).
#[derive(Debug, Clone, Copy)]
pub(super) struct Reweight {
    blk: usize,
    /// The current scaled normal, and the lanes still reweighting.
    b: [D; 3],
    iterating: [bool; L],
    /// The lanes whose results this block stores at its end.
    queued: [bool; L],
    iterations: [u8; L],
    /// This round's scale: the start's, then the last round's sums (redundant lanes).
    sigma: V,
    s2: V,
    s0: V,
    floor: V,
    nbase: V,
    redundant: [bool; L],
    /// The tighter cut of a positive residual in the specular cone (Tukey's c for a lane
    /// that is not redundant).
    spec_cut: V,
    upto: V,
    /// No round has run: the current weights are the start's, not stored.
    first: bool,
    /// Which of the block's weight planes holds the current weights.
    flip: bool,
}

impl Reweight {
    /// No block: a placeholder for the tile's array of reweighting blocks.
    pub const IDLE: Self = Self {
        blk: 0,
        b: [[0.0; L]; 3],
        iterating: [false; L],
        queued: [false; L],
        iterations: [0; L],
        sigma: Z,
        s2: Z,
        s0: Z,
        floor: Z,
        nbase: Z,
        redundant: [false; L],
        spec_cut: Z,
        upto: Z,
        first: true,
        flip: false,
    };

    /// Block `blk`'s lanes `queued` from `start`, with phase 1's shadow floor and base
    /// count.
    pub fn new(blk: usize, start: &Start, queued: [bool; L], floor: V, nbase: V) -> Self {
        let spec_cut = F8(start.red)
            .gt_select(ZF, F8::splat(TUKEY_SPECULAR), F8::splat(TUKEY_C))
            .0;
        Self {
            blk,
            b: start.fit.b,
            iterating: queued,
            queued,
            iterations: [0; L],
            sigma: start.sigma,
            s2: Z,
            s0: Z,
            floor,
            nbase,
            redundant: start.redundant,
            spec_cut,
            upto: start.upto,
            first: true,
            flip: false,
        }
    }
}

/// Reweight `blocks` of the tile `t` until each lane converges (or stops), then store
/// their results into `out` (block `blk`'s lane `l` at column `slot0 + blk·L + l`).
#[inline(always)]
pub(super) fn reweight_tile<const FMA: bool>(
    t: &LaneTile,
    blocks: &mut [Reweight],
    planes: &mut IrlsPlanes,
    slot0: usize,
    out: &mut RowOut<'_>,
) {
    loop {
        let mut any = false;
        for rw in blocks.iter_mut() {
            if rw.iterating.contains(&true) {
                round::<FMA>(t, rw, planes);
                any = true;
            }
        }
        if !any {
            break;
        }
    }
    for rw in blocks.iter() {
        finish::<FMA>(t, rw, planes, slot0, out);
    }
}

/// One round of block `rw`: the new weights from the current normal and scale, their
/// normal equations, the new normal and the next round's scale. The work between the
/// passes is lane-wise and branch-free (`&`, not `&&`), so that it vectorises: per lane
/// with branches and divisions it was half the cost of the passes.
#[inline(always)]
fn round<const FMA: bool>(t: &LaneTile, rw: &mut Reweight, planes: &mut IrlsPlanes) {
    let k = t.k;
    let blk = rw.blk;
    let r = t.range(blk);
    let g = &t.grey[r][..k];
    let d = t.dirs(blk);
    let d = [&d[0][..k], &d[1][..k], &d[2][..k]];
    let fit = Fit {
        b: rw.b,
        ok: rw.iterating,
    };
    let u = fit.unit();
    // A lane without a normal stops with what it has (and is refused at the finish).
    for l in 0..L {
        rw.iterating[l] &= u.ok[l];
    }
    if !rw.iterating.contains(&true) {
        return;
    }
    let rho = u.rho_f32();
    if !rw.first {
        if (0..L).any(|l| rw.iterating[l] & !rw.redundant[l]) {
            // The scale over every base sample.
            let s2 = base_squares_pass::<FMA>(d, g, fit.to_f32(), rw.floor);
            for l in 0..L {
                rw.s2[l] = if rw.redundant[l] { rw.s2[l] } else { s2[l] };
                rw.s0[l] = if rw.redundant[l] { rw.s0[l] } else { rw.nbase[l] };
            }
        }
        rw.sigma = tukey_scales(rw.s2, rw.s0, rho);
    }
    let sigma = F8(rw.sigma);
    let mut tukey = Z;
    for l in 0..L {
        tukey[l] = if rw.iterating[l] { 1.0 } else { 0.0 };
    }
    let consts = WeightConsts {
        n: u.n,
        rho,
        two_nz: (F8::splat(2.0) * F8(u.n[2])).0,
        floor: F8(rw.floor).max(F8::splat(FLOOR_FRAC) * F8(rho)).0,
        inv_c: (ONE / (F8::splat(TUKEY_C) * sigma)).0,
        inv_s: (ONE / (F8(rw.spec_cut) * sigma)).0,
        tukey,
        cone: SPECULAR_CONE_COS,
        min_shading: MIN_SHADING,
    };
    let (w, next) = planes.pair(blk, rw.flip);
    let q = weight_pass::<FMA>(d, g, w, next, &consts);
    let (a, bv, cnt) = normal_eq_any::<FMA>(&t.outer, d, g, Weights::Plane(next));
    let sol = lane_fit::solve(&a, &bv);
    let mut solved = [false; L];
    let mut failed = false;
    for l in 0..L {
        solved[l] = rw.iterating[l] & (cnt[l] >= 3.0) & sol.ok[l];
        failed |= rw.iterating[l] & !solved[l];
    }
    if failed {
        // Stop with the previous weights (rare).
        for l in 0..L {
            if !(rw.iterating[l] & !solved[l]) {
                continue;
            }
            if rw.first {
                let (floor, upto) = (F8::splat(rw.floor[l]), F8::splat(rw.upto[l]));
                for (n, gv) in next.iter_mut().zip(g) {
                    n[l] = start_weight(F8::splat(gv[l]), floor, upto).0[0];
                }
            } else {
                for (n, wv) in next.iter_mut().zip(w.iter()) {
                    n[l] = wv[l];
                }
            }
        }
    }
    // Separate loops over one type each: mixed in one loop (f64, f32, u8, bool), the
    // compiler left it scalar, eight times 56 instructions a round.
    let mut moved = DZ;
    let mut s2 = Z;
    let mut s0 = Z;
    for l in 0..L {
        let delta = [
            sol.b[0][l] - rw.b[0][l],
            sol.b[1][l] - rw.b[1][l],
            sol.b[2][l] - rw.b[2][l],
        ];
        moved[l] = (delta[0] * delta[0] + delta[1] * delta[1] + delta[2] * delta[2]).sqrt() / u.rho[l].max(1e-9);
        let h = [0, 1, 2, 3, 4, 5].map(|i| f64::from(a[i][l]));
        s2[l] = squares_at_minimum(q[l], &h, delta);
        s0[l] = a[0][l] + a[3][l] + a[5][l];
    }
    let mut keep = Z;
    for l in 0..L {
        keep[l] = if solved[l] { 1.0 } else { 0.0 };
    }
    let ok = F8(keep);
    rw.s2 = ok.gt_select(ZF, F8(s2), F8(rw.s2)).0;
    rw.s0 = ok.gt_select(ZF, F8(s0), F8(rw.s0)).0;
    lane_fit::take_lanes(&mut rw.b, &sol.b, &solved);
    for l in 0..L {
        rw.iterations[l] += u8::from(solved[l]);
    }
    for l in 0..L {
        rw.iterating[l] = solved[l] & (moved[l] >= CONVERGED) & (rw.iterations[l] < MAX_ITERS as u8);
    }
    rw.first = false;
    rw.flip = !rw.flip;
}

/// The weighted squares Q(b′) = Σ w·(g − b′·l)² at the minimiser b′ = b + δ of Q, from
/// Q(b) = `q` and the Hessian's upper triangle `h` = Σ w·l·lᵀ (xx, xy, xz, yy, yz, zz):
/// Q(b′) = Q(b) − δᵀ·h·δ (a quadratic about its minimum), never below 0.
#[inline(always)]
fn squares_at_minimum(q: f32, h: &[f64; 6], delta: [f64; 3]) -> f32 {
    let [dx, dy, dz] = delta;
    let drop =
        h[0] * dx * dx + h[3] * dy * dy + h[5] * dz * dz + 2.0 * (h[1] * dx * dy + h[2] * dx * dz + h[4] * dy * dz);
    (f64::from(q) - drop).max(0.0) as f32
}

/// Block `rw`'s results: the finish sums over its final weights, into `out`.
#[inline(always)]
fn finish<const FMA: bool>(t: &LaneTile, rw: &Reweight, planes: &mut IrlsPlanes, slot0: usize, out: &mut RowOut<'_>) {
    let k = t.k;
    let blk = rw.blk;
    let r = t.range(blk);
    let g = &t.grey[r.clone()][..k];
    let d = t.dirs(blk);
    let d = [&d[0][..k], &d[1][..k], &d[2][..k]];
    let rgb = [&t.rgb[0][r.clone()][..k], &t.rgb[1][r.clone()][..k], &t.rgb[2][r][..k]];
    let fit = Fit { b: rw.b, ok: rw.queued };
    let u = fit.unit();
    let (w, _) = planes.pair(blk, rw.flip);
    let f = finish_pass::<FMA>(d, g, rgb, Some(w), false, u.n, u.rho_f32());
    let res = results(&f, &u);
    for l in 0..L {
        if rw.queued[l] {
            res.put(out, slot0 + blk * L + l, &u, l, rw.iterations[l].max(1));
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::ps::lanes::block::irls::*;
    use proptest::prelude::*;

    proptest! {
        /// The next round's scale without a pass: the squares at the weighted fit, from
        /// the squares at any other normal and the normal equations, match the squares
        /// summed sample by sample.
        #[test]
        fn squares_at_the_fit_follow_from_the_sums(
            samples in proptest::collection::vec(
                ((-1.0f64..1.0, -1.0f64..1.0, 0.2f64..1.0), 0.0f64..1.0, 0.0f64..1.0),
                3..40,
            ),
            b in (-1.0f64..1.0, -1.0f64..1.0, 0.0f64..1.0),
        ) {
            let lights: Vec<([f64; 3], f64, f64)> = samples
                .iter()
                .map(|&((x, y, z), g, w)| {
                    let n = (x * x + y * y + z * z).sqrt();
                    ([x / n, y / n, z / n], g, w)
                })
                .collect();
            let b = [b.0, b.1, b.2];
            let mut h = [0.0; 6];
            let mut c = [0.0; 3];
            for &(l, g, w) in &lights {
                let idx = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];
                for (k, &(i, j)) in idx.iter().enumerate() {
                    h[k] += w * l[i] * l[j];
                }
                for i in 0..3 {
                    c[i] += w * g * l[i];
                }
            }
            let a = [[h[0], h[1], h[2]], [h[1], h[3], h[4]], [h[2], h[4], h[5]]];
            let Some(fit) = crate::geom::solve3(a, c) else { return Ok(()) };
            let squares = |p: [f64; 3]| -> f64 {
                lights
                    .iter()
                    .map(|&(l, g, w)| {
                        let r = g - (p[0] * l[0] + p[1] * l[1] + p[2] * l[2]);
                        w * r * r
                    })
                    .sum()
            };
            let delta = [fit[0] - b[0], fit[1] - b[1], fit[2] - b[2]];
            let got = f64::from(squares_at_minimum(squares(b) as f32, &h, delta));
            let want = squares(fit);
            // f32 rounding of Q(b), relative to Q(b), and of the result.
            let tol = 1e-6 * squares(b) + 1e-6 * want + 1e-9;
            prop_assert!((got - want).abs() <= tol, "{got} vs {want} (tol {tol})");
        }
    }
}
