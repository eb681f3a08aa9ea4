//! The messages: what the host asks ([`Command`]) and what the controller answers
//! ([`Reply`]). Each is one payload: a type byte, the sequence number, then a fixed body.

use crate::wire::{Reader, Writer};
use crate::ParseError;

/// Bit 0 of a command's flags byte: leave other channels as they are. Without it a
/// command that lights a channel turns every other channel off, because a photometric
/// stereo frame lit by two lights is silently wrong.
pub const FLAG_KEEP_OTHERS: u8 = 0x01;

/// What the host asks the controller to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Ask for the banner (also forgets the last remembered reply).
    Hello,
    /// Set one channel's level; `level == 0` turns that channel off.
    Light {
        channel: u16,
        level: u16,
        keep_others: bool,
    },
    /// Every channel off, any strobe or arm cancelled.
    AllOff,
    /// Light `channel` for `on_time_us`, timed by the controller, and pulse the camera
    /// trigger output for `trigger_us` at the start (0 = no pulse).
    Strobe {
        channel: u16,
        level: u16,
        on_time_us: u32,
        trigger_us: u32,
        keep_others: bool,
    },
    /// Wait for the camera's flash-sync input to rise, then light `channel` until it
    /// falls or `max_on_time_us` has passed. One shot.
    Arm {
        channel: u16,
        level: u16,
        max_on_time_us: u32,
        keep_others: bool,
    },
    /// Ask for counters and the current state.
    Status,
    /// Nothing but "the host is alive": feeds the watchdog.
    Heartbeat,
}

impl Command {
    const HELLO: u8 = 0x01;
    const LIGHT: u8 = 0x02;
    const ALL_OFF: u8 = 0x03;
    const STROBE: u8 = 0x04;
    const ARM: u8 = 0x05;
    const STATUS: u8 = 0x06;
    const HEARTBEAT: u8 = 0x07;

    /// Whether the command changes which lights are on (as opposed to only asking).
    #[must_use]
    pub const fn changes_lights(&self) -> bool {
        matches!(
            self,
            Self::Light { .. } | Self::AllOff | Self::Strobe { .. } | Self::Arm { .. }
        )
    }

    pub(crate) fn write(&self, seq: u16, w: &mut Writer<'_>) {
        let flags = |keep: bool| if keep { FLAG_KEEP_OTHERS } else { 0 };
        match *self {
            Self::Hello => header(w, Self::HELLO, seq),
            Self::Light {
                channel,
                level,
                keep_others,
            } => {
                header(w, Self::LIGHT, seq);
                w.u16(channel);
                w.u16(level);
                w.u8(flags(keep_others));
            }
            Self::AllOff => header(w, Self::ALL_OFF, seq),
            Self::Strobe {
                channel,
                level,
                on_time_us,
                trigger_us,
                keep_others,
            } => {
                header(w, Self::STROBE, seq);
                w.u16(channel);
                w.u16(level);
                w.u32(on_time_us);
                w.u32(trigger_us);
                w.u8(flags(keep_others));
            }
            Self::Arm {
                channel,
                level,
                max_on_time_us,
                keep_others,
            } => {
                header(w, Self::ARM, seq);
                w.u16(channel);
                w.u16(level);
                w.u32(max_on_time_us);
                w.u8(flags(keep_others));
            }
            Self::Status => header(w, Self::STATUS, seq),
            Self::Heartbeat => header(w, Self::HEARTBEAT, seq),
        }
    }

    /// Parse a payload (as returned by [`crate::Decoder`]) into its sequence number and
    /// command.
    ///
    /// # Errors
    /// A [`ParseError`] for payloads that are not exactly a known command.
    pub fn parse(payload: &[u8]) -> Result<(u16, Self), ParseError> {
        let mut r = Reader::new(payload);
        let kind = r.u8()?;
        let seq = r.u16()?;
        let command = match kind {
            Self::HELLO => Self::Hello,
            Self::LIGHT => {
                let channel = r.u16()?;
                let level = r.u16()?;
                let keep_others = keep_others(r.u8()?)?;
                Self::Light {
                    channel,
                    level,
                    keep_others,
                }
            }
            Self::ALL_OFF => Self::AllOff,
            Self::STROBE => {
                let channel = r.u16()?;
                let level = r.u16()?;
                let on_time_us = r.u32()?;
                let trigger_us = r.u32()?;
                let keep_others = keep_others(r.u8()?)?;
                Self::Strobe {
                    channel,
                    level,
                    on_time_us,
                    trigger_us,
                    keep_others,
                }
            }
            Self::ARM => {
                let channel = r.u16()?;
                let level = r.u16()?;
                let max_on_time_us = r.u32()?;
                let keep_others = keep_others(r.u8()?)?;
                Self::Arm {
                    channel,
                    level,
                    max_on_time_us,
                    keep_others,
                }
            }
            Self::STATUS => Self::Status,
            Self::HEARTBEAT => Self::Heartbeat,
            other => return Err(ParseError::UnknownType(other)),
        };
        r.finish()?;
        Ok((seq, command))
    }
}

fn header(w: &mut Writer<'_>, kind: u8, seq: u16) {
    w.u8(kind);
    w.u16(seq);
}

fn keep_others(flags: u8) -> Result<bool, ParseError> {
    if flags & !FLAG_KEEP_OTHERS != 0 {
        return Err(ParseError::ReservedBits);
    }
    Ok(flags & FLAG_KEEP_OTHERS != 0)
}

/// Latched and live conditions reported in every [`State`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct StateFlags(u8);

impl StateFlags {
    /// An `Arm` is waiting for, or lighting on, the flash-sync input.
    pub const ARMED: Self = Self(0x01);
    /// A `Strobe` is in progress.
    pub const STROBING: Self = Self(0x02);
    /// Latched: the watchdog turned lights off because the host went quiet.
    pub const WATCHDOG_TRIPPED: Self = Self(0x04);
    /// Latched: a channel reached its maximum on-time and was turned off.
    pub const ON_TIME_CUT: Self = Self(0x08);
    /// Live level of the flash-sync input.
    pub const TRIGGER_IN: Self = Self(0x10);

    const ALL: u8 = 0x1F;
    /// The conditions that mean "lights went off without the host asking".
    pub const FAULTS: Self = Self(Self::WATCHDOG_TRIPPED.0 | Self::ON_TIME_CUT.0);

    #[must_use]
    pub const fn empty() -> Self {
        Self(0)
    }

    #[must_use]
    pub const fn bits(self) -> u8 {
        self.0
    }

    /// `None` for bits this protocol version does not define.
    #[must_use]
    pub const fn from_bits(bits: u8) -> Option<Self> {
        if bits & !Self::ALL == 0 {
            Some(Self(bits))
        } else {
            None
        }
    }

    #[must_use]
    pub const fn contains(self, other: Self) -> bool {
        self.0 & other.0 == other.0
    }

    #[must_use]
    pub const fn intersects(self, other: Self) -> bool {
        self.0 & other.0 != 0
    }

    pub fn insert(&mut self, other: Self) {
        self.0 |= other.0;
    }

    pub fn remove(&mut self, other: Self) {
        self.0 &= !other.0;
    }
}

/// What the lights are doing, returned with every acknowledgement so the host can check
/// that its command had the effect it meant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct State {
    /// Chosen at random on every boot: a changed value means the controller reset.
    pub boot_id: u16,
    /// How many channels are lit.
    pub lit_count: u16,
    /// The lowest lit channel, or [`crate::NO_CHANNEL`].
    pub channel: u16,
    /// The level of `channel` (0 when none is lit).
    pub level: u16,
    pub flags: StateFlags,
}

impl State {
    fn write(&self, w: &mut Writer<'_>) {
        w.u16(self.boot_id);
        w.u16(self.lit_count);
        w.u16(self.channel);
        w.u16(self.level);
        w.u8(self.flags.bits());
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, ParseError> {
        Ok(Self {
            boot_id: r.u16()?,
            lit_count: r.u16()?,
            channel: r.u16()?,
            level: r.u16()?,
            flags: StateFlags::from_bits(r.u8()?).ok_or(ParseError::ReservedBits)?,
        })
    }
}

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum ErrorCode {
    /// The channel does not exist on this dome.
    BadChannel = 1,
    /// A strobe or arm time above the controller's maximum on-time.
    TooLong = 2,
    /// The frame was intact but not a command this firmware knows.
    UnknownCommand = 3,
    /// The frame was intact but its body had the wrong length or reserved bits set.
    Malformed = 4,
}

impl ErrorCode {
    fn from_u8(v: u8) -> Option<Self> {
        Some(match v {
            1 => Self::BadChannel,
            2 => Self::TooLong,
            3 => Self::UnknownCommand,
            4 => Self::Malformed,
            _ => return None,
        })
    }
}

/// The firmware release, so that an operator can tell which build a dome runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct FirmwareVersion {
    pub major: u8,
    pub minor: u8,
    pub patch: u8,
}

/// Sent unsolicited after every boot (sequence number 0) and in answer to `Hello`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct Banner {
    pub protocol_version: u16,
    pub firmware: FirmwareVersion,
    pub channels: u16,
    /// The host must send something at least this often or every light goes off.
    pub watchdog_ms: u32,
    /// No channel stays on longer than this in one go.
    pub max_on_time_ms: u32,
    pub boot_id: u16,
}

/// Counters for diagnosing a flaky link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct Status {
    pub state: State,
    pub uptime_ms: u32,
    /// Intact frames received since boot.
    pub rx_frames: u32,
    /// Frames dropped since boot for a bad CRC, bad COBS, or overflow.
    pub rx_errors: u32,
}

/// What the controller answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reply {
    Ack(State),
    Nack { code: ErrorCode, state: State },
    Banner(Banner),
    Status(Status),
}

impl Reply {
    /// The light state the reply reports, if it reports one (all but the banner).
    #[must_use]
    pub const fn state(&self) -> Option<&State> {
        match self {
            Self::Ack(state) | Self::Nack { state, .. } => Some(state),
            Self::Status(status) => Some(&status.state),
            Self::Banner(_) => None,
        }
    }

    const ACK: u8 = 0x81;
    const NACK: u8 = 0x82;
    const BANNER: u8 = 0x83;
    const STATUS: u8 = 0x84;

    pub(crate) fn write(&self, seq: u16, w: &mut Writer<'_>) {
        match self {
            Self::Ack(state) => {
                header(w, Self::ACK, seq);
                state.write(w);
            }
            Self::Nack { code, state } => {
                header(w, Self::NACK, seq);
                w.u8(*code as u8);
                state.write(w);
            }
            Self::Banner(b) => {
                header(w, Self::BANNER, seq);
                w.u16(b.protocol_version);
                w.u8(b.firmware.major);
                w.u8(b.firmware.minor);
                w.u8(b.firmware.patch);
                w.u16(b.channels);
                w.u32(b.watchdog_ms);
                w.u32(b.max_on_time_ms);
                w.u16(b.boot_id);
            }
            Self::Status(s) => {
                header(w, Self::STATUS, seq);
                s.state.write(w);
                w.u32(s.uptime_ms);
                w.u32(s.rx_frames);
                w.u32(s.rx_errors);
            }
        }
    }

    /// Parse a payload (as returned by [`crate::Decoder`]) into its sequence number and
    /// reply.
    ///
    /// # Errors
    /// A [`ParseError`] for payloads that are not exactly a known reply.
    pub fn parse(payload: &[u8]) -> Result<(u16, Self), ParseError> {
        let mut r = Reader::new(payload);
        let kind = r.u8()?;
        let seq = r.u16()?;
        let reply = match kind {
            Self::ACK => Self::Ack(State::read(&mut r)?),
            Self::NACK => {
                let code = ErrorCode::from_u8(r.u8()?).ok_or(ParseError::BadValue)?;
                Self::Nack {
                    code,
                    state: State::read(&mut r)?,
                }
            }
            Self::BANNER => Self::Banner(Banner {
                protocol_version: r.u16()?,
                firmware: FirmwareVersion {
                    major: r.u8()?,
                    minor: r.u8()?,
                    patch: r.u8()?,
                },
                channels: r.u16()?,
                watchdog_ms: r.u32()?,
                max_on_time_ms: r.u32()?,
                boot_id: r.u16()?,
            }),
            Self::STATUS => Self::Status(Status {
                state: State::read(&mut r)?,
                uptime_ms: r.u32()?,
                rx_frames: r.u32()?,
                rx_errors: r.u32()?,
            }),
            other => return Err(ParseError::UnknownType(other)),
        };
        r.finish()?;
        Ok((seq, reply))
    }
}
