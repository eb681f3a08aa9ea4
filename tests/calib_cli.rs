//! `rgbn calibrate` through the binary: outputs, flags, the station file and the
//! refusals (a frame without highlight, no sphere found), each a one-line error naming
//! what is wrong and a non-zero exit.

mod common;

use std::path::Path;

use rgbn::sim::truth;

fn sim(dir: &Path, extra: &[&str]) {
    let mut args = vec!["sim", "--scene", "calib", "--size", "320x240", "--lights", "8", "--out"];
    args.push(dir.to_str().unwrap());
    args.extend_from_slice(extra);
    common::run_json(&args);
}

#[test]
fn calibrate_writes_every_output_and_a_summary() {
    let d = tempfile::tempdir().unwrap();
    let s = d.path().join("s");
    sim(&s, &[]);
    let out = d.path().join("cal");
    let v = common::run_json(&[
        "calibrate",
        s.to_str().unwrap(),
        "--out",
        out.join("lights.lp").to_str().unwrap(),
    ]);
    for f in ["lights.lp", "lights.json", "spheres.json", "calib-overlay.png"] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    assert_eq!(v["lights"], 8);
    assert_eq!(v["spheres"]["origin"]["mirrors"][0], "auto");
    assert_eq!(v["spheres"]["origin"]["white"], "auto");
    assert!(v["white_fit_angle_deg"]["mean"].as_f64().unwrap() < 1.0);
    let lp = std::fs::read_to_string(out.join("lights.lp")).unwrap();
    assert!(lp.starts_with("8\n001.png "), "{lp}");
    // Per-light diagnostics: the highlight, the white-sphere cross-check.
    let lj: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("lights.json")).unwrap()).unwrap();
    let d0 = &lj["lights"][0]["diagnostics"];
    for key in ["highlight", "white_fit_angle_deg", "white_pixels"] {
        assert!(d0.get(key).is_some(), "diagnostics lack {key}: {d0}");
    }
    let sj: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("spheres.json")).unwrap()).unwrap();
    assert!(sj["mirrors"][0]["confidence"].as_f64().unwrap() > 0.5);
}

#[test]
fn a_missing_highlight_names_the_frame_and_fails_unless_allowed() {
    let d = tempfile::tempdir().unwrap();
    let s = d.path().join("s");
    sim(&s, &[]);
    // Light 3 never fired: its frame is the dark frame.
    std::fs::copy(s.join("dark.png"), s.join("004.png")).unwrap();
    let out = d.path().join("cal/lights.lp");
    common::one_line_error(
        &["calibrate", s.to_str().unwrap(), "--out", out.to_str().unwrap()],
        "frame 004.png (light 3): no highlight",
    );
    let v = common::run_json(&[
        "calibrate",
        s.to_str().unwrap(),
        "--allow-missing",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(v["lights"], 7);
    assert_eq!(v["skipped"][0][0], "004.png");
    // Dropping it by hand works the same way.
    let v = common::run_json(&[
        "calibrate",
        s.to_str().unwrap(),
        "--drop",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(v["lights"], 7);
}

#[test]
fn no_sphere_in_view_is_a_clear_error() {
    let d = tempfile::tempdir().unwrap();
    let inp = d.path().join("flat");
    std::fs::create_dir_all(&inp).unwrap();
    for k in 0..4 {
        let img = rgbn::stack::Image16 {
            width: 64,
            height: 48,
            channels: 1,
            data: (0..64 * 48).map(|i| 3000 + (i % 7) as u16 * 10 + k * 5).collect(),
        };
        rgbn::stack::image_io::save_png16(&inp.join(format!("f{k}.png")), &img).unwrap();
    }
    common::one_line_error(
        &[
            "calibrate",
            inp.to_str().unwrap(),
            "--out",
            d.path().join("cal").to_str().unwrap(),
        ],
        "found neither a mirror sphere nor a white sphere",
    );
}

#[test]
fn station_file_pins_spheres_and_camera() {
    let d = tempfile::tempdir().unwrap();
    let s = d.path().join("s");
    sim(&s, &["--focal-px", "600", "--off-axis", "0.25"]);
    let t = truth::read(&s).unwrap();
    let circle = |kind: &str| {
        let c = t.spheres.iter().find(|x| x.kind == kind).unwrap().circle;
        serde_json::json!([c.x, c.y, c.r])
    };
    let station = serde_json::json!({
        "name": "test rig",
        "camera": {"focal_px": 600.0},
        "spheres": [
            {"kind": "mirror", "circle": circle("mirror")},
            {"kind": "white", "circle": circle("white")}
        ],
        "dome": {"lights": t.lights.lights.iter().map(|l| serde_json::json!({"direction": l.direction})).collect::<Vec<_>>()}
    });
    let sp = d.path().join("station.json");
    std::fs::write(&sp, serde_json::to_string_pretty(&station).unwrap()).unwrap();
    let out = d.path().join("cal/lights.lp");
    let v = common::run_json(&[
        "calibrate",
        s.to_str().unwrap(),
        "--station",
        sp.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(v["spheres"]["origin"]["mirrors"][0], "pinned");
    assert_eq!(v["spheres"]["focal_px"], 600.0);
    // The mirror agrees with the dome's nominal directions.
    let dome = v["dome_angle_deg"]["max"].as_f64().unwrap();
    assert!(dome < 0.5, "dome angle {dome}");
    // A dome of the wrong size is refused.
    let mut bad = station.clone();
    bad["dome"]["lights"].as_array_mut().unwrap().pop();
    std::fs::write(&sp, serde_json::to_string(&bad).unwrap()).unwrap();
    common::one_line_error(
        &[
            "calibrate",
            s.to_str().unwrap(),
            "--station",
            sp.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        "the station's dome has 7 lights but the stack has 8 frames",
    );
    // A station file with a typo names it.
    std::fs::write(&sp, r#"{"spheres": [{"kind": "mirror", "cirle": [1, 2, 3]}]}"#).unwrap();
    common::one_line_error(
        &[
            "calibrate",
            s.to_str().unwrap(),
            "--station",
            sp.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        "unknown field `cirle`",
    );
}

#[test]
fn dome_geometry_alone_gives_the_directions() {
    let d = tempfile::tempdir().unwrap();
    let s = d.path().join("s");
    sim(&s, &[]);
    let t = truth::read(&s).unwrap();
    let station = serde_json::json!({
        "dome": {"lights": t.lights.lights.iter().map(|l| serde_json::json!({"direction": l.direction})).collect::<Vec<_>>()}
    });
    let sp = d.path().join("station.json");
    std::fs::write(&sp, station.to_string()).unwrap();
    let out = d.path().join("cal");
    common::run_json(&[
        "calibrate",
        s.to_str().unwrap(),
        "--station",
        sp.to_str().unwrap(),
        "--mirror",
        "none",
        "--out",
        out.join("lights.lp").to_str().unwrap(),
    ]);
    let lj: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("lights.json")).unwrap()).unwrap();
    assert!(lj["lights"].as_array().unwrap().iter().all(|l| l["source"] == "dome"));
}

#[test]
fn a_white_sphere_without_mirror_must_be_asked_for() {
    let d = tempfile::tempdir().unwrap();
    let s = d.path().join("s");
    sim(&s, &[]);
    let t = truth::read(&s).unwrap();
    let w = t.spheres.iter().find(|x| x.kind == "mirror").unwrap().circle;
    // Paint the mirror sphere out of every frame: only the white sphere is left.
    for k in 1..=8 {
        let p = s.join(format!("{k:03}.png"));
        let mut img = rgbn::stack::image_io::load(&p, Default::default()).unwrap().image;
        for row in 0..img.height {
            for col in 0..img.width {
                if (col as f64 + 0.5 - w.x).hypot(row as f64 + 0.5 - w.y) < w.r + 3.0 {
                    for c in 0..img.channels {
                        img.data[(row * img.width + col) * img.channels + c] = 0;
                    }
                }
            }
        }
        rgbn::stack::image_io::save_png16(&p, &img).unwrap();
    }
    common::one_line_error(
        &[
            "calibrate",
            s.to_str().unwrap(),
            "--out",
            d.path().join("cal").to_str().unwrap(),
        ],
        "found a white sphere but no mirror sphere",
    );
    let out = d.path().join("cal/lights.lp");
    let v = common::run_json(&[
        "calibrate",
        s.to_str().unwrap(),
        "--mirror",
        "none",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(v["lights"], 8);
}

/// Two mirror spheres under a near dome, end to end through the binary: the triangulated
/// positions and the white sphere's intensities (carried from the white sphere to the
/// scene centre) feed the near-light solver, which must beat the directional one.
#[test]
fn two_mirror_calibration_drives_the_near_light_solver() {
    let d = tempfile::tempdir().unwrap();
    let s = d.path().join("s");
    let sp = s.to_str().unwrap();
    common::run_json(&["sim", "--rig", "near", "--two-mirrors", "--lights", "24", "--out", sp]);
    let cal_dir = d.path().join("cal");
    let cal = common::run_json(&["calibrate", sp, "--out", cal_dir.to_str().unwrap()]);
    assert_eq!(cal["positions"], 24, "{cal}");
    let truth = s.join("truth/normals.png");
    let lights = cal_dir.join("lights.json");
    let solve = |extra: &[&str], out: &str| -> f64 {
        let out = d.path().join(out);
        let mut a = vec![
            "solve",
            sp,
            "--lights",
            lights.to_str().unwrap(),
            "--truth",
            truth.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        a.extend_from_slice(extra);
        common::run_json(&a)["normal_mae_deg"].as_f64().unwrap()
    };
    let near = solve(&[], "near");
    let directional = solve(&["--directional"], "dir");
    eprintln!("calibrated near lights: {near:.2}° near, {directional:.2}° directional");
    assert!(near <= 1.0, "near-light solve with calibrated positions: {near}°");
    assert!(directional > 3.0 * near, "directional {directional}° vs near {near}°");
}

#[test]
fn calibrate_writes_only_where_told_and_names_the_frames_it_is_for() {
    let d = tempfile::tempdir().unwrap();
    let s = d.path().join("s");
    sim(&s, &[]);
    // Without --out nothing is written into the data folder.
    let o = common::run(&["calibrate", s.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--out"));
    for f in ["lights.lp", "lights.json", "spheres.json", "calib-overlay.png"] {
        assert!(!s.join(f).exists(), "{f} written into the input");
    }
    // The object was shot separately under the same lights, its frames named its own way.
    let obj = d.path().join("obj");
    std::fs::create_dir_all(&obj).unwrap();
    for k in 0..8 {
        std::fs::copy(s.join(format!("{:03}.png", k + 1)), obj.join(format!("obj.{k}.png"))).unwrap();
    }
    let cal = d.path().join("cal");
    let v = common::run_json(&[
        "calibrate",
        s.to_str().unwrap(),
        "--for",
        obj.to_str().unwrap(),
        "--out",
        cal.to_str().unwrap(),
    ]);
    assert_eq!(v["lights"], 8);
    let lp = std::fs::read_to_string(cal.join("lights.lp")).unwrap();
    let names: Vec<&str> = lp.lines().skip(1).filter_map(|l| l.split_whitespace().next()).collect();
    assert_eq!(names, (0..8).map(|k| format!("obj.{k}.png")).collect::<Vec<_>>());
    let solved = common::run_json(&[
        "solve",
        obj.to_str().unwrap(),
        "--lights",
        cal.join("lights.lp").to_str().unwrap(),
        "--out",
        d.path().join("r").to_str().unwrap(),
    ]);
    assert_eq!(solved["lights"], 8);
    // A light file naming the sphere frames is refused for the object, and says what to do.
    let own = d.path().join("own.lp");
    common::run_json(&["calibrate", s.to_str().unwrap(), "--out", own.to_str().unwrap()]);
    common::one_line_error(
        &[
            "solve",
            obj.to_str().unwrap(),
            "--lights",
            own.to_str().unwrap(),
            "--out",
            d.path().join("r2").to_str().unwrap(),
        ],
        "frame obj.0.png has no light",
    );
    // --for a folder of another size is refused before anything is written.
    std::fs::remove_file(obj.join("obj.7.png")).unwrap();
    let bad = d.path().join("bad");
    common::one_line_error(
        &[
            "calibrate",
            s.to_str().unwrap(),
            "--for",
            obj.to_str().unwrap(),
            "--out",
            bad.to_str().unwrap(),
        ],
        "has 7 frames but the calibration input has 8",
    );
    assert!(!bad.exists());
}

/// Photographs of an object with no sphere in view: the refusal says that no sphere
/// was found and what to pass, for `calibrate` and for `process`.
#[test]
fn object_photographs_without_spheres_say_so() {
    let Some(psm) = common::psm_images() else {
        return;
    };
    let cat = psm.join("cat");
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("o");
    for cmd in ["calibrate", "process"] {
        let o = common::run(&[cmd, cat.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{cmd}: {err}");
        let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
        assert_eq!(lines.len(), 1, "{cmd}: one line on stderr, got {err}");
        assert!(lines[0].contains("found no mirror sphere"), "{cmd}: {err}");
        assert!(
            lines[0].contains("--lights") && lines[0].contains("--for INPUT"),
            "{cmd}: {err}"
        );
        assert!(!lines[0].contains("--allow-missing"), "{cmd}: {err}");
    }
    assert!(!out.join("normals.png").exists());
}
