//! The dome wire protocol, shared by the daemon and the controller firmware, so that
//! the two cannot drift apart. `docs/protocol.md` describes it byte by byte.
//!
//! * [`Command`] (host → controller) and [`Reply`] (controller → host) are the messages.
//!   Every message carries a 16-bit sequence number; a reply echoes the sequence number
//!   of its command. Sequence number 0 is reserved for unsolicited messages (the boot
//!   banner), so hosts count 1..=65535.
//! * [`encode_command`] / [`encode_reply`] write one frame into a caller's buffer
//!   ([`MAX_FRAME_LEN`] always suffices); nothing here allocates.
//! * [`Decoder`] turns a byte stream back into checked payloads and is back in step
//!   after any garbage at the next 0x00; [`Command::parse`] / [`Reply::parse`] turn a
//!   payload into a message.
//!
//! Retries are safe because the controller remembers the last command (sequence number
//! and CRC) and its reply, and answers a repeat from memory instead of running it twice.
#![no_std]

mod cobs;
mod frame;
mod message;
mod wire;

pub use frame::{encode_command, encode_payload, encode_reply, payload_crc, Decoder, EncodeError};
pub use message::{Banner, Command, ErrorCode, FirmwareVersion, Reply, State, StateFlags, Status, FLAG_KEEP_OTHERS};

/// Bumped on any change to the bytes on the wire. The host refuses a controller whose
/// banner reports a different version rather than guessing.
pub const PROTOCOL_VERSION: u16 = 1;

/// Longest message payload (type, sequence number and body, before the CRC).
pub const MAX_PAYLOAD_LEN: usize = 40;

/// Longest frame on the wire, delimiters included. A buffer this long holds any frame.
pub const MAX_FRAME_LEN: usize = cobs::max_encoded_len(MAX_PAYLOAD_LEN + 4) + 2;

/// `State::channel` when no channel is lit.
pub const NO_CHANNEL: u16 = u16::MAX;

/// Why the bytes between two delimiters were dropped. Each of these is what line noise,
/// a lost byte or a reset mid-frame look like; the sender's retry recovers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FrameError {
    /// More bytes than any frame has before a delimiter.
    Overflow,
    /// Not a valid COBS encoding.
    Cobs,
    /// Shorter than a header and a CRC.
    TooShort,
    /// The checksum does not match.
    Crc,
}

/// Why an intact payload is not a message this protocol version knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ParseError {
    /// An unknown message type byte.
    UnknownType(u8),
    /// The body is shorter or longer than its type requires.
    Length,
    /// A flags byte has bits this version does not define.
    ReservedBits,
    /// A field holds a value outside its range (e.g. an unknown error code).
    BadValue,
}

impl core::fmt::Display for FrameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::Overflow => "frame longer than any message",
            Self::Cobs => "invalid byte stuffing",
            Self::TooShort => "frame too short",
            Self::Crc => "checksum mismatch",
        })
    }
}

impl core::fmt::Display for ParseError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::UnknownType(t) => write!(f, "unknown message type 0x{t:02x}"),
            Self::Length => f.write_str("wrong body length"),
            Self::ReservedBits => f.write_str("reserved flag bits set"),
            Self::BadValue => f.write_str("field value out of range"),
        }
    }
}

impl core::error::Error for FrameError {}
impl core::error::Error for ParseError {}
