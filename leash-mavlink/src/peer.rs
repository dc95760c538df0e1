//! Who is who on the autopilot's side: the autopilot and the tether station, each fixed by its
//! system and component id and by its address (`--autopilot`, `--tether-station`).
//!
//! An address that is not given is pinned the first time the ids are heard from; after that a
//! frame with those ids from anywhere else is a spoof, which the bridge drops and counts.

use std::net::SocketAddr;

/// `SYS/COMP[@HOST:PORT]`, or `SYS[@HOST:PORT]` for any component of the system.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Peer {
    /// System id.
    pub system: u8,
    /// Component id; `None` for any component of the system.
    pub component: Option<u8>,
    /// Where it sends from; `None` to pin the first address it is heard from.
    pub address: Option<SocketAddr>,
}

impl Peer {
    /// Whether a frame's ids are this peer's.
    pub fn ids_match(&self, system: u8, component: u8) -> bool {
        system == self.system && self.component.is_none_or(|c| c == component)
    }
}

impl std::fmt::Display for Peer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.system)?;
        if let Some(c) = self.component {
            write!(f, "/{c}")?;
        }
        if let Some(a) = self.address {
            write!(f, "@{a}")?;
        }
        Ok(())
    }
}

/// Parses `SYS/COMP[@HOST:PORT]` or `SYS[@HOST:PORT]`.
pub fn parse_peer(text: &str) -> Result<Peer, String> {
    let (ids, address) = match text.split_once('@') {
        Some((ids, addr)) => {
            let a = addr
                .parse::<SocketAddr>()
                .map_err(|e| format!("{addr:?} in {text:?}: not an address HOST:PORT ({e})"))?;
            (ids, Some(a))
        }
        None => (text, None),
    };
    let id = |x: &str, what: &str| {
        x.trim()
            .parse::<u8>()
            .map_err(|_| format!("{x:?} in {text:?}: a {what} id is 0 to 255"))
    };
    let (system, component) = match ids.split_once('/') {
        Some((s, c)) => (id(s, "system")?, Some(id(c, "component")?)),
        None => (id(ids, "system")?, None),
    };
    if system == 0 {
        return Err(format!("{text:?}: system id 0 is a broadcast, not a peer"));
    }
    Ok(Peer {
        system,
        component,
        address,
    })
}

/// What a frame is, judged against a [`Pin`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Who {
    /// The peer itself.
    Itself,
    /// The peer's ids from another address.
    Spoof,
    /// Someone else.
    Other,
}

/// A peer and the address it was pinned to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pin {
    /// The peer as configured.
    pub peer: Peer,
    /// The address its frames come from, once known.
    pub address: Option<SocketAddr>,
}

impl Pin {
    /// A pin at the configured address, or to be set at first sight.
    pub fn new(peer: Peer) -> Self {
        Self {
            peer,
            address: peer.address,
        }
    }

    /// Judges a frame with these ids from `from`, pinning the address at first sight.
    pub fn judge(&mut self, system: u8, component: u8, from: SocketAddr) -> Who {
        if !self.peer.ids_match(system, component) {
            return Who::Other;
        }
        if *self.address.get_or_insert(from) == from {
            Who::Itself
        } else {
            Who::Spoof
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn peers_parse_and_bad_ones_are_named() {
        let p = parse_peer("1/1@127.0.0.1:14580").unwrap();
        assert_eq!((p.system, p.component), (1, Some(1)));
        assert_eq!(p.address, Some("127.0.0.1:14580".parse().unwrap()));
        assert_eq!(p.to_string(), "1/1@127.0.0.1:14580");
        let any = parse_peer("2").unwrap();
        assert!(any.ids_match(2, 35) && any.ids_match(2, 1) && !any.ids_match(1, 35));
        for bad in ["", "0/1", "256/1", "1/x", "1/1@nowhere", "1/1@127.0.0.1"] {
            assert!(parse_peer(bad).is_err(), "{bad:?} parsed");
        }
        assert!(parse_peer("1/x").unwrap_err().contains("component"));
    }

    #[test]
    fn the_first_address_is_pinned_and_others_are_spoofs() {
        let a: SocketAddr = "127.0.0.1:1000".parse().unwrap();
        let b: SocketAddr = "127.0.0.1:2000".parse().unwrap();
        let mut pin = Pin::new(parse_peer("1/1").unwrap());
        assert_eq!(pin.judge(1, 2, b), Who::Other, "another component");
        assert_eq!(pin.judge(1, 1, a), Who::Itself);
        assert_eq!(pin.judge(1, 1, b), Who::Spoof);
        assert_eq!(pin.judge(1, 1, a), Who::Itself);
        let mut fixed = Pin::new(parse_peer("1/1@127.0.0.1:2000").unwrap());
        assert_eq!(
            fixed.judge(1, 1, a),
            Who::Spoof,
            "not the configured address"
        );
        assert_eq!(fixed.judge(1, 1, b), Who::Itself);
    }
}
