//! plant-emulator: the rig as CANopen nodes on a CAN bus.
//!
//! Sans-I/O pieces: [`node`] (CiA 301 core), [`drive`] (CiA 402 drive), [`sensor`] (force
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
pub mod node;
pub mod od_doc;
pub mod params;
pub mod profile_modes;
pub mod quirks;
pub mod runner;
pub mod sensor;
