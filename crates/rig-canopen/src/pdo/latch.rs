//! The synchronous RPDO latch: [`RpdoLatch`] and [`RpdoPayload`].

use crate::CanOpenError;

/// A received RPDO payload (at most 8 bytes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct RpdoPayload {
    data: [u8; 8],
    len: u8,
}

impl RpdoPayload {
    /// Copies up to 8 bytes (longer input is an error). RT-safe.
    pub fn new(data: &[u8]) -> Result<Self, CanOpenError> {
        let mut p = RpdoPayload::default();
        let dst = p
            .data
            .get_mut(..data.len())
            .ok_or(CanOpenError::WrongLength {
                expected: 8,
                got: data.len(),
            })?;
        dst.copy_from_slice(data);
        p.len = data.len() as u8;
        Ok(p)
    }
    /// The bytes. RT-safe.
    pub fn as_slice(&self) -> &[u8] {
        self.data.get(..usize::from(self.len)).unwrap_or(&[])
    }
}

/// Holds the last received payload of each synchronous RPDO until the next SYNC.
///
/// CiA 301: a synchronous RPDO (type 0..=240) received between two SYNCs is applied at the
/// next SYNC; an event-driven one (254/255) at once. A later frame before the SYNC replaces
/// the latched one.
#[derive(Clone, Copy, Debug)]
pub struct RpdoLatch<const N: usize = 4> {
    types: [u8; N],
    latched: [Option<RpdoPayload>; N],
}

impl<const N: usize> RpdoLatch<N> {
    /// A latch with the transmission type of each RPDO slot.
    pub const fn new(types: [u8; N]) -> Self {
        RpdoLatch {
            types,
            latched: [None; N],
        }
    }

    /// Changes the transmission type of `slot` (0-based) and drops its latched payload.
    /// RT-safe.
    pub fn set_transmission_type(
        &mut self,
        slot: usize,
        transmission_type: u8,
    ) -> Result<(), CanOpenError> {
        let t = self
            .types
            .get_mut(slot)
            .ok_or(CanOpenError::InvalidPdoNumber(slot as u8))?;
        *t = transmission_type;
        if let Some(l) = self.latched.get_mut(slot) {
            *l = None;
        }
        Ok(())
    }

    /// An RPDO for `slot` arrived: `Some(payload)` = apply it now (types 241..=255), `None`
    /// = latched until [`RpdoLatch::on_sync`]. RT-safe.
    pub fn on_rpdo(
        &mut self,
        slot: usize,
        data: &[u8],
    ) -> Result<Option<RpdoPayload>, CanOpenError> {
        let t = *self
            .types
            .get(slot)
            .ok_or(CanOpenError::InvalidPdoNumber(slot as u8))?;
        let p = RpdoPayload::new(data)?;
        if t <= 240 {
            if let Some(l) = self.latched.get_mut(slot) {
                *l = Some(p);
            }
            Ok(None)
        } else {
            Ok(Some(p))
        }
    }

    /// A SYNC arrived: returns and clears the latched payloads, by slot. RT-safe.
    pub fn on_sync(&mut self) -> [Option<RpdoPayload>; N] {
        core::mem::replace(&mut self.latched, [None; N])
    }

    /// Drops all latched payloads (e.g. when leaving Operational). RT-safe.
    pub fn clear(&mut self) {
        self.latched = [None; N];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rpdo_latch_semantics() {
        let mut l: RpdoLatch = RpdoLatch::new([1, 255, 0, 240]);
        // Synchronous: latched, not applied.
        assert_eq!(l.on_rpdo(0, &[1, 2]).unwrap(), None);
        assert_eq!(l.on_rpdo(0, &[3, 4]).unwrap(), None); // replaces
        assert_eq!(l.on_rpdo(2, &[9]).unwrap(), None);
        // Event-driven: at once.
        assert_eq!(l.on_rpdo(1, &[7]).unwrap().unwrap().as_slice(), &[7]);
        let rel = l.on_sync();
        assert_eq!(rel[0].unwrap().as_slice(), &[3, 4]);
        assert_eq!(rel[1], None);
        assert_eq!(rel[2].unwrap().as_slice(), &[9]);
        assert_eq!(rel[3], None);
        // Released once only.
        assert!(l.on_sync().iter().all(Option::is_none));
        assert!(l.on_rpdo(4, &[1]).is_err());
        assert!(l.on_rpdo(0, &[0; 9]).is_err());
        l.on_rpdo(3, &[1]).unwrap();
        l.set_transmission_type(3, 254).unwrap();
        assert!(l.on_sync()[3].is_none());
        assert!(l.on_rpdo(3, &[1]).unwrap().is_some());
        l.on_rpdo(0, &[5]).unwrap();
        l.clear();
        assert!(l.on_sync()[0].is_none());
    }
}
