//! The seven face regions (paper §4.4) and which channels and markers each
//! one owns.
//!
//! Channels are assigned by name, following ARKit and FACS conventions (jaw,
//! eyeLook, eyeBlink/Squint/Wide, brow, cheek/nose, mouth shapes split into
//! lips and lower face); a channel no rule names goes to the region whose
//! markers it moves most. A region's markers are those its channels move by
//! at least a tenth of their largest motion, plus the nose-bridge marker,
//! which every region sees. Both can be overridden in the training config.

use std::collections::BTreeMap;

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

use crate::rig::Puppet;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
/// One of the seven face regions (paper §4.4).
pub enum Region {
    /// jawOpen, jawForward, jawLeft/Right: solved first.
    Jaw,
    /// Brows and forehead.
    UpperFace,
    /// Mouth corners and the rest of the lower face (jaw-conditioned).
    LowerFace,
    /// The lips themselves (jaw-conditioned).
    Lips,
    /// Cheeks and nose (jaw-conditioned).
    Cheek,
    /// Blinks, squints, wide eyes.
    EyeLids,
    /// Gaze.
    Eyeballs,
}

/// Every region, the jaw first.
pub const ALL: [Region; 7] = [
    Region::Jaw,
    Region::UpperFace,
    Region::LowerFace,
    Region::Lips,
    Region::Cheek,
    Region::EyeLids,
    Region::Eyeballs,
];

impl Region {
    /// The region's name in configs and manifests.
    pub fn name(self) -> &'static str {
        match self {
            Region::Jaw => "jaw",
            Region::UpperFace => "upper-face",
            Region::LowerFace => "lower-face",
            Region::Lips => "lips",
            Region::Cheek => "cheek",
            Region::EyeLids => "eye-lids",
            Region::Eyeballs => "eyeballs",
        }
    }

    /// The region of a name.
    pub fn from_name(s: &str) -> Option<Region> {
        ALL.iter().copied().find(|r| r.name() == s)
    }

    /// Lower face, lips and cheek take the jaw weights (paper §4.4.1).
    pub fn jaw_conditioned(self) -> bool {
        matches!(self, Region::LowerFace | Region::Lips | Region::Cheek)
    }
}

/// Region of a channel by its name, where a convention says.
pub fn region_by_name(name: &str) -> Option<Region> {
    let n = name.to_ascii_lowercase();
    let has = |p: &str| n.contains(p);
    Some(if n.starts_with("jaw") {
        Region::Jaw
    } else if has("eyelook") || has("eyeball") || has("gaze") {
        Region::Eyeballs
    } else if has("blink") || has("eyesquint") || has("eyewide") || has("lid") {
        Region::EyeLids
    } else if has("brow") || has("forehead") {
        Region::UpperFace
    } else if has("cheek") || has("nosesneer") || has("nose") {
        Region::Cheek
    } else if has("funnel")
        || has("pucker")
        || has("roll")
        || has("shrug")
        || has("mouthclose")
        || has("press")
        || has("upperup")
        || has("lowerdown")
        || has("lip")
    {
        Region::Lips
    } else if n.starts_with("mouth")
        || has("smile")
        || has("frown")
        || has("dimple")
        || has("stretch")
    {
        Region::LowerFace
    } else {
        return None;
    })
}

/// The puppet's jaw channels (by the naming conventions above).
pub fn jaw_channels(names: &[String]) -> Vec<usize> {
    (0..names.len())
        .filter(|&i| region_by_name(&names[i]) == Some(Region::Jaw))
        .collect()
}

/// What each region owns, as indices into the puppet's channels and the neutral markers.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Membership {
    /// Channel indices per region.
    pub channels: BTreeMap<Region, Vec<usize>>,
    /// Marker indices per region.
    pub markers: BTreeMap<Region, Vec<usize>>,
}

/// Overrides from the training config, by name.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct RegionOverrides {
    #[serde(default)]
    /// Channels to move into a region, by region name.
    pub channels: BTreeMap<String, Vec<String>>,
    #[serde(default)]
    /// Markers a region sees instead of the inferred ones.
    pub markers: BTreeMap<String, Vec<String>>,
}

/// Displacement of every marker under every channel at full weight: `[channel][marker]`.
pub fn channel_displacements(marker_puppet: &Puppet) -> Vec<Vec<f64>> {
    (0..marker_puppet.channels.len())
        .map(|c| channel_displacement(marker_puppet, c))
        .collect()
}

/// Displacement of every marker under channel `c` at full weight.
pub fn channel_displacement(marker_puppet: &Puppet, c: usize) -> Vec<f64> {
    let mut w = vec![0.0; marker_puppet.channels.len()];
    w[c] = 1.0;
    let g = marker_puppet.evaluate(&w);
    g.iter()
        .zip(&marker_puppet.rest)
        .map(|(p, r)| (0..3).map(|a| (p[a] - r[a]).powi(2)).sum::<f64>().sqrt())
        .collect()
}

/// The markers a channel moves, from its displacement row: by at least a
/// tenth of its largest motion (none, for a channel that moves none).
pub fn moved_markers(row: &[f64]) -> Vec<bool> {
    let max = row.iter().copied().fold(0.0, f64::max);
    row.iter().map(|&v| max > 0.0 && v >= 0.1 * max).collect()
}

/// Each channel's region by name, with the config's overrides.
fn named_regions(
    marker_puppet: &Puppet,
    overrides: &RegionOverrides,
) -> Result<Vec<Option<Region>>> {
    let mut channel_region: Vec<Option<Region>> = marker_puppet
        .channels
        .iter()
        .map(|c| region_by_name(&c.name))
        .collect();
    for (region, names) in &overrides.channels {
        let r = Region::from_name(region).ok_or_else(|| {
            anyhow::anyhow!(
                "config: unknown region {region:?} (regions: {})",
                ALL.map(|r| r.name()).join(", ")
            )
        })?;
        for n in names {
            let Some(i) = marker_puppet.channel_index(n) else {
                bail!("config: region {region}: {n:?} is not a channel")
            };
            channel_region[i] = Some(r);
        }
    }
    Ok(channel_region)
}

/// The markers channels `chs` move ([`moved_markers`]); past
/// `max_markers`, the most-moved ones (pairwise features grow as n²).
fn markers_of(disp: &[Vec<f64>], chs: &[usize], max_markers: usize) -> Vec<usize> {
    let m = disp.first().map(|r| r.len()).unwrap_or(0);
    let mut score = vec![0.0f64; m];
    let mut keep = vec![false; m];
    for &c in chs {
        let max = disp[c].iter().cloned().fold(0.0, f64::max);
        for (k, moved) in moved_markers(&disp[c]).into_iter().enumerate() {
            keep[k] |= moved;
            if max > 0.0 {
                score[k] += disp[c][k] / max;
            }
        }
    }
    let mut idx: Vec<usize> = (0..m).filter(|&k| keep[k]).collect();
    if idx.len() > max_markers {
        idx.sort_by(|&a, &b| score[b].total_cmp(&score[a]).then(a.cmp(&b)));
        idx.truncate(max_markers);
        idx.sort_unstable();
    }
    idx
}

/// Channels per region: named channels first, then unnamed ones where their motion is.
fn region_channels(
    marker_puppet: &Puppet,
    channel_region: &[Option<Region>],
    disp: &[Vec<f64>],
    max_markers: usize,
) -> BTreeMap<Region, Vec<usize>> {
    let mut channels: BTreeMap<Region, Vec<usize>> = ALL.iter().map(|&r| (r, Vec::new())).collect();
    for (c, r) in channel_region.iter().enumerate() {
        if let Some(r) = r {
            channels.get_mut(r).unwrap().push(c);
        }
    }
    let named_markers: BTreeMap<Region, Vec<usize>> = channels
        .iter()
        .map(|(&r, chs)| (r, markers_of(disp, chs, max_markers)))
        .collect();
    for (c, r) in channel_region.iter().enumerate() {
        if r.is_none() {
            let s = |r: &Region| named_markers[r].iter().map(|&k| disp[c][k]).sum::<f64>();
            let best = ALL
                .iter()
                .max_by(|a, b| s(a).total_cmp(&s(b)))
                .copied()
                .unwrap();
            log::info!(
                "channel {} follows no naming convention; it joins the {} region",
                marker_puppet.channels[c].name,
                best.name()
            );
            channels.get_mut(&best).unwrap().push(c);
        }
    }
    channels
}

/// Infers membership from the marker-restricted puppet.
pub fn infer(
    marker_puppet: &Puppet,
    marker_names: &[String],
    overrides: &RegionOverrides,
    max_markers: usize,
) -> Result<Membership> {
    let disp = channel_displacements(marker_puppet);
    let channel_region = named_regions(marker_puppet, overrides)?;
    let channels = region_channels(marker_puppet, &channel_region, &disp, max_markers);
    let nose = marker_names
        .iter()
        .position(|n| n.to_ascii_lowercase().contains("nosebridge"));
    let mut markers: BTreeMap<Region, Vec<usize>> = BTreeMap::new();
    for (&r, chs) in &channels {
        let mut mk = markers_of(&disp, chs, max_markers);
        if let Some(nb) = nose {
            if !mk.contains(&nb) {
                mk.push(nb);
                mk.sort_unstable();
            }
        }
        markers.insert(r, mk);
    }
    for (region, names) in &overrides.markers {
        let r = Region::from_name(region)
            .ok_or_else(|| anyhow::anyhow!("config: unknown region {region:?}"))?;
        let idx = names
            .iter()
            .map(|n| {
                marker_names.iter().position(|x| x == n).ok_or_else(|| {
                    anyhow::anyhow!("config: region {region}: {n:?} is not a neutral marker")
                })
            })
            .collect::<Result<Vec<_>>>()?;
        markers.insert(r, idx);
    }
    if nose.is_none() {
        log::warn!("no nose-bridge marker (a name containing \"noseBridge\"): regions see only their own markers");
    }
    // A region with channels needs at least two markers to have features.
    for (r, chs) in &channels {
        if !chs.is_empty() && markers[r].len() < 2 {
            bail!(
                "region {}: its channels move fewer than two markers; assign markers in the config",
                r.name()
            );
        }
    }
    Ok(Membership { channels, markers })
}
