//! Exit status: 0 done, 1 the work failed, 2 bad usage or bad input; a closed stdout
//! ends the command quietly.

mod common;

use std::process::Stdio;

#[test]
fn help_documents_the_exit_status() {
    let o = common::run(&["--help"]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("Exit status: 0 done; 1 the work failed"), "{text}");
}

#[test]
fn usage_and_input_errors_exit_2_runtime_failures_exit_1() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("o");
    let o = common::run(&["solve", "--no-such-flag"]);
    assert_eq!(o.status.code(), Some(2));
    let missing = t.path().join("missing");
    let o = common::run(&["solve", missing.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    // A session whose output cannot be written: the input is fine, the disk refuses.
    let d = t.path().join("ball");
    common::run_json(&[
        "sim",
        "--scene",
        "sphere",
        "--diligent",
        "--lights",
        "6",
        "--size",
        "64x48",
        "--out",
        d.to_str().unwrap(),
    ]);
    let blocker = t.path().join("file");
    std::fs::write(&blocker, b"not a folder").unwrap();
    let o = common::run(&[
        "solve",
        d.to_str().unwrap(),
        "--out",
        blocker.join("sub").to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(stderr.starts_with("error: "), "{stderr}");
}

#[test]
fn a_closed_pipe_ends_quietly() {
    for json in [false, true] {
        let mut cmd = common::rgbn();
        cmd.args(["render", "--list-params"]);
        if json {
            cmd.arg("--json");
        }
        let mut child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
        // The reader goes away before the command prints (as `| head -0` would).
        drop(child.stdout.take());
        let o = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(0), "json {json}: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
}
