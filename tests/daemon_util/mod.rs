//! Helpers for the daemon tests: start the real `rgbn daemon` on an ephemeral port, a
//! minimal HTTP/1.1 client over `TcpStream` (so the tests see exactly what goes on the
//! wire, hostile requests included), and waiting on session states.
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;

/// The `rgbn` binary cargo built for this test run.
pub fn rgbn_bin() -> &'static str {
    env!("CARGO_BIN_EXE_rgbn")
}

/// A small, fast station: 160×120 sim frames, `lights` lights, `settle_us` per light.
pub fn sim_toml(root: &Path, lights: usize, settle_us: u32, extra: &str) -> String {
    format!(
        "output_root = {root:?}\n{extra}\n[sim]\nsize = \"160x120\"\nlights = {lights}\n[dome]\nsettle_us = {settle_us}\n",
        root = root.display().to_string()
    )
}

/// A running daemon.
pub struct Station {
    pub child: Child,
    pub addr: SocketAddr,
    pub config: PathBuf,
    log: Arc<Mutex<String>>,
}

impl Station {
    /// Write `toml` to `dir/station.toml` and start the daemon on 127.0.0.1:0.
    pub fn start(dir: &Path, toml: &str) -> Station {
        let config = dir.join("station.toml");
        std::fs::write(&config, toml).unwrap();
        Self::start_config(&config, &["--listen", "127.0.0.1:0"])
    }

    /// Start with an existing config file and extra arguments.
    pub fn start_config(config: &Path, args: &[&str]) -> Station {
        let mut child = Command::new(rgbn_bin())
            .arg("daemon")
            .arg("--config")
            .arg(config)
            .args(args)
            .env("RGBN_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn rgbn daemon");
        let stderr = child.stderr.take().unwrap();
        let log = Arc::new(Mutex::new(String::new()));
        let (tx, rx) = mpsc::channel();
        let sink = log.clone();
        std::thread::spawn(move || {
            let mut tx = Some(tx);
            for line in BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                if let Some(rest) = line.split("listening on http://").nth(1) {
                    let addr = rest.split_whitespace().next().unwrap_or("").to_string();
                    if let Some(t) = tx.take() {
                        t.send(addr).ok();
                    }
                }
                let mut l = sink.lock().unwrap();
                l.push_str(&line);
                l.push('\n');
            }
        });
        let addr = match rx.recv_timeout(Duration::from_secs(60)) {
            Ok(a) => a.parse().expect("listen address"),
            Err(_) => {
                child.kill().ok();
                child.wait().ok();
                panic!("the daemon did not start: {}", log.lock().unwrap());
            }
        };
        Station {
            child,
            addr,
            config: config.to_path_buf(),
            log,
        }
    }

    pub fn log(&self) -> String {
        self.log.lock().unwrap().clone()
    }

    /// SIGKILL: no chance to clean up anything.
    pub fn kill9(mut self) {
        self.child.kill().ok();
        self.child.wait().ok();
    }

    /// SIGTERM and wait for a clean exit.
    pub fn stop(mut self) -> std::process::ExitStatus {
        Command::new("kill")
            .arg("-TERM")
            .arg(self.child.id().to_string())
            .status()
            .unwrap();
        let t = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s;
            }
            if t.elapsed() > Duration::from_secs(30) {
                self.child.kill().ok();
                panic!("the daemon did not stop on SIGTERM");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    pub fn get(&self, path: &str) -> Response {
        request(self.addr, "GET", path, &[], None)
    }

    pub fn post(&self, path: &str, body: &Value) -> Response {
        let b = serde_json::to_vec(body).unwrap();
        request(
            self.addr,
            "POST",
            path,
            &[("Content-Type", "application/json")],
            Some(&b),
        )
    }

    /// The session's JSON, waiting (server side) until it stopped.
    pub fn wait_done(&self, name: &str) -> Value {
        let r = self.get(&format!("/api/sessions/{name}/wait?timeout_s=240"));
        assert_eq!(r.status, 200, "wait {name}: {}", r.text());
        let v = r.json();
        assert_eq!(
            v["state"],
            "done",
            "session {name} did not finish: {v}\ndaemon log:\n{}",
            self.log()
        );
        v
    }
}

impl Drop for Station {
    fn drop(&mut self) {
        self.child.kill().ok();
        self.child.wait().ok();
    }
}

/// An HTTP response.
#[derive(Debug)]
pub struct Response {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl Response {
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }

    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.text()))
    }

    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
}

fn parse_response(raw: &[u8]) -> Response {
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .unwrap_or_else(|| panic!("no HTTP header in {:?}", String::from_utf8_lossy(raw)));
    let head = String::from_utf8_lossy(&raw[..split]).into_owned();
    let mut lines = head.lines();
    let status = lines
        .next()
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|s| s.parse().ok())
        .expect("status line");
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .collect();
    let mut body = raw[split + 4..].to_vec();
    let chunked = headers
        .iter()
        .any(|(k, v)| k.eq_ignore_ascii_case("transfer-encoding") && v.contains("chunked"));
    if chunked {
        let mut out = Vec::new();
        let mut rest = &body[..];
        while let Some(nl) = rest.windows(2).position(|w| w == b"\r\n") {
            let size = usize::from_str_radix(String::from_utf8_lossy(&rest[..nl]).trim(), 16).unwrap_or(0);
            if size == 0 {
                break;
            }
            out.extend_from_slice(&rest[nl + 2..nl + 2 + size]);
            rest = &rest[nl + 2 + size + 2..];
        }
        body = out;
    }
    Response { status, headers, body }
}

/// One request on a fresh connection (`Connection: close`), raw path included as given;
/// `Host` is the address unless `headers` give one.
pub fn request(addr: SocketAddr, method: &str, path: &str, headers: &[(&str, &str)], body: Option<&[u8]>) -> Response {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(10)).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(300))).unwrap();
    let mut head = format!("{method} {path} HTTP/1.1\r\nConnection: close\r\n");
    if !headers.iter().any(|(k, _)| k.eq_ignore_ascii_case("host")) {
        head.push_str(&format!("Host: {addr}\r\n"));
    }
    for (k, v) in headers {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    if let Some(b) = body {
        head.push_str(&format!("Content-Length: {}\r\n", b.len()));
    }
    head.push_str("\r\n");
    s.write_all(head.as_bytes()).unwrap();
    if let Some(b) = body {
        s.write_all(b).unwrap();
    }
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).expect("read response");
    parse_response(&raw)
}

/// Send a body of `len` bytes, streaming it while reading the answer on another thread:
/// a server that refuses early may close before the body is all sent.
pub fn request_huge(addr: SocketAddr, path: &str, len: usize) -> Option<Response> {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(10)).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let head = format!(
        "POST {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {len}\r\n\r\n"
    );
    s.write_all(head.as_bytes()).unwrap();
    let mut reader = s.try_clone().unwrap();
    let read = std::thread::spawn(move || {
        let mut raw = Vec::new();
        let mut buf = [0u8; 4096];
        loop {
            match reader.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => raw.extend_from_slice(&buf[..n]),
                Err(_) => break,
            }
        }
        raw
    });
    let chunk = vec![b' '; 64 * 1024];
    let mut sent = 0;
    while sent < len {
        let n = chunk.len().min(len - sent);
        if s.write_all(&chunk[..n]).is_err() {
            break;
        }
        sent += n;
    }
    s.shutdown(std::net::Shutdown::Write).ok();
    let raw = read.join().unwrap();
    (!raw.is_empty()).then(|| parse_response(&raw))
}

/// Poll the session until `pred` holds (or panic after `timeout`).
pub fn poll_until(st: &Station, name: &str, timeout: Duration, pred: impl Fn(&Value) -> bool) -> Value {
    let t = Instant::now();
    loop {
        let r = st.get(&format!("/api/sessions/{name}"));
        if r.status == 200 {
            let v = r.json();
            if pred(&v) {
                return v;
            }
        }
        if t.elapsed() > timeout {
            panic!("timed out waiting on {name}; daemon log:\n{}", st.log());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Every file under `dir` with its bytes, relative paths sorted.
pub fn tree(dir: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(base: &Path, d: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        let Ok(rd) = std::fs::read_dir(d) else { return };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                let rel = p.strip_prefix(base).unwrap().to_string_lossy().into_owned();
                out.push((rel, std::fs::read(&p).unwrap_or_default()));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

/// Run the `rgbn` CLI with `--json`, returning its JSON (panics with stderr on failure).
pub fn rgbn_json(args: &[&str]) -> Value {
    let out = Command::new(rgbn_bin()).args(args).arg("--json").output().unwrap();
    assert!(
        out.status.success(),
        "rgbn {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}
