//! `graspline plan part.png [more.png ...]`: object images through the
//! running pipeline one after another (a local one is started if none
//! runs), every candidate's outcome as a table, a JSON for the robot
//! program and an overlay per image.
//!
//! The JSON (stable; `"format": "graspline-plan/1"`):
//! - `image`: `{"width", "height"}` of the input image in pixels, and
//!   `m_per_px`: its scale;
//! - `part_pixels`: which of its pixels were read as the part ("white" |
//!   "black", or "opaque" | "transparent" for an image with a transparent
//!   background; what `--part auto` decided);
//! - `holes_filled`: how many holes `--fill-holes` filled (0 otherwise:
//!   a part with holes is refused without it);
//! - `threshold`: the grey level `--threshold` split the image at (null
//!   without it);
//! - `frame`: pixel (u, v) has u right and v down, pixel centres at
//!   integers; metres are `((u + 0.5) * m_per_px, (v + 0.5) * m_per_px)`
//!   from the image's top-left corner; angles are radians from +u towards
//!   +v;
//! - `physics`: material, density, thickness and friction assumed;
//! - `gripper`: tip depth and width and the largest opening, m, the grip
//!   force per tip, N, and `clearance_m`: what the open tips keep from
//!   the part's edge (`--clearance-mm`; Lowering keeps it plus 1.5 px
//!   from every part pixel's centre of the 2 mm mask, its evidence
//!   `mask_clearance_m`; `clearance_kept_m` is what the pose kept from
//!   the edge at worst);
//! - `candidates`: one entry per candidate: `id`, `px` [u, v], `m` [x, y],
//!   `theta`, `b`, `t` (null when Lowering found no pose), `outcome`
//!   ("accepted" | "dropped"), `stage` (null | "lowering" | "closing" |
//!   "lifting"), `reason` (null | reason code), `detail`, `evidence`
//!   (`{name: value}` of every stage's numbers) and, when accepted,
//!   `grasp_px` and `grasp_m`: the final grasp point.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use graspline_bus::{Bus, BusArgs, BusConfig, Publisher, Subscriber, Transport};
use graspline_camera::CeilingCamera;
use graspline_geometry::ShapeError;
use graspline_geometry::math::{Isometry, Real, Vector};
use graspline_geometry::{GripperGeometry, Polygon};

use crate::gripper::GripperFile;
use graspline_pipeline::StopFlag;
use graspline_proto::{
    Candidate, CandidateId, Evidence, GripperPose, Material, ObjectDone, ObjectId, ObjectImage,
    Outcome, PhysicalParams, Stage, Terminal, topics,
};
use graspline_recorder::overlay::{Mark, Window, background, draw_marks};
use graspline_sim::load::{self, LoadError, MaskReading, PartColour, PartPixels, Threshold};
use serde_json::json;

use crate::launchfile::LaunchFile;
use crate::stages::Role;
use crate::supervisor::{Supervisor, SupervisorOptions};

/// The scale the pipeline works at (the Lowering model's training scale).
pub const PIPELINE_M_PER_PX: Real = 0.002;

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum MaterialArg {
    Steel,
    Aluminium,
    Plastic,
}

impl MaterialArg {
    pub fn material(self) -> Material {
        match self {
            MaterialArg::Steel => Material::Steel,
            MaterialArg::Aluminium => Material::Aluminium,
            MaterialArg::Plastic => Material::Plastic,
        }
    }
}

/// Which pixels of the mask are the part (`--part`).
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum PartColourArg {
    /// White on black, or black on white with white all round the border
    /// (where both colours touch the border, white, with a warning).
    Auto,
    /// The white (or opaque) pixels.
    White,
    /// The black (or transparent) pixels: a dark part that reaches the
    /// edge of a light sheet.
    Black,
}

impl From<PartColourArg> for PartColour {
    fn from(arg: PartColourArg) -> Self {
        match arg {
            PartColourArg::Auto => PartColour::Auto,
            PartColourArg::White => PartColour::White,
            PartColourArg::Black => PartColour::Black,
        }
    }
}

#[derive(clap::Args)]
pub struct PlanArgs {
    /// Top-view mask of the part (PNG, TIFF, BMP or PNM, any size; part white on black, it
    /// may touch the edge; black on white with white all round; or opaque
    /// on transparent; --part black for a dark part that reaches the edge
    /// of a light sheet; a label image of 0 and 1 reads its 1s; a soft,
    /// anti-aliased edge is read at mid-grey;
    /// specks under 1 % of the part are ignored). Several are planned one
    /// after another through one pipeline.
    #[arg(required = true, value_name = "IMAGE")]
    pub images: Vec<PathBuf>,
    /// Scale of the image, millimetres per pixel.
    #[arg(long, default_value_t = 2.0)]
    pub mm_per_px: f32,
    /// Which pixels are the part.
    #[arg(long, value_enum, default_value = "auto")]
    pub part: PartColourArg,
    /// Material of the part.
    #[arg(long, value_enum, default_value = "steel")]
    pub material: MaterialArg,
    /// Density of a part of another material, kg/m^3 (replaces
    /// --material's; the Closing and Lifting networks read the weight per
    /// area, density times thickness, and outside the 6-39 kg/m^2 they
    /// learned a warning says so).
    #[arg(long)]
    pub density: Option<f32>,
    /// Plate thickness, mm (the networks read the weight per area,
    /// density times thickness).
    #[arg(long, default_value_t = 5.0)]
    pub thickness_mm: f32,
    /// Tip-part friction coefficient of the cell's jaws (default: the
    /// material preset's, 0.25; the networks learned 0.15-0.75).
    #[arg(long)]
    pub mu_tip: Option<f32>,
    /// Part-table friction coefficient (default: the material preset's,
    /// 0.3; the networks learned 0.15-0.6).
    #[arg(long)]
    pub mu_table: Option<f32>,
    /// Grip force per tip of the cell's gripper, N (default the gripper
    /// file's, else 2; the networks learned 1-200).
    #[arg(long)]
    pub grip_force_n: Option<f32>,
    /// Clearance the open tips keep from the part's edge, mm (0 to 40;
    /// default the gripper file's, else 2): a 2 mm mask places an edge
    /// only to within a pixel or so, so Lowering keeps this plus 1.5 px
    /// (3 mm) from every part pixel's centre.
    #[arg(long)]
    pub clearance_mm: Option<f32>,
    /// The cell's gripper file (TOML: tip_depth_mm, tip_width_mm,
    /// b_max_mm, grip_force_n, closing_speed_mm_s, mu_tip, clearance_mm;
    /// each left out is the design gripper's): the flags above override
    /// what it gives.
    #[arg(long, value_name = "FILE")]
    pub gripper: Option<PathBuf>,
    /// Plan a part with holes as a solid plate of its outline (heavier
    /// than the part, no tip put into a hole; the models know plates
    /// without holes only). Without it such a part is refused.
    #[arg(long)]
    pub fill_holes: bool,
    /// Split a grey or colour picture into part and background at this
    /// grey level first (0-254: brighter pixels are white), or at the
    /// level its histogram suggests (`otsu`); without it an image that is
    /// not black and white is refused.
    #[arg(long, value_name = "LEVEL|otsu")]
    pub threshold: Option<Threshold>,
    /// Plan with this Lowering implementation (learned, learned-nsga2,
    /// learned-nsga3, exact, sim) in a local pipeline of its own, whatever
    /// runs on the bus: to see which step a learned stage gets wrong,
    /// plan once as it is and once with that stage `sim`, the simulator's
    /// truth.
    #[arg(long, value_name = "IMPL")]
    pub lowering: Option<String>,
    /// Plan with this Closing implementation (learned, sim) in a local
    /// pipeline of its own (see --lowering).
    #[arg(long, value_name = "IMPL")]
    pub closing: Option<String>,
    /// Plan with this Lifting implementation (learned, sim) in a local
    /// pipeline of its own (see --lowering).
    #[arg(long, value_name = "IMPL")]
    pub lifting: Option<String>,
    /// Write the JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write the overlay picture here (the outline as read, 800 px, each
    /// candidate labelled with its id and coloured by its outcome).
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Write each image's JSON and overlay into this folder, as
    /// `<name>.json` and `<name>.png` (for several images).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// How long to wait for the result, s.
    #[arg(long, default_value_t = 300, value_parser = crate::stages::timeout_s)]
    pub timeout: u64,
    #[command(flatten)]
    pub bus: BusArgs,
}

/// The object as the pipeline sees it, and how to map back to the input.
pub struct Prepared {
    /// The object image at the pipeline's scale.
    pub object: ObjectImage,
    /// Input image size, px.
    pub input_size: (u32, u32),
    /// Input scale, m per px.
    pub input_m_per_px: Real,
    /// Which of the input's pixels were read as the part.
    pub part_pixels: PartPixels,
    /// Holes filled (`--fill-holes`): the part was planned as a solid
    /// plate of its outline.
    pub holes_filled: usize,
    /// The grey level `--threshold` split the image at.
    pub threshold: Option<u8>,
    /// The part's outline as read, in the input's metres.
    pub outline: Polygon,
    /// Pipeline metres minus input metres.
    pub offset_m: Vector,
}

impl Prepared {
    /// Pipeline pixels to input pixels.
    pub fn to_input_px(&self, p: [Real; 2]) -> [Real; 2] {
        let m = self.to_input_m(p);
        [
            m[0] / self.input_m_per_px - 0.5,
            m[1] / self.input_m_per_px - 0.5,
        ]
    }

    /// Pipeline pixels to input metres.
    pub fn to_input_m(&self, p: [Real; 2]) -> [Real; 2] {
        let s = PIPELINE_M_PER_PX;
        [
            (p[0] + 0.5) * s - self.offset_m.x,
            (p[1] + 0.5) * s - self.offset_m.y,
        ]
    }
}

/// Loads a part image at any size and scale and redraws it at the
/// pipeline's 2 mm per pixel, with room around it for the gripper.
pub fn prepare(
    path: &Path,
    mm_per_px: f32,
    reading: MaskReading,
    physics: PhysicalParams,
    gripper: &GripperFile,
    id: ObjectId,
) -> anyhow::Result<Prepared> {
    if let Some(why) = physics.problem() {
        anyhow::bail!("{}: part physics: {why}", path.display());
    }
    // What the CLI can add to the loader's words: the flag that answers.
    let hint = |e: LoadError| match e {
        LoadError::Shape {
            error: ShapeError::Holed(_),
            ..
        } => anyhow::anyhow!("{e} (`--fill-holes` plans it as a solid plate of its outline)"),
        LoadError::OutOfScale { .. } => anyhow::anyhow!("{e} (give it with --mm-per-px)"),
        LoadError::NotBinary { .. } => anyhow::anyhow!(
            "{e} (`--threshold otsu`, or a grey level 0-254, splits it into black and white)"
        ),
        e => e.into(),
    };
    let read = load::read_part(path, mm_per_px, physics.material, reading).map_err(hint)?;
    let mut part = read.part;
    part.physics = physics;
    let (lo, hi) = part.polygon.bounds();
    // A 51 px patch and the open gripper around any point of the part.
    let margin_px = 40.0;
    let extent = (hi - lo).max() / PIPELINE_M_PER_PX + 2.0 * margin_px;
    let side = (extent.ceil() as u32).max(128);
    let camera = CeilingCamera {
        size_px: side,
        m_per_px: PIPELINE_M_PER_PX,
    };
    let centre = (lo.coords + hi.coords) / 2.0;
    let offset = Vector::repeat(side as Real * PIPELINE_M_PER_PX / 2.0) - centre;
    let mask = camera
        .render(&part.polygon, &Isometry::translation(offset.x, offset.y))
        .with_context(|| format!("{}: redrawing at 2 mm/px", path.display()))?;
    let object = ObjectImage {
        object_id: id,
        m_per_px: PIPELINE_M_PER_PX,
        mask,
        physics,
        clearance_m: gripper.clearance_m(),
        tips: gripper.tips(),
    };
    Ok(Prepared {
        object,
        input_size: read.size_px,
        input_m_per_px: mm_per_px / 1000.0,
        part_pixels: read.pixels,
        holes_filled: read.holes_filled,
        threshold: read.threshold,
        outline: part.polygon,
        offset_m: offset,
    })
}

/// One candidate's outcome.
#[derive(Debug, Clone)]
pub struct Row {
    /// Candidate index.
    pub index: u16,
    /// Its point, pipeline pixels.
    pub point_px: [Real; 2],
    /// What happened.
    pub outcome: Outcome,
}

/// A client of the running pipeline: sends object images to the source
/// and collects each candidate's terminal record. Its ports are made once
/// (creating iceoryx2 ports costs milliseconds) and reused per object.
pub struct PlanClient {
    terminals: Subscriber<Terminal>,
    done: Subscriber<ObjectDone>,
    sent: Subscriber<Candidate>,
    requests: Publisher<ObjectImage>,
}

impl PlanClient {
    /// Joins the pipeline on `bus`.
    pub fn new(bus: &Bus) -> anyhow::Result<Self> {
        Ok(Self {
            terminals: bus.subscriber(topics::TERMINAL)?,
            done: bus.subscriber(topics::OBJECTS_DONE)?,
            sent: bus.subscriber(topics::LOWERING_IN)?,
            requests: bus.publisher(topics::REQUESTS)?,
        })
    }

    /// Sends `object` and collects every candidate's terminal record;
    /// `tick` runs while waiting (a local supervisor's steps).
    pub fn run(
        &mut self,
        object: &ObjectImage,
        timeout: Duration,
        tick: &mut dyn FnMut() -> anyhow::Result<()>,
    ) -> anyhow::Result<Vec<Row>> {
        let deadline = Instant::now() + timeout;
        while self
            .requests
            .wait_for_subscriber(Duration::from_millis(100))
            .is_err()
        {
            tick()?;
            if Instant::now() > deadline {
                bail!("no source on the bus took the request");
            }
        }
        self.requests.publish(object)?;
        let id = object.object_id;
        let mut points: BTreeMap<CandidateId, [Real; 2]> = BTreeMap::new();
        let mut outcomes: BTreeMap<CandidateId, Outcome> = BTreeMap::new();
        let mut expected: Option<u16> = None;
        let mut last_tick = Instant::now();
        loop {
            if last_tick.elapsed() > Duration::from_millis(50) {
                tick()?;
                last_tick = Instant::now();
            }
            while let Some(c) = self.sent.recv_timeout(Duration::ZERO)? {
                if c.id.object == id {
                    points.insert(c.id, c.point_px);
                }
            }
            while let Some(t) = self.terminals.recv_timeout(Duration::ZERO)? {
                if t.outcome.id().object == id {
                    outcomes.insert(t.outcome.id(), t.outcome);
                }
            }
            if let Some(n) = expected
                && outcomes.len() >= n as usize
                && points.len() >= n as usize
            {
                break;
            }
            // Sleep on `done`: the source publishes it after the object's
            // last record, which is then already in our queue (iceoryx2
            // delivers at publish time), so the next drain finds it. A
            // timed wait on these VMs overshoots by milliseconds, and
            // polling here with 1 ms waits had cost about one of them per
            // object (`bench pipeline`, RESULTS.md); a short one remains
            // where `done` came first (zenoh does not order two topics).
            let wait = if expected.is_some() {
                Duration::from_millis(1)
            } else {
                Duration::from_millis(50)
            };
            if let Some(d) = self.done.recv_timeout(wait)?
                && d.object_id == id
            {
                expected = Some(d.candidates);
            }
            if Instant::now() > deadline {
                bail!(
                    "the pipeline answered {} of the candidates within {} s",
                    outcomes.len(),
                    timeout.as_secs()
                );
            }
        }
        Ok(outcomes
            .into_iter()
            .map(|(cid, outcome)| Row {
                index: cid.index,
                point_px: points.get(&cid).copied().unwrap_or_default(),
                outcome,
            })
            .collect())
    }
}

pub(crate) fn evidence_map(evidence: &[Evidence]) -> serde_json::Map<String, serde_json::Value> {
    evidence
        .iter()
        .map(|e| (format!("{}.{}", e.stage.as_str(), e.name), json!(e.value)))
        .collect()
}

fn pose_of(evidence: &[Evidence]) -> Option<GripperPose> {
    let get = |n: &str| {
        evidence
            .iter()
            .find(|e| e.stage == Stage::Lowering && e.name == n)
            .map(|e| e.value)
    };
    Some(GripperPose {
        b_m: get("b_m")?,
        theta_rad: get("theta_rad")?,
        t_m: get("t_m")?,
    })
}

/// The documented JSON of a plan.
pub fn plan_json(p: &Prepared, rows: &[Row], geometry: &GripperGeometry) -> serde_json::Value {
    let physics = p.object.physics;
    let candidates: Vec<serde_json::Value> = rows
        .iter()
        .map(|r| {
            let (pose, stage, reason, detail, evidence, grasp) = match &r.outcome {
                Outcome::Accepted(a) => (
                    Some(a.pose),
                    None,
                    None,
                    String::new(),
                    &a.evidence,
                    Some(a.grasp_px),
                ),
                Outcome::Dropped(d) => (
                    pose_of(&d.evidence),
                    Some(d.stage.as_str()),
                    Some(d.reason.as_str()),
                    d.detail.clone(),
                    &d.evidence,
                    None,
                ),
            };
            json!({
                "id": r.index,
                "px": p.to_input_px(r.point_px),
                "m": p.to_input_m(r.point_px),
                "theta": pose.map(|q| q.theta_rad),
                "b": pose.map(|q| q.b_m),
                "t": pose.map(|q| q.t_m),
                "outcome": if grasp.is_some() { "accepted" } else { "dropped" },
                "stage": stage,
                "reason": reason,
                "detail": detail,
                "evidence": evidence_map(evidence),
                "grasp_px": grasp.map(|g| p.to_input_px(g)),
                "grasp_m": grasp.map(|g| p.to_input_m(g)),
            })
        })
        .collect();
    json!({
        "format": "graspline-plan/1",
        "image": {"width": p.input_size.0, "height": p.input_size.1},
        "m_per_px": p.input_m_per_px,
        "part_pixels": p.part_pixels.as_str(),
        "holes_filled": p.holes_filled,
        "threshold": p.threshold,
        "frame": "pixel (u, v): u right, v down, centres at integers; metres ((u + 0.5) * m_per_px, (v + 0.5) * m_per_px) from the top-left corner; theta in rad from +u towards +v",
        "physics": {
            "material": format!("{:?}", physics.material).to_lowercase(),
            "density_kg_m3": physics.density_kg_m3,
            "thickness_m": physics.thickness_m,
            "mu_table": physics.mu_table,
            "mu_tip": physics.mu_tip,
        },
        "gripper": {
            "tip_depth_m": geometry.tip_depth_m,
            "tip_width_m": geometry.tip_width_m,
            "b_max_m": geometry.b_max_m,
            "grip_force_n": physics.grip_force_n,
            "clearance_m": p.object.clearance_m,
        },
        "candidates": candidates,
    })
}

/// The longer side of a plan's overlay, px.
pub const PLAN_OVERLAY_PX: u32 = 800;

/// The overlay of a plan: the outline as read, drawn fine enough to
/// check against the input image whatever its scale (the pipeline's own
/// 2 mm picture shows a 4 cm part 20 px across), framing the part and
/// the accepted grasps' tips.
pub fn plan_overlay(
    p: &Prepared,
    rows: &[Row],
    geometry: &GripperGeometry,
) -> anyhow::Result<image::RgbImage> {
    // The part and every accepted grasp's tips, with a tenth to spare.
    let (lo, hi) = p.outline.bounds();
    let (mut lo, mut hi) = (lo.coords, hi.coords);
    for r in rows {
        if let Outcome::Accepted(a) = &r.outcome {
            let c = Vector::from(p.to_input_m(a.grasp_px));
            let reach = Real::hypot(
                a.pose.b_m / 2.0 + geometry.tip_depth_m,
                geometry.tip_width_m / 2.0,
            );
            lo = lo.inf(&c.add_scalar(-reach));
            hi = hi.sup(&c.add_scalar(reach));
        }
    }
    let m_per_px = 1.2 * (hi - lo).max() / PLAN_OVERLAY_PX as Real;
    let camera = CeilingCamera {
        size_px: PLAN_OVERLAY_PX,
        m_per_px,
    };
    // Input metres plus `shift` are the overlay's metres.
    let shift = Vector::repeat(PLAN_OVERLAY_PX as Real * m_per_px / 2.0) - (lo + hi) / 2.0;
    let mask = camera
        .render(&p.outline, &Isometry::translation(shift.x, shift.y))
        .context("drawing the overlay")?;
    let to_img = |px: [Real; 2]| {
        let m = p.to_input_m(px);
        ((m[0] + shift.x) / m_per_px, (m[1] + shift.y) / m_per_px)
    };
    let marks: Vec<Mark> = rows
        .iter()
        .map(|r| Mark::new(r.point_px, &r.outcome))
        .collect();
    Ok(draw_marks(
        background(&mask, Window::all(&mask), 1),
        &to_img,
        1.0 / m_per_px,
        (PLAN_OVERLAY_PX / 160) as i32,
        &marks,
        (geometry.tip_depth_m, geometry.tip_width_m),
    ))
}

fn pipeline_running(bus: &Bus, config: &BusConfig) -> anyhow::Result<bool> {
    let mut ledger = bus.subscriber(topics::LEDGER)?;
    // The ledger comes every 250 ms; a pipeline on another host may take
    // a few link set-ups longer to be heard.
    let wait = if remote(config) { 3000 } else { 600 };
    Ok(ledger.recv_timeout(Duration::from_millis(wait))?.is_some())
}

/// Whether the user pointed `plan` at a pipeline elsewhere: a local one
/// would not be on the peers it connects to, so none is started for it.
fn remote(config: &BusConfig) -> bool {
    config.transport == Transport::Zenoh && !config.zenoh.connect.is_empty()
}

/// A plan's object id: unlike the source's own (0, 1, ...), high and
/// unique per request.
pub fn request_id() -> ObjectId {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    ObjectId((1 << 63) | (nanos ^ u64::from(std::process::id()) << 40) >> 1)
}

impl PlanArgs {
    /// The stage implementations asked for, each checked.
    fn chosen_stages(&self) -> anyhow::Result<Vec<(Role, String)>> {
        let asked = [
            (Role::Lowering, &self.lowering),
            (Role::Closing, &self.closing),
            (Role::Lifting, &self.lifting),
        ];
        let mut chosen = Vec::new();
        for (role, implementation) in asked {
            let Some(implementation) = implementation else {
                continue;
            };
            if !role.implementations().contains(&implementation.as_str()) {
                bail!(
                    "--{} {implementation:?}: give one of {}",
                    role.as_str(),
                    role.implementations().join(", ")
                );
            }
            chosen.push((role, implementation.clone()));
        }
        Ok(chosen)
    }

    /// The gripper planned with: the file's, else the design gripper,
    /// with what the flags give over it.
    fn gripper(&self) -> anyhow::Result<GripperFile> {
        let mut gripper = match &self.gripper {
            Some(path) => GripperFile::load(path)?,
            None => GripperFile::default(),
        };
        if let Some(mm) = self.clearance_mm {
            gripper.clearance_mm = mm;
        }
        gripper.grip_force_n = self.grip_force_n.or(gripper.grip_force_n);
        gripper.mu_tip = self.mu_tip.or(gripper.mu_tip);
        Ok(gripper)
    }

    /// The physics the part is planned with, by `gripper`.
    fn physics(&self, gripper: &GripperFile) -> PhysicalParams {
        let mut physics = match self.density {
            Some(density_kg_m3) => PhysicalParams {
                density_kg_m3,
                ..PhysicalParams::preset(Material::Custom)
            },
            None => PhysicalParams::preset(self.material.material()),
        };
        physics.thickness_m = self.thickness_mm / 1000.0;
        physics.mu_table = self.mu_table.unwrap_or(physics.mu_table);
        gripper.apply(&mut physics);
        physics
    }
}

pub fn run(args: &PlanArgs) -> anyhow::Result<()> {
    let mut config = args.bus.to_config()?;
    if config.transport == Transport::Zenoh && config.zenoh.listen.is_empty() {
        // A port the local pipeline, if one is started, can dial: over
        // zenoh it meets this client only there.
        config.zenoh.listen = vec![crate::supervisor::free_loopback_endpoint()?];
    }
    // Checked here, not by clap, so that the refusal is one line.
    if let Some(mm) = args.clearance_mm {
        crate::stages::check_clearance_mm(mm).map_err(|e| anyhow::anyhow!("--clearance-mm {e}"))?;
    }
    // The file is checked as it is read; the flags over it are checked
    // where they are read (the clearance above, the physics below), so a
    // refusal names the flag.
    let gripper = args.gripper()?;
    let physics = args.physics(&gripper);
    if args.images.len() > 1 && (args.json.is_some() || args.png.is_some()) {
        bail!("--json and --png name one file each; for several images give --out DIR");
    }
    if args.out.is_some() && (args.json.is_some() || args.png.is_some()) {
        bail!("--out names the files itself; give it or --json / --png");
    }
    let chosen = args.chosen_stages()?;
    if !chosen.is_empty() {
        if remote(&config) {
            bail!(
                "--lowering, --closing and --lifting choose the stages of a local pipeline: \
                 leave out --zenoh-connect, or swap the running pipeline's stage \
                 (`graspline swap closing sim`)"
            );
        }
        // A root of its own: the chosen stages, never a pipeline that
        // happens to run on the bus.
        config.root = graspline_proto::Root::new(&format!("plan-{}", std::process::id()))?;
    }
    if let Some(why) = physics.problem() {
        bail!("part physics: {why}");
    }
    let reading = MaskReading {
        colour: args.part.into(),
        fill_holes: args.fill_holes,
        threshold: args.threshold,
    };
    // Every image is read before the pipeline starts: one that cannot be
    // planned is said at once, and the rest are planned all the same.
    let mut refused = 0;
    let mut parts = Vec::new();
    for path in &args.images {
        match prepare(
            path,
            args.mm_per_px,
            reading,
            physics,
            &gripper,
            request_id(),
        ) {
            Ok(p) => parts.push((path, p)),
            Err(e) if args.images.len() == 1 => return Err(e),
            Err(e) => {
                eprintln!("graspline: {e:#}");
                refused += 1;
            }
        }
    }
    if parts.is_empty() {
        bail!("none of the {} images can be planned", args.images.len());
    }
    let unlearned = graspline_sim::dataset::unlearned_physics(&physics);
    for warning in unlearned.into_iter().chain(gripper.unlearned()) {
        eprintln!("graspline plan: warning: {warning}");
    }
    for (path, prepared) in &parts {
        let area_m2 = prepared.outline.area();
        let mass_kg = area_m2 * physics.density_kg_m3 * physics.thickness_m;
        if let Some(warning) = graspline_sim::dataset::unlearned_mass(mass_kg) {
            eprintln!("graspline plan: warning: {}: {warning}", path.display());
        }
    }
    let bus =
        Bus::open(&config, &format!("plan-{}", std::process::id())).context("joining the bus")?;
    let timeout = Duration::from_secs(args.timeout);
    let plans = plan_all(&bus, &config, &parts, timeout, &chosen);
    // On an error too: this process's node is the root's last.
    bus.close_now();
    Bus::remove_root_leftovers(&config);
    let plans = plans?;
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut names = std::collections::HashSet::new();
    for ((path, prepared), rows) in parts.iter().zip(&plans) {
        if args.images.len() > 1 {
            println!("\n{}", path.display());
        }
        let (json, png) = match &args.out {
            Some(dir) => {
                let name = unique_name(path, &mut names);
                (
                    Some(dir.join(format!("{name}.json"))),
                    Some(dir.join(format!("{name}.png"))),
                )
            }
            None => (args.json.clone(), args.png.clone()),
        };
        write_plan(prepared, rows, json.as_deref(), png.as_deref())?;
    }
    if refused > 0 {
        bail!(
            "{refused} of {} images could not be planned (above)",
            args.images.len()
        );
    }
    Ok(())
}

/// Each part's plan, from the pipeline on the bus or a local one started
/// for them.
fn plan_all(
    bus: &Bus,
    config: &BusConfig,
    parts: &[(&PathBuf, Prepared)],
    timeout: Duration,
    chosen: &[(Role, String)],
) -> anyhow::Result<Vec<Vec<Row>>> {
    if chosen.is_empty() && pipeline_running(bus, config)? {
        let mut client = PlanClient::new(bus)?;
        parts
            .iter()
            .map(|(_, p)| client.run(&p.object, timeout, &mut || Ok(())))
            .collect()
    } else if remote(config) {
        bail!(
            "no pipeline answers on root {:?} over zenoh (connecting to {}): start it \
             there (`graspline up`), or leave out --zenoh-connect to plan with a local one",
            config.root.as_str(),
            config.zenoh.connect.join(", ")
        )
    } else {
        if chosen.is_empty() {
            eprintln!(
                "graspline plan: no pipeline on root {:?}; starting a local one",
                config.root.as_str()
            );
        } else {
            let said: Vec<String> = chosen
                .iter()
                .map(|(role, implementation)| format!("{} {implementation}", role.as_str()))
                .collect();
            eprintln!(
                "graspline plan: starting a local pipeline with {}",
                said.join(", ")
            );
        }
        let mut supervisor = local_pipeline(config, chosen)?;
        let stop = StopFlag::from_signals()?;
        let result = PlanClient::new(bus).and_then(|mut client| {
            parts
                .iter()
                .map(|(_, p)| {
                    client.run(&p.object, timeout, &mut || {
                        if stop.is_set() {
                            bail!("interrupted");
                        }
                        supervisor.step()
                    })
                })
                .collect::<anyhow::Result<Vec<_>>>()
        });
        // A run that failed ends at once (dropped: every process killed,
        // its ports removed): its stages may never finish what the
        // source waits for, and it keeps its logs to read.
        if result.is_ok() {
            supervisor.shutdown()?;
            supervisor.remove_logs();
        }
        result
    }
}

/// The image's file name without its extension, `-2`, `-3`... added when
/// an earlier image of the run had it (two `part.png` from two folders).
fn unique_name(path: &Path, taken: &mut std::collections::HashSet<String>) -> String {
    let stem = path
        .file_stem()
        .map_or("part".into(), |s| s.to_string_lossy().into_owned());
    (1..)
        .map(|k| match k {
            1 => stem.clone(),
            k => format!("{stem}-{k}"),
        })
        .find(|n| taken.insert(n.clone()))
        .expect("an unused name")
}

/// The table, and the JSON and overlay where asked for.
fn write_plan(
    prepared: &Prepared,
    rows: &[Row],
    json: Option<&Path>,
    png: Option<&Path>,
) -> anyhow::Result<()> {
    print_table(prepared, rows);
    let geometry = GripperGeometry::from(prepared.object.tips);
    if let Some(path) = json {
        let text = serde_json::to_string_pretty(&plan_json(prepared, rows, &geometry))?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        println!("JSON: {}", path.display());
    }
    if let Some(path) = png {
        plan_overlay(prepared, rows, &geometry)?
            .save_with_format(path, image::ImageFormat::Png)
            .with_context(|| format!("writing {}", path.display()))?;
        println!(
            "overlay: {} (green accepted; red lowering, orange closing, blue lifting; labels: the id column)",
            path.display()
        );
    }
    Ok(())
}

/// The built-in local pipeline: learned stages where `chosen` names no
/// other, no recorder, a source that serves requests only.
pub fn local_pipeline(config: &BusConfig, chosen: &[(Role, String)]) -> anyhow::Result<Supervisor> {
    let mut launch = LaunchFile::default();
    for (role, implementation) in chosen {
        if let Some(stage) = launch.stages.get_mut(role.as_str()) {
            stage.implementation = implementation.clone();
        }
    }
    launch.bus.root = config.root.as_str().to_owned();
    launch.bus.transport = config.transport;
    // Over zenoh its processes dial this client (and meet each other
    // through it).
    launch.bus.zenoh_connect = config
        .zenoh
        .listen
        .iter()
        .map(|e| e.replace("0.0.0.0", "127.0.0.1"))
        .collect();
    Supervisor::start(
        launch,
        SupervisorOptions {
            command: "plan",
            host: "local".into(),
            log_dir: std::env::temp_dir().join(format!("graspline-plan-{}", std::process::id())),
            until_done: false,
            status: false,
            give_up_after: Some(3),
        },
    )
}

fn print_table(p: &Prepared, rows: &[Row]) {
    println!(
        "{:>3} {:>14} {:>9} {:>7} {:>7} {:>9} {:<9} reason",
        "id", "px (u, v)", "outcome", "b mm", "theta", "t mm", "stage"
    );
    let mut accepted = 0;
    for r in rows {
        let px = p.to_input_px(r.point_px);
        let (outcome, stage, reason, pose) = match &r.outcome {
            Outcome::Accepted(a) => {
                accepted += 1;
                ("accepted", "-", "-".to_owned(), Some(a.pose))
            }
            Outcome::Dropped(d) => (
                "dropped",
                d.stage.as_str(),
                d.reason.as_str().to_owned(),
                pose_of(&d.evidence),
            ),
        };
        let f = |x: Option<f32>, k: f32| x.map_or("-".to_owned(), |v| format!("{:.1}", v * k));
        println!(
            "{:>3} {:>14} {:>9} {:>7} {:>7} {:>9} {:<9} {}",
            r.index,
            format!("({:.0}, {:.0})", px[0], px[1]),
            outcome,
            f(pose.map(|q| q.b_m), 1000.0),
            pose.map_or("-".into(), |q| format!("{:.0}°", q.theta_rad.to_degrees())),
            f(pose.map(|q| q.t_m), 1000.0),
            stage,
            reason
        );
    }
    println!(
        "{accepted} of {} candidates accepted (the part: the image's {} pixels{})",
        rows.len(),
        p.part_pixels.as_str(),
        match p.threshold {
            Some(level) => format!(", split at grey level {level}"),
            None => String::new(),
        } + &match p.holes_filled {
            0 => String::new(),
            n => format!("; {n} hole(s) filled: planned as a solid plate"),
        }
    );
}
