//! The standard communication objects every node has (CiA 301 0x1000..0x1018).

use crate::od::{Access, DataType, Entry, ObjectDictionary, ObjectKind, Value};
use crate::CanOpenError;

/// Device type.
pub const DEVICE_TYPE: u16 = 0x1000;
/// Error register.
pub const ERROR_REGISTER: u16 = 0x1001;
/// COB-ID SYNC.
pub const COB_ID_SYNC: u16 = 0x1005;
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
/// strings of capacity 32 for the application to set), 0x1017 (producer heartbeat time, rw)
/// and 0x1018 (identity: vendor id, product code, revision, serial). Not RT-safe.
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
        // Twice is a duplicate.
        assert!(insert_communication_objects(&mut od, 0, 0, 0, 0, 0, "", 0).is_err());
    }
}
