//! Criterion benches of the Lowering Model's parts, one thread, on patches
//! of the simulator's lowering test set: the ELM forward pass, one search
//! per optimiser, and the exact twin.
//!
//! `cargo bench -p graspline-lowering` (numbers in RESULTS.md).

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use graspline_geometry::GripperGeometry;
use graspline_lowering::bits::TipTable;
use graspline_lowering::elm::{Elm, default_model_path};
use graspline_lowering::exact::{SearchGrid, decide};
use graspline_lowering::search::{Optimiser, Problem, SearchConfig, search};
use graspline_sim::dataset::lowering_test_patches;

fn benches(c: &mut Criterion) {
    let elm = Elm::load(&default_model_path()).expect("the committed model");
    let table = TipTable::for_elm(&elm);
    let geometry = GripperGeometry::default();
    // A lowerable and a blocked patch from the test set.
    let clearance = graspline_proto::DEFAULT_CLEARANCE_M;
    let patches = lowering_test_patches(1, 40, Default::default(), clearance, 1, &|_| {})
        .expect("test patches");
    let truth = |p: &graspline_sim::dataset::LoweringPatch| {
        decide(
            &p.patch,
            p.m_per_px,
            &geometry,
            &SearchGrid::default(),
            clearance,
        )
        .pose
        .is_some()
    };
    let free = patches
        .iter()
        .find(|p| truth(p))
        .expect("a lowerable patch");
    let blocked = patches.iter().find(|p| !truth(p)).expect("a blocked patch");

    c.bench_function("elm forward pass (one tip image)", |b| {
        b.iter(|| elm.predict(black_box(0.05), black_box(0.7)))
    });
    let problem = Problem::new(&table, &free.patch, free.m_per_px, &geometry, 0.02).unwrap();
    c.bench_function("objective (two table tips, bit-packed overlap)", |b| {
        b.iter(|| problem.objectives(black_box([0.8, 0.3, 0.6])))
    });
    let config = SearchConfig::default();
    for optimiser in Optimiser::ALL {
        for (name, p) in [("lowerable", free), ("blocked", blocked)] {
            c.bench_function(&format!("{} search, {name} patch", optimiser.name()), |b| {
                b.iter(|| {
                    let problem =
                        Problem::new(&table, &p.patch, p.m_per_px, &geometry, 0.02).unwrap();
                    search(&problem, optimiser, &config, 1).unwrap()
                })
            });
        }
    }
    for (name, p) in [("lowerable", free), ("blocked", blocked)] {
        c.bench_function(&format!("exact twin, {name} patch"), |b| {
            b.iter(|| {
                decide(
                    black_box(&p.patch),
                    p.m_per_px,
                    &geometry,
                    &SearchGrid::default(),
                    clearance,
                )
            })
        });
    }
}

criterion_group! {
    name = lowering;
    config = Criterion::default().sample_size(30);
    targets = benches
}
criterion_main!(lowering);
