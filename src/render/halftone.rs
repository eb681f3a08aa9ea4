//! Halftone (Lopez-Moreno et al. 2011, §5): pixels the light reaches over the depth are
//! paper, the others ink. That binary visibility is the paper's halftone. A print screen
//! is an option: the tone "lit × n·l" (the photometric-stereo normals, the depth's
//! shadows) is screened to ink dots by an 8×8 Bayer threshold matrix or by Floyd–Steinberg
//! error diffusion, so that the dot density follows the tone.

use std::fmt;
use std::str::FromStr;

use rayon::prelude::*;

use super::canvas::{dot3, paint_masked, Canvas};
use super::params::Colour;
use super::Ctx;

crate::style_params! {
    pub struct HalftoneParams {
        /// Screen: none (binary visibility, the paper's), bayer8 (ordered dither) or diffusion (Floyd–Steinberg).
        screen: Screen = Screen::None,
        /// Colour of the shadowed (inked) pixels.
        ink: Colour = Colour([0.0, 0.0, 0.0]),
    }
}

/// How tone becomes binary ink.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Screen {
    /// Visibility alone.
    None,
    /// Thresholds `(k + ½)/64` of the 8×8 Bayer matrix.
    Bayer8,
    /// Floyd–Steinberg error diffusion, serpentine rows.
    Diffusion,
}

impl FromStr for Screen {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Self::None),
            "bayer8" | "bayer" => Ok(Self::Bayer8),
            "diffusion" | "floyd-steinberg" => Ok(Self::Diffusion),
            _ => Err("expected none, bayer8 or diffusion".into()),
        }
    }
}

impl fmt::Display for Screen {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::None => "none",
            Self::Bayer8 => "bayer8",
            Self::Diffusion => "diffusion",
        })
    }
}

/// The halftone of the first depth light.
pub fn halftone(ctx: &Ctx<'_>, p: &HalftoneParams) -> Canvas {
    let rgbn = ctx.rgbn;
    let light = ctx.depth_lights()[0];
    let lit = ctx.visible_from(&light);
    let on = match p.screen {
        Screen::None => lit,
        screen => {
            let (w, z) = (rgbn.width, ctx.depth_px());
            let tone: Vec<f32> = (0..rgbn.pixels())
                .into_par_iter()
                .map(|i| {
                    if !lit[i] {
                        return 0.0;
                    }
                    let l = light.direction_at((i % w) as f32, (i / w) as f32, z.data[i]);
                    dot3(rgbn.normal[i], l).clamp(0.0, 1.0)
                })
                .collect();
            match screen {
                Screen::Bayer8 => bayer8(&tone, w),
                _ => diffuse_error(&tone, &rgbn.mask, w),
            }
        }
    };
    paint_masked(rgbn, ctx.paper, |i| if on[i] { ctx.paper } else { p.ink.0 })
}

/// The 8×8 Bayer index matrix: `M₂ = [[0, 2], [3, 1]]` interleaved three times, the
/// lowest bits of (col, row) giving the most significant base-4 digit, so that
/// neighbouring pixels are far apart in the order (dispersed dots).
fn bayer_index(col: usize, row: usize) -> u32 {
    let digit = |x: usize, y: usize| match (x & 1, y & 1) {
        (0, 0) => 0,
        (1, 0) => 2,
        (0, 1) => 3,
        _ => 1,
    };
    (0..3).fold(0, |v, b| v * 4 + digit(col >> b, row >> b))
}

/// Ordered dither: on where the tone exceeds `(k + ½)/64` for the pixel's Bayer index k.
pub fn bayer8(tone: &[f32], width: usize) -> Vec<bool> {
    tone.iter()
        .enumerate()
        .map(|(i, &t)| t > (bayer_index(i % width, i / width) as f32 + 0.5) / 64.0)
        .collect()
}

/// Floyd–Steinberg error diffusion of `tone` (0..1) inside `mask`, serpentine.
pub fn diffuse_error(tone: &[f32], mask: &[bool], width: usize) -> Vec<bool> {
    let height = tone.len() / width.max(1);
    let mut acc: Vec<f32> = tone.iter().map(|t| if t.is_finite() { *t } else { 0.0 }).collect();
    let mut on = vec![false; tone.len()];
    for row in 0..height {
        let forward = row % 2 == 0;
        for k in 0..width {
            let col = if forward { k } else { width - 1 - k };
            let i = row * width + col;
            if !mask[i] {
                continue;
            }
            let v = acc[i];
            on[i] = v >= 0.5;
            let err = v - if on[i] { 1.0 } else { 0.0 };
            let ahead = |dc: i64| -> Option<usize> {
                let c = col as i64 + if forward { dc } else { -dc };
                (c >= 0 && (c as usize) < width).then_some(c as usize)
            };
            let mut push = |r: usize, c: Option<usize>, wgt: f32| {
                if let Some(c) = c {
                    let j = r * width + c;
                    if r < height && mask[j] {
                        acc[j] += err * wgt;
                    }
                }
            };
            push(row, ahead(1), 7.0 / 16.0);
            if row + 1 < height {
                push(row + 1, ahead(-1), 3.0 / 16.0);
                push(row + 1, ahead(0), 5.0 / 16.0);
                push(row + 1, ahead(1), 1.0 / 16.0);
            }
        }
    }
    on
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bayer_matrix_holds_every_threshold_once() {
        let mut seen = [false; 64];
        for r in 0..8 {
            for c in 0..8 {
                seen[bayer_index(c, r) as usize] = true;
            }
        }
        assert!(seen.iter().all(|&s| s));
        // Neighbours are far apart in the order (the dispersed-dot property).
        assert_eq!(bayer_index(0, 0), 0);
        assert!((bayer_index(1, 1) as i32 - bayer_index(0, 0) as i32).abs() >= 16);
    }

    #[test]
    fn a_bayer_block_inks_its_tone() {
        for k in 0..=200 {
            let t = k as f32 / 200.0;
            let on = bayer8(&vec![t; 64], 8);
            let count = on.iter().filter(|&&v| v).count() as f32;
            assert!((count / 64.0 - t).abs() <= 1.0 / 128.0 + 1e-6, "tone {t}: {count}");
        }
        // On a ramp, each aligned 8×8 block's mean follows the block's mean tone.
        let (w, h) = (128, 64);
        let tone: Vec<f32> = (0..w * h).map(|i| (i % w) as f32 / (w - 1) as f32).collect();
        let on = bayer8(&tone, w);
        for bx in 0..w / 8 {
            for by in 0..h / 8 {
                let idx = (0..64).map(|k| (by * 8 + k / 8) * w + bx * 8 + k % 8);
                let (mut n, mut t) = (0.0, 0.0);
                for i in idx {
                    n += f32::from(u8::from(on[i]));
                    t += tone[i];
                }
                assert!((n / 64.0 - t / 64.0).abs() <= 0.02, "block {bx},{by}");
            }
        }
    }

    #[test]
    fn error_diffusion_keeps_the_mean_tone() {
        let (w, h) = (64, 64);
        let mask = vec![true; w * h];
        for t in [0.1f32, 0.37, 0.5, 0.8] {
            let on = diffuse_error(&vec![t; w * h], &mask, w);
            let mean = on.iter().filter(|&&v| v).count() as f32 / (w * h) as f32;
            assert!((mean - t).abs() < 0.01, "{t}: {mean}");
        }
    }
}
