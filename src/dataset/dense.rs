//! Dense, face-like training mixtures (next to the paper's FACS one-hot and
//! ROM, §4.1). A real face is dense: ten to thirty channels active at once,
//! most of them weakly, a few strongly, left and right mostly together, and
//! never both of two opposing channels (look in and out, jaw left and right).
//! The one-hot and ROM animations show the networks none of that, so they
//! under-read dense motion.
//!
//! Each mixture is built from the puppet's own channel groups:
//! - per region (jaw, brows, lower face, lips, cheeks, lids, gaze), either a
//!   ROM frame's channels of that region, scaled (the actor's own
//!   co-activations), or a few strong channels drawn over the full range;
//! - a background of weak activations on many channels;
//! - mirror pairs (`_L`/`_R`, `Left`/`Right`) set together most of the time,
//!   with a small asymmetry;
//! - one gaze for both eyes (where the puppet has ARKit's eye-look
//!   channels): eyes always point somewhere, and they turn together, so the
//!   left eye looking in goes with the right eye looking out, never with the
//!   right eye looking in (the lid markers are all the networks see of the
//!   gaze, and a gaze drawn per eye taught them to read a small one as none);
//! - opposing pairs (one motion in opposite directions, found on the
//!   puppet's own shapes) never both on: the weaker is zeroed.
//!
//! Mixtures are drawn afresh every training epoch (seeded), so the networks
//! see a new sample of the distribution each time instead of memorising a
//! fixed set. The knobs are the training config's `[dense]` table.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Beta, Distribution, Poisson, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::rig::Puppet;

/// The dense sampler's settings (`[dense]` in the training config).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct DenseConfig {
    /// Fresh mixtures per training epoch (0 turns dense training off).
    pub samples_per_epoch: usize,
    /// Mixtures in the fixed validation set.
    pub validation_samples: usize,
    /// Chance that a region takes a (scaled) ROM frame's channels instead of
    /// drawn ones, when ROMs are given.
    pub rom_share: f64,
    /// Mean number of strongly active channels per region with channels.
    pub strong_per_region: f64,
    /// Largest share of all channels that carry a weak background activation.
    pub background_share: f64,
    /// Largest background activation.
    pub background_level: f64,
    /// Chance that a mirror pair moves together.
    pub symmetric: f64,
    /// Relative left/right difference of a symmetric pair (standard deviation).
    pub asymmetry: f64,
    /// Chance that a mixture's eyes share one drawn gaze direction (puppets
    /// with eye-look channels; otherwise the gaze channels are drawn as a region).
    pub gaze_share: f64,
    /// Standard deviation of the shared gaze's vertical and horizontal parts,
    /// in channel weight.
    pub gaze_spread: f64,
}

impl Default for DenseConfig {
    fn default() -> Self {
        DenseConfig {
            samples_per_epoch: 4000,
            validation_samples: 600,
            rom_share: 0.3,
            strong_per_region: 1.0,
            background_share: 0.7,
            background_level: 0.6,
            symmetric: 0.75,
            asymmetry: 0.08,
            gaze_share: 1.0,
            gaze_spread: 0.3,
        }
    }
}

impl DenseConfig {
    /// Checks every knob's range.
    pub fn validate(&self) -> anyhow::Result<()> {
        let unit = |v: f64| (0.0..=1.0).contains(&v);
        if !(unit(self.rom_share)
            && unit(self.background_share)
            && unit(self.background_level)
            && unit(self.symmetric)
            && unit(self.gaze_share)
            && unit(self.gaze_spread))
        {
            anyhow::bail!("dense: rom_share, background_share, background_level, symmetric, gaze_share and gaze_spread must be in [0, 1]");
        }
        if !(self.strong_per_region.is_finite()
            && (0.0..=20.0).contains(&self.strong_per_region)
            && self.asymmetry.is_finite()
            && (0.0..=1.0).contains(&self.asymmetry))
        {
            anyhow::bail!("dense: strong_per_region must be in [0, 20] and asymmetry in [0, 1]");
        }
        if self.samples_per_epoch > 1_000_000 || self.validation_samples > 1_000_000 {
            anyhow::bail!("dense: at most 1,000,000 samples per epoch");
        }
        Ok(())
    }
}

/// The channel groups of a puppet the sampler draws from.
#[derive(Debug, Clone)]
pub struct ChannelGroups {
    /// Channel indices per region (regions without channels left out).
    pub regions: Vec<Vec<usize>>,
    /// Mirror pairs (a, b), a < b.
    pub mirrors: Vec<(usize, usize)>,
    /// Opposing pairs (a, b), a < b: never both active.
    pub opposing: Vec<(usize, usize)>,
    /// The eye-look channels, when the puppet has all eight and the regions
    /// predict them ([`GazeChannels::predicted`]).
    pub gaze: Option<GazeChannels>,
}

/// The eye-look channels of both eyes, `[left, right]` per direction, from
/// which one gaze shared by both eyes is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GazeChannels {
    /// Looking up.
    pub up: [usize; 2],
    /// Looking down.
    pub down: [usize; 2],
    /// Looking towards the nose.
    pub inward: [usize; 2],
    /// Looking away from the nose.
    pub outward: [usize; 2],
}

impl GazeChannels {
    /// The channels named as ARKit names them, `eyeLook{Up,Down,In,Out}`
    /// with a side suffix (`_L`/`_R`, `Left`/`Right`; any prefix, any
    /// case); None unless all eight are there.
    pub fn find(names: &[String]) -> Option<GazeChannels> {
        let find = |dir: &str| -> Option<[usize; 2]> {
            let mut out = [None, None];
            for (i, n) in names.iter().enumerate() {
                if let Some((stem, side, _)) = split_side(n) {
                    if stem.to_lowercase().ends_with(&format!("eyelook{dir}")) {
                        out[side] = Some(i);
                    }
                }
            }
            Some([out[0]?, out[1]?])
        };
        Some(GazeChannels {
            up: find("up")?,
            down: find("down")?,
            inward: find("in")?,
            outward: find("out")?,
        })
    }

    /// [`Self::find`], when the regions predict all eight: a config that
    /// leaves them out of every region (eyes driven elsewhere) draws no gaze.
    pub fn predicted(names: &[String], regions: &[Vec<usize>]) -> Option<GazeChannels> {
        GazeChannels::find(names).filter(|g| {
            g.all()
                .iter()
                .all(|c| regions.iter().flatten().any(|r| r == c))
        })
    }

    /// All eight channels.
    fn all(&self) -> [usize; 8] {
        let (u, d, i, o) = (self.up, self.down, self.inward, self.outward);
        [u[0], u[1], d[0], d[1], i[0], i[1], o[0], o[1]]
    }

    /// Whether channel `c` turns an eye sideways (in or out).
    fn sideways(&self, c: usize) -> bool {
        self.inward.contains(&c) || self.outward.contains(&c)
    }
}

/// Side suffixes: (left, right).
const SIDES: [(&str, &str); 3] = [("_L", "_R"), ("_l", "_r"), ("Left", "Right")];

/// A channel name's stem, side (0 left, 1 right) and its suffix pair, if
/// it has a side suffix.
fn split_side(name: &str) -> Option<(&str, usize, [&'static str; 2])> {
    SIDES.iter().find_map(|&(l, r)| {
        [(l, 0), (r, 1)]
            .into_iter()
            .find_map(|(suffix, side)| name.strip_suffix(suffix).map(|stem| (stem, side, [l, r])))
    })
}

/// Which side a channel's name says it is on: 0 left, 1 right.
pub fn side_of(name: &str) -> Option<usize> {
    split_side(name).map(|(_, side, _)| side)
}

/// The name of a channel's mirror partner (`eyeBlink_L` → `eyeBlink_R`,
/// `mouthSmileLeft` → `mouthSmileRight`), if the name says it has one.
pub fn mirror_name(name: &str) -> Option<String> {
    let (stem, side, pair) = split_side(name)?;
    Some(format!("{stem}{}", pair[1 - side]))
}

/// The mirror pairs (a, b), a < b, among channel names (by [`mirror_name`]).
pub fn mirror_pairs(names: &[String]) -> Vec<(usize, usize)> {
    names
        .iter()
        .enumerate()
        .filter_map(|(a, n)| {
            let m = mirror_name(n)?;
            let b = names.iter().position(|x| *x == m)?;
            (a < b).then_some((a, b))
        })
        .collect()
}

/// The mirror pairs but the eyes' sideways look: both eyes in (or out) is
/// crossing them.
fn mirrors_but_sideways_gaze(names: &[String], gaze: Option<&GazeChannels>) -> Vec<(usize, usize)> {
    let mut pairs = mirror_pairs(names);
    if let Some(g) = gaze {
        pairs.retain(|&(a, b)| !g.sideways(a) && !g.sideways(b));
    }
    pairs
}

/// The left/right pairs that move alike on a symmetric face (the matching
/// solve's symmetry prior): the mirror pairs, but where the puppet has
/// ARKit's eye-look channels one eye looking in pairs with the other eye
/// looking out, as eyes turn together.
pub fn symmetry_pairs(names: &[String]) -> Vec<(usize, usize)> {
    let gaze = GazeChannels::find(names);
    let mut pairs = mirrors_but_sideways_gaze(names, gaze.as_ref());
    if let Some(g) = gaze {
        for (a, b) in [(g.inward[0], g.outward[1]), (g.outward[0], g.inward[1])] {
            pairs.push((a.min(b), a.max(b)));
        }
    }
    pairs
}

impl ChannelGroups {
    /// The groups of a marker-restricted puppet, with its channels' regions.
    pub fn of(marker_puppet: &Puppet, regions: Vec<Vec<usize>>) -> ChannelGroups {
        let names = marker_puppet.channel_names();
        let gaze = GazeChannels::predicted(&names, &regions);
        ChannelGroups {
            regions,
            // The shared gaze pairs one eye's in with the other's out.
            mirrors: mirrors_but_sideways_gaze(&names, gaze.as_ref()),
            opposing: opposing_pairs(marker_puppet),
            gaze,
        }
    }

    /// Whether mixtures drawn with `cfg` give both eyes one gaze.
    pub fn shares_gaze(&self, cfg: &DenseConfig) -> bool {
        self.gaze.is_some() && cfg.gaze_share > 0.0
    }
}

/// Channel pairs whose marker motions point against each other (cosine of
/// their displacement fields below −0.5): look in and out, jaw left and
/// right, and shapes that undo each other. (A stricter rule, −0.9 and
/// similar sizes, kept counteracting pairs such as jawOpen/mouthClose
/// together and validated worse: VAL MAE 0.0406 against 0.0367.)
pub fn opposing_pairs(marker_puppet: &Puppet) -> Vec<(usize, usize)> {
    let d = marker_puppet.channels.len();
    let rest: Vec<f64> = marker_puppet.rest.iter().flatten().copied().collect();
    let fields: Vec<Vec<f64>> = (0..d)
        .map(|c| {
            let mut w = vec![0.0; d];
            w[c] = 1.0;
            let g: Vec<f64> = marker_puppet.evaluate(&w).into_iter().flatten().collect();
            g.iter().zip(&rest).map(|(a, b)| a - b).collect()
        })
        .collect();
    let norm: Vec<f64> = fields
        .iter()
        .map(|f| f.iter().map(|x| x * x).sum::<f64>().sqrt())
        .collect();
    let mut out = Vec::new();
    for a in 0..d {
        for b in a + 1..d {
            if norm[a] > 0.0 && norm[b] > 0.0 {
                let dot: f64 = fields[a].iter().zip(&fields[b]).map(|(x, y)| x * y).sum();
                if dot / (norm[a] * norm[b]) < -0.5 {
                    out.push((a, b));
                }
            }
        }
    }
    out
}

/// Draws `n` dense mixtures; `roms` are ROM frames (full weight vectors) a
/// region may borrow its channels from. Deterministic for a seed.
pub fn sample(
    groups: &ChannelGroups,
    channels: usize,
    roms: &[Vec<f64>],
    cfg: &DenseConfig,
    n: usize,
    seed: u64,
) -> Vec<Vec<f64>> {
    (0..n)
        .map(|i| {
            let mut rng =
                ChaCha8Rng::seed_from_u64(seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            one(groups, channels, roms, cfg, &mut rng)
        })
        .collect()
}

fn one(
    groups: &ChannelGroups,
    d: usize,
    roms: &[Vec<f64>],
    cfg: &DenseConfig,
    rng: &mut ChaCha8Rng,
) -> Vec<f64> {
    let mut w = vec![0.0; d];
    // Weak background activations on a random share of the channels.
    let share = rng.random::<f64>() * cfg.background_share;
    let weak = Beta::new(1.0, 4.0).expect("valid beta");
    for v in w.iter_mut() {
        if rng.random::<f64>() < share {
            *v = cfg.background_level * weak.sample(rng);
        }
    }
    for region in &groups.regions {
        if !roms.is_empty() && rng.random::<f64>() < cfg.rom_share {
            // A ROM frame's co-activation of this region, scaled.
            let frame = &roms[rng.random_range(0..roms.len())];
            let scale = rng.random_range(0.6..1.25);
            for &c in region {
                w[c] = w[c].max(frame[c] * scale);
            }
            continue;
        }
        let mean = cfg.strong_per_region * (region.len() as f64 / 4.0).sqrt();
        let k = if mean > 0.0 {
            Poisson::new(mean)
                .map(|p| p.sample(rng) as usize)
                .unwrap_or(0)
        } else {
            0
        };
        for _ in 0..k.min(region.len()) {
            let c = region[rng.random_range(0..region.len())];
            // The full range, leaning high: strong shapes are what one-hots lack in mixture.
            w[c] = rng.random::<f64>().powf(0.7);
        }
    }
    if let Some(g) = &groups.gaze {
        if rng.random::<f64>() < cfg.gaze_share {
            shared_gaze(g, cfg, &mut w, rng);
        }
    }
    for &(a, b) in &groups.mirrors {
        if rng.random::<f64>() < cfg.symmetric {
            let v = if rng.random::<bool>() {
                w[a].max(w[b])
            } else {
                0.5 * (w[a] + w[b])
            };
            let e: f64 = StandardNormal.sample(rng);
            let asym = cfg.asymmetry * e;
            w[a] = v * (1.0 + asym);
            w[b] = v * (1.0 - asym);
        }
    }
    for &(a, b) in &groups.opposing {
        if w[a] >= w[b] {
            w[b] = 0.0;
        } else {
            w[a] = 0.0;
        }
    }
    for v in w.iter_mut() {
        *v = v.clamp(0.0, 1.0);
    }
    w
}

/// Replaces the eye-look weights with one gaze direction for both eyes:
/// vertical and horizontal parts normal with sd `gaze_spread`, the left
/// eye's share of each scaled by the pair asymmetry (eyes never turn quite
/// alike) and the right eye's by its inverse. Looking to the actor's left
/// is the left eye out and the right eye in.
fn shared_gaze(g: &GazeChannels, cfg: &DenseConfig, w: &mut [f64], rng: &mut ChaCha8Rng) {
    let (nv, nh): (f64, f64) = (StandardNormal.sample(rng), StandardNormal.sample(rng));
    let (vertical, horizontal) = (cfg.gaze_spread * nv, cfg.gaze_spread * nh);
    for c in g.all() {
        w[c] = 0.0;
    }
    let e: f64 = StandardNormal.sample(rng);
    let asym = (1.0 + cfg.asymmetry * e).max(0.5);
    let (l, r) = (0, 1);
    let (v, h) = (vertical.abs(), horizontal.abs());
    let ud = if vertical > 0.0 { g.up } else { g.down };
    (w[ud[l]], w[ud[r]]) = (v * asym, v / asym);
    let (left, right) = if horizontal > 0.0 {
        (g.outward[l], g.inward[r])
    } else {
        (g.inward[l], g.outward[r])
    };
    (w[left], w[right]) = (h * asym, h / asym);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirror_names() {
        assert_eq!(mirror_name("eyeBlink_L").as_deref(), Some("eyeBlink_R"));
        assert_eq!(
            mirror_name("mouthSmileRight").as_deref(),
            Some("mouthSmileLeft")
        );
        assert_eq!(mirror_name("jawOpen"), None);
        assert_eq!(mirror_name("brow_l").as_deref(), Some("brow_r"));
    }

    #[test]
    fn gaze_channels_are_found_by_arkit_name() {
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let ict = names(&[
            "eyeBlink_L",
            "eyeLookDown_L",
            "eyeLookDown_R",
            "eyeLookIn_L",
            "eyeLookIn_R",
            "eyeLookOut_L",
            "eyeLookOut_R",
            "eyeLookUp_L",
            "eyeLookUp_R",
        ]);
        assert_eq!(
            GazeChannels::find(&ict),
            Some(GazeChannels {
                up: [7, 8],
                down: [1, 2],
                inward: [3, 4],
                outward: [5, 6]
            })
        );
        // Apple's spelling (and a namespace prefix), in any order.
        let apple = names(&[
            "face:eyeLookOutRight",
            "face:eyeLookInLeft",
            "face:eyeLookUpLeft",
            "face:eyeLookDownRight",
            "face:eyeLookInRight",
            "face:eyeLookOutLeft",
            "face:eyeLookDownLeft",
            "face:eyeLookUpRight",
        ]);
        let g = GazeChannels::find(&apple).expect("all eight");
        assert_eq!(
            (g.inward, g.outward, g.up, g.down),
            ([1, 4], [5, 0], [2, 7], [6, 3])
        );
        // One missing: no shared gaze.
        assert_eq!(GazeChannels::find(&ict[..8]), None);
        // Only where the networks predict all eight.
        assert!(GazeChannels::predicted(&ict, &[vec![0], (1..9).collect()]).is_some());
        assert_eq!(GazeChannels::predicted(&ict, &[(0..8).collect()]), None);
        // The symmetry prior's pairs: up and down mirrored, in with out.
        let mut pairs = symmetry_pairs(&ict);
        pairs.sort_unstable();
        assert_eq!(pairs, vec![(1, 2), (3, 6), (4, 5), (7, 8)]);
        assert_eq!(symmetry_pairs(&ict[..8]).len(), 3, "no gaze: plain mirrors");
    }

    #[test]
    fn both_eyes_share_one_gaze() {
        // Channels 0..8: up L/R, down L/R, in L/R, out L/R; 8 a lid channel.
        let g = GazeChannels {
            up: [0, 1],
            down: [2, 3],
            inward: [4, 5],
            outward: [6, 7],
        };
        let groups = ChannelGroups {
            regions: vec![(0..8).collect(), vec![8]],
            mirrors: vec![],
            opposing: vec![],
            gaze: Some(g),
        };
        let cfg = DenseConfig {
            asymmetry: 0.0,
            ..Default::default()
        };
        let a = sample(&groups, 9, &[], &cfg, 500, 7);
        let (mut up, mut left) = (0, 0);
        let same = |a: f64, b: f64| (a - b).abs() < 1e-15;
        for w in &a {
            // One vertical and one horizontal direction, the same size in both eyes.
            assert!(w[0] == 0.0 || w[2] == 0.0, "up and down: {w:?}");
            assert!(
                same(w[0], w[1]) && same(w[2], w[3]),
                "both eyes together: {w:?}"
            );
            if w[6] > 0.0 {
                // Looking to the actor's left: left eye out, right eye in.
                assert!(w[4] == 0.0 && w[7] == 0.0 && same(w[6], w[5]), "{w:?}");
                left += 1;
            } else {
                assert!(w[5] == 0.0 && same(w[4], w[7]), "{w:?}");
            }
            up += usize::from(w[0] > 0.0);
        }
        // Every mixture has a gaze, in every direction about half the time.
        assert!(
            (200..300).contains(&up) && (200..300).contains(&left),
            "{up} {left}"
        );
        let spread = a.iter().map(|w| w[0] + w[2]).sum::<f64>() / 500.0;
        assert!((0.2..0.28).contains(&spread), "mean |vertical| {spread}");
        // gaze_share = 0: the region's own draws, eyes independent.
        let off = sample(
            &groups,
            9,
            &[],
            &DenseConfig {
                gaze_share: 0.0,
                ..cfg
            },
            500,
            7,
        );
        assert!(off.iter().any(|w| w[4] > 0.0 && w[5] > 0.0));
    }

    #[test]
    fn mixtures_are_dense_bounded_paired_and_seeded() {
        // Six channels: 0/1 a mirror pair, 2/3 opposing, 4 and 5 alone.
        let groups = ChannelGroups {
            regions: vec![vec![0, 1], vec![2, 3], vec![4, 5]],
            mirrors: vec![(0, 1)],
            opposing: vec![(2, 3)],
            gaze: None,
        };
        let cfg = DenseConfig {
            symmetric: 1.0,
            asymmetry: 0.0,
            ..Default::default()
        };
        let a = sample(&groups, 6, &[], &cfg, 500, 3);
        assert_eq!(a, sample(&groups, 6, &[], &cfg, 500, 3));
        assert_ne!(a, sample(&groups, 6, &[], &cfg, 500, 4));
        let mut active = 0.0;
        for w in &a {
            assert!(w.iter().all(|v| (0.0..=1.0).contains(v)));
            assert!(
                (w[0] - w[1]).abs() < 1e-12,
                "a symmetric pair moves together"
            );
            assert!(
                w[2] == 0.0 || w[3] == 0.0,
                "opposing channels never both on"
            );
            active += w.iter().filter(|&&v| v > 0.02).count() as f64;
        }
        assert!(active / 500.0 > 1.5, "dense: {}", active / 500.0);
        // Strong activations reach the top of the range.
        assert!(a.iter().any(|w| w[4] > 0.9));
    }
}
