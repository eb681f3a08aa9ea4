//! `rgbn render --out`: the file is in the format its extension names, and an output
//! that cannot be written as asked is refused before any work.

mod common;

use std::path::{Path, PathBuf};

/// A solved RGBN folder of a small sphere.
fn rgbn_dir(dir: &Path) -> PathBuf {
    let d = dir.join("ball");
    common::run_json(&[
        "sim",
        "--scene",
        "sphere",
        "--diligent",
        "--lights",
        "8",
        "--size",
        "64x48",
        "--out",
        d.to_str().unwrap(),
    ]);
    let r = dir.join("r");
    common::run_json(&["solve", d.to_str().unwrap(), "--out", r.to_str().unwrap()]);
    r
}

#[test]
fn out_extension_picks_the_format() {
    let t = tempfile::tempdir().unwrap();
    let r = rgbn_dir(t.path());
    let magic: [(&str, &[u8]); 6] = [
        ("toon.png", b"\x89PNG"),
        ("toon.jpg", b"\xff\xd8\xff"),
        ("toon.JPEG", b"\xff\xd8\xff"),
        ("toon.tif", b"II*\0"),
        ("toon.tiff", b"II*\0"),
        ("toon.exr", b"\x76\x2f\x31\x01"),
    ];
    for (name, head) in magic {
        let out = t.path().join(name);
        common::run_json(&["render", r.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        let bytes = std::fs::read(&out).unwrap();
        assert!(bytes.starts_with(head), "{name} starts {:02x?}", &bytes[..4]);
        let img = image::open(&out);
        if !name.ends_with(".exr") {
            let img = img.unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!((img.width(), img.height()), (64, 48), "{name}");
        }
    }
    let (_, _, ch) = rgbn::rgbn::exr_io::read_channels(&t.path().join("toon.exr")).unwrap();
    let names: Vec<&str> = ch.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["B", "G", "R"]);
}

#[test]
fn unwritable_outputs_are_refused() {
    let t = tempfile::tempdir().unwrap();
    let r = rgbn_dir(t.path());
    let rs = r.to_str().unwrap();
    let bmp = t.path().join("toon.bmp");
    common::one_line_error(
        &["render", rs, "--out", bmp.to_str().unwrap()],
        "cannot write .bmp images; use .png",
    );
    assert!(!bmp.exists());
    let all = t.path().join("all.png");
    common::one_line_error(
        &["render", rs, "--style", "all", "--out", all.to_str().unwrap()],
        "--style all writes one PNG per style into a folder",
    );
    assert!(!all.exists(), "a folder named all.png was made");
    let bare = t.path().join("toon");
    common::one_line_error(&["render", rs, "--out", bare.to_str().unwrap()], "has no extension");
    assert!(!bare.exists());
}
