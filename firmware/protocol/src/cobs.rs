//! Consistent Overhead Byte Stuffing: removes every 0x00 from a frame so that 0x00 can
//! delimit frames. A receiver that lands in the middle of a frame (after a reset, a
//! dropped byte, line noise) is back in step at the next 0x00, whatever the payload held.

/// The output would not fit in the caller's buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BufferTooSmall;

/// The bytes between two delimiters are not a valid COBS encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InvalidCobs;

/// Worst-case encoded length of `len` input bytes (one extra byte per 254).
#[must_use]
pub const fn max_encoded_len(len: usize) -> usize {
    len + len / 254 + 1
}

/// Encode `input` into `out`, returning the number of bytes written. The output holds
/// no 0x00 and no delimiter; the caller adds those.
///
/// # Errors
/// [`BufferTooSmall`] when `out` is shorter than the encoding needs.
pub fn encode(input: &[u8], out: &mut [u8]) -> Result<usize, BufferTooSmall> {
    // `code_at` is where the current block's length byte goes; it is filled in when the
    // block ends (at a zero, at 254 data bytes, or at the end of the input).
    let mut code_at = 0usize;
    let mut write_at = 1usize;
    let mut code: u8 = 1;
    for &byte in input {
        if byte == 0 {
            *out.get_mut(code_at).ok_or(BufferTooSmall)? = code;
            code_at = write_at;
            write_at += 1;
            code = 1;
            continue;
        }
        *out.get_mut(write_at).ok_or(BufferTooSmall)? = byte;
        write_at += 1;
        code += 1;
        if code == 0xFF {
            *out.get_mut(code_at).ok_or(BufferTooSmall)? = code;
            code_at = write_at;
            write_at += 1;
            code = 1;
        }
    }
    *out.get_mut(code_at).ok_or(BufferTooSmall)? = code;
    // A block closed by exactly 254 data bytes at the very end leaves an empty trailing
    // block whose code byte (1) is redundant but harmless; decoders accept both forms.
    Ok(write_at)
}

/// Decode a COBS block sequence in place, returning the decoded length. Decoding never
/// writes ahead of where it reads, so one buffer serves as input and output.
///
/// # Errors
/// [`InvalidCobs`] when a length byte is zero or points past the end.
pub fn decode_in_place(buf: &mut [u8]) -> Result<usize, InvalidCobs> {
    let len = buf.len();
    let mut read_at = 0usize;
    let mut write_at = 0usize;
    while read_at < len {
        let code = usize::from(buf[read_at]);
        if code == 0 || read_at + code > len {
            return Err(InvalidCobs);
        }
        read_at += 1;
        for _ in 1..code {
            buf[write_at] = buf[read_at];
            if buf[write_at] == 0 {
                return Err(InvalidCobs);
            }
            write_at += 1;
            read_at += 1;
        }
        if code != 0xFF && read_at < len {
            buf[write_at] = 0;
            write_at += 1;
        }
    }
    Ok(write_at)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip(input: &[u8]) -> ([u8; 600], usize) {
        let mut enc = [0u8; 600];
        let n = encode(input, &mut enc).unwrap();
        assert!(!enc[..n].contains(&0), "encoding must hold no zero");
        assert!(n <= max_encoded_len(input.len()));
        let mut dec = enc;
        let m = decode_in_place(&mut dec[..n]).unwrap();
        assert_eq!(&dec[..m], input);
        (enc, n)
    }

    #[test]
    fn known_vectors() {
        // Vectors from the COBS paper / Wikipedia table.
        let (e, n) = round_trip(&[0x00]);
        assert_eq!(&e[..n], &[0x01, 0x01]);
        let (e, n) = round_trip(&[0x00, 0x00]);
        assert_eq!(&e[..n], &[0x01, 0x01, 0x01]);
        let (e, n) = round_trip(&[0x11, 0x22, 0x00, 0x33]);
        assert_eq!(&e[..n], &[0x03, 0x11, 0x22, 0x02, 0x33]);
        let (e, n) = round_trip(&[0x11, 0x00, 0x00, 0x00]);
        assert_eq!(&e[..n], &[0x02, 0x11, 0x01, 0x01, 0x01]);
        let (e, n) = round_trip(&[]);
        assert_eq!(&e[..n], &[0x01]);
    }

    #[test]
    fn long_runs_without_zero() {
        let data: [u8; 254] = core::array::from_fn(|i| (i % 255 + 1) as u8);
        let (e, _) = round_trip(&data);
        assert_eq!(e[0], 0xFF);
        let data: [u8; 520] = core::array::from_fn(|i| (i % 200 + 1) as u8);
        round_trip(&data);
    }

    #[test]
    fn rejects_bad_length_bytes() {
        assert_eq!(decode_in_place(&mut [0x05, 0x01]), Err(InvalidCobs));
        assert_eq!(decode_in_place(&mut [0x00, 0x01]), Err(InvalidCobs));
    }

    #[test]
    fn too_small_output_is_an_error_not_a_panic() {
        let mut out = [0u8; 3];
        assert_eq!(encode(&[1, 2, 3, 4], &mut out), Err(BufferTooSmall));
        assert_eq!(encode(&[0, 0, 0, 0], &mut out), Err(BufferTooSmall));
        assert_eq!(encode(&[1], &mut []), Err(BufferTooSmall));
    }
}
