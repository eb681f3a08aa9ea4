//! Ridges and valleys (Ohtake et al. 2004 as in rtsc): where the larger principal
//! curvature κ1 is positive and maximal along its own direction e1 (ridge), or κ2 is
//! negative and minimal along e2 (valley). The extremum is found by comparing with the
//! field one pixel either way along the direction (bilinear), i.e. a zero crossing of
//! D_e κ with the right sign of the second derivative, and placed at sub-pixel accuracy
//! by a parabola through the three values. Threshold as rtsc: |κ|·feature > threshold,
//! opacity `(|κ|·feature − threshold)/(|κ|·feature)`.

use rayon::prelude::*;

use super::strokes::LineSample;
use crate::rgbn::curvature::CurvatureField;
use crate::rgbn::Rgbn;

/// Relative margin an extremum must clear, so that a flat ridge (a cylinder's constant κ1)
/// does not turn every pixel into a ridge through rounding.
const MARGIN: f32 = 1e-3;

/// Steepest surface (n_z) on which ridges and valleys are looked for.
const MIN_NZ: f32 = 0.25;

/// One family of lines: the principal curvature `field` whose maxima (after `sign`) are
/// looked for along its principal direction (`ex`, `ey`).
struct Family<'a> {
    field: &'a [f32],
    ex: &'a [f32],
    ey: &'a [f32],
    sign: f32,
}

fn extrema(rgbn: &Rgbn, c: &CurvatureField, family: Family<'_>, feature_px: f32, threshold: f32) -> Vec<LineSample> {
    let Family { field, ex, ey, sign } = family;
    let (w, h) = (rgbn.width, rgbn.height);
    let plane = crate::rgbn::plane::Plane {
        width: w,
        height: h,
        data: field.iter().map(|v| v * sign).collect(),
    };
    let rows: Vec<Vec<LineSample>> = (0..h)
        .into_par_iter()
        .map(|y| {
            let mut out = Vec::new();
            for x in 0..w {
                let i = y * w + x;
                // Near-grazing pixels have clamped slopes whose curvature is an artefact.
                if !rgbn.mask[i] || c.weight.data[i] < 0.5 || rgbn.normal[i][2] < MIN_NZ {
                    continue;
                }
                let f0 = plane.data[i];
                let strength = f0 * feature_px;
                if strength <= threshold {
                    continue;
                }
                // Image y is up, rows go down.
                let (dx, dy) = (ex[i], -ey[i]);
                // Finite differences within two pixels of the mask edge are one-sided and
                // bias the curvature there: no extrema from them.
                let inside = |k: f32| {
                    let (xx, yy) = ((x as f32 + k * dx).round(), (y as f32 + k * dy).round());
                    xx >= 0.0
                        && yy >= 0.0
                        && (xx as usize) < w
                        && (yy as usize) < h
                        && rgbn.mask[yy as usize * w + xx as usize]
                };
                if !(inside(2.0) && inside(-2.0)) {
                    continue;
                }
                let fp = plane.bilinear(x as f32 + dx, y as f32 + dy);
                let fm = plane.bilinear(x as f32 - dx, y as f32 - dy);
                // A maximum (ties allowed, so a crest between two pixels marks both), but
                // not a plateau.
                if f0 < fp.max(fm) || f0 <= fp.min(fm) + MARGIN * f0.abs() {
                    continue;
                }
                let curv = fm - 2.0 * f0 + fp;
                let off = if curv < 0.0 {
                    (0.5 * (fm - fp) / curv).clamp(-0.5, 0.5)
                } else {
                    0.0
                };
                out.push(LineSample {
                    x: x as f32 + off * dx,
                    y: y as f32 + off * dy,
                    alpha: (strength - threshold) / strength,
                });
            }
            out
        })
        .collect();
    rows.into_iter().flatten().collect()
}

/// Ridge samples (κ1 maxima along e1, κ1 > threshold/feature).
pub fn ridges(rgbn: &Rgbn, c: &CurvatureField, feature_px: f32, threshold: f32) -> Vec<LineSample> {
    let family = Family {
        field: &c.k1.data,
        ex: &c.e1x.data,
        ey: &c.e1y.data,
        sign: 1.0,
    };
    extrema(rgbn, c, family, feature_px, threshold)
}

/// Valley samples (κ2 minima along e2, κ2 < −threshold/feature).
pub fn valleys(rgbn: &Rgbn, c: &CurvatureField, feature_px: f32, threshold: f32) -> Vec<LineSample> {
    let family = Family {
        field: &c.k2.data,
        ex: &c.e2x.data,
        ey: &c.e2y.data,
        sign: -1.0,
    };
    extrema(rgbn, c, family, feature_px, threshold)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rgbn::filter::{Gradient, NZ_MIN};
    use crate::rgbn::synthetic::{self, Sample};

    #[test]
    fn a_rib_is_a_ridge_and_a_groove_is_a_valley() {
        // A Gaussian rib along y at x = -20 and a groove at x = +20.
        let s = synthetic::from_height_field(100, 50, 1e9, |x, _| {
            let g = |c: f32| (-((x - c) / 4.0).powi(2)).exp();
            Some(Sample {
                object: 0,
                depth_px: 6.0 * g(-20.0) - 6.0 * g(20.0),
                albedo: [0.5; 3],
            })
        });
        let g = Gradient::from_rgbn(&s, NZ_MIN);
        let c = CurvatureField::from_smoothed(&g.smooth(1.0)).full(100, 50);
        let r = ridges(&s, &c, 5.0, 0.1);
        let v = valleys(&s, &c, 5.0, 0.1);
        let near = |v: &[LineSample], c: f32| v.iter().filter(|p| (p.x - 49.5 - c).abs() < 1.0).count();
        // The rib's crest is a ridge and the groove's bottom a valley, along their whole
        // length (the rib's feet and the groove's shoulders are valleys and ridges too).
        assert!(near(&r, -20.0) > 40, "ridge on the rib: {}", near(&r, -20.0));
        assert!(near(&v, 20.0) > 40, "valley in the groove: {}", near(&v, 20.0));
        assert_eq!(near(&r, 20.0), 0, "no ridge in the groove");
        assert_eq!(near(&v, -20.0), 0, "no valley on the rib");
        // A cylinder's constant κ1 has no ridge line.
        let cyl = synthetic::cylinder(80, 40, 30.0);
        let g = Gradient::from_rgbn(&cyl, NZ_MIN);
        let c = CurvatureField::from_smoothed(&g.smooth(0.0));
        assert!(ridges(&cyl, &c, 5.0, 0.1).len() < 10);
    }
}
