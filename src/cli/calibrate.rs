//! `rgbn calibrate`: spheres to lights (`lights.lp`, `lights.json`, `spheres.json`,
//! `calib-overlay.png`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context as _};
use clap::Args;
use serde_json::json;

use rgbn::stack::{input, Lights};

use super::{CalibArgs, InputArgs};

#[derive(Debug, Clone, Args)]
pub struct CalibrateArgs {
    #[command(flatten)]
    pub input: InputArgs,
    #[command(flatten)]
    pub calib: CalibArgs,
    /// Where to write: a `FILE.lp` (the other files go beside it) or a folder (which gets
    /// `lights.lp`). Nothing is written into INPUT unless this names it.
    #[arg(long, value_name = "FILE.lp|DIR")]
    pub out: PathBuf,
    /// The input the lights will be solved with (a folder of object frames taken under the
    /// same lights, in the same order): `lights.lp` and `lights.json` name its frames
    /// instead of INPUT's.
    #[arg(long = "for", value_name = "DIR")]
    pub for_input: Option<PathBuf>,
}

/// Rename each light after the frame of `target` taken under it: frames pair in order
/// (the `k`-th frame of the calibration input with the `k`-th of the target).
fn rename_for(lights: &mut Lights, calib_files: &[String], target: &Path) -> anyhow::Result<()> {
    let names = input::frame_names(target).with_context(|| format!("--for {}", target.display()))?;
    if names.len() != calib_files.len() {
        bail!(
            "--for {} has {} frames but the calibration input has {}; the lights pair with its frames in order",
            target.display(),
            names.len(),
            calib_files.len()
        );
    }
    for l in &mut lights.lights {
        let k = calib_files
            .iter()
            .position(|f| *f == l.file)
            .with_context(|| format!("light {} names no frame of the calibration input", l.file))?;
        l.file = names[k].clone();
    }
    Ok(())
}

pub fn run(args: &CalibrateArgs) -> anyhow::Result<serde_json::Value> {
    let t = Instant::now();
    let mut iopts = args.input.options();
    iopts.lights = None;
    let inp = input::load(&args.input.input, &iopts)?;
    let opts = args.calib.options(iopts.load)?;
    let is_lp = args.out.extension().is_some_and(|e| e.eq_ignore_ascii_case("lp"));
    let (dir, lp) = if is_lp {
        let dir = args
            .out
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from("."));
        (dir, args.out.clone())
    } else {
        (args.out.clone(), args.out.join("lights.lp"))
    };
    let cal = rgbn::calib::calibrate(&inp.stack, &opts)?;
    let mut lights = cal.lights.clone();
    if let Some(target) = &args.for_input {
        let files: Vec<String> = inp.stack.frames.iter().map(|f| f.meta.file.clone()).collect();
        rename_for(&mut lights, &files, target)?;
    }
    rgbn::atomic::create_dir(&dir)?;
    lights.write_lp(&lp)?;
    lights.write_json(&dir.join("lights.json"))?;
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
