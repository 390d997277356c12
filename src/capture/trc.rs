//! TRC marker tracks (Motive, OpenSim, Cortex): tab-separated text.
//!
//! Line 1 is `PathFileType …`; lines 2 and 3 are header keys and values
//! (`DataRate`, `NumFrames`, `NumMarkers`, `Units`, …); line 4 is `Frame#`,
//! `Time` and the marker names, each over three columns; line 5 the
//! `X1 Y1 Z1 …` labels. Then one row per frame: frame number, time, and
//! X, Y, Z per marker, empty where the marker was not seen. TRC says nothing
//! of the up axis: the caller gives it (Y, the Motive and OpenSim convention).

use std::collections::HashMap;
use std::path::Path;

use anyhow::{bail, Context, Result};

/// A TRC file's markers, as stored.
#[derive(Debug, Clone)]
pub struct TrcPoints {
    /// Marker names, in column order.
    pub names: Vec<String>,
    /// Each row's `Frame#`.
    pub frames: Vec<f64>,
    /// `DataRate`, frames per second.
    pub rate: f64,
    /// Metres per unit (from `Units`).
    pub meters_per_unit: f64,
    /// `positions[f][m]`, `None` where the cells are empty.
    pub positions: Vec<Vec<Option<[f64; 3]>>>,
}

fn units(file: &Path, u: &str) -> Result<f64> {
    Ok(match u.trim().to_ascii_lowercase().as_str() {
        "mm" => 0.001,
        "cm" => 0.01,
        "dm" => 0.1,
        "m" => 1.0,
        other => bail!(
            "{}: Units is {other:?}; fdls reads mm, cm, dm and m",
            file.display()
        ),
    })
}

/// Parses a TRC file's text. `file` names it in errors.
pub fn parse(file: &Path, text: &str) -> Result<TrcPoints> {
    let f = file.display();
    let lines: Vec<&str> = text.lines().map(|l| l.trim_end_matches('\r')).collect();
    if lines.len() < 5 || !lines[0].starts_with("PathFileType") {
        bail!(
            "{f}: not a TRC file: it does not start with a PathFileType line and four header lines"
        );
    }
    let keys: Vec<&str> = lines[1].split('\t').map(str::trim).collect();
    let values: Vec<&str> = lines[2].split('\t').map(str::trim).collect();
    let header: HashMap<&str, &str> = keys.iter().copied().zip(values.iter().copied()).collect();
    let get = |k: &str| {
        header
            .get(k)
            .copied()
            .with_context(|| format!("{f}: the TRC header (line 2) has no {k}"))
    };
    let rate: f64 = get("DataRate")?
        .parse()
        .ok()
        .filter(|r: &f64| r.is_finite() && *r > 0.0)
        .with_context(|| {
            format!(
                "{f}: DataRate {:?} is not a positive number",
                header["DataRate"]
            )
        })?;
    let meters_per_unit = units(file, get("Units")?)?;
    let declared_markers: usize = get("NumMarkers")?
        .parse()
        .with_context(|| format!("{f}: NumMarkers {:?} is not a count", header["NumMarkers"]))?;
    let declared_frames: Option<usize> = header.get("NumFrames").and_then(|n| n.parse().ok());
    let cols: Vec<&str> = lines[3].split('\t').collect();
    if cols.len() < 2 || !cols[0].trim().starts_with("Frame") || cols[1].trim() != "Time" {
        bail!("{f}: line 4 of a TRC file must start with Frame# and Time");
    }
    let names: Vec<String> = cols[2..]
        .iter()
        .map(|c| c.trim())
        .filter(|c| !c.is_empty())
        .map(str::to_string)
        .collect();
    if names.len() != declared_markers {
        bail!(
            "{f}: NumMarkers says {declared_markers} markers, line 4 names {}",
            names.len()
        );
    }
    let mut seen = HashMap::new();
    for (i, n) in names.iter().enumerate() {
        if let Some(j) = seen.insert(n.as_str(), i) {
            bail!(
                "{f}: the marker {n:?} is named twice (columns {} and {})",
                j + 1,
                i + 1
            );
        }
    }
    let (mut frames, mut positions) = (Vec::new(), Vec::new());
    for (i, line) in lines.iter().enumerate().skip(5) {
        if line.trim().is_empty() {
            continue;
        }
        let (frame, row) = parse_row(file, i + 1, line, names.len())?;
        if frames.last().is_some_and(|&p| frame <= p) {
            bail!(
                "{f}: line {}: frame {frame} does not follow frame {}",
                i + 1,
                frames[frames.len() - 1]
            );
        }
        frames.push(frame);
        positions.push(row);
    }
    if let Some(n) = declared_frames {
        if n != frames.len() {
            bail!(
                "{f}: NumFrames says {n} frames, the file holds {} rows (truncated?)",
                frames.len()
            );
        }
    }
    Ok(TrcPoints {
        names,
        frames,
        rate,
        meters_per_unit,
        positions,
    })
}

/// One data row: its frame number and markers (`None` where empty).
fn parse_row(
    file: &Path,
    line_no: usize,
    line: &str,
    markers: usize,
) -> Result<(f64, Vec<Option<[f64; 3]>>)> {
    let at = || format!("{}: line {line_no}", file.display());
    let cells: Vec<&str> = line.split('\t').map(str::trim).collect();
    if cells.len() > 2 + 3 * markers {
        bail!(
            "{}: {} cells, more than Frame#, Time and 3 per marker ({})",
            at(),
            cells.len(),
            2 + 3 * markers
        );
    }
    let frame: f64 = cells[0]
        .parse()
        .ok()
        .filter(|v: &f64| v.is_finite())
        .with_context(|| format!("{}: Frame# {:?} is not a number", at(), cells[0]))?;
    let cell = |k: usize| cells.get(k).copied().unwrap_or("");
    let mut row = Vec::with_capacity(markers);
    for m in 0..markers {
        let xyz = [cell(2 + 3 * m), cell(3 + 3 * m), cell(4 + 3 * m)];
        if xyz.iter().all(|c| c.is_empty()) {
            row.push(None);
            continue;
        }
        if xyz.iter().any(|c| c.is_empty()) {
            bail!(
                "{}: marker {} has {} of its 3 coordinates (a cut or damaged row?)",
                at(),
                m + 1,
                xyz.iter().filter(|c| !c.is_empty()).count()
            );
        }
        let mut p = [0.0; 3];
        for (v, c) in p.iter_mut().zip(xyz) {
            *v = c.parse().with_context(|| {
                format!(
                    "{}: marker {} has the coordinate {c:?}, not a number",
                    at(),
                    m + 1
                )
            })?;
        }
        row.push(Some(p));
    }
    Ok((frame, row))
}

/// Reads and parses a TRC file.
pub fn read_file(file: &Path) -> Result<TrcPoints> {
    let bytes = std::fs::read(file).with_context(|| format!("{}: cannot read", file.display()))?;
    let text = String::from_utf8(bytes)
        .with_context(|| format!("{}: a TRC file must be text (UTF-8)", file.display()))?;
    parse(file, &text)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TRC: &str = "PathFileType\t4\t(X/Y/Z)\tt.trc\n\
DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n\
60.00\t60.00\t2\t2\tcm\t60.00\t1\t2\n\
Frame#\tTime\ta\t\t\tb\t\t\n\
\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n\
\n\
1\t0.000\t1\t2\t3\t4\t5\t6\n\
2\t0.017\t\t\t\t7\t8\t9\n";

    #[test]
    fn header_names_rows_and_empty_cells() {
        let t = parse(Path::new("t.trc"), TRC).unwrap();
        assert_eq!(t.names, ["a", "b"]);
        assert_eq!(t.frames, [1.0, 2.0]);
        assert!((t.rate - 60.0).abs() < 1e-12 && (t.meters_per_unit - 0.01).abs() < 1e-12);
        assert_eq!(t.positions[0][1], Some([4.0, 5.0, 6.0]));
        assert_eq!(t.positions[1][0], None);
    }

    #[test]
    fn truncation_and_bad_cells_are_named() {
        let cut = &TRC[..TRC.len() - 3];
        let e = parse(Path::new("t.trc"), cut).unwrap_err().to_string();
        assert!(e.contains("t.trc") && e.contains("line 8"), "{e}");
        let e = parse(Path::new("t.trc"), &TRC.replace("\t5\t", "\tx\t"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 7") && e.contains("\"x\""), "{e}");
        let short = TRC.replace("2\t0.017\t\t\t\t7\t8\t9\n", "");
        let e = parse(Path::new("t.trc"), &short).unwrap_err().to_string();
        assert!(e.contains("NumFrames says 2"), "{e}");
    }
}
