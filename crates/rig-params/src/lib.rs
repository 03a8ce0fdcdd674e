//! Typed parameter schemas for the rig's processes.
//!
//! Each process describes its parameters once, one [`param_set!`] entry per parameter, which
//! generates the static [`ParamSpec`] table and the [`ParamSet`] implementation for its plain
//! params struct ([`param_enum!`] names the members of an enum parameter once). From that one
//! table this crate provides:
//! - single-value validation ([`validate`]) and atomic batch validation ([`apply_batch`]);
//! - documentation ([`markdown_table`]) and an OpenAPI/JSON Schema fragment ([`openapi_schema`]);
//! - the RT handoff of whole validated snapshots to a hard-timed cycle ([`ParamChannel`]).

mod batch;
mod channel;
mod check;
mod docs;
mod macros;
mod spec;

pub use batch::{apply_batch, changed_names, BatchError};
pub use channel::{
    Applied, AppliedAt, ChannelConfig, ParamChannel, ParamsCycleEnd, ParamsHandle, PatchError,
    PatchOutcome,
};
pub use check::{check_schema_consistency, SchemaError};
pub use docs::{markdown_table, openapi_schema, param_value_schema};
pub use macros::{IntField, ParamAccess, ParamCodec, ParamEnum, ParamExtension};
pub use spec::{
    spec_of, validate, with_defaults, ParamError, ParamSet, ParamSpec, ParamType, ParamValue,
};

/// Support for the exported macros; not a public API.
#[doc(hidden)]
pub mod __macro_support {
    pub use crate::macros::{rejected, wrong_variant};
}

#[cfg(test)]
mod tests;
