//! The dome controller's logic, independent of any board: the firmware's main loop and
//! the daemon's pseudo-terminal simulator run this same code, so what the tests prove
//! about it holds for the device.
//!
//! A board provides a [`Board`] (PWM channels, trigger output, flash-sync input, a µs
//! clock and some entropy) and calls two functions from its main loop:
//! [`Controller::receive`] for every byte from the host (sending back any reply frame
//! it returns) and [`Controller::poll`] as often as it can, which runs the timers:
//!
//! * the watchdog: every light off when no intact frame arrived for `watchdog_ms`;
//! * the maximum on-time of each channel;
//! * strobe ends, trigger pulses, and the flash-sync arm.
#![no_std]

mod board;
mod lights;

pub use board::{Board, Config};
pub use rgbn_protocol as protocol;

use lights::Lights;
use rgbn_protocol::{
    encode_reply, payload_crc, Banner, Command, Decoder, ErrorCode, ParseError, Reply, State, StateFlags, Status,
    MAX_FRAME_LEN, MAX_PAYLOAD_LEN, PROTOCOL_VERSION,
};

/// The most channels one controller drives; the state arrays are sized by it.
pub const MAX_CHANNELS: usize = 256;

/// The last command answered, so that a retry (same sequence number and same bytes) is
/// answered from memory instead of running twice: a repeated strobe would fire twice.
struct Memory {
    seq: u16,
    crc: u32,
    frame: [u8; MAX_FRAME_LEN],
    len: usize,
}

#[derive(Debug, Clone, Copy)]
struct Strobe {
    channel: u16,
    end_us: u64,
}

#[derive(Debug, Clone, Copy)]
struct Arm {
    channel: u16,
    level: u16,
    max_on_time_us: u64,
    keep_others: bool,
    /// The input level at the last poll: the arm fires on a rising edge, so an input
    /// that was already high when armed does not count.
    input_was_high: bool,
    fired_at_us: Option<u64>,
}

/// The controller state machine. Owns the board so that nothing else can switch a light
/// behind the watchdog's back.
pub struct Controller<B: Board> {
    board: B,
    config: Config,
    lights: Lights,
    boot_id: u16,
    boot_us: u64,
    last_rx_us: u64,
    latched: StateFlags,
    strobe: Option<Strobe>,
    trigger_out_until_us: Option<u64>,
    arm: Option<Arm>,
    trigger_in: bool,
    decoder: Decoder,
    memory: Option<Memory>,
    out: [u8; MAX_FRAME_LEN],
    rx_frames: u32,
    rx_errors: u32,
}

impl<B: Board> Controller<B> {
    /// Power-on: every output off. Send [`Controller::banner`] next.
    pub fn new(board: B, config: Config) -> Self {
        let channels = board.channel_count().min(MAX_CHANNELS as u16);
        let mut this = Self {
            board,
            config,
            lights: Lights::new(channels),
            boot_id: 0,
            boot_us: 0,
            last_rx_us: 0,
            latched: StateFlags::empty(),
            strobe: None,
            trigger_out_until_us: None,
            arm: None,
            trigger_in: false,
            decoder: Decoder::new(),
            memory: None,
            out: [0; MAX_FRAME_LEN],
            rx_frames: 0,
            rx_errors: 0,
        };
        this.boot();
        this
    }

    /// What a brown-out or watchdog reboot does: forget everything, all outputs off,
    /// and return the unsolicited banner the board must send.
    pub fn reset(&mut self) -> &[u8] {
        self.boot();
        self.banner()
    }

    fn boot(&mut self) {
        self.lights.all_off(&mut self.board);
        self.board.set_trigger_out(false);
        self.boot_id = self.board.random_u16();
        self.boot_us = self.board.now_us();
        self.last_rx_us = self.boot_us;
        self.latched = StateFlags::empty();
        self.strobe = None;
        self.trigger_out_until_us = None;
        self.arm = None;
        self.trigger_in = self.board.trigger_in();
        self.decoder.reset();
        self.memory = None;
        self.rx_frames = 0;
        self.rx_errors = 0;
    }

    /// The unsolicited banner frame (sequence number 0), sent once after boot so that a
    /// host waiting after opening the port knows the controller is ready.
    pub fn banner(&mut self) -> &[u8] {
        let reply = Reply::Banner(self.banner_body());
        let n = encode_reply(0, &reply, &mut self.out).unwrap_or(0);
        &self.out[..n]
    }

    fn banner_body(&self) -> Banner {
        Banner {
            protocol_version: PROTOCOL_VERSION,
            firmware: self.config.firmware,
            channels: self.lights.count(),
            watchdog_ms: self.config.watchdog_ms,
            max_on_time_ms: self.config.max_on_time_ms,
            boot_id: self.boot_id,
        }
    }

    pub fn board(&self) -> &B {
        &self.board
    }

    pub fn board_mut(&mut self) -> &mut B {
        &mut self.board
    }

    /// The level of every channel, in channel order.
    pub fn levels(&self) -> &[u16] {
        self.lights.levels()
    }

    /// What the controller would report right now.
    pub fn state(&self) -> State {
        let mut flags = self.latched;
        if self.arm.is_some() {
            flags.insert(StateFlags::ARMED);
        }
        if self.strobe.is_some() {
            flags.insert(StateFlags::STROBING);
        }
        if self.trigger_in {
            flags.insert(StateFlags::TRIGGER_IN);
        }
        let (channel, level) = self.lights.lowest_lit();
        State {
            boot_id: self.boot_id,
            lit_count: self.lights.lit_count(),
            channel,
            level,
            flags,
        }
    }

    /// Feed one byte from the host. Returns the reply frame to send when the byte
    /// completed a command.
    pub fn receive(&mut self, byte: u8) -> Option<&[u8]> {
        let mut payload = [0u8; MAX_PAYLOAD_LEN];
        let len = match self.decoder.push(byte)? {
            Ok(p) => {
                let n = p.len().min(MAX_PAYLOAD_LEN);
                payload[..n].copy_from_slice(&p[..n]);
                n
            }
            Err(_) => {
                self.rx_errors = self.rx_errors.wrapping_add(1);
                return None;
            }
        };
        self.handle(&payload[..len])
    }

    fn handle(&mut self, payload: &[u8]) -> Option<&[u8]> {
        let now_us = self.board.now_us();
        // Any intact frame proves the host is alive, whatever it asks.
        self.last_rx_us = now_us;
        self.rx_frames = self.rx_frames.wrapping_add(1);
        let crc = payload_crc(payload);
        let (seq, reply) = match Command::parse(payload) {
            Ok((seq, command)) => {
                let repeat = self.memory.as_ref().is_some_and(|m| m.seq == seq && m.crc == crc);
                if repeat {
                    let m = self.memory.as_ref()?;
                    return Some(&m.frame[..m.len]);
                }
                if command == Command::Hello {
                    self.memory = None;
                }
                (seq, self.execute(command, now_us))
            }
            Err(e) => {
                // The decoder only yields payloads with a full header, so the sequence
                // number is there even when the body is not understood.
                let seq = u16::from_le_bytes([*payload.get(1)?, *payload.get(2)?]);
                let code = match e {
                    ParseError::UnknownType(_) => ErrorCode::UnknownCommand,
                    _ => ErrorCode::Malformed,
                };
                (
                    seq,
                    Reply::Nack {
                        code,
                        state: self.state(),
                    },
                )
            }
        };
        let mut frame = [0u8; MAX_FRAME_LEN];
        let len = encode_reply(seq, &reply, &mut frame).ok()?;
        let memory = self.memory.insert(Memory { seq, crc, frame, len });
        Some(&memory.frame[..memory.len])
    }

    fn execute(&mut self, command: Command, now_us: u64) -> Reply {
        match self.check(&command) {
            Ok(()) => {}
            Err(code) => {
                return Reply::Nack {
                    code,
                    state: self.state(),
                }
            }
        }
        if command.changes_lights() {
            // The host is setting a new state, so it has seen whatever faults the
            // previous replies reported.
            self.latched.remove(StateFlags::FAULTS);
        }
        match command {
            Command::Hello => return Reply::Banner(self.banner_body()),
            Command::Status => {
                let uptime_ms = now_us.saturating_sub(self.boot_us) / 1000;
                return Reply::Status(Status {
                    state: self.state(),
                    uptime_ms: u32::try_from(uptime_ms).unwrap_or(u32::MAX),
                    rx_frames: self.rx_frames,
                    rx_errors: self.rx_errors,
                });
            }
            Command::Heartbeat => {}
            Command::AllOff => self.all_off(),
            Command::Light {
                channel,
                level,
                keep_others,
            } => {
                if !keep_others && level > 0 {
                    self.others_off(channel);
                }
                if self.strobe.is_some_and(|s| s.channel == channel) {
                    self.strobe = None;
                }
                self.lights.set(&mut self.board, channel, level, now_us);
            }
            Command::Strobe {
                channel,
                level,
                on_time_us,
                trigger_us,
                keep_others,
            } => {
                if keep_others {
                    self.end_strobe();
                } else {
                    self.all_off();
                }
                self.lights.set(&mut self.board, channel, level, now_us);
                self.strobe = Some(Strobe {
                    channel,
                    end_us: now_us + u64::from(on_time_us),
                });
                if trigger_us > 0 {
                    self.board.set_trigger_out(true);
                    self.trigger_out_until_us = Some(now_us + u64::from(trigger_us));
                }
            }
            Command::Arm {
                channel,
                level,
                max_on_time_us,
                keep_others,
            } => {
                if !keep_others {
                    self.all_off();
                }
                self.trigger_in = self.board.trigger_in();
                self.arm = Some(Arm {
                    channel,
                    level,
                    max_on_time_us: u64::from(max_on_time_us),
                    keep_others,
                    input_was_high: self.trigger_in,
                    fired_at_us: None,
                });
            }
        }
        Reply::Ack(self.state())
    }

    /// Refuse what this board cannot or must not do, before anything changes.
    fn check(&self, command: &Command) -> Result<(), ErrorCode> {
        let max_on_time_us = u64::from(self.config.max_on_time_ms) * 1000;
        let (channel, time_us) = match *command {
            Command::Light { channel, .. } => (channel, 0),
            Command::Strobe {
                channel,
                on_time_us,
                trigger_us,
                level,
                ..
            } => {
                if on_time_us == 0 || level == 0 {
                    return Err(ErrorCode::Malformed);
                }
                (channel, u64::from(on_time_us.max(trigger_us)))
            }
            Command::Arm {
                channel,
                max_on_time_us,
                level,
                ..
            } => {
                if max_on_time_us == 0 || level == 0 {
                    return Err(ErrorCode::Malformed);
                }
                (channel, u64::from(max_on_time_us))
            }
            _ => return Ok(()),
        };
        if channel >= self.lights.count() {
            return Err(ErrorCode::BadChannel);
        }
        if time_us > max_on_time_us {
            return Err(ErrorCode::TooLong);
        }
        Ok(())
    }

    fn all_off(&mut self) {
        self.lights.all_off(&mut self.board);
        self.strobe = None;
        self.arm = None;
        self.trigger_out_until_us = None;
        self.board.set_trigger_out(false);
    }

    /// Like [`Self::all_off`] but leaves `channel` as it is.
    fn others_off(&mut self, channel: u16) {
        self.lights.all_off_except(&mut self.board, channel);
        self.strobe = self.strobe.filter(|s| s.channel == channel);
        self.arm = None;
        self.trigger_out_until_us = None;
        self.board.set_trigger_out(false);
    }

    fn end_strobe(&mut self) {
        if let Some(s) = self.strobe.take() {
            self.lights.set(&mut self.board, s.channel, 0, 0);
        }
    }

    /// Run the timers. Call it from the main loop as often as possible; how late a
    /// timer fires is bounded by the time between two calls.
    pub fn poll(&mut self) {
        let now_us = self.board.now_us();
        self.trigger_in = self.board.trigger_in();
        let watchdog_us = u64::from(self.config.watchdog_ms) * 1000;
        let busy = self.lights.lit_count() > 0 || self.strobe.is_some() || self.arm.is_some();
        if busy && now_us.saturating_sub(self.last_rx_us) >= watchdog_us {
            self.all_off();
            self.latched.insert(StateFlags::WATCHDOG_TRIPPED);
            return;
        }
        if self.trigger_out_until_us.is_some_and(|t| now_us >= t) {
            self.trigger_out_until_us = None;
            self.board.set_trigger_out(false);
        }
        if self.strobe.is_some_and(|s| now_us >= s.end_us) {
            self.end_strobe();
        }
        self.poll_arm(now_us);
        let max_on_time_us = u64::from(self.config.max_on_time_ms) * 1000;
        if self.lights.cut_overdue(&mut self.board, now_us, max_on_time_us) {
            self.latched.insert(StateFlags::ON_TIME_CUT);
            if self.strobe.is_some_and(|s| self.lights.level(s.channel) == 0) {
                self.strobe = None;
            }
        }
    }

    fn poll_arm(&mut self, now_us: u64) {
        let Some(mut arm) = self.arm else {
            return;
        };
        let rising = self.trigger_in && !arm.input_was_high;
        arm.input_was_high = self.trigger_in;
        match arm.fired_at_us {
            None => {
                if rising {
                    if !arm.keep_others {
                        self.lights.all_off(&mut self.board);
                    }
                    self.lights.set(&mut self.board, arm.channel, arm.level, now_us);
                    arm.fired_at_us = Some(now_us);
                }
                self.arm = Some(arm);
            }
            Some(fired_at_us) => {
                if !self.trigger_in || now_us.saturating_sub(fired_at_us) >= arm.max_on_time_us {
                    self.lights.set(&mut self.board, arm.channel, 0, now_us);
                    self.arm = None;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
