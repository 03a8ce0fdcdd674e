//! Declaring a parameter set once: [`param_set!`](crate::param_set) turns one entry per
//! parameter into the schema, `get` and `set` of a [`ParamSet`](crate::ParamSet)
//! implementation, and [`param_enum!`](crate::param_enum) declares the names of an enum
//! parameter once.
//!
//! The generated `get`/`set` compare the name against each entry in schema order and convert
//! through [`ParamCodec`]; neither allocates on success (as before: they run on the async side,
//! the cycle reads the struct's fields directly).

use crate::spec::{ParamError, ParamType, ParamValue};

/// Conversion between a field's Rust type and a [`ParamValue`]: implemented for `f64`, `i64`
/// and `bool`, and for the marker type of every [`param_enum!`](crate::param_enum).
pub trait ParamCodec {
    /// The field type.
    type Value;
    /// The schema type.
    const TY: ParamType;
    /// The field's value as a `ParamValue` (no allocation).
    fn to_value(v: &Self::Value) -> ParamValue;
    /// The field value of an already validated `ParamValue`, or `None` for the wrong variant
    /// (or an enum name that is not a member).
    fn from_value(v: &ParamValue) -> Option<Self::Value>;
}

impl ParamCodec for f64 {
    type Value = f64;
    const TY: ParamType = ParamType::F64;
    fn to_value(v: &f64) -> ParamValue {
        ParamValue::F64(*v)
    }
    /// An `I64` is widened (as [`ParamValue::as_f64`]).
    fn from_value(v: &ParamValue) -> Option<f64> {
        v.as_f64()
    }
}

impl ParamCodec for i64 {
    type Value = i64;
    const TY: ParamType = ParamType::I64;
    fn to_value(v: &i64) -> ParamValue {
        ParamValue::I64(*v)
    }
    fn from_value(v: &ParamValue) -> Option<i64> {
        v.as_i64()
    }
}

impl ParamCodec for bool {
    type Value = bool;
    const TY: ParamType = ParamType::Bool;
    fn to_value(v: &bool) -> ParamValue {
        ParamValue::Bool(*v)
    }
    fn from_value(v: &ParamValue) -> Option<bool> {
        v.as_bool()
    }
}

/// The member names of an enum parameter and their values. Implement it with
/// [`param_enum!`](crate::param_enum), or by hand for an enum that already has its names.
pub trait ParamEnum {
    /// The enum.
    type Value: Copy;
    /// Member names, in schema (docs) order.
    const NAMES: &'static [&'static str];
    /// The name of `v` (one of [`Self::NAMES`]).
    fn name(v: Self::Value) -> &'static str;
    /// The value named `s`, if it is a member.
    fn from_name(s: &str) -> Option<Self::Value>;
}

impl<E: ParamEnum> ParamCodec for E {
    type Value = E::Value;
    const TY: ParamType = ParamType::Enum(E::NAMES);
    fn to_value(v: &E::Value) -> ParamValue {
        ParamValue::Enum(std::borrow::Cow::Borrowed(E::name(*v)))
    }
    fn from_value(v: &ParamValue) -> Option<E::Value> {
        v.as_enum().and_then(E::from_name)
    }
}

/// The parameters of a [`param_set!`](crate::param_set) `extend FIELD with ...` clause: the
/// names the static entries do not have. Off the cycle, like `get`/`set`.
pub trait ParamExtension {
    /// The value of `name`, or `None` if there is no such parameter.
    fn get_ext(&self, name: &str) -> Option<ParamValue>;
    /// Sets `name` to an already validated value ([`ParamError::UnknownName`] if none).
    fn set_ext(&mut self, name: &str, v: &ParamValue) -> Result<(), ParamError>;
}

/// An integer field behind an `i64` parameter of [`param_set!`](crate::param_set): the
/// field keeps its own type (`u16` for a 16-bit object, ...), `set` refuses a value it cannot
/// hold (the schema's range normally rules that out). `f64` holds a count kept as a float
/// (read rounded).
pub trait IntField: Sized {
    /// The field's value as the parameter's.
    fn to_i64(&self) -> i64;
    /// The field value of `v`, or `None` if it does not fit.
    fn from_i64(v: i64) -> Option<Self>;
}

macro_rules! int_field {
    ($($t:ty),*) => {$(
        impl IntField for $t {
            fn to_i64(&self) -> i64 {
                i64::from(*self)
            }
            fn from_i64(v: i64) -> Option<Self> {
                <$t>::try_from(v).ok()
            }
        }
    )*};
}

int_field!(i64, i32, i16, i8, u32, u16, u8);

impl IntField for f64 {
    fn to_i64(&self) -> i64 {
        self.round() as i64
    }
    fn from_i64(v: i64) -> Option<Self> {
        Some(v as f64)
    }
}

/// A field that holds a parameter in another form (a unit conversion, one value spread over
/// several places): `param_set!` entries with `via Access` read and write it through this.
/// Both run off the cycle, like `get`/`set`, and must not allocate.
pub trait ParamAccess {
    /// The field's type.
    type Field;
    /// The parameter's value (the codec's: `f64`, `i64`, `bool` or the enum).
    type Value;
    /// The parameter's value now.
    fn read(field: &Self::Field) -> Self::Value;
    /// Stores `v`, or says why the field cannot take it (the write is then refused).
    fn write(field: &mut Self::Field, v: Self::Value) -> Result<(), &'static str>;
}

/// The refusal of a generated `set` (allocates: error path only).
#[doc(hidden)]
pub fn rejected(name: &str, reason: &str) -> ParamError {
    ParamError::Rejected {
        name: name.to_owned(),
        reason: reason.to_owned(),
    }
}

/// The error of a generated `set` for a value of the wrong variant (allocates: error path only).
#[doc(hidden)]
pub fn wrong_variant(name: &str) -> ParamError {
    ParamError::Rejected {
        name: name.to_owned(),
        reason: "wrong value variant".into(),
    }
}

/// Declares the member names of an enum parameter once: a marker type implementing
/// [`ParamEnum`] (and so [`ParamCodec`]) for `enum(Marker)` entries of
/// [`param_set!`](crate::param_set).
///
/// ```
/// #[derive(Debug, Clone, Copy, PartialEq)]
/// pub enum Mode { Position, Torque }
/// rig_params::param_enum! {
///     /// Names of [`Mode`] in the schema.
///     pub ModeNames: Mode { Position => "position", Torque => "torque" }
/// }
/// use rig_params::ParamEnum;
/// assert_eq!(ModeNames::NAMES, ["position", "torque"]);
/// assert_eq!(ModeNames::from_name("torque"), Some(Mode::Torque));
/// ```
///
/// The `name` match is exhaustive: a new variant without a name does not compile.
#[macro_export]
macro_rules! param_enum {
    (
        $(#[$meta:meta])*
        $vis:vis $marker:ident : $ty:ident { $($variant:ident => $name:literal),+ $(,)? }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy)]
        $vis struct $marker;

        impl $crate::ParamEnum for $marker {
            type Value = $ty;
            const NAMES: &'static [&'static str] = &[$($name),+];
            fn name(v: $ty) -> &'static str {
                match v {
                    $($ty::$variant => $name,)+
                }
            }
            fn from_name(s: &str) -> ::std::option::Option<$ty> {
                match s {
                    $($name => ::std::option::Option::Some($ty::$variant),)+
                    _ => ::std::option::Option::None,
                }
            }
        }
    };
}

/// Implements [`ParamSet`](crate::ParamSet) for a params struct from one entry per parameter:
/// the schema (in entry order), `get` and `set` all come from it.
///
/// Entry: `path (as "name")?: kind (via Access)? [[min, max] "unit"] (= default)?, writable, "description";`
///
/// (`?` marks the optional parts.)
/// - `path` is the field it reads and writes: a field (`kp`), a field of a nested struct
///   (`gains.kp`, any depth) or an array element (`limit[0]`); the parameter's name is the
///   last field name unless given with `as "name"` (an array element needs one);
/// - `kind` is `f64`, `i64`, `bool` or `enum(Marker)` (a [`param_enum!`] marker); it must fit
///   the field's type (checked by the compiler). An `i64` parameter may live in any integer
///   field (or an `f64` count), see [`IntField`]: `set` refuses a value the field cannot hold;
/// - `via Access` (optional): the field is read and written through `Access`, a
///   [`ParamAccess`] (a unit conversion, or one value spread over several fields);
/// - `[min, max] "unit"` (optional; inclusive bounds as `f64`, and the unit) for numeric kinds only;
/// - `default` is a number, a bool or the enum member's name. Without it the default is the
///   field's value in the struct's `Default` (so the defaults are written once, in code);
/// - `writable` is `always` or `stopped` (not while the cycle runs).
///
/// ```
/// #[derive(Debug, Clone, Copy, PartialEq)]
/// pub enum Mode { Position, Torque }
/// rig_params::param_enum! { pub ModeNames: Mode { Position => "position", Torque => "torque" } }
///
/// #[derive(Debug, Clone, PartialEq)]
/// pub struct Demo { kp: f64, limit: [i64; 2], ff: bool, mode: Mode }
///
/// rig_params::param_set! {
///     impl ParamSet for Demo {
///         kp: f64 [0.0, 100.0] "A/rad" = 2.5, always, "Position gain";
///         limit[0] as "limit_x": i64 [1.0, 50.0] "cycles" = 3, stopped, "Lost cycles limit of X";
///         ff: bool = true, always, "Velocity feed-forward";
///         mode: enum(ModeNames) = "position", stopped, "Control mode";
///     }
/// }
///
/// use rig_params::{ParamSet, ParamValue};
/// let mut d = Demo { kp: 2.5, limit: [3, 4], ff: true, mode: Mode::Position };
/// assert_eq!(Demo::schema()[1].name, "limit_x");
/// assert_eq!(d.get("limit_x"), Some(ParamValue::I64(3)));
/// d.set("mode", &ParamValue::Enum("torque".into())).unwrap();
/// assert_eq!(d.mode, Mode::Torque);
/// let defaults = Demo { kp: 2.5, limit: [3, 4], ff: true, mode: Mode::Position };
/// rig_params::check_schema_consistency(defaults).unwrap();
/// ```
///
/// Nested structs, defaults from `Default`, an `u16` field behind an `i64` parameter:
///
/// ```
/// #[derive(Debug, Clone, Copy, PartialEq)]
/// pub struct Loop { kp: f64, max_permille: u16 }
/// #[derive(Debug, Clone, PartialEq)]
/// pub struct Config { position: Loop, velocity: Loop }
/// impl Default for Config {
///     fn default() -> Self {
///         let l = Loop { kp: 12.0, max_permille: 1000 };
///         Config { position: l, velocity: Loop { kp: 40.0, ..l } }
///     }
/// }
///
/// rig_params::param_set! {
///     impl ParamSet for Config {
///         position.kp as "kp_pos": f64 [0.0, 200.0] "1/s", always, "Position gain";
///         velocity.kp as "kv": f64 [0.0, 500.0] "N·m·s/rad", always, "Velocity gain";
///         velocity.max_permille: i64 [0.0, 65_535.0] "‰", stopped, "Torque limit";
///     }
/// }
///
/// use rig_params::{ParamSet, ParamValue};
/// let s = Config::schema();
/// assert_eq!(s[1].default, ParamValue::F64(40.0));
/// assert_eq!(s[2].name, "max_permille");
/// let mut c = Config::default();
/// c.set("max_permille", &ParamValue::I64(2000)).unwrap();
/// assert_eq!(c.velocity.max_permille, 2000);
/// assert!(c.set("max_permille", &ParamValue::I64(70_000)).is_err()); // not a u16
/// rig_params::check_schema_consistency(Config::default()).unwrap();
/// ```
///
/// # Extension parameters
///
/// A set whose schema is completed at run time (parameters of a plug-in registered before
/// the schema is first read) ends with `extend FIELD with COMBINE;`: `COMBINE` is a
/// `fn(&'static [ParamSpec]) -> &'static [ParamSpec]` called once, on the first `schema()`,
/// with the entries above (it may append specs and adjust the entries' enum members), and
/// `get`/`set` of any other name go to `FIELD`, a [`ParamExtension`](crate::ParamExtension).
#[macro_export]
macro_rules! param_set {
    (
        impl ParamSet for $params:ty { $($body:tt)* }
    ) => {
        $crate::__param_set_impl! { $params; ; $($body)* }
    };
    (
        impl ParamSet for $params:ty { $($body:tt)* }
        extend $ext:ident with $combine:path;
    ) => {
        $crate::__param_set_impl! { $params; $ext, $combine; $($body)* }
    };
}

#[doc(hidden)]
#[macro_export]
macro_rules! __param_set_impl {
    (
        $params:ty; $($ext:ident, $combine:path)?;
            $(
                $head:ident $(. $tail:ident)* $([$index:literal])? $(as $name:literal)? :
                $kind:ident $(($marker:path))? $(via $access:path)?
                $([$min:expr, $max:expr] $unit:literal)?
                $(= $default:expr)?, $writable:ident, $description:expr;
            )*
    ) => {
        impl $crate::ParamSet for $params {
            fn schema() -> &'static [$crate::ParamSpec] {
                // Built once: a default left out is read from the struct's `Default`.
                static SCHEMA: ::std::sync::OnceLock<::std::vec::Vec<$crate::ParamSpec>> =
                    ::std::sync::OnceLock::new();
                let schema: &'static [$crate::ParamSpec] = SCHEMA.get_or_init(|| {
                    #[allow(unused_mut, unused_variables)]
                    let mut code_defaults: ::std::option::Option<$params> = ::std::option::Option::None;
                    ::std::vec![$(
                        $crate::ParamSpec {
                            name: $crate::__param_name!([$head $($tail)*] [$($index)?] $($name)?),
                            ty: <$crate::__param_codec!($kind $(($marker))?) as $crate::ParamCodec>::TY,
                            unit: $crate::__param_or!($($unit)?; ""),
                            min: $crate::__param_or!($(::std::option::Option::Some($min))?; ::std::option::Option::None),
                            max: $crate::__param_or!($(::std::option::Option::Some($max))?; ::std::option::Option::None),
                            default: $crate::__param_default!(
                                $kind $(($marker))? = $($default)?;
                                <$crate::__param_codec!($kind $(($marker))?) as $crate::ParamCodec>::to_value(
                                    &$crate::__param_read!(
                                        $kind; $($access)?;
                                        code_defaults
                                            .get_or_insert_with(<$params as ::std::default::Default>::default)
                                            .$head $(.$tail)* $([$index])?
                                    ),
                                )
                            ),
                            description: $description,
                            writable_while_running: $crate::__param_writable!($writable),
                        },
                    )*]
                });
                $crate::__param_schema_end!(schema $(, $combine)?)
            }

            fn get(&self, name: &str) -> ::std::option::Option<$crate::ParamValue> {
                $(
                    if name == $crate::__param_name!([$head $($tail)*] [$($index)?] $($name)?) {
                        return ::std::option::Option::Some(
                            <$crate::__param_codec!($kind $(($marker))?) as $crate::ParamCodec>::to_value(
                                &$crate::__param_read!($kind; $($access)?; self.$head $(.$tail)* $([$index])?),
                            ),
                        );
                    }
                )*
                $crate::__param_get_end!(self, name $(, $ext)?)
            }

            fn set(
                &mut self,
                name: &str,
                v: &$crate::ParamValue,
            ) -> ::std::result::Result<(), $crate::ParamError> {
                $(
                    if name == $crate::__param_name!([$head $($tail)*] [$($index)?] $($name)?) {
                        let value =
                            <$crate::__param_codec!($kind $(($marker))?) as $crate::ParamCodec>::from_value(v)
                                .ok_or_else(|| $crate::__macro_support::wrong_variant(name))?;
                        $crate::__param_write!(
                            $kind; $($access)?; self.$head $(.$tail)* $([$index])?; value; name
                        );
                        return ::std::result::Result::Ok(());
                    }
                )*
                $crate::__param_set_end!(self, name, v $(, $ext)?)
            }
        }
    };
}

// The codec value of a field: through its `ParamAccess`, an `i64` through `IntField`, any
// other kind as it is.
#[doc(hidden)]
#[macro_export]
macro_rules! __param_read {
    (i64; ; $field:expr) => {
        $crate::IntField::to_i64(&$field)
    };
    ($kind:ident; ; $field:expr) => {
        $field
    };
    ($kind:ident; $access:path; $field:expr) => {
        <$access as $crate::ParamAccess>::read(&$field)
    };
}

// Stores a codec value into a field (the inverse of `__param_read!`); returns from `set`
// with the refusal of a value the field cannot hold.
#[doc(hidden)]
#[macro_export]
macro_rules! __param_write {
    (i64; ; $field:expr; $value:ident; $name:ident) => {
        $field = $crate::IntField::from_i64($value)
            .ok_or_else(|| $crate::__macro_support::rejected($name, "does not fit the field"))?
    };
    ($kind:ident; ; $field:expr; $value:ident; $name:ident) => {
        $field = $value
    };
    ($kind:ident; $access:path; $field:expr; $value:ident; $name:ident) => {
        <$access as $crate::ParamAccess>::write(&mut $field, $value)
            .map_err(|reason| $crate::__macro_support::rejected($name, reason))?
    };
}

#[doc(hidden)]
#[macro_export]
macro_rules! __param_schema_end {
    ($schema:ident) => {
        $schema
    };
    ($schema:ident, $combine:path) => {{
        static ALL: ::std::sync::OnceLock<&'static [$crate::ParamSpec]> =
            ::std::sync::OnceLock::new();
        *ALL.get_or_init(|| $combine($schema))
    }};
}

#[doc(hidden)]
#[macro_export]
macro_rules! __param_get_end {
    ($self:tt, $name:ident) => {
        ::std::option::Option::None
    };
    ($self:tt, $name:ident, $ext:ident) => {
        $crate::ParamExtension::get_ext(&$self.$ext, $name)
    };
}

#[doc(hidden)]
#[macro_export]
macro_rules! __param_set_end {
    ($self:tt, $name:ident, $v:ident) => {
        ::std::result::Result::Err($crate::ParamError::UnknownName {
            name: ::std::borrow::ToOwned::to_owned($name),
        })
    };
    ($self:tt, $name:ident, $v:ident, $ext:ident) => {
        $crate::ParamExtension::set_ext(&mut $self.$ext, $name, $v)
    };
}

#[doc(hidden)]
#[macro_export]
macro_rules! __param_name {
    ([$($path:ident)+] [$($index:literal)?] $name:literal) => {
        $name
    };
    ([$($path:ident)+] []) => {
        $crate::__param_last!($($path)+)
    };
    ([$($path:ident)+] [$index:literal]) => {
        ::std::compile_error!(::std::concat!(
            "an array element needs a name: `",
            $(::std::stringify!($path), ".",)+
            "[",
            ::std::stringify!($index),
            "] as \"...\"`"
        ))
    };
}

// The last field name of a path: the parameter's default name.
#[doc(hidden)]
#[macro_export]
macro_rules! __param_last {
    ($last:ident) => {
        ::std::stringify!($last)
    };
    ($first:ident $($rest:ident)+) => {
        $crate::__param_last!($($rest)+)
    };
}

#[doc(hidden)]
#[macro_export]
macro_rules! __param_codec {
    (f64) => {
        f64
    };
    (i64) => {
        i64
    };
    (bool) => {
        bool
    };
    (enum ($marker:path)) => {
        $marker
    };
    ($($other:tt)*) => {
        ::std::compile_error!(::std::concat!(
            "parameter kind must be f64, i64, bool or enum(Marker), not `",
            ::std::stringify!($($other)*),
            "`"
        ))
    };
}

// The schema default: the one written in the entry, else (`$from_code`) the field's value in
// the struct's `Default`.
#[doc(hidden)]
#[macro_export]
macro_rules! __param_default {
    ($kind:ident $(($marker:path))? = ; $from_code:expr) => {
        $from_code
    };
    (f64 = $d:expr; $from_code:expr) => {
        $crate::ParamValue::F64($d)
    };
    (i64 = $d:expr; $from_code:expr) => {
        $crate::ParamValue::I64($d)
    };
    (bool = $d:expr; $from_code:expr) => {
        $crate::ParamValue::Bool($d)
    };
    (enum ($marker:path) = $d:expr; $from_code:expr) => {
        $crate::ParamValue::Enum(::std::borrow::Cow::Borrowed($d))
    };
}

#[doc(hidden)]
#[macro_export]
macro_rules! __param_writable {
    (always) => {
        true
    };
    (stopped) => {
        false
    };
    ($other:ident) => {
        ::std::compile_error!(::std::concat!(
            "writable must be `always` or `stopped`, not `",
            ::std::stringify!($other),
            "`"
        ))
    };
}

#[doc(hidden)]
#[macro_export]
macro_rules! __param_or {
    ($given:expr; $fallback:expr) => {
        $given
    };
    (; $fallback:expr) => {
        $fallback
    };
}
