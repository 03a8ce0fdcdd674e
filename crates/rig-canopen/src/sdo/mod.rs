//! SDO: the server a drive runs ([`SdoServer`]) and the client the master runs
//! ([`SdoClient`]); expedited and segmented transfers (block transfer is refused with
//! 0x05040001).

mod client;
mod server;

pub use client::{SdoClient, SdoClientEvent, SdoData};
pub use server::SdoServer;

use crate::{frame, CanFrame, SdoAbort};

/// Default capacity of a segmented transfer (bytes), preallocated at construction.
pub const DEFAULT_CAPACITY: usize = 256;
/// Default SDO timeout: 1 s without a frame mid-transfer.
pub const DEFAULT_TIMEOUT_US: u64 = 1_000_000;

/// Command specifier of a client request (bits 7..5 of byte 0).
pub(crate) mod ccs {
    pub const DOWNLOAD_SEGMENT: u8 = 0;
    pub const INITIATE_DOWNLOAD: u8 = 1;
    pub const INITIATE_UPLOAD: u8 = 2;
    pub const UPLOAD_SEGMENT: u8 = 3;
    pub const ABORT: u8 = 4;
    pub const BLOCK_UPLOAD: u8 = 5;
    pub const BLOCK_DOWNLOAD: u8 = 6;
}

/// Command specifier of a server response (bits 7..5 of byte 0).
pub(crate) mod scs {
    pub const UPLOAD_SEGMENT: u8 = 0;
    pub const DOWNLOAD_SEGMENT: u8 = 1;
    pub const INITIATE_UPLOAD: u8 = 2;
    pub const INITIATE_DOWNLOAD: u8 = 3;
    pub const ABORT: u8 = 4;
}

/// The expedited download (write) request of 1..=4 bytes `data` to (index, sub) of `node`'s
/// SDO server (COB-ID 0x600 + node; e = 1, s = 1, n = the unused bytes). The one encoder of
/// it: [`SdoClient::download`] and the tests' hand-built requests use it. RT-safe.
pub fn expedited_download_request(
    node: crate::NodeId,
    index: u16,
    sub: u8,
    data: &[u8],
) -> Result<CanFrame, crate::CanOpenError> {
    if !(1..=4).contains(&data.len()) {
        return Err(crate::CanOpenError::Capacity(
            "expedited SDO data (1..=4 bytes)",
        ));
    }
    let mut tail = [0u8; 4];
    tail[..data.len()].copy_from_slice(data);
    let cmd = ccs::INITIATE_DOWNLOAD << 5 | (((4 - data.len()) as u8) << 2) | 0x03;
    Ok(sdo_frame(crate::cob::sdo_rx(node), cmd, index, sub, tail))
}

/// The initiate upload (read) request of (index, sub) to `node`'s SDO server. RT-safe.
pub fn upload_request(node: crate::NodeId, index: u16, sub: u8) -> CanFrame {
    sdo_frame(
        crate::cob::sdo_rx(node),
        ccs::INITIATE_UPLOAD << 5,
        index,
        sub,
        [0; 4],
    )
}

/// Toggle bit of segment frames.
pub(crate) const TOGGLE: u8 = 0x10;

/// Index and subindex of an initiate or abort frame.
pub(crate) fn mux(d: &[u8; 8]) -> (u16, u8) {
    (u16::from_le_bytes([d[1], d[2]]), d[3])
}

/// An 8-byte SDO frame with command byte and multiplexer.
pub(crate) fn sdo_frame(id: u16, cmd: u8, index: u16, sub: u8, tail: [u8; 4]) -> CanFrame {
    let i = index.to_le_bytes();
    frame(
        id,
        &[cmd, i[0], i[1], sub, tail[0], tail[1], tail[2], tail[3]],
    )
}

/// An abort transfer frame (either direction).
pub(crate) fn abort_frame(id: u16, index: u16, sub: u8, abort: SdoAbort) -> CanFrame {
    sdo_frame(id, 0x80, index, sub, abort.code().to_le_bytes())
}

/// A segment frame: toggle, up to 7 data bytes, last flag.
pub(crate) fn segment_frame(id: u16, base: u8, toggle: bool, data: &[u8], last: bool) -> CanFrame {
    let n = data.len().min(7);
    let mut d = [0u8; 8];
    // (7 - n) bytes carry no data; n <= 7 so this fits 3 bits.
    d[0] = base | if toggle { TOGGLE } else { 0 } | (((7 - n) as u8) << 1) | u8::from(last);
    d[1..1 + n].copy_from_slice(&data[..n]);
    frame(id, &d)
}

/// The payload of an 8-byte SDO frame, or `None` for anything else.
pub(crate) fn payload8(f: &CanFrame) -> Option<&[u8; 8]> {
    f.data().try_into().ok()
}

#[cfg(test)]
mod tests;
