//! EMCY behaviour that mutation testing found unpinned (issue 33): the error-code class
//! texts of CiA 301 table 21 (first hex digit) for codes without an entry of their own.

use rig_canopen::emcy::{code_text, Emcy};
use rig_canopen::CanFrame;

#[test]
fn every_class_has_its_text_for_codes_without_their_own() {
    // One code per class that has no entry of its own (CiA 301 table 21, 0xY0nn / 0xYnnn).
    let classes = [
        (0x1001, "generic error"),
        (0x2001, "current"),
        (0x3001, "voltage"),
        (0x4001, "temperature"),
        (0x5001, "device hardware"),
        (0x6001, "device software"),
        (0x7001, "additional modules"),
        (0x8001, "monitoring / communication"),
        (0x9001, "external error"),
    ];
    for (code, text) in classes {
        assert_eq!(code_text(code), text, "code 0x{code:04X}");
    }
    // Codes outside every class, and the device-specific range.
    assert_eq!(code_text(0xA000), "unknown error code");
    assert_eq!(code_text(0x0001), "unknown error code");
    assert_eq!(code_text(0xFF00), "device specific");
    // A code with an entry of its own is not reported by its class.
    assert_eq!(code_text(0x8110), "CAN overrun (objects lost)");
    assert_eq!(code_text(0x0000), "error reset or no error");
}

#[test]
fn the_class_is_the_top_hex_digit_of_the_code() {
    // Low 12 bits chosen to hit no code with an entry of its own: the text depends on the
    // top digit only.
    let texts = [
        "unknown error code",
        "generic error",
        "current",
        "voltage",
        "temperature",
        "device hardware",
        "device software",
        "additional modules",
        "monitoring / communication",
        "external error",
    ];
    for (digit, text) in texts.iter().enumerate().skip(1) {
        for low in [0x001u16, 0x0F0, 0x123, 0xABC, 0xFFF] {
            let code = ((digit as u16) << 12) | low;
            assert_eq!(code_text(code), *text, "code 0x{code:04X}");
        }
    }
}

#[test]
fn decoded_node_id_is_the_low_seven_bits_of_the_cob_id() {
    for node in [1u8, 6, 64, 127] {
        let f = CanFrame::new(0x080 + u16::from(node), &[0x10, 0x23, 0x03, 1, 2, 3, 4, 5])
            .expect("valid frame");
        let (got, e) = Emcy::decode(&f).expect("EMCY decodes");
        assert_eq!(got, node);
        assert_eq!(e.code, 0x2310);
        assert_eq!(e.register, 0x03);
        assert_eq!(e.manufacturer, [1, 2, 3, 4, 5]);
    }
}
