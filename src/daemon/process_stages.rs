//! The processing stages: calibrate (load the stack, find its lights), solve (normals
//! and depth edges), render.
//!
//! They call the same library functions as `rgbn process`, in the same order and with
//! the same choices (the input's own lights win; otherwise the dome file; otherwise the
//! spheres, which are then left out of the solve), so a replayed session gives what the
//! command line gives. Every output is written atomically, and a session counts as done
//! only once its record says so, after the last style is written: a crash mid-way simply
//! runs the stages again on resume.

use std::sync::Arc;
use std::time::Instant;

use crossbeam_channel::{select, Receiver, Sender};
use serde_json::json;

use super::devices::StationCalibration;
use super::names;
use super::record::{error_line, Source, State};
use super::stages::{AliveGuard, Msg, Renderable, Solvable};
use super::state::{Daemon, Job};
use crate::stack::{LightSource, Lights};
use crate::ps::edges::{self, EdgeOptions};
use crate::ps::{self, Method, SolveOptions};
use crate::render::RenderOptions;
use crate::stack::input::{self, InputOptions};
use crate::stack::Stack;
use crate::{atomic, pipeline, Error, Result};

/// Load and calibrate captured sessions (from the preview stage) and replays.
pub fn calibrate(
    d: &Arc<Daemon>,
    cal: &StationCalibration,
    captured: &Receiver<Msg>,
    replays: &Receiver<Arc<Job>>,
    out: &Sender<Solvable>,
) {
    let _alive = AliveGuard::new(&d.stages, "calibrate");
    loop {
        let job = select! {
            recv(captured) -> m => match m {
                Ok(Msg::Captured(job)) => job,
                Ok(Msg::Frame(_)) => continue,
                Err(_) => break,
            },
            recv(replays) -> j => match j {
                Ok(job) => job,
                Err(_) => break,
            },
        };
        if !d.begin(&job, State::Calibrating) {
            continue;
        }
        match calibrate_one(d, cal, &job) {
            Ok(work) => {
                if out.send(work).is_err() {
                    break;
                }
            }
            Err(Error::Cancelled) => d.cancelled(&job),
            Err(e) => d.fail(&job, error_line("calibrate", &e)),
        }
    }
}

/// The lights of a captured stack from the per-channel dome file.
fn dome_lights(stack: &Stack, dome: &Lights) -> Result<Lights> {
    let lights = stack
        .frames
        .iter()
        .enumerate()
        .map(|(k, f)| {
            let ch = f
                .meta
                .light_id
                .ok_or_else(|| Error::Invalid(format!("frame {} has no dome channel", f.meta.file)))?;
            let mut l = dome
                .lights
                .get(ch)
                .cloned()
                .ok_or_else(|| Error::Invalid(format!("the dome file has no channel {ch}")))?;
            l.id = k;
            l.file = f.meta.file.clone();
            l.source = LightSource::Dome;
            Ok(l)
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(Lights { lights })
}

fn calibrate_one(d: &Daemon, cal: &StationCalibration, job: &Arc<Job>) -> Result<Solvable> {
    let input_dir = match &job.source {
        Source::Capture { .. } => d.capture_dir(&job.name),
        // Resolved again: the folder may have changed since the request was accepted.
        Source::Replay { path } => names::resolve_existing(d.root(), &names::relative_path(path)?)?,
    };
    let out = d.results_dir(&job.name);
    atomic::create_dir(&out)?;
    let t = Instant::now();
    let input = input::load(&input_dir, &InputOptions::default())?;
    d.timing(job, "load", t.elapsed().as_secs_f64());
    if job.cancelled() {
        return Err(Error::Cancelled);
    }
    let t = Instant::now();
    let method = Method::parse(&d.config.calibration.method).unwrap_or_default();
    let mut solve = SolveOptions {
        method,
        ..Default::default()
    };
    let mut files: Vec<String> = ["lights.json", "lights.lp"].map(String::from).to_vec();
    let lights = match (&input.lights, &cal.dome, &job.source) {
        (Some(l), _, _) => {
            pipeline::write_lights(l, &out)?;
            l.clone()
        }
        (None, Some(dome), Source::Capture { .. }) => {
            let l = dome_lights(&input.stack, dome)?;
            pipeline::write_lights(&l, &out)?;
            l
        }
        _ => {
            let c = pipeline::calibrate_to(&input.stack, &cal.calib, &out)?;
            files.extend(["spheres.json", "calib-overlay.png"].map(String::from));
            solve.exclude.extend(c.spheres.mirrors.iter().map(|m| m.circle));
            solve.exclude.extend(c.spheres.white.iter().map(|m| m.circle));
            c.lights
        }
    };
    d.timing(job, "calibrate", t.elapsed().as_secs_f64());
    Ok(Solvable {
        job: job.clone(),
        stack: input.stack,
        lights,
        solve,
        files,
    })
}

/// Solve photometric stereo and write the RGBN views.
pub fn solve(d: &Arc<Daemon>, rx: &Receiver<Solvable>, out: &Sender<Renderable>) {
    let _alive = AliveGuard::new(&d.stages, "solve");
    for w in rx.iter() {
        if !d.begin(&w.job, State::Solving) {
            continue;
        }
        let job = w.job.clone();
        match solve_one(d, w) {
            Ok(r) => {
                if out.send(r).is_err() {
                    break;
                }
            }
            Err(Error::Cancelled) => d.cancelled(&job),
            Err(e) => d.fail(&job, error_line("solve", &e)),
        }
    }
}

fn solve_one(d: &Daemon, w: Solvable) -> Result<Renderable> {
    let t = Instant::now();
    let (mut rgbn, stats) = ps::solve(&w.stack, &w.lights, None, &w.solve)?;
    d.timing(&w.job, "solve", t.elapsed().as_secs_f64());
    if w.job.cancelled() {
        return Err(Error::Cancelled);
    }
    let t = Instant::now();
    rgbn.edges = Some(edges::depth_edges(
        &w.stack,
        &w.lights,
        &rgbn.mask,
        &EdgeOptions::default(),
    )?);
    d.timing(&w.job, "edges", t.elapsed().as_secs_f64());
    drop(w.stack);
    if w.job.cancelled() {
        return Err(Error::Cancelled);
    }
    let t = Instant::now();
    let mut files = w.files;
    files.extend(pipeline::write_rgbn(&rgbn, &d.results_dir(&w.job.name))?);
    d.timing(&w.job, "write", t.elapsed().as_secs_f64());
    Ok(Renderable {
        job: w.job,
        rgbn,
        files,
        report: json!({"lights": stats.lights, "pixels": stats.pixels, "solved_pixels": stats.solved}),
    })
}

/// Render the session's styles and mark it done.
pub fn render(d: &Arc<Daemon>, rx: &Receiver<Renderable>) {
    let _alive = AliveGuard::new(&d.stages, "render");
    for r in rx.iter() {
        if !d.begin(&r.job, State::Rendering) {
            continue;
        }
        let job = r.job.clone();
        match render_one(d, r) {
            Ok(files) => d.finish(&job, files),
            Err(Error::Cancelled) => d.cancelled(&job),
            Err(e) => d.fail(&job, error_line("render", &e)),
        }
    }
}

fn render_one(d: &Daemon, r: Renderable) -> Result<Vec<String>> {
    let out = d.results_dir(&r.job.name);
    let t = Instant::now();
    let styles: Vec<&str> = r.job.styles.iter().map(String::as_str).collect();
    let mut files = r.files;
    files.extend(pipeline::render_styles(
        &r.rgbn,
        &styles,
        &RenderOptions::default(),
        &out,
    )?);
    d.timing(&r.job, "render", t.elapsed().as_secs_f64());
    files.push("report.json".into());
    atomic::write_json(
        &out.join("report.json"),
        &json!({"session": r.job.name, "files": files, "solve": r.report, "styles": styles}),
    )?;
    Ok(files)
}
