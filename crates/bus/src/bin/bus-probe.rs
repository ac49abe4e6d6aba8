//! `graspline-bus-probe`: sends or receives numbered fixture messages on one
//! topic and reports, as one JSON line, exactly what it saw. The bus's
//! cross-process tests drive it; it also answers "is anything flowing on
//! this root?" on a live system.

use std::io::Write;
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand, ValueEnum};
use graspline_bus::{Bus, BusArgs, BusError, Publisher, RawPublisher, Subscriber};
use graspline_proto::{Message, fixtures};

#[derive(Parser)]
#[command(about = "Send or receive numbered test messages on the graspline bus")]
struct Args {
    #[command(flatten)]
    bus: BusArgs,
    /// Topic below the root.
    #[arg(long, default_value = "probe")]
    topic: String,
    /// Which message type to carry.
    #[arg(long, value_enum)]
    kind: Kind,
    #[command(subcommand)]
    role: Role,
}

#[derive(Clone, Copy, ValueEnum)]
enum Kind {
    Object,
    CandidatePatch,
    CandidateImage,
    Drop,
    Accepted,
}

#[derive(Subcommand)]
enum Role {
    /// Publish messages 0..n, once a subscriber is there.
    Send {
        #[arg(long)]
        n: u64,
        /// After every k-th message also publish a corrupt payload.
        #[arg(long)]
        garbage_every: Option<u64>,
        /// After sending, keep the publisher until stdin closes: iceoryx2
        /// loses samples of a publisher that is gone before the subscriber
        /// first mapped its memory (see ARCHITECTURE.md, known limits).
        #[arg(long)]
        hold: bool,
    },
    /// Print `ready`, then receive n messages and check each one.
    Recv {
        #[arg(long)]
        n: u64,
        /// Sleep this long per message: a slow subscriber.
        #[arg(long, default_value_t = 0)]
        slow_us: u64,
        /// Also wait for this many corrupt payloads (counted, skipped).
        #[arg(long, default_value_t = 0)]
        expect_rejected: u64,
        /// Give up after this many seconds without a message.
        #[arg(long, default_value_t = 60)]
        idle_timeout_s: u64,
    },
}

fn main() {
    let args = Args::parse();
    if let Err(e) = run(&args) {
        eprintln!("graspline-bus-probe: {e}");
        std::process::exit(2);
    }
}

fn run(args: &Args) -> Result<(), BusError> {
    let config = args.bus.to_config()?;
    let name = match args.role {
        Role::Send { .. } => "probe-send",
        Role::Recv { .. } => "probe-recv",
    };
    let bus = Bus::open(&config, &format!("{name}-{}", std::process::id()))?;
    let topic = format!("{}/{}", config.root, args.topic);
    match args.kind {
        Kind::Object => role(&bus, &topic, &args.role, fixtures::object_image),
        Kind::CandidatePatch => role(&bus, &topic, &args.role, |s| {
            fixtures::candidate_with_patch(s, 3)
        }),
        Kind::CandidateImage => role(&bus, &topic, &args.role, |s| {
            fixtures::candidate_with_image(s, 3, 64)
        }),
        Kind::Drop => role(&bus, &topic, &args.role, |s| fixtures::drop_event(s, 3)),
        Kind::Accepted => role(&bus, &topic, &args.role, |s| fixtures::accepted_grasp(s, 3)),
    }
}

fn role<M: Message + PartialEq>(
    bus: &Bus,
    topic: &str,
    role: &Role,
    make: impl Fn(u64) -> M,
) -> Result<(), BusError> {
    match *role {
        Role::Send {
            n,
            garbage_every,
            hold,
        } => {
            let publisher: Publisher<M> = bus.publisher_on(topic)?;
            let raw: RawPublisher = bus.raw_publisher(topic)?;
            publisher.wait_for_subscriber(Duration::from_secs(60))?;
            let mut garbage = 0u64;
            for seq in 0..n {
                publisher.publish(&make(seq))?;
                if garbage_every.is_some_and(|k| k > 0 && (seq + 1) % k == 0) {
                    // Valid header, body cut short: the hardest kind of
                    // corrupt to spot.
                    let mut bytes = graspline_proto::codec::encode(&make(seq));
                    bytes.truncate(bytes.len() / 2);
                    raw.publish_bytes(&bytes)?;
                    raw.publish_bytes(b"definitely not graspline")?;
                    garbage += 2;
                }
            }
            println!("{{\"sent\":{n},\"garbage\":{garbage}}}");
            std::io::stdout().flush().ok();
            if hold {
                std::io::copy(&mut std::io::stdin(), &mut std::io::sink()).ok();
            }
        }
        Role::Recv {
            n,
            slow_us,
            expect_rejected,
            idle_timeout_s,
        } => {
            let mut subscriber: Subscriber<M> = bus.subscriber_on(topic)?;
            println!("ready");
            std::io::stdout().flush().ok();
            let idle = Duration::from_secs(idle_timeout_s);
            let (mut mismatched, mut missing, mut seq) = (0u64, 0u64, 0u64);
            // Messages from different publishers may interleave in any
            // order, so wait for both counts rather than for the last one.
            while seq < n || subscriber.stats().rejected < expect_rejected {
                match subscriber.next_deadline(Some(Instant::now() + idle))? {
                    Some(Ok(m)) => {
                        if m != make(seq) {
                            mismatched += 1;
                        }
                        seq += 1;
                    }
                    Some(Err(_)) => {}
                    None => {
                        missing = n.saturating_sub(seq);
                        break;
                    }
                }
                if slow_us > 0 {
                    std::thread::sleep(Duration::from_micros(slow_us));
                }
            }
            let stats = subscriber.stats();
            println!(
                "{{\"received\":{},\"rejected\":{},\"mismatched\":{mismatched},\"missing\":{missing}}}",
                stats.received, stats.rejected
            );
        }
    }
    Ok(())
}
