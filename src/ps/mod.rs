//! Photometric stereo: a stack and its lights to an RGBN image.
//!
//! The stack stays at native depth. Rows are solved in parallel (`solve`), each in tiles
//! of a few dozen pixels gathered into small f32 buffers with the lights innermost
//! (`tile`), and written into the image row by row (`row_out`). Two engines share
//! that frame:
//!
//! * [`pixel`]: the per-pixel reference solvers (`ls` and `robust`, with [`pixel::few_lit`]
//!   for pixels that too few lights reach), written once per pixel for clarity; they are
//!   what the vector engine is tested against, and what it falls back to.
//! * `lanes`: the vector engine, the same arithmetic on eight pixels at a time in the
//!   lanes of one vector (`lanes::block` for both methods, `lanes::ls` for the one-pass
//!   `ls`), built portable and for AVX2 + FMA and AVX-512 behind a run-time check.
//!
//! Lights with positions are solved as near lights ([`near`]): per-pixel directions and
//! inverse-square fall-off from a depth integrated from the normals ([`integrate`]).
//! Depth edges from the shadows each light casts are a separate stage ([`edges`]);
//! [`preview`] keeps a live least-squares normal map during capture.

pub mod edge_eval;
pub mod edges;
pub mod integrate;
pub(crate) mod lanes;
pub mod lights;
pub mod near;
pub mod pixel;
pub mod preview;
pub mod repair;
pub(crate) mod row_out;
pub mod solve;
pub mod stream;
pub(crate) mod tile;

use serde::{Deserialize, Serialize};

pub use lights::{light_rows, LightRows};

use crate::geom::Circle;
use crate::rgbn::Rgbn;
use crate::stack::Lights;
use crate::stack::{Mask, Stack};
use crate::{Error, Result};

/// Which solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Plain least squares over every light: the DiLiGenT baseline definition.
    Ls,
    /// Shadow and highlight rejection, then Tukey-weighted IRLS (see [`pixel`]).
    #[default]
    Robust,
}

impl Method {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "ls" => Some(Self::Ls),
            "robust" => Some(Self::Robust),
            _ => None,
        }
    }
}

/// Whether lights with positions are solved as near lights.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum NearMode {
    /// Near lights when every light has a position, else directional.
    #[default]
    Auto,
    /// Always directional (each light's direction from the scene centre).
    Off,
}

#[derive(Debug, Clone, Default)]
pub struct SolveOptions {
    pub method: Method,
    /// Circles to leave out of the result (the calibration spheres), grown by 3 px.
    pub exclude: Vec<Circle>,
    pub near: NearMode,
}

/// What the solver did, for reports.
#[derive(Debug, Clone, Serialize)]
pub struct SolveStats {
    pub pixels: usize,
    pub solved: usize,
    pub lights: usize,
    pub method: Method,
    /// Pixels whose least-squares fit was not clean and needed reweighting.
    pub reweighted: usize,
    /// Mean IRLS iterations over the reweighted pixels.
    pub mean_iterations: f64,
    /// Isolated pixels re-solved from their neighbours' consensus normal.
    pub repaired: usize,
    /// Near-light solve (per-pixel directions and fall-off).
    pub near: bool,
    /// Solve passes run (near lights: one per depth refinement).
    pub passes: usize,
}

/// Solve `stack` under `lights`. `mask` limits the pixels (default: the stack's mask, else
/// every pixel with signal).
pub fn solve(stack: &Stack, lights: &Lights, mask: Option<&Mask>, opts: &SolveOptions) -> Result<(Rgbn, SolveStats)> {
    let rows = light_rows(stack, lights)?;
    let (w, h) = (stack.width, stack.height);
    let mask = mask.or(stack.mask.as_ref());
    if let Some(m) = mask {
        if m.width != w || m.height != h {
            return Err(Error::Invalid(format!(
                "mask is {}x{} but the frames are {}x{}",
                m.width, m.height, w, h
            )));
        }
    }
    let near = opts.near == NearMode::Auto && rows.position.is_some();
    let (out, counts, passes) = if near {
        near::solve_near(stack, &rows, mask, &opts.exclude, opts.method)
    } else {
        let mut out = Rgbn::empty(w, h);
        let pass = solve::Pass {
            stack,
            rows: &rows,
            mask,
            exclude: &opts.exclude,
            method: opts.method,
            near: None,
        };
        let counts = solve::run(&pass, &mut out);
        (out, counts, 1)
    };
    Ok((
        out,
        SolveStats {
            pixels: w * h,
            solved: counts.solved,
            lights: rows.len(),
            method: opts.method,
            reweighted: counts.reweighted,
            mean_iterations: counts.iterations as f64 / counts.reweighted.max(1) as f64,
            repaired: counts.repaired,
            near,
            passes,
        },
    ))
}
