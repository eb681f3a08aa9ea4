//! `rgbn sim`: write a synthetic session (through the real capture runner, with the sim
//! camera and dome) plus its ground truth.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use anyhow::{bail, Context as _};
use clap::Args;
use serde_json::json;

use rgbn::capture::{self, CaptureOptions};
use rgbn::sim::camera::{SimCamera, BASE_EXPOSURE_US};
use rgbn::sim::dome::SimDome;
use rgbn::sim::{truth, Degrade, LightRig, Projection, SceneKind, SimConfig, SimExtras, SimWorld};
use rgbn::stack::manifest::CapturePlan;
use rgbn::station::{self, Rig};

#[derive(Debug, Clone, Args)]
pub struct SimArgs {
    /// Where to write the session.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Write a DiLiGenT-style folder (filenames.txt, light_directions.txt, light_intensities.txt, mask.png) instead of a session.
    #[arg(long)]
    pub diligent: bool,
}

/// What to simulate.
#[derive(Debug, Clone, Args)]
pub struct SceneArgs {
    /// Scene: default (object + spheres), calib (spheres only), sphere (one Lambertian sphere).
    #[arg(long, default_value = "default")]
    pub scene: String,
    /// Number of lights.
    #[arg(long, default_value_t = 32)]
    pub lights: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Light rig: dome (directional), near (dome at 3 image widths), flash (hand-held, random).
    #[arg(long, default_value = "dome")]
    pub rig: String,
    /// Sensor bit depth: 8, 12 or 16.
    #[arg(long, default_value_t = 16)]
    pub bits: u32,
    /// Noise-free sensor.
    #[arg(long)]
    pub no_noise: bool,
    /// Pinhole camera with this focal length in pixels (default orthographic).
    #[arg(long)]
    pub focal_px: Option<f64>,
    /// Image size WxH.
    #[arg(long, default_value = "512x384")]
    pub size: String,
    /// Two mirror spheres in view (for near-light triangulation).
    #[arg(long)]
    pub two_mirrors: bool,
    /// Stamp each frame with its light's signature (top-left pixels).
    #[arg(long)]
    pub signature: bool,
    /// Calibration scene: shift the spheres this fraction of the frame width off the optical axis.
    #[arg(long, default_value_t = 0.0, value_name = "FRACTION")]
    pub off_axis: f64,
    /// Degrade the frames like real photographs: streaks, bloom, room, secondary, jpeg[=Q], or all.
    #[arg(long, value_name = "LIST")]
    pub degrade: Option<String>,
}

impl SceneArgs {
    pub fn config(&self) -> anyhow::Result<SimConfig> {
        let scene = SceneKind::parse(&self.scene)
            .with_context(|| format!("unknown scene {:?}; known: {}", self.scene, SceneKind::NAMES.join(", ")))?;
        let rig = match self.rig.as_str() {
            "dome" => LightRig::Dome,
            "near" => LightRig::NearDome { distance_widths: 3.0 },
            "flash" => LightRig::Flash,
            other => bail!("unknown rig {other:?}; known: dome, near, flash"),
        };
        if ![8, 12, 16].contains(&self.bits) {
            bail!("--bits must be 8, 12 or 16");
        }
        if !(3..=1000).contains(&self.lights) {
            bail!("--lights must be between 3 and 1000");
        }
        let (w, h) = self
            .size
            .split_once('x')
            .and_then(|(a, b)| Some((a.parse::<usize>().ok()?, b.parse::<usize>().ok()?)))
            .filter(|&(w, h)| (32..=8192).contains(&w) && (32..=8192).contains(&h))
            .with_context(|| format!("--size {:?} is not WxH between 32 and 8192", self.size))?;
        let projection = match self.focal_px {
            None => Projection::Orthographic,
            Some(f) if f.is_finite() && f > 0.0 => Projection::Perspective { focal_px: f },
            Some(_) => bail!("--focal-px must be positive"),
        };
        Ok(SimConfig {
            scene,
            width: w,
            height: h,
            lights: self.lights,
            rig,
            seed: self.seed,
            bits: self.bits,
            noise: !self.no_noise,
            projection,
            mirrors: if self.two_mirrors { 2 } else { 1 },
            signature: self.signature,
        })
    }

    /// The calibration-testing options (`--off-axis`, `--degrade`).
    pub fn extras(&self) -> anyhow::Result<SimExtras> {
        if !(0.0..=0.35).contains(&self.off_axis) {
            bail!("--off-axis must be between 0 and 0.35 of the frame width");
        }
        let degrade = match &self.degrade {
            None => Degrade::default(),
            Some(d) => Degrade::parse(d).with_context(|| {
                format!("--degrade {d:?}: use streaks, bloom, room, secondary, jpeg[=Q] or all, comma-separated")
            })?,
        };
        Ok(SimExtras {
            off_axis: self.off_axis,
            degrade,
        })
    }
}

/// Capture a simulated session into `out` with the real runner; returns the world.
pub fn capture_sim(
    cfg: &SimConfig,
    out: &Path,
    progress: bool,
) -> anyhow::Result<(std::sync::Arc<SimWorld>, capture::CaptureReport)> {
    capture_sim_with(cfg, &SimExtras::default(), out, progress)
}

/// [`capture_sim`] with calibration-testing options (off-axis spheres, degradations).
pub fn capture_sim_with(
    cfg: &SimConfig,
    extras: &SimExtras,
    out: &Path,
    progress: bool,
) -> anyhow::Result<(std::sync::Arc<SimWorld>, capture::CaptureReport)> {
    let world = SimWorld::with_extras(cfg.clone(), extras.clone());
    let mut cam = SimCamera::new(world.clone());
    let mut dome = SimDome::new(world.clone());
    let opts = CaptureOptions {
        name: "sim".into(),
        plan: CapturePlan::all_lights(cfg.lights, BASE_EXPOSURE_US),
        extra: serde_json::Map::new(),
    };
    let rig = Rig {
        camera: &mut cam,
        dome: &mut dome,
        sim_world: Some(&world),
    };
    let mut bar = super::progress::FrameBar::new(progress);
    let report = station::capture(rig, out, &opts, &AtomicBool::new(false), &mut |e| bar.on_frame(e))?;
    drop(bar);
    Ok((world, report))
}

/// Write a DiLiGenT-style folder from the simulator (no dark frame: DiLiGenT frames are
/// already dark-subtracted).
pub fn write_diligent(cfg: &SimConfig, out: &Path) -> anyhow::Result<std::sync::Arc<SimWorld>> {
    let world = SimWorld::new(cfg.clone());
    rgbn::atomic::create_dir(out)?;
    let t = truth::truth(&world);
    let mut names = String::new();
    let mut dirs = String::new();
    let dark = world.render(None, 1.0);
    for (k, l) in t.lights.lights.iter().enumerate() {
        let mut img = world.render(Some(k), 1.0);
        for (s, d) in img.data.iter_mut().zip(&dark.data) {
            *s = s.saturating_sub(*d);
        }
        // Full scale 16-bit, as DiLiGenT stores it.
        let scale = 65535.0 / f64::from(world.sensor.white_level());
        for s in &mut img.data {
            *s = (f64::from(*s) * scale).round().min(65535.0) as u16;
        }
        let name = format!("{:03}.png", k + 1);
        rgbn::stack::image_io::save_png16(&out.join(&name), &img)?;
        names.push_str(&name);
        names.push('\n');
        dirs.push_str(&format!(
            "{:.9} {:.9} {:.9}\n",
            l.direction[0], l.direction[1], l.direction[2]
        ));
    }
    rgbn::atomic::write(&out.join("filenames.txt"), names.as_bytes())?;
    rgbn::atomic::write(&out.join("light_directions.txt"), dirs.as_bytes())?;
    rgbn::atomic::write(
        &out.join("light_intensities.txt"),
        t.lights.to_intensities_txt().as_bytes(),
    )?;
    let r = truth::rgbn(&world);
    rgbn::rgbn::png_out::write_mask_png(&out.join("mask.png"), &r)?;
    rgbn::rgbn::png_out::write_normals_png(&out.join("Normal_gt.png"), &r)?;
    Ok(world)
}

pub fn run(args: &SimArgs, json: bool) -> anyhow::Result<serde_json::Value> {
    let cfg = args.scene.config()?;
    let extras = args.scene.extras()?;
    if args.diligent {
        if extras != SimExtras::default() {
            bail!("--off-axis and --degrade apply to sessions, not to --diligent folders");
        }
        write_diligent(&cfg, &args.out)?;
        return Ok(json!({"out": args.out, "format": "diligent", "lights": cfg.lights}));
    }
    let (_, report) = capture_sim_with(&cfg, &extras, &args.out, !json)?;
    Ok(
        json!({"out": args.out, "format": "session", "frames": report.frames, "truth": args.out.join("truth"), "elapsed_s": report.elapsed_s}),
    )
}
