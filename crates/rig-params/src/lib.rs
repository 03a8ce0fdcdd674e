//! Typed parameter schemas for the rig's processes.
//!
//! Each process describes its parameters once, as a static [`ParamSpec`] table, and implements
//! [`ParamSet`] for its plain params struct. From that one table this crate provides:
//! - single-value validation ([`validate`]) and atomic batch validation ([`apply_batch`]);
//! - documentation ([`markdown_table`]) and an OpenAPI/JSON Schema fragment ([`openapi_schema`]);
//! - the RT handoff of whole validated snapshots to a hard-timed cycle ([`ParamChannel`]).

mod batch;
mod channel;
mod check;
mod docs;
mod spec;

pub use batch::{apply_batch, changed_names, BatchError};
pub use channel::{
    Applied, AppliedAt, ChannelConfig, ParamChannel, ParamsCycleEnd, ParamsHandle, PatchError,
    PatchOutcome,
};
pub use check::check_schema_consistency;
pub use docs::{markdown_table, openapi_schema, param_value_schema};
pub use spec::{
    spec_of, validate, with_defaults, ParamError, ParamSet, ParamSpec, ParamType, ParamValue,
};

#[cfg(test)]
mod tests;
