//! Userspace CAN over UDP multicast, byte-compatible with python-can 4.6's `udp_multicast`
//! interface (see [`codec`]).
//!
//! The bus pins itself to loopback unless told otherwise, because the machines' multicast route
//! may point at a real network: `IP_MULTICAST_IF` = 127.0.0.1, group membership on 127.0.0.1,
//! multicast TTL 0, multicast loop on (IPv6: the `lo` interface, hop limit 0).
//!
//! Two sockets: the receive socket is bound to the group and port with `SO_REUSEADDR` and
//! `SO_REUSEPORT`, so several processes (ours and python-can) share the port; the send socket is
//! bound to an ephemeral port on the interface address. Multicast loop hands our own datagrams
//! back to the receive socket; they are recognised by their source address (that of the send
//! socket: python-can peers send from the bus port instead) and dropped.

pub mod codec;

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::time::Duration;

use socket2::{Domain, Protocol, SockAddr, Socket, Type};

use crate::{BusError, BusStats, CanBus, CanFrame, ReceivedFrame};

/// python-can's default IPv4 group.
pub const DEFAULT_GROUP_V4: Ipv4Addr = Ipv4Addr::new(239, 74, 163, 2);
/// python-can's default IPv6 group.
pub const DEFAULT_GROUP_V6: Ipv6Addr = Ipv6Addr::new(
    0xff15, 0x7079, 0x7468, 0x6f6e, 0x6465, 0x6d6f, 0x6d63, 0x6173,
);
/// python-can's default port.
pub const DEFAULT_PORT: u16 = 43113;

/// Receive buffer: python-can reads up to 4096 bytes; any valid frame needs at most
/// [`codec::MAX_ENCODED_LEN`].
const RX_BUF_LEN: usize = 4096;

/// Where a [`UdpMulticastBus`] lives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct UdpConfig {
    /// Multicast group (IPv4 or IPv6).
    pub group: IpAddr,
    /// UDP port shared by all nodes of the bus.
    pub port: u16,
    /// Address of the interface to use instead of loopback (IPv4 only). `None` pins the bus to
    /// 127.0.0.1.
    pub interface: Option<Ipv4Addr>,
}

impl Default for UdpConfig {
    /// python-can's defaults for IPv4, on loopback.
    fn default() -> Self {
        Self {
            group: IpAddr::V4(DEFAULT_GROUP_V4),
            port: DEFAULT_PORT,
            interface: None,
        }
    }
}

impl UdpConfig {
    /// The config at `port` of python-can's default IPv4 group, on loopback.
    pub fn loopback(port: u16) -> Self {
        Self {
            port,
            ..Self::default()
        }
    }

    /// Checks the group is multicast, the port non-zero and `interface` only used with IPv4.
    pub fn validate(&self) -> Result<(), BusError> {
        let reason = if !self.group.is_multicast() {
            Some(format!("{} is not a multicast address", self.group))
        } else if self.port == 0 {
            Some("port 0 is not allowed".to_owned())
        } else if self.group.is_ipv6() && self.interface.is_some() {
            Some("an interface address can only be given for an IPv4 group".to_owned())
        } else {
            None
        };
        match reason {
            Some(reason) => Err(BusError::InvalidUrl {
                url: crate::url::BusUrl::Udp(*self).to_string(),
                reason,
            }),
            None => Ok(()),
        }
    }
}

/// A node on a python-can compatible UDP multicast bus.
pub struct UdpMulticastBus {
    config: UdpConfig,
    rx: UdpSocket,
    tx: UdpSocket,
    /// Source address our own datagrams carry when multicast loop hands them back.
    tx_local: SocketAddr,
    dest: SocketAddr,
    stats: BusStats,
    rx_buf: Box<[u8; RX_BUF_LEN]>,
}

impl core::fmt::Debug for UdpMulticastBus {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("UdpMulticastBus")
            .field("config", &self.config)
            .field("tx_local", &self.tx_local)
            .field("dest", &self.dest)
            .field("stats", &self.stats)
            .finish()
    }
}

fn ctx(what: &'static str) -> impl FnOnce(std::io::Error) -> BusError {
    move |e| BusError::Io(std::io::Error::new(e.kind(), format!("{what}: {e}")))
}

impl UdpMulticastBus {
    /// Joins the bus. Not RT-safe (creates sockets, allocates).
    pub fn open(config: &UdpConfig) -> Result<Self, BusError> {
        config.validate()?;
        let (rx, tx) = match config.group {
            IpAddr::V4(group) => open_v4(group, config.port, config.interface)?,
            IpAddr::V6(group) => open_v6(group, config.port)?,
        };
        let dest = SocketAddr::new(config.group, config.port);
        // Connecting looks the route up now, so a missing one fails here and not on every send.
        tx.connect(&SockAddr::from(dest)).map_err(|e| {
            if e.raw_os_error() == Some(libc::ENETUNREACH) && config.group.is_ipv6() {
                BusError::Unavailable(format!(
                    "no IPv6 multicast route on lo for {} ({e}); add one with \
                     `ip -6 route add local ff15::/16 dev lo table local` or use an IPv4 group \
                     such as {}",
                    config.group,
                    crate::DEFAULT_BUS_URL
                ))
            } else {
                ctx("connecting the send socket to the group")(e)
            }
        })?;
        let rx: UdpSocket = rx.into();
        let tx: UdpSocket = tx.into();
        let tx_local = tx
            .local_addr()
            .map_err(ctx("local address of the send socket"))?;
        Ok(Self {
            config: *config,
            rx,
            tx,
            tx_local,
            dest,
            stats: BusStats::default(),
            rx_buf: Box::new([0u8; RX_BUF_LEN]),
        })
    }

    /// The configuration this bus was opened with.
    pub fn config(&self) -> &UdpConfig {
        &self.config
    }

    /// The source address of our own datagrams (the send socket's local address).
    pub fn local_send_addr(&self) -> SocketAddr {
        self.tx_local
    }
}

fn open_v4(
    group: Ipv4Addr,
    port: u16,
    interface: Option<Ipv4Addr>,
) -> Result<(Socket, Socket), BusError> {
    let iface = interface.unwrap_or(Ipv4Addr::LOCALHOST);
    let rx = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP))
        .map_err(ctx("creating the receive socket"))?;
    rx.set_reuse_address(true).map_err(ctx("SO_REUSEADDR"))?;
    rx.set_reuse_port(true).map_err(ctx("SO_REUSEPORT"))?;
    // Bound to the group, not INADDR_ANY: only this group's datagrams, no stray unicast.
    rx.bind(&SockAddr::from(SocketAddr::new(IpAddr::V4(group), port)))
        .map_err(ctx("binding the receive socket to the group port"))?;
    rx.join_multicast_v4(&group, &iface)
        .map_err(ctx("IP_ADD_MEMBERSHIP"))?;
    // Best effort: a deeper queue absorbs bursts (SYNC plus all TPDOs at once).
    let _ = rx.set_recv_buffer_size(1 << 20);
    rx.set_nonblocking(true).map_err(ctx("O_NONBLOCK"))?;

    let tx = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP))
        .map_err(ctx("creating the send socket"))?;
    tx.set_multicast_if_v4(&iface)
        .map_err(ctx("IP_MULTICAST_IF"))?;
    // TTL 0 keeps loopback traffic on this host; a named interface gets python-can's default 1.
    let ttl = if interface.is_some_and(|i| !i.is_loopback()) {
        1
    } else {
        0
    };
    tx.set_multicast_ttl_v4(ttl)
        .map_err(ctx("IP_MULTICAST_TTL"))?;
    tx.set_multicast_loop_v4(true)
        .map_err(ctx("IP_MULTICAST_LOOP"))?;
    tx.bind(&SockAddr::from(SocketAddr::new(IpAddr::V4(iface), 0)))
        .map_err(ctx("binding the send socket"))?;
    tx.set_nonblocking(true).map_err(ctx("O_NONBLOCK"))?;
    Ok((rx, tx))
}

fn loopback_ifindex() -> Result<u32, BusError> {
    // SAFETY: a valid NUL-terminated string; if_nametoindex only reads it.
    let idx = unsafe { libc::if_nametoindex(c"lo".as_ptr()) };
    if idx == 0 {
        return Err(BusError::Unavailable(
            "no loopback interface `lo` for the IPv6 multicast bus".to_owned(),
        ));
    }
    Ok(idx)
}

fn open_v6(group: Ipv6Addr, port: u16) -> Result<(Socket, Socket), BusError> {
    let lo = loopback_ifindex()?;
    let rx = Socket::new(Domain::IPV6, Type::DGRAM, Some(Protocol::UDP))
        .map_err(ctx("creating the receive socket"))?;
    rx.set_only_v6(true).map_err(ctx("IPV6_V6ONLY"))?;
    rx.set_reuse_address(true).map_err(ctx("SO_REUSEADDR"))?;
    rx.set_reuse_port(true).map_err(ctx("SO_REUSEPORT"))?;
    rx.bind(&SockAddr::from(SocketAddr::new(IpAddr::V6(group), port)))
        .map_err(ctx("binding the receive socket to the group port"))?;
    rx.join_multicast_v6(&group, lo)
        .map_err(ctx("IPV6_JOIN_GROUP on lo"))?;
    let _ = rx.set_recv_buffer_size(1 << 20);
    rx.set_nonblocking(true).map_err(ctx("O_NONBLOCK"))?;

    let tx = Socket::new(Domain::IPV6, Type::DGRAM, Some(Protocol::UDP))
        .map_err(ctx("creating the send socket"))?;
    tx.set_only_v6(true).map_err(ctx("IPV6_V6ONLY"))?;
    tx.set_multicast_if_v6(lo)
        .map_err(ctx("IPV6_MULTICAST_IF"))?;
    tx.set_multicast_hops_v6(0)
        .map_err(ctx("IPV6_MULTICAST_HOPS"))?;
    tx.set_multicast_loop_v6(true)
        .map_err(ctx("IPV6_MULTICAST_LOOP"))?;
    tx.bind(&SockAddr::from(SocketAddr::new(
        IpAddr::V6(Ipv6Addr::LOCALHOST),
        0,
    )))
    .map_err(ctx("binding the send socket"))?;
    tx.set_nonblocking(true).map_err(ctx("O_NONBLOCK"))?;
    Ok((rx, tx))
}

/// Seconds since the Unix epoch, the `timestamp` a python-can sender would write.
fn wall_clock_s() -> f64 {
    crate::realtime_ns() as f64 * 1e-9
}

impl CanBus for UdpMulticastBus {
    /// Encodes into a stack buffer and sends one datagram. RT-safe (no allocation; the socket is
    /// non-blocking, a full send queue is an `Io` error of kind `WouldBlock`).
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let mut buf = [0u8; codec::MAX_ENCODED_LEN];
        let n = codec::encode(frame, wall_clock_s(), &mut buf)?;
        loop {
            match self.tx.send(&buf[..n]) {
                Ok(_) => break,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(BusError::Io(e)),
            }
        }
        self.stats.tx_frames += 1;
        Ok(())
    }

    /// Reads datagrams until a valid frame from another node or an empty queue. RT-safe.
    fn try_recv(&mut self) -> Result<Option<ReceivedFrame>, BusError> {
        loop {
            let (n, src) = match self.rx.recv_from(&mut self.rx_buf[..]) {
                Ok(v) => v,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(BusError::Io(e)),
            };
            let timestamp_ns = crate::monotonic_ns();
            if src.ip() == self.tx_local.ip() && src.port() == self.tx_local.port() {
                self.stats.rx_echo_dropped += 1;
                continue;
            }
            // A datagram that filled the buffer was probably truncated.
            if n >= RX_BUF_LEN {
                self.stats.rx_rejected += 1;
                continue;
            }
            match codec::decode(&self.rx_buf[..n]) {
                Ok(frame) => {
                    self.stats.rx_frames += 1;
                    return Ok(Some(ReceivedFrame {
                        frame,
                        timestamp_ns,
                    }));
                }
                Err(_) => self.stats.rx_rejected += 1,
            }
        }
    }

    /// Polls the receive socket until a frame arrives or `timeout` passes. RT-safe.
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<ReceivedFrame>, BusError> {
        let fd = self.rx.as_raw_fd();
        crate::poll::recv_until(fd, timeout, || self.try_recv())
    }

    fn stats(&self) -> BusStats {
        self.stats
    }

    fn describe(&self) -> String {
        let iface = match (self.config.group, self.config.interface) {
            (IpAddr::V6(_), _) => "lo".to_owned(),
            (_, Some(i)) => i.to_string(),
            (_, None) => Ipv4Addr::LOCALHOST.to_string(),
        };
        format!("{} on {iface}", crate::url::BusUrl::Udp(self.config))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_validation() {
        assert!(UdpConfig::default().validate().is_ok());
        let bad = UdpConfig {
            group: IpAddr::V4(Ipv4Addr::new(10, 0, 0, 1)),
            ..UdpConfig::default()
        };
        let msg = bad.validate().unwrap_err().to_string();
        assert!(msg.contains("not a multicast"), "{msg}");
        assert!(UdpConfig::loopback(0).validate().is_err());
        let v6_iface = UdpConfig {
            group: IpAddr::V6(DEFAULT_GROUP_V6),
            port: 1,
            interface: Some(Ipv4Addr::LOCALHOST),
        };
        assert!(v6_iface.validate().is_err());
        assert!(UdpMulticastBus::open(&bad).is_err());
    }
}
