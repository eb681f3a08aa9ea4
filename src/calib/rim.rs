//! Sub-pixel refinement of a sphere's outline on an image.
//!
//! Along rays from the circle's centre, the radial profile is sampled (bilinear, 1/4 px
//! steps) in a window around the predicted outline (a circle, or under a pinhole the
//! grazing cone's ellipse) and the steepest step is located by parabolic
//! interpolation. The step is taken in the linear image: a symmetric blur then leaves
//! it unbiased. Rays without a real edge (the rim may be seen against an equally dark
//! background over part of the circle) are dropped by comparing the step with the
//! image's noise, and the outline is fitted robustly to what remains.

use super::outline::{self, Outline};
use super::stats::bilinear;
use super::view::ViewModel;
use crate::geom;
use crate::geom::Circle;

/// Distance from the circle's centre, along image direction `angle`, to the sphere's
/// outline under `view`.
pub fn rim_distance(view: &ViewModel, c: Circle, angle: f64) -> f64 {
    let Some(k) = view.cone(c) else { return c.r };
    let (dx, dy) = (angle.cos(), angle.sin());
    let off = |t: f64| {
        geom::dot(view.ray(c.x + t * dx, c.y + t * dy), k.axis)
            .clamp(-1.0, 1.0)
            .acos()
            - k.half_angle
    };
    let (mut lo, mut hi) = (0.0, 4.0 * c.r);
    if off(hi) < 0.0 {
        return c.r;
    }
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if off(mid) < 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// A rim point and the size of its step (image units per half pixel).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RimPoint {
    pub x: f64,
    pub y: f64,
    pub strength: f32,
}

/// The steepest step along each of `rays` rays, within `search` px of the predicted outline.
pub fn rim_points(
    img: &[f32],
    w: usize,
    h: usize,
    c: Circle,
    view: &ViewModel,
    search: f64,
    rays: usize,
) -> Vec<RimPoint> {
    let step = 0.25;
    let n = (2.0 * search / step).ceil() as usize;
    let mut out = Vec::with_capacity(rays);
    let mut prof = vec![0.0f32; n + 1];
    for k in 0..rays {
        let a = k as f64 * std::f64::consts::TAU / rays as f64;
        let (dx, dy) = (a.cos(), a.sin());
        let t0 = rim_distance(view, c, a) - search;
        if t0 <= 1.0 {
            continue;
        }
        // Averaged over three sub-rays a pixel apart sideways: smoothing along the rim
        // lowers noise without moving the step, as a radial blur next to a ramp would.
        let (tx, ty) = (-dy, dx);
        for (s, p) in prof.iter_mut().enumerate() {
            let t = t0 + s as f64 * step;
            let (x, y) = (c.x + dx * t, c.y + dy * t);
            *p =
                (bilinear(img, w, h, x - tx, y - ty) + bilinear(img, w, h, x, y) + bilinear(img, w, h, x + tx, y + ty))
                    / 3.0;
        }
        // The steepest step, mildly preferring the predicted position: another edge
        // inside the window (a reflection near the rim) must be clearly stronger to win.
        let (mut best, mut best_g, mut best_score) = (0usize, 0.0f32, 0.0f32);
        for s in 2..n.saturating_sub(1) {
            let g = (prof[s + 1] - prof[s - 1]).abs();
            let u = (s as f64 * step - search) / search;
            let score = g * (1.0 - 0.5 * u * u) as f32;
            if score > best_score {
                best = s;
                best_g = g;
                best_score = score;
            }
        }
        if best < 3 || best + 3 > n || best_g <= 0.0 {
            continue;
        }
        let g = |s: usize| (prof[s + 1] - prof[s - 1]).abs();
        let (gm, g0, gp) = (g(best - 2), best_g, g(best + 2));
        let denom = gm - 2.0 * g0 + gp;
        let off = if denom.abs() > 1e-12 {
            f64::from((0.5 * (gm - gp) / denom).clamp(-1.0, 1.0)) * 2.0
        } else {
            0.0
        };
        let t = t0 + (best as f64 + off) * step;
        let (x, y) = (c.x + dx * t, c.y + dy * t);
        if x < 1.0 || y < 1.0 || x > w as f64 - 1.0 || y > h as f64 - 1.0 {
            continue;
        }
        out.push(RimPoint { x, y, strength: best_g });
    }
    out
}

/// A refined outline and the fraction of rays that supported it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RimFit {
    pub outline: Outline,
    pub coverage: f64,
    /// Median step of the kept rim points (image units per half pixel).
    pub contrast: f32,
}

/// Refine circle `c` on `img` (two passes, the second in a narrow window around the
/// first result). `noise` is the image's noise sigma: a rim step must stand well above it.
pub fn refine(img: &[f32], w: usize, h: usize, c: Circle, view: &ViewModel, noise: f32) -> Option<RimFit> {
    let rays = ((c.r * 2.0) as usize).clamp(90, 720);
    let mut circle = c;
    let mut fit = None;
    for search in [(0.1 * c.r).max(5.0), (0.04 * c.r).max(3.0)] {
        let pts = rim_points(img, w, h, circle, view, search, rays);
        if pts.len() < 12 {
            return None;
        }
        let mut s: Vec<f32> = pts.iter().map(|p| p.strength).collect();
        s.sort_by(f32::total_cmp);
        let upper = s[s.len() * 3 / 4];
        // Two samples 1/2 px apart differ by about sqrt(2)·noise in a flat region.
        let floor = (6.0 * noise).max(0.2 * upper);
        let strong: Vec<(f64, f64)> = pts.iter().filter(|p| p.strength >= floor).map(|p| (p.x, p.y)).collect();
        if strong.len() < (rays / 8).max(12) {
            return None;
        }
        let o = outline::robust_outline(&strong, view, (rays / 8).max(12))?;
        let mut kept_s: Vec<f32> = pts.iter().filter(|p| p.strength >= floor).map(|p| p.strength).collect();
        kept_s.sort_by(f32::total_cmp);
        if (o.circle.r - c.r).abs() > 0.35 * c.r || (o.circle.x - c.x).hypot(o.circle.y - c.y) > 0.35 * c.r {
            return None;
        }
        circle = o.circle;
        fit = Some(RimFit {
            outline: o,
            coverage: o.kept as f64 / rays as f64,
            contrast: kept_s[kept_s.len() / 2],
        });
    }
    fit
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refine_finds_a_disc_to_subpixel_even_half_hidden() {
        let (w, h) = (160, 120);
        let truth = Circle {
            x: 81.3,
            y: 58.7,
            r: 40.2,
        };
        let inside = crate::calib::outline::tests::disc(w, h, truth);
        let img: Vec<f32> = (0..w * h)
            .map(|i| {
                // A dark sphere against a wall that only covers the top half.
                let wall = if ((i / w) as f64) < truth.y { 0.3 } else { 0.0 };
                wall * (1.0 - inside[i])
            })
            .collect();
        let start = Circle {
            x: 79.0,
            y: 60.0,
            r: 37.0,
        };
        let f = refine(&img, w, h, start, &ViewModel::orthographic(), 0.0).unwrap();
        let c = f.outline.circle;
        assert!(
            (c.x - truth.x).abs() < 0.08 && (c.y - truth.y).abs() < 0.08 && (c.r - truth.r).abs() < 0.08,
            "{c:?}"
        );
        assert!(f.coverage > 0.35 && f.coverage < 0.65, "{}", f.coverage);
    }
}
