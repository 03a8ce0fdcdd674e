//! TPDO transmission-type semantics: [`TpdoTrigger`].

use super::PdoComm;

/// Decides when a TPDO is sent, from its transmission type.
///
/// Type 0: at the next SYNC after [`TpdoTrigger::on_event`]. Types 1..=240: at every n-th
/// SYNC (not every SYNC). Types 254/255: on event ([`TpdoTrigger::on_event`], respecting the
/// inhibit time) or when the event timer expires ([`TpdoTrigger::poll`]). Types 252/253
/// (RTR only) never fire here.
#[derive(Clone, Copy, Debug)]
pub struct TpdoTrigger {
    transmission_type: u8,
    syncs: u8,
    event_pending: bool,
    inhibit_us: u64,
    event_timer_us: u64,
    last_sent_us: Option<u64>,
}

impl TpdoTrigger {
    /// A trigger for `transmission_type` without inhibit time or event timer.
    pub const fn new(transmission_type: u8) -> Self {
        TpdoTrigger {
            transmission_type,
            syncs: 0,
            event_pending: false,
            inhibit_us: 0,
            event_timer_us: 0,
            last_sent_us: None,
        }
    }

    /// A trigger configured from communication parameters (inhibit time in 100 us, event
    /// timer in ms).
    pub fn from_comm(c: &PdoComm) -> Self {
        TpdoTrigger {
            inhibit_us: u64::from(c.inhibit_time) * 100,
            event_timer_us: u64::from(c.event_timer) * 1000,
            ..TpdoTrigger::new(c.transmission_type)
        }
    }

    /// The transmission type. RT-safe.
    pub fn transmission_type(&self) -> u8 {
        self.transmission_type
    }

    /// Restarts the SYNC count and drops pending events (e.g. after a re-configuration or
    /// entering Operational). RT-safe.
    pub fn reset(&mut self) {
        self.syncs = 0;
        self.event_pending = false;
        self.last_sent_us = None;
    }

    /// Marks the application data as changed (for types 0, 254 and 255). RT-safe.
    pub fn on_event(&mut self) {
        self.event_pending = true;
    }

    /// A SYNC was received (or sent): true when this TPDO must be sent now. RT-safe.
    pub fn on_sync(&mut self) -> bool {
        match self.transmission_type {
            0 => core::mem::take(&mut self.event_pending),
            n @ 1..=240 => {
                self.syncs += 1;
                if self.syncs >= n {
                    self.syncs = 0;
                    true
                } else {
                    false
                }
            }
            _ => false,
        }
    }

    /// For types 254/255: true when the TPDO must be sent at `now_us` (a pending event once
    /// the inhibit time has passed, or the event timer expired). Call it every cycle. RT-safe.
    pub fn poll(&mut self, now_us: u64) -> bool {
        if self.transmission_type < 254 {
            return false;
        }
        let since = self.last_sent_us.map(|t| now_us.saturating_sub(t));
        let inhibited = since.is_some_and(|s| s < self.inhibit_us);
        let timer_due = self.event_timer_us > 0 && since.is_none_or(|s| s >= self.event_timer_us);
        if !inhibited && (self.event_pending || timer_due) {
            self.event_pending = false;
            self.last_sent_us = Some(now_us);
            true
        } else {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tpdo_every_nth_sync() {
        let mut t = TpdoTrigger::new(3);
        let fired: Vec<bool> = (0..9).map(|_| t.on_sync()).collect();
        assert_eq!(
            fired,
            [false, false, true, false, false, true, false, false, true]
        );
        let mut t1 = TpdoTrigger::new(1);
        assert!((0..5).all(|_| t1.on_sync()));
        let mut t0 = TpdoTrigger::new(0);
        assert!(!t0.on_sync());
        t0.on_event();
        assert!(t0.on_sync());
        assert!(!t0.on_sync());
        let mut t255 = TpdoTrigger::new(255);
        t255.on_event();
        assert!(!t255.on_sync());
        assert!(!TpdoTrigger::new(252).on_sync());
    }

    #[test]
    fn tpdo_event_inhibit_and_timer() {
        let c = PdoComm {
            cob_id: 0x181,
            transmission_type: 255,
            inhibit_time: 100,
            event_timer: 50,
        };
        let mut t = TpdoTrigger::from_comm(&c); // inhibit 10 ms, timer 50 ms
        assert!(t.poll(0)); // timer never ran: due at once
        assert!(!t.poll(1_000));
        t.on_event();
        assert!(!t.poll(5_000)); // inhibited
        assert!(t.poll(10_000));
        assert!(!t.poll(59_999));
        assert!(t.poll(60_000)); // event timer
        let mut sync_type = TpdoTrigger::new(1);
        sync_type.on_event();
        assert!(!sync_type.poll(1_000_000));
    }
}
