//! `calib-overlay.png`: the max composite with the sphere outlines and every highlight
//! marked, for the operator to check at a glance. The composite is log-toned so that a
//! black mirror sphere's faint rim shows as clearly as a lit white sphere's.

use std::path::Path;

use super::view::ViewModel;
use super::{rim, stats, Calibration};
use crate::geom::Circle;
use crate::stack::{image_io, Stack};
use crate::Result;

const MIRROR: [u8; 3] = [0, 255, 0];
const WHITE: [u8; 3] = [0, 200, 255];
const HIGHLIGHT: [u8; 3] = [255, 40, 40];

struct Canvas {
    w: usize,
    h: usize,
    data: Vec<u8>,
    /// Line half-width in pixels, so marks stay visible on large frames.
    pen: i64,
}

impl Canvas {
    fn put(&mut self, x: i64, y: i64, rgb: [u8; 3]) {
        for dy in -self.pen..=self.pen {
            for dx in -self.pen..=self.pen {
                let (px, py) = (x + dx, y + dy);
                if px >= 0 && py >= 0 && (px as usize) < self.w && (py as usize) < self.h {
                    let i = (py as usize * self.w + px as usize) * 3;
                    self.data[i..i + 3].copy_from_slice(&rgb);
                }
            }
        }
    }

    /// The sphere's outline under the camera model (an ellipse off-axis under a pinhole).
    fn outline(&mut self, view: &ViewModel, c: Circle, rgb: [u8; 3]) {
        let steps = (c.r * 8.0).max(64.0) as usize;
        for k in 0..steps {
            let a = k as f64 * std::f64::consts::TAU / steps as f64;
            let t = rim::rim_distance(view, c, a);
            self.put(
                (c.x + t * a.cos() - 0.5).round() as i64,
                (c.y + t * a.sin() - 0.5).round() as i64,
                rgb,
            );
        }
        self.cross(c.x, c.y, 2 * self.size(), rgb);
    }

    fn cross(&mut self, x: f64, y: f64, len: i64, rgb: [u8; 3]) {
        let (cx, cy) = ((x - 0.5).round() as i64, (y - 0.5).round() as i64);
        for d in -len..=len {
            self.put(cx + d, cy, rgb);
            self.put(cx, cy + d, rgb);
        }
    }

    fn size(&self) -> i64 {
        (self.w.max(self.h) as i64 / 170).max(3)
    }
}

/// Render the overlay picture.
pub fn render(stack: &Stack, cal: &Calibration) -> (usize, usize, Vec<u8>) {
    let (w, h) = (stack.width, stack.height);
    let (_, max) = stats::mean_max(stack);
    let eps = (2.0 / f32::from(stack.white_level.max(1))).max(1e-4);
    let tone = stats::log_tone(&max, eps);
    let (lo, hi) = (eps.ln(), (1.0 + eps).ln());
    let mut data = vec![0u8; w * h * 3];
    for i in 0..w * h {
        let v = (((tone[i] - lo) / (hi - lo)).clamp(0.0, 1.0) * 220.0) as u8;
        data[i * 3..i * 3 + 3].copy_from_slice(&[v, v, v]);
    }
    let mut cv = Canvas {
        w,
        h,
        data,
        pen: (w.max(h) as i64 / 1500).max(0),
    };
    let view = ViewModel {
        focal_px: cal.spheres.focal_px,
        principal: cal.spheres.principal_px.unwrap_or((w as f64 / 2.0, h as f64 / 2.0)),
    };
    for m in &cal.spheres.mirrors {
        cv.outline(&view, m.circle, MIRROR);
    }
    if let Some(wh) = cal.spheres.white.as_ref().filter(|_| !cal.white_elsewhere) {
        cv.outline(&view, wh.circle, WHITE);
    }
    let len = cv.size();
    for &(x, y) in &cal.marks {
        cv.cross(x, y, len, HIGHLIGHT);
    }
    (w, h, cv.data)
}

pub fn write(path: &Path, stack: &Stack, cal: &Calibration) -> Result<()> {
    let (w, h, data) = render(stack, cal);
    image_io::save_png8(path, w, h, 3, &data)
}
