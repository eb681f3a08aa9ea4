//! 8-bit code values and fractional encoded values to linear 16-bit samples.

use std::sync::OnceLock;

use super::{Transfer, LINEAR_WHITE_LEVEL};
use crate::colour::srgb_to_linear;

/// Grid points of the sRGB table for fractional code values (YUYV decodes to
/// non-integer R'G'B'); linear interpolation between them stays within 0.002 of a
/// 16-bit step of the exact curve.
const SRGB_SEGMENTS: usize = 4096;

fn srgb_table() -> &'static [f32] {
    static TABLE: OnceLock<Vec<f32>> = OnceLock::new();
    TABLE.get_or_init(|| {
        (0..=SRGB_SEGMENTS)
            .map(|i| srgb_to_linear(i as f32 / SRGB_SEGMENTS as f32))
            .collect()
    })
}

/// An sRGB-encoded value in 0..=1 to a linear 16-bit sample.
pub(super) fn srgb_unit_to_linear16(v: f32) -> u16 {
    let x = v.clamp(0.0, 1.0) * SRGB_SEGMENTS as f32;
    let i = (x as usize).min(SRGB_SEGMENTS - 1);
    let t = x - i as f32;
    let table = srgb_table();
    let linear = table[i] + (table[i + 1] - table[i]) * t;
    linear_unit_to_16(linear)
}

pub(super) fn linear_unit_to_16(v: f32) -> u16 {
    (v.clamp(0.0, 1.0) * f32::from(LINEAR_WHITE_LEVEL)).round() as u16
}

/// 8-bit code value to linear 16-bit sample, for every code. The sRGB table is the
/// one [`image_io`](crate::stack::image_io) uses for 8-bit files, so a frame decoded
/// here and the same frame saved and loaded as an 8-bit sRGB image agree exactly.
pub(super) fn lut8(transfer: Transfer) -> &'static [u16; 256] {
    static SRGB: OnceLock<[u16; 256]> = OnceLock::new();
    static LINEAR: OnceLock<[u16; 256]> = OnceLock::new();
    match transfer {
        Transfer::Srgb => {
            SRGB.get_or_init(|| std::array::from_fn(|code| linear_unit_to_16(srgb_to_linear(code as f32 / 255.0))))
        }
        // 257 maps 0..=255 exactly onto 0..=65535.
        Transfer::Linear => LINEAR.get_or_init(|| std::array::from_fn(|code| code as u16 * 257)),
    }
}

/// The sRGB curve in f64, independent of the tables, for tests to compare against.
#[cfg(test)]
pub(super) fn srgb_reference(v: f64) -> f64 {
    if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn exact_srgb(code: u8) -> f64 {
        srgb_reference(f64::from(code) / 255.0) * 65535.0
    }

    #[test]
    fn srgb_tables_match_the_exact_curve() {
        let lut = lut8(Transfer::Srgb);
        for code in 0..=255u8 {
            let exact = exact_srgb(code);
            let got = f64::from(lut[usize::from(code)]);
            assert!((got - exact).abs() <= 0.51, "code {code}: {got} vs {exact}");
        }
        // The interpolated table for fractional values, off the grid points.
        for k in 0..=1000 {
            let v = k as f64 / 1000.0;
            let got = f64::from(srgb_unit_to_linear16(v as f32));
            let exact = srgb_reference(v) * 65535.0;
            assert!((got - exact).abs() <= 0.6, "{v}: {got} vs {exact}");
        }
        assert_eq!(lut[0], 0);
        assert_eq!(lut[255], 65535);
        // Mid-grey code 128 is about 21.6% of the light, not 50%.
        assert!((lut[128] as f64 / 65535.0 - 0.2158).abs() < 0.001);
    }
}
