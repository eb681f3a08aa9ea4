//! Illustrations from an RGBN image (Toler-Franklin, Finkelstein & Rusinkiewicz 2007).
//! One file per style family; every style is a function of a [`Ctx`] (the image, its
//! white point, the light and all parameters) to a linear [`Canvas`] or ink [`Layer`].
//!
//! A style name may be an expression: `a*b` multiplies two pictures (shading × shadows),
//! `a+lines` lays a line style over a picture, and named composites expand to such
//! expressions (see [`COMPOSITES`]). `render` converts to 8-bit sRGB once at the end.

pub mod ambient;
pub mod bounce;
pub mod canvas;
pub mod colour_relight;
pub mod curvature_shading;
pub mod depth;
pub mod dynamic_lines;
pub mod exaggerated;
pub mod halftone;
pub mod lines;
pub mod multitone;
pub mod params;
pub mod quantise;
pub mod relight;
pub mod scene_depth;
pub mod segments;
pub mod shadows;
pub mod toon;
pub mod watercolour;

use std::sync::Arc;

use canvas::{unit_light, Canvas, Layer};
use scene_depth::DepthCell;
use segments::SegmentStyle;

use crate::rgbn::depth_layers::DepthLayers;
use crate::rgbn::Rgbn;
use crate::{Error, Result};

/// An 8-bit sRGB picture, rows top to bottom.
pub type Picture = image::RgbImage;

/// Every style `rgbn render --style` knows, in the order `--style all` writes them.
pub const STYLES: &[&str] = &[
    "toon",
    "toon-colour",
    "watercolour",
    "contours",
    "suggestive",
    "suggestive-image",
    "ridges-valleys",
    "lines",
    "curvature",
    "curvature-light",
    "curvature-dark",
    "shadows",
    "exaggerated",
    "exaggerated-warm",
    "relight",
    "depth",
    "segments",
    "illustration",
    "technical",
    "halftone",
    "multitone",
    "colour-relight",
    "chiaroscuro",
    "ssao",
    "pencil-ao",
    "gi",
    "dynamic-lines",
];

/// The styles `rgbn process` and the daemon render by default.
pub const DEFAULT_STYLES: &[&str] = &["toon", "lines", "exaggerated", "curvature", "illustration"];

/// Named compositions, expanded before evaluation.
pub const COMPOSITES: &[(&str, &str)] = &[
    ("lines", "contours+suggestive-only+ridges-valleys-only"),
    ("suggestive", "contours+suggestive-only"),
    ("illustration", "exaggerated*shadow-factor+contours+suggestive-only"),
    ("technical", "curvature*shadow-factor+contours+ridges-valleys-only"),
    ("exaggerated-warm", "exaggerated-warm-base+contours"),
    ("chiaroscuro", "colour-relight*halftone"),
    ("pencil-ao", "ssao-b2*ssao-b4*ssao-b8"),
    ("dynamic-lines", "halftone+dynamic-lines-only"),
];

/// Every parameter of every style, grouped; `set("toon.bands", "4")`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StyleParams {
    pub common: CommonParams,
    pub toon: toon::ToonParams,
    pub quantise: quantise::QuantiseParams,
    pub watercolour: watercolour::WatercolourParams,
    pub lines: lines::LinesParams,
    pub curvature: curvature_shading::CurvatureParams,
    pub shadows: shadows::ShadowParams,
    pub exaggerated: exaggerated::ExaggeratedParams,
    pub relight: relight::RelightParams,
    pub depth: depth::DepthParams,
    pub segments: segments::SegmentsParams,
    pub depthlit: scene_depth::DepthLitParams,
    pub halftone: halftone::HalftoneParams,
    pub multitone: multitone::MultitoneParams,
    pub colour: colour_relight::ColourRelightParams,
    pub ssao: ambient::SsaoParams,
    pub gi: bounce::GiParams,
    pub dynlines: dynamic_lines::DynamicLinesParams,
}

crate::style_params! {
    pub struct CommonParams {
        /// Paper (background) colour.
        paper: params::Colour = params::Colour([1.0, 1.0, 1.0]),
        /// Albedo white point (0: the 99th percentile of the image).
        white: f32 = 0.0,
    }
}

impl StyleParams {
    pub const GROUPS: &'static [&'static str] = &[
        "common",
        "toon",
        "quantise",
        "watercolour",
        "lines",
        "curvature",
        "shadows",
        "exaggerated",
        "relight",
        "depth",
        "segments",
        "depthlit",
        "halftone",
        "multitone",
        "colour",
        "ssao",
        "gi",
        "dynlines",
    ];

    /// Set `group.key` to `value`.
    pub fn set(&mut self, key: &str, value: &str) -> Result<()> {
        let (group, k) = key.split_once('.').ok_or_else(|| {
            Error::Invalid(format!(
                "parameter {key:?} must be GROUP.KEY; groups: {}",
                Self::GROUPS.join(", ")
            ))
        })?;
        match group {
            "common" => self.common.set(k, value),
            "toon" => self.toon.set(k, value),
            "quantise" => self.quantise.set(k, value),
            "watercolour" => self.watercolour.set(k, value),
            "lines" => self.lines.set(k, value),
            "curvature" => self.curvature.set(k, value),
            "shadows" => self.shadows.set(k, value),
            "exaggerated" => self.exaggerated.set(k, value),
            "relight" => self.relight.set(k, value),
            "depth" => self.depth.set(k, value),
            "segments" => self.segments.set(k, value),
            "depthlit" => self.depthlit.set(k, value),
            "halftone" => self.halftone.set(k, value),
            "multitone" => self.multitone.set(k, value),
            "colour" => self.colour.set(k, value),
            "ssao" => self.ssao.set(k, value),
            "gi" => self.gi.set(k, value),
            "dynlines" => self.dynlines.set(k, value),
            _ => Err(Error::Invalid(format!(
                "unknown parameter group {group:?}; groups: {}",
                Self::GROUPS.join(", ")
            ))),
        }
    }

    /// `group.key`, current value and doc for every parameter.
    pub fn describe(&self) -> Vec<(String, String, &'static str)> {
        let mut out = Vec::new();
        let mut add = |g: &str, v: Vec<(&'static str, String, &'static str)>| {
            out.extend(v.into_iter().map(|(k, val, d)| (format!("{g}.{k}"), val, d)));
        };
        add("common", self.common.describe());
        add("toon", self.toon.describe());
        add("quantise", self.quantise.describe());
        add("watercolour", self.watercolour.describe());
        add("lines", self.lines.describe());
        add("curvature", self.curvature.describe());
        add("shadows", self.shadows.describe());
        add("exaggerated", self.exaggerated.describe());
        add("relight", self.relight.describe());
        add("depth", self.depth.describe());
        add("segments", self.segments.describe());
        add("depthlit", self.depthlit.describe());
        add("halftone", self.halftone.describe());
        add("multitone", self.multitone.describe());
        add("colour", self.colour.describe());
        add("ssao", self.ssao.describe());
        add("gi", self.gi.describe());
        add("dynlines", self.dynlines.describe());
        out
    }
}

/// Parameters shared by every style.
#[derive(Debug, Clone)]
pub struct RenderOptions {
    /// Direction towards the key light, camera frame.
    pub light: [f64; 3],
    pub params: StyleParams,
    /// Line styles laid over the result (`--overlay contours,suggestive`).
    pub overlay: Vec<String>,
    /// Per-segment styles (`--segment-style`).
    pub segment_style: Option<SegmentStyle>,
    /// Depth layers already at hand (read from `depth.exr`), used instead of integrating
    /// the normals again.
    pub depth: Option<Arc<DepthLayers>>,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            light: [-0.4, 0.5, 0.77],
            params: StyleParams::default(),
            overlay: Vec::new(),
            segment_style: None,
            depth: None,
        }
    }
}

/// What every style function sees.
pub struct Ctx<'a> {
    pub rgbn: &'a Rgbn,
    /// Albedo white point (display albedo = albedo / white).
    pub white: f32,
    /// Unit key light.
    pub light: [f32; 3],
    pub paper: [f32; 3],
    pub params: &'a StyleParams,
    /// The depth of the depth-lit styles, computed on first use (see [`scene_depth`]).
    pub depth: &'a DepthCell,
}

/// Render `style` from `rgbn` as 8-bit sRGB.
pub fn render(rgbn: &Rgbn, style: &str, opts: &RenderOptions) -> Result<Picture> {
    Ok(render_linear(rgbn, style, opts)?.to_picture())
}

/// Render `style` as linear light, clamped to 0..1 and free of NaN.
pub fn render_linear(rgbn: &Rgbn, style: &str, opts: &RenderOptions) -> Result<Canvas> {
    check(rgbn)?;
    let white = if opts.params.common.white > 0.0 {
        opts.params.common.white
    } else {
        rgbn.white_point()
    };
    let depth = DepthCell::new(opts.depth.clone());
    let ctx = Ctx {
        rgbn,
        white,
        light: unit_light(opts.light),
        paper: opts.params.common.paper.0,
        params: &opts.params,
        depth: &depth,
    };
    let mut canvas = match &opts.segment_style {
        Some(assign) => segments::per_segment(&ctx, style, assign)?,
        None => evaluate(&ctx, style)?,
    };
    for o in &opts.overlay {
        for term in expand(o, 0)?.split('+').map(str::trim) {
            match layer(&ctx, term)? {
                Layer::Lines(inks) => inks.iter().for_each(|i| canvas.draw(i)),
                Layer::Image(_) => return Err(Error::Invalid(format!("--overlay {o:?} is not a line style"))),
            }
        }
    }
    canvas.sanitise();
    Ok(canvas)
}

fn check(rgbn: &Rgbn) -> Result<()> {
    let n = rgbn.width * rgbn.height;
    if n == 0 {
        return Err(Error::Invalid("empty RGBN image".into()));
    }
    let ok = rgbn.albedo.len() == n && rgbn.normal.len() == n && rgbn.mask.len() == n;
    let edges_ok = rgbn
        .edges
        .as_ref()
        .is_none_or(|e| e.strength.len() == n && e.occluder_dir.len() == n);
    if !ok || !edges_ok {
        return Err(Error::Invalid(format!(
            "RGBN buffers do not match {}x{}",
            rgbn.width, rgbn.height
        )));
    }
    Ok(())
}

/// Evaluate a style expression to a picture. The layers of a composite are independent,
/// so they are computed in parallel (their own serial parts, such as stroke pruning,
/// then overlap) and combined in the written order, which keeps the result identical.
pub fn evaluate(ctx: &Ctx<'_>, expr: &str) -> Result<Canvas> {
    use rayon::prelude::*;
    let (w, h) = (ctx.rgbn.width, ctx.rgbn.height);
    let expr = expand(expr, 0)?;
    let mut terms = expr.split('+').map(str::trim);
    let first = terms.next().unwrap_or_default();
    let factors: Vec<&str> = first.split('*').map(str::trim).collect();
    let added: Vec<&str> = terms.collect();
    let names: Vec<&str> = factors.iter().chain(&added).copied().collect();
    let mut layers = names
        .par_iter()
        .map(|name| layer(ctx, name))
        .collect::<Result<Vec<Layer>>>()?
        .into_iter();
    let mut canvas: Option<Canvas> = None;
    for _ in &factors {
        let Some(l) = layers.next() else { break };
        let c = l.into_canvas(w, h, ctx.paper);
        match &mut canvas {
            None => canvas = Some(c),
            Some(acc) => acc.multiply(&c),
        }
    }
    let mut canvas = canvas.ok_or_else(|| Error::Invalid("empty style".into()))?;
    for (t, l) in added.iter().zip(layers) {
        match l {
            Layer::Lines(inks) => inks.iter().for_each(|i| canvas.draw(i)),
            Layer::Image(_) => {
                return Err(Error::Invalid(format!(
                    "only line styles can be added with +, not {t:?}"
                )));
            }
        }
    }
    Ok(canvas)
}

fn expand(expr: &str, depth: usize) -> Result<String> {
    if depth > 4 {
        return Err(Error::Invalid(format!("style composition {expr:?} nests too deeply")));
    }
    let mut out = Vec::new();
    for term in expr.split('+') {
        let factors: Result<Vec<String>> = term
            .split('*')
            .map(|f| {
                let f = f.trim();
                match COMPOSITES.iter().find(|(n, _)| *n == f) {
                    Some((_, e)) if !e.contains('*') || !term.contains('*') => expand(e, depth + 1),
                    Some((_, e)) => Err(Error::Invalid(format!("composite {f:?} ({e}) cannot be multiplied"))),
                    None => Ok(f.to_string()),
                }
            })
            .collect();
        out.push(factors?.join("*"));
    }
    Ok(out.join("+"))
}

/// The primitive style names [`layer`] knows besides [`DEPTH_PRIMITIVES`]; compositions
/// are built from both.
const PRIMITIVES: &[&str] = &[
    "toon",
    "toon-colour",
    "watercolour",
    "contours",
    "suggestive-only",
    "suggestive-image",
    "ridges-valleys",
    "ridges-valleys-only",
    "curvature",
    "curvature-light",
    "curvature-dark",
    "shadows",
    "shadow-factor",
    "exaggerated",
    "exaggerated-warm-base",
    "relight",
    "depth",
    "segments",
];

/// The primitives that read the depth (see [`scene_depth`]); [`layer`] knows these too.
const DEPTH_PRIMITIVES: &[&str] = &[
    "halftone",
    "multitone",
    "colour-relight",
    "ssao",
    "ssao-b2",
    "ssao-b4",
    "ssao-b8",
    "gi",
    "dynamic-lines-only",
];

/// Whether rendering `expr` (with `opts`' overlays and parameters) reads the depth, so
/// that a caller can load or write the `depth.exr` cache first.
pub fn uses_depth(expr: &str, opts: &RenderOptions) -> bool {
    let point_relight = opts.params.relight.lights.0.iter().any(|l| l.position_px.is_some());
    let exprs = std::iter::once(expr).chain(opts.overlay.iter().map(String::as_str));
    let names: Vec<String> = match &opts.segment_style {
        Some(s) => exprs
            .map(str::to_string)
            .chain(s.by_label.values().cloned())
            .chain(s.others.clone())
            .collect(),
        None => exprs.map(str::to_string).collect(),
    };
    names.iter().any(|e| {
        let expanded = if e == "all" {
            STYLES.join("*")
        } else {
            expand(e, 0).unwrap_or_default()
        };
        expanded
            .split(['+', '*'])
            .map(str::trim)
            .any(|f| DEPTH_PRIMITIVES.contains(&f) || (point_relight && f == "relight"))
    })
}

/// Check a style expression before any work is done, so a typo fails fast with the list
/// of known styles instead of after reading and filtering a large image.
pub fn check_style(expr: &str) -> Result<()> {
    let expanded = expand(expr, 0)?;
    for factor in expanded.split(['+', '*']).map(str::trim) {
        if !PRIMITIVES.contains(&factor) && !DEPTH_PRIMITIVES.contains(&factor) {
            return Err(Error::Invalid(format!(
                "unknown style {factor:?}; known styles: {} (compose with * and +)",
                STYLES.join(", ")
            )));
        }
    }
    Ok(())
}

/// One primitive style.
fn layer(ctx: &Ctx<'_>, name: &str) -> Result<Layer> {
    let p = ctx.params;
    let img = Layer::Image;
    Ok(match name {
        "toon" => img(toon::toon(ctx, &p.toon)),
        "toon-colour" => img(quantise::toon_colour(ctx)),
        "watercolour" => img(watercolour::watercolour(ctx, &p.watercolour)),
        "contours" => Layer::Lines(vec![lines::contour_ink(ctx)]),
        "suggestive-only" => Layer::Lines(vec![lines::suggestive_ink(ctx)]),
        "suggestive-image" => Layer::Lines(vec![lines::contour_ink(ctx), lines::suggestive_image_ink(ctx)]),
        "ridges-valleys" => Layer::Lines({
            let mut v = vec![lines::contour_ink(ctx)];
            v.extend(lines::ridge_valley_inks(ctx));
            v
        }),
        "ridges-valleys-only" => Layer::Lines(lines::ridge_valley_inks(ctx)),
        "curvature" => img(curvature_shading::curvature_shading(ctx, &p.curvature)),
        "curvature-light" => img(curvature_shading::curvature_shading(
            ctx,
            &curvature_shading::CurvatureParams {
                mode: params::ToneMode::Light,
                ..p.curvature.clone()
            },
        )),
        "curvature-dark" => img(curvature_shading::curvature_shading(
            ctx,
            &curvature_shading::CurvatureParams {
                mode: params::ToneMode::Dark,
                albedo: false,
                gain: 2.0 * p.curvature.gain,
                contrast: 1.0,
                ..p.curvature.clone()
            },
        )),
        "shadows" => img(shadows::shadows(ctx, &p.shadows)),
        "shadow-factor" => img(shadows::shadow_factor(ctx, &p.shadows)),
        "exaggerated" => img(exaggerated::exaggerated(ctx, &p.exaggerated)),
        "exaggerated-warm-base" => img(exaggerated::exaggerated(
            ctx,
            &exaggerated::ExaggeratedParams {
                warm_cool: true,
                ..p.exaggerated.clone()
            },
        )),
        "relight" => img(relight::relight(ctx, &p.relight)),
        "depth" => img(depth::depth(ctx, &p.depth)),
        "segments" => img(segments::segments_style(ctx)),
        "halftone" => img(halftone::halftone(ctx, &p.halftone)),
        "multitone" => img(multitone::multitone(ctx, &p.multitone)),
        "colour-relight" => img(colour_relight::colour_relight(ctx, &p.colour)),
        "ssao" => img(ambient::ssao(ctx, &p.ssao)),
        // The pencil passes of the paper's Fig. 8: the attenuation exponent b = 2, 4, 8.
        "ssao-b2" | "ssao-b4" | "ssao-b8" => img(ambient::ssao(
            ctx,
            &ambient::SsaoParams {
                b: if name == "ssao-b2" {
                    2.0
                } else if name == "ssao-b4" {
                    4.0
                } else {
                    8.0
                },
                ..p.ssao.clone()
            },
        )),
        "gi" => img(bounce::gi(ctx, &p.gi)),
        "dynamic-lines-only" => Layer::Lines(vec![dynamic_lines::dynamic_lines(ctx, &p.dynlines)]),
        other => {
            return Err(Error::Invalid(format!(
                "unknown style {other:?}; known styles: {} (compose with * and +)",
                STYLES.join(", ")
            )))
        }
    })
}

pub use crate::colour::srgb_u8;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rgbn::synthetic;

    #[test]
    fn every_style_renders_the_demo_scene() {
        let s = synthetic::demo(64, 48);
        for style in STYLES {
            let c = render_linear(&s, style, &RenderOptions::default()).unwrap_or_else(|e| panic!("{style}: {e}"));
            assert!(c.is_finite(), "{style}");
            assert_eq!((c.width, c.height), (64, 48));
        }
    }

    #[test]
    fn composition_and_errors() {
        let s = synthetic::sphere(32, 32, 12.0);
        let o = RenderOptions::default();
        // The fast check and the evaluator agree on every name.
        for style in STYLES.iter().chain(PRIMITIVES).chain(DEPTH_PRIMITIVES) {
            check_style(style).unwrap();
            render_linear(&s, style, &o).unwrap();
        }
        assert!(check_style("toon*nope").is_err());
        assert!(render(&s, "toon*shadows+contours", &o).is_ok());
        assert!(render(&s, "toon+exaggerated", &o).is_err());
        assert!(render(&s, "nope", &o).is_err());
        let mut o2 = o.clone();
        o2.overlay = vec!["toon".into()];
        assert!(render(&s, "toon", &o2).is_err());
        let mut p = StyleParams::default();
        p.set("toon.bands", "5").unwrap();
        assert_eq!(p.toon.bands, 5);
        assert!(p.set("toon.nope", "1").is_err());
        assert!(p.set("bands", "1").is_err());
        assert!(p.describe().iter().any(|(k, _, _)| k == "exaggerated.contrast"));
    }
}

#[cfg(test)]
mod style_check_tests {
    use super::*;

    #[test]
    fn every_listed_style_checks_and_typos_do_not() {
        for s in STYLES {
            check_style(s).unwrap();
        }
        check_style("exaggerated*shadows+suggestive").unwrap();
        assert!(check_style("cubism").unwrap_err().to_string().contains("unknown style"));
        assert!(check_style("toon*cubism").is_err());
    }
}
