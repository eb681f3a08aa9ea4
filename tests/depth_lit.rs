//! The depth-lit styles as a user drives them: deterministic under a seed, changed by
//! the seed where they are random, composable with the other styles, lit by point and
//! directional lights, and fed by a `depth.exr` cache that the first render writes.

mod common;

use std::sync::Arc;

use rgbn::render::{render, render_linear, RenderOptions};
use rgbn::rgbn::depth_layers::{self, CacheUse, DepthLayers};
use rgbn::rgbn::synthetic;

const DEPTH_LIT: &[&str] = &[
    "halftone",
    "multitone",
    "colour-relight",
    "chiaroscuro",
    "ssao",
    "pencil-ao",
    "gi",
    "dynamic-lines",
];

#[test]
fn every_depth_lit_style_is_deterministic_and_seeded() {
    let mut scene = synthetic::demo(128, 96);
    synthetic::add_normal_noise(&mut scene, 0.03, 4);
    let opts = RenderOptions::default();
    for style in DEPTH_LIT {
        let (a, b) = (
            render(&scene, style, &opts).unwrap(),
            render(&scene, style, &opts).unwrap(),
        );
        assert_eq!(a, b, "{style} differs between two runs");
    }
    // The random ones change with their seed.
    for (style, key) in [
        ("ssao", "ssao.seed"),
        ("multitone", "multitone.seed"),
        ("dynamic-lines", "dynlines.seed"),
        ("gi", "gi.seed"),
    ] {
        let mut other = RenderOptions::default();
        other.params.set(key, "12345").unwrap();
        let (a, b) = (
            render(&scene, style, &opts).unwrap(),
            render(&scene, style, &other).unwrap(),
        );
        assert_ne!(a, b, "{style} ignores {key}");
    }
}

#[test]
fn styles_compose_and_take_point_lights() {
    let scene = synthetic::demo(96, 72);
    let mut opts = RenderOptions::default();
    opts.params.set("depthlit.lights", "pos:20,10,60").unwrap();
    opts.params.set("relight.lights", "pos:20,10,60;dir:1,0,1@0.3").unwrap();
    for style in [
        "relight*halftone",
        "colour-relight*ssao*halftone",
        "toon*ssao+dynamic-lines-only",
        "exaggerated*multitone+contours",
        "relight",
    ] {
        let c = render_linear(&scene, style, &opts).unwrap_or_else(|e| panic!("{style}: {e}"));
        assert!(c.is_finite(), "{style}");
    }
    // A point light and the directional key light cast different shadows.
    let dir = render(&scene, "halftone", &RenderOptions::default()).unwrap();
    let point = render(&scene, "halftone", &opts).unwrap();
    assert_ne!(dir, point);
    // Unknown light kinds are errors that name the syntax.
    let mut bad = RenderOptions::default();
    let e = bad.params.set("depthlit.lights", "spot:1,2,3").unwrap_err().to_string();
    assert!(e.contains("pos:col,row,z"), "{e}");
}

#[test]
fn the_depth_cache_is_written_once_and_used_by_the_render() {
    let dir = tempfile::tempdir().unwrap();
    let scene = synthetic::demo(96, 72);
    rgbn::rgbn::exr_io::write_rgbn(&dir.path().join("rgbn.exr"), &scene).unwrap();
    let sigma = RenderOptions::default().params.depthlit.base_sigma_px;
    let (layers, used, err) = depth_layers::load_or_compute(dir.path(), &scene, sigma);
    assert_eq!(used, CacheUse::Written, "{err:?}");
    let on_disk = DepthLayers::read(&dir.path().join(depth_layers::FILE_NAME)).unwrap();
    assert_eq!(on_disk, layers);
    let (_, used, _) = depth_layers::load_or_compute(dir.path(), &scene, sigma);
    assert_eq!(used, CacheUse::Reused);
    // A render from the cached layers equals one that integrates the normals itself.
    let cached = RenderOptions {
        depth: Some(Arc::new(on_disk)),
        ..RenderOptions::default()
    };
    for style in ["halftone", "ssao", "chiaroscuro"] {
        let a = render(&scene, style, &cached).unwrap();
        let b = render(&scene, style, &RenderOptions::default()).unwrap();
        assert_eq!(a, b, "{style}");
    }
    // An edited depth in the cache changes the picture: the styles do read it.
    let mut edited = layers.clone();
    for v in edited.z.data.iter_mut().take(96 * 36) {
        *v += 40.0;
    }
    let e = RenderOptions {
        depth: Some(Arc::new(edited)),
        ..RenderOptions::default()
    };
    assert_ne!(
        render(&scene, "halftone", &e).unwrap(),
        render(&scene, "halftone", &cached).unwrap()
    );
}

#[test]
fn the_cli_writes_and_reuses_depth_exr() {
    let dir = tempfile::tempdir().unwrap();
    let scene = synthetic::demo(64, 48);
    rgbn::rgbn::exr_io::write_rgbn(&dir.path().join("rgbn.exr"), &scene).unwrap();
    let d = dir.path().to_str().unwrap();
    let out = dir.path().join("h.png");
    let o = out.to_str().unwrap();
    let first = common::run_json(&["render", d, "--style", "halftone", "--out", o]);
    assert_eq!(first["depth_cache"]["state"], "written", "{first}");
    let second = common::run_json(&[
        "render",
        d,
        "--style",
        "colour-relight*ssao",
        "--param",
        "depthlit.lights=pos:10,5,40",
        "--out",
        o,
    ]);
    assert_eq!(second["depth_cache"]["state"], "reused", "{second}");
    // Styles without depth leave the cache alone.
    let third = common::run_json(&["render", d, "--style", "toon", "--out", o]);
    assert!(third.get("depth_cache").is_none(), "{third}");
    assert!(image::open(&out).is_ok());
}
