//! The `serial` dome: a controller speaking `firmware/protocol` on a serial port (the
//! RP2040 firmware, or `rgbn dome-sim` behind a pseudo-terminal).
//!
//! The host keeps the light state it wants ("channel 12 alone at level 40000", or "all
//! off") and makes the controller match it, whatever the line does:
//!
//! * after opening, it waits for the banner (boards reset when the port opens);
//! * every command is retried with backoff under one sequence number, and the ack's
//!   state is checked against what was asked;
//! * a controller reset (a banner, or an ack with a new boot id) or a watchdog trip
//!   re-sends the wanted state;
//! * a port that disappears is reopened by path until `reconnect_timeout_ms`;
//! * a background thread sends heartbeats so the controller's watchdog stays fed while
//!   the camera exposes.
//!
//! [`SerialDome::interruptions`] counts every time the lights may have differed from
//! the wanted state, so a capture runner can re-take a frame exposed across one.

mod link;

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{bounded, RecvTimeoutError, Sender};
use rgbn_protocol::{Command, ErrorCode, Reply, State, StateFlags, Status};

use super::{Dome, DomeInfo};
use crate::error::DeviceErrorKind;
use crate::{Error, Result};
use link::Link;
pub use link::LinkStats;

/// What a device spec for this backend starts with: `serial:/dev/ttyUSB0`.
pub const SPEC_PREFIX: &str = "serial:";

/// Reopens tolerated within one command before it fails.
const MAX_RECONNECTS_PER_COMMAND: u32 = 5;

/// How to talk to a serial dome. The defaults suit a real board behind a USB-serial
/// adaptor; tests over pseudo-terminals shorten the timeouts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SerialOptions {
    pub baud_rate: u32,
    /// How long to wait for a reply before re-sending. USB-serial adaptors buffer for up
    /// to 16 ms each way, so 50 ms leaves room.
    pub reply_timeout_ms: u64,
    /// How long a command may go without hearing from the controller, retries
    /// included, before it fails; while the controller answers with frames the line
    /// garbles, the command keeps trying for up to eight times this.
    pub command_timeout_ms: u64,
    /// How long to wait for the banner after opening (the same way): Arduino-style
    /// boards reset on open and take 1.5-2 s to boot.
    pub banner_timeout_ms: u64,
    /// How long to keep reopening a port that went away (cable pulled).
    pub reconnect_timeout_ms: u64,
    /// Heartbeat period; `None` is a fifth of the controller's watchdog period.
    pub heartbeat_ms: Option<u64>,
    /// What [`Dome::settle_us`] reports: LED driver rise time plus a PWM period.
    pub settle_us: u32,
}

impl Default for SerialOptions {
    fn default() -> Self {
        Self {
            baud_rate: 115_200,
            reply_timeout_ms: 50,
            command_timeout_ms: 3_000,
            banner_timeout_ms: 3_000,
            reconnect_timeout_ms: 10_000,
            heartbeat_ms: None,
            settle_us: 500,
        }
    }
}

/// The light state the host wants the controller to hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Wanted {
    AllOff,
    Alone { channel: u16, level: u16 },
}

impl Wanted {
    fn command(self) -> Command {
        match self {
            Self::AllOff => Command::AllOff,
            Self::Alone { channel, level } => Command::Light {
                channel,
                level,
                keep_others: false,
            },
        }
    }

    fn holds_in(self, state: &State) -> bool {
        match self {
            Self::AllOff => state.lit_count == 0 && !state.flags.contains(StateFlags::ARMED),
            Self::Alone { channel, level } => state.lit_count == 1 && state.channel == channel && state.level == level,
        }
    }
}

/// Everything behind the lock: the link and what the lights should be.
struct Session {
    link: Link,
    wanted: Wanted,
    opts: SerialOptions,
}

struct Shared {
    session: Mutex<Session>,
    interruptions: AtomicU64,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Session> {
        // A panic mid-transaction leaves the link usable: the next command resyncs.
        self.session.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn interrupted(&self) {
        self.interruptions.fetch_add(1, Ordering::SeqCst);
    }
}

/// A dome controller on a serial port.
pub struct SerialDome {
    shared: Arc<Shared>,
    stop: Option<Sender<()>>,
    heartbeat: Option<JoinHandle<()>>,
    info: DomeInfo,
    settle_us: u32,
    interruptions_at_switch: u64,
}

impl std::fmt::Debug for SerialDome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialDome")
            .field("info", &self.info)
            .finish_non_exhaustive()
    }
}

impl SerialDome {
    /// Open the port, wait for the banner, turn every light off, and start the
    /// heartbeat.
    ///
    /// # Errors
    /// A device error when the port cannot be opened, no banner comes, or the
    /// controller speaks another protocol version.
    pub fn open(path: impl AsRef<Path>, opts: SerialOptions) -> Result<Self> {
        let path = path.as_ref();
        let mut session = Session {
            link: Link::new(path, opts.clone()),
            wanted: Wanted::AllOff,
            opts: opts.clone(),
        };
        session.link.connect()?;
        session.apply(Wanted::AllOff, &|| {})?;
        let banner = *session
            .link
            .banner()
            .ok_or_else(|| Error::device(DeviceErrorKind::Protocol, "connected without banner"))?;
        let info = DomeInfo {
            backend: "serial".into(),
            name: format!("dome controller on {}", path.display()),
            channels: usize::from(banner.channels),
            firmware: Some(format!(
                "{}.{}.{}",
                banner.firmware.major, banner.firmware.minor, banner.firmware.patch
            )),
            protocol_version: Some(banner.protocol_version),
        };
        let heartbeat_every =
            Duration::from_millis(opts.heartbeat_ms.unwrap_or(u64::from(banner.watchdog_ms) / 5).max(5));
        let shared = Arc::new(Shared {
            session: Mutex::new(session),
            interruptions: AtomicU64::new(0),
        });
        let (stop, stopped) = bounded::<()>(1);
        let worker = Arc::clone(&shared);
        let heartbeat = std::thread::Builder::new()
            .name("dome-heartbeat".into())
            .spawn(move || {
                // A stop message or a dropped sender ends the thread; a timeout is a tick.
                while let Err(RecvTimeoutError::Timeout) = stopped.recv_timeout(heartbeat_every) {
                    let mut session = worker.lock();
                    session.heartbeat(heartbeat_every, &|| worker.interrupted());
                }
            })
            .map_err(|e| Error::device(DeviceErrorKind::Other, format!("no heartbeat thread: {e}")))?;
        Ok(Self {
            shared,
            stop: Some(stop),
            heartbeat: Some(heartbeat),
            info,
            settle_us: opts.settle_us,
            interruptions_at_switch: 0,
        })
    }

    /// Open a dome named by a device spec, `serial:PATH` (e.g. `serial:/dev/rgbn-dome`),
    /// with default options.
    ///
    /// # Errors
    /// [`Error::Invalid`] for a spec without the `serial:` prefix or path, else as
    /// [`SerialDome::open`].
    pub fn open_spec(spec: &str) -> Result<Self> {
        match spec.strip_prefix(SPEC_PREFIX) {
            Some(path) if !path.is_empty() => Self::open(path, SerialOptions::default()),
            _ => Err(Error::Invalid(format!(
                "dome spec {spec:?} is not {SPEC_PREFIX}PATH (e.g. {SPEC_PREFIX}/dev/ttyUSB0)"
            ))),
        }
    }

    /// How many times the lights may have differed from what was last asked (controller
    /// reset, watchdog trip, on-time cut, port reopened) since the dome was opened.
    pub fn interruptions(&self) -> u64 {
        self.shared.interruptions.load(Ordering::SeqCst)
    }

    /// Ask the controller now and answer whether the lights have held, uninterrupted,
    /// since the last `light_on` / `all_off` returned. A capture runner calls it after
    /// a grab: `false` means the frame may have been exposed under the wrong light.
    ///
    /// # Errors
    /// A device error when the controller cannot be reached.
    pub fn confirm(&mut self) -> Result<bool> {
        let shared = Arc::clone(&self.shared);
        let mut session = shared.lock();
        session.check_in(&|| shared.interrupted())?;
        Ok(self.interruptions() == self.interruptions_at_switch)
    }

    /// The controller's counters and state.
    ///
    /// # Errors
    /// A device error when the controller cannot be reached.
    pub fn status(&mut self) -> Result<Status> {
        let shared = Arc::clone(&self.shared);
        let mut session = shared.lock();
        let interrupted = || shared.interrupted();
        if session.ensure_connected(&interrupted)? {
            let wanted = session.wanted;
            session.apply(wanted, &interrupted)?;
        }
        match session.link.transact(&Command::Status)? {
            Reply::Status(status) => Ok(status),
            other => Err(unexpected(&other)),
        }
    }

    /// How the line has behaved so far.
    pub fn stats(&self) -> LinkStats {
        self.shared.lock().link.stats
    }

    fn switch(&mut self, wanted: Wanted) -> Result<()> {
        let shared = Arc::clone(&self.shared);
        let mut session = shared.lock();
        session.apply(wanted, &|| shared.interrupted())?;
        // Read while still holding the lock: the heartbeat thread counts interruptions
        // only under it, so none can slip in between and be mistaken for the baseline.
        self.interruptions_at_switch = self.interruptions();
        drop(session);
        Ok(())
    }
}

impl Session {
    /// Make the controller hold `wanted`, reopening the port if it went away.
    fn apply(&mut self, wanted: Wanted, interrupted: &dyn Fn()) -> Result<()> {
        self.wanted = wanted;
        let mut mismatches = 0;
        let mut reconnects = 0;
        loop {
            self.ensure_connected(interrupted)?;
            let reply = match self.link.transact(&wanted.command()) {
                Ok(reply) => reply,
                Err(e) if e.device_kind() == Some(DeviceErrorKind::Disconnected) => {
                    // A port that opens and dies at once, again and again, is as good
                    // as gone.
                    reconnects += 1;
                    if reconnects > MAX_RECONNECTS_PER_COMMAND {
                        return Err(e);
                    }
                    continue;
                }
                Err(e) => return Err(e),
            };
            if self.link.take_reset_noticed() {
                // The ack is from after the reset, so it is what holds now; but
                // whatever was lit before went dark in between.
                interrupted();
            }
            match reply {
                Reply::Ack(state) if wanted.holds_in(&state) => return Ok(()),
                Reply::Ack(state) => {
                    // Only a watchdog trip or on-time cut racing the command can do
                    // this; a fresh sequence number makes the controller run it again.
                    mismatches += 1;
                    if mismatches > 3 {
                        return Err(Error::device(
                            DeviceErrorKind::Protocol,
                            format!(
                                "controller keeps reporting {state:?} after {:?}: {}",
                                wanted.command(),
                                self.link.path().display()
                            ),
                        ));
                    }
                }
                Reply::Nack { code, .. } => return Err(refused(code, wanted, &self.link)),
                other => return Err(unexpected(&other)),
            }
        }
    }

    /// Reopen the port if it is closed, retrying for up to `reconnect_timeout_ms`.
    /// True when it had to reopen: the controller's state is then unknown (boards reset
    /// on open) and the caller must put the wanted state back.
    fn ensure_connected(&mut self, interrupted: &dyn Fn()) -> Result<bool> {
        if self.link.is_open() {
            return Ok(false);
        }
        interrupted();
        let deadline = Instant::now() + Duration::from_millis(self.opts.reconnect_timeout_ms);
        let mut backoff = Duration::from_millis(10);
        loop {
            match self.link.connect() {
                Ok(()) => break,
                Err(e) if Instant::now() < deadline => {
                    tracing::debug!("dome reconnect: {e:#}");
                    std::thread::sleep(backoff);
                    backoff = (backoff * 2).min(Duration::from_millis(500));
                }
                Err(e) => return Err(e),
            }
        }
        tracing::info!("dome port reopened: {}", self.link.path().display());
        // The reopen is already counted as an interruption.
        self.link.take_reset_noticed();
        Ok(true)
    }

    /// A round trip that proves the wanted state still holds, and restores it if not.
    fn check_in(&mut self, interrupted: &dyn Fn()) -> Result<()> {
        if self.ensure_connected(interrupted)? {
            return self.apply(self.wanted, interrupted);
        }
        let state = match self.link.transact(&Command::Heartbeat) {
            Ok(Reply::Ack(state)) => state,
            Ok(other) => return Err(unexpected(&other)),
            Err(e) if e.device_kind() == Some(DeviceErrorKind::Disconnected) => {
                return self.apply(self.wanted, interrupted);
            }
            Err(e) => return Err(e),
        };
        let reset = self.link.take_reset_noticed();
        if state.flags.contains(StateFlags::ON_TIME_CUT) {
            // The controller's safety cap fired: the host does not override it by
            // re-lighting; it accepts the dark state and says so.
            tracing::warn!("dome controller cut a light at its maximum on-time");
            interrupted();
            let wanted = Wanted::AllOff;
            return self.apply(wanted, interrupted);
        }
        if reset || state.flags.contains(StateFlags::WATCHDOG_TRIPPED) || !self.wanted.holds_in(&state) {
            tracing::warn!("dome controller lost its light state (reset or watchdog); restoring it");
            interrupted();
            let wanted = self.wanted;
            return self.apply(wanted, interrupted);
        }
        Ok(())
    }

    /// Called by the heartbeat thread: only talks when the line has been quiet.
    fn heartbeat(&mut self, every: Duration, interrupted: &dyn Fn()) {
        if self.link.is_open() && self.link.since_last_tx() < every {
            return;
        }
        if let Err(e) = self.check_in(interrupted) {
            tracing::warn!("dome heartbeat: {e:#}");
        }
    }
}

fn refused(code: ErrorCode, wanted: Wanted, link: &Link) -> Error {
    Error::device(
        DeviceErrorKind::Refused,
        format!(
            "dome controller refused {:?} ({code:?}): {}",
            wanted.command(),
            link.path().display()
        ),
    )
}

fn unexpected(reply: &Reply) -> Error {
    Error::device(DeviceErrorKind::Protocol, format!("unexpected reply {reply:?}"))
}

impl Dome for SerialDome {
    fn info(&self) -> DomeInfo {
        self.info.clone()
    }

    fn light_on(&mut self, channel: usize, level: u16) -> Result<()> {
        if channel >= self.info.channels {
            return Err(Error::device(
                DeviceErrorKind::Refused,
                format!("no light {channel}: the dome has {}", self.info.channels),
            ));
        }
        let channel =
            u16::try_from(channel).map_err(|_| Error::device(DeviceErrorKind::Refused, "channel out of range"))?;
        if level == 0 {
            return self.switch(Wanted::AllOff);
        }
        self.switch(Wanted::Alone { channel, level })
    }

    fn all_off(&mut self) -> Result<()> {
        self.switch(Wanted::AllOff)
    }

    fn settle_us(&self) -> u32 {
        self.settle_us
    }

    fn confirm(&mut self) -> Result<bool> {
        SerialDome::confirm(self)
    }
}

impl Drop for SerialDome {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            stop.send(()).ok();
        }
        if let Some(heartbeat) = self.heartbeat.take() {
            heartbeat.join().ok();
        }
        // Leave nothing lit; the watchdog would do it too, but later.
        let mut session = self.shared.lock();
        if session.link.is_open() {
            if let Err(e) = session.link.transact(&Command::AllOff) {
                tracing::warn!("dome: lights not confirmed off on close: {e:#}");
            }
        }
    }
}
