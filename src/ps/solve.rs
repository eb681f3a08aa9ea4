//! One solve pass over the image: rows in parallel (rayon), each row in tiles of
//! `TILE_PX` pixels gathered from the native-depth frames and solved lane-wise
//! (`block`), each pixel stored straight into the output image's row
//! (`row_out`; no per-pixel allocation).

use rayon::prelude::*;

use crate::geom::Circle;
use crate::geom::{self, Vec3};
use crate::ps::lanes::block::{self, IrlsPlanes, LaneTile, Op, TileJob, TILE_PX};
use crate::ps::lanes::gather::GatherLights;
use crate::ps::lanes::ls::LsLights;
use crate::ps::lights::{DirSoa, LightRows};
use crate::ps::pixel::{self, PixelResult, Scratch};
use crate::ps::row_out::{RowOut, RowsDone, Span};
use crate::ps::tile::{NearGeometry, Tile};
use crate::ps::Method;
use crate::rgbn::Rgbn;
use crate::stack::{Mask, Stack};

pub use crate::ps::row_out::PassCounts;

/// The rows of (LᵀL)⁻¹Lᵀ as three padded arrays, or `None` when the lights are degenerate.
pub fn pseudo_inverse(dirs: &[Vec3]) -> Option<DirSoa> {
    let mut ata = [[0.0; 3]; 3];
    for d in dirs {
        for a in 0..3 {
            for b in 0..3 {
                ata[a][b] += d[a] * d[b];
            }
        }
    }
    let inv = geom::invert3(ata)?;
    let rows: Vec<Vec3> = dirs
        .iter()
        .map(|d| [geom::dot(inv[0], *d), geom::dot(inv[1], *d), geom::dot(inv[2], *d)])
        .collect();
    Some(DirSoa::new(&rows))
}

/// What to solve and how.
#[derive(Debug, Clone, Copy)]
pub struct Pass<'a> {
    pub stack: &'a Stack,
    pub rows: &'a LightRows,
    pub mask: Option<&'a Mask>,
    pub exclude: &'a [Circle],
    pub method: Method,
    pub near: Option<NearGeometry<'a>>,
}

impl Pass<'_> {
    /// Pixels on or just outside a calibration sphere are not part of the object.
    fn excluded(&self, col: usize, row: usize) -> bool {
        self.exclude
            .iter()
            .any(|c| (col as f64 + 0.5 - c.x).hypot(row as f64 + 0.5 - c.y) < c.r + 3.0)
    }
}

/// Solve every pixel of the pass into `out` (which must be `Rgbn::empty` of the size)
/// with the lane-wise solvers of `block` (AVX2 + FMA when the CPU has them).
pub fn run(pass: &Pass<'_>, out: &mut Rgbn) -> PassCounts {
    run_lanes(pass, out, false)
}

/// [`run`], with `portable` forcing the baseline (SSE) kernels.
pub fn run_lanes(pass: &Pass<'_>, out: &mut Rgbn, portable: bool) -> PassCounts {
    let stack = pass.stack;
    let (w, k) = (stack.width, pass.rows.len());
    let clip = (f32::from(stack.white_level) * 0.98) as u16;
    let pinv: Option<Vec<[f32; 3]>> = match pass.near {
        None => pseudo_inverse(&pass.rows.dir).map(|p| (0..k).map(|j| [p.x[j], p.y[j], p.z[j]]).collect()),
        Some(_) => None,
    };
    let ls = match (pass.method, &pinv) {
        (Method::Ls, Some(p)) => Some(LsLights::new(pass.rows, p)),
        _ => None,
    };
    let gather = GatherLights::new(stack, pass.rows, pinv.as_deref());
    let job = TileJob {
        stack,
        rows: pass.rows,
        pinv: pinv.as_deref(),
        gather: &gather,
        near: pass.near.as_ref(),
        ls: ls.as_ref(),
        clip,
        keep_dark: pass.mask.is_some(),
    };
    let op = match pass.method {
        Method::Ls => Op::Ls,
        Method::Robust => Op::Robust,
    };
    let done = out
        .normal
        .par_chunks_mut(w)
        .zip(out.albedo.par_chunks_mut(w))
        .zip(out.mask.par_chunks_mut(w))
        .zip(out.confidence.par_chunks_mut(w))
        .zip(out.inliers.par_chunks_mut(w))
        .enumerate()
        .map_init(
            || {
                (
                    LaneTile::new(pass.rows, pass.near.is_some()),
                    IrlsPlanes::new(pass.rows.len()),
                    vec![false; w],
                )
            },
            |(tile, planes, want), (row, ((((normal, albedo), mask), conf), inl))| {
                match pass.mask {
                    Some(m) => want.copy_from_slice(&m.data[row * w..(row + 1) * w]),
                    None => want.fill(true),
                }
                if !pass.exclude.is_empty() {
                    for (col, v) in want.iter_mut().enumerate() {
                        *v = *v && !pass.excluded(col, row);
                    }
                }
                let mut out = RowOut::new(normal, albedo, mask, conf, inl);
                if job.ls.is_some() {
                    block::dispatch(
                        Op::LsOnePass,
                        portable,
                        &job,
                        tile,
                        Span {
                            i0: row * w,
                            n: w,
                            want,
                            col0: 0,
                        },
                        planes,
                        &mut out,
                    );
                }
                for c0 in (0..w).step_by(TILE_PX).filter(|_| job.ls.is_none()) {
                    let n = TILE_PX.min(w - c0);
                    let wt = &want[c0..c0 + n];
                    if !wt.iter().any(|&v| v) {
                        continue;
                    }
                    let span = Span {
                        i0: row * w + c0,
                        n,
                        want: wt,
                        col0: c0,
                    };
                    block::dispatch(op, portable, &job, tile, span, planes, &mut out);
                }
                out.done(row * w)
            },
        )
        .reduce(RowsDone::default, RowsDone::merge);
    let mut counts = done.counts;
    if pass.method == Method::Robust {
        counts.solved -= crate::ps::pixel::few_lit::refuse_implausible(out, &done.few_lit);
        // Two sweeps: a repaired pixel can give its neighbour the consensus it lacked.
        counts.repaired += crate::ps::repair::repair_twice(pass, out);
    }
    counts
}

/// The per-pixel reference: the same solve, one pixel at a time with the lights innermost
/// ([`pixel`]). Kept to check the lane-wise solvers against.
pub fn run_reference(pass: &Pass<'_>, out: &mut Rgbn) -> PassCounts {
    let stack = pass.stack;
    let (w, k) = (stack.width, pass.rows.len());
    let clip = (f32::from(stack.white_level) * 0.98) as u16;
    let pinv = match pass.near {
        None => pseudo_inverse(&pass.rows.dir),
        Some(_) => None,
    };
    let shared = if pass.near.is_some() {
        None
    } else {
        Some(pass.rows.soa.view())
    };
    let keep_dark = pass.mask.is_some();
    let done = out
        .normal
        .par_chunks_mut(w)
        .zip(out.albedo.par_chunks_mut(w))
        .zip(out.mask.par_chunks_mut(w))
        .zip(out.confidence.par_chunks_mut(w))
        .zip(out.inliers.par_chunks_mut(w))
        .enumerate()
        .map_init(
            || (Tile::new(k), Scratch::new(pass.rows.padded())),
            |(tile, scratch), (row, ((((normal, albedo), mask), conf), inl))| {
                let mut out = RowOut::new(normal, albedo, mask, conf, inl);
                for c0 in (0..w).step_by(TILE_PX) {
                    let n = TILE_PX.min(w - c0);
                    let i0 = row * w + c0;
                    let wanted = |p: usize| {
                        let col = c0 + p;
                        pass.mask.is_none_or(|m| m.data[i0 + p]) && !pass.excluded(col, row)
                    };
                    if !(0..n).any(wanted) {
                        continue;
                    }
                    tile.gather(stack, pass.rows, i0, n, clip);
                    if let Some(geo) = &pass.near {
                        tile.apply_near(geo, w, i0);
                    }
                    for p in 0..n {
                        if !wanted(p) {
                            continue;
                        }
                        let px = tile.pixel(p, shared);
                        let pv = pinv.as_ref().map(DirSoa::view);
                        let r: PixelResult = match pass.method {
                            Method::Ls => pixel::solve_ls(&px, pv, scratch),
                            Method::Robust => pixel::solve_robust(&px, pv, keep_dark, scratch),
                        };
                        out.put(c0 + p, &r);
                    }
                }
                out.done(row * w)
            },
        )
        .reduce(RowsDone::default, RowsDone::merge);
    let mut counts = done.counts;
    if pass.method == Method::Robust {
        counts.solved -= crate::ps::pixel::few_lit::refuse_implausible(out, &done.few_lit);
        // Two sweeps: a repaired pixel can give its neighbour the consensus it lacked.
        for _ in 0..2 {
            counts.repaired += crate::ps::repair::repair(pass, out);
        }
    }
    counts
}
