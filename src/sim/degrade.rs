//! What real photographs do to a mirror sphere, added to simulated frames so the
//! calibration can be tested against it: scratch streaks through the highlight, bloom
//! around saturated pixels, reflections of the room (windows, lamps; static, some
//! saturated), a secondary highlight that moves with the light (the light reflected off
//! the rig into the sphere), and JPEG re-encoding.
//!
//! Everything is applied to the sensor's output (digital numbers), seeded, and off by
//! default, so the default scene renders exactly as before.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::scene::Scene;
use super::SimLight;
use crate::geom;
use crate::geom::Circle;
use crate::stack::Image16;

/// Which degradations to apply (all off by default).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Degrade {
    /// Scratch streaks per frame through each mirror highlight (one-sided, saturating near the highlight).
    pub streaks: usize,
    /// Bloom around saturated pixels, as a fraction of full scale at the glow's peak.
    pub bloom: f64,
    /// Static reflections of the room in every mirror sphere (one of them saturated).
    pub room: bool,
    /// A secondary highlight that moves with the light, this strong relative to full scale.
    pub secondary: f64,
    /// Re-encode every frame as JPEG at this quality (1..100) through 8 bits.
    pub jpeg_quality: Option<u8>,
}

impl Degrade {
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// Parse a comma-separated list: `streaks`, `bloom`, `room`, `secondary`, `jpeg` or
    /// `jpeg=Q`, or `all`.
    pub fn parse(s: &str) -> Option<Self> {
        let mut d = Self::default();
        for item in s.split(',').map(str::trim).filter(|t| !t.is_empty()) {
            match item {
                "all" => d = Self::all(),
                "streaks" => d.streaks = 2,
                "bloom" => d.bloom = 0.06,
                "room" => d.room = true,
                "secondary" => d.secondary = 0.35,
                "jpeg" => d.jpeg_quality = Some(85),
                other => {
                    let q = other.strip_prefix("jpeg=")?.parse::<u8>().ok()?;
                    if !(1..=100).contains(&q) {
                        return None;
                    }
                    d.jpeg_quality = Some(q);
                }
            }
        }
        Some(d)
    }

    pub fn all() -> Self {
        Self {
            streaks: 2,
            bloom: 0.06,
            room: true,
            secondary: 0.35,
            jpeg_quality: Some(85),
        }
    }
}

/// Add `v` (fraction of full scale `white`) to pixel (col, row), every channel, clipped.
fn add(img: &mut Image16, white: u16, col: i64, row: i64, v: f64) {
    if col < 0 || row < 0 || col as usize >= img.width || row as usize >= img.height || v <= 0.0 {
        return;
    }
    let white = f64::from(white);
    let i = (row as usize * img.width + col as usize) * img.channels;
    for c in 0..img.channels {
        let s = &mut img.data[i + c];
        *s = (f64::from(*s) + v * white).round().min(white) as u16;
    }
}

/// Where light `l` is seen in mirror sphere `c` under the scene's camera (orthographic
/// half-vector; close enough for placing artefacts).
fn highlight_at(c: Circle, l: [f64; 3]) -> Option<(f64, f64)> {
    let h = geom::normalize(geom::add(l, [0.0, 0.0, 1.0]))?;
    Some((c.x + c.r * h[0], c.y - c.r * h[1]))
}

/// Degrade one rendered frame. `light` is the light that was on (`None` for the dark
/// frame), `seed` the frame's noise seed and `white` the sensor's full scale.
pub fn apply(img: &mut Image16, scene: &Scene, light: Option<&SimLight>, d: &Degrade, seed: u64, white: u16) {
    if d.is_none() {
        return;
    }
    let mirrors: Vec<Circle> = (0..scene.spheres.len())
        .filter(|&k| scene.spheres[k].mirror)
        .map(|k| scene.circle(k))
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0DE6_4ADE);
    if d.room {
        // The lit room seen in the mirror (ceiling brighter than floor), anti-aliased at
        // the rim, then some windows. Fixed per scene: the same in every frame.
        for c in &mirrors {
            room_environment(img, white, *c);
        }
        let mut fixed = ChaCha8Rng::seed_from_u64(0x4003);
        for c in &mirrors {
            for w in 0..3 {
                let a = fixed.random_range(0.0..std::f64::consts::TAU);
                let rho = fixed.random_range(0.55..0.85) * c.r;
                let (cx, cy) = (c.x + rho * a.cos(), c.y + rho * a.sin());
                let (hw, hh) = (
                    fixed.random_range(0.04..0.09) * c.r,
                    fixed.random_range(0.03..0.06) * c.r,
                );
                let level = if w == 0 { 1.5 } else { fixed.random_range(0.15..0.5) };
                for row in (cy - hh).floor() as i64..=(cy + hh).ceil() as i64 {
                    for col in (cx - hw).floor() as i64..=(cx + hw).ceil() as i64 {
                        let (px, py) = (col as f64 + 0.5, row as f64 + 0.5);
                        if (px - c.x).hypot(py - c.y) < c.r - 1.0 && (px - cx).abs() <= hw && (py - cy).abs() <= hh {
                            add(img, white, col, row, level);
                        }
                    }
                }
            }
        }
    }
    if let Some(l) = light {
        for c in &mirrors {
            let Some((hx, hy)) = highlight_at(*c, l.direction) else {
                continue;
            };
            for n in 0..d.streaks {
                // A scratch lights up where it passes near the specular point: a thin line,
                // bright near the highlight and fading along the scratch. The first passes
                // through the highlight (unequal lengths each side), the others beside it
                // and only on one side, which is what drags a naive centroid.
                let a = rng.random_range(0.0..std::f64::consts::TAU);
                let (ux, uy) = (a.cos(), a.sin());
                let (off, back) = if n == 0 {
                    (rng.random_range(-0.5..0.5), rng.random_range(0.2..0.5))
                } else {
                    (rng.random_range(1.0..3.0), 0.0)
                };
                let (ox, oy) = (hx - uy * off, hy + ux * off);
                let len = 0.3 * c.r;
                let decay = 0.25 * len;
                let mut t = -back * len;
                while t < len {
                    let (px, py) = (ox + ux * t, oy + uy * t);
                    if (px - c.x).hypot(py - c.y) < c.r - 1.0 {
                        // About 0.3 of full scale per pixel next to the highlight (two steps per pixel).
                        add(
                            img,
                            white,
                            px.floor() as i64,
                            py.floor() as i64,
                            0.15 * (-t.abs() / decay).exp(),
                        );
                    }
                    t += 0.5;
                }
            }
            if d.secondary > 0.0 {
                // The light bounced off the rig: a blob on the far side of the sphere's centre.
                let (sx, sy) = (
                    c.x - 0.45 * (hx - c.x) + 0.2 * c.r,
                    c.y - 0.45 * (hy - c.y) + 0.15 * c.r,
                );
                for row in (sy - 6.0) as i64..=(sy + 6.0) as i64 {
                    for col in (sx - 6.0) as i64..=(sx + 6.0) as i64 {
                        let (px, py) = (col as f64 + 0.5, row as f64 + 0.5);
                        let r2 = (px - sx).powi(2) + (py - sy).powi(2);
                        if (px - c.x).hypot(py - c.y) < c.r - 1.0 {
                            add(img, white, col, row, d.secondary * (-r2 / 8.0).exp());
                        }
                    }
                }
            }
        }
    }
    if d.bloom > 0.0 {
        bloom(img, white, d.bloom);
    }
    if let Some(q) = d.jpeg_quality {
        jpeg(img, white, q);
    }
}

/// A smooth room reflected in mirror sphere `c`: brightness by reflected direction.
fn room_environment(img: &mut Image16, white: u16, c: Circle) {
    let ss = 4;
    for row in (c.y - c.r - 1.0).floor().max(0.0) as i64..=(c.y + c.r + 1.0).ceil() as i64 {
        for col in (c.x - c.r - 1.0).floor().max(0.0) as i64..=(c.x + c.r + 1.0).ceil() as i64 {
            let mut acc = 0.0;
            for sy in 0..ss {
                for sx in 0..ss {
                    let px = col as f64 + (f64::from(sx) + 0.5) / f64::from(ss);
                    let py = row as f64 + (f64::from(sy) + 0.5) / f64::from(ss);
                    let (nx, ny) = ((px - c.x) / c.r, -(py - c.y) / c.r);
                    let q = nx * nx + ny * ny;
                    if q >= 1.0 {
                        continue;
                    }
                    let nz = (1.0 - q).sqrt();
                    // Reflected direction of the view ray (0, 0, 1).
                    let (lx, ly) = (2.0 * nz * nx, 2.0 * nz * ny);
                    acc += (0.07 + 0.05 * ly + 0.02 * lx).max(0.01);
                }
            }
            add(img, white, col, row, acc / f64::from(ss * ss));
        }
    }
}

/// Glow around saturated pixels: a narrow and a wide blur of the clipped area.
fn bloom(img: &mut Image16, white: u16, amount: f64) {
    let (w, h, ch) = (img.width, img.height, img.channels);
    let sat: Vec<f32> = (0..w * h)
        .map(|i| {
            if (0..ch).any(|c| img.data[i * ch + c] >= white) {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    if sat.iter().all(|&v| v == 0.0) {
        return;
    }
    let blur = |src: &[f32], r: usize| {
        let mut a = src.to_vec();
        for _ in 0..3 {
            a = crate::calib::stats::box_blur(&a, w, h, r);
        }
        a
    };
    let narrow = blur(&sat, 2);
    let wide = blur(&sat, 7);
    let (pn, pw) = (
        narrow.iter().copied().fold(0.0f32, f32::max).max(1e-6),
        wide.iter().copied().fold(0.0f32, f32::max).max(1e-6),
    );
    for i in 0..w * h {
        let g = amount * (0.6 * f64::from(narrow[i] / pn) + 0.4 * f64::from(wide[i] / pw));
        add(img, white, (i % w) as i64, (i / w) as i64, g);
    }
}

/// Re-encode through 8-bit JPEG at quality `q`.
fn jpeg(img: &mut Image16, white: u16, q: u8) {
    use image::codecs::jpeg::JpegEncoder;
    let scale = 255.0 / f64::from(white.max(1));
    let bytes: Vec<u8> = img
        .data
        .iter()
        .map(|&v| (f64::from(v) * scale).round().clamp(0.0, 255.0) as u8)
        .collect();
    let color = if img.channels == 3 {
        image::ExtendedColorType::Rgb8
    } else {
        image::ExtendedColorType::L8
    };
    let mut out = Vec::new();
    if JpegEncoder::new_with_quality(&mut out, q)
        .encode(&bytes, img.width as u32, img.height as u32, color)
        .is_err()
    {
        return;
    }
    let Ok(dec) = image::load_from_memory_with_format(&out, image::ImageFormat::Jpeg) else {
        return;
    };
    let raw: Vec<u8> = if img.channels == 3 {
        dec.to_rgb8().into_raw()
    } else {
        dec.to_luma8().into_raw()
    };
    if raw.len() != img.data.len() {
        return;
    }
    for (s, &b) in img.data.iter_mut().zip(&raw) {
        *s = (f64::from(b) / scale).round().min(f64::from(white)) as u16;
    }
}
