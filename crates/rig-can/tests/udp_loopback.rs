//! Two `UdpMulticastBus` nodes in one process, on loopback, each on a port of its own test.

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::time::Duration;

use rig_can::udp::{codec, DEFAULT_GROUP_V6};
use rig_can::{CanBus, CanFrame, UdpConfig, UdpMulticastBus};

const WAIT: Duration = Duration::from_secs(2);

fn pair(port: u16) -> (UdpMulticastBus, UdpMulticastBus) {
    let cfg = UdpConfig::loopback(port);
    (
        UdpMulticastBus::open(&cfg).unwrap(),
        UdpMulticastBus::open(&cfg).unwrap(),
    )
}

/// A raw sender pinned to loopback like the bus, for hand-made datagrams.
fn raw_sender() -> socket2::Socket {
    let s = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::DGRAM, None).unwrap();
    s.set_multicast_if_v4(&Ipv4Addr::LOCALHOST).unwrap();
    s.set_multicast_ttl_v4(0).unwrap();
    s.bind(&SocketAddr::from((Ipv4Addr::LOCALHOST, 0)).into())
        .unwrap();
    s
}

#[test]
fn two_nodes_exchange_frames_and_ignore_their_own_echo() {
    let (mut a, mut b) = pair(47_301);
    let frames = [
        CanFrame::new(0x123, &[0xDE, 0xAD, 0xBE, 0xEF]).unwrap(),
        CanFrame::new_extended(0x1ABC_DEF0, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap(),
        CanFrame::new_remote(0x701, 1).unwrap(),
        CanFrame::new(0x000, &[]).unwrap(),
    ];
    for f in &frames {
        a.send(f).unwrap();
    }
    for f in &frames {
        let got = b
            .recv_timeout(WAIT)
            .unwrap()
            .expect("b should receive a's frame");
        assert_eq!(got.frame, *f);
        assert!(got.timestamp_ns > 0);
    }
    // a saw its own four frames come back and dropped them.
    assert!(a
        .recv_timeout(Duration::from_millis(100))
        .unwrap()
        .is_none());
    assert_eq!(a.stats().rx_echo_dropped, 4);
    assert_eq!(a.stats().rx_frames, 0);
    assert_eq!(a.stats().tx_frames, 4);

    let reply = CanFrame::new(0x581, &[0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00]).unwrap();
    b.send(&reply).unwrap();
    assert_eq!(a.recv_timeout(WAIT).unwrap().unwrap().frame, reply);
    assert!(b
        .recv_timeout(Duration::from_millis(100))
        .unwrap()
        .is_none());
    assert_eq!(b.stats().rx_echo_dropped, 1);
    assert_eq!(b.stats().rx_frames, 4);
    assert_ne!(a.local_send_addr(), b.local_send_addr());
    assert!(
        a.describe()
            .contains("udp://239.74.163.2:47301 on 127.0.0.1"),
        "{}",
        a.describe()
    );
}

#[test]
fn try_recv_does_not_block_and_skips_undecodable_datagrams() {
    let port = 47_302;
    let (mut a, mut b) = pair(port);
    assert!(b.try_recv().unwrap().is_none());

    let raw = raw_sender();
    let dest: socket2::SockAddr = SocketAddr::from((Ipv4Addr::new(239, 74, 163, 2), port)).into();
    raw.send_to(b"not msgpack", &dest).unwrap();
    // Valid msgpack, but a standard id of 0x800: python-can would reject it, so do we.
    let mut buf = [0u8; codec::MAX_ENCODED_LEN];
    let n = codec::encode(&CanFrame::new_extended(0x800, &[]).unwrap(), 0.0, &mut buf).unwrap();
    let bad = &mut buf[..n];
    let pos = bad
        .windows(16)
        .position(|w| w == b"\xaeis_extended_id\xc3")
        .unwrap();
    bad[pos + 15] = 0xc2;
    raw.send_to(bad, &dest).unwrap();
    let good = CanFrame::new(0x10, &[1]).unwrap();
    a.send(&good).unwrap();

    // The bad ones are skipped within one call and the good one returned.
    let got = b.recv_timeout(WAIT).unwrap().unwrap();
    assert_eq!(got.frame, good);
    assert_eq!(b.stats().rx_rejected, 2);
    assert_eq!(b.stats().rx_frames, 1);
}

#[test]
fn buses_on_different_ports_do_not_hear_each_other() {
    let mut a = UdpMulticastBus::open(&UdpConfig::loopback(47_303)).unwrap();
    let mut b = UdpMulticastBus::open(&UdpConfig::loopback(47_304)).unwrap();
    a.send(&CanFrame::new(1, &[]).unwrap()).unwrap();
    assert!(b
        .recv_timeout(Duration::from_millis(150))
        .unwrap()
        .is_none());
}

#[test]
fn recv_timeout_waits_about_as_long_as_asked() {
    let (_a, mut b) = pair(47_305);
    let t = std::time::Instant::now();
    assert!(b.recv_timeout(Duration::from_millis(50)).unwrap().is_none());
    let el = t.elapsed();
    assert!(
        el >= Duration::from_millis(50) && el < Duration::from_secs(2),
        "{el:?}"
    );
}

#[test]
fn open_bus_from_url_gives_a_working_udp_bus() {
    let url: rig_can::BusUrl = "udp://239.74.163.2:47306".parse().unwrap();
    let mut a = rig_can::open_bus(&url).unwrap();
    let mut b = rig_can::open_bus(&url).unwrap();
    let f = CanFrame::new(0x7FF, &[9; 8]).unwrap();
    a.send(&f).unwrap();
    assert_eq!(b.recv_timeout(WAIT).unwrap().unwrap().frame, f);
}

#[test]
fn ipv6_loopback_bus_when_the_host_supports_it() {
    let cfg = UdpConfig {
        group: IpAddr::V6(DEFAULT_GROUP_V6),
        port: 47_307,
        interface: None,
    };
    let (mut a, mut b) = match (UdpMulticastBus::open(&cfg), UdpMulticastBus::open(&cfg)) {
        (Ok(a), Ok(b)) => (a, b),
        (Err(e), _) | (_, Err(e)) => {
            // IPv6 is optional and needs a multicast route on lo, which hosts usually lack.
            eprintln!("skipping IPv6: {e}");
            return;
        }
    };
    let f = CanFrame::new(0x42, &[1, 2]).unwrap();
    a.send(&f).unwrap();
    assert_eq!(b.recv_timeout(WAIT).unwrap().unwrap().frame, f);
    assert!(a
        .recv_timeout(Duration::from_millis(100))
        .unwrap()
        .is_none());
    assert_eq!(a.stats().rx_echo_dropped, 1);
}

#[test]
fn the_kernel_drops_own_echoes_but_not_a_peer_on_the_same_port_of_another_address() {
    let port = 47_308;
    let (mut a, mut b) = pair(port);
    assert!(
        a.kernel_echo_filter(),
        "the socket filter should attach on Linux"
    );
    for i in 0..20u8 {
        a.send(&CanFrame::new(0x100 + u16::from(i), &[i]).unwrap())
            .unwrap();
    }
    for i in 0..20u8 {
        let got = b.recv_timeout(WAIT).unwrap().unwrap();
        assert_eq!(got.frame.data(), &[i]);
    }
    assert!(a
        .recv_timeout(Duration::from_millis(100))
        .unwrap()
        .is_none());
    // None of the 20 reached a's process: the kernel dropped them.
    assert_eq!(a.echoes_received(), 0);
    assert_eq!(a.stats().rx_echo_dropped, 20);
    // Same source port as a's send socket, other address: not an echo, so a receives it.
    let own = a.local_send_addr();
    let s = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::DGRAM, None).unwrap();
    s.set_multicast_if_v4(&Ipv4Addr::LOCALHOST).unwrap();
    s.set_multicast_ttl_v4(0).unwrap();
    s.bind(&SocketAddr::from((Ipv4Addr::new(127, 0, 0, 2), own.port())).into())
        .unwrap();
    let mut buf = [0u8; codec::MAX_ENCODED_LEN];
    let f = CanFrame::new(0x55, &[5]).unwrap();
    let n = codec::encode(&f, 0.0, &mut buf).unwrap();
    let dest: socket2::SockAddr = SocketAddr::from((Ipv4Addr::new(239, 74, 163, 2), port)).into();
    s.send_to(&buf[..n], &dest).unwrap();
    assert_eq!(a.recv_timeout(WAIT).unwrap().unwrap().frame, f);
}

#[test]
fn send_outbox_sends_a_batch_in_order_in_one_go() {
    let (mut a, mut b) = pair(47_309);
    let mut out = rig_can::Outbox::default();
    for i in 0..40u16 {
        out.push(CanFrame::new(0x200 + i, &[i as u8; 8]).unwrap());
    }
    out.push(CanFrame::new_extended(0x1FFF_FFFF, &[1]).unwrap());
    let failed = a.send_outbox(&out);
    assert_eq!(failed, 0);
    assert_eq!(a.stats().tx_frames, 41);
    for i in 0..40u16 {
        let got = b.recv_timeout(WAIT).unwrap().unwrap();
        assert_eq!(got.frame.id(), u32::from(0x200 + i));
    }
    assert_eq!(
        b.recv_timeout(WAIT).unwrap().unwrap().frame.id(),
        0x1FFF_FFFF
    );
    assert!(b.recv_timeout(Duration::from_millis(50)).unwrap().is_none());
    assert_eq!(b.stats().rx_frames, 41);
}
