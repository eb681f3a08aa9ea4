//! A camera that plays back recorded frames: a session directory in capture order,
//! or a plain folder of images in natural order.
//!
//! Replaying a recorded session through the capture runner exercises everything
//! after the camera (checks, journal, resume, the daemon's preview) on real data,
//! with no device attached. The recording fixes the frame order, so a replay is only
//! faithful when it is driven with the plan it was recorded with;
//! [`ReplayCamera::upcoming`] tells the caller which light the next frame belongs to,
//! so it can check.

use std::path::{Path, PathBuf};

use super::{Camera, CameraInfo, Grab};
use crate::clock;
use crate::error::DeviceErrorKind;
use crate::stack::image_io::{self, LoadOptions};
use crate::stack::manifest::Manifest;
use crate::stack::session::{read_journal, MANIFEST};
use crate::stack::{FrameKind, FrameMeta};
use crate::{Error, Result};

/// Plays recorded frames, one per grab.
#[derive(Debug)]
pub struct ReplayCamera {
    dir: PathBuf,
    info: CameraInfo,
    frames: Vec<FrameMeta>,
    next: usize,
    /// Start again at the first frame after the last one, instead of failing.
    pub looping: bool,
    /// Frames delivered so far, across loops.
    delivered: u64,
}

impl ReplayCamera {
    /// Open a session directory (`manifest.json`; an interrupted session plays the
    /// frames its journal vouches for) or a folder of images.
    pub fn open(dir: &Path) -> Result<Self> {
        let manifest_path = dir.join(MANIFEST);
        let (info, frames) = if manifest_path.exists() {
            from_session(dir, &Manifest::read(&manifest_path)?)?
        } else {
            from_folder(dir)?
        };
        if frames.is_empty() {
            return Err(Error::Invalid(format!(
                "nothing to replay: no frames in {}",
                dir.display()
            )));
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            info,
            frames,
            next: 0,
            looping: false,
            delivered: 0,
        })
    }

    /// The recorded metadata of the frame the next grab returns, `None` when the
    /// replay is exhausted.
    pub fn upcoming(&self) -> Option<&FrameMeta> {
        self.frames.get(self.next)
    }

    /// Every frame, in playing order.
    pub fn frames(&self) -> &[FrameMeta] {
        &self.frames
    }
}

fn from_session(dir: &Path, manifest: &Manifest) -> Result<(CameraInfo, Vec<FrameMeta>)> {
    let frames = if manifest.complete {
        manifest.frames.clone()
    } else {
        read_journal(dir)?.into_iter().map(|e| e.meta).collect()
    };
    let info = CameraInfo {
        backend: "replay".into(),
        name: format!("replay of {} ({})", manifest.camera.name, dir.display()),
        width: manifest.width,
        height: manifest.height,
        channels: manifest.channels,
        white_level: manifest.white_level,
        focal_px: manifest.focal_px,
    };
    Ok((info, frames))
}

/// Images in natural order, masks left out; the first image fixes the size.
fn from_folder(dir: &Path) -> Result<(CameraInfo, Vec<FrameMeta>)> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io("cannot list the replay folder", dir, e))?;
    let mut names: Vec<String> = entries
        .flatten()
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| image_io::is_image_name(n) && !n.to_ascii_lowercase().contains("mask"))
        .collect();
    names.sort_by(|a, b| image_io::natural_cmp(a, b));
    let Some(first) = names.first() else {
        return Err(Error::Invalid(format!(
            "nothing to replay: {} has neither a manifest.json nor images",
            dir.display()
        )));
    };
    let probe = image_io::load(&dir.join(first), LoadOptions::default())?;
    let info = CameraInfo {
        backend: "replay".into(),
        name: format!("replay of {}", dir.display()),
        width: probe.image.width,
        height: probe.image.height,
        channels: probe.image.channels,
        white_level: probe.white_level,
        focal_px: None,
    };
    let frames = names
        .into_iter()
        .enumerate()
        .map(|(k, file)| FrameMeta {
            file,
            kind: FrameKind::Light,
            light_id: Some(k),
            exposure_us: 0,
            timestamp_us: 0,
        })
        .collect();
    Ok((info, frames))
}

impl Camera for ReplayCamera {
    fn info(&self) -> CameraInfo {
        self.info.clone()
    }

    /// A recording cannot change its exposure: the answer is the exposure the
    /// next frame was recorded with (0 when unknown, as for a plain folder).
    fn set_exposure_us(&mut self, exposure_us: u32) -> Result<u32> {
        let recorded = self.upcoming().map_or(0, |m| m.exposure_us);
        if recorded != exposure_us {
            tracing::debug!("replay: asked for {exposure_us} µs, the recording has {recorded} µs");
        }
        Ok(recorded)
    }

    fn grab(&mut self, not_before_us: u64) -> Result<Grab> {
        if self.next >= self.frames.len() {
            if !self.looping {
                return Err(Error::device(
                    DeviceErrorKind::Disconnected,
                    format!(
                        "the replay is over after {} frames: {}",
                        self.frames.len(),
                        self.dir.display()
                    ),
                ));
            }
            self.next = 0;
        }
        let meta = &self.frames[self.next];
        let path = self.dir.join(&meta.file);
        let loaded = image_io::load(&path, LoadOptions::default())?;
        let image = loaded.image;
        if (image.width, image.height) != (self.info.width, self.info.height) {
            return Err(Error::device(
                DeviceErrorKind::Protocol,
                format!(
                    "recorded frame is {}x{} but the replay is {}x{}: {}",
                    image.width,
                    image.height,
                    self.info.width,
                    self.info.height,
                    path.display()
                ),
            ));
        }
        let exposure_us = meta.exposure_us;
        self.next += 1;
        self.delivered += 1;
        Ok(Grab {
            image,
            sequence: self.delivered - 1,
            timestamp_us: clock::now_us().max(not_before_us),
            exposure_us,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stack::session::{light_file_name, SessionWriter};
    use crate::stack::Image16;

    fn image(width: usize, height: usize, value: u16) -> Image16 {
        let mut img = Image16::new(width, height, 1);
        img.data.fill(value);
        img
    }

    fn manifest(complete: bool) -> Manifest {
        serde_json::from_value(serde_json::json!({
            "schema_version": crate::stack::manifest::SCHEMA_VERSION,
            "name": "bench",
            "created_unix_s": 0,
            "camera": {"backend": "v4l", "name": "UVC cam", "width": 4, "height": 3, "channels": 1,
                       "white_level": 4095, "focal_px": null},
            "dome": {"backend": "sim", "name": "d", "channels": 2, "firmware": null, "protocol_version": null},
            "plan": {"lights": [1, 0], "exposure_us": 5000, "level": 65535, "dark_frame": true, "retries": 1},
            "width": 4, "height": 3, "channels": 1, "white_level": 4095, "focal_px": null,
            "complete": complete, "frames": []
        }))
        .unwrap()
    }

    fn meta(file: &str, kind: FrameKind, light_id: Option<usize>, exposure_us: u32) -> FrameMeta {
        FrameMeta {
            file: file.into(),
            kind,
            light_id,
            exposure_us,
            timestamp_us: 0,
        }
    }

    /// A session with a dark frame and two lights, each frame a distinct flat value.
    fn record(dir: &Path, finish: bool) {
        let mut w = SessionWriter::open(dir, &manifest(false)).unwrap();
        w.add_frame(0, meta("dark.png", FrameKind::Dark, None, 5000), &image(4, 3, 7))
            .unwrap();
        w.add_frame(
            1,
            meta(&light_file_name(0), FrameKind::Light, Some(1), 5000),
            &image(4, 3, 100),
        )
        .unwrap();
        w.add_frame(
            2,
            meta(&light_file_name(1), FrameKind::Light, Some(0), 6000),
            &image(4, 3, 200),
        )
        .unwrap();
        if finish {
            w.finish().unwrap();
        }
    }

    #[test]
    fn a_session_plays_in_capture_order_then_ends() {
        let d = tempfile::tempdir().unwrap();
        record(d.path(), true);
        let mut cam = ReplayCamera::open(d.path()).unwrap();
        let info = cam.info();
        assert_eq!(
            (info.backend.as_str(), info.width, info.height, info.white_level),
            ("replay", 4, 3, 4095)
        );
        assert!(info.name.contains("UVC cam"));
        let mut seen = Vec::new();
        for _ in 0..3 {
            let upcoming = cam.upcoming().unwrap().clone();
            let exposure = cam.set_exposure_us(5000).unwrap();
            let g = cam.grab(0).unwrap();
            assert_eq!(g.exposure_us, upcoming.exposure_us);
            assert_eq!(exposure, upcoming.exposure_us);
            seen.push((upcoming.light_id, g.image.data[0], g.sequence));
        }
        assert_eq!(seen, vec![(None, 7, 0), (Some(1), 100, 1), (Some(0), 200, 2)]);
        let err = cam.grab(0).unwrap_err();
        assert_eq!(err.device_kind(), Some(DeviceErrorKind::Disconnected));
        assert!(err.to_string().contains("after 3 frames"), "{err}");
    }

    #[test]
    fn timestamps_honour_not_before_and_looping_restarts() {
        let d = tempfile::tempdir().unwrap();
        record(d.path(), true);
        let mut cam = ReplayCamera::open(d.path()).unwrap();
        cam.looping = true;
        let later = clock::now_us() + 10_000_000;
        assert!(cam.grab(later).unwrap().timestamp_us >= later);
        cam.grab(0).unwrap();
        cam.grab(0).unwrap();
        let again = cam.grab(0).unwrap();
        assert_eq!((again.image.data[0], again.sequence), (7, 3));
    }

    #[test]
    fn an_interrupted_session_plays_what_its_journal_vouches_for() {
        let d = tempfile::tempdir().unwrap();
        record(d.path(), false);
        // The last frame's file is damaged after the journal recorded it.
        std::fs::write(d.path().join(light_file_name(1)), b"torn").unwrap();
        let cam = ReplayCamera::open(d.path()).unwrap();
        let files: Vec<&str> = cam.frames().iter().map(|m| m.file.as_str()).collect();
        assert_eq!(files, vec!["dark.png", "001.png"]);
    }

    #[test]
    fn a_folder_of_images_plays_in_natural_order_without_masks() {
        let d = tempfile::tempdir().unwrap();
        for (name, v) in [
            ("img10.png", 10u16),
            ("img9.png", 9),
            ("img1.png", 1),
            ("mask.png", 65535),
        ] {
            image_io::save_png16(&d.path().join(name), &image(2, 2, v)).unwrap();
        }
        let mut cam = ReplayCamera::open(d.path()).unwrap();
        assert_eq!(cam.info().white_level, u16::MAX);
        let values: Vec<u16> = (0..3).map(|_| cam.grab(0).unwrap().image.data[0]).collect();
        assert_eq!(values, vec![1, 9, 10]);
        assert!(cam.grab(0).is_err());
    }

    #[test]
    fn a_frame_of_another_size_is_a_protocol_error() {
        let d = tempfile::tempdir().unwrap();
        image_io::save_png16(&d.path().join("a.png"), &image(2, 2, 1)).unwrap();
        image_io::save_png16(&d.path().join("b.png"), &image(3, 2, 1)).unwrap();
        let mut cam = ReplayCamera::open(d.path()).unwrap();
        cam.grab(0).unwrap();
        let err = cam.grab(0).unwrap_err();
        assert_eq!(err.device_kind(), Some(DeviceErrorKind::Protocol));
        assert!(
            err.to_string().contains("3x2") && err.to_string().ends_with("b.png"),
            "{err}"
        );
    }

    #[test]
    fn an_empty_folder_is_refused_clearly() {
        let d = tempfile::tempdir().unwrap();
        let err = ReplayCamera::open(d.path()).unwrap_err();
        assert!(err.to_string().contains("nothing to replay"), "{err}");
    }
}
