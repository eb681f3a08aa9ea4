//! `rgbn capture`: run (or resume) a capture session with the chosen camera and dome.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use clap::Args;
use serde_json::json;

use rgbn::capture::CaptureOptions;
use rgbn::stack::manifest::CapturePlan;

use super::sim::SceneArgs;

#[derive(Debug, Clone, Args)]
pub struct CaptureArgs {
    /// Camera: sim, v4l:/dev/videoN[?format=YUYV,MJPG&size=WxH&exposure_us=N...], nokhwa:N[?...], replay:DIR.
    #[arg(long, default_value = "sim")]
    pub camera: String,
    /// Dome backend: sim.
    #[arg(long, default_value = "sim")]
    pub dome: String,
    /// Session directory (an existing one with the same plan is resumed).
    #[arg(long)]
    pub out: PathBuf,
    /// Session name.
    #[arg(long, default_value = "session")]
    pub name: String,
    /// Exposure in microseconds.
    #[arg(long, default_value_t = 10_000)]
    pub exposure_us: u32,
    /// Lights to capture, e.g. `0,1,2` (default: every channel of the dome).
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<usize>,
    /// Skip the dark frame.
    #[arg(long)]
    pub no_dark: bool,
    /// Grab attempts per frame before the session fails.
    #[arg(long, default_value_t = 3)]
    pub retries: u32,
    /// The simulated scene, when the camera or dome is `sim`.
    #[command(flatten)]
    pub sim: SceneArgs,
}

pub fn run(args: &CaptureArgs, json: bool) -> anyhow::Result<serde_json::Value> {
    let cfg = args.sim.config()?;
    let mut dev = rgbn::station::open(&args.camera, &args.dome, &cfg)?;
    let channels = dev.dome.info().channels;
    let mut plan = CapturePlan::all_lights(channels, args.exposure_us);
    if !args.only.is_empty() {
        plan.lights = args.only.clone();
    }
    plan.dark_frame = !args.no_dark;
    plan.retries = args.retries;
    let opts = CaptureOptions {
        name: args.name.clone(),
        plan,
        // Negotiated format and control read-backs of a real camera, as the driver set them.
        extra: dev
            .camera_settings
            .take()
            .map(|s| serde_json::Map::from_iter([("camera_settings".to_string(), s)]))
            .unwrap_or_default(),
    };
    let mut bar = super::progress::FrameBar::new(!json);
    let report = rgbn::station::capture(dev.rig(), &args.out, &opts, &AtomicBool::new(false), &mut |e| {
        bar.on_frame(e)
    })?;
    let warnings: Vec<_> = report.checks.iter().filter(|c| !c.warnings.is_empty()).collect();
    Ok(json!({
        "out": args.out,
        "frames": report.frames,
        "resumed": report.resumed,
        "retries": report.retries,
        "warnings": warnings,
        "elapsed_s": report.elapsed_s,
    }))
}
