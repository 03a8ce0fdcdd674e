//! Bus URLs, the one way users and processes name a bus.
//!
//! Accepted forms:
//! - `udp://239.74.163.2:43113` — python-can `udp_multicast` bus on loopback (IPv4 group and
//!   port; `udp://` alone or without `:PORT` takes python-can's defaults);
//!   `udp://239.74.163.2:43113?iface=192.0.2.7` uses that interface instead of loopback.
//! - `udp://[ff15:7079:7468:6f6e:6465:6d6f:6d63:6173]:43113` — the same over IPv6 (on `lo`).
//! - `socketcan:vcan0` — a Linux SocketCAN interface (name of 1 to 15 characters).
//! - `shm://NAME` — the shared-memory bus of the processes on this host (Linux; NAME of 1 to
//!   64 characters `A-Z a-z 0-9 _ - .`), see [`crate::shm`].

use std::fmt;
use std::net::{IpAddr, Ipv4Addr};
use std::str::FromStr;

use crate::udp::{UdpConfig, UdpMulticastBus, DEFAULT_GROUP_V4, DEFAULT_PORT};
use crate::{BusError, CanBus};

/// The accepted forms, for error messages.
pub const ACCEPTED_FORMS: &str = "udp://GROUP:PORT (e.g. udp://239.74.163.2:43113, \
optionally ?iface=IPV4ADDR), udp://[IPV6GROUP]:PORT, socketcan:IFNAME (e.g. socketcan:vcan0), \
or shm://NAME (shared memory on this host, e.g. shm://rig1)";

/// Longest Linux interface name (`IFNAMSIZ` - 1).
pub const IFNAME_MAX: usize = 15;

/// A parsed bus URL.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub enum BusUrl {
    /// python-can compatible UDP multicast.
    Udp(UdpConfig),
    /// A SocketCAN interface by name.
    SocketCan {
        /// Interface name, e.g. `vcan0`.
        ifname: String,
    },
    /// The shared-memory bus of this host with that name.
    Shm {
        /// Bus name (the segment is `/dev/shm/rig-can.NAME`).
        name: String,
    },
}

fn invalid(url: &str, reason: impl Into<String>) -> BusError {
    BusError::InvalidUrl {
        url: url.to_owned(),
        reason: format!("{}; accepted forms: {ACCEPTED_FORMS}", reason.into()),
    }
}

/// Checks a Linux interface name: 1..=15 bytes, no `/`, whitespace, `:` or NUL.
pub fn validate_ifname(ifname: &str) -> Result<(), &'static str> {
    if ifname.is_empty() {
        return Err("empty interface name");
    }
    if ifname.len() > IFNAME_MAX {
        return Err("interface name longer than 15 characters");
    }
    if ifname
        .chars()
        .any(|c| c == '/' || c == ':' || c == '\0' || c.is_whitespace() || !c.is_ascii())
        || ifname == "."
        || ifname == ".."
    {
        return Err("interface name contains a character Linux does not allow");
    }
    Ok(())
}

impl FromStr for BusUrl {
    type Err = BusError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if let Some(rest) = s.strip_prefix("udp://") {
            return parse_udp(s, rest).map(BusUrl::Udp);
        }
        if let Some(ifname) = s.strip_prefix("socketcan:") {
            // Tolerate the `socketcan://vcan0` spelling.
            let ifname = ifname.strip_prefix("//").unwrap_or(ifname);
            validate_ifname(ifname).map_err(|r| invalid(s, r))?;
            return Ok(BusUrl::SocketCan {
                ifname: ifname.to_owned(),
            });
        }
        if let Some(name) = s.strip_prefix("shm:") {
            // `shm://NAME`, or `shm:NAME` as with socketcan.
            let name = name.strip_prefix("//").unwrap_or(name);
            crate::shm::validate_name(name).map_err(|r| invalid(s, r))?;
            return Ok(BusUrl::Shm {
                name: name.to_owned(),
            });
        }
        if s.starts_with("memory:") {
            return Err(invalid(
                s,
                "the in-memory bus has no URL (tests create a MemoryHub directly)",
            ));
        }
        let scheme = s.split_once(':').map_or(s, |(scheme, _)| scheme);
        Err(invalid(s, format!("unknown scheme {scheme:?}")))
    }
}

fn parse_udp(url: &str, rest: &str) -> Result<UdpConfig, BusError> {
    let (hostport, query) = match rest.split_once('?') {
        Some((h, q)) => (h, Some(q)),
        None => (rest, None),
    };
    let hostport = hostport.strip_suffix('/').unwrap_or(hostport);
    let (host, port) = if let Some(v6) = hostport.strip_prefix('[') {
        let (host, after) = v6
            .split_once(']')
            .ok_or_else(|| invalid(url, "missing `]` after an IPv6 address"))?;
        let port = match after {
            "" => None,
            p => Some(
                p.strip_prefix(':')
                    .ok_or_else(|| invalid(url, "expected `:PORT` after `]`"))?,
            ),
        };
        (host, port)
    } else {
        match hostport.rsplit_once(':') {
            Some((h, p)) => (h, Some(p)),
            None => (hostport, None),
        }
    };
    let group: IpAddr = if host.is_empty() {
        IpAddr::V4(DEFAULT_GROUP_V4)
    } else {
        host.parse()
            .map_err(|_| invalid(url, format!("{host:?} is not an IP address")))?
    };
    if !group.is_multicast() {
        return Err(invalid(
            url,
            format!("{group} is not a multicast address (IPv4 224.0.0.0/4 or IPv6 ff00::/8)"),
        ));
    }
    let port = match port {
        None => DEFAULT_PORT,
        Some(p) => match p.parse::<u16>() {
            Ok(0) | Err(_) => {
                return Err(invalid(url, format!("bad port {p:?} (expected 1..65535)")))
            }
            Ok(p) => p,
        },
    };
    let mut interface = None;
    if let Some(query) = query {
        for pair in query.split('&').filter(|p| !p.is_empty()) {
            match pair.split_once('=') {
                Some(("iface", v)) => {
                    let addr: Ipv4Addr = v.parse().map_err(|_| {
                        invalid(url, format!("iface={v:?} is not an IPv4 interface address"))
                    })?;
                    interface = Some(addr);
                }
                _ => return Err(invalid(url, format!("unknown query parameter {pair:?}"))),
            }
        }
    }
    let cfg = UdpConfig {
        group,
        port,
        interface,
    };
    if group.is_ipv6() && interface.is_some() {
        return Err(invalid(url, "iface= is only supported for IPv4 groups"));
    }
    Ok(cfg)
}

impl fmt::Display for BusUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BusUrl::Udp(c) => {
                match c.group {
                    IpAddr::V4(g) => write!(f, "udp://{g}:{}", c.port)?,
                    IpAddr::V6(g) => write!(f, "udp://[{g}]:{}", c.port)?,
                }
                if let Some(i) = c.interface {
                    write!(f, "?iface={i}")?;
                }
                Ok(())
            }
            BusUrl::SocketCan { ifname } => write!(f, "socketcan:{ifname}"),
            BusUrl::Shm { name } => write!(f, "shm://{name}"),
        }
    }
}

/// Opens the bus a URL names. Not RT-safe (opens sockets).
pub fn open_bus(url: &BusUrl) -> Result<Box<dyn CanBus>, BusError> {
    match url {
        BusUrl::Udp(cfg) => Ok(Box::new(UdpMulticastBus::open(cfg)?)),
        #[cfg(target_os = "linux")]
        BusUrl::SocketCan { ifname } => Ok(Box::new(crate::socketcan::SocketCanBus::open(ifname)?)),
        #[cfg(not(target_os = "linux"))]
        BusUrl::SocketCan { .. } => Err(BusError::Unavailable(format!(
            "SocketCAN exists only on Linux; use the userspace bus --bus {}",
            crate::DEFAULT_BUS_URL
        ))),
        BusUrl::Shm { name } => Ok(Box::new(crate::shm::ShmBus::open(name)?)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::udp::DEFAULT_GROUP_V6;

    fn udp(url: &str) -> UdpConfig {
        match url.parse::<BusUrl>().unwrap() {
            BusUrl::Udp(c) => c,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn parses_udp_forms_with_defaults() {
        assert_eq!(udp("udp://239.74.163.2:43113"), UdpConfig::default());
        assert_eq!(udp(crate::DEFAULT_BUS_URL), UdpConfig::default());
        assert_eq!(udp("udp://"), UdpConfig::default());
        assert_eq!(udp("udp://239.74.163.2"), UdpConfig::default());
        assert_eq!(udp("udp://239.1.2.3:5000").port, 5000);
        assert_eq!(
            udp("udp://239.1.2.3:5000?iface=192.0.2.7").interface,
            Some(Ipv4Addr::new(192, 0, 2, 7))
        );
        let v6 = udp("udp://[ff15:7079:7468:6f6e:6465:6d6f:6d63:6173]:43113");
        assert_eq!(v6.group, IpAddr::V6(DEFAULT_GROUP_V6));
        assert_eq!(udp("udp://[ff15::1]").port, DEFAULT_PORT);
    }

    #[test]
    fn parses_socketcan() {
        for name in ["vcan0", "can0", "a", "fifteen_chars_x"] {
            let u: BusUrl = format!("socketcan:{name}").parse().unwrap();
            assert_eq!(
                u,
                BusUrl::SocketCan {
                    ifname: name.to_owned()
                }
            );
        }
        assert_eq!(
            "socketcan://can1".parse::<BusUrl>().unwrap(),
            BusUrl::SocketCan {
                ifname: "can1".to_owned()
            }
        );
    }

    #[test]
    fn parses_shm() {
        for s in ["shm://rig1", "shm:rig1"] {
            assert_eq!(
                s.parse::<BusUrl>().unwrap(),
                BusUrl::Shm {
                    name: "rig1".to_owned()
                }
            );
        }
    }

    #[test]
    fn display_roundtrips() {
        for s in [
            "udp://239.74.163.2:43113",
            "udp://239.0.0.9:1?iface=10.1.2.3",
            "udp://[ff15:7079:7468:6f6e:6465:6d6f:6d63:6173]:43113",
            "socketcan:vcan0",
            "shm://rig-1.a_b",
        ] {
            let u: BusUrl = s.parse().unwrap();
            assert_eq!(u.to_string(), s);
            assert_eq!(u.to_string().parse::<BusUrl>().unwrap(), u);
        }
    }

    #[test]
    fn rejects_bad_urls_with_clear_messages() {
        let cases = [
            ("udp://10.0.0.1:43113", "not a multicast"),
            ("udp://127.0.0.1:43113", "not a multicast"),
            ("udp://239.74.163.2:0", "bad port"),
            ("udp://239.74.163.2:70000", "bad port"),
            ("udp://239.74.163.2:abc", "bad port"),
            ("udp://nonsense:1", "not an IP address"),
            ("udp://[ff15::1:1", "missing `]`"),
            ("udp://239.1.1.1:1?iface=lo", "not an IPv4"),
            ("udp://239.1.1.1:1?ttl=3", "unknown query"),
            (
                "udp://[ff15::1]:1?iface=127.0.0.1",
                "only supported for IPv4",
            ),
            ("tcp://239.74.163.2:43113", "unknown scheme \"tcp\""),
            ("vcan0", "unknown scheme"),
            ("memory:", "no URL"),
            ("socketcan:", "empty interface"),
            ("socketcan:sixteen_chars_xx", "longer than 15"),
            ("socketcan:a/b", "does not allow"),
            ("shm://", "empty shared-memory bus name"),
            ("shm://../x", "starts with `.`"),
            ("shm://a/b", "has a character"),
        ];
        for (url, needle) in cases {
            let msg = url.parse::<BusUrl>().unwrap_err().to_string();
            assert!(msg.contains(needle), "{url}: {msg}");
            assert!(msg.contains("accepted forms: udp://"), "{url}: {msg}");
        }
    }
}
