//! Host tests of the controller over a mock board whose outputs are checked directly,
//! so each test proves what the LEDs and trigger lines would do, not only what the
//! replies claim.

extern crate std;
use std::vec::Vec;

use super::*;
use rgbn_protocol::{encode_command, FirmwareVersion, NO_CHANNEL};

struct MockBoard {
    levels: Vec<u16>,
    /// Every write to an output, to prove that boot and all-off touch every channel.
    writes: usize,
    trigger_out: bool,
    trigger_pulses: usize,
    trigger_in: bool,
    now_us: u64,
    next_random: u16,
}

impl MockBoard {
    fn new(channels: u16) -> Self {
        Self {
            levels: std::vec![0xAAAA; usize::from(channels)],
            writes: 0,
            trigger_out: false,
            trigger_pulses: 0,
            trigger_in: false,
            now_us: 1_000,
            next_random: 0x1234,
        }
    }

    fn lit(&self) -> Vec<usize> {
        (0..self.levels.len()).filter(|&i| self.levels[i] > 0).collect()
    }
}

impl Board for MockBoard {
    fn channel_count(&self) -> u16 {
        self.levels.len() as u16
    }
    fn set_level(&mut self, channel: u16, level: u16) {
        self.levels[usize::from(channel)] = level;
        self.writes += 1;
    }
    fn set_trigger_out(&mut self, high: bool) {
        if high && !self.trigger_out {
            self.trigger_pulses += 1;
        }
        self.trigger_out = high;
    }
    fn trigger_in(&mut self) -> bool {
        self.trigger_in
    }
    fn now_us(&mut self) -> u64 {
        self.now_us
    }
    fn random_u16(&mut self) -> u16 {
        self.next_random = self.next_random.wrapping_mul(31).wrapping_add(7);
        self.next_random
    }
}

const CONFIG: Config = Config {
    firmware: FirmwareVersion {
        major: 1,
        minor: 2,
        patch: 3,
    },
    watchdog_ms: 500,
    max_on_time_ms: 2_000,
};

fn controller(channels: u16) -> Controller<MockBoard> {
    Controller::new(MockBoard::new(channels), CONFIG)
}

/// For the watchdog tests: an on-time cap far away, so that only the watchdog can be
/// what turns the lights off.
fn long_on_time_controller(channels: u16) -> Controller<MockBoard> {
    let config = Config {
        max_on_time_ms: 60_000,
        ..CONFIG
    };
    Controller::new(MockBoard::new(channels), config)
}

fn decode_all(bytes: &[u8]) -> Vec<(u16, Reply)> {
    let mut dec = Decoder::new();
    let mut out = Vec::new();
    for &b in bytes {
        if let Some(Ok(p)) = dec.push(b) {
            out.push(Reply::parse(p).unwrap());
        }
    }
    out
}

/// Feed raw bytes, returning every reply frame's bytes.
fn feed(c: &mut Controller<MockBoard>, bytes: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    for &b in bytes {
        if let Some(frame) = c.receive(b) {
            out.extend_from_slice(frame);
        }
    }
    out
}

fn send_raw(c: &mut Controller<MockBoard>, seq: u16, cmd: Command) -> Vec<u8> {
    let mut frame = [0u8; MAX_FRAME_LEN];
    let n = encode_command(seq, &cmd, &mut frame).unwrap();
    feed(c, &frame[..n])
}

fn send(c: &mut Controller<MockBoard>, seq: u16, cmd: Command) -> Reply {
    let replies = decode_all(&send_raw(c, seq, cmd));
    assert_eq!(replies.len(), 1, "one reply per command");
    assert_eq!(replies[0].0, seq, "reply echoes the sequence number");
    replies[0].1
}

fn light(channel: u16, level: u16) -> Command {
    Command::Light {
        channel,
        level,
        keep_others: false,
    }
}

fn ack(reply: Reply) -> State {
    match reply {
        Reply::Ack(s) => s,
        other => panic!("expected ack, got {other:?}"),
    }
}

fn advance(c: &mut Controller<MockBoard>, us: u64) {
    c.board_mut().now_us += us;
    c.poll();
}

#[test]
fn boot_turns_every_output_off_and_banners() {
    let mut c = controller(8);
    assert_eq!(c.board().lit(), Vec::<usize>::new());
    assert!(c.board().writes >= 8, "every channel written at boot");
    let banner = decode_all(c.banner());
    let [(0, Reply::Banner(b))] = banner[..] else {
        panic!("{banner:?}")
    };
    assert_eq!(b.protocol_version, PROTOCOL_VERSION);
    assert_eq!(b.channels, 8);
    assert_eq!(b.firmware, CONFIG.firmware);
    assert_eq!(b.watchdog_ms, 500);
    assert_eq!(b.boot_id, c.state().boot_id);
    let Reply::Banner(again) = send(&mut c, 1, Command::Hello) else {
        panic!()
    };
    assert_eq!(again, b, "hello answers with the same banner");
}

#[test]
fn one_light_at_a_time_unless_asked() {
    let mut c = controller(8);
    let s = ack(send(&mut c, 1, light(3, 1000)));
    assert_eq!((s.channel, s.level, s.lit_count), (3, 1000, 1));
    let s = ack(send(&mut c, 2, light(5, 2000)));
    assert_eq!((s.channel, s.level, s.lit_count), (5, 2000, 1));
    assert_eq!(c.board().lit(), std::vec![5]);
    let keep = Command::Light {
        channel: 1,
        level: 7,
        keep_others: true,
    };
    let s = ack(send(&mut c, 3, keep));
    assert_eq!((s.channel, s.lit_count), (1, 2));
    assert_eq!(c.board().lit(), std::vec![1, 5]);
    // Level 0 turns off that channel only, flag or not.
    let s = ack(send(&mut c, 4, light(1, 0)));
    assert_eq!((s.channel, s.lit_count), (5, 1));
    let s = ack(send(&mut c, 5, Command::AllOff));
    assert_eq!((s.channel, s.level, s.lit_count), (NO_CHANNEL, 0, 0));
    assert!(c.board().lit().is_empty());
}

#[test]
fn refused_commands_change_nothing() {
    let mut c = controller(4);
    ack(send(&mut c, 1, light(2, 9)));
    let r = send(&mut c, 2, light(4, 9));
    let Reply::Nack { code, state } = r else {
        panic!("{r:?}")
    };
    assert_eq!(code, ErrorCode::BadChannel);
    assert_eq!((state.channel, state.lit_count), (2, 1));
    let too_long = Command::Strobe {
        channel: 0,
        level: 1,
        on_time_us: 2_000_001,
        trigger_us: 0,
        keep_others: false,
    };
    assert!(matches!(
        send(&mut c, 3, too_long),
        Reply::Nack {
            code: ErrorCode::TooLong,
            ..
        }
    ));
    assert_eq!(c.board().lit(), std::vec![2]);
}

#[test]
fn retry_is_answered_from_memory_not_run_twice() {
    let mut c = controller(4);
    let strobe = Command::Strobe {
        channel: 1,
        level: 100,
        on_time_us: 10_000,
        trigger_us: 500,
        keep_others: false,
    };
    let first = send_raw(&mut c, 9, strobe);
    advance(&mut c, 20_000);
    assert!(c.board().lit().is_empty(), "strobe ended");
    let again = send_raw(&mut c, 9, strobe);
    assert_eq!(first, again, "identical bytes for a repeat");
    assert!(c.board().lit().is_empty(), "the repeat did not fire again");
    assert_eq!(c.board().trigger_pulses, 1);
    // A new sequence number is a new command.
    send_raw(&mut c, 10, strobe);
    assert_eq!(c.board().trigger_pulses, 2);
    // So is a reused sequence number with different bytes (a restarted host).
    ack(send(&mut c, 10, light(3, 5)));
    assert_eq!(c.board().lit(), std::vec![3]);
}

#[test]
fn watchdog_turns_every_light_off_when_the_host_goes_silent() {
    let mut c = long_on_time_controller(16);
    for ch in 0..16 {
        let cmd = Command::Light {
            channel: ch,
            level: 40_000,
            keep_others: true,
        };
        ack(send(&mut c, ch + 1, cmd));
    }
    assert_eq!(c.board().lit().len(), 16);
    // While the host talks, nothing goes off, well past one watchdog period.
    for seq in 100..120 {
        advance(&mut c, 200_000);
        ack(send(&mut c, seq, Command::Heartbeat));
    }
    assert_eq!(c.board().lit().len(), 16);
    // Silence: poll every millisecond as a main loop would.
    let silent_from_us = c.board().now_us;
    let watchdog_us = u64::from(CONFIG.watchdog_ms) * 1000;
    let mut off_at_us = None;
    for _ in 0..(2 * CONFIG.watchdog_ms) {
        advance(&mut c, 1_000);
        let elapsed = c.board().now_us - silent_from_us;
        if c.board().lit().is_empty() {
            off_at_us = Some(elapsed);
            break;
        }
        assert!(elapsed < watchdog_us, "still lit {elapsed} µs into silence");
    }
    let off_at_us = off_at_us.expect("watchdog never fired");
    assert!(off_at_us <= watchdog_us, "off after {off_at_us} µs");
    assert!(c.board().levels.iter().all(|&l| l == 0));
    // The next reply tells the host why its lights went out, until it sets new ones.
    let s = ack(send(&mut c, 200, Command::Heartbeat));
    assert!(s.flags.contains(StateFlags::WATCHDOG_TRIPPED));
    assert_eq!(s.lit_count, 0);
    let s = ack(send(&mut c, 201, light(2, 1)));
    assert!(!s.flags.contains(StateFlags::WATCHDOG_TRIPPED));
}

#[test]
fn watchdog_also_cancels_an_arm() {
    let mut c = long_on_time_controller(4);
    let arm = Command::Arm {
        channel: 1,
        level: 10,
        max_on_time_us: 1_000_000,
        keep_others: false,
    };
    ack(send(&mut c, 1, arm));
    advance(&mut c, 600_000);
    c.board_mut().trigger_in = true;
    advance(&mut c, 1_000);
    assert!(c.board().lit().is_empty(), "a stale arm must not fire");
    assert!(!c.state().flags.contains(StateFlags::ARMED));
}

#[test]
fn max_on_time_cuts_a_channel_even_with_heartbeats() {
    let mut c = controller(4);
    ack(send(&mut c, 1, light(0, 10)));
    let mut seq = 2;
    let mut lit_for_us = 0;
    loop {
        advance(&mut c, 100_000);
        lit_for_us += 100_000;
        if c.board().lit().is_empty() {
            break;
        }
        assert!(lit_for_us < 2_000_000, "still lit after {lit_for_us} µs");
        // Re-sending the same light (alone) must not restart its clock.
        ack(send(&mut c, seq, light(0, 10)));
        seq += 1;
    }
    assert_eq!(lit_for_us, 2_000_000);
    let s = ack(send(&mut c, seq, Command::Heartbeat));
    assert!(s.flags.contains(StateFlags::ON_TIME_CUT));
    assert_eq!(s.lit_count, 0);
}

#[test]
fn strobe_lights_for_its_time_and_pulses_the_trigger() {
    let mut c = controller(4);
    ack(send(&mut c, 1, light(3, 10)));
    let strobe = Command::Strobe {
        channel: 2,
        level: 500,
        on_time_us: 8_000,
        trigger_us: 1_000,
        keep_others: false,
    };
    let s = ack(send(&mut c, 2, strobe));
    assert!(s.flags.contains(StateFlags::STROBING));
    assert_eq!(c.board().lit(), std::vec![2], "others off");
    assert!(c.board().trigger_out);
    advance(&mut c, 999);
    assert!(c.board().trigger_out);
    advance(&mut c, 1);
    assert!(!c.board().trigger_out, "trigger pulse is trigger_us long");
    advance(&mut c, 6_999);
    assert_eq!(c.board().lit(), std::vec![2]);
    advance(&mut c, 1);
    assert!(c.board().lit().is_empty(), "strobe is on_time_us long");
    assert!(!c.state().flags.contains(StateFlags::STROBING));
}

#[test]
fn arm_fires_on_the_rising_edge_until_the_falling_edge() {
    let mut c = controller(4);
    c.board_mut().trigger_in = true;
    let arm = Command::Arm {
        channel: 1,
        level: 300,
        max_on_time_us: 50_000,
        keep_others: false,
    };
    let s = ack(send(&mut c, 1, arm));
    assert!(s.flags.contains(StateFlags::ARMED));
    advance(&mut c, 100);
    assert!(c.board().lit().is_empty(), "input already high is no edge");
    c.board_mut().trigger_in = false;
    advance(&mut c, 100);
    c.board_mut().trigger_in = true;
    advance(&mut c, 100);
    assert_eq!(c.board().lit(), std::vec![1]);
    advance(&mut c, 10_000);
    assert_eq!(c.board().lit(), std::vec![1]);
    c.board_mut().trigger_in = false;
    advance(&mut c, 100);
    assert!(c.board().lit().is_empty());
    assert!(!c.state().flags.contains(StateFlags::ARMED), "one shot");
    // A second edge does nothing.
    c.board_mut().trigger_in = true;
    advance(&mut c, 100);
    assert!(c.board().lit().is_empty());
}

#[test]
fn arm_is_bounded_by_its_max_on_time() {
    let mut c = controller(4);
    let arm = Command::Arm {
        channel: 0,
        level: 300,
        max_on_time_us: 5_000,
        keep_others: false,
    };
    ack(send(&mut c, 1, arm));
    c.board_mut().trigger_in = true;
    advance(&mut c, 10);
    assert_eq!(c.board().lit(), std::vec![0]);
    advance(&mut c, 4_999);
    assert_eq!(c.board().lit(), std::vec![0]);
    advance(&mut c, 1);
    assert!(c.board().lit().is_empty(), "input stuck high");
}

#[test]
fn garbage_is_counted_and_the_next_command_still_answered() {
    let mut c = controller(4);
    let out = feed(&mut c, &[0x13, 0x37, 0xFF, 0, 0x02, 0x01, 0, 0x55]);
    assert!(out.is_empty(), "garbage gets no reply");
    ack(send(&mut c, 5, light(1, 1)));
    let Reply::Status(st) = send(&mut c, 6, Command::Status) else {
        panic!()
    };
    // Two bad frames, plus the trailing 0x55 that the next frame's leading delimiter
    // ends, so that the frame itself is decoded intact.
    assert_eq!(st.rx_errors, 3);
    assert_eq!(st.rx_frames, 2);
    assert_eq!(st.state.channel, 1);
}

#[test]
fn unknown_command_is_nacked_with_its_sequence_number() {
    let mut c = controller(4);
    let mut frame = [0u8; MAX_FRAME_LEN];
    let n = rgbn_protocol::encode_payload(&[0x42, 0x34, 0x12], &mut frame).unwrap();
    let replies = decode_all(&feed(&mut c, &frame[..n]));
    assert!(matches!(
        replies[..],
        [(
            0x1234,
            Reply::Nack {
                code: ErrorCode::UnknownCommand,
                ..
            }
        )]
    ));
}

#[test]
fn reset_forgets_state_and_changes_boot_id() {
    let mut c = controller(4);
    let before = ack(send(&mut c, 1, light(2, 5)));
    let banner = decode_all(c.reset());
    let [(0, Reply::Banner(b))] = banner[..] else { panic!() };
    assert_ne!(b.boot_id, before.boot_id);
    assert!(c.board().lit().is_empty());
    // The same seq and bytes after a reset are a new command (memory is gone).
    let after = ack(send(&mut c, 1, light(2, 5)));
    assert_eq!(after.boot_id, b.boot_id);
    assert_eq!(c.board().lit(), std::vec![2]);
}
