//! Bounded waits on a socket, shared by the socket backends.

use std::os::fd::RawFd;
use std::time::{Duration, Instant};

use crate::{BusError, ReceivedFrame};

/// Waits until `fd` is readable or `timeout` passes, with nanosecond resolution (`ppoll`), so
/// that a cycle's sub-millisecond feedback window is not rounded up to a whole millisecond.
/// RT-safe (one syscall, no allocation).
pub(crate) fn wait_readable(fd: RawFd, timeout: Duration) -> Result<(), BusError> {
    let ts = libc::timespec {
        tv_sec: timeout.as_secs().min(i32::MAX as u64) as libc::time_t,
        tv_nsec: libc::c_long::from(timeout.subsec_nanos() as i32),
    };
    let mut pfd = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    // SAFETY: one valid pollfd and timespec for the duration of the call; no signal mask.
    let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
    if rc < 0 {
        let e = std::io::Error::last_os_error();
        if e.kind() != std::io::ErrorKind::Interrupted {
            return Err(BusError::Io(e));
        }
    }
    Ok(())
}

/// `recv_timeout` in terms of a non-blocking `try_recv` and the socket to wait on. RT-safe.
pub(crate) fn recv_until<F>(
    fd: RawFd,
    timeout: Duration,
    mut try_recv: F,
) -> Result<Option<ReceivedFrame>, BusError>
where
    F: FnMut() -> Result<Option<ReceivedFrame>, BusError>,
{
    let start = Instant::now();
    loop {
        if let Some(f) = try_recv()? {
            return Ok(Some(f));
        }
        let left = timeout.saturating_sub(start.elapsed());
        if left.is_zero() {
            return Ok(None);
        }
        wait_readable(fd, left)?;
    }
}
