//! `--lights FILE` pairs the file's lights with the input's frames by name: a file in
//! another order pairs correctly, a file naming other frames is refused, and a file that
//! names no frames pairs in order and says so.

mod common;

use std::path::{Path, PathBuf};

/// A DiLiGenT-style folder of a Lambertian sphere under 12 lights, with its truth.
fn sphere(dir: &Path) -> PathBuf {
    let d = dir.join("ball");
    common::run_json(&[
        "sim",
        "--scene",
        "sphere",
        "--diligent",
        "--lights",
        "12",
        "--size",
        "128x96",
        "--out",
        d.to_str().unwrap(),
    ]);
    d
}

/// The folder's frame names with their light directions, in frame order.
fn named_lights(d: &Path) -> Vec<(String, String)> {
    let names = std::fs::read_to_string(d.join("filenames.txt")).unwrap();
    let dirs = std::fs::read_to_string(d.join("light_directions.txt")).unwrap();
    names
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(str::to_string)
        .zip(dirs.lines().filter(|l| !l.trim().is_empty()).map(str::to_string))
        .collect()
}

fn write_lp(path: &Path, lines: &[String]) {
    std::fs::write(path, format!("{}\n{}\n", lines.len(), lines.join("\n"))).unwrap();
}

fn solve_mae(d: &Path, lp: &Path, out: &Path) -> (f64, String) {
    let o = common::run(&[
        "solve",
        d.to_str().unwrap(),
        "--lights",
        lp.to_str().unwrap(),
        "--truth",
        d.join("Normal_gt.png").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "solve failed: {stderr}");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    (v["normal_mae_deg"].as_f64().unwrap(), stderr)
}

#[test]
fn a_reversed_lp_with_names_pairs_by_name() {
    let t = tempfile::tempdir().unwrap();
    let d = sphere(t.path());
    let mut lights = named_lights(&d);
    assert_eq!(lights.len(), 12);
    lights.reverse();
    // RTIBuilder writes Windows paths and upper-case extensions.
    let lines: Vec<String> = lights
        .iter()
        .map(|(n, v)| format!("C:\\scan\\jpeg-exports\\{} {v}", n.replace(".png", ".PNG")))
        .collect();
    let lp = t.path().join("my.lp");
    write_lp(&lp, &lines);
    let (mae, stderr) = solve_mae(&d, &lp, &t.path().join("o"));
    assert!(mae < 1.0, "reversed .lp gave normals {mae} deg off");
    assert!(!stderr.contains("order"), "no order warning for a named file: {stderr}");
}

#[test]
fn an_lp_naming_other_frames_is_refused() {
    let t = tempfile::tempdir().unwrap();
    let d = sphere(t.path());
    let lines: Vec<String> = named_lights(&d)
        .iter()
        .enumerate()
        .map(|(k, (_, v))| format!("chrome.{k}.png {v}"))
        .collect();
    let lp = t.path().join("chrome.lp");
    write_lp(&lp, &lines);
    let out = t.path().join("o");
    common::one_line_error(
        &[
            "solve",
            d.to_str().unwrap(),
            "--lights",
            lp.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        "frame 001.png has no light in",
    );
    assert!(!out.join("normals.png").exists());
}

#[test]
fn an_lp_without_names_pairs_in_order_and_says_so() {
    let t = tempfile::tempdir().unwrap();
    let d = sphere(t.path());
    let lines: Vec<String> = named_lights(&d).into_iter().map(|(_, v)| v).collect();
    let lp = t.path().join("bare.lp");
    write_lp(&lp, &lines);
    let (mae, stderr) = solve_mae(&d, &lp, &t.path().join("o"));
    assert!(mae < 1.0, "bare .lp in frame order gave {mae} deg");
    assert!(
        stderr.contains("names no frames") && stderr.contains("folder order"),
        "order pairing is announced: {stderr}"
    );
}
