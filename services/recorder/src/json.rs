//! Messages as JSON and their JSON Schemas, as the MCAP channels carry
//! them, and the two Foxglove views.

use std::collections::HashMap;

use base64::Engine;
use base64::engine::general_purpose::STANDARD;
use graspline_proto::{
    AcceptedGrasp, Candidate, CandidateId, ControlReply, ControlRequest, DecodeError, DropEvent,
    LedgerStatus, MemberBeat, Message, MessageKind, ObjectDone, ObjectId, ObjectImage,
    ResendTerminals, Stage, Terminal, codec,
};
use serde_json::{Value, json};

fn to_json<M: Message + serde::Serialize>(bytes: &[u8]) -> Result<Value, DecodeError> {
    let m: M = codec::decode(bytes)?;
    let mut v = serde_json::to_value(&m).expect("wire types serialise to JSON");
    base64_images(&mut v);
    Ok(v)
}

/// Image bytes become base64 strings (8 KiB of numbers would be 30 KiB of
/// JSON): any object with `width`, `height` and a `bits` or `data` array.
fn base64_images(v: &mut Value) {
    match v {
        Value::Object(map) => {
            if map.contains_key("width") && map.contains_key("height") {
                for field in ["bits", "data"] {
                    if let Some(Value::Array(items)) = map.get(field) {
                        let bytes: Vec<u8> = items
                            .iter()
                            .map(|x| x.as_u64().unwrap_or(0) as u8)
                            .collect();
                        map.insert(field.into(), Value::String(STANDARD.encode(bytes)));
                    }
                }
            }
            for x in map.values_mut() {
                base64_images(x);
            }
        }
        Value::Array(items) => items.iter_mut().for_each(base64_images),
        _ => {}
    }
}

/// A message's JSON, as recorded.
pub fn message_json(kind: MessageKind, bytes: &[u8]) -> Result<Value, DecodeError> {
    match kind {
        MessageKind::ObjectImage => to_json::<ObjectImage>(bytes),
        MessageKind::Candidate => to_json::<Candidate>(bytes),
        MessageKind::AcceptedGrasp => to_json::<AcceptedGrasp>(bytes),
        MessageKind::DropEvent => to_json::<DropEvent>(bytes),
        MessageKind::MemberBeat => to_json::<MemberBeat>(bytes),
        MessageKind::LedgerStatus => to_json::<LedgerStatus>(bytes),
        MessageKind::Terminal => to_json::<Terminal>(bytes),
        MessageKind::ControlRequest => to_json::<ControlRequest>(bytes),
        MessageKind::ControlReply => to_json::<ControlReply>(bytes),
        MessageKind::ObjectDone => to_json::<ObjectDone>(bytes),
        MessageKind::ResendTerminals => to_json::<ResendTerminals>(bytes),
    }
}

/// The JSON Schema of a kind's JSON.
pub fn schema_json(kind: MessageKind) -> Vec<u8> {
    let schema = match kind {
        MessageKind::ObjectImage => schemars::schema_for!(ObjectImage),
        MessageKind::Candidate => schemars::schema_for!(Candidate),
        MessageKind::AcceptedGrasp => schemars::schema_for!(AcceptedGrasp),
        MessageKind::DropEvent => schemars::schema_for!(DropEvent),
        MessageKind::MemberBeat => schemars::schema_for!(MemberBeat),
        MessageKind::LedgerStatus => schemars::schema_for!(LedgerStatus),
        MessageKind::Terminal => schemars::schema_for!(Terminal),
        MessageKind::ControlRequest => schemars::schema_for!(ControlRequest),
        MessageKind::ControlReply => schemars::schema_for!(ControlReply),
        MessageKind::ObjectDone => schemars::schema_for!(ObjectDone),
        MessageKind::ResendTerminals => schemars::schema_for!(ResendTerminals),
    };
    serde_json::to_vec(&schema).expect("schemas serialise")
}

/// The candidate id of a candidate's JSON.
pub fn candidate_id(v: &Value) -> Option<CandidateId> {
    Some(CandidateId {
        object: ObjectId(v["id"]["object"].as_u64()?),
        index: v["id"]["index"].as_u64()? as u16,
    })
}

fn time(t_ns: u64) -> Value {
    json!({"sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000})
}

/// An object image as foxglove.RawImage (mono8, object white).
pub fn raw_image(o: &ObjectImage, t_ns: u64) -> Value {
    let (w, h) = (o.mask.width(), o.mask.height());
    let pixels: Vec<u8> = (0..h)
        .flat_map(|v| (0..w).map(move |u| (u, v)))
        .map(|(u, v)| if o.mask.get(u, v) { 255 } else { 0 })
        .collect();
    json!({
        "timestamp": time(t_ns),
        "frame_id": format!("object-{}", o.object_id.0),
        "width": w,
        "height": h,
        "encoding": "mono8",
        "step": w,
        "data": STANDARD.encode(pixels),
    })
}

/// Colour of a candidate by the stage that dropped it (RGBA 0-1).
pub fn outcome_colour(stage: Option<Stage>) -> [f64; 4] {
    match stage {
        None => [0.1, 0.8, 0.2, 1.0],
        Some(Stage::Lowering) => [0.9, 0.2, 0.2, 1.0],
        Some(Stage::Closing) => [1.0, 0.6, 0.0, 1.0],
        Some(Stage::Lifting) => [0.2, 0.4, 1.0, 1.0],
        Some(Stage::Source | Stage::Recorder) => [0.5, 0.5, 0.5, 1.0],
    }
}

/// The candidates of a finished object as foxglove.ImageAnnotations
/// circles; takes them out of the pending maps.
pub fn annotations(
    object: ObjectId,
    points: &mut HashMap<CandidateId, [f32; 2]>,
    outcomes: &mut HashMap<CandidateId, Option<Stage>>,
    t_ns: u64,
) -> Value {
    let mut ids: Vec<CandidateId> = points
        .keys()
        .filter(|id| id.object == object)
        .copied()
        .collect();
    ids.sort();
    let circles: Vec<Value> = ids
        .iter()
        .map(|id| {
            let p = points.remove(id).unwrap_or_default();
            let stage = outcomes.remove(id).flatten();
            let [r, g, b, a] = outcome_colour(stage);
            let colour = json!({"r": r, "g": g, "b": b, "a": a});
            json!({
                "timestamp": time(t_ns),
                "position": {"x": p[0] as f64 + 0.5, "y": p[1] as f64 + 0.5},
                "diameter": 3.0,
                "thickness": 1.0,
                "fill_color": colour,
                "outline_color": colour,
            })
        })
        .collect();
    outcomes.retain(|id, _| id.object != object);
    json!({"circles": circles, "points": [], "texts": []})
}

/// foxglove.RawImage, as Foxglove documents it (JSON Schema form).
pub const RAW_IMAGE_SCHEMA: &str = r#"{"title":"foxglove.RawImage","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0}}},"frame_id":{"type":"string"},"width":{"type":"integer","minimum":0},"height":{"type":"integer","minimum":0},"encoding":{"type":"string"},"step":{"type":"integer","minimum":0},"data":{"type":"string","contentEncoding":"base64"}}}"#;

/// foxglove.ImageAnnotations (circles only are used).
pub const IMAGE_ANNOTATIONS_SCHEMA: &str = r##"{"title":"foxglove.ImageAnnotations","type":"object","properties":{"circles":{"type":"array","items":{"type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"position":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"}}},"diameter":{"type":"number"},"thickness":{"type":"number"},"fill_color":{"$ref":"#/$defs/Color"},"outline_color":{"$ref":"#/$defs/Color"}}}},"points":{"type":"array"},"texts":{"type":"array"}},"$defs":{"Color":{"type":"object","properties":{"r":{"type":"number"},"g":{"type":"number"},"b":{"type":"number"},"a":{"type":"number"}}}}}"##;
