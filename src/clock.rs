//! The session clock: microseconds on one process-wide monotonic clock, so camera
//! timestamps and light-switch times can be compared whatever the backend.

use std::sync::OnceLock;
use std::time::Instant;

static ORIGIN: OnceLock<Instant> = OnceLock::new();

/// Microseconds since the first call in this process.
pub fn now_us() -> u64 {
    let origin = ORIGIN.get_or_init(Instant::now);
    u64::try_from(origin.elapsed().as_micros()).unwrap_or(u64::MAX)
}

/// The session clock value of an `Instant` (0 if it precedes the origin).
pub fn instant_us(t: Instant) -> u64 {
    let origin = ORIGIN.get_or_init(Instant::now);
    u64::try_from(t.saturating_duration_since(*origin).as_micros()).unwrap_or(u64::MAX)
}
