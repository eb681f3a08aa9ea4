//! Near lights: each light has a position, so the direction towards it and its
//! inverse-square fall-off differ per pixel, and depend on the pixel's depth. The solve
//! alternates: solve normals with the current depth (first the object plane z = 0),
//! integrate them into a new depth, solve again. Two refinements are enough in practice:
//! the depth only enters through directions and distances, which change slowly with it.

use crate::geom::Circle;
use crate::ps::integrate;
use crate::ps::lights::LightRows;
use crate::ps::solve::{self, Pass, PassCounts};
use crate::ps::tile::NearGeometry;
use crate::ps::Method;
use crate::rgbn::Rgbn;
use crate::stack::{Mask, Stack};

/// Solve passes: the plane, then two depth refinements.
pub const NEAR_PASSES: usize = 3;
/// Long side of the coarse grid the depth is integrated on.
pub const DEPTH_GRID: usize = 256;

/// Solve with per-pixel light directions and fall-off. `rows.position` must be set.
/// Returns the image, the last pass's counts and the number of passes.
pub fn solve_near(
    stack: &Stack,
    rows: &LightRows,
    mask: Option<&Mask>,
    exclude: &[Circle],
    method: Method,
) -> (Rgbn, PassCounts, usize) {
    let (w, h) = (stack.width, stack.height);
    let positions = rows.position.clone().unwrap_or_default();
    let mut depth = vec![0.0f32; w * h];
    let mut out = Rgbn::empty(w, h);
    let mut counts = PassCounts::default();
    for pass_no in 0..NEAR_PASSES {
        out = Rgbn::empty(w, h);
        let geo = NearGeometry {
            positions: &positions,
            depth: &depth,
            reference: crate::stack::lights::reference_point(w, h),
        };
        let pass = Pass {
            stack,
            rows,
            mask,
            exclude,
            method,
            near: Some(geo),
        };
        counts = solve::run(&pass, &mut out);
        if pass_no + 1 < NEAR_PASSES {
            depth = integrate::depth_from_normals(&out, DEPTH_GRID);
        }
    }
    (out, counts, NEAR_PASSES)
}
