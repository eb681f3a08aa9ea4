//! Fitting a sphere's outline to rim points, and the outline of a mask.
//!
//! Under orthography the outline is a circle (Kåsa fit, then Gauss–Newton on the
//! geometric distance). Under a pinhole it is the grazing cone of the sphere: the rays
//! `u` through rim points satisfy `u · d = cos β`, which is linear in `m = d / cos β`,
//! so the cone has a closed-form least-squares fit; the result is turned into the
//! calibration's [`Circle`] (see `view`). Both fits reject outliers (a stand, a
//! shadow, a highlight touching the rim) by the median absolute residual.

use super::view::{Cone, ViewModel};
use crate::geom::Circle;
use crate::geom::{self, Vec3};
use crate::stack::Mask;

/// Least-squares circle through points (Kåsa fit followed by Gauss–Newton on the geometric error).
pub fn fit_circle(points: &[(f64, f64)]) -> Option<Circle> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let (mx, my) = points.iter().fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
    let (mut suu, mut svv, mut suv, mut suuu, mut svvv, mut suvv, mut svuu) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for &(x, y) in points {
        let (u, v) = (x - mx, y - my);
        suu += u * u;
        svv += v * v;
        suv += u * v;
        suuu += u * u * u;
        svvv += v * v * v;
        suvv += u * v * v;
        svuu += v * u * u;
    }
    let det = suu * svv - suv * suv;
    if det.abs() < 1e-12 {
        return None;
    }
    let b1 = 0.5 * (suuu + suvv);
    let b2 = 0.5 * (svvv + svuu);
    let uc = (b1 * svv - b2 * suv) / det;
    let vc = (suu * b2 - suv * b1) / det;
    let mut c = [uc + mx, vc + my, (uc * uc + vc * vc + (suu + svv) / n).sqrt()];
    for _ in 0..20 {
        let mut jtj = [[0.0; 3]; 3];
        let mut jtr = [0.0; 3];
        for &(x, y) in points {
            let d = ((x - c[0]).powi(2) + (y - c[1]).powi(2)).sqrt().max(1e-9);
            let res = d - c[2];
            let j = [-(x - c[0]) / d, -(y - c[1]) / d, -1.0];
            for a in 0..3 {
                jtr[a] += j[a] * res;
                for b in 0..3 {
                    jtj[a][b] += j[a] * j[b];
                }
            }
        }
        let step = geom::solve3(jtj, jtr)?;
        for a in 0..3 {
            c[a] -= step[a];
        }
        if step.iter().map(|s| s.abs()).fold(0.0, f64::max) < 1e-9 {
            break;
        }
    }
    (c.iter().all(|v| v.is_finite()) && c[2] > 0.0).then_some(Circle {
        x: c[0],
        y: c[1],
        r: c[2],
    })
}

/// Least-squares grazing cone through the rays of rim points.
pub fn fit_cone(rays: &[Vec3]) -> Option<Cone> {
    if rays.len() < 3 {
        return None;
    }
    let mut ata = [[0.0; 3]; 3];
    let mut atb = [0.0; 3];
    for u in rays {
        for a in 0..3 {
            atb[a] += u[a];
            for b in 0..3 {
                ata[a][b] += u[a] * u[b];
            }
        }
    }
    let m = geom::solve3(ata, atb)?;
    let len = geom::norm(m);
    if !(len.is_finite() && len > 1.0) {
        return None;
    }
    Some(Cone {
        axis: geom::scale(m, 1.0 / len),
        half_angle: (1.0 / len).acos(),
    })
}

/// The outline through `points` under `view`, and each point's residual in pixels.
fn fit_once(points: &[(f64, f64)], view: &ViewModel) -> Option<(Circle, Vec<f64>)> {
    match view.focal_px {
        None => {
            let c = fit_circle(points)?;
            let res = points.iter().map(|p| (p.0 - c.x).hypot(p.1 - c.y) - c.r).collect();
            Some((c, res))
        }
        Some(f) => {
            let rays: Vec<Vec3> = points.iter().map(|p| view.ray(p.0, p.1)).collect();
            let k = fit_cone(&rays)?;
            let c = view.circle_of_cone(k)?;
            // Angular residual turned into pixels at the sphere's image scale.
            let px_per_rad = f / -k.axis[2];
            let res = rays
                .iter()
                .map(|u| (geom::dot(*u, k.axis).clamp(-1.0, 1.0).acos() - k.half_angle) * px_per_rad)
                .collect();
            Some((c, res))
        }
    }
}

/// A robustly fitted outline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outline {
    pub circle: Circle,
    /// RMS residual of the kept points (px).
    pub rms_px: f64,
    pub kept: usize,
}

/// Fit the outline to rim points, dropping points beyond 3 robust sigmas (repeatedly).
pub fn robust_outline(points: &[(f64, f64)], view: &ViewModel, min_keep: usize) -> Option<Outline> {
    let mut kept: Vec<(f64, f64)> = points.to_vec();
    let (mut c, mut res) = fit_once(&kept, view)?;
    for _ in 0..8 {
        let mut abs: Vec<f64> = res.iter().map(|r| r.abs()).collect();
        abs.sort_by(f64::total_cmp);
        let sigma = (1.4826 * abs[abs.len() / 2]).max(0.05);
        let next: Vec<(f64, f64)> = kept
            .iter()
            .zip(&res)
            .filter(|(_, r)| r.abs() <= 3.0 * sigma)
            .map(|(p, _)| *p)
            .collect();
        if next.len() == kept.len() || next.len() < min_keep.max(5) {
            break;
        }
        kept = next;
        (c, res) = fit_once(&kept, view)?;
    }
    if kept.len() < min_keep.max(5) {
        return None;
    }
    let rms_px = (res.iter().map(|r| r * r).sum::<f64>() / res.len() as f64).sqrt();
    Some(Outline {
        circle: c,
        rms_px,
        kept: kept.len(),
    })
}

/// Rim points of a coverage image (1 inside, 0 outside, fractional on a soft or
/// anti-aliased edge): where the largest blob's coverage crosses one half along rows and
/// columns, linearly interpolated between pixel centres. A binary mask gives the
/// mid-points between inside and outside pixels, which are unbiased on average.
pub fn coverage_rim(cov: &[f32], w: usize, h: usize) -> Vec<(f64, f64)> {
    let blob = largest_blob(cov, w, h);
    // Other blobs count as outside; pixels next to the blob keep their soft value.
    let val = |i: usize| -> f32 {
        if blob[i] {
            cov[i]
        } else {
            cov[i].min(0.499)
        }
    };
    let mut pts = Vec::new();
    let mut cross = |a: f32, b: f32, pa: (f64, f64), pb: (f64, f64)| {
        if (a >= 0.5) != (b >= 0.5) {
            let t = f64::from((0.5 - a) / (b - a));
            pts.push((pa.0 + t * (pb.0 - pa.0), pa.1 + t * (pb.1 - pa.1)));
        }
    };
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let p = (x as f64 + 0.5, y as f64 + 0.5);
            if x + 1 < w && (blob[i] || blob[i + 1]) {
                cross(val(i), val(i + 1), p, (p.0 + 1.0, p.1));
            }
            if y + 1 < h && (blob[i] || blob[i + w]) {
                cross(val(i), val(i + w), p, (p.0, p.1 + 1.0));
            }
        }
    }
    pts
}

/// The largest 8-connected blob of coverage at least one half.
pub fn largest_blob(cov: &[f32], w: usize, h: usize) -> Vec<bool> {
    let mut label = vec![0u32; w * h];
    let mut best = (0u32, 0usize);
    let mut next = 0u32;
    let mut todo = Vec::new();
    for s in 0..w * h {
        if cov[s] < 0.5 || label[s] != 0 {
            continue;
        }
        next += 1;
        label[s] = next;
        todo.push(s);
        let mut size = 0;
        while let Some(i) = todo.pop() {
            size += 1;
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if cov[j] >= 0.5 && label[j] == 0 {
                        label[j] = next;
                        todo.push(j);
                    }
                }
            }
        }
        if size > best.1 {
            best = (next, size);
        }
    }
    label.iter().map(|&l| l != 0 && l == best.0).collect()
}

/// The outline of a sphere's mask given as coverage (soft masks keep their sub-pixel edge).
pub fn circle_from_coverage(cov: &[f32], w: usize, h: usize, view: &ViewModel) -> Option<Outline> {
    let pts = coverage_rim(cov, w, h);
    if pts.len() < 12 {
        return None;
    }
    robust_outline(&pts, view, pts.len() / 2)
}

/// The outline of a binary mask (the largest blob).
pub fn circle_from_mask(mask: &Mask, view: &ViewModel) -> Option<Outline> {
    let cov: Vec<f32> = mask.data.iter().map(|&m| if m { 1.0 } else { 0.0 }).collect();
    circle_from_coverage(&cov, mask.width, mask.height, view)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    #[test]
    fn circle_fit_is_exact_on_a_circle() {
        let pts: Vec<(f64, f64)> = (0..50)
            .map(|k| {
                let a = k as f64 * 0.1257;
                (10.0 + 7.0 * a.cos(), -3.0 + 7.0 * a.sin())
            })
            .collect();
        let c = fit_circle(&pts).unwrap();
        assert!((c.x - 10.0).abs() < 1e-9 && (c.y + 3.0).abs() < 1e-9 && (c.r - 7.0).abs() < 1e-9);
    }

    /// Coverage of a disc by 8x8 supersampling (shared with the rim tests).
    pub(crate) fn disc(w: usize, h: usize, c: Circle) -> Vec<f32> {
        let mut cov = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut n = 0;
                for sy in 0..8 {
                    for sx in 0..8 {
                        let px = x as f64 + (sx as f64 + 0.5) / 8.0;
                        let py = y as f64 + (sy as f64 + 0.5) / 8.0;
                        if (px - c.x).hypot(py - c.y) < c.r {
                            n += 1;
                        }
                    }
                }
                cov[y * w + x] = n as f32 / 64.0;
            }
        }
        cov
    }

    #[test]
    fn soft_and_binary_masks_give_their_circle() {
        let (w, h) = (160, 120);
        let truth = Circle {
            x: 81.3,
            y: 58.7,
            r: 40.2,
        };
        let mut cov = disc(w, h, truth);
        // A second, smaller blob elsewhere must not disturb the fit.
        for y in 2..8 {
            for x in 2..8 {
                cov[y * w + x] = 1.0;
            }
        }
        let view = ViewModel::orthographic();
        let soft = circle_from_coverage(&cov, w, h, &view).unwrap().circle;
        assert!(
            (soft.x - truth.x).abs() < 0.03 && (soft.y - truth.y).abs() < 0.03 && (soft.r - truth.r).abs() < 0.03,
            "{soft:?}"
        );
        let mask = Mask {
            width: w,
            height: h,
            data: cov.iter().map(|&v| v >= 0.5).collect(),
        };
        let hard = circle_from_mask(&mask, &view).unwrap().circle;
        assert!(
            (hard.x - truth.x).abs() < 0.1 && (hard.y - truth.y).abs() < 0.1 && (hard.r - truth.r).abs() < 0.1,
            "{hard:?}"
        );
    }

    #[test]
    fn cone_fit_recovers_an_off_axis_sphere() {
        let view = ViewModel {
            focal_px: Some(400.0),
            principal: (200.0, 150.0),
        };
        let truth = Circle {
            x: 330.0,
            y: 60.0,
            r: 45.0,
        };
        let k = view.cone(truth).unwrap();
        // Rim rays: rotate a ray at the half-angle around the axis.
        let t1 = geom::normalize(geom::cross(k.axis, [0.0, 1.0, 0.0])).unwrap();
        let t2 = geom::cross(k.axis, t1);
        let pts: Vec<(f64, f64)> = (0..90)
            .map(|i| {
                let a = i as f64 * std::f64::consts::TAU / 90.0;
                let (s, c) = k.half_angle.sin_cos();
                let u = geom::add(
                    geom::scale(k.axis, c),
                    geom::add(geom::scale(t1, s * a.cos()), geom::scale(t2, s * a.sin())),
                );
                view.project(u).unwrap()
            })
            .collect();
        let o = robust_outline(&pts, &view, 10).unwrap();
        assert!(
            (o.circle.x - truth.x).abs() < 1e-6
                && (o.circle.y - truth.y).abs() < 1e-6
                && (o.circle.r - truth.r).abs() < 1e-6,
            "{o:?}"
        );
        // The same points fitted as a plain circle are off by pixels: the outline is an ellipse.
        let plain = fit_circle(&pts).unwrap();
        assert!((plain.x - truth.x).hypot(plain.y - truth.y) > 1.0, "{plain:?}");
    }
}
