//! The Ogawa container: a tree of groups and data blocks in one
//! little-endian file.
//!
//! Header: `"Ogawa"`, a frozen byte (0xff once the writer finished), a u16
//! version (1), then the u64 offset of the root group. A group is a u64 child
//! count followed by that many u64 child offsets; the top bit of an offset
//! marks a data block, and offset 0 is an empty group or empty data. A data
//! block is a u64 size followed by the bytes.
//!
//! The file is memory-mapped and blocks are handed out as borrowed slices.
//! Every offset and count is checked against the file size, so a malformed
//! or truncated file is an error, never a panic or an out-of-bounds read.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

const DATA_BIT: u64 = 1 << 63;
const HEADER_LEN: usize = 16;

/// A child of a group: a group or a data block, by file offset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Node {
    /// A group, by its offset.
    Group(u64),
    /// A data block, by its offset.
    Data(u64),
}

impl Node {
    fn from_raw(raw: u64) -> Node {
        if raw & DATA_BIT != 0 {
            Node::Data(raw & !DATA_BIT)
        } else {
            Node::Group(raw)
        }
    }
}

enum Bytes {
    Mapped(memmap2::Mmap),
    Owned(Vec<u8>),
}

/// An Ogawa container: a memory-mapped (or in-memory) file of groups and data blocks.
pub struct Ogawa {
    /// The file, for messages.
    pub file: PathBuf,
    bytes: Bytes,
    root: u64,
}

impl Ogawa {
    /// Maps and checks a file.
    pub fn open(path: &Path) -> Result<Ogawa> {
        if path.is_dir() {
            anyhow::bail!("{}: is a directory, not an Alembic archive", path.display());
        }
        let f = std::fs::File::open(path)
            .with_context(|| format!("{}: cannot open", path.display()))?;
        let len = f
            .metadata()
            .with_context(|| format!("{}: cannot stat", path.display()))?
            .len();
        let bytes = if len == 0 {
            Bytes::Owned(Vec::new())
        } else {
            // SAFETY: the map is read-only and private to this process; a file
            // truncated underneath us by another process is the one hazard,
            // as with every mmap reader.
            Bytes::Mapped(
                unsafe { memmap2::Mmap::map(&f) }
                    .with_context(|| format!("{}: cannot map", path.display()))?,
            )
        };
        Self::from_bytes(path, bytes)
    }

    /// An in-memory archive (fuzzing, tests).
    pub fn from_vec(name: &Path, bytes: Vec<u8>) -> Result<Ogawa> {
        Self::from_bytes(name, Bytes::Owned(bytes))
    }

    fn from_bytes(path: &Path, bytes: Bytes) -> Result<Ogawa> {
        let mut o = Ogawa {
            file: path.to_path_buf(),
            bytes,
            root: 0,
        };
        let b = o.buf();
        let f = path.display();
        if b.len() >= 8 && &b[..8] == b"\x89HDF\r\n\x1a\n" {
            bail!("{f}: a legacy HDF5 Alembic archive; fdls reads Ogawa archives only: re-export it (Alembic 1.5+ writes Ogawa by default)");
        }
        if b.len() < HEADER_LEN {
            bail!("{f}: too short to be an Ogawa archive ({} bytes)", b.len());
        }
        if &b[..5] != b"Ogawa" {
            bail!("{f}: not an Alembic (Ogawa) archive: bad magic");
        }
        if b[5] != 0xff {
            bail!("{f}: the archive was not closed by its writer (frozen byte is {:#x}): incomplete export", b[5]);
        }
        // Two version bytes, major then minor: 0, 1.
        let version = u16::from_be_bytes([b[6], b[7]]);
        if version != 1 {
            bail!("{f}: unsupported Ogawa version {version}");
        }
        o.root = u64::from_le_bytes(b[8..16].try_into().unwrap());
        o.check_group(o.root)?;
        Ok(o)
    }

    fn buf(&self) -> &[u8] {
        match &self.bytes {
            Bytes::Mapped(m) => m,
            Bytes::Owned(v) => v,
        }
    }

    /// The container's size in bytes.
    pub fn len(&self) -> u64 {
        self.buf().len() as u64
    }

    /// Whether the container holds no bytes.
    pub fn is_empty(&self) -> bool {
        self.buf().is_empty()
    }

    /// The root group's offset.
    pub fn root(&self) -> u64 {
        self.root
    }

    fn u64_at(&self, off: u64) -> Result<u64> {
        let b = self.buf();
        let o = usize::try_from(off)
            .ok()
            .filter(|&o| o.checked_add(8).is_some_and(|e| e <= b.len()));
        match o {
            Some(o) => Ok(u64::from_le_bytes(b[o..o + 8].try_into().unwrap())),
            None => bail!(
                "{}: offset {off} is past the end of the file ({} bytes): truncated or corrupt",
                self.file.display(),
                b.len()
            ),
        }
    }

    fn check_group(&self, off: u64) -> Result<u64> {
        if off == 0 {
            return Ok(0);
        }
        let n = self.u64_at(off)?;
        let room = (self.len().saturating_sub(off + 8)) / 8;
        if n > room {
            bail!(
                "{}: group at {off} claims {n} children, more than the file can hold: corrupt",
                self.file.display()
            );
        }
        Ok(n)
    }

    /// The children of the group at `off` (empty for offset 0).
    pub fn children(&self, off: u64) -> Result<Vec<Node>> {
        let n = self.check_group(off)?;
        (0..n)
            .map(|i| self.u64_at(off + 8 + 8 * i).map(Node::from_raw))
            .collect()
    }

    /// Child `index` of a group.
    pub fn child(&self, group: u64, index: usize) -> Result<Node> {
        let n = self.check_group(group)?;
        if index as u64 >= n {
            bail!(
                "{}: group at {group} has {n} children, wanted child {index}: corrupt",
                self.file.display()
            );
        }
        self.u64_at(group + 8 + 8 * index as u64)
            .map(Node::from_raw)
    }

    /// How many children a group has.
    pub fn num_children(&self, group: u64) -> Result<u64> {
        self.check_group(group)
    }

    /// The bytes of the data block at `off` (empty for offset 0).
    pub fn data(&self, off: u64) -> Result<&[u8]> {
        if off == 0 {
            return Ok(&[]);
        }
        let size = self.u64_at(off)?;
        let start = off + 8;
        match start.checked_add(size) {
            Some(end) if end <= self.len() => Ok(&self.buf()[start as usize..end as usize]),
            _ => bail!("{}: data block at {off} of {size} bytes runs past the end of the file: truncated or corrupt", self.file.display()),
        }
    }

    /// Child `index` of a group, which must be a group.
    pub fn group_child(&self, group: u64, index: usize) -> Result<u64> {
        match self.child(group, index)? {
            Node::Group(g) => Ok(g),
            Node::Data(_) => bail!(
                "{}: child {index} of group {group} should be a group: corrupt",
                self.file.display()
            ),
        }
    }

    /// Child `index` of a group, which must be a data block: its bytes.
    pub fn data_child(&self, group: u64, index: usize) -> Result<&[u8]> {
        match self.child(group, index)? {
            Node::Data(d) => self.data(d),
            Node::Group(0) => Ok(&[]),
            Node::Group(_) => bail!(
                "{}: child {index} of group {group} should be data: corrupt",
                self.file.display()
            ),
        }
    }
}
