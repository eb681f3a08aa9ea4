//! The command line's pieces: one file per command. Each parses its flags, calls the
//! library, and returns one JSON value (printed with `--json`, summarised otherwise).

pub mod bench;
pub mod calibrate;
pub mod capture;
pub mod daemon;
pub mod demo;
pub mod devices;
pub mod dome_sim;
pub mod process;
pub mod progress;
pub mod render;
pub mod sim;
pub mod solve;

use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _};
use clap::Args;

use rgbn::calib::{CalibOptions, Coverage, SphereSpec, StationFile};
use rgbn::stack::image_io::{self, Encoding, LoadOptions};
use rgbn::stack::input::InputOptions;

/// Flags every command that reads an `INPUT` folder shares.
#[derive(Debug, Clone, Args)]
pub struct InputArgs {
    /// A session directory, an RTI folder (.lp), a DiLiGenT folder, or (for calibrate) a folder of images.
    #[arg(value_name = "INPUT")]
    pub input: PathBuf,
    /// Every 8-bit image is sRGB-encoded: linearise it (default: JPEG and sRGB-tagged PNG are, untagged PNG and TIFF are linear).
    #[arg(long, conflicts_with = "linear")]
    pub srgb: bool,
    /// Every 8-bit image holds linear codes, even JPEG (default: as the files say).
    #[arg(long)]
    pub linear: bool,
    /// Light file to use (.lp, lights.json, or x y z rows); overrides any found in INPUT.
    #[arg(long, value_name = "FILE")]
    pub lights: Option<PathBuf>,
    /// light_intensities.txt (one `r g b` line per light); overrides any found in INPUT.
    #[arg(long, value_name = "FILE")]
    pub intensities: Option<PathBuf>,
    /// Object mask (white = object); overrides any found in INPUT.
    #[arg(long, value_name = "FILE")]
    pub mask: Option<PathBuf>,
}

impl InputArgs {
    pub fn options(&self) -> InputOptions {
        InputOptions {
            load: LoadOptions {
                encoding: match (self.srgb, self.linear) {
                    (true, _) => Encoding::Srgb,
                    (_, true) => Encoding::Linear,
                    _ => Encoding::Auto,
                },
            },
            lights: self.lights.clone(),
            intensities: self.intensities.clone(),
            mask: self.mask.clone(),
        }
    }
}

/// Flags of the calibration stage.
#[derive(Debug, Clone, Args, Default)]
pub struct CalibArgs {
    /// Mirror sphere: `X,Y,R` in pixels, a mask PNG, or `none` (default: found automatically).
    /// Repeat for a second mirror sphere (near-light positions).
    #[arg(long, value_name = "X,Y,R|MASK.png|none")]
    pub mirror: Vec<String>,
    /// White sphere: `X,Y,R`, a mask PNG, a folder of frames taken under the same lights, or `none`.
    #[arg(long, value_name = "X,Y,R|MASK.png|DIR|none")]
    pub white: Option<String>,
    /// Focal length in pixels (perspective view rays); default: the station's, the manifest's, else orthographic.
    #[arg(long, value_name = "PX")]
    pub focal_px: Option<f64>,
    /// Mirror sphere diameters in mm, in the order of spheres.json (light positions in mm).
    #[arg(long, value_delimiter = ',', value_name = "MM[,MM]")]
    pub sphere_mm: Vec<f64>,
    /// Station file pinning sphere positions, camera and dome geometry (see calib/station-example.json).
    #[arg(long, value_name = "FILE.json")]
    pub station: Option<PathBuf>,
    /// Light indices to leave out (0-based, frame order), e.g. `--drop 3,7`.
    #[arg(long, value_delimiter = ',', value_name = "N,N")]
    pub drop: Vec<usize>,
    /// Leave out lights with no usable highlight instead of failing.
    #[arg(long)]
    pub allow_missing: bool,
}

fn sphere_spec(s: &str, what: &str) -> anyhow::Result<SphereSpec> {
    if s == "none" {
        return Ok(SphereSpec::Absent);
    }
    if let Some(c) = SphereSpec::parse_circle(s) {
        return Ok(c);
    }
    let p = Path::new(s);
    if p.is_file() {
        // Kept at its grey levels: a soft-edged mask has its edge between pixels.
        let l = image_io::load(p, LoadOptions::linear()).with_context(|| format!("--{what} mask"))?;
        let white = f32::from(l.white_level.max(1));
        let img = &l.image;
        let data = (0..img.pixels())
            .map(|i| {
                let v = (0..img.channels).map(|c| img.sample(i, c)).max().unwrap_or(0);
                f32::from(v) / white
            })
            .collect();
        return Ok(SphereSpec::Coverage(Coverage {
            width: img.width,
            height: img.height,
            data,
        }));
    }
    bail!("--{what} {s:?} is neither X,Y,R nor a mask file nor none")
}

impl CalibArgs {
    pub fn options(&self, load: LoadOptions) -> anyhow::Result<CalibOptions> {
        let mut o = CalibOptions {
            focal_px: self.focal_px,
            drop: self.drop.clone(),
            allow_missing: self.allow_missing,
            sphere_mm: self.sphere_mm.clone(),
            ..Default::default()
        };
        if let Some((first, rest)) = self.mirror.split_first() {
            o.mirror = sphere_spec(first, "mirror")?;
            if matches!(o.mirror, SphereSpec::Absent) && !rest.is_empty() {
                bail!("--mirror none cannot be combined with other --mirror spheres");
            }
            o.more_mirrors = rest
                .iter()
                .map(|m| sphere_spec(m, "mirror"))
                .collect::<anyhow::Result<_>>()?;
            if o.more_mirrors
                .iter()
                .any(|m| matches!(m, SphereSpec::Absent | SphereSpec::Auto))
            {
                bail!("a second --mirror must be X,Y,R or a mask");
            }
        }
        if let Some(w) = &self.white {
            let p = Path::new(w);
            if p.is_dir() {
                let inp = rgbn::stack::input::load(
                    p,
                    &InputOptions {
                        load,
                        ..Default::default()
                    },
                )
                .with_context(|| format!("--white folder {}", p.display()))?;
                o.white_stack = Some(inp.stack);
            } else {
                o.white = sphere_spec(w, "white")?;
            }
        }
        if let Some(f) = o.focal_px {
            if !(f.is_finite() && f > 0.0) {
                bail!("--focal-px must be a positive number");
            }
        }
        if o.sphere_mm.iter().any(|d| !(d.is_finite() && *d > 0.0)) {
            bail!("--sphere-mm must be positive diameters in mm");
        }
        if let Some(p) = &self.station {
            o.station = Some(StationFile::read(p)?);
        }
        Ok(o)
    }
}

/// Parse `X,Y,Z`.
pub fn parse_vec3(s: &str) -> anyhow::Result<[f64; 3]> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("{s:?} is not X,Y,Z"))?;
    if v.len() != 3 || v.iter().any(|x| !x.is_finite()) || v.iter().all(|x| *x == 0.0) {
        bail!("{s:?} is not a direction X,Y,Z");
    }
    Ok([v[0], v[1], v[2]])
}
