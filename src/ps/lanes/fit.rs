//! The per-lane 3x3 solves and unit normals between the lane-wise passes. They work in
//! f32 lanes; the scaled normals they hand on are kept in f64
//! lanes ([`D`]), where the IRLS measures how far they move.
//!
//! Each step is a fixed loop over the [`L`] lanes with no branch and no `Option` (and `&`,
//! not `&&`, between conditions), so the compiler turns it into vector instructions. Written per lane with `Option`s, this
//! work between the passes cost about as much as the passes over the lights themselves:
//! eight scalar square roots and divisions per block and per round, and a branch per
//! lane. The arithmetic is that of [`crate::geom::solve3`] and
//! [`crate::geom::normalize`], lane by lane.

use crate::ps::lanes::{L, V, Z};

/// Eight f64 lanes.
pub type D = [f64; L];
pub const DZ: D = [0.0; L];

/// A scaled normal per lane, and whether the lane has one.
#[derive(Debug, Clone, Copy)]
pub struct Fit {
    pub b: [D; 3],
    pub ok: [bool; L],
}

impl Fit {
    /// Every lane from f32 lanes (e.g. the projection of the gather), all valid.
    #[inline(always)]
    pub fn from_f32(v: &[V; 3]) -> Self {
        let mut b = [DZ; 3];
        for a in 0..3 {
            for l in 0..L {
                b[a][l] = f64::from(v[a][l]);
            }
        }
        Self { b, ok: [true; L] }
    }

    /// The scaled normals as f32 lanes.
    #[inline(always)]
    pub fn to_f32(self) -> [V; 3] {
        let mut v = [Z; 3];
        for a in 0..3 {
            for l in 0..L {
                v[a][l] = self.b[a][l] as f32;
            }
        }
        v
    }

    /// Unit normal (f32) and albedo |b| per lane; lanes without a normal get zero.
    /// In f32 lanes (the normal is f32, and `b` came from an f32 solve): in f64 the square
    /// roots and divisions took two vectors each, and the conversions as many again.
    #[inline(always)]
    pub fn unit(&self) -> Unit {
        let b = self.to_f32();
        let mut n = [Z; 3];
        let mut r32 = Z;
        let mut ok = [false; L];
        for l in 0..L {
            let (x, y, z) = (b[0][l], b[1][l], b[2][l]);
            let r = (x * x + y * y + z * z).sqrt();
            let good = self.ok[l] & r.is_finite() & (r > 1e-12);
            let s = if good { 1.0 / r } else { 0.0 };
            n[0][l] = x * s;
            n[1][l] = y * s;
            n[2][l] = z * s;
            r32[l] = if good { r } else { 0.0 };
            ok[l] = good;
        }
        let mut rho = DZ;
        for l in 0..L {
            rho[l] = f64::from(r32[l]);
        }
        Unit { n, rho, ok }
    }
}

/// `dst` takes `src`'s lanes where `take` is set. A select on the bits: written as a
/// store under `if` (or as `if` between the two), it became a choice of address and a
/// scalar load per lane.
#[inline(always)]
pub fn take_lanes(dst: &mut [D; 3], src: &[D; 3], take: &[bool; L]) {
    let mut mask = [0u64; L];
    for l in 0..L {
        mask[l] = u64::from(take[l]).wrapping_neg();
    }
    for a in 0..3 {
        for l in 0..L {
            let (new, old) = (src[a][l].to_bits(), dst[a][l].to_bits());
            dst[a][l] = f64::from_bits((new & mask[l]) | (old & !mask[l]));
        }
    }
}

/// Unit normals and albedos of a [`Fit`].
#[derive(Debug, Clone, Copy)]
pub struct Unit {
    pub n: [V; 3],
    pub rho: D,
    pub ok: [bool; L],
}

impl Unit {
    /// Lane `l`'s unit normal.
    #[inline(always)]
    pub fn lane(&self, l: usize) -> [f32; 3] {
        [self.n[0][l], self.n[1][l], self.n[2][l]]
    }

    /// The albedos as f32 lanes.
    #[inline(always)]
    pub fn rho_f32(&self) -> V {
        let mut v = Z;
        for l in 0..L {
            v[l] = self.rho[l] as f32;
        }
        v
    }
}

/// Every lane's solve of the packed symmetric normal equations `a` (xx, xy, xz, yy, yz,
/// zz) against `b`, with [`crate::geom::solve3`]'s singularity test.
///
/// In f32 lanes, eight to a vector, not in f64 (four): the sums are f32 already, and the
/// normal equations of a light set that spans its directions are well conditioned, so
/// f32 cofactors add an error of the order of the sums' own rounding. In f64 the solve
/// and its conversions were 7% of robust's instructions. The determinant's test is
/// relative to the size of the matrix (as `solve3`'s), at 1e-9 of it: below that, the
/// lights hardly leave a plane, and the f32 cofactors have no digits left.
#[inline(always)]
pub fn solve(a: &[V; 6], b: &[V; 3]) -> Fit {
    solve_with_spread(a, b).0
}

/// [`solve`], and [`crate::geom::off_plane`] of `a` lane by lane from the same cofactors.
/// In f32 its error is their rounding, a few 1e-7, far below the thresholds it is
/// compared with.
#[inline(always)]
pub fn solve_with_spread(a: &[V; 6], b: &[V; 3]) -> (Fit, V) {
    let [xx, xy, xz, yy, yz, zz] = a;
    let [bx, by, bz] = b;
    let mut x = [Z; 3];
    let mut ok = [false; L];
    let mut spread = Z;
    for l in 0..L {
        // Cofactors of the symmetric matrix.
        let c0 = yy[l] * zz[l] - yz[l] * yz[l];
        let c1 = xz[l] * yz[l] - xy[l] * zz[l];
        let c2 = xy[l] * yz[l] - xz[l] * yy[l];
        let c3 = xx[l] * zz[l] - xz[l] * xz[l];
        let c4 = xz[l] * xy[l] - xx[l] * yz[l];
        let c5 = xx[l] * yy[l] - xy[l] * xy[l];
        let det = xx[l] * c0 + xy[l] * c1 + xz[l] * c2;
        let s = xx[l].abs() + yy[l].abs() + zz[l].abs();
        let good = det.is_finite() & (det.abs() > 1e-9 * (s * s * s).max(f32::MIN_POSITIVE));
        let id = if good { 1.0 / det } else { 0.0 };
        x[0][l] = (c0 * bx[l] + c1 * by[l] + c2 * bz[l]) * id;
        x[1][l] = (c1 * bx[l] + c3 * by[l] + c4 * bz[l]) * id;
        x[2][l] = (c2 * bx[l] + c4 * by[l] + c5 * bz[l]) * id;
        ok[l] = good;
        let scale = s * (c0 + c3 + c5);
        let r = det / scale;
        spread[l] = if scale > 0.0 && r.is_finite() { r.max(0.0) } else { 0.0 };
    }
    let mut out = Fit::from_f32(&x);
    out.ok = ok;
    (out, spread)
}

#[cfg(test)]
mod tests {
    use crate::geom;
    use crate::ps::lanes::fit::*;

    /// The lane-wise solve and unit normal agree with `geom::solve3` / `normalize` to
    /// f32 precision, singular lanes included.
    #[test]
    fn lanes_match_geom() {
        let mats: [[[f64; 3]; 3]; L] = std::array::from_fn(|l| {
            let t = l as f64;
            if l == 3 {
                [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [3.0, 6.0, 9.0]]
            } else if l == 5 {
                [[0.0; 3]; 3]
            } else {
                [
                    [4.0 + t, 1.0, 0.5 - 0.1 * t],
                    [1.0, 3.0 + 0.5 * t, 0.2],
                    [0.5 - 0.1 * t, 0.2, 2.0 + t],
                ]
            }
        });
        let rhs: [[f64; 3]; L] = std::array::from_fn(|l| [1.0 + l as f64, -2.0, 0.5]);
        let a: [V; 6] = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
            .map(|(i, j)| std::array::from_fn(|l| mats[l][i][j] as f32));
        let b: [V; 3] = [0, 1, 2].map(|i| std::array::from_fn(|l| rhs[l][i] as f32));
        let (fit, spread) = solve_with_spread(&a, &b);
        for l in 0..L {
            let packed: [f64; 6] = std::array::from_fn(|k| f64::from(a[k][l]));
            let want = geom::off_plane(packed);
            assert!(
                (f64::from(spread[l]) - want).abs() < 1e-6,
                "lane {l}: {} vs {want}",
                spread[l]
            );
        }
        let unit = fit.unit();
        for l in 0..L {
            let m = mats[l].map(|r| r.map(|v| f64::from(v as f32)));
            let want = geom::solve3(m, rhs[l].map(|v| f64::from(v as f32)));
            assert_eq!(fit.ok[l], want.is_some(), "lane {l}");
            let Some(w) = want else {
                assert!(!unit.ok[l]);
                continue;
            };
            // The solve is in f32: a few units of its rounding, on matrices with
            // condition numbers from 1.8 to 3.2.
            let size = geom::norm(w);
            for i in 0..3 {
                assert!(
                    (fit.b[i][l] - w[i]).abs() <= 1e-6 * size,
                    "lane {l}: {} vs {}",
                    fit.b[i][l],
                    w[i]
                );
            }
            let n = geom::normalize(w).unwrap();
            assert!(unit.ok[l]);
            assert!((unit.rho[l] - size).abs() <= 1e-6 * size);
            for i in 0..3 {
                assert!((f64::from(unit.n[i][l]) - n[i]).abs() < 2e-6);
            }
        }
    }
}
