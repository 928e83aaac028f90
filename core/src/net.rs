//! Who may talk to the robot: the one allow-list every network input goes through.
//!
//! A datagram that parses is a human pose, and a human pose becomes the robot's joint
//! targets, so every channel that can move the robot admits one peer only. A
//! [`PeerPolicy`] says which: a configured address ([`PeerPolicy::Only`], an IP address
//! with or without a port), or the first peer heard ([`PeerPolicy::FirstHeard`]), which
//! is then kept until the channel is stopped. [`PeerPin`] applies the policy datagram by
//! datagram and counts what it drops; the MVN receiver uses it, and so does any later
//! channel (telemetry, parameters, emergency stop).
//!
//! Written in URLs as a `from` query: `mvn://0.0.0.0:9763?from=192.168.1.20` (any port of
//! that host) or `?from=192.168.1.20:50000` (that socket only).

use serde::{Deserialize, Serialize};
use std::fmt;
use std::net::{IpAddr, SocketAddr};
use std::str::FromStr;
use thiserror::Error;

/// Which peer a channel admits.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub enum PeerPolicy {
    /// The first peer whose datagram the channel accepts as valid, by IP address, kept
    /// until the channel stops.
    #[default]
    FirstHeard,
    /// Only this peer.
    Only(PeerAddr),
}

/// A configured peer: a host (any source port) or one socket.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum PeerAddr {
    Host(IpAddr),
    Socket(SocketAddr),
}

impl PeerAddr {
    /// Whether a datagram from `from` comes from this peer.
    pub fn matches(&self, from: SocketAddr) -> bool {
        match *self {
            PeerAddr::Host(ip) => same_ip(ip, from.ip()),
            PeerAddr::Socket(s) => same_ip(s.ip(), from.ip()) && s.port() == from.port(),
        }
    }
}

/// IPv4 peers reach a dual-stack socket as IPv4-mapped IPv6 addresses: compare both forms.
fn same_ip(a: IpAddr, b: IpAddr) -> bool {
    a.to_canonical() == b.to_canonical()
}

impl fmt::Display for PeerAddr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PeerAddr::Host(ip) => write!(f, "{ip}"),
            PeerAddr::Socket(s) => write!(f, "{s}"),
        }
    }
}

/// A peer address that is neither `IP` nor `IP:PORT`.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
#[error("peer address {text:?} is neither an IP address nor IP:PORT")]
pub struct BadPeerAddr {
    pub text: String,
}

impl FromStr for PeerAddr {
    type Err = BadPeerAddr;

    fn from_str(text: &str) -> Result<PeerAddr, BadPeerAddr> {
        let t = text.trim();
        if let Ok(ip) = t.parse::<IpAddr>() {
            return Ok(PeerAddr::Host(ip));
        }
        // `[v6]` without a port
        if let Some(ip) = t
            .strip_prefix('[')
            .and_then(|r| r.strip_suffix(']'))
            .and_then(|r| r.parse::<IpAddr>().ok())
        {
            return Ok(PeerAddr::Host(ip));
        }
        t.parse::<SocketAddr>()
            .map(PeerAddr::Socket)
            .map_err(|_| BadPeerAddr {
                text: text.to_string(),
            })
    }
}

impl fmt::Display for PeerPolicy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PeerPolicy::FirstHeard => f.write_str("first sender heard"),
            PeerPolicy::Only(p) => write!(f, "only {p}"),
        }
    }
}

/// What a [`PeerPin`] has seen (for reports and the workbench's source panel).
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PeerStats {
    /// The peer admitted: the configured one once heard, or the first one heard; the
    /// source address of its latest datagram.
    pub peer: Option<SocketAddr>,
    /// Datagrams dropped because they came from another peer.
    pub dropped_foreign: u64,
    /// Source of the latest dropped datagram.
    pub last_foreign: Option<SocketAddr>,
}

/// Applies a [`PeerPolicy`] to incoming datagrams. Allocation-free.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct PeerPin {
    policy: PeerPolicy,
    pinned: Option<IpAddr>,
    stats: PeerStats,
}

/// Verdict of [`PeerPin::check`].
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Admission {
    /// From the admitted peer.
    Admit,
    /// Nobody pinned yet (first-heard policy): use the datagram, and call
    /// [`PeerPin::pin`] if it was valid.
    Unpinned,
    /// From another peer: drop it (already counted).
    Drop,
}

impl PeerPin {
    pub fn new(policy: PeerPolicy) -> PeerPin {
        PeerPin {
            policy,
            pinned: None,
            stats: PeerStats::default(),
        }
    }

    pub fn policy(&self) -> PeerPolicy {
        self.policy
    }

    /// Whether a datagram from `from` is admitted. Counts drops; for the first-heard
    /// policy, a datagram before any pin is [`Admission::Unpinned`] so that only a valid
    /// datagram pins its sender (a stranger's garbage does not take the channel).
    pub fn check(&mut self, from: SocketAddr) -> Admission {
        let admitted = match (self.policy, self.pinned) {
            (PeerPolicy::Only(p), _) => p.matches(from),
            (PeerPolicy::FirstHeard, Some(ip)) => same_ip(ip, from.ip()),
            (PeerPolicy::FirstHeard, None) => return Admission::Unpinned,
        };
        if admitted {
            self.stats.peer = Some(from);
            Admission::Admit
        } else {
            self.stats.dropped_foreign += 1;
            self.stats.last_foreign = Some(from);
            Admission::Drop
        }
    }

    /// Pins `from` (first-heard policy; a configured peer needs no pin).
    pub fn pin(&mut self, from: SocketAddr) {
        if self.policy == PeerPolicy::FirstHeard && self.pinned.is_none() {
            self.pinned = Some(from.ip());
            self.stats.peer = Some(from);
            tracing::info!(peer = %from, "stream pinned to its first sender");
        }
    }

    /// Forgets the pinned peer (the channel was stopped); counters stay.
    pub fn unpin(&mut self) {
        self.pinned = None;
    }

    pub fn stats(&self) -> PeerStats {
        self.stats
    }
}

/// Splits `?from=PEER` (the only query key) off a URL's authority part. Returns the
/// part before the query and the policy.
pub fn split_from_query(rest: &str) -> Result<(&str, PeerPolicy), FromQueryError> {
    let Some((head, query)) = rest.split_once('?') else {
        return Ok((rest, PeerPolicy::FirstHeard));
    };
    let mut policy = PeerPolicy::FirstHeard;
    for pair in query.split('&').filter(|p| !p.is_empty()) {
        let (key, value) = pair.split_once('=').unwrap_or((pair, ""));
        match key {
            "from" => {
                let peer = value.parse::<PeerAddr>().map_err(FromQueryError::Peer)?;
                policy = PeerPolicy::Only(peer);
            }
            _ => {
                return Err(FromQueryError::UnknownKey {
                    key: key.to_string(),
                })
            }
        }
    }
    Ok((head, policy))
}

/// A URL query the allow-list cannot read.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum FromQueryError {
    #[error(transparent)]
    Peer(BadPeerAddr),
    #[error("unknown query key {key:?} (the only one is from=ADDR)")]
    UnknownKey { key: String },
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sa(s: &str) -> SocketAddr {
        s.parse().unwrap()
    }

    #[test]
    fn first_heard_pins_the_first_valid_sender_by_host() {
        let mut pin = PeerPin::new(PeerPolicy::FirstHeard);
        assert_eq!(pin.check(sa("127.0.0.2:4000")), Admission::Unpinned);
        pin.pin(sa("127.0.0.2:4000"));
        assert_eq!(pin.check(sa("127.0.0.2:4001")), Admission::Admit);
        assert_eq!(pin.check(sa("127.0.0.3:4000")), Admission::Drop);
        assert_eq!(pin.stats().dropped_foreign, 1);
        assert_eq!(pin.stats().last_foreign, Some(sa("127.0.0.3:4000")));
        assert_eq!(pin.stats().peer, Some(sa("127.0.0.2:4001")));
        pin.unpin();
        assert_eq!(pin.check(sa("127.0.0.3:4000")), Admission::Unpinned);
    }

    #[test]
    fn a_configured_peer_is_the_only_one_admitted() {
        let mut pin = PeerPin::new(PeerPolicy::Only("192.168.1.20".parse().unwrap()));
        assert_eq!(pin.check(sa("192.168.1.20:9")), Admission::Admit);
        assert_eq!(pin.check(sa("192.168.1.21:9")), Admission::Drop);
        pin.pin(sa("192.168.1.21:9"));
        assert_eq!(pin.check(sa("192.168.1.21:9")), Admission::Drop);
        let mut exact = PeerPin::new(PeerPolicy::Only("10.0.0.1:5000".parse().unwrap()));
        assert_eq!(exact.check(sa("10.0.0.1:5000")), Admission::Admit);
        assert_eq!(exact.check(sa("10.0.0.1:5001")), Admission::Drop);
    }

    #[test]
    fn ipv4_mapped_senders_match_their_ipv4_address() {
        let mut pin = PeerPin::new(PeerPolicy::Only("127.0.0.2".parse().unwrap()));
        assert_eq!(pin.check(sa("[::ffff:127.0.0.2]:7")), Admission::Admit);
    }

    #[test]
    fn from_queries_parse_or_fail_with_a_reason() {
        let (head, p) = split_from_query("0.0.0.0:9763?from=192.168.1.20").unwrap();
        assert_eq!(head, "0.0.0.0:9763");
        assert_eq!(
            p,
            PeerPolicy::Only(PeerAddr::Host("192.168.1.20".parse().unwrap()))
        );
        let (_, p) = split_from_query(":9763?from=[::1]:80").unwrap();
        assert_eq!(p, PeerPolicy::Only(PeerAddr::Socket(sa("[::1]:80"))));
        assert_eq!(split_from_query("x").unwrap().1, PeerPolicy::FirstHeard);
        assert!(matches!(
            split_from_query("x?form=1.2.3.4"),
            Err(FromQueryError::UnknownKey { .. })
        ));
        assert!(matches!(
            split_from_query("x?from=host.example"),
            Err(FromQueryError::Peer(_))
        ));
    }
}
