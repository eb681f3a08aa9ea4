//! The per-pixel solvers. Both take one pixel's samples (RGB already divided by each
//! light's intensity, as fractions of full scale, lights innermost and padded) and return
//! a normal, colour albedo, confidence and inlier count — or refuse the pixel when fewer
//! than 3 lights are usable. Neither allocates: every buffer lives in [`Scratch`].
//!
//! `robust` (see `docs/solver.md` for the measurements behind each choice):
//! 1. Drop what cannot be Lambertian evidence: clipped samples and the shadow floor
//!    (grey below 5% of the albedo, i.e. implied shading n·l < 0.05: cast or attached
//!    shadow).
//! 2. Least squares on the rest. If the residuals look like noise (rms ≤ 1.5% of the
//!    albedo and none beyond 2σ) the pixel is done: most diffuse pixels stop here.
//! 3. Otherwise restart from the darker half of the samples (specular light only ever
//!    adds, so the darker half is the cleaner start) and reweight with Tukey's biweight.
//!    The scale is the weighted rms residual, Σ w·r² / Σ w over the current weights (no
//!    sort: sums). Positive residuals of
//!    lights within 45° of the mirror direction are cut at 2σ instead of 4.685σ: that is
//!    where a specular lobe lands, and its broad tail is otherwise absorbed as a tilt.
//!
//! A pixel with only one or two samples above the shadow floor, or with base samples whose
//! lights lie in one plane ([`MIN_OFF_PLANE`]), goes to [`few_lit`], which also uses what
//! its shadowed samples say.

pub mod few_lit;
pub(crate) mod kernel;

use crate::geom::{self, Vec3};
use crate::ps::lights::Dirs;

/// Shadow floor: samples darker than this fraction of the albedo are shadow.
pub const FLOOR_FRAC: f32 = 0.05;
/// The residual scale never drops below this fraction of the albedo: noise-free data
/// would otherwise make every tiny model error an outlier.
pub const SCALE_FLOOR: f32 = 0.01;
/// Tukey constant for residuals that cannot be specular (95% Gaussian efficiency).
pub const TUKEY_C: f32 = 4.685;
/// Tukey constant for positive residuals inside the specular cone.
pub const TUKEY_SPECULAR: f32 = 2.0;
/// cos of the half-angle of the specular cone around the mirror direction.
pub const SPECULAR_CONE_COS: f32 = std::f32::consts::FRAC_1_SQRT_2;
/// Samples whose predicted shading n·l is below this are attached-shadow candidates.
pub const MIN_SHADING: f32 = 0.03;
/// IRLS iterations at most; most pixels converge in 1–2 (see [`CONVERGED`]).
pub const MAX_ITERS: usize = 8;
/// Stop when the scaled normal moves less than this (relative to the albedo), about 0.57°.
/// 1e-3 took 3.09 iterations on the bench scene and 3e-3 took 2.29; 1e-2 takes 1.35, and
/// robust runs 11% fewer instructions. What it costs (`docs/solver.md`): the
/// simulator's mean error 0.267° → 0.277° (p95 0.73° → 0.80°), and the psmImages normals
/// move by 0.08° on average.
pub const CONVERGED: f64 = 1e-2;
/// "Looks like noise": rms residual at most this fraction of the albedo...
pub const CLEAN_RMS: f32 = 0.015;
/// ...and no residual beyond this many σ.
pub const CLEAN_MAX_SIGMA: f32 = 2.0;
/// The darker-half start and the tighter specular cut need redundancy: with fewer
/// unshadowed lights than this (e.g. 12-light sets) every light carries the fit, a
/// wrongly dropped one flips the normal, and neighbouring pixels flip differently
/// (speckle). Below it the reweighting is plain symmetric Tukey from the full fit.
pub const MIN_REDUNDANT: usize = 16;
/// Base samples whose lights leave their best plane by less than this
/// ([`geom::off_plane`]) fix only two of the normal's components: the pixel goes to
/// [`few_lit`], which takes the third from the shadowed samples.
pub const MIN_OFF_PLANE: f64 = 1e-5;
/// Without an explicit mask, pixels darker than this albedo are background.
pub const DARK_ALBEDO: f64 = 0.004;

/// One pixel's samples, padded to a whole number of kernel chunks.
#[derive(Debug, Clone, Copy)]
pub struct PixelIn<'a> {
    /// Light directions for this pixel (shared by all pixels for distant lights).
    pub dirs: Dirs<'a>,
    pub rgb: [&'a [f32]; 3],
    /// 1 for a usable sample, 0 for a clipped sample or a padding lane.
    pub usable: &'a [f32],
    /// 1 for a real light, 0 for a padding lane.
    pub real: &'a [f32],
}

/// Reusable per-thread buffers.
#[derive(Debug, Clone)]
pub struct Scratch {
    grey: Vec<f32>,
    base: Vec<f32>,
    w: Vec<f32>,
    next: Vec<f32>,
    sel: Vec<f32>,
    resid: Vec<f32>,
}

impl Scratch {
    pub fn new(padded: usize) -> Self {
        let z = vec![0.0; padded];
        Self {
            grey: z.clone(),
            base: z.clone(),
            w: z.clone(),
            next: z.clone(),
            sel: z.clone(),
            resid: z,
        }
    }
}

/// One pixel's answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelResult {
    pub normal: Option<[f32; 3]>,
    pub albedo: [f32; 3],
    pub confidence: f32,
    pub inliers: u16,
    /// IRLS iterations run (0: the least-squares fit was already clean).
    pub iterations: u8,
    /// Solved by [`few_lit`]: its albedo is checked against its neighbours' afterwards
    /// ([`few_lit::refuse_implausible`]).
    pub few_lit: bool,
}

impl PixelResult {
    pub fn masked() -> Self {
        Self {
            normal: None,
            albedo: [0.0; 3],
            confidence: 0.0,
            inliers: 0,
            iterations: 0,
            few_lit: false,
        }
    }
}

fn f32v(b: Vec3) -> [f32; 3] {
    [b[0] as f32, b[1] as f32, b[2] as f32]
}

/// Colour albedo per channel given the normal and the weights, and the confidence.
fn finish(px: &PixelIn<'_>, g: &[f32], w: &[f32], b: Vec3, iterations: u8) -> PixelResult {
    let Some(n) = geom::normalize(b) else {
        return PixelResult::masked();
    };
    let nf = f32v(n);
    let f = kernel::finish_sums(px.dirs, nf, f32v(b), w, g, px.rgb);
    if f.inliers < 3 || f.den <= 1e-12 {
        return PixelResult::masked();
    }
    let rho = geom::norm(b).max(1e-9);
    let rel_rms = (f.res2 / f.wsum.max(1e-12)).sqrt() / rho;
    let coverage = (f.inliers as f64 / 6.0).min(1.0);
    let confidence = ((1.0 - rel_rms / 0.2).clamp(0.0, 1.0) * coverage) as f32;
    PixelResult {
        normal: Some(nf),
        albedo: f.num.map(|v| (v / f.den).max(0.0) as f32),
        confidence,
        inliers: f.inliers.min(u16::MAX as usize) as u16,
        iterations,
        few_lit: false,
    }
}

/// Plain least squares over every light, grey values clipped at 1: the DiLiGenT baseline.
/// `pinv` is (LᵀL)⁻¹Lᵀ when the lights are shared by every pixel (three multiply-adds per
/// sample instead of nine); near lights pass `None`.
pub fn solve_ls(px: &PixelIn<'_>, pinv: Option<Dirs<'_>>, s: &mut Scratch) -> PixelResult {
    let Scratch { grey, .. } = s;
    kernel::grey(px.rgb[0], px.rgb[1], px.rgb[2], grey);
    for v in grey.iter_mut() {
        *v = v.min(1.0);
    }
    if grey.iter().all(|&v| v <= 0.0) {
        return PixelResult::masked();
    }
    let b = match pinv {
        Some(p) => kernel::project(p, grey),
        None => {
            let (a, bv) = kernel::normal_equations(px.dirs, grey, px.real);
            match kernel::solve_packed(a, bv) {
                Some(b) => b,
                None => return PixelResult::masked(),
            }
        }
    };
    finish(px, grey, px.real, b, 0)
}

fn weighted_fit(px: &PixelIn<'_>, g: &[f32], w: &[f32]) -> Option<Vec3> {
    let (a, bv) = kernel::normal_equations(px.dirs, g, w);
    kernel::solve_packed(a, bv)
}

fn count_positive(w: &[f32]) -> usize {
    w.iter().filter(|&&v| v > 0.0).count()
}

/// What [`prepare`] found.
enum Prepared {
    /// The least-squares fit over the base samples.
    Fit(Vec3),
    /// One or two base samples, or base samples whose lights lie in one plane, or nearly
    /// ([`MIN_OFF_PLANE`]): the pixel is [`few_lit`]'s, with this shadow floor.
    FewLit(f32),
    /// Fewer than three usable samples, or (without a mask) background.
    Refused,
}

impl Prepared {
    fn fit(self) -> Option<Vec3> {
        match self {
            Self::Fit(b) => Some(b),
            Self::FewLit(_) | Self::Refused => None,
        }
    }
}

/// Grey samples and the unshadowed, unclipped base weights into `s`, and the
/// least-squares fit over the base.
fn prepare(px: &PixelIn<'_>, pinv: Option<Dirs<'_>>, keep_dark: bool, s: &mut Scratch) -> Prepared {
    let Scratch { grey: g, base, .. } = s;
    kernel::grey(px.rgb[0], px.rgb[1], px.rgb[2], g);
    let usable = count_positive(px.usable);
    if usable < 3 {
        return Prepared::Refused;
    }
    // Nothing clipped: the shared pseudo-inverse gives the first fit in a third of the work.
    let b0 = match pinv {
        Some(p) if usable == count_positive(px.real) => kernel::project(p, g),
        _ => match weighted_fit(px, g, px.usable) {
            Some(b) => b,
            None => return Prepared::Refused,
        },
    };
    let rho0 = geom::norm(b0);
    if !keep_dark && rho0 < DARK_ALBEDO {
        return Prepared::Refused;
    }
    let floor = (FLOOR_FRAC * rho0 as f32).max(1e-5);
    for ((bv, &u), &gv) in base.iter_mut().zip(px.usable).zip(g.iter()) {
        *bv = if gv > floor { u } else { 0.0 };
    }
    let lit = count_positive(base);
    if few_lit::applies(lit) {
        return Prepared::FewLit(floor);
    }
    if lit < 3 {
        return Prepared::Refused;
    }
    let (a, bv) = kernel::normal_equations(px.dirs, g, base);
    if geom::off_plane(a) < MIN_OFF_PLANE {
        return Prepared::FewLit(floor);
    }
    match kernel::solve_packed(a, bv) {
        Some(b) => Prepared::Fit(b),
        None => Prepared::FewLit(floor),
    }
}

/// [`few_lit::solve`] on the pixel [`prepare`] left in `s`.
fn solve_few_lit(px: &PixelIn<'_>, s: &Scratch, floor: f32) -> PixelResult {
    let sample = |j: usize| {
        (px.usable[j] > 0.0).then(|| few_lit::Sample {
            dir: [px.dirs.x[j], px.dirs.y[j], px.dirs.z[j]],
            grey: s.grey[j],
            rgb: [px.rgb[0][j], px.rgb[1][j], px.rgb[2][j]],
        })
    };
    few_lit::solve(px.usable.len(), sample, floor)
}

/// Shadow/highlight rejection followed by Tukey IRLS. `pinv` as for [`solve_ls`].
/// `keep_dark` solves dark pixels too (an explicit mask says the pixel is object);
/// without a mask, pixels with no signal are left out.
pub fn solve_robust(px: &PixelIn<'_>, pinv: Option<Dirs<'_>>, keep_dark: bool, s: &mut Scratch) -> PixelResult {
    let b = match prepare(px, pinv, keep_dark, s) {
        Prepared::Fit(b) => b,
        Prepared::FewLit(floor) => return solve_few_lit(px, s, floor),
        Prepared::Refused => return PixelResult::masked(),
    };
    // The cheap path: residuals that look like noise need no reweighting.
    let rho = geom::norm(b) as f32;
    kernel::residuals(px.dirs, f32v(b), &s.grey, &mut s.resid);
    let (sw, sq) = kernel::weighted_sum_sq(&s.resid, &s.base);
    let rms = (sq / sw.max(1e-12)).sqrt() as f32;
    let sigma = rms.max(SCALE_FLOOR * rho);
    let worst = s
        .resid
        .iter()
        .zip(s.base.iter())
        .fold(0.0f32, |m, (&r, &bw)| m.max(r.abs() * bw));
    if rms <= CLEAN_RMS * rho && worst <= CLEAN_MAX_SIGMA * sigma {
        return finish(px, &s.grey, &s.base, b, 0);
    }
    irls(px, s, b, true)
}

/// Robust solve started from `init` (a scaled normal, e.g. the neighbours' consensus)
/// instead of the pixel's own fit: the same rejection and reweighting, so the result is
/// a local minimum of the same robust cost, possibly a different one.
pub fn solve_robust_from(px: &PixelIn<'_>, init: Vec3, keep_dark: bool, s: &mut Scratch) -> PixelResult {
    if prepare(px, None, keep_dark, s).fit().is_none() {
        return PixelResult::masked();
    }
    irls(px, s, init, false)
}

/// The robust cost Σ ρ(r/(c·σ)) over the unshadowed samples of the last `prepare`d
/// pixel for the scaled normal `b` (Tukey's ρ, 0 for a perfect fit, 1 per rejected
/// sample), with a scale `sigma` shared by the candidates being compared.
pub fn robust_cost(
    px: &PixelIn<'_>,
    pinv: Option<Dirs<'_>>,
    keep_dark: bool,
    b: Vec3,
    sigma: f32,
    s: &mut Scratch,
) -> f64 {
    if prepare(px, pinv, keep_dark, s).fit().is_none() {
        return f64::INFINITY;
    }
    kernel::residuals(px.dirs, f32v(b), &s.grey, &mut s.resid);
    let c = TUKEY_C * sigma.max(1e-6);
    s.resid
        .iter()
        .zip(s.base.iter())
        .map(|(&r, &bw)| {
            let u = (r / c).clamp(-1.0, 1.0);
            let t = 1.0 - u * u;
            f64::from(bw * (1.0 - t * t * t))
        })
        .sum()
}

/// Tukey IRLS from `b` over the prepared samples in `s`. `darker_start` begins from the
/// darker half of the samples (when there is redundancy), else from all of them.
fn irls(px: &PixelIn<'_>, s: &mut Scratch, mut b: Vec3, darker_start: bool) -> PixelResult {
    let Scratch {
        grey: g,
        base,
        w,
        next,
        sel,
        resid,
    } = s;
    let redundant = count_positive(base) >= MIN_REDUNDANT;
    let spec_cut = if redundant { TUKEY_SPECULAR } else { TUKEY_C };
    // Start from the darker half: specular light only ever adds.
    let (m0, m1, _) = kernel::moments(g, base);
    let mean = (m1 / m0.max(1e-12)) as f32;
    for ((wv, &bv), &gv) in w.iter_mut().zip(base.iter()).zip(g.iter()) {
        *wv = if gv <= mean { bv } else { 0.0 };
    }
    if darker_start && redundant && count_positive(w) >= 3 {
        if let Some(bt) = weighted_fit(px, g, w) {
            b = bt;
        } else {
            w.copy_from_slice(base);
        }
    } else {
        w.copy_from_slice(base);
    }
    let mut iterations = 0u8;
    for _ in 0..MAX_ITERS {
        let rho = geom::norm(b);
        let Some(n) = geom::normalize(b) else { break };
        let bf = f32v(b);
        kernel::residuals(px.dirs, bf, g, resid);
        // The scale: the weighted rms residual over the current weights when there is
        // redundancy to spare (Σ w·r² / Σ w: the lanes take it from their normal
        // equations, see `block::irls::Reweight`); with few lights, the rms of every
        // unshadowed sample, so that one rejection cannot shrink the scale into the next
        // (a spiral that makes neighbouring pixels settle apart).
        for ((sv, &wv), &bv) in sel.iter_mut().zip(w.iter()).zip(base.iter()) {
            *sv = if redundant { wv } else { bv };
        }
        let (sw, sq) = kernel::weighted_sum_sq(resid, sel);
        let rhof = rho as f32;
        let sigma = ((sq / sw.max(1e-12)).sqrt() as f32).max(SCALE_FLOOR * rhof).max(1e-6);
        let nf = f32v(n);
        // The mirror direction of the view (0, 0, 1) about n.
        let m = [2.0 * nf[2] * nf[0], 2.0 * nf[2] * nf[1], 2.0 * nf[2] * nf[2] - 1.0];
        let floor = FLOOR_FRAC * rhof;
        let d = px.dirs;
        let it = next
            .iter_mut()
            .zip(d.x)
            .zip(d.y)
            .zip(d.z)
            .zip(resid.iter())
            .zip(base.iter())
            .zip(g.iter());
        for ((((((nx, &x), &y), &z), &r), &bw), &gv) in it {
            let shading = nf[0] * x + nf[1] * y + nf[2] * z;
            let cos_m = m[0] * x + m[1] * y + m[2] * z;
            let c = if r > 0.0 && cos_m > SPECULAR_CONE_COS {
                spec_cut
            } else {
                TUKEY_C
            };
            let u = r / (c * sigma);
            let t = (1.0 - u * u).max(0.0);
            let keep = bw > 0.0 && shading >= MIN_SHADING && gv > floor;
            *nx = if keep { t * t } else { 0.0 };
        }
        if count_positive(next) < 3 {
            break;
        }
        let Some(nb) = weighted_fit(px, g, next) else {
            break;
        };
        iterations += 1;
        let moved = geom::norm(geom::sub(nb, b)) / rho.max(1e-9);
        b = nb;
        std::mem::swap(w, next);
        if moved < CONVERGED {
            break;
        }
    }
    finish(px, g, w, b, iterations.max(1))
}

#[cfg(test)]
mod tests {
    use crate::ps::lights::{padded, DirSoa};
    use crate::ps::pixel::*;
    use crate::sim::lights::dome_directions;

    struct Px {
        soa: DirSoa,
        rgb: [Vec<f32>; 3],
        usable: Vec<f32>,
        real: Vec<f32>,
    }

    impl Px {
        fn new(n: Vec3, albedo: f32, dirs: &[Vec3]) -> Self {
            let kp = padded(dirs.len());
            let mut g = vec![0.0; kp];
            for (j, d) in dirs.iter().enumerate() {
                g[j] = (albedo as f64 * geom::dot(n, *d)).max(0.0) as f32;
            }
            let mut real = vec![0.0; kp];
            real[..dirs.len()].fill(1.0);
            Self {
                soa: DirSoa::new(dirs),
                rgb: [g.clone(), g.clone(), g],
                usable: real.clone(),
                real,
            }
        }
        fn set(&mut self, j: usize, v: f32) {
            for c in 0..3 {
                self.rgb[c][j] = v;
            }
        }
        fn view(&self) -> PixelIn<'_> {
            PixelIn {
                dirs: self.soa.view(),
                rgb: [&self.rgb[0], &self.rgb[1], &self.rgb[2]],
                usable: &self.usable,
                real: &self.real,
            }
        }
    }

    fn nf(n: Vec3) -> [f32; 3] {
        [n[0] as f32, n[1] as f32, n[2] as f32]
    }

    #[test]
    fn both_solvers_are_exact_on_clean_lambertian_data() {
        let dirs = dome_directions(20, 10.0, 55.0);
        let n = geom::normalize([0.2, -0.1, 0.9]).unwrap();
        let px = Px::new(n, 0.7, &dirs);
        let mut s = Scratch::new(padded(dirs.len()));
        for r in [
            solve_ls(&px.view(), None, &mut s),
            solve_robust(&px.view(), None, false, &mut s),
        ] {
            let got = r.normal.unwrap();
            assert!(geom::angle_deg_f32(got, nf(n)) < 1e-3);
            assert!((r.albedo[0] - 0.7).abs() < 1e-4);
        }
    }

    #[test]
    fn robust_ignores_shadows_and_a_specular_spike() {
        let dirs = dome_directions(24, 10.0, 60.0);
        let n = geom::normalize([0.5, 0.1, 0.86]).unwrap();
        let mut px = Px::new(n, 0.5, &dirs);
        px.set(3, 0.0); // cast shadow
        px.set(7, 0.0);
        let spec = px.rgb[0][11] + 0.8;
        px.set(11, spec);
        let mut s = Scratch::new(padded(dirs.len()));
        let ls = solve_ls(&px.view(), None, &mut s).normal.unwrap();
        let rb = solve_robust(&px.view(), None, false, &mut s);
        let e = geom::angle_deg_f32(rb.normal.unwrap(), nf(n));
        assert!(e < 0.01, "robust {e}");
        assert!(rb.iterations > 0);
        assert!(geom::angle_deg_f32(ls, nf(n)) > 1.0);
    }

    #[test]
    fn pseudo_inverse_path_matches_the_normal_equations() {
        let dirs = dome_directions(13, 10.0, 60.0);
        let n = geom::normalize([-0.3, 0.2, 0.9]).unwrap();
        let mut px = Px::new(n, 0.6, &dirs);
        px.set(2, 0.0);
        let pinv = crate::ps::solve::pseudo_inverse(&dirs).unwrap();
        let mut s = Scratch::new(padded(dirs.len()));
        let a = solve_ls(&px.view(), None, &mut s).normal.unwrap();
        let b = solve_ls(&px.view(), Some(pinv.view()), &mut s).normal.unwrap();
        assert!(geom::angle_deg_f32(a, b) < 1e-3);
    }

    #[test]
    fn fewer_than_three_lights_is_refused_not_nan() {
        let dirs = dome_directions(5, 10.0, 60.0);
        let mut px = Px::new([0.0, 0.0, 1.0], 0.5, &dirs);
        px.usable[..3].fill(0.0);
        let mut s = Scratch::new(padded(dirs.len()));
        let r = solve_robust(&px.view(), None, false, &mut s);
        assert!(r.normal.is_none());
        assert_eq!(r.albedo, [0.0; 3]);
        // All-dark pixels are refused by both, never NaN.
        let dark = Px::new([0.0, 0.0, 1.0], 0.0, &dirs);
        assert!(solve_ls(&dark.view(), None, &mut s).normal.is_none());
        assert!(solve_robust(&dark.view(), None, true, &mut s).normal.is_none());
    }
}
