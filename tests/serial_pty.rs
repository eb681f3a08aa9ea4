//! The serial dome against the real controller logic, over real pseudo-terminals, with
//! faults on the bytes. Every check reads the simulated controller's outputs (what the
//! LEDs would do), never only what the host believes.
#![cfg(unix)]

use std::io::{BufRead as _, Write as _};
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

use rgbn::capture::{self, CaptureOptions, CaptureReport};
use rgbn::dome::pty_sim::{PtySim, PtySimOptions};
use rgbn::dome::serial::{SerialDome, SerialOptions};
use rgbn::dome::Dome;
use rgbn::error::DeviceErrorKind;
use rgbn::sim::camera::SimCamera;
use rgbn::sim::dome::SimDome;
use rgbn::sim::render::read_signature;
use rgbn::sim::{SimConfig, SimWorld};
use rgbn::stack::manifest::CapturePlan;
use rgbn::stack::session::read_stack;
use rgbn_controller::protocol::{encode_command, Command, MAX_FRAME_LEN};

/// Short timeouts: a pty answers in microseconds, so a silence is a lost frame.
fn fast_options() -> SerialOptions {
    SerialOptions {
        reply_timeout_ms: 10,
        command_timeout_ms: 10_000,
        banner_timeout_ms: 10_000,
        reconnect_timeout_ms: 10_000,
        heartbeat_ms: Some(50),
        ..SerialOptions::default()
    }
}

fn level_of(channel: usize) -> u16 {
    1000 + 900 * channel as u16
}

/// Light every channel in turn, checking after each switch that the controller's
/// outputs are exactly that channel at that level.
fn run_session(dome: &mut SerialDome, sim: &PtySim, channels: usize) {
    for ch in 0..channels {
        dome.light_on(ch, level_of(ch))
            .unwrap_or_else(|e| panic!("light {ch}: {e:#}"));
        let view = sim.lights();
        assert_eq!(view.lit(), vec![ch], "after light_on({ch})");
        assert_eq!(view.levels[ch], level_of(ch));
        if ch % 16 == 15 {
            dome.all_off().unwrap();
            assert!(sim.lights().lit().is_empty(), "after all_off at {ch}");
        }
    }
    dome.all_off().unwrap();
    assert!(sim.lights().lit().is_empty());
}

#[test]
fn sixty_four_lights_through_garbage_resets_and_a_replug() {
    let started = Instant::now();
    let sim = PtySim::start(PtySimOptions {
        channels: 64,
        // 5% of the bytes in each direction are hit: half garbled, half dropped.
        garble: 0.025,
        drop: 0.025,
        reset_at: vec![17, 52],
        reopen_at: vec![33],
        seed: 0x00C0_FFEE,
        ..PtySimOptions::default()
    })
    .unwrap();
    let mut dome = SerialDome::open(sim.path(), fast_options()).unwrap();
    assert_eq!(dome.info().channels, 64);
    run_session(&mut dome, &sim, 64);

    let s = sim.stats();
    assert_eq!(s.resets, 2, "{s:?}");
    assert_eq!(s.reopens, 1, "{s:?}");
    assert!(s.garbled_to_controller > 0 && s.dropped_to_controller > 0, "{s:?}");
    assert!(s.garbled_to_host > 0 && s.dropped_to_host > 0, "{s:?}");
    let hit_to_controller = (s.garbled_to_controller + s.dropped_to_controller) as f64;
    let rate = hit_to_controller / s.bytes_to_controller as f64;
    assert!((0.03..0.07).contains(&rate), "fault rate {rate}");
    let link = dome.stats();
    assert!(link.retries > 0 && link.bad_frames > 0, "{link:?}");
    assert!(link.resets >= 2, "{link:?}");
    assert!(link.reopens >= 1, "{link:?}");
    assert!(dome.interruptions() >= 3, "resets and replug are counted");
    eprintln!(
        "64-light faulty session: {:.1} s, sim {s:?}, link {link:?}",
        started.elapsed().as_secs_f64()
    );
    drop(dome);
    sim.stop().unwrap();
}

#[test]
fn fault_free_session_is_clean() {
    let sim = PtySim::start(PtySimOptions {
        channels: 64,
        seed: 1,
        ..PtySimOptions::default()
    })
    .unwrap();
    let mut dome = SerialDome::open(sim.path(), fast_options()).unwrap();
    run_session(&mut dome, &sim, 64);
    assert_eq!(dome.interruptions(), 0);
    assert_eq!(dome.stats().resets, 0);
    assert_eq!(dome.stats().bad_frames, 0);
    assert!(dome.confirm().unwrap());
    let status = dome.status().unwrap();
    assert_eq!(status.rx_errors, 0);
    drop(dome);
    assert!(sim.lights().lit().is_empty(), "closing the dome turns lights off");
    sim.stop().unwrap();
}

#[test]
fn heartbeats_hold_a_light_past_the_watchdog_period() {
    let sim = PtySim::start(PtySimOptions {
        channels: 8,
        ..PtySimOptions::default()
    })
    .unwrap();
    // The default heartbeat: a fifth of the controller's 500 ms watchdog.
    let opts = SerialOptions {
        heartbeat_ms: None,
        ..fast_options()
    };
    let mut dome = SerialDome::open(sim.path(), opts).unwrap();
    dome.light_on(3, 500).unwrap();
    std::thread::sleep(Duration::from_millis(1_600));
    assert_eq!(sim.lights().lit(), vec![3], "three watchdog periods later");
    assert!(dome.confirm().unwrap());
    sim.stop().unwrap();
}

#[test]
fn watchdog_turns_lights_off_when_the_host_goes_silent() {
    let sim = PtySim::start(PtySimOptions {
        channels: 8,
        reset_on_open: false,
        ..PtySimOptions::default()
    })
    .unwrap();
    // A host that lights a channel and then hangs: one raw command, then silence.
    let mut port = serialport::new(sim.path().to_string_lossy(), 115_200)
        .timeout(Duration::from_millis(10))
        .open()
        .unwrap();
    let mut frame = [0u8; MAX_FRAME_LEN];
    let cmd = Command::Light {
        channel: 6,
        level: 9_000,
        keep_others: false,
    };
    let n = encode_command(1, &cmd, &mut frame).unwrap();
    port.write_all(&frame[..n]).unwrap();
    let sent = Instant::now();
    while sim.lights().lit().is_empty() {
        assert!(sent.elapsed() < Duration::from_millis(200), "light never came on");
        std::thread::sleep(Duration::from_millis(1));
    }
    let lit_at = sent.elapsed();
    while !sim.lights().lit().is_empty() {
        assert!(sent.elapsed() < Duration::from_secs(2), "watchdog never fired");
        std::thread::sleep(Duration::from_millis(1));
    }
    let off_after = sent.elapsed();
    // 500 ms watchdog. The exact bound is proven on a mock clock in the controller's
    // tests; here the pty and a loaded machine may add a few scheduling delays.
    assert!(
        off_after >= Duration::from_millis(480) && off_after <= Duration::from_millis(750),
        "lit after {lit_at:?}, off after {off_after:?}"
    );
    drop(port);
    sim.stop().unwrap();
}

#[test]
fn reset_mid_exposure_is_noticed_and_the_light_restored() {
    let sim = PtySim::start(PtySimOptions {
        channels: 16,
        ..PtySimOptions::default()
    })
    .unwrap();
    let mut dome = SerialDome::open(sim.path(), fast_options()).unwrap();
    dome.light_on(9, 1234).unwrap();
    assert!(dome.confirm().unwrap());
    let boots = sim.lights().boots;
    sim.reset_controller();
    let t = Instant::now();
    while sim.lights().boots == boots {
        assert!(t.elapsed() < Duration::from_secs(1));
        std::thread::sleep(Duration::from_millis(1));
    }
    // The frame exposed across the reset is reported as suspect...
    assert!(!dome.confirm().unwrap());
    // ...and the wanted light is back, without the host asking again.
    assert_eq!(sim.lights().lit(), vec![9]);
    dome.light_on(10, 99).unwrap();
    assert!(dome.confirm().unwrap(), "a new switch starts clean");
    sim.stop().unwrap();
}

#[test]
fn slow_replies_are_waited_for_and_late_ones_accepted() {
    let sim = PtySim::start(PtySimOptions {
        channels: 8,
        delay_ms: 25,
        ..PtySimOptions::default()
    })
    .unwrap();
    // Replies take 25 ms but the first wait is 10 ms: retries carry the same sequence
    // number, so a late reply answers them all and nothing runs twice.
    let mut dome = SerialDome::open(sim.path(), fast_options()).unwrap();
    run_session(&mut dome, &sim, 8);
    assert!(dome.stats().retries > 0);
    sim.stop().unwrap();
}

#[test]
fn refusals_are_errors_not_retries() {
    let sim = PtySim::start(PtySimOptions {
        channels: 4,
        ..PtySimOptions::default()
    })
    .unwrap();
    let mut dome = SerialDome::open(sim.path(), fast_options()).unwrap();
    let err = dome.light_on(4, 10).unwrap_err();
    assert_eq!(err.device_kind(), Some(DeviceErrorKind::Refused));
    dome.light_on(2, 10).unwrap();
    assert_eq!(sim.lights().lit(), vec![2]);
    sim.stop().unwrap();
}

#[test]
fn device_specs_name_the_port() {
    let sim = PtySim::start(PtySimOptions {
        channels: 5,
        ..PtySimOptions::default()
    })
    .unwrap();
    let spec = format!("serial:{}", sim.path().display());
    let dome = SerialDome::open_spec(&spec).unwrap();
    assert_eq!(dome.info().channels, 5);
    assert_eq!(dome.info().backend, "serial");
    drop(dome);
    for bad in ["serial:", "/dev/ttyUSB0", "sim"] {
        let err = SerialDome::open_spec(bad).unwrap_err();
        assert!(matches!(err, rgbn::Error::Invalid(_)), "{bad}: {err}");
    }
    sim.stop().unwrap();
}

#[test]
fn a_missing_port_is_reported_as_disconnected() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-port");
    let err = SerialDome::open(&missing, fast_options()).unwrap_err();
    assert_eq!(err.device_kind(), Some(DeviceErrorKind::Disconnected), "{err}");
}

/// A small 64-light station whose frames carry their light's signature.
fn station() -> Arc<SimWorld> {
    SimWorld::new(SimConfig {
        width: 64,
        height: 48,
        lights: 64,
        signature: true,
        ..SimConfig::default()
    })
}

fn capture_into(dome: &mut dyn Dome, world: Arc<SimWorld>, dir: &Path) -> CaptureReport {
    let mut camera = SimCamera::new(world);
    let opts = CaptureOptions {
        name: "pty".into(),
        plan: CapturePlan::all_lights(64, 10_000),
        extra: serde_json::Map::new(),
    };
    capture::run(&mut camera, dome, dir, &opts, &AtomicBool::new(false), &mut |_| {})
        .unwrap_or_else(|e| panic!("capture: {e:#}"))
}

/// The whole capture runner over the serial dome, with the sim camera rendering
/// whatever the *real controller's outputs* show (not what the host believes), on a
/// line that garbles and drops 5% of the bytes, with two controller resets and one
/// replug. Every frame must carry its own light's signature and equal, sample for
/// sample, the frame of a fault-free run.
#[test]
fn capture_over_a_faulty_line_matches_a_fault_free_run() {
    let reference = tempfile::tempdir().unwrap();
    let ref_world = station();
    capture_into(&mut SimDome::new(Arc::clone(&ref_world)), ref_world, reference.path());

    let world = station();
    let lit_world = Arc::clone(&world);
    let observer = Box::new(move |levels: &[u16]| {
        let lit: Vec<usize> = (0..levels.len()).filter(|&i| levels[i] > 0).collect();
        // Two lights at once would be a bug; render it as "no light" so it shows.
        lit_world.set_active(match lit[..] {
            [one] => Some(one),
            _ => None,
        });
    });
    let sim = PtySim::start_observed(
        PtySimOptions {
            channels: 64,
            garble: 0.025,
            drop: 0.025,
            reset_at: vec![23, 101],
            reopen_at: vec![64],
            seed: 0x5E55_1014,
            ..PtySimOptions::default()
        },
        Some(observer),
    )
    .unwrap();
    let faulty = tempfile::tempdir().unwrap();
    let started = Instant::now();
    let mut dome = SerialDome::open(sim.path(), fast_options()).unwrap();
    let report = capture_into(&mut dome, Arc::clone(&world), faulty.path());
    eprintln!(
        "64-light capture over a faulty pty: {:.1} s, sim {:?}, link {:?}",
        started.elapsed().as_secs_f64(),
        sim.stats(),
        dome.stats()
    );
    assert_eq!(report.frames, 65, "64 lights and a dark frame");
    let s = sim.stats();
    assert_eq!((s.resets, s.reopens), (2, 1), "{s:?}");

    let (want, _) = read_stack(reference.path()).unwrap();
    let (got, manifest) = read_stack(faulty.path()).unwrap();
    assert_eq!(manifest.dome.backend, "serial");
    assert_eq!(got.frames.len(), 64);
    assert_eq!(got.dark.as_ref().map(|d| &d.data), want.dark.as_ref().map(|d| &d.data));
    for (k, (g, w)) in got.frames.iter().zip(&want.frames).enumerate() {
        assert_eq!(g.meta.light_id, Some(k));
        assert_eq!(
            read_signature(&g.image, got.white_level),
            Some(k),
            "frame {k} shows another light"
        );
        assert!(
            g.image.data == w.image.data,
            "frame {k} differs from the fault-free run"
        );
    }
    drop(dome);
    sim.stop().unwrap();
}

/// `rgbn dome-sim` prints a path on its first line that a serial dome can open.
#[test]
fn dome_sim_command_serves_the_path_it_prints() {
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_rgbn"))
        .args(["dome-sim", "--channels", "12", "--garble", "0.01", "--seed", "3"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut first = String::new();
    std::io::BufReader::new(stdout).read_line(&mut first).unwrap();
    let path = first.trim().to_owned();
    let result = std::panic::catch_unwind(|| {
        let mut dome = SerialDome::open(&path, fast_options()).unwrap();
        assert_eq!(dome.info().channels, 12);
        assert_eq!(dome.info().protocol_version, Some(rgbn_protocol::PROTOCOL_VERSION));
        for ch in 0..12 {
            dome.light_on(ch, 100).unwrap();
        }
        let status = dome.status().unwrap();
        assert_eq!(status.state.channel, 11);
    });
    child.kill().ok();
    child.wait().ok();
    result.unwrap();
}

#[test]
fn dome_sim_command_rejects_bad_fractions() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rgbn"))
        .args(["dome-sim", "--drop", "1.5"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--drop"));
}
