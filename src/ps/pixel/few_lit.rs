//! Pixels that only one or two lights reach: the underside of an object under a dome
//! that lights it from above, the rim of a sphere, the floor of a crevice. And pixels
//! whose lit lights all lie in one plane through the point (one meridian arc of a dome,
//! the sweep of a hand-held flash, the pole with it): however many they are, they fix
//! only the normal's two components in that plane.
//!
//! Lit samples alone cannot fix a normal when there are fewer than three, or when they
//! all lie in one plane. Refusing such pixels leaves holes inside the object on real
//! photographs: a band along the bottom of psmImages' rock (302 pixels), 95 on the horse,
//! 37 on the grey sphere's rim. A shadowed sample still says something: the light does
//! not reach the point, so under Lambert's law with attached shadows, n·l ≤ 0 (or a cast
//! shadow, where nothing can be said). The fit here:
//!
//! - fits the lit samples (weight 1);
//! - asks a very little of each shadowed sample (weight [`SHADOW_WEIGHT`]) that its
//!   light be at grazing: a tie-break that, among the normals that explain the lit
//!   samples, picks the one that puts the shadowed lights nearest the terminator;
//! - takes as a full equation (weight 1, as a lit sample) every shadowed sample whose
//!   light the current fit would see: a hinge, b·l ≤ the sample's grey. It re-solves
//!   until that set no longer changes.
//!
//! A pixel in a *cast* shadow breaks the premise: its normal faces the lights that the
//! occluder hides, and the fit turns it away from them. Two tests catch it:
//!
//! - With one or two lit lights the fit can do that, so the few lit lights fall on it at
//!   grazing and the albedo that explains them comes out several times too bright (4.2×
//!   on the flat ground in the domes' shadows of the block tests, 79° from the truth).
//!   [`refuse_implausible`] compares each such pixel's albedo with that of the pixels
//!   around it that this module did not solve, and refuses it when it is more than
//!   [`ALBEDO_RATIO`] times brighter. On the domes' undersides, where the shadows are
//!   attached, the albedo comes out at or below the truth.
//! - With lit lights in one plane, hidden lights on both sides of it cannot all be put
//!   at grazing, and the residual says so: the fit is refused at [`MAX_REL_RMS`].
//!
//! The DiLiGenT baseline (`ls`) instead weighs every shadowed sample as a full equation
//! n·l = 0. On the grey sphere's 37 rim pixels the baseline is 31.7° from the exact
//! normals and this fit is 14.25° (numpy prototype, reference lights). The answer is a
//! best guess, and the confidence says so: its coverage factor is the lit count over six,
//! counted as two at most (the lit samples fix two of the normal's three degrees of
//! freedom at most here), so at most 1/3.

use rayon::prelude::*;

use crate::geom::{self, Vec3};
use crate::ps::pixel::kernel::LUMA;
use crate::ps::pixel::PixelResult;
use crate::rgbn::Rgbn;

/// The weight of a shadowed sample whose light the fit already faces away from: small
/// enough to only break the tie between the normals that explain the lit samples. A
/// twelve-light test pixel that two lights reach, against its true normal (the lit
/// samples' relative residual): 1e-2 → 9.2° (31%), 1e-3 → 6.1° (17%), 1e-4 → 0.70° (3%).
/// On the grey sphere's rim, against its exact normals: 14.8°, 14.3°, 14.25°. Held
/// samples at weight 10 instead of 1 changed these by 0.2° or less.
pub const SHADOW_WEIGHT: f64 = 1e-4;

/// A pixel of this module whose albedo is more than this many times the median of its
/// well-lit neighbours' is taken for a cast shadow and refused.
pub const ALBEDO_RATIO: f32 = 1.5;

/// A fit whose residual over its lit and held samples is this fraction of its albedo or
/// more is refused: its confidence would be 0. Where the lit lights lie in one plane, a
/// *cast* shadow shows here: the hidden lights on both sides of that plane cannot all be
/// put at grazing. On the three-arc block test those ground pixels sit at 0.2 or more
/// and the domes' undersides at 0.002 or less.
pub const MAX_REL_RMS: f64 = 0.2;

/// The neighbourhood of [`refuse_implausible`]: a square this many pixels either side.
const NEIGHBOURS_PX: usize = 4;

/// Fits at most: the block test's pixels take three to six (the first without a hinge, the
/// last only confirming the held set), the unit tests' two-light pixel six.
const MAX_ROUNDS: usize = 10;

/// One light's sample at the pixel, divided by the light's intensity.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    pub dir: [f32; 3],
    /// BT.601 grey of `rgb`.
    pub grey: f32,
    pub rgb: [f32; 3],
}

/// How few lit samples make a pixel this module's: at least one, fewer than three.
pub fn applies(lit: usize) -> bool {
    (1..3).contains(&lit)
}

/// Solve a pixel whose lit samples do not fix its normal (fewer than three, or all in one
/// plane) and whose usable samples (clipped ones left out by the caller) are
/// `sample(0) ..`, lit when their grey is above `floor`. `None` from `sample(j)` skips
/// light `j`. Refused (masked) when fewer than three samples are usable, when none is
/// lit, when the fit's normal leaves no lit light in front of it, or when its residual is
/// [`MAX_REL_RMS`] of the albedo or more.
pub fn solve(lights: usize, sample: impl Fn(usize) -> Option<Sample>, floor: f32) -> PixelResult {
    let (mut usable, mut lit) = (0usize, 0usize);
    for j in 0..lights {
        if let Some(s) = sample(j) {
            usable += 1;
            lit += usize::from(s.grey > floor);
        }
    }
    if usable < 3 || lit == 0 {
        return PixelResult::masked();
    }
    // The fit the hinge is taken from: a shadowed sample is held when this fit's light
    // falls on the point (`None`: no hinge yet).
    let mut prev: Option<Vec3> = None;
    for _ in 0..MAX_ROUNDS {
        let Some(b) = weighted_fit(lights, &sample, floor, prev) else {
            return PixelResult::masked();
        };
        let settled = prev.is_some_and(|p| {
            (0..lights).all(|j| sample(j).is_none_or(|s| held(&s, floor, Some(p)) == held(&s, floor, Some(b))))
        });
        prev = Some(b);
        if settled {
            break;
        }
    }
    match prev {
        Some(b) => finish(lights, &sample, floor, b, lit),
        None => PixelResult::masked(),
    }
}

fn dir64(d: [f32; 3]) -> Vec3 {
    d.map(f64::from)
}

/// Whether shadowed sample `s` is held by the hinge: the fit `b` would light it.
fn held(s: &Sample, floor: f32, b: Option<Vec3>) -> bool {
    s.grey <= floor && b.is_some_and(|b| geom::dot(b, dir64(s.dir)) > f64::from(s.grey))
}

/// Lit and held samples at weight 1, the other shadowed ones at [`SHADOW_WEIGHT`].
fn weight(s: &Sample, floor: f32, b: Option<Vec3>) -> f64 {
    if s.grey > floor || held(s, floor, b) {
        1.0
    } else {
        SHADOW_WEIGHT
    }
}

/// The weighted least-squares fit, the hinge taken from the fit `prev`.
fn weighted_fit(
    lights: usize,
    sample: &impl Fn(usize) -> Option<Sample>,
    floor: f32,
    prev: Option<Vec3>,
) -> Option<Vec3> {
    let mut a = [[0.0; 3]; 3];
    let mut c = [0.0; 3];
    for j in 0..lights {
        let Some(s) = sample(j) else { continue };
        let w = weight(&s, floor, prev);
        let l = dir64(s.dir);
        for r in 0..3 {
            for q in 0..3 {
                a[r][q] += w * l[r] * l[q];
            }
            c[r] += w * f64::from(s.grey) * l[r];
        }
    }
    geom::solve3(a, c)
}

/// Colour albedo over the lit samples with the normal held; the residual over the lit
/// and held samples against the clamped model max(0, b·l).
fn finish(lights: usize, sample: &impl Fn(usize) -> Option<Sample>, floor: f32, b: Vec3, lit: usize) -> PixelResult {
    let Some(n) = geom::normalize(b) else {
        return PixelResult::masked();
    };
    let rho = geom::norm(b);
    let (mut num, mut den) = ([0.0f64; 3], 0.0f64);
    let (mut res2, mut counted) = (0.0f64, 0usize);
    for j in 0..lights {
        let Some(s) = sample(j) else { continue };
        let l = dir64(s.dir);
        let is_lit = s.grey > floor;
        if is_lit {
            // Clamped as the model is: a lit light behind the normal explains nothing.
            let shade = geom::dot(n, l).max(0.0);
            for (c, v) in num.iter_mut().enumerate() {
                *v += f64::from(s.rgb[c]) * shade;
            }
            den += shade * shade;
        }
        if is_lit || held(&s, floor, Some(b)) {
            let r = f64::from(s.grey) - geom::dot(b, l).max(0.0);
            res2 += r * r;
            counted += 1;
        }
    }
    if den <= 1e-12 || rho <= 1e-12 {
        return PixelResult::masked();
    }
    let rel_rms = (res2 / counted.max(1) as f64).sqrt() / rho;
    if rel_rms >= MAX_REL_RMS {
        return PixelResult::masked();
    }
    let coverage = lit.min(2) as f64 / 6.0;
    PixelResult {
        normal: Some(n.map(|v| v as f32)),
        albedo: num.map(|v| (v / den).max(0.0) as f32),
        confidence: ((1.0 - rel_rms / MAX_REL_RMS) * coverage) as f32,
        inliers: lit.min(usize::from(u16::MAX)) as u16,
        iterations: 0,
        few_lit: true,
    }
}

/// Grey albedo of an RGB albedo.
fn grey(a: [f32; 3]) -> f32 {
    LUMA[0] * a[0] + LUMA[1] * a[1] + LUMA[2] * a[2]
}

/// Refuse (unmask) the pixels this module solved (`solved`, image indices) whose albedo
/// is more than [`ALBEDO_RATIO`] times the median albedo of the other solved pixels
/// within `NEIGHBOURS_PX`: a cast shadow, not an attached one. A pixel with no such
/// neighbour is kept. Returns how many were refused.
pub fn refuse_implausible(out: &mut Rgbn, solved: &[usize]) -> usize {
    if solved.is_empty() {
        return 0;
    }
    let (w, h) = (out.width, out.height);
    let mut mine = vec![false; w * h];
    for &i in solved {
        mine[i] = true;
    }
    let refused: Vec<usize> = {
        let (out, mine) = (&*out, &mine);
        solved
            .par_iter()
            .filter(|&&i| out.mask[i])
            .map_init(Vec::new, |around, &i| {
                let (row, col) = (i / w, i % w);
                around.clear();
                let rows = row.saturating_sub(NEIGHBOURS_PX)..(row + NEIGHBOURS_PX + 1).min(h);
                for r in rows {
                    let cols = col.saturating_sub(NEIGHBOURS_PX)..(col + NEIGHBOURS_PX + 1).min(w);
                    for j in cols.map(|c| r * w + c) {
                        if out.mask[j] && !mine[j] {
                            around.push(grey(out.albedo[j]));
                        }
                    }
                }
                if around.is_empty() {
                    return None;
                }
                let mid = around.len() / 2;
                let (_, median, _) = around.select_nth_unstable_by(mid, f32::total_cmp);
                (grey(out.albedo[i]) > ALBEDO_RATIO * *median).then_some(i)
            })
            .flatten()
            .collect()
    };
    for &i in &refused {
        out.mask[i] = false;
        out.normal[i] = [0.0; 3];
        out.albedo[i] = [0.0; 3];
        out.confidence[i] = 0.0;
        out.inliers[i] = 0;
    }
    refused.len()
}

#[cfg(test)]
mod tests {
    use crate::ps::pixel::few_lit::*;

    /// Twelve lights in a 30° cone about a direction 35° above the view (an axis light
    /// and a ring of eleven), as a dome that lights from the front and above; the normal
    /// faces 78° down, so that only two lights fall on it above the floor and a third
    /// grazes it.
    fn scene(normal: Vec3) -> Vec<Sample> {
        let axis = [0.0, 35f64.to_radians().sin(), 35f64.to_radians().cos()];
        let u = [1.0, 0.0, 0.0];
        let v = geom::cross(axis, u);
        let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        let mut dirs = vec![axis];
        dirs.extend((0..11).map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 11.0;
            let ring = geom::add(geom::scale(u, a.cos()), geom::scale(v, a.sin()));
            geom::add(geom::scale(axis, c), geom::scale(ring, s))
        }));
        samples(&dirs, normal, |_| false)
    }

    /// Lambertian samples of [`ALBEDO`] at `normal`, black where `hidden(light)` (a cast
    /// shadow).
    fn samples(dirs: &[Vec3], normal: Vec3, hidden: impl Fn(usize) -> bool) -> Vec<Sample> {
        dirs.iter()
            .enumerate()
            .map(|(j, &d)| {
                let shade = if hidden(j) {
                    0.0
                } else {
                    geom::dot(normal, d).max(0.0) as f32
                };
                let rgb = ALBEDO.map(|a| a * shade);
                Sample {
                    dir: d.map(|v| v as f32),
                    grey: 0.2989 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2],
                    rgb,
                }
            })
            .collect()
    }

    const ALBEDO: [f32; 3] = [0.6, 0.5, 0.4];

    /// Five lights on each of three meridian arcs (azimuths 0°, 90°, 200°; elevations 15°
    /// to 75°), then one at the pole.
    fn three_arcs() -> Vec<Vec3> {
        let mut dirs: Vec<Vec3> = Vec::new();
        for az in [0.0f64, 90.0, 200.0] {
            for el in [15.0f64, 30.0, 45.0, 60.0, 75.0] {
                let (a, e) = (az.to_radians(), el.to_radians());
                dirs.push([e.cos() * a.cos(), e.cos() * a.sin(), e.sin()]);
            }
        }
        dirs.push([0.0, 0.0, 1.0]);
        dirs
    }

    /// A normal that sees the first arc and the pole (six lit lights, all in the x–z
    /// plane) and faces away from the other two arcs: attached shadows, and the fit
    /// settles near the truth. The flat ground with the other arcs hidden by an occluder
    /// sees the same plane of lights: its shadows contradict one another (the residual is
    /// over [`MAX_REL_RMS`]), and it is refused.
    #[test]
    fn lit_lights_in_one_plane_are_solved_from_attached_shadows_only() {
        let dirs = three_arcs();
        let f = floor();
        let attached = geom::normalize([1.0, -0.5, 0.1]).unwrap();
        let s = samples(&dirs, attached, |_| false);
        let lit: Vec<usize> = (0..s.len()).filter(|&j| s[j].grey > f).collect();
        assert_eq!(lit, [0, 1, 2, 3, 4, 15]);
        let r = solve(s.len(), |j| Some(s[j]), f);
        let got = r.normal.expect("solved").map(f64::from);
        let err = geom::angle_deg(got, attached);
        // 6.1°: the tie-break leans the normal towards the hidden arcs.
        assert!(err < 10.0, "{err}° from the truth");
        assert_eq!(r.inliers, 6);
        assert!(
            r.confidence > 0.3 && r.confidence <= 1.0 / 3.0 + 1e-6,
            "{}",
            r.confidence
        );
        let cast = samples(&dirs, [0.0, 0.0, 1.0], |j| (5..15).contains(&j));
        assert!(solve(cast.len(), |j| Some(cast[j]), f).normal.is_none());
    }

    /// The shadow floor of [`crate::ps::pixel`]: 5% of the grey albedo.
    fn floor() -> f32 {
        0.05 * (0.2989 * ALBEDO[0] + 0.587 * ALBEDO[1] + 0.114 * ALBEDO[2])
    }

    fn tilted(deg: f64) -> Vec3 {
        let t = deg.to_radians();
        [0.0, -t.sin(), t.cos()]
    }

    #[test]
    fn two_lit_lights_are_explained_and_the_others_stay_behind() {
        let n = tilted(78.0);
        let s = scene(n);
        let floor = floor();
        let lit = s.iter().filter(|v| v.grey > floor).count();
        assert!(applies(lit), "the scene should leave one or two lights lit, got {lit}");
        let r = solve(s.len(), |j| Some(s[j]), floor);
        let got = r.normal.expect("solved").map(f64::from);
        for v in &s {
            let shade = geom::dot(got, v.dir.map(f64::from));
            if v.grey > floor {
                // The lit samples are reproduced by the fitted albedo and normal.
                let rho = 0.2989 * r.albedo[0] + 0.587 * r.albedo[1] + 0.114 * r.albedo[2];
                let e = (f64::from(rho) * shade - f64::from(v.grey)).abs();
                assert!(e < 0.05 * f64::from(v.grey), "lit sample {} against {e}", v.grey);
            } else {
                // 0.012 here; the truth has one at 0.009.
                assert!(shade < 0.02, "a shadowed light in front of the normal: {shade}");
            }
        }
        // Two lit lights alone cannot fix the normal; with the shadows it lands 0.7° away.
        assert!(geom::angle_deg(got, n) < 1.5, "{}", geom::angle_deg(got, n));
        assert!(r.confidence <= 1.0 / 3.0 + 1e-6);
        assert_eq!(usize::from(r.inliers), lit);
    }

    #[test]
    fn too_few_usable_or_no_lit_samples_are_refused() {
        let s = scene(tilted(78.0));
        assert!(solve(2, |j| Some(s[j]), floor()).normal.is_none());
        let dark = scene([0.0, 0.0, -1.0]);
        assert!(solve(dark.len(), |j| Some(dark[j]), floor()).normal.is_none());
    }

    #[test]
    fn skipped_lights_do_not_count() {
        let s = scene(tilted(78.0));
        let f = floor();
        // Leaving out every shadowed light refuses the pixel (fewer than three usable).
        let lit: Vec<usize> = (0..s.len()).filter(|&j| s[j].grey > f).collect();
        assert_eq!(lit.len(), 2);
        assert!(solve(s.len(), |j| Some(s[j]), f).normal.is_some());
        assert!(solve(s.len(), |j| lit.contains(&j).then_some(s[j]), f).normal.is_none());
        // With one shadowed light besides, it solves.
        let three = |j: usize| (lit.contains(&j) || j == 5).then_some(s[j]);
        assert!(s[5].grey <= f);
        assert!(solve(s.len(), three, f).normal.is_some());
    }

    /// A 9×9 patch of well-lit pixels of albedo 0.5 around two pixels of this module: one
    /// at 0.6 (kept), one at 0.9, beyond 1.5× (refused); and one with no well-lit
    /// neighbour (kept). The list names this module's pixels, not their inlier count: the
    /// refused one has four (a lit set in one plane), and a well-lit neighbour has two.
    #[test]
    fn only_the_implausibly_bright_are_refused() {
        let mut r = Rgbn::empty(30, 9);
        for row in 0..9 {
            for col in 0..20 {
                let i = row * 30 + col;
                r.mask[i] = true;
                r.albedo[i] = [0.5; 3];
                r.inliers[i] = 8;
            }
        }
        let few = |r: &mut Rgbn, i: usize, a: f32| {
            r.mask[i] = true;
            r.albedo[i] = [a; 3];
            r.inliers[i] = 2;
            r.confidence[i] = 0.3;
        };
        let (kept, refused, alone) = (4 * 30 + 4, 4 * 30 + 14, 4 * 30 + 27);
        few(&mut r, kept, 0.6);
        few(&mut r, refused, 0.9);
        few(&mut r, alone, 5.0);
        r.inliers[refused] = 4;
        r.inliers[3 * 30 + 14] = 2;
        assert_eq!(refuse_implausible(&mut r, &[kept, refused, alone]), 1);
        assert!(r.mask[kept] && r.mask[alone]);
        assert!(!r.mask[refused]);
        assert_eq!((r.inliers[refused], r.confidence[refused]), (0, 0.0));
    }
}
