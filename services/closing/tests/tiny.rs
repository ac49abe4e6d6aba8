//! A tiny Closing network trained here on a tiny simulated dataset beats
//! chance on held-out parts; bad weights files and inputs get clear errors.

use graspline_closing::eval::{evaluate, evaluate_on};
use graspline_closing::net::{ClosingModel, SetOptions, train};
use graspline_closing::refine;
use graspline_nets::encoder::Physics;
use graspline_nets::train::TrainConfig;
use graspline_proto::{Material, TwoChannelImage};
use graspline_sim::dataset::{DatasetKind, DatasetSpec, write_dataset};
use tempfile::TempDir;

/// Half the training draws from the serving chain's images, as the
/// committed recipe's share does (a quarter) on a set this small.
const HALF_CEILING: SetOptions = SetOptions {
    ceiling_share: 0.5,
    closed_share: false,
};

/// The variables of a freshly initialised network of `width`.
fn untrained(width: usize) -> graspline_nets::VarMap {
    let vars = graspline_nets::VarMap::new();
    graspline_closing::net::ClosingNet::new(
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

/// A refiner of `width` with fresh weights, named as in a weights file.
fn untrained_refiner(width: usize) -> graspline_nets::VarMap {
    let vars = graspline_nets::VarMap::new();
    refine::ClosingRefiner::new(
        candle_nn::VarBuilder::from_varmap(
            &vars,
            candle_core::DType::F32,
            &candle_core::Device::Cpu,
        )
        .pp(refine::REFINER_PREFIX),
        width,
    )
    .unwrap();
    vars
}

/// Removed with everything in it when dropped, pass or fail.
fn dir(name: &str) -> TempDir {
    tempfile::Builder::new()
        .prefix(&format!("graspline-closing-{name}-"))
        .tempdir()
        .unwrap()
}

#[test]
fn a_tiny_network_learns_closed_from_pushed_out_and_the_motion() {
    let data = dir("tiny");
    let mut spec = DatasetSpec::new(DatasetKind::Closing, 3);
    (spec.n_train, spec.n_test) = (400, 100);
    write_dataset(&spec, data.path(), &|_| {}).unwrap();
    let config = TrainConfig {
        epochs: 6,
        batch: 32,
        ..TrainConfig::default()
    };
    let (vars, history) =
        train(data.path(), 4, &config, HALF_CEILING, None, &|_, _, _| {}).unwrap();
    assert!(history.validation[history.best] < history.validation[0] || history.best == 0);
    // Gone on from its own file at no learning rate, it is the kept
    // network: the same validation loss.
    let saved = data.path().join("first.safetensors");
    graspline_nets::weights::save(&vars, &saved, &graspline_closing::net::terms()).unwrap();
    let still = TrainConfig {
        epochs: 1,
        learning_rate: 0.0,
        ..config
    };
    let (_, again) = train(
        data.path(),
        4,
        &still,
        HALF_CEILING,
        Some(&saved),
        &|_, _, _| {},
    )
    .unwrap();
    let kept = history.validation[history.best];
    assert!(
        (again.validation[0] - kept).abs() < 1e-6 * kept.abs().max(1.0),
        "{again:?} {history:?}"
    );
    let model = ClosingModel::from_vars(&vars, 4).unwrap();
    let scores = evaluate(&model, data.path(), usize::MAX).unwrap();
    assert_eq!(scores.samples, 100);
    // Every sample is scored once per material, too.
    let per_material: usize = scores.by_density.values().map(|d| d.samples).sum();
    assert_eq!(per_material, 100, "{:?}", scores.by_density);
    assert!(
        scores
            .by_density
            .keys()
            .all(|d| [1200, 2700, 7850].contains(d)),
        "{:?}",
        scores.by_density
    );
    // Chance is MCC 0 on the balanced test split.
    assert!(scores.mcc > 0.2, "{scores:?}");
    assert!(scores.iou > 0.3, "{scores:?}");
    // The intervals are over the test split's parts, and the empty pixels
    // (most of each plane) match better than the covered ones.
    assert!((2..=scores.samples).contains(&scores.parts), "{scores:?}");
    for [lo, hi] in [scores.iou_interval, scores.mcc_interval] {
        assert!(lo <= hi && hi <= 1.0, "{scores:?}");
    }
    assert!(scores.iou_interval[1] > 0.3, "{scores:?}");
    assert!(
        scores.iou < scores.iou_mean_with_background && scores.iou_mean_with_background < 1.0,
        "{scores:?}"
    );
    // The simulator's own motion must explain the image after closing
    // better than no motion at all.
    assert!(scores.iou_ceiling > scores.iou_still + 0.1, "{scores:?}");
    // A gripper camera set scores from the serving chain's images too,
    // against the same truth, and those edges are coarser.
    let serving = scores.serving.as_ref().expect("gripper camera set");
    assert!(serving.mcc > 0.2, "{scores:?}");
    assert!(serving.iou_ceiling < scores.iou_ceiling, "{scores:?}");
    assert!(!scores.refined);
    // The training split scores the same way, as many samples as asked.
    let fit = evaluate_on(&model, data.path(), "train", 150).unwrap();
    assert_eq!(fit.samples, 150);
    assert_eq!(fit.tp + fit.fp + fit.fn_ + fit.tn, 150, "{fit:?}");

    // A refiner for that network, written into its weights file, is
    // served from it.
    let file = data.path().join("closing.safetensors");
    graspline_nets::weights::save(&vars, &file, &graspline_closing::net::terms()).unwrap();
    let base = refine::load_base(&file).unwrap();
    let (refiner, history) = refine::train(
        data.path(),
        &base,
        4,
        &config,
        HALF_CEILING,
        None,
        &|_, _, _| {},
    )
    .unwrap();
    assert!(
        history.validation.iter().all(|v| v.is_finite()),
        "{history:?}"
    );
    // Training goes on from a refiner in a file only where it has one.
    let no_refiner = refine::train(
        data.path(),
        &base,
        4,
        &config,
        HALF_CEILING,
        Some(&file),
        &|_, _, _| {},
    )
    .err()
    .expect("the first network's file has no refiner")
    .to_string();
    assert!(
        no_refiner.contains("closing.safetensors")
            && no_refiner.contains(refine::REFINER_TRAIN_COMMAND),
        "{no_refiner}"
    );
    refine::save_with_refiner(&file, &refiner, &file).unwrap();
    // Gone on from at no learning rate, it is the kept refiner: the same
    // validation loss.
    let still = TrainConfig {
        epochs: 1,
        learning_rate: 0.0,
        ..config
    };
    let (_, again) = refine::train(
        data.path(),
        &base,
        4,
        &still,
        HALF_CEILING,
        Some(&file),
        &|_, _, _| {},
    )
    .unwrap();
    let kept = history.validation[history.best];
    assert!(
        (again.validation[0] - kept).abs() < 1e-6 * kept.abs().max(1.0),
        "{again:?} {history:?}"
    );
    let served = ClosingModel::load(&file).unwrap();
    assert!(served.refined());
    let refined = evaluate(&served, data.path(), usize::MAX).unwrap();
    assert!(refined.refined && refined.samples == 100);
    // Served on two views of the first network and one of the refiner;
    // beside the scores, the first network alone on the same views.
    assert_eq!((served.views().len(), served.refiner_views().len()), (2, 1));
    assert_eq!((refined.mirrors, refined.refiner_mirrors), (2, 1));
    let first = evaluate(&served.without_refiner(), data.path(), usize::MAX).unwrap();
    assert!(!first.refined && first.mirrors == 2 && first.refiner_mirrors == 0);
    assert_eq!(refined.iou_unrefined, Some(first.iou), "{refined:?}");
    assert_eq!(refined.iou_object_unrefined, Some(first.iou_object));
    assert_eq!(scores.iou_unrefined, None);
    assert!(refined.mcc > 0.2 && refined.iou > 0.3, "{refined:?}");
    // A batch is served a few samples at a time; each sample's outcome is
    // what it would be alone, with the refiner and without.
    let split = graspline_nets::data::Split::open(data.path(), "test").unwrap();
    let (inputs, _) = split.u8s("input").unwrap();
    let physics = vec![Physics::preset(Material::Aluminium); inputs.len() / (2 * 64 * 64)];
    let idx: Vec<usize> = (0..13).collect();
    for model in [&served, &served.without_refiner()] {
        let together = model.predict_bytes(inputs, &physics, &idx).unwrap();
        for (&i, t) in idx.iter().zip(&together) {
            let alone = &model.predict_bytes(inputs, &physics, &[i]).unwrap()[0];
            let near = |a: f32, b: f32| (a - b).abs() < 1e-4;
            // The width is measured on the drawn image, where a rounding
            // difference can move an edge by a pixel (1.5 mm).
            assert!(
                near(t.p_closed, alone.p_closed)
                    && near(t.turn_rad, alone.turn_rad)
                    && near(t.shift_m[0], alone.shift_m[0])
                    && near(t.shift_m[1], alone.shift_m[1])
                    && (t.width_m - alone.width_m).abs() < 0.002,
                "sample {i}: {t:?} in a batch of 13, {alone:?} alone (refined: {})",
                model.refined()
            );
        }
    }
    // Retraining the first network writes a file without the refiner
    // (which was trained on the old one's errors).
    graspline_nets::weights::save(&vars, &file, &graspline_closing::net::terms()).unwrap();
    assert!(!ClosingModel::load(&file).unwrap().refined());
}

#[test]
fn a_set_made_before_the_path_was_recorded_is_refused_with_the_command_to_remake_it() {
    let data = dir("nopath");
    let mut spec = DatasetSpec::new(DatasetKind::Closing, 5);
    (spec.n_train, spec.n_test) = (40, 10);
    write_dataset(&spec, data.path(), &|_| {}).unwrap();
    let shard = data.path().join("train-00000.safetensors");
    let bytes = std::fs::read(&shard).unwrap();
    let set = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let kept: Vec<_> = set
        .tensors()
        .into_iter()
        .filter(|(n, _)| n != "path")
        .collect();
    assert!(kept.len() + 1 == set.len(), "the set had a path to drop");
    std::fs::write(&shard, safetensors::serialize(kept, None).unwrap()).unwrap();
    let config = TrainConfig {
        epochs: 1,
        ..TrainConfig::default()
    };
    let err = train(
        data.path(),
        4,
        &config,
        SetOptions::default(),
        None,
        &|_, _, _| {},
    )
    .err()
    .expect("no path to learn from")
    .to_string();
    assert!(
        err.contains("`path`") && err.contains("graspline sim dataset --kind closing"),
        "{err}"
    );
}

#[test]
fn a_closed_share_is_learned_only_from_a_set_that_has_one() {
    let config = TrainConfig {
        epochs: 1,
        batch: 16,
        ..TrainConfig::default()
    };
    let shares = SetOptions {
        closed_share: true,
        ..SetOptions::default()
    };
    let make = |runs: usize| {
        let data = dir("share");
        let mut spec = DatasetSpec::new(DatasetKind::Closing, 5);
        (spec.n_train, spec.n_test) = (40, 10);
        spec.closed_share_runs = runs;
        write_dataset(&spec, data.path(), &|_| {}).unwrap();
        data
    };
    let without = make(0);
    let err = train(without.path(), 4, &config, shares, None, &|_, _, _| {})
        .err()
        .expect("no closed share to learn from")
        .to_string();
    assert!(
        err.contains("closed_share") && err.contains("--closed-share-runs"),
        "{err}"
    );
    let with = make(2);
    let (vars, history) = train(with.path(), 4, &config, shares, None, &|_, _, _| {}).unwrap();
    assert!(
        history.validation.iter().all(|v| v.is_finite()),
        "{history:?}"
    );
    // The evaluation sets the model beside the simulator run with the
    // gripper moved, where the set has those runs.
    let model = ClosingModel::from_vars(&vars, 4).unwrap();
    assert!(
        evaluate(&model, without.path(), 10)
            .unwrap()
            .moved_gripper
            .is_none()
    );
    let scores = evaluate(&model, with.path(), 10).unwrap();
    let moved = scores.moved_gripper.expect("the set has closed shares");
    assert!(moved.unsure <= scores.samples, "{moved:?}");
    assert!((-1.0..=1.0).contains(&moved.mcc_simulator), "{moved:?}");
}

#[test]
fn missing_or_mismatched_weights_and_wrong_inputs_are_refused_by_name() {
    let d = dir("bad");
    let missing = ClosingModel::load(&d.path().join("none.safetensors")).unwrap_err();
    assert!(
        missing.to_string().contains("none.safetensors"),
        "{missing}"
    );
    std::fs::write(d.path().join("junk.safetensors"), b"junk").unwrap();
    let junk = ClosingModel::load(&d.path().join("junk.safetensors")).unwrap_err();
    assert!(
        junk.to_string().contains("not a safetensors file"),
        "{junk}"
    );
    // A width-4 network serves at width 4, read from the file, and a
    // refiner of width 2 beside it at 2.
    let vars = untrained(4);
    graspline_nets::weights::save(
        &vars,
        &d.path().join("w4.safetensors"),
        &graspline_closing::net::terms(),
    )
    .unwrap();
    assert!(
        !ClosingModel::load(&d.path().join("w4.safetensors"))
            .unwrap()
            .refined()
    );
    let mixed = d.path().join("mixed.safetensors");
    refine::save_with_refiner(
        &d.path().join("w4.safetensors"),
        &untrained_refiner(2),
        &mixed,
    )
    .unwrap();
    assert!(ClosingModel::load(&mixed).unwrap().refined());
    // Tensors of another network under the Closing terms: refused by the
    // name of the network that does not fit.
    let refiner_alone = d.path().join("refiner-alone.safetensors");
    let unprefixed = untrained_refiner(4)
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(name, var)| {
            let name = name.strip_prefix("refine.").unwrap().to_owned();
            (name, var.as_tensor().clone())
        })
        .collect();
    graspline_nets::weights::save_tensors(
        unprefixed,
        [graspline_nets::weights::recorded(
            &graspline_closing::net::terms(),
        )]
        .into(),
        &refiner_alone,
    )
    .unwrap();
    let wrong = ClosingModel::load(&refiner_alone).unwrap_err().to_string();
    assert!(
        wrong.contains("refiner-alone.safetensors")
            && wrong.contains("does not fit this network")
            && wrong.contains("graspline train closing`"),
        "{wrong}"
    );
    let first_as_refiner = graspline_nets::VarMap::new();
    graspline_closing::net::ClosingNet::new(
        candle_nn::VarBuilder::from_varmap(
            &first_as_refiner,
            candle_core::DType::F32,
            &candle_core::Device::Cpu,
        )
        .pp(refine::REFINER_PREFIX),
        4,
    )
    .unwrap();
    let twice = d.path().join("twice.safetensors");
    refine::save_with_refiner(&d.path().join("w4.safetensors"), &first_as_refiner, &twice).unwrap();
    let wrong = ClosingModel::load(&twice).unwrap_err().to_string();
    assert!(
        wrong.contains("twice.safetensors")
            && wrong.contains("does not fit this network")
            && wrong.contains("graspline train closing-refiner`"),
        "{wrong}"
    );
    // The same shapes on other terms (a scale changed since), or on none
    // recorded: refused, naming the term and the command.
    let mut stale_terms = graspline_closing::net::terms();
    stale_terms.terms = stale_terms.terms.replace("width / 0.08 m", "width / 0.1 m");
    let stale = d.path().join("stale.safetensors");
    graspline_nets::weights::save(&vars, &stale, &stale_terms).unwrap();
    let e = ClosingModel::load(&stale).unwrap_err().to_string();
    assert!(
        e.contains("stale.safetensors")
            && e.contains("\"outputs: closed logit, width / 0.1 m")
            && e.contains("\"outputs: closed logit, width / 0.08 m")
            && e.contains("graspline train closing`"),
        "{e}"
    );
    let bare = d.path().join("bare.safetensors");
    let tensors =
        candle_core::safetensors::load(d.path().join("w4.safetensors"), &candle_core::Device::Cpu)
            .unwrap();
    candle_core::safetensors::save(&tensors, &bare).unwrap();
    let e = ClosingModel::load(&bare).unwrap_err().to_string();
    assert!(
        e.contains("bare.safetensors") && e.contains("records no terms for a closing network"),
        "{e}"
    );
    // A refiner without its terms beside a first network with them.
    let refiner = untrained_refiner(4);
    let mut unrecorded = tensors.clone();
    for (name, var) in refiner.data().lock().unwrap().iter() {
        unrecorded.insert(name.clone(), var.as_tensor().clone());
    }
    let half = d.path().join("half.safetensors");
    graspline_nets::weights::save_tensors(
        unrecorded,
        [graspline_nets::weights::recorded(
            &graspline_closing::net::terms(),
        )]
        .into(),
        &half,
    )
    .unwrap();
    let e = ClosingModel::load(&half).unwrap_err().to_string();
    assert!(
        e.contains("records no terms for a closing-refiner network")
            && e.contains("graspline train closing-refiner`"),
        "{e}"
    );

    let model = ClosingModel::load(&d.path().join("w4.safetensors")).unwrap();
    let small = TwoChannelImage::new(32, 32).unwrap();
    let err = model
        .predict(&[&small], &[Physics::preset(Material::Steel)])
        .unwrap_err();
    assert!(err.to_string().contains("32 x 32"), "{err}");
    // Physics for every image: the camera cannot see it.
    let image = TwoChannelImage::new(64, 64).unwrap();
    let err = model
        .predict(&[&image, &image], &[Physics::preset(Material::Steel)])
        .unwrap_err();
    assert!(
        err.to_string().contains("physics for 1 of the 2 images"),
        "{err}"
    );
}

/// A candidate the way Lowering passes it on: a pose and a gripper image.
fn lowered(density_kg_m3: f32, index: u16) -> graspline_proto::Candidate {
    use graspline_proto::{
        Candidate, CandidateId, GripperPose, Material, ObjectId, PhysicalParams,
    };
    Candidate {
        id: CandidateId {
            object: ObjectId(1),
            index,
        },
        of: 2,
        point_px: [63.5, 63.5],
        m_per_px: 0.002,
        physics: PhysicalParams {
            density_kg_m3,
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
        // The whole part the network weighs: 2,000 mm^2 about the point.
        part: Some(graspline_proto::PartExtent {
            area_m2: 0.002,
            com_px: [63.5, 63.5],
        }),
        clearance_m: graspline_proto::DEFAULT_CLEARANCE_M,
        tips: Default::default(),
    }
}

#[test]
fn a_candidate_whose_density_or_scale_the_network_cannot_read_is_refused_and_the_rest_decided() {
    use graspline_closing::stage::ClosingStage;
    use graspline_proto::{ReasonCode, Verdict};
    let vars = untrained(4);
    let stage = ClosingStage::new(ClosingModel::from_vars(&vars, 4).unwrap());
    // Seen from 1 mm/px, the view shows half the world the network knows.
    let finer = graspline_proto::Candidate {
        m_per_px: 0.001,
        ..lowered(2700.0, 2)
    };
    // A candidate without its whole part cannot be weighed.
    let unweighed = graspline_proto::Candidate {
        part: None,
        ..lowered(2700.0, 3)
    };
    let verdicts = stage.decide(&[lowered(f32::NAN, 0), lowered(2700.0, 1), finer, unweighed]);
    let Verdict::Drop(refused) = &verdicts[3] else {
        panic!(
            "a candidate without its part must be refused: {:?}",
            verdicts[3]
        )
    };
    assert_eq!(refused.reason, ReasonCode::InvalidCandidate);
    assert!(
        refused.detail.contains("no whole-part extent"),
        "{}",
        refused.detail
    );
    let Verdict::Drop(refused) = &verdicts[0] else {
        panic!("a NaN density must be refused: {:?}", verdicts[0])
    };
    assert_eq!(refused.reason, ReasonCode::InvalidCandidate);
    assert!(refused.detail.contains("density NaN"), "{}", refused.detail);
    let Verdict::Drop(refused) = &verdicts[2] else {
        panic!(
            "a view from another scale must be refused: {:?}",
            verdicts[2]
        )
    };
    assert_eq!(refused.reason, ReasonCode::InvalidCandidate);
    assert!(
        refused.detail.contains("at 1.00 mm/px"),
        "{}",
        refused.detail
    );
    // The other candidate of the batch is decided by the network.
    match &verdicts[1] {
        Verdict::Drop(d) => assert_eq!(d.reason, ReasonCode::PushedOut, "{d:?}"),
        other => assert!(matches!(other, Verdict::Pass(_)), "{other:?}"),
    }
}
