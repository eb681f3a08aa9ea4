//! The daemon's shared state: every session it knows, the queues into the pipeline, and
//! the transitions the HTTP side and the stages ask for.
//!
//! One mutex guards the session table; nothing slow happens under it except creating a
//! session folder. Records are written through a second lock that serialises writers,
//! each writing the newest snapshot, so the file on disk never goes back in time.
//! A job carries its own cancel flag; a resume makes a new flag, so a stale job still
//! sitting in a queue from before the resume is recognised and dropped by the stages.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use crossbeam_channel::{Sender, TrySendError};
use serde::Deserialize;
use serde_json::{json, Value};

mod stage_api;
mod views;

use super::config::{check_style, StationConfig};
use super::devices::DeviceSummary;
use super::events::EventLog;
use super::names;
use super::record::{now_ms, SessionRecord, Source, State, RESULTS_DIR, SESSION_DIR};
use super::refusal::Refusal;
use super::stages::StageHealth;
use crate::stack::manifest::CapturePlan;

/// Longest light list a session may ask for.
pub const MAX_LIGHTS: usize = 1000;
/// Longest exposure a session may ask for (µs).
pub const MAX_EXPOSURE_US: u32 = 60_000_000;

/// `POST /api/sessions`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreateSession {
    pub name: String,
    /// Dome channels in capture order; default: every channel.
    #[serde(default)]
    pub lights: Option<Vec<usize>>,
    #[serde(default)]
    pub exposure_us: Option<u32>,
    #[serde(default)]
    pub styles: Option<Vec<String>>,
    #[serde(default)]
    pub dark_frame: Option<bool>,
}

/// `POST /api/replays`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreateReplay {
    pub name: String,
    /// A recorded input folder, relative to the output root.
    pub source: String,
    #[serde(default)]
    pub styles: Option<Vec<String>>,
}

/// One unit of work travelling down the pipeline.
#[derive(Debug)]
pub struct Job {
    pub name: String,
    pub source: Source,
    pub styles: Vec<String>,
    pub cancel: Arc<AtomicBool>,
}

impl Job {
    pub fn cancelled(&self) -> bool {
        self.cancel.load(Ordering::SeqCst)
    }
}

#[derive(Debug)]
struct Entry {
    record: SessionRecord,
    cancel: Arc<AtomicBool>,
    frame_png: Option<Arc<Vec<u8>>>,
    preview_png: Option<Arc<Vec<u8>>>,
    preview_frames: usize,
    preview_note: Option<String>,
    /// Frames captured in this run and when the first of them started.
    run_frames: usize,
    run_started: Option<Instant>,
    stage_started: Option<Instant>,
}

impl Entry {
    fn new(record: SessionRecord) -> Self {
        Self {
            record,
            cancel: Arc::new(AtomicBool::new(false)),
            frame_png: None,
            preview_png: None,
            preview_frames: 0,
            preview_note: None,
            run_frames: 0,
            run_started: None,
            stage_started: None,
        }
    }
}

/// Running averages that turn progress into an ETA.
#[derive(Debug, Default, Clone, Copy)]
struct Eta {
    frame_s: Option<f64>,
    process_s: Option<f64>,
}

pub(super) fn ema(old: Option<f64>, new: f64) -> Option<f64> {
    Some(old.map_or(new, |o| 0.7 * o + 0.3 * new))
}

/// Clears the daemon's devices-busy flag when dropped; see [`Daemon::devices_in_use`].
#[derive(Debug)]
pub struct DevicesInUse<'a>(&'a AtomicBool);

impl Drop for DevicesInUse<'_> {
    fn drop(&mut self) {
        self.0.store(false, Ordering::SeqCst);
    }
}

/// The daemon's state, shared by the HTTP side and the stage threads.
pub struct Daemon {
    pub config: StationConfig,
    root: PathBuf,
    sessions: Mutex<BTreeMap<String, Entry>>,
    persist_lock: Mutex<()>,
    pub events: EventLog,
    capture_tx: Sender<Arc<Job>>,
    replay_tx: Sender<Arc<Job>>,
    pub devices: DeviceSummary,
    pub stages: StageHealth,
    started: Instant,
    shutting_down: AtomicBool,
    /// True while the capture stage runs a capture (the devices are in use). Not the
    /// sessions' state: a capture stopped by a shutdown keeps "capturing" on record so
    /// the next start resumes it.
    devices_busy: AtomicBool,
    eta: Mutex<Eta>,
}

impl std::fmt::Debug for Daemon {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Daemon").field("root", &self.root).finish()
    }
}

pub(super) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Daemon {
    /// A daemon over `root` (canonical) with the given queues and known sessions.
    pub fn new(
        config: StationConfig,
        root: PathBuf,
        capture_tx: Sender<Arc<Job>>,
        replay_tx: Sender<Arc<Job>>,
        devices: DeviceSummary,
        records: Vec<SessionRecord>,
    ) -> Self {
        let sessions = records.into_iter().map(|r| (r.name.clone(), Entry::new(r))).collect();
        Self {
            config,
            root,
            sessions: Mutex::new(sessions),
            persist_lock: Mutex::new(()),
            events: EventLog::new(),
            capture_tx,
            replay_tx,
            devices,
            stages: StageHealth::default(),
            started: Instant::now(),
            shutting_down: AtomicBool::new(false),
            devices_busy: AtomicBool::new(false),
            eta: Mutex::new(Eta::default()),
        }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn session_dir(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }

    pub fn capture_dir(&self, name: &str) -> PathBuf {
        self.root.join(name).join(SESSION_DIR)
    }

    pub fn results_dir(&self, name: &str) -> PathBuf {
        self.root.join(name).join(RESULTS_DIR)
    }

    pub fn is_shutting_down(&self) -> bool {
        self.shutting_down.load(Ordering::SeqCst)
    }

    fn styles(&self, asked: Option<Vec<String>>) -> Result<Vec<String>, Refusal> {
        let styles = asked.unwrap_or_else(|| self.config.session_defaults.styles.clone());
        let mut out: Vec<String> = Vec::new();
        for s in styles {
            check_style(&s)?;
            if !out.contains(&s) {
                out.push(s);
            }
        }
        Ok(out)
    }

    /// Queue a new capture session.
    pub fn create(&self, req: CreateSession) -> Result<Value, Refusal> {
        names::session_name(&req.name)?;
        let styles = self.styles(req.styles)?;
        let channels = self.devices.dome.channels;
        let lights = req.lights.unwrap_or_else(|| (0..channels).collect());
        if lights.is_empty() || lights.len() > MAX_LIGHTS {
            return Err(Refusal::BadRequest(format!(
                "lights must list 1 to {MAX_LIGHTS} dome channels"
            )));
        }
        if let Some(bad) = lights.iter().find(|&&l| l >= channels) {
            return Err(Refusal::BadRequest(format!(
                "light {bad} does not exist: the dome has channels 0 to {}",
                channels.saturating_sub(1)
            )));
        }
        let mut seen = vec![false; channels];
        for &l in &lights {
            if std::mem::replace(&mut seen[l], true) {
                return Err(Refusal::BadRequest(format!("light {l} is listed twice")));
            }
        }
        let exposure_us = req.exposure_us.unwrap_or(self.config.session_defaults.exposure_us);
        if exposure_us == 0 || exposure_us > MAX_EXPOSURE_US {
            return Err(Refusal::BadRequest(format!(
                "exposure_us must be between 1 and {MAX_EXPOSURE_US}"
            )));
        }
        let plan = CapturePlan {
            lights,
            exposure_us,
            level: self.config.dome.level,
            dark_frame: req.dark_frame.unwrap_or(self.config.session_defaults.dark_frame),
            retries: self.config.session_defaults.retries,
        };
        self.admit(SessionRecord::new(&req.name, Source::Capture { plan }, styles))
    }

    /// Queue the replay of a recorded folder under the output root.
    pub fn replay(&self, req: CreateReplay) -> Result<Value, Refusal> {
        names::session_name(&req.name)?;
        let styles = self.styles(req.styles)?;
        let rel = names::relative_path(&req.source)?;
        let real = names::resolve_existing(&self.root, &rel)
            .map_err(|_| Refusal::NotFound(format!("no folder {:?} under the output root", req.source)))?;
        crate::stack::input::detect(&real)?;
        let path = rel.to_string_lossy().into_owned();
        self.admit(SessionRecord::new(&req.name, Source::Replay { path }, styles))
    }

    fn queue_for(&self, source: &Source) -> &Sender<Arc<Job>> {
        match source {
            Source::Capture { .. } => &self.capture_tx,
            Source::Replay { .. } => &self.replay_tx,
        }
    }

    fn send_job(&self, job: Arc<Job>) -> Result<(), Refusal> {
        if self.is_shutting_down() {
            return Err(Refusal::Unavailable("the daemon is shutting down".into()));
        }
        match self.queue_for(&job.source).try_send(job) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(_)) => Err(Refusal::Unavailable(format!(
                "the queue is full ({} sessions waiting); try again later",
                self.config.queue_capacity
            ))),
            Err(TrySendError::Disconnected(_)) => Err(Refusal::Unavailable("the pipeline has stopped".into())),
        }
    }

    fn admit(&self, mut rec: SessionRecord) -> Result<Value, Refusal> {
        let mut map = lock(&self.sessions);
        let dir = self.session_dir(&rec.name);
        if map.contains_key(&rec.name) || dir.exists() {
            return Err(Refusal::Conflict(format!(
                "a session named {:?} already exists",
                rec.name
            )));
        }
        rec.runs = 1;
        let entry = Entry::new(rec);
        let job = Arc::new(Job {
            name: entry.record.name.clone(),
            source: entry.record.source.clone(),
            styles: entry.record.styles.clone(),
            cancel: entry.cancel.clone(),
        });
        std::fs::create_dir(&dir).map_err(|e| Refusal::Internal(format!("cannot create {}: {e}", dir.display())))?;
        let undo = |why: Refusal| {
            std::fs::remove_dir_all(&dir).ok();
            why
        };
        entry
            .record
            .write(&dir)
            .map_err(|e| undo(Refusal::Internal(super::record::error_line("create", &e))))?;
        self.send_job(job).map_err(undo)?;
        let view = self.view(&entry);
        let name = entry.record.name.clone();
        map.insert(name.clone(), entry);
        drop(map);
        self.events.publish("session", &name, view.clone());
        Ok(view)
    }

    /// Queue sessions interrupted by a crash (at start-up, with `auto_resume`).
    pub fn resume_interrupted(&self) {
        let names: Vec<String> = lock(&self.sessions)
            .values()
            .filter(|e| e.record.state.is_active())
            .map(|e| e.record.name.clone())
            .collect();
        for name in names {
            let res = if self.config.auto_resume {
                self.requeue(&name, true)
            } else {
                Err(Refusal::Conflict("auto_resume is off".into()))
            };
            if let Err(why) = res {
                tracing::warn!("session {name} was interrupted and waits for a resume: {why}");
                self.transition(&name, None, |e| e.record.state = State::Interrupted);
            } else {
                tracing::info!("resuming interrupted session {name}");
            }
        }
    }

    /// Resume a failed, cancelled or interrupted session. Resuming one that is already
    /// queued or running changes nothing and says so.
    pub fn resume(&self, name: &str) -> Result<Value, Refusal> {
        names::session_name(name)?;
        {
            let map = lock(&self.sessions);
            let e = map.get(name).ok_or_else(|| not_found(name))?;
            if e.record.state.is_active() {
                let mut v = self.view(e);
                v["already"] = json!("the session is already queued or running");
                return Ok(v);
            }
            if e.record.state == State::Done {
                return Err(Refusal::Conflict(format!("session {name} is already done")));
            }
        }
        self.requeue(name, false)?;
        self.get(name)
    }

    fn requeue(&self, name: &str, after_crash: bool) -> Result<(), Refusal> {
        let mut map = lock(&self.sessions);
        let e = map.get_mut(name).ok_or_else(|| not_found(name))?;
        if !after_crash && !e.record.state.is_resumable() {
            return Err(Refusal::Conflict(format!("session {name} cannot be resumed now")));
        }
        let cancel = Arc::new(AtomicBool::new(false));
        let job = Arc::new(Job {
            name: name.to_string(),
            source: e.record.source.clone(),
            styles: e.record.styles.clone(),
            cancel: cancel.clone(),
        });
        self.send_job(job)?;
        e.cancel = cancel;
        e.record.state = State::Queued;
        e.record.error = None;
        e.record.runs += 1;
        e.record.updated_unix_ms = now_ms();
        e.run_frames = 0;
        e.run_started = None;
        drop(map);
        self.persist(name);
        self.publish_session(name);
        Ok(())
    }

    /// Ask a session to stop. A queued one stops at once; a running one at the next
    /// frame or stage boundary, with every light off and the session resumable.
    pub fn cancel(&self, name: &str) -> Result<Value, Refusal> {
        names::session_name(name)?;
        let mut map = lock(&self.sessions);
        let e = map.get_mut(name).ok_or_else(|| not_found(name))?;
        match e.record.state {
            State::Cancelled => {}
            s if !s.is_active() => {
                return Err(Refusal::Conflict(
                    format!("session {name} is {s:?}, not running").to_lowercase(),
                ));
            }
            State::Queued => {
                e.cancel.store(true, Ordering::SeqCst);
                e.record.state = State::Cancelled;
                e.record.updated_unix_ms = now_ms();
            }
            _ => e.cancel.store(true, Ordering::SeqCst),
        }
        drop(map);
        self.persist(name);
        self.publish_session(name);
        self.get(name)
    }

    /// Stop taking work and cancel what runs, leaving every record as it was on disk so
    /// the next start resumes it.
    pub fn shutdown(&self) {
        self.shutting_down.store(true, Ordering::SeqCst);
        for e in lock(&self.sessions).values() {
            e.cancel.store(true, Ordering::SeqCst);
        }
    }

    /// True while the capture stage is running a capture (the devices are busy).
    pub fn capturing(&self) -> bool {
        self.devices_busy.load(Ordering::SeqCst)
    }

    /// Mark the devices busy until the returned guard drops (the capture stage holds it
    /// around each capture, so a shutdown waits for the light to go off and no longer).
    pub fn devices_in_use(&self) -> DevicesInUse<'_> {
        self.devices_busy.store(true, Ordering::SeqCst);
        DevicesInUse(&self.devices_busy)
    }
}

pub(super) fn not_found(name: &str) -> Refusal {
    Refusal::NotFound(format!("no session named {name:?}"))
}
