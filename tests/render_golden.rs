//! Golden images: every style on small simulated RGBN inputs (sphere, cylinder, box with a
//! step, built from analytic normals) compared with `tests/data/render/*.png`.
//! `REGENERATE=1 cargo test --test render_golden` rewrites the goldens; without it a
//! missing golden is a failure, so the test cannot pass vacuously.

use std::path::PathBuf;

use rgbn::render::{render, RenderOptions, STYLES};
use rgbn::rgbn::synthetic;
use rgbn::rgbn::Rgbn;

fn scenes() -> Vec<(&'static str, Rgbn)> {
    let mut noisy_sphere = synthetic::sphere(96, 72, 30.0);
    synthetic::add_normal_noise(&mut noisy_sphere, 0.03, 9);
    vec![
        ("sphere", noisy_sphere),
        ("cylinder", synthetic::cylinder(96, 72, 26.0)),
        ("box", synthetic::box_with_step(96, 72)),
    ]
}

fn golden_path(scene: &str, style: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/render")
        .join(format!("{scene}-{style}.png"))
}

#[test]
fn every_style_matches_its_golden() {
    let regenerate = std::env::var("REGENERATE").is_ok_and(|v| v == "1");
    let opts = RenderOptions::default();
    let mut failures = Vec::new();
    for (scene, rgbn) in scenes() {
        for style in STYLES {
            let pic = render(&rgbn, style, &opts).unwrap_or_else(|e| panic!("{scene}/{style}: {e}"));
            let path = golden_path(scene, style);
            if regenerate {
                pic.save(&path).unwrap();
                continue;
            }
            let Ok(golden) = image::open(&path) else {
                failures.push(format!(
                    "{scene}/{style}: no golden at {} (run with REGENERATE=1)",
                    path.display()
                ));
                continue;
            };
            let golden = golden.to_rgb8();
            if golden.dimensions() != pic.dimensions() {
                failures.push(format!(
                    "{scene}/{style}: size {:?} vs {:?}",
                    pic.dimensions(),
                    golden.dimensions()
                ));
                continue;
            }
            // Tolerate rounding differences between machines (rayon reduction order,
            // libm), not changes in the picture.
            let diffs: Vec<i32> = pic
                .as_raw()
                .iter()
                .zip(golden.as_raw())
                .map(|(a, b)| (i32::from(*a) - i32::from(*b)).abs())
                .collect();
            let mean = diffs.iter().sum::<i32>() as f64 / diffs.len() as f64;
            let big = diffs.iter().filter(|&&d| d > 24).count();
            if mean > 0.5 || big > diffs.len() / 500 {
                failures.push(format!("{scene}/{style}: mean |Δ| {mean:.3}, {big} values off by > 24"));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn styles_differ_from_each_other_and_show_the_object() {
    // A golden that is blank or identical to another style would hide a broken style.
    let mut rgbn = synthetic::demo(96, 72);
    synthetic::add_normal_noise(&mut rgbn, 0.03, 2);
    let opts = RenderOptions::default();
    let pics: Vec<_> = STYLES.iter().map(|s| (s, render(&rgbn, s, &opts).unwrap())).collect();
    for (s, p) in &pics {
        let corner = p.get_pixel(1, 1).0;
        let drawn = p.pixels().filter(|px| px.0 != corner).count();
        assert!(drawn > 100, "{s}: only {drawn} pixels differ from the paper");
    }
    for i in 0..pics.len() {
        for j in i + 1..pics.len() {
            assert!(
                pics[i].1.as_raw() != pics[j].1.as_raw(),
                "{} == {}",
                pics[i].0,
                pics[j].0
            );
        }
    }
}
