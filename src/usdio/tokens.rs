//! The USD names fdls reads and writes, in one place (as UsdSkel's and
//! UsdGeom's `tokens.h` do), so a misspelt name is a compile error.

/// Layer metadata: time codes per second.
pub const TIME_CODES_PER_SECOND: &str = "timeCodesPerSecond";
/// Layer metadata: frames per second (written equal to the time-code rate).
pub const FRAMES_PER_SECOND: &str = "framesPerSecond";
/// Layer metadata: the first time code.
pub const START_TIME_CODE: &str = "startTimeCode";
/// Layer metadata: the last time code.
pub const END_TIME_CODE: &str = "endTimeCode";
/// Layer metadata: metres per scene unit (UsdGeom).
pub const METERS_PER_UNIT: &str = "metersPerUnit";
/// Layer metadata: the up axis (UsdGeom).
pub const UP_AXIS: &str = "upAxis";
/// Layer metadata: the dictionary fdls keeps its provenance in.
pub const CUSTOM_LAYER_DATA: &str = "customLayerData";
/// Layer metadata: sublayer paths, strongest first.
pub const SUB_LAYERS: &str = "subLayers";
/// Layer metadata: the default prim.
pub const DEFAULT_PRIM: &str = "defaultPrim";

/// SkelAnimation: the channel names (`uniform token[]`).
pub const BLEND_SHAPES: &str = "blendShapes";
/// SkelAnimation: the animated weights (`float[]`, time-sampled).
pub const BLEND_SHAPE_WEIGHTS: &str = "blendShapeWeights";
/// SkelBindingAPI: a mesh's blend-shape names.
pub const SKEL_BLEND_SHAPES: &str = "skel:blendShapes";
/// SkelBindingAPI: a mesh's BlendShape targets.
pub const SKEL_BLEND_SHAPE_TARGETS: &str = "skel:blendShapeTargets";
/// SkelBindingAPI: the bound Skeleton.
pub const SKEL_SKELETON: &str = "skel:skeleton";
/// Skeleton: its SkelAnimation.
pub const SKEL_ANIMATION_SOURCE: &str = "skel:animationSource";
/// BlendShape: offsets of the primary shape.
pub const OFFSETS: &str = "offsets";
/// BlendShape: the points the offsets apply to.
pub const POINT_INDICES: &str = "pointIndices";
/// BlendShape: the namespace of in-between shapes.
pub const INBETWEENS_PREFIX: &str = "inbetweens:";
/// BlendShape in-between: its weight (attribute metadata).
pub const WEIGHT: &str = "weight";

/// Points / Mesh: positions.
pub const POINTS: &str = "points";
/// Points: per-point ids.
pub const IDS: &str = "ids";
/// Mesh: vertex count of every face.
pub const FACE_VERTEX_COUNTS: &str = "faceVertexCounts";
/// Mesh: vertex indices of every face.
pub const FACE_VERTEX_INDICES: &str = "faceVertexIndices";
/// Imageable: visibility (`invisible` means occluded for a marker Xform).
pub const VISIBILITY: &str = "visibility";

/// fdls: the marker names of a neutral-marker or track Points prim.
pub const MARKER_NAMES: &str = "markerNames";

/// Prim type: SkelRoot.
pub const SKEL_ROOT: &str = "SkelRoot";
/// Prim type: Skeleton.
pub const SKELETON: &str = "Skeleton";
/// Prim type: SkelAnimation.
pub const SKEL_ANIMATION: &str = "SkelAnimation";
/// Prim type: Mesh.
pub const MESH: &str = "Mesh";
/// Prim type: BlendShape.
pub const BLEND_SHAPE: &str = "BlendShape";
/// Prim type: Points.
pub const POINTS_TYPE: &str = "Points";
/// Prim type: Xform.
pub const XFORM: &str = "Xform";
/// Attribute: the order of a prim's transform ops.
pub const XFORM_OP_ORDER: &str = "xformOpOrder";
/// Attribute: a whole-matrix transform op.
pub const XFORM_OP_TRANSFORM: &str = "xformOp:transform";
/// Prim type: Scope.
pub const SCOPE: &str = "Scope";
