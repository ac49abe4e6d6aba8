//! `graspline train ...`: the project's own models, from its own simulator.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use graspline_geometry::GripperGeometry;
use graspline_lowering::elm::{Elm, ElmConfig, pixel_errors};
use graspline_lowering::tip_image::PatchSpec;
use graspline_nets::encoder::Physics;
use graspline_nets::mirror::Mirror;
use graspline_nets::train::{History, Schedule, TrainConfig};
use graspline_nets::weights;
use graspline_nets::whole::WholePart;
use indicatif::{ProgressBar, ProgressStyle};

#[derive(clap::Subcommand)]
pub enum TrainCommand {
    /// The Lowering Model's gripper-image ELM.
    Lowering(LoweringArgs),
    /// The Closing network, from `graspline sim dataset --kind closing`.
    Closing(FirstArgs),
    /// The Closing network's refiner, for the Closing weights in
    /// `--closing-model`: written with them into one file (`--out`, by
    /// default the same file).
    ClosingRefiner(RefinerArgs),
    /// The Lifting network, from `graspline sim dataset --kind lifting`.
    Lifting(LiftingArgs),
}

#[derive(clap::Args)]
pub struct FirstArgs {
    #[command(flatten)]
    closing: ClosingArgs,
    /// Start from the first network in this Closing weights file (same
    /// width; a network that read fewer physics inputs starts blind to
    /// the new ones) instead of from seeded random weights: to train on
    /// past the hour, as a second command.
    #[arg(long)]
    from: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct RefinerArgs {
    #[command(flatten)]
    closing: ClosingArgs,
    /// The Closing weights whose estimates it corrects (default: the
    /// committed model).
    #[arg(long)]
    closing_model: Option<PathBuf>,
    /// Start from the refiner in this Closing weights file (same width)
    /// instead of from no correction: trains one further than an hour
    /// allows, as a second command.
    #[arg(long)]
    from: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct ClosingArgs {
    #[command(flatten)]
    net: NetArgs,
    /// Share of training draws that read the serving chain's image before
    /// closing (from the 2 mm ceiling mask, what the stage sees when it
    /// runs) instead of the gripper camera's; 0 trains on the gripper
    /// camera's alone.
    #[arg(long, default_value_t = 0.0)]
    ceiling_share: f64,
    /// Learn closed / pushed out from the set's `closed_share` (made by
    /// `graspline sim dataset --closed-share-runs K`) instead of its
    /// label.
    #[arg(long)]
    closed_share: bool,
}

impl ClosingArgs {
    fn options(&self) -> graspline_closing::net::SetOptions {
        graspline_closing::net::SetOptions {
            ceiling_share: self.ceiling_share,
            closed_share: self.closed_share,
        }
    }
}

#[derive(clap::Args)]
pub struct LiftingArgs {
    #[command(flatten)]
    net: NetArgs,
    /// Share of training draws that take the Closing network's predicted
    /// image after closing instead of the simulator's (what the stage
    /// sees when serving); 0 trains on the simulator's alone.
    #[arg(long, default_value_t = 0.0)]
    predicted_share: f64,
    /// The Closing weights that predict those images (default: the
    /// committed model).
    #[arg(long)]
    closing_model: Option<PathBuf>,
    /// Mirror images each Closing prediction averages over (1 to 4;
    /// default: the Closing model's as the stages serve it, as should the
    /// images Lifting learns from).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=4))]
    closing_mirrors: Option<u8>,
    /// Start from this Lifting weights file (same width; a network that
    /// read fewer physics inputs starts blind to the new ones) instead of
    /// from seeded random weights.
    #[arg(long)]
    from: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct LoweringArgs {
    /// Where to write the weights.
    #[arg(long, default_value = "models/lowering_elm.safetensors")]
    out: PathBuf,
    /// Hidden units.
    #[arg(long, default_value_t = ElmConfig::default().hidden)]
    hidden: usize,
    /// Spread of the random input weights.
    #[arg(long, default_value_t = ElmConfig::default().input_scale)]
    input_scale: f64,
    /// Ridge penalty.
    #[arg(long, default_value_t = ElmConfig::default().ridge)]
    ridge: f64,
    /// Seed of the random hidden layer.
    #[arg(long, default_value_t = ElmConfig::default().seed)]
    seed: u64,
    /// Random (b, theta) test patterns for the error report.
    #[arg(long, default_value_t = 2000)]
    test: usize,
}

pub fn run(command: &TrainCommand) -> anyhow::Result<()> {
    // --max-minutes counts from here, the Lifting network's predicting
    // and the loading of the set included.
    let began = Instant::now();
    match command {
        TrainCommand::Lowering(args) => lowering(args),
        TrainCommand::Closing(args) => network(
            &args.closing.net,
            began,
            graspline_closing::net::default_model_path(),
            &|dir, width, config, progress| {
                graspline_closing::net::train(
                    dir,
                    width,
                    config,
                    args.closing.options(),
                    args.from.as_deref(),
                    progress,
                )
            },
            (
                &|vars, out| Ok(weights::save(vars, out, &graspline_closing::net::terms())?),
                "loss.png",
            ),
        ),
        TrainCommand::ClosingRefiner(args) => refiner(args, began),
        TrainCommand::Lifting(args) => lifting(args, began),
    }
}

fn refiner(args: &RefinerArgs, began: Instant) -> anyhow::Result<()> {
    use graspline_closing::refine;
    let base_path = args
        .closing_model
        .clone()
        .unwrap_or_else(graspline_closing::net::default_model_path);
    let net = &args.closing.net;
    let base = refine::load_base(&base_path)?;
    network(
        net,
        began,
        base_path.clone(),
        &|dir, width, config, progress| {
            refine::train(
                dir,
                &base,
                width,
                config,
                args.closing.options(),
                args.from.as_deref(),
                progress,
            )
        },
        // Beside the first network's curve, not over it.
        (
            &|vars, out| Ok(refine::save_with_refiner(&base_path, vars, out)?),
            "refiner.loss.png",
        ),
    )
}

fn lifting(args: &LiftingArgs, began: Instant) -> anyhow::Result<()> {
    anyhow::ensure!(
        (0.0..=1.0).contains(&args.predicted_share),
        "--predicted-share must be in [0, 1], got {}",
        args.predicted_share
    );
    let predicted = if args.predicted_share > 0.0 {
        let path = args
            .closing_model
            .clone()
            .unwrap_or_else(graspline_closing::net::default_model_path);
        let closing = graspline_closing::net::ClosingModel::load(&path)?
            .with_views(args.closing_mirrors.map_or(&[][..], Mirror::first));
        let split = graspline_nets::data::Split::open(&args.net.data, "train")?;
        let (before, _) = split.u8s("before")?;
        let physics = Physics::of_split(&split, &args.net.data, "Lifting")?;
        let parts = WholePart::of_split(&split, &args.net.data, "part_com_before")?;
        let started = Instant::now();
        let predicted = closing.predict_after_bytes(before, &physics, &parts)?;
        eprintln!(
            "{} training images after closing predicted by {} in {:.0} s",
            split.len,
            path.display(),
            started.elapsed().as_secs_f64()
        );
        Some(predicted)
    } else {
        None
    };
    let mix = predicted
        .as_ref()
        .map(|(images, parts)| graspline_lifting::net::PredictedMix {
            images,
            parts,
            share: args.predicted_share,
        });
    network(
        &args.net,
        began,
        graspline_lifting::net::default_model_path(),
        &|dir, width, config, progress| {
            graspline_lifting::net::train(dir, width, config, mix, args.from.as_deref(), progress)
        },
        (
            &|vars, out| Ok(weights::save(vars, out, &graspline_lifting::net::terms())?),
            "loss.png",
        ),
    )
}

fn lowering(args: &LoweringArgs) -> anyhow::Result<()> {
    let config = ElmConfig {
        hidden: args.hidden,
        input_scale: args.input_scale,
        ridge: args.ridge,
        seed: args.seed,
        ..ElmConfig::default()
    };
    anyhow::ensure!(
        config.hidden > 0 && config.ridge > 0.0,
        "--hidden and --ridge must be positive"
    );
    let geometry = GripperGeometry::default();
    let progress = ProgressBar::new(1000).with_style(
        ProgressStyle::with_template("{bar:30} {percent}% training the ELM, eta {eta}")
            .expect("valid template"),
    );
    let started = Instant::now();
    let elm = Elm::train(&config, &geometry, PatchSpec::default(), &|f| {
        progress.set_position((f * 1000.0) as u64)
    });
    progress.finish_and_clear();
    let trained_s = started.elapsed().as_secs_f64();
    if let Some(dir) = args.out.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    elm.save(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    let (mean, worst) = pixel_errors(&elm, &geometry, args.test, args.seed.wrapping_add(1));
    println!(
        "ELM with {} hidden units trained in {trained_s:.1} s, written to {}",
        elm.hidden(),
        args.out.display()
    );
    println!(
        "wrong pixels per pattern over {} random (b, theta): mean {mean:.2}, max {worst}",
        args.test
    );
    Ok(())
}

/// `--schedule`'s values.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum ScheduleArg {
    Plateau,
    Cosine,
}

#[derive(clap::Args)]
pub struct NetArgs {
    /// The dataset (`graspline sim dataset --kind <stage> --out DIR`).
    #[arg(long)]
    data: PathBuf,
    /// Where to write the weights.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Channels of the first convolution.
    #[arg(long, default_value_t = 16)]
    width: usize,
    /// Most epochs.
    #[arg(long, default_value_t = TrainConfig::default().epochs)]
    epochs: usize,
    /// Samples per step.
    #[arg(long, default_value_t = TrainConfig::default().batch)]
    batch: usize,
    /// AdamW learning rate.
    #[arg(long, default_value_t = TrainConfig::default().learning_rate)]
    lr: f64,
    /// Seed of the initial weights, split and shuffles.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Epochs without a better validation loss before stopping.
    #[arg(long, default_value_t = TrainConfig::default().patience)]
    patience: usize,
    /// Factor on the learning rate after each epoch without a better
    /// validation loss (1 keeps it).
    #[arg(long, default_value_t = TrainConfig::default().lr_decay)]
    lr_decay: f64,
    /// How the learning rate changes: `plateau` scales it by `--lr-decay`
    /// after each epoch without a better validation loss, `cosine` takes
    /// it down to zero over `--epochs` (set `--epochs` to what fits in
    /// `--max-minutes`: a run cut short ends above zero).
    #[arg(long, value_enum, default_value_t = ScheduleArg::Plateau)]
    schedule: ScheduleArg,
    /// Stop before an epoch that would end more than this many minutes
    /// after the command started (at the pace of the epochs so far); the
    /// report says how many epochs ran, which `--epochs` reproduces on
    /// any machine.
    #[arg(long)]
    max_minutes: Option<f64>,
    /// Pieces each batch is cut into, each trained on a thread of its
    /// own: the same step as the whole batch, to the rounding (which
    /// depends on this count, so the committed weights name theirs).
    #[arg(long, default_value_t = TrainConfig::default().shards)]
    shards: usize,
}

impl NetArgs {
    /// The training settings, the deadline counted from `began`.
    pub fn config(&self, began: Instant) -> anyhow::Result<TrainConfig> {
        anyhow::ensure!(
            self.epochs > 0
                && self.batch > 0
                && self.width > 0
                && self.lr > 0.0
                && self.patience > 0
                && self.shards > 0
                && self.lr_decay > 0.0
                && self.lr_decay <= 1.0,
            "--epochs, --batch, --width, --lr, --patience and --shards must be positive, --lr-decay in (0, 1]"
        );
        let deadline = match self.max_minutes.map(crate::stages::check_minutes) {
            Some(Ok(m)) => Some(began + std::time::Duration::from_secs_f64(m * 60.0)),
            Some(Err(why)) => anyhow::bail!("--max-minutes {why}"),
            None => None,
        };
        Ok(TrainConfig {
            epochs: self.epochs,
            batch: self.batch,
            learning_rate: self.lr,
            seed: self.seed,
            patience: self.patience,
            lr_decay: self.lr_decay,
            schedule: match self.schedule {
                ScheduleArg::Plateau => Schedule::Plateau,
                ScheduleArg::Cosine => Schedule::Cosine,
            },
            deadline,
            shards: self.shards,
            ..TrainConfig::default()
        })
    }
}

/// A bar for epochs and steps.
pub fn epoch_bar(epochs: usize) -> ProgressBar {
    ProgressBar::new(0)
        .with_style(
            ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} steps, eta {eta}")
                .expect("valid template"),
        )
        .with_message(format!("epoch 1/{epochs}"))
}

/// The training function both networks expose.
type TrainFn<'a> = dyn Fn(
        &std::path::Path,
        usize,
        &TrainConfig,
        &dyn Fn(usize, usize, usize),
    ) -> Result<(graspline_nets::VarMap, History), graspline_nets::NetError>
    + 'a;

/// Writes trained variables to a weights file.
type SaveFn<'a> = dyn Fn(&graspline_nets::VarMap, &std::path::Path) -> anyhow::Result<()> + 'a;

fn network(
    args: &NetArgs,
    began: Instant,
    default_out: PathBuf,
    train: &TrainFn<'_>,
    (save, curve): (&SaveFn<'_>, &str),
) -> anyhow::Result<()> {
    let config = args.config(began)?;
    let out = args.out.clone().unwrap_or(default_out);
    let bar = epoch_bar(config.epochs);
    let started = Instant::now();
    // Without a terminal the bar is hidden: a line per epoch instead, so a
    // log shows how far a long run got.
    let plain = !std::io::IsTerminal::is_terminal(&std::io::stderr());
    let (vars, history) = train(&args.data, args.width, &config, &|e, k, n| {
        bar.set_length(n as u64);
        bar.set_position(k as u64);
        bar.set_message(format!("epoch {}/{}", e + 1, config.epochs));
        if plain && k == n {
            eprintln!(
                "epoch {}/{} trained ({n} steps), {:.0} s so far",
                e + 1,
                config.epochs,
                started.elapsed().as_secs_f64()
            );
        }
    })?;
    bar.finish_and_clear();
    save(&vars, &out)?;
    report(&history, &out, &out.with_extension(curve), started)
}

fn report(
    history: &History,
    out: &std::path::Path,
    curve: &std::path::Path,
    started: Instant,
) -> anyhow::Result<()> {
    graspline_nets::train::loss_curve(history, curve)?;
    println!(
        "trained in {:.0} s, {} epochs, kept epoch {} (validation loss {:.4}); weights {}, loss curve {}",
        started.elapsed().as_secs_f64(),
        history.train.len(),
        history.best + 1,
        history.validation[history.best],
        out.display(),
        curve.display()
    );
    if history.out_of_time {
        println!(
            "stopped after epoch {}: the next would have ended past --max-minutes (`--epochs {}` reproduces this run)",
            history.train.len(),
            history.train.len()
        );
    }
    for (e, (t, v)) in history.train.iter().zip(&history.validation).enumerate() {
        println!("epoch {:>2}: train {t:.4}  validation {v:.4}", e + 1);
    }
    Ok(())
}
