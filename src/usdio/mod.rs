//! USD plumbing shared by every reader and writer: opening stages with errors
//! that name the file, decoding `sdf::Value`s into plain numeric arrays, and
//! building layers spec by spec (`LayerBuilder`) that are written atomically.
//!
//! Everything USD-specific that is not about a particular schema lives here, so
//! the rig, capture and layer modules read as schema logic only.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use openusd::sdf::{self, ChildrenKey, FieldKey, SpecType, Specifier, Value, Variability};
use openusd::usd::Stage;

pub mod tokens;
pub mod usda_check;

use crate::atomic;
use crate::base::frames::Frame;
use crate::base::units::{StageUnits, UpAxis};

/// The USD file extensions fdls reads as USD.
pub fn is_usd_path(path: &Path) -> bool {
    matches!(
        path.extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref(),
        Some("usd" | "usda" | "usdc" | "usdz")
    )
}

/// Open a composed stage, turning every failure into an error naming the file.
pub fn open_stage(path: &Path) -> Result<Stage> {
    if !path.exists() {
        bail!("{}: no such file", path.display());
    }
    let meta =
        std::fs::metadata(path).with_context(|| format!("{}: cannot stat", path.display()))?;
    if meta.is_dir() {
        bail!("{}: is a directory, not a USD layer", path.display());
    }
    if meta.len() == 0 {
        bail!("{}: file is empty", path.display());
    }
    let s = path
        .to_str()
        .with_context(|| format!("{}: path is not UTF-8", path.display()))?;
    let head = {
        use std::io::Read;
        let mut h = [0u8; 5];
        let n = std::fs::File::open(path)
            .and_then(|mut f| f.read(&mut h))
            .with_context(|| format!("{}: cannot read", path.display()))?;
        h[..n].to_vec()
    };
    if head == b"#usda" {
        let text =
            std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
        usda_check::check_usda_text(path, &text)?;
    }
    // openusd is a young parser: never let one of its panics on malformed
    // input escape as a crash instead of an error naming the file.
    let opened = std::panic::catch_unwind(|| {
        Stage::builder()
            .schema_registry(openusd_schemas::schema_registry())
            .open(s)
    });
    match opened {
        Ok(Ok(stage)) => Ok(stage),
        Ok(Err(e)) => Err(anyhow::anyhow!(
            "{}: not a readable USD layer: {e}",
            path.display()
        )),
        Err(_) => bail!(
            "{}: not a readable USD layer (the parser failed on malformed data)",
            path.display()
        ),
    }
}

/// Reads `metersPerUnit` (UsdGeom fallback 0.01) and `upAxis` (fallback Y).
pub fn stage_units(stage: &Stage, file: &Path) -> Result<StageUnits> {
    let mpu = match stage.stage_metadata(tokens::METERS_PER_UNIT).ok().flatten() {
        None => 0.01,
        Some(v) => scalar_f64(&v)
            .with_context(|| format!("{}: metersPerUnit is not a number", file.display()))?,
    };
    if !(mpu.is_finite() && mpu > 0.0) {
        bail!(
            "{}: metersPerUnit = {mpu} is not a positive number",
            file.display()
        );
    }
    let up = match stage.stage_metadata(tokens::UP_AXIS).ok().flatten() {
        None => UpAxis::Y,
        Some(Value::Token(t)) if t.as_str() == "Y" => UpAxis::Y,
        Some(Value::Token(t)) if t.as_str() == "Z" => UpAxis::Z,
        Some(other) => bail!("{}: upAxis {:?} is neither Y nor Z", file.display(), other),
    };
    Ok(StageUnits {
        meters_per_unit: mpu,
        up_axis: up,
    })
}

/// A layer's timing and units: what every layer fdls writes declares.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LayerMeta {
    /// The shot's rate: frames are its own time codes.
    pub time_codes_per_second: f64,
    /// The puppet's units and up axis.
    pub units: StageUnits,
}

/// USD's fallback `timeCodesPerSecond`.
pub const DEFAULT_TIME_CODES_PER_SECOND: f64 = 24.0;

/// A stage's `timeCodesPerSecond`, or USD's fallback of 24.
pub fn time_codes_per_second(stage: &Stage) -> f64 {
    authored_time_codes_per_second(stage).unwrap_or(DEFAULT_TIME_CODES_PER_SECOND)
}

/// A stage's `timeCodesPerSecond` where the layer authors it.
pub fn authored_time_codes_per_second(stage: &Stage) -> Option<f64> {
    stage
        .stage_metadata(tokens::TIME_CODES_PER_SECOND)
        .ok()
        .flatten()
        .and_then(|v| scalar_f64(&v))
}

/// The timing and units of the layer at `path`.
pub fn layer_meta(path: &Path) -> Result<LayerMeta> {
    let stage = open_stage(path)?;
    Ok(LayerMeta {
        time_codes_per_second: time_codes_per_second(&stage),
        units: stage_units(&stage, path)?,
    })
}

/// A number from any scalar value (double, float, half, integers).
pub fn scalar_f64(v: &Value) -> Option<f64> {
    Some(match v {
        Value::Double(d) => *d,
        Value::Float(f) => *f as f64,
        Value::Half(h) => h.to_f64(),
        Value::Int(i) => *i as f64,
        Value::Int64(i) => *i as f64,
        Value::Uint(i) => *i as f64,
        Value::Uint64(i) => *i as f64,
        _ => return None,
    })
}

/// Any point/vector array (`point3f[]`, `double3[]`, `half3[]`, ...) as f64 triples.
pub fn vec3_array(v: &Value) -> Option<Vec<[f64; 3]>> {
    Some(match v {
        Value::Vec3fVec(a) => a
            .iter()
            .map(|p| [p.x as f64, p.y as f64, p.z as f64])
            .collect(),
        Value::Vec3dVec(a) => a.iter().map(|p| [p.x, p.y, p.z]).collect(),
        Value::Vec3hVec(a) => a
            .iter()
            .map(|p| [p.x.to_f64(), p.y.to_f64(), p.z.to_f64()])
            .collect(),
        _ => return None,
    })
}

/// A single 3-vector (`double3`, `float3`, `half3`).
pub fn vec3(v: &Value) -> Option<[f64; 3]> {
    Some(match v {
        Value::Vec3f(p) => [p.x as f64, p.y as f64, p.z as f64],
        Value::Vec3d(p) => [p.x, p.y, p.z],
        Value::Vec3h(p) => [p.x.to_f64(), p.y.to_f64(), p.z.to_f64()],
        _ => return None,
    })
}

/// Any integer array as i64.
pub fn int_array(v: &Value) -> Option<Vec<i64>> {
    Some(match v {
        Value::IntVec(a) => a.iter().map(|&i| i as i64).collect(),
        Value::Int64Vec(a) => a.clone(),
        Value::UintVec(a) => a.iter().map(|&i| i as i64).collect(),
        Value::Uint64Vec(a) => a.iter().map(|&i| i as i64).collect(),
        _ => return None,
    })
}

/// Any float array (`float[]`, `double[]`, `half[]`) as f64.
pub fn float_array(v: &Value) -> Option<Vec<f64>> {
    Some(match v {
        Value::FloatVec(a) => a.iter().map(|&f| f as f64).collect(),
        Value::DoubleVec(a) => a.clone(),
        Value::HalfVec(a) => a.iter().map(|h| h.to_f64()).collect(),
        _ => return None,
    })
}

/// A `token[]` or `string[]` as strings.
pub fn token_array(v: &Value) -> Option<Vec<String>> {
    Some(match v {
        Value::TokenVec(a) => a.iter().map(|t| t.as_str().to_string()).collect(),
        Value::StringVec(a) => a.clone(),
        _ => return None,
    })
}

/// A token or string.
pub fn token(v: &Value) -> Option<String> {
    match v {
        Value::Token(t) => Some(t.as_str().to_string()),
        Value::String(s) => Some(s.clone()),
        _ => None,
    }
}

/// The layer-level `customLayerData` dictionary of a layer file, read without
/// composing (so it is the file's own, not its sublayers').
pub fn custom_layer_data(path: &Path) -> Result<Option<HashMap<String, Value>>> {
    let stage = open_stage(path)?;
    let root = stage.root_layer();
    let v = root
        .data()
        .get_field(&sdf::Path::abs_root(), FieldKey::CustomLayerData.as_str());
    Ok(match v.as_deref() {
        Ok(Value::Dictionary(d)) => Some(d.clone()),
        _ => None,
    })
}

/// The layers a composed read of `path` uses, strongest first: the file and,
/// recursively, its sublayers (paths as the files name them, resolved
/// against the naming file's folder).
pub fn layer_stack(path: &Path) -> Result<Vec<std::path::PathBuf>> {
    let mut out = vec![path.to_path_buf()];
    let stage = open_stage(path)?;
    let subs = stage
        .root_layer()
        .data()
        .get_field(&sdf::Path::abs_root(), tokens::SUB_LAYERS)
        .ok()
        .and_then(|v| token_array(&v));
    let dir = path.parent().unwrap_or(Path::new("."));
    for s in subs.unwrap_or_default() {
        let p = dir.join(&s);
        if out.len() < 64 && p.exists() {
            out.extend(layer_stack(&p)?);
        }
    }
    Ok(out)
}

/// An attribute's name, type and qualifiers, for [`LayerBuilder::attr`]:
/// `AttrSpec::new(tokens::BLEND_SHAPES, "token[]").uniform()`.
#[derive(Debug, Clone, Copy)]
pub struct AttrSpec<'a> {
    name: &'a str,
    type_name: &'a str,
    uniform: bool,
    custom: bool,
}

impl<'a> AttrSpec<'a> {
    /// A varying, schema (non-custom) attribute.
    pub fn new(name: &'a str, type_name: &'a str) -> Self {
        AttrSpec {
            name,
            type_name,
            uniform: false,
            custom: false,
        }
    }

    /// `uniform`: one value for all time.
    pub fn uniform(mut self) -> Self {
        self.uniform = true;
        self
    }

    /// `custom`: not part of the prim's schema.
    pub fn custom(mut self) -> Self {
        self.custom = true;
        self
    }
}

/// Builds one layer spec by spec. Only what fdls writes is covered: prims
/// (`def`/`over`), attributes with defaults or time samples, relationships and
/// layer metadata. Parent/child lists are maintained as specs are added.
pub struct LayerBuilder {
    data: sdf::Data,
}

impl Default for LayerBuilder {
    fn default() -> Self {
        Self::new()
    }
}

impl LayerBuilder {
    /// An empty layer.
    pub fn new() -> Self {
        let mut data = sdf::Data::new();
        data.create_spec(sdf::Path::abs_root(), SpecType::PseudoRoot);
        LayerBuilder { data }
    }

    /// Sets layer metadata.
    pub fn layer_meta(&mut self, key: &str, value: impl Into<Value>) -> &mut Self {
        let root = self
            .data
            .spec_mut(&sdf::Path::abs_root())
            .expect("pseudo-root");
        root.add(key, value.into());
        self
    }

    fn push_child(&mut self, parent: &sdf::Path, key: ChildrenKey, name: &str) {
        let spec = self.data.spec_mut(parent).expect("parent spec exists");
        match spec.get_mut(key.as_str()) {
            Some(Value::TokenVec(v)) => {
                if !v.iter().any(|t| t.as_str() == name) {
                    v.push(name.into())
                }
            }
            _ => spec.add(key, Value::TokenVec(vec![name.into()])),
        }
    }

    /// Adds a prim spec (and `over` ancestors that are missing).
    pub fn prim(
        &mut self,
        path: &str,
        specifier: Specifier,
        type_name: Option<&str>,
    ) -> Result<&mut Self> {
        let p = sdf::Path::new(path).with_context(|| format!("bad prim path {path}"))?;
        let parent = p.parent().unwrap_or_else(sdf::Path::abs_root);
        if !parent.is_abs_root() && self.data.spec(&parent).is_none() {
            self.prim(parent.as_str(), Specifier::Over, None)?;
        }
        let name = p.name().unwrap_or_default().to_string();
        self.push_child(&parent, ChildrenKey::PrimChildren, &name);
        if self.data.spec(&p).is_none() {
            let spec = self.data.create_spec(p.clone(), SpecType::Prim);
            spec.add(FieldKey::Specifier, Value::Specifier(specifier));
            if let Some(t) = type_name {
                spec.add(FieldKey::TypeName, Value::Token(t.into()));
            }
        }
        Ok(self)
    }

    /// Sets prim metadata.
    pub fn prim_meta(
        &mut self,
        path: &str,
        key: &str,
        value: impl Into<Value>,
    ) -> Result<&mut Self> {
        let p = sdf::Path::new(path)?;
        let spec = self
            .data
            .spec_mut(&p)
            .with_context(|| format!("no prim spec {path}"))?;
        spec.add(key, value.into());
        Ok(self)
    }

    fn property(&mut self, prim: &str, name: &str, ty: SpecType) -> Result<&mut sdf::SpecData> {
        let p = sdf::Path::new(prim)?;
        if self.data.spec(&p).is_none() {
            bail!("attribute {name} on missing prim spec {prim}");
        }
        self.push_child(&p, ChildrenKey::PropertyChildren, name);
        let ap = sdf::Path::new(&format!("{prim}.{name}"))?;
        if self.data.spec(&ap).is_none() {
            self.data.create_spec(ap.clone(), ty);
        }
        Ok(self.data.spec_mut(&ap).expect("just created"))
    }

    /// An attribute with a default value.
    pub fn attr(
        &mut self,
        prim: &str,
        spec: AttrSpec,
        value: impl Into<Value>,
    ) -> Result<&mut Self> {
        let a = self.property(prim, spec.name, SpecType::Attribute)?;
        a.add(FieldKey::TypeName, Value::Token(spec.type_name.into()));
        if spec.custom {
            a.add(FieldKey::Custom, Value::Bool(true));
        }
        if spec.uniform {
            a.add(
                FieldKey::Variability,
                Value::Variability(Variability::Uniform),
            );
        }
        a.add(FieldKey::Default, value.into());
        Ok(self)
    }

    /// Time, rate and units metadata of a layer covering `frames`.
    pub fn time_and_units(&mut self, frames: &[Frame], meta: LayerMeta) -> &mut Self {
        let start = frames.iter().copied().fold(f64::INFINITY, f64::min);
        let end = frames.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if start.is_finite() {
            self.layer_meta(tokens::START_TIME_CODE, Value::Double(start));
            self.layer_meta(tokens::END_TIME_CODE, Value::Double(end));
        }
        self.layer_meta(
            tokens::TIME_CODES_PER_SECOND,
            Value::Double(meta.time_codes_per_second),
        );
        self.layer_meta(
            tokens::FRAMES_PER_SECOND,
            Value::Double(meta.time_codes_per_second),
        );
        self.layer_meta(
            tokens::UP_AXIS,
            Value::Token(meta.units.up_axis.token().into()),
        );
        self.layer_meta(
            tokens::METERS_PER_UNIT,
            Value::Double(meta.units.meters_per_unit),
        )
    }

    /// Attribute-level metadata (e.g. an inbetween's `weight`).
    pub fn attr_meta(
        &mut self,
        prim: &str,
        name: &str,
        key: &str,
        value: impl Into<Value>,
    ) -> Result<&mut Self> {
        let ap = sdf::Path::new(&format!("{prim}.{name}"))?;
        let spec = self
            .data
            .spec_mut(&ap)
            .with_context(|| format!("no attribute spec {prim}.{name}"))?;
        spec.add(key, value.into());
        Ok(self)
    }

    /// A time-sampled attribute.
    pub fn attr_samples(
        &mut self,
        prim: &str,
        name: &str,
        type_name: &str,
        samples: Vec<(f64, Value)>,
    ) -> Result<&mut Self> {
        let spec = self.property(prim, name, SpecType::Attribute)?;
        spec.add(FieldKey::TypeName, Value::Token(type_name.into()));
        spec.add(
            FieldKey::TimeSamples,
            Value::TimeSamples(sdf::normalize_time_samples(samples)),
        );
        Ok(self)
    }

    /// A relationship with explicit targets.
    pub fn rel(&mut self, prim: &str, name: &str, targets: &[&str]) -> Result<&mut Self> {
        let paths = targets
            .iter()
            .map(|t| sdf::Path::new(t).with_context(|| format!("bad target path {t}")))
            .collect::<Result<Vec<_>>>()?;
        let spec = self.property(prim, name, SpecType::Relationship)?;
        spec.add(
            FieldKey::TargetPaths,
            Value::PathListOp(sdf::ListOp::explicit(paths)),
        );
        Ok(self)
    }

    /// The layer as usda text.
    pub fn to_usda(&self) -> Result<String> {
        openusd::usda::TextWriter::write_to_string(&self.data)
            .map_err(|e| anyhow::anyhow!("cannot serialise layer: {e}"))
    }

    /// Writes `.usda` text or `.usdc` binary by extension, atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        let bytes = match ext.as_str() {
            "usda" | "usd" => self.to_usda()?.into_bytes(),
            "usdc" => {
                let mut cur = std::io::Cursor::new(Vec::new());
                openusd::usdc::CrateWriter::write(&self.data, &mut cur)
                    .map_err(|e| anyhow::anyhow!("cannot serialise layer: {e}"))?;
                cur.into_inner()
            }
            _ => bail!(
                "{}: output must end in .usda, .usd or .usdc",
                path.display()
            ),
        };
        atomic::write_file(path, &bytes)
    }
}

/// A `Value` for `float[]` samples.
pub fn float_vec(v: &[f64]) -> Value {
    Value::FloatVec(v.iter().map(|&x| x as f32).collect())
}

/// A `Value` for `token[]`.
pub fn tokens(v: &[String]) -> Value {
    Value::TokenVec(v.iter().map(|s| s.as_str().into()).collect())
}

/// A `Value` for `point3f[]`.
pub fn point3f_vec(v: &[[f64; 3]]) -> Value {
    Value::Vec3fVec(
        v.iter()
            .map(|p| openusd::gf::Vec3f {
                x: p[0] as f32,
                y: p[1] as f32,
                z: p[2] as f32,
            })
            .collect(),
    )
}

/// A dictionary value from key/value pairs.
pub fn dict(entries: Vec<(&str, Value)>) -> Value {
    Value::Dictionary(
        entries
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn units() -> StageUnits {
        StageUnits {
            meters_per_unit: 0.001,
            up_axis: UpAxis::Z,
        }
    }

    #[test]
    fn a_built_layer_reads_back_with_its_metadata_and_attributes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("l.usda");
        let mut b = LayerBuilder::new();
        b.time_and_units(
            &[1001.0, 1003.0],
            LayerMeta {
                time_codes_per_second: 48.0,
                units: units(),
            },
        );
        b.prim("/A/B", Specifier::Def, Some(tokens::SCOPE)).unwrap();
        b.attr(
            "/A/B",
            AttrSpec::new("names", "token[]").uniform().custom(),
            tokens(&["x".to_string(), "y".to_string()]),
        )
        .unwrap();
        b.attr_samples(
            "/A/B",
            "w",
            "float[]",
            vec![(1001.0, float_vec(&[0.5])), (1003.0, float_vec(&[0.25]))],
        )
        .unwrap();
        b.write(&path).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("custom uniform token[] names"), "{text}");
        let meta = layer_meta(&path).unwrap();
        assert_eq!(meta.units, units());
        assert!((meta.time_codes_per_second - 48.0).abs() < 1e-12);
        let stage = open_stage(&path).unwrap();
        let prim = stage.prim("/A/B").unwrap();
        let names = prim.attribute("names").get::<Value>().unwrap().unwrap();
        assert_eq!(token_array(&names).unwrap(), vec!["x", "y"]);
        let samples = prim.attribute("w").time_samples().unwrap().unwrap();
        assert_eq!(samples.len(), 2);
        assert_eq!(float_array(&samples[1].1).unwrap(), vec![0.25]);
    }

    #[test]
    fn opening_names_the_file_and_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("nope.usda");
        let e = open_stage(&missing).err().unwrap().to_string();
        assert!(e.contains("nope.usda") && e.contains("no such file"), "{e}");
        let empty = dir.path().join("empty.usda");
        std::fs::write(&empty, b"").unwrap();
        let e = open_stage(&empty).err().unwrap().to_string();
        assert!(e.contains("empty.usda") && e.contains("empty"), "{e}");
        let junk = dir.path().join("junk.usda");
        std::fs::write(&junk, b"#usda 1.0\n(((").unwrap();
        let e = open_stage(&junk).err().unwrap().to_string();
        assert!(e.contains("junk.usda"), "{e}");
        assert!(LayerBuilder::new()
            .write(&dir.path().join("x.txt"))
            .is_err());
    }

    #[test]
    fn scalars_decode_from_any_numeric_type() {
        assert_eq!(scalar_f64(&Value::Int(3)), Some(3.0));
        assert_eq!(scalar_f64(&Value::Float(0.5)), Some(0.5));
        assert_eq!(scalar_f64(&Value::String("3".into())), None);
        assert_eq!(int_array(&Value::IntVec(vec![1, 2])), Some(vec![1, 2]));
    }
}
