//! `graspline bench lowering`: time per candidate of the Lowering exact
//! twin on simulated parts, one thread.

use std::time::Instant;

use anyhow::bail;
use graspline_camera::CeilingCamera;
use graspline_geometry::GripperGeometry;
use graspline_lowering::candidates::{CandidateConfig, patch_at, pick_candidates};
use graspline_lowering::exact::{SearchGrid, decide};
use graspline_sim::objects::default_set;

#[derive(clap::Args)]
pub struct BenchLoweringArgs {
    /// Simulated parts (30 candidates each at most).
    #[arg(long, default_value_t = 22)]
    objects: usize,
    /// Seed of the parts and candidates.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: &BenchLoweringArgs) -> anyhow::Result<()> {
    if args.objects == 0 {
        bail!("--objects must be at least 1");
    }
    let camera = CeilingCamera::default();
    let (geometry, grid, config) = (
        GripperGeometry::default(),
        SearchGrid::default(),
        CandidateConfig::default(),
    );
    let mut times_ms = Vec::new();
    let mut passed = 0;
    for part in &default_set(args.objects, args.seed) {
        let mask = camera.render(&part.polygon, &camera.centred())?;
        for c in pick_candidates(&mask, args.seed, &config) {
            let patch = patch_at(&mask, c, &config)?;
            let t0 = Instant::now();
            let decision = std::hint::black_box(decide(
                &patch,
                camera.m_per_px,
                &geometry,
                &grid,
                graspline_proto::DEFAULT_CLEARANCE_M,
            ));
            times_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            passed += decision.pose.is_some() as usize;
        }
    }
    times_ms.sort_by(f64::total_cmp);
    let pct = |p: f64| times_ms[((times_ms.len() - 1) as f64 * p).round() as usize];
    let (median, p99) = (pct(0.5), pct(0.99));
    if args.json {
        println!(
            "{}",
            serde_json::json!({"method": "exact", "candidates": times_ms.len(), "passed": passed, "median_ms": median, "p99_ms": p99})
        );
    } else {
        println!(
            "exact twin, one thread, {} candidates on {} parts ({} pass)",
            times_ms.len(),
            args.objects,
            passed
        );
        println!("{:<10} {:>10} {:>10}", "method", "median ms", "p99 ms");
        println!("{:<10} {:>10.3} {:>10.3}", "exact", median, p99);
    }
    Ok(())
}
