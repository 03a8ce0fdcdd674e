//! The emulated force/torque sensor node: publishes the measured tangential force of each axis
//! every SYNC (object 0x2100, mN). Sans-I/O.

use rig_can::Outbox;
use rig_canopen::od::{Access, DataType, Entry, ObjectDictionary, ObjectKind, Value};
use rig_canopen::pdo::{insert_pdo_objects, PdoDefault, PdoKind};
use rig_canopen::{CanOpenError, NodeId};

use rig_canopen::node::{NodeCore, NodeEvent};

/// Builds the sensor's object dictionary.
pub fn sensor_od(node: NodeId) -> Result<ObjectDictionary, CanOpenError> {
    let mut od = ObjectDictionary::new();
    rig_canopen::objects::insert_communication_objects(
        &mut od,
        rig_profile::DEVICE_TYPE_FORCE_SENSOR,
        0x0000_0EAA,
        0x0000_0404,
        0x0001_0000,
        u32::from(node.get()),
        "EULRR emulated force sensor",
        rig_profile::HEARTBEAT_MS,
    )?;
    rig_canopen::objects::insert_emcy_cob_id(&mut od, node)?;
    let f = |sub: u8, name: &str| {
        Entry::new(
            rig_profile::OBJ_FORCE,
            sub,
            DataType::I32,
            Access::Ro,
            Value::I32(0),
        )
        .name(name)
        .pdo_mappable(true)
    };
    od.insert_record(
        rig_profile::OBJ_FORCE,
        ObjectKind::Array,
        "Force (mN)",
        [f(1, "Fx"), f(2, "Fy"), f(3, "Fz")],
    )?;
    let tpdos = [PdoDefault::standard(
        PdoKind::Tpdo,
        1,
        node,
        1,
        &[
            (rig_profile::OBJ_FORCE, 1, 32),
            (rig_profile::OBJ_FORCE, 2, 32),
        ],
    )?];
    insert_pdo_objects(&mut od, node, &[], &tpdos)?;
    Ok(od)
}

/// The sensor node.
#[derive(Debug, Clone)]
pub struct SensorNode {
    /// The CiA 301 side: NMT, SDO, the force TPDO and the object dictionary.
    pub core: NodeCore,
}

impl SensorNode {
    /// A sensor with node id `node`.
    pub fn new(node: NodeId) -> Result<Self, CanOpenError> {
        Ok(Self {
            core: NodeCore::new(node, sensor_od(node)?)?,
        })
    }

    /// Handles a non-SYNC frame. RT-safe (an NMT reset-node rebuilds the OD, which allocates).
    pub fn on_frame(&mut self, f: &rig_can::CanFrame, now_us: u64, out: &mut Outbox) -> NodeEvent {
        let ev = self
            .core
            .on_frame(f, now_us, out, &mut rig_canopen::od::accept_all);
        if ev == NodeEvent::ResetApplication {
            // Power-on values, in place (no allocation on the frame path).
            self.core.od.restore_defaults(0x0000..=0xFFFF);
            let _ = self.core.reload_pdos();
            self.core.boot(now_us, out);
        }
        ev
    }

    /// At a SYNC received at `now_us`: publishes forces (N, per axis), notes the SYNC for
    /// supervision (0x1006) and sends the synchronous TPDOs due ([`NodeCore::on_sync`]).
    /// RT-safe.
    pub fn on_sync_at(&mut self, now_us: u64, forces_n: &[f64], out: &mut Outbox) {
        self.publish(forces_n);
        self.core.on_sync(now_us, out);
    }

    /// Forces (N, per axis) into 0x2100 (mN): at every servo tick and at SYNC, so SDO reads
    /// and event-driven TPDOs follow the instrument with or without SYNC. RT-safe.
    pub fn publish(&mut self, forces_n: &[f64]) {
        for (i, f) in forces_n.iter().take(3).enumerate() {
            let mn = (f * 1000.0)
                .round()
                .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32;
            let _ = self
                .core
                .od
                .set_i32(rig_profile::OBJ_FORCE, i as u8 + 1, mn);
        }
    }
}
