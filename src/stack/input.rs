//! Every command's `INPUT`: a session directory, an RTI folder (images + one `.lp`), a
//! DiLiGenT folder (`filenames.txt` + `light_directions.txt`), or a plain folder of images
//! in natural order. `mask.png` (or `*mask*.png`) and `light_intensities.txt` beside the
//! frames are picked up; explicit flags override them.

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use super::image_io::{self, LoadOptions};
use super::{diligent, lp, pairing, session, Frame, FrameKind, FrameMeta, Stack};
use crate::stack::{LightSource, Lights};
use crate::{Error, Result};

/// What kind of folder an input was.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum InputKind {
    Session,
    Rti,
    Diligent,
    Images,
}

/// Overrides from the command line.
#[derive(Debug, Clone, Default)]
pub struct InputOptions {
    pub load: LoadOptions,
    /// A light file (`.lp`, `lights.json`, `light_directions.txt`) to use instead of any found.
    pub lights: Option<PathBuf>,
    /// A `light_intensities.txt` to use instead of any found.
    pub intensities: Option<PathBuf>,
    /// An object mask to use instead of any found.
    pub mask: Option<PathBuf>,
}

/// A loaded input.
#[derive(Debug, Clone)]
pub struct Input {
    pub kind: InputKind,
    pub dir: PathBuf,
    pub stack: Stack,
    /// Lights that came with the input, if any.
    pub lights: Option<Lights>,
}

fn is_mask_name(name: &str) -> bool {
    name.to_ascii_lowercase().contains("mask")
}

fn list_dir(dir: &Path) -> Result<Vec<String>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io("cannot read input folder", dir, e))?;
    let mut names: Vec<String> = rd
        .filter_map(|e| e.ok())
        .filter(|e| e.file_type().map(|t| t.is_file()).unwrap_or(false))
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort_by(|a, b| image_io::natural_cmp(a, b));
    Ok(names)
}

/// Decide what kind of input `dir` is.
pub fn detect(dir: &Path) -> Result<InputKind> {
    if !dir.is_dir() {
        return Err(Error::Invalid(format!("input is not a folder: {}", dir.display())));
    }
    if dir.join(session::MANIFEST).is_file() {
        return Ok(InputKind::Session);
    }
    if dir.join("filenames.txt").is_file() && dir.join("light_directions.txt").is_file() {
        return Ok(InputKind::Diligent);
    }
    let names = list_dir(dir)?;
    let lps: Vec<&String> = names
        .iter()
        .filter(|n| n.to_ascii_lowercase().ends_with(".lp"))
        .collect();
    match lps.len() {
        0 => Ok(InputKind::Images),
        1 => Ok(InputKind::Rti),
        _ => Err(Error::Invalid(format!(
            "{} holds several .lp files ({}); pass the one to use with --lights",
            dir.display(),
            lps.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", ")
        ))),
    }
}

fn light_meta(file: &str, k: usize) -> FrameMeta {
    FrameMeta {
        file: file.to_string(),
        kind: FrameKind::Light,
        light_id: Some(k),
        exposure_us: 0,
        timestamp_us: 0,
    }
}

/// Resolve a frame name from a light file against the folder's images, the way
/// [`pairing`] matches names (directory prefixes and case tolerated); returns the path
/// and the file's own name.
fn resolve_frame(dir: &Path, images: &[String], name: &str, source: &Path) -> Result<(PathBuf, String)> {
    let direct = dir.join(name);
    if direct.is_file() {
        return Ok((direct, name.to_string()));
    }
    match pairing::match_one(name, images, source)? {
        Some(k) => Ok((dir.join(&images[k]), images[k].clone())),
        None => Err(Error::Invalid(format!(
            "frame {name:?} listed in {} is missing from {}",
            source.display(),
            dir.display()
        ))),
    }
}

/// The images of a folder that are frames (not masks), in natural order.
fn frame_images(dir: &Path) -> Result<Vec<String>> {
    Ok(list_dir(dir)?
        .into_iter()
        .filter(|n| image_io::is_image_name(n) && !is_mask_name(n))
        .collect())
}

/// The names of an input's light frames, in the order [`load`] gives them, read
/// without decoding a frame.
pub fn frame_names(dir: &Path) -> Result<Vec<String>> {
    match detect(dir)? {
        InputKind::Session => {
            let manifest = super::manifest::Manifest::read(&dir.join(session::MANIFEST))?;
            let metas: Vec<FrameMeta> = if manifest.complete {
                manifest.frames
            } else {
                session::read_journal(dir)?.into_iter().map(|e| e.meta).collect()
            };
            Ok(metas
                .into_iter()
                .filter(|m| m.kind == FrameKind::Light)
                .map(|m| m.file)
                .collect())
        }
        InputKind::Diligent => diligent::read_filenames(&dir.join("filenames.txt")),
        InputKind::Rti => {
            let images = frame_images(dir)?;
            let lp_name = list_dir(dir)?
                .into_iter()
                .find(|n| n.to_ascii_lowercase().ends_with(".lp"))
                .unwrap_or_default();
            let lp_path = dir.join(lp_name);
            let entries = lp::read(&lp_path)?;
            if !lp::has_names(&entries) {
                return Ok(images);
            }
            entries
                .iter()
                .map(|e| resolve_frame(dir, &images, &e.file, &lp_path).map(|(_, f)| f))
                .collect()
        }
        InputKind::Images => frame_images(dir),
    }
}

/// Load frames by path, in parallel, into a stack.
pub fn load_frames(paths: &[(PathBuf, String)], opts: LoadOptions) -> Result<Stack> {
    if paths.is_empty() {
        return Err(Error::Invalid("no images found".into()));
    }
    let loaded: Vec<image_io::Loaded> = paths
        .par_iter()
        .map(|(p, _)| image_io::load(p, opts))
        .collect::<Result<_>>()?;
    let white = loaded.iter().map(|l| l.white_level).max().unwrap_or(u16::MAX);
    let frames = loaded
        .into_iter()
        .zip(paths)
        .enumerate()
        .map(|(k, (l, (_, name)))| {
            let mut image = l.image;
            if l.white_level != white {
                // Mixed depths: rescale to the deepest so one white level holds.
                let s = f64::from(white) / f64::from(l.white_level);
                for v in &mut image.data {
                    *v = (f64::from(*v) * s).round().min(f64::from(white)) as u16;
                }
            }
            Frame {
                meta: light_meta(name, k),
                image,
            }
        })
        .collect();
    Stack::new(frames, white)
}

/// Check that a light file without frame names has one light per frame, and say on
/// stderr that its lights pair with the frames in order.
fn pair_by_order(path: &Path, lights: usize, files: &[String]) -> Result<()> {
    if lights != files.len() {
        return Err(Error::Invalid(format!(
            "{} has {lights} lights but the input has {} frames",
            path.display(),
            files.len()
        )));
    }
    tracing::warn!(
        "{} names no frames: its {lights} lights pair with the frames in folder order ({} first)",
        path.display(),
        files.first().map(String::as_str).unwrap_or_default()
    );
    Ok(())
}

/// Read lights from any supported light file for the given frames, in frame order. A
/// file that names frames (`.lp`, `lights.json`) pairs with them by name and refuses a
/// mismatch; one that names none pairs in order, and says so.
pub fn read_lights_file(path: &Path, files: &[String]) -> Result<Lights> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if name.ends_with(".json") {
        let l = Lights::read_json(path)?;
        let names: Vec<String> = l.lights.iter().map(|x| x.file.trim().to_string()).collect();
        let named = names.iter().filter(|n| !n.is_empty()).count();
        let order: Vec<usize> = if named == 0 {
            pair_by_order(path, l.len(), files)?;
            (0..files.len()).collect()
        } else if named < names.len() {
            return Err(Error::Invalid(format!(
                "{}: {} of its {} lights name no frame (give every light its `file` or none)",
                path.display(),
                names.len() - named,
                names.len()
            )));
        } else {
            pairing::by_name(files, &names, path)?
        };
        let lights = order
            .iter()
            .zip(files)
            .map(|(&i, file)| crate::stack::Light {
                file: file.clone(),
                ..l.lights[i].clone()
            })
            .collect();
        return Ok(Lights { lights });
    }
    if name.ends_with(".lp") {
        let entries = lp::read(path)?;
        let dirs: Vec<_> = if lp::has_names(&entries) {
            let names: Vec<String> = entries.iter().map(|e| e.file.clone()).collect();
            pairing::by_name(files, &names, path)?
                .into_iter()
                .map(|i| entries[i].direction)
                .collect()
        } else {
            pair_by_order(path, entries.len(), files)?;
            entries.iter().map(|e| e.direction).collect()
        };
        return Lights::from_directions(files, &dirs, LightSource::File);
    }
    // `x y z` rows, optionally after a count line (`reference-lights.txt` style).
    let dirs = read_direction_rows(path)?;
    pair_by_order(path, dirs.len(), files)?;
    Lights::from_directions(files, &dirs, LightSource::File)
}

/// Read a light file that may begin with a bare count line (`12` then `x y z` rows).
fn read_direction_rows(path: &Path) -> Result<Vec<[f64; 3]>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io("cannot read", path, e))?;
    let mut lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    if let Some(first) = lines.first() {
        if first.split_whitespace().count() == 1 && first.trim().parse::<usize>().is_ok() {
            lines.remove(0);
        }
    }
    diligent::parse_triples(&lines.join("\n"), path)
}

/// Load any input folder.
pub fn load(dir: &Path, opts: &InputOptions) -> Result<Input> {
    let kind = detect(dir)?;
    // A session's own lights.json pairs with its frames like a `--lights` file.
    let mut light_file = opts.lights.clone();
    let (mut stack, mut lights) = match kind {
        InputKind::Session => {
            let (stack, _) = session::read_stack(dir)?;
            let lj = dir.join("lights.json");
            if lj.is_file() && light_file.is_none() {
                light_file = Some(lj);
            }
            (stack, None)
        }
        InputKind::Diligent => {
            let list = dir.join("filenames.txt");
            let names = diligent::read_filenames(&list)?;
            let images = frame_images(dir)?;
            let paths: Vec<_> = names
                .iter()
                .map(|n| resolve_frame(dir, &images, n, &list).map(|(p, _)| (p, n.clone())))
                .collect::<Result<_>>()?;
            let stack = load_frames(&paths, opts.load)?;
            let dirs = diligent::read_triples(&dir.join("light_directions.txt"))?;
            let lights = Lights::from_directions(&names, &dirs, LightSource::File)?;
            (stack, Some(lights))
        }
        InputKind::Rti => {
            let names = list_dir(dir)?;
            let lp_name = names
                .iter()
                .find(|n| n.to_ascii_lowercase().ends_with(".lp"))
                .cloned()
                .unwrap_or_default();
            let lp_path = dir.join(&lp_name);
            let entries = lp::read(&lp_path)?;
            let images = frame_images(dir)?;
            if lp::has_names(&entries) {
                let paths: Vec<_> = entries
                    .iter()
                    .map(|e| resolve_frame(dir, &images, &e.file, &lp_path))
                    .collect::<Result<_>>()?;
                let stack = load_frames(&paths, opts.load)?;
                let files: Vec<String> = paths.iter().map(|(_, f)| f.clone()).collect();
                let dirs: Vec<_> = entries.iter().map(|e| e.direction).collect();
                (stack, Some(Lights::from_directions(&files, &dirs, LightSource::File)?))
            } else {
                pair_by_order(&lp_path, entries.len(), &images)?;
                let paths: Vec<_> = images.iter().map(|n| (dir.join(n), n.clone())).collect();
                let dirs: Vec<_> = entries.iter().map(|e| e.direction).collect();
                let stack = load_frames(&paths, opts.load)?;
                (stack, Some(Lights::from_directions(&images, &dirs, LightSource::File)?))
            }
        }
        InputKind::Images => {
            let names = frame_images(dir)?;
            if names.is_empty() {
                return Err(Error::Invalid(format!("no images in {}", dir.display())));
            }
            let paths: Vec<_> = names.iter().map(|n| (dir.join(n), n.clone())).collect();
            (load_frames(&paths, opts.load)?, None)
        }
    };
    let files: Vec<String> = stack.frames.iter().map(|f| f.meta.file.clone()).collect();
    if let Some(lp) = &light_file {
        lights = Some(read_lights_file(lp, &files)?);
    }
    let intensities = opts
        .intensities
        .clone()
        .or_else(|| Some(dir.join("light_intensities.txt")).filter(|p| p.is_file()));
    if let (Some(path), Some(l)) = (intensities, lights.as_mut()) {
        let rgb = diligent::read_triples(&path)?;
        l.set_intensities(&rgb)
            .map_err(|e| Error::Invalid(format!("{e} ({})", path.display())))?;
    }
    let mask_path = opts.mask.clone().or_else(|| find_mask(dir));
    if let Some(mp) = mask_path {
        let mask = image_io::load_mask(&mp)?;
        if mask.width != stack.width || mask.height != stack.height {
            return Err(Error::Invalid(format!(
                "mask is {}x{} but the frames are {}x{}: {}",
                mask.width,
                mask.height,
                stack.width,
                stack.height,
                mp.display()
            )));
        }
        stack.mask = Some(mask);
    }
    if let Some(l) = &lights {
        if l.len() != stack.len() {
            return Err(Error::Invalid(format!(
                "{} lights for {} frames in {}",
                l.len(),
                stack.len(),
                dir.display()
            )));
        }
    }
    Ok(Input {
        kind,
        dir: dir.to_path_buf(),
        stack,
        lights,
    })
}

/// `mask.png`, else a single image whose name contains "mask".
fn find_mask(dir: &Path) -> Option<PathBuf> {
    let m = dir.join("mask.png");
    if m.is_file() {
        return Some(m);
    }
    let names = list_dir(dir).ok()?;
    let masks: Vec<&String> = names
        .iter()
        .filter(|n| image_io::is_image_name(n) && is_mask_name(n))
        .collect();
    (masks.len() == 1).then(|| dir.join(masks[0]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stack::Image16;

    fn write_img(p: &Path, v: u16, w: usize, h: usize) {
        let img = Image16 {
            width: w,
            height: h,
            channels: 1,
            data: vec![v; w * h],
        };
        image_io::save_png16(p, &img).unwrap();
    }

    #[test]
    fn empty_folder_is_a_clear_error() {
        let d = tempfile::tempdir().unwrap();
        let err = load(d.path(), &InputOptions::default()).unwrap_err().to_string();
        assert!(err.contains("no images"), "{err}");
    }

    #[test]
    fn rti_folder_with_mask_and_intensities() {
        let d = tempfile::tempdir().unwrap();
        for i in 0..3 {
            write_img(&d.path().join(format!("f{i}.png")), 1000, 5, 4);
        }
        write_img(&d.path().join("mask.png"), 65535, 5, 4);
        std::fs::write(
            d.path().join("a.lp"),
            "3\r\nf0.png 0 0 1\r\nf1.png 0,5 0 0,8\r\nf2.png 0 0.5 0.8\r\n",
        )
        .unwrap();
        std::fs::write(
            d.path().join("light_intensities.txt"),
            "1 1 1\n0.5 0.5 0.5\n1 0.9 0.8\n",
        )
        .unwrap();
        let inp = load(d.path(), &InputOptions::default()).unwrap();
        assert_eq!(inp.kind, InputKind::Rti);
        assert_eq!(inp.stack.len(), 3);
        assert_eq!(inp.stack.mask.as_ref().unwrap().count(), 20);
        assert_eq!(inp.lights.unwrap().lights[2].intensity, [1.0, 0.9, 0.8]);
    }

    #[test]
    fn mismatched_mask_is_refused() {
        let d = tempfile::tempdir().unwrap();
        for i in 0..3 {
            write_img(&d.path().join(format!("f{i}.png")), 1000, 5, 4);
        }
        write_img(&d.path().join("mask.png"), 65535, 4, 4);
        let err = load(d.path(), &InputOptions::default()).unwrap_err().to_string();
        assert!(err.contains("mask is 4x4"), "{err}");
    }
}
