//! Light calibration against the simulator's ground truth: the accuracy bars on the
//! calibration scene (orthographic and off-axis pinhole), real-photograph degradations,
//! near-light triangulation with two mirrors, white-only directions, and refusals.

use rgbn::calib::{self, CalibOptions, Calibration, SphereSpec};
use rgbn::geom;
use rgbn::sim::truth::{self, Truth};
use rgbn::sim::{eval, frames, Degrade, LightRig, Projection, SceneKind, SimConfig, SimExtras, SimWorld};
use rgbn::stack::{self, Stack};

fn calib_scene() -> SimConfig {
    SimConfig {
        scene: SceneKind::Calib,
        lights: 32,
        bits: 16,
        noise: true,
        ..Default::default()
    }
}

fn stack_of(cfg: &SimConfig, subtract_dark: bool) -> (Stack, Truth) {
    stack_with(cfg, SimExtras::default(), subtract_dark)
}

fn stack_with(cfg: &SimConfig, extras: SimExtras, subtract_dark: bool) -> (Stack, Truth) {
    let world = SimWorld::with_extras(cfg.clone(), extras);
    let stack = frames::render_stack(&world, subtract_dark).unwrap();
    (stack, truth::truth(&world))
}

struct Errors {
    light: eval::LightError,
    /// (kind, centre error px, relative radius error)
    spheres: Vec<(String, f64, f64)>,
}

fn errors(cal: &Calibration, t: &Truth) -> Errors {
    let mut spheres = Vec::new();
    let found = cal
        .spheres
        .mirrors
        .iter()
        .map(|m| ("mirror", m))
        .chain(cal.spheres.white.iter().map(|w| ("white", w)));
    for (kind, f) in found {
        let best = t
            .spheres
            .iter()
            .filter(|s| s.kind == kind)
            .min_by(|a, b| {
                let da = (a.circle.x - f.circle.x).hypot(a.circle.y - f.circle.y);
                let db = (b.circle.x - f.circle.x).hypot(b.circle.y - f.circle.y);
                da.total_cmp(&db)
            })
            .expect("a truth sphere of that kind");
        spheres.push((
            kind.to_string(),
            (best.circle.x - f.circle.x).hypot(best.circle.y - f.circle.y),
            (best.circle.r - f.circle.r).abs() / best.circle.r,
        ));
    }
    Errors {
        light: eval::light_error(&cal.lights, &t.lights),
        spheres,
    }
}

fn report(name: &str, e: &Errors) {
    eprintln!(
        "{name}: direction mean {:.3}° max {:.3}°, intensity mean {:.2}% max {:.2}%, spheres {:?}",
        e.light.mean_dir_deg,
        e.light.max_dir_deg,
        100.0 * e.light.mean_intensity_rel,
        100.0 * e.light.max_intensity_rel,
        e.spheres
    );
}

/// The accuracy bars: direction mean ≤ 0.3°, max ≤ 1°; RGB intensity ≤ 2%; sphere
/// centre ≤ 0.5 px, radius ≤ 0.5%; both spheres found automatically.
fn assert_bars(e: &Errors, lights: usize) {
    assert_eq!(e.light.matched, lights);
    assert!(
        e.light.mean_dir_deg <= 0.3,
        "mean direction error {}",
        e.light.mean_dir_deg
    );
    assert!(
        e.light.max_dir_deg <= 1.0,
        "max direction error {}",
        e.light.max_dir_deg
    );
    assert!(
        e.light.max_intensity_rel <= 0.02,
        "max intensity error {}",
        e.light.max_intensity_rel
    );
    assert!(e.spheres.iter().any(|s| s.0 == "mirror") && e.spheres.iter().any(|s| s.0 == "white"));
    for (kind, dc, dr) in &e.spheres {
        assert!(*dc <= 0.5, "{kind} centre off by {dc} px");
        assert!(*dr <= 0.005, "{kind} radius off by {:.3}%", 100.0 * dr);
    }
}

#[test]
fn calib_scene_orthographic_meets_the_bars() {
    let cfg = calib_scene();
    let (stack, t) = stack_of(&cfg, true);
    let cal = calib::calibrate(&stack, &CalibOptions::default()).unwrap();
    let e = errors(&cal, &t);
    report("calib scene, orthographic", &e);
    assert_bars(&e, 32);
    // The white sphere's own fit agrees with the mirror on a Lambertian sphere.
    let (mean, _) = cal.diagnostic_stats("white_fit_angle_deg").unwrap();
    assert!(mean < 0.5, "white fit disagrees by {mean}°");
}

#[test]
fn calib_scene_off_axis_pinhole_meets_the_bars_with_the_focal_length() {
    let cfg = SimConfig {
        projection: Projection::Perspective { focal_px: 700.0 },
        ..calib_scene()
    };
    let extras = SimExtras {
        off_axis: 0.3,
        ..Default::default()
    };
    let (mut stack, t) = stack_with(&cfg, extras, true);
    assert_eq!(stack.focal_px, Some(700.0));
    let cal = calib::calibrate(&stack, &CalibOptions::default()).unwrap();
    let e = errors(&cal, &t);
    report("calib scene, pinhole f=700, 30% off axis", &e);
    assert_bars(&e, 32);
    // The same frames read as orthographic are measurably worse: the view ray matters.
    stack.focal_px = None;
    let ortho = calib::calibrate(&stack, &CalibOptions::default()).unwrap();
    let eo = errors(&ortho, &t);
    report("same, taken as orthographic", &eo);
    assert!(eo.light.mean_dir_deg > 2.0 * e.light.mean_dir_deg);
}

#[test]
fn degraded_frames_like_real_photographs_still_calibrate() {
    let cfg = SimConfig {
        bits: 8,
        ..calib_scene()
    };
    let extras = SimExtras {
        degrade: Degrade::all(),
        ..Default::default()
    };
    // A folder of JPEGs has no dark frame: the room's reflections stay in every frame.
    let (stack, t) = stack_with(&cfg, extras, false);
    let cal = calib::calibrate(&stack, &CalibOptions::default()).unwrap();
    let e = errors(&cal, &t);
    report(
        "8-bit JPEG with streaks, bloom, room reflections, secondary highlights",
        &e,
    );
    assert_eq!(e.light.matched, 32);
    assert!(
        e.light.mean_dir_deg <= 0.5,
        "mean direction error {}",
        e.light.mean_dir_deg
    );
    assert!(
        e.light.max_dir_deg <= 1.5,
        "max direction error {}",
        e.light.max_dir_deg
    );
    // Every light saw its rival blobs and streaks and says so in its diagnostics.
    let streaky = cal
        .lights
        .lights
        .iter()
        .filter(|l| {
            l.diagnostics
                .as_ref()
                .and_then(|d| d["highlight"]["streak"].as_f64())
                .unwrap_or(0.0)
                > 0.0
        })
        .count();
    assert!(streaky > 0);
}

/// Relative position errors (|p - truth| / distance of the light from `origin`).
fn position_errors(
    cal: &Calibration,
    t: &Truth,
    to_truth_frame: impl Fn([f64; 3]) -> [f64; 3],
    origin: [f64; 3],
) -> (f64, f64) {
    let mut rel = Vec::new();
    for l in &cal.lights.lights {
        let truth = t.lights.lights.iter().find(|x| x.file == l.file).unwrap();
        // Lights whose two rays cross too shallowly for a distance carry no position.
        let Some(p) = l.position else { continue };
        let (p, q) = (to_truth_frame(p), truth.position.unwrap());
        rel.push(geom::norm(geom::sub(p, q)) / geom::norm(geom::sub(q, origin)));
    }
    let with = rel.len() as f64 / cal.lights.len() as f64;
    eprintln!("{:.0}% of the lights triangulated", 100.0 * with);
    assert!(with >= 0.75, "only {:.0}% of the lights have a position", 100.0 * with);
    (
        rel.iter().sum::<f64>() / rel.len() as f64,
        rel.iter().copied().fold(0.0, f64::max),
    )
}

#[test]
fn large_sphere_in_a_degraded_jpeg_is_well_within_the_photograph_target() {
    // A 1024x768 frame puts a 154 px radius mirror in view: the real-photograph
    // target is 0.7° mean with automatic detection.
    let cfg = SimConfig {
        width: 1024,
        height: 768,
        bits: 8,
        seed: 7,
        ..calib_scene()
    };
    let extras = SimExtras {
        degrade: Degrade {
            jpeg_quality: Some(75),
            ..Degrade::all()
        },
        ..Default::default()
    };
    let (stack, t) = stack_with(&cfg, extras, false);
    let cal = calib::calibrate(&stack, &CalibOptions::default()).unwrap();
    let e = errors(&cal, &t);
    report("1024x768 JPEG q75, every degradation", &e);
    assert_eq!(e.light.matched, 32);
    assert!(
        e.light.mean_dir_deg <= 0.3 && e.light.max_dir_deg <= 0.8,
        "{:?}",
        e.light
    );
}

#[test]
fn two_mirrors_under_distant_lights_report_no_positions() {
    let cfg = SimConfig {
        mirrors: 2,
        lights: 12,
        ..calib_scene()
    };
    let (stack, _) = stack_of(&cfg, true);
    let cal = calib::calibrate(&stack, &CalibOptions::default()).unwrap();
    assert_eq!(cal.spheres.mirrors.len(), 2);
    // Parallel rays within the noise: a distance would be a guess.
    assert!(cal.lights.lights.iter().all(|l| l.position.is_none()));
}

#[test]
fn two_mirrors_triangulate_near_lights() {
    let cfg = SimConfig {
        rig: LightRig::NearDome { distance_widths: 3.0 },
        mirrors: 2,
        lights: 16,
        ..calib_scene()
    };
    let (stack, t) = stack_of(&cfg, true);
    let cal = calib::calibrate(&stack, &CalibOptions::default()).unwrap();
    assert_eq!(cal.spheres.mirrors.len(), 2);
    assert!(cal.spheres.positions.as_deref().unwrap_or("").contains("px"));
    // Orthographic positions are in the image frame in pixels, the simulator's world frame.
    let center = [stack.width as f64 / 2.0, -(stack.height as f64) / 2.0, 0.0];
    let (mean, max) = position_errors(&cal, &t, |p| p, center);
    eprintln!(
        "near-light positions, orthographic: mean {:.2}% max {:.2}% of the light distance",
        100.0 * mean,
        100.0 * max
    );
    assert!(mean <= 0.05 && max <= 0.12, "mean {mean} max {max}");
    let e = eval::light_error(&cal.lights, &t.lights);
    eprintln!(
        "near-light directions from the scene centre: mean {:.3}° max {:.3}°",
        e.mean_dir_deg, e.max_dir_deg
    );
    assert!(e.mean_dir_deg <= 0.3 && e.max_dir_deg <= 1.0);
}

#[test]
fn two_mirrors_triangulate_near_lights_through_a_pinhole_in_mm() {
    let f = 900.0;
    let cfg = SimConfig {
        rig: LightRig::NearDome { distance_widths: 3.0 },
        mirrors: 2,
        lights: 16,
        projection: Projection::Perspective { focal_px: f },
        ..calib_scene()
    };
    let world = SimWorld::new(cfg.clone());
    let stack = frames::render_stack(&world, true).unwrap();
    let t = truth::truth(&world);
    // The spheres' diameters, in the simulator's world units ("mm" here).
    let mut found = calib::calibrate(&stack, &CalibOptions::default()).unwrap();
    let sizes: Vec<f64> = found
        .spheres
        .mirrors
        .iter()
        .map(|m| {
            let s = t
                .spheres
                .iter()
                .filter(|s| s.kind == "mirror")
                .min_by(|a, b| {
                    let da = (a.circle.x - m.circle.x).hypot(a.circle.y - m.circle.y);
                    let db = (b.circle.x - m.circle.x).hypot(b.circle.y - m.circle.y);
                    da.total_cmp(&db)
                })
                .unwrap();
            2.0 * s.radius_world
        })
        .collect();
    assert_eq!(sizes.len(), 2);
    found = calib::calibrate(
        &stack,
        &CalibOptions {
            sphere_mm: sizes,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(found
        .spheres
        .positions
        .as_deref()
        .unwrap_or("")
        .contains("camera frame"));
    // Camera frame to the simulator's world frame: the camera sits above the image centre.
    let cam = [stack.width as f64 / 2.0, -(stack.height as f64) / 2.0, f];
    let center = [cam[0], cam[1], 0.0];
    // lights.json `position` is in the solvers' pixel frame, which is the simulator's world
    // frame here; the physical camera-frame position (mm) is in the diagnostics.
    for l in &found.lights.lights {
        let Some(p) = l.position else { continue };
        let d = &l.diagnostics.as_ref().unwrap()["position"];
        let phys: [f64; 3] = serde_json::from_value(d["physical"].clone()).unwrap();
        assert!(d["frame"].as_str().unwrap().contains("mm"));
        assert!(
            geom::norm(geom::sub(geom::add(phys, cam), p)) < 0.01 * geom::norm(p),
            "{p:?} vs {phys:?}"
        );
    }
    let (mean, max) = position_errors(&found, &t, |p| p, center);
    eprintln!(
        "near-light positions, pinhole: mean {:.2}% max {:.2}% of the light distance",
        100.0 * mean,
        100.0 * max
    );
    assert!(mean <= 0.05 && max <= 0.12, "mean {mean} max {max}");
}

#[test]
fn white_sphere_alone_gives_directions_from_its_fit() {
    let (stack, t) = stack_of(&calib_scene(), true);
    let opts = CalibOptions {
        mirror: SphereSpec::Absent,
        ..Default::default()
    };
    let cal = calib::calibrate(&stack, &opts).unwrap();
    assert!(cal.lights.lights.iter().all(|l| l.source == stack::LightSource::White));
    let e = eval::light_error(&cal.lights, &t.lights);
    eprintln!(
        "white only: direction mean {:.3}° max {:.3}°",
        e.mean_dir_deg, e.max_dir_deg
    );
    assert!(e.mean_dir_deg <= 0.5 && e.max_dir_deg <= 1.5);
}

#[test]
fn a_frame_without_highlight_is_named_and_refused_unless_allowed() {
    let (mut stack, _) = stack_of(
        &SimConfig {
            lights: 8,
            ..calib_scene()
        },
        true,
    );
    // Light 5 never fired: its frame is as dark as the dark frame.
    let blank = vec![0u16; stack.frames[5].image.data.len()];
    stack.frames[5].image.data = blank;
    let err = calib::calibrate(&stack, &CalibOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("006.png") && err.contains("light 5") && err.contains("--allow-missing"),
        "{err}"
    );
    let cal = calib::calibrate(
        &stack,
        &CalibOptions {
            allow_missing: true,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(cal.lights.len(), 7);
    assert_eq!(cal.skipped.len(), 1);
    assert_eq!(cal.skipped[0].0, "006.png");
}

#[test]
fn two_equal_highlights_are_ambiguous() {
    let (mut stack, t) = stack_of(
        &SimConfig {
            lights: 8,
            ..calib_scene()
        },
        true,
    );
    let m = t.spheres.iter().find(|s| s.kind == "mirror").unwrap().circle;
    // A second saturated blob, as strong as the highlight, on the other side of the sphere.
    let img = &mut stack.frames[2].image;
    let (cx, cy) = (m.x - 0.5 * m.r, m.y + 0.4 * m.r);
    for row in (cy - 4.0) as usize..=(cy + 4.0) as usize {
        for col in (cx - 4.0) as usize..=(cx + 4.0) as usize {
            if (col as f64 + 0.5 - cx).hypot(row as f64 + 0.5 - cy) < 3.5 {
                for c in 0..3 {
                    img.data[(row * img.width + col) * 3 + c] = u16::MAX;
                }
            }
        }
    }
    let err = calib::calibrate(&stack, &CalibOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("003.png") && err.contains("ambiguous"), "{err}");
}
