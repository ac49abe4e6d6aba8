//! Each test sample's label, the model's closed / pushed out and its
//! probability of closed, one line each (`label decision p_closed`,
//! 1 = closed), so two models can be paired on the
//! same grasps (McNemar: the samples only one of them gets wrong). A model
//! of another network shape needs the commit that made it: copy this file
//! there and run it the same way.
//!
//! `cargo run --release -p graspline-closing --example decisions -- DATA [MODEL] > FILE`

use std::path::PathBuf;

use graspline_closing::net::{ClosingModel, default_model_path, physics};
use graspline_nets::data::Split;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().ok_or("usage: decisions DATA [MODEL]")?);
    let model_path = args.next().map_or_else(default_model_path, PathBuf::from);
    let model = ClosingModel::load(&model_path)?;
    let split = Split::open(&dir, "test")?;
    let (inputs, _) = split.u8s("input")?;
    let (labels, _) = split.u8s("label")?;
    let physics = physics(&split, &dir)?;
    let idx: Vec<usize> = (0..split.len).collect();
    for chunk in idx.chunks(64) {
        for (&i, o) in chunk
            .iter()
            .zip(model.predict_bytes(inputs, &physics, chunk)?)
        {
            println!("{} {} {:.4}", labels[i], u8::from(o.closed), o.p_closed);
        }
    }
    Ok(())
}
