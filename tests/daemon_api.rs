//! The daemon's HTTP API against the real binary: a session run to completion with every
//! output checked, replay against `rgbn solve`, hostile requests, and the token rules.

mod daemon_util;

use std::io::Read;
use std::net::TcpStream;
use std::path::Path;
use std::time::Duration;

use daemon_util::{request, request_huge, rgbn_json, sim_toml, tree, Station};
use rgbn::rgbn::{exr_io, png_out};
use serde_json::json;

fn is_png(b: &[u8]) -> bool {
    b.starts_with(b"\x89PNG\r\n\x1a\n")
}

/// Read server-sent events from `path` until `stop` matches the text so far (or 60 s).
fn read_events(st: &Station, path: &str, stop: impl Fn(&str) -> bool) -> String {
    use std::io::Write;
    let mut s = TcpStream::connect(st.addr).unwrap();
    s.set_read_timeout(Some(Duration::from_millis(500))).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {}\r\nAccept: text/event-stream\r\n\r\n",
        st.addr
    )
    .unwrap();
    let mut text = String::new();
    let t = std::time::Instant::now();
    let mut buf = [0u8; 8192];
    while t.elapsed() < Duration::from_secs(60) && !stop(&text) {
        if let Ok(n) = s.read(&mut buf) {
            if n == 0 {
                break;
            }
            text.push_str(&String::from_utf8_lossy(&buf[..n]));
        }
    }
    text
}

#[test]
fn a_session_runs_to_completion_over_http_and_writes_every_output() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("root");
    let st = Station::start(dir.path(), &sim_toml(&root, 12, 0, ""));

    // The pipeline's stage threads start alongside the HTTP server: give them a moment.
    let mut health = st.get("/api/health").json();
    let t0 = std::time::Instant::now();
    while health["status"] != "ok" && t0.elapsed() < std::time::Duration::from_secs(15) {
        std::thread::sleep(std::time::Duration::from_millis(50));
        health = st.get("/api/health").json();
    }
    assert_eq!(health["status"], "ok", "{health}");
    let devices = st.get("/api/devices").json();
    assert_eq!(devices["camera"]["width"], 160);
    assert_eq!(devices["dome"]["channels"], 12);
    let styles = st.get("/api/styles").json();
    assert!(styles["styles"].as_array().unwrap().iter().any(|s| s == "toon"));

    let r = st.post(
        "/api/sessions",
        &json!({"name": "vase-1", "styles": ["toon"], "exposure_us": 10000}),
    );
    assert_eq!(r.status, 201, "{}", r.text());
    assert_eq!(r.json()["state"], "queued");
    // A second session with the same name is a conflict.
    assert_eq!(st.post("/api/sessions", &json!({"name": "vase-1"})).status, 409);

    let v = st.wait_done("vase-1");
    assert_eq!(v["progress"]["frames_done"], 13);
    assert_eq!(v["progress"]["frames_total"], 13);
    assert_eq!(v["progress"]["fraction"], 1.0);
    assert_eq!(v["progress"]["eta_s"], 0.0);
    let checks = v["checks"].as_array().unwrap();
    assert_eq!(checks.len(), 13);
    assert_eq!(checks[0]["file"], "dark.png");
    assert_eq!(checks[12]["file"], "012.png");
    for c in checks {
        assert!(c["clipped_fraction"].as_f64().unwrap() >= 0.0);
        assert!(c["warnings"].is_array());
    }

    // Every output the record lists exists, is non-empty, decodes, and is served as on disk.
    let sdir = root.join("vase-1");
    let files: Vec<String> = v["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap().to_string())
        .collect();
    for want in [
        "lights.json",
        "lights.lp",
        "spheres.json",
        "calib-overlay.png",
        "normals.png",
        "albedo.png",
        "mask.png",
        "confidence.png",
        "edges.png",
        "rgbn.exr",
        "toon.png",
        "report.json",
    ] {
        assert!(files.iter().any(|f| f == want), "record lacks {want}: {files:?}");
    }
    for f in &files {
        let disk = std::fs::read(sdir.join("results").join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(!disk.is_empty(), "{f} is empty");
        if f.ends_with(".png") {
            image::load_from_memory(&disk).unwrap_or_else(|e| panic!("{f} does not decode: {e}"));
        }
        if f.ends_with(".json") {
            serde_json::from_slice::<serde_json::Value>(&disk).unwrap_or_else(|e| panic!("{f}: {e}"));
        }
        let served = st.get(&format!("/api/sessions/vase-1/files/results/{f}"));
        assert_eq!(served.status, 200, "{f}");
        assert_eq!(served.body, disk, "{f} served differs from disk");
    }
    assert_eq!(
        st.get("/api/sessions/vase-1/files/results/normals.png")
            .header("content-type"),
        Some("image/png")
    );
    let rgbn = exr_io::read_rgbn(&sdir.join("results/rgbn.exr")).unwrap();
    assert_eq!((rgbn.width, rgbn.height), (160, 120));
    assert!(rgbn.normal.iter().flatten().all(|x| x.is_finite()));
    assert!(rgbn.edges.is_some(), "rgbn.exr lacks the depth edges");

    // The solved normals agree with the simulator's ground truth.
    let (_, _, est) = png_out::read_normals_png(&sdir.join("results/normals.png")).unwrap();
    let (_, _, truth) = png_out::read_normals_png(&sdir.join("session/truth/normals.png")).unwrap();
    let mut err = Vec::new();
    for (e, t) in est.iter().zip(&truth) {
        if e != &[0.0; 3] && t != &[0.0; 3] {
            err.push(rgbn::geom::angle_deg_f32(*e, *t));
        }
    }
    err.sort_by(f64::total_cmp);
    assert!(err.len() > 3000, "only {} solved object pixels", err.len());
    let median = err[err.len() / 2];
    assert!(median < 5.0, "median normal error {median:.2}°");

    // The capture: 13 frames, each journaled once, manifest complete.
    let journal = std::fs::read_to_string(sdir.join("session/journal.jsonl")).unwrap();
    assert_eq!(journal.lines().count(), 13);
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sdir.join("session/manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["complete"], true);
    assert_eq!(manifest["frames"].as_array().unwrap().len(), 13);
    let listing = st.get("/api/sessions/vase-1/files").json();
    let paths: Vec<&str> = listing
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["path"].as_str().unwrap())
        .collect();
    for p in ["daemon.json", "session/dark.png", "session/012.png", "results/toon.png"] {
        assert!(paths.contains(&p), "listing lacks {p}");
    }
    assert!(
        !paths.iter().any(|p| p.contains("/.") || p.starts_with('.')),
        "hidden files listed"
    );

    // Live pictures.
    let frame = st.get("/api/sessions/vase-1/frame.png");
    assert_eq!(frame.status, 200);
    assert!(is_png(&frame.body));
    let preview = st.get("/api/sessions/vase-1/preview.png");
    assert_eq!(preview.status, 200);
    let p = image::load_from_memory(&preview.body).unwrap().to_rgb8();
    let coloured = p.pixels().filter(|px| px.0[2] > 140 && px.0 != [0, 0, 0]).count();
    assert!(coloured > 2000, "the live preview shows no normals ({coloured} px)");
    assert!(v["preview"]["frames"].as_u64().unwrap() >= 10, "{}", v["preview"]);

    // The event stream replays what happened: queued, frames, done.
    let ev = read_events(&st, "/api/events?since=0&session=vase-1", |t| {
        t.contains("\"state\":\"done\"")
    });
    assert!(ev.contains("event: session"), "{ev}");
    assert!(ev.contains("event: frame"), "{ev}");
    assert!(ev.contains("event: preview"), "{ev}");
    assert!(ev.contains("\"state\":\"done\""), "{ev}");

    // The list shows it; a clean SIGTERM stops the daemon.
    let list = st.get("/api/sessions").json();
    assert_eq!(list[0]["name"], "vase-1");
    assert_eq!(list[0]["state"], "done");
    assert!(st.stop().success());
}

#[test]
fn replay_of_a_recorded_folder_writes_the_bytes_rgbn_process_writes() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("root");
    std::fs::create_dir_all(&root).unwrap();
    let rec = root.join("recordings/rec");
    let rec_s = rec.to_str().unwrap();
    rgbn_json(&["capture", "--out", rec_s, "--size", "160x120", "--lights", "12"]);
    // A second recording without lights: the replay must calibrate, as `rgbn process` does.
    let raw = root.join("recordings/raw");
    std::fs::create_dir_all(&raw).unwrap();
    for e in std::fs::read_dir(&rec).unwrap().flatten() {
        if e.path().is_file() {
            std::fs::copy(e.path(), raw.join(e.file_name())).unwrap();
        }
    }
    rgbn_json(&["calibrate", rec_s, "--out", rec_s]);
    assert!(rec.join("lights.json").is_file());

    let st = Station::start(dir.path(), &sim_toml(&root, 12, 0, ""));
    for (name, source) in [("rp", "recordings/rec"), ("rp-raw", "recordings/raw")] {
        let r = st.post(
            "/api/replays",
            &json!({"name": name, "source": source, "styles": ["toon"]}),
        );
        assert_eq!(r.status, 201, "{}", r.text());
    }
    st.wait_done("rp");
    st.wait_done("rp-raw");

    let solved = dir.path().join("solved");
    rgbn_json(&["solve", rec_s, "--out", solved.to_str().unwrap()]);
    let ours = std::fs::read(root.join("rp/results/normals.png")).unwrap();
    let theirs = std::fs::read(solved.join("normals.png")).unwrap();
    assert_eq!(ours, theirs, "replay normals.png differs from rgbn solve");
    let a = exr_io::read_rgbn(&root.join("rp/results/rgbn.exr")).unwrap();
    let b = exr_io::read_rgbn(&solved.join("rgbn.exr")).unwrap();
    assert_eq!(a.normal, b.normal, "replay normals differ from rgbn solve");
    assert_eq!(a.mask, b.mask);

    // `rgbn process` of each folder writes the bytes the daemon's replay wrote, file for
    // file (the daemon adds only its report.json).
    for (session, folder) in [("rp", &rec), ("rp-raw", &raw)] {
        let processed = dir.path().join(format!("processed-{session}"));
        rgbn_json(&[
            "process",
            folder.to_str().unwrap(),
            "--out",
            processed.to_str().unwrap(),
            "--styles",
            "toon",
        ]);
        let ours = tree(&processed);
        let theirs: std::collections::BTreeMap<String, Vec<u8>> =
            tree(&root.join(session).join("results")).into_iter().collect();
        assert!(ours.len() >= 8, "{session}: process wrote only {} files", ours.len());
        for (name, bytes) in &ours {
            let Some(replayed) = theirs.get(name) else {
                panic!("{session}: the replay has no {name}");
            };
            assert!(
                replayed == bytes,
                "{session}: {name} differs between the replay and rgbn process"
            );
        }
        let extra: Vec<&String> = theirs.keys().filter(|k| !ours.iter().any(|(n, _)| n == *k)).collect();
        assert_eq!(extra, ["report.json"], "{session}: files only the replay wrote");
    }
    // The recordings themselves are untouched by a replay.
    assert!(!rec.join("results").exists());
}

/// Everything a hostile request must not be able to change.
fn snapshot(root: &Path, st: &Station) -> (Vec<(String, Vec<u8>)>, String) {
    let list = st.get("/api/sessions").json();
    (tree(root), list.to_string())
}

#[test]
fn hostile_requests_get_4xx_and_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("root");
    let st = Station::start(dir.path(), &sim_toml(&root, 12, 0, ""));
    assert_eq!(st.post("/api/sessions", &json!({"name": "ok"})).status, 201);
    st.wait_done("ok");
    // Something outside the root that a traversal would reach, and a symlink to it.
    std::fs::write(dir.path().join("secret.txt"), b"TOP-SECRET-CONTENT-42").unwrap();
    std::fs::create_dir_all(dir.path().join("outside")).unwrap();
    std::os::unix::fs::symlink(dir.path().join("outside"), root.join("ok/escape")).unwrap();
    std::os::unix::fs::symlink(dir.path().join("secret.txt"), root.join("ok/secret-link")).unwrap();
    let before = snapshot(&root, &st);

    let a = st.addr;
    let json_ct = [("Content-Type", "application/json")];
    let post = |path: &str, body: &str| request(a, "POST", path, &json_ct, Some(body.as_bytes()));
    let get = |path: &str| request(a, "GET", path, &[], None);
    let mut cases: Vec<(String, daemon_util::Response)> = vec![
        ("dotdot name".into(), post("/api/sessions", r#"{"name":"../evil"}"#)),
        ("slash name".into(), post("/api/sessions", r#"{"name":"a/b"}"#)),
        ("absolute name".into(), post("/api/sessions", r#"{"name":"/tmp/evil"}"#)),
        ("dot name".into(), post("/api/sessions", r#"{"name":".."}"#)),
        ("hidden name".into(), post("/api/sessions", r#"{"name":".hidden"}"#)),
        (
            "long name".into(),
            post("/api/sessions", &format!(r#"{{"name":"{}"}}"#, "a".repeat(300))),
        ),
        ("malformed json".into(), post("/api/sessions", r#"{"name": "x", "#)),
        ("not an object".into(), post("/api/sessions", r#"[1,2,3]"#)),
        (
            "unknown field".into(),
            post("/api/sessions", r#"{"name":"x","rm":"-rf"}"#),
        ),
        (
            "unknown style".into(),
            post("/api/sessions", r#"{"name":"x","styles":["toon","nope"]}"#),
        ),
        (
            "light out of range".into(),
            post("/api/sessions", r#"{"name":"x","lights":[0,99]}"#),
        ),
        (
            "light twice".into(),
            post("/api/sessions", r#"{"name":"x","lights":[1,1,2]}"#),
        ),
        ("no lights".into(), post("/api/sessions", r#"{"name":"x","lights":[]}"#)),
        (
            "zero exposure".into(),
            post("/api/sessions", r#"{"name":"x","exposure_us":0}"#),
        ),
        (
            "negative exposure".into(),
            post("/api/sessions", r#"{"name":"x","exposure_us":-5}"#),
        ),
        (
            "replay dotdot".into(),
            post("/api/replays", r#"{"name":"x","source":"../"}"#),
        ),
        (
            "replay dotdot deep".into(),
            post("/api/replays", r#"{"name":"x","source":"ok/../../outside"}"#),
        ),
        (
            "replay absolute".into(),
            post("/api/replays", r#"{"name":"x","source":"/etc"}"#),
        ),
        (
            "replay symlink out".into(),
            post("/api/replays", r#"{"name":"x","source":"ok/escape"}"#),
        ),
        (
            "replay missing".into(),
            post("/api/replays", r#"{"name":"x","source":"nothing-here"}"#),
        ),
        (
            "replay not an input".into(),
            post("/api/replays", r#"{"name":"x","source":"ok/results/lights.json"}"#),
        ),
        (
            "replay bad name".into(),
            post("/api/replays", r#"{"name":"../x","source":"ok/session"}"#),
        ),
        (
            "replay unknown style".into(),
            post(
                "/api/replays",
                r#"{"name":"x","source":"ok/session","styles":["nope"]}"#,
            ),
        ),
        ("file dotdot".into(), get("/api/sessions/ok/files/../../secret.txt")),
        (
            "file encoded dotdot".into(),
            get("/api/sessions/ok/files/..%2F..%2Fsecret.txt"),
        ),
        ("file absolute".into(), get("/api/sessions/ok/files//etc/passwd")),
        (
            "file encoded absolute".into(),
            get("/api/sessions/ok/files/%2Fetc%2Fpasswd"),
        ),
        ("file symlink out".into(), get("/api/sessions/ok/files/secret-link")),
        ("file dir symlink out".into(), get("/api/sessions/ok/files/escape/x")),
        ("file hidden".into(), get("/api/sessions/ok/files/.daemon.json.tmp-1")),
        ("session dotdot".into(), get("/api/sessions/..%2F..%2Fetc/files")),
        (
            "cancel dotdot".into(),
            request(a, "POST", "/api/sessions/..%2Fok/cancel", &[], None),
        ),
        (
            "resume done".into(),
            request(a, "POST", "/api/sessions/ok/resume", &[], None),
        ),
        (
            "cancel done".into(),
            request(a, "POST", "/api/sessions/ok/cancel", &[], None),
        ),
        (
            "resume missing".into(),
            request(a, "POST", "/api/sessions/nobody/resume", &[], None),
        ),
        (
            "wrong method".into(),
            request(a, "DELETE", "/api/sessions/ok", &[], None),
        ),
        ("unknown endpoint".into(), get("/api/../../etc/passwd")),
        ("events bad session".into(), get("/api/events?session=..%2Fx")),
    ];
    let huge = request_huge(a, "/api/sessions", 100 * 1024 * 1024);
    match huge {
        Some(r) => cases.push(("100 MB body".into(), r)),
        None => panic!("the 100 MB body got no answer at all"),
    }
    for (what, r) in &cases {
        assert!((400..500).contains(&r.status), "{what}: got {} {}", r.status, r.text());
        let v: serde_json::Value =
            serde_json::from_slice(&r.body).unwrap_or_else(|_| panic!("{what}: error is not JSON: {}", r.text()));
        assert!(v["error"].as_str().is_some_and(|m| !m.is_empty()), "{what}: {v}");
        assert!(!r.text().contains("TOP-SECRET"), "{what} leaked the secret");
    }
    let status_of = |w: &str| cases.iter().find(|(n, _)| n == w).unwrap().1.status;
    assert_eq!(status_of("100 MB body"), 413);
    assert_eq!(status_of("malformed json"), 400);
    assert_eq!(status_of("unknown style"), 400);
    assert_eq!(status_of("resume done"), 409);

    assert!(
        before == snapshot(&root, &st),
        "a hostile request changed the output root"
    );
    assert!(!dir.path().join("x").exists() && !dir.path().join("evil").exists());
    assert_eq!(
        std::fs::read(dir.path().join("secret.txt")).unwrap(),
        b"TOP-SECRET-CONTENT-42"
    );
    // The daemon is still healthy after all that.
    assert_eq!(st.get("/api/health").json()["status"], "ok");
}

#[test]
fn tokens_guard_the_api_and_a_public_address_needs_one() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("root");
    // A non-loopback address without a token refuses to start, with one clear line.
    let cfg = dir.path().join("open.toml");
    std::fs::write(&cfg, sim_toml(&root, 12, 0, "listen = \"0.0.0.0:7878\"")).unwrap();
    let out = std::process::Command::new(daemon_util::rgbn_bin())
        .args(["daemon", "--config", cfg.to_str().unwrap()])
        .env_remove("RGBN_DAEMON_TOKEN")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("refusing to listen on 0.0.0.0:7878 without a token"),
        "{err}"
    );
    assert!(!root.exists(), "a refused start must not touch the output root");
    // Also through --listen.
    let cfg2 = dir.path().join("loop.toml");
    std::fs::write(&cfg2, sim_toml(&root, 12, 0, "")).unwrap();
    let out = std::process::Command::new(daemon_util::rgbn_bin())
        .args(["daemon", "--config", cfg2.to_str().unwrap(), "--listen", "[::]:0"])
        .env_remove("RGBN_DAEMON_TOKEN")
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("without a token"));

    // With a token, it starts on every address, and every API call needs the token.
    let token = "correct-horse-battery-staple";
    let cfg3 = dir.path().join("token.toml");
    std::fs::write(&cfg3, sim_toml(&root, 12, 0, &format!("token = \"{token}\""))).unwrap();
    let st = Station::start_config(&cfg3, &["--listen", "0.0.0.0:0"]);
    let local = std::net::SocketAddr::from(([127, 0, 0, 1], st.addr.port()));
    let bearer = format!("Bearer {token}");
    assert_eq!(request(local, "GET", "/api/sessions", &[], None).status, 401);
    assert_eq!(
        request(
            local,
            "GET",
            "/api/sessions",
            &[("Authorization", "Bearer wrong-token-wrong-token")],
            None
        )
        .status,
        401
    );
    let r = request(
        local,
        "POST",
        "/api/sessions",
        &[("Content-Type", "application/json")],
        Some(br#"{"name":"t"}"#),
    );
    assert_eq!(r.status, 401);
    assert!(r.json()["error"].as_str().unwrap().contains("token"));
    assert!(!root.join("t").exists());
    assert_eq!(
        request(local, "GET", "/api/sessions", &[("Authorization", &bearer)], None).status,
        200
    );
    assert_eq!(
        request(local, "GET", &format!("/api/health?token={token}"), &[], None).status,
        200
    );
    // The console page itself carries no data and loads without the token.
    let page = request(local, "GET", "/", &[], None);
    assert_eq!(page.status, 200);
    assert!(page.text().contains("rgbn station"));
}

#[test]
fn sessions_queue_cancel_and_resume() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("root");
    // 30 ms per light keeps the first capture busy while the others wait.
    let st = Station::start(dir.path(), &sim_toml(&root, 12, 30_000, ""));
    for name in ["first", "second", "third"] {
        assert_eq!(st.post("/api/sessions", &json!({"name": name})).status, 201);
    }
    let v = daemon_util::poll_until(&st, "first", Duration::from_secs(60), |v| {
        v["progress"]["frames_done"].as_u64().unwrap_or(0) >= 3
    });
    assert_eq!(v["state"], "capturing");
    assert_eq!(st.get("/api/sessions/second").json()["state"], "queued");
    // A queued session stops at once and never touches the devices.
    let r = st.post("/api/sessions/second/cancel", &json!({}));
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["state"], "cancelled");
    // A capturing one stops at the next frame boundary, resumable.
    assert_eq!(st.post("/api/sessions/first/cancel", &json!({})).status, 200);
    let v = daemon_util::poll_until(&st, "first", Duration::from_secs(60), |v| v["state"] != "capturing");
    assert_eq!(v["state"], "cancelled", "{v}");
    let landed = v["progress"]["frames_done"].as_u64().unwrap();
    assert!(landed < 13, "cancel did not stop the capture ({landed} frames)");
    // The third runs next; then the two cancelled ones resume and finish.
    st.wait_done("third");
    assert!(
        !root.join("second/session").exists(),
        "a cancelled queued session captured"
    );
    for name in ["first", "second"] {
        let r = st.post(&format!("/api/sessions/{name}/resume"), &json!({}));
        assert_eq!(r.status, 202, "{}", r.text());
    }
    let v = st.wait_done("first");
    assert_eq!(v["runs"], 2);
    assert_eq!(v["checks"].as_array().unwrap().len(), 13);
    st.wait_done("second");
    let journal = std::fs::read_to_string(root.join("first/session/journal.jsonl")).unwrap();
    assert_eq!(journal.lines().count(), 13);
    // Frames of the cancelled-and-resumed session equal those of the uninterrupted one.
    for f in ["dark.png", "001.png", "007.png", "012.png"] {
        assert_eq!(
            std::fs::read(root.join("first/session").join(f)).unwrap(),
            std::fs::read(root.join("third/session").join(f)).unwrap(),
            "{f}"
        );
    }
}

#[test]
fn overexposed_frames_are_flagged_and_shown_magenta() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("root");
    let st = Station::start(dir.path(), &sim_toml(&root, 12, 0, ""));
    let r = st.post(
        "/api/sessions",
        &json!({"name": "hot", "exposure_us": 400_000, "lights": [0, 1, 2, 3], "styles": []}),
    );
    assert_eq!(r.status, 201, "{}", r.text());
    let v = daemon_util::poll_until(&st, "hot", Duration::from_secs(60), |v| {
        !matches!(v["state"].as_str(), Some("queued" | "capturing"))
    });
    let checks = v["checks"].as_array().unwrap();
    assert_eq!(checks.len(), 5);
    let clipped: Vec<_> = checks
        .iter()
        .filter(|c| {
            c["warnings"]
                .as_array()
                .unwrap()
                .iter()
                .any(|w| w.as_str().unwrap().contains("clipped"))
        })
        .collect();
    assert!(
        clipped.len() >= 4,
        "light frames at 40x exposure must be flagged: {checks:?}"
    );
    assert!(v["frames_with_warnings"].as_u64().unwrap() >= 4);
    let frame = image::load_from_memory(&st.get("/api/sessions/hot/frame.png").body)
        .unwrap()
        .to_rgb8();
    let magenta = frame.pixels().filter(|p| p.0 == [255, 0, 255]).count();
    assert!(magenta > 100, "clipped pixels are not shown ({magenta})");
}
