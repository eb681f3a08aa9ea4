//! The `rgbn` command line: parses, calls the library, prints.

mod cli;

use std::io::Write;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Exit status of a runtime failure: a device, the disk, a cancelled run.
const EXIT_FAILURE: u8 = 1;
/// Exit status of bad usage or bad input (clap's own for a malformed command line).
const EXIT_USAGE: u8 = 2;

/// Image-sized buffers in transparent huge pages (see `rgbn::huge_pages`).
#[global_allocator]
static ALLOCATOR: rgbn::huge_pages::HugePages = rgbn::huge_pages::HugePages;

/// rgbn: a capture-to-render photometric-stereo station.
///
/// Drives a camera and a light dome (or the simulator), calibrates lights from a mirror
/// and a white sphere, solves robust photometric stereo into an RGBN image (colour +
/// normal per pixel) and renders illustrations from it.
#[derive(Debug, Parser)]
#[command(
    name = "rgbn",
    version,
    propagate_version = true,
    after_help = "Exit status: 0 done; 1 the work failed (a device, the disk, a cancelled run); \
                  2 bad usage or bad input (flags, files, data that cannot be calibrated or solved)."
)]
struct Cli {
    /// Print exactly one JSON object on stdout (logs go to stderr).
    #[arg(long, global = true)]
    json: bool,
    /// More log output on stderr (-v info, -vv debug).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The whole station on the simulator: capture, calibrate, solve, render, and accuracy against ground truth.
    Demo(cli::demo::DemoArgs),
    /// Write a synthetic session (or DiLiGenT folder) with ground truth in truth/.
    Sim(cli::sim::SimArgs),
    /// Run (or resume) a capture session with a camera and a dome.
    Capture(cli::capture::CaptureArgs),
    /// Find the spheres and write lights.lp, lights.json, spheres.json and calib-overlay.png.
    Calibrate(cli::calibrate::CalibrateArgs),
    /// Solve photometric stereo: normals.png, albedo.png, mask.png, confidence.png, rgbn.exr.
    Solve(cli::solve::SolveArgs),
    /// Render illustrations from an RGBN folder.
    Render(cli::render::RenderArgs),
    /// Calibrate if the input has no lights, then solve and render the default styles.
    Process(cli::process::ProcessArgs),
    /// The station service: owns the devices, runs sessions from a queue, serves the HTTP API and console.
    Daemon(cli::daemon::DaemonArgs),
    /// List cameras (formats, frame sizes, controls) and serial ports.
    Devices(cli::devices::DevicesArgs),
    /// The dome controller's logic behind a pseudo-terminal, with fault injection; prints the port path.
    DomeSim(cli::dome_sim::DomeSimArgs),
    /// Time a hot stage against a streaming pass over the same data (`rgbn bench solve`, `rgbn bench edges`).
    Bench(cli::bench::BenchArgs),
}

fn run(cli: &Cli) -> anyhow::Result<serde_json::Value> {
    match &cli.command {
        Command::Demo(a) => cli::demo::run(a, cli.json),
        Command::Sim(a) => cli::sim::run(a, cli.json),
        Command::Capture(a) => cli::capture::run(a, cli.json),
        Command::Calibrate(a) => cli::calibrate::run(a),
        Command::Solve(a) => cli::solve::run(a),
        Command::Render(a) => cli::render::run(a),
        Command::Process(a) => cli::process::run(a),
        Command::Daemon(a) => cli::daemon::run(a),
        Command::Devices(a) => cli::devices::run(a),
        Command::DomeSim(a) => cli::dome_sim::run(a, cli.json),
        Command::Bench(a) => cli::bench::run(a),
    }
}

/// Write the summary of a result (not `--json`): one `key: value` line per field.
fn write_human(out: &mut impl Write, v: &serde_json::Value) -> std::io::Result<()> {
    if let Some(obj) = v.as_object() {
        for (k, val) in obj {
            match val {
                serde_json::Value::Array(a) if a.len() > 6 => writeln!(out, "{k}: {} items", a.len())?,
                serde_json::Value::String(s) => writeln!(out, "{k}: {s}")?,
                other => writeln!(out, "{k}: {other}")?,
            }
        }
    }
    out.flush()
}

/// Exit status of a failure: [`EXIT_USAGE`] when the command line or its input is at
/// fault, [`EXIT_FAILURE`] when the work itself failed (a device, the disk).
fn exit_code(e: &anyhow::Error) -> u8 {
    for cause in e.chain() {
        if let Some(err) = cause.downcast_ref::<rgbn::Error>() {
            return match err {
                rgbn::Error::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => EXIT_USAGE,
                rgbn::Error::Io { .. } | rgbn::Error::Device { .. } | rgbn::Error::Cancelled => EXIT_FAILURE,
                _ => EXIT_USAGE,
            };
        }
        if cause.downcast_ref::<std::io::Error>().is_some() {
            return EXIT_FAILURE;
        }
    }
    EXIT_USAGE
}

/// Whether an error is a write to a closed pipe (`rgbn ... | head -1`).
fn is_broken_pipe(e: &std::io::Error) -> bool {
    e.kind() == std::io::ErrorKind::BrokenPipe
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let level = match cli.verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_env("RGBN_LOG").unwrap_or_else(|_| level.into()))
        .with_target(false)
        .without_time()
        .init();
    let result = run(&cli);
    let mut stdout = std::io::stdout().lock();
    match result {
        Ok(v) => {
            let written = if cli.json {
                writeln!(stdout, "{v}").and_then(|()| stdout.flush())
            } else {
                write_human(&mut stdout, &v)
            };
            match written {
                // The reader has what it wanted: the work is done.
                Err(e) if is_broken_pipe(&e) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: cannot write to stdout: {e}");
                    ExitCode::from(EXIT_FAILURE)
                }
                Ok(()) => ExitCode::SUCCESS,
            }
        }
        Err(e) => {
            let msg = format!("{e:#}").replace('\n', " ");
            eprintln!("error: {msg}");
            if cli.json {
                // The error is on stderr already; a closed stdout changes nothing.
                let _ = writeln!(stdout, "{}", serde_json::json!({"error": msg})).and_then(|()| stdout.flush());
            }
            ExitCode::from(exit_code(&e))
        }
    }
}
