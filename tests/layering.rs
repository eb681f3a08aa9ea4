//! The library's layers, checked: every `crate::NAME` a file under `src/` names must be
//! allowed for its top-level module by `layers.toml`. A wrong arrow fails here with the
//! file, the line and the rule it breaks, so the layering cannot drift.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

struct Rules {
    allowed: BTreeMap<String, BTreeSet<String>>,
    in_tests: BTreeSet<String>,
}

fn rules() -> Rules {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("layers.toml")).expect("layers.toml");
    let value: toml::Table = text.parse().expect("layers.toml parses");
    let names = |v: &toml::Value| -> BTreeSet<String> {
        v.as_array()
            .expect("a list of module names")
            .iter()
            .map(|n| n.as_str().expect("a module name").to_string())
            .collect()
    };
    let allowed = value["modules"]
        .as_table()
        .expect("[modules]")
        .iter()
        .map(|(k, v)| (k.clone(), names(v)))
        .collect();
    let in_tests = names(&value["tests"]["any"]);
    Rules { allowed, in_tests }
}

/// The library's source files with the top-level module each belongs to. The binary
/// (`main.rs`, `cli/`) and the crate root are not layers.
fn library_files() -> Vec<(String, PathBuf)> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut out = Vec::new();
    let mut todo = vec![src.clone()];
    while let Some(dir) = todo.pop() {
        for entry in std::fs::read_dir(&dir).expect("read src") {
            let path = entry.expect("dir entry").path();
            if path.is_dir() {
                todo.push(path);
                continue;
            }
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let rel = path.strip_prefix(&src).expect("under src");
            let first = rel.components().next().expect("a component");
            let top = first.as_os_str().to_string_lossy().trim_end_matches(".rs").to_string();
            if matches!(top.as_str(), "lib" | "main" | "cli") {
                continue;
            }
            out.push((top, path));
        }
    }
    out.sort();
    out
}

/// Code without comments: `//` to the end of the line, and string literals blanked so a
/// message that says "crate::x" is not an import.
fn code_of(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut chars = line.chars().peekable();
    let mut in_str = false;
    while let Some(c) = chars.next() {
        if in_str {
            if c == '\\' {
                chars.next();
            } else if c == '"' {
                in_str = false;
                out.push('"');
            }
            continue;
        }
        if c == '\'' && line_rest_starts(&mut chars, "\"'") {
            continue;
        }
        if c == '"' {
            in_str = true;
            out.push('"');
            continue;
        }
        if c == '/' && chars.peek() == Some(&'/') {
            break;
        }
        out.push(c);
    }
    out
}

/// Consumes `pattern` if the characters ahead start with it (a `'"'` char literal).
fn line_rest_starts(chars: &mut std::iter::Peekable<std::str::Chars<'_>>, pattern: &str) -> bool {
    let ahead: String = chars.clone().take(pattern.chars().count()).collect();
    if ahead == pattern {
        for _ in pattern.chars() {
            chars.next();
        }
        return true;
    }
    false
}

/// The top-level modules a line of code names through `crate::`, including each item of
/// a `crate::{a, b::c}` group. Macros (`crate::name!`) live at the crate root and are
/// skipped.
fn named_modules(code: &str) -> Vec<String> {
    let mut found = Vec::new();
    let mut rest = code;
    while let Some(at) = rest.find("crate::") {
        let preceded = rest[..at].chars().last();
        rest = &rest[at + "crate::".len()..];
        if matches!(preceded, Some(c) if c == '$' || c.is_alphanumeric() || c == '_') {
            continue;
        }
        if let Some(group) = rest.strip_prefix('{') {
            let mut depth = 0usize;
            let mut item = String::new();
            let mut items = Vec::new();
            for c in group.chars() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => items.push(std::mem::take(&mut item)),
                    _ if depth == 0 => item.push(c),
                    _ => {}
                }
            }
            items.push(item);
            for item in items {
                let name: String = item
                    .trim()
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                if !name.is_empty() && name != "self" {
                    found.push(name);
                }
            }
            continue;
        }
        let name: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
        if rest[name.len()..].starts_with('!') {
            continue;
        }
        if !name.is_empty() {
            found.push(name);
        }
    }
    found
}

#[test]
fn every_module_names_only_the_layers_below_it() {
    let rules = rules();
    let mut wrong = Vec::new();
    for (top, path) in library_files() {
        let Some(allowed) = rules.allowed.get(&top) else {
            wrong.push(format!(
                "{}: module `{top}` has no entry in layers.toml",
                path.display()
            ));
            continue;
        };
        let text = std::fs::read_to_string(&path).expect("read source");
        let mut in_test_module = false;
        let mut previous = "";
        for (number, line) in text.lines().enumerate() {
            // Unit tests sit in a `#[cfg(test)]` module at the end of their file.
            if previous.trim() == "#[cfg(test)]" && line.trim_start().starts_with("mod ") {
                in_test_module = true;
            }
            previous = line;
            for name in named_modules(&code_of(line)) {
                // `crate::Error` and `crate::Result` are the crate root's re-exports of `error`.
                let name = if matches!(name.as_str(), "Error" | "Result") {
                    "error".to_string()
                } else {
                    name
                };
                if name == top {
                    continue;
                }
                if !rules.allowed.contains_key(&name) {
                    wrong.push(format!(
                        "{}:{}: `{top}` names `{name}`, which layers.toml does not list",
                        path.display(),
                        number + 1
                    ));
                    continue;
                }
                if allowed.contains(&name) || in_test_module && rules.in_tests.contains(&name) {
                    continue;
                }
                wrong.push(format!(
                    "{}:{}: `{top}` names `{name}`, which layers.toml does not allow",
                    path.display(),
                    number + 1
                ));
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "{} arrows break the layers:\n{}",
        wrong.len(),
        wrong.join("\n")
    );
}

#[test]
fn the_rules_have_no_circle() {
    let rules = rules();
    // Depth-first search for a cycle through the allowed arrows.
    fn visit(node: &str, rules: &Rules, path: &mut Vec<String>, done: &mut BTreeSet<String>) -> Option<String> {
        if let Some(start) = path.iter().position(|p| p == node) {
            return Some(format!("{} -> {node}", path[start..].join(" -> ")));
        }
        if done.contains(node) {
            return None;
        }
        path.push(node.to_string());
        for next in rules.allowed.get(node).into_iter().flatten() {
            assert!(
                rules.allowed.contains_key(next),
                "layers.toml: `{node}` allows unknown `{next}`"
            );
            if let Some(cycle) = visit(next, rules, path, done) {
                return Some(cycle);
            }
        }
        path.pop();
        done.insert(node.to_string());
        None
    }
    let mut done = BTreeSet::new();
    for node in rules.allowed.keys() {
        if let Some(cycle) = visit(node, &rules, &mut Vec::new(), &mut done) {
            panic!("layers.toml has a circle: {cycle}");
        }
    }
}

#[test]
fn the_checker_sees_groups_and_skips_macros_and_strings() {
    assert_eq!(
        named_modules("use crate::{calib::Lights, ps::{a, b}, self};"),
        ["calib", "ps"]
    );
    assert_eq!(named_modules("crate::style_params! { x }"), Vec::<String>::new());
    assert_eq!(
        named_modules(&code_of(r#"let s = "crate::daemon"; // crate::sim"#)),
        Vec::<String>::new()
    );
    assert_eq!(named_modules("f(crate::geom::dot(a, b), $crate::x)"), ["geom"]);
}

#[test]
fn the_rules_name_exactly_the_crates_modules() {
    let lib = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("src/lib.rs")).expect("read lib.rs");
    let declared: BTreeSet<String> = lib
        .lines()
        .filter_map(|l| {
            l.trim()
                .strip_prefix("pub mod ")
                .or_else(|| l.trim().strip_prefix("mod "))
        })
        .map(|l| l.trim_end_matches(';').to_string())
        .collect();
    let listed: BTreeSet<String> = rules().allowed.keys().cloned().collect();
    assert_eq!(
        declared, listed,
        "layers.toml's [modules] and src/lib.rs's modules differ"
    );
}
