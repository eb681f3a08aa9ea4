//! Light calibration: spheres in the frames to per-light direction and RGB intensity.
//!
//! [`calibrate`] finds (or is given) the mirror and white spheres, takes each light's
//! direction from its highlight on the mirror sphere and its RGB intensity from the white
//! sphere's shading, and cross-checks the direction with the white sphere's own
//! Lambertian fit. With two mirror spheres it also triangulates near-light positions.
//! With only a white sphere, direction comes from its fit; with only a station file's
//! dome geometry, from the dome. Nothing is guessed silently: a light without a usable
//! highlight fails the calibration (naming the frame) unless the operator allows it.

pub mod assemble;
pub mod dome;
pub mod highlight;
pub mod hough;
pub mod near;
pub mod outline;
pub mod overlay;
pub mod rim;
pub mod sphere;
pub mod station_file;
pub mod stats;
pub mod view;
pub mod white;

use serde::Serialize;

pub use sphere::FoundSphere;
pub use station_file::StationFile;

use crate::geom::Circle;
use crate::stack::{Lights, Mask, Stack};
use crate::{Error, Result};
use view::ViewModel;

/// How the operator pins a sphere.
#[derive(Debug, Clone, Default)]
pub enum SphereSpec {
    /// Find it automatically.
    #[default]
    Auto,
    /// `X,Y,R` in pixels (col, row of the centre; the circle convention of `view`).
    Circle(Circle),
    /// A binary mask image of the sphere.
    Mask(Mask),
    /// A mask image kept at its grey levels (a soft edge keeps its sub-pixel position).
    Coverage(Coverage),
    /// There is no such sphere in view.
    Absent,
}

/// A mask as coverage in 0..1 per pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct Coverage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl SphereSpec {
    /// Parse `X,Y,R`.
    pub fn parse_circle(s: &str) -> Option<Self> {
        let v: Vec<f64> = s
            .split(',')
            .map(|t| t.trim().parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .ok()?;
        (v.len() == 3 && v.iter().all(|x| x.is_finite()) && v[2] > 0.0).then(|| {
            Self::Circle(Circle {
                x: v[0],
                y: v[1],
                r: v[2],
            })
        })
    }

    fn size(&self) -> Option<(usize, usize)> {
        match self {
            Self::Mask(m) => Some((m.width, m.height)),
            Self::Coverage(c) => Some((c.width, c.height)),
            _ => None,
        }
    }

    fn is_auto(&self) -> bool {
        matches!(self, Self::Auto)
    }
}

#[derive(Debug, Clone, Default)]
pub struct CalibOptions {
    /// The (first) mirror sphere.
    pub mirror: SphereSpec,
    /// Further pinned mirror spheres (for near-light triangulation).
    pub more_mirrors: Vec<SphereSpec>,
    pub white: SphereSpec,
    /// Frames of the white sphere taken under the same lights, when it is not in `stack`.
    pub white_stack: Option<Stack>,
    /// Focal length in pixels for the perspective view ray; `None` = the station's, the
    /// stack's, else orthographic.
    pub focal_px: Option<f64>,
    /// Principal point (col, row); default the station's, else the image centre.
    pub principal_px: Option<(f64, f64)>,
    /// Mirror sphere diameters in mm, in the order of `spheres.json` (positions in mm).
    pub sphere_mm: Vec<f64>,
    /// A fixed rig's station file (flags override it).
    pub station: Option<StationFile>,
    /// Light indices (0-based, frame order) to leave out.
    pub drop: Vec<usize>,
    /// Leave out lights without a usable highlight instead of failing.
    pub allow_missing: bool,
}

/// The spheres used and the camera model.
#[derive(Debug, Clone, Serialize, Default)]
pub struct SpheresReport {
    pub mirrors: Vec<FoundSphere>,
    pub white: Option<FoundSphere>,
    pub focal_px: Option<f64>,
    pub principal_px: Option<(f64, f64)>,
    /// How each sphere was obtained: "auto", "pinned", "mask", "station".
    pub origin: SphereOrigins,
    /// Frame and units of light positions, when there are any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub positions: Option<String>,
    /// Warnings the operator should see (also logged).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub notes: Vec<String>,
}

#[derive(Debug, Clone, Serialize, Default)]
pub struct SphereOrigins {
    pub mirrors: Vec<String>,
    pub white: Option<String>,
}

/// A calibration result.
#[derive(Debug, Clone, Serialize)]
pub struct Calibration {
    pub lights: Lights,
    pub spheres: SpheresReport,
    /// Frames that were left out, with why.
    pub skipped: Vec<(String, String)>,
    /// Highlight centres of every kept light on every mirror (for the overlay).
    #[serde(skip)]
    pub marks: Vec<(f64, f64)>,
    /// The white sphere was found in frames of its own, not in these (the overlay does
    /// not draw it over them).
    #[serde(skip)]
    pub white_elsewhere: bool,
}

impl Calibration {
    /// Mean and max of a per-light diagnostic (e.g. `white_fit_angle_deg`).
    pub fn diagnostic_stats(&self, key: &str) -> Option<(f64, f64)> {
        let v: Vec<f64> = self
            .lights
            .lights
            .iter()
            .filter_map(|l| l.diagnostics.as_ref()?.get(key)?.as_f64())
            .collect();
        (!v.is_empty()).then(|| {
            (
                v.iter().sum::<f64>() / v.len() as f64,
                v.iter().copied().fold(0.0, f64::max),
            )
        })
    }
}

fn check_size(spec: &SphereSpec, stack: &Stack, what: &str) -> Result<()> {
    if let Some((w, h)) = spec.size() {
        if w != stack.width || h != stack.height {
            return Err(Error::Calibration(format!(
                "the {what} sphere mask is {w}x{h} but the frames are {}x{}",
                stack.width, stack.height
            )));
        }
    }
    Ok(())
}

/// A pinned sphere's circle, or `None` when the spec asks for automatic detection.
fn pinned(spec: &SphereSpec, view: &ViewModel, what: &str) -> Result<Option<(FoundSphere, &'static str)>> {
    let mask_err = || Error::Calibration(format!("the {what} sphere mask holds no usable circle"));
    Ok(match spec {
        SphereSpec::Auto | SphereSpec::Absent => None,
        SphereSpec::Circle(c) => Some((FoundSphere::pinned(*c), "pinned")),
        SphereSpec::Mask(m) => {
            let o = outline::circle_from_mask(m, view).ok_or_else(mask_err)?;
            Some((mask_sphere(o), "mask"))
        }
        SphereSpec::Coverage(c) => {
            let o = outline::circle_from_coverage(&c.data, c.width, c.height, view).ok_or_else(mask_err)?;
            Some((mask_sphere(o), "mask"))
        }
    })
}

fn mask_sphere(o: outline::Outline) -> FoundSphere {
    FoundSphere {
        circle: o.circle,
        confidence: 1.0,
        rim_rms_px: o.rms_px,
        rim_coverage: 1.0,
    }
}

/// Fill what the flags left open from the station file.
fn with_station(opts: &CalibOptions) -> CalibOptions {
    let mut o = opts.clone();
    let Some(st) = &opts.station else { return o };
    if let Some(cam) = &st.camera {
        o.focal_px = o.focal_px.or(cam.focal_px);
        o.principal_px = o.principal_px.or(cam.principal_px.map(|[x, y]| (x, y)));
    }
    let pinned_mirrors: Vec<Circle> = st.mirrors().filter_map(|m| m.circle()).collect();
    if o.mirror.is_auto() && o.more_mirrors.is_empty() {
        if let Some((first, rest)) = pinned_mirrors.split_first() {
            o.mirror = SphereSpec::Circle(*first);
            o.more_mirrors = rest.iter().map(|c| SphereSpec::Circle(*c)).collect();
        }
    }
    if o.white.is_auto() && o.white_stack.is_none() {
        if let Some(c) = st.white().and_then(|w| w.circle()) {
            o.white = SphereSpec::Circle(c);
        }
    }
    if o.sphere_mm.is_empty() {
        o.sphere_mm = st.mirrors().filter_map(|m| m.diameter_mm).collect();
    }
    o
}

/// Calibrate the lights of `stack`.
pub fn calibrate(stack: &Stack, opts: &CalibOptions) -> Result<Calibration> {
    let opts = with_station(opts);
    if stack.is_empty() {
        return Err(Error::Calibration("the stack has no frames".into()));
    }
    check_size(&opts.mirror, stack, "mirror")?;
    for m in &opts.more_mirrors {
        check_size(m, stack, "mirror")?;
    }
    let white_src = opts.white_stack.as_ref().unwrap_or(stack);
    check_size(&opts.white, white_src, "white")?;
    if let Some(ws) = &opts.white_stack {
        if ws.len() != stack.len() {
            return Err(Error::Calibration(format!(
                "the white-sphere frames number {} but the stack has {} lights",
                ws.len(),
                stack.len()
            )));
        }
        if (ws.width, ws.height) != (stack.width, stack.height) && opts.white.size().is_some() {
            return Err(Error::Calibration(
                "the white-sphere frames and the mask differ in size".into(),
            ));
        }
    }
    let focal_px = opts.focal_px.or(stack.focal_px);
    if let Some(f) = focal_px {
        if !(f.is_finite() && f > 0.0) {
            return Err(Error::Calibration(format!(
                "the focal length must be positive, got {f}"
            )));
        }
    }
    let view = ViewModel {
        focal_px,
        principal: opts
            .principal_px
            .unwrap_or((stack.width as f64 / 2.0, stack.height as f64 / 2.0)),
    };
    let spheres = resolve_spheres(stack, white_src, &opts, &view)?;
    assemble::lights(stack, white_src, &opts, &view, spheres)
}

/// The spheres to use, with how each was obtained.
pub struct Resolved {
    pub mirrors: Vec<(FoundSphere, String)>,
    pub white: Option<(FoundSphere, String)>,
}

fn resolve_spheres(stack: &Stack, white_src: &Stack, opts: &CalibOptions, view: &ViewModel) -> Result<Resolved> {
    let separate_white = opts.white_stack.is_some();
    let need_auto = opts.mirror.is_auto() || (opts.white.is_auto() && !separate_white);
    let found = if need_auto {
        sphere::find_spheres(stack, view, 2)
    } else {
        sphere::Found::default()
    };
    let mut mirrors = Vec::new();
    if let Some((m, how)) = pinned(&opts.mirror, view, "mirror")? {
        mirrors.push((m, how.to_string()));
        for spec in &opts.more_mirrors {
            if let Some((m, how)) = pinned(spec, view, "mirror")? {
                mirrors.push((m, how.to_string()));
            }
        }
    } else if opts.mirror.is_auto() {
        mirrors.extend(found.mirrors.iter().map(|m| (*m, "auto".to_string())));
    }
    let white = match pinned(&opts.white, view, "white")? {
        Some((w, how)) => Some((w, how.to_string())),
        None if opts.white.is_auto() => {
            let w = if separate_white {
                sphere::find_spheres(white_src, view, 0).white
            } else {
                found.white
            };
            w.map(|w| (w, "auto".to_string()))
        }
        None => None,
    };
    if separate_white && white.is_none() {
        // The operator shot a white sphere on purpose: falling back to equal intensities
        // would hide a wrong folder or a sphere out of frame.
        return Err(Error::Calibration(format!(
            "found no white sphere in the {} frames of the white-sphere folder; pin it with --white X,Y,R or a mask",
            white_src.len()
        )));
    }
    let dome = opts.station.as_ref().and_then(|s| s.dome.as_ref());
    if mirrors.is_empty() && opts.mirror.is_auto() && dome.is_none() {
        let what = if white.is_some() {
            "found a white sphere but no mirror sphere"
        } else {
            "found neither a mirror sphere nor a white sphere"
        };
        let hint = if white.is_some() {
            "pin the mirror with --mirror X,Y,R or --mirror MASK.png, or pass --mirror none to take directions from the white sphere"
        } else {
            "pin them with --mirror X,Y,R|MASK.png and --white X,Y,R|MASK.png"
        };
        return Err(Error::Calibration(format!(
            "{what} in {} frames ({} circle candidates examined); {hint}",
            stack.len(),
            found.candidates
        )));
    }
    if mirrors.is_empty() && white.is_none() && dome.is_none() {
        return Err(Error::Calibration(
            "no mirror sphere, no white sphere and no dome geometry: nothing to calibrate from".into(),
        ));
    }
    Ok(Resolved { mirrors, white })
}
