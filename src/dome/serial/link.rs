//! One protocol client over one port: sequence numbers, retries with backoff, banner
//! handshake, and boot-id tracking. It knows nothing of what the lights should be; the
//! session above it decides that.

use std::io::{ErrorKind, Read as _, Write as _};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rgbn_protocol::{encode_command, Banner, Command, Decoder, Reply, MAX_FRAME_LEN, PROTOCOL_VERSION};
use serialport::{ClearBuffer, SerialPort};

use super::SerialOptions;
use crate::error::DeviceErrorKind;
use crate::{Error, Result};

/// How long one `read` may block: short, so that reply deadlines are kept to within a
/// few milliseconds.
const READ_POLL: Duration = Duration::from_millis(2);

/// A command or handshake gives up once the controller has been silent for its timeout;
/// while the controller keeps answering (with frames the line garbles), it keeps trying
/// for up to this many times the timeout.
const TIMEOUT_WHILE_HEARD: u32 = 8;

/// Counters that say how rough the line has been.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct LinkStats {
    /// Commands that got a reply.
    pub commands: u64,
    /// Commands re-sent because no reply came in time.
    pub retries: u64,
    /// Frames from the controller dropped for a bad CRC, bad stuffing or length.
    pub bad_frames: u64,
    /// Controller resets noticed (new boot id).
    pub resets: u64,
    /// Times the port was opened after the first.
    pub reopens: u64,
}

pub(super) struct Link {
    path: PathBuf,
    opts: SerialOptions,
    port: Option<Box<dyn SerialPort>>,
    decoder: Decoder,
    rx: [u8; 256],
    rx_pos: usize,
    rx_len: usize,
    next_seq: u16,
    banner: Option<Banner>,
    boot_id: Option<u16>,
    reset_noticed: bool,
    last_tx: Instant,
    /// When a byte last came from the controller.
    last_heard: Instant,
    /// A frame from the controller was lost to the line since the flag was last cleared:
    /// the reply awaited may have been it, so waiting longer is useless.
    frame_lost: bool,
    opened_once: bool,
    pub(super) stats: LinkStats,
}

/// Whether an exchange begun at `start` with `limit` should give up at `now`: the
/// controller has been silent for `limit`, or has answered only garbage for
/// [`TIMEOUT_WHILE_HEARD`] times it.
fn gives_up(start: Instant, last_heard: Instant, limit: Duration, now: Instant) -> bool {
    let silent = now.saturating_duration_since(last_heard.max(start));
    silent >= limit || now.saturating_duration_since(start) >= limit * TIMEOUT_WHILE_HEARD
}

impl Link {
    pub(super) fn new(path: &Path, opts: SerialOptions) -> Self {
        Self {
            path: path.to_path_buf(),
            opts,
            port: None,
            decoder: Decoder::new(),
            rx: [0; 256],
            rx_pos: 0,
            rx_len: 0,
            next_seq: 1,
            banner: None,
            boot_id: None,
            reset_noticed: false,
            last_tx: Instant::now(),
            last_heard: Instant::now(),
            frame_lost: false,
            opened_once: false,
            stats: LinkStats::default(),
        }
    }

    pub(super) fn path(&self) -> &Path {
        &self.path
    }

    pub(super) fn is_open(&self) -> bool {
        self.port.is_some()
    }

    pub(super) fn banner(&self) -> Option<&Banner> {
        self.banner.as_ref()
    }

    pub(super) fn since_last_tx(&self) -> Duration {
        self.last_tx.elapsed()
    }

    /// True once per controller reset noticed since the last call.
    pub(super) fn take_reset_noticed(&mut self) -> bool {
        std::mem::take(&mut self.reset_noticed)
    }

    pub(super) fn close(&mut self) {
        self.port = None;
    }

    /// Open the port by path (a replugged adaptor comes back under the same path, or
    /// the same udev symlink) and wait for the controller's banner.
    pub(super) fn connect(&mut self) -> Result<()> {
        self.close();
        let name = self.path.to_string_lossy().into_owned();
        let port = serialport::new(name, self.opts.baud_rate)
            .timeout(READ_POLL)
            .open()
            .map_err(|e| {
                let kind = match e.kind() {
                    serialport::ErrorKind::NoDevice => DeviceErrorKind::Disconnected,
                    serialport::ErrorKind::Io(ErrorKind::NotFound) => DeviceErrorKind::Disconnected,
                    _ => DeviceErrorKind::Other,
                };
                Error::device(kind, format!("cannot open serial port: {e}: {}", self.path.display()))
            })?;
        self.port = Some(port);
        if let Some(port) = self.port.as_mut() {
            // Ptys and some adaptors refuse modem lines; boards that reset on DTR get
            // the reset either way when the port opens.
            port.write_data_terminal_ready(true).ok();
            port.clear(ClearBuffer::Input).ok();
        }
        if self.opened_once {
            self.stats.reopens += 1;
        }
        self.opened_once = true;
        self.decoder.reset();
        self.rx_pos = 0;
        self.rx_len = 0;
        self.handshake()
    }

    /// Boards may be rebooting when the port opens (DTR reset) and miss a `Hello`, so
    /// keep asking, with backoff, until a banner comes: ours or the unsolicited boot one.
    fn handshake(&mut self) -> Result<()> {
        let start = Instant::now();
        let limit = Duration::from_millis(self.opts.banner_timeout_ms);
        let base = Duration::from_millis(self.opts.reply_timeout_ms);
        let mut wait = base;
        loop {
            let seq = self.take_seq();
            self.send(seq, &Command::Hello)?;
            if let Some(Reply::Banner(banner)) = self.await_reply(seq, wait, true)? {
                return self.accept_banner(banner);
            }
            if gives_up(start, self.last_heard, limit, Instant::now()) {
                return Err(Error::device(
                    DeviceErrorKind::Timeout,
                    format!(
                        "no banner from the dome controller within {} ms ({} ms silent): {}",
                        start.elapsed().as_millis(),
                        Instant::now()
                            .saturating_duration_since(self.last_heard.max(start))
                            .as_millis(),
                        self.path.display()
                    ),
                ));
            }
            // A booting board is silent: ask less often. One that answers garbage is up:
            // ask again at once.
            wait = if self.last_heard > start {
                base * 2
            } else {
                (wait * 2).min(Duration::from_millis(500))
            };
        }
    }

    fn accept_banner(&mut self, banner: Banner) -> Result<()> {
        if banner.protocol_version != PROTOCOL_VERSION {
            self.close();
            return Err(Error::device(
                DeviceErrorKind::Protocol,
                format!(
                    "dome controller speaks protocol {} but rgbn speaks {PROTOCOL_VERSION}; \
                     reflash the firmware: {}",
                    banner.protocol_version,
                    self.path.display()
                ),
            ));
        }
        self.note_boot(banner.boot_id);
        self.banner = Some(banner);
        Ok(())
    }

    fn note_boot(&mut self, boot_id: u16) {
        if self.boot_id != Some(boot_id) {
            if self.boot_id.is_some() {
                self.reset_noticed = true;
                self.stats.resets += 1;
            }
            self.boot_id = Some(boot_id);
        }
    }

    fn take_seq(&mut self) -> u16 {
        let seq = self.next_seq;
        // 0 is the controller's unsolicited sequence number; hosts skip it.
        self.next_seq = self.next_seq.checked_add(1).unwrap_or(1);
        seq
    }

    /// Send `command` until a reply with its sequence number arrives or the command
    /// timeout passes. Retries reuse the sequence number, so the controller answers a
    /// repeat from memory and never runs a command twice.
    pub(super) fn transact(&mut self, command: &Command) -> Result<Reply> {
        let seq = self.take_seq();
        let start = Instant::now();
        let limit = Duration::from_millis(self.opts.command_timeout_ms);
        let base = Duration::from_millis(self.opts.reply_timeout_ms);
        let mut attempt: u32 = 0;
        loop {
            self.send(seq, command)?;
            // Gentle backoff: on a noisy line most silences are lost frames, not a slow
            // controller, so the wait grows slowly up to four times the base.
            let wait = (base + base * attempt / 4).min(base * 4);
            if let Some(reply) = self.await_reply(seq, wait, false)? {
                if let Some(state) = reply.state() {
                    self.note_boot(state.boot_id);
                }
                self.stats.commands += 1;
                return Ok(reply);
            }
            if gives_up(start, self.last_heard, limit, Instant::now()) {
                return Err(Error::device(
                    DeviceErrorKind::Timeout,
                    format!(
                        "no reply to {command:?} after {} attempts in {} ms ({} ms silent): {}",
                        attempt + 1,
                        start.elapsed().as_millis(),
                        Instant::now()
                            .saturating_duration_since(self.last_heard.max(start))
                            .as_millis(),
                        self.path.display()
                    ),
                ));
            }
            attempt += 1;
            self.stats.retries += 1;
        }
    }

    fn send(&mut self, seq: u16, command: &Command) -> Result<()> {
        let mut frame = [0u8; MAX_FRAME_LEN];
        let n = encode_command(seq, command, &mut frame)
            .map_err(|_| Error::device(DeviceErrorKind::Other, "command does not fit a frame"))?;
        let port = self.port_mut()?;
        let written = port.write_all(&frame[..n]).and_then(|()| port.flush());
        self.last_tx = Instant::now();
        written.map_err(|e| self.disconnected(&e))
    }

    fn port_mut(&mut self) -> Result<&mut Box<dyn SerialPort>> {
        let path = &self.path;
        self.port.as_mut().ok_or_else(|| {
            Error::device(
                DeviceErrorKind::Disconnected,
                format!("serial port is closed: {}", path.display()),
            )
        })
    }

    fn disconnected(&mut self, e: &std::io::Error) -> Error {
        self.close();
        Error::device(
            DeviceErrorKind::Disconnected,
            format!("serial port went away: {e}: {}", self.path.display()),
        )
    }

    /// The next byte from the port, or `None` when nothing arrived within one poll.
    fn next_byte(&mut self) -> Result<Option<u8>> {
        if self.rx_pos == self.rx_len {
            let mut rx = [0u8; 256];
            let port = self.port_mut()?;
            match port.read(&mut rx) {
                // A tty read of 0 bytes is a hangup (the device is gone).
                Ok(0) => {
                    let e = std::io::Error::new(ErrorKind::UnexpectedEof, "hangup");
                    return Err(self.disconnected(&e));
                }
                Ok(n) => {
                    self.last_heard = Instant::now();
                    self.rx[..n].copy_from_slice(&rx[..n]);
                    self.rx_pos = 0;
                    self.rx_len = n;
                }
                Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => {
                    return Ok(None);
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => return Ok(None),
                Err(e) => return Err(self.disconnected(&e)),
            }
        }
        let byte = self.rx[self.rx_pos];
        self.rx_pos += 1;
        Ok(Some(byte))
    }

    /// Read until a reply with `seq` arrives or `wait` passes. Stale replies (to
    /// earlier commands) are skipped; boot banners are noted, and returned when
    /// `want_banner` (a handshake takes either banner as the answer).
    fn await_reply(&mut self, seq: u16, wait: Duration, want_banner: bool) -> Result<Option<Reply>> {
        let deadline = Instant::now() + wait;
        self.frame_lost = false;
        loop {
            if let Some(byte) = self.next_byte()? {
                if let Some(reply) = self.take_frame(byte, seq, want_banner) {
                    return Ok(Some(reply));
                }
                // The line ate a frame, most likely the reply: ask again now rather
                // than wait out the deadline (the controller answers a repeat from
                // memory).
                if self.frame_lost && self.rx_pos == self.rx_len {
                    return Ok(None);
                }
            }
            // Checked per byte too: a line spewing garbage must not hold us past the
            // deadline.
            if Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }

    /// Feed one byte to the decoder; a reply when it completed the one we wait for.
    fn take_frame(&mut self, byte: u8, seq: u16, want_banner: bool) -> Option<Reply> {
        let parsed = match self.decoder.push(byte)? {
            Ok(payload) => Reply::parse(payload).ok(),
            Err(_) => None,
        };
        let Some((got_seq, reply)) = parsed else {
            self.stats.bad_frames += 1;
            self.frame_lost = true;
            return None;
        };
        if got_seq == 0 {
            if let Reply::Banner(banner) = reply {
                self.note_boot(banner.boot_id);
                if want_banner {
                    return Some(reply);
                }
            }
            return None;
        }
        (got_seq == seq).then_some(reply)
    }
}
