//! Crash safety of the daemon, through the real binary: `kill -9` anywhere in a session,
//! and a full disk.

mod daemon_util;

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use daemon_util::{poll_until, rgbn_json, sim_toml, Station};
use rgbn::stack::session;
use serde_json::json;

const LIGHTS: usize = 12;

/// The frame files of a capture folder (`dark.png`, `001.png`, ...) and their bytes.
fn frames(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .filter_map(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            (n.ends_with(".png") && !n.starts_with('.')).then(|| (n, std::fs::read(e.path()).unwrap()))
        })
        .collect();
    out.sort();
    out
}

/// What must hold at every instant: each journal line parses and vouches for a frame
/// whose bytes match, and no slot is journaled twice.
fn check_journal_invariants(dir: &Path, when: &str) {
    let Ok(text) = std::fs::read_to_string(dir.join(session::JOURNAL)) else {
        return;
    };
    let valid = session::read_journal(dir).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let parsed = lines
        .iter()
        .filter(|l| serde_json::from_str::<serde_json::Value>(l).is_ok())
        .count();
    assert!(parsed + 1 >= lines.len(), "{when}: more than one torn journal line");
    assert_eq!(
        valid.len(),
        parsed,
        "{when}: a journal line vouches for a frame that does not match"
    );
    let slots: BTreeSet<usize> = valid.iter().map(|e| e.slot).collect();
    assert_eq!(slots.len(), valid.len(), "{when}: a slot is journaled twice");
}

/// A small deterministic generator, so a failing run can be repeated with RGBN_TEST_SEED.
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0 >> 33
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

#[test]
fn kill_9_at_ten_random_points_then_resume_matches_an_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    // 20 ms settle per light: a capture of ~0.3 s that the kills can land inside.
    let settle = 20_000;
    let total = LIGHTS + 1;

    // The uninterrupted run.
    let ref_root = dir.path().join("ref");
    std::fs::create_dir_all(dir.path().join("a")).unwrap();
    let st = Station::start(&dir.path().join("a"), &sim_toml(&ref_root, LIGHTS, settle, ""));
    assert_eq!(st.post("/api/sessions", &json!({"name": "s"})).status, 201);
    let ref_view = st.wait_done("s");
    st.kill9();
    let reference = frames(&ref_root.join("s/session"));
    assert_eq!(reference.len(), total);
    let ref_normals = std::fs::read(ref_root.join("s/results/normals.png")).unwrap();
    // The daemon's frames are the ones `rgbn capture` takes with the same plan.
    let cli = dir.path().join("cli");
    rgbn_json(&[
        "capture",
        "--out",
        cli.to_str().unwrap(),
        "--size",
        "160x120",
        "--lights",
        &LIGHTS.to_string(),
    ]);
    assert_eq!(frames(&cli), reference, "daemon frames differ from rgbn capture");

    // Ten kills: six at random frame counts during the capture, then four in randomly
    // chosen processing stages (calibrate, solve + edges + write, render), each after a
    // small random delay once its target is reached. The delay puts a kill anywhere
    // around its target: mid-frame, mid-journal line, mid-write of an output.
    let seed = std::env::var("RGBN_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| std::process::id() as u64 ^ 0x9E37_79B9);
    eprintln!("kill points seed {seed} (set RGBN_TEST_SEED to repeat)");
    let mut rng = Lcg(seed);
    eprintln!("reference stage timings: {}", ref_view["timings_s"]);
    let mut capture_targets: Vec<u64> = (0..6).map(|_| rng.below(total as u64)).collect();
    capture_targets.sort_unstable();
    let mut targets: Vec<(u64, u64)> = Vec::new();
    for t in capture_targets {
        targets.push((t, rng.below(15_000)));
    }
    for _ in 0..4 {
        // Targets past `total` are the processing stages: calibrating, solving, rendering.
        targets.push((total as u64 + 1 + rng.below(3), rng.below(3_000)));
    }
    let root = dir.path().join("crash");
    std::fs::create_dir_all(dir.path().join("b")).unwrap();
    let toml = sim_toml(&root, LIGHTS, settle, "");
    let mut killed_before_done = 0;
    let mut states_at_kill = Vec::new();
    for (i, &(target, delay_us)) in targets.iter().enumerate() {
        let st = Station::start(&dir.path().join("b"), &toml);
        if i == 0 {
            assert_eq!(st.post("/api/sessions", &json!({"name": "s"})).status, 201);
        } else {
            // auto_resume has queued it already; resuming again must change nothing.
            let r = st.post("/api/sessions/s/resume", &json!({}));
            let done = r.status == 409 && r.text().contains("already done");
            assert!(
                r.status == 202 || done,
                "resume after restart {i}: {} {}",
                r.status,
                r.text()
            );
        }
        let v = poll_until(&st, "s", Duration::from_secs(120), |v| {
            let done = v["progress"]["frames_done"].as_u64().unwrap_or(0);
            let reached = match v["state"].as_str().unwrap_or("") {
                "calibrating" => total as u64 + 1,
                "solving" => total as u64 + 2,
                "rendering" => total as u64 + 3,
                "done" | "failed" => u64::MAX,
                _ => done,
            };
            reached >= target
        });
        assert_ne!(v["state"], "failed", "restart {i}: {v}");
        std::thread::sleep(Duration::from_micros(delay_us));
        let state = st.get("/api/sessions/s").json()["state"]
            .as_str()
            .unwrap_or("?")
            .to_string();
        st.kill9();
        if state != "done" {
            killed_before_done += 1;
        }
        states_at_kill.push(format!("{target}+{}ms:{state}", delay_us / 1000));
        check_journal_invariants(&root.join("s/session"), &format!("after kill {i}"));
    }
    eprintln!("kills at target:state = {states_at_kill:?}");
    assert!(
        killed_before_done >= 8,
        "too few kills landed inside the session: {states_at_kill:?}"
    );

    // Restart once more: the session completes.
    let st = Station::start(&dir.path().join("b"), &toml);
    let r = st.post("/api/sessions/s/resume", &json!({}));
    assert!(r.status == 202 || r.status == 409, "{}", r.text());
    let v = st.wait_done("s");
    assert!(v["runs"].as_u64().unwrap() >= 2, "{v}");
    let sdir = root.join("s/session");
    check_journal_invariants(&sdir, "at the end");
    let journal = session::read_journal(&sdir).unwrap();
    assert_eq!(journal.len(), total, "every frame journaled once");
    let journal_text = std::fs::read_to_string(sdir.join(session::JOURNAL)).unwrap();
    assert_eq!(
        journal_text.lines().count(),
        total,
        "no duplicate or stale journal lines"
    );
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sdir.join("manifest.json")).unwrap()).unwrap();
    let listed: Vec<&str> = manifest["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["file"].as_str().unwrap())
        .collect();
    assert_eq!(listed.len(), total);
    assert_eq!(
        listed.iter().collect::<BTreeSet<_>>().len(),
        total,
        "a frame is listed twice"
    );
    assert_eq!(frames(&sdir), reference, "frames differ from the uninterrupted run");
    assert_eq!(
        std::fs::read(root.join("s/results/normals.png")).unwrap(),
        ref_normals,
        "normals differ from the uninterrupted run"
    );
    assert_eq!(v["checks"].as_array().unwrap().len(), total);
    let leftovers: Vec<String> = daemon_util::tree(&root.join("s"))
        .into_iter()
        .map(|(p, _)| p)
        .filter(|p| p.contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
}

/// A tmpfs mounted for the test's lifetime.
struct Tmpfs(std::path::PathBuf);
impl Drop for Tmpfs {
    fn drop(&mut self) {
        Command::new("umount").arg("-l").arg(&self.0).status().ok();
    }
}

fn free_bytes(p: &Path) -> u64 {
    let out = Command::new("df")
        .args(["--output=avail", "-B1"])
        .arg(p)
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .nth(1)
        .and_then(|l| l.trim().parse().ok())
        .unwrap()
}

#[test]
fn a_full_disk_fails_the_session_clearly_and_it_resumes_once_space_is_freed() {
    let dir = tempfile::tempdir().unwrap();
    let mnt = dir.path().join("mnt");
    std::fs::create_dir_all(&mnt).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=4m", "tmpfs"])
        .arg(&mnt)
        .output();
    match mounted {
        Ok(o) if o.status.success() => {}
        Ok(o) => {
            eprintln!(
                "skipping: cannot mount a tmpfs to fill ({})",
                String::from_utf8_lossy(&o.stderr).trim()
            );
            return;
        }
        Err(e) => {
            eprintln!("skipping: no mount command ({e})");
            return;
        }
    }
    let _guard = Tmpfs(mnt.clone());
    let root = mnt.join("root");
    let st = Station::start(dir.path(), &sim_toml(&root, LIGHTS, 0, ""));
    // Leave room for about three frames (one is ~100 KB), then fill the rest.
    let filler = mnt.join("filler");
    let leave = 330_000;
    let fill = free_bytes(&mnt).saturating_sub(leave);
    std::fs::write(&filler, vec![0u8; fill as usize]).unwrap();

    assert_eq!(st.post("/api/sessions", &json!({"name": "full"})).status, 201);
    let v = poll_until(&st, "full", Duration::from_secs(60), |v| {
        !matches!(v["state"].as_str(), Some("queued" | "capturing"))
    });
    assert_eq!(v["state"], "failed", "{v}");
    let err = v["error"].as_str().unwrap();
    assert!(err.starts_with("capture: disk full: "), "{err}");
    assert!(err.contains("No space left on device"), "{err}");
    assert_eq!(err.lines().count(), 1);
    let sdir = root.join("full/session");
    check_journal_invariants(&sdir, "on a full disk");
    let landed = session::read_journal(&sdir).unwrap().len();
    assert!((1..LIGHTS + 1).contains(&landed), "{landed} frames landed");
    let temporaries: Vec<String> = daemon_util::tree(&root)
        .into_iter()
        .map(|(p, _)| p)
        .filter(|p| p.contains(".tmp-"))
        .collect();
    assert!(temporaries.is_empty(), "a failed write left {temporaries:?}");
    // The record on disk is still valid JSON (written atomically, or not at all).
    serde_json::from_slice::<serde_json::Value>(&std::fs::read(root.join("full/daemon.json")).unwrap()).unwrap();

    // Free space and resume: the session completes with the frames an unhindered run takes.
    std::fs::remove_file(&filler).unwrap();
    let r = st.post("/api/sessions/full/resume", &json!({}));
    assert_eq!(r.status, 202, "{}", r.text());
    let v = st.wait_done("full");
    assert!(v["error"].is_null());
    let cli = dir.path().join("cli");
    rgbn_json(&[
        "capture",
        "--out",
        cli.to_str().unwrap(),
        "--size",
        "160x120",
        "--lights",
        &LIGHTS.to_string(),
    ]);
    assert_eq!(
        frames(&sdir),
        frames(&cli),
        "frames after the full disk differ from a clean capture"
    );
    assert_eq!(session::read_journal(&sdir).unwrap().len(), LIGHTS + 1);
    st.kill9();
}

#[test]
fn sigterm_mid_capture_exits_within_a_second_and_the_session_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("root");
    // 100 ms per light: a 4 s capture that the signal lands in the middle of.
    let lights = 40;
    let toml = sim_toml(&root, lights, 100_000, "");
    let st = Station::start(dir.path(), &toml);
    assert_eq!(st.post("/api/sessions", &json!({"name": "s"})).status, 201);
    let v = poll_until(&st, "s", Duration::from_secs(60), |v| {
        v["progress"]["frames_done"].as_u64().unwrap_or(0) >= 5
    });
    assert_eq!(v["state"], "capturing", "{v}");
    let t = std::time::Instant::now();
    let status = st.stop();
    let took = t.elapsed();
    assert!(status.success(), "exit {status:?}");
    assert!(
        took < Duration::from_secs(1),
        "SIGTERM took {took:?} to stop the daemon"
    );
    let journaled = frames(&root.join("s/session")).len();
    assert!(
        journaled < lights + 1,
        "the capture had not finished: {journaled} frames"
    );
    // The next start resumes it and completes the plan.
    let st = Station::start_config(&dir.path().join("station.toml"), &["--listen", "127.0.0.1:0"]);
    st.wait_done("s");
    assert_eq!(frames(&root.join("s/session")).len(), lights + 1);
}
