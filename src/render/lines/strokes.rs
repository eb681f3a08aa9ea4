//! Line samples to antialiased strokes: connected-component pruning by length, then a
//! disc of the stroke width stamped at every sub-pixel sample position.

use std::collections::VecDeque;

/// One point of a line at continuous pixel coordinates (x = column, y = row, pixel
/// centres at integers), with its opacity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineSample {
    pub x: f32,
    pub y: f32,
    pub alpha: f32,
}

/// Drop the line pieces whose 8-connected footprint covers fewer than `min_len_px`
/// pixels: noise makes short zero crossings everywhere, real lines are long.
pub fn prune_short(samples: Vec<LineSample>, width: usize, height: usize, min_len_px: f32) -> Vec<LineSample> {
    if min_len_px <= 1.0 || samples.is_empty() {
        return samples;
    }
    let cell = |s: &LineSample| -> Option<usize> {
        let (x, y) = (s.x.round(), s.y.round());
        (x >= 0.0 && y >= 0.0 && (x as usize) < width && (y as usize) < height).then(|| y as usize * width + x as usize)
    };
    let mut occupied = vec![false; width * height];
    for s in &samples {
        if let Some(c) = cell(s) {
            occupied[c] = true;
        }
    }
    let mut comp = vec![u32::MAX; width * height];
    let mut sizes: Vec<usize> = Vec::new();
    let mut queue = VecDeque::new();
    for start in 0..width * height {
        if !occupied[start] || comp[start] != u32::MAX {
            continue;
        }
        let id = sizes.len() as u32;
        comp[start] = id;
        queue.push_back(start);
        let mut n = 0;
        while let Some(c) = queue.pop_front() {
            n += 1;
            let (x, y) = ((c % width) as isize, (c / width) as isize);
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let (xx, yy) = (x + dx, y + dy);
                    if xx < 0 || yy < 0 || xx >= width as isize || yy >= height as isize {
                        continue;
                    }
                    let j = yy as usize * width + xx as usize;
                    if occupied[j] && comp[j] == u32::MAX {
                        comp[j] = id;
                        queue.push_back(j);
                    }
                }
            }
        }
        sizes.push(n);
    }
    samples
        .into_iter()
        .filter(|s| cell(s).is_some_and(|c| sizes[comp[c] as usize] as f32 >= min_len_px))
        .collect()
}

/// Coverage of strokes `width_px` wide through the samples (max over overlapping discs).
pub fn stroke(samples: &[LineSample], width: usize, height: usize, width_px: f32) -> Vec<f32> {
    let mut alpha = vec![0.0f32; width * height];
    let r = (0.5 * width_px).max(0.35);
    let reach = (r + 1.0).ceil() as isize;
    for s in samples {
        if !(s.x.is_finite() && s.y.is_finite() && s.alpha.is_finite()) {
            continue;
        }
        let a = s.alpha.clamp(0.0, 1.0);
        let (cx, cy) = (s.x.round() as isize, s.y.round() as isize);
        for yy in cy - reach..=cy + reach {
            if yy < 0 || yy >= height as isize {
                continue;
            }
            for xx in cx - reach..=cx + reach {
                if xx < 0 || xx >= width as isize {
                    continue;
                }
                let d = ((xx as f32 - s.x).powi(2) + (yy as f32 - s.y).powi(2)).sqrt();
                // Box-filtered disc edge: full inside r - 0.5, none beyond r + 0.5.
                let cov = (r + 0.5 - d).clamp(0.0, 1.0) * a;
                let k = yy as usize * width + xx as usize;
                if cov > alpha[k] {
                    alpha[k] = cov;
                }
            }
        }
    }
    alpha
}

/// Zero crossing of `v` between two neighbouring pixels, as the fraction from the first.
#[inline]
pub fn crossing(v0: f32, v1: f32) -> Option<f32> {
    if (v0 > 0.0) == (v1 > 0.0) || !(v0.is_finite() && v1.is_finite()) {
        return None;
    }
    let t = v0 / (v0 - v1);
    t.is_finite().then_some(t.clamp(0.0, 1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pruning_keeps_long_lines_only() {
        let mut s: Vec<LineSample> = (0..30)
            .map(|x| LineSample {
                x: x as f32,
                y: 5.0,
                alpha: 1.0,
            })
            .collect();
        s.push(LineSample {
            x: 20.0,
            y: 15.0,
            alpha: 1.0,
        });
        s.push(LineSample {
            x: 21.0,
            y: 16.0,
            alpha: 1.0,
        });
        let kept = prune_short(s, 40, 20, 10.0);
        assert_eq!(kept.len(), 30);
    }

    #[test]
    fn stroke_width_is_respected() {
        let s: Vec<LineSample> = (0..40)
            .map(|x| LineSample {
                x: x as f32,
                y: 10.0,
                alpha: 1.0,
            })
            .collect();
        let a = stroke(&s, 40, 21, 4.0);
        assert_eq!(a[10 * 40 + 20], 1.0);
        assert_eq!(a[11 * 40 + 20], 1.0);
        assert!((a[12 * 40 + 20] - 0.5).abs() < 1e-6);
        assert_eq!(a[14 * 40 + 20], 0.0);
        assert_eq!(crossing(1.0, -3.0), Some(0.25));
        assert_eq!(crossing(1.0, 3.0), None);
    }
}
