//! Reading frames (8/16-bit PNG, JPEG, TIFF; grey or RGB) into linear [`Image16`], and
//! writing 16-bit PNGs. 16-bit input is linear. 8-bit input is decoded as the file says
//! (see [`Encoding::Auto`]) unless the caller forces sRGB or linear; sRGB codes become
//! linear 16-bit (8-bit codes cannot hold linear light without banding in the shadows).

use std::io::BufWriter;
use std::path::Path;

use image::{DynamicImage, ImageFormat, ImageReader};

use super::Image16;
use crate::colour::srgb_to_linear;
use crate::{atomic, Error, Result};

/// How 8-bit samples encode light.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Encoding {
    /// From the file. JPEG is sRGB: cameras and editors write it so, and taking it as
    /// linear moves a mirror sphere's highlight centroid by most of a degree. A PNG is
    /// sRGB when it says so (an `sRGB` or `iCCP` chunk, or `gAMA` near 1/2.2) and linear
    /// otherwise (scientific sets such as psmImages are untagged linear PNGs). TIFF is
    /// taken as linear.
    #[default]
    Auto,
    /// Every 8-bit file is sRGB-encoded (`--srgb`).
    Srgb,
    /// Every 8-bit file holds linear codes (`--linear`).
    Linear,
}

/// How to interpret 8-bit input.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoadOptions {
    pub encoding: Encoding,
}

impl LoadOptions {
    /// Codes as they are: for masks and other non-radiometric images.
    pub fn linear() -> Self {
        Self {
            encoding: Encoding::Linear,
        }
    }
}

/// A decoded frame and the full scale of its samples.
#[derive(Debug, Clone)]
pub struct Loaded {
    pub image: Image16,
    pub white_level: u16,
}

/// Load one image file as linear samples.
pub fn load(path: &Path, opts: LoadOptions) -> Result<Loaded> {
    let reader = ImageReader::open(path)
        .map_err(|e| Error::io("cannot open image", path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io("cannot read image", path, e))?;
    let format = reader.format();
    let img = reader.decode().map_err(|e| Error::Image {
        message: e.to_string(),
        path: path.to_path_buf(),
    })?;
    let srgb = match opts.encoding {
        Encoding::Srgb => true,
        Encoding::Linear => false,
        Encoding::Auto => match format {
            Some(ImageFormat::Jpeg) => true,
            Some(ImageFormat::Png) => png_is_srgb(path),
            _ => false,
        },
    };
    Ok(from_dynamic(img, srgb))
}

/// Whether a PNG's colour chunks say its codes are sRGB (or a 1/2.2 power law). An
/// unreadable header counts as untagged: decoding the pixels reports the real error.
fn png_is_srgb(path: &Path) -> bool {
    let Ok(file) = std::fs::File::open(path) else {
        return false;
    };
    let Ok(reader) = png::Decoder::new(std::io::BufReader::new(file)).read_info() else {
        return false;
    };
    let info = reader.info();
    if info.srgb.is_some() || info.icc_profile.is_some() {
        return true;
    }
    // gAMA stores the encoding exponent × 100000: 45455 for sRGB-like files, 100000 for linear.
    info.gama_chunk
        .is_some_and(|g| (g.into_value() - 1.0 / 2.2).abs() < 0.05)
}

/// Convert a decoded image to linear samples; `srgb` says its 8-bit codes are sRGB.
pub fn from_dynamic(img: DynamicImage, srgb: bool) -> Loaded {
    let (width, height) = (img.width() as usize, img.height() as usize);
    let grey = !img.color().has_color();
    let sixteen = u32::from(img.color().bits_per_pixel()) / u32::from(img.color().channel_count()) > 8;
    if sixteen {
        let data = if grey {
            img.into_luma16().into_raw()
        } else {
            img.into_rgb16().into_raw()
        };
        return Loaded {
            image: Image16 {
                width,
                height,
                channels: if grey { 1 } else { 3 },
                data,
            },
            white_level: u16::MAX,
        };
    }
    let raw = if grey {
        img.into_luma8().into_raw()
    } else {
        img.into_rgb8().into_raw()
    };
    let channels = if grey { 1 } else { 3 };
    if srgb {
        let lut: Vec<u16> = (0..256)
            .map(|c| (srgb_to_linear(c as f32 / 255.0) * 65535.0).round() as u16)
            .collect();
        Loaded {
            image: Image16 {
                width,
                height,
                channels,
                data: raw.iter().map(|&c| lut[c as usize]).collect(),
            },
            white_level: u16::MAX,
        }
    } else {
        Loaded {
            image: Image16 {
                width,
                height,
                channels,
                data: raw.iter().map(|&c| u16::from(c)).collect(),
            },
            white_level: 255,
        }
    }
}

/// Encode `img` (1 or 3 channels) as a 16-bit PNG in memory.
pub fn encode_png16(img: &Image16) -> Result<Vec<u8>> {
    let mut buf = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut buf, img.width as u32, img.height as u32);
        enc.set_color(if img.channels == 1 {
            png::ColorType::Grayscale
        } else {
            png::ColorType::Rgb
        });
        enc.set_depth(png::BitDepth::Sixteen);
        enc.set_compression(png::Compression::Fast);
        let mut w = enc
            .write_header()
            .map_err(|e| Error::Invalid(format!("png encoder: {e}")))?;
        let mut bytes = Vec::with_capacity(img.data.len() * 2);
        for v in &img.data {
            bytes.extend_from_slice(&v.to_be_bytes());
        }
        w.write_image_data(&bytes)
            .map_err(|e| Error::Invalid(format!("png encoder: {e}")))?;
    }
    Ok(buf)
}

/// Write `img` as a 16-bit PNG, atomically.
pub fn save_png16(path: &Path, img: &Image16) -> Result<()> {
    let bytes = encode_png16(img)?;
    atomic::write(path, &bytes)
}

/// Write an 8-bit image (grey or RGB) atomically as PNG.
pub fn save_png8(path: &Path, width: usize, height: usize, channels: usize, data: &[u8]) -> Result<()> {
    atomic::write_with(path, |f| {
        let mut enc = png::Encoder::new(BufWriter::new(f), width as u32, height as u32);
        enc.set_color(if channels == 1 {
            png::ColorType::Grayscale
        } else {
            png::ColorType::Rgb
        });
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(std::io::Error::other)?;
        w.write_image_data(data).map_err(std::io::Error::other)?;
        w.finish().map_err(std::io::Error::other)?;
        Ok(())
    })
}

/// Read a mask image: a pixel is inside when its grey value is at least half of full scale
/// (soft-edged masks are thresholded at 50%).
pub fn load_mask(path: &Path) -> Result<super::Mask> {
    let Loaded { image, white_level } = load(path, LoadOptions::linear())?;
    let half = u32::from(white_level).div_ceil(2);
    let data = (0..image.pixels())
        .map(|i| {
            let v = if image.channels == 1 {
                u32::from(image.data[i])
            } else {
                image.rgb(i).iter().map(|&s| u32::from(s)).max().unwrap_or(0)
            };
            v >= half
        })
        .collect();
    Ok(super::Mask {
        width: image.width,
        height: image.height,
        data,
    })
}

/// Natural ordering of file names, so `img.10.png` sorts after `img.9.png`.
pub fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    let (mut ai, mut bi) = (a.chars().peekable(), b.chars().peekable());
    loop {
        match (ai.peek().copied(), bi.peek().copied()) {
            (None, None) => return std::cmp::Ordering::Equal,
            (None, Some(_)) => return std::cmp::Ordering::Less,
            (Some(_), None) => return std::cmp::Ordering::Greater,
            (Some(x), Some(y)) if x.is_ascii_digit() && y.is_ascii_digit() => {
                let mut na = String::new();
                while let Some(c) = ai.peek().copied().filter(char::is_ascii_digit) {
                    na.push(c);
                    ai.next();
                }
                let mut nb = String::new();
                while let Some(c) = bi.peek().copied().filter(char::is_ascii_digit) {
                    nb.push(c);
                    bi.next();
                }
                let (ta, tb) = (na.trim_start_matches('0'), nb.trim_start_matches('0'));
                let ord = ta.len().cmp(&tb.len()).then_with(|| ta.cmp(tb));
                if ord != std::cmp::Ordering::Equal {
                    return ord;
                }
            }
            (Some(x), Some(y)) => {
                let ord = x.cmp(&y);
                if ord != std::cmp::Ordering::Equal {
                    return ord;
                }
                ai.next();
                bi.next();
            }
        }
    }
}

/// True for file names this station reads as frames.
pub fn is_image_name(name: &str) -> bool {
    let lower = name.to_ascii_lowercase();
    [".png", ".jpg", ".jpeg", ".tif", ".tiff"]
        .iter()
        .any(|ext| lower.ends_with(ext))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn natural_order() {
        let mut v = vec!["a.10.png", "a.9.png", "a.0.png", "a.mask.png", "a.11.png"];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(v, ["a.0.png", "a.9.png", "a.10.png", "a.11.png", "a.mask.png"]);
    }

    #[test]
    fn truncated_png_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let img = Image16 {
            width: 8,
            height: 8,
            channels: 3,
            data: (0..192).map(|v| v * 300).collect(),
        };
        let bytes = encode_png16(&img).unwrap();
        let p = dir.path().join("t.png");
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        let err = load(&p, LoadOptions::default()).unwrap_err().to_string();
        assert!(err.contains("t.png"), "{err}");
    }

    proptest! {
        #[test]
        fn png16_round_trip(w in 1usize..12, h in 1usize..12, grey in any::<bool>(), seed in any::<u16>()) {
            let channels = if grey { 1 } else { 3 };
            let data: Vec<u16> = (0..w * h * channels).map(|i| (i as u16).wrapping_mul(7919).wrapping_add(seed)).collect();
            let img = Image16 { width: w, height: h, channels, data };
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("r.png");
            save_png16(&p, &img).unwrap();
            let back = load(&p, LoadOptions::default()).unwrap();
            prop_assert_eq!(back.white_level, u16::MAX);
            prop_assert_eq!(back.image, img);
        }
    }

    /// An 8-bit grey PNG of one code, with or without an sRGB chunk.
    fn png8(path: &Path, code: u8, srgb_chunk: bool) {
        let f = std::fs::File::create(path).unwrap();
        let mut enc = png::Encoder::new(std::io::BufWriter::new(f), 2, 1);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        if srgb_chunk {
            enc.set_source_srgb(png::SrgbRenderingIntent::Perceptual);
        }
        enc.write_header().unwrap().write_image_data(&[code, code]).unwrap();
    }

    #[test]
    fn eight_bit_files_decode_as_they_say_unless_forced() {
        let dir = tempfile::tempdir().unwrap();
        let (plain, tagged, jpeg) = (
            dir.path().join("p.png"),
            dir.path().join("s.png"),
            dir.path().join("j.jpg"),
        );
        png8(&plain, 128, false);
        png8(&tagged, 128, true);
        image::GrayImage::from_pixel(8, 8, image::Luma([128]))
            .save(&jpeg)
            .unwrap();
        let code = |p: &Path, encoding| {
            let l = load(p, LoadOptions { encoding }).unwrap();
            f64::from(l.image.data[0]) / f64::from(l.white_level)
        };
        let linear = 128.0 / 255.0;
        let decoded = f64::from(srgb_to_linear(128.0 / 255.0));
        assert!((code(&plain, Encoding::Auto) - linear).abs() < 1e-9);
        assert!((code(&tagged, Encoding::Auto) - decoded).abs() < 1e-4);
        // JPEG may move a code by one; the two decodings are 0.29 apart.
        assert!((code(&jpeg, Encoding::Auto) - decoded).abs() < 0.01);
        assert!((code(&jpeg, Encoding::Linear) - linear).abs() < 0.01);
        assert!((code(&plain, Encoding::Srgb) - decoded).abs() < 1e-4);
        assert!((code(&tagged, Encoding::Linear) - linear).abs() < 1e-9);
    }
}
