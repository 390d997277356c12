//! A self-contained sample: a procedural face puppet (UsdSkel, 16 channels,
//! a true in-between on `jawOpen`, one fdls corrective), its painted neutral
//! markers, a ROM, and a shot with known truth, all written by fdls itself.
//!
//! The shot behaves like a capture, not like the puppet: the actor does each
//! expression a little stronger or weaker, the paint mask sits slightly off
//! the puppet's markers, every marker jitters, the stabilisation leaves a
//! slow rigid wander, and one lip marker is occluded for a few frames.
//! `fdls demo` solves it.
//!
//! One module per file: `face` (the procedural geometry), `puppet`,
//! `markers`, `shot` (the track, truth and ROM) and `sequence`.

mod face;
mod markers;
mod puppet;
mod sequence;
mod shot;

use std::path::{Path, PathBuf};

use anyhow::Result;
use openusd::sdf::Value;

use crate::base::units::{StageUnits, UpAxis};
use crate::usdio::{tokens, LayerBuilder};

/// The sample shot's first frame.
pub const FIRST_FRAME: f64 = 1001.0;
/// The sample shot's length.
pub const FRAMES: usize = 120;
/// The sample shot's rate.
pub const FPS: f64 = 24.0;
/// The sample puppet's SkelAnimation.
pub const ANIM_PATH: &str = "/Face/Skel/Anim";

/// The files `write_sample` produces.
#[derive(Debug, Clone)]
pub struct SampleFiles {
    /// The UsdSkel puppet.
    pub puppet: PathBuf,
    /// A ROM animation of it.
    pub rom: PathBuf,
    /// Its neutral markers.
    pub markers: PathBuf,
    /// The shot's marker track.
    pub shot: PathBuf,
    /// The weights the shot was performed with.
    pub truth: PathBuf,
    /// A two-shot sequence manifest of the sample (`fdls farm bundle`).
    pub sequence: PathBuf,
}

impl SampleFiles {
    /// Where the sample's files go in `dir`.
    pub fn in_dir(dir: &Path) -> SampleFiles {
        SampleFiles {
            puppet: dir.join("puppet.usda"),
            rom: dir.join("rom.usda"),
            markers: dir.join("markers_neutral.usda"),
            shot: dir.join("shot").join("markers.usda"),
            truth: dir.join("shot").join("truth_weights.usda"),
            sequence: dir.join("sequence.toml"),
        }
    }

    /// Every file the sample writes (the anchor layers included).
    pub fn all(&self, dir: &Path) -> Vec<PathBuf> {
        let mut v = vec![
            self.puppet.clone(),
            self.rom.clone(),
            self.markers.clone(),
            self.shot.clone(),
            self.truth.clone(),
            self.sequence.clone(),
        ];
        v.extend(sequence::anchor_layers(dir));
        v
    }
}

const UNITS: StageUnits = StageUnits {
    meters_per_unit: 0.01,
    up_axis: UpAxis::Y,
};

/// Writes the sample into `dir`: puppet, neutral markers, ROM, shot, truth,
/// anchor layers and the sequence manifest.
pub fn write_sample(dir: &Path) -> Result<SampleFiles> {
    let files = SampleFiles::in_dir(dir);
    // Refuse before writing anything: a user's file of the same name stays.
    for f in files.all(dir) {
        if f.extension().is_some_and(|e| e == "usda") {
            crate::provenance::check_overwritable(&f)?;
        }
    }
    sequence::check_replaceable(&files)?;
    let face = face::Face::new();
    let names: Vec<String> = face::channels()
        .iter()
        .map(|(n, _)| n.to_string())
        .collect();
    puppet::write_puppet(&files.puppet, &face, &names)?;
    let marker_vertex = markers::write_neutral_markers(&files.markers, &face)?;
    shot::write_shot(&files, &names, &marker_vertex)?;
    shot::write_rom_and_truth(&files, &names)?;
    sequence::write_sequence(dir, &files)?;
    Ok(files)
}

/// A layer with the sample's stage metadata (centimetres, Y up) and
/// provenance (so a later `fdls sample` into the folder may replace it).
fn sample_layer(default_prim: &str) -> LayerBuilder {
    let mut b = LayerBuilder::new();
    b.layer_meta(tokens::DEFAULT_PRIM, Value::Token(default_prim.into()));
    b.layer_meta(
        tokens::CUSTOM_LAYER_DATA,
        crate::provenance::Provenance::new(crate::provenance::Stage::Sample)
            .to_custom_layer_data(std::path::Path::new(".")),
    );
    b.layer_meta(
        tokens::METERS_PER_UNIT,
        Value::Double(UNITS.meters_per_unit),
    );
    b.layer_meta(tokens::UP_AXIS, Value::Token(UNITS.up_axis.token().into()));
    b
}
