//! Locking a camera's automatic loops and reading back what the driver really set.
//!
//! Photometric stereo compares the brightness of one pixel across lights. Any loop
//! the camera runs on its own between frames (auto exposure, auto gain, auto white
//! balance, autofocus) changes that brightness or the geometry, and the solver
//! would read the change as shape. So every such loop the camera offers must be
//! switched off, and a camera that refuses is refused in turn. Drivers also clamp or
//! round what they are given, so every value is read back after writing it and the
//! read-back, not the request, is what the manifest records.
//!
//! The device sits behind [`ControlIo`], which lets the tests play drivers that
//! clamp, round, ignore writes or insist on ordering.

use std::io;

use v4l::v4l_sys::{
    v4l2_exposure_auto_type_V4L2_EXPOSURE_MANUAL as EXPOSURE_MANUAL, V4L2_CID_ANALOGUE_GAIN, V4L2_CID_AUTOGAIN,
    V4L2_CID_AUTO_WHITE_BALANCE, V4L2_CID_EXPOSURE_ABSOLUTE, V4L2_CID_EXPOSURE_AUTO, V4L2_CID_EXPOSURE_AUTO_PRIORITY,
    V4L2_CID_FOCUS_ABSOLUTE, V4L2_CID_FOCUS_AUTO, V4L2_CID_GAIN, V4L2_CID_WHITE_BALANCE_TEMPERATURE,
};

use crate::error::DeviceErrorKind;
use crate::{Error, Result};

/// `V4L2_CID_EXPOSURE_ABSOLUTE` counts in units of 100 µs.
pub const EXPOSURE_UNIT_US: u32 = 100;

/// What the driver says about one control.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ControlRange {
    pub id: u32,
    pub name: String,
    pub minimum: i64,
    pub maximum: i64,
    pub step: u64,
    pub default: i64,
    /// Menu indices the driver offers, for menu controls.
    pub menu: Option<Vec<u32>>,
    /// The control exists but cannot be used at all (`V4L2_CTRL_FLAG_DISABLED`).
    pub disabled: bool,
    /// Writes are refused (`V4L2_CTRL_FLAG_READ_ONLY`).
    pub read_only: bool,
}

impl ControlRange {
    /// `value` moved into the range and onto the driver's step grid.
    pub fn snap(&self, value: i64) -> i64 {
        let clamped = value.clamp(self.minimum, self.maximum.max(self.minimum));
        let step = i64::try_from(self.step.max(1)).unwrap_or(1);
        let steps = (clamped - self.minimum + step / 2) / step;
        (self.minimum + steps * step).min(self.maximum.max(self.minimum))
    }
}

/// The few operations locking needs from a device.
pub trait ControlIo {
    fn range(&self, id: u32) -> Option<&ControlRange>;
    fn get(&self, id: u32) -> io::Result<i64>;
    fn set(&mut self, id: u32, value: i64) -> io::Result<()>;
}

/// What the caller wants fixed. `None` keeps the camera's current value (still
/// with its automatic loop off, and still read back).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ManualRequest {
    pub exposure_us: Option<u32>,
    pub gain: Option<i64>,
    pub white_balance_k: Option<i64>,
    pub focus: Option<i64>,
}

/// Control values as read back from the driver after locking; `None` means the
/// camera has no such control. This is what the session manifest records.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ControlReadback {
    /// `V4L2_CID_EXPOSURE_AUTO` menu index (1 = manual).
    pub auto_exposure_mode: Option<i64>,
    pub exposure_us: Option<u32>,
    pub exposure_auto_priority: Option<bool>,
    pub autogain: Option<bool>,
    pub gain: Option<i64>,
    pub analogue_gain: Option<i64>,
    pub auto_white_balance: Option<bool>,
    pub white_balance_temperature_k: Option<i64>,
    pub autofocus: Option<bool>,
    pub focus: Option<i64>,
    /// Things an operator should know: requests clamped, controls missing.
    pub notes: Vec<String>,
}

/// Switch every automatic loop off, then write the requested values, in the order
/// drivers need: a manual value is only writable once its automatic loop is off.
pub fn lock_manual(io: &mut dyn ControlIo, request: &ManualRequest) -> Result<ControlReadback> {
    let mut out = ControlReadback {
        auto_exposure_mode: force(io, V4L2_CID_EXPOSURE_AUTO, i64::from(EXPOSURE_MANUAL), "auto exposure")?,
        autogain: force(io, V4L2_CID_AUTOGAIN, 0, "auto gain")?.map(|v| v != 0),
        auto_white_balance: force(io, V4L2_CID_AUTO_WHITE_BALANCE, 0, "auto white balance")?.map(|v| v != 0),
        autofocus: force(io, V4L2_CID_FOCUS_AUTO, 0, "autofocus")?.map(|v| v != 0),
        ..ControlReadback::default()
    };
    // With auto priority on, a UVC camera may stretch the frame interval on its own;
    // harmless once exposure is manual, so a refusal is only noted.
    if usable(io, V4L2_CID_EXPOSURE_AUTO_PRIORITY) {
        if let Err(e) = io.set(V4L2_CID_EXPOSURE_AUTO_PRIORITY, 0) {
            out.notes
                .push(format!("could not turn exposure auto priority off: {e}"));
        }
        out.exposure_auto_priority = io.get(V4L2_CID_EXPOSURE_AUTO_PRIORITY).ok().map(|v| v != 0);
    }

    out.exposure_us = match request.exposure_us {
        Some(us) => Some(set_exposure(io, us, &mut out.notes)?),
        None => read_exposure(io)?,
    };
    if io.range(V4L2_CID_EXPOSURE_ABSOLUTE).is_none() {
        out.notes
            .push("the camera has no absolute exposure control: exposure is whatever it was left at".into());
    }
    let gain_id = if io.range(V4L2_CID_GAIN).is_some() {
        V4L2_CID_GAIN
    } else {
        V4L2_CID_ANALOGUE_GAIN
    };
    let gain = write_and_read(io, gain_id, request.gain, "gain", &mut out.notes)?;
    if gain_id == V4L2_CID_GAIN {
        out.gain = gain;
        out.analogue_gain = write_and_read(io, V4L2_CID_ANALOGUE_GAIN, None, "analogue gain", &mut out.notes)?;
    } else {
        out.analogue_gain = gain;
    }
    out.white_balance_temperature_k = write_and_read(
        io,
        V4L2_CID_WHITE_BALANCE_TEMPERATURE,
        request.white_balance_k,
        "white balance temperature",
        &mut out.notes,
    )?;
    out.focus = write_and_read(io, V4L2_CID_FOCUS_ABSOLUTE, request.focus, "focus", &mut out.notes)?;
    Ok(out)
}

/// Write an exposure in µs and return the exposure the driver really chose.
pub fn set_exposure(io: &mut dyn ControlIo, exposure_us: u32, notes: &mut Vec<String>) -> Result<u32> {
    let Some(range) = io.range(V4L2_CID_EXPOSURE_ABSOLUTE).filter(|r| !r.disabled).cloned() else {
        return Err(Error::device(
            DeviceErrorKind::Refused,
            format!("cannot set the exposure to {exposure_us} µs: the camera has no absolute exposure control"),
        ));
    };
    let wanted = i64::from(exposure_us.div_ceil(EXPOSURE_UNIT_US).max(1));
    let code = range.snap(wanted);
    if code != wanted {
        notes.push(format!(
            "exposure {exposure_us} µs is outside the camera's {}..={} µs in steps of {} µs; asked for {} µs",
            range.minimum * i64::from(EXPOSURE_UNIT_US),
            range.maximum * i64::from(EXPOSURE_UNIT_US),
            range.step.max(1) * u64::from(EXPOSURE_UNIT_US),
            code * i64::from(EXPOSURE_UNIT_US)
        ));
    }
    io.set(V4L2_CID_EXPOSURE_ABSOLUTE, code)
        .map_err(|e| refused("set the exposure", &e))?;
    let got = io
        .get(V4L2_CID_EXPOSURE_ABSOLUTE)
        .map_err(|e| refused("read the exposure back", &e))?;
    exposure_code_to_us(got)
}

fn read_exposure(io: &dyn ControlIo) -> Result<Option<u32>> {
    if !usable(io, V4L2_CID_EXPOSURE_ABSOLUTE) {
        return Ok(None);
    }
    let code = io
        .get(V4L2_CID_EXPOSURE_ABSOLUTE)
        .map_err(|e| refused("read the exposure", &e))?;
    exposure_code_to_us(code).map(Some)
}

fn exposure_code_to_us(code: i64) -> Result<u32> {
    u32::try_from(code)
        .ok()
        .and_then(|c| c.checked_mul(EXPOSURE_UNIT_US))
        .ok_or_else(|| {
            Error::device(
                DeviceErrorKind::Protocol,
                format!("the driver reports an impossible exposure code {code}"),
            )
        })
}

fn usable(io: &dyn ControlIo, id: u32) -> bool {
    io.range(id).is_some_and(|r| !r.disabled)
}

/// Set an automatic-loop control to `value` and insist it reads back so. `None`
/// when the camera has no such control.
fn force(io: &mut dyn ControlIo, id: u32, value: i64, what: &str) -> Result<Option<i64>> {
    let Some(range) = io.range(id).filter(|r| !r.disabled).cloned() else {
        return Ok(None);
    };
    if let Some(menu) = &range.menu {
        if !menu.iter().any(|&m| i64::from(m) == value) {
            return Err(Error::device(
                DeviceErrorKind::Refused,
                format!("{what} cannot be switched to manual: the camera offers only modes {menu:?}"),
            ));
        }
    }
    let current = io.get(id).map_err(|e| refused(&format!("read {what}"), &e))?;
    if current != value {
        if range.read_only {
            return Err(Error::device(
                DeviceErrorKind::Refused,
                format!("{what} is on and the camera does not allow turning it off"),
            ));
        }
        io.set(id, value)
            .map_err(|e| refused(&format!("turn {what} off"), &e))?;
    }
    let read_back = io.get(id).map_err(|e| refused(&format!("read {what} back"), &e))?;
    if read_back != value {
        return Err(Error::device(
            DeviceErrorKind::Refused,
            format!("{what} is still {read_back} after setting it to {value}: the camera ignores the request"),
        ));
    }
    Ok(Some(read_back))
}

/// Write `value` (snapped to the range) when given, then read the control back.
fn write_and_read(
    io: &mut dyn ControlIo,
    id: u32,
    value: Option<i64>,
    what: &str,
    notes: &mut Vec<String>,
) -> Result<Option<i64>> {
    let Some(range) = io.range(id).filter(|r| !r.disabled).cloned() else {
        if value.is_some() {
            notes.push(format!(
                "the camera has no {what} control; the requested value was not applied"
            ));
        }
        return Ok(None);
    };
    if let Some(wanted) = value {
        let code = range.snap(wanted);
        if code != wanted {
            notes.push(format!(
                "{what} {wanted} is outside {}..={} step {}; asked for {code}",
                range.minimum, range.maximum, range.step
            ));
        }
        io.set(id, code).map_err(|e| refused(&format!("set {what}"), &e))?;
    }
    let got = io.get(id).map_err(|e| refused(&format!("read {what}"), &e))?;
    if let Some(wanted) = value {
        let code = range.snap(wanted);
        if got != code {
            notes.push(format!("{what}: asked for {code}, the driver chose {got}"));
        }
    }
    Ok(Some(got))
}

fn refused(what: &str, err: &io::Error) -> Error {
    Error::device(super::errors::kind_of(err), format!("cannot {what}: {err}"))
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;

    /// A driver double: holds values, clamps like a driver, and refuses manual
    /// writes while the matching automatic loop is on (as uvcvideo does with EACCES
    /// on inactive controls).
    #[derive(Default)]
    struct FakeDriver {
        ranges: BTreeMap<u32, ControlRange>,
        values: BTreeMap<u32, i64>,
        /// Writes to these are accepted but have no effect.
        ignored: Vec<u32>,
        /// Every successful write, in order.
        writes: Vec<(u32, i64)>,
    }

    impl FakeDriver {
        fn with(mut self, id: u32, min: i64, max: i64, step: u64, value: i64) -> Self {
            self.ranges.insert(
                id,
                ControlRange {
                    id,
                    name: format!("ctrl {id}"),
                    minimum: min,
                    maximum: max,
                    step,
                    default: value,
                    menu: None,
                    disabled: false,
                    read_only: false,
                },
            );
            self.values.insert(id, value);
            self
        }

        fn menu(mut self, id: u32, items: &[u32], value: i64) -> Self {
            self = self.with(id, 0, 3, 1, value);
            self.ranges.get_mut(&id).unwrap().menu = Some(items.to_vec());
            self
        }

        /// A typical UVC webcam: aperture-priority AE, AWB, autofocus all on.
        fn webcam() -> Self {
            FakeDriver::default()
                .menu(V4L2_CID_EXPOSURE_AUTO, &[1, 3], 3)
                .with(V4L2_CID_EXPOSURE_ABSOLUTE, 3, 2047, 1, 156)
                .with(V4L2_CID_EXPOSURE_AUTO_PRIORITY, 0, 1, 1, 1)
                .with(V4L2_CID_GAIN, 0, 255, 1, 64)
                .with(V4L2_CID_AUTO_WHITE_BALANCE, 0, 1, 1, 1)
                .with(V4L2_CID_WHITE_BALANCE_TEMPERATURE, 2000, 6500, 10, 4000)
                .with(V4L2_CID_FOCUS_AUTO, 0, 1, 1, 1)
                .with(V4L2_CID_FOCUS_ABSOLUTE, 0, 250, 5, 0)
        }

        fn inactive(&self, id: u32) -> bool {
            let on = |auto: u32, manual_value: i64| self.values.get(&auto).is_some_and(|&v| v != manual_value);
            match id {
                V4L2_CID_EXPOSURE_ABSOLUTE => on(V4L2_CID_EXPOSURE_AUTO, 1),
                V4L2_CID_WHITE_BALANCE_TEMPERATURE => on(V4L2_CID_AUTO_WHITE_BALANCE, 0),
                V4L2_CID_FOCUS_ABSOLUTE => on(V4L2_CID_FOCUS_AUTO, 0),
                V4L2_CID_GAIN => on(V4L2_CID_AUTOGAIN, 0),
                _ => false,
            }
        }
    }

    impl ControlIo for FakeDriver {
        fn range(&self, id: u32) -> Option<&ControlRange> {
            self.ranges.get(&id)
        }

        fn get(&self, id: u32) -> io::Result<i64> {
            self.values
                .get(&id)
                .copied()
                .ok_or_else(|| io::Error::from_raw_os_error(nix::errno::Errno::EINVAL as i32))
        }

        fn set(&mut self, id: u32, value: i64) -> io::Result<()> {
            if self.inactive(id) {
                return Err(io::Error::from_raw_os_error(nix::errno::Errno::EACCES as i32));
            }
            let range = self.ranges[&id].clone();
            if !self.ignored.contains(&id) {
                self.values.insert(id, range.snap(value));
            }
            self.writes.push((id, value));
            Ok(())
        }
    }

    #[test]
    fn snap_clamps_and_rounds_to_the_step_grid() {
        let r = FakeDriver::default().with(1, 10, 100, 5, 10).ranges[&1].clone();
        assert_eq!(r.snap(0), 10);
        assert_eq!(r.snap(1000), 100);
        assert_eq!(r.snap(22), 20);
        assert_eq!(r.snap(23), 25);
        let odd = FakeDriver::default().with(1, 3, 2047, 1, 3).ranges[&1].clone();
        assert_eq!(odd.snap(100), 100);
    }

    #[test]
    fn a_webcam_is_locked_in_order_and_read_back() {
        let mut dev = FakeDriver::webcam();
        let request = ManualRequest {
            exposure_us: Some(20_000),
            gain: Some(300),
            white_balance_k: Some(5003),
            focus: Some(42),
        };
        let got = lock_manual(&mut dev, &request).unwrap();
        assert_eq!(got.auto_exposure_mode, Some(1));
        assert_eq!(got.exposure_us, Some(20_000));
        assert_eq!(got.exposure_auto_priority, Some(false));
        assert_eq!(got.auto_white_balance, Some(false));
        assert_eq!(got.autofocus, Some(false));
        assert_eq!(got.autogain, None, "this camera has no auto gain control");
        // Clamped and rounded by the driver, and the read-back says so.
        assert_eq!(got.gain, Some(255));
        assert_eq!(got.white_balance_temperature_k, Some(5000));
        assert_eq!(got.focus, Some(40));
        assert!(got.notes.iter().any(|n| n.contains("gain 300")), "{:?}", got.notes);
        // Each automatic loop went off before its manual value was written.
        let pos = |id: u32| dev.writes.iter().position(|w| w.0 == id).unwrap();
        assert!(pos(V4L2_CID_EXPOSURE_AUTO) < pos(V4L2_CID_EXPOSURE_ABSOLUTE));
        assert!(pos(V4L2_CID_AUTO_WHITE_BALANCE) < pos(V4L2_CID_WHITE_BALANCE_TEMPERATURE));
        assert!(pos(V4L2_CID_FOCUS_AUTO) < pos(V4L2_CID_FOCUS_ABSOLUTE));
    }

    #[test]
    fn exposure_is_rounded_up_to_the_100_us_unit_and_clamped() {
        let mut dev = FakeDriver::webcam();
        lock_manual(&mut dev, &ManualRequest::default()).unwrap();
        let mut notes = Vec::new();
        assert_eq!(set_exposure(&mut dev, 1_234, &mut notes).unwrap(), 1_300);
        assert!(notes.is_empty(), "{notes:?}");
        assert_eq!(set_exposure(&mut dev, 10, &mut notes).unwrap(), 300);
        assert_eq!(set_exposure(&mut dev, 1_000_000, &mut notes).unwrap(), 204_700);
        assert_eq!(notes.len(), 2, "{notes:?}");
    }

    #[test]
    fn without_a_request_the_current_values_are_recorded() {
        let mut dev = FakeDriver::webcam();
        let got = lock_manual(&mut dev, &ManualRequest::default()).unwrap();
        assert_eq!(got.exposure_us, Some(15_600));
        assert_eq!(got.gain, Some(64));
        assert_eq!(got.white_balance_temperature_k, Some(4000));
        assert!(dev.writes.iter().all(|w| w.0 != V4L2_CID_GAIN));
    }

    #[test]
    fn a_camera_that_ignores_manual_mode_is_refused() {
        let mut dev = FakeDriver::webcam();
        dev.ignored.push(V4L2_CID_AUTO_WHITE_BALANCE);
        let err = lock_manual(&mut dev, &ManualRequest::default()).unwrap_err();
        assert_eq!(err.device_kind(), Some(DeviceErrorKind::Refused));
        assert!(err.to_string().contains("auto white balance is still 1"), "{err}");
    }

    #[test]
    fn an_auto_exposure_menu_without_manual_is_refused() {
        let mut dev = FakeDriver::default().menu(V4L2_CID_EXPOSURE_AUTO, &[0, 3], 0);
        let err = lock_manual(&mut dev, &ManualRequest::default()).unwrap_err();
        assert!(err.to_string().contains("offers only modes [0, 3]"), "{err}");
    }

    #[test]
    fn a_read_only_auto_loop_that_is_on_is_refused_but_one_already_off_is_fine() {
        let mut dev = FakeDriver::default().with(V4L2_CID_AUTOGAIN, 0, 1, 1, 1);
        dev.ranges.get_mut(&V4L2_CID_AUTOGAIN).unwrap().read_only = true;
        let err = lock_manual(&mut dev, &ManualRequest::default()).unwrap_err();
        assert!(err.to_string().contains("does not allow"), "{err}");
        dev.values.insert(V4L2_CID_AUTOGAIN, 0);
        assert_eq!(
            lock_manual(&mut dev, &ManualRequest::default()).unwrap().autogain,
            Some(false)
        );
    }

    #[test]
    fn missing_controls_are_noted_not_fatal_unless_exposure_is_requested() {
        let mut dev = FakeDriver::default();
        let got = lock_manual(
            &mut dev,
            &ManualRequest {
                gain: Some(3),
                ..ManualRequest::default()
            },
        )
        .unwrap();
        assert_eq!(
            got,
            ControlReadback {
                notes: got.notes.clone(),
                ..ControlReadback::default()
            }
        );
        assert!(
            got.notes.iter().any(|n| n.contains("no gain control")),
            "{:?}",
            got.notes
        );
        assert!(
            got.notes.iter().any(|n| n.contains("no absolute exposure")),
            "{:?}",
            got.notes
        );

        let err = lock_manual(
            &mut dev,
            &ManualRequest {
                exposure_us: Some(1000),
                ..ManualRequest::default()
            },
        )
        .unwrap_err();
        assert_eq!(err.device_kind(), Some(DeviceErrorKind::Refused));
    }

    #[test]
    fn analogue_gain_stands_in_when_there_is_no_gain_control() {
        let mut dev = FakeDriver::default().with(V4L2_CID_ANALOGUE_GAIN, 0, 16, 1, 1);
        let got = lock_manual(
            &mut dev,
            &ManualRequest {
                gain: Some(8),
                ..ManualRequest::default()
            },
        )
        .unwrap();
        assert_eq!((got.gain, got.analogue_gain), (None, Some(8)));
    }
}
