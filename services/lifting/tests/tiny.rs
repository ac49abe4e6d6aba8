//! A tiny Lifting network trained here on a tiny simulated dataset beats
//! chance on held-out parts; bad weights files and inputs get clear errors.

use graspline_lifting::eval::evaluate;
use graspline_lifting::net::{LiftingModel, PredictedMix, confusion, train};
use graspline_nets::data::Split;
use graspline_nets::encoder::Physics;
use graspline_nets::train::TrainConfig;
use graspline_nets::whole::WholePart;
use graspline_proto::{Material, TwoChannelImage};
use graspline_sim::dataset::{DatasetKind, DatasetSpec, write_dataset};
use tempfile::TempDir;

/// The variables of a freshly initialised network of `width`.
fn untrained(width: usize) -> graspline_nets::VarMap {
    let vars = graspline_nets::VarMap::new();
    graspline_lifting::net::LiftingNet::new(
        candle_nn::VarBuilder::from_varmap(
            &vars,
            candle_core::DType::F32,
            &candle_core::Device::Cpu,
        ),
        width,
    )
    .unwrap();
    vars
}

/// Removed with everything in it when dropped, pass or fail.
fn dir(name: &str) -> TempDir {
    tempfile::Builder::new()
        .prefix(&format!("graspline-lifting-{name}-"))
        .tempdir()
        .unwrap()
}

#[test]
fn a_tiny_network_tells_held_from_slipped_better_than_chance() {
    let data = dir("tiny");
    let mut spec = DatasetSpec::new(DatasetKind::Lifting, 3);
    (spec.n_train, spec.n_test) = (400, 100);
    write_dataset(&spec, data.path(), &|_| {}).unwrap();
    let config = TrainConfig {
        epochs: 6,
        batch: 32,
        ..TrainConfig::default()
    };
    // Predicted images are refused unless there is one per sample...
    let train_split = Split::open(data.path(), "train").unwrap();
    let (inputs, _) = train_split.u8s("input").unwrap();
    let parts = WholePart::of_split(&train_split, data.path(), "part_com").unwrap();
    let short = PredictedMix {
        images: &inputs[..inputs.len() / 2],
        parts: &parts,
        share: 0.5,
    };
    let Err(err) = train(data.path(), 4, &config, Some(short), None, &|_, _, _| {}) else {
        panic!("half the predicted images were accepted");
    };
    assert!(err.to_string().contains("predicted image bytes"), "{err}");
    // ...and drawn for half the samples here (the simulator's own images
    // stand in for a Closing network's, whose weights this test lacks).
    let mix = PredictedMix {
        images: inputs,
        parts: &parts,
        share: 0.5,
    };
    let (vars, _) = train(data.path(), 4, &config, Some(mix), None, &|_, _, _| {}).unwrap();
    let model = LiftingModel::from_vars(&vars, 4).unwrap();
    let test = Split::open(data.path(), "test").unwrap();
    let (images, _) = test.u8s("input").unwrap();
    let (labels, _) = test.u8s("label").unwrap();
    let physics = Physics::of_split(&test, data.path(), "Lifting").unwrap();
    let whole = WholePart::of_split(&test, data.path(), "part_com").unwrap();
    let c = confusion(&model, images, &physics, &whole, labels).unwrap();
    assert_eq!(c.tp + c.fp + c.fn_ + c.tn, 100);
    assert!(c.mcc() > 0.2, "{c:?} mcc {}", c.mcc());
    // The eval scores the same decisions, and splits them up whole: the
    // simulator's images after closing standing in for predicted ones
    // score the same.
    let after = images.to_vec();
    let scores = evaluate(&model, data.path(), &|_, _, _| {
        Ok((after.clone(), whole.clone()))
    })
    .unwrap();
    assert_eq!(scores.on_sim, c);
    assert_eq!(scores.predicted, c);
    assert_eq!(scores.mcc_interval, scores.mcc_on_predicted_interval);
    let per_material: u32 = scores.by_density.values().map(|d| d.samples).sum();
    assert_eq!(per_material, 100, "{scores:?}");
    assert!(
        scores.past_the_edge <= 100 && (2..=44).contains(&scores.parts),
        "{scores:?}"
    );
    // A batch is served a few samples at a time; each sample's
    // probability is what it would be alone.
    let idx: Vec<usize> = (0..13).collect();
    let together = model.predict_bytes(images, &physics, &whole, &idx).unwrap();
    for (&i, p) in idx.iter().zip(&together) {
        let alone = model.predict_bytes(images, &physics, &whole, &[i]).unwrap()[0];
        assert!(
            (p - alone).abs() < 1e-5,
            "sample {i}: {p} in a batch of 13, {alone} alone"
        );
    }
}

#[test]
fn missing_or_mismatched_weights_and_wrong_inputs_are_refused_by_name() {
    let d = dir("bad");
    let missing = LiftingModel::load(&d.path().join("none.safetensors")).unwrap_err();
    assert!(
        missing.to_string().contains("none.safetensors"),
        "{missing}"
    );
    let vars = untrained(4);
    graspline_nets::weights::save(
        &vars,
        &d.path().join("w4.safetensors"),
        &graspline_lifting::net::terms(),
    )
    .unwrap();
    // It serves at the width it was trained at; a head of another shape
    // does not fit.
    LiftingModel::load(&d.path().join("w4.safetensors")).unwrap();
    let mut tensors: std::collections::HashMap<_, _> = vars
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(name, var)| (name.clone(), var.as_tensor().clone()))
        .collect();
    let head = &tensors["head.weight"];
    let (rows, cols) = head.dims2().unwrap();
    let other = candle_core::Tensor::zeros((rows + 1, cols), head.dtype(), head.device()).unwrap();
    tensors.insert("head.weight".into(), other);
    let wrong_head = d.path().join("head.safetensors");
    graspline_nets::weights::save_tensors(
        tensors,
        [graspline_nets::weights::recorded(
            &graspline_lifting::net::terms(),
        )]
        .into(),
        &wrong_head,
    )
    .unwrap();
    let wrong = LiftingModel::load(&wrong_head).unwrap_err().to_string();
    assert!(
        wrong.contains("head.safetensors")
            && wrong.contains("does not fit this network")
            && wrong.contains("graspline train lifting`"),
        "{wrong}"
    );
    // The same shapes read at another whole-part scale: refused by the
    // term that differs.
    let mut stale_terms = graspline_lifting::net::terms();
    stale_terms.terms = stale_terms
        .terms
        .replace("area / 0.01 m^2", "area / 0.001 m^2");
    let stale = d.path().join("stale.safetensors");
    graspline_nets::weights::save(&vars, &stale, &stale_terms).unwrap();
    let e = LiftingModel::load(&stale).unwrap_err().to_string();
    assert!(
        e.contains("stale.safetensors")
            && e.contains("\"whole part: area / 0.001 m^2")
            && e.contains("graspline train lifting`"),
        "{e}"
    );
    let model = LiftingModel::load(&d.path().join("w4.safetensors")).unwrap();
    let part = WholePart {
        area_m2: 0.002,
        com_m: [0.0, 0.01],
    };
    let err = model
        .predict(
            &[&TwoChannelImage::new(48, 64).unwrap()],
            &[Physics::preset(Material::Steel)],
            &[part],
        )
        .unwrap_err();
    assert!(err.to_string().contains("48 x 64"), "{err}");
    let image = TwoChannelImage::new(64, 64).unwrap();
    let steel = Physics::preset(Material::Steel);
    let err = model
        .predict(&[&image, &image], &[steel], &[part, part])
        .unwrap_err();
    assert!(
        err.to_string()
            .contains("physics for 1 and whole-part extents for 2 of the 2 images"),
        "{err}"
    );
    let err = model
        .predict(&[&image, &image], &[steel, steel], &[part])
        .unwrap_err();
    assert!(
        err.to_string()
            .contains("whole-part extents for 1 of the 2"),
        "{err}"
    );
    // A set made before the whole part was written says how to remake it.
    let old = dir("old-set");
    let mut spec = DatasetSpec::new(DatasetKind::Lifting, 5);
    (spec.n_train, spec.n_test) = (0, 4);
    write_dataset(&spec, old.path(), &|_| {}).unwrap();
    let shard = old.path().join("test-00000.safetensors");
    let bytes = std::fs::read(&shard).unwrap();
    let kept = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let views: Vec<_> = kept
        .tensors()
        .into_iter()
        .filter(|(name, _)| name != "part_area")
        .collect();
    std::fs::write(&shard, safetensors::serialize(views, None).unwrap()).unwrap();
    let test = Split::open(old.path(), "test").unwrap();
    let err = WholePart::of_split(&test, old.path(), "part_com").unwrap_err();
    assert!(
        err.to_string().contains("no \"part_area\"")
            && err
                .to_string()
                .contains("graspline sim dataset --kind lifting"),
        "{err}"
    );
}

#[test]
fn a_candidate_whose_density_or_scale_the_network_cannot_read_is_refused_by_name() {
    use graspline_lifting::stage::LiftingStage;
    use graspline_proto::{
        Candidate, CandidateId, GripperPose, Material, ObjectId, PhysicalParams, ReasonCode,
        Verdict,
    };
    let vars = untrained(4);
    let stage = LiftingStage::new(LiftingModel::from_vars(&vars, 4).unwrap());
    let candidate = Candidate {
        id: CandidateId {
            object: ObjectId(1),
            index: 0,
        },
        of: 1,
        point_px: [63.5, 63.5],
        m_per_px: 0.002,
        physics: PhysicalParams {
            density_kg_m3: -1.0,
            ..PhysicalParams::preset(Material::Custom)
        },
        patch: None,
        pose: Some(GripperPose {
            b_m: 0.04,
            theta_rad: 0.0,
            t_m: 0.0,
        }),
        image: Some(TwoChannelImage::new(64, 64).unwrap()),
        evidence: Vec::new(),
        route: Default::default(),
        attempt: 0,
        group: 1,
        part: Some(graspline_proto::PartExtent {
            area_m2: 0.002,
            com_px: [60.0, 63.5],
        }),
        clearance_m: graspline_proto::DEFAULT_CLEARANCE_M,
        tips: Default::default(),
    };
    // Seen from 1 mm/px, the view shows half the world the network knows.
    let finer = Candidate {
        m_per_px: 0.001,
        physics: PhysicalParams::preset(Material::Steel),
        ..candidate.clone()
    };
    let verdicts = stage.decide(&[candidate, finer]);
    let Verdict::Drop(refused) = &verdicts[0] else {
        panic!("a negative density must be refused: {:?}", verdicts[0])
    };
    assert_eq!(refused.reason, ReasonCode::InvalidCandidate);
    assert!(refused.detail.contains("density -1"), "{}", refused.detail);
    let Verdict::Drop(refused) = &verdicts[1] else {
        panic!(
            "a view from another scale must be refused: {:?}",
            verdicts[1]
        )
    };
    assert_eq!(refused.reason, ReasonCode::InvalidCandidate);
    assert!(
        refused.detail.contains("at 1.00 mm/px") && refused.detail.contains("2.00 mm/px"),
        "{}",
        refused.detail
    );
}
