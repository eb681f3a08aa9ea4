//! Validation of every name and path a client sends.
//!
//! Session names become folder names under the output root, and client paths (a replay
//! source, a file to serve) are joined to it, so both are checked lexically first (no
//! separators in names, no `..`, no absolute paths, no hidden files) and then, for paths
//! that exist, resolved through symlinks and checked to still lie under the root.

use std::path::{Component, Path, PathBuf};

use crate::{Error, Result};

/// Longest session name: short enough for any filesystem, long enough for dates and ids.
pub const MAX_NAME_LEN: usize = 64;
/// Longest client path (relative to the output root).
pub const MAX_PATH_LEN: usize = 512;

/// A session name: 1..=64 of `A-Z a-z 0-9 . _ -`, starting with a letter or digit
/// (so never `.`, `..` or a hidden file).
pub fn session_name(name: &str) -> Result<&str> {
    let ok_char = |c: char| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-');
    let valid = !name.is_empty()
        && name.len() <= MAX_NAME_LEN
        && name.chars().all(ok_char)
        && name.starts_with(|c: char| c.is_ascii_alphanumeric())
        && !name.contains("..");
    if valid {
        Ok(name)
    } else {
        Err(Error::Invalid(format!(
            "session name {:?} is not allowed: use 1 to {MAX_NAME_LEN} letters, digits, '.', '_' or '-', starting with a letter or digit",
            truncate(name)
        )))
    }
}

/// A relative path below the output root, checked lexically: only plain components,
/// none hidden, no `..`, nothing absolute.
pub fn relative_path(path: &str) -> Result<PathBuf> {
    let bad = |why: &str| Error::Invalid(format!("path {:?} is not allowed: {why}", truncate(path)));
    if path.is_empty() {
        return Err(bad("it is empty"));
    }
    if path.len() > MAX_PATH_LEN {
        return Err(bad("it is too long"));
    }
    if path.contains('\\') || path.contains('\0') {
        return Err(bad("it holds a backslash or NUL"));
    }
    let p = Path::new(path);
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::Normal(s) => {
                let s = s.to_str().ok_or_else(|| bad("it is not UTF-8"))?;
                if s.starts_with('.') {
                    return Err(bad("hidden names are not served"));
                }
                out.push(s);
            }
            Component::CurDir => {}
            Component::ParentDir => return Err(bad("`..` leaves the output root")),
            Component::RootDir | Component::Prefix(_) => return Err(bad("it must be relative to the output root")),
        }
    }
    if out.as_os_str().is_empty() {
        return Err(bad("it names the root itself"));
    }
    Ok(out)
}

/// Resolve an existing `rel` below `root` (canonical) through symlinks, refusing
/// anything that ends up outside it.
pub fn resolve_existing(root: &Path, rel: &Path) -> Result<PathBuf> {
    let joined = root.join(rel);
    let real = joined
        .canonicalize()
        .map_err(|e| Error::io("no such path under the output root", &joined, e))?;
    if real.starts_with(root) {
        Ok(real)
    } else {
        Err(Error::Invalid(format!(
            "path {} resolves outside the output root",
            rel.display()
        )))
    }
}

fn truncate(s: &str) -> String {
    s.chars().take(80).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        for ok in ["a", "s-2024-01-01_1", "Vase.3", "0"] {
            session_name(ok).unwrap();
        }
        for bad in [
            "",
            ".",
            "..",
            "../x",
            "a/b",
            ".hidden",
            "-x",
            "a..b",
            "a b",
            "é",
            &"x".repeat(65),
        ] {
            assert!(session_name(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn paths() {
        assert_eq!(relative_path("a/b.png").unwrap(), Path::new("a/b.png"));
        assert_eq!(relative_path("./a").unwrap(), Path::new("a"));
        for bad in ["", "/etc/passwd", "../x", "a/../../x", "a/.git", "a\\b", ".", "a/\0"] {
            assert!(relative_path(bad).is_err(), "{bad:?}");
        }
    }

    #[cfg(unix)]
    #[test]
    fn symlinks_out_of_the_root_are_refused() {
        let d = tempfile::tempdir().unwrap();
        let root = d.path().join("root");
        std::fs::create_dir(&root).unwrap();
        let root = root.canonicalize().unwrap();
        std::fs::write(d.path().join("secret"), b"x").unwrap();
        std::os::unix::fs::symlink(d.path().join("secret"), root.join("link")).unwrap();
        std::fs::write(root.join("fine"), b"y").unwrap();
        assert!(resolve_existing(&root, Path::new("link")).is_err());
        assert!(resolve_existing(&root, Path::new("fine")).is_ok());
        assert!(resolve_existing(&root, Path::new("missing")).is_err());
    }
}
