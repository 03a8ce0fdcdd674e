//! The SDO client of the master.

use super::{
    abort_frame, ccs, mux, payload8, scs, sdo_frame, segment_frame, DEFAULT_CAPACITY, TOGGLE,
};
use crate::cob::{self, NodeId};
use crate::{CanFrame, CanOpenError, SdoAbort};

/// Data of a finished upload: a fixed buffer and its length.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct SdoData {
    buf: [u8; DEFAULT_CAPACITY],
    len: usize,
}

impl SdoData {
    /// The received bytes. RT-safe.
    pub fn as_slice(&self) -> &[u8] {
        self.buf.get(..self.len).unwrap_or(&[])
    }
    /// Number of bytes. RT-safe.
    pub fn len(&self) -> usize {
        self.len
    }
    /// True for an empty value. RT-safe.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// The value as a little-endian unsigned number (up to 8 bytes; longer is `None`).
    /// RT-safe.
    pub fn as_u64(&self) -> Option<u64> {
        let s = self.as_slice();
        let mut b = [0u8; 8];
        b.get_mut(..s.len())?.copy_from_slice(s);
        Some(u64::from_le_bytes(b))
    }
}

impl core::fmt::Debug for SdoData {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "SdoData({:02X?})", self.as_slice())
    }
}

/// What the master does after feeding a frame to (or polling) the client.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoClientEvent {
    /// Nothing (frame not for this transfer, or no transfer).
    None,
    /// Send this frame to continue the transfer.
    Send(CanFrame),
    /// Upload finished.
    UploadDone {
        /// The uploaded value.
        data: SdoData,
    },
    /// Download finished.
    DownloadDone,
    /// The server aborted the transfer.
    Aborted(SdoAbort),
    /// The client gave up (timeout, toggle error, bad response): send `send` (an abort
    /// frame) to the server; the transfer failed with `abort`.
    Failed {
        /// Why.
        abort: SdoAbort,
        /// The abort frame for the server.
        send: CanFrame,
    },
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Idle,
    UploadInitiate,
    UploadSegments {
        toggle: bool,
        expected: Option<usize>,
    },
    DownloadInitiate {
        expedited: bool,
    },
    DownloadSegments {
        toggle: bool,
        sent_last: bool,
    },
}

/// An SDO client doing one transfer at a time. Starting a transfer while another is in
/// progress replaces it silently (check [`SdoClient::is_busy`]).
#[derive(Clone, Debug)]
pub struct SdoClient {
    phase: Phase,
    node: Option<NodeId>,
    index: u16,
    sub: u8,
    buf: [u8; DEFAULT_CAPACITY],
    len: usize,
    offset: usize,
    last_us: u64,
    timeout_us: u64,
}

impl Default for SdoClient {
    fn default() -> Self {
        Self::new()
    }
}

impl SdoClient {
    /// A client with a [`super::DEFAULT_TIMEOUT_US`] timeout and a
    /// [`super::DEFAULT_CAPACITY`]-byte transfer buffer.
    pub fn new() -> Self {
        Self::with_timeout(super::DEFAULT_TIMEOUT_US)
    }

    /// A client with the given response timeout.
    pub fn with_timeout(timeout_us: u64) -> Self {
        SdoClient {
            phase: Phase::Idle,
            node: None,
            index: 0,
            sub: 0,
            buf: [0; DEFAULT_CAPACITY],
            len: 0,
            offset: 0,
            last_us: 0,
            timeout_us,
        }
    }

    /// True while a transfer is in progress. RT-safe.
    pub fn is_busy(&self) -> bool {
        self.phase != Phase::Idle
    }

    /// (node, index, sub) of the transfer in progress. RT-safe.
    pub fn current(&self) -> Option<(NodeId, u16, u8)> {
        if self.is_busy() {
            self.node.map(|n| (n, self.index, self.sub))
        } else {
            None
        }
    }

    fn start(&mut self, node: NodeId, index: u16, sub: u8, now_us: u64) {
        self.node = Some(node);
        self.index = index;
        self.sub = sub;
        self.len = 0;
        self.offset = 0;
        self.last_us = now_us;
    }

    /// Starts an upload (read) of (index, sub) from `node`; returns the request to send.
    /// RT-safe.
    pub fn upload(&mut self, node: NodeId, index: u16, sub: u8, now_us: u64) -> CanFrame {
        self.start(node, index, sub, now_us);
        self.phase = Phase::UploadInitiate;
        super::upload_request(node, index, sub)
    }

    /// Starts a download (write) of `data` to (index, sub) of `node`: expedited up to 4
    /// bytes, else segmented (at most [`super::DEFAULT_CAPACITY`] bytes). RT-safe.
    pub fn download(
        &mut self,
        node: NodeId,
        index: u16,
        sub: u8,
        data: &[u8],
        now_us: u64,
    ) -> Result<CanFrame, CanOpenError> {
        let dst = self
            .buf
            .get_mut(..data.len())
            .ok_or(CanOpenError::Capacity("SDO client buffer"))?;
        dst.copy_from_slice(data);
        self.start(node, index, sub, now_us);
        self.len = data.len();
        let id = cob::sdo_rx(node);
        if (1..=4).contains(&data.len()) {
            self.phase = Phase::DownloadInitiate { expedited: true };
            return super::expedited_download_request(node, index, sub, data);
        }
        self.phase = Phase::DownloadInitiate { expedited: false };
        let size = u32::try_from(data.len()).unwrap_or(u32::MAX);
        Ok(sdo_frame(
            id,
            ccs::INITIATE_DOWNLOAD << 5 | 0x01,
            index,
            sub,
            size.to_le_bytes(),
        ))
    }

    /// Abandons the transfer in progress; returns the abort frame to send, if there was one.
    /// RT-safe.
    pub fn cancel(&mut self, abort: SdoAbort) -> Option<CanFrame> {
        let node = self.node?;
        if !self.is_busy() {
            return None;
        }
        self.phase = Phase::Idle;
        Some(abort_frame(cob::sdo_rx(node), self.index, self.sub, abort))
    }

    fn fail(&mut self, abort: SdoAbort) -> SdoClientEvent {
        match self.cancel(abort) {
            Some(send) => SdoClientEvent::Failed { abort, send },
            None => SdoClientEvent::None,
        }
    }

    fn data(&self) -> SdoData {
        SdoData {
            buf: self.buf,
            len: self.len,
        }
    }

    /// Feeds a received frame; only the 0x580+node response of the transfer in progress is
    /// used. RT-safe.
    pub fn on_frame(&mut self, f: &CanFrame, now_us: u64) -> SdoClientEvent {
        let Some(node) = self.node else {
            return SdoClientEvent::None;
        };
        if self.phase == Phase::Idle
            || !f.is_classic_data()
            || f.id() != u32::from(cob::sdo_tx(node))
        {
            return SdoClientEvent::None;
        }
        let Some(d) = payload8(f) else {
            return self.fail(SdoAbort::UNKNOWN_COMMAND);
        };
        let d = *d;
        self.last_us = now_us;
        let cs = d[0] >> 5;
        if cs == scs::ABORT {
            self.phase = Phase::Idle;
            return SdoClientEvent::Aborted(SdoAbort(u32::from_le_bytes([d[4], d[5], d[6], d[7]])));
        }
        let tx = cob::sdo_rx(node);
        match self.phase {
            Phase::Idle => SdoClientEvent::None,
            Phase::UploadInitiate => {
                if cs != scs::INITIATE_UPLOAD {
                    return self.fail(SdoAbort::UNKNOWN_COMMAND);
                }
                if mux(&d) != (self.index, self.sub) {
                    return self.fail(SdoAbort::GENERAL);
                }
                if d[0] & 0x02 != 0 {
                    // Expedited; without the size bit (real drives) take all 4 bytes.
                    let n = if d[0] & 0x01 != 0 {
                        4 - usize::from((d[0] >> 2) & 0x03)
                    } else {
                        4
                    };
                    self.buf[..n].copy_from_slice(&d[4..4 + n]);
                    self.len = n;
                    self.phase = Phase::Idle;
                    return SdoClientEvent::UploadDone { data: self.data() };
                }
                let expected = if d[0] & 0x01 != 0 {
                    let size = u32::from_le_bytes([d[4], d[5], d[6], d[7]]) as usize;
                    if size > DEFAULT_CAPACITY {
                        return self.fail(SdoAbort::OUT_OF_MEMORY);
                    }
                    Some(size)
                } else {
                    None
                };
                self.phase = Phase::UploadSegments {
                    toggle: false,
                    expected,
                };
                SdoClientEvent::Send(sdo_frame(tx, ccs::UPLOAD_SEGMENT << 5, 0, 0, [0; 4]))
            }
            Phase::UploadSegments { toggle, expected } => {
                if cs != scs::UPLOAD_SEGMENT {
                    return self.fail(SdoAbort::UNKNOWN_COMMAND);
                }
                if (d[0] & TOGGLE != 0) != toggle {
                    return self.fail(SdoAbort::TOGGLE_BIT);
                }
                let n = 7 - usize::from((d[0] >> 1) & 0x07);
                let new_len = self.len + n;
                let Some(dst) = self.buf.get_mut(self.len..new_len) else {
                    return self.fail(SdoAbort::OUT_OF_MEMORY);
                };
                dst.copy_from_slice(&d[1..1 + n]);
                self.len = new_len;
                if expected.is_some_and(|e| new_len > e) {
                    return self.fail(SdoAbort::LENGTH_MISMATCH);
                }
                if d[0] & 0x01 != 0 {
                    if expected.is_some_and(|e| new_len != e) {
                        return self.fail(SdoAbort::LENGTH_MISMATCH);
                    }
                    self.phase = Phase::Idle;
                    return SdoClientEvent::UploadDone { data: self.data() };
                }
                let next = !toggle;
                self.phase = Phase::UploadSegments {
                    toggle: next,
                    expected,
                };
                let cmd = ccs::UPLOAD_SEGMENT << 5 | if next { TOGGLE } else { 0 };
                SdoClientEvent::Send(sdo_frame(tx, cmd, 0, 0, [0; 4]))
            }
            Phase::DownloadInitiate { expedited } => {
                if cs != scs::INITIATE_DOWNLOAD {
                    return self.fail(SdoAbort::UNKNOWN_COMMAND);
                }
                if mux(&d) != (self.index, self.sub) {
                    return self.fail(SdoAbort::GENERAL);
                }
                if expedited {
                    self.phase = Phase::Idle;
                    return SdoClientEvent::DownloadDone;
                }
                SdoClientEvent::Send(self.next_segment(tx, false))
            }
            Phase::DownloadSegments { toggle, sent_last } => {
                if cs != scs::DOWNLOAD_SEGMENT {
                    return self.fail(SdoAbort::UNKNOWN_COMMAND);
                }
                if (d[0] & TOGGLE != 0) != toggle {
                    return self.fail(SdoAbort::TOGGLE_BIT);
                }
                if sent_last {
                    self.phase = Phase::Idle;
                    return SdoClientEvent::DownloadDone;
                }
                SdoClientEvent::Send(self.next_segment(tx, !toggle))
            }
        }
    }

    fn next_segment(&mut self, tx: u16, toggle: bool) -> CanFrame {
        let end = (self.offset + 7).min(self.len);
        let last = end == self.len;
        let f = segment_frame(
            tx,
            ccs::DOWNLOAD_SEGMENT << 5,
            toggle,
            self.buf.get(self.offset..end).unwrap_or(&[]),
            last,
        );
        self.offset = end;
        self.phase = Phase::DownloadSegments {
            toggle,
            sent_last: last,
        };
        f
    }

    /// Gives up on a transfer whose server has not answered within the timeout
    /// ([`SdoClientEvent::Failed`] with 0x05040000). RT-safe.
    pub fn poll(&mut self, now_us: u64) -> SdoClientEvent {
        if self.is_busy() && now_us.saturating_sub(self.last_us) > self.timeout_us {
            self.fail(SdoAbort::TIMEOUT)
        } else {
            SdoClientEvent::None
        }
    }
}
