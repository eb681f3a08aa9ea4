//! A directional discontinuity map from the normals alone, for RGBN images solved without
//! shadow-based depth edges: occluding contours (where the surface turns away, n_z small)
//! point towards the occluding surface, i.e. against the image of the normal, and the mask
//! silhouette points inwards (the object occludes whatever lies outside it).

use super::filter::smooth_normals;
use super::{DepthEdges, Rgbn};

impl DepthEdges {
    /// Edges where the (1 px smoothed) `n_z` is below `nz_threshold`, strength rising as it
    /// falls, plus the mask's inner boundary at full strength.
    pub fn from_normals(rgbn: &Rgbn, nz_threshold: f32) -> DepthEdges {
        let (w, h) = (rgbn.width, rgbn.height);
        let n = smooth_normals(rgbn, 1.0);
        let mut strength = vec![0.0f32; w * h];
        let mut dir = vec![[0.0f32; 2]; w * h];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if !rgbn.mask[i] {
                    continue;
                }
                // Inward direction of the mask boundary (towards mask neighbours).
                let mut inward = [0.0f32; 2];
                let mut boundary = false;
                for (dx, dy) in [(1i32, 0i32), (-1, 0), (0, 1), (0, -1)] {
                    let (xx, yy) = (x as i32 + dx, y as i32 + dy);
                    let outside = xx < 0
                        || yy < 0
                        || xx >= w as i32
                        || yy >= h as i32
                        || !rgbn.mask[yy as usize * w + xx as usize];
                    if outside {
                        // Image borders are not silhouettes.
                        if xx >= 0 && yy >= 0 && xx < w as i32 && yy < h as i32 {
                            boundary = true;
                        }
                        inward[0] -= dx as f32;
                        inward[1] += dy as f32;
                    }
                }
                let len = (inward[0] * inward[0] + inward[1] * inward[1]).sqrt();
                if boundary && len > 0.0 {
                    strength[i] = 1.0;
                    dir[i] = [inward[0] / len, inward[1] / len];
                    continue;
                }
                let nz = n[i][2];
                let side = (n[i][0] * n[i][0] + n[i][1] * n[i][1]).sqrt();
                if nz < nz_threshold && side > 1e-6 {
                    strength[i] = ((nz_threshold - nz) / nz_threshold.max(1e-6)).clamp(0.0, 1.0).max(0.35);
                    dir[i] = [-n[i][0] / side, -n[i][1] / side];
                }
            }
        }
        DepthEdges {
            strength,
            occluder_dir: dir,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rgbn::synthetic;

    #[test]
    fn sphere_rim_points_inwards() {
        let s = synthetic::sphere(60, 60, 25.0);
        let e = DepthEdges::from_normals(&s, 0.2);
        // Rightmost mask pixel of the middle row: occluder to the left.
        let row = 30;
        let col = (0..60).rev().find(|&c| s.mask[row * 60 + c]).unwrap();
        let i = row * 60 + col;
        assert_eq!(e.strength[i], 1.0);
        assert!(e.occluder_dir[i][0] < -0.9);
        assert_eq!(e.strength[30 * 60 + 30], 0.0);
    }
}
