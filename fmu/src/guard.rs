//! Keeps panics from unwinding across the FMI C boundary.
//!
//! Every exported `fmi3*` function (see `export.rs`) runs its body through [`ffi_guard`]: a
//! panic becomes the function's error value (`fmi3Error`, a null instance, ...), so the
//! importer gets an error status instead of an abort.

use std::panic::{catch_unwind, AssertUnwindSafe};

use fmi::fmi3::binding;

/// The value an exported function returns when its body panicked.
pub trait PanicValue {
    /// Error value for this return type.
    fn on_panic() -> Self;
}

impl PanicValue for binding::fmi3Status {
    fn on_panic() -> Self {
        binding::fmi3Status_fmi3Error
    }
}

impl PanicValue for () {
    fn on_panic() -> Self {}
}

impl<T> PanicValue for *mut T {
    fn on_panic() -> Self {
        std::ptr::null_mut()
    }
}

impl<T> PanicValue for *const T {
    fn on_panic() -> Self {
        std::ptr::null()
    }
}

/// Runs `f`, returning [`PanicValue::on_panic`] if it panics. The instance that panicked may be
/// left inconsistent; FMI only allows freeing or resetting an instance after `fmi3Error`.
/// RT-safe when `f` does not panic (no allocation).
pub fn ffi_guard<R: PanicValue>(f: impl FnOnce() -> R) -> R {
    catch_unwind(AssertUnwindSafe(f)).unwrap_or_else(|_| R::on_panic())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn panic_becomes_error_status() {
        let s: binding::fmi3Status = ffi_guard(|| panic!("boom"));
        assert_eq!(s, binding::fmi3Status_fmi3Error);
        let p: *mut u8 = ffi_guard(|| panic!("boom"));
        assert!(p.is_null());
    }

    #[test]
    fn normal_return_passes_through() {
        let s: binding::fmi3Status = ffi_guard(|| binding::fmi3Status_fmi3OK);
        assert_eq!(s, binding::fmi3Status_fmi3OK);
    }
}
