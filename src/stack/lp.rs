//! The RTI `.lp` light file: a count, then `filename x y z` per light. Parsed
//! defensively: decimal commas, tabs and repeated spaces, CRLF line ends, a BOM, blank
//! lines, and file names that contain spaces (the last three tokens are the vector).
//! A file whose lines are all bare `x y z` names no frames: its lights pair with the
//! frames in order.

use std::path::Path;

use crate::geom::Vec3;
use crate::{Error, Result};

/// One `.lp` entry.
#[derive(Debug, Clone, PartialEq)]
pub struct LpEntry {
    /// The frame's file name as written (empty in a file of bare `x y z` lines).
    pub file: String,
    pub direction: Vec3,
}

fn parse_number(tok: &str) -> Option<f64> {
    let t = tok.trim();
    // A decimal comma ("0,577") is only ambiguous with thousands separators, which no
    // light file uses for unit-vector components.
    let v: f64 = t.replace(',', ".").parse().ok()?;
    v.is_finite().then_some(v)
}

/// Parse `.lp` text; `path` is only used in messages.
pub fn parse(text: &str, path: &Path) -> Result<Vec<LpEntry>> {
    let text = text.trim_start_matches('\u{feff}');
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r').trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let (count_line, count_text) = lines
        .next()
        .ok_or_else(|| Error::format("empty .lp file", path, None))?;
    let count: usize = count_text
        .split_whitespace()
        .next()
        .and_then(|t| t.parse().ok())
        .ok_or_else(|| {
            Error::format(
                format!("first line must be the light count, found {count_text:?}"),
                path,
                Some(count_line),
            )
        })?;
    if count == 0 || count > 10_000 {
        return Err(Error::format(
            format!("light count {count} is out of range"),
            path,
            Some(count_line),
        ));
    }
    let mut out: Vec<LpEntry> = Vec::with_capacity(count);
    for (line_no, line) in lines {
        if out.len() == count {
            return Err(Error::format(
                format!("more lines than the {count} lights announced"),
                path,
                Some(line_no),
            ));
        }
        let toks: Vec<&str> = line.split_whitespace().collect();
        if toks.len() < 3 {
            return Err(Error::format(
                format!("expected `filename x y z`, found {line:?}"),
                path,
                Some(line_no),
            ));
        }
        let n = toks.len();
        let mut v = [0.0; 3];
        for (k, tok) in toks[n - 3..].iter().enumerate() {
            v[k] = parse_number(tok)
                .ok_or_else(|| Error::format(format!("not a number: {tok:?}"), path, Some(line_no)))?;
        }
        let norm = crate::geom::norm(v);
        if norm < 1e-4 {
            return Err(Error::format(
                format!("light direction {v:?} has no length"),
                path,
                Some(line_no),
            ));
        }
        let file = toks[..n - 3].join(" ");
        if let Some(first) = out.first() {
            if first.file.is_empty() != file.is_empty() {
                return Err(Error::format(
                    "mixes lines with and without a file name",
                    path,
                    Some(line_no),
                ));
            }
        }
        out.push(LpEntry {
            file,
            direction: crate::geom::scale(v, 1.0 / norm),
        });
    }
    if out.len() != count {
        return Err(Error::format(
            format!("announces {count} lights but lists {}", out.len()),
            path,
            None,
        ));
    }
    Ok(out)
}

/// Whether the entries name their frames (parsing guarantees all do or none does).
pub fn has_names(entries: &[LpEntry]) -> bool {
    entries.first().is_some_and(|e| !e.file.is_empty())
}

/// Read and parse a `.lp` file.
pub fn read(path: &Path) -> Result<Vec<LpEntry>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io("cannot read", path, e))?;
    parse(&String::from_utf8_lossy(&bytes), path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn p() -> &'static Path {
        Path::new("t.lp")
    }

    #[test]
    fn tolerates_commas_crlf_tabs_and_spaces_in_names() {
        let text = "\u{feff}2\r\nimg 01.png\t0,577350269  0,577350269 0,577350269\r\n\r\nb.png 0 0 2\r\n";
        let e = parse(text, p()).unwrap();
        assert_eq!(e.len(), 2);
        assert_eq!(e[0].file, "img 01.png");
        assert!((e[0].direction[0] - 0.577_350_269).abs() < 1e-6);
        assert_eq!(e[1].direction, [0.0, 0.0, 1.0]);
    }

    #[test]
    fn malformed_files_name_the_line() {
        let err = parse("2\na.png 0 0 1\nb.png 0 x 1\n", p()).unwrap_err().to_string();
        assert!(err.contains("t.lp:3") && err.contains("not a number"), "{err}");
        let err = parse("3\na.png 0 0 1\n", p()).unwrap_err().to_string();
        assert!(err.contains("announces 3"), "{err}");
        let err = parse("1\na.png 0 0 0\n", p()).unwrap_err().to_string();
        assert!(err.contains("no length"), "{err}");
        assert!(parse("", p()).is_err());
        assert!(parse("x\n", p()).is_err());
        assert!(parse("1\na.png 0 nan 1\n", p()).is_err());
        let err = parse("2\na.png 0 0 1\n0 0.5 0.8\n", p()).unwrap_err().to_string();
        assert!(err.contains("t.lp:3") && err.contains("mixes lines"), "{err}");
        assert!(parse("1\n0 1\n", p()).is_err());
    }

    #[test]
    fn bare_vectors_name_no_frames() {
        let e = parse("2\n0 0 1\n0,6 0 0,8\n", p()).unwrap();
        assert!(!has_names(&e));
        assert_eq!(e[1].direction, [0.6, 0.0, 0.8]);
        assert!(has_names(&parse("1\na.png 0 0 1\n", p()).unwrap()));
    }

    proptest! {
        #[test]
        fn never_panics(s in "\\PC{0,200}") {
            let _ = parse(&s, p());
        }

        #[test]
        fn round_trips_written_files(dirs in proptest::collection::vec((-1.0f64..1.0, -1.0f64..1.0, 0.1f64..1.0), 1..20)) {
            let mut text = format!("{}\n", dirs.len());
            for (i, (x, y, z)) in dirs.iter().enumerate() {
                text.push_str(&format!("f{i}.png {x:.9} {y:.9} {z:.9}\n"));
            }
            let e = parse(&text, p()).unwrap();
            prop_assert_eq!(e.len(), dirs.len());
            for (got, (x, y, z)) in e.iter().zip(&dirs) {
                let n = (x * x + y * y + z * z).sqrt();
                prop_assert!((got.direction[0] - x / n).abs() < 1e-6);
                prop_assert!((got.direction[2] - z / n).abs() < 1e-6);
            }
        }
    }
}
