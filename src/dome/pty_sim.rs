//! The dome controller's real logic (`rgbn-controller`) behind a pseudo-terminal, with
//! faults injected on the bytes, so that the serial dome is tested byte for byte
//! without hardware.
//!
//! The controller runs on a host [`Board`] in a thread that owns the pty master. The
//! slave is reached through a symlink at a stable path ([`PtySim::path`]), which the
//! simulator re-points when it "unplugs" the port, exactly like a udev symlink after a
//! replug. Like an Arduino-style board, the controller reboots (and banners) whenever a
//! client opens the port.
//!
//! Fault injection, all drawn from one seeded RNG so a failing run can be replayed:
//! garble or drop a fraction of the bytes in each direction, delay replies, reset the
//! controller at chosen commands, and close and reopen the port at chosen commands.
//! "Command N" counts intact light-changing commands (light, all-off, strobe, arm, and
//! their retries) as the controller receives them: heartbeats and status queries do not
//! count, so that a fault lands while the host is switching lights, where a brown-out
//! from LED inrush current would.
#![cfg(unix)]

use std::collections::VecDeque;
use std::io::{ErrorKind, Read as _, Write as _};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rand::{Rng as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use rgbn_controller::protocol::{Command, Decoder};
use rgbn_controller::{Board, Config, Controller};
use serialport::{SerialPort, TTYPort};

use crate::error::DeviceErrorKind;
use crate::{Error, Result};

/// What to simulate.
#[derive(Debug, Clone, PartialEq)]
pub struct PtySimOptions {
    pub channels: u16,
    /// Fraction of bytes (each direction) replaced by another value.
    pub garble: f64,
    /// Fraction of bytes (each direction) lost.
    pub drop: f64,
    /// Every reply leaves this long after the command arrived.
    pub delay_ms: u64,
    /// Reset the controller when these light-changing commands arrive (1-based).
    pub reset_at: Vec<u64>,
    /// Close and reopen the port when these light-changing commands arrive (1-based).
    pub reopen_at: Vec<u64>,
    pub seed: u64,
    /// The controller's watchdog, on-time cap and firmware version.
    pub config: Config,
    /// Reboot the controller when a client opens the port (DTR reset).
    pub reset_on_open: bool,
    /// Where to create the stable symlink; `None` makes one in a fresh temp folder.
    pub link_path: Option<PathBuf>,
}

impl Default for PtySimOptions {
    fn default() -> Self {
        Self {
            channels: 64,
            garble: 0.0,
            drop: 0.0,
            delay_ms: 0,
            reset_at: Vec::new(),
            reopen_at: Vec::new(),
            seed: 0,
            config: Config::DEFAULT,
            reset_on_open: true,
            link_path: None,
        }
    }
}

/// The controller's outputs as the LEDs would show them.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LightsView {
    /// Level of every channel.
    pub levels: Vec<u16>,
    /// How many times the controller has booted (1 after start).
    pub boots: u64,
}

impl LightsView {
    /// The lit channels, in order.
    pub fn lit(&self) -> Vec<usize> {
        (0..self.levels.len()).filter(|&i| self.levels[i] > 0).collect()
    }

    /// The one lit channel, if exactly one is lit.
    pub fn sole_lit(&self) -> Option<usize> {
        match self.lit()[..] {
            [only] => Some(only),
            _ => None,
        }
    }
}

/// What the simulator did to the bytes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct SimStats {
    pub bytes_to_controller: u64,
    pub bytes_to_host: u64,
    pub garbled_to_controller: u64,
    pub dropped_to_controller: u64,
    pub garbled_to_host: u64,
    pub dropped_to_host: u64,
    /// Intact light-changing commands received (what `reset_at` / `reopen_at` count).
    pub commands: u64,
    pub resets: u64,
    pub reopens: u64,
    pub client_opens: u64,
}

/// Called on the simulator thread with the new levels each time the outputs change,
/// before the reply to the command that changed them is sent.
pub type Observer = Box<dyn Fn(&[u16]) + Send>;

struct Shared {
    lights: Mutex<LightsView>,
    stats: Mutex<SimStats>,
    trigger_in: AtomicBool,
    trigger_pulses: AtomicU64,
    reset_requested: AtomicBool,
    stop: AtomicBool,
}

/// A cheap handle on the simulated controller's outputs, for a simulated camera.
#[derive(Clone)]
pub struct LightProbe(Arc<Shared>);

impl LightProbe {
    pub fn lights(&self) -> LightsView {
        self.0.lights.lock().unwrap_or_else(PoisonError::into_inner).clone()
    }
}

impl std::fmt::Debug for LightProbe {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_tuple("LightProbe").field(&self.lights()).finish()
    }
}

/// A running simulated dome. Dropping it stops the controller and removes the symlink.
pub struct PtySim {
    path: PathBuf,
    temp_dir: Option<PathBuf>,
    /// Whether `path` is our symlink (and so ours to remove), not a real device.
    owns_link: bool,
    shared: Arc<Shared>,
    thread: Option<JoinHandle<Result<()>>>,
}

impl std::fmt::Debug for PtySim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PtySim")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl PtySim {
    /// Start the simulator thread.
    ///
    /// # Errors
    /// When no pseudo-terminal can be made or the symlink cannot be written.
    pub fn start(opts: PtySimOptions) -> Result<Self> {
        Self::start_observed(opts, None)
    }

    /// Like [`PtySim::start`], calling `observer` whenever the lights change.
    ///
    /// # Errors
    /// When no pseudo-terminal can be made or the symlink cannot be written.
    pub fn start_observed(opts: PtySimOptions, observer: Option<Observer>) -> Result<Self> {
        if !(0.0..=1.0).contains(&opts.garble) || !(0.0..=1.0).contains(&opts.drop) {
            return Err(Error::Invalid(format!(
                "fault fractions must be within 0..=1 (garble {}, drop {})",
                opts.garble, opts.drop
            )));
        }
        let (path, temp_dir) = match &opts.link_path {
            Some(p) => (p.clone(), None),
            None => {
                let dir = unique_temp_dir()?;
                (dir.join("port"), Some(dir))
            }
        };
        let master = open_pty(&path)?;
        Self::spawn(opts, observer, path, Box::new(master), temp_dir, true)
    }

    /// Run the simulated controller on a real serial port instead of a pty: for the
    /// loopback test level, two adaptors wired TX to RX, with the serial dome on the
    /// other one. The port is never removed or reopened; `reopen_at` is ignored.
    ///
    /// # Errors
    /// When the port cannot be opened.
    pub fn serve_on(port: &Path, baud_rate: u32, opts: PtySimOptions) -> Result<Self> {
        let name = port.to_string_lossy().into_owned();
        let master = serialport::new(name, baud_rate)
            .timeout(Duration::from_millis(1))
            .open()
            .map_err(|e| {
                Error::device(
                    DeviceErrorKind::Disconnected,
                    format!("cannot open serial port: {e}: {}", port.display()),
                )
            })?;
        Self::spawn(opts, None, port.to_path_buf(), master, None, false)
    }

    fn spawn(
        opts: PtySimOptions,
        observer: Option<Observer>,
        path: PathBuf,
        master: Box<dyn SerialPort>,
        temp_dir: Option<PathBuf>,
        is_pty: bool,
    ) -> Result<Self> {
        let shared = Arc::new(Shared {
            lights: Mutex::new(LightsView {
                levels: vec![0; usize::from(opts.channels)],
                boots: 1,
            }),
            stats: Mutex::new(SimStats::default()),
            trigger_in: AtomicBool::new(false),
            trigger_pulses: AtomicU64::new(0),
            reset_requested: AtomicBool::new(false),
            stop: AtomicBool::new(false),
        });
        let link = is_pty.then(|| path.clone());
        let mut sim = Simulator::new(opts, Arc::clone(&shared), observer, link, master);
        let thread = std::thread::Builder::new()
            .name("dome-sim".into())
            .spawn(move || sim.run())
            .map_err(|e| Error::device(DeviceErrorKind::Other, format!("no sim thread: {e}")))?;
        Ok(Self {
            path,
            temp_dir,
            owns_link: is_pty,
            shared,
            thread: Some(thread),
        })
    }

    /// The stable path a client opens (a symlink to the current pty slave).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The controller's outputs right now.
    pub fn lights(&self) -> LightsView {
        self.probe().lights()
    }

    pub fn probe(&self) -> LightProbe {
        LightProbe(Arc::clone(&self.shared))
    }

    pub fn stats(&self) -> SimStats {
        *self.shared.stats.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Drive the simulated flash-sync input (true while the "shutter" is open).
    pub fn set_trigger_in(&self, high: bool) {
        self.shared.trigger_in.store(high, Ordering::SeqCst);
    }

    /// Reset the controller at the next turn of its loop, whatever the host is doing
    /// (e.g. in the middle of an exposure).
    pub fn reset_controller(&self) {
        self.shared.reset_requested.store(true, Ordering::SeqCst);
    }

    /// Rising edges seen on the trigger output.
    pub fn trigger_pulses(&self) -> u64 {
        self.shared.trigger_pulses.load(Ordering::SeqCst)
    }

    /// Whether the simulator thread has stopped (it only does on error or stop).
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// Stop the simulator and report whether it ran without error.
    ///
    /// # Errors
    /// The error that stopped the simulator thread, if any.
    pub fn stop(mut self) -> Result<()> {
        self.shutdown()
    }

    fn shutdown(&mut self) -> Result<()> {
        self.shared.stop.store(true, Ordering::SeqCst);
        let result = match self.thread.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(Error::device(DeviceErrorKind::Other, "dome-sim thread panicked")),
            None => Ok(()),
        };
        if self.owns_link {
            std::fs::remove_file(&self.path).ok();
        }
        if let Some(dir) = self.temp_dir.take() {
            std::fs::remove_dir(&dir).ok();
        }
        result
    }
}

impl Drop for PtySim {
    fn drop(&mut self) {
        if let Err(e) = self.shutdown() {
            tracing::warn!("dome-sim: {e:#}");
        }
    }
}

fn unique_temp_dir() -> Result<PathBuf> {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let n = NEXT.fetch_add(1, Ordering::SeqCst);
    let dir = std::env::temp_dir().join(format!("rgbn-dome-sim-{}-{n}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| Error::io("cannot create folder", &dir, e))?;
    Ok(dir)
}

/// A new pty pair, the symlink at `link` pointed at its slave. The slave fd is closed:
/// the client opens it by path, and the master sees whether anyone has it open.
fn open_pty(link: &Path) -> Result<TTYPort> {
    let (mut master, slave) = TTYPort::pair()
        .map_err(|e| Error::device(DeviceErrorKind::Other, format!("cannot make a pseudo-terminal: {e}")))?;
    let Some(slave_path) = slave.name() else {
        return Err(Error::device(DeviceErrorKind::Other, "pty slave has no name"));
    };
    drop(slave);
    master
        .set_timeout(Duration::from_millis(1))
        .map_err(|e| Error::device(DeviceErrorKind::Other, format!("pty timeout: {e}")))?;
    // Replace the symlink atomically, so a client never finds the path missing.
    let tmp = link.with_extension("new");
    std::fs::remove_file(&tmp).ok();
    std::os::unix::fs::symlink(&slave_path, &tmp).map_err(|e| Error::io("cannot create symlink", &tmp, e))?;
    std::fs::rename(&tmp, link).map_err(|e| Error::io("cannot place symlink", link, e))?;
    Ok(master)
}

/// The host's stand-in for the dome's hardware.
struct HostBoard {
    levels: Vec<u16>,
    trigger_out: bool,
    shared: Arc<Shared>,
    start: Instant,
    rng: ChaCha8Rng,
}

impl Board for HostBoard {
    fn channel_count(&self) -> u16 {
        u16::try_from(self.levels.len()).unwrap_or(u16::MAX)
    }
    fn set_level(&mut self, channel: u16, level: u16) {
        if let Some(l) = self.levels.get_mut(usize::from(channel)) {
            *l = level;
        }
    }
    fn set_trigger_out(&mut self, high: bool) {
        if high && !self.trigger_out {
            self.shared.trigger_pulses.fetch_add(1, Ordering::SeqCst);
        }
        self.trigger_out = high;
    }
    fn trigger_in(&mut self) -> bool {
        self.shared.trigger_in.load(Ordering::SeqCst)
    }
    fn now_us(&mut self) -> u64 {
        u64::try_from(self.start.elapsed().as_micros()).unwrap_or(u64::MAX)
    }
    fn random_u16(&mut self) -> u16 {
        self.rng.random()
    }
}

struct Simulator {
    opts: PtySimOptions,
    shared: Arc<Shared>,
    observer: Option<Observer>,
    /// The symlink to re-point on a simulated replug; `None` on a real port.
    link: Option<PathBuf>,
    master: Box<dyn SerialPort>,
    controller: Controller<HostBoard>,
    rng: ChaCha8Rng,
    /// Sees the same (faulted) bytes as the controller, to count commands.
    watch: Decoder,
    outgoing: VecDeque<(Instant, u8)>,
    connected: bool,
    published: Vec<u16>,
    stats: SimStats,
}

impl Simulator {
    fn new(
        opts: PtySimOptions,
        shared: Arc<Shared>,
        observer: Option<Observer>,
        link: Option<PathBuf>,
        master: Box<dyn SerialPort>,
    ) -> Self {
        let board = HostBoard {
            levels: vec![0; usize::from(opts.channels)],
            trigger_out: false,
            shared: Arc::clone(&shared),
            start: Instant::now(),
            rng: ChaCha8Rng::seed_from_u64(opts.seed ^ 0x5EED_B007),
        };
        let controller = Controller::new(board, opts.config);
        let published = controller.levels().to_vec();
        Self {
            rng: ChaCha8Rng::seed_from_u64(opts.seed),
            opts,
            shared,
            observer,
            link,
            master,
            controller,
            watch: Decoder::new(),
            outgoing: VecDeque::new(),
            connected: false,
            published,
            stats: SimStats::default(),
        }
    }

    fn run(&mut self) -> Result<()> {
        let mut buf = [0u8; 256];
        while !self.shared.stop.load(Ordering::SeqCst) {
            match self.master.read(&mut buf) {
                Ok(n) => {
                    self.client_present();
                    for &byte in &buf[..n] {
                        self.receive_from_host(byte)?;
                    }
                }
                Err(e) if e.kind() == ErrorKind::TimedOut => self.client_present(),
                Err(_) => {
                    // No slave fd open: nobody has the port. Bytes sent now are lost.
                    self.connected = false;
                    self.outgoing.clear();
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
            if self.shared.reset_requested.swap(false, Ordering::SeqCst) {
                self.stats.resets += 1;
                self.reset();
            }
            self.controller.poll();
            self.publish();
            self.flush_due();
            *self.shared.stats.lock().unwrap_or_else(PoisonError::into_inner) = self.stats;
        }
        Ok(())
    }

    fn client_present(&mut self) {
        if self.connected {
            return;
        }
        self.connected = true;
        self.stats.client_opens += 1;
        self.watch.reset();
        if self.opts.reset_on_open {
            self.reset();
        }
    }

    fn reset(&mut self) {
        let banner = self.controller.reset().to_vec();
        self.shared.lights.lock().unwrap_or_else(PoisonError::into_inner).boots += 1;
        self.publish();
        self.queue(&banner);
    }

    fn receive_from_host(&mut self, byte: u8) -> Result<()> {
        self.stats.bytes_to_controller += 1;
        if self.rng.random_bool(self.opts.drop) {
            self.stats.dropped_to_controller += 1;
            return Ok(());
        }
        let byte = if self.rng.random_bool(self.opts.garble) {
            self.stats.garbled_to_controller += 1;
            byte ^ self.rng.random_range(1..=255u8)
        } else {
            byte
        };
        let changes_lights = matches!(
            self.watch.push(byte),
            Some(Ok(payload)) if Command::parse(payload).is_ok_and(|(_, c)| c.changes_lights())
        );
        if changes_lights {
            self.stats.commands += 1;
            let n = self.stats.commands;
            if self.opts.reset_at.contains(&n) {
                // The board browns out as the command lands: the command is lost.
                self.stats.resets += 1;
                self.reset();
                return Ok(());
            }
            if self.opts.reopen_at.contains(&n) {
                self.stats.reopens += 1;
                return self.reopen();
            }
        }
        if let Some(reply) = self.controller.receive(byte) {
            let reply = reply.to_vec();
            // The lights change before the ack leaves, as on the board.
            self.publish();
            self.queue(&reply);
        }
        Ok(())
    }

    /// Unplug and replug: the client's fd dies, a new pty appears under the same path.
    fn reopen(&mut self) -> Result<()> {
        let Some(link) = &self.link else {
            return Ok(());
        };
        self.master = Box::new(open_pty(link)?);
        self.connected = false;
        self.outgoing.clear();
        self.watch.reset();
        Ok(())
    }

    fn queue(&mut self, frame: &[u8]) {
        let due = Instant::now() + Duration::from_millis(self.opts.delay_ms);
        self.outgoing.extend(frame.iter().map(|&b| (due, b)));
    }

    fn flush_due(&mut self) {
        let now = Instant::now();
        let mut out = Vec::new();
        while let Some(&(due, byte)) = self.outgoing.front() {
            if due > now {
                break;
            }
            self.outgoing.pop_front();
            self.stats.bytes_to_host += 1;
            if self.rng.random_bool(self.opts.drop) {
                self.stats.dropped_to_host += 1;
                continue;
            }
            if self.rng.random_bool(self.opts.garble) {
                self.stats.garbled_to_host += 1;
                out.push(byte ^ self.rng.random_range(1..=255u8));
            } else {
                out.push(byte);
            }
        }
        if !out.is_empty() && self.master.write_all(&out).is_err() {
            // The client closed the port mid-write; the bytes are lost, as on a wire.
            self.connected = false;
        }
    }

    fn publish(&mut self) {
        let levels = self.controller.levels();
        if levels == self.published.as_slice() {
            return;
        }
        self.published.clear();
        self.published.extend_from_slice(levels);
        self.shared
            .lights
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .levels
            .clone_from(&self.published);
        if let Some(observer) = &self.observer {
            observer(&self.published);
        }
    }
}
