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
