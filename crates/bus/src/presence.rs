/// A node seen alive on the bus.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Peer {
    /// Its node name (`lowering-0`).
    pub name: String,
    /// Its process id, where the transport knows it (iceoryx2 does).
    pub process_id: Option<u32>,
}
