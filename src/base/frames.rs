//! Frames: time codes, the one way fdls finds a frame among others, and
//! frame ranges as artists and farm tasks write them: `1001-1100`,
//! `1001-1100:2`, `1001,1005,1010-1020` (the OpenJD range-expression syntax,
//! so a farm task's `{{Task.Param.Frame}}` passes straight through).

use anyhow::{bail, Context, Result};

/// A frame: a USD time code (or an Alembic sample time in frames). Usually
/// an integer, but 48 fps shots and acyclic Alembic samplings need not be.
pub type Frame = f64;

/// Two frames closer than this are the same frame. Time codes are written as
/// doubles and read back from float text, so exact comparison is wrong.
pub const FRAME_TOLERANCE: f64 = 1e-6;

/// Whether `a` and `b` are the same frame (within [`FRAME_TOLERANCE`]).
pub fn same_frame(a: Frame, b: Frame) -> bool {
    (a - b).abs() < FRAME_TOLERANCE
}

/// Whether `b` is the frame after `a` (within [`FRAME_TOLERANCE`]): where a
/// curve runs on, and across a gap in the frames asked for it does not.
pub fn consecutive(a: Frame, b: Frame) -> bool {
    same_frame(b - a, 1.0)
}

/// The index of `frame` in `frames`, the one frame lookup every reader uses.
pub fn frame_index(frames: &[Frame], frame: Frame) -> Option<usize> {
    frames.iter().position(|&f| same_frame(f, frame))
}

/// Compact text of sorted integer frames, e.g. `1001-1010,1020`: how a gap
/// or an overlap is named in a message.
pub fn ranges_text(frames: &[i64]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < frames.len() {
        let mut j = i;
        while j + 1 < frames.len() && frames[j + 1] == frames[j] + 1 {
            j += 1;
        }
        parts.push(if i == j {
            frames[i].to_string()
        } else {
            format!("{}-{}", frames[i], frames[j])
        });
        i = j + 1;
    }
    parts.join(",")
}

/// A parsed range expression: the frames in ascending order, without repeats.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRange {
    /// The expression as given (recorded in provenance, passed to farm tasks).
    pub text: String,
    /// The frames it names, ascending, without repeats.
    pub frames: Vec<i64>,
}

impl FrameRange {
    /// The frames of the range that `have` (a track's or layer's frames) lacks.
    pub fn missing_from(&self, have: &[f64]) -> Vec<i64> {
        self.frames
            .iter()
            .copied()
            .filter(|&f| frame_index(have, f as Frame).is_none())
            .collect()
    }

    /// The frames as time codes.
    pub fn time_codes(&self) -> Vec<Frame> {
        self.frames.iter().map(|&f| f as Frame).collect()
    }
}

impl std::str::FromStr for FrameRange {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        parse(s)
    }
}

/// Parses an OpenJD range expression (see the module doc).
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
            if b < 0 && dash.is_some_and(|i| span[i + 1..].trim_start().starts_with('-')) {
                bail!(
                    "frame range {text:?}: the second '-' makes the last frame {b}, before {a}; did you mean {a}-{}?",
                    -b
                );
            }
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
    fn a_doubled_dash_is_explained() {
        let e = parse("1001--1100").unwrap_err().to_string();
        assert!(e.contains("did you mean 1001-1100?"), "{e}");
        let e = parse("1100-1001").unwrap_err().to_string();
        assert!(e.contains("runs backwards"), "{e}");
        assert_eq!(
            parse("-5--2").unwrap().time_codes(),
            vec![-5.0, -4.0, -3.0, -2.0]
        );
    }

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

    #[test]
    fn one_lookup_with_one_tolerance() {
        let frames = [1001.0, 1001.5, 1002.0];
        assert_eq!(frame_index(&frames, 1001.5 + 1e-9), Some(1));
        assert_eq!(frame_index(&frames, 1001.4), None);
        assert!(same_frame(1001.0, 1001.0 + 1e-7));
        assert!(consecutive(1001.0, 1002.0 + 1e-7) && !consecutive(1001.0, 1001.5));
        assert!(!consecutive(1002.0, 1001.0));
        let r = parse("1001-1003").unwrap();
        assert_eq!(r.missing_from(&frames), vec![1003]);
        assert_eq!(r.time_codes(), vec![1001.0, 1002.0, 1003.0]);
    }

    #[test]
    fn ranges_are_named_compactly() {
        assert_eq!(ranges_text(&[1, 2, 3, 5, 7, 8]), "1-3,5,7-8");
        assert_eq!(ranges_text(&[]), "");
    }
}
