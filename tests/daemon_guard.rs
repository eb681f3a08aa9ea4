//! The daemon in a browser's world, over HTTP against the real binary: bodies must be
//! JSON, `Host` must name the station, other origins are refused unless allowed, every
//! refusal is JSON stating the rule, and the documented `curl` examples work.

mod daemon_util;

use std::path::Path;

use daemon_util::{request, request_huge, sim_toml, Station};

const SESSION: &[u8] = br#"{"name":"s1","lights":[0,1],"styles":["toon"]}"#;

fn error_of(r: &daemon_util::Response) -> String {
    assert!(
        r.header("content-type")
            .is_some_and(|v| v.starts_with("application/json")),
        "{} {}",
        r.status,
        r.text()
    );
    r.json()["error"].as_str().expect("an error field").to_string()
}

fn no_sessions(st: &Station, root: &Path) {
    assert_eq!(st.get("/api/sessions").json().as_array().map(Vec::len), Some(0));
    assert!(!root.join("s1").exists(), "a refused request created a session");
}

#[test]
fn non_json_bodies_foreign_hosts_and_other_origins_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("root");
    let extra = "allowed_hosts = [\"station.lab\"]\nallowed_origins = [\"https://viewer.lab\"]";
    let st = Station::start(dir.path(), &sim_toml(&root, 4, 0, extra));
    let a = st.addr;
    let port = a.port().to_string();

    // A form or a "simple" cross-origin fetch sends text/plain.
    for ct in [Some("text/plain"), Some("application/x-www-form-urlencoded"), None] {
        let headers: Vec<(&str, &str)> = ct.map(|c| ("Content-Type", c)).into_iter().collect();
        let r = request(a, "POST", "/api/sessions", &headers, Some(SESSION));
        assert_eq!(r.status, 415, "{ct:?}: {}", r.text());
        assert!(error_of(&r).contains("Content-Type: application/json"), "{}", r.text());
    }
    no_sessions(&st, &root);

    // DNS rebinding: a foreign name resolved to this address.
    for host in [
        "evil.example",
        &format!("evil.example:{port}"),
        &format!("localhost:{}", a.port() + 1),
    ] {
        let r = request(a, "GET", "/api/sessions", &[("Host", host)], None);
        assert_eq!(r.status, 403, "{host}: {}", r.text());
        assert!(error_of(&r).contains("allowed_hosts"), "{}", r.text());
        assert_eq!(request(a, "GET", "/", &[("Host", host)], None).status, 403);
    }
    for host in [
        format!("localhost:{port}"),
        format!("127.0.0.1:{port}"),
        format!("Station.Lab:{port}"),
    ] {
        let r = request(a, "GET", "/api/health", &[("Host", &host)], None);
        assert_eq!(r.status, 200, "{host}: {}", r.text());
    }

    // Another page's origin, with a JSON body it is allowed to send after a preflight.
    let json = ("Content-Type", "application/json");
    let r = request(
        a,
        "POST",
        "/api/sessions",
        &[json, ("Origin", "http://evil.example")],
        Some(SESSION),
    );
    assert_eq!(r.status, 403, "{}", r.text());
    assert!(error_of(&r).contains("cross-origin request from \"http://evil.example\" refused"));
    no_sessions(&st, &root);
    let r = request(
        a,
        "OPTIONS",
        "/api/sessions",
        &[("Origin", "http://evil.example")],
        None,
    );
    assert_eq!(r.status, 403);
    assert!(r.header("access-control-allow-origin").is_none());

    // The allowed origin gets its preflight and CORS headers.
    let viewer = ("Origin", "https://viewer.lab");
    let r = request(a, "OPTIONS", "/api/sessions", &[viewer], None);
    assert_eq!(r.status, 204, "{}", r.text());
    assert_eq!(r.header("access-control-allow-origin"), Some("https://viewer.lab"));
    let r = request(a, "GET", "/api/sessions", &[viewer], None);
    assert_eq!(r.status, 200);
    assert_eq!(r.header("access-control-allow-origin"), Some("https://viewer.lab"));

    // The console's own origin is not cross-origin.
    let own = format!("http://{a}");
    let r = request(a, "POST", "/api/sessions", &[json, ("Origin", &own)], Some(SESSION));
    assert_eq!(r.status, 201, "{}", r.text());

    // 413 states the limit.
    let r = request_huge(a, "/api/replays", 1024 * 1024).expect("an answer to a 1 MB body");
    assert_eq!(r.status, 413);
    assert!(error_of(&r).contains("the limit is 65536 bytes"), "{}", r.text());
}

#[test]
fn the_bearer_scheme_is_case_insensitive() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("root");
    let token = "correct-horse-battery-staple";
    let st = Station::start(dir.path(), &sim_toml(&root, 4, 0, &format!("token = \"{token}\"")));
    for scheme in ["Bearer", "bearer", "BEARER"] {
        let auth = format!("{scheme} {token}");
        let r = request(st.addr, "GET", "/api/sessions", &[("Authorization", &auth)], None);
        assert_eq!(r.status, 200, "{scheme}: {}", r.text());
    }
    let r = request(
        st.addr,
        "GET",
        "/api/sessions",
        &[("Authorization", &format!("Basic {token}"))],
        None,
    );
    assert_eq!(r.status, 401);
}

#[test]
fn the_documented_curl_examples_work() {
    if !std::process::Command::new("curl")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
    {
        eprintln!("skipping: no curl in PATH");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("root");
    let st = Station::start(dir.path(), &sim_toml(&root, 8, 0, ""));
    let doc = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/daemon.md")).unwrap();
    let lines: Vec<&str> = doc.lines().filter(|l| l.starts_with("curl ")).collect();
    assert!(lines.len() >= 3, "the examples are in docs/daemon.md");
    let local = format!("localhost:{}", st.addr.port());
    for line in &lines {
        // What a shell pipes the answer into is not the daemon's part.
        let cmd = line.split(" | ").next().unwrap().replace("localhost:7878", &local);
        let o = std::process::Command::new("sh")
            .arg("-c")
            .arg(format!("{cmd} -f -S -o /dev/null -w '%{{http_code}}'"))
            .current_dir(dir.path())
            .output()
            .expect("run sh");
        let code = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success() && code.starts_with('2'),
            "{cmd}: {code} {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
}

#[test]
fn listen_and_token_settings_name_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("root");
    let config = dir.path().join("station.toml");
    std::fs::write(&config, sim_toml(&root, 4, 0, "")).unwrap();
    // `localhost:PORT` is a loopback listen address.
    let st = Station::start_config(&config, &["--listen", "localhost:0"]);
    assert!(st.addr.ip().is_loopback(), "{}", st.addr);
    assert_eq!(st.get("/api/health").status, 200);
    drop(st);
    // A short token from the environment is blamed on the environment.
    let o = std::process::Command::new(daemon_util::rgbn_bin())
        .args(["daemon", "--config", config.to_str().unwrap()])
        .env("RGBN_DAEMON_TOKEN", "short")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("the API token from RGBN_DAEMON_TOKEN has 5 characters"),
        "{err}"
    );
}
