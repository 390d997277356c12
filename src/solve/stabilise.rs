//! Rigid stabilisation against the puppet. A head-mounted camera's track is
//! stabilised before it reaches fdls, but the stabilisation leaves a small
//! wandering rigid error (the camera slips, the scalp moves over the skull),
//! and a millimetre of it reads as expression: a blink lost, a brow raised.
//!
//! The markers expression moves least (nose bridge, forehead, temples),
//! chosen from the puppet itself, carry the head's rigid motion. Each frame's
//! rigid transform (rotation and translation, no scale) that best maps those
//! markers onto where the puppet puts them is fitted robustly (Kabsch inside
//! an IRLS loop with Huber weights, so one bad marker cannot tilt the head),
//! smoothed over time (the wander is slow; jitter is not), and applied to
//! every marker of the frame.
//!
//! Refining a solve uses the puppet's solved pose g(w) as the target, so
//! expression at the rigid markers is not mistaken for head motion;
//! stabilising a raw world-space track (optical capture, `--stabilise`,
//! [`HeadStabiliser`]) uses the neutral pose, and keeps the transforms so the
//! stage can move the puppet's head as captured.

use anyhow::{bail, Result};
use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::base::names::{listed, NamePatterns};
use crate::capture::AlignedTrack;
use crate::rig::Puppet;

/// A rigid transform p ↦ R p + t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    /// The rotation.
    pub r: Matrix3<f64>,
    /// The translation.
    pub t: Vector3<f64>,
}

impl Rigid {
    /// The identity.
    pub fn identity() -> Rigid {
        Rigid {
            r: Matrix3::identity(),
            t: Vector3::zeros(),
        }
    }

    /// Applies the transform to a point.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let q = self.r * Vector3::new(p[0], p[1], p[2]) + self.t;
        [q.x, q.y, q.z]
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Rigid {
        let rt = self.r.transpose();
        Rigid {
            r: rt,
            t: -(rt * self.t),
        }
    }

    /// The transform as a USD `matrix4d` (row vectors: p' = p M), row-major.
    pub fn usd_matrix(&self) -> [f64; 16] {
        let (r, t) = (&self.r, &self.t);
        [
            r[(0, 0)],
            r[(1, 0)],
            r[(2, 0)],
            0.0,
            r[(0, 1)],
            r[(1, 1)],
            r[(2, 1)],
            0.0,
            r[(0, 2)],
            r[(1, 2)],
            r[(2, 2)],
            0.0,
            t.x,
            t.y,
            t.z,
            1.0,
        ]
    }

    /// Rotation angle, radians.
    pub fn angle(&self) -> f64 {
        Rotation3::from_matrix_unchecked(self.r).angle()
    }
}

/// The markers that expression moves least: each marker's largest motion
/// over every channel at full weight (`motion`, puppet units), those at or
/// below `max_motion`, and at least `min_count` of the least-moving. Markers
/// no channel moves at all are left out: they sit on parts the puppet does
/// not deform (eyes, teeth), which move with gaze or the jaw, not the skull.
pub fn rigid_markers(motion: &[f64], max_motion: f64, min_count: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..motion.len()).filter(|&m| motion[m] > 0.0).collect();
    order.sort_by(|&a, &b| motion[a].total_cmp(&motion[b]).then(a.cmp(&b)));
    let below = order.iter().filter(|&&m| motion[m] <= max_motion).count();
    let mut out: Vec<usize> = order[..below.max(min_count).min(order.len())].to_vec();
    out.sort_unstable();
    out
}

/// Each marker's largest displacement over all channels at full weight.
pub fn marker_motion(marker_puppet: &Puppet) -> Vec<f64> {
    let disp = crate::net::regions::channel_displacements(marker_puppet);
    (0..marker_puppet.rest.len())
        .map(|m| disp.iter().map(|row| row[m]).fold(0.0, f64::max))
        .collect()
}

/// The weighted least-squares rigid transform taking points `a` onto `b`.
pub fn kabsch(a: &[[f64; 3]], b: &[[f64; 3]], w: &[f64]) -> Rigid {
    let total: f64 = w.iter().sum();
    if a.len() < 3 || total <= 0.0 {
        return Rigid::identity();
    }
    let v = |p: &[f64; 3]| Vector3::new(p[0], p[1], p[2]);
    let ca = a
        .iter()
        .zip(w)
        .map(|(p, &wi)| v(p) * wi)
        .sum::<Vector3<f64>>()
        / total;
    let cb = b
        .iter()
        .zip(w)
        .map(|(p, &wi)| v(p) * wi)
        .sum::<Vector3<f64>>()
        / total;
    let mut h = Matrix3::zeros();
    for ((p, q), &wi) in a.iter().zip(b).zip(w) {
        h += (v(p) - ca) * (v(q) - cb).transpose() * wi;
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Rigid::identity();
    };
    let d = (vt.transpose() * u.transpose()).determinant().signum();
    let r = vt.transpose() * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    Rigid { r, t: cb - r * ca }
}

/// [`kabsch`] inside iteratively reweighted least squares with Huber
/// weights (threshold `huber`, puppet units): outlying markers count less.
pub fn robust_fit(a: &[[f64; 3]], b: &[[f64; 3]], huber: f64) -> Rigid {
    let mut w = vec![1.0; a.len()];
    let mut fit = kabsch(a, b, &w);
    for _ in 0..8 {
        for ((wi, p), q) in w.iter_mut().zip(a).zip(b) {
            let r = fit.apply(*p);
            let e = ((r[0] - q[0]).powi(2) + (r[1] - q[1]).powi(2) + (r[2] - q[2]).powi(2)).sqrt();
            *wi = if e <= huber { 1.0 } else { huber / e };
        }
        fit = kabsch(a, b, &w);
    }
    fit
}

/// The solve's re-stabilisation: markers whose largest motion over every
/// channel is at most this (mm) carry the head's rigid motion...
pub const RIGID_MOTION_MM: f64 = 2.0;
/// ...and at least this many of the least-moving are used.
pub const RIGID_MIN_MARKERS: usize = 6;
/// Smoothing of the rigid correction over time, seconds (the wander is slow).
pub const RIGID_SMOOTH_S: f64 = 0.25;
/// Huber threshold of the robust rigid fit, mm.
pub const RIGID_HUBER_MM: f64 = 1.0;

/// Re-stabilisation of a track against solved poses, with the solve's
/// defaults: its rigid markers chosen once per puppet.
#[derive(Debug, Clone)]
pub struct Restabiliser {
    rigid: Vec<usize>,
    fit: RigidFit,
}

impl Restabiliser {
    /// For a marker-restricted puppet in units of `mm` millimetres.
    pub fn new(marker_puppet: &Puppet, mm: f64) -> Restabiliser {
        let motion = marker_motion(marker_puppet);
        Restabiliser {
            rigid: rigid_markers(&motion, RIGID_MOTION_MM / mm, RIGID_MIN_MARKERS),
            fit: RigidFit {
                smooth_s: RIGID_SMOOTH_S,
                huber: RIGID_HUBER_MM / mm,
            },
        }
    }

    /// `track` moved rigidly per frame onto the puppet's pose `weights[f]`.
    pub fn apply(
        &self,
        marker_puppet: &Puppet,
        track: &AlignedTrack,
        weights: &[Vec<f64>],
        fps: f64,
    ) -> AlignedTrack {
        let sampled: Vec<usize> = (0..track.frames.len()).collect();
        self.apply_sampled(marker_puppet, track, (&sampled, weights), fps)
    }

    /// [`apply`](Self::apply) with poses on some frames only: `weights[k]`
    /// is the pose of frame `sampled[k]` (indices into `track`). Frames
    /// between take the transform smoothed from the fits around them; the
    /// wander is slow, so a head fitted 30 times a second loses nothing
    /// that the smoothing over [`RIGID_SMOOTH_S`] keeps.
    pub fn apply_sampled(
        &self,
        marker_puppet: &Puppet,
        track: &AlignedTrack,
        (sampled, weights): (&[usize], &[Vec<f64>]),
        fps: f64,
    ) -> AlignedTrack {
        let mut targets: Vec<Option<Vec<[f64; 3]>>> = vec![None; track.frames.len()];
        for (&f, pose) in sampled.iter().zip(pose_targets(marker_puppet, weights)) {
            targets[f] = pose;
        }
        apply(
            track,
            &fit_track(track, &targets, &self.rigid, fps, &self.fit),
        )
    }
}

/// Rigid head stabilisation of a world-space track onto the puppet's neutral.
///
/// It chooses its rigid markers and weighs outliers as the re-stabilisation
/// does ([`RIGID_MOTION_MM`], [`RIGID_MIN_MARKERS`], [`RIGID_HUBER_MM`]), but
/// does not smooth over time: a head turns faster than a head-mounted camera slips.
#[derive(Debug, Clone)]
pub struct HeadStabiliser {
    /// The rigid markers (indices into the neutral set).
    pub rigid: Vec<usize>,
    fit: RigidFit,
}

/// A track's head motion: per frame, the transform taking the captured
/// markers into the puppet's head space (its inverse moves the puppet's head
/// as captured).
pub type HeadMotion = Vec<Rigid>;

impl HeadStabiliser {
    /// For a marker-restricted puppet in units of `mm` millimetres: the rigid
    /// markers chosen from the puppet, or those `names` among `marker_names`.
    pub fn new(
        marker_puppet: &Puppet,
        marker_names: &[String],
        names: Option<&NamePatterns>,
        mm: f64,
    ) -> Result<HeadStabiliser> {
        let rigid = match names {
            Some(p) => p.select(marker_names, "neutral marker")?,
            None => rigid_markers(
                &marker_motion(marker_puppet),
                RIGID_MOTION_MM / mm,
                RIGID_MIN_MARKERS,
            ),
        };
        if rigid.len() < 3 {
            bail!(
                "stabilisation needs at least 3 rigid markers; {} chosen ({})",
                rigid.len(),
                listed(marker_names, &rigid)
            );
        }
        Ok(HeadStabiliser {
            rigid,
            fit: RigidFit {
                smooth_s: 0.0,
                huber: RIGID_HUBER_MM / mm,
            },
        })
    }

    /// The rigid markers' names.
    pub fn rigid_names(&self, marker_names: &[String]) -> Vec<String> {
        self.rigid
            .iter()
            .map(|&m| marker_names[m].clone())
            .collect()
    }

    /// Each frame's transform onto the neutral pose.
    pub fn fit(&self, marker_puppet: &Puppet, track: &AlignedTrack, fps: f64) -> HeadMotion {
        let targets = vec![Some(marker_puppet.rest.clone()); track.frames.len()];
        fit_track(track, &targets, &self.rigid, fps, &self.fit)
    }

    /// The correction of a stabilised `track` onto the solved poses
    /// `weights[f]` at the rigid markers: expression moves even these a
    /// little (a brow raise lifts the forehead), and a head fitted to the
    /// neutral would read that as a nod. Applied after [`fit`](Self::fit).
    pub fn refit(
        &self,
        marker_puppet: &Puppet,
        track: &AlignedTrack,
        weights: &[Vec<f64>],
        fps: f64,
    ) -> HeadMotion {
        let targets = pose_targets(marker_puppet, weights);
        fit_track(track, &targets, &self.rigid, fps, &self.fit)
    }

    /// How far the track's head moves rigidly ([`head_range`]). Plain fits:
    /// this only decides a warning.
    pub fn movement(&self, marker_puppet: &Puppet, track: &AlignedTrack) -> (f64, f64) {
        let fits: Vec<Rigid> = (0..track.frames.len())
            .filter_map(|f| {
                let (a, b): (Vec<[f64; 3]>, Vec<[f64; 3]>) = self
                    .rigid
                    .iter()
                    .filter_map(|&m| Some((track.x[f][m]?, marker_puppet.rest[m])))
                    .unzip();
                (a.len() >= 3).then(|| kabsch(&a, &b, &vec![1.0; a.len()]))
            })
            .collect();
        head_range(&fits, self.centre(marker_puppet))
    }

    /// The rigid markers' centre on the neutral.
    pub fn centre(&self, marker_puppet: &Puppet) -> [f64; 3] {
        let n = self.rigid.len().max(1) as f64;
        let sum = self.rigid.iter().fold([0.0; 3], |c, &m| {
            let p = marker_puppet.rest[m];
            [c[0] + p[0], c[1] + p[1], c[2] + p[2]]
        });
        sum.map(|c| c / n)
    }
}

/// How far a head moves away from its first frame's pose: the largest
/// rotation (degrees) and the largest translation of `centre` (a head-space
/// point, puppet units).
pub fn head_range(head: &[Rigid], centre: [f64; 3]) -> (f64, f64) {
    let Some(first) = head.first() else {
        return (0.0, 0.0);
    };
    let world0 = first.inverse().apply(centre);
    head.iter().fold((0.0f64, 0.0f64), |(deg, dist), h| {
        let rel = Rotation3::from_matrix_unchecked(h.r.transpose() * first.r);
        let w = h.inverse().apply(centre);
        let d = ((0..3).map(|c| (w[c] - world0[c]).powi(2)).sum::<f64>()).sqrt();
        (deg.max(rel.angle().to_degrees()), dist.max(d))
    })
}

/// Each frame's `then` after its `first`.
pub fn compose(first: &[Rigid], then: &[Rigid]) -> HeadMotion {
    first
        .iter()
        .zip(then)
        .map(|(a, b)| Rigid {
            r: b.r * a.r,
            t: b.r * a.t + b.t,
        })
        .collect()
}

/// The robust (Huber, threshold `huber`) mean of some points: the
/// calibration take's neutral, unmoved by a blink or a twitch.
pub fn robust_mean(points: &[[f64; 3]], huber: f64) -> Option<[f64; 3]> {
    if points.is_empty() {
        return None;
    }
    let median = |c: usize| {
        let mut v: Vec<f64> = points.iter().map(|p| p[c]).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mut m = [median(0), median(1), median(2)];
    for _ in 0..20 {
        let (mut s, mut sw) = ([0.0; 3], 0.0);
        for p in points {
            let e = ((p[0] - m[0]).powi(2) + (p[1] - m[1]).powi(2) + (p[2] - m[2]).powi(2)).sqrt();
            let w = if e <= huber { 1.0 } else { huber / e };
            for c in 0..3 {
                s[c] += w * p[c];
            }
            sw += w;
        }
        m = [s[0] / sw, s[1] / sw, s[2] / sw];
    }
    Some(m)
}

/// How to fit a track's rigid motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidFit {
    /// Gaussian smoothing of the per-frame transforms, seconds (0: none).
    pub smooth_s: f64,
    /// Huber threshold of the robust fit, puppet units.
    pub huber: f64,
}

/// The puppet's markers at each of the poses `weights`, as [`fit_track`]'s
/// targets (evaluated in parallel: a pose per frame).
fn pose_targets(marker_puppet: &Puppet, weights: &[Vec<f64>]) -> Vec<Option<Vec<[f64; 3]>>> {
    use rayon::prelude::*;
    weights
        .par_iter()
        .map(|w| Some(marker_puppet.evaluate(w)))
        .collect()
}

/// Per-frame transforms mapping the track's `rigid` markers onto `targets`
/// (per frame, per marker of the puppet), fitted robustly and smoothed over
/// `fit.smooth_s` at `fps`. Frames without a target, or with fewer than
/// three rigid markers visible, take their neighbours' smoothed transform.
pub fn fit_track(
    track: &AlignedTrack,
    targets: &[Option<Vec<[f64; 3]>>],
    rigid: &[usize],
    fps: f64,
    fit: &RigidFit,
) -> Vec<Rigid> {
    use rayon::prelude::*;
    let raw: Vec<Option<Rigid>> = (0..track.frames.len())
        .into_par_iter()
        .map(|f| {
            let target = targets[f].as_ref()?;
            let (a, b): (Vec<[f64; 3]>, Vec<[f64; 3]>) = rigid
                .iter()
                .filter_map(|&m| Some((track.x[f][m]?, target[m])))
                .unzip();
            (a.len() >= 3).then(|| robust_fit(&a, &b, fit.huber))
        })
        .collect();
    smooth(&track.frames, &raw, fps * fit.smooth_s)
}

/// Gaussian smoothing (σ in frames) of rotation vectors and translations,
/// over the frames that have a fit.
fn smooth(frames: &[f64], raw: &[Option<Rigid>], sigma: f64) -> Vec<Rigid> {
    let rv: Vec<Option<(Vector3<f64>, Vector3<f64>)>> = raw
        .iter()
        .map(|r| r.map(|r| (rotation_vector(&r.r), r.t)))
        .collect();
    let reach = (3.0 * sigma).ceil().max(0.0);
    (0..frames.len())
        .map(|f| {
            let (mut sr, mut st, mut sw) = (Vector3::zeros(), Vector3::zeros(), 0.0);
            for (g, v) in rv.iter().enumerate() {
                let dt = frames[g] - frames[f];
                if dt.abs() > reach {
                    continue;
                }
                if let Some((r, t)) = v {
                    let w = if sigma > 0.0 {
                        (-0.5 * (dt / sigma).powi(2)).exp()
                    } else {
                        1.0
                    };
                    sr += r * w;
                    st += t * w;
                    sw += w;
                }
            }
            if sw <= 0.0 {
                return Rigid::identity();
            }
            Rigid {
                r: Rotation3::from_scaled_axis(sr / sw).into_inner(),
                t: st / sw,
            }
        })
        .collect()
}

/// The rotation vector (axis × angle) of a rotation matrix. Computed from
/// atan2 of its skew and symmetric parts, so a rotation a hair from the
/// identity (trace 3 + 1e-16) gives a tiny vector, not acos(>1) = NaN.
fn rotation_vector(r: &Matrix3<f64>) -> Vector3<f64> {
    let skew = Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    ) * 0.5;
    let sin = skew.norm();
    if sin < 1e-15 {
        return Vector3::zeros();
    }
    let cos = (r.trace() - 1.0) * 0.5;
    skew * (sin.atan2(cos) / sin)
}

/// The track with each frame's transform applied to all its markers.
pub fn apply(track: &AlignedTrack, rigid: &[Rigid]) -> AlignedTrack {
    AlignedTrack {
        frames: track.frames.clone(),
        x: track
            .x
            .iter()
            .zip(rigid)
            .map(|(row, r)| row.iter().map(|p| p.map(|p| r.apply(p))).collect())
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Uniform in [-0.5, 0.5).
    fn lcg(s: &mut u64) -> f64 {
        crate::base::rand::lcg(s) - 0.5
    }

    #[test]
    fn rotation_vectors_are_finite_at_and_near_the_identity() {
        let mut r = Matrix3::identity();
        r[(0, 0)] += 1e-16;
        r[(1, 1)] += 1e-16;
        assert_eq!(rotation_vector(&r), Vector3::zeros());
        let v = Vector3::new(0.01, -0.02, 0.03);
        let back = rotation_vector(Rotation3::from_scaled_axis(v).matrix());
        assert!((back - v).norm() < 1e-12, "{back} vs {v}");
    }

    #[test]
    fn kabsch_recovers_a_known_motion_even_with_an_outlier() {
        let mut s = 3;
        let a: Vec<[f64; 3]> = (0..12)
            .map(|_| [lcg(&mut s) * 10.0, lcg(&mut s) * 10.0, lcg(&mut s) * 10.0])
            .collect();
        let truth = Rigid {
            r: Rotation3::from_scaled_axis(Vector3::new(0.05, -0.1, 0.2)).into_inner(),
            t: Vector3::new(0.3, -0.2, 1.0),
        };
        let mut b: Vec<[f64; 3]> = a.iter().map(|p| truth.apply(*p)).collect();
        let fit = kabsch(&a, &b, &vec![1.0; a.len()]);
        assert!((fit.r - truth.r).amax() < 1e-12 && (fit.t - truth.t).amax() < 1e-12);
        b[0][0] += 5.0; // one marker badly off
        let plain = kabsch(&a, &b, &vec![1.0; a.len()]);
        let robust = robust_fit(&a, &b, 0.1);
        let (e_plain, e_robust) = ((plain.r - truth.r).amax(), (robust.r - truth.r).amax());
        assert!(
            e_robust < 0.2 * e_plain && e_robust < 1e-2,
            "{e_robust} vs {e_plain}"
        );
        let p = robust.inverse().apply(robust.apply([1.0, 2.0, 3.0]));
        assert!((p[0] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rigid_markers_are_the_least_moving_skin_markers() {
        // Marker 0 moves with nothing (an eyeball): never rigid.
        let motion = [0.0, 0.5, 3.0, 0.2, 9.0, 1.0];
        assert_eq!(rigid_markers(&motion, 1.0, 2), vec![1, 3, 5]);
        assert_eq!(rigid_markers(&motion, 0.1, 4), vec![1, 2, 3, 5]);
    }

    #[test]
    fn smoothing_keeps_a_slow_motion_and_fills_gaps() {
        let frames: Vec<f64> = (0..20).map(|f| f as f64).collect();
        let raw: Vec<Option<Rigid>> = frames
            .iter()
            .map(|&f| {
                (f as i64 != 7).then(|| Rigid {
                    r: Matrix3::identity(),
                    t: Vector3::new(0.01 * f, 0.0, 0.0),
                })
            })
            .collect();
        let s = smooth(&frames, &raw, 2.0);
        assert!((s[15].t.x - 0.15).abs() < 5e-3, "{}", s[15].t.x);
        assert!(
            (s[7].t.x - 0.07).abs() < 5e-3,
            "the gap takes its neighbours': {}",
            s[7].t.x
        );
    }
}
