//! The project speaks of itself in the present tense: no comment, doc or test tells the
//! history of its own development. History belongs in git log, so this fails on the
//! phrases such history is written in: a numbered work session ("until session 16"), an
//! issue number or "the issue's" bars, and a commit hash. A capture *session* is a domain
//! word and stays: only "session" followed by a number is refused.

use std::path::{Path, PathBuf};

/// The folders and files a reader of the project reads.
const READ: [&str; 8] = [
    "src",
    "tests",
    "benches",
    "docs",
    "firmware",
    "fuzz",
    "README.md",
    "TESTING.md",
];

fn files() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut out = Vec::new();
    let mut todo: Vec<PathBuf> = READ.iter().map(|p| root.join(p)).filter(|p| p.exists()).collect();
    while let Some(p) = todo.pop() {
        if p.is_dir() {
            let skip = p
                .file_name()
                .is_some_and(|n| n == "target" || n == "corpus" || n == "artifacts");
            if !skip {
                todo.extend(std::fs::read_dir(&p).expect("read dir").flatten().map(|e| e.path()));
            }
        } else if p.extension().is_some_and(|e| {
            ["rs", "md", "py", "toml", "c", "h", "ino", "js", "html", "css", "sh"]
                .iter()
                .any(|x| e == *x)
        }) {
            out.push(p);
        }
    }
    out.sort();
    out
}

/// What a line says about the project's own history, if anything.
fn history_in(line: &str) -> Option<&'static str> {
    let l = line.to_lowercase();
    let followed_by = |word: &str, ok: &dyn Fn(&str) -> bool| {
        l.match_indices(word).any(|(i, w)| {
            let before_ok = i == 0 || !l.as_bytes()[i - 1].is_ascii_alphanumeric();
            before_ok && ok(&l[i + w.len()..])
        })
    };
    let number = |rest: &str| rest.chars().next().is_some_and(|c| c.is_ascii_digit());
    if followed_by("session ", &number) {
        return Some("a numbered work session");
    }
    if followed_by("issue ", &|rest: &str| number(rest) || rest.starts_with('#')) || l.contains("the issue's") {
        return Some("an issue of the tracker");
    }
    let hash = |rest: &str| rest.chars().take_while(char::is_ascii_hexdigit).count() >= 7;
    if followed_by("commit ", &hash) {
        return Some("a commit hash");
    }
    None
}

#[test]
fn no_file_tells_its_own_development_history() {
    let me = Path::new(file!()).file_name().expect("this file");
    let mut found = Vec::new();
    for path in files() {
        if path.file_name() == Some(me) {
            continue;
        }
        let Ok(text) = std::fs::read_to_string(&path) else {
            continue;
        };
        for (k, line) in text.lines().enumerate() {
            if let Some(what) = history_in(line) {
                found.push(format!("{}:{}: {what}: {}", path.display(), k + 1, line.trim()));
            }
        }
    }
    assert!(
        found.is_empty(),
        "{} lines tell the project's history:\n{}",
        found.len(),
        found.join("\n")
    );
}

#[test]
fn the_patterns_catch_history_and_spare_the_domain() {
    assert!(history_in("//! Until session 16 this allocator advised").is_some());
    assert!(history_in("see issue #4 for the bars").is_some());
    assert!(history_in("Issue 4 asks `robust` to be").is_some());
    assert!(history_in("the issue's bars on the scene").is_some());
    assert!(history_in("introduced in commit a6e3594b").is_some());
    assert!(history_in("the next session can capture while the previous one solves").is_none());
    assert!(history_in("a capture session is journaled").is_none());
    assert!(history_in("commit early, commit often").is_none());
    assert!(history_in("sessions 3 at a time").is_none());
}
