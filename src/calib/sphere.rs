//! Finding the calibration spheres with classical vision, no learned weights.
//!
//! The spheres stay put while the light moves, so the finder works on statistics of the
//! whole stack rather than on single frames:
//!
//! 1. The *static* image (per-pixel trimmed mean without each pixel's brightest frames:
//!    highlights vanish, the spheres remain) and the *max* composite (every part of a
//!    white sphere is lit in some frame). A black mirror sphere's rim against a dim
//!    wall is a step of a few grey levels, so both are log-toned for detection.
//! 2. A gradient-directed Hough transform proposes circles (see `hough`).
//! 3. Each proposal is refined to sub-pixel accuracy on the *linear* images (see `rim`),
//!    accepting partial arcs: where the sphere is seen against something as dark as
//!    itself there is no rim to see, and those rays are dropped.
//! 4. Each refined circle is classified from the frames: a mirror sphere shows one
//!    compact highlight per frame that is not part of the static image (the locus of
//!    highlights lies on it); a white sphere's shading fits a Lambertian sphere.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::hough;
use super::rim::{self, RimFit};
use super::stats::{self, grey};
use super::view::ViewModel;
use crate::geom::Circle;
use crate::stack::Stack;

/// A found (or pinned) sphere.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FoundSphere {
    pub circle: Circle,
    /// 0..1, how sure the finder is that this is the sphere it says.
    pub confidence: f64,
    /// Fit residual of the rim points (px RMS).
    pub rim_rms_px: f64,
    /// Fraction of the circumference where a rim was seen (1 for pinned spheres).
    #[serde(default = "one")]
    pub rim_coverage: f64,
}

fn one() -> f64 {
    1.0
}

impl FoundSphere {
    /// A sphere the operator (or a station file) pinned.
    pub fn pinned(circle: Circle) -> Self {
        Self {
            circle,
            confidence: 1.0,
            rim_rms_px: 0.0,
            rim_coverage: 1.0,
        }
    }
}

/// Interior statistics used to tell spheres apart.
#[derive(Debug, Clone, Copy, Default)]
pub struct Interior {
    /// Fraction of frames with one compact highlight that the static image does not have.
    pub highlight_score: f64,
    /// Median over frames of the Lambertian sphere fit's R².
    pub lambert_score: f64,
    /// Mean brightness inside (fraction of full scale).
    pub mean: f64,
}

/// Score circle `c` against the frames; `background` is the static image.
pub fn interior(stack: &Stack, c: Circle, background: &[f32], noise: f32) -> Interior {
    let (w, h) = (stack.width, stack.height);
    let mut idx = Vec::new();
    let r_in = 0.9 * c.r;
    let (x0, x1) = (
        (c.x - r_in).floor().max(0.0) as usize,
        ((c.x + r_in).ceil().max(0.0) as usize).min(w),
    );
    let (y0, y1) = (
        (c.y - r_in).floor().max(0.0) as usize,
        ((c.y + r_in).ceil().max(0.0) as usize).min(h),
    );
    for y in y0..y1 {
        for x in x0..x1 {
            let (dx, dy) = ((x as f64 + 0.5 - c.x) / c.r, (y as f64 + 0.5 - c.y) / c.r);
            if dx * dx + dy * dy < 0.81 {
                idx.push((y * w + x, [dx, -dy, (1.0 - dx * dx - dy * dy).max(0.0).sqrt()]));
            }
        }
    }
    if idx.len() < 30 || stack.is_empty() {
        return Interior::default();
    }
    let mut highlights = 0usize;
    let mut r2s = Vec::new();
    let mut mean = 0.0;
    let mut vals = Vec::with_capacity(idx.len());
    for k in 0..stack.len() {
        vals.clear();
        vals.extend(idx.iter().map(|&(i, _)| grey(stack, k, i)));
        mean += vals.iter().map(|&v| f64::from(v)).sum::<f64>() / vals.len() as f64;
        r2s.push(lambert_r2(&idx, &vals));
        // What this frame adds to the static image: a mirror's highlight is compact.
        let added: Vec<f32> = idx
            .iter()
            .zip(&vals)
            .map(|(&(i, _), &v)| (v - background[i]).max(0.0))
            .collect();
        let peak = added.iter().copied().fold(0.0f32, f32::max);
        let bright = added.iter().filter(|&&a| a > 0.5 * peak).count();
        if peak > (10.0 * noise).max(0.02) && (bright as f64) < 0.03 * idx.len() as f64 {
            highlights += 1;
        }
    }
    r2s.sort_by(f64::total_cmp);
    Interior {
        highlight_score: highlights as f64 / stack.len() as f64,
        lambert_score: r2s[r2s.len() / 2],
        mean: mean / stack.len() as f64,
    }
}

/// R² of the Lambertian sphere fit `I = n·b` over the lit, unclipped pixels of one frame.
fn lambert_r2(idx: &[(usize, [f64; 3])], vals: &[f32]) -> f64 {
    let peak = vals.iter().copied().fold(0.0f32, f32::max);
    let mut ata = [[0.0; 3]; 3];
    let mut atb = [0.0; 3];
    let mut used = Vec::new();
    for (&(_, n), &v) in idx.iter().zip(vals) {
        if v > 0.15 * peak && v < 0.98 {
            for a in 0..3 {
                atb[a] += n[a] * f64::from(v);
                for b in 0..3 {
                    ata[a][b] += n[a] * n[b];
                }
            }
            used.push((n, f64::from(v)));
        }
    }
    if used.len() <= 20 {
        return 0.0;
    }
    let Some(b) = crate::geom::solve3(ata, atb) else {
        return 0.0;
    };
    let m = used.iter().map(|u| u.1).sum::<f64>() / used.len() as f64;
    let (mut ss_res, mut ss_tot) = (0.0, 0.0);
    for (n, v) in &used {
        ss_res += (v - crate::geom::dot(*n, b)).powi(2);
        ss_tot += (v - m).powi(2);
    }
    if ss_tot > 0.0 {
        1.0 - ss_res / ss_tot
    } else {
        0.0
    }
}

/// What the automatic finder found.
#[derive(Debug, Clone, Default)]
pub struct Found {
    /// Mirror spheres, most trustworthy first.
    pub mirrors: Vec<FoundSphere>,
    pub white: Option<FoundSphere>,
    /// How many circle candidates were examined (for messages).
    pub candidates: usize,
}

struct Scored {
    fit: RimFit,
    inside: Interior,
}

/// Find the mirror sphere(s) and the white sphere in a stack.
pub fn find_spheres(stack: &Stack, view: &ViewModel, max_mirrors: usize) -> Found {
    let (w, h) = (stack.width, stack.height);
    if stack.is_empty() || w < 16 || h < 16 {
        return Found::default();
    }
    let (stat, max) = stats::static_max(stack);
    let stat_s = stats::box_blur(&stat, w, h, 1);
    let max_s = stats::box_blur(&max, w, h, 1);
    let noise_stat = stats::noise_sigma(&stat_s, w, h);
    let noise_max = stats::noise_sigma(&max_s, w, h);
    let noise_stat_raw = stats::noise_sigma(&stat, w, h);
    let noise_max_raw = stats::noise_sigma(&max, w, h);
    let level = 1.0 / f32::from(stack.white_level.max(1));
    let dim = w.min(h) as f64;
    let (r_min, r_max) = (0.04 * dim, 0.5 * dim);
    let mut cands: Vec<hough::Candidate> = Vec::new();
    // Log-toned images bring out a dark sphere's faint rim; linear ones keep a lit
    // sphere's rim stronger than the shading gradients just inside it.
    let mut images = Vec::new();
    for (img, noise) in [(&stat_s, noise_stat), (&max_s, noise_max)] {
        let eps = (4.0 * noise).max(2.0 * level).max(1e-5);
        images.push(stats::log_tone(img, eps));
    }
    images.push(max_s.clone());
    // The three searches, the rim fits and the interiors are independent per image and
    // per candidate: each runs on the pool, and the results are taken in order.
    let found: Vec<Vec<hough::Candidate>> = images
        .par_iter()
        .map(|img| hough::candidates(img, w, h, r_min, r_max, 0.0, 10))
        .collect();
    for found in found {
        for c in found {
            let same = |o: &hough::Candidate| {
                (o.circle.x - c.circle.x).hypot(o.circle.y - c.circle.y) < 0.1 * o.circle.r.min(c.circle.r)
                    && (o.circle.r - c.circle.r).abs() < 0.06 * o.circle.r + 1.0
            };
            if !cands.iter().any(same) {
                cands.push(c);
            }
        }
    }
    cands.sort_by(|a, b| b.score.total_cmp(&a.score));
    let fits: Vec<Option<RimFit>> = cands
        .par_iter()
        .map(|c| {
            // The rim is sought in both images; the one that sees more of it wins.
            // Unblurred: a blur moves the steepest point of a step next to a shading ramp.
            let fits = [
                rim::refine(&stat, w, h, c.circle, view, noise_stat_raw),
                rim::refine(&max, w, h, c.circle, view, noise_max_raw),
            ];
            fits.into_iter()
                .flatten()
                .max_by(|a, b| rim_quality(a).total_cmp(&rim_quality(b)))
        })
        .collect();
    let mut kept: Vec<(&hough::Candidate, RimFit)> = Vec::new();
    for (c, fit) in cands.iter().zip(fits) {
        let Some(fit) = fit else { continue };
        let dup = kept.iter().any(|(_, s)| {
            let (a, b) = (s.outline.circle, fit.outline.circle);
            (a.x - b.x).hypot(a.y - b.y) < 0.05 * a.r && (a.r - b.r).abs() < 0.03 * a.r
        });
        if !dup {
            kept.push((c, fit));
        }
    }
    let scored: Vec<Scored> = kept
        .into_par_iter()
        .map(|(c, fit)| {
            let inside = interior(stack, fit.outline.circle, &stat, noise_stat);
            tracing::debug!(
                "candidate {:?} (support {:.2}) -> {:?} coverage {:.2} rms {:.2} px, highlight {:.2} lambert {:.3}",
                c.circle,
                c.support,
                fit.outline.circle,
                fit.coverage,
                fit.outline.rms_px,
                inside.highlight_score,
                inside.lambert_score
            );
            Scored { fit, inside }
        })
        .collect();
    let mut found = Found {
        candidates: cands.len(),
        ..Default::default()
    };
    // A glossy white sphere has a compact highlight too, but its shading fits Lambert's
    // law; a mirror's does not.
    let mut mirrors: Vec<&Scored> = scored
        .iter()
        .filter(|s| s.inside.highlight_score >= 0.5 && s.inside.lambert_score < 0.8)
        .collect();
    mirrors.sort_by(|a, b| mirror_score(b).total_cmp(&mirror_score(a)));
    for m in mirrors {
        if found.mirrors.len() >= max_mirrors {
            break;
        }
        let c = m.fit.outline.circle;
        // A circle inside or around an accepted mirror is a highlight or a reflection.
        if found
            .mirrors
            .iter()
            .any(|o| (o.circle.x - c.x).hypot(o.circle.y - c.y) < o.circle.r + c.r * 0.5)
        {
            continue;
        }
        found.mirrors.push(to_found(m, m.inside.highlight_score));
    }
    let white = scored
        .iter()
        .filter(|s| {
            let c = s.fit.outline.circle;
            !found
                .mirrors
                .iter()
                .any(|m| (m.circle.x - c.x).hypot(m.circle.y - c.y) < m.circle.r + 0.5 * c.r)
        })
        .filter(|s| s.inside.lambert_score > 0.9)
        .max_by(|a, b| white_score(a).total_cmp(&white_score(b)));
    found.white = white.map(|s| to_found(s, s.inside.lambert_score));
    found
}

fn rim_quality(f: &RimFit) -> f64 {
    f.coverage / (0.2 + f.outline.rms_px)
}

fn rim_confidence(f: &RimFit) -> f64 {
    (f.coverage / 0.5).min(1.0) * (1.0 - (f.outline.rms_px / 2.0).min(0.5))
}

fn mirror_score(s: &Scored) -> f64 {
    s.inside.highlight_score * rim_confidence(&s.fit) * s.fit.outline.circle.r.sqrt()
}

fn white_score(s: &Scored) -> f64 {
    s.inside.lambert_score * rim_confidence(&s.fit) * s.fit.outline.circle.r.sqrt()
}

fn to_found(s: &Scored, class_score: f64) -> FoundSphere {
    FoundSphere {
        circle: s.fit.outline.circle,
        confidence: (class_score * rim_confidence(&s.fit)).clamp(0.0, 1.0),
        rim_rms_px: s.fit.outline.rms_px,
        rim_coverage: s.fit.coverage,
    }
}
