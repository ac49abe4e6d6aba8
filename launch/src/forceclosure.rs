//! `graspline forceclosure part.png`: the paper's analytic check of the
//! grasps the chain accepts on a part (`graspline_forceclosure`): the
//! force-closure grasp points of the outline as read, the chain's
//! accepted grasps (planned in process, the stages' own deciders), and
//! which of those have a force-closure point within 5 mm.

use std::path::PathBuf;

use anyhow::Context;
use graspline_camera::CeilingCamera;
use graspline_forceclosure::{self as fc, ForceClosure};
use graspline_geometry::Polygon;
use graspline_geometry::math::{Isometry, Real};
use graspline_proto::PhysicalParams;
use graspline_sim::load::{MaskReading, Threshold};
use image::{Rgb, RgbImage};
use serde_json::json;

use crate::gripper::GripperFile;
use crate::overall::{AGREEMENT_M, Chain};
use crate::plan::{MaterialArg, PartColourArg, prepare, request_id};
use crate::stages::make_candidates;

/// The outline is drawn this fine for the check (the paper's images were
/// 0.9 mm/px; the chain's masks are 2 mm/px, too coarse for normals every
/// third pixel on a small part).
pub const FC_M_PER_PX: Real = 0.0005;

#[derive(clap::Args)]
pub struct ForceClosureArgs {
    /// Top-view mask of the part (as `graspline plan` reads it).
    #[arg(value_name = "IMAGE")]
    pub image: PathBuf,
    /// Scale of the image, millimetres per pixel.
    #[arg(long, default_value_t = 2.0)]
    pub mm_per_px: f32,
    /// Which pixels are the part.
    #[arg(long, value_enum, default_value = "auto")]
    pub part: PartColourArg,
    /// Split a grey picture at this level (0-254, or `otsu`).
    #[arg(long, value_name = "LEVEL|otsu")]
    pub threshold: Option<Threshold>,
    /// Check a part with holes as a solid plate of its outline.
    #[arg(long)]
    pub fill_holes: bool,
    /// Material of the part (the chain reads its weight).
    #[arg(long, value_enum, default_value = "steel")]
    pub material: MaterialArg,
    /// Tip-part friction: the friction cones' (default: the gripper
    /// file's, else the material preset's).
    #[arg(long)]
    pub mu_tip: Option<f32>,
    /// The cell's gripper file (its b_max bounds the pairs; its tips,
    /// force and clearance are what the chain plans with).
    #[arg(long, value_name = "FILE")]
    pub gripper: Option<PathBuf>,
    /// Weights directory (default: $GRASPLINE_MODELS or the shipped models/).
    #[arg(long, env = "GRASPLINE_MODELS")]
    pub models: Option<PathBuf>,
    /// Write the picture here: the part, its force-closure grasp points
    /// (grey), and the accepted grasps (green: one within 5 mm; red: none).
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Print JSON instead of a summary.
    #[arg(long)]
    pub json: bool,
}

/// The force-closure grasp points of `outline` (any metres frame, the
/// result in the same): drawn at [`FC_M_PER_PX`], its outer boundary
/// checked with tip friction `mu` and pairs up to `b_max_m` apart.
pub fn of_outline(outline: &Polygon, mu: f64, b_max_m: f64) -> anyhow::Result<ForceClosure> {
    let (lo, hi) = outline.bounds();
    let margin = 4.0 * FC_M_PER_PX;
    let side = (((hi - lo).max() + 2.0 * margin) / FC_M_PER_PX).ceil() as u32;
    let camera = CeilingCamera {
        size_px: side,
        m_per_px: FC_M_PER_PX,
    };
    let shift = -lo.coords.add_scalar(-margin);
    let mask = camera
        .render(outline, &Isometry::translation(shift.x, shift.y))
        .context("drawing the outline for force closure")?;
    let mut found = fc::check(&mask, f64::from(FC_M_PER_PX), &fc::Config::new(mu, b_max_m))?;
    let back = |p: &mut [f64; 2]| {
        p[0] -= f64::from(shift.x);
        p[1] -= f64::from(shift.y);
    };
    found.contacts.iter_mut().for_each(|c| back(&mut c.point_m));
    found.pairs.iter_mut().for_each(|p| back(&mut p.midpoint_m));
    Ok(found)
}

/// The picture: `outline` filled, the force-closure points, and each
/// accepted grasp point with whether it agrees.
fn picture(outline: &Polygon, found: &ForceClosure, grasps: &[([f64; 2], bool)]) -> RgbImage {
    const SIDE: u32 = 800;
    let (lo, hi) = outline.bounds();
    let span = f64::from((hi - lo).max()) * 1.2;
    let scale = f64::from(SIDE) / span;
    let origin = [
        f64::from(lo.x + hi.x) / 2.0 - span / 2.0,
        f64::from(lo.y + hi.y) / 2.0 - span / 2.0,
    ];
    let to_img = |p: [f64; 2]| {
        (
            ((p[0] - origin[0]) * scale) as f32,
            ((p[1] - origin[1]) * scale) as f32,
        )
    };
    let mut img = RgbImage::from_fn(SIDE, SIDE, |x, y| {
        let m = [
            origin[0] + (f64::from(x) + 0.5) / scale,
            origin[1] + (f64::from(y) + 0.5) / scale,
        ];
        if outline.contains(&graspline_geometry::math::Point::new(
            m[0] as Real,
            m[1] as Real,
        )) {
            Rgb([200, 200, 200])
        } else {
            Rgb([30, 30, 30])
        }
    });
    for p in &found.pairs {
        let (x, y) = to_img(p.midpoint_m);
        imageproc::drawing::draw_filled_circle_mut(
            &mut img,
            (x as i32, y as i32),
            2,
            Rgb([90, 90, 90]),
        );
    }
    let radius = (AGREEMENT_M * scale).round() as i32;
    for &(g, agrees) in grasps {
        let (x, y) = to_img(g);
        let colour = if agrees {
            Rgb([40, 200, 60])
        } else {
            Rgb([230, 50, 40])
        };
        imageproc::drawing::draw_hollow_circle_mut(&mut img, (x as i32, y as i32), radius, colour);
        imageproc::drawing::draw_cross_mut(&mut img, colour, x as i32, y as i32);
    }
    img
}

pub fn run(args: &ForceClosureArgs) -> anyhow::Result<()> {
    let mut gripper = match &args.gripper {
        Some(path) => GripperFile::load(path)?,
        None => GripperFile::default(),
    };
    gripper.mu_tip = args.mu_tip.or(gripper.mu_tip);
    let mut physics = PhysicalParams::preset(args.material.material());
    gripper.apply(&mut physics);
    let reading = MaskReading {
        colour: args.part.into(),
        fill_holes: args.fill_holes,
        threshold: args.threshold,
    };
    let prepared = prepare(
        &args.image,
        args.mm_per_px,
        reading,
        physics,
        &gripper,
        request_id(),
    )?;
    let mu = f64::from(physics.mu_tip);
    let b_max = f64::from(gripper.tips().b_max_m);
    let found = of_outline(&prepared.outline, mu, b_max)
        .with_context(|| format!("{}: force closure", args.image.display()))?;
    let mut chain = Chain::new(["learned"; 3], args.models.as_deref())?;
    let decided = chain.decide(&prepared.object, make_candidates(&prepared.object, 1));
    let grasps: Vec<([f64; 2], bool)> = decided
        .iter()
        .filter_map(|d| d.end.as_ref().ok())
        .map(|a| {
            let m = prepared.to_input_m(a.grasp_px);
            let p = [f64::from(m[0]), f64::from(m[1])];
            (p, found.nearest_m(p).is_some_and(|d| d <= AGREEMENT_M))
        })
        .collect();
    let agreeing = grasps.iter().filter(|(_, a)| *a).count();
    if let Some(path) = &args.png {
        picture(&prepared.outline, &found, &grasps)
            .save_with_format(path, image::ImageFormat::Png)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if args.json {
        let to_px = |p: [f64; 2]| {
            let s = f64::from(prepared.input_m_per_px);
            [p[0] / s - 0.5, p[1] / s - 0.5]
        };
        let out = json!({
            "image": args.image.display().to_string(),
            "m_per_px": prepared.input_m_per_px,
            "mu_tip": mu,
            "b_max_m": b_max,
            "contacts": found.contacts.len(),
            "corners": found.corners,
            "pairs": found.pairs.iter().map(|p| json!({
                "m": p.midpoint_m,
                "px": to_px(p.midpoint_m),
                "distance_m": p.distance_m,
                "contacts_m": p.contacts.map(|i| found.contacts[i].point_m),
            })).collect::<Vec<_>>(),
            "accepted": grasps.iter().map(|(p, agrees)| json!({
                "m": p,
                "px": to_px(*p),
                "agrees": agrees,
                "nearest_m": found.nearest_m(*p),
            })).collect::<Vec<_>>(),
            "agreeing": agreeing,
            "agreement": (!grasps.is_empty()).then(|| agreeing as f64 / grasps.len() as f64),
        });
        println!("{}", serde_json::to_string(&out)?);
        return Ok(());
    }
    println!(
        "{}: {} contacts on the outline ({} corners left out), {} force-closure pairs within b_max {:.0} mm at mu {:.2}",
        args.image.display(),
        found.contacts.len(),
        found.corners,
        found.pairs.len(),
        b_max * 1e3,
        mu
    );
    println!(
        "{agreeing} of {} accepted grasps have a force-closure grasp point within {:.0} mm",
        grasps.len(),
        AGREEMENT_M * 1e3
    );
    if let Some(path) = &args.png {
        println!(
            "picture: {} (grey: force-closure grasp points; green / red: accepted grasps with / without one within 5 mm)",
            path.display()
        );
    }
    Ok(())
}
