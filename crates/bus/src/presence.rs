/// A node seen alive on the bus.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Peer {
    /// Its node name (`lowering-0`).
    pub name: String,
    /// The host it runs on (the kernel's host name), where known.
    pub host: Option<String>,
    /// Its process id on that host.
    pub process_id: Option<u32>,
}

/// This host's name as the kernel has it, in the characters a zenoh key
/// chunk and a table column can hold; `None` where the OS does not say.
pub(crate) fn host_name() -> Option<String> {
    let raw = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())?;
    let name: String = raw
        .trim()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_') {
                c
            } else {
                '_'
            }
        })
        .collect();
    (!name.is_empty()).then_some(name)
}

/// Who is on the bus, as one node sees it.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct Presence {
    /// The nodes alive, this one included, by name.
    pub peers: Vec<Peer>,
    /// zenoh sessions that nodes linked to this one are linked to, but
    /// this one could not link to (their zenoh ids): a listen address of
    /// theirs does not reach from here, and what they publish does not
    /// arrive here either. Always empty on iceoryx2.
    pub unreached: Vec<String>,
}
