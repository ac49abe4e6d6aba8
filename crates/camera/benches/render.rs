//! The serving chain's drawing of one candidate's gripper view (what the
//! Lowering stage does for every candidate it passes), one thread:
//! `cargo bench -p graspline-camera`.

use criterion::{Criterion, criterion_group, criterion_main};
use graspline_camera::{CeilingCamera, GripperView};
use graspline_geometry::math::{Point, Real};
use graspline_geometry::{GripperGeometry, GripperPose2, Polygon, ShapeLimits};

fn bench(c: &mut Criterion) {
    // A 6 x 3 cm plate seen by the 2 mm ceiling camera, the gripper across
    // it at an angle.
    let plate = Polygon::new(
        vec![
            Point::new(-0.03, -0.015),
            Point::new(0.03, -0.015),
            Point::new(0.03, 0.015),
            Point::new(-0.03, 0.015),
        ],
        &ShapeLimits::default(),
    )
    .expect("a valid plate");
    let camera = CeilingCamera::default();
    let mask = camera
        .render(&plate, &camera.centred())
        .expect("the plate fits the view");
    let half = camera.size_px as Real * camera.m_per_px / 2.0;
    let pose = GripperPose2 {
        centre: Point::new(half, half),
        theta_rad: 0.4,
        b_m: 0.04,
    };
    let (view, tips) = (GripperView::default(), GripperGeometry::default());
    c.bench_function(
        "gripper view of one candidate (64 x 64, 3 x 3 samples)",
        |b| b.iter(|| view.render(&mask, camera.m_per_px, &pose, &tips, 0.04)),
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
