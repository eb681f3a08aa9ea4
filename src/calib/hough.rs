//! Circle candidates by a gradient-directed Hough transform.
//!
//! Each strong edge pixel votes for centres along its gradient line (both ways: a rim
//! may be brighter or darker than what is behind it); the radius of a centre peak is the
//! distance most of the radially-oriented edge pixels sit at. Large images are
//! box-downsampled first so the transform stays cheap; callers refine the candidates at
//! full resolution.

use super::stats;
use crate::geom::Circle;
use rayon::prelude::*;

/// A candidate circle and how much of its circumference has edge evidence (0..1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub circle: Circle,
    pub support: f64,
    /// Strength-weighted support, what candidates are ranked by.
    pub score: f64,
}

/// Sobel gradients (interior pixels; the border is zero).
pub fn gradients(img: &[f32], w: usize, h: usize) -> (Vec<f32>, Vec<f32>) {
    let mut gx = vec![0.0; w * h];
    let mut gy = vec![0.0; w * h];
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let i = y * w + x;
            gx[i] = (img[i - w + 1] + 2.0 * img[i + 1] + img[i + w + 1])
                - (img[i - w - 1] + 2.0 * img[i - 1] + img[i + w - 1]);
            gy[i] = (img[i + w - 1] + 2.0 * img[i + w] + img[i + w + 1])
                - (img[i - w - 1] + 2.0 * img[i - w] + img[i - w + 1]);
        }
    }
    (gx, gy)
}

/// Box-average `img` by an integer `factor`.
pub fn downsample(img: &[f32], w: usize, h: usize, factor: usize) -> (Vec<f32>, usize, usize) {
    if factor <= 1 {
        return (img.to_vec(), w, h);
    }
    let (dw, dh) = (w / factor, h / factor);
    let mut out = vec![0.0f32; dw * dh];
    let norm = 1.0 / (factor * factor) as f32;
    for y in 0..dh {
        for x in 0..dw {
            let mut s = 0.0;
            for yy in y * factor..(y + 1) * factor {
                s += img[yy * w + x * factor..yy * w + (x + 1) * factor].iter().sum::<f32>();
            }
            out[y * dw + x] = s * norm;
        }
    }
    (out, dw, dh)
}

/// Circle candidates on `img`, strongest first, with radii in `[r_min, r_max]` pixels.
/// `edge_floor` is the least gradient magnitude that counts as an edge (on top of the
/// image's own 90th percentile), so that flat noise never votes.
pub fn candidates(
    img: &[f32],
    w: usize,
    h: usize,
    r_min: f64,
    r_max: f64,
    edge_floor: f32,
    max_candidates: usize,
) -> Vec<Candidate> {
    // Work at a scale where the short side is about 400 px.
    let factor = (w.min(h) / 400).max(1);
    let (img, w, h) = downsample(img, w, h, factor);
    let s = factor as f64;
    let (r_min, r_max) = ((r_min / s).max(3.0), (r_max / s).max(4.0));
    let (gx, gy) = gradients(&img, w, h);
    let mag: Vec<f32> = gx.iter().zip(&gy).map(|(a, b)| (a * a + b * b).sqrt()).collect();
    let thresh = stats::quantile(&mag, 0.9).max(edge_floor).max(1e-6);
    let edges: Vec<usize> = (0..w * h).filter(|&i| mag[i] >= thresh).collect();
    let mut acc = vec![0f32; w * h];
    // The radii walked, and each one's vote (computed once, not per edge pixel).
    let mut radii: Vec<(f64, f32)> = Vec::new();
    let mut r = r_min;
    while r <= r_max {
        radii.push((r, (1.0 / r.sqrt()) as f32));
        r += 1.0;
    }
    for &i in &edges {
        let (x, y) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
        let (dx, dy) = (f64::from(gx[i] / mag[i]), f64::from(gy[i] / mag[i]));
        for sign in [-1.0, 1.0] {
            for &(r, vote) in &radii {
                let (cx, cy) = (x + sign * dx * r, y + sign * dy * r);
                if cx >= 0.0 && cy >= 0.0 && (cx as usize) < w && (cy as usize) < h {
                    acc[cy as usize * w + cx as usize] += vote;
                }
            }
        }
    }
    let acc = stats::box_blur(&acc, w, h, 2);
    let mut order: Vec<usize> = (0..w * h).filter(|&i| acc[i] > 0.0).collect();
    order.sort_by(|&a, &b| acc[b].total_cmp(&acc[a]));
    let mut peaks: Vec<(usize, usize)> = Vec::new();
    for i in order {
        if peaks.len() >= max_candidates * 3 {
            break;
        }
        let (x, y) = (i % w, i / w);
        let near = peaks
            .iter()
            .any(|&(px, py)| (px as f64 - x as f64).hypot(py as f64 - y as f64) < r_min);
        if !near {
            peaks.push((x, y));
        }
    }
    let nb = (r_max - r_min).ceil() as usize + 2;
    // Radius votes are weighted by edge strength (capped, so one very strong edge cannot
    // outvote a whole rim): a sphere's rim is a stronger edge than the quantisation
    // contours of its own shading, which are circles about the same centre.
    let cap = stats::quantile(&edges.iter().map(|&i| mag[i]).collect::<Vec<_>>(), 0.995).max(thresh);
    // Squared radii just inside and outside the annulus: an edge pixel beyond them is
    // surely out of it, without the (slow) `hypot` that decides the pixels near its rims.
    let (in2, out2) = (r_min * r_min * (1.0 - 1e-9), r_max * r_max * (1.0 + 1e-9));
    // Each peak's radius votes are its own: the peaks run on the pool, taken in order.
    let per_peak: Vec<Vec<Candidate>> = peaks
        .par_iter()
        .map(|&(px, py)| {
            let mut out = Vec::new();
            let mut hist = vec![0.0f64; nb];
            let mut count = vec![0.0f64; nb];
            let (cx, cy) = (px as f64 + 0.5, py as f64 + 0.5);
            for &i in &edges {
                let (x, y) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
                let d2 = (x - cx) * (x - cx) + (y - cy) * (y - cy);
                if d2 < in2 || d2 > out2 {
                    continue;
                }
                let d = (x - cx).hypot(y - cy);
                if d < r_min || d > r_max {
                    continue;
                }
                let radial =
                    ((f64::from(gx[i]) * (x - cx) + f64::from(gy[i]) * (y - cy)) / (f64::from(mag[i]) * d)).abs();
                if radial > 0.9 {
                    let b = (d - r_min) as usize;
                    hist[b] += f64::from(mag[i].min(cap) / cap) / d;
                    count[b] += 1.0 / d;
                }
            }
            // Two-bin windows: the rim of a blurred edge spreads over neighbouring radii. The
            // radii tried: the one most edge pixels sit at (a faint rim seen all round) and
            // the two strongest (a rim stronger than the contours inside it).
            let by = |h: &[f64]| -> Vec<(usize, f64)> {
                let mut v: Vec<(usize, f64)> = (0..nb.saturating_sub(1)).map(|b| (b, h[b] + h[b + 1])).collect();
                v.sort_by(|a, b| b.1.total_cmp(&a.1));
                v
            };
            let (by_count, by_strength) = (by(&count), by(&hist));
            let tries = by_count.iter().take(1).chain(by_strength.iter().take(8));
            let mut taken: Vec<f64> = Vec::new();
            for &(bi, _) in tries {
                if taken.len() >= 3 {
                    break;
                }
                let r = r_min + bi as f64 + 1.0;
                if taken.iter().any(|&t| (t - r).abs() < 0.06 * r + 1.0) {
                    continue;
                }
                // Edge pixels per unit length of circumference, about 2 for a complete rim.
                let support = ((count[bi] + count[bi + 1]) / (2.0 * std::f64::consts::TAU)).min(1.0);
                if support < 0.06 {
                    continue;
                }
                taken.push(r);
                out.push(Candidate {
                    circle: Circle {
                        x: cx * s,
                        y: cy * s,
                        r: r * s,
                    },
                    support,
                    score: (hist[bi] + hist[bi + 1]).max(count[bi] + count[bi + 1]),
                });
            }
            out
        })
        .collect();
    let mut out: Vec<Candidate> = per_peak.into_iter().flatten().collect();
    out.sort_by(|a, b| b.score.total_cmp(&a.score));
    out.truncate(2 * max_candidates);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_a_disc_and_a_faint_partial_arc() {
        let (w, h) = (200, 150);
        let mut img = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                // A bright disc, and a dark disc seen only against a dim wall above it.
                if (px - 60.0).hypot(py - 70.0) < 30.0 {
                    img[y * w + x] = 1.0;
                } else if (px - 150.0).hypot(py - 80.0) >= 35.0 && py < 80.0 {
                    img[y * w + x] = 0.05;
                }
            }
        }
        let c = candidates(&img, w, h, 10.0, 60.0, 0.0, 6);
        let near = |x: f64, y: f64, r: f64| {
            c.iter()
                .any(|k| (k.circle.x - x).hypot(k.circle.y - y) < 3.0 && (k.circle.r - r).abs() < 3.0)
        };
        assert!(near(60.0, 70.0, 30.0), "{c:?}");
        assert!(near(150.0, 80.0, 35.0), "{c:?}");
    }
}
