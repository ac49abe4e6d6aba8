//! The Lifting network on one batch of 30 candidates (one object), one
//! thread: `RAYON_NUM_THREADS=1 cargo bench -p graspline-lifting`.
//! Prints the parameter count and multiply-adds per candidate first.

use criterion::{Criterion, criterion_group, criterion_main};
use graspline_lifting::net::{LiftingModel, LiftingNet};
use graspline_nets::encoder::Physics;
use graspline_nets::mirror::Mirror;
use graspline_nets::whole::WholePart;
use graspline_nets::{DType, Device, VarMap};
use graspline_proto::{Material, TwoChannelImage};

// The allocator `graspline stage` serves with.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn bench(c: &mut Criterion) {
    let vars = VarMap::new();
    LiftingNet::new(
        candle_nn::VarBuilder::from_varmap(&vars, DType::F32, &Device::Cpu),
        16,
    )
    .expect("the network builds");
    let params: usize = vars.all_vars().iter().map(|v| v.elem_count()).sum();
    println!(
        "lifting network (width 16): {params} parameters, {} multiply-adds per candidate",
        LiftingNet::multiply_adds(16)
    );
    let model = LiftingModel::from_vars(&vars, 16).unwrap();
    let images: Vec<TwoChannelImage> = (0..30)
        .map(|_| TwoChannelImage::new(64, 64).unwrap())
        .collect();
    let batch: Vec<&TwoChannelImage> = images.iter().collect();
    let aluminium = Physics::preset(Material::Aluminium);
    let part = WholePart {
        area_m2: 0.0015,
        com_m: [0.002, 0.01],
    };
    // As served (the mean over SERVED_VIEWS mirror images), then one view
    // and all four, to read the cost of each view as a ratio in one run.
    c.bench_function("lifting network, batch of 30, as served", |b| {
        b.iter(|| {
            model
                .predict(&batch, &[aluminium; 30], &[part; 30])
                .unwrap()
        })
    });
    for views in [1, 4] {
        let model = LiftingModel::from_vars(&vars, 16)
            .unwrap()
            .with_views(Mirror::first(views));
        c.bench_function(
            &format!("lifting network, batch of 30, mean of {views} mirror images"),
            |b| {
                b.iter(|| {
                    model
                        .predict(&batch, &[aluminium; 30], &[part; 30])
                        .unwrap()
                })
            },
        );
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
