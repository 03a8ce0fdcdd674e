//! DCF / concise DCF (`--dcf NODE=FILE`): the values a node gets at bring-up, written by SDO
//! in the CiA 301 order and read back (docs/canopen.md, "target-rt and vendor drives").
//!
//! The text DCF is read with rig-canopen's EDS / DCF reader ([`rig_canopen::eds_read`]): only
//! sub-indices with a `ParameterValue` count. Read-only and constant entries are not written;
//! 0x1018 sub 1..4 among them is the identity the node must report (CiA 302-style). Parsing
//! allocates (at start); the plan is plain data the bring-up walks without allocating.

use rig_canopen::eds_read::EdsFile;
use rig_canopen::od::Access;

/// Most values one node's DCF may write (each is a write and a read-back step).
pub const MAX_DCF_WRITES: usize = 48;

/// One value to write (expedited SDO: 1..=4 bytes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DcfWrite {
    /// Object index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// The value (little-endian, `len` bytes).
    pub value: u32,
    /// Bytes (1..=4).
    pub len: u8,
    /// Read back after the writes (false for write-only objects and for the disabling
    /// write of a PDO's COB-ID, which the enabling write follows).
    pub verify: bool,
}

/// One node's DCF as bring-up applies it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeDcf {
    /// The node id it is for.
    pub node: u8,
    /// The writes, in the order they go out ([`plan`]).
    pub writes: Vec<DcfWrite>,
    /// 0x1018 sub 1..4 the file states (`ParameterValue` of the identity object).
    pub identity: [Option<u32>; 4],
}

/// Why a DCF cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DcfError {
    /// The text DCF does not parse (rig-canopen's error names the line and key).
    #[error("{0}")]
    Read(#[from] rig_canopen::eds_read::EdsReadError),
    /// A concise DCF that ends inside an entry or whose sizes do not add up.
    #[error("concise DCF: {0}")]
    Concise(&'static str),
    /// A value target-rt cannot write at bring-up (longer than 4 bytes, or not a fixed-size
    /// type): bring-up uses expedited SDO.
    #[error("0x{index:04X}:{sub:02X}: {what}")]
    Unsupported {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// What is wrong.
        what: &'static str,
    },
    /// More values than [`MAX_DCF_WRITES`].
    #[error("{0} values to write; at most {MAX_DCF_WRITES} per node")]
    TooMany(usize),
}

/// A text DCF (CiA 306) for `node` (`$NODEID` resolves to it).
pub fn parse_text(bytes: &[u8], node: u8) -> Result<NodeDcf, DcfError> {
    let f = EdsFile::parse(bytes)?;
    let mut identity = [None; 4];
    let mut raw = Vec::new();
    for o in &f.objects {
        for s in o.subs.iter().filter(|s| s.parameter_value) {
            let (index, sub) = (o.index, s.sub);
            let text = s.default.as_deref().unwrap_or("").trim();
            if text.is_empty() {
                continue;
            }
            let value = f
                .default_value(index, sub, node)
                .ok_or(DcfError::Unsupported {
                    index,
                    sub,
                    what:
                        "not a fixed-size value (strings and domains are not written at bring-up)",
                })?;
            let (b, n) = value.to_le();
            if index == rig_canopen::objects::IDENTITY && (1..=4).contains(&sub) {
                identity[usize::from(sub - 1)] = Some(u32::from_le_bytes([b[0], b[1], b[2], b[3]]));
                continue;
            }
            if matches!(s.access, Access::Ro | Access::Const)
                || sub == 0 && o.subs.len() > 1 && !is_pdo_mapping(index)
            {
                // Not writable (or an array's highest sub-index): part of the file, not of the
                // commissioning.
                continue;
            }
            if n > 4 {
                return Err(DcfError::Unsupported {
                    index,
                    sub,
                    what: "longer than 4 bytes (bring-up writes expedited SDO only)",
                });
            }
            let mut v = [0u8; 4];
            v[..n].copy_from_slice(&b[..n]);
            raw.push(DcfWrite {
                index,
                sub,
                value: u32::from_le_bytes(v),
                len: n as u8,
                verify: s.access != Access::Wo,
            });
        }
    }
    Ok(NodeDcf {
        node,
        writes: plan(raw)?,
        identity,
    })
}

/// A concise DCF (CiA 302-3: u32 number of entries, then per entry u16 index, u8 sub, u32
/// size, the data; little-endian) for `node`, written in the [`plan`] order, then read back.
pub fn parse_concise(bytes: &[u8], node: u8) -> Result<NodeDcf, DcfError> {
    let take = |at: usize, n: usize| bytes.get(at..at + n).ok_or(DcfError::Concise("truncated"));
    let count = u32::from_le_bytes(
        take(0, 4)?
            .try_into()
            .map_err(|_| DcfError::Concise("truncated"))?,
    ) as usize;
    let mut at = 4;
    let mut raw = Vec::new();
    for _ in 0..count {
        let h = take(at, 7)?;
        let index = u16::from_le_bytes([h[0], h[1]]);
        let sub = h[2];
        let size = u32::from_le_bytes([h[3], h[4], h[5], h[6]]) as usize;
        at += 7;
        if size == 0 || size > 4 {
            return Err(DcfError::Unsupported {
                index,
                sub,
                what: "size 0 or longer than 4 bytes (bring-up writes expedited SDO only)",
            });
        }
        let d = take(at, size)?;
        at += size;
        let mut v = [0u8; 4];
        v[..size].copy_from_slice(d);
        raw.push(DcfWrite {
            index,
            sub,
            value: u32::from_le_bytes(v),
            len: size as u8,
            verify: true,
        });
        if raw.len() > MAX_DCF_WRITES * 2 {
            return Err(DcfError::TooMany(raw.len()));
        }
    }
    if at != bytes.len() {
        return Err(DcfError::Concise("bytes after the last entry"));
    }
    Ok(NodeDcf {
        node,
        writes: plan(raw)?,
        identity: [None; 4],
    })
}

fn is_pdo_comm(index: u16) -> bool {
    (0x1400..=0x15FF).contains(&index) || (0x1800..=0x19FF).contains(&index)
}

fn is_pdo_mapping(index: u16) -> bool {
    (0x1600..=0x17FF).contains(&index) || (0x1A00..=0x1BFF).contains(&index)
}

/// The order of the writes (CiA 301's PDO rules: a PDO is changed while invalid, a mapping
/// while its sub 0 is 0):
/// 1. every PDO COB-ID (0x1400.. / 0x1800.. sub 1) in the file with bit 31 set (invalid);
/// 2. every mapping in the file: sub 0 = 0, the entries, sub 0 = the file's count;
/// 3. the PDO communication parameters other than sub 1 (type, inhibit, event timer);
/// 4. the COB-IDs as the file gives them (valid or not);
/// 5. every other object in index order.
///
/// Each write but the disabling ones is read back after all writes.
pub fn plan(raw: Vec<DcfWrite>) -> Result<Vec<DcfWrite>, DcfError> {
    let mut out = Vec::new();
    for w in raw.iter().filter(|w| is_pdo_comm(w.index) && w.sub == 1) {
        out.push(DcfWrite {
            value: w.value | 0x8000_0000,
            len: 4,
            verify: false,
            ..*w
        });
    }
    let mut maps: Vec<u16> = raw
        .iter()
        .filter(|w| is_pdo_mapping(w.index))
        .map(|w| w.index)
        .collect();
    maps.dedup();
    for m in maps {
        let count = raw.iter().find(|w| w.index == m && w.sub == 0);
        out.push(DcfWrite {
            index: m,
            sub: 0,
            value: 0,
            len: 1,
            verify: false,
        });
        let entries = raw.iter().filter(|w| w.index == m && w.sub > 0);
        let n = entries.clone().count();
        out.extend(entries.copied());
        // Without a count in the file, the entries it gives are the mapping.
        out.push(count.copied().unwrap_or(DcfWrite {
            index: m,
            sub: 0,
            value: n as u32,
            len: 1,
            verify: true,
        }));
    }
    out.extend(
        raw.iter()
            .filter(|w| is_pdo_comm(w.index) && w.sub != 1)
            .copied(),
    );
    out.extend(
        raw.iter()
            .filter(|w| is_pdo_comm(w.index) && w.sub == 1)
            .copied(),
    );
    let start = out.len();
    out.extend(
        raw.iter()
            .filter(|w| !is_pdo_comm(w.index) && !is_pdo_mapping(w.index))
            .copied(),
    );
    out[start..].sort_by_key(|w| (w.index, w.sub));
    if out.len() > MAX_DCF_WRITES {
        return Err(DcfError::TooMany(out.len()));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const DCF: &str = "[DeviceComissioning]\nNodeID=5\n[1018]\nParameterName=Identity\nObjectType=0x9\nSubNumber=3\n[1018sub0]\nParameterName=n\nObjectType=0x7\nDataType=0x0005\nAccessType=ro\nDefaultValue=2\n[1018sub1]\nParameterName=Vendor\nObjectType=0x7\nDataType=0x0007\nAccessType=ro\nDefaultValue=0\nParameterValue=0x000000FB\n[1018sub2]\nParameterName=Product\nObjectType=0x7\nDataType=0x0007\nAccessType=ro\nDefaultValue=0\n[1800]\nParameterName=TPDO1\nObjectType=0x9\nSubNumber=3\n[1800sub0]\nParameterName=n\nObjectType=0x7\nDataType=0x0005\nAccessType=ro\nDefaultValue=2\n[1800sub1]\nParameterName=COB\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\nParameterValue=$NODEID+0x180\n[1800sub2]\nParameterName=type\nObjectType=0x7\nDataType=0x0005\nAccessType=rw\nParameterValue=1\n[1A00]\nParameterName=map\nObjectType=0x9\nSubNumber=2\n[1A00sub0]\nParameterName=n\nObjectType=0x7\nDataType=0x0005\nAccessType=rw\nParameterValue=1\n[1A00sub1]\nParameterName=e1\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\nParameterValue=0x60410010\n[6081]\nParameterName=Profile velocity\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\nDefaultValue=0\nParameterValue=1000\n[6083]\nParameterName=acc\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\nDefaultValue=7\n[607C]\nParameterName=Home offset\nObjectType=0x7\nDataType=0x0004\nAccessType=rw\nParameterValue=-5\n";

    #[test]
    fn a_text_dcf_is_planned_in_the_cia301_order() {
        let d = parse_text(DCF.as_bytes(), 5).unwrap();
        assert_eq!(d.identity, [Some(0xFB), None, None, None]);
        let w: Vec<(u16, u8, u32, bool)> = d
            .writes
            .iter()
            .map(|w| (w.index, w.sub, w.value, w.verify))
            .collect();
        assert_eq!(
            w,
            vec![
                (0x1800, 1, 0x8000_0185, false),
                (0x1A00, 0, 0, false),
                (0x1A00, 1, 0x6041_0010, true),
                (0x1A00, 0, 1, true),
                (0x1800, 2, 1, true),
                (0x1800, 1, 0x185, true),
                (0x607C, 0, (-5i32) as u32, true),
                (0x6081, 0, 1000, true),
            ]
        );
        // 0x6083 has only a DefaultValue: not part of the commissioning.
        assert!(d.writes.iter().all(|w| w.index != 0x6083));
    }

    #[test]
    fn a_concise_dcf_reads_and_refuses_what_it_cannot_write() {
        let mut b = 2u32.to_le_bytes().to_vec();
        b.extend([0x81, 0x60, 0, 4, 0, 0, 0, 0xE8, 0x03, 0, 0]);
        b.extend([0x7C, 0x60, 0, 2, 0, 0, 0, 0xFB, 0xFF]);
        let d = parse_concise(&b, 3).unwrap();
        assert_eq!(d.writes.len(), 2);
        assert_eq!((d.writes[0].index, d.writes[0].value), (0x607C, 0xFFFB));
        assert_eq!((d.writes[1].index, d.writes[1].value), (0x6081, 1000));
        assert!(parse_concise(&b[..b.len() - 1], 3).is_err());
        let mut long = 1u32.to_le_bytes().to_vec();
        long.extend([0x08, 0x10, 0, 8, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8]);
        assert!(matches!(
            parse_concise(&long, 3),
            Err(DcfError::Unsupported { index: 0x1008, .. })
        ));
        for junk in [&[][..], &[1, 0, 0][..], &[0xFF, 0xFF, 0xFF, 0xFF][..]] {
            assert!(parse_concise(junk, 3).is_err());
        }
    }
}
