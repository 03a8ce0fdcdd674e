//! plant-emulator: the rig as CANopen nodes on a CAN bus.
//!
//! Sans-I/O pieces: [`node`] (CiA 301 core, from rig-canopen), [`drive`] (CiA 402 drive), [`sensor`] (force
//! sensor node), [`emulator`] (physics + nodes, SYNC semantics), [`faults`] (fault injection). [`runner`] puts them on a bus.

pub mod drive;
pub mod eds_axis;
pub mod eds_node;
pub mod emulator;
pub mod faults;
pub mod fmu_params;
pub mod homing;
pub mod http;
pub mod load_spec;
// The CiA 301 node core lives in rig-canopen (`rig_canopen::node`); this path stays for code
// written against it.
pub use rig_canopen::node;
pub mod od_doc;
pub mod params;
pub mod profile_modes;
pub mod quirks;
pub mod runner;
pub mod sensor;
