//! Accuracy against the simulator's ground truth: the numbers `rgbn demo` prints and the
//! integration tests assert.

use serde::Serialize;

use crate::geom;
use crate::rgbn::DepthEdges;
use crate::stack::Lights;

/// Pixels of `mask` farther than `px` (Chebyshev distance) from every true edge pixel.
pub fn away_from_edges(mask: &[bool], edges: &DepthEdges, width: usize, height: usize, px: usize) -> Vec<bool> {
    let mut near = vec![false; width * height];
    for i in 0..width * height {
        if edges.strength[i] > 0.0 {
            let (c, r) = ((i % width) as i64, (i / width) as i64);
            for dr in -(px as i64)..=px as i64 {
                for dc in -(px as i64)..=px as i64 {
                    let (cc, rr) = (c + dc, r + dr);
                    if cc >= 0 && rr >= 0 && (cc as usize) < width && (rr as usize) < height {
                        near[rr as usize * width + cc as usize] = true;
                    }
                }
            }
        }
    }
    mask.iter().zip(&near).map(|(&m, &n)| m && !n).collect()
}

pub use crate::rgbn::accuracy::{normal_error, NormalError};

/// Light calibration accuracy.
#[derive(Debug, Clone, Serialize)]
pub struct LightError {
    pub mean_dir_deg: f64,
    pub max_dir_deg: f64,
    /// Mean relative RGB intensity error (after both are made relative to their brightest).
    pub mean_intensity_rel: f64,
    pub max_intensity_rel: f64,
    pub matched: usize,
}

/// Compare estimated lights with the truth, matched by file name.
pub fn light_error(est: &Lights, truth: &Lights) -> LightError {
    let mut dirs = Vec::new();
    let mut ints = Vec::new();
    let emax = est
        .lights
        .iter()
        .flat_map(|l| l.intensity)
        .fold(0.0, f64::max)
        .max(1e-12);
    let tmax = truth
        .lights
        .iter()
        .flat_map(|l| l.intensity)
        .fold(0.0, f64::max)
        .max(1e-12);
    for e in &est.lights {
        let Some(t) = truth.lights.iter().find(|t| t.file == e.file) else {
            continue;
        };
        dirs.push(geom::angle_deg(e.direction, t.direction));
        for c in 0..3 {
            let (ev, tv) = (e.intensity[c] / emax, t.intensity[c] / tmax);
            ints.push((ev - tv).abs() / tv.max(1e-12));
        }
    }
    let mean = |v: &[f64]| {
        if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    LightError {
        mean_dir_deg: mean(&dirs),
        max_dir_deg: dirs.iter().copied().fold(0.0, f64::max),
        mean_intensity_rel: mean(&ints),
        max_intensity_rel: ints.iter().copied().fold(0.0, f64::max),
        matched: dirs.len(),
    }
}
