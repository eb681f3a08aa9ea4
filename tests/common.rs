//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `rgbn` binary cargo built for this test run.
pub fn rgbn() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rgbn"))
}

/// Run `rgbn args...` and return its output.
pub fn run(args: &[&str]) -> Output {
    rgbn().args(args).output().expect("run rgbn")
}

/// Run with `--json` and parse the one JSON object on stdout; panics with stderr on failure.
pub fn run_json(args: &[&str]) -> serde_json::Value {
    let mut a: Vec<&str> = args.to_vec();
    a.push("--json");
    let out = run(&a);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "rgbn {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<&str> = stdout.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "--json must print exactly one line, got {stdout}");
    serde_json::from_str(lines[0]).expect("stdout is JSON")
}

/// Run `rgbn args...`, expect it to fail with exactly one `error: ...` line on stderr that
/// contains `needle`.
pub fn one_line_error(args: &[&str], needle: &str) {
    let o = run(args);
    assert!(!o.status.success(), "{args:?} should fail");
    let err = String::from_utf8_lossy(&o.stderr);
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "one line on stderr, got: {err}");
    assert!(
        lines[0].starts_with("error: ") && lines[0].contains(needle),
        "{needle:?} not in {err}"
    );
}

/// `../shared/data/psmImages`, or `None` (with a printed reason) when absent.
pub fn psm_images() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/psmImages");
    if p.is_dir() {
        Some(p)
    } else {
        eprintln!("skipping: {} is absent", p.display());
        None
    }
}
