//! Linux SocketCAN (classic CAN) through the `socketcan` crate.
//!
//! Reads are non-blocking, error frames are enabled and counted, and receive times come from the
//! kernel (`SO_TIMESTAMPNS`), moved onto `CLOCK_MONOTONIC` so that they compare with the other
//! buses' timestamps (see [`SocketCanBus`]).

use std::os::fd::AsRawFd;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use ::socketcan::{CanSocket, EmbeddedFrame, ExtendedId, Socket, SocketOptions, StandardId};

use crate::url::validate_ifname;
use crate::{BusError, BusStats, CanBus, CanFrame, ReceivedFrame};

// linux/can.h and linux/can/error.h. Kept here so that [`ErrorFrameInfo`] is plain code.
const CAN_EFF_FLAG: u32 = 0x8000_0000;
const CAN_RTR_FLAG: u32 = 0x4000_0000;
const CAN_ERR_FLAG: u32 = 0x2000_0000;
const CAN_EFF_MASK: u32 = 0x1FFF_FFFF;
const CAN_SFF_MASK: u32 = 0x0000_07FF;

/// `CAN_ERR_*` error class bits (the id of an error frame).
pub mod class {
    /// TX timeout (by netdevice driver).
    pub const TX_TIMEOUT: u32 = 0x001;
    /// Lost arbitration; `data[0]` holds the bit number.
    pub const LOSTARB: u32 = 0x002;
    /// Controller problems; details in `data[1]`.
    pub const CRTL: u32 = 0x004;
    /// Protocol violations; details in `data[2]` and `data[3]`.
    pub const PROT: u32 = 0x008;
    /// Transceiver status; details in `data[4]`.
    pub const TRX: u32 = 0x010;
    /// No ACK received on transmission.
    pub const ACK: u32 = 0x020;
    /// Bus off.
    pub const BUSOFF: u32 = 0x040;
    /// Bus error (may flood).
    pub const BUSERROR: u32 = 0x080;
    /// Controller restarted.
    pub const RESTARTED: u32 = 0x100;
    /// TX/RX error counters in `data[6]` and `data[7]`.
    pub const CNT: u32 = 0x200;
}

/// `CAN_ERR_CRTL_*` bits of `data[1]`.
pub mod ctrl {
    /// RX buffer overflow.
    pub const RX_OVERFLOW: u8 = 0x01;
    /// TX buffer overflow.
    pub const TX_OVERFLOW: u8 = 0x02;
    /// Reached warning level for RX errors.
    pub const RX_WARNING: u8 = 0x04;
    /// Reached warning level for TX errors.
    pub const TX_WARNING: u8 = 0x08;
    /// Reached error passive status RX.
    pub const RX_PASSIVE: u8 = 0x10;
    /// Reached error passive status TX.
    pub const TX_PASSIVE: u8 = 0x20;
    /// Recovered to error active state.
    pub const ACTIVE: u8 = 0x40;
}

/// What a SocketCAN error frame says, decoded from its class bits and data bytes. Sans-I/O.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ErrorFrameInfo {
    /// The raw `CAN_ERR_*` class bits.
    pub class: u32,
    /// The controller went bus-off.
    pub bus_off: bool,
    /// RX or TX error counter reached error passive.
    pub error_passive: bool,
    /// RX or TX error counter reached the warning level.
    pub error_warning: bool,
    /// The controller is back to error active.
    pub error_active: bool,
    /// Arbitration lost, with the bit position if the driver knows it.
    pub lost_arbitration: Option<u8>,
    /// A receive or transmit buffer overflowed.
    pub overflow: bool,
    /// Protocol violation (bit, form, stuff, ... error).
    pub protocol_violation: bool,
    /// Transmission got no acknowledgement.
    pub no_ack: bool,
    /// A bus error was reported.
    pub bus_error: bool,
    /// Transceiver problem reported.
    pub transceiver: bool,
    /// Transmit timed out.
    pub tx_timeout: bool,
    /// The controller was restarted.
    pub restarted: bool,
    /// TX and RX error counters, when the driver reports them (`CAN_ERR_CNT`).
    pub counters: Option<(u8, u8)>,
}

impl ErrorFrameInfo {
    /// Decodes class bits and the (up to 8) data bytes. Missing bytes read as zero. RT-safe.
    pub fn decode(class_bits: u32, data: &[u8]) -> Self {
        let byte = |i: usize| data.get(i).copied().unwrap_or(0);
        let has = |bit: u32| class_bits & bit != 0;
        let c = byte(1);
        let crtl = has(class::CRTL);
        Self {
            class: class_bits,
            bus_off: has(class::BUSOFF),
            error_passive: crtl && c & (ctrl::RX_PASSIVE | ctrl::TX_PASSIVE) != 0,
            error_warning: crtl && c & (ctrl::RX_WARNING | ctrl::TX_WARNING) != 0,
            error_active: crtl && c & ctrl::ACTIVE != 0,
            lost_arbitration: has(class::LOSTARB).then(|| byte(0)),
            overflow: crtl && c & (ctrl::RX_OVERFLOW | ctrl::TX_OVERFLOW) != 0,
            protocol_violation: has(class::PROT),
            no_ack: has(class::ACK),
            bus_error: has(class::BUSERROR),
            transceiver: has(class::TRX),
            tx_timeout: has(class::TX_TIMEOUT),
            restarted: has(class::RESTARTED),
            counters: has(class::CNT).then(|| (byte(6), byte(7))),
        }
    }

    /// Decodes an error frame (as returned by [`SocketCanBus`]); `None` for other frames.
    pub fn from_frame(frame: &CanFrame) -> Option<Self> {
        frame
            .is_error()
            .then(|| Self::decode(frame.id(), frame.data()))
    }
}

/// Converts a raw kernel `can_frame` (id with flags, dlc, data) into a [`CanFrame`]. Sans-I/O.
pub fn frame_from_raw(can_id: u32, dlc: u8, data: &[u8; 8]) -> Result<CanFrame, BusError> {
    let len = usize::from(dlc.min(8));
    if can_id & CAN_ERR_FLAG != 0 {
        return CanFrame::new_error(can_id & CAN_EFF_MASK, &data[..len]);
    }
    let extended = can_id & CAN_EFF_FLAG != 0;
    let id = can_id & if extended { CAN_EFF_MASK } else { CAN_SFF_MASK };
    if can_id & CAN_RTR_FLAG != 0 {
        return CanFrame::new_remote_with(id, extended, dlc.min(8));
    }
    CanFrame::build(id, extended, false, false, &data[..len])
}

/// The message for a kernel without CAN, naming the alternatives.
fn no_can_message() -> String {
    format!(
        "this kernel has no SocketCAN (AF_CAN unsupported); use the userspace bus --bus {}, \
         or create vcan0 on a kernel with CAN: ip link add dev vcan0 type vcan && ip link set up vcan0",
        crate::DEFAULT_BUS_URL
    )
}

/// A classic CAN SocketCAN endpoint.
///
/// Timestamps: the kernel stamps each frame on `CLOCK_REALTIME` when it arrives; we subtract the
/// frame's age (realtime now minus kernel stamp) from `CLOCK_MONOTONIC` now, which keeps the
/// kernel's arrival precision on the clock the other buses use. Without a kernel stamp the
/// monotonic clock at read time is used. A socket's stamps never go backwards.
pub struct SocketCanBus {
    sock: CanSocket,
    ifname: String,
    stats: BusStats,
    stamps: StampConverter,
}

impl core::fmt::Debug for SocketCanBus {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SocketCanBus")
            .field("ifname", &self.ifname)
            .field("stats", &self.stats)
            .finish()
    }
}

impl SocketCanBus {
    /// Opens `ifname` (e.g. `vcan0`). Not RT-safe.
    ///
    /// [`BusError::Unavailable`] when the kernel has no CAN, the interface is missing or down.
    pub fn open(ifname: &str) -> Result<Self, BusError> {
        validate_ifname(ifname).map_err(|r| BusError::Unavailable(format!("{r}: {ifname:?}")))?;
        // Probe AF_CAN first: opening by name looks the interface up before creating the socket,
        // which would blame a missing interface on a kernel that has no CAN at all.
        match socket2::Socket::new_raw(
            socket2::Domain::from(libc::AF_CAN),
            socket2::Type::RAW,
            Some(socket2::Protocol::from(libc::CAN_RAW)),
        ) {
            Ok(_) => {}
            Err(e) if e.raw_os_error() == Some(libc::EAFNOSUPPORT) => {
                return Err(BusError::Unavailable(no_can_message()))
            }
            Err(e) => {
                return Err(BusError::Unavailable(format!(
                    "cannot create a CAN socket ({e}); use the userspace bus --bus {}",
                    crate::DEFAULT_BUS_URL
                )))
            }
        }
        let missing = || {
            BusError::Unavailable(format!(
                "no CAN interface {ifname:?}; create it (e.g. ip link add dev {ifname} type vcan \
                 && ip link set up {ifname}) or use the userspace bus --bus {}",
                crate::DEFAULT_BUS_URL
            ))
        };
        let sock = CanSocket::open(ifname).map_err(|e| match e.raw_os_error() {
            Some(libc::ENODEV) | Some(libc::ENXIO) => missing(),
            _ => BusError::Unavailable(format!("cannot open CAN interface {ifname:?}: {e}")),
        })?;
        if !interface_is_up(ifname).map_err(|_| missing())? {
            return Err(BusError::Unavailable(format!(
                "CAN interface {ifname:?} is down; bring it up: ip link set up {ifname}"
            )));
        }
        sock.set_nonblocking(true)?;
        sock.set_error_filter_accept_all()?;
        // Best effort: without it, frames get the monotonic clock at read time.
        let _ = sock.set_recv_timestamp(true);
        Ok(Self {
            sock,
            ifname: ifname.to_owned(),
            stats: BusStats::default(),
            stamps: StampConverter::default(),
        })
    }

    /// The interface name.
    pub fn ifname(&self) -> &str {
        &self.ifname
    }
}

fn interface_is_up(ifname: &str) -> std::io::Result<bool> {
    let flags = std::fs::read_to_string(format!("/sys/class/net/{ifname}/flags"))?;
    let flags = flags.trim().trim_start_matches("0x");
    let flags = u32::from_str_radix(flags, 16)
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))?;
    Ok(flags & libc::IFF_UP as u32 != 0)
}

/// One reading of both clocks: `CLOCK_REALTIME` between two `CLOCK_MONOTONIC` reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct ClockSample {
    mono_before: u64,
    real: u64,
    mono_after: u64,
}

impl ClockSample {
    fn read() -> Self {
        Self {
            mono_before: crate::monotonic_ns(),
            real: crate::realtime_ns(),
            mono_after: crate::monotonic_ns(),
        }
    }

    fn spread(&self) -> u64 {
        self.mono_after.saturating_sub(self.mono_before)
    }
}

/// Clock samples taken per frame: the narrowest is used, so that a preemption between the
/// two clock reads (common on a loaded or emulated CPU) does not shift the stamp.
const CLOCK_SAMPLES: usize = 3;

/// Moves the kernel's `CLOCK_REALTIME` frame stamps onto `CLOCK_MONOTONIC`.
///
/// A stamp is the monotonic time of the clock sample minus the frame's age on the realtime
/// clock. Stamps of one socket never go backwards (frames come out of the socket in arrival
/// order; a realtime clock step or a preempted sample could otherwise reorder them) and never
/// lie after the sample (the frame has arrived). Sans-I/O: the clocks are passed in.
#[derive(Debug, Default, Clone)]
struct StampConverter {
    last_ns: u64,
}

impl StampConverter {
    /// `kernel_real_ns`: the kernel's stamp (ns since the epoch), `None` without one; `read`
    /// samples both clocks (at most [`CLOCK_SAMPLES`] times). Arithmetic only.
    fn convert(
        &mut self,
        kernel_real_ns: Option<u64>,
        mut read: impl FnMut() -> ClockSample,
    ) -> u64 {
        let stamp = match kernel_real_ns {
            None => read().mono_after,
            Some(kernel) => {
                let mut best = read();
                for _ in 1..CLOCK_SAMPLES {
                    if best.spread() == 0 {
                        break;
                    }
                    let s = read();
                    if s.spread() < best.spread() {
                        best = s;
                    }
                }
                let mid = best.mono_before + best.spread() / 2;
                let age = best.real.saturating_sub(kernel);
                mid.saturating_sub(age).min(best.mono_after)
            }
        };
        let stamp = stamp.max(self.last_ns);
        self.last_ns = stamp;
        stamp
    }
}

fn kernel_stamp_ns(kernel: Option<SystemTime>) -> Option<u64> {
    let since_epoch = kernel?.duration_since(UNIX_EPOCH).ok()?;
    Some(u64::try_from(since_epoch.as_nanos()).unwrap_or(u64::MAX))
}

impl CanBus for SocketCanBus {
    /// Writes one classic frame. RT-safe (no allocation; the socket is non-blocking, a full
    /// queue is an `Io` error of kind `WouldBlock`).
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        if frame.is_fd() {
            return Err(BusError::InvalidFrame(
                "SocketCanBus sends classic CAN only, not CAN FD",
            ));
        }
        if frame.is_error() {
            return Err(BusError::InvalidFrame("error frames cannot be sent"));
        }
        let id: ::socketcan::Id = if frame.is_extended() {
            ExtendedId::new(frame.id())
                .ok_or(BusError::InvalidFrame("extended id above 0x1FFFFFFF"))?
                .into()
        } else {
            u16::try_from(frame.id())
                .ok()
                .and_then(StandardId::new)
                .ok_or(BusError::InvalidFrame("standard id above 0x7FF"))?
                .into()
        };
        let out = if frame.is_remote() {
            ::socketcan::CanFrame::new_remote(id, frame.len())
        } else {
            ::socketcan::CanFrame::new(id, frame.data())
        }
        .ok_or(BusError::InvalidFrame(
            "frame not representable as classic CAN",
        ))?;
        self.sock.write_frame(&out)?;
        self.stats.tx_frames += 1;
        Ok(())
    }

    /// Reads until a frame or an empty queue. Error frames are returned (as
    /// `CanFrame::new_error`, see [`ErrorFrameInfo::from_frame`]) and counted. RT-safe.
    fn try_recv(&mut self) -> Result<Option<ReceivedFrame>, BusError> {
        loop {
            let (raw, ts) = match self.sock.read_frame_with_timestamps() {
                Ok(v) => v,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) if e.kind() == std::io::ErrorKind::InvalidData => {
                    // Not a classic frame (e.g. CAN FD on the interface) or broken ancillary data.
                    self.stats.rx_rejected += 1;
                    continue;
                }
                Err(e) => return Err(BusError::Io(e)),
            };
            let timestamp_ns = self
                .stamps
                .convert(kernel_stamp_ns(ts.socket), ClockSample::read);
            let c: &libc::can_frame = raw.as_ref();
            match frame_from_raw(c.can_id, c.can_dlc, &c.data) {
                Ok(frame) => {
                    if frame.is_error() {
                        self.stats.rx_error_frames += 1;
                    } else {
                        self.stats.rx_frames += 1;
                    }
                    return Ok(Some(ReceivedFrame {
                        frame,
                        timestamp_ns,
                    }));
                }
                Err(_) => self.stats.rx_rejected += 1,
            }
        }
    }

    /// Polls the socket until a frame arrives or `timeout` passes. RT-safe.
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<ReceivedFrame>, BusError> {
        let fd = self.sock.as_raw_fd();
        crate::poll::recv_until(fd, timeout, || self.try_recv())
    }

    fn stats(&self) -> BusStats {
        self.stats
    }

    fn describe(&self) -> String {
        format!("socketcan:{}", self.ifname)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kernel_has_can() -> bool {
        socket2::Socket::new_raw(
            socket2::Domain::from(libc::AF_CAN),
            socket2::Type::RAW,
            Some(socket2::Protocol::from(libc::CAN_RAW)),
        )
        .is_ok()
    }

    #[test]
    fn open_reports_unavailable_with_alternatives() {
        // On a kernel without CAN (this project's machines) every name fails the same way; on
        // one with CAN, an interface that cannot exist fails as missing.
        let err = SocketCanBus::open("rigcan_nx9").unwrap_err();
        let BusError::Unavailable(msg) = &err else {
            panic!("expected Unavailable, got {err:?}");
        };
        assert!(msg.contains("--bus udp://239.74.163.2:43113"), "{msg}");
        if kernel_has_can() {
            assert!(msg.contains("no CAN interface \"rigcan_nx9\""), "{msg}");
        } else {
            assert!(msg.contains("AF_CAN unsupported"), "{msg}");
            assert!(msg.contains("ip link add dev vcan0 type vcan"), "{msg}");
        }
    }

    #[test]
    fn open_rejects_bad_names_before_touching_the_kernel() {
        for name in ["", "sixteen_chars_xx", "a/b"] {
            assert!(matches!(
                SocketCanBus::open(name),
                Err(BusError::Unavailable(_))
            ));
        }
    }

    #[test]
    fn open_bus_goes_through_the_same_path() {
        let url: crate::BusUrl = "socketcan:vcan0".parse().unwrap();
        match crate::open_bus(&url) {
            Err(BusError::Unavailable(msg)) => assert!(msg.contains("udp://"), "{msg}"),
            Err(e) => panic!("unexpected error {e}"),
            // Only on a kernel with a vcan0 that is up.
            Ok(bus) => assert_eq!(bus.describe(), "socketcan:vcan0"),
        }
    }

    #[test]
    fn decodes_error_frame_bits() {
        let bus_off = ErrorFrameInfo::decode(class::BUSOFF, &[0; 8]);
        assert!(bus_off.bus_off && !bus_off.error_passive && !bus_off.error_warning);

        let passive = ErrorFrameInfo::decode(class::CRTL, &[0, ctrl::TX_PASSIVE, 0, 0, 0, 0, 0, 0]);
        assert!(passive.error_passive && !passive.error_warning && !passive.bus_off);

        let warn = ErrorFrameInfo::decode(
            class::CRTL | class::CNT,
            &[0, ctrl::RX_WARNING, 0, 0, 0, 0, 97, 12],
        );
        assert!(warn.error_warning);
        assert_eq!(warn.counters, Some((97, 12)));

        let arb = ErrorFrameInfo::decode(class::LOSTARB, &[5]);
        assert_eq!(arb.lost_arbitration, Some(5));
        assert_eq!(ErrorFrameInfo::decode(0, &[]).lost_arbitration, None);

        let misc = ErrorFrameInfo::decode(class::ACK | class::PROT | class::RESTARTED, &[]);
        assert!(misc.no_ack && misc.protocol_violation && misc.restarted && !misc.tx_timeout);

        // Controller bits without the CRTL class mean nothing.
        assert!(!ErrorFrameInfo::decode(class::ACK, &[0, 0xFF]).error_passive);
    }

    #[test]
    fn converts_raw_kernel_frames() {
        let data = [1, 2, 3, 4, 5, 6, 7, 8];
        let f = frame_from_raw(0x123, 3, &data).unwrap();
        assert_eq!(f, CanFrame::new(0x123, &[1, 2, 3]).unwrap());
        let f = frame_from_raw(CAN_EFF_FLAG | 0x1ABC_DEF0, 8, &data).unwrap();
        assert_eq!(f, CanFrame::new_extended(0x1ABC_DEF0, &data).unwrap());
        let f = frame_from_raw(CAN_RTR_FLAG | 0x701, 1, &[0; 8]).unwrap();
        assert!(f.is_remote() && f.len() == 1 && f.id() == 0x701);
        let f = frame_from_raw(CAN_ERR_FLAG | class::BUSOFF, 8, &[0; 8]).unwrap();
        assert!(f.is_error());
        assert!(ErrorFrameInfo::from_frame(&f).unwrap().bus_off);
        assert!(ErrorFrameInfo::from_frame(&CanFrame::new(1, &[]).unwrap()).is_none());
        // A dlc above 8 from a misbehaving driver is clamped, not a panic.
        assert_eq!(frame_from_raw(0x10, 15, &data).unwrap().len(), 8);
    }

    /// The interface for the tests that need a real CAN stack (`RIG_CAN_TEST_IFACE=vcan0`, set
    /// by tests/vcan/guest.sh inside the vcan guest); `None` skips them on kernels without CAN.
    fn test_iface() -> Option<String> {
        std::env::var("RIG_CAN_TEST_IFACE")
            .ok()
            .filter(|s| !s.is_empty())
    }

    #[test]
    fn vcan_roundtrip_is_nonblocking_with_kernel_stamps() {
        let Some(ifname) = test_iface() else {
            eprintln!("skipped: RIG_CAN_TEST_IFACE not set");
            return;
        };
        let mut a = SocketCanBus::open(&ifname).unwrap();
        let mut b = SocketCanBus::open(&ifname).unwrap();
        // Empty queue: try_recv answers at once.
        let t = std::time::Instant::now();
        assert!(b.try_recv().unwrap().is_none());
        assert!(t.elapsed() < Duration::from_millis(50), "{:?}", t.elapsed());
        // recv_timeout waits about as long as asked, no less.
        let t = std::time::Instant::now();
        assert!(b
            .recv_timeout(Duration::from_millis(100))
            .unwrap()
            .is_none());
        assert!(
            t.elapsed() >= Duration::from_millis(100),
            "{:?}",
            t.elapsed()
        );

        let sent = [
            CanFrame::new(0x123, &[1, 2, 3]).unwrap(),
            CanFrame::new_extended(0x1ABC_DEF0, &[9; 8]).unwrap(),
            CanFrame::new_remote(0x701, 1).unwrap(),
            CanFrame::new(0x80, &[]).unwrap(),
        ];
        let before = crate::monotonic_ns();
        for f in &sent {
            a.send(f).unwrap();
        }
        let mut got = Vec::new();
        while got.len() < sent.len() {
            match b.recv_timeout(Duration::from_secs(5)).unwrap() {
                Some(rx) => got.push(rx),
                None => panic!("only {} of {} frames arrived", got.len(), sent.len()),
            }
        }
        let after = crate::monotonic_ns();
        for (rx, f) in got.iter().zip(&sent) {
            assert_eq!(&rx.frame, f);
            // Kernel stamps moved onto the monotonic clock fall inside the send/receive span
            // (1 ms of slack for the two clock reads behind the conversion).
            assert!(
                rx.timestamp_ns + 1_000_000 >= before && rx.timestamp_ns <= after + 1_000_000,
                "stamp {} outside {before}..{after}",
                rx.timestamp_ns
            );
        }
        assert!(got
            .windows(2)
            .all(|w| w[0].timestamp_ns <= w[1].timestamp_ns));
        // A socket does not see its own frames.
        assert!(a.try_recv().unwrap().is_none());
        assert_eq!(a.stats().tx_frames, 4);
        assert_eq!(b.stats().rx_frames, 4);
        assert_eq!(b.stats().rx_error_frames, 0);
    }

    #[test]
    fn vcan_error_frames_are_returned_and_counted() {
        let Some(ifname) = test_iface() else {
            eprintln!("skipped: RIG_CAN_TEST_IFACE not set");
            return;
        };
        let mut rx = SocketCanBus::open(&ifname).unwrap();
        // vcan never raises errors itself: inject a bus-off + controller error frame through a
        // raw socket, as a controller driver would report it.
        let raw = CanSocket::open(&ifname).unwrap();
        // SAFETY: can_frame is plain C data (integers and a byte array): all-zero is valid.
        let mut cf: libc::can_frame = unsafe { std::mem::zeroed() };
        cf.can_id = CAN_ERR_FLAG | class::BUSOFF | class::CRTL;
        cf.can_dlc = 8;
        cf.data = [0, ctrl::TX_PASSIVE, 0, 0, 0, 0, 0, 0];
        let size = std::mem::size_of::<libc::can_frame>();
        // SAFETY: cf is a valid, initialised can_frame of `size` bytes.
        let n = unsafe {
            libc::write(
                raw.as_raw_fd(),
                (&cf as *const libc::can_frame).cast(),
                size,
            )
        };
        assert_eq!(n, size as isize, "{}", std::io::Error::last_os_error());
        let got = rx
            .recv_timeout(Duration::from_secs(5))
            .unwrap()
            .expect("error frame");
        let info = ErrorFrameInfo::from_frame(&got.frame).expect("an error frame");
        assert!(info.bus_off && info.error_passive, "{info:?}");
        assert_eq!(rx.stats().rx_error_frames, 1);
        assert_eq!(rx.stats().rx_frames, 0);
    }

    #[test]
    fn kernel_stamp_moves_onto_the_monotonic_clock() {
        let real_now = crate::realtime_ns();
        let a = StampConverter::default().convert(Some(real_now - 50_000_000), ClockSample::read);
        let b = crate::monotonic_ns();
        // 50 ms old, give or take scheduling.
        let age = b.saturating_sub(a);
        assert!((49_000_000..1_000_000_000).contains(&age), "age {age}");
        assert!(
            StampConverter::default().convert(None, ClockSample::read) <= crate::monotonic_ns()
        );
    }

    /// Samples handed out in order (mono before, real, mono after).
    fn samples(list: &[(u64, u64, u64)]) -> impl FnMut() -> ClockSample + '_ {
        let mut i = 0;
        move || {
            let (mono_before, real, mono_after) = list[i.min(list.len() - 1)];
            i += 1;
            ClockSample {
                mono_before,
                real,
                mono_after,
            }
        }
    }

    #[test]
    fn a_preempted_clock_sample_does_not_shift_the_stamp() {
        // Realtime = monotonic + 1_000_000. The first sample was preempted for 5 ms between
        // its reads; the second is tight: the stamp comes from the second.
        let mut c = StampConverter::default();
        let kernel = 1_000_000 + 10_000; // arrived at monotonic 10_000
        let s = c.convert(
            Some(kernel),
            samples(&[
                (20_000, 1_025_000, 5_020_000),
                (5_030_000, 6_030_000, 5_030_000),
            ]),
        );
        assert_eq!(s, 10_000);
    }

    #[test]
    fn stamps_never_go_backwards_or_ahead_of_the_read() {
        let mut c = StampConverter::default();
        // Arrived at monotonic 1000 (realtime = monotonic + 10^9).
        let first = c.convert(
            Some(1_000_001_000),
            samples(&[(2_000, 1_000_002_000, 2_000)]),
        );
        assert_eq!(first, 1_000);
        // The realtime clock then steps back 1 s (NTP): the next frame's age looks negative
        // (its stamp after "now") and then huge; neither goes before the first or after the read.
        let second = c.convert(Some(1_000_003_000), samples(&[(4_000, 4_000, 4_000)]));
        assert_eq!(second, 4_000, "clamped to the read, not in the future");
        let third = c.convert(Some(1_000), samples(&[(5_000, 999_999_000, 5_000)]));
        assert_eq!(third, 4_000, "never before the previous stamp");
        // Without a kernel stamp: the read time, still monotonic.
        assert_eq!(c.convert(None, samples(&[(6_000, 0, 6_500)])), 6_500);
        assert_eq!(c.convert(None, samples(&[(1, 0, 2)])), 6_500);
    }
}
