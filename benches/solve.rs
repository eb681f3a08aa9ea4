//! Criterion benchmark of the solvers and the depth-edge detector against a streaming
//! pass over the same stack (`cargo bench --bench solve`). `rgbn bench solve` and
//! `rgbn bench edges` report the same ratios as JSON for any stack size.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};

use rgbn::ps::edges::{self, EdgeOptions};
use rgbn::ps::{self, Method, SolveOptions};
use rgbn::sim::synth;

/// The allocator the binary runs with (see `rgbn::huge_pages`).
#[global_allocator]
static ALLOCATOR: rgbn::huge_pages::HugePages = rgbn::huge_pages::HugePages;

fn bench(c: &mut Criterion) {
    let (w, h, k) = (512, 384, 32);
    let (stack, lights) = synth::stack(w, h, k, 7).expect("synthetic stack");
    let mut g = c.benchmark_group("solve_512x384x32");
    g.sample_size(10);
    // One element = one pixel·light sample, so criterion prints samples per second.
    g.throughput(Throughput::Elements((w * h * k) as u64));
    g.bench_function("stream_pass", |b| b.iter(|| ps::stream::sum_all(&stack)));
    for (name, method) in [("ls", Method::Ls), ("robust", Method::Robust)] {
        let opts = SolveOptions {
            method,
            ..Default::default()
        };
        g.bench_function(name, |b| {
            b.iter(|| ps::solve(&stack, &lights, None, &opts).expect("solve"))
        });
    }
    let every = vec![true; stack.pixels()];
    g.bench_function("edges", |b| {
        b.iter(|| edges::depth_edges(&stack, &lights, &every, &EdgeOptions::default()).expect("edges"))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
