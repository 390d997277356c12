//! `fdls track stabilise`: a world-space capture moved into head space, frame
//! by frame, and written as a USD Points track for other tools (and for fdls:
//! a stabilised track solves without `--stabilise`).

use std::path::PathBuf;

use anyhow::{bail, Result};
use serde::Serialize;

use crate::layers::track::write_track_layer;
use crate::provenance::Stage;
use crate::solve::shot::{read_shot, ShotInputs, ShotOptions};
use crate::solve::stabilise::head_range;

/// A track to stabilise: the rig, the track and how to read it
/// (`opts.stabilise` must be set), and where to write it.
#[derive(Debug, Clone)]
pub struct StabiliseRequest {
    /// Puppet, neutral markers and the track.
    pub inputs: ShotInputs,
    /// Stabilisation, up axis, frames, unknown markers.
    pub opts: ShotOptions,
    /// The USD track to write.
    pub out: PathBuf,
}

/// What was written, and how the head moved.
#[derive(Debug, Clone, Serialize)]
pub struct StabiliseOutcome {
    /// The track written.
    pub out: PathBuf,
    /// Frames in it.
    pub frames: usize,
    /// The markers that carried the head.
    pub rigid_markers: Vec<String>,
    /// The largest head rotation away from the first frame's, degrees.
    pub max_rotation_deg: f64,
    /// The largest head translation away from the first frame's, mm
    /// (measured at the rigid markers' centre).
    pub max_translation_mm: f64,
    /// RMS distance of the stabilised rigid markers from the neutral's, mm:
    /// how rigidly they moved (the mask's placement is part of it).
    pub rigid_rms_mm: f64,
}

impl std::fmt::Display for StabiliseOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "fdls: stabilised {} frames on {} rigid markers (head moved up to {:.1}° and {:.1} mm; rigid markers {:.2} mm RMS from the neutral) -> {}",
            self.frames,
            self.rigid_markers.len(),
            self.max_rotation_deg,
            self.max_translation_mm,
            self.rigid_rms_mm,
            self.out.display()
        )
    }
}

impl super::Outcome for StabiliseOutcome {}

/// Stabilises the track and writes it.
pub fn run(req: &StabiliseRequest) -> Result<StabiliseOutcome> {
    let Some(stab) = &req.opts.stabilise else {
        bail!("track stabilise: no stabilisation asked for");
    };
    let mut inputs = req.inputs.files();
    inputs.extend(req.opts.input_files());
    crate::provenance::check_outputs(&[&req.out], &inputs)?;
    crate::provenance::check_overwritable(&req.out)?;
    let mut prep = read_shot(&req.inputs, &req.opts, Stage::StabilisedTrack)?;
    if let Some(range) = &req.opts.frames {
        prep.keep_range(range);
    }
    let stabiliser = prep.head_stabiliser(stab)?;
    let head = prep.head_motion.clone().unwrap_or_default();
    let mm = prep.mm_per_unit();
    let (deg, dist) = head_range(&head, stabiliser.centre(&prep.marker_puppet));
    let (mut sq, mut n) = (0.0, 0usize);
    for row in &prep.track.x {
        for &m in &stabiliser.rigid {
            if let Some(p) = row[m] {
                let r = prep.marker_puppet.rest[m];
                sq += (0..3).map(|c| (p[c] - r[c]).powi(2)).sum::<f64>();
                n += 1;
            }
        }
    }
    write_track_layer(
        &req.out,
        &prep.track,
        &prep.markers.names,
        prep.meta,
        &prep.provenance,
    )?;
    Ok(StabiliseOutcome {
        out: req.out.clone(),
        frames: prep.track.frames.len(),
        rigid_markers: stabiliser.rigid_names(&prep.markers.names),
        max_rotation_deg: deg,
        max_translation_mm: dist * mm,
        rigid_rms_mm: (sq / n.max(1) as f64).sqrt() * mm,
    })
}
