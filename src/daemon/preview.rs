//! The live normal preview of one session, built on `ps::preview::IncrementalLs`.
//!
//! The library's accumulator keeps per-pixel least squares over the frames seen so far;
//! this wrapper adds what the daemon needs around it: dark subtraction (frames arrive
//! raw, the dark frame first), the calibration spheres left out (they are not the
//! object), and an 8-bit PNG reduced to at most [`MAX_WIDTH`] columns for the browser.

use crate::geom::Circle;
use crate::geom::Vec3;
use crate::ps::preview::IncrementalLs;
use crate::stack::Image16;
use crate::stack::{Light, LightSource};
use crate::Result;

/// Widest preview PNG, in pixels.
pub const MAX_WIDTH: usize = 320;

/// One session's preview in the making.
#[derive(Debug, Clone)]
pub struct LivePreview {
    ls: IncrementalLs,
    dark: Option<Image16>,
    excluded: Vec<bool>,
}

impl LivePreview {
    /// A preview for frames of `width`×`height` with full scale `white`; pixels within
    /// 3 px of the `exclude` circles stay black.
    pub fn new(width: usize, height: usize, white: u16, exclude: &[Circle]) -> Self {
        let excluded = (0..width * height)
            .map(|i| {
                let (x, y) = ((i % width) as f64 + 0.5, (i / width) as f64 + 0.5);
                exclude.iter().any(|c| (x - c.x).hypot(y - c.y) <= c.r + 3.0)
            })
            .collect();
        Self {
            ls: IncrementalLs::new(width, height, white),
            dark: None,
            excluded,
        }
    }

    /// Light frames accumulated so far.
    pub fn frames(&self) -> usize {
        self.ls.frames()
    }

    /// True when `img` has the size this preview was made for.
    pub fn fits(&self, img: &Image16) -> bool {
        (img.width, img.height) == (self.ls.width, self.ls.height)
    }

    /// The dark frame: subtracted from every later light frame.
    pub fn set_dark(&mut self, img: Image16) {
        if self.fits(&img) {
            self.dark = Some(img);
        }
    }

    pub fn dark(&self) -> Option<&Image16> {
        self.dark.as_ref()
    }

    /// `img` less the dark frame (when there is one of the same layout).
    pub fn dark_subtracted(&self, img: &Image16) -> Image16 {
        let mut out = img.clone();
        if let Some(d) = self.dark.as_ref().filter(|d| d.channels == img.channels) {
            for (v, dv) in out.data.iter_mut().zip(&d.data) {
                *v = v.saturating_sub(*dv);
            }
        }
        out
    }

    /// Add a raw light frame lit from `direction` with RGB `intensity` (relative).
    pub fn add(&mut self, img: &Image16, file: &str, direction: Vec3, intensity: Vec3) -> Result<()> {
        let light = Light {
            id: self.ls.frames(),
            file: file.to_string(),
            direction,
            intensity,
            position: None,
            confidence: 1.0,
            source: LightSource::Dome,
            diagnostics: None,
        };
        self.ls.add_frame(&self.dark_subtracted(img), &light)
    }

    /// The preview as 8-bit RGB (`n·0.5+0.5`, OpenGL convention like `normals.png`;
    /// black where nothing is known yet), reduced by an integer step to at most
    /// [`MAX_WIDTH`] columns. Returns width, height and the pixels.
    pub fn rgb8(&self) -> (usize, usize, Vec<u8>) {
        let r = self.ls.rgbn();
        let step = r.width.div_ceil(MAX_WIDTH).max(1);
        let (w, h) = (r.width.div_ceil(step), r.height.div_ceil(step));
        let mut out = vec![0u8; w * h * 3];
        for row in 0..h {
            for col in 0..w {
                let i = (row * step) * r.width + col * step;
                if !r.mask[i] || self.excluded[i] {
                    continue;
                }
                for c in 0..3 {
                    out[(row * w + col) * 3 + c] = ((r.normal[i][c] * 0.5 + 0.5).clamp(0.0, 1.0) * 255.0).round() as u8;
                }
            }
        }
        (w, h, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom;

    /// A Lambertian hemisphere filling a 64×48 frame, over a dark level of 1000.
    fn sphere_frame(dir: Vec3) -> Image16 {
        let (w, h) = (64, 48);
        let mut img = Image16::new(w, h, 3);
        for row in 0..h {
            for col in 0..w {
                let x = (col as f64 + 0.5 - 32.0) / 22.0;
                let y = -(row as f64 + 0.5 - 24.0) / 22.0;
                let r2 = x * x + y * y;
                let s = if r2 < 1.0 {
                    geom::dot([x, y, (1.0 - r2).sqrt()], dir).max(0.0)
                } else {
                    0.0
                };
                for c in 0..3 {
                    img.data[(row * w + col) * 3 + c] = 1000 + (s * 0.8 * 60000.0) as u16;
                }
            }
        }
        img
    }

    #[test]
    fn recovers_a_sphere_from_raw_frames_and_leaves_spheres_out() {
        let mut dark = Image16::new(64, 48, 3);
        dark.data.fill(1000);
        let exclude = [Circle { x: 5.0, y: 5.0, r: 2.0 }];
        let mut p = LivePreview::new(64, 48, 65535, &exclude);
        p.set_dark(dark);
        for d in [[0.3, 0.2, 0.93], [-0.4, 0.1, 0.91], [0.1, -0.5, 0.86], [0.0, 0.0, 1.0]] {
            let d = geom::normalize(d).unwrap();
            p.add(&sphere_frame(d), "f.png", d, [1.0; 3]).unwrap();
        }
        assert_eq!(p.frames(), 4);
        let (w, h, rgb) = p.rgb8();
        assert_eq!((w, h), (64, 48));
        // Up and to the right of centre: red and green above mid-grey.
        let i = (14 * 64 + 42) * 3;
        assert!(
            rgb[i] > 150 && rgb[i + 1] > 140 && rgb[i + 2] > 128,
            "{:?}",
            &rgb[i..i + 3]
        );
        assert_eq!(&rgb[(5 * 64 + 5) * 3..][..3], &[0, 0, 0], "inside an excluded sphere");
        let wrong = Image16::new(10, 10, 3);
        assert!(p.add(&wrong, "w.png", [0.0, 0.0, 1.0], [1.0; 3]).is_err());
    }

    #[test]
    fn large_frames_are_reduced() {
        let p = LivePreview::new(1000, 500, 4095, &[]);
        let (w, h, rgb) = p.rgb8();
        assert_eq!((w, h), (250, 125));
        assert!(rgb.iter().all(|&v| v == 0), "nothing accumulated yet");
    }
}
