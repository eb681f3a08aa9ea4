//! A session as the daemon remembers it: `<output_root>/<name>/daemon.json`.
//!
//! The record is rewritten atomically at every state change and after every frame, so
//! after a crash it says what the session was doing. It is *not* the truth about frames:
//! the capture journal is (a frame counts only when its journal line vouches for its
//! bytes), and `frames_done` is recomputed from the journal when the daemon starts.
//!
//! Layout of a session folder:
//!
//! ```text
//! <name>/daemon.json   this record
//! <name>/session/      the capture: manifest.json, journal.jsonl, dark.png, 001.png, ...
//! <name>/results/      lights, normals, albedo, rgbn.exr, one PNG per style, report.json
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::capture::FrameCheck;
use crate::stack::manifest::CapturePlan;
use crate::stack::session;
use crate::{atomic, Error, Result};

pub const RECORD: &str = "daemon.json";
pub const SESSION_DIR: &str = "session";
pub const RESULTS_DIR: &str = "results";
/// Bumped when an older daemon would misread a newer record.
pub const RECORD_SCHEMA: u32 = 1;

/// Where a session is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum State {
    /// Waiting for the devices (captures) or the processing stages (replays).
    Queued,
    Capturing,
    Calibrating,
    Solving,
    Rendering,
    /// Every output is written.
    Done,
    /// A stage failed; `error` says why. Resumable once the cause is fixed.
    Failed,
    /// The operator cancelled it. Resumable.
    Cancelled,
    /// Found unfinished at start-up with `auto_resume` off. Resumable.
    Interrupted,
}

impl State {
    /// Queued or in one of the stages.
    pub fn is_active(self) -> bool {
        matches!(
            self,
            Self::Queued | Self::Capturing | Self::Calibrating | Self::Solving | Self::Rendering
        )
    }

    /// May be resumed by the operator.
    pub fn is_resumable(self) -> bool {
        matches!(self, Self::Failed | Self::Cancelled | Self::Interrupted)
    }
}

/// What a session processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Source {
    /// Capture with the station's devices, then process.
    Capture { plan: CapturePlan },
    /// Process a recorded input folder (relative to the output root).
    Replay { path: String },
}

/// The persisted record of one session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionRecord {
    pub schema: u32,
    pub name: String,
    pub source: Source,
    pub styles: Vec<String>,
    pub state: State,
    #[serde(default)]
    pub error: Option<String>,
    pub created_unix_ms: u64,
    pub updated_unix_ms: u64,
    #[serde(default)]
    pub finished_unix_ms: Option<u64>,
    /// How many times the session was started (1 + resumes).
    pub runs: u32,
    pub frames_total: usize,
    pub frames_done: usize,
    /// Per-frame exposure checks, in slot order.
    #[serde(default)]
    pub checks: Vec<SlotCheck>,
    /// Output files under `results/`, once done.
    #[serde(default)]
    pub files: Vec<String>,
    /// Wall time of each stage of the last run, seconds.
    #[serde(default)]
    pub timings_s: BTreeMap<String, f64>,
}

/// A frame's check, tied to its slot in the plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlotCheck {
    pub slot: usize,
    #[serde(flatten)]
    pub check: FrameCheck,
}

impl SessionRecord {
    pub fn new(name: &str, source: Source, styles: Vec<String>) -> Self {
        let now = now_ms();
        let frames_total = match &source {
            Source::Capture { plan } => plan.lights.len() + usize::from(plan.dark_frame),
            Source::Replay { .. } => 0,
        };
        Self {
            schema: RECORD_SCHEMA,
            name: name.to_string(),
            source,
            styles,
            state: State::Queued,
            error: None,
            created_unix_ms: now,
            updated_unix_ms: now,
            finished_unix_ms: None,
            runs: 0,
            frames_total,
            frames_done: 0,
            checks: Vec::new(),
            files: Vec::new(),
            timings_s: BTreeMap::new(),
        }
    }

    /// Insert or replace the check of `slot`, keeping slot order.
    pub fn upsert_check(&mut self, slot: usize, check: FrameCheck) {
        match self.checks.binary_search_by_key(&slot, |c| c.slot) {
            Ok(i) => self.checks[i].check = check,
            Err(i) => self.checks.insert(i, SlotCheck { slot, check }),
        }
        self.frames_done = self.checks.len();
    }

    pub fn write(&self, dir: &Path) -> Result<()> {
        atomic::write_json(&dir.join(RECORD), self)
    }

    pub fn read(dir: &Path) -> Result<Self> {
        let p = dir.join(RECORD);
        let text = std::fs::read_to_string(&p).map_err(|e| Error::io("cannot read session record", &p, e))?;
        let r: Self =
            serde_json::from_str(&text).map_err(|e| Error::format(format!("bad session record: {e}"), &p, None))?;
        if r.schema > RECORD_SCHEMA {
            return Err(Error::format(
                format!("record schema {} is newer than this daemon ({RECORD_SCHEMA})", r.schema),
                &p,
                None,
            ));
        }
        Ok(r)
    }
}

/// Milliseconds since the Unix epoch.
pub fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

/// Every session record under `root`, oldest first, with `frames_done` recomputed from
/// the capture journal and stale temporary files (left by a crash mid-write) removed.
/// A folder whose record cannot be read is skipped with a warning, never deleted.
pub fn scan(root: &Path) -> Result<Vec<SessionRecord>> {
    let rd = std::fs::read_dir(root).map_err(|e| Error::io("cannot read output root", root, e))?;
    let mut out = Vec::new();
    for entry in rd.flatten() {
        let dir = entry.path();
        if !dir.join(RECORD).is_file() {
            continue;
        }
        let mut rec = match SessionRecord::read(&dir) {
            Ok(r) => r,
            Err(e) => {
                tracing::warn!("skipping {}: {e}", dir.display());
                continue;
            }
        };
        if dir.file_name().and_then(|n| n.to_str()) != Some(rec.name.as_str()) {
            tracing::warn!("skipping {}: its record names {:?}", dir.display(), rec.name);
            continue;
        }
        remove_stale_temporaries(&dir, 3);
        if matches!(rec.source, Source::Capture { .. }) && rec.state != State::Done {
            let landed = session::read_journal(&dir.join(SESSION_DIR))?;
            let slots: Vec<usize> = landed.iter().map(|e| e.slot).collect();
            // Checks of frames the journal does not vouch for are dropped with them.
            rec.checks.retain(|c| slots.contains(&c.slot));
            rec.frames_done = landed.len();
        }
        out.push(rec);
    }
    out.sort_by(|a, b| (a.created_unix_ms, &a.name).cmp(&(b.created_unix_ms, &b.name)));
    Ok(out)
}

/// Remove `.NAME.tmp-PID` files that `atomic::write` leaves when killed mid-write, in
/// `dir` and its sub-folders down to `depth` levels (symlinks not followed). They are
/// never read as valid (nothing looks for hidden names); this only reclaims space.
fn remove_stale_temporaries(dir: &Path, depth: usize) {
    let Ok(rd) = std::fs::read_dir(dir) else { return };
    for e in rd.flatten() {
        let name = e.file_name();
        let name = name.to_string_lossy();
        let is_dir = e.file_type().map(|t| t.is_dir()).unwrap_or(false);
        if is_dir && depth > 0 {
            remove_stale_temporaries(&e.path(), depth - 1);
        } else if !is_dir && name.starts_with('.') && name.contains(".tmp-") {
            if let Err(err) = std::fs::remove_file(e.path()) {
                tracing::warn!("cannot remove stale {}: {err}", e.path().display());
            }
        }
    }
}

/// One operator-readable line for an error and its causes; a full disk is called that.
pub fn error_line(stage: &str, e: &(dyn std::error::Error + 'static)) -> String {
    let mut parts = vec![e.to_string()];
    let mut full = false;
    let mut cur: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(err) = cur {
        if let Some(io) = err.downcast_ref::<std::io::Error>() {
            full |= io.kind() == std::io::ErrorKind::StorageFull || io.raw_os_error() == Some(28);
        }
        if let Some(src) = err.source() {
            let s = src.to_string();
            if !parts.iter().any(|p| p.contains(&s)) {
                parts.push(s);
            }
        }
        cur = err.source();
    }
    let msg = parts.join(": ");
    if full {
        format!("{stage}: disk full: {msg}; free space and resume the session")
    } else {
        format!("{stage}: {msg}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scan_finds_records_and_removes_stale_temporaries_only() {
        let d = tempfile::tempdir().unwrap();
        let s = d.path().join("a");
        std::fs::create_dir_all(s.join("session/truth")).unwrap();
        let mut r = SessionRecord::new(
            "a",
            Source::Capture {
                plan: CapturePlan::all_lights(3, 1000),
            },
            vec![],
        );
        r.state = State::Capturing;
        r.frames_done = 3;
        r.write(&s).unwrap();
        std::fs::write(s.join("session/truth/.rgbn.exr.tmp-77"), b"half").unwrap();
        std::fs::write(s.join("session/keep.png"), b"x").unwrap();
        std::fs::create_dir_all(d.path().join("not-a-session")).unwrap();
        let found = scan(d.path()).unwrap();
        assert_eq!(found.len(), 1);
        assert_eq!(found[0].frames_done, 0, "no journal: no frame counts as landed");
        assert!(!s.join("session/truth/.rgbn.exr.tmp-77").exists());
        assert!(s.join("session/keep.png").exists());
    }

    #[test]
    fn disk_full_is_named() {
        let e = Error::io("cannot write", "/x/003.png", std::io::Error::from_raw_os_error(28));
        let line = error_line("capture", &e);
        assert!(
            line.starts_with("capture: disk full: cannot write: /x/003.png: "),
            "{line}"
        );
        assert!(line.contains("No space left on device"), "{line}");
        let other = error_line("solve", &Error::Invalid("bad".into()));
        assert_eq!(other, "solve: bad");
    }

    #[test]
    fn record_round_trip_and_checks_stay_sorted() {
        let d = tempfile::tempdir().unwrap();
        let mut r = SessionRecord::new(
            "a",
            Source::Capture {
                plan: CapturePlan::all_lights(3, 1000),
            },
            vec!["toon".into()],
        );
        assert_eq!(r.frames_total, 4);
        let chk = |f: &str| FrameCheck {
            file: f.into(),
            light_id: None,
            clipped_fraction: 0.0,
            p99_fraction: 0.5,
            warnings: vec![],
        };
        r.upsert_check(2, chk("002.png"));
        r.upsert_check(0, chk("dark.png"));
        r.upsert_check(2, chk("002.png"));
        assert_eq!(r.checks.iter().map(|c| c.slot).collect::<Vec<_>>(), [0, 2]);
        assert_eq!(r.frames_done, 2);
        r.write(d.path()).unwrap();
        assert_eq!(SessionRecord::read(d.path()).unwrap(), r);
    }
}
