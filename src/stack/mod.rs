//! Frames at their native bit depth, the session directory, and the input importers.
//!
//! A [`Stack`] is what every later stage reads: one linear, dark-subtracted frame per
//! light in light order, plus the metadata of each. Samples stay `u16` (no f32 copy of
//! the stack); `white_level` says what full scale is, so 8-, 12- and 16-bit data mix.

pub mod devices;
pub mod diligent;
pub mod image_io;
pub mod input;
pub mod lights;
pub mod lp;
pub mod manifest;
pub mod pairing;
pub mod session;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

pub use lights::{Light, LightSource, Lights};

use crate::{Error, Result};

/// A linear image, `channels` (1 or 3) interleaved `u16` samples per pixel, rows top to bottom.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image16 {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub data: Vec<u16>,
}

impl Image16 {
    pub fn new(width: usize, height: usize, channels: usize) -> Self {
        Self {
            width,
            height,
            channels,
            data: vec![0; width * height * channels],
        }
    }

    pub fn pixels(&self) -> usize {
        self.width * self.height
    }

    /// Sample `c` of pixel `i`; grey images answer the same value for every channel.
    #[inline]
    pub fn sample(&self, i: usize, c: usize) -> u16 {
        if self.channels == 1 {
            self.data[i]
        } else {
            self.data[i * self.channels + c]
        }
    }

    /// The pixel as RGB (grey replicated).
    #[inline]
    pub fn rgb(&self, i: usize) -> [u16; 3] {
        [self.sample(i, 0), self.sample(i, 1), self.sample(i, 2)]
    }
}

/// What a frame shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameKind {
    /// One light of the dome (or the flash) on.
    Light,
    /// Every light off, lens open: sensor offset plus ambient, subtracted from every frame.
    Dark,
    /// Room light only, kept for reference.
    Ambient,
}

/// Per-frame metadata, as recorded in the manifest and journal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameMeta {
    /// File name inside the session (or input) folder.
    pub file: String,
    pub kind: FrameKind,
    /// The dome channel that was on, for light frames.
    pub light_id: Option<usize>,
    pub exposure_us: u32,
    /// Microseconds since the session started.
    pub timestamp_us: u64,
}

/// One frame and its metadata.
#[derive(Debug, Clone)]
pub struct Frame {
    pub meta: FrameMeta,
    pub image: Image16,
}

/// A boolean per pixel, true inside.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    pub width: usize,
    pub height: usize,
    pub data: Vec<bool>,
}

impl Mask {
    pub fn full(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![true; width * height],
        }
    }

    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&m| m).count()
    }
}

/// The light frames of one capture, dark-subtracted, in light order.
#[derive(Debug, Clone)]
pub struct Stack {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    /// Full scale of the samples (255, 4095, 65535, ...). Samples at full scale are clipped.
    pub white_level: u16,
    pub frames: Vec<Frame>,
    /// The dark frame, already subtracted from `frames`, kept for reference.
    pub dark: Option<Image16>,
    /// An object mask found beside the frames (`mask.png`), if any.
    pub mask: Option<Mask>,
    /// Focal length in pixels when known (perspective camera), else orthographic.
    pub focal_px: Option<f64>,
}

impl Stack {
    /// Build a stack, checking that every frame has the same size and channel count.
    pub fn new(frames: Vec<Frame>, white_level: u16) -> Result<Self> {
        let first = frames
            .first()
            .ok_or_else(|| Error::Invalid("the stack has no light frames".into()))?;
        let (width, height) = (first.image.width, first.image.height);
        let channels = frames.iter().map(|f| f.image.channels).max().unwrap_or(1);
        for f in &frames {
            if f.image.width != width || f.image.height != height {
                return Err(Error::Invalid(format!(
                    "frame {} is {}x{} but frame {} is {}x{}: every frame must have the same size",
                    f.meta.file, f.image.width, f.image.height, first.meta.file, width, height
                )));
            }
        }
        let frames = frames
            .into_iter()
            .map(|mut f| {
                if f.image.channels != channels {
                    f.image = to_rgb(&f.image);
                }
                f
            })
            .collect();
        Ok(Self {
            width,
            height,
            channels,
            white_level,
            frames,
            dark: None,
            mask: None,
            focal_px: None,
        })
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    pub fn pixels(&self) -> usize {
        self.width * self.height
    }

    /// Bytes of sample data at native depth, the figure memory and speed bars compare to.
    pub fn sample_bytes(&self) -> usize {
        self.frames.iter().map(|f| f.image.data.len() * 2).sum()
    }

    /// Subtract `dark` from every frame. Clipped samples stay at full scale so that
    /// saturation remains detectable after subtraction.
    pub fn subtract_dark(&mut self, dark: Image16) -> Result<()> {
        if dark.width != self.width || dark.height != self.height {
            return Err(Error::Invalid(format!(
                "dark frame is {}x{} but the light frames are {}x{}",
                dark.width, dark.height, self.width, self.height
            )));
        }
        let white = self.white_level;
        self.frames.par_iter_mut().for_each(|f| {
            let ch = f.image.channels;
            let sub = |s: &mut u16, d: u16| {
                if *s < white {
                    *s = s.saturating_sub(d);
                }
            };
            if dark.channels == ch {
                // The common case, sample for sample: the compiler vectorises it.
                for (s, &d) in f.image.data.iter_mut().zip(&dark.data) {
                    sub(s, d);
                }
            } else {
                for (k, s) in f.image.data.iter_mut().enumerate() {
                    sub(s, dark.sample(k / ch, k % ch));
                }
            }
        });
        self.dark = Some(dark);
        Ok(())
    }

    /// The mask to solve in: the stack's own mask, or every pixel.
    pub fn mask_or_full(&self) -> Mask {
        self.mask.clone().unwrap_or_else(|| Mask::full(self.width, self.height))
    }
}

/// Replicate a grey image into RGB.
pub fn to_rgb(img: &Image16) -> Image16 {
    if img.channels == 3 {
        return img.clone();
    }
    let mut out = Image16::new(img.width, img.height, 3);
    for i in 0..img.pixels() {
        let v = img.data[i];
        out.data[i * 3..i * 3 + 3].copy_from_slice(&[v, v, v]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(name: &str, w: usize, h: usize, v: u16) -> Frame {
        let mut image = Image16::new(w, h, 1);
        image.data.fill(v);
        Frame {
            meta: FrameMeta {
                file: name.into(),
                kind: FrameKind::Light,
                light_id: Some(0),
                exposure_us: 1000,
                timestamp_us: 0,
            },
            image,
        }
    }

    #[test]
    fn mismatched_sizes_are_a_clear_error() {
        let err = Stack::new(vec![frame("a.png", 4, 4, 1), frame("b.png", 4, 5, 1)], 255).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("b.png") && msg.contains("same size"), "{msg}");
    }

    #[test]
    fn dark_subtraction_keeps_clipped_samples_clipped() {
        let mut s = Stack::new(vec![frame("a.png", 2, 1, 255), frame("b.png", 2, 1, 100)], 255).unwrap();
        let mut dark = Image16::new(2, 1, 1);
        dark.data.fill(10);
        s.subtract_dark(dark).unwrap();
        assert_eq!(s.frames[0].image.data, vec![255, 255]);
        assert_eq!(s.frames[1].image.data, vec![90, 90]);
    }
}
