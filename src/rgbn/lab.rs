//! Colour conversions: linear sRGB (D65) to CIE XYZ to CIE L*a*b*, and back.
//!
//! Colour distances in the bilateral filters, the segmentation and the k-means palette are
//! taken in L*a*b*, where a Euclidean distance of about 2.3 is one just-noticeable
//! difference, so one σ in "ΔE units" means the same thing for dark and bright albedo.

/// Linear sRGB (0..1, D65 white) to L* (0..100), a*, b*.
pub fn lab_from_linear_rgb(rgb: [f32; 3]) -> [f32; 3] {
    let [r, g, b] = rgb.map(|v| if v.is_finite() { v.max(0.0) } else { 0.0 });
    let x = 0.412_456_4 * r + 0.357_576_1 * g + 0.180_437_5 * b;
    let y = 0.212_672_9 * r + 0.715_152_2 * g + 0.072_175 * b;
    let z = 0.019_333_9 * r + 0.119_192 * g + 0.950_304_1 * b;
    let fx = lab_f(x / 0.950_47);
    let fy = lab_f(y);
    let fz = lab_f(z / 1.088_83);
    [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
}

/// `out[j] = lab_from_linear_rgb(rgb_of(j))` for every `j`, with results identical to
/// the last bit. Every filter's guide, the segmentation and the palette convert millions
/// of pixels; one at a time the branches of `lab_f` and the divisions of the cube root
/// run scalar, while here [`LAB_LANES`] pixels go through each step together in
/// straight-line code that the compiler vectorises. The colours are taken from `rgb_of`
/// as they are needed, so callers need no buffer of them.
pub fn lab_from_linear_rgb_each(out: &mut [[f32; 3]], rgb_of: impl Fn(usize) -> [f32; 3]) {
    let done = out.len() / LAB_LANES * LAB_LANES;
    let mut chunks = out.chunks_exact_mut(LAB_LANES);
    for (c, d) in (&mut chunks).enumerate() {
        let d: &mut [[f32; 3]; LAB_LANES] = d.try_into().expect("a full chunk");
        *d = lab_lanes(&std::array::from_fn(|l| rgb_of(c * LAB_LANES + l)));
    }
    for (j, d) in chunks.into_remainder().iter_mut().enumerate() {
        *d = lab_from_linear_rgb(rgb_of(done + j));
    }
}

/// Pixels per step of [`lab_from_linear_rgb_each`]: two AVX vectors.
pub const LAB_LANES: usize = 16;

/// [`lab_from_linear_rgb`] of `LAB_LANES` pixels, lane by lane in planar arrays: the
/// same operations in the same order, with both sides of `lab_f` computed and one
/// selected.
#[inline]
fn lab_lanes(rgb: &[[f32; 3]; LAB_LANES]) -> [[f32; 3]; LAB_LANES] {
    type Lanes = [f32; LAB_LANES];
    let chan = |c: usize| -> Lanes {
        std::array::from_fn(|l| {
            let v = rgb[l][c];
            if v.is_finite() {
                v.max(0.0)
            } else {
                0.0
            }
        })
    };
    let (r, g, b) = (chan(0), chan(1), chan(2));
    let mix = |k: [f32; 3], scale: f32| -> Lanes {
        std::array::from_fn(|l| (k[0] * r[l] + k[1] * g[l] + k[2] * b[l]) / scale)
    };
    let fx = lab_f_lanes(mix([0.412_456_4, 0.357_576_1, 0.180_437_5], 0.950_47));
    let fy = lab_f_lanes(mix([0.212_672_9, 0.715_152_2, 0.072_175], 1.0));
    let fz = lab_f_lanes(mix([0.019_333_9, 0.119_192, 0.950_304_1], 1.088_83));
    std::array::from_fn(|l| [116.0 * fy[l] - 16.0, 500.0 * (fx[l] - fy[l]), 200.0 * (fy[l] - fz[l])])
}

/// [`lab_f`] lane-wise. The cube root of a lane below the knee is computed and
/// discarded; it is finite there (t ≥ 0), so nothing traps or leaks into the result.
#[inline]
fn lab_f_lanes(t: [f32; LAB_LANES]) -> [f32; LAB_LANES] {
    let mut y: [f32; LAB_LANES] = std::array::from_fn(|l| f32::from_bits(t[l].to_bits() / 3 + 0x2A51_2CE3));
    for _ in 0..2 {
        for l in 0..LAB_LANES {
            let y3 = y[l] * y[l] * y[l];
            y[l] *= (y3 + 2.0 * t[l]) / (2.0 * y3 + t[l]);
        }
    }
    std::array::from_fn(|l| {
        let linear = t[l] / (3.0 * DELTA * DELTA) + 4.0 / 29.0;
        if t[l] > DELTA * DELTA * DELTA {
            y[l]
        } else {
            linear
        }
    })
}

/// L*a*b* back to linear sRGB, clamped to be non-negative (out-of-gamut colours are
/// brought back to the nearest displayable one per channel).
pub fn linear_rgb_from_lab(lab: [f32; 3]) -> [f32; 3] {
    let fy = (lab[0] + 16.0) / 116.0;
    let fx = fy + lab[1] / 500.0;
    let fz = fy - lab[2] / 200.0;
    let x = 0.950_47 * lab_f_inv(fx);
    let y = lab_f_inv(fy);
    let z = 1.088_83 * lab_f_inv(fz);
    let r = 3.240_454_2 * x - 1.537_138_5 * y - 0.498_531_4 * z;
    let g = -0.969_266 * x + 1.876_010_8 * y + 0.041_556 * z;
    let b = 0.055_643_4 * x - 0.204_025_9 * y + 1.057_225_2 * z;
    [r.max(0.0), g.max(0.0), b.max(0.0)]
}

const DELTA: f32 = 6.0 / 29.0;

fn lab_f(t: f32) -> f32 {
    if t > DELTA * DELTA * DELTA {
        cbrt_positive(t)
    } else {
        t / (3.0 * DELTA * DELTA) + 4.0 / 29.0
    }
}

/// Cube root of a positive finite `t`: an exponent-bits first guess (within 4%) and two
/// Halley steps (cubic convergence: 4% → 10⁻⁵ → f32 rounding). Every filter and the
/// segmentation convert millions of pixels to L*a*b*, and libm's `cbrtf` was the largest
/// part of building a guide.
#[inline]
fn cbrt_positive(t: f32) -> f32 {
    let mut y = f32::from_bits(t.to_bits() / 3 + 0x2A51_2CE3);
    for _ in 0..2 {
        let y3 = y * y * y;
        y *= (y3 + 2.0 * t) / (2.0 * y3 + t);
    }
    y
}

fn lab_f_inv(t: f32) -> f32 {
    if t > DELTA {
        t * t * t
    } else {
        3.0 * DELTA * DELTA * (t - 4.0 / 29.0)
    }
}

/// Relative luminance (Y) of linear sRGB.
pub fn luminance(rgb: [f32; 3]) -> f32 {
    0.212_672_9 * rgb[0] + 0.715_152_2 * rgb[1] + 0.072_175 * rgb[2]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn white_and_black_have_known_lab() {
        let w = lab_from_linear_rgb([1.0, 1.0, 1.0]);
        assert!(
            (w[0] - 100.0).abs() < 0.05 && w[1].abs() < 0.05 && w[2].abs() < 0.05,
            "{w:?}"
        );
        let k = lab_from_linear_rgb([0.0, 0.0, 0.0]);
        assert!(k[0].abs() < 1e-4);
        // Middle grey (18% reflectance) is L* ≈ 49.5.
        assert!((lab_from_linear_rgb([0.18; 3])[0] - 49.5).abs() < 0.3);
    }

    #[test]
    fn fast_cube_root_is_exact_to_f32_rounding() {
        let mut t = DELTA * DELTA * DELTA;
        while t < 64.0 {
            let (got, want) = (cbrt_positive(t), f64::from(t).cbrt());
            assert!((f64::from(got) - want).abs() <= 3e-7 * want, "{t}: {got} vs {want}");
            t *= 1.0007;
        }
    }

    /// The batch conversion is the one-pixel conversion, bit for bit, on both sides of
    /// the knee, at zero, out of range and on non-finite input, in full chunks and in
    /// the remainder.
    #[test]
    fn batch_matches_one_pixel_bit_for_bit() {
        let mut rgb: Vec<[f32; 3]> = (0..4099)
            .map(|i| {
                let f = i as f32;
                [(f * 0.37).sin().abs() * 1.3, (f * 0.011).fract(), (f * 1e-4).powi(3)]
            })
            .collect();
        rgb[5] = [f32::NAN, f32::INFINITY, -1.0];
        rgb[17] = [0.0; 3];
        rgb[4098] = [DELTA * DELTA * DELTA; 3];
        let mut out = vec![[0.0f32; 3]; rgb.len()];
        lab_from_linear_rgb_each(&mut out, |i| rgb[i]);
        for (i, (&c, &got)) in rgb.iter().zip(&out).enumerate() {
            let want = lab_from_linear_rgb(c);
            assert_eq!(got.map(f32::to_bits), want.map(f32::to_bits), "pixel {i}: {c:?}");
        }
    }

    #[test]
    fn round_trip_is_exact_in_gamut() {
        for rgb in [
            [0.2, 0.5, 0.9],
            [0.9, 0.1, 0.05],
            [0.001, 0.002, 0.003],
            [0.5, 0.5, 0.5],
        ] {
            let back = linear_rgb_from_lab(lab_from_linear_rgb(rgb));
            for c in 0..3 {
                assert!((back[c] - rgb[c]).abs() < 1e-4, "{rgb:?} -> {back:?}");
            }
        }
    }
}
