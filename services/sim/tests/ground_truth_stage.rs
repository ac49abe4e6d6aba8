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
        (0.03..0.034).contains(&pose.b_m),
        "smallest opening across the 3 cm side: {pose:?}"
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
