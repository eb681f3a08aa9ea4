//! The capture stage: the one thread that owns the camera and the dome.
//!
//! It takes capture jobs from the queue one at a time and runs `capture::run` on the
//! session folder. That function writes each frame atomically and journals it before
//! the next light goes on, and resumes a folder that already holds part of the plan, so
//! this stage adds no crash logic of its own: a restarted daemon simply runs the same job
//! again. Before resuming, the frames already on disk are re-read and sent down the
//! pipeline (marked `resumed`) so the checks and the live preview are whole again.

use std::sync::Arc;
use std::time::Instant;

use crossbeam_channel::{Receiver, Sender};

use super::devices::OwnedDevices;
use super::record::{error_line, Source, State};
use super::stages::{AliveGuard, FrameMsg, Msg};
use super::state::{Daemon, Job};
use crate::capture::CaptureOptions;
use crate::stack::image_io::{self, LoadOptions};
use crate::stack::manifest::CapturePlan;
use crate::stack::session;
use crate::station::{self, Rig};
use crate::{Error, Result};

/// Run capture jobs until the queue closes.
pub fn run(d: &Arc<Daemon>, mut dev: OwnedDevices, jobs: &Receiver<Arc<Job>>, out: &Sender<Msg>) {
    let _alive = AliveGuard::new(&d.stages, "capture");
    for job in jobs.iter() {
        let Source::Capture { plan } = &job.source else {
            continue;
        };
        if !d.begin(&job, State::Capturing) {
            continue;
        }
        let t = Instant::now();
        let busy = d.devices_in_use();
        let result = capture_one(d, &mut dev, &job, plan, out);
        drop(busy);
        match result {
            Ok(()) => {
                d.timing(&job, "capture", t.elapsed().as_secs_f64());
                if out.send(Msg::Captured(job.clone())).is_err() {
                    break;
                }
            }
            Err(Error::Cancelled) => d.cancelled(&job),
            Err(e) => d.fail(&job, error_line("capture", &e)),
        }
    }
}

fn capture_one(
    d: &Daemon,
    dev: &mut OwnedDevices,
    job: &Arc<Job>,
    plan: &CapturePlan,
    out: &Sender<Msg>,
) -> Result<()> {
    let dir = d.capture_dir(&job.name);
    let total = plan.lights.len() + usize::from(plan.dark_frame);
    let white_level = dev.camera.info().white_level;
    let send = |msg: FrameMsg| {
        // A closed pipeline only happens at exit; the frame itself is already safe on disk.
        out.send(Msg::Frame(Box::new(msg))).ok();
    };
    for e in session::read_journal(&dir)? {
        let image = image_io::load(&dir.join(&e.meta.file), LoadOptions::default())?.image;
        send(FrameMsg {
            job: job.clone(),
            slot: e.slot,
            total,
            meta: e.meta,
            image,
            white_level,
            check: None,
            resumed: true,
        });
    }
    let mut extra = serde_json::Map::new();
    extra.insert("daemon_version".into(), env!("CARGO_PKG_VERSION").into());
    if let Some(c) = &dev.camera_settings {
        extra.insert("camera_settings".into(), c.clone());
    }
    let opts = CaptureOptions {
        name: job.name.clone(),
        plan: plan.clone(),
        extra,
    };
    let rig = Rig {
        camera: dev.camera.as_mut(),
        dome: dev.dome.as_mut(),
        sim_world: dev.sim_world.as_deref(),
    };
    station::capture(rig, &dir, &opts, &job.cancel, &mut |ev| {
        send(FrameMsg {
            job: job.clone(),
            slot: ev.slot,
            total: ev.total,
            meta: ev.meta.clone(),
            image: ev.image.clone(),
            white_level,
            check: Some(ev.check.clone()),
            resumed: false,
        })
    })?;
    Ok(())
}
