//! A minimal ASAM MDF 4.10 writer: one data group of float64 signals (a time master channel and
//! units), and one CAN bus-logging group (`CAN_DataFrame` with `BusChannel`, `ID`, `IDE`,
//! `DLC`, `DataLength`, `Dir`, `DataBytes`), streamed.
//!
//! Layout, chosen for streaming: the ID and HD blocks first, then the records as DT blocks of
//! either group as they fill, and at [`Mf4Writer::finish`] the DL lists, the DG/CG/CN/TX/SI
//! blocks and the HD's link to the first DG (patched in place). So nothing is held in memory
//! beyond one DT block per group, and a file that was never finished has no data groups
//! (readers see it as empty; the MCAP and frame logs are the crash-safe records).

use std::io::{self, Seek, SeekFrom, Write};

/// Bytes of data per DT block (rounded down to whole records).
const DT_TARGET: usize = 1 << 18;
/// `DataBytes` width: room for a CAN FD payload; `DataLength` says how many are used.
pub const CAN_DATA_BYTES: usize = 64;
// The CAN record: t f64, BusChannel u8, ID u32, IDE u8, DLC u8, DataLength u8, Dir u8, DataBytes.
const CAN_RECORD: usize = 8 + 1 + 4 + 1 + 1 + 1 + 1 + CAN_DATA_BYTES;

/// One float64 signal of the signal group.
#[derive(Debug, Clone)]
pub struct Mf4Signal {
    /// Channel name (e.g. `x.theta`).
    pub name: String,
    /// Physical unit (empty: none).
    pub unit: String,
}

/// One data group being streamed: its records' DT blocks so far.
#[derive(Debug, Default)]
struct Group {
    record_size: usize,
    buf: Vec<u8>,
    /// (file offset, data bytes) of every DT block written.
    blocks: Vec<(u64, u64)>,
    records: u64,
}

impl Group {
    fn new(record_size: usize) -> Self {
        Self {
            record_size,
            buf: Vec::with_capacity(DT_TARGET + record_size),
            ..Self::default()
        }
    }
    fn block_bytes(&self) -> usize {
        (DT_TARGET / self.record_size).max(1) * self.record_size
    }
}

/// Streams an MF4 file to `W`.
#[derive(Debug)]
pub struct Mf4Writer<W: Write + Seek> {
    out: W,
    pos: u64,
    signals: Vec<Mf4Signal>,
    /// Index of the time master among `signals` (its values are the master channel `t`).
    time_index: Option<usize>,
    sig: Group,
    can: Group,
    comment: String,
    start_ns: u64,
}

/// Block header: id, reserved, length, link count.
fn header(out: &mut Vec<u8>, id: &[u8; 4], len: u64, links: u64) {
    out.extend_from_slice(b"##");
    out.extend_from_slice(&id[2..]);
    out.extend_from_slice(&[0; 4]);
    out.extend_from_slice(&len.to_le_bytes());
    out.extend_from_slice(&links.to_le_bytes());
}

fn pad8(n: u64) -> u64 {
    (n + 7) & !7
}

impl<W: Write + Seek> Mf4Writer<W> {
    /// Starts a file: `signals` as float64 channels of one group, with `time_index` naming the
    /// signal (seconds) used as the master channel `t`; `start_ns` the start time (ns since
    /// the Unix epoch, UTC); `comment` the file's comment (run metadata as text).
    pub fn new(
        mut out: W,
        signals: Vec<Mf4Signal>,
        time_index: Option<usize>,
        start_ns: u64,
        comment: String,
    ) -> io::Result<Self> {
        let mut b = Vec::with_capacity(168);
        // ID block (64 bytes). "UnFinMF " until finish() rewrites it.
        b.extend_from_slice(b"UnFinMF ");
        b.extend_from_slice(b"4.10    ");
        b.extend_from_slice(b"rig-rec ");
        b.extend_from_slice(&[0; 4]);
        b.extend_from_slice(&410u16.to_le_bytes());
        b.extend_from_slice(&[0; 30]);
        // Unfinalized: cycle counters and the last DT block's length (bits 0 and 2).
        b.extend_from_slice(&0x0005u16.to_le_bytes());
        b.extend_from_slice(&0u16.to_le_bytes());
        debug_assert_eq!(b.len(), 64);
        Self::hd_block(&mut b, 0, 0, start_ns);
        out.write_all(&b)?;
        let n_sig = signals.len();
        Ok(Self {
            out,
            pos: b.len() as u64,
            signals,
            time_index,
            sig: Group::new(8 + 8 * n_sig),
            can: Group::new(CAN_RECORD),
            comment,
            start_ns,
        })
    }

    fn hd_block(b: &mut Vec<u8>, dg_first: u64, fh_first: u64, start_ns: u64) {
        header(b, b"##HD", 24 + 6 * 8 + 32, 6);
        for l in [dg_first, fh_first, 0, 0, 0, 0] {
            b.extend_from_slice(&l.to_le_bytes());
        }
        b.extend_from_slice(&start_ns.to_le_bytes());
        b.extend_from_slice(&0i16.to_le_bytes()); // tz offset (min)
        b.extend_from_slice(&0i16.to_le_bytes()); // dst offset (min)
        b.push(0); // time flags: UTC
        b.push(0); // time class
        b.push(0); // flags
        b.push(0);
        b.extend_from_slice(&0f64.to_le_bytes());
        b.extend_from_slice(&0f64.to_le_bytes());
    }

    /// One row of the signals, in the order given at [`Mf4Writer::new`] (extra values are
    /// ignored, missing ones written as NaN).
    pub fn signals(&mut self, values: &[f64]) -> io::Result<()> {
        let t = self
            .time_index
            .and_then(|i| values.get(i).copied())
            .unwrap_or(self.sig.records as f64);
        self.sig.buf.extend_from_slice(&t.to_le_bytes());
        for i in 0..self.signals.len() {
            let v = values.get(i).copied().unwrap_or(f64::NAN);
            self.sig.buf.extend_from_slice(&v.to_le_bytes());
        }
        self.sig.records += 1;
        if self.sig.buf.len() >= self.sig.block_bytes() {
            Self::flush_group(&mut self.out, &mut self.pos, &mut self.sig)?;
        }
        Ok(())
    }

    /// One CAN frame at `t_s` (the same time base as the signals' master), `tx` its direction
    /// as this process saw it.
    pub fn frame(&mut self, t_s: f64, frame: &rig_can::CanFrame, tx: bool) -> io::Result<()> {
        let b = &mut self.can.buf;
        b.extend_from_slice(&t_s.to_le_bytes());
        b.push(1); // BusChannel
        b.extend_from_slice(&frame.id().to_le_bytes());
        b.push(u8::from(frame.is_extended()));
        b.push(len_to_dlc(frame.len()));
        b.push(frame.len() as u8);
        b.push(u8::from(tx));
        let mut data = [0u8; CAN_DATA_BYTES];
        let n = frame.len().min(CAN_DATA_BYTES);
        data[..n].copy_from_slice(&frame.data()[..n]);
        b.extend_from_slice(&data);
        self.can.records += 1;
        if self.can.buf.len() >= self.can.block_bytes() {
            Self::flush_group(&mut self.out, &mut self.pos, &mut self.can)?;
        }
        Ok(())
    }

    /// Flushes the file's buffer (whole DT blocks only are in the file).
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    fn flush_group(out: &mut W, pos: &mut u64, g: &mut Group) -> io::Result<()> {
        if g.buf.is_empty() {
            return Ok(());
        }
        let len = 24 + g.buf.len() as u64;
        let mut h = Vec::with_capacity(24);
        header(&mut h, b"##DT", len, 0);
        out.write_all(&h)?;
        out.write_all(&g.buf)?;
        let padded = pad8(len);
        out.write_all(&[0u8; 8][..(padded - len) as usize])?;
        g.blocks.push((*pos, g.buf.len() as u64));
        *pos += padded;
        g.buf.clear();
        Ok(())
    }

    /// Writes the remaining records and the metadata blocks, finalizes the ID block and
    /// returns the output.
    pub fn finish(mut self) -> io::Result<W> {
        Self::flush_group(&mut self.out, &mut self.pos, &mut self.sig)?;
        Self::flush_group(&mut self.out, &mut self.pos, &mut self.can)?;
        let mut m = Meta {
            buf: Vec::new(),
            base: self.pos,
        };
        // File history (mandatory) with the writer's name.
        let fh_comment = m.md(&format!(
            "<FHcomment><TX>created</TX><tool_id>rig-record</tool_id><tool_vendor>hil-rig</tool_vendor><tool_version>{}</tool_version></FHcomment>",
            env!("CARGO_PKG_VERSION")
        ));
        let fh = m.at();
        header(&mut m.buf, b"##FH", 24 + 16 + 16, 2);
        m.link(0);
        m.link(fh_comment);
        m.buf.extend_from_slice(&self.start_ns.to_le_bytes());
        m.buf.extend_from_slice(&[0; 8]);
        let hd_comment = m.md(&format!(
            "<HDcomment><TX>{}</TX></HDcomment>",
            xml_escape(&self.comment)
        ));

        // The CAN group first so that the signal group's DG is the HD's first.
        let can_data = m.data_list(&self.can.blocks);
        let can_cg = {
            let t = m.channel(&ChannelSpec::master());
            let bytes = m.tx("CAN_DataFrame.DataBytes");
            let fields: [(&str, u32, u32, u8); 6] = [
                ("CAN_DataFrame.BusChannel", 8, 8, 0),
                ("CAN_DataFrame.ID", 9, 32, 0),
                ("CAN_DataFrame.IDE", 13, 8, 0),
                ("CAN_DataFrame.DLC", 14, 8, 0),
                ("CAN_DataFrame.DataLength", 15, 8, 0),
                ("CAN_DataFrame.Dir", 16, 8, 0),
            ];
            // Children in a chain; DataBytes last.
            let data_bytes = m.channel(&ChannelSpec {
                name_tx: bytes,
                next: 0,
                byte_offset: 17,
                bit_count: (CAN_DATA_BYTES * 8) as u32,
                data_type: 10,
                ..ChannelSpec::default()
            });
            let mut next = data_bytes;
            for (name, off, bits, dt) in fields.iter().rev() {
                let tx = m.tx(name);
                next = m.channel(&ChannelSpec {
                    name_tx: tx,
                    next,
                    byte_offset: *off,
                    bit_count: *bits,
                    data_type: *dt,
                    ..ChannelSpec::default()
                });
            }
            let parent_name = m.tx("CAN_DataFrame");
            let parent = m.channel(&ChannelSpec {
                name_tx: parent_name,
                next: 0,
                composition: next,
                byte_offset: 8,
                bit_count: ((CAN_RECORD - 8) * 8) as u32,
                data_type: 10,
                // Bus event channel (cn_flags bit 10).
                flags: 1 << 10,
                ..ChannelSpec::default()
            });
            m.patch_next(t, parent);
            let acq = m.tx("CAN1");
            let si = m.source_can();
            m.channel_group(
                t,
                acq,
                si,
                self.can.records,
                CAN_RECORD as u32,
                // Bus event + plain bus event; path separator '.'.
                0x0006,
            )
        };
        let can_dg = m.data_group(0, can_cg, can_data);

        let sig_data = m.data_list(&self.sig.blocks);
        let mut next = 0u64;
        for (i, s) in self.signals.iter().enumerate().rev() {
            let name = m.tx(&s.name);
            let unit = if s.unit.is_empty() { 0 } else { m.tx(&s.unit) };
            next = m.channel(&ChannelSpec {
                name_tx: name,
                unit_tx: unit,
                next,
                byte_offset: 8 + 8 * i as u32,
                bit_count: 64,
                data_type: 4,
                ..ChannelSpec::default()
            });
        }
        let t = m.channel(&ChannelSpec::master());
        m.patch_next(t, next);
        let acq = m.tx("signals");
        let sig_cg = m.channel_group(t, acq, 0, self.sig.records, self.sig.record_size as u32, 0);
        let sig_dg = m.data_group(can_dg, sig_cg, sig_data);

        self.out.write_all(&m.buf)?;
        // Finalize: the HD's links, then the ID.
        let mut hd = Vec::with_capacity(104);
        Self::hd_block(&mut hd, sig_dg, fh, self.start_ns);
        // The HD comment is its sixth link.
        hd[24 + 5 * 8..24 + 6 * 8].copy_from_slice(&hd_comment.to_le_bytes());
        self.out.seek(SeekFrom::Start(64))?;
        self.out.write_all(&hd)?;
        self.out.seek(SeekFrom::Start(0))?;
        self.out.write_all(b"MDF     ")?;
        self.out.seek(SeekFrom::Start(60))?;
        self.out.write_all(&[0; 4])?;
        self.out.seek(SeekFrom::End(0))?;
        self.out.flush()?;
        Ok(self.out)
    }
}

/// A channel block's fields that vary here.
#[derive(Debug, Default)]
struct ChannelSpec {
    name_tx: u64,
    unit_tx: u64,
    next: u64,
    composition: u64,
    cn_type: u8,
    sync_type: u8,
    data_type: u8,
    byte_offset: u32,
    bit_count: u32,
    flags: u32,
}

impl ChannelSpec {
    // The time master `t` (s); its name and unit are set in `Meta::channel`.
    fn master() -> Self {
        Self {
            cn_type: 2,
            sync_type: 1,
            data_type: 4,
            byte_offset: 0,
            bit_count: 64,
            ..Self::default()
        }
    }
}

/// Metadata blocks built in memory at their final file offsets (`base` + position).
struct Meta {
    buf: Vec<u8>,
    base: u64,
}

impl Meta {
    fn at(&self) -> u64 {
        self.base + self.buf.len() as u64
    }
    fn link(&mut self, l: u64) {
        self.buf.extend_from_slice(&l.to_le_bytes());
    }
    fn align(&mut self) {
        while self.buf.len() & 7 != 0 {
            self.buf.push(0);
        }
    }
    fn text_block(&mut self, id: &[u8; 4], text: &str) -> u64 {
        self.align();
        let at = self.at();
        let n = pad8(text.len() as u64 + 1);
        header(&mut self.buf, id, 24 + n, 0);
        self.buf.extend_from_slice(text.as_bytes());
        for _ in text.len() as u64..n {
            self.buf.push(0);
        }
        at
    }
    fn tx(&mut self, text: &str) -> u64 {
        self.text_block(b"##TX", text)
    }
    fn md(&mut self, xml: &str) -> u64 {
        self.text_block(b"##MD", xml)
    }
    /// The DT block itself, or a DL over several; 0 without data.
    fn data_list(&mut self, blocks: &[(u64, u64)]) -> u64 {
        match blocks {
            [] => 0,
            [(at, _)] => *at,
            _ => {
                self.align();
                let at = self.at();
                let n = blocks.len() as u64;
                header(&mut self.buf, b"##DL", 24 + 8 * (n + 1) + 8 + 8 * n, n + 1);
                self.link(0);
                for (b, _) in blocks {
                    self.link(*b);
                }
                self.buf.push(0); // flags: offsets listed
                self.buf.extend_from_slice(&[0; 3]);
                self.buf.extend_from_slice(&(n as u32).to_le_bytes());
                let mut off = 0u64;
                for (_, len) in blocks {
                    self.link(off);
                    off += len;
                }
                at
            }
        }
    }
    fn channel(&mut self, c: &ChannelSpec) -> u64 {
        let (name, unit) = if c.cn_type == 2 {
            (self.tx("t"), self.tx("s"))
        } else {
            (c.name_tx, c.unit_tx)
        };
        self.align();
        let at = self.at();
        header(&mut self.buf, b"##CN", 24 + 8 * 8 + 72, 8);
        for l in [c.next, c.composition, name, 0, 0, 0, unit, 0] {
            self.link(l);
        }
        self.buf.push(c.cn_type);
        self.buf.push(c.sync_type);
        self.buf.push(c.data_type);
        self.buf.push(0); // bit offset
        self.buf.extend_from_slice(&c.byte_offset.to_le_bytes());
        self.buf.extend_from_slice(&c.bit_count.to_le_bytes());
        self.buf.extend_from_slice(&c.flags.to_le_bytes());
        self.buf.extend_from_slice(&0u32.to_le_bytes()); // invalidation bit
        self.buf.push(0); // precision
        self.buf.push(0);
        self.buf.extend_from_slice(&0u16.to_le_bytes()); // attachments
        for _ in 0..6 {
            self.buf.extend_from_slice(&0f64.to_le_bytes());
        }
        at
    }
    /// Sets the `cn_cn_next` link of the channel at `cn`.
    fn patch_next(&mut self, cn: u64, next: u64) {
        let i = (cn - self.base) as usize + 24;
        self.buf[i..i + 8].copy_from_slice(&next.to_le_bytes());
    }
    fn source_can(&mut self) -> u64 {
        let name = self.tx("rig CAN bus");
        self.align();
        let at = self.at();
        header(&mut self.buf, b"##SI", 24 + 24 + 8, 3);
        for l in [name, name, 0] {
            self.link(l);
        }
        self.buf.push(2); // type: bus
        self.buf.push(2); // bus type: CAN
        self.buf.push(1); // flags: simulated
        self.buf.extend_from_slice(&[0; 5]);
        at
    }
    fn channel_group(
        &mut self,
        cn_first: u64,
        acq_name: u64,
        source: u64,
        records: u64,
        record_size: u32,
        flags: u16,
    ) -> u64 {
        self.align();
        let at = self.at();
        header(&mut self.buf, b"##CG", 24 + 6 * 8 + 32, 6);
        for l in [0, cn_first, acq_name, source, 0, 0] {
            self.link(l);
        }
        self.buf.extend_from_slice(&0u64.to_le_bytes()); // record id
        self.buf.extend_from_slice(&records.to_le_bytes());
        self.buf.extend_from_slice(&flags.to_le_bytes());
        self.buf.extend_from_slice(&u16::from(b'.').to_le_bytes());
        self.buf.extend_from_slice(&[0; 4]);
        self.buf.extend_from_slice(&record_size.to_le_bytes());
        self.buf.extend_from_slice(&0u32.to_le_bytes()); // invalidation bytes
        at
    }
    fn data_group(&mut self, next: u64, cg: u64, data: u64) -> u64 {
        self.align();
        let at = self.at();
        header(&mut self.buf, b"##DG", 24 + 4 * 8 + 8, 4);
        for l in [next, cg, data, 0] {
            self.link(l);
        }
        self.buf.push(0); // record id size
        self.buf.extend_from_slice(&[0; 7]);
        at
    }
}

/// The DLC code of a payload length (CAN FD lengths above 8 map to 9..15).
pub fn len_to_dlc(len: usize) -> u8 {
    match len {
        0..=8 => len as u8,
        9..=12 => 9,
        13..=16 => 10,
        17..=20 => 11,
        21..=24 => 12,
        25..=32 => 13,
        33..=48 => 14,
        _ => 15,
    }
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn blocks(bytes: &[u8]) -> Vec<(u64, [u8; 4], u64)> {
        // Walks the link graph from the HD: every linked block's id and length.
        let mut seen = Vec::new();
        let mut todo = vec![64u64];
        while let Some(at) = todo.pop() {
            if at == 0 || seen.iter().any(|(a, _, _)| *a == at) {
                continue;
            }
            let a = at as usize;
            let id: [u8; 4] = bytes[a..a + 4].try_into().unwrap();
            let len = u64::from_le_bytes(bytes[a + 8..a + 16].try_into().unwrap());
            let links = u64::from_le_bytes(bytes[a + 16..a + 24].try_into().unwrap());
            assert_eq!(at % 8, 0, "block at {at} not 8-aligned");
            assert!(a as u64 + len <= bytes.len() as u64);
            // DL's offsets follow its links; only links are followed.
            for k in 0..links as usize {
                let o = a + 24 + 8 * k;
                todo.push(u64::from_le_bytes(bytes[o..o + 8].try_into().unwrap()));
            }
            seen.push((at, id, len));
        }
        seen
    }

    #[test]
    fn a_finished_file_links_every_block_and_counts_records() {
        let sigs = vec![
            Mf4Signal {
                name: "t_s".into(),
                unit: "s".into(),
            },
            Mf4Signal {
                name: "x.theta".into(),
                unit: "rad".into(),
            },
        ];
        let mut w =
            Mf4Writer::new(Cursor::new(Vec::new()), sigs, Some(0), 0, "run".into()).unwrap();
        // Enough rows for several DT blocks (and a DL).
        let rows = 3 * DT_TARGET / 24 + 7;
        for k in 0..rows {
            w.signals(&[k as f64 * 1e-3, k as f64]).unwrap();
        }
        let f = rig_can::CanFrame::new(0x181, &[1, 2, 3]).unwrap();
        w.frame(0.5, &f, false).unwrap();
        let bytes = w.finish().unwrap().into_inner();
        assert_eq!(&bytes[..8], b"MDF     ");
        let b = blocks(&bytes);
        let count = |id: &[u8; 4]| b.iter().filter(|(_, i, _)| i == id).count();
        assert_eq!(count(b"##DG"), 2);
        assert_eq!(count(b"##CG"), 2);
        assert_eq!(count(b"##DL"), 1);
        assert_eq!(count(b"##DT"), 5, "4 signal blocks + 1 CAN block");
        // 3 signal channels (t, t_s, x.theta); CAN: t, CAN_DataFrame and its 7 fields.
        assert_eq!(count(b"##CN"), 3 + 9);
        // The signal CG's cycle count.
        let (cg, _, _) = b
            .iter()
            .find(|(at, id, _)| {
                id == b"##CG" && {
                    let a = *at as usize + 24 + 6 * 8 + 8;
                    u64::from_le_bytes(bytes[a..a + 8].try_into().unwrap()) == rows as u64
                }
            })
            .copied()
            .expect("a CG with every row");
        assert!(cg > 0);
    }

    #[test]
    fn dlc_codes_of_fd_lengths() {
        assert_eq!(len_to_dlc(8), 8);
        assert_eq!(len_to_dlc(12), 9);
        assert_eq!(len_to_dlc(64), 15);
    }
}
