//! Deterministic example messages for tests, benches and docs. Each takes a
//! sequence number so that a receiver can check it got exactly what was
//! sent, in order, without a copy of the sender's state.

use crate::{
    AcceptedGrasp, BinaryMask, Candidate, CandidateId, DropEvent, Evidence, GripperPose, Material,
    ObjectId, ObjectImage, PartExtent, PhysicalParams, ReasonCode, Route, Stage, TwoChannelImage,
};

fn id(seq: u64, index: u16) -> CandidateId {
    CandidateId {
        object: ObjectId(seq),
        index,
    }
}

/// A 128 x 128 mask at 2 mm/px of a disc whose radius depends on `seq`.
pub fn object_image(seq: u64) -> ObjectImage {
    let r = 10.0 + (seq % 20) as f32;
    let mask = BinaryMask::from_fn(128, 128, |u, v| {
        let (x, y) = (u as f32 - 63.5, v as f32 - 63.5);
        x * x + y * y <= r * r
    })
    .expect("128 x 128 is a valid size");
    ObjectImage {
        object_id: ObjectId(seq),
        m_per_px: 0.002,
        mask,
        physics: PhysicalParams::preset(Material::Steel),
        clearance_m: crate::DEFAULT_CLEARANCE_M,
        tips: Default::default(),
    }
}

/// A candidate carrying a `side` x `side` 2-channel image (the bench's
/// "image" message at side 64) whose bytes are a function of `seq`.
pub fn candidate_with_image(seq: u64, index: u16, side: u32) -> Candidate {
    let n = (side * side) as usize;
    let data = (0..2 * n)
        .map(|i| (i as u64).wrapping_mul(31).wrapping_add(seq) as u8)
        .collect();
    Candidate {
        id: id(seq, index),
        of: 30,
        point_px: [64.0, 60.5],
        m_per_px: 0.002,
        physics: PhysicalParams::preset(Material::Aluminium),
        patch: None,
        pose: Some(GripperPose {
            b_m: 0.05,
            theta_rad: 0.7,
            t_m: -0.004,
        }),
        image: Some(TwoChannelImage::from_planes(side, side, data).expect("valid planes")),
        evidence: vec![Evidence {
            stage: Stage::Lowering,
            name: "min_b_m".into(),
            value: 0.05,
        }],
        route: Route::default(),
        attempt: 0,
        group: 1,
        part: Some(PartExtent {
            area_m2: 0.0021,
            com_px: [66.5, 58.25],
        }),
        clearance_m: crate::DEFAULT_CLEARANCE_M,
        tips: Default::default(),
    }
}

/// A candidate as the source makes it: point and 51 x 51 patch, no pose yet.
pub fn candidate_with_patch(seq: u64, index: u16) -> Candidate {
    let patch = BinaryMask::from_fn(51, 51, |u, _| u < 20 + (seq % 10) as u32)
        .expect("51 x 51 is a valid size");
    let part = PartExtent::of_mask(&patch, 0.002);
    Candidate {
        id: id(seq, index),
        of: 30,
        point_px: [10.0, 99.0],
        m_per_px: 0.002,
        physics: PhysicalParams::preset(Material::Plastic),
        patch: Some(patch),
        pose: None,
        image: None,
        evidence: Vec::new(),
        route: Route::default(),
        attempt: 0,
        group: 1,
        part,
        clearance_m: crate::DEFAULT_CLEARANCE_M,
        tips: Default::default(),
    }
}

/// A drop-out event (the bench's small "reason" message).
pub fn drop_event(seq: u64, index: u16) -> DropEvent {
    DropEvent {
        id: id(seq, index),
        of: 30,
        stage: Stage::Lowering,
        reason: ReasonCode::NoCollisionFreePose,
        detail: "no collision-free pose within b_max = 0.080 m".into(),
        evidence: vec![
            Evidence {
                stage: Stage::Lowering,
                name: "min_overlap_px".into(),
                value: 3.0,
            },
            Evidence {
                stage: Stage::Lowering,
                name: "b_needed_m".into(),
                value: 0.093,
            },
        ],
    }
}

/// An accepted grasp.
pub fn accepted_grasp(seq: u64, index: u16) -> AcceptedGrasp {
    AcceptedGrasp {
        id: id(seq, index),
        of: 30,
        grasp_px: [63.2, 64.9],
        grasp_m: [0.1274, 0.1308],
        pose: GripperPose {
            b_m: 0.041,
            theta_rad: 1.2,
            t_m: 0.002,
        },
        evidence: vec![Evidence {
            stage: Stage::Lifting,
            name: "p_hold".into(),
            value: 0.97,
        }],
    }
}
