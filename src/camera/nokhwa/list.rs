//! Listing the cameras nokhwa sees, for `rgbn devices`.

use ::nokhwa::utils::{FrameFormat, RequestedFormat, RequestedFormatType};

use super::{device_error, integer, pixel_format};
use crate::camera::list::{CameraEntry, ControlEntry, FormatEntry, SizeEntry};

/// Every camera nokhwa can see, with the formats and controls it reports. Listing
/// opens each camera (nokhwa enumerates formats only on an open device).
pub fn list() -> std::result::Result<Vec<CameraEntry>, String> {
    let cameras = ::nokhwa::query(::nokhwa::utils::ApiBackend::Auto)
        .map_err(|e| format!("nokhwa cannot enumerate cameras: {e}"))?;
    Ok(cameras.iter().map(describe).collect())
}

fn describe(info: &::nokhwa::utils::CameraInfo) -> CameraEntry {
    let mut entry = CameraEntry {
        backend: "nokhwa".into(),
        spec: format!("nokhwa:{}", info.index()),
        name: info.human_name(),
        driver: Some(info.description().to_string()).filter(|d| !d.is_empty()),
        bus: Some(info.misc()).filter(|m| !m.is_empty()),
        ..CameraEntry::default()
    };
    let all = [
        FrameFormat::YUYV,
        FrameFormat::MJPEG,
        FrameFormat::GRAY,
        FrameFormat::RAWRGB,
        FrameFormat::NV12,
        FrameFormat::RAWBGR,
    ];
    let mut camera = match ::nokhwa::Camera::new(
        info.index().clone(),
        RequestedFormat::with_formats(RequestedFormatType::None, &all),
    ) {
        Ok(c) => c,
        Err(e) => {
            entry.problems.push(device_error("open the camera", &e).to_string());
            return entry;
        }
    };
    match camera.compatible_camera_formats() {
        Ok(mut formats) => {
            formats.sort();
            for f in formats {
                let fourcc = f.format().to_string();
                let at = match entry.formats.iter().position(|e| e.fourcc == fourcc) {
                    Some(at) => at,
                    None => {
                        entry.formats.push(FormatEntry {
                            fourcc: fourcc.clone(),
                            description: String::new(),
                            supported: pixel_format(f.format()).is_some(),
                            sizes: Vec::new(),
                        });
                        entry.formats.len() - 1
                    }
                };
                let sizes = &mut entry.formats[at].sizes;
                let rate = f64::from(f.frame_rate());
                let same = sizes.iter_mut().find(|s| matches!(s, SizeEntry::Discrete { width, height, .. } if (*width, *height) == (f.width(), f.height())));
                match same {
                    Some(SizeEntry::Discrete { fps, .. }) => fps.push(rate),
                    _ => sizes.push(SizeEntry::Discrete {
                        width: f.width(),
                        height: f.height(),
                        fps: vec![rate],
                    }),
                }
            }
            for format in &mut entry.formats {
                for size in &mut format.sizes {
                    if let SizeEntry::Discrete { fps, .. } = size {
                        fps.sort_by(|a, b| b.total_cmp(a));
                        fps.dedup();
                    }
                }
            }
        }
        Err(e) => entry.problems.push(device_error("list formats", &e).to_string()),
    }
    match camera.camera_controls() {
        Ok(controls) => {
            entry.controls = controls
                .iter()
                .map(|c| ControlEntry {
                    name: c.name().to_string(),
                    kind: format!("{:?}", c.control()).to_ascii_lowercase(),
                    value: integer(&c.value()),
                    flags: c.flag().iter().map(|f| f.to_string().to_ascii_lowercase()).collect(),
                    ..ControlEntry::default()
                })
                .collect();
        }
        Err(e) => entry.problems.push(device_error("list controls", &e).to_string()),
    }
    entry.usable = entry.formats.iter().any(|f| f.supported);
    entry
}
