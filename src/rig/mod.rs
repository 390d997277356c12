//! The puppet: a blendshape rig g(w) (paper Eq. 1, with in-betweens and
//! corrective combination shapes).
//!
//! - [`read`] reads the schema data from a UsdSkel puppet (SkelRoot, Skeleton,
//!   SkelAnimation, bound Mesh, BlendShape prims, fdls correctives).
//! - [`eval`] evaluates g(w) and its Jacobian exactly as UsdSkel does for
//!   blend shapes (piecewise-linear in-betweens, extrapolation outside [0, 1]),
//!   plus correctives.
//! - [`markers`] attaches neutral markers to the surface, giving a puppet whose
//!   points *are* the puppet-snapped markers.
//! - [`coverage`] says how well those markers determine each channel, and
//!   [`pieces`] which markers lie close to another piece of the mesh.
//!
//! Reading the rig is kept apart from evaluating it, as UsdSkel separates
//! schema prims from its queries.

pub mod animation;
pub mod coverage;
pub mod eval;
pub mod markers;
pub mod pieces;
pub mod read;

use std::path::PathBuf;

use crate::base::units::StageUnits;

/// Offsets of one blend-shape target on one mesh, in UsdSkel's layout.
#[derive(Debug, Clone, PartialEq)]
pub struct Shape {
    /// Points the offsets apply to; `None` means dense (one offset per point).
    pub point_indices: Option<Vec<u32>>,
    /// The primary shape's offsets (weight 1).
    pub offsets: Vec<[f64; 3]>,
    /// In-between shapes, sorted by weight, parallel to `offsets`.
    pub inbetweens: Vec<Inbetween>,
}

#[derive(Debug, Clone, PartialEq)]
/// An in-between shape of a blend shape.
pub struct Inbetween {
    /// Its name (`inbetweens:NAME`).
    pub name: String,
    /// The weight at which it applies fully.
    pub weight: f64,
    /// Its offsets, parallel to the primary's.
    pub offsets: Vec<[f64; 3]>,
}

/// One animation channel (a name in the SkelAnimation's `blendShapes`) and the
/// targets it drives, one per mesh binding that lists it.
#[derive(Debug, Clone, PartialEq)]
pub struct Channel {
    /// The channel's name.
    pub name: String,
    /// Its targets, one per mesh binding that lists it.
    pub parts: Vec<Shape>,
}

/// A combination shape (fdls schema, `schemas/fdls-corrective.md`): activated
/// by the product of its driver channels' weights.
#[derive(Debug, Clone, PartialEq)]
pub struct Corrective {
    /// The corrective's name.
    pub name: String,
    /// Its driver channels.
    pub drivers: Vec<usize>,
    /// Its shapes, one per mesh.
    pub parts: Vec<Shape>,
}

/// Where the puppet came from and where its animation goes.
#[derive(Debug, Clone, PartialEq)]
pub struct PuppetPaths {
    /// The puppet file.
    pub file: PathBuf,
    /// The SkelRoot.
    pub skel_root: String,
    /// The Skeleton.
    pub skeleton: Option<String>,
    /// `skel:animationSource` of the skeleton: where solved weights are written.
    pub animation: Option<String>,
    /// The bound meshes.
    pub meshes: Vec<String>,
}

/// A blendshape puppet: rest points (all bound meshes concatenated), channels
/// and correctives. The same type also represents the puppet restricted to
/// marker positions (see [`markers::MarkerSet::restrict`]).
#[derive(Debug, Clone)]
pub struct Puppet {
    /// Where it came from.
    pub paths: PuppetPaths,
    /// Its units and up axis.
    pub units: StageUnits,
    /// Rest points of all bound meshes, concatenated.
    pub rest: Vec<[f64; 3]>,
    /// Triangles of the concatenated meshes (fan-triangulated polygons).
    pub triangles: Vec<[u32; 3]>,
    /// The channels, in the SkelAnimation's `blendShapes` order.
    pub channels: Vec<Channel>,
    /// The correctives.
    pub correctives: Vec<Corrective>,
    /// sha256 of the puppet file's bytes.
    pub content_hash: String,
}

impl Puppet {
    /// The channels' names.
    pub fn channel_names(&self) -> Vec<String> {
        self.channels.iter().map(|c| c.name.clone()).collect()
    }

    /// The index of a channel by name.
    pub fn channel_index(&self, name: &str) -> Option<usize> {
        self.channels.iter().position(|c| c.name == name)
    }

    /// A puppet of these points, triangles and channels, in centimetres, Y up,
    /// read from nowhere: for unit tests.
    #[cfg(test)]
    pub(crate) fn for_tests(
        rest: Vec<[f64; 3]>,
        triangles: Vec<[u32; 3]>,
        channels: Vec<Channel>,
    ) -> Puppet {
        Puppet {
            paths: PuppetPaths {
                file: Default::default(),
                skel_root: String::new(),
                skeleton: None,
                animation: None,
                meshes: Vec::new(),
            },
            units: StageUnits {
                meters_per_unit: 0.01,
                up_axis: crate::base::units::UpAxis::Y,
            },
            rest,
            triangles,
            channels,
            correctives: Vec::new(),
            content_hash: String::new(),
        }
    }

    /// Whether g(w) is exactly linear in w on \[0, 1\] (no in-betweens, no correctives).
    pub fn is_linear(&self) -> bool {
        self.correctives.is_empty()
            && self
                .channels
                .iter()
                .all(|c| c.parts.iter().all(|p| p.inbetweens.is_empty()))
    }
}
