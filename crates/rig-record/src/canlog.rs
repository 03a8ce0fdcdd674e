//! Frame logs as text: candump `-L` (can-utils' log format, python-can's `.log`) and Vector
//! ASC (CANoe / CANalyzer, python-can's `.asc`). Sans-I/O: each function appends one line.

use std::fmt::Write as _;

use rig_can::CanFrame;

/// One candump `-L` line: `(seconds.micros) iface ID#DATA R|T`, with `ID##F` for CAN FD and
/// `ID#R` for a remote frame; the direction column as python-can writes and reads it.
pub fn candump_line(out: &mut String, t_unix_s: f64, iface: &str, frame: &CanFrame, tx: bool) {
    let _ = write!(out, "({t_unix_s:.6}) {iface} ");
    if frame.is_extended() {
        let _ = write!(out, "{:08X}", frame.id());
    } else {
        let _ = write!(out, "{:03X}", frame.id());
    }
    if frame.is_remote() {
        out.push_str("#R");
    } else {
        out.push('#');
        if frame.is_fd() {
            // Flags nibble: BRS/ESI unknown here, 0.
            out.push_str("#0");
        }
        for b in frame.data() {
            let _ = write!(out, "{b:02X}");
        }
    }
    out.push_str(if tx { " T\n" } else { " R\n" });
}

/// The ASC header; `date` as `Thu Dec 24 11:45:00.123 pm 2026` (see [`asc_date`]).
pub fn asc_header(out: &mut String, date: &str) {
    let _ = write!(
        out,
        "date {date}\nbase hex  timestamps absolute\ninternal events logged\n// version 9.0.0\nBegin Triggerblock {date}\n   0.000000 Start of measurement\n"
    );
}

/// One ASC frame line at `t_s` seconds since the measurement's start, on channel 1.
pub fn asc_line(out: &mut String, t_s: f64, frame: &CanFrame, tx: bool) {
    let dir = if tx { "Tx" } else { "Rx" };
    let mut id = String::with_capacity(10);
    let _ = write!(id, "{:X}", frame.id());
    if frame.is_extended() {
        id.push('x');
    }
    if frame.is_fd() {
        let len = frame.len();
        let dlc = crate::mf4::len_to_dlc(len);
        let _ = write!(
            out,
            "{t_s:11.6} CANFD   1 {dir:<4} {id:>8}  {:>32} 0 0 {dlc:x} {len:>2}",
            ""
        );
        for b in frame.data() {
            let _ = write!(out, " {b:02X}");
        }
        // Message duration, length, flags (EDL), CRC, bit timings.
        let _ = writeln!(
            out,
            " {:>8} {:>4} {:>8X} {:>8} {:>8} {:>8} {:>8} {:>8}",
            0,
            0,
            1 << 12,
            0,
            0,
            0,
            0,
            0
        );
        return;
    }
    let _ = write!(out, "{t_s:11.6} 1  {id:<15} {dir:<4} ");
    if frame.is_remote() {
        let _ = writeln!(out, "r {:x}", frame.len());
        return;
    }
    let _ = write!(out, "d {:x}", frame.len());
    for b in frame.data() {
        let _ = write!(out, " {b:02X}");
    }
    out.push('\n');
}

/// The ASC trailer.
pub fn asc_footer(out: &mut String) {
    out.push_str("End TriggerBlock\n");
}

/// `unix_ns` as ASC's header date (UTC; English month and day names, 12-hour clock as CANoe
/// writes it).
pub fn asc_date(unix_ns: u64) -> String {
    let secs = unix_ns / 1_000_000_000;
    let ms = (unix_ns / 1_000_000) % 1000;
    let days = (secs / 86_400) as i64;
    let sod = secs % 86_400;
    let (y, m, d) = civil_from_days(days);
    // 1970-01-01 was a Thursday.
    let wd = ["Thu", "Fri", "Sat", "Sun", "Mon", "Tue", "Wed"][days.rem_euclid(7) as usize];
    let mon = [
        "Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec",
    ][(m - 1) as usize];
    let h24 = sod / 3600;
    let (h12, ampm) = match h24 {
        0 => (12, "am"),
        1..=11 => (h24, "am"),
        12 => (12, "pm"),
        _ => (h24 - 12, "pm"),
    };
    format!(
        "{wd} {mon} {d:02} {h12:02}:{:02}:{:02}.{ms:03} {ampm} {y}",
        (sod / 60) % 60,
        sod % 60
    )
}

// Howard Hinnant's days-to-civil algorithm.
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candump_lines_as_can_utils_writes_them() {
        let mut s = String::new();
        let f = CanFrame::new(0x181, &[0x37, 0x02, 0xFF]).unwrap();
        candump_line(&mut s, 1.5, "can0", &f, true);
        let e = CanFrame::new_extended(0x18FF_0001, &[]).unwrap();
        candump_line(&mut s, 2.0, "can0", &e, false);
        let r = CanFrame::new_remote(0x701, 0).unwrap();
        candump_line(&mut s, 2.25, "can0", &r, false);
        assert_eq!(
            s,
            "(1.500000) can0 181#3702FF T\n(2.000000) can0 18FF0001# R\n(2.250000) can0 701#R R\n"
        );
    }

    #[test]
    fn asc_lines_and_date() {
        let mut s = String::new();
        let f = CanFrame::new(0x80, &[]).unwrap();
        asc_line(&mut s, 0.001, &f, true);
        let f = CanFrame::new(0x201, &[1, 0xAB]).unwrap();
        asc_line(&mut s, 0.0025, &f, false);
        assert_eq!(
            s,
            "   0.001000 1  80              Tx   d 0\n   0.002500 1  201             Rx   d 2 01 AB\n"
        );
        // 2026-12-24 23:45:00.123 UTC was a Thursday.
        assert_eq!(
            asc_date(1_798_155_900_123_000_000),
            "Thu Dec 24 11:45:00.123 pm 2026"
        );
        assert_eq!(asc_date(0), "Thu Jan 01 12:00:00.000 am 1970");
    }
}
