//! `rgbn demo`: the whole station on the simulator — capture, calibrate, solve, render —
//! and its accuracy against the ground truth.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use serde_json::json;

use rgbn::pipeline::{self, ProcessOptions};
use rgbn::ps::edge_eval;
use rgbn::rgbn::exr_io;
use rgbn::sim::{eval, truth};
use rgbn::stack::input::{self, InputOptions};

use super::sim::{capture_sim, SceneArgs};

/// Pixels this close to a true depth edge are left out of the normal error: at a wall the
/// pixel straddles two surfaces and no per-pixel normal is right.
pub const EDGE_EXCLUSION_PX: usize = 2;

#[derive(Debug, Clone, Args)]
pub struct DemoArgs {
    /// Output folder: `session/` (the capture and its truth) and the results.
    #[arg(long, default_value = "rgbn-demo")]
    pub out: PathBuf,
    #[command(flatten)]
    pub scene: SceneArgs,
}

pub fn run(args: &DemoArgs, json: bool) -> anyhow::Result<serde_json::Value> {
    let total = Instant::now();
    let cfg = args.scene.config()?;
    let session = args.out.join("session");
    if session.exists() {
        // A demo always starts from a fresh capture; an old one would be resumed instead.
        std::fs::remove_dir_all(&session).map_err(|e| anyhow::anyhow!("cannot clear {}: {e}", session.display()))?;
    }
    let t = Instant::now();
    let (world, report) = capture_sim(&cfg, &session, !json)?;
    let capture_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let inp = input::load(&session, &InputOptions::default())?;
    let load_s = t.elapsed().as_secs_f64();
    let mut res = pipeline::process(&inp, &ProcessOptions::default(), &args.out)?;
    res.timings_s.capture = Some(capture_s);
    res.timings_s.load = Some(load_s);
    let truth_rgbn = exr_io::read_rgbn(&session.join("truth").join("rgbn.exr"))?;
    let truth_lights = truth::lights(&world);
    let edges = truth_rgbn.edges.clone().unwrap_or(rgbn::rgbn::DepthEdges {
        strength: vec![0.0; truth_rgbn.pixels()],
        occluder_dir: vec![[0.0; 2]; truth_rgbn.pixels()],
    });
    let eval_mask = eval::away_from_edges(
        &truth_rgbn.mask,
        &edges,
        truth_rgbn.width,
        truth_rgbn.height,
        EDGE_EXCLUSION_PX,
    );
    let nerr = eval::normal_error(&res.rgbn, &truth_rgbn.normal, &eval_mask);
    let lerr = eval::light_error(&res.lights_used, &truth_lights);
    // Depth edges against the truth, 1 px tolerance (the solver's accuracy bar).
    let escore = res
        .rgbn
        .edges
        .as_ref()
        .map(|e| edge_eval::score(e, &edges, truth_rgbn.width, truth_rgbn.height, 1));
    let t_truth = truth::truth(&world);
    let sphere_err: Vec<_> = res
        .calibration
        .as_ref()
        .map(|c| {
            let mut v = Vec::new();
            for (kind, found) in c
                .spheres
                .mirrors
                .iter()
                .map(|m| ("mirror", m))
                .chain(c.spheres.white.iter().map(|w| ("white", w)))
            {
                if let Some(t) = t_truth.spheres.iter().filter(|s| s.kind == kind).min_by(|a, b| {
                    let da = (a.circle.x - found.circle.x).hypot(a.circle.y - found.circle.y);
                    let db = (b.circle.x - found.circle.x).hypot(b.circle.y - found.circle.y);
                    da.total_cmp(&db)
                }) {
                    v.push(json!({
                        "kind": kind,
                        "center_err_px": (t.circle.x - found.circle.x).hypot(t.circle.y - found.circle.y),
                        "radius_err_rel": (t.circle.r - found.circle.r).abs() / t.circle.r,
                    }));
                }
            }
            v
        })
        .unwrap_or_default();
    let mut timings = serde_json::to_value(&res.timings_s)?;
    timings["total"] = total.elapsed().as_secs_f64().into();
    Ok(json!({
        "out": args.out,
        "session": session,
        "frames": report.frames,
        "files": res.files,
        "normal_mae_deg": nerr.mean_deg,
        "normal_median_deg": nerr.median_deg,
        "normal_p95_deg": nerr.p95_deg,
        "normal_eval_pixels": nerr.pixels,
        "normal_unsolved_pixels": nerr.unsolved,
        "edge_exclusion_px": EDGE_EXCLUSION_PX,
        "edge_f1": escore.as_ref().map(|e| e.f1),
        "edge_precision": escore.as_ref().map(|e| e.precision),
        "edge_recall": escore.as_ref().map(|e| e.recall),
        "edge_direction_ok": escore.as_ref().map(|e| e.direction_ok),
        "edge_true_pixels": escore.as_ref().map(|e| e.true_pixels),
        "edge_detected_pixels": escore.as_ref().map(|e| e.detected_pixels),
        "solve_reweighted_pixels": res.solve.reweighted,
        "solve_mean_irls_iterations": res.solve.mean_iterations,
        "light_dir_err_deg": lerr.mean_dir_deg,
        "light_dir_err_max_deg": lerr.max_dir_deg,
        "light_intensity_err_rel": lerr.mean_intensity_rel,
        "light_intensity_err_max_rel": lerr.max_intensity_rel,
        "spheres": sphere_err,
        "timings_s": timings,
    }))
}
