//! The ground stations we talk to: every source address that sent us a valid frame (expired
//! after a silence), plus the configured push targets (kept for good). Each peer has its own
//! telemetry schedule, so one ground station changing a rate does not change another's, and
//! its own mode numbering ([`NumberingRule`]), so MAVSDK and MAVProxy both name our modes.

use std::net::SocketAddr;
use std::time::Duration;

use crate::clock::MonoTime;

use super::modes::{Numbering, NumberingRule};
use super::telemetry::Schedule;

#[derive(Debug, Clone)]
pub struct Peer {
    pub addr: SocketAddr,
    /// A configured push target (`--gcs-target`): never expires.
    pub configured: bool,
    /// Last valid frame from this address (`None`: a target that never spoke).
    pub last_heard: Option<MonoTime>,
    /// System and component id of its last frame.
    pub system_id: u8,
    pub component_id: u8,
    pub schedule: Schedule,
    /// How `custom_mode` is numbered in what it is sent and read in what it sends: from its
    /// system id, decided again on every frame.
    pub numbering: Numbering,
}

#[derive(Debug, Clone)]
pub struct Peers {
    peers: Vec<Peer>,
    timeout: Duration,
    max_peers: usize,
    numbering: NumberingRule,
}

impl Peers {
    pub fn new(
        targets: &[SocketAddr],
        timeout: Duration,
        max_peers: usize,
        numbering: NumberingRule,
        now: MonoTime,
    ) -> Self {
        let mut peers = Peers {
            peers: Vec::new(),
            timeout,
            max_peers: max_peers.max(targets.len()),
            numbering,
        };
        for addr in targets {
            if peers.find(*addr).is_none() {
                peers.peers.push(Peer {
                    addr: *addr,
                    configured: true,
                    last_heard: None,
                    system_id: 0,
                    component_id: 0,
                    schedule: Schedule::new(now),
                    numbering: peers.numbering.for_peer(None),
                });
            }
        }
        peers
    }

    fn find(&self, addr: SocketAddr) -> Option<usize> {
        self.peers.iter().position(|peer| peer.addr == addr)
    }

    /// Records a valid frame from `addr`; returns its index, or `None` when the table is full.
    pub fn heard(
        &mut self,
        addr: SocketAddr,
        system_id: u8,
        component_id: u8,
        now: MonoTime,
    ) -> Option<usize> {
        let index = match self.find(addr) {
            Some(index) => index,
            None => {
                self.expire(now);
                if self.peers.len() >= self.max_peers {
                    return None;
                }
                self.peers.push(Peer {
                    addr,
                    configured: false,
                    last_heard: None,
                    system_id,
                    component_id,
                    schedule: Schedule::new(now),
                    numbering: self.numbering.for_peer(Some(system_id)),
                });
                self.peers.len() - 1
            }
        };
        let peer = &mut self.peers[index];
        peer.last_heard = Some(now);
        peer.system_id = system_id;
        peer.component_id = component_id;
        peer.numbering = self.numbering.for_peer(Some(system_id));
        Some(index)
    }

    /// Drops peers silent for longer than the timeout (configured targets stay).
    pub fn expire(&mut self, now: MonoTime) {
        let timeout = self.timeout;
        self.peers.retain(|peer| {
            peer.configured
                || peer
                    .last_heard
                    .is_some_and(|heard| now.saturating_since(heard) <= timeout)
        });
    }

    /// The numbering of `addr`: its peer's, or an unheard peer's when it has none.
    pub fn numbering(&self, addr: SocketAddr) -> Numbering {
        self.peers
            .iter()
            .find(|peer| peer.addr == addr)
            .map_or_else(|| self.unheard_numbering(), |peer| peer.numbering)
    }

    /// The numbering of a peer not heard from yet (ArduSub's, unless PX4's is forced).
    pub fn unheard_numbering(&self) -> Numbering {
        self.numbering.for_peer(None)
    }

    /// Every peer's address and numbering.
    pub fn numbered(&self) -> Vec<(SocketAddr, Numbering)> {
        self.peers
            .iter()
            .map(|peer| (peer.addr, peer.numbering))
            .collect()
    }

    pub fn get_mut(&mut self, addr: SocketAddr) -> Option<&mut Peer> {
        self.peers.iter_mut().find(|peer| peer.addr == addr)
    }

    pub fn iter(&self) -> impl Iterator<Item = &Peer> {
        self.peers.iter()
    }

    pub fn iter_mut(&mut self) -> impl Iterator<Item = &mut Peer> {
        self.peers.iter_mut()
    }

    pub fn addrs(&self) -> impl Iterator<Item = SocketAddr> + '_ {
        self.peers.iter().map(|peer| peer.addr)
    }

    pub fn len(&self) -> usize {
        self.peers.len()
    }

    pub fn is_empty(&self) -> bool {
        self.peers.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gcs::modes::ModeNumbers;

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    fn per_peer() -> NumberingRule {
        NumberingRule {
            numbers: ModeNumbers::PerPeer,
            px4_system_ids: vec![245],
        }
    }

    #[test]
    fn peers_expire_but_targets_stay() {
        let t0 = MonoTime::ZERO;
        let mut peers = Peers::new(&[addr(14550)], Duration::from_secs(10), 16, per_peer(), t0);
        peers.heard(addr(40000), 255, 190, t0);
        peers.heard(addr(40001), 255, 190, t0 + Duration::from_secs(5));
        assert_eq!(peers.len(), 3);
        peers.expire(t0 + Duration::from_secs(11));
        let left: Vec<_> = peers.addrs().collect();
        assert_eq!(left, vec![addr(14550), addr(40001)]);
        peers.expire(t0 + Duration::from_secs(30));
        assert_eq!(peers.addrs().collect::<Vec<_>>(), vec![addr(14550)]);
        // A target that speaks is the same peer, not a second one.
        assert_eq!(peers.numbering(addr(14550)), Numbering::Ardusub);
        peers.heard(addr(14550), 245, 190, t0 + Duration::from_secs(31));
        assert_eq!(peers.len(), 1);
        assert_eq!(peers.numbering(addr(14550)), Numbering::Px4);
    }

    #[test]
    fn each_peer_is_numbered_by_its_system_id() {
        let t0 = MonoTime::ZERO;
        let mut peers = Peers::new(&[], Duration::from_secs(10), 4, per_peer(), t0);
        peers.heard(addr(1), 245, 190, t0);
        peers.heard(addr(2), 255, 190, t0);
        assert_eq!(
            peers.numbered(),
            vec![(addr(1), Numbering::Px4), (addr(2), Numbering::Ardusub)]
        );
        // Decided again on every frame: the address now speaks for another system.
        peers.heard(addr(1), 255, 0, t0);
        assert_eq!(peers.numbering(addr(1)), Numbering::Ardusub);
        assert_eq!(peers.numbering(addr(3)), Numbering::Ardusub);
    }

    #[test]
    fn table_is_bounded() {
        let t0 = MonoTime::ZERO;
        let mut peers = Peers::new(&[], Duration::from_secs(10), 2, per_peer(), t0);
        assert!(peers.heard(addr(1), 1, 1, t0).is_some());
        assert!(peers.heard(addr(2), 1, 1, t0).is_some());
        assert!(peers.heard(addr(3), 1, 1, t0).is_none());
        assert!(peers
            .heard(addr(3), 1, 1, t0 + Duration::from_secs(11))
            .is_some());
    }
}
