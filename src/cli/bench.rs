//! `rgbn bench solve`: the solver's speed as ns per pixel·light sample, against one
//! streaming pass (a sum over every sample) of the same stack in the same run, on a
//! synthetic stack generated in memory (so any size can be timed without disk I/O).
//! Also reports the process's peak resident memory against the stack's bytes.

use std::time::Instant;

use anyhow::bail;
use clap::Args;
use serde_json::json;

use rgbn::ps::{self, synth, Method, SolveOptions};

#[derive(Debug, Clone, Args)]
pub struct BenchArgs {
    /// Stage to time (only `solve`).
    #[arg(value_name = "STAGE", default_value = "solve")]
    pub stage: String,
    #[arg(long, default_value_t = 1024)]
    pub width: usize,
    #[arg(long, default_value_t = 768)]
    pub height: usize,
    #[arg(long, default_value_t = 32)]
    pub lights: usize,
    /// Timed runs of each; the fastest is reported (the others absorb cache warm-up and
    /// other processes' noise).
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// Which solvers to time: ls, robust or both.
    #[arg(long, default_value = "both")]
    pub method: String,
}

/// Peak resident set size of this process in bytes (Linux `VmHWM`), if known.
fn peak_rss_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// CPU time of every thread of this process in seconds (Linux schedstat, ns
/// resolution), if known. On a shared machine wall time measures the other tenants too;
/// CPU time measures the work.
fn cpu_seconds() -> Option<f64> {
    let mut total = 0.0;
    for t in std::fs::read_dir("/proc/self/task").ok()?.flatten() {
        let s = std::fs::read_to_string(t.path().join("schedstat")).ok()?;
        total += s.split_whitespace().next()?.parse::<f64>().ok()?;
    }
    Some(total / 1e9)
}

/// Fastest wall time of `n` runs, the CPU time of that run, and its result.
fn best_of<T>(n: usize, mut f: impl FnMut() -> T) -> (f64, f64, T) {
    let mut best = (f64::INFINITY, f64::NAN);
    let mut out = None;
    for _ in 0..n.max(1) {
        let c = cpu_seconds();
        let t = Instant::now();
        let v = f();
        let wall = t.elapsed().as_secs_f64();
        let cpu = match (c, cpu_seconds()) {
            (Some(a), Some(b)) => b - a,
            _ => f64::NAN,
        };
        if wall < best.0 {
            best = (wall, cpu);
        }
        out = Some(v);
    }
    (best.0, best.1, out.expect("at least one run"))
}

pub fn run(args: &BenchArgs) -> anyhow::Result<serde_json::Value> {
    if args.stage != "solve" {
        bail!("unknown bench stage {:?}; known: solve", args.stage);
    }
    let methods: Vec<Method> = match args.method.as_str() {
        "both" => vec![Method::Ls, Method::Robust],
        m => vec![Method::parse(m).ok_or_else(|| anyhow::anyhow!("unknown --method {m:?}; known: ls, robust, both"))?],
    };
    if !(8..=16384).contains(&args.width) || !(8..=16384).contains(&args.height) || !(3..=1000).contains(&args.lights) {
        bail!("--width/--height must be 8..16384 and --lights 3..1000");
    }
    let t = Instant::now();
    let (stack, lights) = synth::stack(args.width, args.height, args.lights, 7)?;
    let generate_s = t.elapsed().as_secs_f64();
    let samples = (stack.pixels() * stack.len()) as f64;
    let stack_bytes = stack.sample_bytes() as f64;
    let truth = synth::normals(args.width, args.height);
    let every: Vec<bool> = vec![true; stack.pixels()];
    let (stream_s, stream_cpu, sum) = best_of(args.repeat, || ps::stream::sum_all(&stack));
    let mut out = json!({
        "stage": "solve",
        "width": args.width,
        "height": args.height,
        "lights": args.lights,
        "channels": stack.channels,
        "bits": 16,
        "threads": rayon::current_num_threads(),
        "samples": samples,
        "stack_bytes": stack_bytes,
        "generate_s": generate_s,
        "stream_s": stream_s,
        "stream_ns_per_sample": stream_s * 1e9 / samples,
        "stream_gb_per_s": stack_bytes / stream_s / 1e9,
        "stream_cpu_s": stream_cpu,
        "stream_checksum": sum,
        "repeat": args.repeat,
    });
    for m in methods {
        let name = match m {
            Method::Ls => "ls",
            Method::Robust => "robust",
        };
        let opts = SolveOptions {
            method: m,
            ..Default::default()
        };
        let (secs, cpu, res) = best_of(args.repeat, || ps::solve(&stack, &lights, None, &opts));
        let (rgbn, stats) = res?;
        out[format!("{name}_s")] = secs.into();
        out[format!("{name}_ns_per_sample")] = (secs * 1e9 / samples).into();
        out[format!("{name}_vs_stream")] = (secs / stream_s).into();
        out[format!("{name}_cpu_s")] = cpu.into();
        out[format!("{name}_cpu_ns_per_sample")] = (cpu * 1e9 / samples).into();
        out[format!("{name}_cpu_vs_stream")] = (cpu / stream_cpu).into();
        out[format!("{name}_normal_mae_deg")] = ps::mean_angular_error(&rgbn, &truth, &every).into();
        out[format!("{name}_reweighted_fraction")] = (stats.reweighted as f64 / stats.pixels as f64).into();
        out[format!("{name}_mean_irls_iterations")] = stats.mean_iterations.into();
    }
    if let Some(rss) = peak_rss_bytes() {
        out["peak_rss_bytes"] = rss.into();
        out["peak_rss_vs_stack"] = (rss as f64 / stack_bytes).into();
    }
    Ok(out)
}
