//! Discontinuity shadows (Toler-Franklin et al. 2007, eq. 11–13).
//!
//! Each depth-edge pixel e with strength s and image-plane direction d towards its
//! occluder casts `S(p) = s · (d · (p − e)) ρ(|p − e|)` with `ρ(r) = e^(−r/λ)/r`, i.e. the
//! convolutions `D_x ∗ xρ(r) + D_y ∗ yρ(r)` of the two components of `D = s·d`. The sign of
//! `d · (p − e)` tells the occluder's side (positive) from the occluded side (negative);
//! only the occluded side is darkened, by `strength · clamp(−S/S_peak, 0, 1)` where
//! `S_peak` is the response to a long straight edge at its most shadowed distance, so
//! `strength` is the darkest a shadow gets. `xρ(r) = cos φ · e^(−r/λ)` is bounded, the
//! centre tap is 0. Both convolutions run as one complex FFT pair (D_x + i·D_y and
//! K_x + i·K_y), separated in the frequency domain by conjugate symmetry. For wide kernels
//! the map is box-decimated first (the shadow is smooth except at the edge itself).

use rayon::prelude::*;
use rustfft::num_complex::Complex32;

use super::canvas::{display_albedo, paint_masked, Canvas};
use super::Ctx;
use crate::rgbn::fft::{fft2, good_size};
use crate::rgbn::plane::{sample_weighted, Plane};
use crate::rgbn::DepthEdges;

crate::style_params! {
    pub struct ShadowParams {
        /// Decay length λ of ρ(r) = e^(−r/λ)/r in pixels (0: 1.5% of the image diagonal).
        scale_px: f32 = 0.0,
        /// Darkness of the deepest shadow (0..1).
        strength: f32 = 0.65,
        /// Shade the albedo (false: shadows on white).
        albedo: bool = true,
        /// Also darken the background outside the mask (a cast shadow on the paper).
        on_background: bool = false,
        /// Without a depth-edge map: edges where n_z falls below this.
        contour_nz: f32 = 0.2,
    }
}

impl ShadowParams {
    pub fn scale(&self, width: usize, height: usize) -> f32 {
        if self.scale_px > 0.0 {
            self.scale_px
        } else {
            (0.015 * ((width * width + height * height) as f32).sqrt()).max(1.5)
        }
    }
}

/// Darkening in 0..1 per pixel (1 = fully dark) from a directional discontinuity map.
pub fn shadow_map(edges: &DepthEdges, width: usize, height: usize, scale_px: f32) -> Plane {
    let factor = if scale_px > 40.0 {
        4
    } else if scale_px > 12.0 {
        2
    } else {
        1
    };
    let (cw, ch) = (width.div_ceil(factor), height.div_ceil(factor));
    let lambda = scale_px / factor as f32;
    // Box-sum the map (strengths add up: a coarse pixel holds all the edge of its block).
    let mut dx = vec![0.0f32; cw * ch];
    let mut dy = vec![0.0f32; cw * ch];
    for i in 0..width * height {
        let s = edges.strength[i];
        if !(s.is_finite() && s > 0.0) {
            continue;
        }
        let d = edges.occluder_dir[i];
        if !(d[0].is_finite() && d[1].is_finite()) {
            continue;
        }
        let j = (i / width / factor) * cw + (i % width) / factor;
        dx[j] += s * d[0] / factor as f32;
        dy[j] += s * d[1] / factor as f32;
    }
    let radius = (6.0 * lambda).ceil() as usize;
    let (pw, ph) = (good_size(cw + radius + 1), good_size(ch + radius + 1));
    let mut d_hat = vec![Complex32::new(0.0, 0.0); pw * ph];
    for y in 0..ch {
        for x in 0..cw {
            d_hat[y * pw + x] = Complex32::new(dx[y * cw + x], dy[y * cw + x]);
        }
    }
    let kernel = |ox: f32, oy: f32| -> (f32, f32) {
        let r = (ox * ox + oy * oy).sqrt();
        if r < 1e-6 {
            return (0.0, 0.0);
        }
        let e = (-r / lambda).exp();
        (ox / r * e, oy / r * e)
    };
    let mut k_hat = vec![Complex32::new(0.0, 0.0); pw * ph];
    let ri = radius as isize;
    for orow in -ri..=ri {
        for ocol in -ri..=ri {
            // Image y is up: a row offset of +1 is a y offset of −1.
            let (kx, ky) = kernel(ocol as f32, -orow as f32);
            let x = ocol.rem_euclid(pw as isize) as usize;
            let y = orow.rem_euclid(ph as isize) as usize;
            k_hat[y * pw + x] = Complex32::new(kx, ky);
        }
    }
    fft2(&mut d_hat, pw, ph, false);
    fft2(&mut k_hat, pw, ph, false);
    let n = pw * ph;
    let mut prod: Vec<Complex32> = (0..n)
        .into_par_iter()
        .map(|k| {
            let (u, v) = (k % pw, k / pw);
            let m = ((ph - v) % ph) * pw + (pw - u) % pw;
            let (zd, zdm) = (d_hat[k], d_hat[m].conj());
            let (zk, zkm) = (k_hat[k], k_hat[m].conj());
            let i2 = Complex32::new(0.0, 2.0);
            let (ax, ay) = ((zd + zdm) * 0.5, (zd - zdm) / i2);
            let (bx, by) = ((zk + zkm) * 0.5, (zk - zkm) / i2);
            ax * bx + ay * by
        })
        .collect();
    fft2(&mut prod, pw, ph, true);
    let norm = 1.0 / (n as f32 * peak_response(lambda));
    let coarse = Plane::from_fn(cw, ch, |i| {
        let v = prod[(i / cw) * pw + i % cw].re * norm;
        (-v).clamp(0.0, 1.0)
    });
    if factor == 1 {
        return coarse;
    }
    let ones = Plane::filled(cw, ch, 1.0);
    let ch_ = [coarse];
    Plane::from_fn(width, height, |i| {
        let u = crate::rgbn::plane::fine_to_coarse(i % width, factor);
        let v = crate::rgbn::plane::fine_to_coarse(i / width, factor);
        sample_weighted(&ch_, &ones, u, v)[0]
    })
}

/// Largest shadow of a unit-strength straight edge of unit-spaced pixels: the
/// normaliser that makes `strength` the darkest value.
fn peak_response(lambda: f32) -> f32 {
    let reach = (6.0 * lambda).ceil() as i32;
    let mut best = 0.0f32;
    for hgt in 1..=reach.max(1) {
        let hf = hgt as f32;
        let s: f32 = (-reach..=reach)
            .map(|t| {
                let r = (hf * hf + (t * t) as f32).sqrt();
                hf / r * (-r / lambda).exp()
            })
            .sum();
        best = best.max(s);
    }
    best.max(1e-6)
}

/// The discontinuity map to cast from: the solver's, or one derived from the normals.
pub fn edges_for(ctx: &Ctx<'_>, contour_nz: f32) -> DepthEdges {
    match &ctx.rgbn.edges {
        Some(e) => e.clone(),
        None => DepthEdges::from_normals(ctx.rgbn, contour_nz),
    }
}

pub fn shadows(ctx: &Ctx<'_>, p: &ShadowParams) -> Canvas {
    let rgbn = ctx.rgbn;
    let edges = edges_for(ctx, p.contour_nz);
    let dark = shadow_map(&edges, rgbn.width, rgbn.height, p.scale(rgbn.width, rgbn.height));
    let albedo = display_albedo(&rgbn.albedo, &rgbn.mask, ctx.white);
    Canvas::from_fn(rgbn.width, rgbn.height, |i| {
        let f = 1.0 - p.strength.clamp(0.0, 1.0) * dark.data[i];
        if rgbn.mask[i] {
            let base = if p.albedo { albedo[i] } else { [1.0; 3] };
            base.map(|c| c * f)
        } else if p.on_background {
            ctx.paper.map(|c| c * f)
        } else {
            ctx.paper
        }
    })
}

/// Shadows alone as a multiplicative layer (1 = unshadowed), for composition.
pub fn shadow_factor(ctx: &Ctx<'_>, p: &ShadowParams) -> Canvas {
    let rgbn = ctx.rgbn;
    let edges = edges_for(ctx, p.contour_nz);
    let dark = shadow_map(&edges, rgbn.width, rgbn.height, p.scale(rgbn.width, rgbn.height));
    paint_masked(rgbn, [1.0; 3], |i| [1.0 - p.strength.clamp(0.0, 1.0) * dark.data[i]; 3])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_side_away_from_the_occluder_darkens() {
        // A vertical edge at x = 30 whose occluder is to the right (+x).
        let (w, h) = (80, 40);
        let mut e = DepthEdges {
            strength: vec![0.0; w * h],
            occluder_dir: vec![[0.0; 2]; w * h],
        };
        for y in 0..h {
            e.strength[y * w + 30] = 1.0;
            e.occluder_dir[y * w + 30] = [1.0, 0.0];
        }
        for scale in [4.0f32, 20.0] {
            let s = shadow_map(&e, w, h, scale);
            assert!(s.is_finite());
            let row = 20;
            assert!(s.at(26, row) > 0.3, "λ={scale}: left {}", s.at(26, row));
            assert!(s.at(34, row) < 0.02, "λ={scale}: right {}", s.at(34, row));
            assert!(s.data.iter().all(|v| (0.0..=1.0).contains(v)));
            // Fades with distance.
            assert!(s.at(2, row) < s.at(26, row));
        }
    }

    #[test]
    fn peak_is_normalised_to_one() {
        let (w, h) = (120, 120);
        let mut e = DepthEdges {
            strength: vec![0.0; w * h],
            occluder_dir: vec![[0.0; 2]; w * h],
        };
        for y in 0..h {
            e.strength[y * w + 60] = 1.0;
            e.occluder_dir[y * w + 60] = [0.0 - 1.0, 0.0];
        }
        let s = shadow_map(&e, w, h, 5.0);
        let peak = (61..100).map(|x| s.at(x, 60)).fold(0.0f32, f32::max);
        assert!((peak - 1.0).abs() < 0.05, "peak {peak}");
    }
}
