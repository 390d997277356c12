//! The Alembic object model over Ogawa (AbcCoreOgawa's layout).
//!
//! Archive root group: \[0\] archive version, \[1\] library version, \[2\] the top
//! object, \[3\] archive metadata, \[4\] time samplings, \[5\] indexed metadata.
//! Object group: \[0\] its property compound, \[1..n\] child objects, last the
//! child object headers (with 32 bytes of hashes at the end). Compound
//! property group: one group per property, last the property headers. A
//! scalar property's group holds one data block per stored sample; an array
//! property's holds (data, dims) pairs. Sample data begins with a 16-byte key.

use anyhow::{bail, Result};

use super::ogawa::{Node, Ogawa};

/// Plain old data types, in Alembic's numbering.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pod {
    /// Boolean.
    Bool,
    /// Unsigned 8-bit integer.
    U8,
    /// Signed 8-bit integer.
    I8,
    /// Unsigned 16-bit integer.
    U16,
    /// Signed 16-bit integer.
    I16,
    /// Unsigned 32-bit integer.
    U32,
    /// Signed 32-bit integer.
    I32,
    /// Unsigned 64-bit integer.
    U64,
    /// Signed 64-bit integer.
    I64,
    /// Half-precision float.
    F16,
    /// Single-precision float.
    F32,
    /// Double-precision float.
    F64,
    /// UTF-8 string.
    String,
    /// Wide (UTF-32) string.
    WString,
}

impl Pod {
    fn from_code(c: u32) -> Option<Pod> {
        use Pod::*;
        Some(match c {
            0 => Bool,
            1 => U8,
            2 => I8,
            3 => U16,
            4 => I16,
            5 => U32,
            6 => I32,
            7 => U64,
            8 => I64,
            9 => F16,
            10 => F32,
            11 => F64,
            12 => String,
            13 => WString,
            _ => return None,
        })
    }

    /// Bytes per value.
    pub fn size(self) -> usize {
        use Pod::*;
        match self {
            Bool | U8 | I8 => 1,
            U16 | I16 | F16 => 2,
            U32 | I32 | F32 | WString => 4,
            U64 | I64 | F64 => 8,
            String => 1,
        }
    }
}

/// `key=value;key=value` metadata.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MetaData(pub Vec<(String, String)>);

impl MetaData {
    /// Parses Alembic's `key=value;key=value` metadata text.
    pub fn parse(s: &str) -> MetaData {
        MetaData(
            s.split(';')
                .filter(|kv| !kv.is_empty())
                .filter_map(|kv| {
                    kv.split_once('=')
                        .map(|(k, v)| (k.to_string(), v.to_string()))
                })
                .collect(),
        )
    }
    /// The value of a key.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.0
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

#[derive(Debug, Clone, PartialEq)]
/// When a property's samples are: Alembic's three time-sampling kinds.
pub enum TimeSampling {
    /// Every `step` from `start`.
    Uniform {
        /// The first sample's time, seconds.
        start: f64,
        /// Seconds between samples.
        step: f64,
    },
    /// `times` repeating every `period`.
    Cyclic {
        /// Seconds of one cycle.
        period: f64,
        /// The sample times within the first cycle.
        times: Vec<f64>,
    },
    /// Explicit times.
    Acyclic {
        /// Every sample's time, seconds.
        times: Vec<f64>,
    },
}

impl TimeSampling {
    /// Time in seconds of sample `i`.
    pub fn time(&self, i: usize) -> Option<f64> {
        match self {
            TimeSampling::Uniform { start, step } => Some(start + step * i as f64),
            TimeSampling::Cyclic { period, times } => {
                let n = times.len();
                Some(times[i % n] + period * (i / n) as f64)
            }
            TimeSampling::Acyclic { times } => times.get(i).copied(),
        }
    }

    /// Samples per second where the sampling has a rate.
    pub fn rate(&self) -> Option<f64> {
        match self {
            TimeSampling::Uniform { step, .. } if *step > 0.0 => Some(1.0 / step),
            TimeSampling::Cyclic { period, times } if *period > 0.0 => {
                Some(times.len() as f64 / period)
            }
            _ => None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
/// What a property holds.
pub enum PropertyKind {
    /// A group of properties.
    Compound,
    /// One value (or one fixed-size tuple) per sample.
    Scalar,
    /// An array of values per sample.
    Array,
}

#[derive(Debug, Clone)]
/// A property's header, as Alembic writes it.
pub struct PropertyHeader {
    /// Its name.
    pub name: String,
    /// Compound, scalar or array.
    pub kind: PropertyKind,
    /// Its value type.
    pub pod: Pod,
    /// Values per element (3 for a V3f).
    pub extent: u32,
    /// How many samples.
    pub num_samples: u32,
    /// The first sample that differs from sample 0.
    pub first_changed: u32,
    /// The last sample that differs from its predecessor.
    pub last_changed: u32,
    /// Index of its time sampling in the archive.
    pub time_sampling: usize,
    /// Its metadata (interpretation, geoScope, ...).
    pub meta: MetaData,
    /// The property's own group.
    pub group: u64,
}

impl PropertyHeader {
    /// Which stored sample holds logical sample `i` (unchanged runs are stored once).
    pub fn stored_index(&self, i: u32) -> u32 {
        if self.num_samples == 0 {
            return 0;
        }
        if i < self.first_changed || (self.first_changed == 0 && self.last_changed == 0) {
            0
        } else if i >= self.last_changed {
            (self.last_changed + 1).saturating_sub(self.first_changed)
        } else {
            i - self.first_changed + 1
        }
    }
}

#[derive(Debug, Clone)]
/// An object's header.
pub struct ObjectHeader {
    /// Its name.
    pub name: String,
    /// Its full path, e.g. `/markers_grp/noseBridge`.
    pub full_name: String,
    /// Its metadata (schema, ...).
    pub meta: MetaData,
    /// The Ogawa group holding it.
    pub group: u64,
}

impl ObjectHeader {
    /// The object's schema, e.g. `AbcGeom_Points_v1` (empty when it has none).
    pub fn schema(&self) -> &str {
        self.meta.get("schema").unwrap_or("")
    }
}

/// An Alembic archive opened on its Ogawa container.
pub struct Archive {
    /// The container.
    pub ogawa: Ogawa,
    /// The archive's time samplings (0 is the identity sampling).
    pub time_samplings: Vec<TimeSampling>,
    /// Archive-level metadata.
    pub meta: MetaData,
    indexed_meta: Vec<MetaData>,
}

/// Cap on nesting: deeper than any real scene, shallow enough for the stack.
const MAX_DEPTH: usize = 256;
const ACYCLIC_TPC: f64 = f64::MAX / 32.0;

struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
    what: &'static str,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        match self.pos.checked_add(n) {
            Some(end) if end <= self.buf.len() => {
                let s = &self.buf[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            _ => bail!(
                "{} truncated (needs {n} bytes at {} of {})",
                self.what,
                self.pos,
                self.buf.len()
            ),
        }
    }
    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }
    fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_le_bytes(self.take(8)?.try_into().unwrap()))
    }
    fn hinted(&mut self, hint: u32) -> Result<u32> {
        Ok(match hint {
            0 => self.u8()? as u32,
            1 => u16::from_le_bytes(self.take(2)?.try_into().unwrap()) as u32,
            2 => self.u32()?,
            _ => bail!("{}: bad size hint {hint}", self.what),
        })
    }
    fn done(&self) -> bool {
        self.pos >= self.buf.len()
    }
}

impl Archive {
    /// Opens and checks an archive.
    pub fn open(path: &std::path::Path) -> Result<Archive> {
        Self::from_ogawa(Ogawa::open(path)?)
    }

    /// The archive of an Ogawa container already read.
    pub fn from_ogawa(ogawa: Ogawa) -> Result<Archive> {
        let f = ogawa.file.display().to_string();
        let root = ogawa.root();
        let n = ogawa.num_children(root)?;
        if n < 6 {
            bail!("{f}: the archive root has {n} entries, Alembic needs 6: not an Alembic archive or corrupt");
        }
        let ctx = |e: anyhow::Error| anyhow::anyhow!("{f}: {e}");
        let meta_bytes = ogawa.data_child(root, 3)?;
        let meta = MetaData::parse(&String::from_utf8_lossy(meta_bytes));
        let time_samplings = read_time_samplings(ogawa.data_child(root, 4)?).map_err(ctx)?;
        let indexed_meta = read_indexed_meta(ogawa.data_child(root, 5)?).map_err(ctx)?;
        Ok(Archive {
            ogawa,
            time_samplings,
            meta,
            indexed_meta,
        })
    }

    fn file(&self) -> String {
        self.ogawa.file.display().to_string()
    }

    /// The top object (named "ABC").
    pub fn top(&self) -> Result<ObjectHeader> {
        let g = self.ogawa.group_child(self.ogawa.root(), 2)?;
        Ok(ObjectHeader {
            name: "ABC".into(),
            full_name: String::new(),
            meta: MetaData::default(),
            group: g,
        })
    }

    /// The child objects of an object.
    pub fn children(&self, obj: &ObjectHeader) -> Result<Vec<ObjectHeader>> {
        let n = self.ogawa.num_children(obj.group)? as usize;
        if n < 2 {
            return Ok(Vec::new());
        }
        let data = self.ogawa.data_child(obj.group, n - 1)?;
        if data.len() <= 32 {
            return Ok(Vec::new());
        }
        let mut c = Cursor {
            buf: &data[..data.len() - 32],
            pos: 0,
            what: "object headers",
        };
        let mut out = Vec::new();
        while !c.done() {
            let name_len = c.u32()? as usize;
            let name = String::from_utf8_lossy(c.take(name_len)?).into_owned();
            let mi = c.u8()?;
            let meta = if mi == 0xff {
                let l = c.u32()? as usize;
                MetaData::parse(&String::from_utf8_lossy(c.take(l)?))
            } else {
                self.indexed_meta.get(mi as usize).cloned().ok_or_else(|| {
                    anyhow::anyhow!(
                        "{}: object {name}: metadata index {mi} out of range",
                        self.file()
                    )
                })?
            };
            let k = out.len() + 1;
            if k >= n - 1 {
                bail!(
                    "{}: {} lists more child objects than its group holds: corrupt",
                    self.file(),
                    obj.full_name
                );
            }
            let group = self.ogawa.group_child(obj.group, k)?;
            let full_name = format!("{}/{}", obj.full_name, name);
            out.push(ObjectHeader {
                name,
                full_name,
                meta,
                group,
            });
        }
        Ok(out)
    }

    /// The object's top compound property group.
    pub fn properties_group(&self, obj: &ObjectHeader) -> Result<u64> {
        if self.ogawa.num_children(obj.group)? == 0 {
            return Ok(0);
        }
        self.ogawa.group_child(obj.group, 0)
    }

    /// The properties of a compound property group.
    pub fn properties(&self, compound: u64) -> Result<Vec<PropertyHeader>> {
        let n = self.ogawa.num_children(compound)? as usize;
        if n == 0 {
            return Ok(Vec::new());
        }
        let data = self.ogawa.data_child(compound, n - 1)?;
        let mut c = Cursor {
            buf: data,
            pos: 0,
            what: "property headers",
        };
        let mut out = Vec::new();
        while !c.done() {
            let info = c.u32()?;
            let kind = match info & 3 {
                0 => PropertyKind::Compound,
                1 => PropertyKind::Scalar,
                _ => PropertyKind::Array,
            };
            let hint = (info & 0xc) >> 2;
            let (mut pod, mut extent, mut num, mut first, mut last, mut ts) =
                (Pod::U8, 0, 0, 0, 0, 0usize);
            if kind != PropertyKind::Compound {
                pod = Pod::from_code((info & 0xf0) >> 4).ok_or_else(|| {
                    anyhow::anyhow!("{}: bad POD type {}", self.file(), (info & 0xf0) >> 4)
                })?;
                extent = (info & 0xff000) >> 12;
                num = c.hinted(hint)?;
                if info & 0x200 != 0 {
                    first = c.hinted(hint)?;
                    last = c.hinted(hint)?;
                } else if info & 0x800 != 0 {
                    first = 0;
                    last = 0;
                } else {
                    // Alembic's default: every sample after the first changed.
                    first = 1;
                    last = num.saturating_sub(1);
                }
                if info & 0x100 != 0 {
                    ts = c.hinted(hint)? as usize;
                }
                if ts >= self.time_samplings.len() {
                    bail!(
                        "{}: property time sampling index {ts} out of range ({} samplings)",
                        self.file(),
                        self.time_samplings.len()
                    );
                }
                if first > last && !(first == 1 && last == 0) {
                    bail!(
                        "{}: property first/last changed index {first} > {last}: corrupt",
                        self.file()
                    );
                }
            }
            let name_len = c.hinted(hint)? as usize;
            let name = String::from_utf8_lossy(c.take(name_len)?).into_owned();
            let mi = (info & 0xff00000) >> 20;
            let meta = if mi == 0xff {
                let l = c.hinted(hint)? as usize;
                MetaData::parse(&String::from_utf8_lossy(c.take(l)?))
            } else {
                self.indexed_meta.get(mi as usize).cloned().ok_or_else(|| {
                    anyhow::anyhow!(
                        "{}: property {name}: metadata index {mi} out of range",
                        self.file()
                    )
                })?
            };
            if out.len() >= n - 1 {
                bail!(
                    "{}: more property headers than property groups: corrupt",
                    self.file()
                );
            }
            let group = match self.ogawa.child(compound, out.len())? {
                Node::Group(g) => g,
                Node::Data(_) => bail!("{}: property {name} is not a group: corrupt", self.file()),
            };
            out.push(PropertyHeader {
                name,
                kind,
                pod,
                extent,
                num_samples: num,
                first_changed: first,
                last_changed: last,
                time_sampling: ts,
                meta,
                group,
            });
        }
        Ok(out)
    }

    /// The property of a compound group by name.
    pub fn property(&self, compound: u64, name: &str) -> Result<Option<PropertyHeader>> {
        Ok(self
            .properties(compound)?
            .into_iter()
            .find(|p| p.name == name))
    }

    /// Raw bytes of logical sample `i` of a scalar or array property (key
    /// stripped), and for arrays the element count from the dims block.
    pub fn sample(&self, p: &PropertyHeader, i: u32) -> Result<(&[u8], usize)> {
        if p.kind == PropertyKind::Compound {
            bail!(
                "{}: {} is a compound, not a sampled property",
                self.file(),
                p.name
            );
        }
        if i >= p.num_samples.max(1) {
            bail!(
                "{}: {} has {} samples, asked for {i}",
                self.file(),
                p.name,
                p.num_samples
            );
        }
        let s = p.stored_index(i) as usize;
        let (data, dims) = match p.kind {
            PropertyKind::Scalar => (self.ogawa.data_child(p.group, s)?, &[][..]),
            _ => (
                self.ogawa.data_child(p.group, 2 * s)?,
                self.ogawa.data_child(p.group, 2 * s + 1)?,
            ),
        };
        if data.is_empty() {
            return Ok((&[], 0));
        }
        if data.len() < 16 {
            bail!(
                "{}: {} sample {i} is shorter than its 16-byte key: corrupt",
                self.file(),
                p.name
            );
        }
        let body = &data[16..];
        let elem = p.pod.size() * p.extent.max(1) as usize;
        let count = if dims.is_empty() {
            body.len() / elem
        } else {
            if dims.len() % 8 != 0 {
                bail!(
                    "{}: {} sample {i} has malformed dimensions",
                    self.file(),
                    p.name
                );
            }
            let mut n: u64 = 1;
            for d in dims.chunks(8) {
                n = n.saturating_mul(u64::from_le_bytes(d.try_into().unwrap()));
            }
            n as usize
        };
        if p.pod != Pod::String
            && p.pod != Pod::WString
            && count.checked_mul(elem).is_none_or(|b| b > body.len())
        {
            bail!(
                "{}: {} sample {i} claims {count} elements but holds {} bytes: corrupt",
                self.file(),
                p.name,
                body.len()
            );
        }
        Ok((body, count))
    }

    /// The time of sample `i` of a property.
    pub fn sample_time(&self, p: &PropertyHeader, i: u32) -> Result<f64> {
        self.time_samplings[p.time_sampling]
            .time(i as usize)
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "{}: {} sample {i} has no time in its acyclic sampling",
                    self.file(),
                    p.name
                )
            })
    }

    /// Walks every object depth-first; `visit` gets each with its parent chain.
    pub fn walk(
        &self,
        mut visit: impl FnMut(&ObjectHeader, &[ObjectHeader]) -> Result<()>,
    ) -> Result<()> {
        let top = self.top()?;
        let mut stack = vec![top];
        self.walk_rec(&mut stack, &mut visit)
    }

    fn walk_rec(
        &self,
        stack: &mut Vec<ObjectHeader>,
        visit: &mut impl FnMut(&ObjectHeader, &[ObjectHeader]) -> Result<()>,
    ) -> Result<()> {
        if stack.len() > MAX_DEPTH {
            bail!(
                "{}: objects nest deeper than {MAX_DEPTH}: a cycle or corrupt file",
                self.file()
            );
        }
        let me = stack.last().unwrap().clone();
        for child in self.children(&me)? {
            if stack.iter().any(|o| o.group == child.group) {
                bail!(
                    "{}: object {} contains itself: corrupt",
                    self.file(),
                    child.full_name
                );
            }
            visit(&child, stack)?;
            stack.push(child);
            self.walk_rec(stack, visit)?;
            stack.pop();
        }
        Ok(())
    }
}

fn read_time_samplings(data: &[u8]) -> Result<Vec<TimeSampling>> {
    let mut c = Cursor {
        buf: data,
        pos: 0,
        what: "time samplings",
    };
    let mut out = Vec::new();
    while !c.done() {
        let _max_sample = c.u32()?;
        let tpc = c.f64()?;
        let n = c.u32()? as usize;
        if n == 0 || n > data.len() / 8 {
            bail!("time sampling with {n} sample times: corrupt");
        }
        let times = (0..n).map(|_| c.f64()).collect::<Result<Vec<_>>>()?;
        if !tpc.is_finite() || times.iter().any(|t| !t.is_finite()) {
            bail!("time sampling with non-finite times: corrupt");
        }
        out.push(if tpc == ACYCLIC_TPC {
            TimeSampling::Acyclic { times }
        } else if n == 1 {
            TimeSampling::Uniform {
                start: times[0],
                step: tpc,
            }
        } else {
            TimeSampling::Cyclic { period: tpc, times }
        });
    }
    if out.is_empty() {
        // Every archive has the identity sampling at index 0.
        out.push(TimeSampling::Uniform {
            start: 0.0,
            step: 1.0,
        });
    }
    Ok(out)
}

fn read_indexed_meta(data: &[u8]) -> Result<Vec<MetaData>> {
    // Index 0 is always the empty metadata; the file lists the rest.
    let mut out = vec![MetaData::default()];
    let mut c = Cursor {
        buf: data,
        pos: 0,
        what: "indexed metadata",
    };
    while !c.done() {
        let n = c.u8()? as usize;
        out.push(MetaData::parse(&String::from_utf8_lossy(c.take(n)?)));
    }
    Ok(out)
}

/// Decodes numeric sample bytes as f64s.
pub fn decode_f64(pod: Pod, bytes: &[u8], count: usize) -> Result<Vec<f64>> {
    let need = count * pod.size();
    if bytes.len() < need {
        bail!("sample holds {} bytes, needs {need}", bytes.len());
    }
    let b = &bytes[..need];
    Ok(match pod {
        Pod::F32 => b
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64)
            .collect(),
        Pod::F64 => b
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect(),
        Pod::F16 => b
            .chunks_exact(2)
            .map(|c| half::f16::from_le_bytes(c.try_into().unwrap()).to_f64())
            .collect(),
        Pod::I32 => b
            .chunks_exact(4)
            .map(|c| i32::from_le_bytes(c.try_into().unwrap()) as f64)
            .collect(),
        Pod::U32 => b
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes(c.try_into().unwrap()) as f64)
            .collect(),
        Pod::I64 => b
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().unwrap()) as f64)
            .collect(),
        Pod::U64 => b
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().unwrap()) as f64)
            .collect(),
        Pod::I16 => b
            .chunks_exact(2)
            .map(|c| i16::from_le_bytes(c.try_into().unwrap()) as f64)
            .collect(),
        Pod::U16 => b
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes(c.try_into().unwrap()) as f64)
            .collect(),
        Pod::I8 => b.iter().map(|&x| x as i8 as f64).collect(),
        Pod::U8 | Pod::Bool => b.iter().map(|&x| x as f64).collect(),
        Pod::String | Pod::WString => bail!("a string property where numbers were expected"),
    })
}

/// Decodes integer sample bytes as i64s.
pub fn decode_i64(pod: Pod, bytes: &[u8], count: usize) -> Result<Vec<i64>> {
    let need = count * pod.size();
    if bytes.len() < need {
        bail!("sample holds {} bytes, needs {need}", bytes.len());
    }
    let b = &bytes[..need];
    Ok(match pod {
        Pod::I32 => b
            .chunks_exact(4)
            .map(|c| i32::from_le_bytes(c.try_into().unwrap()) as i64)
            .collect(),
        Pod::U32 => b
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes(c.try_into().unwrap()) as i64)
            .collect(),
        Pod::I64 => b
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
            .collect(),
        Pod::U64 => b
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().unwrap()).min(i64::MAX as u64) as i64)
            .collect(),
        Pod::I16 => b
            .chunks_exact(2)
            .map(|c| i16::from_le_bytes(c.try_into().unwrap()) as i64)
            .collect(),
        Pod::U16 => b
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes(c.try_into().unwrap()) as i64)
            .collect(),
        Pod::I8 => b.iter().map(|&x| x as i8 as i64).collect(),
        Pod::U8 | Pod::Bool => b.iter().map(|&x| x as i64).collect(),
        _ => bail!("a non-integer property where integers were expected"),
    })
}

/// Null-terminated strings of a string sample.
pub fn decode_strings(bytes: &[u8]) -> Vec<String> {
    let mut out: Vec<String> = bytes
        .split(|&b| b == 0)
        .map(|s| String::from_utf8_lossy(s).into_owned())
        .collect();
    if bytes.last() == Some(&0) {
        out.pop();
    }
    out
}
