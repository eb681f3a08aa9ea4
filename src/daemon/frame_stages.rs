//! The per-frame stages between capture and processing.
//!
//! * `store` records each landed frame in the session: its exposure check (clipping,
//!   under-exposure), progress and ETA, and the live frame the console shows. The frame
//!   itself is already on disk and journaled by the capture runner, which must write it
//!   before the next light goes on for a crash to lose nothing.
//! * `preview` folds each frame into the session's [`LivePreview`] (the library's
//!   incremental least squares), with the light direction from the dome file or from the
//!   frame's own mirror-sphere highlight.

use std::collections::HashMap;
use std::sync::Arc;

use crossbeam_channel::{Receiver, Sender};

use super::devices::{PreviewLights, StationCalibration};
use super::live;
use super::preview::LivePreview;
use super::stages::{AliveGuard, FrameMsg, Msg};
use super::state::{Daemon, Job};
use crate::calib::highlight;
use crate::capture::check;
use crate::geom::Vec3;
use crate::stack::{Frame, FrameKind, Stack};

/// Record frames in their sessions and pass them on.
pub fn store(d: &Arc<Daemon>, rx: &Receiver<Msg>, out: &Sender<Msg>) {
    let _alive = AliveGuard::new(&d.stages, "store");
    for msg in rx.iter() {
        if let Msg::Frame(f) = &msg {
            let chk = f
                .check
                .clone()
                .unwrap_or_else(|| check::check_frame(&f.meta.file, f.meta.light_id, &f.image, f.white_level));
            let png = match live::frame_png(&f.image, f.white_level) {
                Ok(p) => Some(p),
                Err(e) => {
                    tracing::warn!("live frame of {}: {e}", f.job.name);
                    None
                }
            };
            d.record_frame(&f.job, f.slot, f.total, chk, png, f.resumed);
        }
        if out.send(msg).is_err() {
            break;
        }
    }
}

/// One session's preview in the making.
struct Building {
    job: Arc<Job>,
    preview: LivePreview,
}

/// The light direction and RGB intensity of a frame, if the station can tell.
fn light_of(lights: &PreviewLights, f: &FrameMsg, p: &LivePreview) -> Result<(Vec3, Vec3), String> {
    match lights {
        PreviewLights::Dome(per_channel) => f
            .meta
            .light_id
            .and_then(|ch| per_channel.get(ch).copied())
            .ok_or_else(|| format!("skipped {}: the dome file has no such channel", f.meta.file)),
        PreviewLights::Mirror { circle, view } => {
            let frame = Frame {
                meta: f.meta.clone(),
                image: p.dark_subtracted(&f.image),
            };
            let stack = Stack::new(vec![frame], f.white_level).map_err(|e| e.to_string())?;
            highlight::locate(&stack, 0, *circle, view)
                .map(|h| (h.direction, [1.0; 3]))
                .map_err(|m| {
                    format!(
                        "skipped {}: no highlight on the mirror sphere ({})",
                        f.meta.file, m.reason
                    )
                })
        }
        PreviewLights::Unavailable(why) => Err(why.clone()),
    }
}

/// Fold frames into live normal previews and pass the end of each capture on.
pub fn preview(d: &Arc<Daemon>, cal: &StationCalibration, rx: &Receiver<Msg>, out: &Sender<Msg>) {
    let _alive = AliveGuard::new(&d.stages, "preview");
    let mut building: HashMap<String, Building> = HashMap::new();
    let fresh = |f: &FrameMsg| Building {
        job: f.job.clone(),
        preview: LivePreview::new(f.image.width, f.image.height, f.white_level, &cal.spheres),
    };
    for msg in rx.iter() {
        match msg {
            Msg::Frame(f) => {
                let b = building.entry(f.job.name.clone()).or_insert_with(|| fresh(&f));
                if !Arc::ptr_eq(&b.job, &f.job) || !b.preview.fits(&f.image) {
                    // A new run of the session (resumed after a cancel): start afresh, as
                    // its landed frames are being re-sent.
                    *b = fresh(&f);
                }
                match f.meta.kind {
                    FrameKind::Dark => b.preview.set_dark(f.image),
                    FrameKind::Light => {
                        let added = light_of(&cal.preview, &f, &b.preview).and_then(|(dir, rgb)| {
                            b.preview
                                .add(&f.image, &f.meta.file, dir, rgb)
                                .map_err(|e| format!("skipped {}: {e}", f.meta.file))
                        });
                        match added {
                            Ok(()) => {
                                let (w, h, rgb) = b.preview.rgb8();
                                let png = live::encode_rgb8(w, h, &rgb).ok();
                                d.set_preview(&f.job, png, b.preview.frames(), None);
                            }
                            Err(note) => d.set_preview(&f.job, None, b.preview.frames(), Some(note)),
                        }
                    }
                    FrameKind::Ambient => {}
                }
            }
            Msg::Captured(job) => {
                building.remove(&job.name);
                if out.send(Msg::Captured(job)).is_err() {
                    break;
                }
            }
        }
    }
}
