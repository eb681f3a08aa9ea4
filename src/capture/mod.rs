//! The capture runner: dark frame first, then for each light: light on, wait for it to
//! settle, grab a frame exposed after that, check it, write it, journal it, light off.
//! Failed grabs are retried with backoff. A session directory that already holds part of
//! this plan is resumed: only the frames the journal does not vouch for are taken.

pub mod check;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;

pub use check::FrameCheck;

use crate::camera::Camera;
use crate::clock;
use crate::dome::Dome;
use crate::stack::manifest::{CapturePlan, Manifest, SCHEMA_VERSION};
use crate::stack::session::{light_file_name, SessionWriter};
use crate::stack::{FrameKind, FrameMeta, Image16};
use crate::{Error, Result};

/// What the caller wants beyond the plan.
#[derive(Debug, Clone)]
pub struct CaptureOptions {
    pub name: String,
    pub plan: CapturePlan,
    /// Facts to record in the manifest (`extra`).
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// One landed frame, handed to the caller (the daemon's preview, the CLI's log).
#[derive(Debug)]
pub struct FrameEvent<'a> {
    pub slot: usize,
    pub total: usize,
    /// Frames in the session now, this one and those of an earlier run included.
    pub landed: usize,
    pub meta: &'a FrameMeta,
    pub image: &'a Image16,
    pub check: &'a FrameCheck,
}

/// The outcome of a capture.
#[derive(Debug, Clone, Serialize)]
pub struct CaptureReport {
    pub dir: PathBuf,
    pub frames: usize,
    /// Frames already on disk when this run started (a resume).
    pub resumed: usize,
    pub retries: u32,
    pub checks: Vec<FrameCheck>,
    pub elapsed_s: f64,
}

fn grab_with_retries(
    camera: &mut dyn Camera,
    not_before_us: u64,
    retries: u32,
    retried: &mut u32,
) -> Result<crate::camera::Grab> {
    let mut attempt = 0;
    loop {
        match camera.grab(not_before_us) {
            Ok(g) => return Ok(g),
            Err(e) if attempt < retries => {
                attempt += 1;
                *retried += 1;
                tracing::warn!("grab failed ({e}); retry {attempt} of {retries}");
                std::thread::sleep(Duration::from_millis(20 << attempt.min(5)));
            }
            Err(e) => return Err(e),
        }
    }
}

/// Light the frame `planned` names (or none, for the dark frame), let it settle and grab,
/// re-taking the frame when the dome reset during the exposure. Every retry is counted
/// in `retries`.
fn take_frame(
    camera: &mut dyn Camera,
    dome: &mut dyn Dome,
    planned: &FrameMeta,
    plan: &CapturePlan,
    retries: &mut u32,
) -> Result<crate::camera::Grab> {
    let mut retakes = 0;
    loop {
        match planned.light_id {
            None => dome.all_off()?,
            Some(ch) => dome.light_on(ch, plan.level)?,
        }
        let settle = dome.settle_us();
        if settle > 0 {
            std::thread::sleep(Duration::from_micros(u64::from(settle)));
        }
        let not_before = clock::now_us();
        let grab = grab_with_retries(camera, not_before, plan.retries, retries)?;
        // A controller reset during the exposure means the light may have gone out
        // mid-frame: switch it on again and re-take the frame.
        if dome.confirm()? {
            return Ok(grab);
        }
        retakes += 1;
        *retries += 1;
        tracing::warn!(
            "{}: the dome reset during the exposure; re-taking the frame",
            planned.file
        );
        if retakes > plan.retries {
            return Err(Error::device(
                crate::error::DeviceErrorKind::Protocol,
                format!("{}: the dome kept resetting during the exposure", planned.file),
            ));
        }
    }
}

fn slot_meta(plan: &CapturePlan, slot: usize, exposure_us: u32, timestamp_us: u64) -> FrameMeta {
    let light_slot = if plan.dark_frame {
        slot.checked_sub(1)
    } else {
        Some(slot)
    };
    match light_slot {
        None => FrameMeta {
            file: "dark.png".into(),
            kind: FrameKind::Dark,
            light_id: None,
            exposure_us,
            timestamp_us,
        },
        Some(k) => FrameMeta {
            file: light_file_name(k),
            kind: FrameKind::Light,
            light_id: Some(plan.lights[k]),
            exposure_us,
            timestamp_us,
        },
    }
}

/// Run (or resume) a capture into `dir`. `on_frame` sees every landed frame; `cancel`
/// stops the session between frames, leaving it resumable.
pub fn run(
    camera: &mut dyn Camera,
    dome: &mut dyn Dome,
    dir: &Path,
    opts: &CaptureOptions,
    cancel: &AtomicBool,
    on_frame: &mut dyn FnMut(&FrameEvent<'_>),
) -> Result<CaptureReport> {
    let started = Instant::now();
    let cam = camera.info();
    let dome_info = dome.info();
    if let Some(&bad) = opts.plan.lights.iter().find(|&&l| l >= dome_info.channels) {
        return Err(Error::Invalid(format!(
            "the plan asks for light {bad} but the dome has {} channels",
            dome_info.channels
        )));
    }
    if opts.plan.lights.is_empty() {
        return Err(Error::Invalid("the plan has no lights".into()));
    }
    let exposure_us = camera.set_exposure_us(opts.plan.exposure_us)?;
    if exposure_us != opts.plan.exposure_us {
        tracing::warn!(
            "the camera clamped exposure {} µs to {exposure_us} µs",
            opts.plan.exposure_us
        );
    }
    let mut extra = opts.extra.clone();
    extra.insert("exposure_us_actual".into(), exposure_us.into());
    let manifest = Manifest {
        schema_version: SCHEMA_VERSION,
        name: opts.name.clone(),
        created_unix_s: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0),
        camera: cam.clone(),
        dome: dome_info,
        plan: opts.plan.clone(),
        width: cam.width,
        height: cam.height,
        channels: cam.channels,
        white_level: cam.white_level,
        focal_px: cam.focal_px,
        complete: false,
        frames: Vec::new(),
        extra,
    };
    let mut writer = SessionWriter::open(dir, &manifest)?;
    let total = opts.plan.lights.len() + usize::from(opts.plan.dark_frame);
    let resumed = writer.entries().len();
    let mut retries = 0;
    let mut checks = Vec::new();
    let result = (|| {
        for slot in 0..total {
            if writer.has_slot(slot) {
                continue;
            }
            if cancel.load(Ordering::Relaxed) {
                return Err(Error::Cancelled);
            }
            let planned = slot_meta(&opts.plan, slot, exposure_us, 0);
            let grab = take_frame(camera, dome, &planned, &opts.plan, &mut retries)?;
            if grab.image.width != cam.width || grab.image.height != cam.height {
                return Err(Error::device(
                    crate::error::DeviceErrorKind::Protocol,
                    format!(
                        "camera delivered {}x{}, expected {}x{}",
                        grab.image.width, grab.image.height, cam.width, cam.height
                    ),
                ));
            }
            let meta = slot_meta(&opts.plan, slot, grab.exposure_us, grab.timestamp_us);
            let chk = check::check_frame(&meta.file, meta.light_id, &grab.image, cam.white_level);
            for w in &chk.warnings {
                tracing::warn!("{}: {w}", meta.file);
            }
            writer.add_frame(slot, meta.clone(), &grab.image)?;
            dome.all_off()?;
            on_frame(&FrameEvent {
                slot,
                total,
                landed: writer.entries().len(),
                meta: &meta,
                image: &grab.image,
                check: &chk,
            });
            checks.push(chk);
        }
        Ok(())
    })();
    // Whatever happened, leave the lights off.
    let off = dome.all_off();
    result?;
    off?;
    writer.finish()?;
    Ok(CaptureReport {
        dir: dir.to_path_buf(),
        frames: total,
        resumed,
        retries,
        checks,
        elapsed_s: started.elapsed().as_secs_f64(),
    })
}
