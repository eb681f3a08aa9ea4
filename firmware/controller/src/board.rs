//! What a board must provide, and the limits it runs under.

use rgbn_protocol::FirmwareVersion;

/// The hardware under the controller. Kept small so that a new board is a page of code
/// and the host tests can mock all of it.
pub trait Board {
    /// How many light channels are wired (at most [`crate::MAX_CHANNELS`] are used).
    fn channel_count(&self) -> u16;
    /// Drive a channel: 0 is off, 65535 full power. Boards scale to their PWM width.
    fn set_level(&mut self, channel: u16, level: u16);
    /// The camera trigger output (an optocoupler across the shutter release).
    fn set_trigger_out(&mut self, high: bool);
    /// The camera's flash-sync (X-sync) input, true while the shutter is open.
    fn trigger_in(&mut self) -> bool;
    /// A monotonic microsecond clock that never wraps in practice (64 bits).
    fn now_us(&mut self) -> u64;
    /// A fresh random number at each boot (ring oscillator, ADC noise, a seeded RNG on
    /// the host): it becomes the boot id by which the host notices a reset.
    fn random_u16(&mut self) -> u16;
}

/// Safety limits and identity; fixed at build time on a real board.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Config {
    pub firmware: FirmwareVersion,
    /// Every light goes off when no intact frame arrived for this long.
    pub watchdog_ms: u32,
    /// No channel stays lit longer than this in one go; LEDs driven hard for a short
    /// exposure overheat when a host forgets them.
    pub max_on_time_ms: u32,
}

impl Config {
    /// 500 ms watchdog (what PS-Plant uses) and a 30 s on-time cap, long enough for
    /// slow exposures at low light levels.
    pub const DEFAULT: Self = Self {
        firmware: FirmwareVersion {
            major: 0,
            minor: 1,
            patch: 0,
        },
        watchdog_ms: 500,
        max_on_time_ms: 30_000,
    };
}

impl Default for Config {
    fn default() -> Self {
        Self::DEFAULT
    }
}
