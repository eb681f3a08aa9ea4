//! The sRGB transfer curves (IEC 61966-2-1): 8-bit and unit code values to linear light
//! and back. Everything inside the station is linear; these are the only two doors.

/// sRGB code (0..1) to linear (0..1).
pub fn srgb_to_linear(v: f32) -> f32 {
    if v <= 0.040_45 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear value in 0..1 to an 8-bit sRGB code (non-finite values are black).
pub fn srgb_u8(linear: f32) -> u8 {
    let v = if linear.is_finite() {
        linear.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let s = if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0 + 0.5) as u8
}

#[cfg(test)]
mod tests {
    use super::{srgb_to_linear, srgb_u8};

    #[test]
    fn srgb_decoding_is_monotone_and_exact_at_ends() {
        assert_eq!(srgb_to_linear(0.0), 0.0);
        assert!((srgb_to_linear(1.0) - 1.0).abs() < 1e-6);
        assert!((srgb_to_linear(0.5) - 0.214).abs() < 1e-3);
        let mut last = -1.0;
        for code in 0..=255u16 {
            let v = srgb_to_linear(f32::from(code) / 255.0);
            assert!(v > last, "code {code}");
            last = v;
        }
    }

    #[test]
    fn encoding_inverts_decoding_for_every_code() {
        for code in 0..=255u8 {
            assert_eq!(srgb_u8(srgb_to_linear(f32::from(code) / 255.0)), code);
        }
        assert_eq!(srgb_u8(f32::NAN), 0);
        assert_eq!(srgb_u8(2.0), 255);
        assert_eq!(srgb_u8(-1.0), 0);
    }
}
