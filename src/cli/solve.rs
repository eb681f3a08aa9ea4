//! `rgbn solve`: stack + lights to an RGBN image.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context as _};
use clap::Args;
use serde_json::json;

use rgbn::calib::dome::DomeFile;
use rgbn::pipeline;
use rgbn::ps::{Method, NearMode, SolveOptions};
use rgbn::stack::input;

use super::InputArgs;

#[derive(Debug, Clone, Args)]
pub struct SolveArgs {
    #[command(flatten)]
    pub input: InputArgs,
    /// Output folder (normals.png, albedo.png, mask.png, confidence.png, rgbn.exr, lights.*).
    #[arg(long)]
    pub out: PathBuf,
    /// Solver: robust (shadow/highlight rejection + Tukey IRLS) or ls (plain least squares, DiLiGenT baseline).
    #[arg(long, default_value = "robust")]
    pub method: String,
    /// Dome geometry file (calib/dome-*.json): light positions, solved as near lights.
    /// Keeps the input's light intensities when it has lights.
    #[arg(long, value_name = "FILE")]
    pub dome: Option<PathBuf>,
    /// Solve lights with positions as distant lights (their direction from the image centre).
    #[arg(long)]
    pub directional: bool,
    /// Ground-truth normal map (16-bit normals.png convention) to report the mean angular error against.
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
}

pub fn run(args: &SolveArgs) -> anyhow::Result<serde_json::Value> {
    let method = Method::parse(&args.method)
        .with_context(|| format!("unknown --method {:?}; known: robust, ls", args.method))?;
    let t = Instant::now();
    let inp = input::load(&args.input.input, &args.input.options())?;
    let load_s = t.elapsed().as_secs_f64();
    let lights = match (&args.dome, inp.lights.clone()) {
        (Some(d), base) => {
            let dome = DomeFile::read(d)?;
            let files: Vec<String> = inp.stack.frames.iter().map(|f| f.meta.file.clone()).collect();
            dome.lights(&files, inp.stack.width, inp.stack.height, base.as_ref())?
        }
        (None, Some(l)) => l,
        (None, None) => bail!(
            "{} has no lights: give --lights FILE or --dome FILE, or run `rgbn calibrate` / `rgbn process`",
            args.input.input.display()
        ),
    };
    let truth = match &args.truth {
        Some(p) => {
            let (w, h, n) = rgbn::rgbn::png_out::read_normals_png(p)?;
            if w != inp.stack.width || h != inp.stack.height {
                bail!(
                    "truth normals are {w}x{h} but the frames are {}x{}",
                    inp.stack.width,
                    inp.stack.height
                );
            }
            Some(n)
        }
        None => None,
    };
    let solved = pipeline::solve_stage(
        &inp.stack,
        &lights,
        &SolveOptions {
            method,
            near: if args.directional {
                NearMode::Off
            } else {
                NearMode::Auto
            },
            ..Default::default()
        },
    )?;
    let (rgbn, stats) = (solved.rgbn, solved.stats);
    let t = Instant::now();
    let mut files = pipeline::write_rgbn(&rgbn, &args.out)?;
    pipeline::write_lights(&lights, &args.out)?;
    files.extend(["lights.json".to_string(), "lights.lp".to_string()]);
    let write_s = t.elapsed().as_secs_f64();
    let mae = truth.map(|n| {
        let mask: Vec<bool> = match &inp.stack.mask {
            Some(m) => m.data.clone(),
            None => n.iter().map(|v| v.iter().any(|c| *c != 0.0)).collect(),
        };
        ::rgbn::rgbn::accuracy::normal_error(&rgbn, &n, &mask).mean_deg
    });
    Ok(json!({
        "out": args.out,
        "input_kind": inp.kind,
        "method": method,
        "pixels": stats.pixels,
        "solved_pixels": stats.solved,
        "lights": stats.lights,
        "files": files,
        "normal_mae_deg": mae,
        "near_lights": stats.near,
        "reweighted_pixels": stats.reweighted,
        "repaired_pixels": stats.repaired,
        "mean_irls_iterations": stats.mean_iterations,
        "timings_s": {"load": load_s, "solve": solved.solve_s, "edges": solved.edges_s, "write": write_s},
        "ns_per_sample": solved.solve_s * 1e9 / (stats.pixels as f64 * stats.lights as f64),
    }))
}
