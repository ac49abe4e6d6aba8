/// A node seen alive on the bus.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Peer {
    /// Its node name (`lowering-0`).
    pub name: String,
    /// Its process id, where the transport knows it (iceoryx2 does).
    pub process_id: Option<u32>,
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
