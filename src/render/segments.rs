//! Segmentation as a style (flat region colours with outlines), and per-segment styling:
//! `--segment-style 0=toon,1=exaggerated,*=watercolour` renders each named style once and
//! gives every pixel the style of its segment (labels by decreasing size, 0 = largest).

use std::collections::BTreeMap;
use std::str::FromStr;

use rayon::prelude::*;

use super::canvas::{dot3, lerp3, paint_masked, Canvas};
use super::toon::ramp;
use super::Ctx;
use crate::rgbn::segment::{segment, SegmentParams, Segmentation, NO_SEGMENT};
use crate::{Error, Result};

crate::style_params! {
    pub struct SegmentsParams {
        /// Pre-smoothing sigma of the segmentation, pixels.
        sigma_px: f32 = 0.8,
        /// Weight of one CIE Lab ΔE of colour difference.
        colour_weight: f32 = 1.0,
        /// Weight of a unit chord between normals.
        normal_weight: f32 = 40.0,
        /// Felzenszwalb–Huttenlocher k (larger: bigger regions).
        k: f32 = 400.0,
        /// Smallest region, pixels (0: 0.05% of the image).
        min_size: usize = 0,
        /// Darkness of the region outlines in the segments style (0: none).
        outline: f32 = 0.7,
    }
}

impl SegmentsParams {
    pub fn to_segment_params(&self, pixels: usize) -> SegmentParams {
        SegmentParams {
            sigma_px: self.sigma_px,
            colour_weight: self.colour_weight,
            normal_weight: self.normal_weight,
            k: self.k,
            min_size: if self.min_size > 0 {
                self.min_size
            } else {
                (pixels / 2000).max(20)
            },
        }
    }
}

pub fn segmentation(ctx: &Ctx<'_>) -> Segmentation {
    let p = ctx.params.segments.to_segment_params(ctx.rgbn.pixels());
    segment(ctx.rgbn, &p, ctx.white)
}

/// Flat mean colour per region, softly shaded, with outlines.
pub fn segments_style(ctx: &Ctx<'_>) -> Canvas {
    // The display albedo and the shading do not depend on the regions: they are made on
    // the other core while the segmentation runs its serial merge loop. The canvas
    // first holds each pixel's tone (or the paper outside the mask).
    let (seg, (albedo, mut canvas)) = rayon::join(
        || segmentation(ctx),
        || {
            rayon::join(
                || super::canvas::display_albedo(&ctx.rgbn.albedo, &ctx.rgbn.mask, ctx.white),
                || {
                    paint_masked(ctx.rgbn, ctx.paper, |i| {
                        let s = dot3(ctx.rgbn.normal[i], ctx.light).max(0.0);
                        [0.55 + 0.45 * ramp(s, 2, 0.8); 3]
                    })
                },
            )
        },
    );
    let means = seg.mean_per_segment(&albedo);
    drop(albedo);
    let outline = ctx.params.segments.outline.clamp(0.0, 1.0);
    canvas.rgb.par_iter_mut().enumerate().for_each(|(i, px)| {
        if !ctx.rgbn.mask[i] {
            return;
        }
        let l = seg.labels[i];
        if l == NO_SEGMENT {
            *px = ctx.paper;
            return;
        }
        let tone = px[0];
        let c = means[l as usize].map(|v| v * tone);
        *px = if outline > 0.0 && seg.is_boundary(i) {
            lerp3(c, [0.02; 3], outline)
        } else {
            c
        };
    });
    canvas
}

/// Which style each segment gets; `*` covers the segments not named.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SegmentStyle {
    pub by_label: BTreeMap<u32, String>,
    pub others: Option<String>,
}

impl FromStr for SegmentStyle {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        let mut out = SegmentStyle::default();
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (k, v) = part
                .split_once('=')
                .ok_or_else(|| Error::Invalid(format!("segment style {part:?} must be LABEL=STYLE or *=STYLE")))?;
            let v = v.trim().to_string();
            if k.trim() == "*" {
                out.others = Some(v);
            } else {
                let label: u32 = k
                    .trim()
                    .parse()
                    .map_err(|_| Error::Invalid(format!("segment label {k:?} is not a number")))?;
                out.by_label.insert(label, v);
            }
        }
        if out.by_label.is_empty() && out.others.is_none() {
            return Err(Error::Invalid("empty --segment-style".into()));
        }
        Ok(out)
    }
}

/// `base_style` everywhere except where `assign` names another style for the segment.
pub fn per_segment(ctx: &Ctx<'_>, base_style: &str, assign: &SegmentStyle) -> Result<Canvas> {
    let seg = segmentation(ctx);
    let style_of = |label: u32| -> &str {
        assign
            .by_label
            .get(&label)
            .map(String::as_str)
            .or(assign.others.as_deref())
            .unwrap_or(base_style)
    };
    let mut needed: Vec<&str> = vec![base_style];
    for l in 0..seg.count() as u32 {
        let s = style_of(l);
        if !needed.contains(&s) {
            needed.push(s);
        }
    }
    let mut rendered: BTreeMap<&str, Canvas> = BTreeMap::new();
    for s in &needed {
        rendered.insert(s, super::evaluate(ctx, s)?);
    }
    let base = &rendered[base_style];
    Ok(Canvas::from_fn(ctx.rgbn.width, ctx.rgbn.height, |i| {
        let l = seg.labels[i];
        if l == NO_SEGMENT {
            base.rgb[i]
        } else {
            rendered[style_of(l)].rgb[i]
        }
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_style_parses() {
        let s: SegmentStyle = "0=toon, 2=exaggerated,*=lines".parse().unwrap();
        assert_eq!(s.by_label[&0], "toon");
        assert_eq!(s.by_label[&2], "exaggerated");
        assert_eq!(s.others.as_deref(), Some("lines"));
        assert!("x=toon".parse::<SegmentStyle>().is_err());
        assert!("toon".parse::<SegmentStyle>().is_err());
    }
}
