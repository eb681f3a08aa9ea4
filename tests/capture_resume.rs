//! The capture runner against the sim devices: retries, interruption and resume, and
//! frames tied to the right light.

use std::sync::atomic::{AtomicBool, Ordering};

use rgbn::capture::{self, CaptureOptions};
use rgbn::sim::camera::{SimCamera, BASE_EXPOSURE_US};
use rgbn::sim::dome::SimDome;
use rgbn::sim::{render, SimConfig, SimWorld};
use rgbn::stack::manifest::CapturePlan;
use rgbn::stack::session;
use rgbn::Error;

fn config() -> SimConfig {
    SimConfig {
        width: 128,
        height: 96,
        lights: 10,
        signature: true,
        ..Default::default()
    }
}

fn opts(cfg: &SimConfig) -> CaptureOptions {
    CaptureOptions {
        name: "t".into(),
        plan: CapturePlan::all_lights(cfg.lights, BASE_EXPOSURE_US),
        extra: Default::default(),
    }
}

fn frames(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".png"))
        .map(|n| (n.clone(), std::fs::read(dir.join(&n)).unwrap()))
        .collect();
    v.sort();
    v
}

#[test]
fn interrupted_capture_resumes_to_identical_frames_with_retries() {
    let cfg = config();
    let base = tempfile::tempdir().unwrap();
    // Uninterrupted reference.
    let world = SimWorld::new(cfg.clone());
    let reference = base.path().join("ref");
    capture::run(
        &mut SimCamera::new(world.clone()),
        &mut SimDome::new(world.clone()),
        &reference,
        &opts(&cfg),
        &AtomicBool::new(false),
        &mut |_| {},
    )
    .unwrap();

    // Cancelled after 4 frames, with a camera that times out every third grab.
    let dir = base.path().join("s");
    let cancel = AtomicBool::new(false);
    let world = SimWorld::new(cfg.clone());
    let mut cam = SimCamera::new(world.clone());
    cam.fail_every = 3;
    let err = capture::run(
        &mut cam,
        &mut SimDome::new(world.clone()),
        &dir,
        &opts(&cfg),
        &cancel,
        &mut |e| {
            if e.slot == 3 {
                cancel.store(true, Ordering::Relaxed);
            }
        },
    )
    .unwrap_err();
    assert!(matches!(err, Error::Cancelled));
    assert_eq!(world.active_light(), None, "lights are off after a cancel");
    assert_eq!(session::read_journal(&dir).unwrap().len(), 4);
    // Resume in a "new process": fresh world and devices.
    let world = SimWorld::new(cfg.clone());
    let mut cam = SimCamera::new(world.clone());
    cam.fail_every = 4;
    let report = capture::run(
        &mut cam,
        &mut SimDome::new(world),
        &dir,
        &opts(&cfg),
        &AtomicBool::new(false),
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(report.resumed, 4);
    assert!(report.retries > 0);
    assert_eq!(
        frames(&dir),
        frames(&reference),
        "resumed frames equal the uninterrupted run byte for byte"
    );
    // Every frame shows the light it is attributed to.
    let (stack, manifest) = session::read_stack(&dir).unwrap();
    assert!(manifest.complete);
    for f in &stack.frames {
        let raw = rgbn::stack::image_io::load(&dir.join(&f.meta.file), Default::default()).unwrap();
        assert_eq!(
            render::read_signature(&raw.image, manifest.white_level),
            f.meta.light_id,
            "{}",
            f.meta.file
        );
    }
}

#[test]
fn a_grab_that_keeps_failing_fails_the_session_cleanly() {
    let cfg = config();
    let dir = tempfile::tempdir().unwrap();
    let world = SimWorld::new(cfg.clone());
    let mut cam = SimCamera::new(world.clone());
    cam.fail_every = 1;
    let err = capture::run(
        &mut cam,
        &mut SimDome::new(world.clone()),
        dir.path(),
        &opts(&cfg),
        &AtomicBool::new(false),
        &mut |_| {},
    )
    .unwrap_err();
    assert!(err.to_string().contains("timeout"), "{err}");
    assert_eq!(world.active_light(), None);
    assert!(session::read_journal(dir.path()).unwrap().is_empty());
}

#[test]
fn a_different_plan_in_the_same_directory_is_refused() {
    let cfg = config();
    let dir = tempfile::tempdir().unwrap();
    let world = SimWorld::new(cfg.clone());
    let mut o = opts(&cfg);
    o.plan.lights.truncate(3);
    capture::run(
        &mut SimCamera::new(world.clone()),
        &mut SimDome::new(world.clone()),
        dir.path(),
        &o,
        &AtomicBool::new(false),
        &mut |_| {},
    )
    .unwrap();
    let err = capture::run(
        &mut SimCamera::new(world.clone()),
        &mut SimDome::new(world),
        dir.path(),
        &opts(&cfg),
        &AtomicBool::new(false),
        &mut |_| {},
    )
    .unwrap_err();
    assert!(err.to_string().contains("different session"), "{err}");
}

/// A dome whose controller "resets" during the exposure of one light, once.
struct FlakyDome {
    inner: SimDome,
    world: std::sync::Arc<SimWorld>,
    reset_on: usize,
    done: bool,
}

impl rgbn::dome::Dome for FlakyDome {
    fn info(&self) -> rgbn::dome::DomeInfo {
        self.inner.info()
    }
    fn light_on(&mut self, channel: usize, level: u16) -> rgbn::Result<()> {
        self.inner.light_on(channel, level)
    }
    fn all_off(&mut self) -> rgbn::Result<()> {
        self.inner.all_off()
    }
    fn confirm(&mut self) -> rgbn::Result<bool> {
        if !self.done && self.world.active_light() == Some(self.reset_on) {
            self.done = true;
            return Ok(false);
        }
        Ok(true)
    }
}

#[test]
fn a_reset_during_the_exposure_re_takes_the_frame() {
    let cfg = config();
    let dir = tempfile::tempdir().unwrap();
    let world = SimWorld::new(cfg.clone());
    let mut dome = FlakyDome {
        inner: SimDome::new(world.clone()),
        world: world.clone(),
        reset_on: 5,
        done: false,
    };
    let report = capture::run(
        &mut SimCamera::new(world.clone()),
        &mut dome,
        dir.path(),
        &opts(&cfg),
        &AtomicBool::new(false),
        &mut |_| {},
    )
    .unwrap();
    assert!(dome.done);
    assert_eq!(report.retries, 1);
    assert_eq!(
        session::read_journal(dir.path()).unwrap().len(),
        cfg.lights + 1,
        "no frame duplicated"
    );
}
