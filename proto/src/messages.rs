//! The pipeline's messages. Field order is the wire format (postcard is
//! positional): append new fields at the end and bump `WIRE_VERSION`.

use serde::{Deserialize, Serialize};

use crate::codec::{Message, MessageKind};
use crate::ids::{CandidateId, ObjectId};
use crate::image::{BinaryMask, TwoChannelImage};
use crate::reason::ReasonCode;

/// A pipeline stage, as named in events and evidence.
#[derive(
    Serialize,
    Deserialize,
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    schemars::JsonSchema,
)]
pub enum Stage {
    /// The object source (simulator or camera); makes the candidates.
    Source,
    /// Step 1: can the open gripper reach the table around the point?
    Lowering,
    /// Step 2: what does the object do while the tips close?
    Closing,
    /// Step 3: does the object stay between the tips when lifted?
    Lifting,
    /// The recorder: decides nothing; beats so that a source that must
    /// not send before it records can tell it is there.
    Recorder,
}

impl Stage {
    /// Lower-case name used in topics, JSON and reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Stage::Source => "source",
            Stage::Recorder => "recorder",
            Stage::Lowering => "lowering",
            Stage::Closing => "closing",
            Stage::Lifting => "lifting",
        }
    }
}

/// Material preset of a plate; the density travels separately in
/// [`PhysicalParams`] so that `Custom` needs no table.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq, Eq, Hash, schemars::JsonSchema)]
pub enum Material {
    /// 7850 kg/m^3.
    Steel,
    /// 2700 kg/m^3.
    Aluminium,
    /// 1200 kg/m^3.
    Plastic,
    /// Any other material; see `density_kg_m3`.
    Custom,
}

/// The physics assumed for an object. SI units.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq, schemars::JsonSchema)]
pub struct PhysicalParams {
    /// Material preset.
    pub material: Material,
    /// Density in kg/m^3.
    pub density_kg_m3: f32,
    /// Plate thickness in m (default 0.005).
    pub thickness_m: f32,
    /// Coulomb friction coefficient object-table (default 0.3).
    pub mu_table: f32,
    /// Coulomb friction coefficient tip-object (default 0.25).
    pub mu_tip: f32,
    /// The gripper's force limit per tip, N (default
    /// [`DEFAULT_GRIP_FORCE_N`]): the cell's, not the part's, but it
    /// decides how far the tips push the part and whether their grip
    /// carries it, so it travels with the rest of the physics. Recorded
    /// JSON from before the field existed reads as the design gripper's,
    /// the only one the pipeline had; on the wire the version tells.
    #[serde(default = "default_grip_force_n")]
    pub grip_force_n: f32,
}

fn default_grip_force_n() -> f32 {
    DEFAULT_GRIP_FORCE_N
}

/// Grip force per tip of the design's gripper, N: a light pneumatic one.
pub const DEFAULT_GRIP_FORCE_N: f32 = 2.0;

impl PhysicalParams {
    /// The calibrated defaults for a material: a 5 mm plate, table
    /// friction 0.3 and tip friction 0.25 (hard, smooth jaws on machined
    /// parts; `graspline sim calibrate` shows why: at the design's first
    /// guess of 0.4 / 0.6 only ~7 % of random grasps are pushed out).
    pub fn preset(material: Material) -> Self {
        let density_kg_m3 = match material {
            Material::Steel => 7850.0,
            Material::Aluminium => 2700.0,
            Material::Plastic | Material::Custom => 1200.0,
        };
        Self {
            material,
            density_kg_m3,
            thickness_m: 0.005,
            mu_table: 0.3,
            mu_tip: 0.25,
            grip_force_n: DEFAULT_GRIP_FORCE_N,
        }
    }

    /// Why these physics cannot be simulated or fed to a network, if they
    /// cannot: a density, thickness or grip force that is not a positive
    /// number, or a friction coefficient that is negative or not a number.
    pub fn problem(&self) -> Option<String> {
        let positive = |v: f32| v.is_finite() && v > 0.0;
        let friction = |v: f32| v.is_finite() && v >= 0.0;
        if !positive(self.density_kg_m3) {
            Some(format!(
                "density {} kg/m^3 is not a positive number",
                self.density_kg_m3
            ))
        } else if !positive(self.thickness_m) {
            Some(format!(
                "thickness {} m is not a positive number",
                self.thickness_m
            ))
        } else if !positive(self.grip_force_n) {
            Some(format!(
                "grip force {} N is not a positive number",
                self.grip_force_n
            ))
        } else if !friction(self.mu_table) || !friction(self.mu_tip) {
            Some(format!(
                "friction coefficients (table {}, tip {}) must be numbers >= 0",
                self.mu_table, self.mu_tip
            ))
        } else {
            None
        }
    }
}

/// A top view of one object: what the ceiling camera sees.
///
/// Frame: pixel (u, v) has u to the right and v down; its centre lies at
/// metres `((u + 0.5) * m_per_px, (v + 0.5) * m_per_px)` from the image's
/// top-left corner.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, schemars::JsonSchema)]
pub struct ObjectImage {
    /// Id of this object in this run.
    pub object_id: ObjectId,
    /// Scale: metres per pixel (default 0.002).
    pub m_per_px: f32,
    /// Object pixels set.
    pub mask: BinaryMask,
    /// The physics assumed for the object.
    pub physics: PhysicalParams,
    /// Clearance the open tips keep from the part, m (default
    /// [`DEFAULT_CLEARANCE_M`]; see [`Candidate::clearance_m`]).
    #[serde(default)]
    pub clearance_m: f32,
    /// The gripper's tips and largest opening (default the design
    /// gripper's; see [`Candidate::tips`]).
    #[serde(default)]
    pub tips: TipGeometry,
}

/// The gripper's tips and its largest opening, which every stage must
/// know alike: Lowering searches poses of these tips, Closing and Lifting
/// read pictures with them drawn, and the twins simulate them. They ride
/// with each part, so one cell's stages on any host serve its gripper, and
/// a recording says which gripper each decision was for.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq, schemars::JsonSchema)]
pub struct TipGeometry {
    /// Tip extent along the closing axis, m (default 0.01).
    pub tip_depth_m: f32,
    /// Tip extent across the closing axis, m (default 0.02).
    pub tip_width_m: f32,
    /// Largest opening between the tips' inner faces, m (default 0.08).
    pub b_max_m: f32,
}

impl Default for TipGeometry {
    fn default() -> Self {
        Self {
            tip_depth_m: 0.01,
            tip_width_m: 0.02,
            b_max_m: 0.08,
        }
    }
}

/// Smallest tip side a gripper may have, m: a millimetre is half a
/// ceiling pixel, below what the masks resolve.
pub const MIN_TIP_M: f32 = 0.001;
/// Largest span of the open gripper (both tips' depth and b_max), and
/// largest tip width, m: what the 51-pixel ceiling patch (102 mm) around a
/// candidate shows at the ceiling scale of 2 mm/px.
pub const MAX_GRIPPER_SPAN_M: f32 = 0.102;

impl TipGeometry {
    /// Why these tips cannot be planned with, if they cannot: a side under
    /// [`MIN_TIP_M`], a side or opening that is not a number, or an open
    /// gripper wider than the ceiling patch shows ([`MAX_GRIPPER_SPAN_M`]).
    pub fn problem(&self) -> Option<String> {
        let sides = [
            ("tip depth", self.tip_depth_m),
            ("tip width", self.tip_width_m),
        ];
        for (name, v) in sides {
            if !(v.is_finite() && (MIN_TIP_M..=MAX_GRIPPER_SPAN_M).contains(&v)) {
                return Some(format!(
                    "{name} {v} m is not a number in [{MIN_TIP_M}, {MAX_GRIPPER_SPAN_M}] m"
                ));
            }
        }
        if !(self.b_max_m.is_finite() && self.b_max_m > 0.0) {
            return Some(format!("b_max {} m is not a positive number", self.b_max_m));
        }
        let span = 2.0 * self.tip_depth_m + self.b_max_m;
        (span > MAX_GRIPPER_SPAN_M + 1e-6).then(|| {
            format!(
                "the open gripper spans {:.0} mm (2 x {:.0} mm tips and b_max {:.0} mm), more \
                 than the {:.0} mm ceiling patch each candidate is decided on",
                span * 1e3,
                self.tip_depth_m * 1e3,
                self.b_max_m * 1e3,
                MAX_GRIPPER_SPAN_M * 1e3
            )
        })
    }
}

/// Clearance the open tips keep from the part's edge by default, m (one
/// pixel of the 2 mm/px ceiling mask).
pub const DEFAULT_CLEARANCE_M: f32 = 0.002;

/// The most clearance a request may ask for, m: half the design gripper's
/// b_max (more leaves no opening at all).
pub const MAX_CLEARANCE_M: f32 = 0.04;

/// Why a clearance cannot be kept, if it cannot: not a number in
/// [0, [`MAX_CLEARANCE_M`]].
pub fn clearance_problem(clearance_m: f32) -> Option<String> {
    (!(clearance_m.is_finite() && (0.0..=MAX_CLEARANCE_M).contains(&clearance_m)))
        .then(|| format!("clearance {clearance_m} m is not a number in [0, {MAX_CLEARANCE_M}] m"))
}

/// Gripper parameters of one grasp: opening width, closing-axis angle and
/// translation along that axis (the gripper centre is `p + t * u(theta)`).
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq, schemars::JsonSchema)]
pub struct GripperPose {
    /// Opening width b in m, in [0, 0.08].
    pub b_m: f32,
    /// Closing-axis angle theta in rad, in [0, pi).
    pub theta_rad: f32,
    /// Translation t along the closing axis in m, in [-0.02, 0.02].
    pub t_m: f32,
}

/// One number behind a decision ("min_overlap_px" = 3), named by the stage
/// that measured it.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, schemars::JsonSchema)]
pub struct Evidence {
    /// Stage that measured it.
    pub stage: Stage,
    /// Snake-case name, stable across versions.
    pub name: String,
    /// The value, in SI units or pixels as the name says.
    pub value: f32,
}

/// A candidate grasp as it travels from stage to stage; each stage fills in
/// what it learned and passes it on.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, schemars::JsonSchema)]
pub struct Candidate {
    /// Which candidate this is.
    pub id: CandidateId,
    /// How many candidates the object has in all (so a consumer can tell
    /// when it has seen the last terminal event of an object).
    pub of: u16,
    /// The candidate point in ceiling-camera pixels (u, v).
    pub point_px: [f32; 2],
    /// Metres per ceiling pixel of the source image.
    pub m_per_px: f32,
    /// The physics assumed for the object.
    pub physics: PhysicalParams,
    /// The ceiling-camera patch around the point (51 x 51 by default).
    pub patch: Option<BinaryMask>,
    /// Gripper parameters, once Lowering has found them.
    pub pose: Option<GripperPose>,
    /// The 2-channel gripper-camera image, once made (after lowering, or
    /// after closing when it leaves Closing).
    pub image: Option<TwoChannelImage>,
    /// Numbers each stage measured so far.
    pub evidence: Vec<Evidence>,
    /// Which instance of each stage is to take it (set by the source).
    pub route: Route,
    /// 0 the first time; the source's replays count up.
    pub attempt: u8,
    /// How many candidates of its object were sent to this stage together
    /// (by the source, or as one batch's passes by the stage before): the
    /// stage decides them as one batch once all have arrived.
    pub group: u16,
    /// The whole part as the source's mask shows it (set by the source):
    /// the gripper camera's view may cut the part, and what it cannot see
    /// still weighs on the grip.
    pub part: Option<PartExtent>,
    /// Clearance the open tips keep from the part's edge, m (from its
    /// object image). A mask places an edge only to within a pixel or so
    /// (a sharp corner further), so a stage deciding on a mask keeps it
    /// plus a margin from every part pixel's centre (Lowering: 1.5 px);
    /// the simulator keeps it from the exact outline. Recorded JSON from before the field existed reads as 0,
    /// the clearance the pipeline then kept.
    #[serde(default)]
    pub clearance_m: f32,
    /// The gripper's tips and largest opening (from its object image).
    /// Recorded JSON from before the field existed reads as the design
    /// gripper, the one the pipeline then served.
    #[serde(default)]
    pub tips: TipGeometry,
}

/// A part's area and centre of mass as its ceiling mask gives them (a
/// plate of even thickness and density): its weight and where the weight
/// acts, which decide whether a grip holds it when lifted.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq, schemars::JsonSchema)]
pub struct PartExtent {
    /// Area, m^2.
    pub area_m2: f32,
    /// Centre of mass in ceiling-camera pixels (u, v), like
    /// [`Candidate::point_px`].
    pub com_px: [f32; 2],
}

impl PartExtent {
    /// The extent of `mask`'s set pixels at `m_per_px`, or `None` for an
    /// empty mask.
    pub fn of_mask(mask: &BinaryMask, m_per_px: f32) -> Option<Self> {
        let (mut n, mut su, mut sv) = (0u64, 0f64, 0f64);
        for v in 0..mask.height() {
            for u in 0..mask.width() {
                if mask.get(u, v) {
                    n += 1;
                    su += f64::from(u);
                    sv += f64::from(v);
                }
            }
        }
        (n > 0).then(|| Self {
            area_m2: (n as f64 * f64::from(m_per_px).powi(2)) as f32,
            com_px: [(su / n as f64) as f32, (sv / n as f64) as f32],
        })
    }

    /// The centre of mass in metres from the image's top-left corner.
    pub fn com_m(&self, m_per_px: f32) -> [f32; 2] {
        [
            (self.com_px[0] + 0.5) * m_per_px,
            (self.com_px[1] + 0.5) * m_per_px,
        ]
    }
}

/// The instance ("member") of each stage a candidate is addressed to.
/// Every instance of a stage hears every candidate on the stage's topic
/// and takes only those addressed to it: load is shared with no
/// duplicates, and a swap is the source addressing a new member.
#[derive(
    Serialize, Deserialize, Debug, Clone, Copy, PartialEq, Eq, Hash, Default, schemars::JsonSchema,
)]
pub struct Route {
    /// Member id of the Lowering instance.
    pub lowering: u32,
    /// Member id of the Closing instance.
    pub closing: u32,
    /// Member id of the Lifting instance.
    pub lifting: u32,
}

impl Route {
    /// The member addressed at `stage` (`None` for the source).
    pub fn member(&self, stage: Stage) -> Option<u32> {
        match stage {
            Stage::Source | Stage::Recorder => None,
            Stage::Lowering => Some(self.lowering),
            Stage::Closing => Some(self.closing),
            Stage::Lifting => Some(self.lifting),
        }
    }
}

/// Terminal event: the candidate passed all three steps.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, schemars::JsonSchema)]
pub struct AcceptedGrasp {
    /// Which candidate.
    pub id: CandidateId,
    /// How many candidates the object has in all.
    pub of: u16,
    /// The final grasp point in ceiling pixels: the translated candidate
    /// corrected by the object motion predicted while closing.
    pub grasp_px: [f32; 2],
    /// The same point in metres (see [`ObjectImage`] for the frame).
    pub grasp_m: [f32; 2],
    /// Gripper parameters.
    pub pose: GripperPose,
    /// Every stage's numbers.
    pub evidence: Vec<Evidence>,
}

/// Terminal event: the candidate was dropped by `stage` for `reason`.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, schemars::JsonSchema)]
pub struct DropEvent {
    /// Which candidate.
    pub id: CandidateId,
    /// How many candidates the object has in all.
    pub of: u16,
    /// The stage that dropped it.
    pub stage: Stage,
    /// Why, as a stable code.
    pub reason: ReasonCode,
    /// Why, as a sentence for a person.
    pub detail: String,
    /// The numbers behind the decision.
    pub evidence: Vec<Evidence>,
}

/// What a stage says about one candidate: it goes on, it is accepted (the
/// last stage), or it is dropped. Not a wire message: each arm is sent as
/// its own message on its own topic.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// The step passed; the candidate goes on, filled in.
    Pass(Box<Candidate>),
    /// The last step passed: a terminal accepted grasp.
    Accept(AcceptedGrasp),
    /// The step failed: a terminal drop-out.
    Drop(DropEvent),
}

impl DropEvent {
    /// The drop-out of a candidate a stage refuses as malformed (no patch,
    /// no pose, wrong image size, ...): `why` says what is missing.
    pub fn invalid(c: &Candidate, stage: Stage, why: impl std::fmt::Display) -> Self {
        Self {
            id: c.id,
            of: c.of,
            stage,
            reason: ReasonCode::InvalidCandidate,
            detail: format!("{}: {why}", c.id),
            evidence: Vec::new(),
        }
    }
}

impl Verdict {
    /// [`DropEvent::invalid`] as a verdict.
    pub fn invalid(c: &Candidate, stage: Stage, why: impl std::fmt::Display) -> Self {
        Verdict::Drop(DropEvent::invalid(c, stage, why))
    }
}

impl Message for ObjectImage {
    const KIND: MessageKind = MessageKind::ObjectImage;
}
impl Message for Candidate {
    const KIND: MessageKind = MessageKind::Candidate;
}
impl Message for AcceptedGrasp {
    const KIND: MessageKind = MessageKind::AcceptedGrasp;
}
impl Message for DropEvent {
    const KIND: MessageKind = MessageKind::DropEvent;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn physics_recorded_before_the_grip_force_read_as_the_design_grippers() {
        let mut v = serde_json::to_value(PhysicalParams::preset(Material::Steel)).unwrap();
        v.as_object_mut().unwrap().remove("grip_force_n");
        let old: PhysicalParams = serde_json::from_value(v).unwrap();
        assert_eq!(old, PhysicalParams::preset(Material::Steel));
        // On the wire the field is not optional: the version says so.
        let bytes = postcard::to_allocvec(&PhysicalParams::preset(Material::Steel)).unwrap();
        let short = &bytes[..bytes.len() - 4];
        assert!(postcard::from_bytes::<PhysicalParams>(short).is_err());
    }

    #[test]
    fn a_masks_extent_is_its_area_and_pixel_centroid() {
        // A 4 x 2 block at u 3..7, v 10..12.
        let mask = BinaryMask::from_fn(16, 16, |u, v| (3..7).contains(&u) && (10..12).contains(&v))
            .unwrap();
        let e = PartExtent::of_mask(&mask, 0.002).unwrap();
        assert!((e.area_m2 - 8.0 * 4e-6).abs() < 1e-9);
        assert_eq!(e.com_px, [4.5, 10.5]);
        let m = e.com_m(0.002);
        assert!(
            (m[0] - 0.010).abs() < 1e-7 && (m[1] - 0.022).abs() < 1e-7,
            "{m:?}"
        );
        assert_eq!(
            PartExtent::of_mask(&BinaryMask::new(8, 8).unwrap(), 0.002),
            None
        );
    }
}
