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
//! socket: python-can peers send from the bus port instead) and dropped, by the kernel where it
//! can (a classic BPF socket filter on the receive socket matching that source address and
//! port, so an own frame costs no receive call and no wake-up), else here.
//!
//! System calls are batched: [`CanBus::send_outbox`] hands a cycle's frames to the kernel in
//! one `sendmmsg`, and the receive side reads up to [`RX_BATCH`] datagrams per `recvmmsg`,
//! so that a burst (SYNC plus all TPDOs) costs one wake-up and one read.

pub mod codec;

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::time::Duration;

use socket2::{Domain, Protocol, SockAddr, Socket, Type};

use crate::{BusError, BusStats, CanBus, CanFrame, Outbox, ReceivedFrame, OUTBOX_CAPACITY};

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

/// Datagrams read per `recvmmsg` at most.
pub const RX_BATCH: usize = 16;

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
    /// `RX_BATCH` receive buffers of `RX_BUF_LEN` bytes, back to back.
    rx_bufs: Box<[u8]>,
    /// Frames read by the last `recvmmsg` and not yet returned: `rx_pending[rx_next..rx_len]`.
    rx_pending: Box<[Option<ReceivedFrame>; RX_BATCH]>,
    rx_next: usize,
    rx_len: usize,
    /// `OUTBOX_CAPACITY` encode buffers of `codec::MAX_ENCODED_LEN` bytes for `sendmmsg`.
    tx_bufs: Box<[u8]>,
    /// True when the kernel drops our own looped-back datagrams (socket filter attached).
    kernel_echo_filter: bool,
    /// Own datagrams that still reached this process (0 with the kernel filter).
    echoes_received: u64,
    /// [`CanBus::set_busy_poll`].
    busy_poll: Duration,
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
        // Best effort: without the filter the echo is dropped below, as before.
        let kernel_echo_filter = attach_echo_filter(&rx, tx_local).is_ok();
        Ok(Self {
            config: *config,
            rx,
            tx,
            tx_local,
            dest,
            stats: BusStats::default(),
            rx_bufs: vec![0u8; RX_BATCH * RX_BUF_LEN].into_boxed_slice(),
            rx_pending: Box::new([None; RX_BATCH]),
            rx_next: 0,
            rx_len: 0,
            tx_bufs: vec![0u8; OUTBOX_CAPACITY * codec::MAX_ENCODED_LEN].into_boxed_slice(),
            kernel_echo_filter,
            echoes_received: 0,
            busy_poll: Duration::ZERO,
        })
    }

    /// True when the kernel drops this node's own looped-back datagrams before they are queued
    /// (a socket filter on the receive socket), so that they cost no receive call.
    pub fn kernel_echo_filter(&self) -> bool {
        self.kernel_echo_filter
    }

    /// Own datagrams that reached this process and were dropped here (0 while the kernel
    /// filter works).
    pub fn echoes_received(&self) -> u64 {
        self.echoes_received
    }

    /// Reads one batch of datagrams (non-blocking) into `rx_pending`. Returns false when the
    /// socket had nothing. RT-safe (one `recvmmsg`, no allocation).
    fn fill(&mut self) -> Result<bool, BusError> {
        // SAFETY: sockaddr_storage is plain C data (integers and padding): all-zero is valid.
        let mut addrs: [libc::sockaddr_storage; RX_BATCH] = unsafe { std::mem::zeroed() };
        // SAFETY: an all-zero iovec is a null pointer with length 0, valid until set below.
        let mut iovs: [libc::iovec; RX_BATCH] = unsafe { std::mem::zeroed() };
        // SAFETY: an all-zero mmsghdr has null buffers with zero lengths, valid until set below.
        let mut msgs: [libc::mmsghdr; RX_BATCH] = unsafe { std::mem::zeroed() };
        for (i, chunk) in self.rx_bufs.chunks_exact_mut(RX_BUF_LEN).enumerate() {
            iovs[i].iov_base = chunk.as_mut_ptr().cast();
            iovs[i].iov_len = RX_BUF_LEN;
        }
        for i in 0..RX_BATCH {
            msgs[i].msg_hdr.msg_name = (&mut addrs[i] as *mut libc::sockaddr_storage).cast();
            msgs[i].msg_hdr.msg_namelen =
                std::mem::size_of::<libc::sockaddr_storage>() as libc::socklen_t;
            msgs[i].msg_hdr.msg_iov = &mut iovs[i];
            msgs[i].msg_hdr.msg_iovlen = 1;
        }
        let n = loop {
            // SAFETY: `msgs` points at RX_BATCH valid headers whose buffers and address
            // storage live until the call returns; no timeout.
            let rc = unsafe {
                libc::recvmmsg(
                    self.rx.as_raw_fd(),
                    msgs.as_mut_ptr(),
                    RX_BATCH as libc::c_uint,
                    libc::MSG_DONTWAIT,
                    std::ptr::null_mut(),
                )
            };
            if rc >= 0 {
                break rc as usize;
            }
            let e = std::io::Error::last_os_error();
            match e.kind() {
                std::io::ErrorKind::WouldBlock => return Ok(false),
                std::io::ErrorKind::Interrupted => continue,
                _ => return Err(BusError::Io(e)),
            }
        };
        let timestamp_ns = crate::monotonic_ns();
        self.rx_next = 0;
        self.rx_len = 0;
        for i in 0..n.min(RX_BATCH) {
            let len = msgs[i].msg_len as usize;
            // SAFETY: the kernel wrote a socket address of `msg_namelen` bytes into `addrs[i]`.
            let src = unsafe { SockAddr::new(addrs[i], msgs[i].msg_hdr.msg_namelen) }.as_socket();
            if src == Some(self.tx_local) {
                self.stats.rx_echo_dropped += 1;
                self.echoes_received += 1;
                continue;
            }
            // A datagram that filled the buffer was probably truncated.
            if len >= RX_BUF_LEN || msgs[i].msg_hdr.msg_flags & libc::MSG_TRUNC != 0 {
                self.stats.rx_rejected += 1;
                continue;
            }
            let bytes = &self.rx_bufs[i * RX_BUF_LEN..i * RX_BUF_LEN + len];
            match codec::decode(bytes) {
                Ok(frame) => {
                    self.rx_pending[self.rx_len] = Some(ReceivedFrame {
                        frame,
                        timestamp_ns,
                    });
                    self.rx_len += 1;
                }
                Err(_) => self.stats.rx_rejected += 1,
            }
        }
        Ok(true)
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

/// Attaches a classic BPF filter to the receive socket that drops datagrams from `own` (the
/// send socket's address and port) and accepts everything else. For a UDP socket the filter
/// sees the packet from the UDP header on (offset 0: source port); the IP header is reached
/// through `SKF_NET_OFF`. Not RT-safe (startup only).
fn attach_echo_filter(rx: &impl AsRawFd, own: SocketAddr) -> std::io::Result<()> {
    const SKF_NET_OFF: u32 = (-0x100000i32) as u32;
    const LD_H_ABS: u16 = (libc::BPF_LD | libc::BPF_H | libc::BPF_ABS) as u16;
    const LD_W_ABS: u16 = (libc::BPF_LD | libc::BPF_W | libc::BPF_ABS) as u16;
    const JEQ_K: u16 = (libc::BPF_JMP | libc::BPF_JEQ | libc::BPF_K) as u16;
    const RET_K: u16 = (libc::BPF_RET | libc::BPF_K) as u16;
    let op = |code: u16, jt: u8, jf: u8, k: u32| libc::sock_filter { code, jt, jf, k };
    // The source address as 32-bit words at their offsets in the IP header.
    let mut words: [(u32, u32); 4] = [(0, 0); 4];
    let n_words = match own.ip() {
        IpAddr::V4(a) => {
            words[0] = (12, u32::from(a));
            1
        }
        IpAddr::V6(a) => {
            let o = a.octets();
            for (i, w) in words.iter_mut().enumerate() {
                let b = [o[4 * i], o[4 * i + 1], o[4 * i + 2], o[4 * i + 3]];
                *w = (8 + 4 * i as u32, u32::from_be_bytes(b));
            }
            4
        }
    };
    // Program: port == own? then every address word == own? then drop; else accept.
    let mut prog = [op(0, 0, 0, 0); 12];
    let mut n = 0;
    let total = 2 + 2 * n_words + 2; // port load+cmp, word load+cmp each, two returns
    let accept_at = total - 1;
    let mut push = |f: libc::sock_filter, n: &mut usize| {
        prog[*n] = f;
        *n += 1;
    };
    push(op(LD_H_ABS, 0, 0, 0), &mut n);
    let jf = (accept_at - n - 1) as u8;
    push(op(JEQ_K, 0, jf, u32::from(own.port())), &mut n);
    for &(off, val) in &words[..n_words] {
        push(op(LD_W_ABS, 0, 0, SKF_NET_OFF.wrapping_add(off)), &mut n);
        let jf = (accept_at - n - 1) as u8;
        push(op(JEQ_K, 0, jf, val), &mut n);
    }
    // All matched: our own datagram.
    push(op(RET_K, 0, 0, 0), &mut n);
    push(op(RET_K, 0, 0, u32::MAX), &mut n);
    debug_assert_eq!(n, total);
    let fprog = libc::sock_fprog {
        len: n as u16,
        filter: prog.as_mut_ptr(),
    };
    // SAFETY: `fprog` points at `n` valid instructions that outlive the call (the kernel
    // copies them).
    let rc = unsafe {
        libc::setsockopt(
            rx.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_ATTACH_FILTER,
            (&fprog as *const libc::sock_fprog).cast(),
            std::mem::size_of::<libc::sock_fprog>() as libc::socklen_t,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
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
        if self.kernel_echo_filter {
            // Multicast loop hands it back; the kernel filter drops it before it is queued.
            self.stats.rx_echo_dropped += 1;
        }
        Ok(())
    }

    /// Encodes every frame (invalid ones are counted as failed and skipped) and sends them in
    /// order with `sendmmsg`: one system call for a whole cycle. RT-safe (preallocated
    /// buffers; non-blocking socket).
    fn send_outbox(&mut self, out: &Outbox) -> u64 {
        const L: usize = codec::MAX_ENCODED_LEN;
        let mut failed = 0u64;
        let ts = wall_clock_s();
        // SAFETY: an all-zero iovec is a null pointer with length 0, valid until set below.
        let mut iovs: [libc::iovec; OUTBOX_CAPACITY] = unsafe { std::mem::zeroed() };
        // SAFETY: an all-zero mmsghdr has null buffers with zero lengths, valid until set below.
        let mut msgs: [libc::mmsghdr; OUTBOX_CAPACITY] = unsafe { std::mem::zeroed() };
        let mut count = 0usize;
        for f in out.iter().take(OUTBOX_CAPACITY) {
            let buf = &mut self.tx_bufs[count * L..(count + 1) * L];
            match codec::encode(f, ts, buf) {
                Ok(n) => {
                    iovs[count].iov_base = buf.as_mut_ptr().cast();
                    iovs[count].iov_len = n;
                    count += 1;
                }
                Err(_) => failed += 1,
            }
        }
        for i in 0..count {
            msgs[i].msg_hdr.msg_iov = &mut iovs[i];
            msgs[i].msg_hdr.msg_iovlen = 1;
        }
        let mut next = 0usize;
        while next < count {
            // SAFETY: `msgs[next..count]` are valid headers (connected socket: no address)
            // whose buffers live until the call returns.
            let rc = unsafe {
                libc::sendmmsg(
                    self.tx.as_raw_fd(),
                    msgs[next..].as_mut_ptr(),
                    (count - next) as libc::c_uint,
                    0,
                )
            };
            if rc > 0 {
                next += rc as usize;
                self.stats.tx_frames += rc as u64;
                if self.kernel_echo_filter {
                    self.stats.rx_echo_dropped += rc as u64;
                }
                continue;
            }
            let e = std::io::Error::last_os_error();
            if rc < 0 && e.kind() == std::io::ErrorKind::Interrupted {
                continue;
            }
            // The first of the rest failed (e.g. a full send queue): skip it, as `send` would.
            failed += 1;
            next += 1;
        }
        failed
    }

    /// Returns a frame read earlier or reads datagrams (up to [`RX_BATCH`] per call) until a
    /// valid frame from another node or an empty queue. RT-safe.
    fn try_recv(&mut self) -> Result<Option<ReceivedFrame>, BusError> {
        loop {
            if self.rx_next < self.rx_len {
                let f = self.rx_pending[self.rx_next].take();
                self.rx_next += 1;
                if let Some(f) = f {
                    self.stats.rx_frames += 1;
                    return Ok(Some(f));
                }
                continue;
            }
            if !self.fill()? {
                return Ok(None);
            }
        }
    }

    /// Polls the receive socket until a frame arrives or `timeout` passes. RT-safe.
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<ReceivedFrame>, BusError> {
        if !self.busy_poll.is_zero() {
            let start = std::time::Instant::now();
            let spin = self.busy_poll.min(timeout);
            loop {
                if let Some(f) = self.try_recv()? {
                    return Ok(Some(f));
                }
                if start.elapsed() >= spin {
                    break;
                }
                // Lets a peer on this CPU (same priority, or any under SCHED_OTHER) run: the
                // frame awaited may be its to send. SAFETY: no preconditions.
                unsafe { libc::sched_yield() };
            }
            let left = timeout.saturating_sub(start.elapsed());
            let fd = self.rx.as_raw_fd();
            return crate::poll::recv_until(fd, left, || self.try_recv());
        }
        let fd = self.rx.as_raw_fd();
        crate::poll::recv_until(fd, timeout, || self.try_recv())
    }

    fn set_busy_poll(&mut self, spin: Duration) {
        self.busy_poll = spin;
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
