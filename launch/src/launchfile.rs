//! The launch file: which stages run, which implementation each runs, how
//! many instances, on which host, over which transport. See
//! `launch/local.toml` for the documented example.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use graspline_bus::{BusConfig, Transport, ZenohEndpoints};
use graspline_proto::Root;
use serde::Deserialize;

use crate::stages::Role;

/// The whole file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LaunchFile {
    /// The bus every process joins.
    #[serde(default)]
    pub bus: BusSection,
    /// The object source.
    #[serde(default)]
    pub source: SourceSection,
    /// lowering, closing, lifting.
    #[serde(default = "default_stages")]
    pub stages: BTreeMap<String, StageSection>,
    /// The recorder (none: no recording).
    pub recorder: Option<RecorderSection>,
    /// The cell's gripper.
    #[serde(default)]
    pub gripper: GripperSection,
}

/// `[gripper]`: the cell's gripper, as a gripper file gives it
/// ([`crate::gripper`]).
pub type GripperSection = crate::gripper::GripperFile;

/// `[bus]`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BusSection {
    /// iceoryx2 (one host) or zenoh (several).
    pub transport: Transport,
    /// Topic root; pipelines with different roots never meet.
    pub root: String,
    /// zenoh: endpoints this host listens on.
    pub zenoh_listen: Vec<String>,
    /// zenoh: peers to connect to.
    pub zenoh_connect: Vec<String>,
}

impl Default for BusSection {
    fn default() -> Self {
        Self {
            transport: Transport::Iceoryx2,
            root: "graspline".into(),
            zenoh_listen: Vec::new(),
            zenoh_connect: Vec::new(),
        }
    }
}

/// `[source]`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SourceSection {
    /// Simulated objects to stream (0: only clients' requests).
    pub objects: u64,
    /// Seed of the objects and candidates.
    pub seed: u64,
    /// The host that runs it.
    pub host: String,
    /// Sum its journal up once this many KiB were appended since it last
    /// was (absent: `graspline stage source --journal-rewrite-kib`'s
    /// default).
    pub journal_rewrite_kib: Option<u64>,
}

impl Default for SourceSection {
    fn default() -> Self {
        Self {
            objects: 0,
            seed: 1,
            host: "local".into(),
            journal_rewrite_kib: None,
        }
    }
}

/// `[stages.<name>]`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct StageSection {
    /// Implementation (see `graspline stage --help`).
    pub implementation: String,
    /// Instances sharing the load.
    pub instances: u16,
    /// The host that runs them.
    pub host: String,
    /// Closing / Lifting: mirror images each prediction averages over (1
    /// to 4; absent: `graspline stage --mirrors`'s default).
    pub mirrors: Option<u8>,
}

impl Default for StageSection {
    fn default() -> Self {
        Self {
            implementation: "learned".into(),
            instances: 1,
            host: "local".into(),
            mirrors: None,
        }
    }
}

/// `[recorder]`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RecorderSection {
    /// The MCAP file (a restarted recorder writes `<stem>-1.mcap`, ...;
    /// a new run first moves an earlier run's files aside as
    /// `<stem>.<began UTC>.mcap`, ...).
    pub out: PathBuf,
    /// The host that runs it.
    #[serde(default = "local")]
    pub host: String,
    /// Go on into the next segment after this many minutes (none: one
    /// file per start); a plant running for days wants 60 or so.
    #[serde(default)]
    pub rotate_minutes: Option<f64>,
    /// Delete recordings (this run's segments and earlier runs kept
    /// beside them) last written more than this many days ago.
    #[serde(default)]
    pub keep_days: Option<f64>,
    /// Delete the oldest recordings while all of them together take more
    /// than this many GiB.
    #[serde(default)]
    pub keep_gib: Option<f64>,
    /// MiB the recorder keeps free on its file system: below it the
    /// recording stops with its file finished, and the line holds until
    /// there is room again (default [`DEFAULT_MIN_FREE_MIB`]).
    #[serde(default)]
    pub min_free_mib: Option<u64>,
}

impl RecorderSection {
    /// Its retention, checked.
    pub fn retention(&self) -> Result<graspline_recorder::Retention, String> {
        use crate::stages::{check_keep_days, check_keep_gib};
        let days = self.keep_days.map(check_keep_days).transpose();
        let gib = self.keep_gib.map(check_keep_gib).transpose();
        Ok(crate::stages::retention(
            days.map_err(|why| format!("keep_days {why}"))?,
            gib.map_err(|why| format!("keep_gib {why}"))?,
        ))
    }

    /// MiB kept free, checked.
    pub fn min_free_mib(&self) -> Result<u64, String> {
        crate::stages::check_min_free_mib(self.min_free_mib.unwrap_or(DEFAULT_MIN_FREE_MIB))
            .map_err(|why| format!("min_free_mib {why}"))
    }
}

fn local() -> String {
    "local".into()
}

fn default_stages() -> BTreeMap<String, StageSection> {
    ["lowering", "closing", "lifting"]
        .into_iter()
        .map(|s| (s.to_owned(), StageSection::default()))
        .collect()
}

impl Default for LaunchFile {
    fn default() -> Self {
        Self {
            bus: BusSection::default(),
            source: SourceSection::default(),
            stages: default_stages(),
            recorder: None,
            gripper: GripperSection::default(),
        }
    }
}

impl LaunchFile {
    /// Reads and checks a launch file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading launch file {}", path.display()))?;
        Self::parse(&path.display().to_string(), &text)
    }

    /// Parses and checks a launch file's text, `name` naming it in errors.
    pub fn parse(name: &str, text: &str) -> anyhow::Result<Self> {
        let file: LaunchFile =
            toml::from_str(text).map_err(|e| anyhow::anyhow!("{name}: {}", e.message()))?;
        file.check()
            .with_context(|| format!("launch file {name}"))?;
        Ok(file)
    }

    /// Refuses unknown stages and implementations, and zero instances.
    pub fn check(&self) -> anyhow::Result<()> {
        Root::new(&self.bus.root).map_err(|e| anyhow::anyhow!("[bus] root: {e}"))?;
        for (name, s) in &self.stages {
            let role = stage_role(name)?;
            if !role.implementations().contains(&s.implementation.as_str()) {
                bail!(
                    "[stages.{name}] implementation {:?} is not one of {:?}",
                    s.implementation,
                    role.implementations()
                );
            }
            if s.instances == 0 || s.instances > MAX_INSTANCES {
                bail!(
                    "[stages.{name}] instances must be 1 to {MAX_INSTANCES}, got {}",
                    s.instances
                );
            }
            match (s.mirrors, role) {
                (None, _) | (Some(1..=4), Role::Closing | Role::Lifting) => {}
                (Some(_), Role::Closing | Role::Lifting) => {
                    bail!("[stages.{name}] mirrors must be 1 to 4")
                }
                (Some(_), _) => {
                    bail!("[stages.{name}] mirrors applies to the closing and lifting stages only")
                }
            }
        }
        for required in ["lowering", "closing", "lifting"] {
            if !self.stages.contains_key(required) {
                bail!("[stages.{required}] is missing: every step needs a stage");
            }
        }
        if let Err(e) = self.gripper.check() {
            bail!("[gripper] {e}");
        }
        if let Some(kib) = self.source.journal_rewrite_kib
            && let Err(why) = crate::stages::check_rewrite_kib(kib)
        {
            bail!("[source] journal_rewrite_kib {why}");
        }
        if let Some(m) = self.recorder.as_ref().and_then(|r| r.rotate_minutes)
            && let Err(why) = crate::stages::check_minutes(m)
        {
            bail!("[recorder] rotate_minutes {why}");
        }
        if let Some(r) = &self.recorder {
            if let Err(why) = r.retention() {
                bail!("[recorder] {why}");
            }
            if let Err(why) = r.min_free_mib() {
                bail!("[recorder] {why}");
            }
        }
        Ok(())
    }

    /// The hosts that run something of this file.
    pub fn hosts(&self) -> std::collections::BTreeSet<&str> {
        let stages = self.stages.values().map(|s| s.host.as_str());
        let recorder = self.recorder.iter().map(|r| r.host.as_str());
        stages
            .chain(recorder)
            .chain([self.source.host.as_str()])
            .collect()
    }

    /// The bus configuration every process of this file uses.
    pub fn bus_config(&self) -> anyhow::Result<BusConfig> {
        Ok(BusConfig {
            transport: self.bus.transport,
            root: Root::new(&self.bus.root).map_err(|e| anyhow::anyhow!("[bus] root: {e}"))?,
            zenoh: ZenohEndpoints {
                listen: self.bus.zenoh_listen.clone(),
                connect: self.bus.zenoh_connect.clone(),
            },
            ..BusConfig::default()
        })
    }
}

/// The most instances of one stage: a swap runs the new beside the old
/// while they drain, and each topic takes 16 subscribers (the recorder
/// and the supervisor among them).
pub const MAX_INSTANCES: u16 = 6;

/// The longest recorder segment, minutes (a week).
pub const MAX_ROTATE_MINUTES: f64 = 7.0 * 24.0 * 60.0;

/// The most a journal grows between rewrites, KiB (1 GiB).
pub const MAX_REWRITE_KIB: u64 = 1 << 20;

/// The longest a recording is kept, days (ten years).
pub const MAX_KEEP_DAYS: f64 = 3650.0;

/// The most recordings kept, GiB (a PiB).
pub const MAX_KEEP_GIB: f64 = (1u64 << 20) as f64;

/// The most the recorder keeps free, MiB (a TiB).
pub const MAX_MIN_FREE_MIB: u64 = 1 << 20;

/// What the recorder keeps free by default, MiB: several seconds of a
/// full-rate line's recording (about 1 MiB/s), so that what is queued
/// and the file's summary still fit once it stops.
pub const DEFAULT_MIN_FREE_MIB: u64 = 64;

/// The longest a command waits for an answer, s (a day).
pub const MAX_TIMEOUT_S: u64 = 24 * 60 * 60;

/// The role of a `[stages.<name>]` table.
pub fn stage_role(name: &str) -> anyhow::Result<Role> {
    Ok(match name {
        "lowering" => Role::Lowering,
        "closing" => Role::Closing,
        "lifting" => Role::Lifting,
        other => bail!("unknown stage [stages.{other}]: use lowering, closing or lifting"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_launch_files_parse() {
        for file in ["local.toml", "zenoh-two-hosts.toml"] {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(file);
            LaunchFile::load(&path).unwrap();
        }
    }

    #[test]
    fn mistakes_are_named() {
        let bad = |text: &str| {
            let f: LaunchFile = toml::from_str(text).unwrap();
            f.check().unwrap_err().to_string()
        };
        assert!(bad("[stages.lowering]\nimplementation = \"magic\"\n[stages.closing]\n[stages.lifting]\n").contains("magic"));
        assert!(
            bad("[stages.lowering]\ninstances = 0\n[stages.closing]\n[stages.lifting]\n")
                .contains("instances")
        );
        assert!(bad("[stages.lowering]\n[stages.closing]\n").contains("lifting"));
        let recorder = |line: &str| {
            bad(&format!(
                "[stages.lowering]\n[stages.closing]\n[stages.lifting]\n[recorder]\nout = \"r.mcap\"\n{line}\n"
            ))
        };
        assert!(
            recorder("keep_days = -1").contains("[recorder] keep_days must be a number of days")
        );
        assert!(
            recorder("keep_gib = 1e300")
                .contains("keep_gib must be a number of GiB in (0, 1048576], got 1e300")
        );
        assert!(
            recorder("min_free_mib = 99999999").contains("min_free_mib must be 0 to 1048576 MiB")
        );
        assert!(
            bad("[stages.lowering]\n[stages.closing]\n[stages.lifting]\n[recorder]\nout = \"r.mcap\"\nrotate_minutes = 0\n")
                .contains("rotate_minutes must be a number of minutes")
        );
        assert!(
            bad("[stages.lowering]\n[stages.closing]\nmirrors = 5\n[stages.lifting]\n")
                .contains("1 to 4")
        );
        assert!(
            bad("[stages.lowering]\nmirrors = 2\n[stages.closing]\n[stages.lifting]\n")
                .contains("closing and lifting")
        );
        assert!(
            bad("[gripper]\nclearance_mm = -1\n[stages.lowering]\n[stages.closing]\n[stages.lifting]\n")
                .contains("clearance")
        );
        assert!(toml::from_str::<LaunchFile>("[bus]\ncolour = 1\n").is_err());
    }
}
