//! Pairing the entries of a light file with the frames of an input by name.
//!
//! Light files written elsewhere name their frames the way the writing tool saw them:
//! RTIBuilder writes full Windows paths (`C:\scan\jpeg-exports\IMG_0001.JPG`), other
//! tools relative ones (`./img/001.png`), and a Windows user's file system does not care
//! about case. A light name matches a frame at the first of these levels that finds
//! exactly one frame: the whole name; the file name after any directory prefix; the
//! file name ignoring ASCII case (which covers `.JPG` against `.jpg`).

use std::path::Path;

use crate::{Error, Result};

/// `name` with `\` as `/` and without a leading `./`.
fn normalise(name: &str) -> String {
    let s = name.trim().replace('\\', "/");
    s.trim_start_matches("./").to_string()
}

/// The file name after the last `/` or `\`.
pub fn base_name(name: &str) -> String {
    let s = normalise(name);
    s.rsplit('/').next().unwrap_or_default().to_string()
}

/// The one frame `name` matches, `Ok(None)` when none does, or an error when a level
/// finds several frames (two frames that differ only in case, say).
pub fn match_one(name: &str, frames: &[String], source: &Path) -> Result<Option<usize>> {
    let whole = normalise(name);
    let base = base_name(name);
    let levels: [&dyn Fn(&String) -> bool; 3] = [&|f| normalise(f) == whole, &|f| base_name(f) == base, &|f| {
        base_name(f).eq_ignore_ascii_case(&base)
    }];
    for level in levels {
        let hits: Vec<usize> = (0..frames.len()).filter(|&k| level(&frames[k])).collect();
        match hits.as_slice() {
            [] => continue,
            [k] => return Ok(Some(*k)),
            [a, b, ..] => {
                return Err(Error::Invalid(format!(
                    "{} names {name:?}, which matches both frames {} and {}",
                    source.display(),
                    frames[*a],
                    frames[*b]
                )))
            }
        }
    }
    Ok(None)
}

/// A short list of the names a light file holds, for messages.
fn sample_names(names: &[String]) -> String {
    let shown: Vec<&str> = names.iter().take(3).map(String::as_str).collect();
    if names.len() > shown.len() {
        format!("{}, ... ({} names)", shown.join(", "), names.len())
    } else {
        shown.join(", ")
    }
}

/// For each frame, the index of the light name that matches it. Every frame needs
/// exactly one light and every light exactly one frame; the first frame without a light
/// (in frame order) is named in the error, then the first light without a frame.
pub fn by_name(frames: &[String], names: &[String], source: &Path) -> Result<Vec<usize>> {
    let mut light_of: Vec<Option<usize>> = vec![None; frames.len()];
    let mut stray: Option<&String> = None;
    for (i, name) in names.iter().enumerate() {
        match match_one(name, frames, source)? {
            Some(k) => {
                if let Some(j) = light_of[k] {
                    return Err(Error::Invalid(format!(
                        "{} gives frame {} two lights ({:?}, entry {}, and {:?}, entry {})",
                        source.display(),
                        frames[k],
                        names[j],
                        j + 1,
                        name,
                        i + 1
                    )));
                }
                light_of[k] = Some(i);
            }
            None => {
                stray.get_or_insert(name);
            }
        }
    }
    if let Some(k) = light_of.iter().position(Option::is_none) {
        return Err(Error::Invalid(format!(
            "frame {} has no light in {}, which names {} (lights pair with frames by file name; \
             `rgbn calibrate SPHERES --for INPUT` writes lights named for INPUT's frames)",
            frames[k],
            source.display(),
            sample_names(names)
        )));
    }
    if let Some(name) = stray {
        return Err(Error::Invalid(format!(
            "{} names {name:?}, which is not a frame of the input ({} frames, {} lights)",
            source.display(),
            frames.len(),
            names.len()
        )));
    }
    Ok(light_of.into_iter().map(|l| l.unwrap_or_default()).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(v: &[&str]) -> Vec<String> {
        v.iter().map(|x| x.to_string()).collect()
    }

    fn p() -> &'static Path {
        Path::new("my.lp")
    }

    #[test]
    fn reversed_names_pair_by_name() {
        let frames = s(&["a.png", "b.png", "c.png"]);
        let names = s(&["c.png", "b.png", "a.png"]);
        assert_eq!(by_name(&frames, &names, p()).unwrap(), vec![2, 1, 0]);
    }

    #[test]
    fn directory_prefixes_and_extension_case_are_tolerated() {
        let frames = s(&["IMG_0001.jpg", "IMG_0002.jpg", "img_0003.JPG"]);
        let names = s(&[
            r"C:\scan\jpeg-exports\IMG_0002.JPG",
            "./exports/IMG_0001.jpg",
            "img_0003.JPG",
        ]);
        assert_eq!(by_name(&frames, &names, p()).unwrap(), vec![1, 0, 2]);
    }

    #[test]
    fn the_exact_name_wins_over_a_case_insensitive_one() {
        let frames = s(&["a.png", "A.png"]);
        let names = s(&["A.png", "a.png"]);
        assert_eq!(by_name(&frames, &names, p()).unwrap(), vec![1, 0]);
        let err = by_name(&frames, &s(&["a.PNG", "A.png"]), p()).unwrap_err().to_string();
        assert!(err.contains("matches both frames a.png and A.png"), "{err}");
    }

    #[test]
    fn mismatches_name_the_first_unmatched_frame() {
        let frames = s(&["cat.0.png", "cat.1.png", "cat.2.png"]);
        let err = by_name(&frames, &s(&["chrome.0.png", "chrome.1.png", "chrome.2.png"]), p())
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("frame cat.0.png has no light in my.lp"), "{err}");
        let err = by_name(&frames, &s(&["cat.0.png", "cat.2.png", "dog.png"]), p())
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("frame cat.1.png has no light"), "{err}");
        let err = by_name(&frames, &s(&["cat.0.png", "cat.1.png", "cat.2.png", "x.png"]), p())
            .unwrap_err()
            .to_string();
        assert!(err.contains("names \"x.png\", which is not a frame"), "{err}");
        let err = by_name(&frames, &s(&["cat.0.png", "cat.1.png", "x/cat.1.png"]), p())
            .unwrap_err()
            .to_string();
        assert!(err.contains("gives frame cat.1.png two lights"), "{err}");
    }
}
