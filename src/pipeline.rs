//! The stages of a run, each one plain function that `rgbn solve`, `rgbn process`,
//! `rgbn demo` and the daemon all call: [`lights_stage`] (where the lights come from, one
//! rule for everyone), [`solve_stage`] (normals, albedo and depth edges), [`write_rgbn`]
//! and [`render_styles`]. [`process`] chains them. Because every caller goes through the
//! same functions with the same rules, a daemon replay of a folder and `rgbn process` of
//! it write the same bytes.

use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use crate::calib::{self, overlay, CalibOptions, Calibration};
use crate::geom::Circle;
use crate::ps::{self, SolveOptions, SolveStats};
use crate::render::{self, RenderOptions};
use crate::rgbn::{exr_io, png_out, Rgbn};
use crate::stack::input::Input;
use crate::stack::{Lights, Stack};
use crate::{atomic, Result};

/// Wall time of each stage, in seconds.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Timings {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub capture: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub load: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibrate: Option<f64>,
    pub solve: f64,
    /// Depth edges from the cast shadows.
    pub edges: f64,
    pub write: f64,
    pub render: f64,
}

/// Calibrate and write `lights.json`, `lights.lp`, `spheres.json`, `calib-overlay.png`.
pub fn calibrate_to(stack: &Stack, opts: &CalibOptions, out: &Path) -> Result<Calibration> {
    let cal = calib::calibrate(stack, opts)?;
    atomic::create_dir(out)?;
    write_lights(&cal.lights, out)?;
    atomic::write_json(&out.join("spheres.json"), &cal.spheres)?;
    overlay::write(&out.join("calib-overlay.png"), stack, &cal)?;
    Ok(cal)
}

/// Write `lights.json` and `lights.lp`.
pub fn write_lights(lights: &Lights, out: &Path) -> Result<()> {
    lights.write_json(&out.join("lights.json"))?;
    lights.write_lp(&out.join("lights.lp"))
}

/// Write every view of an RGBN image: the PNGs and `rgbn.exr`.
pub fn write_rgbn(rgbn: &Rgbn, out: &Path) -> Result<Vec<String>> {
    atomic::create_dir(out)?;
    let (pngs, exr) = rayon::join(
        || png_out::write_all(out, rgbn),
        || exr_io::write_rgbn(&out.join("rgbn.exr"), rgbn),
    );
    let mut files = pngs?;
    exr?;
    files.push("rgbn.exr".into());
    Ok(files)
}

/// Render `styles` into `out/<style>.png`.
pub fn render_styles(rgbn: &Rgbn, styles: &[&str], opts: &RenderOptions, out: &Path) -> Result<Vec<String>> {
    let failed: std::sync::Mutex<Option<crate::Error>> = std::sync::Mutex::new(None);
    let files = rayon::scope(|s| -> Result<Vec<String>> {
        let mut files = Vec::new();
        for style in styles {
            let pic = render::render(rgbn, style, opts)?;
            let name = format!("{style}.png");
            let path = out.join(&name);
            let failed = &failed;
            // A PNG compresses on one thread: it does so while the next style renders
            // on the pool (one after the other they were a third of `rgbn process`).
            s.spawn(move |_| {
                let (w, h) = (pic.width() as usize, pic.height() as usize);
                if let Err(e) = crate::stack::image_io::save_png8(&path, w, h, 3, pic.as_raw()) {
                    failed
                        .lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner)
                        .get_or_insert(e);
                }
            });
            files.push(name);
        }
        Ok(files)
    })?;
    match failed.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner) {
        Some(e) => Err(e),
        None => Ok(files),
    }
}

/// Where a run's lights come from.
#[derive(Debug, Clone, Default)]
pub struct LightsPlan {
    /// How to calibrate from the spheres when it comes to that.
    pub calib: CalibOptions,
    /// Per-channel lights of the station's dome, for frames that record their channel.
    pub dome_channels: Option<Lights>,
    /// Calibrate from the spheres even when the input has lights.
    pub force_calibrate: bool,
}

/// The lights a run solves with, and what finding them wrote.
#[derive(Debug, Clone)]
pub struct Lit {
    pub lights: Lights,
    /// The sphere calibration, when the lights came from one.
    pub calibration: Option<Calibration>,
    /// Circles the solve leaves out: the spheres are not part of the object.
    pub exclude: Vec<Circle>,
    /// The files written into the output folder.
    pub files: Vec<String>,
}

/// The lights stage. The one rule: the input's own lights, unless calibration is forced;
/// else the dome's per-channel lights, when the plan has them; else a calibration from
/// the spheres in the frames. Writes `lights.json` and `lights.lp` (and the calibration's
/// files) into `out`.
pub fn lights_stage(stack: &Stack, own: Option<&Lights>, plan: &LightsPlan, out: &Path) -> Result<Lit> {
    atomic::create_dir(out)?;
    let mut files: Vec<String> = ["lights.json", "lights.lp"].map(String::from).to_vec();
    let (lights, calibration) = match (own, &plan.dome_channels) {
        (Some(l), _) if !plan.force_calibrate => (l.clone(), None),
        (None, Some(dome)) if !plan.force_calibrate => (dome.for_channels_of(&stack.frames)?, None),
        _ => {
            let cal = calibrate_to(stack, &plan.calib, out)?;
            files.extend(["spheres.json", "calib-overlay.png"].map(String::from));
            (cal.lights.clone(), Some(cal))
        }
    };
    if calibration.is_none() {
        write_lights(&lights, out)?;
    }
    let exclude = calibration
        .iter()
        .flat_map(|c| c.spheres.mirrors.iter().chain(&c.spheres.white).map(|m| m.circle))
        .collect();
    Ok(Lit {
        lights,
        calibration,
        exclude,
        files,
    })
}

/// A solved image with what the solve reported and how long each half took.
#[derive(Debug, Clone)]
pub struct Solved {
    pub rgbn: Rgbn,
    pub stats: SolveStats,
    pub solve_s: f64,
    pub edges_s: f64,
}

/// The solve stage: photometric stereo, then the depth edges from the cast shadows.
pub fn solve_stage(stack: &Stack, lights: &Lights, opts: &SolveOptions) -> Result<Solved> {
    let t = Instant::now();
    let (mut rgbn, stats) = ps::solve(stack, lights, None, opts)?;
    let solve_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    rgbn.edges = Some(ps::edges::depth_edges(
        stack,
        lights,
        &rgbn.mask,
        &ps::edges::EdgeOptions::default(),
    )?);
    Ok(Solved {
        rgbn,
        stats,
        solve_s,
        edges_s: t.elapsed().as_secs_f64(),
    })
}

/// The styles a run renders: the ones asked for, or the standard set.
pub fn styles_or_default(styles: &[String]) -> Vec<&str> {
    if styles.is_empty() {
        render::DEFAULT_STYLES.to_vec()
    } else {
        styles.iter().map(String::as_str).collect()
    }
}

/// Options of a whole run.
#[derive(Debug, Clone, Default)]
pub struct ProcessOptions {
    pub lights: LightsPlan,
    pub solve: SolveOptions,
    pub styles: Vec<String>,
    pub render: RenderOptions,
}

/// What a run produced.
#[derive(Debug, Clone, Serialize)]
pub struct ProcessReport {
    pub calibrated: bool,
    pub lights: usize,
    pub solve: SolveStats,
    pub files: Vec<String>,
    pub timings_s: Timings,
    #[serde(skip)]
    pub rgbn: Rgbn,
    #[serde(skip)]
    pub lights_used: Lights,
    #[serde(skip)]
    pub calibration: Option<Calibration>,
}

/// Find the lights, then solve, write and render into `out`.
pub fn process(input: &Input, opts: &ProcessOptions, out: &Path) -> Result<ProcessReport> {
    let mut timings = Timings::default();
    let t = Instant::now();
    let lit = lights_stage(&input.stack, input.lights.as_ref(), &opts.lights, out)?;
    if lit.calibration.is_some() {
        timings.calibrate = Some(t.elapsed().as_secs_f64());
    }
    let mut files = lit.files;
    let mut solve_opts = opts.solve.clone();
    solve_opts.exclude.extend(lit.exclude);
    let solved = solve_stage(&input.stack, &lit.lights, &solve_opts)?;
    timings.solve = solved.solve_s;
    timings.edges = solved.edges_s;
    let t = Instant::now();
    files.extend(write_rgbn(&solved.rgbn, out)?);
    timings.write = t.elapsed().as_secs_f64();
    let t = Instant::now();
    files.extend(render_styles(
        &solved.rgbn,
        &styles_or_default(&opts.styles),
        &opts.render,
        out,
    )?);
    timings.render = t.elapsed().as_secs_f64();
    Ok(ProcessReport {
        calibrated: lit.calibration.is_some(),
        lights: lit.lights.len(),
        solve: solved.stats,
        files,
        timings_s: timings,
        rgbn: solved.rgbn,
        lights_used: lit.lights,
        calibration: lit.calibration,
    })
}
