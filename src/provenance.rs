//! Provenance every output layer records in `customLayerData["fdls"]`: the
//! fdls version, the command line, and a content hash of every input. Farm
//! re-solves compare these to decide what changed; `atomic::check_overwritable`
//! uses their presence to recognise layers fdls may replace.

use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use openusd::sdf::Value;
use sha2::{Digest, Sha256};

use crate::usdio::dict;

/// sha256 of a file's bytes, hex.
pub fn file_hash(path: &Path) -> Result<String> {
    let mut f =
        std::fs::File::open(path).with_context(|| format!("{}: cannot open", path.display()))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f
            .read(&mut buf)
            .with_context(|| format!("{}: read failed", path.display()))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(format!("{:x}", h.finalize()))
}

#[derive(Debug, Clone)]
pub struct Input {
    pub role: String,
    pub path: PathBuf,
    pub sha256: String,
}

#[derive(Debug, Clone, Default)]
pub struct Provenance {
    pub stage: String,
    pub command: String,
    pub inputs: Vec<Input>,
    pub settings: Vec<(String, String)>,
}

impl Provenance {
    pub fn new(stage: &str) -> Self {
        let command = std::env::args()
            .map(|a| shell_quote(&a))
            .collect::<Vec<_>>()
            .join(" ");
        Provenance {
            stage: stage.to_string(),
            command,
            ..Default::default()
        }
    }

    pub fn input(mut self, role: &str, path: &Path, sha256: &str) -> Self {
        self.inputs.push(Input {
            role: role.to_string(),
            path: path.to_path_buf(),
            sha256: sha256.to_string(),
        });
        self
    }

    pub fn setting(mut self, key: &str, value: impl ToString) -> Self {
        self.settings.push((key.to_string(), value.to_string()));
        self
    }

    /// The `customLayerData` dictionary: `{ fdls = { ... } }`.
    pub fn to_custom_layer_data(&self) -> Value {
        let inputs = self
            .inputs
            .iter()
            .map(|i| {
                (
                    i.role.as_str(),
                    dict(vec![
                        ("path", Value::String(i.path.display().to_string())),
                        ("sha256", Value::String(i.sha256.clone())),
                    ]),
                )
            })
            .collect();
        let settings = self
            .settings
            .iter()
            .map(|(k, v)| (k.as_str(), Value::String(v.clone())))
            .collect();
        dict(vec![(
            crate::atomic::PROVENANCE_KEY,
            dict(vec![
                (
                    "version",
                    Value::String(env!("CARGO_PKG_VERSION").to_string()),
                ),
                ("stage", Value::String(self.stage.clone())),
                ("command", Value::String(self.command.clone())),
                ("inputs", dict(inputs)),
                ("settings", dict(settings)),
            ]),
        )])
    }
}

/// The provenance a layer recorded, with the fdls version that wrote it
/// (None: not an fdls layer).
#[derive(Debug, Clone)]
pub struct Recorded {
    pub version: String,
    pub provenance: Provenance,
}

impl Recorded {
    pub fn input(&self, role: &str) -> Option<&Input> {
        self.provenance.inputs.iter().find(|i| i.role == role)
    }

    pub fn setting(&self, key: &str) -> Option<&str> {
        self.provenance
            .settings
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

/// Reads the provenance of a layer fdls wrote.
pub fn read_recorded(path: &Path) -> Result<Option<Recorded>> {
    let Some(d) = crate::usdio::custom_layer_data(path)? else {
        return Ok(None);
    };
    let Some(Value::Dictionary(f)) = d.get(crate::atomic::PROVENANCE_KEY) else {
        return Ok(None);
    };
    let text = |v: Option<&Value>| v.and_then(crate::usdio::token).unwrap_or_default();
    let mut p = Provenance {
        stage: text(f.get("stage")),
        command: text(f.get("command")),
        ..Default::default()
    };
    if let Some(Value::Dictionary(inputs)) = f.get("inputs") {
        let mut roles: Vec<&String> = inputs.keys().collect();
        roles.sort();
        for role in roles {
            if let Some(Value::Dictionary(i)) = inputs.get(role) {
                p.inputs.push(Input {
                    role: role.clone(),
                    path: PathBuf::from(text(i.get("path"))),
                    sha256: text(i.get("sha256")),
                });
            }
        }
    }
    if let Some(Value::Dictionary(settings)) = f.get("settings") {
        let mut keys: Vec<&String> = settings.keys().collect();
        keys.sort();
        for k in keys {
            p.settings.push((k.clone(), text(settings.get(k))));
        }
    }
    Ok(Some(Recorded {
        version: text(f.get("version")),
        provenance: p,
    }))
}

/// POSIX shell quoting: words of safe characters as they are, others in single quotes.
pub fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:,@+".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}
