//! Tests against a real V4L2 camera. They never run by default: build with
//! `--features hardware-tests,v4l` and name the camera in `RGBN_TEST_CAMERA`:
//!
//! ```text
//! RGBN_TEST_CAMERA=/dev/video0 cargo test --features hardware-tests,v4l --test hardware_camera -- --test-threads 1
//! ```
//!
//! Point the camera at a static scene under steady light, neither black nor
//! clipped at the shortest exposure used here (5 ms). One test at a time: a camera
//! can be opened by one process only, and by one test at a time.
#![cfg(all(target_os = "linux", feature = "v4l"))]

use std::path::PathBuf;

use rgbn::camera::convert::PixelFormat;
use rgbn::camera::list::{list_devices, ListOptions};
use rgbn::camera::v4l::{V4lCamera, V4lConfig};
use rgbn::camera::Camera;
use rgbn::clock;

/// The camera under test, or `None` (with a note) when none is configured.
fn camera_path() -> Option<PathBuf> {
    match std::env::var_os("RGBN_TEST_CAMERA") {
        Some(p) => Some(PathBuf::from(p)),
        None => {
            eprintln!("skipped: set RGBN_TEST_CAMERA=/dev/videoN to run the camera tests");
            None
        }
    }
}

fn mean(image: &rgbn::stack::Image16) -> f64 {
    image.data.iter().map(|&v| f64::from(v)).sum::<f64>() / image.data.len() as f64
}

#[test]
#[cfg_attr(
    not(feature = "hardware-tests"),
    ignore = "needs a camera: --features hardware-tests and RGBN_TEST_CAMERA"
)]
fn the_camera_is_listed_as_usable_with_formats_and_controls() {
    let Some(path) = camera_path() else { return };
    let list = list_devices(&ListOptions {
        camera: Some(path.clone()),
        serial_ports: false,
        ..ListOptions::default()
    });
    let entry = &list.cameras[0];
    assert!(entry.usable, "{entry:#?}");
    assert!(
        entry.formats.iter().any(|f| f.supported && !f.sizes.is_empty()),
        "{entry:#?}"
    );
    assert!(!entry.controls.is_empty(), "{entry:#?}");
}

#[test]
#[cfg_attr(
    not(feature = "hardware-tests"),
    ignore = "needs a camera: --features hardware-tests and RGBN_TEST_CAMERA"
)]
fn opening_negotiates_locks_the_controls_and_delivers_a_frame() {
    let Some(path) = camera_path() else { return };
    let mut cam = V4lCamera::open(&path, V4lConfig::default()).unwrap();
    let info = cam.info();
    let settings = cam.settings().clone();
    assert_eq!(
        (info.width, info.height),
        (settings.negotiated.width as usize, settings.negotiated.height as usize)
    );
    // Every automatic loop the camera has is off.
    let c = &settings.controls;
    assert!(c.auto_exposure_mode.is_none_or(|m| m == 1), "{c:?}");
    assert_ne!(c.autogain, Some(true), "{c:?}");
    assert_ne!(c.auto_white_balance, Some(true), "{c:?}");
    assert_ne!(c.autofocus, Some(true), "{c:?}");
    let grab = cam.grab(0).unwrap();
    assert_eq!(grab.image.data.len(), info.width * info.height * info.channels);
}

#[test]
#[cfg_attr(
    not(feature = "hardware-tests"),
    ignore = "needs a camera: --features hardware-tests and RGBN_TEST_CAMERA"
)]
fn every_offered_format_decodes_at_its_negotiated_size() {
    let Some(path) = camera_path() else { return };
    let list = list_devices(&ListOptions {
        camera: Some(path.clone()),
        serial_ports: false,
        controls: false,
        ..ListOptions::default()
    });
    let offered: Vec<PixelFormat> = list.cameras[0]
        .formats
        .iter()
        .filter(|f| f.supported)
        .filter_map(|f| f.fourcc.parse().ok())
        .collect();
    assert!(!offered.is_empty());
    for format in offered {
        let config = V4lConfig {
            formats: vec![format],
            ..V4lConfig::default()
        };
        let mut cam = V4lCamera::open(&path, config).unwrap_or_else(|e| panic!("{format}: {e}"));
        assert_eq!(cam.settings().negotiated.format, format);
        let info = cam.info();
        let grab = cam.grab(0).unwrap_or_else(|e| panic!("{format}: {e}"));
        assert_eq!(
            (grab.image.width, grab.image.height, grab.image.channels),
            (info.width, info.height, format.channels())
        );
    }
}

#[test]
#[cfg_attr(
    not(feature = "hardware-tests"),
    ignore = "needs a camera: --features hardware-tests and RGBN_TEST_CAMERA"
)]
fn frames_start_after_not_before_and_sequences_increase() {
    let Some(path) = camera_path() else { return };
    let mut cam = V4lCamera::open(&path, V4lConfig::default()).unwrap();
    let mut last = None;
    for _ in 0..5 {
        let not_before = clock::now_us() + 100_000;
        let grab = cam.grab(not_before).unwrap();
        assert!(grab.timestamp_us >= not_before, "{} < {not_before}", grab.timestamp_us);
        // The frame was delivered after it was exposed, not from the future.
        assert!(grab.timestamp_us <= clock::now_us());
        if let Some(prev) = last {
            assert!(grab.sequence > prev, "{} after {prev}", grab.sequence);
        }
        last = Some(grab.sequence);
    }
    assert!(
        cam.drops().stale > 0,
        "frames queued during the 100 ms waits must have been dropped"
    );
}

#[test]
#[cfg_attr(
    not(feature = "hardware-tests"),
    ignore = "needs a camera: --features hardware-tests and RGBN_TEST_CAMERA"
)]
fn a_longer_exposure_is_read_back_and_brightens_the_next_frame() {
    let Some(path) = camera_path() else { return };
    let mut cam = V4lCamera::open(&path, V4lConfig::default()).unwrap();
    let short = cam.set_exposure_us(5_000).unwrap();
    let dark = cam.grab(clock::now_us()).unwrap();
    assert_eq!(dark.exposure_us, short);
    let long = cam.set_exposure_us(20_000).unwrap();
    assert!(long > short, "the driver kept {long} µs after asking for 20000 µs");
    let bright = cam.grab(clock::now_us()).unwrap();
    assert_eq!(bright.exposure_us, long);
    let ratio = mean(&bright.image) / mean(&dark.image).max(1.0);
    // 4x the light; allow for clipping and a non-linear sensor, but not for a frame
    // exposed before the change.
    assert!(
        ratio > 1.5,
        "mean went from {} to {} (ratio {ratio:.2})",
        mean(&dark.image),
        mean(&bright.image)
    );
}
