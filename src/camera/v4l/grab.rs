//! The grab loop: dequeue buffers until one may be delivered, restart the stream
//! when dequeuing fails, and give up with a time-out when nothing usable arrives.
//!
//! The loop runs against [`BufferSource`], so the rules that keep a stale frame from
//! ever reaching the capture runner are tested here with scripted buffers, exactly
//! as a driver would hand them out, without a camera.

use std::io;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use v4l::buffer::{Flags as BufFlags, Metadata};

use super::errors::{device_error, kind_of};
use super::negotiate::Negotiated;
use super::timing::{self, ClockMap, FrameGate, SequenceCounter, StampKind, Verdict};
use crate::camera::convert::{self, RawFrame};
use crate::camera::Grab;
use crate::error::DeviceErrorKind;
use crate::{Error, Result};

/// Where filled buffers come from: an mmap stream, or a script in the tests.
pub trait BufferSource {
    /// The next filled buffer (its used bytes) and its metadata, waiting at most
    /// `timeout`. A wait that runs out is an `io::ErrorKind::TimedOut` error.
    fn dequeue(&mut self, timeout: Duration) -> io::Result<(&[u8], Metadata)>;

    /// Stop streaming and start again with fresh, empty buffers.
    fn restart(&mut self) -> Result<()>;

    /// Stop streaming for good: the device is gone.
    fn stop(&mut self);
}

/// Frames a camera has dropped, by reason, since it was opened.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct DropCounts {
    pub stale: u64,
    pub flushed: u64,
    pub damaged: u64,
    pub undecodable: u64,
    pub stream_restarts: u64,
}

/// The per-stream state the grab loop keeps between grabs.
#[derive(Debug, Clone)]
pub struct Grabber {
    pub device: PathBuf,
    pub negotiated: Negotiated,
    pub clock: ClockMap,
    pub gate: FrameGate,
    pub sequence: SequenceCounter,
    pub drops: DropCounts,
    /// The exposure used for timestamp corrections and reported with each frame.
    pub exposure_us: u32,
    pub frame_interval_us: u32,
    pub grab_timeout: Duration,
    /// Stream restarts one grab may make before its error reaches the caller.
    pub stream_restarts: u32,
}

impl Grabber {
    /// The poll time-out of one dequeue: several frame intervals, or exposures if
    /// longer, so a slow long exposure is not mistaken for a hung camera.
    pub fn dequeue_timeout(&self) -> Duration {
        let frame_us = u64::from(self.frame_interval_us.max(self.exposure_us));
        Duration::from_micros(4 * frame_us).max(Duration::from_millis(500))
    }

    /// A frame whose exposure started at or after `not_before_us` on the session
    /// clock. `session_now_us` reads that clock, for buffers whose driver timestamp
    /// is unusable.
    pub fn grab(
        &mut self,
        source: &mut dyn BufferSource,
        not_before_us: u64,
        session_now_us: &dyn Fn() -> u64,
    ) -> Result<Grab> {
        let deadline = Instant::now() + self.grab_timeout;
        let mut restarts = 0;
        let at_start = self.drops;
        loop {
            let remaining = deadline.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                return Err(self.timed_out(at_start));
            }
            let timeout = remaining.min(self.dequeue_timeout()).max(Duration::from_millis(1));
            let (buf, meta) = match source.dequeue(timeout) {
                Ok(frame) => frame,
                Err(e) if kind_of(&e) == DeviceErrorKind::Disconnected => {
                    source.stop();
                    return Err(device_error("dequeue a frame", &self.device, &e));
                }
                Err(e) => {
                    // After a failed dequeue the `v4l` crate's idea of which buffer is
                    // queued no longer matches the driver's, so any failure restarts.
                    if restarts >= self.stream_restarts {
                        return Err(device_error(
                            &format!("dequeue a frame (after {restarts} stream restarts)"),
                            &self.device,
                            &e,
                        ));
                    }
                    restarts += 1;
                    self.drops.stream_restarts += 1;
                    tracing::warn!("{}: restarting the stream after: {e}", self.device.display());
                    source.restart()?;
                    self.sequence.stream_restarted();
                    continue;
                }
            };
            let kind = StampKind::from_flags(meta.flags);
            let stamp_us = match kind {
                StampKind::HostDequeue => i64::try_from(session_now_us()).unwrap_or(i64::MAX),
                _ => self
                    .clock
                    .session_us(meta.timestamp.sec * 1_000_000 + meta.timestamp.usec),
            };
            let start_us = timing::exposure_start_us(kind, stamp_us, self.exposure_us, self.frame_interval_us);
            let sequence = self.sequence.extend(meta.sequence);
            let damaged = meta.flags.contains(BufFlags::ERROR);
            match self.gate.judge(start_us, not_before_us, damaged) {
                Verdict::Flushed => self.drops.flushed += 1,
                Verdict::Stale => self.drops.stale += 1,
                Verdict::Damaged => self.drops.damaged += 1,
                Verdict::Use => {
                    let used = (meta.bytesused as usize).min(buf.len());
                    match decode(&self.negotiated, &buf[..used]) {
                        Ok(image) => {
                            return Ok(Grab {
                                image,
                                sequence,
                                timestamp_us: u64::try_from(start_us).unwrap_or(0),
                                exposure_us: self.exposure_us,
                            })
                        }
                        Err(e) if e.device_kind() == Some(DeviceErrorKind::Protocol) => {
                            self.drops.undecodable += 1;
                            tracing::debug!("{}: frame {sequence} dropped: {e}", self.device.display());
                        }
                        Err(e) => return Err(e),
                    }
                }
            }
        }
    }

    fn timed_out(&self, at_start: DropCounts) -> Error {
        let d = self.drops;
        Error::device(
            DeviceErrorKind::Timeout,
            format!(
                "no usable frame within {} ms (dropped {} stale, {} flushed, {} damaged, {} undecodable): {}",
                self.grab_timeout.as_millis(),
                d.stale - at_start.stale,
                d.flushed - at_start.flushed,
                d.damaged - at_start.damaged,
                d.undecodable - at_start.undecodable,
                self.device.display()
            ),
        )
    }
}

fn decode(n: &Negotiated, data: &[u8]) -> Result<crate::stack::Image16> {
    let raw = RawFrame {
        format: n.format,
        width: n.width as usize,
        height: n.height as usize,
        stride_bytes: n.stride_bytes as usize,
        data,
    };
    convert::to_linear(&raw, &n.decoding)
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;

    use v4l::timestamp::Timestamp;

    use super::*;
    use crate::camera::convert::{Decoding, PixelFormat};

    /// One thing the scripted driver does on a dequeue.
    enum Event {
        /// A 2x1 GREY buffer with `value` in both pixels, stamped `stamp_us`.
        Frame {
            stamp_us: i64,
            sequence: u32,
            value: u8,
            flags: u32,
        },
        /// A buffer whose payload is cut short.
        Short {
            stamp_us: i64,
            sequence: u32,
        },
        Fail(io::Error),
    }

    struct Script {
        events: VecDeque<Event>,
        /// Once the events run out, hand out stale frames forever instead of
        /// timing out.
        endless_stale: bool,
        buf: Vec<u8>,
        restarts: u32,
        stopped: bool,
    }

    impl Script {
        fn new(events: Vec<Event>) -> Self {
            Self {
                events: events.into(),
                endless_stale: false,
                buf: Vec::new(),
                restarts: 0,
                stopped: false,
            }
        }
    }

    fn meta(stamp_us: i64, sequence: u32, flags: u32, bytesused: u32) -> Metadata {
        Metadata {
            bytesused,
            flags: BufFlags::from(flags),
            field: 0,
            timestamp: Timestamp::new(stamp_us / 1_000_000, stamp_us % 1_000_000),
            sequence,
        }
    }

    impl BufferSource for Script {
        fn dequeue(&mut self, _timeout: Duration) -> io::Result<(&[u8], Metadata)> {
            match self.events.pop_front() {
                Some(Event::Frame {
                    stamp_us,
                    sequence,
                    value,
                    flags,
                }) => {
                    self.buf = vec![value, value];
                    Ok((&self.buf, meta(stamp_us, sequence, flags, 2)))
                }
                Some(Event::Short { stamp_us, sequence }) => {
                    self.buf = vec![1];
                    Ok((&self.buf, meta(stamp_us, sequence, SOE, 1)))
                }
                Some(Event::Fail(e)) => Err(e),
                None if self.endless_stale => {
                    self.buf = vec![0, 0];
                    Ok((&self.buf, meta(0, 0, SOE, 2)))
                }
                None => Err(io::Error::new(io::ErrorKind::TimedOut, "VIDIOC_DQBUF")),
            }
        }

        fn restart(&mut self) -> Result<()> {
            self.restarts += 1;
            Ok(())
        }

        fn stop(&mut self) {
            self.stopped = true;
        }
    }

    const SOE: u32 = BufFlags::TIMESTAMP_MONOTONIC.bits() | BufFlags::TSTAMP_SRC_SOE.bits();
    const EOF: u32 = BufFlags::TIMESTAMP_MONOTONIC.bits();

    fn frame(stamp_us: i64, sequence: u32, value: u8) -> Event {
        Event::Frame {
            stamp_us,
            sequence,
            value,
            flags: SOE,
        }
    }

    fn grabber() -> Grabber {
        Grabber {
            device: PathBuf::from("/dev/video9"),
            negotiated: Negotiated {
                format: PixelFormat::Grey,
                width: 2,
                height: 1,
                stride_bytes: 2,
                decoding: Decoding {
                    transfer: convert::Transfer::Linear,
                    ..Decoding::default()
                },
            },
            // Driver timestamps are the session clock itself.
            clock: ClockMap::from_readings(0, 0),
            gate: FrameGate::default(),
            sequence: SequenceCounter::default(),
            drops: DropCounts::default(),
            exposure_us: 10_000,
            frame_interval_us: 33_333,
            grab_timeout: Duration::from_millis(300),
            stream_restarts: 2,
        }
    }

    fn never() -> u64 {
        unreachable!("these buffers carry monotonic timestamps")
    }

    #[test]
    fn buffers_exposed_before_the_light_change_are_drained() {
        // Four buffers filled under the old light, then the first under the new one.
        let mut src = Script::new(vec![
            frame(900_000, 10, 1),
            frame(933_333, 11, 1),
            frame(966_666, 12, 1),
            frame(999_999, 13, 1),
            frame(1_033_332, 14, 200),
        ]);
        let mut g = grabber();
        let got = g.grab(&mut src, 1_000_000, &never).unwrap();
        assert_eq!(got.image.data, vec![200 * 257, 200 * 257]);
        assert_eq!(got.sequence, 14);
        assert_eq!(got.timestamp_us, 1_033_332);
        assert_eq!(got.exposure_us, 10_000);
        assert_eq!(g.drops.stale, 4);
    }

    #[test]
    fn an_end_of_frame_stamp_is_moved_back_by_exposure_and_readout() {
        // Finished 20 ms after the change, so exposed before it; the next one is clean.
        let mut src = Script::new(vec![
            Event::Frame {
                stamp_us: 1_020_000,
                sequence: 0,
                value: 1,
                flags: EOF,
            },
            Event::Frame {
                stamp_us: 1_053_333,
                sequence: 1,
                value: 2,
                flags: EOF,
            },
        ]);
        let mut g = grabber();
        let got = g.grab(&mut src, 1_000_000, &never).unwrap();
        assert_eq!((got.sequence, got.image.data[0]), (1, 2 * 257));
        assert_eq!(got.timestamp_us, 1_053_333 - 10_000 - 33_333);
    }

    #[test]
    fn without_a_driver_clock_the_dequeue_time_is_used_conservatively() {
        let mut src = Script::new(vec![
            Event::Frame {
                stamp_us: 0,
                sequence: 0,
                value: 1,
                flags: BufFlags::TIMESTAMP_COPY.bits(),
            },
            Event::Frame {
                stamp_us: 0,
                sequence: 1,
                value: 2,
                flags: BufFlags::TIMESTAMP_COPY.bits(),
            },
        ]);
        let mut g = grabber();
        let now = std::cell::Cell::new(1_050_000u64);
        let clock = || {
            let t = now.get();
            now.set(t + 40_000);
            t
        };
        // Dequeued at 1.050 s: exposure may have started as early as 0.973 s.
        let got = g.grab(&mut src, 1_000_000, &clock).unwrap();
        assert_eq!(got.sequence, 1);
        assert_eq!(got.timestamp_us, 1_090_000 - 10_000 - 2 * 33_333);
    }

    #[test]
    fn after_a_control_change_buffers_plus_one_are_flushed_whatever_their_stamps() {
        let events = (0..6)
            .map(|k| frame(2_000_000 + k * 33_333, k as u32, k as u8))
            .collect();
        let mut src = Script::new(events);
        let mut g = grabber();
        g.gate.control_changed(4);
        let got = g.grab(&mut src, 0, &never).unwrap();
        assert_eq!(got.sequence, 5);
        assert_eq!(g.drops.flushed, 5);
    }

    #[test]
    fn damaged_and_undecodable_buffers_are_skipped() {
        let mut src = Script::new(vec![
            Event::Frame {
                stamp_us: 10,
                sequence: 0,
                value: 1,
                flags: SOE | BufFlags::ERROR.bits(),
            },
            Event::Short {
                stamp_us: 20,
                sequence: 1,
            },
            frame(30, 2, 3),
        ]);
        let mut g = grabber();
        let got = g.grab(&mut src, 0, &never).unwrap();
        assert_eq!(got.sequence, 2);
        assert_eq!((g.drops.damaged, g.drops.undecodable), (1, 1));
    }

    #[test]
    fn a_failed_dequeue_restarts_the_stream_and_numbering_continues() {
        let mut src = Script::new(vec![
            frame(10, 0, 1),
            Event::Fail(io::Error::new(io::ErrorKind::TimedOut, "VIDIOC_DQBUF")),
            Event::Fail(io::Error::from_raw_os_error(nix::errno::Errno::EIO as i32)),
            frame(20, 0, 2),
        ]);
        let mut g = grabber();
        assert_eq!(g.grab(&mut src, 0, &never).unwrap().sequence, 0);
        let got = g.grab(&mut src, 0, &never).unwrap();
        assert_eq!(src.restarts, 2);
        assert_eq!(g.drops.stream_restarts, 2);
        // The driver restarted at 0; the camera's numbering did not go back.
        assert!(got.sequence > 0, "{}", got.sequence);
    }

    #[test]
    fn restarts_are_bounded() {
        let mut src = Script::new(vec![]);
        let mut g = grabber();
        g.grab_timeout = Duration::from_secs(10);
        let err = g.grab(&mut src, 0, &never).unwrap_err();
        assert_eq!(err.device_kind(), Some(DeviceErrorKind::Timeout));
        assert!(err.to_string().contains("after 2 stream restarts"), "{err}");
        assert_eq!(src.restarts, 2);
    }

    #[test]
    fn an_unplugged_camera_stops_and_reports_disconnected() {
        let mut src = Script::new(vec![Event::Fail(io::Error::from_raw_os_error(
            nix::errno::Errno::ENODEV as i32,
        ))]);
        let mut g = grabber();
        let err = g.grab(&mut src, 0, &never).unwrap_err();
        assert_eq!(err.device_kind(), Some(DeviceErrorKind::Disconnected));
        assert!(src.stopped);
        assert_eq!(src.restarts, 0);
        assert!(err.to_string().ends_with("/dev/video9"), "{err}");
    }

    #[test]
    fn only_stale_frames_until_the_deadline_is_a_timeout_that_counts_them() {
        let mut src = Script::new(vec![]);
        src.endless_stale = true;
        let mut g = grabber();
        g.grab_timeout = Duration::from_millis(30);
        let err = g.grab(&mut src, 1_000_000, &never).unwrap_err();
        assert_eq!(err.device_kind(), Some(DeviceErrorKind::Timeout));
        let msg = err.to_string();
        assert!(msg.contains("within 30 ms") && msg.contains("stale"), "{msg}");
        assert!(g.drops.stale > 0);
        assert_eq!(src.restarts, 0);
    }
}
