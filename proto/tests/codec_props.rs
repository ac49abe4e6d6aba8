//! The codec's promises, as properties: every message round-trips, no byte
//! string makes decode panic, and every strict prefix of a valid message is
//! refused.

use graspline_proto::codec::{self, DecodeError};
use graspline_proto::{
    AcceptedGrasp, BinaryMask, Candidate, CandidateId, DropEvent, Evidence, GripperPose, Material,
    Message, ObjectId, ObjectImage, PhysicalParams, ReasonCode, Stage, TwoChannelImage, fixtures,
};
use proptest::prelude::*;

fn finite() -> impl Strategy<Value = f32> {
    -1.0e3f32..1.0e3
}

fn stage() -> impl Strategy<Value = Stage> {
    prop_oneof![
        Just(Stage::Source),
        Just(Stage::Lowering),
        Just(Stage::Closing),
        Just(Stage::Lifting),
        Just(Stage::Recorder)
    ]
}

fn candidate_id() -> impl Strategy<Value = CandidateId> {
    (any::<u64>(), any::<u16>()).prop_map(|(o, i)| CandidateId {
        object: ObjectId(o),
        index: i,
    })
}

fn physics() -> impl Strategy<Value = PhysicalParams> {
    (
        prop_oneof![
            Just(Material::Steel),
            Just(Material::Aluminium),
            Just(Material::Plastic),
            Just(Material::Custom)
        ],
        finite(),
        finite(),
    )
        .prop_map(|(m, d, mu)| PhysicalParams {
            density_kg_m3: d,
            mu_tip: mu,
            ..PhysicalParams::preset(m)
        })
}

fn mask() -> impl Strategy<Value = BinaryMask> {
    (1u32..40, 1u32..40).prop_flat_map(|(w, h)| {
        proptest::collection::vec(any::<u8>(), ((w * h) as usize).div_ceil(8))
            .prop_map(move |bits| BinaryMask::from_packed(w, h, bits).unwrap())
    })
}

fn image() -> impl Strategy<Value = TwoChannelImage> {
    (1u32..24, 1u32..24).prop_flat_map(|(w, h)| {
        proptest::collection::vec(any::<u8>(), (2 * w * h) as usize)
            .prop_map(move |d| TwoChannelImage::from_planes(w, h, d).unwrap())
    })
}

fn evidence() -> impl Strategy<Value = Vec<Evidence>> {
    proptest::collection::vec(
        (stage(), "[a-z_]{0,12}", finite()).prop_map(|(stage, name, value)| Evidence {
            stage,
            name,
            value,
        }),
        0..4,
    )
}

fn pose() -> impl Strategy<Value = GripperPose> {
    (finite(), finite(), finite()).prop_map(|(b_m, theta_rad, t_m)| GripperPose {
        b_m,
        theta_rad,
        t_m,
    })
}

fn candidate() -> impl Strategy<Value = Candidate> {
    (
        candidate_id(),
        any::<u16>(),
        (finite(), finite()),
        physics(),
        proptest::option::of(mask()),
        proptest::option::of(pose()),
        proptest::option::of(image()),
        evidence(),
    )
        .prop_map(
            |(id, of, (u, v), physics, patch, pose, image, evidence)| Candidate {
                id,
                of,
                point_px: [u, v],
                m_per_px: 0.002,
                physics,
                patch,
                pose,
                image,
                evidence,
                route: graspline_proto::Route {
                    lowering: u32::from(of),
                    closing: 2,
                    lifting: u32::MAX,
                },
                attempt: (of % 7) as u8,
                group: of / 3,
                part: (of % 2 == 0).then_some(graspline_proto::PartExtent {
                    area_m2: f32::from(of) * 1e-4,
                    com_px: [u, v],
                }),
                clearance_m: f32::from(of % 5) * 1e-3,
                tips: Default::default(),
            },
        )
}

fn object_image() -> impl Strategy<Value = ObjectImage> {
    (any::<u64>(), finite(), mask(), physics()).prop_map(|(id, s, mask, physics)| ObjectImage {
        object_id: ObjectId(id),
        m_per_px: s,
        mask,
        physics,
        clearance_m: s.abs() * 1e-3,
        tips: Default::default(),
    })
}

fn drop_event() -> impl Strategy<Value = DropEvent> {
    (
        candidate_id(),
        stage(),
        proptest::sample::select(ReasonCode::ALL.to_vec()),
        ".{0,40}",
        evidence(),
    )
        .prop_map(|(id, stage, reason, detail, evidence)| DropEvent {
            id,
            of: 30,
            stage,
            reason,
            detail,
            evidence,
        })
}

fn accepted() -> impl Strategy<Value = AcceptedGrasp> {
    (candidate_id(), (finite(), finite()), pose(), evidence()).prop_map(
        |(id, (u, v), pose, evidence)| AcceptedGrasp {
            id,
            of: 1,
            grasp_px: [u, v],
            grasp_m: [u * 0.002, v * 0.002],
            pose,
            evidence,
        },
    )
}

fn round_trips<M: Message + PartialEq + std::fmt::Debug>(m: &M) -> Result<(), TestCaseError> {
    let bytes = codec::encode(m);
    prop_assert_eq!(bytes.len(), codec::encoded_len(m));
    let back: M = codec::decode(&bytes).map_err(|e| TestCaseError::fail(e.to_string()))?;
    prop_assert_eq!(&back, m);
    // Every strict prefix is refused, never misread as a shorter message.
    for cut in 0..bytes.len() {
        prop_assert!(
            codec::decode::<M>(&bytes[..cut]).is_err(),
            "prefix {cut} accepted"
        );
    }
    Ok(())
}

proptest! {
    #[test]
    fn candidates_round_trip(m in candidate()) { round_trips(&m)?; }

    #[test]
    fn object_images_round_trip(m in object_image()) { round_trips(&m)?; }

    #[test]
    fn drop_events_round_trip(m in drop_event()) { round_trips(&m)?; }

    #[test]
    fn accepted_grasps_round_trip(m in accepted()) { round_trips(&m)?; }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        let _ = codec::decode::<Candidate>(&bytes);
        let _ = codec::decode::<ObjectImage>(&bytes);
        let _ = codec::decode::<DropEvent>(&bytes);
        let _ = codec::decode::<AcceptedGrasp>(&bytes);
        let _ = codec::peek_kind(&bytes);
    }

    #[test]
    fn arbitrary_bodies_behind_a_valid_header_never_panic(
        kind in 1u8..=4,
        body in proptest::collection::vec(any::<u8>(), 0..300),
    ) {
        let mut bytes = vec![b'G', b'L', codec::WIRE_VERSION, kind];
        bytes.extend(body);
        let _ = codec::decode::<Candidate>(&bytes);
        let _ = codec::decode::<ObjectImage>(&bytes);
        let _ = codec::decode::<DropEvent>(&bytes);
        let _ = codec::decode::<AcceptedGrasp>(&bytes);
    }

    #[test]
    fn flipping_a_header_byte_is_refused(which in 0usize..4, flip in 1u8..=255) {
        let mut bytes = codec::encode(&fixtures::drop_event(1, 2));
        bytes[which] ^= flip;
        // Byte 3 may flip into another valid kind: still refused as WrongKind.
        prop_assert!(codec::decode::<DropEvent>(&bytes).is_err());
    }
}

#[test]
fn errors_name_what_went_wrong() {
    let bytes = codec::encode(&fixtures::accepted_grasp(4, 1));
    let mut v2 = bytes.clone();
    v2[2] = codec::WIRE_VERSION + 1;
    assert!(matches!(
        codec::decode::<AcceptedGrasp>(&v2),
        Err(DecodeError::WrongVersion { .. })
    ));
    assert!(matches!(
        codec::decode::<DropEvent>(&bytes),
        Err(DecodeError::WrongKind {
            expected: "DropEvent",
            found: 3
        })
    ));
    let mut long = bytes.clone();
    long.push(0);
    let err = codec::decode::<AcceptedGrasp>(&long).unwrap_err();
    assert_eq!(
        err.to_string(),
        "AcceptedGrasp message followed by 1 unexpected bytes (desynchronised or newer peer)"
    );
    assert!(matches!(
        codec::decode::<AcceptedGrasp>(b"{\"json\":1}"),
        Err(DecodeError::BadMagic { .. })
    ));
}

#[test]
fn a_mask_whose_bits_disagree_with_its_size_is_corrupt() {
    let mut object = fixtures::object_image(3);
    object.mask = BinaryMask::new(8, 8).unwrap();
    let mut bytes = codec::encode(&object);
    // The mask is encoded as width, height, then bits; make height 9 (still
    // one varint byte) so the 8 bytes of bits no longer match.
    let pos = bytes
        .windows(3)
        .position(|w| w == [8, 8, 8])
        .expect("width 8, height 8, 8 bytes of bits");
    bytes[pos + 1] = 9;
    let err = codec::decode::<ObjectImage>(&bytes).unwrap_err();
    assert!(
        err.to_string().contains("needs 9 data bytes, got 8"),
        "{err}"
    );
}

#[test]
fn the_bench_image_message_is_about_8_kib() {
    let n = codec::encoded_len(&fixtures::candidate_with_image(1, 1, 64));
    assert!((8192..8400).contains(&n), "{n}");
}
