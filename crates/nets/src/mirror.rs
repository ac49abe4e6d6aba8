//! Mirrored training samples. The gripper view is symmetric about both
//! image axes (the tips sit at +-x, centred in y) and so is the physics
//! (both tips close alike, friction has no handedness), so the mirror
//! image of a sample is another valid sample: the same label, its motion
//! mirrored. Drawing one of the four mirrors per sample and step gives the
//! networks four times the shapes from the same simulations.

use candle_core::{Device, Tensor};

use crate::encoder::SIDE;

/// How many of [`Mirror::ALL`] a served prediction averages over: each
/// view is one forward pass (about 0.3 ms per candidate, criterion, batch
/// of 30, one thread), and two (as seen, and the tips swapped) keep each
/// network within its 1 ms per candidate where four would not; four scored
/// 0.008 IoU better on the Closing test split than two, two 0.013 better
/// than one (RESULTS.md).
pub const SERVED_VIEWS: u8 = 2;

/// A mirror of the gripper view: `x` reverses the closing axis (swaps the
/// tips), `y` the axis along the tips.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Mirror {
    /// Reverse x (columns).
    pub x: bool,
    /// Reverse y (rows).
    pub y: bool,
}

impl Mirror {
    /// All four, in the order [`Self::first`] takes them.
    pub const ALL: [Mirror; 4] = [
        Mirror { x: false, y: false },
        Mirror { x: true, y: false },
        Mirror { x: false, y: true },
        Mirror { x: true, y: true },
    ];

    /// The first `n` of [`Self::ALL`] (1 to 4; identity, x, y, both):
    /// what a command's `--mirrors n` averages over.
    pub fn first(n: u8) -> &'static [Mirror] {
        &Self::ALL[..usize::from(n.clamp(1, 4))]
    }

    /// The mirror numbered `k % 4` (0 is the identity).
    pub fn nth(k: u64) -> Self {
        Self {
            x: k & 1 == 1,
            y: k & 2 == 2,
        }
    }

    /// A seeded draw for sample `i` at training step `step`: every sample
    /// sees every mirror over the epochs, in no fixed order.
    pub fn draw(seed: u64, step: u64, i: usize) -> Self {
        Self::nth(sample_hash(seed, step, i))
    }

    /// Copies one `SIDE` x `SIDE` plane mirrored.
    pub fn plane(self, src: &[u8], dst: &mut [u8]) {
        for row in 0..SIDE {
            let from = if self.y { SIDE - 1 - row } else { row };
            let (s, d) = (
                &src[from * SIDE..(from + 1) * SIDE],
                &mut dst[row * SIDE..(row + 1) * SIDE],
            );
            if self.x {
                d.iter_mut().zip(s.iter().rev()).for_each(|(d, s)| *d = *s);
            } else {
                d.copy_from_slice(s);
            }
        }
    }

    /// A gripper-frame point (or shift) mirrored.
    pub fn point(self, p: [f32; 2]) -> [f32; 2] {
        [
            if self.x { -p[0] } else { p[0] },
            if self.y { -p[1] } else { p[1] },
        ]
    }

    /// A turn mirrored: one reversed axis reverses the sense of rotation.
    pub fn turn(self, turn: f32) -> f32 {
        if self.x != self.y { -turn } else { turn }
    }
}

/// A well-mixed 64-bit draw for sample `i` at training step `step`: a
/// per-sample choice (mirror, image source) that is seeded, yet varies
/// from step to step without a generator to thread through the loop.
pub fn sample_hash(seed: u64, step: u64, i: usize) -> u64 {
    let mut h = seed ^ step.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ (i as u64).rotate_left(29);
    h ^= h >> 33;
    h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
    h ^= h >> 33;
    h
}

/// Like [`crate::encoder::batch`], each sample mirrored by its own mirror.
pub fn batch_mirrored(
    bytes: &[u8],
    idx: &[usize],
    mirrors: &[Mirror],
    device: &Device,
) -> candle_core::Result<Tensor> {
    let local: Vec<usize> = (0..idx.len()).collect();
    crate::encoder::batch(&mirrored(bytes, idx, mirrors), &local, device)
}

/// Samples `idx` of packed 2-channel U8 images, each mirrored by its own
/// mirror, packed again in `idx` order.
pub fn mirrored(bytes: &[u8], idx: &[usize], mirrors: &[Mirror]) -> Vec<u8> {
    let plane = SIDE * SIDE;
    let per = 2 * plane;
    let mut out = vec![0u8; idx.len() * per];
    for ((&i, &m), dst) in idx.iter().zip(mirrors).zip(out.chunks_exact_mut(per)) {
        let sample = &bytes[i * per..(i + 1) * per];
        for c in 0..2 {
            m.plane(
                &sample[c * plane..(c + 1) * plane],
                &mut dst[c * plane..(c + 1) * plane],
            );
        }
    }
    out
}

/// Like [`batch_mirrored`], each sample read from `other` instead of
/// `bytes` for a `share` of the (seed, step, sample) draws: a second
/// picture of the same samples (the serving chain's, a network's
/// prediction), drawn independently of the mirror.
pub fn batch_mixed(
    bytes: &[u8],
    other: (&[u8], f64),
    seed: u64,
    step: u64,
    idx: &[usize],
    mirrors: &[Mirror],
    device: &Device,
) -> candle_core::Result<Tensor> {
    let local: Vec<usize> = (0..idx.len()).collect();
    let picked = mixed(bytes, other, seed, step, idx, mirrors);
    crate::encoder::batch(&picked, &local, device)
}

/// Whether [`mixed`] reads sample `i` at `step` from the other picture:
/// for inputs beside the picture that must come from the same source.
pub fn picks_other(share: f64, seed: u64, step: u64, i: usize) -> bool {
    let u = (sample_hash(!seed, step, i) >> 11) as f64 / (1u64 << 53) as f64;
    u < share
}

/// The packed, mirrored samples [`batch_mixed`] reads.
pub fn mixed(
    bytes: &[u8],
    (other, share): (&[u8], f64),
    seed: u64,
    step: u64,
    idx: &[usize],
    mirrors: &[Mirror],
) -> Vec<u8> {
    let per = 2 * SIDE * SIDE;
    let mut picked = Vec::with_capacity(idx.len() * per);
    for &i in idx {
        let source = if picks_other(share, seed, step, i) {
            other
        } else {
            bytes
        };
        picked.extend_from_slice(&source[i * per..(i + 1) * per]);
    }
    let local: Vec<usize> = (0..idx.len()).collect();
    mirrored(&picked, &local, mirrors)
}

/// The mean over the mirror images `views` of `forward`'s rows for samples
/// `idx` of packed U8 images, each row first mapped back to the unmirrored
/// view by `unmirror` (what the mirror did to those outputs). `forward`
/// is told the mirror, for inputs beside the picture that it moves. The networks
/// learned every mirror, and each one's errors differ, so the mean is a
/// better estimate than any one (measured on the Closing test split: IoU
/// 0.753 with one view, 0.774 with four).
pub fn mean_over_mirrors(
    bytes: &[u8],
    idx: &[usize],
    views: &[Mirror],
    device: &Device,
    forward: &dyn Fn(&Tensor, Mirror) -> candle_core::Result<Tensor>,
    unmirror: &dyn Fn(Mirror, &mut [f32]),
) -> candle_core::Result<Vec<Vec<f32>>> {
    let mut sum: Vec<Vec<f32>> = Vec::new();
    for &m in views {
        let x = batch_mirrored(bytes, idx, &vec![m; idx.len()], device)?;
        let mut rows: Vec<Vec<f32>> = forward(&x, m)?.to_vec2()?;
        rows.iter_mut().for_each(|r| unmirror(m, r));
        if sum.is_empty() {
            sum = rows;
        } else {
            for (s, r) in sum.iter_mut().zip(rows) {
                s.iter_mut().zip(r).for_each(|(s, r)| *s += r);
            }
        }
    }
    let n = views.len().max(1) as f32;
    sum.iter_mut().flatten().for_each(|v| *v /= n);
    Ok(sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirrors_move_pixels_points_and_turns_consistently() {
        let mut src = vec![0u8; SIDE * SIDE];
        src[3 * SIDE + 10] = 255; // row 3, column 10
        let mut dst = vec![0u8; SIDE * SIDE];
        let m = Mirror { x: true, y: false };
        m.plane(&src, &mut dst);
        assert_eq!(dst[3 * SIDE + SIDE - 1 - 10], 255);
        Mirror { x: true, y: true }.plane(&src, &mut dst);
        assert_eq!(dst[(SIDE - 1 - 3) * SIDE + SIDE - 1 - 10], 255);
        assert_eq!(m.point([1.0, 2.0]), [-1.0, 2.0]);
        assert_eq!(m.turn(0.3), -0.3);
        assert_eq!(Mirror { x: true, y: true }.turn(0.3), 0.3);
        let seen: std::collections::HashSet<_> = (0..64)
            .map(|s| Mirror::draw(1, s, 7))
            .map(|m| (m.x, m.y))
            .collect();
        assert_eq!(seen.len(), 4, "every mirror is drawn");
    }

    #[test]
    fn the_mean_over_mirrors_maps_each_output_back() {
        let mut bytes = vec![0u8; 2 * SIDE * SIDE];
        bytes[5 * SIDE + 9] = 255; // row 5, column 9
        let centred = |k: usize| k as f32 - (SIDE as f32 - 1.0) / 2.0;
        // A "network" that reads where the lit pixel is: equivariant
        // under mirrors, as the Closing network's motion should be.
        let forward = |x: &Tensor, _: Mirror| -> candle_core::Result<Tensor> {
            let v: Vec<f32> = x.flatten_all()?.to_vec1()?;
            let k = v[..SIDE * SIDE].iter().position(|&p| p > 0.5).unwrap();
            Tensor::new(&[[centred(k % SIDE), centred(k / SIDE), 1.0]], &Device::Cpu)
        };
        let back = |m: Mirror, o: &mut [f32]| {
            [o[0], o[1]] = m.point([o[0], o[1]]);
        };
        let all = Mirror::first(4);
        let out = mean_over_mirrors(&bytes, &[0], all, &Device::Cpu, &forward, &back).unwrap();
        assert_eq!(out, vec![vec![centred(9), centred(5), 1.0]]);
        // Not mapped back, the mirrored positions cancel out.
        let out = mean_over_mirrors(&bytes, &[0], all, &Device::Cpu, &forward, &|_, _| {}).unwrap();
        assert_eq!(out, vec![vec![0.0, 0.0, 1.0]]);
        assert_eq!(Mirror::first(1), &[Mirror::default()]);
    }
}
