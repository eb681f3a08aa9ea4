//! The processing stages: calibrate (load the stack, find its lights), solve (normals
//! and depth edges), render.
//!
//! They call the stage functions of [`pipeline`] that `rgbn process` calls, with the
//! same rule for where the lights come from ([`pipeline::lights_stage`]), so a replayed
//! folder gives the bytes the command line gives. Every output is written atomically, and a session counts as done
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
use crate::pipeline::LightsPlan;
use crate::ps::{Method, SolveOptions};
use crate::render::RenderOptions;
use crate::stack::input::{self, InputOptions};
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
    let plan = LightsPlan {
        calib: cal.calib.clone(),
        // A captured session's frames record their dome channel; a replayed folder may
        // come from any dome, so only its own lights or its spheres count.
        dome_channels: match job.source {
            Source::Capture { .. } => cal.dome.clone(),
            Source::Replay { .. } => None,
        },
        force_calibrate: false,
    };
    let lit = pipeline::lights_stage(&input.stack, input.lights.as_ref(), &plan, &out)?;
    let mut solve = SolveOptions {
        method,
        ..Default::default()
    };
    solve.exclude.extend(lit.exclude);
    d.timing(job, "calibrate", t.elapsed().as_secs_f64());
    Ok(Solvable {
        job: job.clone(),
        stack: input.stack,
        lights: lit.lights,
        solve,
        files: lit.files,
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
    let solved = pipeline::solve_stage(&w.stack, &w.lights, &w.solve)?;
    d.timing(&w.job, "solve", solved.solve_s);
    d.timing(&w.job, "edges", solved.edges_s);
    drop(w.stack);
    if w.job.cancelled() {
        return Err(Error::Cancelled);
    }
    let t = Instant::now();
    let mut files = w.files;
    files.extend(pipeline::write_rgbn(&solved.rgbn, &d.results_dir(&w.job.name))?);
    d.timing(&w.job, "write", t.elapsed().as_secs_f64());
    let stats = solved.stats;
    Ok(Renderable {
        job: w.job,
        rgbn: solved.rgbn,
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
