use anyhow::Context;
use graspline_bus::{Bus, BusArgs};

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
    let peers: Vec<_> = bus
        .alive_peers()?
        .into_iter()
        .filter(|p| p.name != bus.node_name())
        .collect();
    // If this node was the root's last, nothing of the root stays behind
    // (its node counter included).
    drop(bus);
    Bus::remove_root_leftovers(&config);
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "peers": peers, "reaped_dead": reaped })
        );
        return Ok(());
    }
    println!("{:<32} {:>8}", "node", "pid");
    for p in &peers {
        let pid = p.process_id.map_or("-".to_owned(), |p| p.to_string());
        println!("{:<32} {:>8}", p.name, pid);
    }
    if reaped > 0 {
        println!("(cleaned up after {reaped} dead node(s))");
    }
    Ok(())
}
