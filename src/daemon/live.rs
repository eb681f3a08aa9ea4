//! The pictures the console shows while a session runs: the latest frame and the normal
//! preview, as small 8-bit PNGs encoded in memory.
//!
//! The live frame is shown at its true exposure (linear to sRGB, no auto-gain), because
//! the operator is judging exposure; clipped samples are painted magenta so a saturated
//! white patch is obvious at a glance.

use crate::stack::Image16;
use crate::{Error, Result};

/// Widest live frame sent to the browser, in pixels.
pub const LIVE_MAX_WIDTH: usize = 480;
/// Colour of clipped pixels in the live frame.
pub const CLIP_COLOUR: [u8; 3] = [255, 0, 255];

/// Encode 8-bit RGB as PNG.
pub fn encode_rgb8(width: usize, height: usize, rgb: &[u8]) -> Result<Vec<u8>> {
    let mut buf = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut buf, width as u32, height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        let mut w = enc
            .write_header()
            .map_err(|e| Error::Invalid(format!("png encoder: {e}")))?;
        w.write_image_data(rgb)
            .map_err(|e| Error::Invalid(format!("png encoder: {e}")))?;
    }
    Ok(buf)
}

/// The latest frame as a PNG: reduced to at most [`LIVE_MAX_WIDTH`] columns (nearest
/// sample, so a clipped pixel stays visible), sRGB-encoded, clipped pixels magenta.
pub fn frame_png(img: &Image16, white: u16) -> Result<Vec<u8>> {
    let step = img.width.div_ceil(LIVE_MAX_WIDTH).max(1);
    let (w, h) = (img.width.div_ceil(step), img.height.div_ceil(step));
    let ch = img.channels.max(1);
    let white_f = f32::from(white.max(1));
    let lut: Vec<u8> = (0..=1024).map(|i| crate::colour::srgb_u8(i as f32 / 1024.0)).collect();
    let mut rgb = vec![0u8; w * h * 3];
    for r in 0..h {
        for c in 0..w {
            let i = (r * step * img.width + c * step) * ch;
            let px = &img.data[i..i + ch];
            let out = &mut rgb[(r * w + c) * 3..][..3];
            if px.iter().any(|&v| v >= white) {
                out.copy_from_slice(&CLIP_COLOUR);
                continue;
            }
            for (k, o) in out.iter_mut().enumerate() {
                let v = f32::from(px[k.min(ch - 1)]) / white_f;
                *o = lut[((v * 1024.0) as usize).min(1024)];
            }
        }
    }
    encode_rgb8(w, h, &rgb)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipped_pixels_are_magenta_and_large_frames_shrink() {
        let mut img = Image16::new(1000, 10, 3);
        img.data[..3].copy_from_slice(&[4095, 10, 10]);
        let png = frame_png(&img, 4095).unwrap();
        let dec = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(dec.dimensions(), (334, 4));
        assert_eq!(dec.get_pixel(0, 0).0, CLIP_COLOUR);
        assert_eq!(dec.get_pixel(1, 0).0, [0, 0, 0]);
    }
}
