//! What a V4L2 node offers: capabilities, formats, frame sizes and rates, controls.
//!
//! Used both to list devices for the operator and to negotiate when opening one.
//! The `v4l` crate (0.14) panics on a few driver answers it does not model (control
//! types newer than it, such as the rectangle controls recent uvcvideo exposes), so
//! each query runs under [`guarded`] and a panic becomes a reported problem instead
//! of taking the station down.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use v4l::capability::Flags as CapFlags;
use v4l::control::{Description, Flags as CtrlFlags, MenuItem, Type as CtrlType, Value};
use v4l::format::description::Flags as FmtFlags;
use v4l::frameinterval::FrameIntervalEnum;
use v4l::framesize::FrameSizeEnum;
use v4l::video::Capture;
use v4l::{Device, FourCC};

use super::controls::ControlRange;
use super::errors::device_error;
use super::negotiate::{Offer, SizeRange};
use crate::camera::convert::PixelFormat;
use crate::camera::list::{CameraEntry, ControlEntry, FormatEntry, MenuEntry, SizeEntry};
use crate::error::DeviceErrorKind;
use crate::{Error, Result};

/// Run a query of the `v4l` crate, turning a panic inside it into an error.
pub fn guarded<T>(what: &str, path: &Path, query: impl FnOnce() -> std::io::Result<T>) -> Result<T> {
    match catch_unwind(AssertUnwindSafe(query)) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(device_error(what, path, &e)),
        Err(panic) => {
            let why = panic
                .downcast_ref::<&str>()
                .map(ToString::to_string)
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            Err(Error::device(
                DeviceErrorKind::Protocol,
                format!(
                    "{what}: the driver gave an answer the v4l crate cannot parse ({why}): {}",
                    path.display()
                ),
            ))
        }
    }
}

/// The video nodes in `/dev`, sorted.
pub fn video_nodes() -> Vec<PathBuf> {
    let mut nodes: Vec<PathBuf> = std::fs::read_dir("/dev")
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("video") && n[5..].chars().all(|c| c.is_ascii_digit()) && n.len() > 5)
        })
        .collect();
    nodes.sort();
    nodes
}

/// Every video node (or just `only`), described. Never fails: problems are
/// recorded on the entry.
pub fn cameras(only: Option<&Path>, with_controls: bool) -> Vec<CameraEntry> {
    let nodes = match only {
        Some(p) => vec![p.to_path_buf()],
        None => video_nodes(),
    };
    nodes.iter().map(|p| describe(p, with_controls)).collect()
}

fn describe(path: &Path, with_controls: bool) -> CameraEntry {
    let mut entry = CameraEntry {
        backend: "v4l".into(),
        spec: format!("v4l:{}", path.display()),
        name: sysfs_name(path).unwrap_or_else(|| path.display().to_string()),
        ..CameraEntry::default()
    };
    let dev = match Device::with_path(path) {
        Ok(d) => d,
        Err(e) => {
            entry.problems.push(device_error("open", path, &e).to_string());
            return entry;
        }
    };
    let capture = match guarded("query capabilities", path, || dev.query_caps()) {
        Ok(caps) => {
            entry.name = caps.card.clone();
            entry.driver = Some(caps.driver.clone());
            entry.bus = Some(caps.bus.clone());
            let problem = capture_problem(caps.capabilities);
            if let Some(p) = &problem {
                entry.problems.push(p.clone());
            }
            problem.is_none()
        }
        Err(e) => {
            entry.problems.push(e.to_string());
            false
        }
    };
    match formats(&dev, path) {
        Ok(formats) => entry.formats = formats,
        Err(e) => entry.problems.push(e.to_string()),
    }
    entry.usable = capture && entry.formats.iter().any(|f| f.supported);
    if capture && !entry.usable {
        entry
            .problems
            .push("offers no format the station decodes (YUYV, MJPG, GREY, Y16, RGB3)".into());
    }
    if with_controls {
        match guarded("query controls", path, || dev.query_controls()) {
            Ok(descs) => entry.controls = descs.iter().map(|d| control_entry(&dev, d)).collect(),
            Err(e) => entry.problems.push(e.to_string()),
        }
    }
    entry
}

/// Why a node cannot be streamed from, if it cannot.
pub fn capture_problem(caps: CapFlags) -> Option<String> {
    if !caps.contains(CapFlags::VIDEO_CAPTURE) {
        if caps.contains(CapFlags::VIDEO_CAPTURE_MPLANE) {
            return Some(
                "a multi-planar capture device (libcamera-class sensor): the v4l crate supports single-planar capture only"
                    .into(),
            );
        }
        return Some("not a video capture node (metadata, output or codec node)".into());
    }
    if !caps.contains(CapFlags::STREAMING) {
        return Some("the driver does not support streaming I/O".into());
    }
    None
}

fn sysfs_name(path: &Path) -> Option<String> {
    let node = path.file_name()?.to_str()?;
    let name = std::fs::read_to_string(format!("/sys/class/video4linux/{node}/name")).ok()?;
    Some(name.trim().to_string())
}

fn fourcc_text(fourcc: FourCC) -> String {
    String::from_utf8_lossy(&fourcc.repr).trim_end().to_string()
}

fn formats(dev: &Device, path: &Path) -> Result<Vec<FormatEntry>> {
    let descs = guarded("enumerate formats", path, || dev.enum_formats())?;
    let mut out = Vec::new();
    for d in descs {
        let supported = PixelFormat::from_fourcc(&d.fourcc.repr).is_some() && !d.flags.contains(FmtFlags::EMULATED);
        let sizes = guarded("enumerate frame sizes", path, || dev.enum_framesizes(d.fourcc)).unwrap_or_default();
        let sizes = sizes
            .into_iter()
            .map(|s| match s.size {
                FrameSizeEnum::Discrete(size) => SizeEntry::Discrete {
                    width: size.width,
                    height: size.height,
                    fps: frame_rates(dev, path, d.fourcc, size.width, size.height),
                },
                FrameSizeEnum::Stepwise(s) => SizeEntry::Stepwise {
                    min_width: s.min_width,
                    max_width: s.max_width,
                    step_width: s.step_width,
                    min_height: s.min_height,
                    max_height: s.max_height,
                    step_height: s.step_height,
                },
            })
            .collect();
        out.push(FormatEntry {
            fourcc: fourcc_text(d.fourcc),
            description: d.description.clone(),
            supported,
            sizes,
        });
    }
    Ok(out)
}

fn frame_rates(dev: &Device, path: &Path, fourcc: FourCC, width: u32, height: u32) -> Vec<f64> {
    let intervals = guarded("enumerate frame intervals", path, || {
        dev.enum_frameintervals(fourcc, width, height)
    })
    .unwrap_or_default();
    let mut fps: Vec<f64> = intervals
        .into_iter()
        .filter_map(|i| match i.interval {
            FrameIntervalEnum::Discrete(f) if f.numerator > 0 => {
                Some(f64::from(f.denominator) / f64::from(f.numerator))
            }
            // A continuous range: report its fastest end.
            FrameIntervalEnum::Stepwise(s) if s.min.numerator > 0 => {
                Some(f64::from(s.min.denominator) / f64::from(s.min.numerator))
            }
            _ => None,
        })
        .collect();
    fps.sort_by(|a, b| b.total_cmp(a));
    fps.dedup();
    fps
}

/// The formats a device offers that the station can decode, with their sizes.
pub fn offers(dev: &Device, path: &Path) -> Result<Vec<Offer>> {
    let descs = guarded("enumerate formats", path, || dev.enum_formats())?;
    let mut out = Vec::new();
    for d in descs {
        let Some(format) = PixelFormat::from_fourcc(&d.fourcc.repr) else {
            continue;
        };
        if d.flags.contains(FmtFlags::EMULATED) {
            continue;
        }
        let sizes = guarded("enumerate frame sizes", path, || dev.enum_framesizes(d.fourcc))
            .unwrap_or_default()
            .into_iter()
            .map(|s| match s.size {
                FrameSizeEnum::Discrete(d) => SizeRange::discrete(d.width, d.height),
                FrameSizeEnum::Stepwise(s) => SizeRange {
                    min_width: s.min_width,
                    max_width: s.max_width,
                    step_width: s.step_width,
                    min_height: s.min_height,
                    max_height: s.max_height,
                    step_height: s.step_height,
                },
            })
            .collect();
        out.push(Offer { format, sizes });
    }
    Ok(out)
}

/// The device's controls as ranges for locking.
pub fn control_ranges(dev: &Device, path: &Path) -> Result<Vec<ControlRange>> {
    let descs = match guarded("query controls", path, || dev.query_controls()) {
        Ok(d) => d,
        // A device without any control answers the first query with EINVAL.
        Err(e) if e.device_kind() == Some(DeviceErrorKind::Refused) => Vec::new(),
        Err(e) => return Err(e),
    };
    Ok(descs
        .iter()
        .filter(|d| {
            matches!(
                d.typ,
                CtrlType::Integer | CtrlType::Boolean | CtrlType::Menu | CtrlType::Integer64
            )
        })
        .map(|d| ControlRange {
            id: d.id,
            name: d.name.clone(),
            minimum: d.minimum,
            maximum: d.maximum,
            step: d.step,
            default: d.default,
            menu: d.items.as_ref().map(|items| items.iter().map(|(i, _)| *i).collect()),
            disabled: d.flags.contains(CtrlFlags::DISABLED),
            read_only: d.flags.contains(CtrlFlags::READ_ONLY),
        })
        .collect())
}

/// A control's value as an integer (booleans as 0/1).
pub fn control_value(dev: &Device, id: u32) -> std::io::Result<i64> {
    match dev.control(id)?.value {
        Value::Integer(v) => Ok(v),
        Value::Boolean(b) => Ok(i64::from(b)),
        other => Err(std::io::Error::other(format!(
            "control {id:#x} has a non-integer value {other:?}"
        ))),
    }
}

fn control_entry(dev: &Device, d: &Description) -> ControlEntry {
    let readable = matches!(
        d.typ,
        CtrlType::Integer | CtrlType::Boolean | CtrlType::Menu | CtrlType::Integer64
    ) && !d.flags.contains(CtrlFlags::WRITE_ONLY)
        && !d.flags.contains(CtrlFlags::DISABLED);
    let flag_names = [
        (CtrlFlags::DISABLED, "disabled"),
        (CtrlFlags::GRABBED, "grabbed"),
        (CtrlFlags::READ_ONLY, "read-only"),
        (CtrlFlags::INACTIVE, "inactive"),
        (CtrlFlags::WRITE_ONLY, "write-only"),
        (CtrlFlags::VOLATILE, "volatile"),
    ];
    ControlEntry {
        id: d.id,
        name: d.name.clone(),
        kind: format!("{:?}", d.typ).to_ascii_lowercase(),
        minimum: d.minimum,
        maximum: d.maximum,
        step: d.step,
        default: d.default,
        value: if readable { control_value(dev, d.id).ok() } else { None },
        menu: d
            .items
            .iter()
            .flatten()
            .map(|(index, item)| MenuEntry {
                index: *index,
                label: match item {
                    MenuItem::Name(n) => n.clone(),
                    MenuItem::Value(v) => v.to_string(),
                },
            })
            .collect(),
        flags: flag_names
            .iter()
            .filter(|(f, _)| d.flags.contains(*f))
            .map(|(_, n)| (*n).to_string())
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capture_problems_explain_unusable_nodes() {
        let webcam = CapFlags::VIDEO_CAPTURE | CapFlags::STREAMING | CapFlags::DEVICE_CAPS;
        assert_eq!(capture_problem(webcam), None);
        let mplane = CapFlags::VIDEO_CAPTURE_MPLANE | CapFlags::STREAMING;
        assert!(capture_problem(mplane).unwrap().contains("multi-planar"));
        assert!(capture_problem(CapFlags::META_CAPTURE | CapFlags::STREAMING)
            .unwrap()
            .contains("metadata"));
        assert!(capture_problem(CapFlags::VIDEO_CAPTURE | CapFlags::READ_WRITE)
            .unwrap()
            .contains("streaming"));
    }

    #[test]
    fn a_panic_inside_a_query_becomes_a_protocol_error() {
        let err = guarded::<()>("query controls", Path::new("/dev/video7"), || {
            panic!("Invalid control type")
        })
        .unwrap_err();
        assert_eq!(err.device_kind(), Some(DeviceErrorKind::Protocol));
        let msg = err.to_string();
        assert!(
            msg.contains("Invalid control type") && msg.ends_with("/dev/video7"),
            "{msg}"
        );
    }

    #[test]
    fn a_missing_node_is_described_with_its_problem() {
        let got = cameras(Some(Path::new("/nonexistent/video0")), true);
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].spec, "v4l:/nonexistent/video0");
        assert!(!got[0].usable);
        assert!(got[0].problems[0].contains("Disconnected"), "{:?}", got[0].problems);
    }
}
