//! The solve's numeric settings and the values each takes: one check behind
//! `fdls solve`'s flags (`--smooth-ms`) and a farm manifest's `[solve]` keys
//! (`smooth_ms`), so the two refuse the same values with the same words.

/// A numeric setting of the solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Setting {
    /// The temporal term's time scale, ms.
    SmoothMs,
    /// The prior weight α around the networks' output.
    PriorWeight,
    /// The refinement's sparsity (L1) weight.
    Sparsity,
    /// The marker error expected beyond jitter, mm.
    MarkerErrorMm,
    /// How far either side of an anchor frame its held pose is averaged, ms.
    AnchorHoldMs,
    /// Kernel width of local anchors, mm.
    AnchorWidthMm,
    /// The tracking-glitch threshold, mm (0: off).
    GlitchMm,
}

impl Setting {
    /// What `v` must be for this setting, where it is not (None: `v` is a value of it).
    pub fn refuses(self, v: f64) -> Option<&'static str> {
        let within = |max: f64| v.is_finite() && (0.0..=max).contains(&v);
        let (ok, must) = match self {
            Setting::SmoothMs => (
                within(10_000.0),
                "must be a number of milliseconds in [0, 10000]",
            ),
            Setting::PriorWeight => (within(1e12) && v > 0.0, "must be a positive number"),
            Setting::Sparsity => (within(1e12), "must be a number >= 0"),
            Setting::MarkerErrorMm => (
                within(1000.0) && v > 0.0,
                "must be a positive number of millimetres",
            ),
            Setting::AnchorHoldMs => (
                within(f64::MAX),
                "must be 0 or a positive number of milliseconds",
            ),
            Setting::AnchorWidthMm => (
                within(f64::MAX) && v > 0.0,
                "must be a positive number of millimetres",
            ),
            Setting::GlitchMm => (
                within(1000.0),
                "must be 0 (off) or a number of millimetres up to 1000",
            ),
        };
        (!ok).then_some(must)
    }

    /// Refuses `v`, naming the setting as `name` (`--smooth-ms`, `[solve] smooth_ms`).
    pub fn check(self, name: &str, v: f64) -> anyhow::Result<()> {
        match self.refuses(v) {
            Some(must) => anyhow::bail!("{name} {must}"),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Setting;

    #[test]
    fn each_setting_takes_its_range_and_says_so() {
        assert_eq!(Setting::SmoothMs.refuses(0.0), None);
        assert!(Setting::SmoothMs.refuses(10_001.0).is_some());
        assert!(Setting::PriorWeight.refuses(0.0).is_some());
        assert_eq!(Setting::Sparsity.refuses(0.0), None);
        assert!(Setting::MarkerErrorMm.refuses(f64::NAN).is_some());
        assert_eq!(Setting::AnchorHoldMs.refuses(0.0), None);
        assert!(Setting::AnchorHoldMs.refuses(-1.0).is_some());
        assert!(Setting::AnchorWidthMm.refuses(0.0).is_some());
        assert!(Setting::AnchorWidthMm.refuses(f64::INFINITY).is_some());
        assert_eq!(Setting::GlitchMm.refuses(0.0), None);
        assert!(Setting::GlitchMm.refuses(-1.0).is_some());
        assert!(Setting::GlitchMm.refuses(f64::NAN).is_some());
        let e = Setting::SmoothMs.check("--smooth-ms", -5.0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "--smooth-ms must be a number of milliseconds in [0, 10000]"
        );
    }
}
