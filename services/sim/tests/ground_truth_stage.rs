//! The simulator standing in for each learned stage: candidates in,
//! pipeline messages out.

use graspline_camera::CeilingCamera;
use graspline_geometry::math::{Point, Real};
use graspline_geometry::{Polygon, ShapeLimits};
use graspline_proto::{
    Candidate, CandidateId, Material, ObjectId, PhysicalParams, ReasonCode, Stage,
};
use graspline_sim::{GroundTruth, Part, PlacedPart, Verdict};

fn rect(w: Real, h: Real) -> Part {
    let (x, y) = (w / 2.0, h / 2.0);
    Part {
        family: None,
        polygon: Polygon::new(
            vec![
                Point::new(-x, -y),
                Point::new(x, -y),
                Point::new(x, y),
                Point::new(-x, y),
            ],
            &ShapeLimits::default(),
        )
        .unwrap(),
        physics: PhysicalParams::preset(Material::Aluminium),
    }
}

fn twin_with(part: &Part, id: u64) -> GroundTruth {
    let camera = CeilingCamera::default();
    let mut twin = GroundTruth::default();
    twin.insert(
        ObjectId(id),
        PlacedPart::new(part, &camera.centred(), camera),
    );
    twin
}

fn candidate_at_centre(id: u64) -> Candidate {
    Candidate {
        id: CandidateId {
            object: ObjectId(id),
            index: 0,
        },
        of: 1,
        // Pixel 63.5 is the image centre: 64 px * 2 mm = 0.128 m.
        point_px: [63.5, 63.5],
        m_per_px: 0.002,
        physics: PhysicalParams::preset(Material::Aluminium),
        patch: None,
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

#[test]
fn a_narrow_part_passes_all_three_steps_and_is_accepted_at_its_centre() {
    let twin = twin_with(&rect(0.03, 0.06), 1);
    let Verdict::Pass(lowered) = twin.lowering(&candidate_at_centre(1)) else {
        panic!("lowering should pass")
    };
    let pose = lowered.pose.expect("lowering sets the pose");
    assert!(
        (0.034 - 1e-5..0.038).contains(&pose.b_m),
        "smallest opening across the 3 cm side, 2 mm clear of each edge: {pose:?}"
    );
    let image = lowered.image.as_ref().expect("the image after lowering");
    assert_eq!((image.width(), image.height()), (64, 64));
    let Verdict::Pass(closed) = twin.closing(&lowered) else {
        panic!("closing should pass")
    };
    assert!(
        closed
            .evidence
            .iter()
            .any(|e| e.stage == Stage::Closing && e.name == "final_width_m")
    );
    let Verdict::Accept(grasp) = twin.lifting(&closed) else {
        panic!("lifting should accept")
    };
    assert!(
        (grasp.grasp_m[0] - 0.128).abs() < 0.002 && (grasp.grasp_m[1] - 0.128).abs() < 0.002,
        "{grasp:?}"
    );
    assert!((grasp.grasp_px[0] - 63.5).abs() < 1.0, "{grasp:?}");
}

#[test]
fn a_part_wider_than_b_max_every_way_drops_at_lowering_with_its_evidence() {
    let twin = twin_with(&rect(0.09, 0.09), 2);
    let Verdict::Drop(event) = twin.lowering(&candidate_at_centre(2)) else {
        panic!("a 9 cm square cannot be straddled by an 8 cm opening")
    };
    assert_eq!(event.reason, ReasonCode::NoCollisionFreePose);
    assert_eq!(event.stage, Stage::Lowering);
    let overlap = event
        .evidence
        .iter()
        .find(|e| e.name == "min_overlap_px")
        .unwrap();
    assert!(overlap.value > 0.0, "{event:?}");
}

#[test]
fn a_candidate_without_a_pose_is_refused_by_closing_and_lifting() {
    let twin = twin_with(&rect(0.03, 0.06), 3);
    for verdict in [
        twin.closing(&candidate_at_centre(3)),
        twin.lifting(&candidate_at_centre(3)),
    ] {
        let Verdict::Drop(event) = verdict else {
            panic!("must refuse")
        };
        assert_eq!(event.reason, ReasonCode::InvalidCandidate);
        assert!(event.detail.contains("no gripper pose"), "{}", event.detail);
    }
    let Verdict::Drop(event) = twin.lowering(&candidate_at_centre(99)) else {
        panic!("unknown object")
    };
    assert_eq!(event.reason, ReasonCode::InvalidCandidate);
}

#[test]
fn the_twins_lowering_keeps_the_candidates_clearance_from_the_exact_outline() {
    let twin = twin_with(&rect(0.03, 0.06), 4);
    let opening = |clearance_m: f32| {
        let mut c = candidate_at_centre(4);
        c.clearance_m = clearance_m;
        let Verdict::Pass(lowered) = twin.lowering(&c) else {
            panic!("lowering should pass at {clearance_m}")
        };
        let kept = lowered
            .evidence
            .iter()
            .find(|e| e.name == "clearance_kept_m")
            .unwrap()
            .value;
        assert!(kept >= clearance_m - 1e-5, "{clearance_m}: kept {kept}");
        lowered.pose.unwrap().b_m
    };
    // Across the 3 cm side: 2C wider, exactly (the grid's angle is 0).
    let grown = opening(0.003) - opening(0.0);
    assert!((grown - 0.006).abs() < 1e-5, "{grown}");
    // A pose given on the candidate is judged with its clearance: the
    // tips 1 mm off each edge are free without one, not with 2 mm.
    let mut c = candidate_at_centre(4);
    c.pose = Some(graspline_proto::GripperPose {
        b_m: 0.032,
        theta_rad: 0.0,
        t_m: 0.0,
    });
    let Verdict::Drop(d) = twin.lowering(&c) else {
        panic!("1 mm is less than the 2 mm clearance")
    };
    assert!(d.detail.contains("keeping 2.0 mm clear"), "{}", d.detail);
    c.clearance_m = 0.0;
    assert!(matches!(twin.lowering(&c), Verdict::Pass(_)));
}
