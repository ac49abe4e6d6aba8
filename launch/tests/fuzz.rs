//! Fuzzing every reader of bytes from outside: the wire types (control
//! and heartbeat messages included), the mask loaders (PNG, TIFF, BMP,
//! PNM), polygon JSON, the launch TOML and `report`'s MCAP reader.
//!
//! Each target is fed mutations of its committed corpus of valid inputs
//! (`fuzz/corpus/<target>/`: bit flips, interesting integers, cuts,
//! insertions, repeats and splices) and plain random bytes. Every input
//! must be answered with a value or a clean error: no panic, and no
//! allocation past [`ALLOCATION_CAP`] (the allocator below refuses one,
//! which aborts the test binary; the MCAP reader has its own, larger cap,
//! [`MCAP_ALLOCATION_CAP`], for a reason said there).
//!
//! CI runs [`CI_CASES`] cases per target. The full budget is
//! `GRASPLINE_FUZZ_CASES=100000 cargo test --release -p graspline --test
//! fuzz`. A failure is saved under `fuzz/proptest-regressions/`
//! and replayed first from then on; `cargo test -p graspline --test fuzz
//! -- --ignored write_the_corpus` writes the corpus afresh (after a wire
//! format change, say: a check below says when that is due).

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};

use graspline_proto::{
    ControlReply, ControlRequest, LedgerStatus, MemberBeat, MemberLoad, MemberState, ObjectDone,
    ObjectId, Outcome, ReasonCount, ResendTerminals, Stage, Terminal, codec, fixtures,
};
use proptest::prelude::*;
use proptest::test_runner::{Config, FileFailurePersistence};

/// The largest single allocation a reader may ask for: the loaders' 64 M
/// pixel limit at two bytes a pixel and a copy, with room to spare. A
/// reader fooled by a claimed size asks for more.
const ALLOCATION_CAP: usize = 768 << 20;

/// The MCAP reader's cap: mcap 0.24 (and 0.26, through binrw's
/// `reserve_exact`) reserves a string's claimed length before it reads
/// it, up to 4 GiB for a crafted u32. That is address space only, never
/// touched: `report` on such a file exits 2 with a resident peak of
/// 16 MB (`/usr/bin/time -v`). More than a u32 would be ours.
const MCAP_ALLOCATION_CAP: usize = (u32::MAX as usize) + (64 << 20);

thread_local! {
    /// This thread's cap (each target's cases run on its test's thread).
    static CAP: std::cell::Cell<usize> = const { std::cell::Cell::new(ALLOCATION_CAP) };
}

fn over_cap(size: usize) -> bool {
    // `try_with`: a thread being torn down has no cap left to ask.
    size > CAP.try_with(std::cell::Cell::get).unwrap_or(ALLOCATION_CAP)
}

/// Refuses any allocation over this thread's cap (the process then
/// aborts with "memory allocation of N bytes failed").
struct Capped;

// SAFETY: forwards to the system allocator, or returns null (refusal),
// which `GlobalAlloc` allows.
unsafe impl GlobalAlloc for Capped {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if over_cap(layout.size()) {
            return std::ptr::null_mut();
        }
        // SAFETY: the caller's contract, passed on.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: the caller's contract, passed on.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if over_cap(layout.size()) {
            return std::ptr::null_mut();
        }
        // SAFETY: the caller's contract, passed on.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if over_cap(new_size) {
            return std::ptr::null_mut();
        }
        // SAFETY: the caller's contract, passed on.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Capped = Capped;

/// The most memory one input may leave resident at its peak, beyond
/// what the process held before it: the loaders' largest image, decoded
/// and converted, with room.
const RESIDENT_CAP: u64 = 512 << 20;

/// One target at a time: the resident peak is the process's, so targets
/// running side by side would be charged each other's.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// This process's resident peak since the last reset, bytes (Linux).
fn resident_peak() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib << 10)
}

/// Runs `read` on one input; fails where it left more than
/// [`RESIDENT_CAP`] resident at its peak.
fn within_memory(read: impl FnOnce()) -> Result<(), TestCaseError> {
    // Writing 5 resets the peak to what is resident now.
    let reset = std::fs::write("/proc/self/clear_refs", "5").is_ok();
    let before = resident_peak();
    read();
    if let (true, Some(before), Some(after)) = (reset, before, resident_peak()) {
        prop_assert!(
            after.saturating_sub(before) <= RESIDENT_CAP,
            "{} MiB resident at the peak of one input",
            after.saturating_sub(before) >> 20
        );
    }
    Ok(())
}

/// Cases per target in CI: a fixed budget of about a minute in all.
const CI_CASES: u32 = 10_000;

fn cases() -> u32 {
    std::env::var("GRASPLINE_FUZZ_CASES")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(CI_CASES)
}

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz")
}

fn config(target: &str) -> Config {
    Config {
        cases: cases(),
        failure_persistence: Some(Box::new(FileFailurePersistence::Direct(
            // proptest reads the path relative to the working directory,
            // which for a test is the crate's.
            Box::leak(format!("../fuzz/proptest-regressions/{target}.txt").into_boxed_str()),
        ))),
        // Shrinking a slow reader's input can take longer than finding it.
        max_shrink_iters: 2_000,
        ..Config::default()
    }
}

/// The committed inputs of `target`, in name order.
fn corpus(target: &str) -> Vec<Vec<u8>> {
    let dir = fuzz_dir().join("corpus").join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e} (write it: see this file's head)", dir.display()))
        .flatten()
        .map(|e| e.path())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{}: empty corpus", dir.display());
    files.iter().map(|f| std::fs::read(f).unwrap()).collect()
}

/// One change to an input.
#[derive(Debug, Clone)]
enum Mutation {
    FlipBit(prop::sample::Index, u8),
    SetByte(prop::sample::Index, u8),
    /// A 4-byte integer known to trip readers, little or big endian.
    SetWord(prop::sample::Index, u32, bool),
    Cut(prop::sample::Index),
    Insert(prop::sample::Index, Vec<u8>),
    Remove(prop::sample::Index, usize),
    /// A stretch copied elsewhere (repeated records, nested lengths).
    Repeat(prop::sample::Index, usize, prop::sample::Index),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let word = prop::sample::select(vec![
        0,
        1,
        0x7f,
        0x80,
        0xff,
        0xffff,
        0x1_0000,
        0x7fff_ffff,
        0x8000_0000,
        0xffff_fffe,
        0xffff_ffff,
    ]);
    prop_oneof![
        (any::<prop::sample::Index>(), 0u8..8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        (any::<prop::sample::Index>(), any::<u8>()).prop_map(|(i, b)| Mutation::SetByte(i, b)),
        (any::<prop::sample::Index>(), word, any::<bool>())
            .prop_map(|(i, w, big)| Mutation::SetWord(i, w, big)),
        any::<prop::sample::Index>().prop_map(Mutation::Cut),
        (
            any::<prop::sample::Index>(),
            prop::collection::vec(any::<u8>(), 1..16)
        )
            .prop_map(|(i, b)| Mutation::Insert(i, b)),
        (any::<prop::sample::Index>(), 1usize..64).prop_map(|(i, n)| Mutation::Remove(i, n)),
        (
            any::<prop::sample::Index>(),
            1usize..256,
            any::<prop::sample::Index>()
        )
            .prop_map(|(from, n, to)| Mutation::Repeat(from, n, to)),
    ]
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let at = |i: &prop::sample::Index, len: usize| i.index(len.max(1)).min(len);
    match m {
        Mutation::FlipBit(i, b) if !bytes.is_empty() => {
            let k = i.index(bytes.len());
            bytes[k] ^= 1 << b;
        }
        Mutation::SetByte(i, b) if !bytes.is_empty() => {
            let k = i.index(bytes.len());
            bytes[k] = *b;
        }
        Mutation::SetWord(i, w, big) if bytes.len() >= 4 => {
            let k = i.index(bytes.len() - 3);
            let w = if *big {
                w.to_be_bytes()
            } else {
                w.to_le_bytes()
            };
            bytes[k..k + 4].copy_from_slice(&w);
        }
        Mutation::Cut(i) => bytes.truncate(at(i, bytes.len())),
        Mutation::Insert(i, new) => {
            let k = at(i, bytes.len());
            bytes.splice(k..k, new.iter().copied());
        }
        Mutation::Remove(i, n) => {
            let k = at(i, bytes.len());
            let end = (k + n).min(bytes.len());
            bytes.drain(k..end);
        }
        Mutation::Repeat(from, n, to) if !bytes.is_empty() => {
            let k = from.index(bytes.len());
            let stretch = bytes[k..(k + n).min(bytes.len())].to_vec();
            let t = at(to, bytes.len());
            bytes.splice(t..t, stretch);
        }
        _ => {}
    }
}

/// An input for `target`: a corpus entry with one to eight mutations, or
/// (one case in eight) random bytes.
fn input(target: &'static str) -> impl Strategy<Value = Vec<u8>> {
    let seeds = corpus(target);
    let mutated = (
        prop::sample::select(seeds),
        prop::collection::vec(mutation(), 1..8),
    )
        .prop_map(|(mut bytes, mutations)| {
            for m in &mutations {
                apply(&mut bytes, m);
            }
            bytes
        });
    prop_oneof![
        7 => mutated,
        1 => prop::collection::vec(any::<u8>(), 0..512),
    ]
}

/// Decodes `bytes` as `M`; one that decodes must encode and decode again
/// to the same bytes.
fn decodes_cleanly<M: codec::Message>(bytes: &[u8]) -> Result<(), TestCaseError> {
    if let Ok(message) = codec::decode::<M>(bytes) {
        let again = codec::encode(&message);
        let twice = codec::decode::<M>(&again)
            .map_err(|e| TestCaseError::fail(format!("re-encoded message refused: {e}")))?;
        prop_assert_eq!(codec::encode(&twice), again);
    }
    Ok(())
}

/// Every wire type, each a valid example.
fn wire_examples() -> Vec<(&'static str, Vec<u8>)> {
    let beat = MemberBeat {
        stage: Stage::Closing,
        member: 3,
        implementation: "learned".into(),
        state: MemberState::Serving,
        pid: 4242,
        processed: 17,
        rejected: 1,
    };
    let ledger = LedgerStatus {
        pid: 4242,
        objects_admitted: 10,
        objects_done: 8,
        objects_left: 90,
        candidates_in_flight: 21,
        accepted: 30,
        dropped: vec![ReasonCount {
            stage: Stage::Lifting,
            reason: graspline_proto::ReasonCode::SlipsWhileLifting,
            count: 12,
        }],
        replays: 1,
        duplicates: 0,
        members: vec![MemberLoad {
            stage: Stage::Lowering,
            member: 1,
            state: MemberState::Draining,
            implementation: "exact".into(),
            in_flight: 4,
        }],
    };
    let swap = ControlRequest::Swap {
        stage: Stage::Lowering,
        implementation: "exact".into(),
        id: 7,
    };
    let terminal = Terminal {
        seq: 5,
        outcome: Outcome::Dropped(fixtures::drop_event(2, 3)),
        attempts: 1,
        latency_us: 1234,
    };
    vec![
        ("object_image", codec::encode(&fixtures::object_image(1))),
        (
            "candidate",
            codec::encode(&fixtures::candidate_with_patch(1, 2)),
        ),
        (
            "accepted_grasp",
            codec::encode(&fixtures::accepted_grasp(1, 0)),
        ),
        ("drop_event", codec::encode(&fixtures::drop_event(1, 1))),
        ("member_beat", codec::encode(&beat)),
        ("ledger_status", codec::encode(&ledger)),
        ("terminal", codec::encode(&terminal)),
        ("control_request", codec::encode(&swap)),
        (
            "control_reply",
            codec::encode(&ControlReply {
                request: ControlRequest::Scale {
                    stage: Stage::Closing,
                    instances: 2,
                    id: 8,
                },
                error: Some("no".into()),
            }),
        ),
        (
            "object_done",
            codec::encode(&ObjectDone {
                object_id: ObjectId(3),
                candidates: 12,
                accepted: 4,
                latency_us: 99,
            }),
        ),
        (
            "resend_terminals",
            codec::encode(&ResendTerminals { after_seq: Some(9) }),
        ),
    ]
}

/// The wire corpus is this build's format: a stale one (an older wire
/// version) would test little beyond the header.
#[test]
fn the_wire_corpus_is_of_this_wire_version() {
    let stale = corpus("wire")
        .iter()
        .filter(|b| codec::peek_kind(b).is_err())
        .count();
    assert_eq!(
        stale, 0,
        "{stale} wire corpus files no longer decode: write the corpus afresh (this file's head)"
    );
}

fn wire_decodes_cleanly(bytes: &[u8]) -> Result<(), TestCaseError> {
    use graspline_proto::{AcceptedGrasp, Candidate, DropEvent, ObjectImage};
    decodes_cleanly::<ObjectImage>(bytes)?;
    decodes_cleanly::<Candidate>(bytes)?;
    decodes_cleanly::<AcceptedGrasp>(bytes)?;
    decodes_cleanly::<DropEvent>(bytes)?;
    decodes_cleanly::<MemberBeat>(bytes)?;
    decodes_cleanly::<LedgerStatus>(bytes)?;
    decodes_cleanly::<Terminal>(bytes)?;
    decodes_cleanly::<ControlRequest>(bytes)?;
    decodes_cleanly::<ControlReply>(bytes)?;
    decodes_cleanly::<ObjectDone>(bytes)?;
    decodes_cleanly::<ResendTerminals>(bytes)?;
    // And as the recorder reads them, into JSON.
    if let Ok(kind) = codec::peek_kind(bytes) {
        let _ = graspline_recorder::message_json(kind, bytes);
    }
    Ok(())
}

#[test]
fn wire_messages() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    proptest!(config("wire"), |(bytes in input("wire"))| {
        let mut checked = Ok(());
        within_memory(|| checked = wire_decodes_cleanly(&bytes))?;
        checked?;
    });
}

#[test]
fn mask_images() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    proptest!(config("image"), |(bytes in input("image"))| {
        let reading = graspline_sim::load::MaskReading::default();
        within_memory(|| {
            let _ = graspline_sim::load::read_part_from_bytes(
                "fuzz.png".into(),
                &bytes,
                2.0,
                graspline_proto::Material::Steel,
                reading,
            );
        })?;
    });
}

#[test]
fn polygon_json() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    proptest!(config("polygon"), |(bytes in input("polygon"))| {
        within_memory(|| {
            let _ = graspline_sim::load::part_from_json_bytes(
                "fuzz.json".into(),
                &bytes,
                graspline_proto::Material::Aluminium,
            );
        })?;
    });
}

#[test]
fn launch_toml() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    proptest!(config("launch"), |(bytes in input("launch"))| {
        within_memory(|| {
            if let Ok(file) = graspline::launchfile::LaunchFile::parse(
                "fuzz.toml",
                &String::from_utf8_lossy(&bytes),
            ) {
                // What `up` derives from a file it accepted must hold too.
                let _ = file.bus_config();
                let _ = file.hosts();
            }
        })?;
    });
}

#[test]
fn mcap_recordings() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    CAP.with(|c| c.set(MCAP_ALLOCATION_CAP));
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    proptest!(config("mcap"), |(bytes in input("mcap"))| {
        std::fs::write(&path, &bytes).unwrap();
        within_memory(|| {
            let _ = graspline_recorder::report::read(&path);
            let _ = graspline_recorder::report::logged_span(&path);
            graspline_recorder::report::each_terminal_in(&path, |_, _| {});
        })?;
    });
}

/// Writes `fuzz/corpus/` afresh from valid examples of each target.
#[test]
#[ignore = "writes the committed corpus; run by hand"]
fn write_the_corpus() {
    let root = fuzz_dir().join("corpus");
    let write = |target: &str, name: &str, bytes: &[u8]| {
        let dir = root.join(target);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(name), bytes).unwrap();
    };
    for (name, bytes) in wire_examples() {
        write("wire", &format!("{name}.bin"), &bytes);
    }
    // Masks: a small disc with a notch, in every format the loader reads.
    let mask = image::GrayImage::from_fn(24, 20, |x, y| {
        let (dx, dy) = (x as f32 - 11.5, y as f32 - 9.5);
        let inside = dx * dx + dy * dy < 64.0 && !(x > 14 && (8..12).contains(&y));
        image::Luma([if inside { 255 } else { 0 }])
    });
    let encoded = |image: &image::DynamicImage, format| {
        let mut out = std::io::Cursor::new(Vec::new());
        image.write_to(&mut out, format).unwrap();
        out.into_inner()
    };
    let grey = image::DynamicImage::ImageLuma8(mask.clone());
    for (name, format) in [
        ("disc.png", image::ImageFormat::Png),
        ("disc.tiff", image::ImageFormat::Tiff),
        ("disc.bmp", image::ImageFormat::Bmp),
        ("disc.pgm", image::ImageFormat::Pnm),
    ] {
        write("image", name, &encoded(&grey, format));
    }
    let alpha = image::DynamicImage::ImageRgba8(image::RgbaImage::from_fn(24, 20, |x, y| {
        image::Rgba([200, 90, 30, mask.get_pixel(x, y).0[0]])
    }));
    write(
        "image",
        "alpha.png",
        &encoded(&alpha, image::ImageFormat::Png),
    );
    let deep = image::DynamicImage::ImageLuma16(image::ImageBuffer::from_fn(24, 20, |x, y| {
        image::Luma([u16::from(mask.get_pixel(x, y).0[0] > 0)])
    }));
    write(
        "image",
        "labels16.png",
        &encoded(&deep, image::ImageFormat::Png),
    );
    write(
        "image",
        "disc.pbm",
        format!(
            "P1\n24 20\n{}",
            mask.pixels()
                .map(|p| if p.0[0] > 0 { "1 " } else { "0 " })
                .collect::<String>()
        )
        .as_bytes(),
    );
    write(
        "polygon",
        "square.json",
        br#"{"points_mm": [[0, 0], [40, 0], [40, 40], [0, 40]]}"#,
    );
    write(
        "polygon",
        "ell.json",
        br#"{"points_mm": [[0.0, 0.0], [60.5, 0.0], [60.5, 12.25], [15, 12.25], [15, 45], [0, 45]]}"#,
    );
    let launch = Path::new(env!("CARGO_MANIFEST_DIR"));
    for name in ["local.toml", "zenoh-two-hosts.toml"] {
        write("launch", name, &std::fs::read(launch.join(name)).unwrap());
    }
    write(
        "launch",
        "small.toml",
        b"[bus]\nroot = \"f\"\ntransport = \"zenoh\"\n[source]\nobjects = 5\n\
          [stages.lowering]\nimplementation = \"exact\"\ninstances = 2\n\
          [stages.closing]\nmirrors = 1\n[stages.lifting]\n\
          [recorder]\nout = \"r.mcap\"\nrotate_minutes = 1.5\nkeep_days = 3\n\
          [gripper]\ngrip_force_n = 3.0\n",
    );
    write("mcap", "small.mcap", &small_recording(true));
    write("mcap", "tiny.mcap", &small_recording(false));
}

/// A recording as the recorder writes one, of a message of each kind,
/// uncompressed and in small chunks (so that mutations meet record
/// boundaries rather than a compressed stream's checksum); without
/// `schemas` (they are most of its bytes) its channels name none.
fn small_recording(schemas: bool) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    {
        let mut writer = mcap::WriteOptions::new()
            .profile("graspline")
            .compression(None)
            .chunk_size(Some(1024))
            .create(&mut out)
            .unwrap();
        let examples = wire_examples();
        for (t, (suffix, kind)) in graspline_proto::topics::ALL.iter().enumerate() {
            let Some((_, bytes)) = examples
                .iter()
                .find(|(_, b)| codec::peek_kind(b).is_ok_and(|k| k == *kind))
            else {
                continue;
            };
            let schema = if schemas {
                writer
                    .add_schema(
                        kind.name(),
                        "jsonschema",
                        &graspline_recorder::schema_json(*kind),
                    )
                    .unwrap()
            } else {
                0
            };
            let channel = writer
                .add_channel(schema, &format!("/{suffix}"), "json", &Default::default())
                .unwrap();
            let json = graspline_recorder::message_json(*kind, bytes).unwrap();
            let data = serde_json::to_vec(&json).unwrap();
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: t as u32,
                log_time: 1_000 + t as u64,
                publish_time: 1_000 + t as u64,
            };
            writer.write_to_known_channel(&header, &data).unwrap();
        }
        writer.finish().unwrap();
    }
    out.into_inner()
}
