//! The SDO server of a drive.

use super::{abort_frame, ccs, mux, payload8, scs, sdo_frame, segment_frame, TOGGLE};
use crate::cob::{self, NodeId};
use crate::od::ObjectDictionary;
use crate::{CanFrame, SdoAbort};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum State {
    Idle,
    Download {
        index: u16,
        sub: u8,
        toggle: bool,
        expected: Option<usize>,
        len: usize,
        last_us: u64,
    },
    Upload {
        index: u16,
        sub: u8,
        toggle: bool,
        offset: usize,
        len: usize,
        last_us: u64,
    },
}

/// The SDO server of one node: answers 0x600+node requests with 0x580+node responses.
///
/// Check [`crate::nmt::NmtState::sdo_allowed`] before calling [`SdoServer::handle`]: the
/// server itself does not know the NMT state.
#[derive(Clone, Debug)]
pub struct SdoServer {
    node: NodeId,
    state: State,
    buf: Vec<u8>,
    timeout_us: u64,
    /// The object of the last download that completed (stored in the OD), not yet taken.
    completed: Option<(u16, u8)>,
}

impl SdoServer {
    /// A server with a [`super::DEFAULT_CAPACITY`]-byte segmented transfer buffer and a
    /// [`super::DEFAULT_TIMEOUT_US`] timeout.
    pub fn new(node: NodeId) -> Self {
        Self::with_capacity(node, super::DEFAULT_CAPACITY, super::DEFAULT_TIMEOUT_US)
    }

    /// A server with the given transfer buffer capacity (allocated now) and timeout.
    pub fn with_capacity(node: NodeId, capacity: usize, timeout_us: u64) -> Self {
        SdoServer {
            node,
            state: State::Idle,
            buf: vec![0; capacity],
            timeout_us,
            completed: None,
        }
    }

    /// True while a segmented transfer is in progress. RT-safe.
    pub fn is_busy(&self) -> bool {
        self.state != State::Idle
    }

    /// Ends any transfer without sending anything (e.g. on NMT reset). RT-safe.
    pub fn reset(&mut self) {
        self.state = State::Idle;
        self.completed = None;
    }

    /// Returns and clears the (index, sub) of the last download that completed, i.e. whose
    /// data was validated and stored in the dictionary (expedited or the last segment).
    /// RT-safe.
    pub fn take_completed_download(&mut self) -> Option<(u16, u8)> {
        self.completed.take()
    }

    fn tx(&self) -> u16 {
        cob::sdo_tx(self.node)
    }

    fn abort(&mut self, index: u16, sub: u8, a: SdoAbort) -> Option<CanFrame> {
        self.state = State::Idle;
        Some(abort_frame(self.tx(), index, sub, a))
    }

    /// The multiplexer of the transfer in progress (for abort frames).
    fn current_mux(&self) -> (u16, u8) {
        match self.state {
            State::Idle => (0, 0),
            State::Download { index, sub, .. } | State::Upload { index, sub, .. } => (index, sub),
        }
    }

    /// Handles one frame. Returns the response to send, or `None` when the frame is not an
    /// SDO request for this node or needs no answer (an abort from the client). `hook` may
    /// veto downloads (see [`ObjectDictionary::write_bytes_from_sdo_checked`]);
    /// [`crate::od::accept_all`] accepts everything. RT-safe if `hook` is.
    pub fn handle<H>(
        &mut self,
        od: &mut ObjectDictionary,
        request: &CanFrame,
        now_us: u64,
        hook: &mut H,
    ) -> Option<CanFrame>
    where
        H: FnMut(u16, u8, &[u8]) -> Result<(), SdoAbort> + ?Sized,
    {
        if !request.is_classic_data() || request.id() != u32::from(cob::sdo_rx(self.node)) {
            return None;
        }
        let Some(d) = payload8(request) else {
            // CiA 301 SDO frames always have 8 bytes.
            let (i, s) = self.current_mux();
            return self.abort(i, s, SdoAbort::UNKNOWN_COMMAND);
        };
        let d = *d;
        match d[0] >> 5 {
            ccs::INITIATE_DOWNLOAD => self.initiate_download(od, &d, now_us, hook),
            ccs::DOWNLOAD_SEGMENT => self.download_segment(od, &d, now_us, hook),
            ccs::INITIATE_UPLOAD => self.initiate_upload(od, &d, now_us),
            ccs::UPLOAD_SEGMENT => self.upload_segment(&d, now_us),
            ccs::ABORT => {
                self.state = State::Idle;
                None
            }
            // Block transfer (5, 6) and 7 are not supported.
            _ => {
                let (i, s) = if d[0] >> 5 == ccs::BLOCK_UPLOAD || d[0] >> 5 == ccs::BLOCK_DOWNLOAD {
                    mux(&d)
                } else {
                    self.current_mux()
                };
                self.abort(i, s, SdoAbort::UNKNOWN_COMMAND)
            }
        }
    }

    fn initiate_download<H>(
        &mut self,
        od: &mut ObjectDictionary,
        d: &[u8; 8],
        now_us: u64,
        hook: &mut H,
    ) -> Option<CanFrame>
    where
        H: FnMut(u16, u8, &[u8]) -> Result<(), SdoAbort> + ?Sized,
    {
        // A new initiate replaces any transfer in progress.
        self.state = State::Idle;
        let (index, sub) = mux(d);
        let expedited = d[0] & 0x02 != 0;
        let size_indicated = d[0] & 0x01 != 0;
        if expedited {
            let n = if size_indicated {
                4 - usize::from((d[0] >> 2) & 0x03)
            } else {
                // Size not indicated: take the object's own size if it fits, else all 4.
                od.fixed_size(index, sub).filter(|&s| s <= 4).unwrap_or(4)
            };
            return match od.write_bytes_from_sdo_checked(index, sub, &d[4..4 + n], hook) {
                Ok(()) => {
                    self.completed = Some((index, sub));
                    Some(sdo_frame(
                        self.tx(),
                        scs::INITIATE_DOWNLOAD << 5,
                        index,
                        sub,
                        [0; 4],
                    ))
                }
                Err(a) => self.abort(index, sub, a),
            };
        }
        if let Err(a) = od.check_sdo_writable(index, sub) {
            return self.abort(index, sub, a);
        }
        let expected = if size_indicated {
            let size = u32::from_le_bytes([d[4], d[5], d[6], d[7]]) as usize;
            if let Some(fixed) = od.fixed_size(index, sub) {
                if size > fixed {
                    return self.abort(index, sub, SdoAbort::LENGTH_TOO_HIGH);
                }
                if size < fixed {
                    return self.abort(index, sub, SdoAbort::LENGTH_TOO_LOW);
                }
            }
            if size > self.buf.len() {
                return self.abort(index, sub, SdoAbort::OUT_OF_MEMORY);
            }
            Some(size)
        } else {
            None
        };
        self.state = State::Download {
            index,
            sub,
            toggle: false,
            expected,
            len: 0,
            last_us: now_us,
        };
        Some(sdo_frame(
            self.tx(),
            scs::INITIATE_DOWNLOAD << 5,
            index,
            sub,
            [0; 4],
        ))
    }

    fn download_segment<H>(
        &mut self,
        od: &mut ObjectDictionary,
        d: &[u8; 8],
        now_us: u64,
        hook: &mut H,
    ) -> Option<CanFrame>
    where
        H: FnMut(u16, u8, &[u8]) -> Result<(), SdoAbort> + ?Sized,
    {
        let State::Download {
            index,
            sub,
            toggle,
            expected,
            len,
            ..
        } = self.state
        else {
            let (i, s) = self.current_mux();
            return self.abort(i, s, SdoAbort::UNKNOWN_COMMAND);
        };
        if (d[0] & TOGGLE != 0) != toggle {
            return self.abort(index, sub, SdoAbort::TOGGLE_BIT);
        }
        let n = 7 - usize::from((d[0] >> 1) & 0x07);
        let last = d[0] & 0x01 != 0;
        let new_len = len + n;
        if new_len > self.buf.len() {
            return self.abort(index, sub, SdoAbort::OUT_OF_MEMORY);
        }
        if expected.is_some_and(|e| new_len > e) {
            return self.abort(index, sub, SdoAbort::LENGTH_MISMATCH);
        }
        if let Some(dst) = self.buf.get_mut(len..new_len) {
            dst.copy_from_slice(&d[1..1 + n]);
        }
        let reply_cmd = scs::DOWNLOAD_SEGMENT << 5 | if toggle { TOGGLE } else { 0 };
        if last {
            self.state = State::Idle;
            if expected.is_some_and(|e| new_len != e) {
                return self.abort(index, sub, SdoAbort::LENGTH_MISMATCH);
            }
            let data = self.buf.get(..new_len).unwrap_or(&[]);
            if let Err(a) = od.write_bytes_from_sdo_checked(index, sub, data, hook) {
                return self.abort(index, sub, a);
            }
            self.completed = Some((index, sub));
        } else {
            self.state = State::Download {
                index,
                sub,
                toggle: !toggle,
                expected,
                len: new_len,
                last_us: now_us,
            };
        }
        Some(sdo_frame(self.tx(), reply_cmd, 0, 0, [0; 4]))
    }

    fn initiate_upload(
        &mut self,
        od: &ObjectDictionary,
        d: &[u8; 8],
        now_us: u64,
    ) -> Option<CanFrame> {
        self.state = State::Idle;
        let (index, sub) = mux(d);
        let len = match od.check_sdo_readable(index, sub) {
            Ok(l) => l,
            Err(a) => return self.abort(index, sub, a),
        };
        if len > self.buf.len() {
            return self.abort(index, sub, SdoAbort::OUT_OF_MEMORY);
        }
        // Snapshot the value so that a segmented upload is consistent.
        let len = match od.read_bytes(index, sub, &mut self.buf) {
            Ok(l) => l,
            Err(a) => return self.abort(index, sub, a),
        };
        if (1..=4).contains(&len) {
            let mut tail = [0u8; 4];
            tail[..len].copy_from_slice(&self.buf[..len]);
            // e = 1, s = 1, n = 4 - len bytes unused.
            let cmd = scs::INITIATE_UPLOAD << 5 | (((4 - len) as u8) << 2) | 0x03;
            return Some(sdo_frame(self.tx(), cmd, index, sub, tail));
        }
        self.state = State::Upload {
            index,
            sub,
            toggle: false,
            offset: 0,
            len,
            last_us: now_us,
        };
        // Segmented, size indicated. len <= capacity, which fits u32 in practice.
        let size = u32::try_from(len).unwrap_or(u32::MAX);
        Some(sdo_frame(
            self.tx(),
            scs::INITIATE_UPLOAD << 5 | 0x01,
            index,
            sub,
            size.to_le_bytes(),
        ))
    }

    fn upload_segment(&mut self, d: &[u8; 8], now_us: u64) -> Option<CanFrame> {
        let State::Upload {
            index,
            sub,
            toggle,
            offset,
            len,
            ..
        } = self.state
        else {
            let (i, s) = self.current_mux();
            return self.abort(i, s, SdoAbort::UNKNOWN_COMMAND);
        };
        if (d[0] & TOGGLE != 0) != toggle {
            return self.abort(index, sub, SdoAbort::TOGGLE_BIT);
        }
        let end = (offset + 7).min(len);
        let last = end == len;
        let chunk = self.buf.get(offset..end).unwrap_or(&[]);
        let f = segment_frame(self.tx(), scs::UPLOAD_SEGMENT << 5, toggle, chunk, last);
        self.state = if last {
            State::Idle
        } else {
            State::Upload {
                index,
                sub,
                toggle: !toggle,
                offset: end,
                len,
                last_us: now_us,
            }
        };
        Some(f)
    }

    /// Aborts a transfer that has been idle for longer than the timeout (0x05040000).
    /// RT-safe.
    pub fn poll(&mut self, now_us: u64) -> Option<CanFrame> {
        let (last_us, index, sub) = match self.state {
            State::Idle => return None,
            State::Download {
                last_us,
                index,
                sub,
                ..
            }
            | State::Upload {
                last_us,
                index,
                sub,
                ..
            } => (last_us, index, sub),
        };
        if now_us.saturating_sub(last_us) > self.timeout_us {
            self.abort(index, sub, SdoAbort::TIMEOUT)
        } else {
            None
        }
    }
}
