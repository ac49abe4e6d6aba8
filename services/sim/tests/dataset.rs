//! Datasets: balanced, split by part, readable, and byte-identical for a
//! seed whatever the number of threads.

use std::path::Path;

use graspline_sim::Families;
use graspline_sim::dataset::{
    DatasetKind, DatasetSpec, TEST_OBJECT_ID_BASE, ViewCamera, write_dataset,
};
use safetensors::SafeTensors;
use tempfile::TempDir;

/// Removed with everything in it when dropped.
fn temp_dir(tag: &str) -> TempDir {
    tempfile::Builder::new()
        .prefix(&format!("graspline-ds-{tag}-"))
        .tempdir()
        .unwrap()
}

fn small(kind: DatasetKind, threads: usize) -> DatasetSpec {
    let mut spec = DatasetSpec::new(kind, 7);
    spec.n_train = 24;
    spec.n_test = 8;
    spec.parts_train = 11;
    spec.parts_test = 11;
    spec.shard_size = 10;
    spec.threads = threads;
    spec
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    out.sort();
    out
}

#[test]
fn the_same_seed_writes_byte_identical_files_on_one_or_two_threads() {
    for kind in [DatasetKind::Closing, DatasetKind::Lifting] {
        let (a, b) = (temp_dir("a"), temp_dir("b"));
        write_dataset(&small(kind, 1), a.path(), &|_| {}).unwrap();
        write_dataset(&small(kind, 2), b.path(), &|_| {}).unwrap();
        let (fa, fb) = (files(a.path()), files(b.path()));
        assert_eq!(
            fa.iter().map(|f| &f.0).collect::<Vec<_>>(),
            fb.iter().map(|f| &f.0).collect::<Vec<_>>()
        );
        for ((name, x), (_, y)) in fa.iter().zip(&fb) {
            if name == "manifest.json" {
                // The thread count is recorded; everything else must match.
                let strip = |s: &[u8]| {
                    String::from_utf8_lossy(s)
                        .lines()
                        .filter(|l| !l.contains("\"threads\""))
                        .collect::<Vec<_>>()
                        .join("\n")
                };
                assert_eq!(strip(x), strip(y), "{kind:?} {name}");
            } else {
                assert!(x == y, "{kind:?}: {name} differs");
            }
        }
        let other = temp_dir("c");
        let mut spec = small(kind, 2);
        spec.seed = 8;
        write_dataset(&spec, other.path(), &|_| {}).unwrap();
        let shard = |d: &Path| std::fs::read(d.join("train-00000.safetensors")).unwrap();
        assert_ne!(
            shard(a.path()),
            shard(other.path()),
            "another seed, other data"
        );
    }
}

#[test]
fn a_smaller_run_into_the_same_folder_leaves_none_of_the_earlier_shards() {
    let dir = temp_dir("again");
    let big = small(DatasetKind::Lifting, 2);
    let before = write_dataset(&big, dir.path(), &|_| {}).unwrap();
    assert_eq!(before.train.shards.len(), 3, "24 samples, 10 a shard");
    let mut less = big.clone();
    less.n_train = 8;
    let after = write_dataset(&less, dir.path(), &|_| {}).unwrap();
    let shards: Vec<String> = files(dir.path())
        .into_iter()
        .map(|f| f.0)
        .filter(|n| n.ends_with(".safetensors"))
        .collect();
    let mut named: Vec<String> = after
        .train
        .shards
        .iter()
        .chain(&after.test.shards)
        .cloned()
        .collect();
    named.sort();
    assert_eq!(shards, named);
    assert_eq!(after.train.shards.len(), 1);
}

#[test]
fn closing_sets_are_balanced_split_by_part_and_hold_what_the_manifest_says() {
    let dir = temp_dir("closing");
    let manifest = write_dataset(&small(DatasetKind::Closing, 2), dir.path(), &|_| {}).unwrap();
    assert_eq!(
        (manifest.train.positives, manifest.train.negatives),
        (12, 12)
    );
    assert_eq!((manifest.test.positives, manifest.test.negatives), (4, 4));
    assert!(
        manifest
            .train
            .object_ids
            .iter()
            .all(|&id| id < TEST_OBJECT_ID_BASE)
    );
    assert!(
        manifest
            .test
            .object_ids
            .iter()
            .all(|&id| id >= TEST_OBJECT_ID_BASE)
    );
    assert_eq!(
        manifest.train.shards,
        [
            "train-00000.safetensors",
            "train-00001.safetensors",
            "train-00002.safetensors"
        ]
    );
    let bytes = std::fs::read(dir.path().join("train-00000.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.tensor("input").unwrap().shape(), [10, 2, 64, 64]);
    assert_eq!(st.tensor("target").unwrap().shape(), [10, 2, 64, 64]);
    // The gripper camera's image before closing and the serving chain's
    // (from the 2 mm ceiling mask) show the same part, the chain's with
    // coarser edges.
    let fine = st.tensor("input").unwrap();
    let coarse = st.tensor("input_ceiling").unwrap();
    assert_eq!(coarse.shape(), [10, 2, 64, 64]);
    let plane = 64 * 64;
    for (f, c) in fine
        .data()
        .chunks(2 * plane)
        .zip(coarse.data().chunks(2 * plane))
    {
        assert_eq!(f[..plane], c[..plane], "the same tips");
        let (f, c) = (&f[plane..], &c[plane..]);
        assert_ne!(f, c);
        let both = f.iter().zip(c).filter(|(a, b)| **a >= 128 && **b >= 128);
        let either = f.iter().zip(c).filter(|(a, b)| **a >= 128 || **b >= 128);
        let iou = both.count() as f64 / either.count() as f64;
        assert!(iou > 0.7, "object channels IoU {iou}");
    }
    let labels = st.tensor("label").unwrap();
    assert_eq!(labels.shape(), [10]);
    let outcomes = st.tensor("outcome").unwrap();
    assert_eq!(outcomes.shape(), [10, 4]);
    for (label, w) in labels.data().iter().zip(outcomes.data().chunks(16)) {
        let w = f32::from_le_bytes(w[..4].try_into().unwrap());
        // Closed means the tips stopped on the part, pushed out on nothing.
        assert_eq!(*label == 1, w >= 0.0005, "label {label} width {w}");
    }
    // The part's density beside each sample: one of the materials the
    // parts are drawn in.
    let density = st.tensor("density").unwrap();
    assert_eq!(density.shape(), [10]);
    for d in density.data().chunks(4) {
        let d = f32::from_le_bytes(d.try_into().unwrap());
        assert!([7850.0, 2700.0, 1200.0].contains(&d), "density {d}");
    }
    let ids = st.tensor("object_id").unwrap();
    for id in ids.data().chunks(8) {
        assert!(u64::from_le_bytes(id.try_into().unwrap()) < TEST_OBJECT_ID_BASE);
    }
    assert!(dir.path().join("contact_sheet.png").exists());
}

#[test]
fn a_closed_share_mostly_agrees_with_the_label_and_is_the_same_on_any_thread_count() {
    let runs = 4;
    let write = |threads: usize| {
        let dir = temp_dir("share");
        let mut spec = small(DatasetKind::Closing, threads);
        spec.closed_share_runs = runs;
        (spec.n_train, spec.n_test) = (0, 40);
        let manifest = write_dataset(&spec, dir.path(), &|_| {}).unwrap();
        assert!(
            manifest.tensors.iter().any(|t| t.0 == "closed_share"),
            "{:?}",
            manifest.tensors
        );
        let bytes = std::fs::read(dir.path().join("test-00000.safetensors")).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let share: Vec<f32> = st
            .tensor("closed_share")
            .unwrap()
            .data()
            .chunks(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect();
        let labels = st.tensor("label").unwrap().data().to_vec();
        (share, labels)
    };
    let (share, labels) = write(1);
    assert_eq!(share.len(), 10, "the first shard's samples");
    // Every share a count over at most `runs` runs.
    for &p in &share {
        let counts = (1..=runs).any(|n| {
            let k = p * n as f32;
            (k - k.round()).abs() < 1e-4
        });
        assert!(counts, "{p} is no share of {runs} runs");
    }
    // Moving the gripper by less than its camera resolves mostly keeps the
    // outcome.
    let agree = share
        .iter()
        .zip(&labels)
        .filter(|&(&p, &l)| (p > 0.5) == (l == 1))
        .count();
    assert!(agree >= 7, "{share:?} {labels:?}");
    assert_eq!(write(2), (share, labels), "two threads, other shares");
}

#[test]
fn a_set_drawn_through_the_serving_chain_has_no_second_image_before_closing() {
    let dir = temp_dir("ceiling");
    let mut spec = small(DatasetKind::Closing, 2);
    spec.camera = ViewCamera::Ceiling;
    (spec.n_train, spec.n_test) = (0, 4);
    write_dataset(&spec, dir.path(), &|_| {}).unwrap();
    let bytes = std::fs::read(dir.path().join("test-00000.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.tensor("input").unwrap().shape(), [4, 2, 64, 64]);
    assert!(st.tensor("input_ceiling").is_err());
}

#[test]
fn lowering_patches_are_51_px_with_the_grid_search_pose() {
    let dir = temp_dir("lowering");
    let mut spec = small(DatasetKind::Lowering, 2);
    spec.n_train = 0;
    spec.n_test = 2;
    let manifest = write_dataset(&spec, dir.path(), &|_| {}).unwrap();
    assert_eq!((manifest.test.positives, manifest.test.negatives), (1, 1));
    let bytes = std::fs::read(dir.path().join("test-00000.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.tensor("patch").unwrap().shape(), [2, 51, 51]);
    let labels = st.tensor("label").unwrap().data().to_vec();
    let poses = st.tensor("pose").unwrap();
    for (label, pose) in labels.iter().zip(poses.data().chunks(12)) {
        let b = f32::from_le_bytes(pose[..4].try_into().unwrap());
        if *label == 1 {
            assert!((0.0..=0.08).contains(&b), "{b}");
        } else {
            assert!(b.is_nan(), "no pose for a negative");
        }
    }
}

#[test]
fn a_set_of_other_friction_is_simulated_with_it_and_says_so() {
    let write = |mu_tip: Option<f32>| {
        let dir = temp_dir("friction");
        let mut spec = small(DatasetKind::Closing, 2);
        (spec.n_train, spec.n_test) = (0, 8);
        spec.mu_tip = mu_tip;
        write_dataset(&spec, dir.path(), &|_| {}).unwrap();
        let manifest = std::fs::read_to_string(dir.path().join("manifest.json")).unwrap();
        (files(dir.path()), manifest)
    };
    let (preset, preset_manifest) = write(None);
    let (slippery, manifest) = write(Some(0.05));
    let preset_spec: serde_json::Value = serde_json::from_str(&preset_manifest).unwrap();
    assert!(
        preset_spec["spec"].get("mu_tip").is_none(),
        "{preset_manifest}"
    );
    let m: serde_json::Value = serde_json::from_str(&manifest).unwrap();
    assert!(
        (m["spec"]["mu_tip"].as_f64().unwrap() - 0.05).abs() < 1e-6,
        "{m}"
    );
    // Tips a fifth as grippy end other grasps: the shards differ.
    let shards = |f: &[(String, Vec<u8>)]| -> Vec<Vec<u8>> {
        f.iter()
            .filter(|(n, _)| n.ends_with(".safetensors"))
            .map(|(_, b)| b.clone())
            .collect()
    };
    assert_ne!(shards(&preset), shards(&slippery));
}

#[test]
fn a_set_of_varied_friction_writes_each_samples_own_within_the_ranges() {
    use graspline_sim::dataset::{
        GRIP_FORCE_RANGE, MU_TABLE_RANGE, MU_TIP_RANGE, unlearned_physics,
    };
    let dir = temp_dir("vary");
    let mut spec = small(DatasetKind::Lifting, 2);
    (spec.n_train, spec.n_test) = (40, 0);
    spec.vary_friction = true;
    spec.vary_force = true;
    write_dataset(&spec, dir.path(), &|_| {}).unwrap();
    let (mut tip, mut table, mut thickness, mut force) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (name, bytes) in files(dir.path()) {
        if !name.starts_with("train-") {
            continue;
        }
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let floats = |name: &str| -> Vec<f32> {
            let t = st.tensor(name).unwrap();
            t.data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                .collect()
        };
        tip.extend(floats("mu_tip"));
        table.extend(floats("mu_table"));
        thickness.extend(floats("thickness"));
        force.extend(floats("grip_force"));
    }
    assert_eq!(tip.len(), 40);
    let preset = graspline_proto::PhysicalParams::preset(graspline_proto::Material::Steel);
    let at_preset = tip.iter().filter(|&&m| m == preset.mu_tip).count();
    assert!(
        (5..=25).contains(&at_preset),
        "{at_preset} of 40 at the preset: {tip:?}"
    );
    for (&t, &b) in tip.iter().zip(&table) {
        assert!(
            MU_TIP_RANGE.contains(&t) && MU_TABLE_RANGE.contains(&b),
            "{t} {b}"
        );
    }
    let distinct: std::collections::BTreeSet<u32> = tip.iter().map(|m| m.to_bits()).collect();
    assert!(distinct.len() > 10, "{tip:?}");
    assert!(thickness.iter().all(|&t| t == 0.005), "{thickness:?}");
    // The force is drawn apart from the friction: its presets fall on
    // other samples, and it stays within its range.
    assert_eq!(force.len(), 40);
    let force_at_preset = force.iter().filter(|&&f| f == preset.grip_force_n).count();
    assert!(
        (5..=25).contains(&force_at_preset),
        "{force_at_preset} of 40 at the preset: {force:?}"
    );
    assert!(
        force.iter().all(|f| GRIP_FORCE_RANGE.contains(f)),
        "{force:?}"
    );
    let both_at_preset = tip
        .iter()
        .zip(&force)
        .filter(|&(&t, &f)| t == preset.mu_tip && f == preset.grip_force_n)
        .count();
    assert!(
        both_at_preset < at_preset.min(force_at_preset),
        "{tip:?} {force:?}"
    );

    // What plan warns of: the learned (wide world's) ranges' edges, and
    // the weight per area rather than the density alone.
    assert!(unlearned_physics(&preset).is_empty());
    let grippy = graspline_proto::PhysicalParams {
        mu_tip: 0.9,
        ..preset
    };
    let w = unlearned_physics(&grippy);
    assert!(w.len() == 1 && w[0].contains("tip friction 0.9"), "{w:?}");
    let thick = graspline_proto::PhysicalParams {
        thickness_m: 0.03,
        ..preset
    };
    let w = unlearned_physics(&thick);
    assert!(w.len() == 1 && w[0].contains("kg/m^2"), "{w:?}");
    let thick_plastic_as_thin_steel = graspline_proto::PhysicalParams {
        density_kg_m3: 1200.0,
        thickness_m: 0.1,
        ..preset
    };
    assert!(unlearned_physics(&thick_plastic_as_thin_steel).is_empty());
    let pneumatic = graspline_proto::PhysicalParams {
        grip_force_n: 150.0,
        ..preset
    };
    assert!(unlearned_physics(&pneumatic).is_empty());
    let hard = graspline_proto::PhysicalParams {
        grip_force_n: 400.0,
        ..preset
    };
    let w = unlearned_physics(&hard);
    assert!(w.len() == 1 && w[0].contains("grip force 400 N"), "{w:?}");
    assert!(graspline_sim::dataset::unlearned_mass(0.8).is_none());
    assert!(
        graspline_sim::dataset::unlearned_mass(3.0)
            .unwrap()
            .contains("3.00 kg")
    );
}

#[test]
fn a_wide_world_set_draws_forces_and_thicknesses_of_real_cells_under_a_kilogram() {
    use graspline_sim::dataset::{
        MU_TIP_RANGE, PhysicsWorld, WIDE_GRIP_FORCE_RANGE, WIDE_MAX_MASS_KG, WIDE_THICKNESS_RANGE_M,
    };
    let dir = temp_dir("wide");
    let mut spec = small(DatasetKind::Closing, 2);
    (spec.n_train, spec.n_test) = (60, 0);
    spec.world = PhysicsWorld::Wide;
    write_dataset(&spec, dir.path(), &|_| {}).unwrap();
    let mut columns: std::collections::BTreeMap<&str, Vec<f32>> = Default::default();
    for (name, bytes) in files(dir.path()) {
        if !name.starts_with("train-") {
            continue;
        }
        let st = SafeTensors::deserialize(&bytes).unwrap();
        for column in ["mu_tip", "thickness", "grip_force", "density", "part_area"] {
            let t = st.tensor(column).unwrap();
            columns.entry(column).or_default().extend(
                t.data()
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes(b.try_into().unwrap())),
            );
        }
    }
    let preset = graspline_proto::PhysicalParams::preset(graspline_proto::Material::Steel);
    let force = &columns["grip_force"];
    assert_eq!(force.len(), 60);
    assert!(
        force.iter().all(|f| WIDE_GRIP_FORCE_RANGE.contains(f)),
        "{force:?}"
    );
    // A third or so at the presets, and forces above 20 N among the rest.
    let at_preset = force.iter().filter(|&&f| f == preset.grip_force_n).count();
    assert!(
        (8..=35).contains(&at_preset),
        "{at_preset} of 60: {force:?}"
    );
    assert!(
        force.iter().filter(|&&f| f > 20.0).count() >= 5,
        "{force:?}"
    );
    let thickness = &columns["thickness"];
    assert!(
        thickness.iter().filter(|&&t| t != 0.005).count() >= 20,
        "{thickness:?}"
    );
    for i in 0..60 {
        let t = thickness[i];
        assert!(WIDE_THICKNESS_RANGE_M.contains(&t), "{t}");
        // The part's area (from its mask, to a pixel's edge) keeps it
        // under the kilogram.
        let mass = columns["part_area"][i] * t * columns["density"][i];
        assert!(mass <= WIDE_MAX_MASS_KG * 1.1, "sample {i}: {mass} kg");
        assert!(MU_TIP_RANGE.contains(&columns["mu_tip"][i]));
    }
    // Friction is drawn too, as --vary-friction draws it.
    let tips: std::collections::BTreeSet<u32> =
        columns["mu_tip"].iter().map(|m| m.to_bits()).collect();
    assert!(tips.len() > 10, "{tips:?}");
}

#[test]
fn a_set_balanced_per_physics_pairs_one_grasp_each_way_under_one_draw() {
    use graspline_sim::dataset::Balance;
    let write = |threads: usize| {
        let dir = temp_dir("pairs");
        let mut spec = small(DatasetKind::Lifting, threads);
        (spec.n_train, spec.n_test) = (30, 0);
        spec.vary_friction = true;
        spec.vary_force = true;
        spec.balance = Balance::PerPhysics;
        let manifest = write_dataset(&spec, dir.path(), &|_| {}).unwrap();
        assert_eq!(
            (manifest.train.positives, manifest.train.negatives),
            (15, 15)
        );
        let text = std::fs::read_to_string(dir.path().join("manifest.json")).unwrap();
        assert!(text.contains("\"balance\": \"per-physics\""), "{text}");
        files(dir.path())
    };
    let written = write(1);
    let (mut label, mut physics) = (Vec::new(), Vec::new());
    for (name, bytes) in &written {
        if !name.starts_with("train-") {
            continue;
        }
        let st = SafeTensors::deserialize(bytes).unwrap();
        let floats = |name: &str| -> Vec<u32> {
            let t = st.tensor(name).unwrap();
            t.data()
                .chunks_exact(4)
                .map(|b| u32::from_le_bytes(b.try_into().unwrap()))
                .collect()
        };
        label.extend_from_slice(st.tensor("label").unwrap().data());
        let (tip, table, force) = (floats("mu_tip"), floats("mu_table"), floats("grip_force"));
        physics.extend((0..tip.len()).map(|k| (tip[k], table[k], force[k])));
    }
    assert_eq!(label.len(), 30);
    for k in 0..15 {
        assert_eq!(
            (label[2 * k], label[2 * k + 1]),
            (1, 0),
            "pair {k}: {label:?}"
        );
        assert_eq!(physics[2 * k], physics[2 * k + 1], "pair {k}");
    }
    let draws: std::collections::BTreeSet<_> = physics.iter().collect();
    assert!(draws.len() > 5, "{physics:?}");
    // Pairs are drawn by index, not by thread.
    let strip = |f: Vec<(String, Vec<u8>)>| -> Vec<(String, Vec<u8>)> {
        f.into_iter()
            .filter(|(n, _)| n.ends_with(".safetensors"))
            .collect()
    };
    assert_eq!(strip(written), strip(write(2)));
}

#[test]
fn a_lifting_sets_whole_part_lies_where_the_images_show_the_part() {
    let dir = temp_dir("whole");
    let mut spec = small(DatasetKind::Lifting, 2);
    (spec.n_train, spec.n_test, spec.shard_size) = (0, 80, 80);
    write_dataset(&spec, dir.path(), &|_| {}).unwrap();
    let bytes = std::fs::read(dir.path().join("test-00000.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let floats = |name: &str| -> Vec<f32> {
        st.tensor(name)
            .unwrap()
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect()
    };
    let (area, before, after) = (
        floats("part_area"),
        floats("part_com_before"),
        floats("part_com"),
    );
    let side = 64;
    let fov = graspline_camera::GripperView::default().fov_m(0.002);
    let step = fov / side as f32;
    // The object plane's area and centroid in the gripper frame, m (None
    // for a part the view cuts).
    let seen = |plane: &[u8]| -> Option<(f32, [f32; 2])> {
        let edge = (0..side).any(|k| {
            [(k, 0), (k, side - 1), (0, k), (side - 1, k)]
                .iter()
                .any(|&(x, y)| plane[y * side + x] > 0)
        });
        let (mut m, mut sx, mut sy) = (0.0f32, 0.0f32, 0.0f32);
        for (i, &p) in plane.iter().enumerate() {
            let w = f32::from(p) / 255.0;
            m += w;
            sx += w * ((i % side) as f32 + 0.5);
            sy += w * ((i / side) as f32 + 0.5);
        }
        (!edge && m > 0.0).then(|| {
            let at = |s: f32| s / m * step - fov / 2.0;
            (m * step * step, [at(sx), at(sy)])
        })
    };
    let mut checked = 0;
    for (name, com, tolerance) in [("input", &after, 0.001), ("before", &before, 0.0015)] {
        let images = st.tensor(name).unwrap();
        for (i, image) in images.data().chunks_exact(2 * side * side).enumerate() {
            let Some((visible, centroid)) = seen(&image[side * side..]) else {
                continue;
            };
            checked += 1;
            let (x, y) = (com[2 * i], com[2 * i + 1]);
            assert!(
                (centroid[0] - x).abs() < tolerance && (centroid[1] - y).abs() < tolerance,
                "{name} {i}: the image's centroid {centroid:?} m, the set's {:?}",
                [x, y]
            );
            assert!(
                (visible / area[i] - 1.0).abs() < 0.15,
                "{name} {i}: {visible} m^2 seen, {} in the set",
                area[i]
            );
        }
    }
    // About a sixth of these grasps' images show the whole part.
    assert!(
        checked >= 16,
        "only {checked} of 160 images show their part whole"
    );
}

#[test]
fn a_held_out_test_split_draws_other_parts_and_its_manifest_says_so() {
    let write = |families: Families| {
        let dir = temp_dir("families");
        let mut spec = small(DatasetKind::Lifting, 2);
        (spec.n_train, spec.n_test) = (0, 6);
        spec.test_families = families;
        write_dataset(&spec, dir.path(), &|_| {}).unwrap();
        let manifest = std::fs::read_to_string(dir.path().join("manifest.json")).unwrap();
        (files(dir.path()), manifest)
    };
    let (own_files, own_manifest) = write(Families::Training);
    let (held_out, manifest) = write(Families::HeldOut);
    let m: serde_json::Value = serde_json::from_str(&manifest).unwrap();
    assert_eq!(m["spec"]["test_families"], "held-out", "{m}");
    let own: serde_json::Value = serde_json::from_str(&own_manifest).unwrap();
    assert_eq!(own["spec"]["test_families"], "training");
    let shard = |f: &[(String, Vec<u8>)]| -> Vec<u8> {
        f.iter()
            .find(|(n, _)| n.starts_with("test"))
            .map(|(_, b)| b.clone())
            .unwrap()
    };
    // Other kinds of part: other grasps, other images.
    assert_ne!(shard(&own_files), shard(&held_out));
}
