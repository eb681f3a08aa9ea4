//! The transitions the pipeline stages ask for. Each checks that the job is still the
//! session's current one (a resume replaces it), updates the table, writes the record
//! and publishes an event, in that order, so what a client sees is always on disk.

use std::sync::Arc;
use std::time::Instant;

use serde_json::json;

use super::{ema, lock, Daemon, Entry, Job};
use crate::capture::FrameCheck;
use crate::daemon::record::{now_ms, State};

impl Daemon {
    /// Apply `f` to the entry of `job` if the job is still the session's current one.
    pub(super) fn transition(&self, name: &str, job: Option<&Job>, f: impl FnOnce(&mut Entry)) -> bool {
        {
            let mut map = lock(&self.sessions);
            let Some(e) = map.get_mut(name) else { return false };
            if let Some(j) = job {
                if !Arc::ptr_eq(&e.cancel, &j.cancel) {
                    return false;
                }
            }
            f(e);
            e.record.updated_unix_ms = now_ms();
        }
        self.persist(name);
        self.publish_session(name);
        true
    }

    /// A stage starts on `job`. Returns false when the job is stale or cancelled (a
    /// cancelled one is marked so), in which case the stage drops it.
    pub fn begin(&self, job: &Job, state: State) -> bool {
        if job.cancelled() {
            self.cancelled(job);
            return false;
        }
        self.transition(&job.name, Some(job), |e| {
            e.record.state = state;
            e.stage_started = Some(Instant::now());
            if state == State::Capturing {
                e.run_frames = 0;
                e.run_started = None;
                e.record.timings_s.clear();
            }
        })
    }

    /// A stage stopped because `job` was cancelled. On shutdown the record keeps its
    /// state so the next start resumes the session.
    pub fn cancelled(&self, job: &Job) {
        if self.is_shutting_down() {
            return;
        }
        self.transition(&job.name, Some(job), |e| {
            if e.record.state != State::Done {
                e.record.state = State::Cancelled;
            }
        });
    }

    /// A stage failed on `job`.
    pub fn fail(&self, job: &Job, line: String) {
        if self.is_shutting_down() && job.cancelled() {
            return;
        }
        tracing::warn!("session {}: {line}", job.name);
        self.transition(&job.name, Some(job), |e| {
            e.record.state = State::Failed;
            e.record.error = Some(line);
        });
    }

    /// Record a stage's wall time.
    pub fn timing(&self, job: &Job, stage: &str, seconds: f64) {
        let mut map = lock(&self.sessions);
        if let Some(e) = map.get_mut(&job.name) {
            if Arc::ptr_eq(&e.cancel, &job.cancel) {
                e.record.timings_s.insert(stage.to_string(), seconds);
            }
        }
    }

    /// A frame landed (or was found on disk when resuming): its check, the live PNG.
    pub fn record_frame(
        &self,
        job: &Job,
        slot: usize,
        total: usize,
        check: FrameCheck,
        png: Option<Vec<u8>>,
        resumed: bool,
    ) {
        let mut frame_s = None;
        let ok = {
            let mut map = lock(&self.sessions);
            match map.get_mut(&job.name) {
                Some(e) if Arc::ptr_eq(&e.cancel, &job.cancel) => {
                    e.record.frames_total = total;
                    e.record.upsert_check(slot, check.clone());
                    if let Some(p) = png {
                        e.frame_png = Some(Arc::new(p));
                    }
                    if !resumed {
                        let now = Instant::now();
                        match e.run_started {
                            None => e.run_started = Some(now),
                            Some(t0) => {
                                e.run_frames += 1;
                                frame_s = Some(now.duration_since(t0).as_secs_f64() / e.run_frames as f64);
                            }
                        }
                    }
                    e.record.updated_unix_ms = now_ms();
                    true
                }
                _ => false,
            }
        };
        if !ok {
            return;
        }
        if let Some(s) = frame_s {
            let mut eta = lock(&self.eta);
            eta.frame_s = ema(eta.frame_s, s);
        }
        self.persist(&job.name);
        let data = {
            let map = lock(&self.sessions);
            map.get(&job.name).map(|e| {
                json!({
                    "slot": slot, "file": check.file, "light_id": check.light_id, "warnings": check.warnings,
                    "clipped_fraction": check.clipped_fraction, "p99_fraction": check.p99_fraction,
                    "resumed": resumed, "progress": self.progress(e),
                })
            })
        };
        if let Some(d) = data {
            self.events.publish("frame", &job.name, d);
        }
    }

    /// The live normal preview changed.
    pub fn set_preview(&self, job: &Job, png: Option<Vec<u8>>, frames: usize, note: Option<String>) {
        let mut map = lock(&self.sessions);
        let Some(e) = map.get_mut(&job.name) else { return };
        if !Arc::ptr_eq(&e.cancel, &job.cancel) {
            return;
        }
        if let Some(p) = png {
            e.preview_png = Some(Arc::new(p));
            e.preview_frames = frames;
        }
        if note.is_some() {
            e.preview_note = note;
        }
        let data = json!({"frames": e.preview_frames, "note": e.preview_note});
        drop(map);
        self.events.publish("preview", &job.name, data);
    }

    /// Every output is written.
    pub fn finish(&self, job: &Job, files: Vec<String>) {
        let done = self.transition(&job.name, Some(job), |e| {
            e.record.state = State::Done;
            e.record.files = files;
            e.record.finished_unix_ms = Some(now_ms());
        });
        if done {
            let process: f64 = lock(&self.sessions)
                .get(&job.name)
                .map(|e| {
                    ["load", "calibrate", "solve", "edges", "write", "render"]
                        .iter()
                        .filter_map(|k| e.record.timings_s.get(*k))
                        .sum()
                })
                .unwrap_or(0.0);
            let mut eta = lock(&self.eta);
            eta.process_s = ema(eta.process_s, process);
        }
    }

    pub(super) fn persist(&self, name: &str) {
        let _writer = lock(&self.persist_lock);
        let Some(rec) = lock(&self.sessions).get(name).map(|e| e.record.clone()) else {
            return;
        };
        if let Err(e) = rec.write(&self.session_dir(name)) {
            // The record on disk stays at its previous (valid) state; the journal is the
            // truth about frames, so nothing is lost.
            tracing::warn!("cannot save the record of {name}: {e}");
        }
    }

    pub(super) fn publish_session(&self, name: &str) {
        let v = lock(&self.sessions).get(name).map(|e| self.summary(e));
        if let Some(v) = v {
            self.events.publish("session", name, v);
        }
    }
}
