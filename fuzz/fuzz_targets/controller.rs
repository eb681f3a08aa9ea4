//! Drive the controller state machine with fuzz-chosen commands (real, CRC-valid frames
//! with arbitrary fields and sequence numbers, so retries and reuse happen), raw noise
//! bytes, clock jumps and flash-sync edges. Whatever arrives, it must not panic, every
//! reply must be a well-formed frame answering the command's sequence number, the
//! board's outputs must match what it reports, at most one light may be lit unless the
//! host asked for more, and a host that goes silent must end with every light off.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rgbn_controller::protocol::{encode_command, Command, Decoder, Reply, MAX_FRAME_LEN};
use rgbn_controller::{Board, Config, Controller};

const CHANNELS: usize = 16;

struct FuzzBoard {
    levels: [u16; CHANNELS],
    trigger_in: bool,
    now_us: u64,
    random: u16,
}

impl Board for FuzzBoard {
    fn channel_count(&self) -> u16 {
        CHANNELS as u16
    }
    fn set_level(&mut self, channel: u16, level: u16) {
        self.levels[usize::from(channel)] = level;
    }
    fn set_trigger_out(&mut self, _high: bool) {}
    fn trigger_in(&mut self) -> bool {
        self.trigger_in
    }
    fn now_us(&mut self) -> u64 {
        self.now_us
    }
    fn random_u16(&mut self) -> u16 {
        self.random = self.random.wrapping_mul(25_173).wrapping_add(13_849);
        self.random
    }
}

const CONFIG: Config = Config {
    watchdog_ms: 500,
    max_on_time_ms: 2_000,
    ..Config::DEFAULT
};

/// One command from 9 fuzz bytes. Channels go a little past the last one and times a
/// little past the cap, so that refusals are exercised too.
fn command(b: &[u8; 9]) -> Command {
    let channel = u16::from(b[1] % (CHANNELS as u8 + 3));
    let level = u16::from_le_bytes([b[2], b[3]]);
    let time_us = u32::from_le_bytes([b[4], b[5], b[6], 0]) * 16;
    let trigger_us = u32::from(b[7]) * 100;
    let keep_others = b[8] & 1 == 1;
    match b[0] % 7 {
        0 => Command::Hello,
        1 => Command::Light {
            channel,
            level,
            keep_others,
        },
        2 => Command::AllOff,
        3 => Command::Strobe {
            channel,
            level,
            on_time_us: time_us,
            trigger_us,
            keep_others,
        },
        4 => Command::Arm {
            channel,
            level,
            max_on_time_us: time_us,
            keep_others,
        },
        5 => Command::Status,
        _ => Command::Heartbeat,
    }
}

fuzz_target!(|data: &[u8]| {
    let board = FuzzBoard {
        levels: [0; CHANNELS],
        trigger_in: false,
        now_us: 0,
        random: 1,
    };
    let mut c = Controller::new(board, CONFIG);
    let mut replies = Decoder::new();
    let mut asked_for_many = false;
    // Ops of 12 bytes: opcode, sequence number (2), command fields (9).
    for op in data.chunks_exact(12) {
        match op[0] % 8 {
            0 => c.board_mut().now_us += u64::from(op[1]) * 5_000,
            1 => c.board_mut().trigger_in = op[1] & 1 == 1,
            2 => {
                // Noise on the line.
                for &b in &op[1..] {
                    if let Some(frame) = c.receive(b) {
                        let frame = frame.to_vec();
                        let mut last = None;
                        for b in frame {
                            if let Some(r) = replies.push(b) {
                                last = Some(r.map(Reply::parse));
                            }
                        }
                        assert!(matches!(last, Some(Ok(Ok(_)))), "reply does not decode");
                    }
                }
            }
            _ => {
                // Few distinct sequence numbers, so that repeats (retries) are common.
                let seq = u16::from_le_bytes([op[1] % 4, op[2] % 2]);
                let mut fields = [0u8; 9];
                fields.copy_from_slice(&op[3..12]);
                let cmd = command(&fields);
                if matches!(
                    cmd,
                    Command::Light { keep_others: true, .. }
                        | Command::Strobe { keep_others: true, .. }
                        | Command::Arm { keep_others: true, .. }
                ) {
                    asked_for_many = true;
                }
                let mut frame = [0u8; MAX_FRAME_LEN];
                let n = encode_command(seq, &cmd, &mut frame).expect("fits");
                let mut answered = None;
                for &b in &frame[..n] {
                    if let Some(reply) = c.receive(b) {
                        let reply = reply.to_vec();
                        for b in reply {
                            if let Some(Ok(p)) = replies.push(b) {
                                answered = Reply::parse(p).ok().map(|(s, _)| s);
                            }
                        }
                    }
                }
                assert_eq!(answered, Some(seq), "every intact command is answered");
            }
        }
        c.poll();
        let state = c.state();
        let lit = c.board().levels.iter().filter(|&&l| l > 0).count();
        assert_eq!(usize::from(state.lit_count), lit, "report matches outputs");
        assert_eq!(c.levels(), &c.board().levels[..], "controller and board agree");
        assert!(asked_for_many || lit <= 1, "two lights on without KEEP_OTHERS");
    }
    // The host goes silent: one watchdog period later nothing may be lit.
    c.board_mut().now_us += u64::from(CONFIG.watchdog_ms) * 1_000;
    c.poll();
    assert!(c.board().levels.iter().all(|&l| l == 0), "watchdog left a light on");
});
