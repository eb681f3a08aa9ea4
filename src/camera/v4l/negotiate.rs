//! Choosing a pixel format and frame size, and checking what the driver really chose.
//!
//! `VIDIOC_S_FMT` is a request, not a command: the driver answers with the format it
//! will actually deliver, which may have another fourcc, another size or a padded
//! stride. Trusting the request would decode garbage (or, worse, plausible-looking
//! images of the wrong geometry), so every answer is checked here before a stream
//! starts.

use v4l::format::{Colorspace, Quantization, TransferFunction};

use crate::camera::convert::{Decoding, PixelFormat, Transfer, YuvMatrix, YuvRange};
use crate::error::DeviceErrorKind;
use crate::{Error, Result};

/// Frame sizes a driver offers for one format (`VIDIOC_ENUM_FRAMESIZES`). A discrete
/// size has `min == max`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SizeRange {
    pub min_width: u32,
    pub max_width: u32,
    pub step_width: u32,
    pub min_height: u32,
    pub max_height: u32,
    pub step_height: u32,
}

impl SizeRange {
    pub fn discrete(width: u32, height: u32) -> Self {
        Self {
            min_width: width,
            max_width: width,
            step_width: 1,
            min_height: height,
            max_height: height,
            step_height: 1,
        }
    }

    pub fn contains(&self, width: u32, height: u32) -> bool {
        let on_grid =
            |v: u32, min: u32, max: u32, step: u32| (min..=max).contains(&v) && (v - min).is_multiple_of(step.max(1));
        on_grid(width, self.min_width, self.max_width, self.step_width)
            && on_grid(height, self.min_height, self.max_height, self.step_height)
    }
}

/// One format the device offers, with its sizes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Offer {
    pub format: PixelFormat,
    pub sizes: Vec<SizeRange>,
}

/// One `S_FMT` request to try.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attempt {
    pub format: PixelFormat,
    pub width: u32,
    pub height: u32,
}

/// The requests to try, best first: the offered formats in the caller's
/// preference order, at the requested size, or else the format's largest size.
/// Formats the driver lists without any size are still tried, at the requested or
/// current size, since some drivers do not implement size enumeration.
pub fn attempts(
    offers: &[Offer],
    preference: &[PixelFormat],
    size: Option<(u32, u32)>,
    current: (u32, u32),
) -> Result<Vec<Attempt>> {
    let offered: Vec<String> = offers.iter().map(|o| o.format.to_string()).collect();
    let mut out = Vec::new();
    for &format in preference {
        let Some(offer) = offers.iter().find(|o| o.format == format) else {
            continue;
        };
        let (width, height) = match size {
            Some((w, h)) => {
                if !offer.sizes.is_empty() && !offer.sizes.iter().any(|s| s.contains(w, h)) {
                    continue;
                }
                (w, h)
            }
            None => offer
                .sizes
                .iter()
                .map(|s| (s.max_width, s.max_height))
                .max_by_key(|&(w, h)| u64::from(w) * u64::from(h))
                .unwrap_or(current),
        };
        out.push(Attempt { format, width, height });
    }
    if out.is_empty() {
        let wanted: Vec<String> = preference.iter().map(ToString::to_string).collect();
        let at = size.map(|(w, h)| format!(" at {w}x{h}")).unwrap_or_default();
        return Err(Error::device(
            DeviceErrorKind::Refused,
            format!(
                "the camera offers none of the formats asked for{at}: asked for {}, it offers {}",
                wanted.join(", "),
                if offered.is_empty() {
                    "no format we can decode".to_string()
                } else {
                    offered.join(", ")
                }
            ),
        ));
    }
    Ok(out)
}

/// What the driver answered to `S_FMT`, reduced to what matters here.
#[derive(Debug, Clone, Copy)]
pub struct DriverFormat {
    pub fourcc: [u8; 4],
    pub width: u32,
    pub height: u32,
    pub stride_bytes: u32,
    pub colorspace: Colorspace,
    pub quantization: Quantization,
    pub transfer: TransferFunction,
}

/// The stream format in force, checked. Recorded in the manifest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Negotiated {
    pub format: PixelFormat,
    pub width: u32,
    pub height: u32,
    pub stride_bytes: u32,
    pub decoding: Decoding,
}

/// Accept the driver's answer to `attempt`, or say why not.
///
/// Another fourcc is never accepted. Another size is accepted only when the caller
/// did not ask for a size (`size_is_explicit == false`): then the largest
/// enumerated size was a guess and the driver's choice is as good. A stride shorter
/// than a packed row would make every row read into the next.
pub fn check(attempt: Attempt, got: DriverFormat, size_is_explicit: bool) -> std::result::Result<Negotiated, String> {
    if got.fourcc != attempt.format.fourcc() {
        return Err(format!(
            "asked for {}, the driver chose {}",
            attempt.format,
            String::from_utf8_lossy(&got.fourcc).trim_end()
        ));
    }
    if size_is_explicit && (got.width, got.height) != (attempt.width, attempt.height) {
        return Err(format!(
            "asked for {} at {}x{}, the driver chose {}x{}",
            attempt.format, attempt.width, attempt.height, got.width, got.height
        ));
    }
    if got.width == 0 || got.height == 0 {
        return Err(format!("the driver chose an empty size {}x{}", got.width, got.height));
    }
    if let Some(row) = attempt.format.packed_row_bytes(got.width as usize) {
        if got.stride_bytes != 0 && (got.stride_bytes as usize) < row {
            return Err(format!(
                "{} at width {} needs {row} bytes per row, the driver reports {}",
                attempt.format, got.width, got.stride_bytes
            ));
        }
    }
    Ok(Negotiated {
        format: attempt.format,
        width: got.width,
        height: got.height,
        stride_bytes: got.stride_bytes,
        decoding: decoding_for(attempt.format, got.colorspace, got.quantization, got.transfer),
    })
}

/// How to decode a stream, from the colourspace fields of the driver's format
/// (see [`crate::camera::convert`] for why these defaults).
pub fn decoding_for(
    format: PixelFormat,
    colorspace: Colorspace,
    quantization: Quantization,
    transfer: TransferFunction,
) -> Decoding {
    let range = match (quantization, colorspace) {
        (Quantization::FullRange, _) | (Quantization::Default, Colorspace::JPEG) => YuvRange::Full,
        _ => YuvRange::Limited,
    };
    let matrix = match colorspace {
        Colorspace::Rec709 => YuvMatrix::Bt709,
        _ => YuvMatrix::Bt601,
    };
    let transfer = match transfer {
        TransferFunction::None => Transfer::Linear,
        _ => Transfer::Srgb,
    };
    Decoding {
        // MJPG carries JFIF, full range whatever the driver says; only YUYV uses these.
        range: if format == PixelFormat::Mjpg {
            YuvRange::Full
        } else {
            range
        },
        matrix,
        transfer,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn webcam() -> Vec<Offer> {
        vec![
            Offer {
                format: PixelFormat::Mjpg,
                sizes: vec![SizeRange::discrete(1920, 1080), SizeRange::discrete(640, 480)],
            },
            Offer {
                format: PixelFormat::Yuyv,
                sizes: vec![SizeRange::discrete(640, 480), SizeRange::discrete(1280, 720)],
            },
        ]
    }

    #[test]
    fn preference_order_wins_over_offer_order_and_sizes_default_to_the_largest() {
        let got = attempts(&webcam(), &PixelFormat::DEFAULT_PREFERENCE, None, (0, 0)).unwrap();
        assert_eq!(
            got,
            vec![
                Attempt {
                    format: PixelFormat::Yuyv,
                    width: 1280,
                    height: 720
                },
                Attempt {
                    format: PixelFormat::Mjpg,
                    width: 1920,
                    height: 1080
                },
            ]
        );
    }

    #[test]
    fn an_explicit_size_skips_formats_that_do_not_offer_it() {
        let got = attempts(&webcam(), &PixelFormat::DEFAULT_PREFERENCE, Some((1920, 1080)), (0, 0)).unwrap();
        assert_eq!(
            got,
            vec![Attempt {
                format: PixelFormat::Mjpg,
                width: 1920,
                height: 1080
            }]
        );
    }

    #[test]
    fn stepwise_sizes_respect_their_grid() {
        let r = SizeRange {
            min_width: 16,
            max_width: 4096,
            step_width: 16,
            min_height: 16,
            max_height: 2160,
            step_height: 8,
        };
        assert!(r.contains(1920, 1080));
        assert!(!r.contains(1921, 1080));
        assert!(!r.contains(8, 1080));
        let offers = vec![Offer {
            format: PixelFormat::Grey,
            sizes: vec![r],
        }];
        let got = attempts(&offers, &[PixelFormat::Grey], None, (0, 0)).unwrap();
        assert_eq!((got[0].width, got[0].height), (4096, 2160));
    }

    #[test]
    fn a_driver_without_size_enumeration_is_tried_at_its_current_size() {
        let offers = vec![Offer {
            format: PixelFormat::Y16,
            sizes: vec![],
        }];
        let got = attempts(&offers, &PixelFormat::DEFAULT_PREFERENCE, None, (752, 480)).unwrap();
        assert_eq!(
            got,
            vec![Attempt {
                format: PixelFormat::Y16,
                width: 752,
                height: 480
            }]
        );
    }

    #[test]
    fn no_common_format_names_both_sides() {
        let err = attempts(&webcam(), &[PixelFormat::Y16, PixelFormat::Grey], None, (0, 0)).unwrap_err();
        assert_eq!(err.device_kind(), Some(DeviceErrorKind::Refused));
        let msg = err.to_string();
        assert!(
            msg.contains("asked for Y16, GREY") && msg.contains("offers MJPG, YUYV"),
            "{msg}"
        );
        let err = attempts(&[], &[PixelFormat::Yuyv], Some((10, 10)), (0, 0)).unwrap_err();
        assert!(
            err.to_string().contains("at 10x10") && err.to_string().contains("no format we can decode"),
            "{err}"
        );
    }

    fn answer(fourcc: &[u8; 4], width: u32, height: u32, stride: u32) -> DriverFormat {
        DriverFormat {
            fourcc: *fourcc,
            width,
            height,
            stride_bytes: stride,
            colorspace: Colorspace::SRGB,
            quantization: Quantization::Default,
            transfer: TransferFunction::Default,
        }
    }

    fn dims(n: Negotiated) -> (PixelFormat, u32, u32, u32) {
        (n.format, n.width, n.height, n.stride_bytes)
    }

    #[test]
    fn the_driver_answer_is_checked() {
        let yuyv = Attempt {
            format: PixelFormat::Yuyv,
            width: 1280,
            height: 720,
        };
        let ok = check(yuyv, answer(b"YUYV", 1280, 720, 2560), true).unwrap();
        assert_eq!(dims(ok), (PixelFormat::Yuyv, 1280, 720, 2560));
        assert_eq!(ok.decoding, Decoding::default());
        // Another fourcc: never.
        let err = check(yuyv, answer(b"MJPG", 1280, 720, 0), false).unwrap_err();
        assert!(err.contains("driver chose MJPG"), "{err}");
        // Another size: only when none was asked for.
        assert!(check(yuyv, answer(b"YUYV", 640, 480, 1280), true)
            .unwrap_err()
            .contains("640x480"));
        assert_eq!(
            dims(check(yuyv, answer(b"YUYV", 640, 480, 1280), false).unwrap()),
            (PixelFormat::Yuyv, 640, 480, 1280)
        );
        // A stride too short for a row.
        assert!(check(yuyv, answer(b"YUYV", 1280, 720, 1280), true)
            .unwrap_err()
            .contains("2560 bytes per row"));
        // Y16 carries its trailing space.
        let y16 = Attempt {
            format: PixelFormat::Y16,
            width: 8,
            height: 8,
        };
        assert!(check(y16, answer(b"Y16 ", 8, 8, 16), true).is_ok());
    }

    #[test]
    fn decoding_follows_the_driver_colourspace() {
        let yuyv = |cs, q, t| decoding_for(PixelFormat::Yuyv, cs, q, t);
        assert_eq!(
            yuyv(Colorspace::SRGB, Quantization::Default, TransferFunction::Default),
            Decoding {
                range: YuvRange::Limited,
                matrix: YuvMatrix::Bt601,
                transfer: Transfer::Srgb
            }
        );
        assert_eq!(
            yuyv(Colorspace::JPEG, Quantization::Default, TransferFunction::Default).range,
            YuvRange::Full
        );
        assert_eq!(
            yuyv(Colorspace::SRGB, Quantization::FullRange, TransferFunction::Default).range,
            YuvRange::Full
        );
        assert_eq!(
            yuyv(Colorspace::JPEG, Quantization::LimitedRange, TransferFunction::Default).range,
            YuvRange::Limited
        );
        assert_eq!(
            yuyv(Colorspace::Rec709, Quantization::Default, TransferFunction::Default).matrix,
            YuvMatrix::Bt709
        );
        assert_eq!(
            yuyv(Colorspace::RAW, Quantization::Default, TransferFunction::None).transfer,
            Transfer::Linear
        );
        let mjpg = decoding_for(
            PixelFormat::Mjpg,
            Colorspace::SRGB,
            Quantization::LimitedRange,
            TransferFunction::Default,
        );
        assert_eq!(mjpg.range, YuvRange::Full);
    }
}
