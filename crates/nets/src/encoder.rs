//! The convolutional encoder both networks use, and the batching of
//! 2-channel images into its input.

use candle_core::{Device, Module, Tensor};
use candle_nn::{Linear, VarBuilder, linear};

use crate::NetError;
use crate::im2col::{Gather, PADDING};

/// Input side in pixels.
pub const SIDE: usize = 64;

/// The ceiling scale (m per pixel) the gripper views both networks read
/// are drawn from: the view's field is a fixed multiple of it, so a view
/// from another scale shows another size of the world, and the networks'
/// motions and widths (in metres) would be read at the wrong size.
pub const VIEW_M_PER_PX: f32 = 0.002;

/// The picture's term of a network's [`crate::weights::Terms`]: its
/// planes, side and field of view (`field_m` across).
pub fn picture_terms(planes: &str, field_m: f32) -> String {
    format!("picture: {planes}; {SIDE} px square over {field_m:.5} m from {VIEW_M_PER_PX} m/px")
}

/// Why a candidate seen at `m_per_px` cannot be read by the networks, if
/// it cannot (1 % either side of [`VIEW_M_PER_PX`] is the same scale).
pub fn scale_problem(m_per_px: f32) -> Option<String> {
    ((m_per_px - VIEW_M_PER_PX).abs() > 0.01 * VIEW_M_PER_PX).then(|| {
        format!(
            "candidate at {:.2} mm/px; the networks were trained on views drawn from {:.2} mm/px (resample the image: `graspline plan` does)",
            m_per_px * 1e3,
            VIEW_M_PER_PX * 1e3
        )
    })
}

/// Whether an object plane (SIDE x SIDE) has a part pixel (half covered
/// or more) on the image's border: a part the view cuts, whose mass and
/// outline the networks partly cannot see.
pub fn reaches_the_edge(object: &[u8]) -> bool {
    let last = SIDE - 1;
    (0..SIDE).any(|k| {
        [(k, 0), (k, last), (0, k), (last, k)]
            .iter()
            .any(|&(x, y)| object[y * SIDE + x] >= 128)
    })
}

/// Numbers the networks read beside the picture ([`Physics::inputs`]).
pub const PHYSICS_INPUTS: usize = 4;

/// Standard gravity, m/s^2 (the simulator's).
pub const GRAVITY_M_S2: f32 = 9.81;

/// Mass the networks read as 0, kg (its logarithm is read).
const MASS_SCALE_KG: f32 = 0.1;
/// Grip-to-weight ratios passed on, least and most: a grip under a tenth
/// of the weight holds nothing, and one 10^5 times the weight is as good
/// as infinite against the part's table friction.
const GRIP_RATIO_RANGE: (f32, f32) = (0.01, 1e5);
/// Masses passed on, kg, least and most.
const MASS_RANGE_KG: (f32, f32) = (1e-4, 10.0);
/// Area a part is taken to have where none is given, m^2 (the default
/// parts' median is about 2,000 mm^2): the presets of tests and benches.
pub const REFERENCE_AREA_M2: f32 = 0.002;

/// What decides a grasp that the camera cannot see: the part's weight per
/// area (density times thickness) and its whole area, which set how far
/// the force-limited tips push it across the table and how much their
/// grip must carry, the tip and table friction, and the grip force
/// itself. A cell whose jaws, table or gripper are not the presets'
/// closes and lifts otherwise: the density-only networks lost 0.11 of
/// Closing MCC at the design's first friction guess (RESULTS.md, "Session
/// 25"), and the friction-reading ones 0.03 at a fifth more grip force
/// ("Session 26").
///
/// The networks read it without units where physics allows
/// ([`Self::inputs`]): the grip against the weight, and the mass for the
/// inertia the tips meet at their closing speed. A 200 N gripper on a
/// 1 kg plate and a 2 N one on a 10 g chip are then the same grasp, and a
/// range of 1-200 N per tip is learned as one range of ratios.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Physics {
    /// Density times plate thickness, kg/m^2.
    pub areal_density_kg_m2: f32,
    /// Tip-part friction coefficient.
    pub mu_tip: f32,
    /// Part-table friction coefficient.
    pub mu_table: f32,
    /// Grip force limit per tip, N.
    pub grip_force_n: f32,
    /// The whole part's area, m^2, as its mask gives it (the gripper view
    /// may cut the part).
    pub area_m2: f32,
}

impl Physics {
    /// A candidate's physics, for a part of `area_m2`.
    pub fn of(p: &graspline_proto::PhysicalParams, area_m2: f32) -> Self {
        Self {
            areal_density_kg_m2: p.density_kg_m3 * p.thickness_m,
            mu_tip: p.mu_tip,
            mu_table: p.mu_table,
            grip_force_n: p.grip_force_n,
            area_m2,
        }
    }

    /// A candidate's physics, on the whole part its source measured
    /// ([`graspline_proto::Candidate::part`]), or why there is none: the
    /// networks weigh the part, and a candidate without its extent
    /// cannot be weighed.
    pub fn of_candidate(c: &graspline_proto::Candidate) -> Result<Self, String> {
        let extent = c
            .part
            .ok_or("no whole-part extent (the source sets the part's area and centre of mass)")?;
        if !(extent.area_m2.is_finite() && extent.area_m2 > 0.0) {
            return Err(format!(
                "whole-part area {} m^2 is not a part's",
                extent.area_m2
            ));
        }
        Ok(Self::of(&c.physics, extent.area_m2))
    }

    /// A material's presets ([`graspline_proto::PhysicalParams::preset`])
    /// on a part of [`REFERENCE_AREA_M2`].
    pub fn preset(material: graspline_proto::Material) -> Self {
        Self::of(
            &graspline_proto::PhysicalParams::preset(material),
            REFERENCE_AREA_M2,
        )
    }

    /// The part's mass, kg.
    pub fn mass_kg(&self) -> f32 {
        self.area_m2 * self.areal_density_kg_m2
    }

    /// The part's weight, N.
    pub fn weight_n(&self) -> f32 {
        self.mass_kg() * GRAVITY_M_S2
    }

    /// The grip force per tip over the part's weight.
    pub fn grip_ratio(&self) -> f32 {
        let w = self.weight_n();
        if w > 0.0 {
            (self.grip_force_n / w).clamp(GRIP_RATIO_RANGE.0, GRIP_RATIO_RANGE.1)
        } else {
            GRIP_RATIO_RANGE.1
        }
    }

    /// The physics as the evidence of a decision the networks made from
    /// it (`mu_tip`, `mu_table`, `areal_density_kg_m2`, `grip_force_n`,
    /// `part_weight_n`): what a person checking it must know the network
    /// assumed.
    pub fn evidence(&self, stage: graspline_proto::Stage) -> Vec<graspline_proto::Evidence> {
        [
            ("mu_tip", self.mu_tip),
            ("mu_table", self.mu_table),
            ("areal_density_kg_m2", self.areal_density_kg_m2),
            ("grip_force_n", self.grip_force_n),
            ("part_weight_n", self.weight_n()),
        ]
        .into_iter()
        .map(|(name, value)| graspline_proto::Evidence {
            stage,
            name: name.into(),
            value,
        })
        .collect()
    }

    /// In words, for a drop-out's detail.
    pub fn describe(&self) -> String {
        format!(
            "tip friction {:.2}, table friction {:.2}, {:.1} kg/m^2, {:.0} g part, {:.1} N grip",
            self.mu_tip,
            self.mu_table,
            self.areal_density_kg_m2,
            self.mass_kg() * 1e3,
            self.grip_force_n
        )
    }

    /// How [`Self::inputs`] reads the physics, for a network's
    /// [`crate::weights::Terms`].
    pub fn terms() -> String {
        format!(
            "physics: mu_tip, mu_table, ln(grip per tip / weight) / 5 ({}-{}), \
             ln(mass / {MASS_SCALE_KG} kg) / 3 ({}-{} kg), weight from the whole part's area",
            GRIP_RATIO_RANGE.0, GRIP_RATIO_RANGE.1, MASS_RANGE_KG.0, MASS_RANGE_KG.1
        )
    }

    /// The networks' input, each of order one and without units: the
    /// friction, the grip against the weight, and the mass.
    pub fn inputs(&self) -> [f32; PHYSICS_INPUTS] {
        let mass = self.mass_kg().clamp(MASS_RANGE_KG.0, MASS_RANGE_KG.1);
        [
            self.mu_tip,
            self.mu_table,
            self.grip_ratio().ln() / 5.0,
            (mass / MASS_SCALE_KG).ln() / 3.0,
        ]
    }

    /// Each sample's physics from a set's `density`, `thickness`,
    /// `mu_tip`, `mu_table` and `part_area` tensors; a set made before
    /// they were all written is refused with the command that remakes it.
    /// The grip force comes from its `grip_force` tensor, or for a set
    /// made before that was written, from the one force its manifest
    /// records.
    pub fn of_split(
        split: &crate::data::Split,
        dir: &std::path::Path,
        network: &str,
    ) -> Result<Vec<Self>, NetError> {
        let column = |name: &str| -> Result<Vec<f32>, NetError> {
            if !split.tensors.iter().any(|c| c.name == name) {
                return Err(NetError::Input(format!(
                    "{}: the set has no {name:?}, which the {network} network reads; \
                     remake it with `graspline sim dataset --out {}`",
                    dir.display(),
                    dir.display()
                )));
            }
            Ok(split.f32s(name)?.0)
        };
        let (density, thickness) = (column("density")?, column("thickness")?);
        let (mu_tip, mu_table) = (column("mu_tip")?, column("mu_table")?);
        let area = column("part_area")?;
        let grip_force = if split.tensors.iter().any(|c| c.name == "grip_force") {
            split.f32s("grip_force")?.0
        } else {
            vec![manifest_grip_force(dir)?; split.len]
        };
        Ok((0..split.len)
            .map(|i| Self {
                areal_density_kg_m2: density[i] * thickness[i],
                mu_tip: mu_tip[i],
                mu_table: mu_table[i],
                grip_force_n: grip_force[i],
                area_m2: area[i],
            })
            .collect())
    }
}

/// The grip force every sample of a set made before sets wrote a
/// `grip_force` tensor was simulated with: its manifest's
/// `spec.gripper.force_n`.
fn manifest_grip_force(dir: &std::path::Path) -> Result<f32, NetError> {
    let path = dir.join("manifest.json");
    let err = |reason: String| NetError::File {
        path: path.display().to_string(),
        reason,
    };
    let text = std::fs::read_to_string(&path).map_err(|e| {
        err(format!(
            "{e}; a set without a `grip_force` tensor takes its force from its manifest"
        ))
    })?;
    let manifest: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| err(format!("not JSON: {e}")))?;
    manifest["spec"]["gripper"]["force_n"]
        .as_f64()
        .map(|f| f as f32)
        .ok_or_else(|| {
            err("records no spec.gripper.force_n, and the set has no `grip_force` tensor".into())
        })
}

/// Four stride-2 convolutions (w, 2w, 4w, 4w channels; 64 -> 4 px), ReLU,
/// flattened channel-major like candle's NCHW. Variables `c1`..`c4`, each
/// a `weight` [out, in, k, k] and a `bias` [out], as `candle_nn::conv2d`
/// names and shapes them.
///
/// The convolutions are a gather ([`crate::im2col`]) and one matrix product
/// each, activations kept pixel-major ([N, pixels, channels]), rather than
/// candle's `conv2d`: candle 0.11 differentiates its conv2d with direct
/// convolution loops (the kernel gradient as a convolution whose kernel is
/// the whole output gradient), which took most of a training step
/// (perf, RESULTS.md). Here both gradients are matrix products and the
/// gather's gradient is a scatter-add, and the first layer's input, a
/// constant, gets none. Same function, same weights files.
#[derive(Debug, Clone)]
pub struct Encoder {
    convs: Vec<Conv>,
}

/// One stride-2 convolution on a square, pixel-major input.
#[derive(Debug, Clone)]
struct Conv {
    weight: Tensor,
    bias: Tensor,
    /// The weight laid out as the matrix product reads it, where it no
    /// longer changes ([`Encoder::frozen`]).
    columns: Option<Tensor>,
    /// For each output pixel and kernel tap, the input pixel it reads.
    gather: Gather,
}

impl Conv {
    fn new(
        vb: VarBuilder<'_>,
        side: usize,
        (cin, cout): (usize, usize),
        kernel: usize,
        padding: usize,
    ) -> candle_core::Result<Self> {
        let init = candle_nn::init::DEFAULT_KAIMING_NORMAL;
        let weight = vb.get_with_hints((cout, cin, kernel, kernel), "weight", init)?;
        let bias = vb.get_with_hints(cout, "bias", candle_nn::Init::Const(0.0))?;
        let out_side = side / 2;
        let mut taps = Vec::with_capacity(out_side * out_side * kernel * kernel);
        for oy in 0..out_side {
            for ox in 0..out_side {
                for ky in 0..kernel {
                    for kx in 0..kernel {
                        let y = (2 * oy + ky).checked_sub(padding).filter(|&y| y < side);
                        let x = (2 * ox + kx).checked_sub(padding).filter(|&x| x < side);
                        taps.push(match (y, x) {
                            (Some(y), Some(x)) => (y * side + x) as u32,
                            _ => PADDING,
                        });
                    }
                }
            }
        }
        Ok(Self {
            weight,
            bias,
            columns: None,
            gather: Gather {
                taps: taps.into(),
                per_pixel: kernel * kernel,
            },
        })
    }

    /// [N, pixels, in] to [N, pixels / 4, out].
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (n, _, cin) = x.dims3()?;
        let (cout, _, k, _) = self.weight.dims4()?;
        let out_pixels = self.gather.taps.len() / self.gather.per_pixel;
        // Columns ordered (ky, kx, channel), the weight permuted to match.
        let cols = x
            .contiguous()?
            .apply_op1(self.gather.clone())?
            .reshape((n * out_pixels, k * k * cin))?;
        let w = match &self.columns {
            Some(w) => w.clone(),
            None => self.columns_weight()?,
        };
        cols.matmul(&w.t()?)?
            .broadcast_add(&self.bias)?
            .reshape((n, out_pixels, cout))
    }

    /// [out, in, k, k] to [out, (ky, kx, in)], the columns' order.
    fn columns_weight(&self) -> candle_core::Result<Tensor> {
        let (cout, cin, k, _) = self.weight.dims4()?;
        self.weight
            .permute((0, 2, 3, 1))?
            .reshape((cout, k * k * cin))
    }
}

impl Encoder {
    /// A copy whose convolutions keep their weights in the matrix
    /// product's layout instead of permuting them on every pass (that
    /// strided copy took 4 % of a served Closing prediction, perf): for
    /// serving, whose weights do not change. It does not follow later
    /// changes to the variables, so training uses the encoder itself.
    pub fn frozen(&self) -> candle_core::Result<Self> {
        let convs = self
            .convs
            .iter()
            .map(|c| {
                Ok(Conv {
                    columns: Some(c.columns_weight()?.contiguous()?.detach()),
                    ..c.clone()
                })
            })
            .collect::<candle_core::Result<_>>()?;
        Ok(Self { convs })
    }

    /// `width` channels in the first layer, reading `inputs` planes.
    pub fn new(vb: &VarBuilder<'_>, width: usize, inputs: usize) -> candle_core::Result<Self> {
        let w = width;
        Ok(Self {
            convs: vec![
                Conv::new(vb.pp("c1"), SIDE, (inputs, w), 5, 2)?,
                Conv::new(vb.pp("c2"), SIDE / 2, (w, 2 * w), 3, 1)?,
                Conv::new(vb.pp("c3"), SIDE / 4, (2 * w, 4 * w), 3, 1)?,
                Conv::new(vb.pp("c4"), SIDE / 8, (4 * w, 4 * w), 3, 1)?,
            ],
        })
    }

    /// Features per sample.
    pub fn features(width: usize) -> usize {
        4 * width * (SIDE / 16) * (SIDE / 16)
    }

    /// Multiply-adds for one sample of `inputs` planes.
    pub fn multiply_adds(width: usize, inputs: usize) -> usize {
        let w = width;
        // (output side, out channels, in channels x kernel area) per layer.
        [
            (SIDE / 2, w, inputs * 25),
            (SIDE / 4, 2 * w, w * 9),
            (SIDE / 8, 4 * w, 2 * w * 9),
            (SIDE / 16, 4 * w, 4 * w * 9),
        ]
        .iter()
        .map(|&(s, o, k)| s * s * o * k)
        .sum()
    }

    /// [N, inputs, 64, 64] in [0, 1] to [N, features].
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (n, c, h, w) = x.dims4()?;
        let mut h = x.reshape((n, c, h * w))?.transpose(1, 2)?.contiguous()?;
        for conv in &self.convs {
            h = conv.forward(&h)?.relu()?;
        }
        // Channel-major, as candle's conv2d output flattens.
        h.transpose(1, 2)?.flatten_from(1)
    }
}

/// The shape all three networks share: the [`Encoder`], the part's
/// [`Physics`] beside its features, one or more
/// hidden ReLU layers and a linear head. Variables: the encoder's
/// `c1`..`c4`, then `fc`, `fc2`.. (the further hidden layers) and `head`.
#[derive(Debug, Clone)]
pub struct PhysicsNet {
    encoder: Encoder,
    hidden: Linear,
    /// The hidden layers after the first, `hidden` units each.
    deeper: Vec<Linear>,
    head: Linear,
}

/// What a [`PhysicsNet`] reads and gives: input planes, hidden units,
/// outputs.
#[derive(Debug, Clone, Copy)]
pub struct PhysicsNetShape {
    /// Planes of the input image.
    pub inputs: usize,
    /// Units of each hidden layer.
    pub hidden: usize,
    /// Hidden layers (one or more; 0 counts as one).
    pub layers: usize,
    /// Numbers out.
    pub outputs: usize,
    /// Numbers beside the picture: [`PHYSICS_INPUTS`], and for the
    /// Lifting network the whole part's too.
    pub scalars: usize,
}

impl PhysicsNet {
    /// Builds (or loads) the network of `width` first-layer channels.
    pub fn new(
        vb: &VarBuilder<'_>,
        width: usize,
        shape: PhysicsNetShape,
    ) -> candle_core::Result<Self> {
        Ok(Self {
            encoder: Encoder::new(vb, width, shape.inputs)?,
            hidden: linear(
                Encoder::features(width) + shape.scalars,
                shape.hidden,
                vb.pp("fc"),
            )?,
            deeper: (2..=shape.layers)
                .map(|k| linear(shape.hidden, shape.hidden, vb.pp(format!("fc{k}"))))
                .collect::<candle_core::Result<_>>()?,
            head: linear(shape.hidden, shape.outputs, vb.pp("head"))?,
        })
    }

    /// A copy for serving: [`Encoder::frozen`].
    pub fn frozen(&self) -> candle_core::Result<Self> {
        Ok(Self {
            encoder: self.encoder.frozen()?,
            ..self.clone()
        })
    }

    /// Multiply-adds of one forward pass for one sample.
    pub fn multiply_adds(width: usize, shape: PhysicsNetShape) -> usize {
        Encoder::multiply_adds(width, shape.inputs)
            + (Encoder::features(width) + shape.scalars) * shape.hidden
            + shape.layers.saturating_sub(1) * shape.hidden * shape.hidden
            + shape.hidden * shape.outputs
    }

    /// Planes [N, inputs, 64, 64] in [0, 1] and the numbers beside them
    /// [N, scalars] (the [`Physics::inputs`] first, [`physics_at`]) to
    /// [N, outputs].
    pub fn forward(&self, x: &Tensor, physics: &Tensor) -> candle_core::Result<Tensor> {
        let h = self.encoder.forward(x)?;
        let h = Tensor::cat(&[&h, physics], 1)?;
        let mut h = self.hidden.forward(&h)?.relu()?;
        for layer in &self.deeper {
            h = layer.forward(&h)?.relu()?;
        }
        self.head.forward(&h)
    }
}

/// Most samples a served prediction runs through a network at once; a
/// longer batch is cut into pieces ([`served_pieces`]). Thirty
/// candidates' activations do not stay in a core's cache (the first
/// layer's gathered columns alone are 6 MB a view), six do: the served
/// Closing model took 0.85x the time on a batch of 30 in pieces of 6
/// against one piece (4: 0.90x, 8: 0.89x; criterion, RESULTS.md "Session
/// 22"). Each sample is computed on its own either way.
pub const SERVED_PIECE: usize = 6;

/// `items` in the fewest pieces of at most [`SERVED_PIECE`], as even as
/// can be: a stage's chunk of 8 runs as 4 + 4, not 6 + 2 (pieces of two
/// took 1.3x the time per sample of pieces of five, measured as above).
pub fn served_pieces<T>(items: &[T]) -> impl Iterator<Item = &[T]> {
    let (n, pieces) = (items.len(), items.len().div_ceil(SERVED_PIECE));
    (0..pieces).map(move |k| &items[k * n / pieces..(k + 1) * n / pieces])
}

/// Samples `idx` of packed U8 images (N x 2 x 64 x 64) as an input tensor
/// in [0, 1].
pub fn batch(bytes: &[u8], idx: &[usize], device: &Device) -> candle_core::Result<Tensor> {
    let per = 2 * SIDE * SIDE;
    let data: Vec<f32> = idx
        .iter()
        .flat_map(|&i| {
            bytes[i * per..(i + 1) * per]
                .iter()
                .map(|&b| b as f32 / 255.0)
        })
        .collect();
    Tensor::from_vec(data, (idx.len(), 2, SIDE, SIDE), device)
}

/// Packs images for [`batch`], refusing any that is not 64 x 64.
pub fn pack(
    images: &[&graspline_proto::TwoChannelImage],
    network: &str,
) -> Result<Vec<u8>, NetError> {
    let mut bytes = Vec::with_capacity(images.len() * 2 * SIDE * SIDE);
    for (k, im) in images.iter().enumerate() {
        if im.width() as usize != SIDE || im.height() as usize != SIDE {
            return Err(NetError::Input(format!(
                "image {k} is {} x {} px, the {network} network reads {SIDE} x {SIDE}",
                im.width(),
                im.height()
            )));
        }
        bytes.extend_from_slice(im.as_bytes());
    }
    Ok(bytes)
}

/// The physics of samples `idx` (indexed like the `images` they go
/// with) as the networks' [N, PHYSICS_INPUTS] input, refusing a list
/// that misses any of them.
pub fn physics_at(
    physics: &[Physics],
    idx: &[usize],
    images: usize,
    device: &Device,
) -> Result<Tensor, NetError> {
    let d = idx
        .iter()
        .map(|&i| physics.get(i).map(Physics::inputs))
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| {
            NetError::Input(format!(
                "physics for {} of the {images} images",
                physics.len()
            ))
        })?;
    Ok(Tensor::from_vec(
        d.concat(),
        (idx.len(), PHYSICS_INPUTS),
        device,
    )?)
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Module};
    use candle_nn::{Conv2dConfig, VarMap, conv2d};

    use super::*;

    #[test]
    fn a_part_on_any_border_pixel_reaches_past_the_edge() {
        let mut object = vec![0u8; SIDE * SIDE];
        object[(SIDE / 2) * SIDE + SIDE / 2] = 255;
        assert!(!reaches_the_edge(&object));
        for at in [3, SIDE * (SIDE - 1) + 5, 7 * SIDE, 9 * SIDE + SIDE - 1] {
            let mut edge = object.clone();
            edge[at] = 200;
            assert!(reaches_the_edge(&edge), "pixel {at}");
            edge[at] = 100;
            assert!(!reaches_the_edge(&edge), "pixel {at} under half covered");
        }
    }

    /// candle's own conv2d on the same variables: the function the
    /// gather-and-matmul encoder must compute, and whose weights files it
    /// must read.
    fn reference(vb: &VarBuilder<'_>, width: usize, x: &Tensor) -> candle_core::Result<Tensor> {
        let w = width;
        let cfg = |padding| Conv2dConfig {
            padding,
            stride: 2,
            ..Conv2dConfig::default()
        };
        let convs = [
            conv2d(2, w, 5, cfg(2), vb.pp("c1"))?,
            conv2d(w, 2 * w, 3, cfg(1), vb.pp("c2"))?,
            conv2d(2 * w, 4 * w, 3, cfg(1), vb.pp("c3"))?,
            conv2d(4 * w, 4 * w, 3, cfg(1), vb.pp("c4"))?,
        ];
        let mut h = x.clone();
        for c in &convs {
            h = c.forward(&h)?.relu()?;
        }
        h.flatten_from(1)
    }

    /// Values in [0, 1) that look random but are the same on every run
    /// (candle's CPU generator cannot be seeded).
    fn scatter<S: Into<candle_core::Shape>>(shape: S, salt: u64) -> Tensor {
        let shape = shape.into();
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(salt);
        let v: Vec<f32> = (0..shape.elem_count())
            .map(|_| rand::Rng::random::<f32>(&mut rng))
            .collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar()
            .unwrap()
    }

    #[test]
    fn serves_a_batch_in_even_pieces_of_at_most_six() {
        let sizes = |n: usize| -> Vec<usize> {
            let items: Vec<usize> = (0..n).collect();
            let pieces: Vec<&[usize]> = served_pieces(&items).collect();
            assert_eq!(pieces.concat(), items, "every item once, in order");
            pieces.iter().map(|p| p.len()).collect()
        };
        assert_eq!(sizes(0), Vec::<usize>::new());
        assert_eq!(sizes(1), [1]);
        assert_eq!(sizes(6), [6]);
        assert_eq!(sizes(7), [3, 4]);
        assert_eq!(sizes(8), [4, 4]);
        assert_eq!(sizes(30), [6; 5]);
        assert_eq!(sizes(31), [5, 5, 5, 5, 5, 6]);
    }

    #[test]
    fn computes_candles_conv2d_and_its_gradients() {
        let device = Device::Cpu;
        let vars = VarMap::new();
        let vb = VarBuilder::from_varmap(&vars, DType::F32, &device);
        let encoder = Encoder::new(&vb, 4, 2).unwrap();
        crate::weights::seeded_init(&vars, 3).unwrap();
        // Non-zero biases, so that a bias added in the wrong place shows.
        for (name, var) in vars.data().lock().unwrap().iter() {
            if name.ends_with("bias") {
                let n = var.elem_count();
                let b: Vec<f32> = (0..n).map(|k| 0.05 * (k as f32 - 1.5)).collect();
                var.set(&Tensor::from_vec(b, n, &device).unwrap()).unwrap();
            }
        }
        let x = scatter((3, 2, SIDE, SIDE), 1);
        let ours = encoder.forward(&x).unwrap();
        let theirs = reference(&vb, 4, &x).unwrap();
        assert_eq!(ours.dims(), [3, Encoder::features(4)]);
        let scale: f32 = theirs
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!(
            scale > 0.1,
            "the reference output is not all zero ({scale})"
        );
        assert!(max_abs_diff(&ours, &theirs) < 1e-4 * scale);

        // A loss that weighs each feature differently, so a permuted
        // feature order cannot hide.
        let weights = scatter(ours.dims(), 2);
        let g_ours = (ours * &weights)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let g_theirs = (theirs * &weights)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        for var in vars.all_vars() {
            let a = g_ours.get(&var).expect("every variable gets a gradient");
            let b = g_theirs.get(&var).unwrap();
            let scale: f32 = b.abs().unwrap().max_all().unwrap().to_scalar().unwrap();
            assert!(
                max_abs_diff(a, b) <= 1e-4 * scale.max(1e-3),
                "{:?}",
                var.dims()
            );
        }
    }

    /// A split of two samples with the physics columns, plus those named.
    fn physics_split(extra: &[(&str, [f32; 2])]) -> crate::data::Split {
        let column = |name: &str, v: [f32; 2]| crate::data::Column {
            name: name.into(),
            dtype: safetensors::Dtype::F32,
            shape: vec![],
            data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        };
        let mut tensors = vec![
            column("density", [7850.0, 1200.0]),
            column("thickness", [0.005, 0.01]),
            column("mu_tip", [0.25, 0.5]),
            column("mu_table", [0.3, 0.2]),
            column("part_area", [0.002, 0.004]),
        ];
        tensors.extend(extra.iter().map(|&(n, v)| column(n, v)));
        tensors.sort_by(|a, b| a.name.cmp(&b.name));
        crate::data::Split { len: 2, tensors }
    }

    #[test]
    fn reads_the_grip_force_per_sample_or_from_an_older_sets_manifest() {
        let dir = tempfile::tempdir().unwrap();
        let with = Physics::of_split(
            &physics_split(&[("grip_force", [1.5, 3.5])]),
            dir.path(),
            "Closing",
        )
        .unwrap();
        assert_eq!(
            with.iter().map(|p| p.grip_force_n).collect::<Vec<_>>(),
            [1.5, 3.5]
        );
        assert_eq!(with[1].areal_density_kg_m2, 12.0);
        assert_eq!(with[1].area_m2, 0.004);
        // 4,000 mm^2 at 12 kg/m^2 is 48 g, 0.47 N: a grip of 7.4 weights.
        let grip = 3.5 / (0.004 * 12.0 * GRAVITY_M_S2);
        assert!((with[1].inputs()[2] - grip.ln() / 5.0).abs() < 1e-5);
        assert!((with[1].inputs()[3] - (0.048f32 / 0.1).ln() / 3.0).abs() < 1e-5);

        // A set made before sets wrote the force: its manifest's, and a
        // clear error where the manifest is gone.
        let older = physics_split(&[]);
        let err = Physics::of_split(&older, dir.path(), "Closing").unwrap_err();
        assert!(err.to_string().contains("manifest.json"), "{err}");
        std::fs::write(
            dir.path().join("manifest.json"),
            r#"{"spec": {"gripper": {"force_n": 2.4}}}"#,
        )
        .unwrap();
        let old = Physics::of_split(&older, dir.path(), "Closing").unwrap();
        assert!(old.iter().all(|p| p.grip_force_n == 2.4));
    }
}
