//! The stages wired in sequence: what `rgbn process`, `rgbn demo` and the daemon run.
//! Each step is one of the library's plain functions; this file only passes values on
//! and writes the files every command promises.

use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use crate::calib::{self, overlay, CalibOptions, Calibration};
use crate::stack::Lights;
use crate::ps::{self, SolveOptions, SolveStats};
use crate::render::{self, RenderOptions};
use crate::rgbn::{exr_io, png_out, Rgbn};
use crate::stack::input::Input;
use crate::stack::Stack;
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

/// Options of a whole run.
#[derive(Debug, Clone, Default)]
pub struct ProcessOptions {
    pub calib: CalibOptions,
    pub solve: SolveOptions,
    /// Calibrate even when the input has lights.
    pub force_calibrate: bool,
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

/// Calibrate when the input has no lights, then solve, write and render into `out`.
pub fn process(input: &Input, opts: &ProcessOptions, out: &Path) -> Result<ProcessReport> {
    atomic::create_dir(out)?;
    let mut timings = Timings::default();
    let mut files = Vec::new();
    let mut solve_opts = opts.solve.clone();
    let (lights, calibration) = match (&input.lights, opts.force_calibrate) {
        (Some(l), false) => (l.clone(), None),
        _ => {
            let t = Instant::now();
            let cal = calibrate_to(&input.stack, &opts.calib, out)?;
            timings.calibrate = Some(t.elapsed().as_secs_f64());
            files.extend(["lights.json", "lights.lp", "spheres.json", "calib-overlay.png"].map(String::from));
            // The spheres are not part of the object.
            solve_opts.exclude.extend(cal.spheres.mirrors.iter().map(|m| m.circle));
            solve_opts.exclude.extend(cal.spheres.white.iter().map(|m| m.circle));
            (cal.lights.clone(), Some(cal))
        }
    };
    if calibration.is_none() {
        write_lights(&lights, out)?;
        files.extend(["lights.json", "lights.lp"].map(String::from));
    }
    let t = Instant::now();
    let (mut rgbn, stats) = ps::solve(&input.stack, &lights, None, &solve_opts)?;
    timings.solve = t.elapsed().as_secs_f64();
    let t = Instant::now();
    rgbn.edges = Some(ps::edges::depth_edges(
        &input.stack,
        &lights,
        &rgbn.mask,
        &ps::edges::EdgeOptions::default(),
    )?);
    timings.edges = t.elapsed().as_secs_f64();
    let t = Instant::now();
    files.extend(write_rgbn(&rgbn, out)?);
    timings.write = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let styles: Vec<&str> = if opts.styles.is_empty() {
        render::DEFAULT_STYLES.to_vec()
    } else {
        opts.styles.iter().map(String::as_str).collect()
    };
    files.extend(render_styles(&rgbn, &styles, &opts.render, out)?);
    timings.render = t.elapsed().as_secs_f64();
    Ok(ProcessReport {
        calibrated: calibration.is_some(),
        lights: lights.len(),
        solve: stats,
        files,
        timings_s: timings,
        rgbn,
        lights_used: lights,
        calibration,
    })
}
