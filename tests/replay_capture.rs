//! A recorded session replayed through the capture runner as a camera gives back
//! exactly the frames that were recorded, each in its light's slot.

use std::path::Path;
use std::sync::atomic::AtomicBool;

use rgbn::camera::replay::ReplayCamera;
use rgbn::camera::Camera;
use rgbn::capture::{self, CaptureOptions};
use rgbn::sim::camera::{SimCamera, BASE_EXPOSURE_US};
use rgbn::sim::dome::SimDome;
use rgbn::sim::{SimConfig, SimWorld};
use rgbn::stack::manifest::{CapturePlan, Manifest};

fn config() -> SimConfig {
    SimConfig {
        width: 64,
        height: 48,
        lights: 6,
        signature: true,
        ..Default::default()
    }
}

fn opts(cfg: &SimConfig) -> CaptureOptions {
    CaptureOptions {
        name: "replay".into(),
        plan: CapturePlan::all_lights(cfg.lights, BASE_EXPOSURE_US),
        extra: Default::default(),
    }
}

fn record(cfg: &SimConfig, camera: &mut dyn Camera, dir: &Path) {
    let world = SimWorld::new(cfg.clone());
    capture::run(
        camera,
        &mut SimDome::new(world),
        dir,
        &opts(cfg),
        &AtomicBool::new(false),
        &mut |_| {},
    )
    .unwrap();
}

#[test]
fn a_replayed_session_captures_to_the_same_frames() {
    let cfg = config();
    let base = tempfile::tempdir().unwrap();
    let original = base.path().join("original");
    record(&cfg, &mut SimCamera::new(SimWorld::new(cfg.clone())), &original);

    let mut replay = ReplayCamera::open(&original).unwrap();
    assert_eq!(replay.frames().len(), cfg.lights + 1, "dark frame plus one per light");
    let copy = base.path().join("copy");
    record(&cfg, &mut replay, &copy);
    assert!(replay.upcoming().is_none(), "every recorded frame was used once");

    let a = Manifest::read(&original.join("manifest.json")).unwrap();
    let b = Manifest::read(&copy.join("manifest.json")).unwrap();
    assert_eq!(b.camera.backend, "replay");
    assert_eq!(a.frames.len(), b.frames.len());
    for (fa, fb) in a.frames.iter().zip(&b.frames) {
        assert_eq!((&fa.file, fa.kind, fa.light_id), (&fb.file, fb.kind, fb.light_id));
        assert_eq!(fa.exposure_us, fb.exposure_us);
        let bytes_a = std::fs::read(original.join(&fa.file)).unwrap();
        let bytes_b = std::fs::read(copy.join(&fb.file)).unwrap();
        assert!(bytes_a == bytes_b, "{} differs after replay", fa.file);
    }
}
