//! The shape of the source tree, checked: modules import only downward (the
//! layering in `src/lib.rs`'s doc), no function runs over 100 lines, and the
//! binary stays a thin layer.

use std::path::{Path, PathBuf};

/// The top-level modules from the bottom up; a module may use only those
/// before it. `src/lib.rs` documents the same order.
const LAYERS: &[&str] = &[
    "base",
    "atomic",
    "usdio",
    "provenance",
    "alembic",
    "rig",
    "capture",
    "dataset",
    "features",
    "net",
    "solve",
    "layers",
    "report",
    "sample",
    "farm",
    "pipeline",
];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

fn src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

/// The top-level module a source file belongs to (`None` for lib.rs and the binary).
fn module_of(file: &Path) -> Option<String> {
    let rel = file.strip_prefix(src()).unwrap();
    let first = rel
        .components()
        .next()?
        .as_os_str()
        .to_string_lossy()
        .to_string();
    let name = first.trim_end_matches(".rs").to_string();
    (name != "lib" && name != "bin").then_some(name)
}

/// Code without comments (line comments, doc comments) and string literals,
/// so a path in a message or a doc does not count as an import.
fn code_only(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for line in text.lines() {
        let mut in_str = false;
        let mut prev = ' ';
        let mut kept = String::new();
        for c in line.chars() {
            if !in_str && c == '/' && prev == '/' {
                kept.pop();
                break;
            }
            if c == '"' && prev != '\\' {
                in_str = !in_str;
            } else if !in_str {
                kept.push(c);
            }
            prev = c;
        }
        out.push_str(&kept);
        out.push('\n');
    }
    out
}

/// The top-level modules `code` refers to through `crate::`.
fn imports(code: &str) -> Vec<String> {
    let mut found = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            // `use crate::{a::X, b};`
            let end = group.find('}').unwrap_or(group.len());
            for item in group[..end].split(',') {
                let name: String = item
                    .trim()
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                found.push(name);
            }
        } else {
            found.push(
                rest.chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect(),
            );
        }
    }
    found.retain(|n| !n.is_empty());
    found
}

#[test]
fn modules_import_only_downward() {
    let mut files = Vec::new();
    rust_files(&src(), &mut files);
    let rank = |m: &str| LAYERS.iter().position(|l| *l == m);
    let mut wrong = Vec::new();
    for f in &files {
        let Some(m) = module_of(f) else { continue };
        let Some(r) = rank(&m) else {
            wrong.push(format!(
                "{}: top-level module {m} is not in LAYERS",
                f.display()
            ));
            continue;
        };
        for dep in imports(&code_only(&std::fs::read_to_string(f).unwrap())) {
            match rank(&dep) {
                Some(d) if d < r || dep == m => {}
                Some(_) => wrong.push(format!(
                    "{}: {m} uses {dep}, which is not below it",
                    f.display()
                )),
                None => wrong.push(format!(
                    "{}: uses crate::{dep}, not a layered module",
                    f.display()
                )),
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "imports that run upward or sideways:\n{}",
        wrong.join("\n")
    );
}

#[test]
fn the_layering_check_sees_groups_and_ignores_comments() {
    let code = code_only("use crate::{base::frames, usdio};\n// crate::pipeline in a comment\nlet s = \"crate::farm\"; crate::rig::Puppet");
    assert_eq!(imports(&code), vec!["base", "usdio", "rig"]);
}

/// Functions longer than `limit` lines, as `file:line name (n lines)`.
/// A function ends at the first `}` line at its own indentation (rustfmt's layout).
fn long_functions(file: &Path, limit: usize) -> Vec<String> {
    let text = std::fs::read_to_string(file).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        let t = l.trim_start();
        let is_fn = [
            "fn ",
            "pub fn ",
            "pub(crate) fn ",
            "pub(super) fn ",
            "const fn ",
            "pub const fn ",
        ]
        .iter()
        .any(|p| t.starts_with(p));
        if !is_fn || l.trim_end().ends_with(';') {
            continue;
        }
        let indent = l.len() - t.len();
        let close = format!("{}}}", " ".repeat(indent));
        let Some(end) = (i..lines.len())
            .find(|&j| lines[j].trim_end() == close || (j == i && l.trim_end().ends_with('}')))
        else {
            continue;
        };
        let n = end - i + 1;
        if n > limit {
            let name: String = t
                .split("fn ")
                .nth(1)
                .unwrap_or("")
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            out.push(format!("{}:{} {name} ({n} lines)", file.display(), i + 1));
        }
    }
    out
}

#[test]
fn no_function_is_over_100_lines() {
    let mut files = Vec::new();
    rust_files(&src(), &mut files);
    let long: Vec<String> = files.iter().flat_map(|f| long_functions(f, 100)).collect();
    assert!(
        long.is_empty(),
        "functions over 100 lines:\n{}",
        long.join("\n")
    );
}

#[test]
fn the_binary_is_a_thin_layer() {
    let mut files = Vec::new();
    rust_files(&src().join("bin"), &mut files);
    let lines: usize = files
        .iter()
        .map(|f| std::fs::read_to_string(f).unwrap().lines().count())
        .sum();
    assert!(
        lines <= 600,
        "src/bin holds {lines} lines (at most 600: its work belongs in fdls::pipeline)"
    );
}
