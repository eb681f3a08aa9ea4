//! How far a solved image's normals are from the truth: the one measure of normal
//! accuracy every test, benchmark and command reports.

use serde::Serialize;

use super::Rgbn;
use crate::geom;

/// Normal accuracy over the object.
#[derive(Debug, Clone, Serialize)]
pub struct NormalError {
    pub mean_deg: f64,
    pub median_deg: f64,
    pub p95_deg: f64,
    /// Evaluated pixels.
    pub pixels: usize,
    /// Of those, how many the solver left unsolved (counted as 90°).
    pub unsolved: usize,
}

/// Angular error of `est` against the unit normals `truth` over `mask`; pixels the
/// solver left unsolved count as 90°.
pub fn normal_error(est: &Rgbn, truth: &[[f32; 3]], mask: &[bool]) -> NormalError {
    let mut errs = Vec::new();
    let mut unsolved = 0;
    for i in 0..est.pixels() {
        if !mask[i] {
            continue;
        }
        if est.mask[i] {
            errs.push(geom::angle_deg_f32(est.normal[i], truth[i]));
        } else {
            unsolved += 1;
            errs.push(90.0);
        }
    }
    if errs.is_empty() {
        return NormalError {
            mean_deg: 0.0,
            median_deg: 0.0,
            p95_deg: 0.0,
            pixels: 0,
            unsolved,
        };
    }
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    errs.sort_by(f64::total_cmp);
    NormalError {
        mean_deg: mean,
        median_deg: errs[errs.len() / 2],
        p95_deg: errs[(errs.len() * 95 / 100).min(errs.len() - 1)],
        pixels: errs.len(),
        unsolved,
    }
}
