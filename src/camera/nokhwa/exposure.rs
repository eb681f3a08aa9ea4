//! What each platform's exposure control counts in, and the conversions to and from
//! microseconds.

/// What the platform's exposure control counts in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExposureUnits {
    /// V4L2 `EXPOSURE_ABSOLUTE`.
    HundredMicros,
    /// Media Foundation / DirectShow `CameraControl_Exposure`: 2^value seconds.
    Log2Seconds,
    /// AVFoundation through nokhwa: not documented, so not written.
    Unknown,
}

impl ExposureUnits {
    pub const NATIVE: ExposureUnits = if cfg!(target_os = "linux") {
        ExposureUnits::HundredMicros
    } else if cfg!(target_os = "windows") {
        ExposureUnits::Log2Seconds
    } else {
        ExposureUnits::Unknown
    };

    pub fn code(self, exposure_us: u32) -> Option<i64> {
        match self {
            ExposureUnits::HundredMicros => Some(i64::from(exposure_us.div_ceil(100).max(1))),
            ExposureUnits::Log2Seconds => Some((f64::from(exposure_us.max(1)) / 1e6).log2().round() as i64),
            ExposureUnits::Unknown => None,
        }
    }

    pub fn micros(self, code: i64) -> Option<u32> {
        match self {
            ExposureUnits::HundredMicros => u32::try_from(code).ok()?.checked_mul(100),
            ExposureUnits::Log2Seconds => {
                let us = 2f64.powi(i32::try_from(code).ok()?) * 1e6;
                (us >= 1.0 && us <= f64::from(u32::MAX)).then(|| us.round() as u32)
            }
            ExposureUnits::Unknown => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exposure_units_round_trip() {
        let v4l = ExposureUnits::HundredMicros;
        assert_eq!(v4l.code(10_050), Some(101));
        assert_eq!(v4l.micros(101), Some(10_100));
        let msmf = ExposureUnits::Log2Seconds;
        // 10 ms is between 2^-7 s (7.8 ms) and 2^-6 s (15.6 ms); the nearer is -7.
        assert_eq!(msmf.code(10_000), Some(-7));
        assert_eq!(msmf.micros(-7), Some(7_813));
        assert_eq!(msmf.micros(0), Some(1_000_000));
        assert_eq!(ExposureUnits::Unknown.code(1000), None);
    }
}
