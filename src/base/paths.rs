//! Paths that files record: relative to the file that records them (as USD
//! resolves asset paths), unless given absolutely, so a shot folder or a model
//! moved as a whole still finds its inputs, whatever folder a farm task
//! starts in.

use std::path::{Component, Path, PathBuf};

/// `p` with `.` dropped and each `..` taken back off the folder before it,
/// lexically (links are left alone, as the user named them). A `..` with no
/// folder before it stays, unless it is above the root.
fn normalise(p: &Path) -> PathBuf {
    let mut out: Vec<Component> = Vec::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => match out.last() {
                Some(Component::Normal(_)) => {
                    out.pop();
                }
                Some(Component::RootDir | Component::Prefix(_)) => {}
                _ => out.push(c),
            },
            c => out.push(c),
        }
    }
    if out.is_empty() {
        PathBuf::from(".")
    } else {
        out.iter().collect()
    }
}

/// `p` made absolute against the working directory and normalised (`.` and `..` taken out).
pub fn lexical_absolute(p: &Path) -> PathBuf {
    if p.is_absolute() {
        normalise(p)
    } else {
        normalise(&std::env::current_dir().unwrap_or_default().join(p))
    }
}

/// Path of `target` relative to the directory `from_dir` (both made absolute).
pub fn relative_path(target: &Path, from_dir: &Path) -> PathBuf {
    let (t, d) = (lexical_absolute(target), lexical_absolute(from_dir));
    let tc: Vec<_> = t.components().collect();
    let dc: Vec<_> = d.components().collect();
    let common = tc.iter().zip(&dc).take_while(|(a, b)| a == b).count();
    let mut out = PathBuf::new();
    for _ in common..dc.len() {
        out.push("..");
    }
    for c in &tc[common..] {
        out.push(c);
    }
    out
}

/// The folder a file is in (`.` for a bare file name).
pub fn folder_of(file: &Path) -> &Path {
    file.parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// How a file in folder `dir` records the path `p` (as given on a command
/// line, relative to the working directory): absolute paths as they are,
/// others relative to `dir`.
pub fn record_in(p: &Path, dir: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        relative_path(p, dir)
    }
}

/// A path recorded by a file in folder `dir`, as a path to open from here:
/// absolute ones as they are, others joined to `dir` and normalised.
pub fn resolve_from(recorded: &Path, dir: &Path) -> PathBuf {
    if recorded.is_absolute() {
        recorded.to_path_buf()
    } else {
        normalise(&dir.join(recorded))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_paths() {
        let r = |t: &str, d: &str| relative_path(Path::new(t), Path::new(d));
        assert_eq!(r("/a/b/c.usda", "/a/b"), PathBuf::from("c.usda"));
        assert_eq!(r("/a/x/c.usda", "/a/b"), PathBuf::from("../x/c.usda"));
        assert_eq!(r("/a/b/./c.usda", "/a/b/d/.."), PathBuf::from("c.usda"));
    }

    #[test]
    fn a_recorded_path_goes_back_to_the_file_it_named() {
        // Recorded by sh050/solve.usda for an input given as sh050/a.usda
        // from the parent folder, read back from there or from inside sh050.
        let cwd = std::env::current_dir().unwrap();
        let rec = record_in(Path::new("sh050/a.usda"), Path::new("sh050"));
        assert_eq!(rec, PathBuf::from("a.usda"));
        assert_eq!(
            resolve_from(&rec, Path::new("sh050")),
            PathBuf::from("sh050/a.usda")
        );
        assert_eq!(resolve_from(&rec, Path::new(".")), PathBuf::from("a.usda"));
        let up = record_in(Path::new("puppet.usda"), Path::new("sh050/out"));
        assert_eq!(up, PathBuf::from("../../puppet.usda"));
        assert_eq!(
            resolve_from(&up, Path::new("sh050/out")),
            PathBuf::from("puppet.usda")
        );
        assert_eq!(
            resolve_from(&up, Path::new("x")),
            PathBuf::from("../puppet.usda")
        );
        // Absolute stays absolute.
        let abs = cwd.join("p.usda");
        assert_eq!(record_in(&abs, Path::new("sh050")), abs);
        assert_eq!(resolve_from(&abs, Path::new("sh050")), abs);
    }
}
