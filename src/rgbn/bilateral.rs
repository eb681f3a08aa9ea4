//! Joint bilateral filtering of RGBN images with separate spatial, colour and normal widths.
//!
//! The guide at each pixel is `(L*, a*, b*) / σ_colour` followed by `n / σ_normal`, so one
//! unit of guide distance is one range σ whichever channel it comes from, and the range
//! weight is `exp(-|ΔG|²/2)`. Colour distances are in CIE L*a*b* (ΔE units), normal
//! distances are chord lengths between unit normals (≈ angle in radians). Normals are
//! filtered in the foreshortening-corrected `(p, q)` domain (see `filter.rs`) and
//! renormalised; colour is filtered as linear RGB.
//!
//! [`joint_bilateral_brute`] is the exact reference, O(pixels × (6σ_s)²).
//! [`joint_bilateral_fast`] is the domain transform (`domain_transform.rs`), O(pixels),
//! corrected near guide steps: the domain transform's geodesic distance and the
//! bilateral's Gaussian range weight agree on smooth guides and across steps far above
//! σ_r, but differ by several percent within a window of steps of a fraction of σ_r to a
//! few σ_r (the demo scene's stripes: 1.7% normals, 2.0% albedo RMS). There, and only
//! there, the exact sum is computed eight pixels at a time (`bilateral_lanes.rs`); on the
//! 2048×1536 demo scene that is 11–12% of the pixels (toon, toon-colour).

use rayon::prelude::*;

use super::domain_transform::{self, DomainDistances};
use super::filter::{normal_of_gradient, Gradient, NZ_MIN};
use super::lab::lab_from_linear_rgb_each;
use super::plane::Plane;
use super::Rgbn;

/// Widths of the joint bilateral. A width ≤ 0 leaves that channel out of the guide.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BilateralParams {
    /// Spatial σ in pixels.
    pub sigma_spatial_px: f32,
    /// Colour σ in ΔE (CIE L*a*b*) units; ≤ 0 ignores colour.
    pub sigma_colour_lab: f32,
    /// Normal σ as a chord length between unit normals (≈ radians); ≤ 0 ignores normals.
    pub sigma_normal: f32,
    /// Gaussian pre-smoothing of the guide in pixels, so that sensor noise in the guide
    /// does not stop the smoothing it is meant to steer.
    pub guide_smooth_px: f32,
}

impl Default for BilateralParams {
    fn default() -> Self {
        Self {
            sigma_spatial_px: 3.0,
            sigma_colour_lab: 12.0,
            sigma_normal: 0.25,
            guide_smooth_px: 0.0,
        }
    }
}

/// Pixels per parallel chunk of [`Guide::new`], converted to L*a*b* together.
const GUIDE_CHUNK_PX: usize = 512;

/// L*a*b* of `rgb_of(i)` for every pixel `i < n`, in parallel chunks.
fn lab_of_pixels(n: usize, rgb_of: impl Fn(usize) -> [f32; 3] + Sync) -> Vec<[f32; 3]> {
    let mut lab = vec![[0.0f32; 3]; n];
    lab.par_chunks_mut(GUIDE_CHUNK_PX).enumerate().for_each(|(c, out)| {
        let i0 = c * GUIDE_CHUNK_PX;
        lab_from_linear_rgb_each(out, |j| rgb_of(i0 + j));
    });
    lab
}

/// The scaled guide: `dims` values per pixel, row-major.
#[derive(Debug, Clone)]
pub struct Guide {
    pub dims: usize,
    pub data: Vec<f32>,
}

impl Guide {
    /// The guide for `rgbn` with albedo white point `white` (see [`Rgbn::white_point`]).
    pub fn new(rgbn: &Rgbn, params: &BilateralParams, white: f32) -> Self {
        let use_c = params.sigma_colour_lab > 0.0;
        let use_n = params.sigma_normal > 0.0;
        let dims = 3 * usize::from(use_c) + 3 * usize::from(use_n);
        let n = rgbn.pixels();
        let (w, h) = (rgbn.width, rgbn.height);
        let sm = params.guide_smooth_px;
        // Without pre-smoothing the guide is built in one pass straight from the pixels.
        let smoothed_normals: Option<Vec<[f32; 3]>> =
            (use_n && sm > 0.0).then(|| Gradient::from_rgbn(rgbn, NZ_MIN).smooth_full(sm).normals(&rgbn.mask));
        let normals = smoothed_normals.as_deref().unwrap_or(&rgbn.normal);
        let inv_white = 1.0 / white.max(1e-6);
        let scaled = |i: usize| {
            rgbn.albedo[i].map(|v| {
                if v.is_finite() {
                    (v * inv_white).clamp(0.0, 4.0)
                } else {
                    0.0
                }
            })
        };
        let smoothed_lab: Option<Vec<[f32; 3]>> = (use_c && sm > 0.0).then(|| {
            let lab = lab_of_pixels(n, scaled);
            let planes: Vec<Plane> = (0..3).map(|c| Plane::from_fn(w, h, |i| lab[i][c])).collect();
            let wt = super::filter::mask_plane(w, h, &rgbn.mask);
            let s = super::plane::smooth_weighted(&planes, &wt, sm).full(w, h);
            (0..n)
                .into_par_iter()
                .map(|i| [s[0].data[i], s[1].data[i], s[2].data[i]])
                .collect()
        });
        let mut data = super::reuse::floats(n * dims);
        let per_chunk = GUIDE_CHUNK_PX * dims.max(1);
        data.par_chunks_mut(per_chunk).enumerate().for_each(|(c, chunk)| {
            let i0 = c * GUIDE_CHUNK_PX;
            let len = chunk.len() / dims.max(1);
            // The chunk's L*a*b*, converted together (see `lab_from_linear_rgb_each`).
            let mut lab = [[0.0f32; 3]; GUIDE_CHUNK_PX];
            let lab = &mut lab[..len];
            if use_c {
                match &smoothed_lab {
                    Some(l) => lab.copy_from_slice(&l[i0..i0 + len]),
                    None => lab_from_linear_rgb_each(lab, |j| scaled(i0 + j)),
                }
            }
            for (j, g) in chunk.chunks_mut(dims.max(1)).enumerate() {
                let i = i0 + j;
                if !rgbn.mask[i] {
                    // Written even outside the mask: the buffer may be a kept one.
                    g.fill(0.0);
                    continue;
                }
                let mut k = 0;
                if use_c {
                    for v in lab[j] {
                        g[k] = v / params.sigma_colour_lab;
                        k += 1;
                    }
                }
                if use_n {
                    for v in normals[i] {
                        g[k] = if v.is_finite() { v / params.sigma_normal } else { 0.0 };
                        k += 1;
                    }
                }
            }
        });
        Self { dims, data }
    }
}

impl Drop for Guide {
    fn drop(&mut self) {
        super::reuse::FLOATS.keep(std::mem::take(&mut self.data));
    }
}

/// Exact joint bilateral of `channels` with per-pixel `weight` (0 outside the mask),
/// window radius ⌈3σ_s⌉.
pub fn joint_bilateral_brute(channels: &[Plane], weight: &Plane, guide: &Guide, sigma_spatial_px: f32) -> Vec<Plane> {
    let (w, h) = (channels[0].width, channels[0].height);
    let mask: Vec<bool> = weight.data.iter().map(|&v| v > 0.0).collect();
    let r = (3.0 * sigma_spatial_px).ceil() as isize;
    let inv2s = 1.0 / (2.0 * sigma_spatial_px * sigma_spatial_px);
    let d = guide.dims;
    let rows: Vec<Vec<Vec<f32>>> = (0..h)
        .into_par_iter()
        .map(|y| {
            let mut out = vec![vec![0.0f32; w]; channels.len()];
            for x in 0..w {
                let i = y * w + x;
                if !mask[i] {
                    continue;
                }
                let gi = &guide.data[i * d..(i + 1) * d];
                let mut acc = vec![0.0f64; channels.len()];
                let mut sw = 0.0f64;
                for dy in -r..=r {
                    let yy = y as isize + dy;
                    if yy < 0 || yy >= h as isize {
                        continue;
                    }
                    for dx in -r..=r {
                        let xx = x as isize + dx;
                        if xx < 0 || xx >= w as isize {
                            continue;
                        }
                        let j = yy as usize * w + xx as usize;
                        if !mask[j] {
                            continue;
                        }
                        let gj = &guide.data[j * d..(j + 1) * d];
                        let g2: f32 = gi.iter().zip(gj).map(|(a, b)| (a - b) * (a - b)).sum();
                        let wt = f64::from((-((dx * dx + dy * dy) as f32) * inv2s - 0.5 * g2).exp() * weight.data[j]);
                        sw += wt;
                        for (a, c) in acc.iter_mut().zip(channels) {
                            *a += wt * f64::from(c.data[j]);
                        }
                    }
                }
                for (o, a) in out.iter_mut().zip(&acc) {
                    o[x] = (a / sw.max(1e-300)) as f32;
                }
            }
            out
        })
        .collect();
    let mut result: Vec<Plane> = channels.iter().map(|_| Plane::new(w, h)).collect();
    for (y, r) in rows.into_iter().enumerate() {
        for (c, row) in r.into_iter().enumerate() {
            result[c].data[y * w..(y + 1) * w].copy_from_slice(&row);
        }
    }
    result
}

/// Fast joint bilateral of `channels` with per-pixel `weight` (domain transform, exact
/// near moderate guide steps); zero outside the mask.
pub fn joint_bilateral_fast(channels: &[Plane], weight: &Plane, guide: &Guide, sigma_spatial_px: f32) -> Vec<Plane> {
    let mut out = domain_transform_only(channels, weight, guide, sigma_spatial_px);
    if let Some(win) = super::bilateral_lanes::Windowed::new(channels, weight, guide, sigma_spatial_px) {
        let selected = win.near_steps();
        win.exact_at(&selected, &mut out);
    }
    out
}

/// The domain transform of `channels` with per-pixel `weight`; zero outside the mask.
pub fn domain_transform_only(channels: &[Plane], weight: &Plane, guide: &Guide, sigma_spatial_px: f32) -> Vec<Plane> {
    let (w, h) = (channels[0].width, channels[0].height);
    let mask: Vec<bool> = weight.data.par_iter().map(|&v| v > 0.0).collect();
    let mask = &mask;
    let d = DomainDistances::new(w, h, &guide.data, guide.dims, mask, sigma_spatial_px);
    let mut out: Vec<Plane> = channels
        .iter()
        .map(|c| c.map_with(mask, |v, &m| if m && v.is_finite() { v } else { 0.0 }))
        .collect();
    domain_transform::filter(&mut out, weight, &d, sigma_spatial_px);
    out
}

/// Which implementation to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// [`joint_bilateral_fast`]: within 1% RMS of the exact filter.
    Fast,
    /// The domain transform alone, O(pixels) at any σ_s: an edge-preserving smoothing
    /// that differs from the bilateral by a few percent near moderate steps, for washes
    /// whose wide σ_s would make exact sums near every step expensive.
    DomainTransform,
    /// [`joint_bilateral_brute`], the reference.
    Brute,
}

/// The weight of a pixel when filtering `(p, q)`: `n_z²` inside the mask. A grazing
/// pixel's gradient is both huge and unreliable (clamped), so it should not drag its
/// frontal neighbours; `n_z²` is the foreshortened area it covers times the
/// reliability of `1/n_z`.
pub fn slope_weight(rgbn: &Rgbn) -> Plane {
    Plane::from_fn(rgbn.width, rgbn.height, |i| {
        if rgbn.mask[i] {
            let z = rgbn.normal[i][2];
            if z.is_finite() {
                z.clamp(NZ_MIN, 1.0).powi(2)
            } else {
                NZ_MIN * NZ_MIN
            }
        } else {
            0.0
        }
    })
}

/// Normals denoised by the joint bilateral in the `(p, q)` domain.
pub fn bilateral_normals(rgbn: &Rgbn, params: &BilateralParams, white: f32, method: Method) -> Vec<[f32; 3]> {
    let g = Gradient::from_rgbn(rgbn, NZ_MIN);
    let guide = Guide::new(rgbn, params, white);
    let weight = slope_weight(rgbn);
    let ch = [g.p, g.q];
    let f = match method {
        Method::Fast => joint_bilateral_fast(&ch, &weight, &guide, params.sigma_spatial_px),
        Method::DomainTransform => domain_transform_only(&ch, &weight, &guide, params.sigma_spatial_px),
        Method::Brute => joint_bilateral_brute(&ch, &weight, &guide, params.sigma_spatial_px),
    };
    (0..rgbn.pixels())
        .into_par_iter()
        .map(|i| {
            if rgbn.mask[i] {
                normal_of_gradient(f[0].data[i], f[1].data[i])
            } else {
                [0.0; 3]
            }
        })
        .collect()
}

/// Albedo (linear RGB, same units as the input) smoothed by the joint bilateral.
pub fn bilateral_albedo(rgbn: &Rgbn, params: &BilateralParams, white: f32, method: Method) -> Vec<[f32; 3]> {
    let (w, h) = (rgbn.width, rgbn.height);
    let guide = Guide::new(rgbn, params, white);
    let ch: Vec<Plane> = (0..3)
        .map(|c| {
            Plane::from_fn(w, h, |i| {
                let v = rgbn.albedo[i][c];
                if v.is_finite() {
                    v.max(0.0)
                } else {
                    0.0
                }
            })
        })
        .collect();
    let weight = super::filter::mask_plane(w, h, &rgbn.mask);
    let f = match method {
        Method::Fast => joint_bilateral_fast(&ch, &weight, &guide, params.sigma_spatial_px),
        Method::DomainTransform => domain_transform_only(&ch, &weight, &guide, params.sigma_spatial_px),
        Method::Brute => joint_bilateral_brute(&ch, &weight, &guide, params.sigma_spatial_px),
    };
    (0..rgbn.pixels())
        .into_par_iter()
        .map(|i| {
            if rgbn.mask[i] {
                [f[0].data[i], f[1].data[i], f[2].data[i]]
            } else {
                [0.0; 3]
            }
        })
        .collect()
}

/// RMS over the mask of the per-pixel Euclidean difference of two vector images.
pub fn rms_difference(a: &[[f32; 3]], b: &[[f32; 3]], mask: &[bool]) -> f64 {
    let (mut s, mut n) = (0.0f64, 0usize);
    for i in 0..a.len() {
        if mask[i] {
            let d: f32 = (0..3).map(|c| (a[i][c] - b[i][c]).powi(2)).sum();
            s += f64::from(d);
            n += 1;
        }
    }
    (s / n.max(1) as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rgbn::synthetic;

    /// The two filters compared where the normal map is defined well enough to filter
    /// (`n_z > 0.3`; steeper rim pixels are clamped and carry no shape information).
    fn compare(clean: &Rgbn, params: &BilateralParams) -> (f64, f64, f64) {
        let mut s = clean.clone();
        synthetic::add_normal_noise(&mut s, 0.05, 11);
        let valid: Vec<bool> = (0..s.pixels()).map(|i| s.mask[i] && clean.normal[i][2] > 0.3).collect();
        let fast = bilateral_normals(&s, params, 1.0, Method::Fast);
        let brute = bilateral_normals(&s, params, 1.0, Method::Brute);
        let fa = bilateral_albedo(&s, params, 1.0, Method::Fast);
        let ba = bilateral_albedo(&s, params, 1.0, Method::Brute);
        (
            rms_difference(&fast, &brute, &valid),
            rms_difference(&brute, &s.normal, &valid),
            rms_difference(&fa, &ba, &s.mask),
        )
    }

    #[test]
    fn fast_matches_brute_force_within_one_percent_rms() {
        let p = BilateralParams::default();
        for (name, scene) in [
            ("sphere", synthetic::sphere(120, 120, 50.0)),
            ("box", synthetic::box_with_step(120, 90)),
        ] {
            let (err, change, err_albedo) = compare(&scene, &p);
            eprintln!("{name}: normals RMS {err:.4} (filter changed them by {change:.4}), albedo RMS {err_albedo:.4}");
            assert!(err < 0.01, "{name}: normal RMS {err}");
            assert!(err_albedo < 0.01, "{name}: albedo RMS {err_albedo}");
            // The filter did real work: it removed far more than the two disagree by.
            assert!(change > 3.0 * err, "{name}");
        }
    }

    #[test]
    fn fast_matches_brute_force_on_the_demo_scene() {
        let p = BilateralParams::default();
        let scene = synthetic::demo(256, 192);
        let (err, change, err_albedo) = compare(&scene, &p);
        eprintln!("demo: normals RMS {err:.4} (filter changed them by {change:.4}), albedo RMS {err_albedo:.4}");
        // The domain transform alone was 1.7% (normals) and 2.0% (albedo) off here, at
        // the moderate-contrast diagonal stripes; the exact pass near steps fixes that.
        assert!(err < 0.01, "demo: normal RMS {err}");
        assert!(err_albedo < 0.01, "demo: albedo RMS {err_albedo}");
        assert!(change > 2.0 * err);
    }

    #[test]
    fn colour_edges_survive_the_filter() {
        let s = synthetic::sphere(64, 64, 28.0);
        let p = BilateralParams {
            sigma_spatial_px: 5.0,
            sigma_normal: 0.0,
            ..BilateralParams::default()
        };
        let f = bilateral_albedo(&s, &p, 1.0, Method::Fast);
        // Inside a stripe, away from its boundaries, the albedo is unchanged.
        let i = 26 * 64 + 32;
        for c in 0..3 {
            assert!((f[i][c] - s.albedo[i][c]).abs() < 0.02);
        }
    }
}
