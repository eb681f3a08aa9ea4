//! The pipeline: six stage threads joined by bounded crossbeam channels.
//!
//! ```text
//! capture queue ─> capture ─frames─> store ─frames─> preview ─┐
//!                  (owns the devices; capture::run            ├─> calibrate ─> solve ─> render
//!                   writes + journals each frame)             │   (load, lights) (ps)   (styles, done)
//! replay queue ───────────────────────────────────────────────┘
//! ```
//!
//! Every channel is bounded, so a slow stage holds back the one before it instead of
//! piling frames up in memory: frames queue at most [`FRAME_QUEUE`] deep, whole stacks
//! at most one deep between the processing stages. Because each stage is its own thread,
//! the next session can capture while the previous one solves. Cancellation is a flag per
//! job, checked by `capture::run` between frames and by every stage before it starts.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use crossbeam_channel::{bounded, Receiver, Sender};

use super::devices::{OwnedDevices, StationCalibration};
use super::state::{Daemon, Job};
use crate::capture::FrameCheck;
use crate::ps::SolveOptions;
use crate::rgbn::Rgbn;
use crate::stack::Lights;
use crate::stack::{FrameMeta, Image16, Stack};
use crate::Result;

/// Frames in flight between capture, store and preview.
pub const FRAME_QUEUE: usize = 8;
/// Whole stacks (or RGBN images) in flight between the processing stages.
pub const STACK_QUEUE: usize = 1;

/// One landed frame on its way to the store and the preview.
#[derive(Debug)]
pub struct FrameMsg {
    pub job: Arc<Job>,
    pub slot: usize,
    pub total: usize,
    pub meta: FrameMeta,
    pub image: Image16,
    pub white_level: u16,
    /// Computed by the capture runner; `None` for frames re-read when resuming.
    pub check: Option<FrameCheck>,
    /// Found on disk from an earlier run rather than just taken.
    pub resumed: bool,
}

/// What flows from capture to the processing stages.
#[derive(Debug)]
pub enum Msg {
    Frame(Box<FrameMsg>),
    /// Every planned frame of the job is on disk.
    Captured(Arc<Job>),
}

/// A loaded stack with its lights, on its way to the solver.
#[derive(Debug)]
pub struct Solvable {
    pub job: Arc<Job>,
    pub stack: Stack,
    pub lights: Lights,
    pub solve: SolveOptions,
    pub files: Vec<String>,
}

/// A solved image on its way to the renderer.
#[derive(Debug)]
pub struct Renderable {
    pub job: Arc<Job>,
    pub rgbn: Rgbn,
    pub files: Vec<String>,
    pub report: serde_json::Value,
}

/// The stages, in pipeline order.
pub const STAGES: [&str; 6] = ["capture", "store", "preview", "calibrate", "solve", "render"];

/// Whether each stage thread is still running (a panicking stage shows as dead in
/// `/api/health` instead of silently stalling the pipeline).
#[derive(Debug)]
pub struct StageHealth {
    alive: [AtomicBool; 6],
}

impl Default for StageHealth {
    fn default() -> Self {
        Self {
            alive: std::array::from_fn(|_| AtomicBool::new(false)),
        }
    }
}

impl StageHealth {
    pub fn report(&self) -> BTreeMap<&'static str, bool> {
        STAGES
            .iter()
            .zip(&self.alive)
            .map(|(n, a)| (*n, a.load(Ordering::SeqCst)))
            .collect()
    }
}

/// Marks a stage alive for as long as its thread runs, panics included.
pub struct AliveGuard<'a>(&'a AtomicBool);

impl<'a> AliveGuard<'a> {
    pub fn new(health: &'a StageHealth, stage: &str) -> Self {
        let i = STAGES.iter().position(|s| *s == stage).unwrap_or(0);
        health.alive[i].store(true, Ordering::SeqCst);
        Self(&health.alive[i])
    }
}

impl Drop for AliveGuard<'_> {
    fn drop(&mut self) {
        self.0.store(false, Ordering::SeqCst);
    }
}

/// The receiving ends of the two job queues, created before the daemon so that it can
/// hold the sending ends.
#[derive(Debug)]
pub struct Queues {
    pub capture_tx: Sender<Arc<Job>>,
    pub capture_rx: Receiver<Arc<Job>>,
    pub replay_tx: Sender<Arc<Job>>,
    pub replay_rx: Receiver<Arc<Job>>,
}

impl Queues {
    pub fn new(capacity: usize) -> Self {
        let (capture_tx, capture_rx) = bounded(capacity);
        let (replay_tx, replay_rx) = bounded(capacity);
        Self {
            capture_tx,
            capture_rx,
            replay_tx,
            replay_rx,
        }
    }
}

fn spawn(name: &str, f: impl FnOnce() + Send + 'static) -> Result<()> {
    std::thread::Builder::new()
        .name(format!("rgbn-{name}"))
        .spawn(f)
        .map(|_| ())
        .map_err(|e| crate::Error::Invalid(format!("cannot start the {name} stage: {e}")))
}

/// Start every stage thread. They run until the process ends.
pub fn start(
    daemon: &Arc<Daemon>,
    devices: OwnedDevices,
    cal: StationCalibration,
    capture_rx: Receiver<Arc<Job>>,
    replay_rx: Receiver<Arc<Job>>,
) -> Result<()> {
    let (to_store, store_rx) = bounded::<Msg>(FRAME_QUEUE);
    let (to_preview, preview_rx) = bounded::<Msg>(FRAME_QUEUE);
    let (to_calibrate, calibrate_rx) = bounded::<Msg>(FRAME_QUEUE);
    let (to_solve, solve_rx) = bounded::<Solvable>(STACK_QUEUE);
    let (to_render, render_rx) = bounded::<Renderable>(STACK_QUEUE);
    let cal = Arc::new(cal);
    let d = daemon.clone();
    spawn("capture", move || {
        super::capture_stage::run(&d, devices, &capture_rx, &to_store)
    })?;
    let d = daemon.clone();
    spawn("store", move || super::frame_stages::store(&d, &store_rx, &to_preview))?;
    let (d, c) = (daemon.clone(), cal.clone());
    spawn("preview", move || {
        super::frame_stages::preview(&d, &c, &preview_rx, &to_calibrate)
    })?;
    let (d, c) = (daemon.clone(), cal);
    spawn("calibrate", move || {
        super::process_stages::calibrate(&d, &c, &calibrate_rx, &replay_rx, &to_solve)
    })?;
    let d = daemon.clone();
    spawn("solve", move || super::process_stages::solve(&d, &solve_rx, &to_render))?;
    let d = daemon.clone();
    spawn("render", move || super::process_stages::render(&d, &render_rx))?;
    Ok(())
}
