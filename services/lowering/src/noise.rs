//! The paper's patch noise, to test robustness to imperfect segmentation:
//! at each pixel take the dilated or the eroded patch with probability
//! 0.5, then close, then erode (3 x 3 square element throughout).

use graspline_proto::{BinaryMask, ImageError};
use image::{GrayImage, Luma};
use imageproc::distance_transform::Norm;
use imageproc::morphology::{close, dilate, erode};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn to_gray(mask: &BinaryMask) -> GrayImage {
    GrayImage::from_fn(mask.width(), mask.height(), |u, v| {
        Luma([if mask.get(u, v) { 255 } else { 0 }])
    })
}

/// The morphed patch; the same seed gives the same noise.
pub fn morph(mask: &BinaryMask, seed: u64) -> Result<BinaryMask, ImageError> {
    let gray = to_gray(mask);
    // The 3 x 3 square is the L-infinity ball of radius 1.
    let (grown, shrunk) = (dilate(&gray, Norm::LInf, 1), erode(&gray, Norm::LInf, 1));
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mixed = GrayImage::from_fn(mask.width(), mask.height(), |u, v| {
        if rng.random_bool(0.5) {
            *grown.get_pixel(u, v)
        } else {
            *shrunk.get_pixel(u, v)
        }
    });
    let out = erode(&close(&mixed, Norm::LInf, 1), Norm::LInf, 1);
    BinaryMask::from_fn(mask.width(), mask.height(), |u, v| {
        out.get_pixel(u, v).0[0] > 127
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn morphing_roughens_the_edge_but_keeps_the_part() {
        let square = BinaryMask::from_fn(51, 51, |u, v| {
            (15..36).contains(&u) && (15..36).contains(&v)
        })
        .unwrap();
        let noisy = morph(&square, 9).unwrap();
        assert_eq!(noisy, morph(&square, 9).unwrap(), "seeded");
        assert_ne!(noisy, square, "changed");
        let (a, b) = (square.count_ones() as i64, noisy.count_ones() as i64);
        assert!((a - b).abs() < a / 3, "{a} vs {b}");
        assert!(
            noisy.get(25, 25) && !noisy.get(2, 2),
            "the inside stays, the far outside stays empty"
        );
    }
}
