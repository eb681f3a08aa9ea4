//! The nokhwa camera backend (cargo feature `nokhwa`), for webcams on macOS
//! (AVFoundation) and Windows (Media Foundation). On Linux it runs over V4L2 too,
//! which is how it is built and tested here; the `v4l` backend is the better choice
//! there.
//!
//! nokhwa hides what photometric stereo most needs, so this backend is careful
//! where it cannot be exact:
//!
//! * **No sequence numbers, and driver timestamps only on Linux.** A frame's exposure
//!   start is estimated conservatively (end of frame, or arrival, minus exposure and
//!   readout), so a frame is never taken as newer than it is.
//! * **No timeout on `frame()`.** A camera that stalls would block forever, so a
//!   thread owns the camera and hands frames over a channel; a grab waits on that
//!   channel with a deadline.
//! * **No way to switch automatic loops off.** nokhwa sets values but keeps a
//!   control's auto flag (Media Foundation) or has no flag at all. The backend reads
//!   the flags and refuses a camera still on automatic exposure, gain, white balance
//!   or focus, unless `allow_auto` says the operator accepts it.
//! * **Exposure units differ per platform** (100 µs on V4L2, log2 seconds on Media
//!   Foundation, undocumented on AVFoundation); see [`ExposureUnits`].
//! * **No 16-bit formats**: YUYV, MJPG, GREY and RGB only.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime};

use ::nokhwa::utils::{
    CameraFormat, CameraIndex, ControlValueSetter, FrameFormat, KnownCameraControl, KnownCameraControlFlag,
    RequestedFormat, RequestedFormatType, Resolution,
};
use ::nokhwa::NokhwaError;
use crossbeam_channel::{bounded, select, Receiver, RecvTimeoutError, Sender};

use super::convert::{self, Decoding, PixelFormat, RawFrame, LINEAR_WHITE_LEVEL};
use super::{Camera, CameraInfo, Grab};
use crate::clock;
use crate::error::DeviceErrorKind;
use crate::stack::Image16;
use crate::{Error, Result};

pub mod config;
pub mod exposure;
pub mod list;

pub use config::{frame_format, parse_spec, pixel_format, NokhwaConfig};
pub use exposure::ExposureUnits;
pub use list::list;

/// Frames dropped after an exposure change: nokhwa does not say how many buffers
/// the platform queues, so this covers the four V4L2 buffers nokhwa allocates, the
/// one in the hand-over channel and the one being exposed.
const FLUSH_AFTER_CONTROL_CHANGE: u32 = 6;

/// The controls as nokhwa reports them after opening, for the manifest.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct NokhwaSettings {
    pub index: u32,
    pub name: String,
    pub format: Option<PixelFormat>,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
    pub exposure_us: Option<u32>,
    /// Raw control values, by nokhwa's control name.
    pub controls: Vec<(String, Option<i64>)>,
    /// Controls that report themselves automatic.
    pub automatic: Vec<String>,
}

fn device_error(what: &str, err: &NokhwaError) -> Error {
    let kind = match err {
        NokhwaError::OpenDeviceError(..)
        | NokhwaError::OpenStreamError(_)
        | NokhwaError::SetPropertyError { .. }
        | NokhwaError::GetPropertyError { .. }
        | NokhwaError::UnsupportedOperationError(_)
        | NokhwaError::NotImplementedError(_) => DeviceErrorKind::Refused,
        _ => DeviceErrorKind::Other,
    };
    Error::device(kind, format!("nokhwa: cannot {what}: {err}"))
}

/// A frame handed from the acquisition thread, with the earliest moment its
/// exposure can have started on the session clock.
#[derive(Debug)]
struct OwnedFrame {
    data: Vec<u8>,
    exposure_start_us: i64,
}

/// What the acquisition thread drives: nokhwa's camera, or a script in tests. It is
/// created on that thread and never leaves it, so it need not be `Send` (nokhwa's
/// camera is not, and Media Foundation objects prefer the thread that made them).
trait FrameSource {
    /// Block until the next frame; `exposure_us` and `frame_interval_us` bound how
    /// long before its stamp the exposure can have started.
    fn frame(&mut self, exposure_us: u32, frame_interval_us: u32) -> Result<OwnedFrame>;
    fn set_exposure_us(&mut self, exposure_us: u32) -> Result<u32>;
}

struct NokhwaSource {
    camera: ::nokhwa::Camera,
}

impl FrameSource for NokhwaSource {
    fn frame(&mut self, exposure_us: u32, frame_interval_us: u32) -> Result<OwnedFrame> {
        let buffer = self.camera.frame().map_err(|e| device_error("read a frame", &e))?;
        let now_us = i64::try_from(clock::now_us()).unwrap_or(i64::MAX);
        let exposure = i64::from(exposure_us);
        let interval = i64::from(frame_interval_us);
        // A driver timestamp (wall clock) is taken as end of frame; without one the
        // arrival time is all there is, a frame interval later still.
        let exposure_start_us = match buffer.capture_timestamp() {
            Some(stamp) => {
                let now_wall = SystemTime::now()
                    .duration_since(SystemTime::UNIX_EPOCH)
                    .unwrap_or_default();
                let age_us = i64::try_from(now_wall.saturating_sub(stamp).as_micros()).unwrap_or(0);
                now_us - age_us - exposure - interval
            }
            None => now_us - exposure - 2 * interval,
        };
        Ok(OwnedFrame {
            data: buffer.buffer().to_vec(),
            exposure_start_us,
        })
    }

    fn set_exposure_us(&mut self, exposure_us: u32) -> Result<u32> {
        let units = ExposureUnits::NATIVE;
        let Some(code) = units.code(exposure_us) else {
            return Err(Error::device(
                DeviceErrorKind::Refused,
                "nokhwa: the exposure units of this platform's backend are unknown, so the exposure is left alone",
            ));
        };
        self.camera
            .set_camera_control(KnownCameraControl::Exposure, ControlValueSetter::Integer(code))
            .map_err(|e| device_error("set the exposure", &e))?;
        let got = self
            .camera
            .camera_control(KnownCameraControl::Exposure)
            .map_err(|e| device_error("read the exposure back", &e))?;
        integer(&got.value()).and_then(|c| units.micros(c)).ok_or_else(|| {
            Error::device(
                DeviceErrorKind::Protocol,
                format!("nokhwa: unreadable exposure {:?}", got.value()),
            )
        })
    }
}

fn integer(value: &ControlValueSetter) -> Option<i64> {
    match value {
        ControlValueSetter::Integer(v) | ControlValueSetter::EnumValue(v) => Some(*v),
        ControlValueSetter::Boolean(b) => Some(i64::from(*b)),
        _ => None,
    }
}

enum Command {
    SetExposure(u32, Sender<Result<u32>>),
}

/// Pull frames until the camera handle is dropped; apply commands between frames.
fn acquisition_loop(
    mut source: impl FrameSource,
    frames: Sender<Result<OwnedFrame>>,
    commands: Receiver<Command>,
    stop: Arc<AtomicBool>,
    mut exposure_us: u32,
    frame_interval_us: u32,
) {
    let apply = |source: &mut dyn FrameSource, exposure_us: &mut u32, cmd: Command| match cmd {
        Command::SetExposure(us, reply) => {
            let got = source.set_exposure_us(us);
            if let Ok(got) = &got {
                *exposure_us = *got;
            }
            reply.send(got).ok();
        }
    };
    while !stop.load(Ordering::Relaxed) {
        while let Ok(cmd) = commands.try_recv() {
            apply(&mut source, &mut exposure_us, cmd);
        }
        let frame = source.frame(exposure_us, frame_interval_us);
        select! {
            send(frames, frame) -> sent => if sent.is_err() { return },
            // The frame in hand predates the command; it is dropped.
            recv(commands) -> cmd => match cmd {
                Ok(cmd) => apply(&mut source, &mut exposure_us, cmd),
                Err(_) => return,
            },
        }
    }
}

/// A nokhwa camera, with its acquisition thread.
pub struct NokhwaCamera {
    info: CameraInfo,
    settings: NokhwaSettings,
    format: PixelFormat,
    frames: Receiver<Result<OwnedFrame>>,
    commands: Sender<Command>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    exposure_us: u32,
    flush_remaining: u32,
    delivered: u64,
    grab_timeout: Duration,
}

impl std::fmt::Debug for NokhwaCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NokhwaCamera")
            .field("settings", &self.settings)
            .finish_non_exhaustive()
    }
}

/// What opening produced, sent from the acquisition thread to the opener.
struct Opened {
    info: CameraInfo,
    settings: NokhwaSettings,
    format: PixelFormat,
    exposure_us: u32,
    frame_interval_us: u32,
}

/// Open camera `index` on the calling thread (the acquisition thread).
fn open_source(index: u32, config: &NokhwaConfig) -> Result<(NokhwaSource, Opened)> {
    let formats: Vec<FrameFormat> = config.formats.iter().filter_map(|f| frame_format(*f)).collect();
    let first = *formats
        .first()
        .ok_or_else(|| Error::Invalid("no pixel format to ask nokhwa for".into()))?;
    let wanted = match config.size {
        Some((w, h)) => RequestedFormatType::Closest(CameraFormat::new(
            Resolution::new(w, h),
            first,
            config.fps.unwrap_or(30),
        )),
        None => RequestedFormatType::AbsoluteHighestResolution,
    };
    let mut camera = ::nokhwa::Camera::new(
        CameraIndex::Index(index),
        RequestedFormat::with_formats(wanted, &formats),
    )
    .map_err(|e| device_error(&format!("open camera {index}"), &e))?;
    let chosen = camera.camera_format();
    let format = pixel_format(chosen.format())
        .filter(|f| config.formats.contains(f))
        .ok_or_else(|| {
            Error::device(
                DeviceErrorKind::Refused,
                format!("nokhwa chose {}, which was not asked for", chosen.format()),
            )
        })?;
    if let Some((w, h)) = config.size {
        if (chosen.width(), chosen.height()) != (w, h) {
            return Err(Error::device(
                DeviceErrorKind::Refused,
                format!("asked for {w}x{h}, nokhwa chose {}x{}", chosen.width(), chosen.height()),
            ));
        }
    }
    let mut settings = NokhwaSettings {
        index,
        name: camera.info().human_name(),
        format: Some(format),
        width: chosen.width(),
        height: chosen.height(),
        fps: chosen.frame_rate(),
        ..NokhwaSettings::default()
    };
    for control in [
        KnownCameraControl::Exposure,
        KnownCameraControl::Gain,
        KnownCameraControl::WhiteBalance,
        KnownCameraControl::Focus,
    ] {
        let Ok(c) = camera.camera_control(control) else {
            continue;
        };
        settings.controls.push((control.to_string(), integer(&c.value())));
        if c.flag().contains(&KnownCameraControlFlag::Automatic) {
            settings.automatic.push(control.to_string());
        }
    }
    if !settings.automatic.is_empty() && !config.allow_auto {
        return Err(Error::device(
            DeviceErrorKind::Refused,
            format!(
                "camera {index} keeps {} automatic and nokhwa cannot switch them off; lock them in the platform's camera settings, or pass allow_auto=1",
                settings.automatic.join(", ")
            ),
        ));
    }
    let frame_interval_us = 1_000_000 / chosen.frame_rate().max(1);
    camera.open_stream().map_err(|e| device_error("start streaming", &e))?;
    let mut source = NokhwaSource { camera };
    let exposure_us = match config.exposure_us {
        Some(us) => source.set_exposure_us(us)?,
        None => frame_interval_us,
    };
    settings.exposure_us = config.exposure_us.map(|_| exposure_us);
    let info = CameraInfo {
        backend: "nokhwa".into(),
        name: format!("{} (nokhwa {index})", settings.name),
        width: chosen.width() as usize,
        height: chosen.height() as usize,
        channels: format.channels(),
        white_level: LINEAR_WHITE_LEVEL,
        focal_px: None,
    };
    let opened = Opened {
        info,
        settings,
        format,
        exposure_us,
        frame_interval_us,
    };
    Ok((source, opened))
}

impl NokhwaCamera {
    /// Open camera `index`, check what nokhwa chose, read the controls back, and
    /// start acquiring. The camera is opened on the acquisition thread itself.
    pub fn open(index: u32, config: NokhwaConfig) -> Result<Self> {
        let grab_timeout = config.grab_timeout;
        Self::start(move || open_source(index, &config), grab_timeout)
    }

    /// Spawn the acquisition thread, let it open its source with `open`, and wait
    /// for the outcome. Opening may show an OS permission prompt, so the wait is long.
    fn start<S: FrameSource>(
        open: impl FnOnce() -> Result<(S, Opened)> + Send + 'static,
        grab_timeout: Duration,
    ) -> Result<Self> {
        let (frame_tx, frames) = bounded(1);
        let (commands, command_rx) = bounded(4);
        let (ready_tx, ready) = bounded(1);
        let stop = Arc::new(AtomicBool::new(false));
        let stop_flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("nokhwa-acquisition".into())
            .spawn(move || match open() {
                Ok((source, opened)) => {
                    let (exposure_us, interval_us) = (opened.exposure_us, opened.frame_interval_us);
                    if ready_tx.send(Ok(opened)).is_ok() {
                        acquisition_loop(source, frame_tx, command_rx, stop_flag, exposure_us, interval_us);
                    }
                }
                Err(e) => {
                    ready_tx.send(Err(e)).ok();
                }
            })
            .map_err(|e| {
                Error::device(
                    DeviceErrorKind::Other,
                    format!("nokhwa: cannot start the acquisition thread: {e}"),
                )
            })?;
        let opened = ready
            .recv_timeout(grab_timeout.max(Duration::from_secs(30)))
            .map_err(|_| {
                stop.store(true, Ordering::Relaxed);
                Error::device(DeviceErrorKind::Timeout, "nokhwa: the camera did not open in time")
            })??;
        Ok(Self {
            info: opened.info,
            settings: opened.settings,
            format: opened.format,
            frames,
            commands,
            stop,
            thread: Some(thread),
            exposure_us: opened.exposure_us,
            flush_remaining: FLUSH_AFTER_CONTROL_CHANGE,
            delivered: 0,
            grab_timeout,
        })
    }

    pub fn settings(&self) -> &NokhwaSettings {
        &self.settings
    }

    fn decode(&self, data: &[u8]) -> Result<Image16> {
        let raw = RawFrame {
            format: self.format,
            width: self.info.width,
            height: self.info.height,
            stride_bytes: 0,
            data,
        };
        convert::to_linear(&raw, &Decoding::default())
    }
}

impl Drop for NokhwaCamera {
    /// Ask the thread to stop and let it go: it may be blocked in a `frame()` that
    /// never returns, and it ends by itself on its next frame.
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            if thread.is_finished() {
                thread.join().ok();
            }
        }
    }
}

impl Camera for NokhwaCamera {
    fn info(&self) -> CameraInfo {
        self.info.clone()
    }

    fn set_exposure_us(&mut self, exposure_us: u32) -> Result<u32> {
        let (reply, answer) = bounded(1);
        let gone = || {
            Error::device(
                DeviceErrorKind::Disconnected,
                "nokhwa: the acquisition thread has stopped",
            )
        };
        self.commands
            .send_timeout(Command::SetExposure(exposure_us, reply), self.grab_timeout)
            .map_err(|_| gone())?;
        let got = answer.recv_timeout(self.grab_timeout).map_err(|_| gone())??;
        self.exposure_us = got;
        self.settings.exposure_us = Some(got);
        self.flush_remaining = FLUSH_AFTER_CONTROL_CHANGE;
        Ok(got)
    }

    fn grab(&mut self, not_before_us: u64) -> Result<Grab> {
        let deadline = std::time::Instant::now() + self.grab_timeout;
        let not_before = i64::try_from(not_before_us).unwrap_or(i64::MAX);
        let mut stale = 0u32;
        loop {
            let frame = match self.frames.recv_deadline(deadline) {
                Ok(frame) => frame?,
                Err(RecvTimeoutError::Timeout) => {
                    return Err(Error::device(
                        DeviceErrorKind::Timeout,
                        format!(
                            "nokhwa: no usable frame within {} ms ({stale} stale frames dropped)",
                            self.grab_timeout.as_millis()
                        ),
                    ))
                }
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(Error::device(
                        DeviceErrorKind::Disconnected,
                        "nokhwa: the acquisition thread has stopped",
                    ))
                }
            };
            if self.flush_remaining > 0 {
                self.flush_remaining -= 1;
                continue;
            }
            if frame.exposure_start_us < not_before {
                stale += 1;
                continue;
            }
            match self.decode(&frame.data) {
                Ok(image) => {
                    self.delivered += 1;
                    return Ok(Grab {
                        image,
                        sequence: self.delivered - 1,
                        timestamp_us: u64::try_from(frame.exposure_start_us).unwrap_or(0),
                        exposure_us: self.exposure_us,
                    });
                }
                Err(e) if e.device_kind() == Some(DeviceErrorKind::Protocol) => {
                    tracing::debug!("nokhwa: frame dropped: {e}");
                }
                Err(e) => return Err(e),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Mutex;

    use super::*;

    /// A camera that hands out scripted frames, then blocks as a stalled one does.
    struct Script {
        frames: Vec<(i64, u8)>,
        exposures: Arc<Mutex<Vec<u32>>>,
    }

    impl FrameSource for Script {
        fn frame(&mut self, _exposure_us: u32, _frame_interval_us: u32) -> Result<OwnedFrame> {
            if self.frames.is_empty() {
                std::thread::sleep(Duration::from_secs(3600));
            }
            let (exposure_start_us, value) = self.frames.remove(0);
            Ok(OwnedFrame {
                data: vec![value; 2],
                exposure_start_us,
            })
        }

        fn set_exposure_us(&mut self, exposure_us: u32) -> Result<u32> {
            self.exposures.lock().unwrap().push(exposure_us);
            Ok(exposure_us / 100 * 100)
        }
    }

    fn camera(frames: Vec<(i64, u8)>) -> (NokhwaCamera, Arc<Mutex<Vec<u32>>>) {
        let exposures = Arc::new(Mutex::new(Vec::new()));
        let seen = Arc::clone(&exposures);
        let open = move || {
            let opened = Opened {
                info: CameraInfo {
                    backend: "nokhwa".into(),
                    name: "script".into(),
                    width: 2,
                    height: 1,
                    channels: 1,
                    white_level: LINEAR_WHITE_LEVEL,
                    focal_px: None,
                },
                settings: NokhwaSettings::default(),
                format: PixelFormat::Grey,
                exposure_us: 1000,
                frame_interval_us: 33_333,
            };
            Ok((
                Script {
                    frames,
                    exposures: seen,
                },
                opened,
            ))
        };
        let mut cam = NokhwaCamera::start(open, Duration::from_millis(300)).unwrap();
        cam.flush_remaining = 0;
        (cam, exposures)
    }

    #[test]
    fn a_failed_open_is_reported_by_open() {
        let open = || -> Result<(Script, Opened)> { Err(Error::device(DeviceErrorKind::Refused, "camera 7 is busy")) };
        let err = NokhwaCamera::start(open, Duration::from_millis(300)).unwrap_err();
        assert_eq!(err.device_kind(), Some(DeviceErrorKind::Refused));
        assert!(err.to_string().contains("camera 7 is busy"), "{err}");
    }

    #[test]
    fn stale_frames_are_dropped_and_a_stalled_camera_times_out() {
        let (mut cam, _) = camera(vec![(100, 1), (900, 2), (1_100, 3)]);
        let got = cam.grab(1_000).unwrap();
        assert_eq!((got.timestamp_us, got.sequence), (1_100, 0));
        assert_eq!(got.image, cam.decode(&[3, 3]).unwrap());
        let err = cam.grab(0).unwrap_err();
        assert_eq!(err.device_kind(), Some(DeviceErrorKind::Timeout));
        assert!(err.to_string().contains("within 300 ms"), "{err}");
    }

    #[test]
    fn an_exposure_change_goes_through_the_thread_and_flushes() {
        let frames = (0..8).map(|k| (k, k as u8)).collect();
        let (mut cam, exposures) = camera(frames);
        assert_eq!(cam.set_exposure_us(12_345).unwrap(), 12_300);
        assert_eq!(*exposures.lock().unwrap(), vec![12_345]);
        let got = cam.grab(0).unwrap();
        assert_eq!(got.exposure_us, 12_300);
        // The frames after the change are flushed first; at most one frame can have
        // been taken before the command was seen.
        let sixth = cam.decode(&[6, 6]).unwrap().data[0];
        assert!(got.image.data[0] >= sixth, "{:?}", got.image.data);
    }
}
