//! Motion-JPEG buffers to linear frames.

use std::io::Cursor;

use image::codecs::jpeg::JpegDecoder;
use image::DynamicImage;

use super::transfer::lut8;
use super::{RawFrame, Transfer};
use crate::error::DeviceErrorKind;
use crate::stack::Image16;
use crate::{Error, Result};

pub(super) fn mjpg_to_linear(raw: &RawFrame<'_>, transfer: Transfer) -> Result<Image16> {
    let corrupt = |why: String| {
        Error::device(
            DeviceErrorKind::Protocol,
            format!("corrupt MJPG frame ({} bytes): {why}", raw.data.len()),
        )
    };
    let jpeg = mjpeg_with_default_tables(raw.data).map_err(corrupt)?;
    let decoder = JpegDecoder::new(Cursor::new(&jpeg[..])).map_err(|e| corrupt(e.to_string()))?;
    let rgb = DynamicImage::from_decoder(decoder)
        .map_err(|e| corrupt(e.to_string()))?
        .into_rgb8();
    let (width, height) = (rgb.width() as usize, rgb.height() as usize);
    if (width, height) != (raw.width, raw.height) {
        return Err(corrupt(format!(
            "decodes to {width}x{height} but the stream was negotiated at {}x{}",
            raw.width, raw.height
        )));
    }
    let lut = lut8(transfer);
    let data = rgb.as_raw().iter().map(|&v| lut[usize::from(v)]).collect();
    Ok(Image16 {
        width,
        height,
        channels: 3,
        data,
    })
}

const SOI: u8 = 0xD8;
const SOS: u8 = 0xDA;
const DHT: u8 = 0xC4;
const APP0: u8 = 0xE0;
/// An APP0 segment tagged `AVI1`: the OpenDML marker that tells a decoder the
/// standard Huffman tables (ITU T.81 K.3) apply because the stream left them out.
const AVI1_APP0: [u8; 9] = [0xFF, APP0, 0x00, 0x07, b'A', b'V', b'I', b'1', 0x00];

/// The JPEG to decode: `data` itself, or `data` with an `AVI1` APP0 segment inserted
/// after SOI when the stream carries no Huffman tables and does not say so.
///
/// Many UVC cameras send MJPG frames without DHT segments, relying on the standard
/// tables of the MJPEG convention; without them a JPEG decoder cannot decode the scan.
/// Decoders fill in the standard tables only when they see the AVI1 tag, so a stream
/// that omits both would fail on every frame. Segments are walked up to the first
/// SOS; the scan data is never touched.
pub fn mjpeg_with_default_tables(data: &[u8]) -> std::result::Result<Vec<u8>, String> {
    if data.len() < 4 || data[0] != 0xFF || data[1] != SOI {
        return Err("no JPEG start-of-image marker".into());
    }
    let mut pos = 2;
    let mut has_tables = false;
    loop {
        // Markers may be padded with extra 0xFF bytes.
        while data.get(pos) == Some(&0xFF) && data.get(pos + 1) == Some(&0xFF) {
            pos += 1;
        }
        let (Some(&0xFF), Some(&marker)) = (data.get(pos), data.get(pos + 1)) else {
            return Err(format!("no segment marker at byte {pos}"));
        };
        if marker == SOS {
            break;
        }
        let len = match (data.get(pos + 2), data.get(pos + 3)) {
            (Some(&hi), Some(&lo)) => usize::from(u16::from_be_bytes([hi, lo])),
            _ => return Err(format!("segment at byte {pos} is cut off")),
        };
        if len < 2 {
            return Err(format!("segment at byte {pos} has an impossible length {len}"));
        }
        let body = data.get(pos + 4..pos + 2 + len);
        match marker {
            DHT => has_tables = true,
            APP0 if body.is_some_and(|b| b.starts_with(b"AVI1")) => has_tables = true,
            _ => {}
        }
        pos += 2 + len;
    }
    let mut out = Vec::with_capacity(data.len() + AVI1_APP0.len());
    out.extend_from_slice(&data[..2]);
    if !has_tables {
        out.extend_from_slice(&AVI1_APP0);
    }
    out.extend_from_slice(&data[2..]);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::super::{to_linear, Decoding, PixelFormat};
    use super::*;

    fn raw(width: usize, height: usize, data: &[u8]) -> RawFrame<'_> {
        RawFrame {
            format: PixelFormat::Mjpg,
            width,
            height,
            stride_bytes: 0,
            data,
        }
    }

    fn encode_jpeg(width: u32, height: u32, pixel: impl Fn(u32, u32) -> [u8; 3]) -> Vec<u8> {
        let img = image::RgbImage::from_fn(width, height, |x, y| image::Rgb(pixel(x, y)));
        let mut bytes = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 95)
            .encode_image(&img)
            .unwrap();
        bytes
    }

    /// The same JPEG with every DHT segment cut out, as many UVC cameras send it.
    fn strip_huffman_tables(jpeg: &[u8]) -> Vec<u8> {
        let mut out = jpeg[..2].to_vec();
        let mut pos = 2;
        while jpeg[pos + 1] != SOS {
            let len = usize::from(u16::from_be_bytes([jpeg[pos + 2], jpeg[pos + 3]]));
            if jpeg[pos + 1] != DHT {
                out.extend_from_slice(&jpeg[pos..pos + 2 + len]);
            }
            pos += 2 + len;
        }
        out.extend_from_slice(&jpeg[pos..]);
        out
    }

    #[test]
    fn mjpg_decodes_and_linearises() {
        // Flat colours survive JPEG almost exactly: left half dark grey, right half white.
        let jpeg = encode_jpeg(16, 8, |x, _| if x < 8 { [64, 64, 64] } else { [255, 255, 255] });
        let img = to_linear(&raw(16, 8, &jpeg), &Decoding::default()).unwrap();
        assert_eq!((img.width, img.height, img.channels), (16, 8, 3));
        let dark = f64::from(crate::colour::srgb_to_linear(64.0 / 255.0)) * 65535.0;
        let left = f64::from(img.data[(4 * 16 + 2) * 3]);
        // Two 8-bit codes of JPEG error around code 64 are about 60 linear steps.
        assert!((left - dark).abs() < 120.0, "{left} vs {dark}");
        let right = img.data[(4 * 16 + 13) * 3 + 1];
        assert!(right > 64000, "{right}");
    }

    #[test]
    fn mjpg_without_huffman_tables_decodes_like_the_original() {
        let jpeg = encode_jpeg(16, 16, |x, y| [(x * 16) as u8, (y * 16) as u8, 128]);
        let stripped = strip_huffman_tables(&jpeg);
        assert!(stripped.len() < jpeg.len(), "the fixture must really lose its tables");
        let a = to_linear(&raw(16, 16, &jpeg), &Decoding::default()).unwrap();
        let b = to_linear(&raw(16, 16, &stripped), &Decoding::default()).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn jpeg_with_tables_is_passed_through_unchanged() {
        let jpeg = encode_jpeg(8, 8, |_, _| [1, 2, 3]);
        assert_eq!(mjpeg_with_default_tables(&jpeg).unwrap(), jpeg);
        let stripped = strip_huffman_tables(&jpeg);
        let patched = mjpeg_with_default_tables(&stripped).unwrap();
        assert_eq!(&patched[2..2 + AVI1_APP0.len()], &AVI1_APP0);
        // Already tagged: nothing more is inserted.
        assert_eq!(mjpeg_with_default_tables(&patched).unwrap(), patched);
    }

    #[test]
    fn mjpg_size_mismatch_and_garbage_are_protocol_errors() {
        let jpeg = encode_jpeg(16, 8, |_, _| [10, 10, 10]);
        let err = to_linear(&raw(32, 8, &jpeg), &Decoding::default()).unwrap_err();
        assert_eq!(err.device_kind(), Some(DeviceErrorKind::Protocol));
        assert!(
            err.to_string().contains("16x8") && err.to_string().contains("32x8"),
            "{err}"
        );

        let err = to_linear(&raw(16, 8, &[1, 2, 3, 4, 5]), &Decoding::default()).unwrap_err();
        assert_eq!(err.device_kind(), Some(DeviceErrorKind::Protocol));
        assert!(err.to_string().contains("start-of-image"), "{err}");

        // A frame cut short in its headers, as a USB transfer error leaves it.
        let err = to_linear(&raw(16, 8, &jpeg[..40]), &Decoding::default()).unwrap_err();
        assert_eq!(err.device_kind(), Some(DeviceErrorKind::Protocol), "{err}");
    }
}
