//! Mirror-sphere highlight to light direction, robust to what real photographs do to it.
//!
//! * Room reflections, windows and the sphere's own dark reflection of the rig do not
//!   move with the light: the per-pixel median of the stack is subtracted first, so only
//!   what this light adds is left.
//! * The dominant highlight is the connected blob above half the peak with the most
//!   energy (saturated highlights all have the same peak). Other blobs are rivals: they
//!   lower the confidence, and a rival nearly as strong makes the frame ambiguous.
//! * Thin streaks (scratches scatter the light along themselves) are cut off the core by
//!   a morphological opening, and the final estimate only looks within a disc around the
//!   core, so a one-sided streak cannot drag the centre along.
//! * Saturation and bloom: a clipped core is a plateau and a bloom halo is symmetric
//!   about it; both leave a weighted centroid in place.
//! * The estimate is an intensity-weighted mean of the *directions* the pixels reflect.
//!   Under orthography each pixel of a mirror sphere covers the same solid angle of
//!   reflected directions (`dω = 4 dA / r²`), so this is the radiance-weighted mean
//!   direction of the light itself, with no foreshortening bias near the rim.

use serde::Serialize;

use super::stats::{self, grey};
use super::view::ViewModel;
use crate::geom::Circle;
use crate::geom::{self, Vec3};
use crate::stack::Stack;

/// A rival blob at least this strong (energy relative to the chosen one) makes the frame ambiguous.
pub const AMBIGUOUS_RIVAL: f64 = 0.6;
/// When both blobs are clipped, a rival this strong is already ambiguous.
pub const AMBIGUOUS_CLIPPED_RIVAL: f64 = 0.2;

/// A located highlight.
#[derive(Debug, Clone, Serialize)]
pub struct Highlight {
    /// Centre (col, row), sub-pixel.
    pub x: f64,
    pub y: f64,
    pub direction: Vec3,
    /// Pixels of the core blob.
    pub pixels: usize,
    /// Peak over the static image, in noise sigmas.
    pub contrast: f64,
    /// Strongest competing blob's energy relative to this one (0 = none).
    pub rival: f64,
    /// Fraction of the thresholded blob that the opening cut off (streaks).
    pub streak: f64,
    pub saturated: bool,
    pub confidence: f64,
}

/// Why a frame has no usable highlight.
#[derive(Debug, Clone, Serialize)]
pub struct Missing {
    pub reason: String,
}

fn missing(reason: impl Into<String>) -> Missing {
    Missing { reason: reason.into() }
}

/// The part of the frame over one sphere: what the light added to the static image.
struct Patch {
    x0: usize,
    y0: usize,
    w: usize,
    h: usize,
    /// Frame minus static image.
    v: Vec<f32>,
    /// Raw frame value (for saturation).
    raw: Vec<f32>,
    inside: Vec<bool>,
}

impl Patch {
    fn new(stack: &Stack, k: usize, c: Circle, background: Option<&[f32]>, view: &ViewModel) -> Option<Self> {
        let (w, h) = (stack.width, stack.height);
        let reach = 1.1 * c.r + 2.0;
        let x0 = (c.x - reach).floor().max(0.0) as usize;
        let y0 = (c.y - reach).floor().max(0.0) as usize;
        let x1 = ((c.x + reach).ceil().max(0.0) as usize).min(w);
        let y1 = ((c.y + reach).ceil().max(0.0) as usize).min(h);
        let (pw, ph) = (x1.checked_sub(x0)?, y1.checked_sub(y0)?);
        if pw < 3 || ph < 3 {
            return None;
        }
        let mut p = Self {
            x0,
            y0,
            w: pw,
            h: ph,
            v: vec![0.0; pw * ph],
            raw: vec![0.0; pw * ph],
            inside: vec![false; pw * ph],
        };
        for y in y0..y1 {
            for x in x0..x1 {
                let j = (y - y0) * pw + (x - x0);
                let i = y * w + x;
                let g = grey(stack, k, i);
                p.raw[j] = g;
                p.v[j] = g - background.map_or(0.0, |b| b[i]);
                // Inside the outline, short of the last ~1.5 rim pixels (blurred with the
                // background): there n·v ≈ sqrt(2 δ / r) for a depth δ px inside the rim.
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                p.inside[j] = view
                    .sphere_normal(c, px, py)
                    .is_some_and(|n| geom::dot(n, view.to_camera(px, py)) > (3.0 / c.r.max(3.0)).sqrt())
                    && !dark_clipped(stack, i);
            }
        }
        Some(p)
    }

    fn pos(&self, j: usize) -> (f64, f64) {
        ((self.x0 + j % self.w) as f64 + 0.5, (self.y0 + j / self.w) as f64 + 0.5)
    }

    fn neighbours(&self, j: usize) -> impl Iterator<Item = usize> + '_ {
        let (x, y) = ((j % self.w) as i64, (j / self.w) as i64);
        (-1..=1i64).flat_map(move |dy| {
            (-1..=1i64).filter_map(move |dx| {
                let (nx, ny) = (x + dx, y + dy);
                (!(dx == 0 && dy == 0) && nx >= 0 && ny >= 0 && nx < self.w as i64 && ny < self.h as i64)
                    .then(|| ny as usize * self.w + nx as usize)
            })
        })
    }
}

/// A pixel already clipped in the dark frame (a lamp or window in the room) says nothing
/// about any light, and after dark subtraction it flickers between full scale and zero.
fn dark_clipped(stack: &Stack, i: usize) -> bool {
    stack.dark.as_ref().is_some_and(|d| {
        let white = u32::from(stack.white_level) * 98 / 100;
        (0..d.channels).any(|c| u32::from(d.sample(i, c)) >= white)
    })
}

/// Connected (8-neighbour) components of `on`, as pixel lists.
fn components(p: &Patch, on: &[bool]) -> Vec<Vec<usize>> {
    let mut seen = vec![false; on.len()];
    let mut out = Vec::new();
    for s in 0..on.len() {
        if !on[s] || seen[s] {
            continue;
        }
        seen[s] = true;
        let mut todo = vec![s];
        let mut comp = Vec::new();
        while let Some(j) = todo.pop() {
            comp.push(j);
            for n in p.neighbours(j) {
                if on[n] && !seen[n] {
                    seen[n] = true;
                    todo.push(n);
                }
            }
        }
        out.push(comp);
    }
    out
}

/// Chessboard distance of every pixel to the nearest pixel where `seed` is false
/// (`inside = true`) or true (`inside = false`), by two raster passes.
fn chessboard(p: &Patch, seed: &[bool], inside: bool) -> Vec<u32> {
    let (w, h) = (p.w, p.h);
    let far = (w + h) as u32;
    let mut d: Vec<u32> = seed.iter().map(|&s| if s == inside { far } else { 0 }).collect();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if d[i] == 0 {
                continue;
            }
            let mut m = d[i];
            if x > 0 {
                m = m.min(d[i - 1] + 1);
            }
            if y > 0 {
                m = m.min(d[i - w] + 1);
                if x > 0 {
                    m = m.min(d[i - w - 1] + 1);
                }
                if x + 1 < w {
                    m = m.min(d[i - w + 1] + 1);
                }
            }
            d[i] = m;
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let i = y * w + x;
            if d[i] == 0 {
                continue;
            }
            let mut m = d[i];
            if x + 1 < w {
                m = m.min(d[i + 1] + 1);
            }
            if y + 1 < h {
                m = m.min(d[i + w] + 1);
                if x + 1 < w {
                    m = m.min(d[i + w + 1] + 1);
                }
                if x > 0 {
                    m = m.min(d[i + w - 1] + 1);
                }
            }
            d[i] = m;
        }
    }
    d
}

/// The thick part of a blob: an opening whose size follows the blob's own thickness
/// (70% of its largest inscribed half-width), so streaks thinner than the core are cut
/// off however large the highlight is. Returns the blob unchanged when it is too thin to open.
fn thick_core(p: &Patch, on: &[bool]) -> Vec<bool> {
    let inner = chessboard(p, on, true);
    let dmax = inner.iter().copied().max().unwrap_or(0);
    if dmax < 2 {
        return on.to_vec();
    }
    let rho = ((0.7 * f64::from(dmax)).floor() as u32).max(1);
    let eroded: Vec<bool> = inner.iter().map(|&d| d > rho).collect();
    let to_eroded = chessboard(p, &eroded, false);
    (0..on.len()).map(|j| on[j] && to_eroded[j] <= rho).collect()
}

/// Locate the highlight of frame `k` on mirror sphere `c` with nothing known about the
/// static scene (a single frame, e.g. a live preview): the frame is taken as it is.
pub fn locate(stack: &Stack, k: usize, c: Circle, view: &ViewModel) -> Result<Highlight, Missing> {
    locate_against(stack, k, c, view, None, 0.0)
}

/// Locate the highlight of frame `k` on mirror sphere `c`. `background` is the
/// per-pixel median of the stack (what does not move with the light) and `noise` its
/// noise sigma.
pub fn locate_against(
    stack: &Stack,
    k: usize,
    c: Circle,
    view: &ViewModel,
    background: Option<&[f32]>,
    noise: f32,
) -> Result<Highlight, Missing> {
    let p = Patch::new(stack, k, c, background, view).ok_or_else(|| missing("the sphere is outside the frame"))?;
    let n_inside = p.inside.iter().filter(|&&b| b).count();
    if n_inside < 20 {
        return Err(missing("the sphere is too small"));
    }
    let smooth = stats::box_blur(&p.v, p.w, p.h, 1);
    // Noise of what this frame adds inside the sphere (JPEG and sensor noise alike).
    let mut resid: Vec<f32> = (0..p.v.len()).filter(|&j| p.inside[j]).map(|j| p.v[j].abs()).collect();
    let mid = resid.len() / 2;
    let (_, med, _) = resid.select_nth_unstable_by(mid, f32::total_cmp);
    let sigma = (1.4826 * *med).max(noise).max(1e-5);
    let Some(peak_j) = (0..p.v.len())
        .filter(|&j| p.inside[j])
        .max_by(|&a, &b| smooth[a].total_cmp(&smooth[b]))
    else {
        return Err(missing("the sphere has no interior"));
    };
    let peak = smooth[peak_j].max(p.v[peak_j]);
    let contrast = f64::from(peak / sigma);
    if contrast < 12.0 || peak < 0.01 {
        return Err(missing(format!(
            "no highlight on the mirror sphere: the brightest spot adds {:.4} of full scale, {:.1} noise sigmas",
            peak, contrast
        )));
    }
    let half = 0.5 * peak;
    let above: Vec<bool> = (0..p.v.len()).map(|j| p.inside[j] && p.v[j] > half).collect();
    let blobs = components(&p, &above);
    let energy = |b: &[usize]| b.iter().map(|&j| f64::from(p.v[j])).sum::<f64>();
    let mut ranked: Vec<(f64, &Vec<usize>)> = blobs.iter().map(|b| (energy(b), b)).collect();
    ranked.sort_by(|a, b| b.0.total_cmp(&a.0));
    let Some(&(main_e, main)) = ranked.first() else {
        return Err(missing("no highlight blob above half its peak"));
    };
    // Rivals: other blobs not within a few pixels of the main one.
    let (mcx, mcy) = centroid(&p, main);
    let main_r = (main.len() as f64 / std::f64::consts::PI).sqrt();
    // Clipped in this frame and not in the static image (a saturated window in the room
    // is clipped in every frame and says nothing about this light).
    let clipped = |b: &[usize]| b.iter().any(|&j| p.raw[j] >= 0.98 && p.raw[j] - p.v[j] < 0.9);
    let main_clipped = clipped(main);
    let mut rival = 0.0f64;
    let mut rival_at = (0.0, 0.0);
    let mut rival_clipped = false;
    for &(e, b) in ranked.iter().skip(1) {
        let (bx, by) = centroid(&p, b);
        if (bx - mcx).hypot(by - mcy) > main_r + 4.0 && e / main_e > rival {
            rival = e / main_e;
            rival_at = (bx, by);
            rival_clipped = clipped(b);
        }
    }
    // Two clipped blobs: their sizes say little about which is the light.
    let ambiguous = rival >= AMBIGUOUS_RIVAL || (main_clipped && rival_clipped && rival >= AMBIGUOUS_CLIPPED_RIVAL);
    if ambiguous {
        return Err(missing(format!(
            "ambiguous highlight: blobs at ({:.1}, {:.1}) and ({:.1}, {:.1}) compete (the second has {:.0}% of the energy)",
            mcx,
            mcy,
            rival_at.0,
            rival_at.1,
            100.0 * rival
        )));
    }
    // The core: the main blob with what is thinner than it opened away.
    let mut in_main = vec![false; p.v.len()];
    for &j in main {
        in_main[j] = true;
    }
    let opened = thick_core(&p, &in_main);
    let core: Vec<usize> = if opened.iter().filter(|&&b| b).count() >= 5 {
        let comps = components(&p, &opened);
        comps
            .into_iter()
            .max_by(|a, b| energy(a).total_cmp(&energy(b)))
            .unwrap_or_else(|| main.clone())
    } else {
        main.clone()
    };
    let streak = 1.0 - core.len() as f64 / main.len() as f64;
    // The estimate: a weighted centroid (weights above a floor of a tenth of the peak, so
    // the halo's sub-pixel information counts) over a disc around the core, re-centred a
    // few times. Pixels above half the peak that the opening cut off belong to streaks
    // and are left out.
    let core_r = (core.len() as f64 / std::f64::consts::PI).sqrt();
    let radius = 1.5 * core_r + 1.5;
    let floor = 0.1 * peak;
    let mut keep = vec![true; p.v.len()];
    let mut in_core = vec![false; p.v.len()];
    for &j in &core {
        in_core[j] = true;
    }
    for &j in main {
        if !in_core[j] && !p.neighbours(j).any(|n| in_core[n]) {
            keep[j] = false;
        }
    }
    let (mut cx, mut cy) = centroid(&p, &core);
    let mut dir = [0.0; 3];
    let mut saturated = false;
    for _ in 0..3 {
        let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
        dir = [0.0; 3];
        let (jx0, jx1) = (cx - radius - p.x0 as f64 - 1.0, cx + radius - p.x0 as f64 + 1.0);
        let (jy0, jy1) = (cy - radius - p.y0 as f64 - 1.0, cy + radius - p.y0 as f64 + 1.0);
        for jy in jy0.max(0.0) as usize..(jy1.max(0.0) as usize).min(p.h) {
            for jx in jx0.max(0.0) as usize..(jx1.max(0.0) as usize).min(p.w) {
                let j = jy * p.w + jx;
                let (x, y) = p.pos(j);
                if !p.inside[j] || !keep[j] || (x - cx).hypot(y - cy) > radius {
                    continue;
                }
                let wgt = f64::from(p.v[j] - floor);
                if wgt <= 0.0 {
                    continue;
                }
                // Frames are fractions of full scale.
                saturated |= p.raw[j] >= 0.98;
                let Some(l) = view.reflected(c, x, y) else { continue };
                sx += wgt * x;
                sy += wgt * y;
                sw += wgt;
                dir = geom::add(dir, geom::scale(l, wgt));
            }
        }
        if sw <= 0.0 {
            return Err(missing("the highlight has no weight"));
        }
        (cx, cy) = (sx / sw, sy / sw);
    }
    let direction = geom::normalize(dir).ok_or_else(|| missing("the highlight has no direction"))?;
    if direction[2] <= 0.0 {
        return Err(missing("the highlight implies a light behind the scene"));
    }
    let area_frac = core.len() as f64 / n_inside as f64;
    let compact = (0.03 / area_frac).min(1.0);
    let confidence =
        (compact * (1.0 - rival / AMBIGUOUS_RIVAL).max(0.0) * (contrast / 50.0).min(1.0) * (1.0 - 0.5 * streak))
            .clamp(0.0, 1.0);
    Ok(Highlight {
        x: cx,
        y: cy,
        direction,
        pixels: core.len(),
        contrast,
        rival,
        streak,
        saturated,
        confidence,
    })
}

fn centroid(p: &Patch, blob: &[usize]) -> (f64, f64) {
    let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
    for &j in blob {
        let (x, y) = p.pos(j);
        let w = f64::from(p.v[j].max(0.0)) + 1e-9;
        sx += w * x;
        sy += w * y;
        sw += w;
    }
    (sx / sw, sy / sw)
}
