//! Property tests of the codec: every message survives a round trip, any garbage is
//! forgotten by the next frame, and a corrupted frame is never taken for another message.

use proptest::prelude::*;
use rgbn_protocol::{
    encode_command, encode_reply, Banner, Command, Decoder, ErrorCode, FirmwareVersion, Reply, State, StateFlags,
    Status, MAX_FRAME_LEN,
};

fn command() -> impl Strategy<Value = Command> {
    prop_oneof![
        Just(Command::Hello),
        (any::<u16>(), any::<u16>(), any::<bool>()).prop_map(|(channel, level, keep_others)| {
            Command::Light {
                channel,
                level,
                keep_others,
            }
        }),
        Just(Command::AllOff),
        (any::<u16>(), any::<u16>(), any::<u32>(), any::<u32>(), any::<bool>()).prop_map(
            |(channel, level, on_time_us, trigger_us, keep_others)| {
                Command::Strobe {
                    channel,
                    level,
                    on_time_us,
                    trigger_us,
                    keep_others,
                }
            }
        ),
        (any::<u16>(), any::<u16>(), any::<u32>(), any::<bool>()).prop_map(
            |(channel, level, max_on_time_us, keep_others)| Command::Arm {
                channel,
                level,
                max_on_time_us,
                keep_others,
            }
        ),
        Just(Command::Status),
        Just(Command::Heartbeat),
    ]
}

fn state() -> impl Strategy<Value = State> {
    (any::<u16>(), any::<u16>(), any::<u16>(), any::<u16>(), 0u8..0x20).prop_map(
        |(boot_id, lit_count, channel, level, bits)| State {
            boot_id,
            lit_count,
            channel,
            level,
            flags: StateFlags::from_bits(bits).unwrap(),
        },
    )
}

fn reply() -> impl Strategy<Value = Reply> {
    let code = prop_oneof![
        Just(ErrorCode::BadChannel),
        Just(ErrorCode::TooLong),
        Just(ErrorCode::UnknownCommand),
        Just(ErrorCode::Malformed),
    ];
    prop_oneof![
        state().prop_map(Reply::Ack),
        (code, state()).prop_map(|(code, state)| Reply::Nack { code, state }),
        (
            any::<u16>(),
            any::<[u8; 3]>(),
            any::<u16>(),
            any::<u32>(),
            any::<u32>(),
            any::<u16>()
        )
            .prop_map(
                |(protocol_version, fw, channels, watchdog_ms, max_on_time_ms, boot_id)| {
                    Reply::Banner(Banner {
                        protocol_version,
                        firmware: FirmwareVersion {
                            major: fw[0],
                            minor: fw[1],
                            patch: fw[2],
                        },
                        channels,
                        watchdog_ms,
                        max_on_time_ms,
                        boot_id,
                    })
                }
            ),
        (state(), any::<u32>(), any::<u32>(), any::<u32>()).prop_map(|(state, uptime_ms, rx_frames, rx_errors)| {
            Reply::Status(Status {
                state,
                uptime_ms,
                rx_frames,
                rx_errors,
            })
        }),
    ]
}

fn command_frame(seq: u16, c: &Command) -> Vec<u8> {
    let mut out = [0u8; MAX_FRAME_LEN];
    let n = encode_command(seq, c, &mut out).unwrap();
    out[..n].to_vec()
}

fn reply_frame(seq: u16, r: &Reply) -> Vec<u8> {
    let mut out = [0u8; MAX_FRAME_LEN];
    let n = encode_reply(seq, r, &mut out).unwrap();
    out[..n].to_vec()
}

/// Every command the decoder yields from `bytes`, and how many frames it dropped.
fn decode_commands(bytes: &[u8]) -> (Vec<(u16, Command)>, usize) {
    let mut dec = Decoder::new();
    let mut got = Vec::new();
    let mut dropped = 0;
    for &b in bytes {
        match dec.push(b) {
            Some(Ok(payload)) => match Command::parse(payload) {
                Ok(m) => got.push(m),
                Err(_) => dropped += 1,
            },
            Some(Err(_)) => dropped += 1,
            None => {}
        }
    }
    (got, dropped)
}

fn decode_replies(bytes: &[u8]) -> Vec<(u16, Reply)> {
    let mut dec = Decoder::new();
    let mut got = Vec::new();
    for &b in bytes {
        if let Some(Ok(payload)) = dec.push(b) {
            if let Ok(m) = Reply::parse(payload) {
                got.push(m);
            }
        }
    }
    got
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn command_round_trip(seq in any::<u16>(), c in command()) {
        let frame = command_frame(seq, &c);
        prop_assert!(frame.len() <= MAX_FRAME_LEN);
        prop_assert_eq!(frame[0], 0);
        prop_assert_eq!(frame[frame.len() - 1], 0);
        prop_assert!(!frame[1..frame.len() - 1].contains(&0));
        let (got, dropped) = decode_commands(&frame);
        prop_assert_eq!(dropped, 0);
        prop_assert_eq!(got, vec![(seq, c)]);
    }

    #[test]
    fn reply_round_trip(seq in any::<u16>(), r in reply()) {
        let frame = reply_frame(seq, &r);
        prop_assert!(frame.len() <= MAX_FRAME_LEN);
        prop_assert_eq!(decode_replies(&frame), vec![(seq, r)]);
    }

    /// A stream of frames fed in one go comes out whole and in order.
    #[test]
    fn stream_of_frames(msgs in prop::collection::vec((any::<u16>(), command()), 1..20)) {
        let bytes: Vec<u8> = msgs.iter().flat_map(|(s, c)| command_frame(*s, c)).collect();
        let (got, dropped) = decode_commands(&bytes);
        prop_assert_eq!(dropped, 0);
        prop_assert_eq!(got, msgs);
    }

    /// Whatever came before (line noise, half a frame from before a reset), the next
    /// frame is decoded: the garbage costs at most the frames it overlapped.
    #[test]
    fn resynchronises_after_garbage(
        garbage in prop::collection::vec(any::<u8>(), 0..300),
        seq in any::<u16>(),
        c in command(),
    ) {
        let mut bytes = garbage;
        bytes.extend(command_frame(seq, &c));
        let (got, _) = decode_commands(&bytes);
        prop_assert_eq!(got.last(), Some(&(seq, c)));
    }

    /// Garbage alone never panics the decoder and is (with overwhelming probability)
    /// never taken for a message; a 32-bit CRC makes a false accept a 2^-32 event.
    #[test]
    fn garbage_is_not_a_message(garbage in prop::collection::vec(any::<u8>(), 0..600)) {
        let (got, _) = decode_commands(&garbage);
        prop_assert!(got.is_empty(), "garbage decoded as {:?}", got);
    }

    /// One garbled, dropped or inserted byte anywhere in a frame never turns it into a
    /// different message: it is either rejected or (for a delimiter hit) still the same.
    #[test]
    fn corruption_never_yields_a_different_message(
        seq in any::<u16>(),
        c in command(),
        at in any::<prop::sample::Index>(),
        byte in any::<u8>(),
        how in 0u8..3,
    ) {
        let mut frame = command_frame(seq, &c);
        let i = at.index(frame.len());
        match how {
            0 => { if frame[i] == byte { return Ok(()); } frame[i] = byte; }
            1 => { frame.remove(i); }
            _ => { frame.insert(i, byte); }
        }
        let (got, _) = decode_commands(&frame);
        for m in got {
            prop_assert_eq!(m, (seq, c));
        }
    }

    /// Arbitrary chunking of the input (as reads return it) changes nothing.
    #[test]
    fn chunking_does_not_matter(
        msgs in prop::collection::vec((1u16.., reply()), 1..8),
        cuts in prop::collection::vec(any::<prop::sample::Index>(), 0..10),
    ) {
        let bytes: Vec<u8> = msgs.iter().flat_map(|(s, r)| reply_frame(*s, r)).collect();
        let mut points: Vec<usize> = cuts.iter().map(|c| c.index(bytes.len())).collect();
        points.sort_unstable();
        let mut dec = Decoder::new();
        let mut got = Vec::new();
        let mut start = 0;
        for end in points.into_iter().chain([bytes.len()]) {
            for &b in &bytes[start..end] {
                if let Some(Ok(p)) = dec.push(b) {
                    got.push(Reply::parse(p).unwrap());
                }
            }
            start = end;
        }
        prop_assert_eq!(got, msgs);
    }
}
