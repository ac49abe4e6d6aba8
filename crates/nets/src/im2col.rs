//! The convolutions' column gather as one candle op, with its adjoint.
//!
//! Why not `index_select`: a 3 x 3 tap of a pixel-major activation copies
//! one pixel's few channels (2 to 64 floats), and candle's generic gather
//! spends more per index than on the copy; with its zero-filled output it
//! took 30 % of a served Closing prediction, more than the matrix products
//! (perf, RESULTS.md). This op copies each tap's channels as one slice and
//! its backward adds them back the same way.

use std::sync::Arc;

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};

/// Marks a tap in the zero padding.
pub(crate) const PADDING: u32 = u32::MAX;

/// [N, pixels, channels] to [N, out pixels, taps x channels]: for each
/// output pixel its `taps` input pixels' channels in order, zero for a
/// [`PADDING`] tap.
#[derive(Debug, Clone)]
pub(crate) struct Gather {
    /// Per output pixel, `per_pixel` input pixels (or [`PADDING`]).
    pub(crate) taps: Arc<[u32]>,
    pub(crate) per_pixel: usize,
}

/// The adjoint of [`Gather`]: [N, out pixels, taps x channels] summed back
/// onto [N, `pixels`, channels].
#[derive(Debug, Clone)]
struct Scatter {
    gather: Gather,
    pixels: usize,
}

fn f32s<'a>(storage: &'a CpuStorage, layout: &Layout, op: &str) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        candle_core::bail!("{op} reads f32 tensors");
    };
    let Some((start, end)) = layout.contiguous_offsets() else {
        candle_core::bail!("{op} reads contiguous tensors");
    };
    Ok(&data[start..end])
}

impl Gather {
    fn gather<const C: usize>(&self, x: &[f32], pixels: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(x.len() / pixels * self.taps.len());
        for sample in x.chunks_exact(pixels * C) {
            for &t in self.taps.iter() {
                let tap: [f32; C] = if t == PADDING {
                    [0.0; C]
                } else {
                    let t = t as usize * C;
                    sample[t..t + C].try_into().expect("C floats")
                };
                out.extend_from_slice(&tap);
            }
        }
        out
    }

    fn gather_any(&self, x: &[f32], pixels: usize, cin: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(x.len() / pixels * self.taps.len());
        for sample in x.chunks_exact(pixels * cin) {
            for &t in self.taps.iter() {
                if t == PADDING {
                    out.extend(std::iter::repeat_n(0.0, cin));
                } else {
                    let t = t as usize * cin;
                    out.extend_from_slice(&sample[t..t + cin]);
                }
            }
        }
        out
    }
}

impl CustomOp1 for Gather {
    fn name(&self) -> &'static str {
        "im2col-gather"
    }

    fn cpu_fwd(
        &self,
        storage: &CpuStorage,
        layout: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32s(storage, layout, self.name())?;
        let (n, pixels, cin) = layout.shape().dims3()?;
        let out_pixels = self.taps.len() / self.per_pixel;
        // The channel counts the encoders use, as fixed-size copies: a
        // memcpy call per tap of 2 or 4 floats cost more than the copy
        // (perf: the gather's share of a served Closing prediction 27 %
        // with slice copies, 21 % with these).
        let out = match cin {
            2 => self.gather::<2>(x, pixels),
            4 => self.gather::<4>(x, pixels),
            8 => self.gather::<8>(x, pixels),
            16 => self.gather::<16>(x, pixels),
            32 => self.gather::<32>(x, pixels),
            64 => self.gather::<64>(x, pixels),
            _ => self.gather_any(x, pixels, cin),
        };
        let shape = Shape::from((n, out_pixels, self.per_pixel * cin));
        Ok((CpuStorage::F32(out), shape))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let scatter = Scatter {
            gather: self.clone(),
            pixels: arg.dim(1)?,
        };
        Ok(Some(grad_res.contiguous()?.apply_op1_no_bwd(&scatter)?))
    }
}

impl CustomOp1 for Scatter {
    fn name(&self) -> &'static str {
        "im2col-scatter"
    }

    fn cpu_fwd(
        &self,
        storage: &CpuStorage,
        layout: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let g = f32s(storage, layout, self.name())?;
        let (n, _, cols) = layout.shape().dims3()?;
        let cin = cols / self.gather.per_pixel;
        let mut out = vec![0.0f32; n * self.pixels * cin];
        let per_sample = self.gather.taps.len() * cin;
        for (grad, sample) in g
            .chunks_exact(per_sample)
            .zip(out.chunks_exact_mut(self.pixels * cin))
        {
            for (&t, tap) in self.gather.taps.iter().zip(grad.chunks_exact(cin)) {
                if t != PADDING {
                    let t = t as usize * cin;
                    sample[t..t + cin]
                        .iter_mut()
                        .zip(tap)
                        .for_each(|(s, g)| *s += g);
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((n, self.pixels, cin))))
    }
}
