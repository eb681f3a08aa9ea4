//! Bad input gets one clear line on stderr, a non-zero exit, and no partial outputs.

mod common;

use std::path::Path;

use rgbn::stack::{image_io, Image16};

fn expect_failure(args: &[&str], needle: &str, out: &Path) {
    common::one_line_error(args, needle);
    assert!(
        !out.join("normals.png").exists() && !out.join("rgbn.exr").exists(),
        "partial outputs left in {}",
        out.display()
    );
}

fn frames(dir: &Path, n: usize, size: (usize, usize)) {
    std::fs::create_dir_all(dir).unwrap();
    for k in 0..n {
        let img = Image16 {
            width: size.0,
            height: size.1,
            channels: 1,
            data: vec![1000 + k as u16; size.0 * size.1],
        };
        image_io::save_png16(&dir.join(format!("f{k}.png")), &img).unwrap();
    }
}

#[test]
fn empty_folder() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("out");
    let empty = d.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    expect_failure(
        &["solve", empty.to_str().unwrap(), "--out", out.to_str().unwrap()],
        "no images",
        &out,
    );
    expect_failure(
        &["calibrate", empty.to_str().unwrap(), "--out", out.to_str().unwrap()],
        "no images",
        &out,
    );
}

#[test]
fn fewer_than_three_lights() {
    let d = tempfile::tempdir().unwrap();
    let inp = d.path().join("in");
    frames(&inp, 2, (8, 8));
    std::fs::write(inp.join("l.lp"), "2\nf0.png 0 0 1\nf1.png 0.5 0 0.8\n").unwrap();
    let out = d.path().join("out");
    expect_failure(
        &["solve", inp.to_str().unwrap(), "--out", out.to_str().unwrap()],
        "at least 3",
        &out,
    );
}

#[test]
fn nan_directions() {
    let d = tempfile::tempdir().unwrap();
    let inp = d.path().join("in");
    frames(&inp, 3, (8, 8));
    std::fs::write(
        inp.join("l.lp"),
        "3\nf0.png 0 0 1\nf1.png NaN 0 0.8\nf2.png 0 0.5 0.8\n",
    )
    .unwrap();
    let out = d.path().join("out");
    expect_failure(
        &["solve", inp.to_str().unwrap(), "--out", out.to_str().unwrap()],
        "l.lp:3",
        &out,
    );
}

#[test]
fn images_of_different_sizes() {
    let d = tempfile::tempdir().unwrap();
    let inp = d.path().join("in");
    frames(&inp, 3, (8, 8));
    frames(&d.path().join("big"), 1, (9, 8));
    std::fs::rename(d.path().join("big/f0.png"), inp.join("f3.png")).unwrap();
    std::fs::write(
        inp.join("l.lp"),
        "4\nf0.png 0 0 1\nf1.png 0.5 0 0.8\nf2.png 0 0.5 0.8\nf3.png 0 -0.5 0.8\n",
    )
    .unwrap();
    let out = d.path().join("out");
    expect_failure(
        &["solve", inp.to_str().unwrap(), "--out", out.to_str().unwrap()],
        "same size",
        &out,
    );
}

#[test]
fn truncated_png() {
    let d = tempfile::tempdir().unwrap();
    let inp = d.path().join("in");
    frames(&inp, 3, (16, 16));
    let bytes = std::fs::read(inp.join("f1.png")).unwrap();
    std::fs::write(inp.join("f1.png"), &bytes[..bytes.len() - 20]).unwrap();
    std::fs::write(
        inp.join("l.lp"),
        "3\nf0.png 0 0 1\nf1.png 0.5 0 0.8\nf2.png 0 0.5 0.8\n",
    )
    .unwrap();
    let out = d.path().join("out");
    expect_failure(
        &["solve", inp.to_str().unwrap(), "--out", out.to_str().unwrap()],
        "f1.png",
        &out,
    );
}

#[test]
fn unknown_style_and_method() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("out");
    expect_failure(
        &[
            "render",
            d.path().to_str().unwrap(),
            "--style",
            "cubism",
            "--out",
            out.join("x.png").to_str().unwrap(),
        ],
        "unknown style",
        &out,
    );
    expect_failure(
        &[
            "solve",
            d.path().to_str().unwrap(),
            "--method",
            "magic",
            "--out",
            out.to_str().unwrap(),
        ],
        "unknown --method",
        &out,
    );
}

#[test]
fn calibrate_mask_of_the_wrong_size() {
    let d = tempfile::tempdir().unwrap();
    let inp = d.path().join("in");
    frames(&inp, 3, (16, 16));
    let m = Image16 {
        width: 8,
        height: 8,
        channels: 1,
        data: vec![65535; 64],
    };
    let mp = d.path().join("m.png");
    image_io::save_png16(&mp, &m).unwrap();
    let out = d.path().join("out");
    expect_failure(
        &[
            "calibrate",
            inp.to_str().unwrap(),
            "--mirror",
            mp.to_str().unwrap(),
            "--out",
            out.join("l.lp").to_str().unwrap(),
        ],
        "mask is 8x8",
        &out,
    );
}
