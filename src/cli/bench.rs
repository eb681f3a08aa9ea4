//! `rgbn bench solve` (and `rgbn bench edges`): the solvers' (or the depth-edge
//! detector's) speed as ns per pixel·light sample, against one streaming pass (a sum over
//! every sample) of the same stack in the same run, on a synthetic stack generated in
//! memory (so any size can be timed without disk I/O).
//! Also reports the process's peak resident memory against the stack's bytes.

use std::time::Instant;

use anyhow::bail;
use clap::Args;
use serde_json::json;

use rgbn::ps::edges::{self, EdgeOptions};
use rgbn::ps::{self, Method, SolveOptions};
use rgbn::sim::synth;

#[derive(Debug, Clone, Args)]
pub struct BenchArgs {
    /// Stage to time: `solve` (the solvers of --method) or `edges` (depth edges).
    #[arg(value_name = "STAGE", default_value = "solve")]
    pub stage: String,
    #[arg(long, default_value_t = 1024)]
    pub width: usize,
    #[arg(long, default_value_t = 768)]
    pub height: usize,
    #[arg(long, default_value_t = 32)]
    pub lights: usize,
    /// Rounds: each times the streaming pass and each solver once. The fastest run of
    /// each is reported, and each solver's ratio to the stream round by round (median
    /// and least), which on a shared machine follows the neighbours' load less.
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// Which solvers `solve` times: ls, robust or both.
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

/// Wall and CPU seconds of one run of `f`, and its result.
fn timed<T>(f: impl FnOnce() -> T) -> (f64, f64, T) {
    let c = cpu_seconds();
    let t = Instant::now();
    let v = f();
    let wall = t.elapsed().as_secs_f64();
    let cpu = match (c, cpu_seconds()) {
        (Some(a), Some(b)) => b - a,
        _ => f64::NAN,
    };
    (wall, cpu, v)
}

/// The timings of one stage over the rounds: wall and CPU seconds per round.
#[derive(Debug, Default)]
struct Runs {
    wall: Vec<f64>,
    cpu: Vec<f64>,
}

impl Runs {
    fn push(&mut self, wall: f64, cpu: f64) {
        self.wall.push(wall);
        self.cpu.push(cpu);
    }

    /// The fastest round's wall time and that round's CPU time.
    fn best(&self) -> (f64, f64) {
        let i = (0..self.wall.len())
            .min_by(|&a, &b| self.wall[a].total_cmp(&self.wall[b]))
            .expect("at least one round");
        (self.wall[i], self.cpu[i])
    }

    /// Median and least of this stage's wall time over the stream's, round by round.
    fn paired(&self, stream: &Runs) -> (f64, f64) {
        let mut r: Vec<f64> = self.wall.iter().zip(&stream.wall).map(|(a, b)| a / b).collect();
        r.sort_by(f64::total_cmp);
        let n = r.len();
        let median = if n % 2 == 1 {
            r[n / 2]
        } else {
            0.5 * (r[n / 2 - 1] + r[n / 2])
        };
        (median, r[0])
    }
}

/// One timed streaming pass into `runs`; its checksum.
fn stream_once(stack: &rgbn::stack::Stack, runs: &mut Runs) -> u64 {
    let (wall, cpu, sum) = timed(|| ps::stream::sum_all(stack));
    runs.push(wall, cpu);
    sum
}

/// One stage timed by the bench.
#[derive(Debug, Clone, Copy)]
enum Timed {
    Solve(Method),
    Edges,
}

impl Timed {
    fn name(self) -> &'static str {
        match self {
            Timed::Solve(Method::Ls) => "ls",
            Timed::Solve(Method::Robust) => "robust",
            Timed::Edges => "edges",
        }
    }
}

pub fn run(args: &BenchArgs) -> anyhow::Result<serde_json::Value> {
    let methods =
        || -> anyhow::Result<Vec<Method>> {
            Ok(match args.method.as_str() {
                "both" => vec![Method::Ls, Method::Robust],
                m => vec![Method::parse(m)
                    .ok_or_else(|| anyhow::anyhow!("unknown --method {m:?}; known: ls, robust, both"))?],
            })
        };
    let stages: Vec<Timed> = match args.stage.as_str() {
        "solve" => methods()?.into_iter().map(Timed::Solve).collect(),
        "edges" => vec![Timed::Edges],
        s => bail!("unknown bench stage {s:?}; known: solve, edges"),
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
    // The stages run in rounds, the stream and each stage once per round, in
    // alternating order: on a shared machine the neighbours' load drifts, and a ratio
    // of two runs taken side by side follows it less than a ratio of two best-of runs
    // taken minutes apart. Each result is dropped before the next run starts, so the
    // peak memory is one stage's, not two.
    let rounds = args.repeat.max(1);
    let mut stream = Runs::default();
    let mut runs: Vec<Runs> = stages.iter().map(|_| Runs::default()).collect();
    let mut sum = 0;
    let mut quality: Vec<serde_json::Map<String, serde_json::Value>> = vec![Default::default(); stages.len()];
    for round in 0..rounds {
        if round % 2 == 0 {
            sum = stream_once(&stack, &mut stream);
        }
        for (i, &stage) in stages.iter().enumerate() {
            let last = round + 1 == rounds;
            let name = stage.name();
            match stage {
                Timed::Solve(method) => {
                    let opts = SolveOptions {
                        method,
                        ..Default::default()
                    };
                    let (wall, cpu, res) = timed(|| ps::solve(&stack, &lights, None, &opts));
                    let (rgbn, stats) = res?;
                    runs[i].push(wall, cpu);
                    if last {
                        let q = &mut quality[i];
                        q.insert(
                            format!("{name}_normal_mae_deg"),
                            ::rgbn::rgbn::accuracy::normal_error(&rgbn, &truth, &every)
                                .mean_deg
                                .into(),
                        );
                        q.insert(
                            format!("{name}_reweighted_fraction"),
                            (stats.reweighted as f64 / stats.pixels as f64).into(),
                        );
                        q.insert(format!("{name}_mean_irls_iterations"), stats.mean_iterations.into());
                    }
                }
                Timed::Edges => {
                    let (wall, cpu, res) =
                        timed(|| edges::depth_edges(&stack, &lights, &every, &EdgeOptions::default()));
                    let e = res?;
                    runs[i].push(wall, cpu);
                    if last {
                        let n = e.strength.iter().filter(|&&s| s > 0.0).count();
                        quality[i].insert("edges_pixels".into(), n.into());
                    }
                }
            }
        }
        if round % 2 == 1 {
            sum = stream_once(&stack, &mut stream);
        }
    }
    let (stream_s, stream_cpu) = stream.best();
    let mut out = json!({
        "stage": args.stage,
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
    for ((stage, runs), q) in stages.iter().zip(&runs).zip(quality) {
        let name = stage.name();
        let (secs, cpu) = runs.best();
        let (paired, paired_min) = runs.paired(&stream);
        out[format!("{name}_s")] = secs.into();
        out[format!("{name}_ns_per_sample")] = (secs * 1e9 / samples).into();
        out[format!("{name}_vs_stream")] = (secs / stream_s).into();
        out[format!("{name}_vs_stream_paired_median")] = paired.into();
        out[format!("{name}_vs_stream_paired_min")] = paired_min.into();
        out[format!("{name}_cpu_s")] = cpu.into();
        out[format!("{name}_cpu_ns_per_sample")] = (cpu * 1e9 / samples).into();
        out[format!("{name}_cpu_vs_stream")] = (cpu / stream_cpu).into();
        for (k, v) in q {
            out[k] = v;
        }
    }
    if let Some(rss) = peak_rss_bytes() {
        out["peak_rss_bytes"] = rss.into();
        out["peak_rss_vs_stack"] = (rss as f64 / stack_bytes).into();
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::Runs;

    fn runs(wall: &[f64]) -> Runs {
        Runs {
            wall: wall.to_vec(),
            cpu: wall.iter().map(|w| 2.0 * w).collect(),
        }
    }

    /// The paired ratio is taken round by round, not best over best: a stage that was
    /// slow only while the stream was slow too scores by the ratio of the two.
    #[test]
    fn ratios_pair_the_rounds() {
        let stream = runs(&[1.0, 2.0, 1.0, 4.0]);
        let solve = runs(&[3.0, 4.0, 3.5, 8.0]);
        assert_eq!(solve.best(), (3.0, 6.0));
        // Ratios 3, 2, 3.5, 2: median 2.5, least 2 (best over best would be 3).
        assert_eq!(solve.paired(&stream), (2.5, 2.0));
        let odd = runs(&[2.0, 6.0, 3.0]);
        assert_eq!(odd.paired(&runs(&[1.0, 2.0, 1.0])), (3.0, 2.0));
    }
}
