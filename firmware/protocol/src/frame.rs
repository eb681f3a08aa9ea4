//! Frames on the wire: `0x00, COBS(payload ++ CRC-32C(payload) as LE), 0x00`.
//!
//! The leading delimiter is redundant on a clean line but ends any partial frame the
//! receiver holds (a half-sent frame from before a reset), so the first frame after
//! garbage is never lost with it. Empty frames (two delimiters in a row) are idle fill.

use crate::cobs;
use crate::message::{Command, Reply};
use crate::wire::Writer;
use crate::{FrameError, MAX_FRAME_LEN, MAX_PAYLOAD_LEN};

/// CRC-32C (Castagnoli): better Hamming distance than CRC-32/ISO-HDLC at our frame
/// lengths, and a 32-bit check keeps the chance of a corrupted frame being accepted
/// near 2^-32 even on a link that garbles a few percent of bytes.
const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);
const CRC_LEN: usize = 4;
/// Type byte plus sequence number: the shortest payload that can be a message.
const HEADER_LEN: usize = 3;

/// The output buffer was too small for the frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EncodeError;

/// Frame an already-built payload into `out`, returning the bytes written.
///
/// # Errors
/// [`EncodeError`] when the payload is longer than [`MAX_PAYLOAD_LEN`] or `out` is too
/// short (a buffer of [`MAX_FRAME_LEN`] always suffices).
pub fn encode_payload(payload: &[u8], out: &mut [u8]) -> Result<usize, EncodeError> {
    if payload.len() > MAX_PAYLOAD_LEN {
        return Err(EncodeError);
    }
    let mut checked = [0u8; MAX_PAYLOAD_LEN + CRC_LEN];
    let body_len = payload.len() + CRC_LEN;
    checked[..payload.len()].copy_from_slice(payload);
    checked[payload.len()..body_len].copy_from_slice(&CRC.checksum(payload).to_le_bytes());
    let (first, rest) = out.split_first_mut().ok_or(EncodeError)?;
    *first = 0;
    let n = cobs::encode(&checked[..body_len], rest).map_err(|_| EncodeError)?;
    *rest.get_mut(n).ok_or(EncodeError)? = 0;
    Ok(n + 2)
}

/// Frame a command with sequence number `seq` into `out`, returning the bytes written.
///
/// # Errors
/// [`EncodeError`] when `out` is shorter than the frame.
pub fn encode_command(seq: u16, command: &Command, out: &mut [u8]) -> Result<usize, EncodeError> {
    let mut payload = [0u8; MAX_PAYLOAD_LEN];
    let mut w = Writer::new(&mut payload);
    command.write(seq, &mut w);
    let len = w.finish().ok_or(EncodeError)?;
    encode_payload(&payload[..len], out)
}

/// Frame a reply with sequence number `seq` into `out`, returning the bytes written.
///
/// # Errors
/// [`EncodeError`] when `out` is shorter than the frame.
pub fn encode_reply(seq: u16, reply: &Reply, out: &mut [u8]) -> Result<usize, EncodeError> {
    let mut payload = [0u8; MAX_PAYLOAD_LEN];
    let mut w = Writer::new(&mut payload);
    reply.write(seq, &mut w);
    let len = w.finish().ok_or(EncodeError)?;
    encode_payload(&payload[..len], out)
}

/// The CRC-32C of a payload. The controller keys its retry memory on it, so that a
/// reused sequence number with a different command is executed, not answered from
/// memory.
#[must_use]
pub fn payload_crc(payload: &[u8]) -> u32 {
    CRC.checksum(payload)
}

/// A streaming frame decoder: feed it bytes one at a time as they arrive; it returns a
/// checked payload at each delimiter. It never allocates and never needs more than
/// [`MAX_FRAME_LEN`] bytes, and whatever it is fed, it is back in step at the next
/// 0x00.
#[derive(Debug, Clone)]
pub struct Decoder {
    buf: [u8; MAX_FRAME_LEN],
    len: usize,
    overflowed: bool,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Decoder {
    #[must_use]
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_FRAME_LEN],
            len: 0,
            overflowed: false,
        }
    }

    /// Forget any partial frame, e.g. after reopening a port.
    pub fn reset(&mut self) {
        self.len = 0;
        self.overflowed = false;
    }

    /// Feed one byte. Returns `None` while inside a frame (and for empty frames), and at
    /// a delimiter the payload without its CRC (at most [`MAX_PAYLOAD_LEN`] bytes), or
    /// why the frame was dropped.
    pub fn push(&mut self, byte: u8) -> Option<Result<&[u8], FrameError>> {
        if byte != 0 {
            if let Some(slot) = self.buf.get_mut(self.len) {
                *slot = byte;
                self.len += 1;
            } else {
                self.overflowed = true;
            }
            return None;
        }
        let len = core::mem::replace(&mut self.len, 0);
        if core::mem::replace(&mut self.overflowed, false) {
            return Some(Err(FrameError::Overflow));
        }
        if len == 0 {
            return None;
        }
        let decoded = match cobs::decode_in_place(&mut self.buf[..len]) {
            Ok(n) => n,
            Err(cobs::InvalidCobs) => return Some(Err(FrameError::Cobs)),
        };
        if decoded < HEADER_LEN + CRC_LEN {
            return Some(Err(FrameError::TooShort));
        }
        if decoded > MAX_PAYLOAD_LEN + CRC_LEN {
            return Some(Err(FrameError::Overflow));
        }
        let (payload, crc) = self.buf[..decoded].split_at(decoded - CRC_LEN);
        let mut crc_bytes = [0u8; CRC_LEN];
        crc_bytes.copy_from_slice(crc);
        if CRC.checksum(payload) != u32::from_le_bytes(crc_bytes) {
            return Some(Err(FrameError::Crc));
        }
        Some(Ok(payload))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ParseError, State, StateFlags, NO_CHANNEL};

    fn feed<'d>(dec: &'d mut Decoder, bytes: &[u8]) -> Option<Result<&'d [u8], FrameError>> {
        let (last, head) = bytes.split_last()?;
        for &b in head {
            assert!(dec.push(b).is_none(), "no frame may end before the last byte");
        }
        dec.push(*last)
    }

    #[test]
    fn command_frame_layout() {
        let mut out = [0u8; MAX_FRAME_LEN];
        let n = encode_command(0x0102, &Command::Heartbeat, &mut out).unwrap();
        assert_eq!(out[0], 0);
        assert_eq!(out[n - 1], 0);
        assert!(!out[1..n - 1].contains(&0));
        // 3 payload bytes + 4 CRC bytes + 1 COBS byte + 2 delimiters.
        assert_eq!(n, 10);
        let mut dec = Decoder::new();
        let payload = feed(&mut dec, &out[..n]).unwrap().unwrap();
        assert_eq!(payload, &[0x07, 0x02, 0x01]);
    }

    #[test]
    fn crc_is_castagnoli() {
        // The check value of CRC-32C over "123456789", so other implementations of
        // docs/protocol.md can test against the same number.
        assert_eq!(payload_crc(b"123456789"), 0xE306_9283);
    }

    #[test]
    fn every_message_fits_the_frame_budget() {
        let state = State {
            boot_id: u16::MAX,
            lit_count: u16::MAX,
            channel: NO_CHANNEL,
            level: u16::MAX,
            flags: StateFlags::FAULTS,
        };
        let mut out = [0u8; MAX_FRAME_LEN];
        let status = Reply::Status(crate::Status {
            state,
            uptime_ms: u32::MAX,
            rx_frames: u32::MAX,
            rx_errors: u32::MAX,
        });
        assert!(encode_reply(u16::MAX, &status, &mut out).is_ok());
        let strobe = Command::Strobe {
            channel: 1,
            level: 2,
            on_time_us: u32::MAX,
            trigger_us: u32::MAX,
            keep_others: true,
        };
        assert!(encode_command(u16::MAX, &strobe, &mut out).is_ok());
    }

    #[test]
    fn corrupted_byte_is_rejected_and_next_frame_survives() {
        let mut a = [0u8; MAX_FRAME_LEN];
        let na = encode_command(7, &Command::AllOff, &mut a).unwrap();
        a[3] ^= 0x40;
        let mut dec = Decoder::new();
        let got = feed(&mut dec, &a[..na]);
        assert!(matches!(got, Some(Err(FrameError::Crc | FrameError::Cobs))));
        let mut b = [0u8; MAX_FRAME_LEN];
        let nb = encode_command(8, &Command::Status, &mut b).unwrap();
        let payload = feed(&mut dec, &b[..nb]).unwrap().unwrap();
        assert_eq!(Command::parse(payload), Ok((8, Command::Status)));
    }

    #[test]
    fn overflow_is_reported_once_then_decoder_recovers() {
        let mut dec = Decoder::new();
        for _ in 0..(MAX_FRAME_LEN * 3) {
            assert!(dec.push(0x55).is_none());
        }
        assert_eq!(dec.push(0), Some(Err(FrameError::Overflow)));
        assert_eq!(dec.push(0), None);
        let mut b = [0u8; MAX_FRAME_LEN];
        let nb = encode_command(9, &Command::Hello, &mut b).unwrap();
        let payload = feed(&mut dec, &b[..nb]).unwrap().unwrap();
        assert_eq!(Command::parse(payload), Ok((9, Command::Hello)));
    }

    #[test]
    fn intact_frame_with_unknown_type_reaches_the_parser() {
        let mut out = [0u8; MAX_FRAME_LEN];
        let n = encode_payload(&[0x7E, 1, 0], &mut out).unwrap();
        let mut dec = Decoder::new();
        let payload = feed(&mut dec, &out[..n]).unwrap().unwrap();
        assert_eq!(Command::parse(payload), Err(ParseError::UnknownType(0x7E)));
        assert_eq!(
            Command::parse(&[0x02, 1, 0, 5]),
            Err(ParseError::Length),
            "a truncated body must not parse"
        );
        assert_eq!(
            Command::parse(&[0x02, 1, 0, 5, 0, 1, 0, 0x02]),
            Err(ParseError::ReservedBits)
        );
        assert_eq!(Command::parse(&[0x07, 1, 0, 0]), Err(ParseError::Length));
    }

    #[test]
    fn short_frames_are_rejected() {
        let mut dec = Decoder::new();
        assert_eq!(feed(&mut dec, &[1, 1, 0]), Some(Err(FrameError::TooShort)));
        assert_eq!(feed(&mut dec, &[9, 1, 0]), Some(Err(FrameError::Cobs)));
    }
}
