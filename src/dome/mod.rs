//! The light-dome seam. Backends: `serial` (speaking `firmware/protocol`) and `manual`
//! (the hand-held flash); `pty_sim` runs the real controller behind a pseudo-terminal, and
//! the simulated dome (`sim::dome`) implements the same trait.

pub mod manual;
pub mod pty_sim;
pub mod serial;

pub use crate::stack::devices::DomeInfo;
use crate::Result;

/// A set of lights the station can switch one at a time.
pub trait Dome: Send {
    fn info(&self) -> DomeInfo;

    /// Turn light `channel` on at `level` (0..=65535) and every other light off.
    fn light_on(&mut self, channel: usize, level: u16) -> Result<()>;

    /// Turn every light off.
    fn all_off(&mut self) -> Result<()>;

    /// How long a light needs after switching before a frame may be exposed, in µs.
    fn settle_us(&self) -> u32 {
        0
    }

    /// After a frame was grabbed: did the light hold steady since it was switched on?
    /// `false` means the controller reset or its watchdog tripped during the exposure,
    /// so the frame in flight must be re-taken. Domes that cannot tell answer `true`.
    fn confirm(&mut self) -> Result<bool> {
        Ok(true)
    }
}
