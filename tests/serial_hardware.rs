//! Tests against real serial hardware (TESTING.md, levels 2 and 3). They are ignored
//! unless built with `--features hardware-tests`, and then read their ports from the
//! environment:
//!
//! * `RGBN_TEST_SERIAL`: a dome controller (the RP2040 firmware) on this port.
//! * `RGBN_TEST_SERIAL_A` and `RGBN_TEST_SERIAL_B`: two serial adaptors wired to each
//!   other (TX to RX both ways, common ground); the controller logic runs on the host
//!   behind A and the serial dome talks to it through B, at the real baud rate.
//!
//! Run with `--test-threads=1`: a port can be open only once at a time.
#![cfg(unix)]

use std::path::PathBuf;
use std::time::{Duration, Instant};

use rgbn::dome::pty_sim::{PtySim, PtySimOptions};
use rgbn::dome::serial::{SerialDome, SerialOptions};
use rgbn::dome::Dome;
use rgbn_controller::protocol::{encode_command, Command, Decoder, Reply, StateFlags, MAX_FRAME_LEN, PROTOCOL_VERSION};

fn port_from_env(var: &str) -> PathBuf {
    match std::env::var_os(var) {
        Some(p) => PathBuf::from(p),
        None => panic!("hardware-tests need {var} set to a serial port (see TESTING.md)"),
    }
}

#[test]
#[cfg_attr(not(feature = "hardware-tests"), ignore = "needs a dome on RGBN_TEST_SERIAL")]
fn device_banners_and_switches_every_channel() {
    let port = port_from_env("RGBN_TEST_SERIAL");
    let mut dome = SerialDome::open(&port, SerialOptions::default()).unwrap();
    let info = dome.info();
    assert_eq!(info.protocol_version, Some(PROTOCOL_VERSION));
    assert!(info.channels > 0);
    for ch in 0..info.channels {
        dome.light_on(ch, 8_000).unwrap();
        std::thread::sleep(Duration::from_millis(100));
        assert!(dome.confirm().unwrap(), "channel {ch} did not hold");
        let status = dome.status().unwrap();
        assert_eq!(usize::from(status.state.channel), ch);
        assert_eq!(status.state.lit_count, 1);
    }
    dome.all_off().unwrap();
    let status = dome.status().unwrap();
    assert_eq!(status.state.lit_count, 0);
    eprintln!("device status: {status:?}, link: {:?}", dome.stats());
}

/// Send one command on a raw port and wait for its reply, retrying like the host does.
fn raw_transact(port: &mut dyn serialport::SerialPort, seq: u16, command: &Command) -> Reply {
    let mut frame = [0u8; MAX_FRAME_LEN];
    let n = encode_command(seq, command, &mut frame).unwrap();
    let mut decoder = Decoder::new();
    for _ in 0..40 {
        port.write_all(&frame[..n]).unwrap();
        let deadline = Instant::now() + Duration::from_millis(100);
        let mut byte = [0u8; 1];
        while Instant::now() < deadline {
            if matches!(port.read(&mut byte), Ok(1)) {
                if let Some(Ok(payload)) = decoder.push(byte[0]) {
                    if let Ok((s, reply)) = Reply::parse(payload) {
                        if s == seq {
                            return reply;
                        }
                    }
                }
            }
        }
    }
    panic!("no reply to {command:?}");
}

#[test]
#[cfg_attr(not(feature = "hardware-tests"), ignore = "needs a dome on RGBN_TEST_SERIAL")]
fn device_watchdog_turns_lights_off_when_the_host_goes_silent() {
    let path = port_from_env("RGBN_TEST_SERIAL");
    let mut port = serialport::new(path.to_string_lossy(), 115_200)
        .timeout(Duration::from_millis(5))
        .open()
        .unwrap();
    let Reply::Banner(banner) = raw_transact(port.as_mut(), 1, &Command::Hello) else {
        panic!("no banner");
    };
    let light = Command::Light {
        channel: 0,
        level: 8_000,
        keep_others: false,
    };
    let Reply::Ack(on) = raw_transact(port.as_mut(), 2, &light) else {
        panic!("light refused");
    };
    assert_eq!(on.lit_count, 1);
    // Silence for the watchdog period and a margin, then ask.
    std::thread::sleep(Duration::from_millis(u64::from(banner.watchdog_ms) + 100));
    let Reply::Ack(after) = raw_transact(port.as_mut(), 3, &Command::Heartbeat) else {
        panic!("no heartbeat ack");
    };
    assert_eq!(after.lit_count, 0, "{after:?}");
    assert!(after.flags.contains(StateFlags::WATCHDOG_TRIPPED));
}

#[test]
#[cfg_attr(
    not(feature = "hardware-tests"),
    ignore = "needs RGBN_TEST_SERIAL_A/B wired together"
)]
fn loopback_session_through_two_real_adaptors() {
    let a = port_from_env("RGBN_TEST_SERIAL_A");
    let b = port_from_env("RGBN_TEST_SERIAL_B");
    let sim = PtySim::serve_on(
        &a,
        115_200,
        PtySimOptions {
            channels: 16,
            ..PtySimOptions::default()
        },
    )
    .unwrap();
    let mut dome = SerialDome::open(&b, SerialOptions::default()).unwrap();
    for ch in 0..16 {
        dome.light_on(ch, 1_000).unwrap();
        assert_eq!(sim.lights().lit(), vec![ch]);
    }
    dome.all_off().unwrap();
    assert!(sim.lights().lit().is_empty());
    assert_eq!(dome.stats().bad_frames, 0, "a clean cable garbles nothing");
    drop(dome);
    sim.stop().unwrap();
}
