//! The operator console's script, run in Node against the real daemon with a minimal
//! DOM (`tests/data/console-harness.js`): opening a finished session by its link shows
//! its results without a script error, and a failure shows as an error. Skips (with the
//! reason) when no `node` is installed.

mod daemon_util;

use std::path::Path;
use std::process::Command;

use daemon_util::{sim_toml, Station};
use serde_json::{json, Value};

fn node() -> bool {
    let ok = Command::new("node")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        eprintln!("skipping: no node in PATH");
    }
    ok
}

/// Run the console on `query` against `st` for `wait_ms` and return what it showed.
fn console(st: &Station, query: &str, wait_ms: u32) -> Value {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    let o = Command::new("node")
        .arg(here.join("tests/data/console-harness.js"))
        .arg(here.join("src/daemon/console/console.js"))
        .arg(format!("http://{}", st.addr))
        .arg(query)
        .arg(wait_ms.to_string())
        .output()
        .expect("run node");
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "node failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("harness output {out:?}: {e}"))
}

#[test]
fn a_finished_session_opened_by_its_link_shows_its_results() {
    if !node() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("root");
    let st = Station::start(dir.path(), &sim_toml(&root, 8, 0, ""));
    let r = st.post("/api/sessions", &json!({"name": "vase-1", "styles": ["toon"]}));
    assert_eq!(r.status, 201, "{}", r.text());
    st.wait_done("vase-1");
    let v = console(&st, "?session=vase-1", 1500);
    assert_eq!(v["errors"], json!([]), "{v}");
    assert_eq!(v["health_class"], "pill ok", "{v}");
    let captions: Vec<&str> = v["captions"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    for c in ["normals", "albedo", "toon"] {
        assert!(captions.contains(&c), "results lack {c}: {v}");
    }
}

#[test]
fn a_failure_shows_as_an_error() {
    if !node() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("root");
    let token = "correct-horse-battery-staple";
    let st = Station::start(dir.path(), &sim_toml(&root, 4, 0, &format!("token = \"{token}\"")));
    // No token given, none typed at the prompt: every call is refused.
    let v = console(&st, "", 800);
    assert_eq!(v["health_class"], "pill error", "{v}");
    assert!(v["health"].as_str().unwrap().contains("token"), "{v}");
}
