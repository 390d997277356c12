//! Frame ranges as artists and farm tasks write them: `1001-1100`,
//! `1001-1100:2`, `1001,1005,1010-1020` (the OpenJD range-expression syntax,
//! so a farm task's `{{Task.Param.Frame}}` passes straight through).

use anyhow::{bail, Context, Result};

/// A parsed range expression: the frames in ascending order, without repeats.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRange {
    pub text: String,
    pub frames: Vec<i64>,
}

impl FrameRange {
    /// The frames of the range that `have` (a track's or layer's frames) lacks.
    pub fn missing_from(&self, have: &[f64]) -> Vec<i64> {
        self.frames
            .iter()
            .copied()
            .filter(|&f| !have.iter().any(|&g| (g - f as f64).abs() < 1e-6))
            .collect()
    }
}

impl std::str::FromStr for FrameRange {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        parse(s)
    }
}

pub fn parse(text: &str) -> Result<FrameRange> {
    let mut frames = Vec::new();
    if text.trim().is_empty() {
        bail!("empty frame range");
    }
    for part in text.split(',') {
        let part = part.trim();
        let (span, step) = match part.split_once(':') {
            Some((a, b)) => (
                a,
                b.trim()
                    .parse::<i64>()
                    .with_context(|| format!("bad step {b:?} in frame range {text:?}"))?,
            ),
            None => (part, 1),
        };
        if step <= 0 {
            bail!("frame range {text:?}: step must be positive");
        }
        // A leading '-' is a negative frame, not a range separator.
        let dash = span
            .char_indices()
            .skip(1)
            .find(|&(_, c)| c == '-')
            .map(|(i, _)| i);
        let (a, b) = match dash {
            Some(i) => (&span[..i], &span[i + 1..]),
            None => (span, span),
        };
        let a: i64 = a
            .trim()
            .parse()
            .with_context(|| format!("bad frame {a:?} in frame range {text:?}"))?;
        let b: i64 = b
            .trim()
            .parse()
            .with_context(|| format!("bad frame {b:?} in frame range {text:?}"))?;
        if b < a {
            bail!("frame range {text:?}: {a}-{b} runs backwards");
        }
        if (b - a) / step > 10_000_000 {
            bail!("frame range {text:?} is absurdly long");
        }
        let mut f = a;
        while f <= b {
            frames.push(f);
            f += step;
        }
    }
    frames.sort_unstable();
    frames.dedup();
    Ok(FrameRange {
        text: text.to_string(),
        frames,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn forms() {
        assert_eq!(
            parse("1001-1004").unwrap().frames,
            vec![1001, 1002, 1003, 1004]
        );
        assert_eq!(parse("1001-1007:3").unwrap().frames, vec![1001, 1004, 1007]);
        assert_eq!(
            parse("1001,1005,1010-1012").unwrap().frames,
            vec![1001, 1005, 1010, 1011, 1012]
        );
        assert_eq!(parse("-3--1").unwrap().frames, vec![-3, -2, -1]);
        assert_eq!(parse("7").unwrap().frames, vec![7]);
        assert!(parse("10-5").is_err());
        assert!(parse("1-5:0").is_err());
        assert!(parse("a-b").is_err());
        assert!(parse("").is_err());
    }
}
