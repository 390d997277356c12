//! A lexical check of usda text for two slips that openusd 0.8's parser
//! accepts but Pixar's rejects: numbers not separated by a comma inside a
//! tuple or array (`(0, 3.7 10.7)`) and an empty array element
//! (`[0, 1,, 2]`). Reading such a file would give values the author never
//! wrote, so fdls refuses it, as usd-core does. (Reported upstream in the
//! closing note of issue 14.)

use std::path::Path;

use anyhow::{bail, Result};

/// Whether `c` (after `prev`) is still part of a number: digits, letters
/// (exponent, `inf`), a point, a sign only right after an exponent.
fn continues_number(c: u8, prev: u8) -> bool {
    let sign = matches!(c, b'-' | b'+');
    (c.is_ascii_alphanumeric() || c == b'.' || sign) && (!sign || matches!(prev, b'e' | b'E'))
}

/// Skips what is not usda syntax, starting at `text[i]`: a comment to the
/// end of its line, a string (single or triple quoted), an asset path
/// `@...@` or a prim path `<...>`. Returns the index after it, counting lines.
fn skip_opaque(text: &[u8], mut i: usize, line: &mut usize) -> usize {
    let c = text[i];
    if c == b'#' {
        while i < text.len() && text[i] != b'\n' {
            i += 1;
        }
        return i;
    }
    let close: Vec<u8> = match c {
        b'@' => vec![b'@'],
        b'<' => vec![b'>'],
        _ if text[i..].starts_with(&[c, c, c]) => vec![c, c, c],
        _ => vec![c],
    };
    // Paths end at their line; strings may span lines (triple quotes).
    let one_line = matches!(c, b'@' | b'<');
    i += close.len();
    while i < text.len() && !text[i..].starts_with(&close) {
        if one_line && text[i] == b'\n' {
            return i;
        }
        if text[i] == b'\\' {
            i += 1;
        } else if text[i] == b'\n' {
            *line += 1;
        }
        i += 1;
    }
    i + close.len()
}

/// Errors naming the file and line when `text` has either slip outside
/// strings, asset paths, prim paths and comments.
pub fn check_usda_text(file: &Path, text: &[u8]) -> Result<()> {
    let (mut i, mut line, mut depth) = (0usize, 1usize, 0i32);
    // What the last significant character was: a number's end, a comma, other.
    #[derive(PartialEq, Clone, Copy)]
    enum Last {
        Number,
        Comma,
        Other,
    }
    let mut last = Last::Other;
    let mut newline_since = false;
    while i < text.len() {
        let c = text[i];
        match c {
            b'\n' => {
                line += 1;
                newline_since = true;
                i += 1;
                continue;
            }
            b' ' | b'\t' | b'\r' => {
                i += 1;
                continue;
            }
            b'#' | b'"' | b'\'' | b'@' | b'<' => {
                i = skip_opaque(text, i, &mut line);
                last = Last::Other;
                continue;
            }
            b'(' | b'[' => depth += 1,
            b')' | b']' => depth -= 1,
            _ => {}
        }
        let starts_number = c.is_ascii_digit()
            || ((c == b'-' || c == b'+' || c == b'.')
                && text
                    .get(i + 1)
                    .is_some_and(|d| d.is_ascii_digit() || *d == b'.'));
        if starts_number && last == Last::Number && depth > 0 && !newline_since {
            bail!(
                "{}: line {line}: two numbers with no comma between them; the file is malformed usda",
                file.display()
            );
        }
        if c == b',' && last == Last::Comma && depth > 0 {
            bail!(
                "{}: line {line}: an empty element (two commas in a row); the file is malformed usda",
                file.display()
            );
        }
        newline_since = false;
        if starts_number {
            // Skip the number: digits, sign, point, exponent.
            i += 1;
            while i < text.len() && continues_number(text[i], text[i - 1]) {
                i += 1;
            }
            last = Last::Number;
            continue;
        }
        if c.is_ascii_alphabetic() || c == b'_' {
            while i < text.len()
                && (text[i].is_ascii_alphanumeric() || matches!(text[i], b'_' | b':' | b'.'))
            {
                i += 1;
            }
            last = Last::Other;
            continue;
        }
        last = if c == b',' { Last::Comma } else { Last::Other };
        i += 1;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(t: &str) -> Result<()> {
        check_usda_text(Path::new("x.usda"), t.as_bytes())
    }

    #[test]
    fn well_formed_usda_passes() {
        check(
            "#usda 1.0\n(\n    metersPerUnit = 0.01\n    startTimeCode = 1001\n    endTimeCode = 1002\n)\n\
             def Points \"M\" (kind = \"x 1 2\")\n{\n    point3f[] points.timeSamples = {\n        1001: [(0, 1.5e-3, -2), (1, 2, 3)],\n        1002: [(-0.5, .25, 3E+2), (1, 2, 3)],\n    }\n\
             int[] ids = [0, 1]\n    rel r = </Face/Skel_01>\n    asset a = @./x 1 2.usda@\n    # comment 1 2\n    string s = \"\"\"a\n1 2\"\"\"\n    float f = -inf\n}\n",
        )
        .unwrap();
    }

    #[test]
    fn the_slips_openusd_accepts_are_refused_with_their_line() {
        let e = check("#usda 1.0\ndef Points \"M\" {\n point3f[] points = [(0, 3.7 10.7)]\n}\n")
            .unwrap_err();
        assert!(e.to_string().contains("line 3: two numbers"), "{e}");
        let e = check("#usda 1.0\ndef Points \"M\" { int[] ids = [0, 1,, 2] }\n").unwrap_err();
        assert!(e.to_string().contains("line 2: an empty element"), "{e}");
    }
}
