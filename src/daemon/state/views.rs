//! What clients see of a session: summaries, full views with progress and ETA, the
//! live PNGs, and the daemon's health.

use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::sync::Arc;

use serde_json::{json, Value};

use super::{lock, not_found, Daemon, Entry};
use crate::daemon::names;
use crate::daemon::record::{Source, State};
use crate::daemon::refusal::Refusal;

impl Daemon {
    pub(super) fn progress(&self, e: &Entry) -> Value {
        let r = &e.record;
        let eta = *lock(&self.eta);
        let capture = matches!(r.source, Source::Capture { .. });
        let stage_elapsed = e.stage_started.map_or(0.0, |t| t.elapsed().as_secs_f64());
        let frames_left = r.frames_total.saturating_sub(r.frames_done) as f64;
        let run_rate = e
            .run_started
            .filter(|_| e.run_frames > 0)
            .map(|t| t.elapsed().as_secs_f64() / e.run_frames as f64);
        let frame_s = run_rate.or(eta.frame_s);
        let process_s = eta.process_s;
        let (fraction, eta_s) = match r.state {
            State::Done => (1.0, Some(0.0)),
            State::Queued | State::Capturing if capture => {
                let f = if r.frames_total == 0 {
                    0.0
                } else {
                    0.7 * r.frames_done as f64 / r.frames_total as f64
                };
                let eta_s = frame_s.zip(process_s).map(|(fs, ps)| frames_left * fs + ps);
                (f, eta_s)
            }
            State::Calibrating | State::Solving | State::Rendering => {
                let base = if capture { 0.7 } else { 0.0 };
                let step = match r.state {
                    State::Calibrating => 0.0,
                    State::Solving => 0.4,
                    _ => 0.8,
                };
                let since = if r.state == State::Calibrating {
                    stage_elapsed
                } else {
                    0.0
                };
                (
                    base + (1.0 - base) * step,
                    process_s.map(|p| (p * (1.0 - step) - since).max(0.0)),
                )
            }
            _ => {
                let f = if capture && r.frames_total > 0 {
                    0.7 * r.frames_done as f64 / r.frames_total as f64
                } else {
                    0.0
                };
                (f, None)
            }
        };
        json!({
            "fraction": fraction,
            "frames_done": r.frames_done,
            "frames_total": r.frames_total,
            "eta_s": eta_s,
            "cancel_requested": r.state.is_active() && e.cancel.load(Ordering::SeqCst),
        })
    }

    pub(super) fn summary(&self, e: &Entry) -> Value {
        let r = &e.record;
        let warnings: usize = r.checks.iter().filter(|c| !c.check.warnings.is_empty()).count();
        json!({
            "name": r.name,
            "kind": match r.source { Source::Capture { .. } => "capture", Source::Replay { .. } => "replay" },
            "state": r.state,
            "error": r.error,
            "progress": self.progress(e),
            "frames_with_warnings": warnings,
            "created_unix_ms": r.created_unix_ms,
            "updated_unix_ms": r.updated_unix_ms,
            "finished_unix_ms": r.finished_unix_ms,
            "runs": r.runs,
            "has_frame": e.frame_png.is_some(),
            "has_preview": e.preview_png.is_some(),
        })
    }

    pub(super) fn view(&self, e: &Entry) -> Value {
        let mut v = self.summary(e);
        let r = &e.record;
        v["source"] = serde_json::to_value(&r.source).unwrap_or(Value::Null);
        v["styles"] = json!(r.styles);
        v["checks"] = serde_json::to_value(&r.checks).unwrap_or(Value::Null);
        v["files"] = json!(r.files);
        v["timings_s"] = json!(r.timings_s);
        v["preview"] = json!({"frames": e.preview_frames, "note": e.preview_note});
        v
    }

    pub fn list(&self) -> Value {
        let map = lock(&self.sessions);
        let mut all: Vec<&Entry> = map.values().collect();
        all.sort_by_key(|e| std::cmp::Reverse(e.record.created_unix_ms));
        Value::Array(all.into_iter().map(|e| self.summary(e)).collect())
    }

    pub fn get(&self, name: &str) -> Result<Value, Refusal> {
        names::session_name(name)?;
        lock(&self.sessions)
            .get(name)
            .map(|e| self.view(e))
            .ok_or_else(|| not_found(name))
    }

    /// The state of a session, if it exists.
    pub fn state_of(&self, name: &str) -> Option<State> {
        lock(&self.sessions).get(name).map(|e| e.record.state)
    }

    pub fn frame_png(&self, name: &str) -> Result<Arc<Vec<u8>>, Refusal> {
        names::session_name(name)?;
        let map = lock(&self.sessions);
        let e = map.get(name).ok_or_else(|| not_found(name))?;
        e.frame_png
            .clone()
            .ok_or_else(|| Refusal::NotFound(format!("session {name} has no live frame yet")))
    }

    pub fn preview_png(&self, name: &str) -> Result<Arc<Vec<u8>>, Refusal> {
        names::session_name(name)?;
        let map = lock(&self.sessions);
        let e = map.get(name).ok_or_else(|| not_found(name))?;
        e.preview_png.clone().ok_or_else(|| {
            Refusal::NotFound(
                e.preview_note
                    .clone()
                    .unwrap_or_else(|| format!("session {name} has no normal preview yet")),
            )
        })
    }

    pub fn health(&self) -> Value {
        let counts = {
            let map = lock(&self.sessions);
            let mut c: BTreeMap<String, usize> = BTreeMap::new();
            for e in map.values() {
                *c.entry(format!("{:?}", e.record.state).to_lowercase()).or_default() += 1;
            }
            c
        };
        let probe = self.root.join(format!(".health-{}", std::process::id()));
        let writable = std::fs::write(&probe, b"ok").is_ok();
        std::fs::remove_file(&probe).ok();
        let stages = self.stages.report();
        let all_alive = stages.values().all(|&a| a);
        json!({
            "status": if all_alive && writable && !self.is_shutting_down() { "ok" } else { "degraded" },
            "version": env!("CARGO_PKG_VERSION"),
            "uptime_s": self.started.elapsed().as_secs_f64(),
            "output_root": self.root,
            "output_root_writable": writable,
            "queue": {"capture": self.capture_tx.len(), "replay": self.replay_tx.len(), "capacity": self.config.queue_capacity},
            "stages": stages,
            "sessions": counts,
            "events": self.events.latest(),
            "shutting_down": self.is_shutting_down(),
        })
    }
}
