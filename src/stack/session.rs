//! The session directory: `manifest.json`, `dark.png`, `001.png`…, and `journal.jsonl`.
//!
//! Every frame is written atomically (temporary name, fsync, rename) *before* its journal
//! line is appended and synced. After a crash the journal lists exactly the frames that
//! are complete on disk; a torn last line is ignored, and a frame file whose length or
//! checksum disagrees with its journal line is not taken as valid. Resuming re-takes
//! whatever the journal does not vouch for.

use std::fs::{self, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::image_io::{self, LoadOptions};
use super::manifest::Manifest;
use super::{Frame, FrameKind, FrameMeta, Image16, Stack};
use crate::{atomic, Error, Result};

pub const MANIFEST: &str = "manifest.json";
pub const JOURNAL: &str = "journal.jsonl";

const CRC32: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// One journal line: a frame that landed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JournalEntry {
    #[serde(flatten)]
    pub meta: FrameMeta,
    /// Position in the plan (dark = 0 when there is one).
    pub slot: usize,
    pub bytes: u64,
    pub crc32: u32,
}

/// File name of light frame `k` (0-based) in a session: `001.png`, `002.png`, ...
pub fn light_file_name(k: usize) -> String {
    format!("{:03}.png", k + 1)
}

/// A session being written.
#[derive(Debug)]
pub struct SessionWriter {
    dir: PathBuf,
    journal: fs::File,
    entries: Vec<JournalEntry>,
}

impl SessionWriter {
    /// Create a new session, or reopen an existing one to resume it. The manifest is
    /// written only when the directory has none, so a resume never rewrites the plan.
    pub fn open(dir: &Path, manifest: &Manifest) -> Result<Self> {
        atomic::create_dir(dir)?;
        let mpath = dir.join(MANIFEST);
        if mpath.exists() {
            let existing = Manifest::read(&mpath)?;
            if existing.plan != manifest.plan || existing.width != manifest.width || existing.height != manifest.height
            {
                return Err(Error::Invalid(format!(
                    "{} already holds a different session (plan or size differs); choose a new directory",
                    dir.display()
                )));
            }
        } else {
            manifest.write(&mpath)?;
        }
        let entries = read_journal(dir)?;
        let jpath = dir.join(JOURNAL);
        // Rewrite the journal without any torn tail before appending to it.
        let mut clean = String::new();
        for e in &entries {
            clean.push_str(&journal_line(e)?);
        }
        atomic::write(&jpath, clean.as_bytes())?;
        let journal = OpenOptions::new()
            .append(true)
            .open(&jpath)
            .map_err(|e| Error::io("cannot open journal", &jpath, e))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            journal,
            entries,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Frames already landed (valid on disk), in slot order.
    pub fn entries(&self) -> &[JournalEntry] {
        &self.entries
    }

    pub fn has_slot(&self, slot: usize) -> bool {
        self.entries.iter().any(|e| e.slot == slot)
    }

    /// Write a frame atomically, then journal it.
    pub fn add_frame(&mut self, slot: usize, meta: FrameMeta, image: &Image16) -> Result<()> {
        if self.has_slot(slot) {
            return Err(Error::Invalid(format!("slot {slot} already captured")));
        }
        let bytes = image_io::encode_png16(image)?;
        let path = self.dir.join(&meta.file);
        atomic::write(&path, &bytes)?;
        let entry = JournalEntry {
            meta,
            slot,
            bytes: bytes.len() as u64,
            crc32: CRC32.checksum(&bytes),
        };
        let line = journal_line(&entry)?;
        let jpath = self.dir.join(JOURNAL);
        self.journal
            .write_all(line.as_bytes())
            .and_then(|()| self.journal.sync_data())
            .map_err(|e| Error::io("cannot append to journal", &jpath, e))?;
        self.entries.push(entry);
        Ok(())
    }

    /// Mark the session complete: the manifest gets the frame list.
    pub fn finish(&mut self) -> Result<Manifest> {
        let mpath = self.dir.join(MANIFEST);
        let mut m = Manifest::read(&mpath)?;
        let mut entries = self.entries.clone();
        entries.sort_by_key(|e| e.slot);
        m.frames = entries.into_iter().map(|e| e.meta).collect();
        m.complete = true;
        m.write(&mpath)?;
        Ok(m)
    }
}

fn journal_line(e: &JournalEntry) -> Result<String> {
    let mut s = serde_json::to_string(e).map_err(|e| Error::Invalid(format!("journal: {e}")))?;
    s.push('\n');
    Ok(s)
}

/// The journal's valid entries: parsed lines whose frame file exists with the recorded
/// length and checksum. A torn or corrupt line, or a frame that fails the check, ends
/// trust at that point only for that frame.
pub fn read_journal(dir: &Path) -> Result<Vec<JournalEntry>> {
    let jpath = dir.join(JOURNAL);
    let text = match fs::read(&jpath) {
        Ok(b) => String::from_utf8_lossy(&b).into_owned(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(Error::io("cannot read journal", &jpath, e)),
    };
    let mut out: Vec<JournalEntry> = Vec::new();
    for line in text.lines() {
        let Ok(e) = serde_json::from_str::<JournalEntry>(line) else {
            tracing::warn!("ignoring a torn journal line in {}", jpath.display());
            continue;
        };
        let ok = fs::read(dir.join(&e.meta.file))
            .map(|b| b.len() as u64 == e.bytes && CRC32.checksum(&b) == e.crc32)
            .unwrap_or(false);
        if !ok {
            tracing::warn!(
                "frame {} does not match its journal entry; it will be re-taken",
                e.meta.file
            );
            continue;
        }
        out.retain(|x| x.slot != e.slot);
        out.push(e);
    }
    out.sort_by_key(|e| e.slot);
    Ok(out)
}

/// Load a session directory into a dark-subtracted [`Stack`]. Works on complete sessions
/// and on interrupted ones (the journal's frames).
pub fn read_stack(dir: &Path) -> Result<(Stack, Manifest)> {
    let manifest = Manifest::read(&dir.join(MANIFEST))?;
    let metas: Vec<FrameMeta> = if manifest.complete {
        manifest.frames.clone()
    } else {
        read_journal(dir)?.into_iter().map(|e| e.meta).collect()
    };
    // Frames decode in parallel: a PNG decodes on one core, and one by one a 96-frame
    // session took 0.75–0.95 s to load on two cores where the solve takes 0.07 s.
    let loaded: Vec<(FrameMeta, Image16)> = metas
        .into_par_iter()
        .filter(|meta| meta.kind != FrameKind::Ambient)
        .map(|meta| {
            let loaded = image_io::load(&dir.join(&meta.file), LoadOptions::default())?;
            Ok((meta, loaded.image))
        })
        .collect::<Result<_>>()?;
    let mut dark: Option<Image16> = None;
    let mut frames = Vec::new();
    for (meta, image) in loaded {
        match meta.kind {
            FrameKind::Dark => dark = Some(image),
            FrameKind::Light => frames.push(Frame { meta, image }),
            FrameKind::Ambient => {}
        }
    }
    if frames.is_empty() {
        return Err(Error::Invalid(format!(
            "session {} has no light frames yet",
            dir.display()
        )));
    }
    let mut stack = Stack::new(frames, manifest.white_level)?;
    if let Some(d) = dark {
        stack.subtract_dark(d)?;
    }
    stack.focal_px = manifest.focal_px;
    Ok((stack, manifest))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stack::devices::{CameraInfo, DomeInfo};
    use crate::stack::manifest::{CapturePlan, SCHEMA_VERSION};

    fn manifest() -> Manifest {
        Manifest {
            schema_version: SCHEMA_VERSION,
            name: "t".into(),
            created_unix_s: 0,
            camera: CameraInfo {
                backend: "test".into(),
                name: "t".into(),
                width: 4,
                height: 3,
                channels: 1,
                white_level: 4095,
                focal_px: None,
            },
            dome: DomeInfo {
                backend: "test".into(),
                name: "t".into(),
                channels: 2,
                firmware: None,
                protocol_version: None,
            },
            plan: CapturePlan::all_lights(2, 1000),
            width: 4,
            height: 3,
            channels: 1,
            white_level: 4095,
            focal_px: None,
            complete: false,
            frames: vec![],
            extra: Default::default(),
        }
    }

    fn meta(file: &str, kind: FrameKind, light: Option<usize>) -> FrameMeta {
        FrameMeta {
            file: file.into(),
            kind,
            light_id: light,
            exposure_us: 1000,
            timestamp_us: 0,
        }
    }

    fn img(v: u16) -> Image16 {
        Image16 {
            width: 4,
            height: 3,
            channels: 1,
            data: vec![v; 12],
        }
    }

    #[test]
    fn resume_after_torn_journal_and_corrupt_frame() {
        let dir = tempfile::tempdir().unwrap();
        let m = manifest();
        {
            let mut w = SessionWriter::open(dir.path(), &m).unwrap();
            w.add_frame(0, meta("dark.png", FrameKind::Dark, None), &img(10))
                .unwrap();
            w.add_frame(1, meta("001.png", FrameKind::Light, Some(0)), &img(100))
                .unwrap();
        }
        // A torn journal tail and a frame whose bytes were damaged after journaling.
        let jp = dir.path().join(JOURNAL);
        let mut j = fs::read_to_string(&jp).unwrap();
        j.push_str("{\"file\":\"002.p");
        fs::write(&jp, j).unwrap();
        let w = SessionWriter::open(dir.path(), &m).unwrap();
        assert_eq!(w.entries().len(), 2);
        fs::write(dir.path().join("001.png"), b"garbage").unwrap();
        drop(w);
        let mut w = SessionWriter::open(dir.path(), &m).unwrap();
        assert_eq!(w.entries().len(), 1, "a corrupt frame is not valid");
        w.add_frame(1, meta("001.png", FrameKind::Light, Some(0)), &img(100))
            .unwrap();
        w.add_frame(2, meta("002.png", FrameKind::Light, Some(1)), &img(200))
            .unwrap();
        w.finish().unwrap();
        let (stack, man) = read_stack(dir.path()).unwrap();
        assert!(man.complete);
        assert_eq!(stack.len(), 2);
        assert_eq!(stack.frames[1].image.data[0], 190);
    }

    #[test]
    fn a_different_plan_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        SessionWriter::open(dir.path(), &manifest()).unwrap();
        let mut other = manifest();
        other.plan.exposure_us = 5;
        assert!(SessionWriter::open(dir.path(), &other).is_err());
    }
}
