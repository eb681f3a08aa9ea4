//! The V4L2 camera backend (Linux, cargo feature `v4l`).
//!
//! Opening a camera negotiates a pixel format and checks the driver's answer
//! ([`negotiate`]), switches every automatic loop off and reads the values back
//! ([`controls`]), and starts mmap streaming. Grabbing dequeues buffers until one
//! was exposed after the caller's `not_before_us` ([`timing`]), so a frame taken
//! before the light settled is never delivered, and converts it to a linear frame
//! ([`crate::camera::convert`]). A dequeue that times out or fails restarts the
//! stream, a bounded number of times, before the error reaches the capture runner.
//!
//! Only single-planar capture devices work (UVC webcams, most USB industrial
//! cameras); the `v4l` crate does not do multi-planar, which libcamera-class sensors
//! need.

pub mod config;
pub mod controls;
pub mod enumerate;
pub mod errors;
pub mod grab;
pub mod negotiate;
pub mod timing;

use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;

use v4l::buffer::{Metadata, Type};
use v4l::io::traits::{CaptureStream, Stream as _};
use v4l::prelude::MmapStream;
use v4l::video::capture::Parameters;
use v4l::video::Capture;
use v4l::{Device, Format, FourCC};

pub use self::config::{parse_spec, V4lConfig};
use self::controls::{ControlIo, ControlRange, ControlReadback};
use self::errors::{device_error, kind_of};
pub use self::grab::DropCounts;
use self::grab::{BufferSource, Grabber};
use self::negotiate::{DriverFormat, Negotiated};
use self::timing::{ClockMap, FrameGate, SequenceCounter};
use super::convert::LINEAR_WHITE_LEVEL;
use super::{Camera, CameraInfo, Grab};
use crate::clock;
use crate::error::DeviceErrorKind;
use crate::{Error, Result};

/// Assumed frame interval when the driver will not say (5 fps): long, so that
/// timestamp corrections err towards dropping a frame rather than using a stale one.
const FALLBACK_FRAME_INTERVAL_US: u32 = 200_000;

/// What the camera is running with, for the session manifest.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct V4lSettings {
    pub device: PathBuf,
    pub card: String,
    pub driver: String,
    pub bus: String,
    pub negotiated: Negotiated,
    /// The frame interval the driver reports, or the fallback when it reports none.
    pub frame_interval_us: u32,
    pub controls: ControlReadback,
}

/// A V4L2 camera, streaming.
pub struct V4lCamera {
    source: MmapSource,
    ranges: Vec<ControlRange>,
    settings: V4lSettings,
    grabber: Grabber,
    buffers: u32,
}

impl std::fmt::Debug for V4lCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("V4lCamera")
            .field("settings", &self.settings)
            .field("streaming", &self.source.stream.is_some())
            .field("drops", &self.grabber.drops)
            .finish_non_exhaustive()
    }
}

/// [`ControlIo`] on a real device.
struct DeviceControls<'a> {
    device: &'a Device,
    ranges: &'a [ControlRange],
}

impl ControlIo for DeviceControls<'_> {
    fn range(&self, id: u32) -> Option<&ControlRange> {
        self.ranges.iter().find(|r| r.id == id)
    }

    fn get(&self, id: u32) -> io::Result<i64> {
        enumerate::control_value(self.device, id)
    }

    fn set(&mut self, id: u32, value: i64) -> io::Result<()> {
        self.device.set_control(v4l::Control {
            id,
            value: v4l::control::Value::Integer(value),
        })
    }
}

/// The device's mmap stream as a [`BufferSource`].
struct MmapSource {
    device: Device,
    path: PathBuf,
    buffers: u32,
    /// `None` until started, and after the device went away.
    stream: Option<MmapStream<'static>>,
}

impl MmapSource {
    /// Allocate and map the buffers; streaming starts on the first dequeue.
    fn start(&mut self) -> Result<()> {
        let stream = MmapStream::with_buffers(&self.device, Type::VideoCapture, self.buffers)
            .map_err(|e| device_error("allocate stream buffers", &self.path, &e))?;
        self.stream = Some(stream);
        Ok(())
    }

    /// Stop streaming and release the buffers. The `v4l` crate panics when it
    /// drops a stream whose `STREAMOFF` fails for any reason but an unplugged
    /// device, so the stream is stopped here first, and leaked rather than dropped
    /// if that fails.
    fn stop_stream(&mut self) -> Result<()> {
        let Some(mut stream) = self.stream.take() else {
            return Ok(());
        };
        match stream.stop() {
            Ok(()) => Ok(()),
            Err(e) if e.raw_os_error() == Some(nix::errno::Errno::ENODEV as i32) => Ok(()),
            Err(e) => {
                std::mem::forget(stream);
                Err(Error::device(
                    DeviceErrorKind::Disconnected,
                    format!(
                        "cannot stop streaming ({e}); reopen the camera: {}",
                        self.path.display()
                    ),
                ))
            }
        }
    }
}

impl BufferSource for MmapSource {
    fn dequeue(&mut self, timeout: Duration) -> io::Result<(&[u8], Metadata)> {
        let Some(stream) = self.stream.as_mut() else {
            return Err(io::Error::new(io::ErrorKind::NotConnected, "the stream is stopped"));
        };
        stream.set_timeout(timeout);
        let (buf, meta) = stream.next()?;
        Ok((buf, *meta))
    }

    fn restart(&mut self) -> Result<()> {
        self.stop_stream()?;
        self.start()
    }

    fn stop(&mut self) {
        if let Err(e) = self.stop_stream() {
            tracing::warn!("{e}");
        }
    }
}

impl Drop for MmapSource {
    fn drop(&mut self) {
        self.stop();
    }
}

impl V4lCamera {
    /// Open, negotiate, lock the controls, and start streaming. Fails if the first
    /// frame cannot be grabbed, so a camera that opens is one that delivers.
    pub fn open(path: &Path, config: V4lConfig) -> Result<Self> {
        let device = Device::with_path(path).map_err(|e| device_error("open", path, &e))?;
        let caps = enumerate::guarded("query capabilities", path, || device.query_caps())?;
        if let Some(problem) = enumerate::capture_problem(caps.capabilities) {
            return Err(Error::device(
                DeviceErrorKind::Refused,
                format!("{problem}: {}", path.display()),
            ));
        }
        let negotiated = negotiate_format(&device, path, &config)?;
        let frame_interval_us = set_frame_rate(&device, path, config.fps)?;
        let ranges = enumerate::control_ranges(&device, path)?;
        let controls = controls::lock_manual(
            &mut DeviceControls {
                device: &device,
                ranges: &ranges,
            },
            &config.manual,
        )
        .map_err(|e| with_path(e, path))?;
        for note in &controls.notes {
            tracing::warn!("{}: {note}", path.display());
        }
        let mut gate = FrameGate::default();
        // Controls were written before streaming, but drivers apply them late.
        gate.control_changed(config.buffers);
        let grabber = Grabber {
            device: path.to_path_buf(),
            negotiated,
            clock: ClockMap::from_readings(clock::now_us(), monotonic_now_us()?),
            gate,
            sequence: SequenceCounter::default(),
            drops: DropCounts::default(),
            // Without an exposure control, the exposure is at most a frame interval.
            exposure_us: controls.exposure_us.unwrap_or(frame_interval_us),
            frame_interval_us,
            grab_timeout: config.grab_timeout,
            stream_restarts: config.stream_restarts,
        };
        let mut source = MmapSource {
            device,
            path: path.to_path_buf(),
            buffers: config.buffers,
            stream: None,
        };
        source.start()?;
        let mut camera = Self {
            source,
            ranges,
            settings: V4lSettings {
                device: path.to_path_buf(),
                card: caps.card,
                driver: caps.driver,
                bus: caps.bus,
                negotiated,
                frame_interval_us,
                controls,
            },
            grabber,
            buffers: config.buffers,
        };
        camera.grab(0)?;
        Ok(camera)
    }

    /// Format, frame rate and control read-backs, for the manifest.
    pub fn settings(&self) -> &V4lSettings {
        &self.settings
    }

    /// Frames dropped so far, by reason.
    pub fn drops(&self) -> DropCounts {
        self.grabber.drops
    }
}

impl Camera for V4lCamera {
    fn info(&self) -> CameraInfo {
        let n = &self.settings.negotiated;
        CameraInfo {
            backend: "v4l".into(),
            name: format!("{} ({})", self.settings.card, self.settings.device.display()),
            width: n.width as usize,
            height: n.height as usize,
            channels: n.format.channels(),
            white_level: LINEAR_WHITE_LEVEL,
            focal_px: None,
        }
    }

    fn set_exposure_us(&mut self, exposure_us: u32) -> Result<u32> {
        let mut notes = Vec::new();
        let got = controls::set_exposure(
            &mut DeviceControls {
                device: &self.source.device,
                ranges: &self.ranges,
            },
            exposure_us,
            &mut notes,
        )
        .map_err(|e| with_path(e, &self.settings.device))?;
        for note in notes {
            tracing::warn!("{}: {note}", self.settings.device.display());
        }
        self.grabber.exposure_us = got;
        self.settings.controls.exposure_us = Some(got);
        self.grabber.gate.control_changed(self.buffers);
        Ok(got)
    }

    fn grab(&mut self, not_before_us: u64) -> Result<Grab> {
        self.grabber.grab(&mut self.source, not_before_us, &clock::now_us)
    }
}

/// Try the configured formats in order until the driver accepts one as asked.
fn negotiate_format(device: &Device, path: &Path, config: &V4lConfig) -> Result<Negotiated> {
    let offers = enumerate::offers(device, path)?;
    let current = device
        .format()
        .map_err(|e| device_error("read the current format", path, &e))?;
    let attempts = negotiate::attempts(&offers, &config.formats, config.size, (current.width, current.height))
        .map_err(|e| with_path(e, path))?;
    let mut refusals = Vec::new();
    for attempt in attempts {
        let request = Format::new(attempt.width, attempt.height, FourCC::new(&attempt.format.fourcc()));
        let got = match device.set_format(&request) {
            Ok(got) => got,
            Err(e)
                if kind_of(&e) == DeviceErrorKind::Refused
                    && e.raw_os_error() == Some(nix::errno::Errno::EINVAL as i32) =>
            {
                refusals.push(format!("{} {}x{}: {e}", attempt.format, attempt.width, attempt.height));
                continue;
            }
            Err(e) => return Err(device_error("set the format", path, &e)),
        };
        let answer = DriverFormat {
            fourcc: got.fourcc.repr,
            width: got.width,
            height: got.height,
            stride_bytes: got.stride,
            colorspace: got.colorspace,
            quantization: got.quantization,
            transfer: got.transfer,
        };
        match negotiate::check(attempt, answer, config.size.is_some()) {
            Ok(n) => {
                if (n.width, n.height) != (attempt.width, attempt.height) {
                    tracing::info!(
                        "{}: asked for {}x{}, the driver chose {}x{}",
                        path.display(),
                        attempt.width,
                        attempt.height,
                        n.width,
                        n.height
                    );
                }
                return Ok(n);
            }
            Err(why) => refusals.push(why),
        }
    }
    Err(Error::device(
        DeviceErrorKind::Refused,
        format!(
            "no format could be negotiated ({}): {}",
            refusals.join("; "),
            path.display()
        ),
    ))
}

/// Ask for `fps` (if given) and return the frame interval in force, in µs.
fn set_frame_rate(device: &Device, path: &Path, fps: Option<u32>) -> Result<u32> {
    let params = match fps {
        Some(fps) => device
            .set_params(&Parameters::with_fps(fps.max(1)))
            .map_err(|e| device_error(&format!("set the frame rate to {fps} fps"), path, &e))?,
        None => match device.params() {
            Ok(p) => p,
            Err(e) => {
                tracing::info!(
                    "{}: the driver reports no frame rate ({e}); assuming 5 fps",
                    path.display()
                );
                return Ok(FALLBACK_FRAME_INTERVAL_US);
            }
        },
    };
    let interval = params.interval;
    if interval.numerator == 0 || interval.denominator == 0 {
        return Ok(FALLBACK_FRAME_INTERVAL_US);
    }
    let us = u64::from(interval.numerator) * 1_000_000 / u64::from(interval.denominator);
    if let Some(fps) = fps {
        let got = f64::from(interval.denominator) / f64::from(interval.numerator);
        if (got - f64::from(fps)).abs() > 0.5 {
            tracing::warn!("{}: asked for {fps} fps, the driver chose {got:.2} fps", path.display());
        }
    }
    Ok(u32::try_from(us).unwrap_or(u32::MAX))
}

/// `CLOCK_MONOTONIC` now, in µs: the clock V4L2 buffer timestamps use.
fn monotonic_now_us() -> Result<i64> {
    let now = nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC)
        .map_err(|e| Error::device(DeviceErrorKind::Other, format!("cannot read CLOCK_MONOTONIC: {e}")))?;
    Ok(now.tv_sec() * 1_000_000 + now.tv_nsec() / 1_000)
}

/// Add the device path to a device error raised without one.
fn with_path(err: Error, path: &Path) -> Error {
    match err {
        Error::Device { kind, message } => Error::device(kind, format!("{message}: {}", path.display())),
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use std::time::Instant;

    use super::*;

    #[test]
    fn opening_a_missing_node_is_a_disconnected_error_naming_it() {
        let err = V4lCamera::open(Path::new("/nonexistent/video0"), V4lConfig::default()).unwrap_err();
        assert_eq!(err.device_kind(), Some(DeviceErrorKind::Disconnected));
        assert!(err.to_string().ends_with("/nonexistent/video0"), "{err}");
    }

    #[test]
    fn with_path_appends_only_to_device_errors() {
        let e = with_path(Error::device(DeviceErrorKind::Refused, "x"), Path::new("/dev/video1"));
        assert_eq!(e.to_string(), "device (Refused): x: /dev/video1");
        let e = with_path(Error::Invalid("y".into()), Path::new("/dev/video1"));
        assert_eq!(e.to_string(), "y");
    }

    #[test]
    fn the_monotonic_clock_matches_instant() {
        // Instant is CLOCK_MONOTONIC on Linux: two readings taken together agree on
        // elapsed time, which is what ClockMap relies on.
        let t0 = Instant::now();
        let m0 = monotonic_now_us().unwrap();
        std::thread::sleep(Duration::from_millis(20));
        let m1 = monotonic_now_us().unwrap();
        let elapsed = i64::try_from(t0.elapsed().as_micros()).unwrap();
        assert!(m1 - m0 >= 20_000);
        assert!((elapsed - (m1 - m0)).abs() < 5_000, "{elapsed} vs {}", m1 - m0);
    }
}
