//! Raw camera buffers to linear frames.
//!
//! Every stage after capture assumes linear samples (see `DESIGN.md`, "Radiometry"), so
//! the camera backends hand their buffers to [`to_linear`] and never pass gamma-encoded
//! values on. The functions here are pure: bytes and a description in, an [`Image16`]
//! out. That keeps them testable on hand-made fixtures, which matters because no
//! camera can be attached to the build machine.
//!
//! # Colour choices
//!
//! * **YUYV quantisation: limited range by default.** V4L2 defines the default
//!   quantisation of every Y'CbCr format as limited ("studio") range, Y' in 16..=235
//!   and Cb/Cr in 16..=240, except for the JPEG colourspace, which is full range.
//!   UVC webcams follow that default. Decoding limited-range data as full range
//!   would lift blacks and compress highlights, a non-linearity photometric stereo
//!   would read as shape. The backend switches to [`YuvRange::Full`] only when the
//!   driver reports full-range quantisation or the JPEG colourspace. Values outside
//!   the nominal range (super-whites) clamp to full scale, which later stages then
//!   treat as clipped, the honest reading of a sample the encoder could not represent.
//! * **Matrix: BT.601 by default**, which V4L2 specifies for the sRGB, SMPTE 170M and
//!   JPEG colourspaces; BT.709 when the driver reports the Rec. 709 colourspace.
//! * **MJPG** is JFIF: full-range BT.601 by definition, decoded by the `image` crate.
//!   UVC cameras often omit the Huffman tables (the AVI1 "MJPEG" convention); see
//!   [`mjpeg_with_default_tables`].
//! * **Transfer:** 8-bit data (YUYV, MJPG, GREY, RGB3) is taken as sRGB-encoded and
//!   decoded with the sRGB curve unless the driver says it is linear
//!   ([`Transfer::Linear`], V4L2's "no transfer function"). Y16 is always taken as
//!   linear, as the design asks of 16-bit input.
//! * Output is always scaled to the full `u16` range, so the camera's white level
//!   is [`LINEAR_WHITE_LEVEL`] whatever the source depth.

mod mjpeg;
mod transfer;

use std::str::FromStr;

pub use self::mjpeg::mjpeg_with_default_tables;
use self::mjpeg::mjpg_to_linear;
use self::transfer::{linear_unit_to_16, lut8, srgb_unit_to_linear16};
use crate::error::DeviceErrorKind;
use crate::stack::Image16;
use crate::{Error, Result};

/// Full scale of every image [`to_linear`] produces.
pub const LINEAR_WHITE_LEVEL: u16 = u16::MAX;

/// The V4L2 pixel formats the station can turn into linear frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum PixelFormat {
    /// Packed 4:2:2 Y'CbCr, `Y0 U Y1 V` per pixel pair.
    Yuyv,
    /// Motion JPEG: one JFIF image per buffer.
    Mjpg,
    /// 8-bit luma.
    Grey,
    /// 16-bit luma, little-endian.
    Y16,
    /// 8-bit R, G, B per pixel.
    Rgb3,
}

impl PixelFormat {
    /// Every supported format, in the default negotiation preference: the
    /// uncompressed 8-bit colour format first (no compression artefacts), then the
    /// higher-depth mono format, then 8-bit mono and RGB, and MJPG last because its
    /// block artefacts bias normals.
    pub const DEFAULT_PREFERENCE: [PixelFormat; 5] = [
        PixelFormat::Yuyv,
        PixelFormat::Y16,
        PixelFormat::Grey,
        PixelFormat::Rgb3,
        PixelFormat::Mjpg,
    ];

    /// The V4L2 four-character code. Note the trailing space of `"Y16 "`.
    pub fn fourcc(self) -> [u8; 4] {
        match self {
            PixelFormat::Yuyv => *b"YUYV",
            PixelFormat::Mjpg => *b"MJPG",
            PixelFormat::Grey => *b"GREY",
            PixelFormat::Y16 => *b"Y16 ",
            PixelFormat::Rgb3 => *b"RGB3",
        }
    }

    pub fn from_fourcc(fourcc: &[u8; 4]) -> Option<Self> {
        Self::DEFAULT_PREFERENCE.into_iter().find(|f| &f.fourcc() == fourcc)
    }

    /// The four-character code without trailing spaces, as users type it.
    pub fn name(self) -> &'static str {
        match self {
            PixelFormat::Yuyv => "YUYV",
            PixelFormat::Mjpg => "MJPG",
            PixelFormat::Grey => "GREY",
            PixelFormat::Y16 => "Y16",
            PixelFormat::Rgb3 => "RGB3",
        }
    }

    /// Channels of the linear image this format becomes.
    pub fn channels(self) -> usize {
        match self {
            PixelFormat::Grey | PixelFormat::Y16 => 1,
            PixelFormat::Yuyv | PixelFormat::Mjpg | PixelFormat::Rgb3 => 3,
        }
    }

    /// Bytes of one packed row, or `None` for compressed formats whose rows have no
    /// fixed size. YUYV stores pixels in pairs, so an odd width still takes a whole
    /// final pair.
    pub fn packed_row_bytes(self, width: usize) -> Option<usize> {
        match self {
            PixelFormat::Yuyv => Some(width.div_ceil(2) * 4),
            PixelFormat::Grey => Some(width),
            PixelFormat::Y16 => Some(width * 2),
            PixelFormat::Rgb3 => Some(width * 3),
            PixelFormat::Mjpg => None,
        }
    }
}

impl std::fmt::Display for PixelFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for PixelFormat {
    type Err = Error;

    /// Parses `YUYV`, `MJPG` (or `MJPEG`), `GREY` (or `GRAY`), `Y16` and `RGB3`,
    /// case-insensitively.
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_uppercase().as_str() {
            "YUYV" => Ok(PixelFormat::Yuyv),
            "MJPG" | "MJPEG" => Ok(PixelFormat::Mjpg),
            "GREY" | "GRAY" => Ok(PixelFormat::Grey),
            "Y16" => Ok(PixelFormat::Y16),
            "RGB3" => Ok(PixelFormat::Rgb3),
            other => Err(Error::Invalid(format!(
                "unknown pixel format {other:?}: expected one of YUYV, MJPG, GREY, Y16, RGB3"
            ))),
        }
    }
}

/// How Y'CbCr code values map onto the nominal range.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum YuvRange {
    /// Y' 16..=235, Cb/Cr 16..=240 (V4L2's default for Y'CbCr).
    Limited,
    /// Y', Cb, Cr all 0..=255 (JPEG).
    Full,
}

/// Which luma coefficients the encoder used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum YuvMatrix {
    Bt601,
    Bt709,
}

impl YuvMatrix {
    /// `(Kr, Kb)`; `Kg = 1 - Kr - Kb`.
    fn coefficients(self) -> (f32, f32) {
        match self {
            YuvMatrix::Bt601 => (0.299, 0.114),
            YuvMatrix::Bt709 => (0.2126, 0.0722),
        }
    }
}

/// How 8-bit code values relate to light.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Transfer {
    /// The sRGB curve (IEC 61966-2-1), what webcams deliver.
    Srgb,
    /// Code values are proportional to light already.
    Linear,
}

/// The colour interpretation of a stream, fixed when the format is negotiated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Decoding {
    pub range: YuvRange,
    pub matrix: YuvMatrix,
    pub transfer: Transfer,
}

impl Default for Decoding {
    /// What V4L2 means when a driver says nothing: limited range, BT.601, sRGB.
    fn default() -> Self {
        Self {
            range: YuvRange::Limited,
            matrix: YuvMatrix::Bt601,
            transfer: Transfer::Srgb,
        }
    }
}

/// One buffer as the driver filled it.
#[derive(Debug, Clone, Copy)]
pub struct RawFrame<'a> {
    pub format: PixelFormat,
    pub width: usize,
    pub height: usize,
    /// Bytes from the start of one row to the next (V4L2 `bytesperline`); 0 means
    /// packed rows. Ignored for MJPG.
    pub stride_bytes: usize,
    /// The used part of the buffer (V4L2 `bytesused`, not the mapping's length).
    pub data: &'a [u8],
}

/// Decode a raw buffer into a linear image scaled to [`LINEAR_WHITE_LEVEL`].
///
/// A buffer too short for its declared size, a stride narrower than a row, or a
/// corrupt JPEG is a [`DeviceErrorKind::Protocol`] error: the device delivered
/// something other than what was negotiated, and grabbing again may help.
pub fn to_linear(raw: &RawFrame<'_>, decoding: &Decoding) -> Result<Image16> {
    if raw.width == 0 || raw.height == 0 {
        return Err(Error::Invalid(format!(
            "{} frame has an empty size {}x{}",
            raw.format, raw.width, raw.height
        )));
    }
    match raw.format {
        PixelFormat::Mjpg => mjpg_to_linear(raw, decoding.transfer),
        PixelFormat::Yuyv => {
            let rows = Rows::new(raw)?;
            Ok(yuyv_to_linear(&rows, decoding))
        }
        PixelFormat::Grey => {
            let rows = Rows::new(raw)?;
            let lut = lut8(decoding.transfer);
            Ok(map_rows(&rows, 1, |row, out| {
                for (o, &v) in out.iter_mut().zip(row) {
                    *o = lut[usize::from(v)];
                }
            }))
        }
        PixelFormat::Rgb3 => {
            let rows = Rows::new(raw)?;
            let lut = lut8(decoding.transfer);
            Ok(map_rows(&rows, 3, |row, out| {
                for (o, &v) in out.iter_mut().zip(row) {
                    *o = lut[usize::from(v)];
                }
            }))
        }
        PixelFormat::Y16 => {
            let rows = Rows::new(raw)?;
            Ok(map_rows(&rows, 1, |row, out| {
                for (o, pair) in out.iter_mut().zip(row.chunks_exact(2)) {
                    *o = u16::from_le_bytes([pair[0], pair[1]]);
                }
            }))
        }
    }
}

/// The rows of an uncompressed buffer, checked against its declared geometry.
struct Rows<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
    stride: usize,
    row_bytes: usize,
}

impl<'a> Rows<'a> {
    fn new(raw: &RawFrame<'a>) -> Result<Self> {
        let Some(row_bytes) = raw.format.packed_row_bytes(raw.width) else {
            return Err(Error::Invalid(format!("{} is compressed and has no rows", raw.format)));
        };
        let stride = if raw.stride_bytes == 0 {
            row_bytes
        } else {
            raw.stride_bytes
        };
        if stride < row_bytes {
            return Err(Error::device(
                DeviceErrorKind::Protocol,
                format!(
                    "{} {}x{} needs {row_bytes} bytes per row but the driver reports a stride of {stride}",
                    raw.format, raw.width, raw.height
                ),
            ));
        }
        // The last row need not carry its padding.
        let needed = stride * (raw.height - 1) + row_bytes;
        if raw.data.len() < needed {
            return Err(Error::device(
                DeviceErrorKind::Protocol,
                format!(
                    "truncated {} frame: {}x{} needs {needed} bytes, the buffer holds {}",
                    raw.format,
                    raw.width,
                    raw.height,
                    raw.data.len()
                ),
            ));
        }
        Ok(Self {
            data: raw.data,
            width: raw.width,
            height: raw.height,
            stride,
            row_bytes,
        })
    }

    fn row(&self, y: usize) -> &'a [u8] {
        let start = y * self.stride;
        &self.data[start..start + self.row_bytes]
    }
}

/// Build an image row by row; `f` fills the `width * channels` samples of one row.
fn map_rows(rows: &Rows<'_>, channels: usize, mut f: impl FnMut(&[u8], &mut [u16])) -> Image16 {
    let mut image = Image16::new(rows.width, rows.height, channels);
    let out_row = rows.width * channels;
    for (y, out) in image.data.chunks_exact_mut(out_row).enumerate() {
        f(rows.row(y), out);
    }
    image
}

fn yuyv_to_linear(rows: &Rows<'_>, decoding: &Decoding) -> Image16 {
    let yuv = YuvToRgb::new(decoding.range, decoding.matrix);
    let linear = |v: f32| match decoding.transfer {
        Transfer::Srgb => srgb_unit_to_linear16(v),
        Transfer::Linear => linear_unit_to_16(v),
    };
    let width = rows.width;
    map_rows(rows, 3, |row, out| {
        for (pair, quad) in row.chunks_exact(4).enumerate() {
            let (y0, u, y1, v) = (quad[0], quad[1], quad[2], quad[3]);
            for (k, luma) in [y0, y1].into_iter().enumerate() {
                let x = pair * 2 + k;
                // An odd width leaves the second pixel of the last pair unused.
                if x >= width {
                    break;
                }
                let rgb = yuv.convert(luma, u, v);
                for c in 0..3 {
                    out[x * 3 + c] = linear(rgb[c]);
                }
            }
        }
    })
}

/// Y'CbCr code values to non-linear R'G'B' in 0..=1 (clamped).
struct YuvToRgb {
    y_offset: f32,
    y_scale: f32,
    c_scale: f32,
    r_cr: f32,
    g_cb: f32,
    g_cr: f32,
    b_cb: f32,
}

impl YuvToRgb {
    fn new(range: YuvRange, matrix: YuvMatrix) -> Self {
        let (y_offset, y_scale, c_scale) = match range {
            YuvRange::Limited => (16.0, 1.0 / 219.0, 1.0 / 224.0),
            YuvRange::Full => (0.0, 1.0 / 255.0, 1.0 / 255.0),
        };
        let (kr, kb) = matrix.coefficients();
        let kg = 1.0 - kr - kb;
        Self {
            y_offset,
            y_scale,
            c_scale,
            r_cr: 2.0 * (1.0 - kr),
            g_cb: 2.0 * kb * (1.0 - kb) / kg,
            g_cr: 2.0 * kr * (1.0 - kr) / kg,
            b_cb: 2.0 * (1.0 - kb),
        }
    }

    fn convert(&self, y: u8, u: u8, v: u8) -> [f32; 3] {
        let luma = (f32::from(y) - self.y_offset) * self.y_scale;
        let cb = (f32::from(u) - 128.0) * self.c_scale;
        let cr = (f32::from(v) - 128.0) * self.c_scale;
        [
            luma + self.r_cr * cr,
            luma - self.g_cb * cb - self.g_cr * cr,
            luma + self.b_cb * cb,
        ]
        .map(|c| c.clamp(0.0, 1.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(format: PixelFormat, width: usize, height: usize, data: &[u8]) -> RawFrame<'_> {
        RawFrame {
            format,
            width,
            height,
            stride_bytes: 0,
            data,
        }
    }

    use super::transfer::srgb_reference;

    fn exact_srgb(code: u8) -> f64 {
        srgb_reference(f64::from(code) / 255.0) * 65535.0
    }

    #[test]
    fn fourcc_names_round_trip_and_y16_keeps_its_space() {
        for f in PixelFormat::DEFAULT_PREFERENCE {
            assert_eq!(PixelFormat::from_fourcc(&f.fourcc()), Some(f));
            assert_eq!(f.name().parse::<PixelFormat>().unwrap(), f);
        }
        assert_eq!(&PixelFormat::Y16.fourcc(), b"Y16 ");
        assert_eq!(PixelFormat::from_fourcc(b"NV12"), None);
        assert_eq!("mjpeg".parse::<PixelFormat>().unwrap(), PixelFormat::Mjpg);
        let err = "H264".parse::<PixelFormat>().unwrap_err().to_string();
        assert!(err.contains("H264") && err.contains("YUYV"), "{err}");
    }

    #[test]
    fn grey_is_srgb_decoded_or_scaled_when_linear() {
        let img = to_linear(&raw(PixelFormat::Grey, 3, 1, &[0, 128, 255]), &Decoding::default()).unwrap();
        assert_eq!((img.width, img.height, img.channels), (3, 1, 1));
        assert_eq!(img.data[0], 0);
        assert!((f64::from(img.data[1]) - exact_srgb(128)).abs() <= 0.51);
        assert_eq!(img.data[2], 65535);

        let linear = Decoding {
            transfer: Transfer::Linear,
            ..Decoding::default()
        };
        let img = to_linear(&raw(PixelFormat::Grey, 3, 1, &[0, 128, 255]), &linear).unwrap();
        assert_eq!(img.data, vec![0, 128 * 257, 65535]);
    }

    #[test]
    fn grey_agrees_with_loading_the_same_codes_as_an_srgb_file() {
        let codes: Vec<u8> = (0..=255).collect();
        let ours = to_linear(&raw(PixelFormat::Grey, 256, 1, &codes), &Decoding::default()).unwrap();
        let gray = image::GrayImage::from_raw(256, 1, codes).unwrap();
        let loaded = crate::stack::image_io::from_dynamic(image::DynamicImage::ImageLuma8(gray), true);
        assert_eq!(ours.data, loaded.image.data);
    }

    #[test]
    fn y16_is_little_endian_and_untouched() {
        let data = [0x34, 0x12, 0xFF, 0xFF, 0x00, 0x00, 0x01, 0x00];
        let img = to_linear(&raw(PixelFormat::Y16, 2, 2, &data), &Decoding::default()).unwrap();
        assert_eq!(img.data, vec![0x1234, 0xFFFF, 0, 1]);
        assert_eq!(img.channels, 1);
    }

    #[test]
    fn rgb3_keeps_channel_order() {
        let data = [255, 0, 0, 0, 255, 0, 0, 0, 255];
        let img = to_linear(&raw(PixelFormat::Rgb3, 3, 1, &data), &Decoding::default()).unwrap();
        assert_eq!(img.channels, 3);
        assert_eq!(img.data, vec![65535, 0, 0, 0, 65535, 0, 0, 0, 65535]);
    }

    #[test]
    fn stride_padding_is_skipped() {
        // 3 grey pixels per row, rows padded to 5 bytes; the last row is unpadded.
        let data = [10, 20, 30, 99, 99, 40, 50, 60];
        let frame = RawFrame {
            stride_bytes: 5,
            ..raw(PixelFormat::Grey, 3, 2, &data)
        };
        let linear = Decoding {
            transfer: Transfer::Linear,
            ..Decoding::default()
        };
        let img = to_linear(&frame, &linear).unwrap();
        assert_eq!(img.data, [10u16, 20, 30, 40, 50, 60].map(|v| v * 257).to_vec());
    }

    #[test]
    fn yuyv_limited_range_black_white_and_grey() {
        // Pixel pairs: black (Y=16), white (Y=235), both with neutral chroma.
        let data = [16, 128, 235, 128];
        let img = to_linear(&raw(PixelFormat::Yuyv, 2, 1, &data), &Decoding::default()).unwrap();
        assert_eq!(img.data, vec![0, 0, 0, 65535, 65535, 65535]);

        // Limited-range mid code: Y = 16 + 219/2 encodes R'G'B' = 0.5 on every channel.
        let data = [126, 128, 126, 128];
        let img = to_linear(&raw(PixelFormat::Yuyv, 2, 1, &data), &Decoding::default()).unwrap();
        let expected = srgb_reference((126.0 - 16.0) / 219.0) * 65535.0;
        for &s in &img.data {
            assert!((f64::from(s) - expected).abs() <= 1.0, "{s} vs {expected}");
        }
    }

    #[test]
    fn yuyv_full_range_differs_from_limited() {
        let data = [16, 128, 235, 128];
        let full = Decoding {
            range: YuvRange::Full,
            transfer: Transfer::Linear,
            ..Decoding::default()
        };
        let img = to_linear(&raw(PixelFormat::Yuyv, 2, 1, &data), &full).unwrap();
        assert_eq!(img.data[0], (16.0f32 / 255.0 * 65535.0).round() as u16);
        assert_eq!(img.data[3], (235.0f32 / 255.0 * 65535.0).round() as u16);
    }

    #[test]
    fn yuyv_primaries_decode_to_the_right_channel() {
        // Limited-range BT.601 codes of pure red, green and blue (rounded), plus the
        // pair's second pixel repeating the same luma.
        let linear = Decoding {
            transfer: Transfer::Linear,
            ..Decoding::default()
        };
        for (yuv, dominant) in [([81u8, 90, 240], 0usize), ([145, 54, 34], 1), ([41, 240, 110], 2)] {
            let data = [yuv[0], yuv[1], yuv[0], yuv[2]];
            let img = to_linear(&raw(PixelFormat::Yuyv, 2, 1, &data), &linear).unwrap();
            for px in 0..2 {
                let rgb = &img.data[px * 3..px * 3 + 3];
                for c in 0..3 {
                    if c == dominant {
                        assert!(rgb[c] > 64000, "{yuv:?}: {rgb:?}");
                    } else {
                        assert!(rgb[c] < 1500, "{yuv:?}: {rgb:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn bt709_matrix_changes_colours_but_not_greys() {
        let d601 = Decoding {
            transfer: Transfer::Linear,
            ..Decoding::default()
        };
        let d709 = Decoding {
            matrix: YuvMatrix::Bt709,
            ..d601
        };
        let grey = [126, 128, 126, 128];
        let a = to_linear(&raw(PixelFormat::Yuyv, 2, 1, &grey), &d601).unwrap();
        let b = to_linear(&raw(PixelFormat::Yuyv, 2, 1, &grey), &d709).unwrap();
        assert_eq!(a, b);
        let colour = [100, 90, 100, 180];
        let a = to_linear(&raw(PixelFormat::Yuyv, 2, 1, &colour), &d601).unwrap();
        let b = to_linear(&raw(PixelFormat::Yuyv, 2, 1, &colour), &d709).unwrap();
        assert_ne!(a, b);
    }

    #[test]
    fn yuyv_odd_width_uses_the_first_pixel_of_the_last_pair() {
        // Width 3: pairs (Y=16, Y=235) and (Y=235, unused Y=16), rows of 8 bytes.
        let data = [
            16, 128, 235, 128, 235, 128, 16, 128, 235, 128, 16, 128, 16, 128, 235, 128,
        ];
        let img = to_linear(&raw(PixelFormat::Yuyv, 3, 2, &data), &Decoding::default()).unwrap();
        assert_eq!(img.data.len(), 3 * 2 * 3);
        let px = |x: usize, y: usize| img.data[(y * 3 + x) * 3];
        assert_eq!([px(0, 0), px(1, 0), px(2, 0)], [0, 65535, 65535]);
        assert_eq!([px(0, 1), px(1, 1), px(2, 1)], [65535, 0, 0]);
    }

    #[test]
    fn truncated_buffers_are_protocol_errors_with_sizes() {
        for (format, w, h, len, needed) in [
            (PixelFormat::Yuyv, 4, 2, 15, 16),
            (PixelFormat::Grey, 4, 2, 7, 8),
            (PixelFormat::Y16, 4, 2, 15, 16),
            (PixelFormat::Rgb3, 4, 2, 23, 24),
        ] {
            let data = vec![0u8; len];
            let err = to_linear(&raw(format, w, h, &data), &Decoding::default()).unwrap_err();
            assert_eq!(err.device_kind(), Some(DeviceErrorKind::Protocol), "{format}");
            let msg = err.to_string();
            assert!(
                msg.contains("truncated")
                    && msg.contains(&format!("needs {needed} bytes"))
                    && msg.contains(&len.to_string()),
                "{msg}"
            );
        }
    }

    #[test]
    fn a_stride_narrower_than_a_row_is_rejected() {
        let data = [0u8; 16];
        let frame = RawFrame {
            stride_bytes: 3,
            ..raw(PixelFormat::Grey, 4, 2, &data)
        };
        let err = to_linear(&frame, &Decoding::default()).unwrap_err();
        assert!(err.to_string().contains("stride of 3"), "{err}");
    }

    #[test]
    fn empty_sizes_are_invalid() {
        let err = to_linear(&raw(PixelFormat::Grey, 0, 2, &[]), &Decoding::default()).unwrap_err();
        assert!(err.to_string().contains("0x2"), "{err}");
    }
}
