//! CAN FD frames are not CANopen's: the master counts every one as unexpected, whatever its
//! identifier, and acts on none (a classic-only filter once let an FD frame with a heartbeat,
//! EMCY or TPDO identifier through to the services, which then miscounted it as malformed).

use rig_can::{CanFrame, Outbox};
use target_rt::master::{Master, MasterConfig, Phase};

#[test]
fn fd_frames_are_unexpected_and_never_acted_on() {
    let mut m = Master::new(MasterConfig::default()).unwrap();
    let mut out = Outbox::default();
    m.begin_cycle(0, &mut out);
    let mut sent = 0u64;
    for node in 1..=127u16 {
        // What a boot-up, an EMCY, a TPDO1 and an SDO response of each node would carry.
        for (base, data) in [
            (0x700u32, &[0u8][..]),
            (0x080, &[0x10, 0x23, 0x01, 0, 0, 0, 0, 0][..]),
            (0x180, &[0x27, 0x06, 0, 0, 0, 0, 0, 0][..]),
            (0x580, &[0x60, 0x40, 0x60, 0, 0, 0, 0, 0][..]),
        ] {
            let f = CanFrame::new_fd(base + u32::from(node), false, data).unwrap();
            out.clear();
            m.on_frame(&f, 10 + sent, target_rt::master::Arrival::InCycle, &mut out);
            assert!(out.is_empty(), "{f:?} was answered");
            sent += 1;
        }
    }
    assert_eq!(m.unexpected_frames(), sent);
    assert_eq!(m.malformed_frames(), 0);
    m.end_cycle(1_000);
    out.clear();
    m.begin_cycle(1_000, &mut out);
    // No FD boot-up started the configuration.
    assert_eq!(m.phase(), Phase::WaitBoot);
    assert_eq!(m.stop_reason(), None);
}
