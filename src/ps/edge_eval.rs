//! Scoring a depth-edge map against the truth: precision, recall and F1 with a pixel
//! tolerance, and how often the occluder direction is right.

use serde::Serialize;

use crate::rgbn::DepthEdges;

/// An occluder direction within this angle of the true one counts as right: it points
/// into the correct side of the edge and roughly across it.
pub const DIRECTION_TOLERANCE_DEG: f32 = 45.0;

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct EdgeScore {
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
    /// Of the true edge pixels that have a detection within the tolerance, the fraction
    /// whose nearest detection's direction is within [`DIRECTION_TOLERANCE_DEG`].
    pub direction_ok: f64,
    pub true_pixels: usize,
    pub detected_pixels: usize,
}

/// Score `est` against `truth` with a Chebyshev tolerance of `tol` pixels.
pub fn score(est: &DepthEdges, truth: &DepthEdges, width: usize, height: usize, tol: usize) -> EdgeScore {
    let t = tol as i64;
    let within = |i: usize, map: &DepthEdges| -> Option<usize> {
        let (c, r) = ((i % width) as i64, (i / width) as i64);
        let mut best: Option<(i64, usize)> = None;
        for dr in -t..=t {
            for dc in -t..=t {
                let (cc, rr) = (c + dc, r + dr);
                if cc < 0 || rr < 0 || cc >= width as i64 || rr >= height as i64 {
                    continue;
                }
                let j = rr as usize * width + cc as usize;
                let d2 = dc * dc + dr * dr;
                if map.strength[j] > 0.0 && best.is_none_or(|(bd, _)| d2 < bd) {
                    best = Some((d2, j));
                }
            }
        }
        best.map(|(_, j)| j)
    };
    let cos_tol = DIRECTION_TOLERANCE_DEG.to_radians().cos();
    let (mut detected, mut tp) = (0usize, 0usize);
    for i in 0..width * height {
        if est.strength[i] > 0.0 {
            detected += 1;
            if within(i, truth).is_some() {
                tp += 1;
            }
        }
    }
    let (mut true_px, mut matched, mut dir_ok) = (0usize, 0usize, 0usize);
    for i in 0..width * height {
        if truth.strength[i] <= 0.0 {
            continue;
        }
        true_px += 1;
        if let Some(j) = within(i, est) {
            matched += 1;
            let (a, b) = (est.occluder_dir[j], truth.occluder_dir[i]);
            if a[0] * b[0] + a[1] * b[1] >= cos_tol {
                dir_ok += 1;
            }
        }
    }
    let precision = if detected > 0 { tp as f64 / detected as f64 } else { 0.0 };
    let recall = if true_px > 0 {
        matched as f64 / true_px as f64
    } else {
        0.0
    };
    let f1 = if precision + recall > 0.0 {
        2.0 * precision * recall / (precision + recall)
    } else {
        0.0
    };
    EdgeScore {
        precision,
        recall,
        f1,
        direction_ok: if matched > 0 {
            dir_ok as f64 / matched as f64
        } else {
            0.0
        },
        true_pixels: true_px,
        detected_pixels: detected,
    }
}

#[cfg(test)]
mod tests {
    use crate::ps::edge_eval::*;

    #[test]
    fn a_one_pixel_shift_is_within_tolerance_and_a_flipped_direction_is_not_right() {
        let (w, h) = (8, 8);
        let mut t = DepthEdges {
            strength: vec![0.0; 64],
            occluder_dir: vec![[0.0; 2]; 64],
        };
        for r in 0..8 {
            t.strength[r * w + 3] = 1.0;
            t.occluder_dir[r * w + 3] = [-1.0, 0.0];
        }
        let mut e = DepthEdges {
            strength: vec![0.0; 64],
            occluder_dir: vec![[0.0; 2]; 64],
        };
        for r in 0..8 {
            e.strength[r * w + 4] = 1.0;
            e.occluder_dir[r * w + 4] = if r < 2 { [1.0, 0.0] } else { [-0.9, 0.1] };
        }
        let s = score(&e, &t, w, h, 1);
        assert_eq!((s.precision, s.recall, s.f1), (1.0, 1.0, 1.0));
        assert!((s.direction_ok - 0.75).abs() < 1e-9);
        let s0 = score(&e, &t, w, h, 0);
        assert_eq!(s0.f1, 0.0);
    }
}
