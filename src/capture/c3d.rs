//! C3D marker tracks (Vicon, OptiTrack, Qualisys): fdls's own reader.
//!
//! A C3D file is 512-byte blocks: a header block, a parameter section of
//! groups and typed parameters, and a data section of frames, each frame every
//! 3D point's X, Y, Z and a residual word, then the analog samples (skipped).
//! Points are floats when `POINT:SCALE` is negative, else 16-bit integers
//! times the scale. The parameter section's processor byte says how numbers
//! are stored: Intel (little-endian IEEE), DEC (little-endian integers, VAX
//! F floats) or MIPS (big-endian IEEE). A negative residual marks a point
//! invalid (occluded), as do non-finite coordinates (ezc3d's NaN). Every offset is checked against the file: a truncated
//! or corrupt file is an error naming it, never a panic.
//!
//! C3D says nothing of the up axis: the caller gives it (Z, the Vicon and
//! OptiTrack convention, unless the user says otherwise).

use std::collections::HashMap;
use std::path::Path;

use anyhow::{bail, Context, Result};

const BLOCK: usize = 512;

/// How a file stores numbers (the parameter section's fourth byte).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Processor {
    /// 84: little-endian integers, IEEE floats.
    Intel,
    /// 85: little-endian integers, DEC (VAX F) floats.
    Dec,
    /// 86: big-endian integers and IEEE floats (SGI/MIPS).
    Mips,
}

impl Processor {
    fn from_byte(b: u8) -> Option<Processor> {
        match b {
            84 => Some(Processor::Intel),
            85 => Some(Processor::Dec),
            86 => Some(Processor::Mips),
            _ => None,
        }
    }

    /// The name C3D's documentation uses.
    pub fn name(self) -> &'static str {
        match self {
            Processor::Intel => "Intel",
            Processor::Dec => "DEC",
            Processor::Mips => "MIPS",
        }
    }
}

/// The 3D points of a C3D file, as stored.
#[derive(Debug, Clone)]
pub struct C3dPoints {
    /// Point labels (trimmed), one per point.
    pub labels: Vec<String>,
    /// The first frame's number (the header's, 1-based as written).
    pub first_frame: u32,
    /// `POINT:RATE` (or the header's rate), frames per second.
    pub rate: f64,
    /// Metres per unit of the positions (from `POINT:UNITS`).
    pub meters_per_unit: f64,
    /// The processor type numbers were stored for.
    pub processor: Processor,
    /// Whether points are stored as floats (else scaled integers).
    pub float_storage: bool,
    /// `positions[f][p]`, `None` where the residual marks it invalid.
    pub positions: Vec<Vec<Option<[f64; 3]>>>,
}

/// Bounds-checked reads in the file's number format.
struct Bytes<'a> {
    file: &'a Path,
    data: &'a [u8],
    proc: Processor,
}

impl<'a> Bytes<'a> {
    fn slice(&self, at: usize, len: usize, what: &str) -> Result<&'a [u8]> {
        at.checked_add(len)
            .and_then(|end| self.data.get(at..end))
            .with_context(|| {
                format!(
                    "{}: truncated or corrupt C3D: {what} at byte {at} (+{len}) lies beyond the end of the file ({} bytes)",
                    self.file.display(),
                    self.data.len()
                )
            })
    }

    fn u8(&self, at: usize, what: &str) -> Result<u8> {
        Ok(self.slice(at, 1, what)?[0])
    }

    fn word(&self, at: usize, what: &str) -> Result<[u8; 2]> {
        let s = self.slice(at, 2, what)?;
        Ok([s[0], s[1]])
    }

    fn u16(&self, at: usize, what: &str) -> Result<u16> {
        Ok(self.decode_u16(self.word(at, what)?))
    }

    fn decode_u16(&self, b: [u8; 2]) -> u16 {
        match self.proc {
            Processor::Mips => u16::from_be_bytes(b),
            _ => u16::from_le_bytes(b),
        }
    }

    fn f32(&self, at: usize, what: &str) -> Result<f32> {
        let s = self.slice(at, 4, what)?;
        Ok(self.decode_f32([s[0], s[1], s[2], s[3]]))
    }

    fn decode_f32(&self, b: [u8; 4]) -> f32 {
        match self.proc {
            Processor::Intel => f32::from_le_bytes(b),
            Processor::Mips => f32::from_be_bytes(b),
            Processor::Dec => dec_to_ieee(b),
        }
    }
}

/// A DEC (VAX F) float's value. Its bits are IEEE's with the two 16-bit
/// words swapped and an exponent bias 2 higher, so the IEEE number of the
/// swapped bytes is 4 times the value. A zero exponent is zero.
pub fn dec_to_ieee(b: [u8; 4]) -> f32 {
    if b[1] & 0x7f == 0 && b[0] & 0x80 == 0 {
        return 0.0;
    }
    f32::from_le_bytes([b[2], b[3], b[0], b[1]]) / 4.0
}

/// One parameter's type, dimensions and raw data.
#[derive(Debug, Clone)]
struct Param<'a> {
    /// -1 char, 1 byte, 2 integer, 4 float.
    kind: i8,
    dims: Vec<usize>,
    data: &'a [u8],
}

/// The parameter section: `(GROUP, NAME)` upper-cased to parameter.
struct Params<'a> {
    map: HashMap<(String, String), Param<'a>>,
}

fn parse_params<'a>(b: &Bytes<'a>, start: usize) -> Result<Params<'a>> {
    let blocks = b.u8(start + 2, "the parameter section's block count")? as usize;
    let end = (start + blocks.max(1) * BLOCK).min(b.data.len());
    let mut groups: HashMap<u8, String> = HashMap::new();
    let mut raw: Vec<(u8, String, Param<'a>)> = Vec::new();
    let mut pos = start + 4;
    while pos + 2 <= end {
        let nchars = b.u8(pos, "a parameter's name length")? as i8;
        if nchars == 0 {
            break;
        }
        let id = b.u8(pos + 1, "a parameter's group id")? as i8;
        let len = nchars.unsigned_abs() as usize;
        let name = String::from_utf8_lossy(b.slice(pos + 2, len, "a parameter name")?)
            .trim()
            .to_ascii_uppercase();
        let off_at = pos + 2 + len;
        let offset = b.u16(off_at, "a parameter's offset")? as i16;
        if id < 0 {
            groups.insert(id.unsigned_abs(), name);
        } else if id > 0 {
            let kind = b.u8(off_at + 2, "a parameter's type")? as i8;
            if !matches!(kind, -1 | 1 | 2 | 4) {
                bail!(
                    "{}: corrupt C3D parameter {name}: type {kind} is none of -1, 1, 2, 4",
                    b.file.display()
                );
            }
            let ndims = b.u8(off_at + 3, "a parameter's dimension count")? as usize;
            let dims: Vec<usize> = b
                .slice(off_at + 4, ndims, "a parameter's dimensions")?
                .iter()
                .map(|&d| d as usize)
                .collect();
            let bytes = dims
                .iter()
                .try_fold(kind.unsigned_abs() as usize, |n, &d| n.checked_mul(d))
                .with_context(|| {
                    format!(
                        "{}: corrupt C3D parameter {name}: its dimensions overflow",
                        b.file.display()
                    )
                })?;
            let data = b.slice(off_at + 4 + ndims, bytes, "a parameter's data")?;
            raw.push((id as u8, name, Param { kind, dims, data }));
        }
        if offset <= 0 {
            break;
        }
        pos = off_at + offset as usize;
    }
    let map = raw
        .into_iter()
        .filter_map(|(id, name, p)| Some(((groups.get(&id)?.clone(), name), p)))
        .collect();
    Ok(Params { map })
}

impl<'a> Params<'a> {
    fn get(&self, group: &str, name: &str) -> Option<&Param<'a>> {
        self.map.get(&(group.to_string(), name.to_string()))
    }

    /// The parameter's numbers (integers unsigned: counts above 32767 are common).
    fn numbers(&self, b: &Bytes, group: &str, name: &str) -> Option<Vec<f64>> {
        let p = self.get(group, name)?;
        Some(match p.kind {
            1 => p.data.iter().map(|&v| v as f64).collect(),
            2 => p
                .data
                .chunks_exact(2)
                .map(|c| b.decode_u16([c[0], c[1]]) as f64)
                .collect(),
            4 => p
                .data
                .chunks_exact(4)
                .map(|c| b.decode_f32([c[0], c[1], c[2], c[3]]) as f64)
                .collect(),
            _ => return None,
        })
    }

    fn number(&self, b: &Bytes, group: &str, name: &str) -> Option<f64> {
        self.numbers(b, group, name)?.first().copied()
    }

    /// A char parameter's strings, trimmed: one per column of a 2-D array.
    fn strings(&self, group: &str, name: &str) -> Option<Vec<String>> {
        let p = self.get(group, name)?;
        if p.kind != -1 {
            return None;
        }
        let width = p.dims.first().copied().unwrap_or(p.data.len()).max(1);
        Some(
            p.data
                .chunks(width)
                .map(|c| {
                    String::from_utf8_lossy(c)
                        .trim_matches(|ch: char| ch == '\0' || ch.is_whitespace())
                        .to_string()
                })
                .collect(),
        )
    }
}

/// Metres per unit of a `POINT:UNITS` string.
fn meters_per_unit(file: &Path, units: Option<&str>) -> Result<f64> {
    Ok(match units.map(|u| u.to_ascii_lowercase()) {
        None => {
            log::warn!(
                "{}: no POINT:UNITS; taking millimetres (C3D's convention)",
                file.display()
            );
            0.001
        }
        Some(u) => match u.as_str() {
            "mm" | "millimeters" | "millimetres" | "" => 0.001,
            "cm" | "centimeters" | "centimetres" => 0.01,
            "dm" => 0.1,
            "m" | "meters" | "metres" => 1.0,
            other => bail!(
                "{}: POINT:UNITS is {other:?}; fdls reads mm, cm, dm and m",
                file.display()
            ),
        },
    })
}

/// The labels of `count` points: `POINT:LABELS`, then `LABELS2`, `LABELS3`, …
/// (a group holds at most 255). Points without a label are named
/// `unlabelled_N` (1-based) and warned about; a label used twice is an error.
fn point_labels(file: &Path, params: &Params, count: usize) -> Result<Vec<String>> {
    let mut labels: Vec<String> = params.strings("POINT", "LABELS").unwrap_or_default();
    for k in 2.. {
        let Some(more) = params.strings("POINT", &format!("LABELS{k}")) else {
            break;
        };
        labels.extend(more);
    }
    labels.truncate(count);
    let unlabelled = count - labels.len().min(count);
    for i in labels.len()..count {
        labels.push(format!("unlabelled_{}", i + 1));
    }
    for (i, l) in labels.iter_mut().enumerate() {
        if l.is_empty() {
            *l = format!("unlabelled_{}", i + 1);
        }
    }
    if unlabelled > 0 {
        log::warn!(
            "{}: {unlabelled} point(s) have no label in POINT:LABELS…",
            file.display()
        );
    }
    let mut seen: HashMap<&str, usize> = HashMap::new();
    for (i, l) in labels.iter().enumerate() {
        if let Some(j) = seen.insert(l, i) {
            bail!(
                "{}: the label {l:?} names two points ({} and {}); each marker must have its own",
                file.display(),
                j + 1,
                i + 1
            );
        }
    }
    Ok(labels)
}

/// The frame count: the header's first and last frame, or, for long takes
/// whose count a 16-bit word cannot hold, `TRIAL:ACTUAL_START_FIELD`/`END_FIELD`
/// (two words each) or `POINT:FRAMES`.
fn frame_span(b: &Bytes, params: &Params, first: u16, last: u16) -> (u32, usize) {
    let two_words = |name: &str| -> Option<u32> {
        let v = params.numbers(b, "TRIAL", name)?;
        Some(*v.first()? as u32 | (*v.get(1).unwrap_or(&0.0) as u32) << 16)
    };
    if let (Some(s), Some(e)) = (
        two_words("ACTUAL_START_FIELD"),
        two_words("ACTUAL_END_FIELD"),
    ) {
        if e >= s && s > 0 {
            return (s, (e - s + 1) as usize);
        }
    }
    let header = if last >= first {
        (last - first) as usize + 1
    } else {
        0
    };
    let point_frames = params.number(b, "POINT", "FRAMES").unwrap_or(0.0);
    let count = if point_frames > header as f64 && last == u16::MAX {
        point_frames as usize
    } else {
        header
    };
    (first as u32, count)
}

/// Parses a whole C3D file held in memory. `file` names it in errors.
pub fn parse(file: &Path, data: &[u8]) -> Result<C3dPoints> {
    let (b, pstart) = open(file, data)?;
    let params = parse_params(&b, pstart)?;
    let layout = Layout::read(&b, &params)?;
    let units = params.strings("POINT", "UNITS");
    let meters = meters_per_unit(
        file,
        units.as_ref().and_then(|u| u.first().map(|s| s.as_str())),
    )?;
    let labels = point_labels(file, &params, layout.points)?;
    let need = layout.frames.saturating_mul(layout.frame_bytes);
    let have = data.len().saturating_sub(layout.data_at);
    if layout.frames == 0 {
        bail!(
            "{}: the C3D file holds no frames (header frames {}-{})",
            file.display(),
            layout.first_frame,
            layout.last_frame
        );
    }
    if need > have || layout.data_at > data.len() {
        bail!(
            "{}: truncated C3D: {} frames of {} points need {need} bytes of data from byte {}, the file holds {have}",
            file.display(),
            layout.frames,
            layout.points,
            layout.data_at
        );
    }
    Ok(C3dPoints {
        labels,
        first_frame: layout.first_frame,
        rate: layout.rate,
        meters_per_unit: meters,
        processor: b.proc,
        float_storage: layout.scale < 0.0,
        positions: read_points(&b, &layout),
    })
}

/// The header's checks and the parameter section's processor: the reader in
/// the file's number format, and where the parameters start.
fn open<'a>(file: &'a Path, data: &'a [u8]) -> Result<(Bytes<'a>, usize)> {
    if data.len() < BLOCK {
        bail!(
            "{}: not a C3D file: {} bytes, shorter than its 512-byte header",
            file.display(),
            data.len()
        );
    }
    if data[1] != 0x50 {
        bail!(
            "{}: not a C3D file: byte 2 is {:#04x}, not the 0x50 that C3D headers hold",
            file.display(),
            data[1]
        );
    }
    let param_block = data[0] as usize;
    if param_block == 0 {
        bail!(
            "{}: corrupt C3D header: the parameter section starts at block 0",
            file.display()
        );
    }
    let pstart = (param_block - 1) * BLOCK;
    let probe = Bytes {
        file,
        data,
        proc: Processor::Intel,
    };
    let pbyte = probe.u8(pstart + 3, "the processor type")?;
    let proc = Processor::from_byte(pbyte).with_context(|| {
        format!(
            "{}: corrupt C3D: processor type {pbyte} is none of 84 (Intel), 85 (DEC), 86 (MIPS)",
            file.display()
        )
    })?;
    Ok((Bytes { file, data, proc }, pstart))
}

/// Where the point data lies and how it is stored (header and parameters).
struct Layout {
    points: usize,
    frames: usize,
    first_frame: u32,
    last_frame: u16,
    rate: f64,
    scale: f64,
    data_at: usize,
    frame_bytes: usize,
}

impl Layout {
    fn read(b: &Bytes, params: &Params) -> Result<Layout> {
        let f = b.file.display();
        let points = b.u16(2, "the point count")? as usize;
        let analog = b.u16(4, "the analog count")? as usize;
        let (first, last) = (b.u16(6, "the first frame")?, b.u16(8, "the last frame")?);
        if let Some(used) = params.number(b, "POINT", "USED") {
            if used as usize != points {
                bail!("{f}: corrupt C3D: the header holds {points} points, POINT:USED says {used}");
            }
        }
        if points == 0 {
            bail!("{f}: the C3D file holds no 3D points");
        }
        let scale = params
            .number(b, "POINT", "SCALE")
            .unwrap_or(b.f32(12, "the scale")? as f64);
        let header_rate = b.f32(20, "the frame rate")? as f64;
        let rate = params.number(b, "POINT", "RATE").unwrap_or(header_rate);
        if !(rate.is_finite() && rate > 0.0) {
            bail!("{f}: the C3D frame rate is {rate}; it must be a positive number");
        }
        if !scale.is_finite() || scale == 0.0 {
            bail!("{f}: POINT:SCALE is {scale}; it must be a non-zero number");
        }
        let mut start_block = b.u16(16, "the data start")? as usize;
        if start_block == 0 {
            start_block = params.number(b, "POINT", "DATA_START").unwrap_or(0.0) as usize;
        }
        if start_block == 0 {
            bail!("{f}: corrupt C3D: the data section starts at block 0");
        }
        let (first_frame, frames) = frame_span(b, params, first, last);
        let word = if scale < 0.0 { 4 } else { 2 };
        Ok(Layout {
            points,
            frames,
            first_frame,
            last_frame: last,
            rate,
            scale,
            data_at: (start_block - 1) * BLOCK,
            frame_bytes: (4 * points + analog) * word,
        })
    }
}

/// The data section's points (its size is checked by the caller).
fn read_points(b: &Bytes, l: &Layout) -> Vec<Vec<Option<[f64; 3]>>> {
    let (points, scale) = (l.points, l.scale);
    let section = &b.data[l.data_at..l.data_at + l.frames * l.frame_bytes];
    section
        .chunks_exact(l.frame_bytes.max(1))
        .take(l.frames)
        .map(|frame| {
            if scale < 0.0 {
                frame[..points * 16]
                    .chunks_exact(16)
                    .map(|p| {
                        let v = |k: usize| b.decode_f32([p[k], p[k + 1], p[k + 2], p[k + 3]]);
                        let xyz = [v(0) as f64, v(4) as f64, v(8) as f64];
                        // ezc3d writes a missing point as NaN with a zero residual.
                        (v(12) >= 0.0 && xyz.iter().all(|c| c.is_finite())).then_some(xyz)
                    })
                    .collect()
            } else {
                frame[..points * 8]
                    .chunks_exact(8)
                    .map(|p| {
                        let v = |k: usize| b.decode_u16([p[k], p[k + 1]]) as i16;
                        (v(6) >= 0).then(|| {
                            [
                                v(0) as f64 * scale,
                                v(2) as f64 * scale,
                                v(4) as f64 * scale,
                            ]
                        })
                    })
                    .collect()
            }
        })
        .collect()
}

/// Reads and parses a C3D file.
pub fn read_file(file: &Path) -> Result<C3dPoints> {
    let data = std::fs::read(file).with_context(|| format!("{}: cannot read", file.display()))?;
    parse(file, &data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dec_floats_are_ieee_over_four_with_swapped_words() {
        for v in [1.0f32, -2.5, 1623.1926, 1e-3, 65504.0] {
            let ieee = (v * 4.0).to_le_bytes();
            let dec = [ieee[2], ieee[3], ieee[0], ieee[1]];
            assert_eq!(dec_to_ieee(dec).to_bits(), v.to_bits(), "{v}");
        }
        assert_eq!(dec_to_ieee([0, 0, 0x12, 0x34]).to_bits(), 0.0f32.to_bits());
    }

    /// fuzz/artifacts/c3d/crash-4464e86d: no frames (last before first) and
    /// the data section past the end of the file sliced out of range.
    #[test]
    fn no_frames_and_data_past_the_end_are_errors() {
        let mut d = vec![0u8; 1088];
        d[..24].copy_from_slice(&[
            2, 0x50, 1, 0, 0, 0, 57, 0, 18, 0, 0, 0, 0xcd, 0xcc, 0x4c, 0x3d, 6, 0, 0, 0, 0, 0,
            0xc8, 0x42,
        ]);
        d[512..516].copy_from_slice(&[1, 0x50, 1, 84]);
        let e = parse(Path::new("z.c3d"), &d).unwrap_err().to_string();
        assert!(e.contains("z.c3d") && e.contains("no frames"), "{e}");
        d[8] = 60; // frames 57-60, data at block 6: past the end
        let e = parse(Path::new("z.c3d"), &d).unwrap_err().to_string();
        assert!(e.contains("truncated"), "{e}");
    }

    #[test]
    fn short_and_foreign_files_are_named_errors() {
        let e = parse(Path::new("x.c3d"), b"hello").unwrap_err().to_string();
        assert!(e.contains("x.c3d") && e.contains("shorter"), "{e}");
        let mut d = vec![0u8; 1024];
        d[0] = 2;
        d[1] = 0x50;
        d[512 + 3] = 99;
        let e = parse(Path::new("y.c3d"), &d).unwrap_err().to_string();
        assert!(
            e.contains("y.c3d") && e.contains("processor type 99"),
            "{e}"
        );
    }
}
