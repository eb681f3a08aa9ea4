//! The inner loops over one pixel's lights. Every slice has the padded length (a multiple
//! of [`LANES`]) and the loops run over whole chunks with one accumulator per lane: f32
//! addition is not associative, so a plain running sum would stop the compiler from
//! vectorising, while lane-wise accumulators vectorise and are summed once at the end.
//! Sums are formed in f32 (at most a few hundred terms of values near 1, so the rounding
//! is far below sensor noise) and the 3x3 system is solved in f64.

use crate::geom::{self, Vec3};
use crate::ps::lights::{Dirs, LANES};

/// BT.601 luma, the DiLiGenT grey definition.
pub const LUMA: [f32; 3] = [0.2989, 0.5870, 0.1140];

type Lane = [f32; LANES];

#[inline]
fn hsum(a: Lane) -> f64 {
    a.iter().map(|&v| f64::from(v)).sum()
}

/// The upper triangle `[xx, xy, xz, yy, yz, zz]` of Σ w·l·lᵀ and the vector Σ w·g·l.
#[inline]
pub fn normal_equations(d: Dirs<'_>, g: &[f32], w: &[f32]) -> ([f64; 6], Vec3) {
    let mut a = [[0.0f32; LANES]; 6];
    let mut b = [[0.0f32; LANES]; 3];
    let it =
        d.x.chunks_exact(LANES)
            .zip(d.y.chunks_exact(LANES))
            .zip(d.z.chunks_exact(LANES))
            .zip(g.chunks_exact(LANES).zip(w.chunks_exact(LANES)));
    for (((x, y), z), (g, w)) in it {
        for l in 0..LANES {
            let (wx, wy, wz) = (w[l] * x[l], w[l] * y[l], w[l] * z[l]);
            a[0][l] += wx * x[l];
            a[1][l] += wx * y[l];
            a[2][l] += wx * z[l];
            a[3][l] += wy * y[l];
            a[4][l] += wy * z[l];
            a[5][l] += wz * z[l];
            b[0][l] += wx * g[l];
            b[1][l] += wy * g[l];
            b[2][l] += wz * g[l];
        }
    }
    (a.map(hsum), b.map(hsum))
}

/// Solve the packed symmetric normal equations; `None` when (nearly) singular.
#[inline]
pub fn solve_packed(a: [f64; 6], b: Vec3) -> Option<Vec3> {
    let m = [[a[0], a[1], a[2]], [a[1], a[3], a[4]], [a[2], a[4], a[5]]];
    geom::solve3(m, b)
}

/// Σ g[j]·p[j] for the three rows of a precomputed pseudo-inverse (LᵀL)⁻¹Lᵀ: the
/// all-lights least-squares solution in three multiply-adds per sample.
#[inline]
pub fn project(p: Dirs<'_>, g: &[f32]) -> Vec3 {
    let mut b = [[0.0f32; LANES]; 3];
    let it =
        p.x.chunks_exact(LANES)
            .zip(p.y.chunks_exact(LANES))
            .zip(p.z.chunks_exact(LANES))
            .zip(g.chunks_exact(LANES));
    for (((x, y), z), g) in it {
        for l in 0..LANES {
            b[0][l] += x[l] * g[l];
            b[1][l] += y[l] * g[l];
            b[2][l] += z[l] * g[l];
        }
    }
    b.map(hsum)
}

/// `out[j] = g[j] - b·l[j]`.
#[inline]
pub fn residuals(d: Dirs<'_>, b: [f32; 3], g: &[f32], out: &mut [f32]) {
    for ((((o, &x), &y), &z), &gv) in out.iter_mut().zip(d.x).zip(d.y).zip(d.z).zip(g) {
        *o = gv - (b[0] * x + b[1] * y + b[2] * z);
    }
}

/// `out[j] = LUMA·(r, g, b)[j]`.
#[inline]
pub fn grey(r: &[f32], g: &[f32], b: &[f32], out: &mut [f32]) {
    for (((o, &rv), &gv), &bv) in out.iter_mut().zip(r).zip(g).zip(b) {
        *o = LUMA[0] * rv + LUMA[1] * gv + LUMA[2] * bv;
    }
}

/// Σ v[j] and Σ w[j]·v[j]² over chunks.
#[inline]
pub fn weighted_sum_sq(v: &[f32], w: &[f32]) -> (f64, f64) {
    let mut s = [0.0f32; LANES];
    let mut q = [0.0f32; LANES];
    for (v, w) in v.chunks_exact(LANES).zip(w.chunks_exact(LANES)) {
        for l in 0..LANES {
            s[l] += w[l];
            q[l] += w[l] * v[l] * v[l];
        }
    }
    (hsum(s), hsum(q))
}

/// Σ w, Σ w·v and Σ w·v² (mean and spread of the weighted samples).
#[inline]
pub fn moments(v: &[f32], w: &[f32]) -> (f64, f64, f64) {
    let mut s0 = [0.0f32; LANES];
    let mut s1 = [0.0f32; LANES];
    let mut s2 = [0.0f32; LANES];
    for (v, w) in v.chunks_exact(LANES).zip(w.chunks_exact(LANES)) {
        for l in 0..LANES {
            s0[l] += w[l];
            s1[l] += w[l] * v[l];
            s2[l] += w[l] * v[l] * v[l];
        }
    }
    (hsum(s0), hsum(s1), hsum(s2))
}

/// Everything the end of a solve needs, in one pass over the lights.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FinishSums {
    /// Σ w·s·c per channel (s = max(0, n·l)).
    pub num: [f64; 3],
    /// Σ w·s².
    pub den: f64,
    /// Σ w and Σ w·(g − b·l)².
    pub wsum: f64,
    pub res2: f64,
    /// Samples with w > 0.5.
    pub inliers: usize,
}

/// Colour-albedo sums for the unit normal `n`, and the weighted residual of the scaled
/// normal `b`, fused so that the samples are read once.
#[inline]
pub fn finish_sums(d: Dirs<'_>, n: [f32; 3], b: [f32; 3], w: &[f32], g: &[f32], rgb: [&[f32]; 3]) -> FinishSums {
    let mut num = [[0.0f32; LANES]; 3];
    let mut den = [0.0f32; LANES];
    let mut ws = [0.0f32; LANES];
    let mut rs = [0.0f32; LANES];
    let mut cnt = [0.0f32; LANES];
    // Re-sliced to one length so that the index checks fold away and the loop vectorises.
    let kp = w.len() / LANES * LANES;
    let (xs, ys, zs, ws_in, gs) = (&d.x[..kp], &d.y[..kp], &d.z[..kp], &w[..kp], &g[..kp]);
    let (rr, gg, bb) = (&rgb[0][..kp], &rgb[1][..kp], &rgb[2][..kp]);
    for c in 0..kp / LANES {
        let o = c * LANES;
        for l in 0..LANES {
            let j = o + l;
            let (x, y, z) = (xs[j], ys[j], zs[j]);
            let s = (n[0] * x + n[1] * y + n[2] * z).max(0.0);
            let r = gs[j] - (b[0] * x + b[1] * y + b[2] * z);
            let wj = ws_in[j];
            let wsj = wj * s;
            num[0][l] += wsj * rr[j];
            num[1][l] += wsj * gg[j];
            num[2][l] += wsj * bb[j];
            den[l] += wsj * s;
            ws[l] += wj;
            rs[l] += wj * r * r;
            cnt[l] += if wj > 0.5 { 1.0 } else { 0.0 };
        }
    }
    FinishSums {
        num: num.map(hsum),
        den: hsum(den),
        wsum: hsum(ws),
        res2: hsum(rs),
        inliers: hsum(cnt) as usize,
    }
}

#[cfg(test)]
mod tests {
    use crate::ps::lights::DirSoa;
    use crate::ps::pixel::kernel::*;

    #[test]
    fn normal_equations_match_a_direct_sum() {
        let dirs: Vec<Vec3> = (0..7)
            .map(|k| geom::normalize([0.1 * k as f64 - 0.3, 0.05 * k as f64, 1.0]).unwrap())
            .collect();
        let soa = DirSoa::new(&dirs);
        let kp = soa.x.len();
        let g: Vec<f32> = (0..kp).map(|j| 0.1 + 0.05 * j as f32).collect();
        let mut w: Vec<f32> = (0..kp).map(|j| 1.0 - 0.1 * j as f32).collect();
        w[7] = 0.0; // the padding lane
        let (a, b) = normal_equations(soa.view(), &g, &w);
        let mut ea = [0.0; 6];
        let mut eb = [0.0; 3];
        for (j, d) in dirs.iter().enumerate() {
            let wj = f64::from(w[j]);
            ea[0] += wj * d[0] * d[0];
            ea[1] += wj * d[0] * d[1];
            ea[5] += wj * d[2] * d[2];
            eb[2] += wj * d[2] * f64::from(g[j]);
        }
        assert!((a[0] - ea[0]).abs() < 1e-5 && (a[1] - ea[1]).abs() < 1e-5);
        assert!((a[5] - ea[5]).abs() < 1e-5 && (b[2] - eb[2]).abs() < 1e-5);
    }
}
