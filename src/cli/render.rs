//! `rgbn render`: RGBN to illustrations.
//!
//! Every style parameter is reachable with `--param GROUP.KEY=VALUE` (`--list-params`
//! prints them with their defaults); the common ones also have typed flags.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context as _};
use clap::Args;
use serde_json::json;

use rgbn::render::segments::SegmentStyle;
use rgbn::render::{self, RenderOptions, StyleParams};
use rgbn::rgbn::mesh::{export_mesh, MeshParams};
use rgbn::rgbn::segment::NO_SEGMENT;
use rgbn::rgbn::Rgbn;
use rgbn::stack::image_io;

#[derive(Debug, Clone, Args)]
pub struct RenderArgs {
    /// A folder holding `rgbn.exr` (the output of `rgbn solve`).
    #[arg(value_name = "RGBN_DIR", required_unless_present = "list_params")]
    pub dir: Option<PathBuf>,
    /// Style name, a composition (`exaggerated*shadows+suggestive`), or `all` for every style.
    #[arg(long, default_value = "toon")]
    pub style: String,
    /// Key light direction X,Y,Z (camera frame: x right, y up, z towards the camera).
    #[arg(long, value_name = "X,Y,Z")]
    pub light: Option<String>,
    /// Output image, in the format its extension names (.png, .jpg, .tif, .exr); a folder
    /// for `--style all` (one PNG per style).
    #[arg(long, required_unless_present = "list_params")]
    pub out: Option<PathBuf>,
    /// Set any style parameter, e.g. `--param toon.bands=4 --param lines.contour_width=3`.
    #[arg(long = "param", value_name = "GROUP.KEY=VALUE")]
    pub params: Vec<String>,
    /// Line styles to lay over the result, e.g. `--overlay contours,suggestive`.
    #[arg(long, value_delimiter = ',', value_name = "STYLE,STYLE")]
    pub overlay: Vec<String>,
    /// Per-segment styles, e.g. `0=toon,1=exaggerated,*=watercolour` (label 0 = largest).
    #[arg(long, value_name = "LABEL=STYLE,...")]
    pub segment_style: Option<String>,
    /// Also write the segmentation's label image (16-bit PNG, 0 = outside, k+1 = label k).
    #[arg(long, value_name = "FILE.png")]
    pub labels: Option<PathBuf>,
    /// Also integrate the normals and write a height-field mesh (.ply or .obj).
    #[arg(long, value_name = "FILE.ply|FILE.obj")]
    pub mesh: Option<PathBuf>,
    /// Depth multiplier of the mesh.
    #[arg(long, default_value_t = 1.0)]
    pub mesh_z_scale: f32,
    /// Stroke width in pixels of every line kind (shortcut for the lines.*_width params).
    #[arg(long, value_name = "PX")]
    pub stroke_width: Option<f32>,
    /// Stroke colour of every line kind, `r,g,b` (linear) or `#rrggbb`.
    #[arg(long, value_name = "COLOUR")]
    pub stroke_colour: Option<String>,
    /// Print every parameter with its default and exit.
    #[arg(long)]
    pub list_params: bool,
}

fn options(args: &RenderArgs) -> anyhow::Result<RenderOptions> {
    let mut opts = RenderOptions::default();
    if let Some(l) = &args.light {
        opts.light = super::parse_vec3(l)?;
    }
    let p = &mut opts.params;
    if let Some(w) = args.stroke_width {
        for k in ["contour_width", "suggestive_width", "ridge_width"] {
            p.set(&format!("lines.{k}"), &w.to_string())?;
        }
    }
    if let Some(c) = &args.stroke_colour {
        for k in ["contour_colour", "suggestive_colour", "ridge_colour", "valley_colour"] {
            p.set(&format!("lines.{k}"), c)?;
        }
    }
    for kv in &args.params {
        let (k, v) = kv
            .split_once('=')
            .with_context(|| format!("--param {kv:?} must be GROUP.KEY=VALUE"))?;
        p.set(k.trim(), v)?;
    }
    opts.overlay = args
        .overlay
        .iter()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect();
    if let Some(s) = &args.segment_style {
        opts.segment_style = Some(s.parse::<SegmentStyle>()?);
    }
    Ok(opts)
}

fn list_params() -> serde_json::Value {
    let all: Vec<serde_json::Value> = StyleParams::default()
        .describe()
        .into_iter()
        .map(|(k, v, d)| json!({"key": k, "default": v, "doc": d}))
        .collect();
    if !all.is_empty() {
        for p in &all {
            eprintln!(
                "{:<34} {:<24} {}",
                p["key"].as_str().unwrap_or(""),
                p["default"].as_str().unwrap_or(""),
                p["doc"].as_str().unwrap_or("")
            );
        }
    }
    json!({"styles": render::STYLES, "params": all})
}

/// The image formats `--out` can name, by extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Png,
    Jpeg,
    Tiff,
    Exr,
}

const FORMATS: &str = ".png, .jpg/.jpeg, .tif/.tiff or .exr";

impl Format {
    /// The format a file name's extension names, if it names one.
    fn of(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "png" => Some(Self::Png),
            "jpg" | "jpeg" => Some(Self::Jpeg),
            "tif" | "tiff" => Some(Self::Tiff),
            "exr" => Some(Self::Exr),
            _ => None,
        }
    }
}

/// Check `--out` against `--style` before any work: one style writes the file its
/// extension names; `all` writes a folder of PNGs.
fn check_out(out: &Path, all: bool) -> anyhow::Result<Option<Format>> {
    let ext = out.extension().map(|e| e.to_string_lossy().into_owned());
    match (all, ext) {
        (true, Some(e)) if Format::of(out).is_some() => bail!(
            "--style all writes one PNG per style into a folder, but --out {} names a .{e} image; give a folder",
            out.display()
        ),
        (true, _) => {
            if out.is_file() {
                bail!("--style all writes into a folder, but {} is a file", out.display());
            }
            Ok(None)
        }
        (false, None) => bail!(
            "--out {} has no extension; name the image format: {FORMATS}",
            out.display()
        ),
        (false, Some(e)) => match Format::of(out) {
            Some(f) => Ok(Some(f)),
            None => bail!("--out {}: cannot write .{e} images; use {FORMATS}", out.display()),
        },
    }
}

/// Write a picture (8-bit sRGB RGB) in `format`, atomically. EXR holds linear floats.
fn save(path: &Path, pic: &render::Picture, format: Format) -> anyhow::Result<()> {
    use image::ImageEncoder as _;
    let (w, h) = (pic.width(), pic.height());
    let raw = pic.as_raw();
    let encoded = |enc: &dyn Fn(&mut Vec<u8>) -> image::ImageResult<()>| -> anyhow::Result<Vec<u8>> {
        let mut buf = Vec::new();
        enc(&mut buf).with_context(|| format!("cannot encode {}", path.display()))?;
        Ok(buf)
    };
    match format {
        Format::Png => image_io::save_png8(path, w as usize, h as usize, 3, raw)?,
        Format::Jpeg => {
            let bytes = encoded(&|buf| {
                image::codecs::jpeg::JpegEncoder::new_with_quality(buf, 92).write_image(
                    raw,
                    w,
                    h,
                    image::ExtendedColorType::Rgb8,
                )
            })?;
            rgbn::atomic::write(path, &bytes)?;
        }
        Format::Tiff => {
            let bytes = encoded(&|buf| {
                image::codecs::tiff::TiffEncoder::new(std::io::Cursor::new(buf)).write_image(
                    raw,
                    w,
                    h,
                    image::ExtendedColorType::Rgb8,
                )
            })?;
            rgbn::atomic::write(path, &bytes)?;
        }
        Format::Exr => {
            let plane = |c: usize| -> Vec<f32> {
                raw.chunks_exact(3)
                    .map(|p| rgbn::colour::srgb_to_linear(f32::from(p[c]) / 255.0))
                    .collect()
            };
            let (r, g, b) = (plane(0), plane(1), plane(2));
            rgbn::rgbn::exr_io::write_channels(path, w as usize, h as usize, &[("R", &r), ("G", &g), ("B", &b)])?;
        }
    }
    Ok(())
}

fn write_labels(path: &Path, rgbn: &Rgbn, opts: &RenderOptions) -> anyhow::Result<usize> {
    let white = if opts.params.common.white > 0.0 {
        opts.params.common.white
    } else {
        rgbn.white_point()
    };
    let sp = opts.params.segments.to_segment_params(rgbn.pixels());
    let seg = rgbn::rgbn::segment::segment(rgbn, &sp, white);
    if seg.count() >= usize::from(u16::MAX) {
        bail!(
            "{} segments do not fit a 16-bit label image; raise segments.k",
            seg.count()
        );
    }
    let mut img = rgbn::stack::Image16::new(rgbn.width, rgbn.height, 1);
    for (d, &l) in img.data.iter_mut().zip(&seg.labels) {
        *d = if l == NO_SEGMENT { 0 } else { (l + 1) as u16 };
    }
    image_io::save_png16(path, &img)?;
    Ok(seg.count())
}

/// The depth layers of `dir` for the depth-lit styles: `depth.exr` when it is current,
/// else integrated from the normals and written there (atomically). A cache that cannot
/// be written is reported, not fatal: the render goes on with the integrated depth.
fn load_depth(
    dir: &Path,
    style: &str,
    rgbn: &Rgbn,
    opts: &mut RenderOptions,
    timings: &mut serde_json::Map<String, serde_json::Value>,
) -> Option<serde_json::Value> {
    use rgbn::render::scene_depth::DepthSource;
    use rgbn::rgbn::depth_layers::{self, CacheUse};
    if !render::uses_depth(style, opts) || opts.params.depthlit.source != DepthSource::Normals {
        return None;
    }
    let t = Instant::now();
    let (layers, used, err) = depth_layers::load_or_compute(dir, rgbn, opts.params.depthlit.base_sigma_px);
    timings.insert("depth".into(), json!(t.elapsed().as_secs_f64()));
    opts.depth = Some(std::sync::Arc::new(layers));
    let state = match used {
        CacheUse::Reused => "reused",
        CacheUse::Written => "written",
        CacheUse::Unwritten => "unwritten",
    };
    if let Some(e) = &err {
        eprintln!(
            "warning: {} not written: {e}",
            dir.join(depth_layers::FILE_NAME).display()
        );
    }
    Some(json!({
        "file": dir.join(depth_layers::FILE_NAME).display().to_string(),
        "state": state,
        "error": err.map(|e| e.to_string()),
    }))
}

pub fn run(args: &RenderArgs) -> anyhow::Result<serde_json::Value> {
    if args.list_params {
        return Ok(list_params());
    }
    let (Some(dir), Some(out)) = (&args.dir, &args.out) else {
        bail!("RGBN_DIR and --out are required");
    };
    let all = args.style == "all";
    if !all {
        render::check_style(&args.style)?;
    }
    let format = check_out(out, all)?;
    let opts = options(args)?;
    let t0 = Instant::now();
    let path = dir.join("rgbn.exr");
    let rgbn = rgbn::rgbn::exr_io::read_rgbn(&path)?;
    let mut timings = serde_json::Map::new();
    timings.insert("read".into(), json!(t0.elapsed().as_secs_f64()));
    let mut opts = opts;
    let depth_cache = load_depth(dir, &args.style, &rgbn, &mut opts, &mut timings);
    let styles: Vec<String> = if args.style == "all" {
        render::STYLES.iter().map(|s| s.to_string()).collect()
    } else {
        vec![args.style.clone()]
    };
    let mut files = Vec::new();
    if all {
        rgbn::atomic::create_dir(out)?;
    }
    for style in &styles {
        let t = Instant::now();
        let pic = render::render(&rgbn, style, &opts).with_context(|| format!("style {style}"))?;
        let file = if all {
            out.join(format!("{style}.png"))
        } else {
            out.clone()
        };
        save(&file, &pic, format.unwrap_or(Format::Png))?;
        timings.insert(style.clone(), json!(t.elapsed().as_secs_f64()));
        files.push(file.display().to_string());
    }
    let mut summary = json!({"styles": styles, "width": rgbn.width, "height": rgbn.height});
    if let Some(c) = depth_cache {
        summary["depth_cache"] = c;
    }
    if let Some(l) = &args.labels {
        let t = Instant::now();
        let n = write_labels(l, &rgbn, &opts)?;
        timings.insert("labels".into(), json!(t.elapsed().as_secs_f64()));
        files.push(l.display().to_string());
        summary["segments"] = json!(n);
    }
    if let Some(m) = &args.mesh {
        let t = Instant::now();
        let white = rgbn.white_point();
        let mesh = export_mesh(
            &rgbn,
            m,
            &MeshParams {
                z_scale: args.mesh_z_scale,
                white,
                ..MeshParams::default()
            },
        )?;
        timings.insert("mesh".into(), json!(t.elapsed().as_secs_f64()));
        files.push(m.display().to_string());
        summary["mesh"] = json!({"vertices": mesh.positions.len(), "triangles": mesh.triangles.len()});
    }
    summary["files"] = json!(files);
    summary["timings_s"] = serde_json::Value::Object(timings);
    Ok(summary)
}
