//! Deterministic pseudo-random numbers (a 64-bit LCG), for the built-in
//! sample, which must be byte-identical everywhere, and for tests: no
//! dependency, and the same stream on every platform.

/// The next uniform number in [0, 1) of the stream whose state is `state`.
pub fn lcg(state: &mut u64) -> f64 {
    *state = state
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*state >> 11) as f64) / ((1u64 << 53) as f64)
}

/// A seeded stream of uniform and normal numbers.
pub struct Lcg(pub u64);

impl Lcg {
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        lcg(&mut self.0)
    }

    /// Standard normal (Box–Muller on two uniforms).
    pub fn normal(&mut self) -> f64 {
        let (a, b) = (self.uniform().max(1e-12), self.uniform());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }
}
