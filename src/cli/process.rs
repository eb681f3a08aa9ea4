//! `rgbn process`: calibrate when lights are missing, then solve and render.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context as _;
use clap::Args;
use serde_json::json;

use rgbn::pipeline::{self, LightsPlan, ProcessOptions};
use rgbn::ps::{Method, SolveOptions};
use rgbn::stack::input;

use super::{CalibArgs, InputArgs};

#[derive(Debug, Clone, Args)]
pub struct ProcessArgs {
    #[command(flatten)]
    pub input: InputArgs,
    #[command(flatten)]
    pub calib: CalibArgs,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Solver: robust or ls.
    #[arg(long, default_value = "robust")]
    pub method: String,
    /// Calibrate from the spheres even when INPUT has lights.
    #[arg(long)]
    pub calibrate: bool,
    /// Styles to render (default: the standard set).
    #[arg(long, value_delimiter = ',')]
    pub styles: Vec<String>,
}

pub fn run(args: &ProcessArgs) -> anyhow::Result<serde_json::Value> {
    let method = Method::parse(&args.method).with_context(|| format!("unknown --method {:?}", args.method))?;
    for s in &args.styles {
        rgbn::render::check_style(s)?;
    }
    let t = Instant::now();
    let inp = input::load(&args.input.input, &args.input.options())?;
    let load_s = t.elapsed().as_secs_f64();
    let opts = ProcessOptions {
        lights: LightsPlan {
            calib: args.calib.options(args.input.options().load)?,
            dome_channels: None,
            force_calibrate: args.calibrate,
        },
        solve: SolveOptions {
            method,
            ..Default::default()
        },
        styles: args.styles.clone(),
        render: Default::default(),
    };
    let mut report = pipeline::process(&inp, &opts, &args.out)?;
    report.timings_s.load = Some(load_s);
    Ok(json!({
        "out": args.out,
        "input_kind": inp.kind,
        "calibrated": report.calibrated,
        "lights": report.lights,
        "pixels": report.solve.pixels,
        "solved_pixels": report.solve.solved,
        "files": report.files,
        "timings_s": report.timings_s,
    }))
}
