//! The standard communication objects every node has (CiA 301 0x1000..0x1029).

use crate::od::{Access, DataType, Entry, ObjectDictionary, ObjectKind, Value};
use crate::CanOpenError;

/// Device type.
pub const DEVICE_TYPE: u16 = 0x1000;
/// Error register.
pub const ERROR_REGISTER: u16 = 0x1001;
/// Pre-defined error field (EMCY history, newest at sub 1).
pub const ERROR_FIELD: u16 = 0x1003;
/// Depth of the pre-defined error field 0x1003.
pub const ERROR_FIELD_DEPTH: u8 = 8;
/// COB-ID SYNC.
pub const COB_ID_SYNC: u16 = 0x1005;
/// Communication cycle period (us; SYNC supervision, 0 = off).
pub const COMMUNICATION_CYCLE_PERIOD: u16 = 0x1006;
/// Consumer heartbeat time (ARRAY of UNSIGNED32: bits 16..23 node id, 0..15 time in ms).
pub const CONSUMER_HEARTBEAT: u16 = 0x1016;
/// Synchronous counter overflow value (UNSIGNED8): 0 = SYNC without a counter, 2..=240 = the
/// counter's highest value.
pub const SYNC_COUNTER_OVERFLOW: u16 = 0x1019;
/// Manufacturer object: SYNC timeout, UNSIGNED32 us; 0 = 1.5 x 0x1006 (as CANopenNode). A
/// master on a host with wake latencies above half a period sets a longer one here instead of
/// misstating its period in 0x1006.
pub const SYNC_TIMEOUT: u16 = 0x2120;
/// Number of consumer heartbeat entries in 0x1016.
pub const CONSUMER_HEARTBEAT_ENTRIES: u8 = 4;
/// Error behaviour (ARRAY of UNSIGNED8; sub 1 = communication error reaction).
pub const ERROR_BEHAVIOUR: u16 = 0x1029;
/// COB-ID EMCY (UNSIGNED32: bit 31 = 1 EMCY not sent, bits 0..10 the CAN id).
pub const COB_ID_EMCY: u16 = 0x1014;
/// Bit 31 of 0x1014: the EMCY is not valid (not sent).
pub const EMCY_INVALID: u32 = 0x8000_0000;
/// Manufacturer device name.
pub const DEVICE_NAME: u16 = 0x1008;
/// Manufacturer hardware version.
pub const HARDWARE_VERSION: u16 = 0x1009;
/// Manufacturer software version.
pub const SOFTWARE_VERSION: u16 = 0x100A;
/// Producer heartbeat time (ms).
pub const PRODUCER_HEARTBEAT: u16 = 0x1017;
/// Identity object.
pub const IDENTITY: u16 = 0x1018;

/// Inserts 0x1000 (device type), 0x1001 (error register, PDO-mappable), 0x1005 (COB-ID
/// SYNC, 0x80), 0x1008 (device name), 0x1009 / 0x100A (hardware / software version, empty
/// strings of capacity 32 for the application to set), 0x1017 (producer heartbeat time, rw),
/// 0x1018 (identity: vendor id, product code, revision, serial) and the supervision objects
/// of [`insert_supervision_objects`] (0x1003, 0x1006, 0x1016, 0x1029). Not RT-safe.
#[allow(clippy::too_many_arguments)]
pub fn insert_communication_objects(
    od: &mut ObjectDictionary,
    device_type: u32,
    vendor_id: u32,
    product_code: u32,
    revision: u32,
    serial: u32,
    device_name: &str,
    heartbeat_ms: u16,
) -> Result<(), CanOpenError> {
    od.insert(
        Entry::new(
            DEVICE_TYPE,
            0,
            DataType::U32,
            Access::Ro,
            Value::U32(device_type),
        )
        .name("Device type"),
    )?;
    od.insert(
        Entry::new(ERROR_REGISTER, 0, DataType::U8, Access::Ro, Value::U8(0))
            .name("Error register")
            .pdo_mappable(true),
    )?;
    od.insert(
        Entry::new(COB_ID_SYNC, 0, DataType::U32, Access::Rw, Value::U32(0x80)).name("COB-ID SYNC"),
    )?;
    od.insert(
        Entry::string(DEVICE_NAME, 0, Access::Const, device_name).name("Manufacturer device name"),
    )?;
    od.insert(
        Entry::string(HARDWARE_VERSION, 0, Access::Const, "").name("Manufacturer hardware version"),
    )?;
    od.insert(
        Entry::string(SOFTWARE_VERSION, 0, Access::Const, "").name("Manufacturer software version"),
    )?;
    od.insert(
        Entry::new(
            PRODUCER_HEARTBEAT,
            0,
            DataType::U16,
            Access::Rw,
            Value::U16(heartbeat_ms),
        )
        .name("Producer heartbeat time"),
    )?;
    insert_supervision_objects(od)?;
    let id = |sub, name: &str, v| {
        Entry::new(IDENTITY, sub, DataType::U32, Access::Ro, Value::U32(v)).name(name)
    };
    od.insert_record(
        IDENTITY,
        ObjectKind::Record,
        "Identity object",
        [
            Entry::new(IDENTITY, 0, DataType::U8, Access::Ro, Value::U8(4))
                .name("Highest sub-index supported"),
            id(1, "Vendor-ID", vendor_id),
            id(2, "Product code", product_code),
            id(3, "Revision number", revision),
            id(4, "Serial number", serial),
        ],
    )
}

/// Inserts 0x1014 COB-ID EMCY, rw, default 0x80 + `node` (CiA 301; written as `$NODEID+0x80`
/// in a node-relative EDS). Its write rules are in [`crate::rules`]. Not RT-safe.
pub fn insert_emcy_cob_id(
    od: &mut ObjectDictionary,
    node: crate::NodeId,
) -> Result<(), CanOpenError> {
    od.insert(
        Entry::new(
            COB_ID_EMCY,
            0,
            DataType::U32,
            Access::Rw,
            Value::U32(u32::from(crate::cob::emcy(node))),
        )
        .name("COB-ID EMCY"),
    )
}

/// Inserts the error history and supervision objects (not RT-safe):
///
/// - 0x1003 pre-defined error field: ARRAY, sub 0 = number of errors (rw: only 0 may be
///   written, which clears the field; anything else aborts 0x06090030), subs 1..=8 UNSIGNED32
///   ro, newest at sub 1;
/// - 0x1006 communication cycle period: UNSIGNED32 us, rw, default 0 (SYNC supervision off);
/// - 0x1019 synchronous counter overflow value: UNSIGNED8, rw, default 0; only 0 or 2..=240,
///   and only while 0x1006 is 0 (else abort 0x08000022), as CiA 301 rules; SYNC frames are
///   accepted with or without a counter either way;
/// - 0x2120 SYNC timeout (manufacturer): UNSIGNED32 us, rw, default 0 = 1.5 x 0x1006;
/// - 0x1016 consumer heartbeat time: ARRAY, sub 0 = 4, subs 1..=4 UNSIGNED32 rw, default 0
///   (bits 16..23 producer node id, bits 0..15 time in ms);
/// - 0x1029 error behaviour: ARRAY, sub 0 = 1, sub 1 UNSIGNED8 rw communication error
///   reaction, default 0 (0 = pre-operational if operational, 1 = no change, 2 = stopped).
///
/// The write rules are enforced on SDO downloads by [`crate::rules::check_sdo_write`].
pub fn insert_supervision_objects(od: &mut ObjectDictionary) -> Result<(), CanOpenError> {
    let mut history = vec![
        Entry::new(ERROR_FIELD, 0, DataType::U8, Access::Rw, Value::U8(0)).name("Number of errors"),
    ];
    for sub in 1..=ERROR_FIELD_DEPTH {
        history.push(
            Entry::new(ERROR_FIELD, sub, DataType::U32, Access::Ro, Value::U32(0))
                .name(format!("Standard error field {sub}")),
        );
    }
    od.insert_record(
        ERROR_FIELD,
        ObjectKind::Array,
        "Pre-defined error field",
        history,
    )?;
    od.insert(
        Entry::new(
            COMMUNICATION_CYCLE_PERIOD,
            0,
            DataType::U32,
            Access::Rw,
            Value::U32(0),
        )
        .name("Communication cycle period"),
    )?;
    od.insert(
        Entry::new(
            SYNC_COUNTER_OVERFLOW,
            0,
            DataType::U8,
            Access::Rw,
            Value::U8(0),
        )
        .name("Synchronous counter overflow value"),
    )?;
    od.insert(
        Entry::new(SYNC_TIMEOUT, 0, DataType::U32, Access::Rw, Value::U32(0))
            .name("SYNC timeout us"),
    )?;
    let mut consumers = vec![Entry::new(
        CONSUMER_HEARTBEAT,
        0,
        DataType::U8,
        Access::Ro,
        Value::U8(CONSUMER_HEARTBEAT_ENTRIES),
    )
    .name("Highest sub-index supported")];
    for sub in 1..=CONSUMER_HEARTBEAT_ENTRIES {
        consumers.push(
            Entry::new(
                CONSUMER_HEARTBEAT,
                sub,
                DataType::U32,
                Access::Rw,
                Value::U32(0),
            )
            .name(format!("Consumer heartbeat time {sub}")),
        );
    }
    od.insert_record(
        CONSUMER_HEARTBEAT,
        ObjectKind::Array,
        "Consumer heartbeat time",
        consumers,
    )?;
    od.insert_record(
        ERROR_BEHAVIOUR,
        ObjectKind::Array,
        "Error behaviour",
        [
            Entry::new(ERROR_BEHAVIOUR, 0, DataType::U8, Access::Ro, Value::U8(1))
                .name("Highest sub-index supported"),
            Entry::new(ERROR_BEHAVIOUR, 1, DataType::U8, Access::Rw, Value::U8(0))
                .name("Communication error"),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SdoAbort;

    #[test]
    fn standard_objects() {
        let mut od = ObjectDictionary::new();
        insert_communication_objects(
            &mut od,
            0x0002_0192,
            0x1234,
            0x42,
            0x0001_0000,
            777,
            "rig drive",
            100,
        )
        .unwrap();
        assert_eq!(od.get_u32(0x1000, 0).unwrap(), 0x0002_0192);
        assert_eq!(od.get_u8(0x1001, 0).unwrap(), 0);
        assert_eq!(od.get_u32(0x1005, 0).unwrap(), 0x80);
        assert_eq!(od.get_str(0x1008, 0).unwrap(), "rig drive");
        assert_eq!(od.get_str(0x1009, 0).unwrap(), "");
        assert_eq!(od.get_u16(0x1017, 0).unwrap(), 100);
        assert_eq!(od.get_u8(0x1018, 0).unwrap(), 4);
        assert_eq!(
            (1..=4)
                .map(|s| od.get_u32(0x1018, s).unwrap())
                .collect::<Vec<_>>(),
            vec![0x1234, 0x42, 0x0001_0000, 777]
        );
        // Over SDO: 0x1017 is writable, identity is not.
        od.write_bytes_from_sdo(0x1017, 0, &[50, 0]).unwrap();
        assert!(od.take_changed(0x1017, 0));
        assert_eq!(
            od.write_bytes_from_sdo(0x1018, 1, &[0; 4]),
            Err(SdoAbort::READ_ONLY)
        );
        od.set_str(0x100A, 0, "0.1.0").unwrap();
        assert_eq!(od.get_str(0x100A, 0).unwrap(), "0.1.0");
        // Supervision objects and their defaults.
        assert_eq!(od.get_u8(0x1003, 0).unwrap(), 0);
        assert!((1..=8).all(|s| od.get_u32(0x1003, s).unwrap() == 0));
        assert_eq!(od.get_u32(0x1006, 0).unwrap(), 0);
        assert_eq!(od.get_u8(0x1016, 0).unwrap(), 4);
        assert!((1..=4).all(|s| od.get_u32(0x1016, s).unwrap() == 0));
        assert_eq!(od.get_u8(0x1029, 0).unwrap(), 1);
        assert_eq!(od.get_u8(0x1029, 1).unwrap(), 0);
        assert_eq!(
            od.objects().find(|o| o.index == 0x1003).unwrap().kind,
            ObjectKind::Array
        );
        assert_eq!(
            od.objects().find(|o| o.index == 0x1016).unwrap().kind,
            ObjectKind::Array
        );
        assert_eq!(
            od.objects().find(|o| o.index == 0x1029).unwrap().kind,
            ObjectKind::Array
        );
        // Twice is a duplicate.
        assert!(insert_communication_objects(&mut od, 0, 0, 0, 0, 0, "", 0).is_err());
    }

    fn comm_od() -> ObjectDictionary {
        let mut od = ObjectDictionary::new();
        insert_communication_objects(&mut od, 0x192, 1, 2, 3, 4, "n", 100).unwrap();
        od
    }

    #[test]
    fn error_field_accepts_only_zero() {
        let mut od = comm_od();
        od.write_bytes_from_sdo(0x1003, 0, &[0]).unwrap();
        assert_eq!(
            od.write_bytes_from_sdo(0x1003, 0, &[1]),
            Err(SdoAbort::VALUE_RANGE)
        );
        assert_eq!(
            od.write_bytes_from_sdo(0x1003, 1, &[0; 4]),
            Err(SdoAbort::READ_ONLY)
        );
    }

    #[test]
    fn consumer_heartbeat_rules() {
        let mut od = comm_od();
        let entry = |node: u32, ms: u32| ((node << 16) | ms).to_le_bytes();
        od.write_bytes_from_sdo(0x1016, 1, &entry(0x7F, 300))
            .unwrap();
        // The same producer in another entry: 0x06040043, unless one of the times is 0.
        assert_eq!(
            od.write_bytes_from_sdo(0x1016, 2, &entry(0x7F, 200)),
            Err(SdoAbort::PARAMETER_INCOMPATIBLE)
        );
        od.write_bytes_from_sdo(0x1016, 2, &entry(0x7F, 0)).unwrap();
        // Rewriting the same entry is fine.
        od.write_bytes_from_sdo(0x1016, 1, &entry(0x7F, 500))
            .unwrap();
        od.write_bytes_from_sdo(0x1016, 3, &entry(0x05, 50))
            .unwrap();
        assert_eq!(
            od.write_bytes_from_sdo(0x1016, 4, &entry(0x80, 50)),
            Err(SdoAbort::VALUE_RANGE)
        );
        assert_eq!(
            od.write_bytes_from_sdo(0x1016, 4, &(0x0105_0032u32).to_le_bytes()),
            Err(SdoAbort::VALUE_RANGE)
        );
        assert_eq!(
            od.write_bytes_from_sdo(0x1016, 5, &entry(1, 1)),
            Err(SdoAbort::NO_SUBINDEX)
        );
        assert_eq!(
            od.write_bytes_from_sdo(0x1016, 0, &[2]),
            Err(SdoAbort::READ_ONLY)
        );
        assert_eq!(od.get_u32(0x1016, 1).unwrap(), 0x007F_01F4);
    }

    #[test]
    fn sync_cob_and_error_behaviour_rules() {
        let mut od = comm_od();
        od.write_bytes_from_sdo(0x1005, 0, &0x0000_0090u32.to_le_bytes())
            .unwrap();
        for bad in [
            0x4000_0080u32,
            0x2000_0080,
            0x0000_0701,
            0x0000_0005,
            0x0000_0581,
        ] {
            assert_eq!(
                od.write_bytes_from_sdo(0x1005, 0, &bad.to_le_bytes()),
                Err(SdoAbort::VALUE_RANGE),
                "{bad:#x}"
            );
        }
        assert_eq!(od.get_u32(0x1005, 0).unwrap(), 0x90);
        od.write_bytes_from_sdo(0x1006, 0, &1000u32.to_le_bytes())
            .unwrap();
        for v in 0..=2 {
            od.write_bytes_from_sdo(0x1029, 1, &[v]).unwrap();
        }
        assert_eq!(
            od.write_bytes_from_sdo(0x1029, 1, &[3]),
            Err(SdoAbort::VALUE_RANGE)
        );
        assert_eq!(od.get_u8(0x1029, 1).unwrap(), 2);
    }

    #[test]
    fn sync_counter_overflow_rules() {
        let mut od = comm_od();
        assert_eq!(od.get_u8(0x1019, 0).unwrap(), 0);
        od.write_bytes_from_sdo(0x1019, 0, &[240]).unwrap();
        for bad in [1u8, 241, 255] {
            assert_eq!(
                od.write_bytes_from_sdo(0x1019, 0, &[bad]),
                Err(SdoAbort::VALUE_RANGE),
                "{bad}"
            );
        }
        od.write_bytes_from_sdo(0x1006, 0, &1000u32.to_le_bytes())
            .unwrap();
        assert_eq!(
            od.write_bytes_from_sdo(0x1019, 0, &[16]),
            Err(SdoAbort::DEVICE_STATE),
            "only while SYNC production is off (0x1006 = 0)"
        );
        assert_eq!(od.get_u8(0x1019, 0).unwrap(), 240);
    }
}
