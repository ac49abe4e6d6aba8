//! The Lowering stage with the committed model and with the exact twin:
//! a narrow part passes, a part wider than the gripper drops with its
//! reason and evidence, malformed candidates are refused by name.

use std::sync::{Arc, OnceLock};

use graspline_lowering::bits::TipTable;
use graspline_lowering::elm::{Elm, default_model_path};
use graspline_lowering::search::Optimiser;
use graspline_lowering::stage::LoweringStage;
use graspline_proto::{
    BinaryMask, Candidate, CandidateId, Material, ObjectId, PhysicalParams, ReasonCode, Stage,
    Verdict,
};

fn candidate(patch: Option<BinaryMask>, m_per_px: f32) -> Candidate {
    Candidate {
        id: CandidateId {
            object: ObjectId(9),
            index: 4,
        },
        of: 30,
        point_px: [64.0, 64.0],
        m_per_px,
        physics: PhysicalParams::preset(Material::Steel),
        patch,
        pose: None,
        image: None,
        evidence: Vec::new(),
        route: Default::default(),
        attempt: 0,
        group: 1,
        part: None,
        clearance_m: graspline_proto::DEFAULT_CLEARANCE_M,
        tips: Default::default(),
    }
}

fn with_clearance(mut c: Candidate, clearance_m: f32) -> Candidate {
    c.clearance_m = clearance_m;
    c
}

fn evidence(c: &Candidate, name: &str) -> f32 {
    c.evidence
        .iter()
        .find(|e| e.stage == Stage::Lowering && e.name == name)
        .unwrap_or_else(|| panic!("no {name} in {:?}", c.evidence))
        .value
}

fn pass(stage: &LoweringStage, c: &Candidate) -> Candidate {
    match stage.process(c) {
        Verdict::Pass(c) => *c,
        other => panic!("{}: {other:?}", stage.name()),
    }
}

/// The committed model and its tip table, built once for every test.
fn model() -> (Arc<Elm>, Arc<TipTable>) {
    static MODEL: OnceLock<(Arc<Elm>, Arc<TipTable>)> = OnceLock::new();
    MODEL
        .get_or_init(|| {
            let elm = Elm::load(&default_model_path()).expect("the committed model loads");
            let table = TipTable::for_elm(&elm);
            (Arc::new(elm), Arc::new(table))
        })
        .clone()
}

fn stages() -> Vec<LoweringStage> {
    let (elm, table) = model();
    vec![
        LoweringStage::learned_shared(elm.clone(), table.clone(), Optimiser::Nsga2),
        LoweringStage::learned_shared(elm, table, Optimiser::Gde3),
        LoweringStage::exact(),
    ]
}

/// A 3 cm wide bar, 4 cm long, free space all round.
fn narrow() -> BinaryMask {
    BinaryMask::from_fn(51, 51, |u, v| u.abs_diff(25) <= 7 && v.abs_diff(25) <= 10).unwrap()
}

#[test]
fn a_part_narrower_than_the_gripper_passes_with_a_pose_and_the_gripper_image() {
    for stage in stages() {
        match stage.process(&candidate(Some(narrow()), 0.002)) {
            Verdict::Pass(c) => {
                let pose = c.pose.expect("a pose");
                // 15 px = 3 cm across one way, 21 px = 4.2 cm the other.
                assert!(
                    (0.028..=0.08).contains(&pose.b_m),
                    "{}: {pose:?}",
                    stage.name()
                );
                assert!(pose.t_m.abs() <= pose.b_m / 2.0 + 1e-6);
                let image = c.image.expect("the gripper view for Closing");
                assert_eq!((image.width(), image.height()), (64, 64));
                assert!(image.gripper().iter().any(|&g| g > 0));
                assert!(image.object().iter().any(|&o| o > 0));
                assert!(
                    c.evidence
                        .iter()
                        .any(|e| e.stage == Stage::Lowering && e.name == "b_m")
                );
            }
            other => panic!("{}: {other:?}", stage.name()),
        }
    }
}

#[test]
fn a_part_wider_than_the_gripper_drops_with_its_reason_and_the_opening_it_needs() {
    // 10 cm x 10 cm: no opening up to 8 cm clears it, every way.
    let wide = BinaryMask::from_fn(51, 51, |_, _| true).unwrap();
    for stage in stages() {
        match stage.process(&candidate(Some(wide.clone()), 0.002)) {
            Verdict::Drop(d) => {
                assert_eq!(
                    d.reason,
                    ReasonCode::NoCollisionFreePose,
                    "{}",
                    stage.name()
                );
                assert_eq!(d.stage, Stage::Lowering);
                let value = |n: &str| d.evidence.iter().find(|e| e.name == n).map(|e| e.value);
                assert!(value("min_collision_px").unwrap() > 0.0, "{d:?}");
                assert!(value("needed_b_m").unwrap() > 0.08, "{d:?}");
                assert!(d.detail.contains("needs an opening"), "{}", d.detail);
            }
            other => panic!("{}: {other:?}", stage.name()),
        }
    }
}

#[test]
fn malformed_candidates_are_dropped_as_invalid_with_what_is_wrong() {
    let cases = [
        (candidate(None, 0.002), "no ceiling patch"),
        (
            candidate(
                Some(BinaryMask::from_fn(31, 31, |_, _| true).unwrap()),
                0.002,
            ),
            "31 x 31",
        ),
        (
            candidate(Some(BinaryMask::new(51, 51).unwrap()), 0.002),
            "no object pixel",
        ),
        (candidate(Some(narrow()), f32::NAN), "not a positive number"),
        (
            with_clearance(candidate(Some(narrow()), 0.002), -0.001),
            "clearance -0.001 m",
        ),
        (
            with_clearance(candidate(Some(narrow()), 0.002), f32::NAN),
            "clearance NaN m",
        ),
        (
            with_clearance(candidate(Some(narrow()), 0.002), 1.0),
            "clearance 1 m",
        ),
    ];
    for stage in stages() {
        for (c, says) in &cases {
            match stage.process(c) {
                Verdict::Drop(d) => {
                    assert_eq!(d.reason, ReasonCode::InvalidCandidate);
                    assert!(d.detail.contains(says), "{}: {}", stage.name(), d.detail);
                }
                other => panic!("{}: {other:?}", stage.name()),
            }
        }
    }
    // The model knows its scale; the twin does not need one.
    let coarse = candidate(Some(narrow()), 0.004);
    let [nsga2, _, exact] = &stages()[..] else {
        unreachable!()
    };
    match nsga2.process(&coarse) {
        Verdict::Drop(d) => assert!(d.detail.contains("trained at 2.00 mm/px"), "{}", d.detail),
        other => panic!("{other:?}"),
    }
    assert!(matches!(exact.process(&coarse), Verdict::Pass(_)));
}

#[test]
fn a_replayed_candidate_gets_the_same_answer() {
    let (elm, table) = model();
    let stage = LoweringStage::learned_shared(elm, table, Optimiser::Nsga2);
    let c = candidate(Some(narrow()), 0.002);
    assert_eq!(stage.process(&c), stage.process(&c));
}

#[test]
fn the_twins_opening_grows_by_twice_the_clearance_across_an_edge() {
    let exact = LoweringStage::exact();
    let at = |clearance_m: f32| {
        pass(
            &exact,
            &with_clearance(candidate(Some(narrow()), 0.002), clearance_m),
        )
    };
    let b = |c: &Candidate| c.pose.unwrap().b_m;
    for clearance_m in [0.001, 0.002, 0.004] {
        let grown = b(&at(clearance_m)) - b(&at(0.0));
        assert!(
            (grown - 2.0 * clearance_m).abs() <= 1e-4,
            "{clearance_m}: {grown}"
        );
    }
}

#[test]
fn every_stage_keeps_the_clearance_and_says_what_it_kept() {
    for stage in stages() {
        let kept = pass(&stage, &candidate(Some(narrow()), 0.002));
        assert_eq!(evidence(&kept, "clearance_m"), 0.002);
        let measured = evidence(&kept, "clearance_kept_m");
        // The twin exactly; the learned search to its guard ELM's images
        // and lattice (a pixel centre on a tip's edge may be mispredicted,
        // a tip snapped by a quarter pixel).
        let least = if stage.name() == "exact" {
            0.002 - 1e-5
        } else {
            0.0017
        };
        assert!(
            measured >= least,
            "{}: kept {measured} at {:?}",
            stage.name(),
            kept.pose
        );
    }
}

/// A 22 mm bar between two walls, each 5 px (10 mm) away: a 10 mm tip
/// fits the slots, a tip and twice a 2 mm clearance does not.
/// A bar 11 px (22 mm) wide between two slots whose pixel centres are
/// 9 px (18 mm) apart: a 10 mm tip fits at no clearance (it keeps 1.5 px
/// from the part pixels, where the real edge may lie: 16 mm) but not at
/// 2 mm (20 mm).
fn slotted() -> BinaryMask {
    BinaryMask::from_fn(51, 51, |u, _| u.abs_diff(25) <= 5 || u.abs_diff(25) >= 14).unwrap()
}

#[test]
fn a_slot_narrower_than_a_tip_and_twice_the_clearance_is_refused_at_lowering() {
    let exact = LoweringStage::exact();
    let snug = pass(
        &exact,
        &with_clearance(candidate(Some(slotted()), 0.002), 0.0),
    );
    // 20 mm between the bar's outer pixel centres, 3 mm each side.
    assert!(snug.pose.unwrap().b_m < 0.0265, "{:?}", snug.pose);
    for stage in stages() {
        match stage.process(&candidate(Some(slotted()), 0.002)) {
            Verdict::Drop(d) => {
                assert_eq!(d.stage, Stage::Lowering);
                assert_eq!(
                    d.reason,
                    ReasonCode::NoCollisionFreePose,
                    "{}",
                    stage.name()
                );
                assert!(d.detail.contains("keeping 2.0 mm clear"), "{}", d.detail);
                let clearance = d.evidence.iter().find(|e| e.name == "clearance_m");
                assert_eq!(clearance.map(|e| e.value), Some(0.002), "{d:?}");
            }
            other => panic!("{}: {other:?}", stage.name()),
        }
    }
}

#[test]
fn each_candidate_is_searched_with_the_tips_it_carries() {
    // A 5 x 3 cm block: the design gripper (b_max 80 mm) takes it across
    // either side; a gripper opening to 40 mm only across its 30 mm side,
    // and one opening to 30 mm not at all. The learned stages build an ELM
    // for each gripper's tips.
    let block =
        BinaryMask::from_fn(51, 51, |u, v| u.abs_diff(25) <= 12 && v.abs_diff(25) <= 7).unwrap();
    let tips = |b_max_m: f32| graspline_proto::TipGeometry {
        tip_depth_m: 0.006,
        tip_width_m: 0.03,
        b_max_m,
    };
    for stage in stages() {
        let mut c = candidate(Some(block.clone()), 0.002);
        c.tips = tips(0.04);
        let passed = pass(&stage, &c);
        let b = passed.pose.unwrap().b_m;
        assert!((0.03..=0.04 + 1e-6).contains(&b), "{}: b {b}", stage.name());
        assert!((evidence(&passed, "b_m") - b).abs() < 1e-6);
        c.tips = tips(0.03);
        match stage.process(&c) {
            Verdict::Drop(d) => {
                assert_eq!(d.reason, ReasonCode::NoCollisionFreePose, "{d:?}");
                assert!(d.detail.contains("b_max = 0.030 m"), "{}", d.detail);
            }
            other => panic!("{}: {other:?}", stage.name()),
        }
        // Tips the ceiling patch cannot show are refused, not searched.
        c.tips = tips(0.095);
        match stage.process(&c) {
            Verdict::Drop(d) => {
                assert_eq!(d.reason, ReasonCode::InvalidCandidate, "{d:?}");
                assert!(d.detail.contains("ceiling patch"), "{}", d.detail);
            }
            other => panic!("{}: {other:?}", stage.name()),
        }
    }
}

#[test]
fn a_pose_past_the_paper_s_patch_is_found_where_the_patch_shows_it() {
    // A bar 60 mm across (x) and far longer than b_max the other way; the
    // candidate (the patch's centre) sits 10 mm in from its left edge. The
    // one pose closes across x with the gripper shifted about 2 cm right:
    // its right tip ends about 65 mm out, past the 51 px patch's 51 mm.
    let bar = |side: u32| {
        let c = side / 2;
        BinaryMask::from_fn(side, side, move |u, _| u + 5 >= c && u < c + 25).unwrap()
    };
    for stage in stages() {
        let c = candidate(Some(bar(51)), 0.002);
        assert!(
            matches!(stage.process(&c), Verdict::Drop(_)),
            "{}: the 51 px patch shows no room for the right tip",
            stage.name()
        );
        let wide = pass(&stage, &candidate(Some(bar(71)), 0.002));
        let pose = wide.pose.expect("a pose");
        assert!(
            (0.06..=0.08).contains(&pose.b_m) && pose.t_m > 0.01,
            "{}: {pose:?}",
            stage.name()
        );
        assert!(pose.theta_rad.cos().abs() > 0.95, "{pose:?}");
        if stage.name() != "exact" {
            assert_eq!(evidence(&wide, "wide_view_exact"), 1.0);
        }
    }
}
