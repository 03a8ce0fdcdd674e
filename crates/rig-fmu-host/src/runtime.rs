//! Language runtimes an FMU binary expects in the host process.
//!
//! FMUs from pythonfmu / pythonfmu3 embed a Python interpreter but do not link libpython:
//! their binary leaves the `Py*` symbols undefined and expects them to be global already (as
//! inside a Python process). The extension modules the interpreter then loads expect the
//! same. So before such an FMU is loaded, libpython is `dlopen`ed with `RTLD_GLOBAL`.
//!
//! Which libpython: `RIG_FMU_LIBPYTHON` (a path) if set; else none if the process already has
//! the symbols (LD_PRELOAD, or the host runs inside Python); else the shared library of the
//! interpreter named by `RIG_FMU_PYTHON`, or of `python3` on `PATH` (asked via `sysconfig`).

use std::ffi::{CStr, CString};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

use crate::FmuHostError;

/// The symbol that marks a binary as embedding CPython.
const PY_MARK: &[u8] = b"Py_Initialize\0";

/// Whether a shared library (its bytes) refers to the CPython C API. The name is in the
/// dynamic string table, NUL-terminated, whether the symbol is undefined or defined.
pub(crate) fn binary_needs_python(bytes: &[u8]) -> bool {
    bytes.windows(PY_MARK.len()).any(|w| w == PY_MARK)
}

/// The shared libraries of an unpacked FMU (`binaries/*/*.so`).
fn fmu_binaries(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let Ok(platforms) = std::fs::read_dir(dir.join("binaries")) else {
        return out;
    };
    for p in platforms.flatten() {
        let Ok(files) = std::fs::read_dir(p.path()) else {
            continue;
        };
        for f in files.flatten() {
            let path = f.path();
            if path
                .extension()
                .is_some_and(|e| e == std::env::consts::DLL_EXTENSION)
            {
                out.push(path);
            }
        }
    }
    out
}

/// Whether the unpacked FMU at `dir` has a binary that embeds CPython.
pub(crate) fn fmu_needs_python(dir: &Path) -> bool {
    fmu_binaries(dir)
        .iter()
        .any(|lib| std::fs::read(lib).is_ok_and(|b| binary_needs_python(&b)))
}

/// Whether the symbol is already visible to a library loaded now.
fn symbol_loaded(name: &CStr) -> bool {
    // SAFETY: dlsym with RTLD_DEFAULT and a NUL-terminated name only looks the symbol up.
    !unsafe { libc::dlsym(libc::RTLD_DEFAULT, name.as_ptr()) }.is_null()
}

/// The libpython of a Python interpreter, from its sysconfig.
fn libpython_of(python: &str) -> Result<PathBuf, FmuHostError> {
    let script = "import os, sysconfig as s\n\
                  d, n = s.get_config_var('LIBDIR'), s.get_config_var('INSTSONAME') or s.get_config_var('LDLIBRARY')\n\
                  print(os.path.join(d, n) if d and n and s.get_config_var('Py_ENABLE_SHARED') else '')";
    let out = Command::new(python)
        .args(["-c", script])
        .output()
        .map_err(|e| FmuHostError::Runtime(format!("running {python} to find libpython: {e}")))?;
    let path = String::from_utf8_lossy(&out.stdout).trim().to_owned();
    if !out.status.success() || path.is_empty() {
        return Err(FmuHostError::Runtime(format!(
            "{python} has no shared libpython (built without --enable-shared?); set RIG_FMU_LIBPYTHON"
        )));
    }
    Ok(PathBuf::from(path))
}

fn dlopen_global(path: &Path) -> Result<(), FmuHostError> {
    let c = CString::new(path.as_os_str().as_encoded_bytes())
        .map_err(|_| FmuHostError::Runtime(format!("{}: NUL in path", path.display())))?;
    // SAFETY: loads a library by a NUL-terminated path. The handle is deliberately never
    // closed: an interpreter cannot be unloaded while FMUs may use it.
    let h = unsafe { libc::dlopen(c.as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL) };
    if h.is_null() {
        // SAFETY: dlerror returns NULL or a NUL-terminated message owned by libc.
        let msg = unsafe {
            let e = libc::dlerror();
            if e.is_null() {
                "unknown error".to_owned()
            } else {
                CStr::from_ptr(e).to_string_lossy().into_owned()
            }
        };
        return Err(FmuHostError::Runtime(format!(
            "dlopen {}: {msg}",
            path.display()
        )));
    }
    Ok(())
}

/// Makes libpython's symbols global in this process (once; later calls return the first
/// result). Not RT-safe: may run `python3`.
pub(crate) fn ensure_python() -> Result<(), FmuHostError> {
    static DONE: Mutex<Option<Result<PathBuf, String>>> = Mutex::new(None);
    let mut done = DONE.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(r) = done.as_ref() {
        return r
            .as_ref()
            .map(|_| ())
            .map_err(|e| FmuHostError::Runtime(e.clone()));
    }
    let r = (|| {
        if let Some(p) = std::env::var_os("RIG_FMU_LIBPYTHON") {
            let p = PathBuf::from(p);
            dlopen_global(&p)?;
            return Ok(p);
        }
        if symbol_loaded(c"Py_Initialize") {
            return Ok(PathBuf::from("(already in the process)"));
        }
        let python = std::env::var("RIG_FMU_PYTHON").unwrap_or_else(|_| "python3".into());
        let p = libpython_of(&python)?;
        dlopen_global(&p)?;
        Ok(p)
    })();
    *done = Some(
        r.as_ref()
            .map(Clone::clone)
            .map_err(|e: &FmuHostError| e.to_string()),
    );
    r.map(|_| ())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detects_the_python_mark_only_as_a_whole_symbol_name() {
        assert!(binary_needs_python(
            b"\x7fELF..\0Py_Initialize\0PyLong_FromLong\0"
        ));
        assert!(!binary_needs_python(
            b"\x7fELF..\0Py_InitializeEx\0fmi2DoStep\0"
        ));
        assert!(!binary_needs_python(b"\x7fELF..\0fmi3DoStep\0"));
    }
}
