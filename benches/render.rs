//! Every style on a 2048×1536 RGBN image (the synthetic demo scene with 2° of normal
//! noise and its depth-edge map). The bar is ≤ 1 s per style on the 2-core station.
//! `cargo bench --bench render` (add `-- toon` to run one style).
//!
//! The depth-lit styles are measured twice: as every style (the normals integrated in the
//! render, "cold"), and in `render_2048x1536_cached_depth` with the depth layers given,
//! as a render from a folder with a current `depth.exr` has them.
//!
//! `RENDER_ONCE=1 cargo bench --bench render [-- STYLE...]` skips criterion and prints
//! one wall-clock and process-CPU time per style, for a quick look on a loaded machine.

use criterion::{criterion_group, Criterion};

use std::sync::Arc;

use rgbn::render::{render, uses_depth, RenderOptions, STYLES};
use rgbn::rgbn::depth_layers::DepthLayers;
use rgbn::rgbn::{synthetic, Rgbn};

/// The allocator the binary runs with (see `rgbn::huge_pages`).
#[global_allocator]
static ALLOCATOR: rgbn::huge_pages::HugePages = rgbn::huge_pages::HugePages;

fn scene() -> Rgbn {
    let mut scene = synthetic::demo(2048, 1536);
    synthetic::add_normal_noise(&mut scene, 0.035, 1);
    scene
}

fn styles(c: &mut Criterion) {
    let scene = scene();
    let opts = RenderOptions::default();
    let mut g = c.benchmark_group("render_2048x1536");
    g.sample_size(10);
    g.warm_up_time(std::time::Duration::from_millis(100));
    g.measurement_time(std::time::Duration::from_secs(1));
    for style in STYLES {
        g.bench_function(*style, |b| {
            b.iter(|| render(&scene, style, &opts).expect("style renders"))
        });
    }
    g.finish();
    let cached = cached_options(&scene);
    let mut g = c.benchmark_group("render_2048x1536_cached_depth");
    g.sample_size(10);
    g.warm_up_time(std::time::Duration::from_millis(100));
    g.measurement_time(std::time::Duration::from_secs(1));
    for style in STYLES.iter().filter(|s| uses_depth(s, &opts)) {
        g.bench_function(*style, |b| {
            b.iter(|| render(&scene, style, &cached).expect("style renders"))
        });
    }
    g.finish();
}

/// Options holding the scene's depth layers, as read from `depth.exr`.
fn cached_options(scene: &Rgbn) -> RenderOptions {
    let mut opts = RenderOptions::default();
    let sigma = opts.params.depthlit.base_sigma_px;
    opts.depth = Some(Arc::new(DepthLayers::from_rgbn(scene, sigma)));
    opts
}

/// User + system CPU seconds of this process so far (all threads), from /proc.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the parenthesised command name; utime and stime are the 12th and 13th.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |k: usize| f.get(k).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

fn once() {
    let scene = scene();
    let opts = RenderOptions::default();
    let filters: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with('-')).collect();
    for style in STYLES {
        if !filters.is_empty() && !filters.iter().any(|f| style.contains(f.as_str())) {
            continue;
        }
        let (t0, c0) = (std::time::Instant::now(), cpu_seconds());
        render(&scene, style, &opts).expect("style renders");
        let (wall, cpu) = (t0.elapsed().as_secs_f64(), cpu_seconds() - c0);
        println!("{style:<18} wall {wall:6.3} s  cpu {cpu:6.3} s");
    }
    let cached = cached_options(&scene);
    for style in STYLES.iter().filter(|s| uses_depth(s, &opts)) {
        if !filters.is_empty() && !filters.iter().any(|f| style.contains(f.as_str())) {
            continue;
        }
        let (t0, c0) = (std::time::Instant::now(), cpu_seconds());
        render(&scene, style, &cached).expect("style renders");
        let (wall, cpu) = (t0.elapsed().as_secs_f64(), cpu_seconds() - c0);
        println!("{style:<18} wall {wall:6.3} s  cpu {cpu:6.3} s  (depth cached)");
    }
}

criterion_group!(benches, styles);

fn main() {
    if std::env::var_os("RENDER_ONCE").is_some() {
        once();
    } else {
        benches();
        Criterion::default().configure_from_args().final_summary();
    }
}
