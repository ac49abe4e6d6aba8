//! The Closing network on one batch of 30 candidates (one object), one
//! thread: `RAYON_NUM_THREADS=1 cargo bench -p graspline-closing`.
//! Prints the parameter count and multiply-adds per candidate first.

use criterion::{Criterion, criterion_group, criterion_main};
use graspline_camera::GripperView;
use graspline_closing::net::{ClosingModel, ClosingNet, SIDE, VIEW_M_PER_PX};
use graspline_closing::refine::{ClosingRefiner, REFINER_PREFIX};
use graspline_geometry::GripperGeometry;
use graspline_nets::encoder::Physics;
use graspline_nets::mirror::Mirror;
use graspline_nets::{DType, Device, VarMap};
use graspline_proto::{Material, TwoChannelImage};

// The allocator `graspline stage` serves with.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn bench(c: &mut Criterion) {
    let vars = VarMap::new();
    ClosingNet::new(
        candle_nn::VarBuilder::from_varmap(&vars, DType::F32, &Device::Cpu),
        16,
    )
    .expect("the network builds");
    let params: usize = vars.all_vars().iter().map(|v| v.elem_count()).sum();
    println!(
        "closing network (width 16): {params} parameters, {} multiply-adds per candidate",
        ClosingNet::multiply_adds(16)
    );
    // Built before the refiner's variables join `vars`: without one.
    let first = ClosingModel::from_vars(&vars, 16).unwrap();
    ClosingRefiner::new(
        candle_nn::VarBuilder::from_varmap(&vars, DType::F32, &Device::Cpu).pp(REFINER_PREFIX),
        16,
    )
    .expect("the refiner builds");
    let all: usize = vars.all_vars().iter().map(|v| v.elem_count()).sum();
    println!(
        "closing refiner (width 16): {} parameters, {} multiply-adds per candidate",
        all - params,
        ClosingRefiner::multiply_adds(16)
    );
    let model = ClosingModel::from_vars(&vars, 16).unwrap();
    let images = views_of_a_bar();
    let batch: Vec<&TwoChannelImage> = images.iter().collect();
    let aluminium = Physics::preset(Material::Aluminium);
    // As served (the first network on SERVED_VIEWS, the refiner on
    // REFINED_VIEWS), the first network alone as it serves without a
    // refiner, then one, two and four views of both, to read the cost of
    // each as a ratio in one run.
    c.bench_function("closing network, batch of 30, as served", |b| {
        b.iter(|| model.predict(&batch, &[aluminium; 30]).unwrap())
    });
    c.bench_function(
        "closing network, batch of 30, without the refiner (2 views)",
        |b| b.iter(|| first.predict(&batch, &[aluminium; 30]).unwrap()),
    );
    for views in [1, 2, 4] {
        let model = ClosingModel::from_vars(&vars, 16)
            .unwrap()
            .with_views(Mirror::first(views));
        c.bench_function(
            &format!("closing network and refiner, batch of 30, mean of {views} mirror images"),
            |b| b.iter(|| model.predict(&batch, &[aluminium; 30]).unwrap()),
        );
    }
}

/// Thirty views of one part (a 26 x 24 px bar, about the test split's
/// median part area, turned a little further in each) between tips open
/// at 5 cm: the warps cost by how much of the view the part covers, so
/// blank views would flatter them.
fn views_of_a_bar() -> Vec<TwoChannelImage> {
    let side = SIDE as f32;
    let tips = GripperView::default().tips_plane(VIEW_M_PER_PX, &GripperGeometry::default(), 0.05);
    (0..30)
        .map(|k| {
            let (c, s) = ((k as f32 * 0.1).cos(), (k as f32 * 0.1).sin());
            let object = (0..SIDE * SIDE).map(|p| {
                let (x, y) = (
                    (p % SIDE) as f32 - side / 2.0,
                    (p / SIDE) as f32 - side / 2.0,
                );
                let (u, v) = (c * x + s * y, -s * x + c * y);
                if u.abs() <= 13.0 && v.abs() <= 12.0 {
                    255
                } else {
                    0
                }
            });
            let planes = tips.iter().copied().chain(object).collect();
            TwoChannelImage::from_planes(SIDE as u32, SIDE as u32, planes).unwrap()
        })
        .collect()
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
