//! Line drawings: depth discontinuities, suggestive contours (object and image space),
//! ridges and valleys. Each kind is extracted as sub-pixel samples, pruned by
//! connected-component length, and stroked with its own width and colour into an ink
//! layer, so it can be drawn on paper or laid over any shading (`shading+lines`).

pub mod contours;
pub mod ridges;
pub mod strokes;
pub mod suggestive;

use super::canvas::Ink;
use super::params::Colour;
use super::Ctx;
use crate::rgbn::curvature::CurvatureField;
use crate::rgbn::filter::{Gradient, NZ_MIN};
use strokes::{prune_short, stroke, LineSample};

crate::style_params! {
    pub struct LinesParams {
        /// Stroke width of depth discontinuities and silhouettes, pixels.
        contour_width: f32 = 2.5,
        /// Stroke colour of discontinuities (linear r,g,b or #rrggbb).
        contour_colour: Colour = Colour([0.02, 0.02, 0.03]),
        /// Depth-edge map strength above which a pixel is a discontinuity.
        edge_threshold: f32 = 0.3,
        /// Without a depth-edge map: occluding contour at this n_z.
        contour_nz: f32 = 0.2,
        /// Stroke width of suggestive contours, pixels.
        suggestive_width: f32 = 1.6,
        /// Stroke colour of suggestive contours.
        suggestive_colour: Colour = Colour([0.03, 0.03, 0.05]),
        /// Scale (Gaussian sigma, px) of the curvature for object-space suggestive contours.
        suggestive_sigma_px: f32 = 2.0,
        /// Derivative threshold (rtsc sug_thresh, dimensionless with the feature size).
        suggestive_threshold: f32 = 0.01,
        /// Fade-in width above the threshold.
        suggestive_fade: f32 = 0.02,
        /// Image-space disc radius, pixels (0: 0.4% of the image diagonal, at least 3).
        image_radius_px: f32 = 0.0,
        /// Image-space brighter fraction s (0: 1 − 1/r).
        image_fraction: f32 = 0.0,
        /// Image-space depth d of a valley in n·v units.
        image_depth: f32 = 0.04,
        /// Image-space pre-smoothing of n·v, pixels.
        image_sigma_px: f32 = 1.5,
        /// Ridge/valley threshold (rtsc rv_thresh, dimensionless with the feature size).
        ridge_threshold: f32 = 0.35,
        /// Scale (sigma, px) of the curvature for ridges and valleys.
        ridge_sigma_px: f32 = 3.0,
        /// Stroke width of ridges and valleys, pixels.
        ridge_width: f32 = 1.2,
        /// Stroke colour of ridges.
        ridge_colour: Colour = Colour([0.25, 0.12, 0.06]),
        /// Stroke colour of valleys.
        valley_colour: Colour = Colour([0.02, 0.04, 0.12]),
        /// Connected line pieces shorter than this (pixels) are dropped (0: 2% of the diagonal).
        min_length_px: f32 = 0.0,
        /// Feature size in pixels that makes thresholds dimensionless (0: 2.5% of the diagonal).
        feature_px: f32 = 0.0,
    }
}

impl LinesParams {
    fn diag(ctx: &Ctx<'_>) -> f32 {
        ((ctx.rgbn.width.pow(2) + ctx.rgbn.height.pow(2)) as f32).sqrt()
    }

    /// rtsc caps its feature size at 5% of the bounding-sphere radius; an image's is
    /// half its diagonal.
    pub fn feature(&self, ctx: &Ctx<'_>) -> f32 {
        if self.feature_px > 0.0 {
            self.feature_px
        } else {
            (0.025 * Self::diag(ctx)).max(2.0)
        }
    }

    pub fn min_length(&self, ctx: &Ctx<'_>) -> f32 {
        if self.min_length_px > 0.0 {
            self.min_length_px
        } else {
            (0.02 * Self::diag(ctx)).max(5.0)
        }
    }
}

fn ink(ctx: &Ctx<'_>, samples: Vec<LineSample>, width_px: f32, colour: Colour, min_len: f32) -> Ink {
    let (w, h) = (ctx.rgbn.width, ctx.rgbn.height);
    let kept = prune_short(samples, w, h, min_len);
    Ink {
        colour: colour.0,
        alpha: stroke(&kept, w, h, width_px),
    }
}

/// Silhouettes and depth discontinuities.
pub fn contour_ink(ctx: &Ctx<'_>) -> Ink {
    let p = &ctx.params.lines;
    let s = contours::discontinuities(ctx.rgbn, p.edge_threshold, p.contour_nz);
    // Discontinuities are never pruned: a short real edge is still an edge.
    ink(ctx, s, p.contour_width, p.contour_colour, 0.0)
}

/// Object-space suggestive contours.
pub fn suggestive_ink(ctx: &Ctx<'_>) -> Ink {
    let p = &ctx.params.lines;
    let (w, h) = (ctx.rgbn.width, ctx.rgbn.height);
    let g = Gradient::from_rgbn(ctx.rgbn, NZ_MIN);
    let sm = g.smooth(p.suggestive_sigma_px);
    let curv = CurvatureField::from_smoothed(&sm).full(w, h);
    let normals = g.full_of(&sm).normals(&ctx.rgbn.mask);
    let s = suggestive::object_space(
        ctx.rgbn,
        &curv,
        &normals,
        p.feature(ctx),
        p.suggestive_threshold,
        p.suggestive_fade,
    );
    ink(ctx, s, p.suggestive_width, p.suggestive_colour, p.min_length(ctx))
}

/// Image-space suggestive contours (valleys of n·v).
pub fn suggestive_image_ink(ctx: &Ctx<'_>) -> Ink {
    let p = &ctx.params.lines;
    let rgbn = ctx.rgbn;
    let r = if p.image_radius_px > 0.0 {
        p.image_radius_px
    } else {
        (0.004 * LinesParams::diag(ctx)).max(3.0)
    };
    let n = crate::rgbn::filter::smooth_normals(rgbn, p.image_sigma_px);
    let nz: Vec<f32> = n.iter().map(|n| n[2]).collect();
    let s = suggestive::image_space(rgbn, &nz, r, p.image_fraction, p.image_depth);
    ink(ctx, s, p.suggestive_width, p.suggestive_colour, p.min_length(ctx))
}

/// Ridges and valleys, two inks.
pub fn ridge_valley_inks(ctx: &Ctx<'_>) -> Vec<Ink> {
    let p = &ctx.params.lines;
    let (w, h) = (ctx.rgbn.width, ctx.rgbn.height);
    let g = Gradient::from_rgbn(ctx.rgbn, NZ_MIN);
    let curv = CurvatureField::from_smoothed(&g.smooth(p.ridge_sigma_px)).full(w, h);
    let f = p.feature(ctx);
    let r = ridges::ridges(ctx.rgbn, &curv, f, p.ridge_threshold);
    let v = ridges::valleys(ctx.rgbn, &curv, f, p.ridge_threshold);
    let min = p.min_length(ctx);
    vec![
        ink(ctx, r, p.ridge_width, p.ridge_colour, min),
        ink(ctx, v, p.ridge_width, p.valley_colour, min),
    ]
}
