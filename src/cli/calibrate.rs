//! `rgbn calibrate`: spheres to lights (`lights.lp`, `lights.json`, `spheres.json`,
//! `calib-overlay.png`).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context as _;
use clap::Args;
use serde_json::json;

use rgbn::stack::input;

use super::{CalibArgs, InputArgs};

#[derive(Debug, Clone, Args)]
pub struct CalibrateArgs {
    #[command(flatten)]
    pub input: InputArgs,
    #[command(flatten)]
    pub calib: CalibArgs,
    /// Where to write `lights.lp` (the other files go beside it). Default: INPUT/lights.lp.
    #[arg(long, value_name = "FILE.lp")]
    pub out: Option<PathBuf>,
}

pub fn run(args: &CalibrateArgs) -> anyhow::Result<serde_json::Value> {
    let t = Instant::now();
    let mut iopts = args.input.options();
    iopts.lights = None;
    let inp = input::load(&args.input.input, &iopts)?;
    let opts = args.calib.options(iopts.load)?;
    let lp = args.out.clone().unwrap_or_else(|| args.input.input.join("lights.lp"));
    let dir = lp
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("."));
    let cal = rgbn::calib::calibrate(&inp.stack, &opts)?;
    rgbn::atomic::create_dir(&dir)?;
    cal.lights.write_lp(&lp)?;
    cal.lights.write_json(&dir.join("lights.json"))?;
    rgbn::atomic::write_json(&dir.join("spheres.json"), &cal.spheres)?;
    rgbn::calib::overlay::write(&dir.join("calib-overlay.png"), &inp.stack, &cal).context("overlay")?;
    let confidences: Vec<f64> = cal.lights.lights.iter().map(|l| l.confidence).collect();
    let stat = |key: &str| {
        cal.diagnostic_stats(key)
            .map(|(mean, max)| json!({"mean": mean, "max": max}))
    };
    let positions = cal.lights.lights.iter().filter(|l| l.position.is_some()).count();
    Ok(json!({
        "lights_lp": lp,
        "lights_json": dir.join("lights.json"),
        "spheres_json": dir.join("spheres.json"),
        "overlay": dir.join("calib-overlay.png"),
        "lights": cal.lights.len(),
        "skipped": cal.skipped,
        "spheres": cal.spheres,
        "min_confidence": confidences.iter().copied().fold(1.0, f64::min),
        "white_fit_angle_deg": stat("white_fit_angle_deg"),
        "white_fit_angle_deg_mean": cal.diagnostic_stats("white_fit_angle_deg").map(|s| s.0),
        "dome_angle_deg": stat("dome_angle_deg"),
        "positions": positions,
        "timings_s": {"calibrate": t.elapsed().as_secs_f64()},
    }))
}
