//! The linear-light canvas every style paints on, ink layers for lines, and the small
//! helpers the styles share (white point, display albedo, ramps).
//!
//! Styles work in linear RGB floats so that they can be multiplied together (shading ×
//! shadows) and have lines laid over them before a single conversion to 8-bit sRGB.

use rayon::prelude::*;

use super::{srgb_u8, Picture};
use crate::rgbn::Rgbn;

/// Linear RGB, rows top to bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct Canvas {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<[f32; 3]>,
}

/// Strokes of one colour: per-pixel coverage in 0..1.
#[derive(Debug, Clone, PartialEq)]
pub struct Ink {
    pub colour: [f32; 3],
    pub alpha: Vec<f32>,
}

/// What a style produces: a picture, or lines to lay over one.
#[derive(Debug, Clone, PartialEq)]
pub enum Layer {
    Image(Canvas),
    Lines(Vec<Ink>),
}

impl Canvas {
    pub fn filled(width: usize, height: usize, rgb: [f32; 3]) -> Self {
        Self {
            width,
            height,
            rgb: vec![rgb; width * height],
        }
    }

    /// A canvas from a per-pixel function of the index.
    pub fn from_fn(width: usize, height: usize, f: impl Fn(usize) -> [f32; 3] + Sync + Send) -> Self {
        Self {
            width,
            height,
            rgb: (0..width * height).into_par_iter().map(f).collect(),
        }
    }

    /// Lay `ink` over the canvas (straight alpha).
    pub fn draw(&mut self, ink: &Ink) {
        self.rgb.par_iter_mut().zip(ink.alpha.par_iter()).for_each(|(c, &a)| {
            let a = if a.is_finite() { a.clamp(0.0, 1.0) } else { 0.0 };
            for k in 0..3 {
                c[k] = c[k] * (1.0 - a) + ink.colour[k] * a;
            }
        });
    }

    /// Per-channel product (shading × shadows, ...).
    pub fn multiply(&mut self, other: &Canvas) {
        self.rgb.par_iter_mut().zip(other.rgb.par_iter()).for_each(|(a, b)| {
            for k in 0..3 {
                a[k] *= b[k];
            }
        });
    }

    /// Replace anything non-finite by black and clamp to displayable light.
    pub fn sanitise(&mut self) {
        self.rgb.par_iter_mut().for_each(|c| {
            for v in c.iter_mut() {
                *v = if v.is_finite() { v.clamp(0.0, 1.0) } else { 0.0 };
            }
        });
    }

    pub fn is_finite(&self) -> bool {
        self.rgb.iter().all(|c| c.iter().all(|v| v.is_finite()))
    }

    pub fn to_picture(&self) -> Picture {
        let mut raw = vec![0u8; self.rgb.len() * 3];
        raw.par_chunks_mut(3 * 4096)
            .zip(self.rgb.par_chunks(4096))
            .for_each(|(out, px)| {
                for (o, c) in out.chunks_exact_mut(3).zip(px) {
                    for k in 0..3 {
                        o[k] = srgb_u8_fast(c[k]);
                    }
                }
            });
        Picture::from_raw(self.width as u32, self.height as u32, raw)
            .unwrap_or_else(|| Picture::new(self.width as u32, self.height as u32))
    }
}

/// The smallest linear value that [`srgb_u8`] maps to each code 1..=255, found by
/// bisection on the f32 bit patterns (monotone for non-negative floats), so that a binary
/// search gives exactly `srgb_u8` without a `powf` per channel.
fn srgb_thresholds() -> &'static [f32; 255] {
    static T: std::sync::OnceLock<[f32; 255]> = std::sync::OnceLock::new();
    T.get_or_init(|| {
        let mut t = [0.0f32; 255];
        for (k, slot) in t.iter_mut().enumerate() {
            let code = (k + 1) as u8;
            let (mut lo, mut hi) = (0u32, 1.0f32.to_bits());
            // Invariant: srgb_u8(lo) < code <= srgb_u8(hi).
            while hi - lo > 1 {
                let mid = lo + (hi - lo) / 2;
                if srgb_u8(f32::from_bits(mid)) >= code {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            *slot = f32::from_bits(hi);
        }
        t
    })
}

/// Bins of [`srgb_u8_fast`]'s index over linear 0..1: fine enough that a bin spans at
/// most two codes even at the steep dark end (slope 12.92 · 255 / 4096 ≈ 0.8 code).
const SRGB_BINS: usize = 4096;

/// The code at the lower edge of every bin (exact: `k / SRGB_BINS` is a power-of-two
/// fraction).
fn srgb_bin_codes() -> &'static [u8; SRGB_BINS] {
    static B: std::sync::OnceLock<[u8; SRGB_BINS]> = std::sync::OnceLock::new();
    B.get_or_init(|| {
        let t = srgb_thresholds();
        let mut b = [0u8; SRGB_BINS];
        for (k, slot) in b.iter_mut().enumerate() {
            let v = k as f32 / SRGB_BINS as f32;
            *slot = t.partition_point(|&x| x <= v) as u8;
        }
        b
    })
}

/// [`srgb_u8`] by table: the same code for every input. The bin of the value gives a
/// lower bound on its code and the thresholds are walked up from there (at most a step
/// or two), instead of a binary search per channel.
#[inline]
pub fn srgb_u8_fast(linear: f32) -> u8 {
    if !linear.is_finite() || linear <= 0.0 {
        return srgb_u8(linear);
    }
    let t = srgb_thresholds();
    let k = ((linear * SRGB_BINS as f32) as usize).min(SRGB_BINS - 1);
    let mut code = usize::from(srgb_bin_codes()[k]);
    while code < t.len() && t[code] <= linear {
        code += 1;
    }
    code as u8
}

impl Layer {
    /// A picture of this layer: lines are drawn on `paper`.
    pub fn into_canvas(self, width: usize, height: usize, paper: [f32; 3]) -> Canvas {
        match self {
            Layer::Image(c) => c,
            Layer::Lines(inks) => {
                let mut c = Canvas::filled(width, height, paper);
                for ink in &inks {
                    c.draw(ink);
                }
                c
            }
        }
    }
}

/// Albedo scaled to the white point and clamped to 0..1 (black outside the mask).
pub fn display_albedo(albedo: &[[f32; 3]], mask: &[bool], white: f32) -> Vec<[f32; 3]> {
    let inv = 1.0 / white.max(1e-6);
    albedo
        .par_iter()
        .zip(mask.par_iter())
        .map(|(a, &m)| {
            if m {
                a.map(|v| if v.is_finite() { (v * inv).clamp(0.0, 1.0) } else { 0.0 })
            } else {
                [0.0; 3]
            }
        })
        .collect()
}

/// Unit light direction from user input; straight on when it has no direction.
pub fn unit_light(light: [f64; 3]) -> [f32; 3] {
    let l = crate::geom::normalize(light).unwrap_or([0.0, 0.0, 1.0]);
    [l[0] as f32, l[1] as f32, l[2] as f32]
}

#[inline]
pub fn dot3(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
pub fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    if e1 <= e0 {
        return if x >= e1 { 1.0 } else { 0.0 };
    }
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[inline]
pub fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// Pixels of the background get `paper`; others `f(i)`.
pub fn paint_masked(rgbn: &Rgbn, paper: [f32; 3], f: impl Fn(usize) -> [f32; 3] + Sync + Send) -> Canvas {
    Canvas::from_fn(rgbn.width, rgbn.height, |i| if rgbn.mask[i] { f(i) } else { paper })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draw_blends_and_sanitise_removes_nan() {
        let mut c = Canvas::filled(2, 1, [1.0; 3]);
        c.draw(&Ink {
            colour: [0.0; 3],
            alpha: vec![0.5, f32::NAN],
        });
        assert_eq!(c.rgb[0], [0.5; 3]);
        assert_eq!(c.rgb[1], [1.0; 3]);
        c.rgb[1][0] = f32::NAN;
        c.sanitise();
        assert!(c.is_finite());
    }

    #[test]
    fn srgb_table_matches_the_formula() {
        for i in 0..=200_000u32 {
            let v = i as f32 / 200_000.0;
            assert_eq!(srgb_u8_fast(v), srgb_u8(v), "{v}");
        }
        for v in [f32::NAN, f32::INFINITY, -1.0, 0.0, 1.0, 2.0, 1e-30] {
            assert_eq!(srgb_u8_fast(v), srgb_u8(v), "{v}");
        }
        // Either side of every code boundary, one ulp apart.
        for &t in srgb_thresholds() {
            for v in [f32::from_bits(t.to_bits() - 1), t, f32::from_bits(t.to_bits() + 1)] {
                assert_eq!(srgb_u8_fast(v), srgb_u8(v), "{v}");
            }
        }
    }
}
