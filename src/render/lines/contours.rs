//! Depth discontinuities: the solver's depth-edge map when there is one, the occluding
//! contour `n_z = t` of the normals otherwise, and the mask silhouette always.

use super::strokes::{crossing, LineSample};
use crate::render::canvas::smoothstep;
use crate::rgbn::filter::smooth_normals;
use crate::rgbn::Rgbn;

/// Midpoints between mask and background pixels: the object's outline.
pub fn silhouette(rgbn: &Rgbn) -> Vec<LineSample> {
    let (w, h) = (rgbn.width, rgbn.height);
    let mut out = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if x + 1 < w && rgbn.mask[i] != rgbn.mask[i + 1] {
                out.push(LineSample {
                    x: x as f32 + 0.5,
                    y: y as f32,
                    alpha: 1.0,
                });
            }
            if y + 1 < h && rgbn.mask[i] != rgbn.mask[i + w] {
                out.push(LineSample {
                    x: x as f32,
                    y: y as f32 + 0.5,
                    alpha: 1.0,
                });
            }
        }
    }
    out
}

/// Pixels of the depth-edge map above `threshold`, fading in over 0.25 above it.
pub fn from_edge_map(rgbn: &Rgbn, threshold: f32) -> Vec<LineSample> {
    let Some(e) = &rgbn.edges else {
        return Vec::new();
    };
    let w = rgbn.width;
    e.strength
        .iter()
        .enumerate()
        .filter(|(_, &s)| s.is_finite() && s > threshold)
        .map(|(i, &s)| LineSample {
            x: (i % w) as f32,
            y: (i / w) as f32,
            alpha: smoothstep(threshold, threshold + 0.25, s).max(0.2),
        })
        .collect()
}

/// The occluding contour from normals: where `n_z` (slightly smoothed) crosses `nz_threshold`.
pub fn from_normals(rgbn: &Rgbn, nz_threshold: f32) -> Vec<LineSample> {
    let n = smooth_normals(rgbn, 1.0);
    let (w, h) = (rgbn.width, rgbn.height);
    let f = |i: usize| n[i][2] - nz_threshold;
    let mut out = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !rgbn.mask[i] {
                continue;
            }
            if x + 1 < w && rgbn.mask[i + 1] {
                if let Some(t) = crossing(f(i), f(i + 1)) {
                    out.push(LineSample {
                        x: x as f32 + t,
                        y: y as f32,
                        alpha: 1.0,
                    });
                }
            }
            if y + 1 < h && rgbn.mask[i + w] {
                if let Some(t) = crossing(f(i), f(i + w)) {
                    out.push(LineSample {
                        x: x as f32,
                        y: y as f32 + t,
                        alpha: 1.0,
                    });
                }
            }
        }
    }
    out
}

/// All depth discontinuities of `rgbn`.
pub fn discontinuities(rgbn: &Rgbn, edge_threshold: f32, nz_threshold: f32) -> Vec<LineSample> {
    let mut s = silhouette(rgbn);
    if rgbn.edges.is_some() {
        s.extend(from_edge_map(rgbn, edge_threshold));
    } else {
        s.extend(from_normals(rgbn, nz_threshold));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rgbn::synthetic;

    #[test]
    fn sphere_contour_from_normals_lies_at_the_right_radius() {
        let r = 30.0f32;
        let s = synthetic::sphere(80, 80, r);
        let c = from_normals(&s, 0.3);
        assert!(!c.is_empty());
        // n_z = 0.3 at radius r·sqrt(1 - 0.09).
        let want = r * (1.0f32 - 0.09).sqrt();
        for p in &c {
            let (x, y) = (p.x - 39.5, 39.5 - p.y);
            assert!(((x * x + y * y).sqrt() - want).abs() < 1.0);
        }
        assert!(!silhouette(&s).is_empty());
        assert!(from_edge_map(&s, 0.3).is_empty());
    }
}
