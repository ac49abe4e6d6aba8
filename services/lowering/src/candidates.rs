//! Grasp candidates: up to 30 random object pixels at least 5 px (1 cm)
//! apart, seeded by the object's picture, and the patch around each: the
//! paper's 51 x 51 at least, and as wide as the open tips reach.

use graspline_geometry::GripperGeometry;
use graspline_geometry::math::Real;
use graspline_proto::{BinaryMask, ImageError};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

/// How candidates are picked (paper defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CandidateConfig {
    /// Most candidates per object (default 30).
    pub max_candidates: usize,
    /// Least distance between two candidates, px (default 5).
    pub min_distance_px: f32,
    /// Side of the patch around each, px (default 51).
    pub patch_px: u32,
}

impl Default for CandidateConfig {
    fn default() -> Self {
        Self {
            max_candidates: 30,
            min_distance_px: 5.0,
            patch_px: 51,
        }
    }
}

/// The widest patch a candidate carries, px: 401 x 401 bits is 20 KB,
/// well inside a message's limit.
pub const MAX_PATCH_PX: u32 = 401;

impl CandidateConfig {
    /// The paper's defaults with a patch that shows all the tips of
    /// `geometry` can reach from the candidate (translated by up to
    /// `t_max_m`, open at b_max): the 51 px patch is 102 mm at 2 mm/px,
    /// while a tip of an 80 mm gripper shifted 2 cm reaches 70 mm out, and
    /// a part the tips could clear there would be dropped unseen.
    pub fn for_tips(geometry: &GripperGeometry, t_max_m: Real, m_per_px: Real) -> Self {
        let reach = t_max_m.max(0.0) + geometry.b_max_m / 2.0 + geometry.tip_depth_m;
        // The window ends half a pixel past the last pixel centre
        // ([`crate::exact::half_window_m`]): (h + 0.5) px >= reach.
        let half_px = (reach / m_per_px - 0.5).ceil();
        let side = if half_px.is_finite() && half_px > 0.0 {
            (2.0 * half_px.min(MAX_PATCH_PX as Real) + 1.0) as u32
        } else {
            MAX_PATCH_PX
        };
        Self {
            patch_px: side.clamp(Self::default().patch_px, MAX_PATCH_PX),
            ..Self::default()
        }
    }
}

/// Random object pixels of `mask`, pairwise at least `min_distance_px`
/// apart, at most `max_candidates`; the same picture and seed give the
/// same points, whatever the object's id, so planning one part twice
/// gives one plan. Object pixels are visited in a seeded random order and
/// a pixel is kept when it is far enough from all kept so far.
pub fn pick_candidates(mask: &BinaryMask, seed: u64, config: &CandidateConfig) -> Vec<[u32; 2]> {
    let mut pixels: Vec<[u32; 2]> = (0..mask.height())
        .flat_map(|v| (0..mask.width()).map(move |u| [u, v]))
        .filter(|&[u, v]| mask.get(u, v))
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ picture_seed(mask));
    pixels.shuffle(&mut rng);
    let min2 = config.min_distance_px * config.min_distance_px;
    let mut kept: Vec<[u32; 2]> = Vec::new();
    for p in pixels {
        if kept.len() >= config.max_candidates {
            break;
        }
        let far = kept.iter().all(|q| {
            let (du, dv) = (p[0] as f32 - q[0] as f32, p[1] as f32 - q[1] as f32);
            du * du + dv * dv >= min2
        });
        if far {
            kept.push(p);
        }
    }
    kept
}

/// A seed from a mask's size and pixels (CRC-32, spread over 64 bits):
/// what the random choices made for a picture are keyed by, so that they
/// follow the input, not the id it travels under.
pub fn picture_seed(mask: &BinaryMask) -> u64 {
    let mut h = crc32fast::Hasher::new();
    h.update(&mask.width().to_le_bytes());
    h.update(&mask.height().to_le_bytes());
    h.update(mask.packed());
    u64::from(h.finalize()).wrapping_mul(0x9e37_79b9_7f4a_7c15)
}

/// The patch centred on a candidate.
pub fn patch_at(
    mask: &BinaryMask,
    candidate: [u32; 2],
    config: &CandidateConfig,
) -> Result<BinaryMask, ImageError> {
    mask.crop_centred(
        i64::from(candidate[0]),
        i64::from(candidate[1]),
        config.patch_px,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc(r: f32) -> BinaryMask {
        BinaryMask::from_fn(128, 128, |u, v| {
            let (x, y) = (u as f32 - 63.5, v as f32 - 63.5);
            x * x + y * y <= r * r
        })
        .unwrap()
    }

    #[test]
    fn thirty_candidates_on_the_object_at_least_5_px_apart_and_reproducible() {
        let mask = disc(20.0);
        let c = pick_candidates(&mask, 1, &CandidateConfig::default());
        assert_eq!(c.len(), 30);
        for (i, p) in c.iter().enumerate() {
            assert!(mask.get(p[0], p[1]));
            for q in &c[i + 1..] {
                let d = ((p[0] as f32 - q[0] as f32).powi(2) + (p[1] as f32 - q[1] as f32).powi(2))
                    .sqrt();
                assert!(d >= 5.0, "{p:?} {q:?}");
            }
        }
        assert_eq!(c, pick_candidates(&mask, 1, &CandidateConfig::default()));
        assert_ne!(c, pick_candidates(&mask, 2, &CandidateConfig::default()));
        // Another picture, other points: one pixel fewer is enough.
        let mut bitten = mask.clone();
        bitten.set(44, 63, false);
        assert!(mask.get(44, 63));
        assert_ne!(c, pick_candidates(&bitten, 1, &CandidateConfig::default()));
    }

    #[test]
    fn a_small_object_gets_fewer_candidates_and_an_empty_one_none() {
        let few = pick_candidates(&disc(4.0), 1, &CandidateConfig::default());
        assert!((1..30).contains(&few.len()), "{}", few.len());
        let empty = BinaryMask::new(64, 64).unwrap();
        assert!(pick_candidates(&empty, 1, &CandidateConfig::default()).is_empty());
    }

    #[test]
    fn the_patch_shows_what_the_open_tips_reach() {
        let geometry = GripperGeometry::default();
        // 2 cm + 40 mm + 10 mm = 70 mm: 35 px a side at 2 mm/px, and the
        // window then ends 71 mm out.
        let side = CandidateConfig::for_tips(&geometry, 0.02, 0.002).patch_px;
        assert_eq!(side, 71);
        let patch = BinaryMask::new(side, side).unwrap();
        assert!(crate::exact::half_window_m(&patch, 0.002) >= 0.07);
        // Never under the paper's patch, never past the message cap.
        let small = GripperGeometry {
            b_max_m: 0.01,
            ..geometry
        };
        assert_eq!(CandidateConfig::for_tips(&small, 0.0, 0.002).patch_px, 51);
        assert_eq!(
            CandidateConfig::for_tips(&geometry, 0.02, 1e-6).patch_px,
            MAX_PATCH_PX
        );
        assert_eq!(
            CandidateConfig::for_tips(&geometry, 0.02, 0.0).patch_px,
            MAX_PATCH_PX
        );
    }

    #[test]
    fn the_patch_is_51_px_centred_on_the_candidate() {
        let mask = disc(20.0);
        let p = patch_at(&mask, [64, 64], &CandidateConfig::default()).unwrap();
        assert_eq!((p.width(), p.height()), (51, 51));
        assert!(p.get(25, 25) && !p.get(0, 0));
    }
}
