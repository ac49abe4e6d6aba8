use anyhow::Context;
use graspline_bus::{Bus, BusArgs, Transport};

#[derive(clap::Args)]
pub struct PeersArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: &PeersArgs) -> anyhow::Result<()> {
    let config = args.bus.to_config()?;
    let bus = Bus::open(&config, &format!("peers-{}", std::process::id()))
        .with_context(|| format!("joining the bus at root {:?}", config.root.as_str()))?;
    let reaped = bus.reap_dead_nodes();
    let presence = bus.presence()?;
    let peers: Vec<_> = presence
        .peers
        .into_iter()
        .filter(|p| p.name != bus.node_name())
        .collect();
    let unreached = presence.unreached;
    // If this node was the root's last, nothing of the root stays behind
    // (its node counter included).
    bus.close_now();
    Bus::remove_root_leftovers(&config);
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "peers": peers, "unreached": unreached, "reaped_dead": reaped })
        );
    } else {
        println!("{:<32} {:<24} {:>8}", "node", "host", "pid");
        for p in &peers {
            let pid = p.process_id.map_or("-".to_owned(), |p| p.to_string());
            println!(
                "{:<32} {:<24} {:>8}",
                p.name,
                p.host.as_deref().unwrap_or("-"),
                pid
            );
        }
        if reaped > 0 {
            println!("(cleaned up after {reaped} dead node(s))");
        }
        if peers.is_empty() {
            println!(
                "(no node alive on root {:?} over {}{})",
                config.root.as_str(),
                config.transport.as_str(),
                if config.zenoh.connect.is_empty() && config.transport == Transport::Zenoh {
                    ", and none dialled: name a peer with --zenoh-connect"
                } else {
                    ""
                }
            );
        }
    }
    // Their nodes are missing above and their data does not arrive here:
    // a pipeline's processes here would not reach them either.
    anyhow::ensure!(
        unreached.is_empty(),
        "{} zenoh session(s) that the nodes above are linked to could not be reached from here: {} (their listen addresses do not route to this host: their nodes are missing above, and their data does not arrive here)",
        unreached.len(),
        unreached.join(", ")
    );
    Ok(())
}
