//! Every style on a 2048×1536 RGBN image (the synthetic demo scene with 2° of normal
//! noise and its depth-edge map). The bar is ≤ 1 s per style on the 2-core station.
//! `cargo bench --bench render` (add `-- toon` to run one style).

use criterion::{criterion_group, criterion_main, Criterion};

use rgbn::render::{render, RenderOptions, STYLES};
use rgbn::rgbn::synthetic;

fn styles(c: &mut Criterion) {
    let mut scene = synthetic::demo(2048, 1536);
    synthetic::add_normal_noise(&mut scene, 0.035, 1);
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
}

criterion_group!(benches, styles);
criterion_main!(benches);
