//! Feed arbitrary bytes to the streaming decoder, as a serial line full of noise would.
//! Beyond "never panics", every message it accepts must re-encode into a frame that
//! decodes to the same message, and a clean frame sent after the noise must come
//! through: the decoder can never be left out of step.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rgbn_protocol::{encode_command, encode_reply, Command, Decoder, Reply, MAX_FRAME_LEN, MAX_PAYLOAD_LEN};

fn check_command(seq: u16, command: Command) {
    let mut frame = [0u8; MAX_FRAME_LEN];
    let n = encode_command(seq, &command, &mut frame).expect("every command fits a frame");
    let mut dec = Decoder::new();
    let mut got = None;
    for &b in &frame[..n] {
        if let Some(r) = dec.push(b) {
            got = Some(Command::parse(r.expect("own frame is intact")).expect("parses"));
        }
    }
    assert_eq!(got, Some((seq, command)));
}

fn check_reply(seq: u16, reply: Reply) {
    let mut frame = [0u8; MAX_FRAME_LEN];
    let n = encode_reply(seq, &reply, &mut frame).expect("every reply fits a frame");
    let mut dec = Decoder::new();
    let mut got = None;
    for &b in &frame[..n] {
        if let Some(r) = dec.push(b) {
            got = Some(Reply::parse(r.expect("own frame is intact")).expect("parses"));
        }
    }
    assert_eq!(got, Some((seq, reply)));
}

fuzz_target!(|data: &[u8]| {
    let mut dec = Decoder::new();
    for &b in data {
        if let Some(Ok(payload)) = dec.push(b) {
            assert!(payload.len() <= MAX_PAYLOAD_LEN);
            if let Ok((seq, c)) = Command::parse(payload) {
                check_command(seq, c);
            }
            if let Ok((seq, r)) = Reply::parse(payload) {
                check_reply(seq, r);
            }
        }
    }
    // Whatever state the noise left the decoder in, the next frame gets through.
    let mut frame = [0u8; MAX_FRAME_LEN];
    let n = encode_command(0xBEEF, &Command::Heartbeat, &mut frame).expect("fits");
    let mut last = None;
    for &b in &frame[..n] {
        if let Some(r) = dec.push(b) {
            last = Some(r.map(Command::parse));
        }
    }
    assert_eq!(last, Some(Ok(Ok((0xBEEF, Command::Heartbeat)))));
});
