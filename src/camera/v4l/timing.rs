//! When a V4L2 frame was exposed, on the session clock, and whether it may be used.
//!
//! The capture runner switches a light, waits for it to settle, and asks for a frame
//! exposed no earlier than that moment. A streaming V4L2 device keeps filling its
//! buffers the whole time, so the first buffers dequeued after a light change were
//! exposed under the previous light. This module decides, per buffer, from the
//! driver's timestamp, whether its exposure started late enough. It only works on
//! plain numbers so that every rule is tested without a device.

use v4l::buffer::Flags;

/// Offset between the kernel's `CLOCK_MONOTONIC`, which V4L2 buffer timestamps use,
/// and the session clock. Both advance at the same rate (the session clock is an
/// `Instant`, itself `CLOCK_MONOTONIC` on Linux), so one pair of readings taken back
/// to back fixes the mapping for the life of the process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockMap {
    monotonic_minus_session_us: i64,
}

impl ClockMap {
    /// From a session-clock reading and a `CLOCK_MONOTONIC` reading taken together.
    pub fn from_readings(session_now_us: u64, monotonic_now_us: i64) -> Self {
        let session = i64::try_from(session_now_us).unwrap_or(i64::MAX);
        Self {
            monotonic_minus_session_us: monotonic_now_us.saturating_sub(session),
        }
    }

    /// A `CLOCK_MONOTONIC` time in µs on the session clock. Negative for moments
    /// before the session clock started.
    pub fn session_us(&self, monotonic_us: i64) -> i64 {
        monotonic_us.saturating_sub(self.monotonic_minus_session_us)
    }
}

/// What a buffer's timestamp measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StampKind {
    /// `CLOCK_MONOTONIC` at the start of exposure (V4L2 `TSTAMP_SRC_SOE`, e.g. uvcvideo).
    StartOfExposure,
    /// `CLOCK_MONOTONIC` when the last byte of the frame arrived (`TSTAMP_SRC_EOF`).
    EndOfFrame,
    /// The driver's timestamp is on an unknown clock or copied from elsewhere; only
    /// the host's dequeue time can be used.
    HostDequeue,
}

impl StampKind {
    pub fn from_flags(flags: Flags) -> Self {
        let clock = flags.bits() & Flags::TIMESTAMP_MASK.bits();
        if clock != Flags::TIMESTAMP_MONOTONIC.bits() {
            return StampKind::HostDequeue;
        }
        if flags.bits() & Flags::TSTAMP_SRC_MASK.bits() == Flags::TSTAMP_SRC_SOE.bits() {
            StampKind::StartOfExposure
        } else {
            StampKind::EndOfFrame
        }
    }
}

/// The earliest moment the exposure of a frame's first row can have started, in
/// session µs. Every estimate errs early, so a frame is never taken as newer than
/// it is.
///
/// * An end-of-frame stamp comes after the exposure and after the readout; a rolling
///   shutter reads out for at most one frame interval.
/// * A dequeue time comes after all of that plus the delivery latency, allowed one
///   more frame interval.
pub fn exposure_start_us(kind: StampKind, stamp_session_us: i64, exposure_us: u32, frame_interval_us: u32) -> i64 {
    let exposure = i64::from(exposure_us);
    let interval = i64::from(frame_interval_us);
    match kind {
        StampKind::StartOfExposure => stamp_session_us,
        StampKind::EndOfFrame => stamp_session_us - exposure - interval,
        StampKind::HostDequeue => stamp_session_us - exposure - 2 * interval,
    }
}

/// What to do with one dequeued buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Deliver it.
    Use,
    /// It may have been exposed with the controls from before the last change.
    Flushed,
    /// Its exposure started before the caller's `not_before`.
    Stale,
    /// The driver flagged it as damaged (`V4L2_BUF_FLAG_ERROR`).
    Damaged,
}

/// The per-stream rules deciding which buffers may be delivered.
///
/// Timestamps cannot show when a new exposure or gain took effect: drivers apply
/// controls at a frame boundary of their choosing. So after a control change every
/// buffer that may already have been queued, plus the one being exposed, is dropped
/// unconditionally.
#[derive(Debug, Clone, Default)]
pub struct FrameGate {
    flush_remaining: u32,
}

impl FrameGate {
    /// Drop the next `buffers + 1` frames, whatever their timestamps.
    pub fn control_changed(&mut self, buffers: u32) {
        self.flush_remaining = buffers + 1;
    }

    /// Frames still to be flushed.
    pub fn flush_remaining(&self) -> u32 {
        self.flush_remaining
    }

    pub fn judge(&mut self, exposure_start_us: i64, not_before_us: u64, damaged: bool) -> Verdict {
        if self.flush_remaining > 0 {
            self.flush_remaining -= 1;
            return Verdict::Flushed;
        }
        if damaged {
            return Verdict::Damaged;
        }
        let not_before = i64::try_from(not_before_us).unwrap_or(i64::MAX);
        if exposure_start_us < not_before {
            Verdict::Stale
        } else {
            Verdict::Use
        }
    }
}

/// Extends the driver's 32-bit sequence numbers, which restart at 0 on every
/// `STREAMON`, into one increasing 64-bit count for the life of the camera.
#[derive(Debug, Clone, Default)]
pub struct SequenceCounter {
    /// Added to raw numbers of the current stream.
    base: u64,
    last_raw: Option<u32>,
    /// The highest number handed out, so a restarted stream continues after it.
    last_extended: Option<u64>,
}

impl SequenceCounter {
    /// The stream was restarted: its numbers begin again at 0.
    pub fn stream_restarted(&mut self) {
        self.base = self.last_extended.map_or(0, |s| s + 1);
        self.last_raw = None;
    }

    pub fn extend(&mut self, raw: u32) -> u64 {
        if let Some(last) = self.last_raw {
            if raw < last {
                // The 32-bit counter wrapped (after 2^32 frames, years at 30 fps).
                self.base += 1 << 32;
            }
        }
        self.last_raw = Some(raw);
        let extended = self.base + u64::from(raw);
        self.last_extended = Some(extended);
        extended
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clock_map_translates_and_goes_negative_before_the_origin() {
        // The session clock read 5 s while CLOCK_MONOTONIC read 1000 s.
        let map = ClockMap::from_readings(5_000_000, 1_000_000_000);
        assert_eq!(map.session_us(1_000_000_000), 5_000_000);
        assert_eq!(map.session_us(1_000_250_000), 5_250_000);
        assert_eq!(map.session_us(994_000_000), -1_000_000);
    }

    #[test]
    fn stamp_kind_follows_the_buffer_flags() {
        let soe = Flags::from(Flags::TIMESTAMP_MONOTONIC.bits() | Flags::TSTAMP_SRC_SOE.bits());
        assert_eq!(StampKind::from_flags(soe), StampKind::StartOfExposure);
        let eof = Flags::from(Flags::TIMESTAMP_MONOTONIC.bits() | Flags::DONE.bits());
        assert_eq!(StampKind::from_flags(eof), StampKind::EndOfFrame);
        assert_eq!(StampKind::from_flags(Flags::TIMESTAMP_COPY), StampKind::HostDequeue);
        assert_eq!(StampKind::from_flags(Flags::from(0)), StampKind::HostDequeue);
    }

    #[test]
    fn exposure_start_estimates_err_early() {
        assert_eq!(
            exposure_start_us(StampKind::StartOfExposure, 100_000, 10_000, 33_333),
            100_000
        );
        assert_eq!(
            exposure_start_us(StampKind::EndOfFrame, 100_000, 10_000, 33_333),
            56_667
        );
        assert_eq!(
            exposure_start_us(StampKind::HostDequeue, 100_000, 10_000, 33_333),
            23_334
        );
    }

    #[test]
    fn a_frame_finished_after_the_light_change_but_exposed_before_is_stale() {
        let mut gate = FrameGate::default();
        let not_before = 1_000_000;
        // End of frame 20 ms after the change, but 10 ms exposure + 33 ms readout.
        let start = exposure_start_us(StampKind::EndOfFrame, 1_020_000, 10_000, 33_333);
        assert_eq!(gate.judge(start, not_before, false), Verdict::Stale);
        let start = exposure_start_us(StampKind::EndOfFrame, 1_050_000, 10_000, 33_333);
        assert_eq!(gate.judge(start, not_before, false), Verdict::Use);
    }

    #[test]
    fn queued_frames_from_before_the_light_change_are_all_dropped() {
        // Four buffers filled at 30 fps before the light changed at t = 1 s, then fresh ones.
        let mut gate = FrameGate::default();
        let stamps: Vec<i64> = (0..8).map(|k| 900_000 + k * 33_333).collect();
        let verdicts: Vec<Verdict> = stamps
            .iter()
            .map(|&t| {
                gate.judge(
                    exposure_start_us(StampKind::StartOfExposure, t, 5_000, 33_333),
                    1_000_000,
                    false,
                )
            })
            .collect();
        let first_used = verdicts.iter().position(|v| *v == Verdict::Use).unwrap();
        assert!(stamps[first_used] >= 1_000_000);
        assert!(stamps[first_used - 1] < 1_000_000);
        assert!(verdicts[..first_used].iter().all(|v| *v == Verdict::Stale));
    }

    #[test]
    fn a_control_change_flushes_buffers_plus_one_regardless_of_time() {
        let mut gate = FrameGate::default();
        gate.control_changed(4);
        let verdicts: Vec<Verdict> = (0..6).map(|_| gate.judge(i64::MAX, 0, false)).collect();
        assert_eq!(&verdicts[..5], &[Verdict::Flushed; 5]);
        assert_eq!(verdicts[5], Verdict::Use);
        assert_eq!(gate.flush_remaining(), 0);
    }

    #[test]
    fn damaged_buffers_are_never_used() {
        let mut gate = FrameGate::default();
        assert_eq!(gate.judge(10, 0, true), Verdict::Damaged);
        assert_eq!(gate.judge(10, 0, false), Verdict::Use);
    }

    #[test]
    fn sequence_numbers_continue_across_restarts_and_wraps() {
        let mut seq = SequenceCounter::default();
        assert_eq!(seq.extend(0), 0);
        assert_eq!(seq.extend(7), 7);
        seq.stream_restarted();
        assert_eq!(seq.extend(0), 8);
        assert_eq!(seq.extend(2), 10);
        let mut seq = SequenceCounter::default();
        assert_eq!(seq.extend(u32::MAX), u64::from(u32::MAX));
        assert_eq!(seq.extend(0), 1 << 32);
    }
}
