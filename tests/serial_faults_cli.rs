//! `rgbn capture --dome serial:PORT` at default settings against `rgbn dome-sim` on a
//! line that garbles and drops 5% of the bytes each way, with a controller reset and a
//! port reopen, on many fault seeds: every capture completes with every frame, and each
//! frame shows its own light (the simulated camera renders what the controller lit, so
//! the frames equal, byte for byte, those of a capture on the simulated dome).
#![cfg(unix)]

use std::io::BufRead as _;
use std::path::Path;
use std::process::{Command, Stdio};

const SEEDS: u64 = 20;
const LIGHTS: usize = 12;

/// One capture through the binaries; `Err` with what went wrong.
fn capture_on_seed(seed: u64, dir: &Path, reference: &Path) -> Result<(), String> {
    let bin = env!("CARGO_BIN_EXE_rgbn");
    let mut sim = Command::new(bin)
        .args(["dome-sim", "--channels", &LIGHTS.to_string()])
        .args([
            "--garble",
            "0.025",
            "--drop",
            "0.025",
            "--reset-at",
            "5",
            "--reopen-at",
            "9",
        ])
        .args(["--seed", &seed.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|e| format!("dome-sim: {e}"))?;
    let mut port = String::new();
    let read = std::io::BufReader::new(sim.stdout.take().unwrap()).read_line(&mut port);
    let out = dir.join(format!("s{seed}"));
    let result = read.map_err(|e| e.to_string()).and_then(|_| {
        Command::new(bin)
            .args(["capture", "--camera", "sim", "--lights", &LIGHTS.to_string()])
            .args(["--size", "64x48", "--json", "--dome"])
            .arg(format!("serial:{}", port.trim()))
            .arg("--out")
            .arg(&out)
            .output()
            .map_err(|e| e.to_string())
    });
    sim.kill().ok();
    sim.wait().ok();
    let o = result?;
    if !o.status.success() {
        return Err(String::from_utf8_lossy(&o.stderr)
            .lines()
            .last()
            .unwrap_or("")
            .to_string());
    }
    let frames = std::fs::read_dir(&out)
        .map_err(|e| e.to_string())?
        .flatten()
        .filter(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            n.ends_with(".png") && n.starts_with(|c: char| c.is_ascii_digit())
        })
        .count();
    if frames != LIGHTS {
        return Err(format!("{frames} light frames, expected {LIGHTS}"));
    }
    let names = std::iter::once("dark.png".to_string()).chain((1..=LIGHTS).map(|k| format!("{k:03}.png")));
    for name in names {
        let got = std::fs::read(out.join(&name)).map_err(|e| format!("{name}: {e}"))?;
        let want = std::fs::read(reference.join(&name)).map_err(|e| format!("reference {name}: {e}"))?;
        if got != want {
            return Err(format!("{name} is not the frame of its own light"));
        }
    }
    Ok(())
}

/// The same session on the simulated dome: the frames every serial run must equal.
fn reference_capture(dir: &Path) -> std::path::PathBuf {
    let out = dir.join("reference");
    let o = Command::new(env!("CARGO_BIN_EXE_rgbn"))
        .args([
            "capture",
            "--camera",
            "sim",
            "--dome",
            "sim",
            "--lights",
            &LIGHTS.to_string(),
        ])
        .args(["--size", "64x48", "--json", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    out
}

#[test]
fn default_settings_ride_a_faulty_line_on_every_seed() {
    let dir = tempfile::tempdir().unwrap();
    let reference = reference_capture(dir.path());
    let reference = reference.as_path();
    let failures: Vec<String> = std::thread::scope(|s| {
        let runs: Vec<_> = (1..=SEEDS)
            .collect::<Vec<_>>()
            .chunks(4)
            .map(|chunk| {
                let chunk = chunk.to_vec();
                let dir = dir.path();
                s.spawn(move || {
                    chunk
                        .into_iter()
                        .filter_map(|seed| {
                            capture_on_seed(seed, dir, reference)
                                .err()
                                .map(|e| format!("seed {seed}: {e}"))
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        runs.into_iter().flat_map(|r| r.join().unwrap()).collect()
    });
    assert!(
        failures.is_empty(),
        "{} of {SEEDS} seeds failed:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
