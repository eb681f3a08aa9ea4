//! White-sphere shading to per-light RGB intensity, and the white sphere's own
//! Lambertian fit (direction and intensity together) as a cross-check.
//!
//! Intensities come from a joint fit `I_kp = e_k · ρ_p · (n_p · l_k)` over every light
//! `k` and sphere pixel `p`, per channel, with the directions `l_k` given (from the
//! mirror): a real "white" sphere has fingerprints, dust and a grain, and a per-pixel
//! albedo `ρ_p` absorbs them instead of letting them bias one light against another
//! (each light weights a different part of the sphere). The fit alternates between
//! `e` and `ρ`, uses only lit (`n·l` above a floor), unclipped pixels inside the rim,
//! and down-weights outliers (a specular glint, a scratch) with Tukey weights.

use serde::Serialize;

use super::stats::grey;
use super::view::ViewModel;
use crate::geom::Circle;
use crate::geom::{self, Vec3};
use crate::stack::Stack;

/// Only pixels inside this fraction of the radius (the rim is blurred and foreshortened).
const INNER: f64 = 0.92;
/// Ignore grazing pixels whose shading is dominated by noise and rim blur.
const MIN_NDL: f64 = 0.12;
/// Samples at or above this fraction of full scale are clipped.
const CLIP: f64 = 0.97;
/// Sphere pixels used at most (see `sphere_pixels`).
const MAX_PIXELS: usize = 40_000;
/// Tukey's constant in robust sigmas.
const TUKEY: f64 = 4.685;

/// The white sphere's answer for one light.
#[derive(Debug, Clone, Serialize)]
pub struct WhiteFit {
    /// RGB irradiance × mean sphere albedo (not yet relative).
    pub rgb: Vec3,
    /// Direction from the sphere's own Lambertian fit.
    pub fit_direction: Option<Vec3>,
    /// Its grey intensity.
    pub fit_intensity: f64,
    /// RMS of the self-fit residual relative to the mean lit value.
    pub fit_residual_rel: f64,
    /// Pixels used for the intensity.
    pub pixels: usize,
}

/// The sphere pixels inside `INNER` of the radius, with their normals.
pub fn sphere_pixels(width: usize, height: usize, c: Circle, view: &ViewModel) -> Vec<(usize, Vec3)> {
    let mut out = Vec::new();
    let r = INNER * c.r;
    // A large sphere is sampled on a grid of at most about `MAX_PIXELS` pixels: more adds
    // memory, not accuracy.
    let step = ((std::f64::consts::PI * r * r / MAX_PIXELS as f64).sqrt().ceil() as usize).max(1);
    let (x0, x1) = (
        (c.x - r).floor().max(0.0) as usize,
        ((c.x + r).ceil().max(0.0) as usize).min(width),
    );
    let (y0, y1) = (
        (c.y - r).floor().max(0.0) as usize,
        ((c.y + r).ceil().max(0.0) as usize).min(height),
    );
    for y in (y0..y1).step_by(step) {
        for x in (x0..x1).step_by(step) {
            let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
            if (px - c.x).hypot(py - c.y) < r {
                if let Some(n) = view.sphere_normal(c, px, py) {
                    out.push((y * width + x, n));
                }
            }
        }
    }
    out
}

fn sample_rgb(stack: &Stack, k: usize, i: usize) -> Vec3 {
    let img = &stack.frames[k].image;
    let s = 1.0 / f64::from(stack.white_level.max(1));
    let p = img.rgb(i);
    [f64::from(p[0]) * s, f64::from(p[1]) * s, f64::from(p[2]) * s]
}

fn tukey(u: f64) -> f64 {
    if u.abs() < 1.0 {
        let t = 1.0 - u * u;
        t * t
    } else {
        0.0
    }
}

fn robust_scale(res: &mut [f64]) -> f64 {
    if res.is_empty() {
        return 0.0;
    }
    let mid = res.len() / 2;
    let (_, m, _) = res.select_nth_unstable_by(mid, f64::total_cmp);
    1.4826 * *m
}

/// Lambertian self-fit of frame `k`: `I = n·b` on lit pixels, iterated to drop pixels in
/// attached shadow, with Tukey weights against glints. Returns `b` and the relative RMS.
fn lambert_fit(stack: &Stack, k: usize, px: &[(usize, Vec3)]) -> Option<(Vec3, f64)> {
    let vals: Vec<f64> = px.iter().map(|&(i, _)| f64::from(grey(stack, k, i))).collect();
    let peak = vals.iter().copied().fold(0.0, f64::max);
    let mut b: Option<Vec3> = None;
    let mut scale = f64::INFINITY;
    let mut rel = 0.0;
    for _ in 0..6 {
        let mut ata = [[0.0; 3]; 3];
        let mut atb = [0.0; 3];
        let mut used = 0;
        let mut res = Vec::new();
        let mut lit_sum = 0.0;
        for (&(_, n), &v) in px.iter().zip(&vals) {
            let (lit, wgt) = match b {
                None => (v > 0.1 * peak, 1.0),
                Some(b) => {
                    let pred = geom::dot(n, b);
                    (pred > MIN_NDL * geom::norm(b), tukey((v - pred) / (TUKEY * scale)))
                }
            };
            if !lit || v >= CLIP || wgt <= 0.0 {
                continue;
            }
            for a in 0..3 {
                atb[a] += wgt * n[a] * v;
                for c in 0..3 {
                    ata[a][c] += wgt * n[a] * n[c];
                }
            }
            used += 1;
            lit_sum += v;
            if let Some(b) = b {
                res.push((v - geom::dot(n, b)).abs());
            }
        }
        if used < 20 {
            return None;
        }
        if !res.is_empty() {
            let mut sq = res.iter().map(|r| r * r).sum::<f64>() / res.len() as f64;
            sq = sq.sqrt();
            rel = sq / (lit_sum / used as f64).max(1e-9);
            scale = robust_scale(&mut res).max(1e-4);
        }
        b = Some(geom::solve3(ata, atb)?);
    }
    b.map(|b| (b, rel))
}

/// One light's samples on the sphere: (pixel slot, n·l, rgb).
type Samples = Vec<(usize, f64, Vec3)>;

/// Fit every light on the white sphere `c`. `directions[k]` is light `k`'s direction
/// when known (from the mirror); lights without one use their own Lambertian fit's
/// direction. Returns one entry per frame (`None` when the sphere says nothing usable).
pub fn fit_all(stack: &Stack, c: Circle, view: &ViewModel, directions: &[Option<Vec3>]) -> Vec<Option<WhiteFit>> {
    let px = sphere_pixels(stack.width, stack.height, c, view);
    let k_n = stack.len();
    if px.len() < 30 {
        return vec![None; k_n];
    }
    let selfs: Vec<Option<(Vec3, f64)>> = (0..k_n).map(|k| lambert_fit(stack, k, &px)).collect();
    let dirs: Vec<Option<Vec3>> = (0..k_n)
        .map(|k| {
            directions
                .get(k)
                .copied()
                .flatten()
                .or_else(|| selfs[k].and_then(|(b, _)| geom::normalize(b)))
        })
        .collect();
    let samples: Vec<Samples> = (0..k_n)
        .map(|k| {
            let Some(l) = dirs[k] else { return Vec::new() };
            px.iter()
                .enumerate()
                .filter_map(|(slot, &(i, n))| {
                    let s = geom::dot(n, l);
                    let v = sample_rgb(stack, k, i);
                    (s >= MIN_NDL && v.iter().all(|&x| x < CLIP)).then_some((slot, s, v))
                })
                .collect()
        })
        .collect();
    let usable = samples.iter().filter(|s| s.len() >= 20).count();
    // With few lights a per-pixel albedo would absorb the data; assume a uniform sphere.
    let joint = usable >= 3;
    let mut rho = vec![[1.0f64; 3]; px.len()];
    let mut e = vec![[0.0f64; 3]; k_n];
    let mut wts: Vec<Vec<f64>> = samples.iter().map(|s| vec![1.0; s.len()]).collect();
    let rounds = if joint { 12 } else { 1 };
    for round in 0..rounds {
        for k in 0..k_n {
            if samples[k].len() < 20 {
                continue;
            }
            for ch in 0..3 {
                let (mut num, mut den) = (0.0, 0.0);
                for (&(slot, s, v), &wt) in samples[k].iter().zip(&wts[k]) {
                    let a = rho[slot][ch] * s;
                    num += wt * v[ch] * a;
                    den += wt * a * a;
                }
                e[k][ch] = if den > 0.0 { num / den } else { 0.0 };
            }
        }
        if !joint {
            break;
        }
        let mut num = vec![[0.0f64; 3]; px.len()];
        let mut den = vec![[0.0f64; 3]; px.len()];
        let mut count = vec![0usize; px.len()];
        for k in 0..k_n {
            if samples[k].len() < 20 {
                continue;
            }
            for (&(slot, s, v), &wt) in samples[k].iter().zip(&wts[k]) {
                count[slot] += 1;
                for ch in 0..3 {
                    let a = e[k][ch] * s;
                    num[slot][ch] += wt * v[ch] * a;
                    den[slot][ch] += wt * a * a;
                }
            }
        }
        for ch in 0..3 {
            // Pixels seen by a single light carry no relative information: they keep ρ = 1.
            let mut vals: Vec<f64> = Vec::new();
            for slot in 0..px.len() {
                if count[slot] >= 2 && den[slot][ch] > 0.0 {
                    rho[slot][ch] = num[slot][ch] / den[slot][ch];
                    vals.push(rho[slot][ch]);
                }
            }
            // The sphere is white on average: each channel's albedo has median 1.
            if !vals.is_empty() {
                let mid = vals.len() / 2;
                let (_, m, _) = vals.select_nth_unstable_by(mid, f64::total_cmp);
                let m = m.max(1e-9);
                for r in &mut rho {
                    r[ch] /= m;
                }
            }
        }
        if round >= 3 {
            // Robust weights from the grey residuals of the current model.
            for k in 0..k_n {
                let res: Vec<f64> = samples[k]
                    .iter()
                    .map(|&(slot, s, v)| {
                        (0..3)
                            .map(|ch| (v[ch] - e[k][ch] * rho[slot][ch] * s).abs())
                            .sum::<f64>()
                            / 3.0
                    })
                    .collect();
                let mut tmp = res.clone();
                let scale = robust_scale(&mut tmp).max(1e-5);
                for (wt, r) in wts[k].iter_mut().zip(&res) {
                    *wt = tukey(r / (TUKEY * scale));
                }
            }
        }
    }
    (0..k_n)
        .map(|k| {
            if samples[k].len() < 20 || e[k].iter().any(|v| !v.is_finite()) {
                return None;
            }
            let (b, rel) = selfs[k].unzip();
            Some(WhiteFit {
                rgb: e[k],
                fit_direction: b.and_then(geom::normalize),
                fit_intensity: b.map_or(0.0, geom::norm),
                fit_residual_rel: rel.unwrap_or(0.0),
                pixels: samples[k].len(),
            })
        })
        .collect()
}
