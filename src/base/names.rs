//! Choosing channels and markers by name: comma-separated names and `*`/`?`
//! globs, as artists type them (`mouth*,jawOpen`, `lip*`).

use anyhow::{bail, Result};

/// A parsed list of names and globs. A pattern that matches nothing is an
/// error when selecting: a typo must not silently choose less than asked.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct NamePatterns {
    patterns: Vec<String>,
}

impl NamePatterns {
    /// The patterns of a comma-separated list (empty entries skipped).
    pub fn parse(text: &str) -> NamePatterns {
        NamePatterns {
            patterns: text
                .split(',')
                .map(str::trim)
                .filter(|p| !p.is_empty())
                .map(str::to_string)
                .collect(),
        }
    }

    /// The patterns as typed.
    pub fn patterns(&self) -> &[String] {
        &self.patterns
    }

    /// Indices of `names` that any pattern matches, in `names`' order. `what`
    /// ("channel", "marker") names the kind in errors.
    pub fn select(&self, names: &[String], what: &str) -> Result<Vec<usize>> {
        let mut chosen = vec![false; names.len()];
        for pat in &self.patterns {
            let mut any = false;
            for (i, n) in names.iter().enumerate() {
                if glob_match(pat, n) {
                    chosen[i] = true;
                    any = true;
                }
            }
            if !any {
                bail!("{what} {pat:?} matches none of: {}", names.join(", "));
            }
        }
        let out: Vec<usize> = (0..names.len()).filter(|&i| chosen[i]).collect();
        if out.is_empty() {
            bail!("no {what} chosen");
        }
        Ok(out)
    }
}

impl std::str::FromStr for NamePatterns {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        let p = NamePatterns::parse(s);
        if p.patterns.is_empty() {
            bail!("no name given");
        }
        Ok(p)
    }
}

impl std::fmt::Display for NamePatterns {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.patterns.join(","))
    }
}

/// The names at `indices`, comma-separated (for messages and logs).
pub fn listed(names: &[String], indices: &[usize]) -> String {
    indices
        .iter()
        .map(|&i| names[i].as_str())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Whether `name` matches the glob `pattern` (`*` any run, `?` one character).
pub fn glob_match(pattern: &str, name: &str) -> bool {
    fn go(p: &[u8], s: &[u8]) -> bool {
        match (p.first(), s.first()) {
            (None, None) => true,
            (Some(b'*'), _) => go(&p[1..], s) || (!s.is_empty() && go(p, &s[1..])),
            (Some(b'?'), Some(_)) => go(&p[1..], &s[1..]),
            (Some(a), Some(b)) if a == b => go(&p[1..], &s[1..]),
            _ => false,
        }
    }
    go(pattern.as_bytes(), name.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn globs_select_in_order_and_reject_typos() {
        let names: Vec<String> = [
            "jawOpen",
            "mouthSmileLeft",
            "mouthSmileRight",
            "eyeBlinkLeft",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let sel = |p: &str| NamePatterns::parse(p).select(&names, "channel");
        assert_eq!(sel("mouthSmile*").unwrap(), vec![1, 2]);
        assert_eq!(sel("eye?linkLeft,jawOpen").unwrap(), vec![0, 3]);
        assert!(sel("mouthSmle*").is_err());
        assert!(sel("").is_err());
        assert_eq!(NamePatterns::parse(" a, b ,,").to_string(), "a,b");
    }
}
