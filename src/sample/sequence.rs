//! The sample as a two-shot farm sequence (`sequence.toml`), each shot with
//! its own anchor layer.

use std::path::{Path, PathBuf};

use anyhow::Result;

use super::{SampleFiles, FIRST_FRAME};
use crate::capture::anchors::{AnchorPose, AnchorSet, AnchorSource};
use crate::provenance::{Provenance, Stage};

/// The two shots' anchor layers.
pub(super) fn anchor_layers(dir: &Path) -> Vec<PathBuf> {
    ["sh010", "sh020"]
        .iter()
        .map(|shot| dir.join("shot").join(format!("anchors_{shot}.usda")))
        .collect()
}

/// The sample as a two-shot sequence: the shot's first and second halves,
/// each with its own anchor layer (a neutral anchor on the first frame).
pub(super) fn write_sequence(dir: &Path, files: &SampleFiles) -> Result<()> {
    for path in anchor_layers(dir) {
        let set = AnchorSet {
            anchors: vec![AnchorPose {
                frame: FIRST_FRAME,
                weights: Default::default(),
                source: AnchorSource::Neutral,
                partial: Vec::new(),
            }],
        };
        set.write(&path, &Provenance::new(Stage::Anchors))?;
    }
    let text = "# fdls sequence manifest (format 1): the built-in sample as two shots.
# fdls farm bundle --sequence sequence.toml --out job   then   openjd run job/template.yaml -p file://job/parameters.json
version = 1
name = \"fdls_sample\"
puppet = \"puppet.usda\"                 # paths are relative to this file
markers = \"markers_neutral.usda\"
roms = [\"rom.usda\"]
seed = 1
model = \"model\"                        # the Train step writes it (skipped when current)
method = \"learned\"                     # or \"qp\" (no training)
output = \"farm\"                        # <output>/<shot>/<shot>.usda, chunks/, qc/
chunk_size = 24

[[shot]]
name = \"sh010\"
markers = \"shot/markers.usda\"
frames = \"1001-1060\"
anchors = \"shot/anchors_sh010.usda\"

[[shot]]
name = \"sh020\"
markers = \"shot/markers.usda\"
frames = \"1061-1120\"
anchors = \"shot/anchors_sh020.usda\"
";
    check_replaceable(files)?;
    crate::atomic::write_file(&files.sequence, text.as_bytes())
}

/// The manifest may be replaced only if fdls wrote it.
pub(super) fn check_replaceable(files: &SampleFiles) -> Result<()> {
    if files.sequence.exists() {
        if !std::fs::read_to_string(&files.sequence)
            .is_ok_and(|t| t.starts_with("# fdls sequence manifest"))
        {
            return Err(crate::base::error::NotOurs {
                path: files.sequence.clone(),
                why: "it is not a manifest fdls wrote".into(),
            }
            .into());
        }
        crate::provenance::check_writable(&files.sequence)?;
    }
    Ok(())
}
