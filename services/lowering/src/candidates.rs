//! Grasp candidates: up to 30 random object pixels at least 5 px (1 cm)
//! apart, seeded by the object's picture, and the 51 x 51 patch around
//! each.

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
    fn the_patch_is_51_px_centred_on_the_candidate() {
        let mask = disc(20.0);
        let p = patch_at(&mask, [64, 64], &CandidateConfig::default()).unwrap();
        assert_eq!((p.width(), p.height()), (51, 51));
        assert!(p.get(25, 25) && !p.get(0, 0));
    }
}
