//! The operator console in headless Chromium: load the page, start a sim session from
//! it, wait for the session to finish, take a screenshot, and find the finished
//! session's normal map in the screenshot.
//!
//! The page's `?autostart=NAME` mode starts the session and adds an image that the
//! daemon answers only once the session is done (`wait?file=results/normals.png`), so the
//! page's load event — which Chromium's `--screenshot` waits for — comes after the
//! results are on screen. Skips (with the reason) when no Chromium is installed.

mod daemon_util;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use daemon_util::{sim_toml, Station};

fn find_chromium() -> Option<String> {
    ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find_map(|c| {
            Command::new(c)
                .arg("--version")
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
                .ok()
                .filter(|s| s.success())
                .map(|_| c.to_string())
        })
}

/// Where `normals` (shown at `scale`× in the page) appears in `shot`, with the fraction
/// of probe points that matched there.
fn locate(shot: &image::RgbImage, normals: &image::RgbImage, scale: u32) -> (u32, u32, f64) {
    let (nw, nh) = normals.dimensions();
    // Probe where the normal map is locally flat (so display smoothing cannot move the
    // colour) and not black (black could match dark page chrome).
    let mut probes = Vec::new();
    for y in (2..nh - 2).step_by(6) {
        for x in (2..nw - 2).step_by(6) {
            let c = normals.get_pixel(x, y).0;
            if c.iter().all(|&v| v < 40) {
                continue;
            }
            let flat = (-1i32..=1).all(|dy| {
                (-1i32..=1).all(|dx| {
                    let o = normals.get_pixel((x as i32 + dx) as u32, (y as i32 + dy) as u32).0;
                    o.iter().zip(c).all(|(a, b)| (*a as i32 - b as i32).abs() <= 6)
                })
            });
            if flat {
                probes.push((x, y, c));
            }
        }
    }
    assert!(probes.len() > 100, "too few probe points ({})", probes.len());
    let allowed_misses = probes.len() / 10;
    let (sw, sh) = shot.dimensions();
    let mut best = (0, 0, 0.0);
    for oy in 0..=sh.saturating_sub(nh * scale) {
        for ox in 0..=sw.saturating_sub(nw * scale) {
            let mut misses = 0;
            for &(x, y, c) in &probes {
                let s = shot.get_pixel(ox + x * scale + scale / 2, oy + y * scale + scale / 2).0;
                if s.iter().zip(c).any(|(a, b)| (*a as i32 - b as i32).abs() > 24) {
                    misses += 1;
                    if misses > allowed_misses {
                        break;
                    }
                }
            }
            let score = 1.0 - misses as f64 / probes.len() as f64;
            if score > best.2 {
                best = (ox, oy, score);
            }
        }
    }
    best
}

#[test]
fn the_console_starts_a_session_and_shows_its_normals_in_headless_chromium() {
    let Some(chromium) = find_chromium() else {
        eprintln!("skipping: no chromium in PATH (Debian: apt-get install chromium)");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("root");
    let st = Station::start(dir.path(), &sim_toml(&root, 12, 0, ""));
    let profile = dir.path().join("profile");
    std::fs::create_dir_all(&profile).unwrap();
    let shot_path = dir.path().join("console.png");
    let url = format!("http://{}/?autostart=web-1", st.addr);
    let mut child = Command::new(&chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
            "--window-size=1280,2400",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--screenshot={}", shot_path.display()))
        .arg(&url)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start chromium");
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t.elapsed() > Duration::from_secs(180) {
            child.kill().ok();
            panic!("chromium did not finish in 180 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).ok();
    assert!(status.success(), "chromium failed: {err}");
    assert!(shot_path.is_file(), "no screenshot: {err}");

    // The page started the session, and it finished.
    let v = st.get("/api/sessions/web-1").json();
    assert_eq!(v["state"], "done", "{v}");
    assert_eq!(v["kind"], "capture");

    // The screenshot shows that session's normal map (shown at 320 px wide).
    let shot = image::open(&shot_path).unwrap().to_rgb8();
    let normals = image::open(root.join("web-1/results/normals.png")).unwrap().to_rgb8();
    let scale = 320 / normals.width();
    let (x, y, score) = locate(&shot, &normals, scale);
    let keep = std::env::var_os("RGBN_KEEP_SCREENSHOT").map(std::path::PathBuf::from);
    if let Some(k) = &keep {
        std::fs::copy(&shot_path, k).ok();
    }
    assert!(
        score >= 0.9,
        "the finished normals are not in the screenshot (best {score:.2} at {x},{y}); set RGBN_KEEP_SCREENSHOT=FILE to look"
    );
}
