//! Units and up axis: every position fdls reads is brought into the puppet's
//! units and up axis, and every residual it reports is in millimetres.

/// The units of a stage (or a track): USD's `metersPerUnit` and `upAxis`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageUnits {
    /// Metres per scene unit (UsdGeom's fallback is 0.01: centimetres).
    pub meters_per_unit: f64,
    /// The scene's up axis.
    pub up_axis: UpAxis,
}

impl StageUnits {
    /// Millimetres per scene unit: residuals and kernel widths are given in mm.
    pub fn mm_per_unit(&self) -> f64 {
        self.meters_per_unit * 1000.0
    }
}

/// A scene's up axis (USD allows only Y and Z).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpAxis {
    /// Y up (Maya, Houdini, USD's fallback).
    Y,
    /// Z up (Blender, 3ds Max, Vicon and OptiTrack world space).
    Z,
}

impl UpAxis {
    /// The USD token: `"Y"` or `"Z"`.
    pub fn token(self) -> &'static str {
        match self {
            UpAxis::Y => "Y",
            UpAxis::Z => "Z",
        }
    }
}

/// Maps positions from one stage's units and up axis into another's.
#[derive(Debug, Clone, Copy)]
pub struct UnitConversion {
    scale: f64,
    rotate: Option<(UpAxis, UpAxis)>,
}

impl UnitConversion {
    /// The conversion from `from`'s units and axis into `to`'s.
    pub fn new(from: StageUnits, to: StageUnits) -> Self {
        let scale = from.meters_per_unit / to.meters_per_unit;
        let rotate = (from.up_axis != to.up_axis).then_some((from.up_axis, to.up_axis));
        UnitConversion { scale, rotate }
    }

    /// Whether positions pass through unchanged.
    #[allow(clippy::float_cmp)] // exactly 1: the same units, nothing to scale
    pub fn is_identity(&self) -> bool {
        self.scale == 1.0 && self.rotate.is_none()
    }

    /// One position, converted.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let [x, y, z] = [p[0] * self.scale, p[1] * self.scale, p[2] * self.scale];
        match self.rotate {
            None => [x, y, z],
            // Z-up to Y-up: a -90° rotation about X, the convention DCCs use.
            Some((UpAxis::Z, UpAxis::Y)) => [x, z, -y],
            Some((UpAxis::Y, UpAxis::Z)) => [x, -z, y],
            Some(_) => [x, y, z],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn millimetres_and_axes() {
        let mm = StageUnits {
            meters_per_unit: 0.001,
            up_axis: UpAxis::Z,
        };
        let cm = StageUnits {
            meters_per_unit: 0.01,
            up_axis: UpAxis::Y,
        };
        assert!((cm.mm_per_unit() - 10.0).abs() < 1e-12);
        let c = UnitConversion::new(mm, cm);
        assert!(!c.is_identity());
        // 10 mm up in a Z-up track is 1 cm up in a Y-up puppet.
        let p = c.apply([0.0, 0.0, 10.0]);
        assert!((p[1] - 1.0).abs() < 1e-12 && p[0].abs() < 1e-12 && p[2].abs() < 1e-12);
        assert!(UnitConversion::new(cm, cm).is_identity());
    }
}
