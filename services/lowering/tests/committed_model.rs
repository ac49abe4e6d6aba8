//! The ELM committed under models/: it loads, it is as accurate as
//! RESULTS.md says, and `graspline train lowering` reproduces it exactly.

use std::path::PathBuf;

use graspline_geometry::GripperGeometry;
use graspline_lowering::elm::{Elm, ElmConfig, ModelError, pixel_errors};
use graspline_lowering::tip_image::PatchSpec;

fn committed() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/lowering_elm.safetensors")
}

#[test]
fn the_committed_elm_predicts_tip_images_within_the_reported_error() {
    let elm = Elm::load(&committed()).expect("models/lowering_elm.safetensors loads");
    assert_eq!((elm.hidden(), elm.patch.side_px), (400, 51));
    // A test seed the training report never used.
    let (mean, worst) = pixel_errors(&elm, &GripperGeometry::default(), 400, 777);
    // Over b in [0, 12 cm] (the trained range; tips partly off the patch).
    assert!(mean < 7.0, "mean wrong pixels {mean}");
    assert!(worst <= 30, "worst pattern {worst} px (paper: 26)");
}

#[test]
fn retraining_from_the_seed_reproduces_the_committed_weights_bit_for_bit() {
    let elm = Elm::train(
        &ElmConfig::default(),
        &GripperGeometry::default(),
        PatchSpec::default(),
        &|_| {},
    );
    let out = std::env::temp_dir().join(format!(
        "graspline-elm-retrain-{}.safetensors",
        std::process::id()
    ));
    elm.save(&out).unwrap();
    let (a, b) = (
        std::fs::read(&out).unwrap(),
        std::fs::read(committed()).unwrap(),
    );
    std::fs::remove_file(&out).ok();
    assert!(
        a == b,
        "retrained weights differ from models/lowering_elm.safetensors"
    );
}

#[test]
fn a_model_of_the_wrong_shape_is_refused_naming_the_tensor() {
    // A valid file whose output layer is for 31 x 31 patches while its
    // meta says 51: beta has the wrong width.
    let geometry = GripperGeometry::default();
    let small = PatchSpec {
        side_px: 31,
        m_per_px: 0.002,
    };
    let config = ElmConfig {
        hidden: 8,
        b_step_m: 0.02,
        theta_step_deg: 30.0,
        ..ElmConfig::default()
    };
    let elm = Elm::train(&config, &geometry, small, &|_| {});
    let path = std::env::temp_dir().join(format!(
        "graspline-elm-shape-{}.safetensors",
        std::process::id()
    ));
    elm.save(&path).unwrap();
    let mut bytes = std::fs::read(&path).unwrap();
    // meta = [31.0, 0.002, 0.08] as little-endian f32: rewrite 31 as 51.
    let pos = bytes
        .windows(4)
        .position(|w| w == 31f32.to_le_bytes())
        .unwrap();
    bytes[pos..pos + 4].copy_from_slice(&51f32.to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let err = Elm::load(&path).unwrap_err();
    std::fs::remove_file(&path).ok();
    assert!(
        matches!(err, ModelError::Shape { tensor: "beta", .. }),
        "{err}"
    );
    assert!(
        err.to_string().contains("\"beta\" should be F32 [8, 2601]"),
        "{err}"
    );
}

#[test]
fn the_guard_elm_of_the_default_clearance_predicts_its_tips_as_well() {
    // The search keeps a clearance on the images of the tips grown by it;
    // their ELM, trained as the committed one, must be as faithful.
    let elm = Elm::load(&committed()).unwrap();
    let geometry = GripperGeometry::default();
    let guard = elm.for_guard(&geometry, graspline_proto::DEFAULT_CLEARANCE_M, None);
    let (mean, worst) = pixel_errors(
        &guard,
        &geometry.guarded(graspline_proto::DEFAULT_CLEARANCE_M),
        400,
        777,
    );
    assert!(mean < 7.0, "mean wrong pixels {mean}");
    assert!(worst <= 30, "worst pattern {worst} px");
}
