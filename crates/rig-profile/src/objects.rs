//! Object indices of the device profiles the rig uses (CiA 402 drives, CiA 404 sensor), the
//! PDO parameters of PDO 1 and plant-emulator's manufacturer objects. The CiA 301
//! communication objects (0x1000..0x1029) are `rig_canopen::objects`.

/// RPDO1 communication parameter (sub 1 COB-ID, sub 2 transmission type, sub 5 event timer).
pub const RPDO1_COMM: u16 = 0x1400;
/// RPDO1 mapping parameter.
pub const RPDO1_MAPPING: u16 = 0x1600;
/// TPDO1 communication parameter (TPDO n: `TPDO1_COMM + n - 1`).
pub const TPDO1_COMM: u16 = 0x1800;
/// TPDO1 mapping parameter.
pub const TPDO1_MAPPING: u16 = 0x1A00;

/// plant-emulator's sensor force values (sub 1 = Fx, 2 = Fy, 3 = Fz; i32 mN).
pub const FORCE: u16 = 0x2100;
/// plant-emulator's timing (read-only): sub 1 mode (0 realtime, 1 lockstep, 0xFF not filled
/// in), sub 2 lockstep period (us, 0 unknown).
pub const PLANT_TIMING: u16 = 0x2130;

/// CiA 402 abort connection option code.
pub const ABORT_CONNECTION_OPTION: u16 = 0x6007;
/// CiA 402 controlword.
pub const CONTROLWORD: u16 = 0x6040;
/// CiA 402 statusword.
pub const STATUSWORD: u16 = 0x6041;
/// CiA 402 quick stop option code.
pub const QUICK_STOP_OPTION: u16 = 0x605A;
/// CiA 402 modes of operation.
pub const MODES_OF_OPERATION: u16 = 0x6060;
/// CiA 402 modes of operation display.
pub const MODES_OF_OPERATION_DISPLAY: u16 = 0x6061;
/// CiA 402 position actual internal value (increments).
pub const POSITION_INTERNAL: u16 = 0x6063;
/// CiA 402 position actual value (position units).
pub const POSITION_ACTUAL: u16 = 0x6064;
/// CiA 402 velocity actual value.
pub const VELOCITY_ACTUAL: u16 = 0x606C;
/// CiA 402 target torque (per mille of [`MOTOR_RATED_TORQUE`]).
pub const TARGET_TORQUE: u16 = 0x6071;
/// CiA 402 max torque (per mille of [`MOTOR_RATED_TORQUE`]).
pub const MAX_TORQUE: u16 = 0x6072;
/// CiA 402 max current (per mille of [`MOTOR_RATED_CURRENT`]).
pub const MAX_CURRENT: u16 = 0x6073;
/// CiA 402 motor rated current (mA).
pub const MOTOR_RATED_CURRENT: u16 = 0x6075;
/// CiA 402 motor rated torque (mN·m).
pub const MOTOR_RATED_TORQUE: u16 = 0x6076;
/// CiA 402 torque actual value (per mille of [`MOTOR_RATED_TORQUE`]).
pub const TORQUE_ACTUAL: u16 = 0x6077;
/// CiA 402 current actual value (per mille of [`MOTOR_RATED_CURRENT`]).
pub const CURRENT_ACTUAL: u16 = 0x6078;
/// CiA 402 target position (CSP).
pub const TARGET_POSITION: u16 = 0x607A;
/// CiA 402 position encoder resolution (sub 1 increments, sub 2 motor revolutions).
pub const POSITION_ENCODER_RESOLUTION: u16 = 0x608F;
/// CiA 402 gear ratio (sub 1 motor revolutions, sub 2 shaft revolutions).
pub const GEAR_RATIO: u16 = 0x6091;
/// CiA 402 feed constant (sub 1 feed, sub 2 shaft revolutions).
pub const FEED_CONSTANT: u16 = 0x6092;
/// CiA 402 interpolation time period (sub 1 value, sub 2 index: `value * 10^index` s).
pub const INTERPOLATION_TIME_PERIOD: u16 = 0x60C2;
/// CiA 402 target velocity (CSV).
pub const TARGET_VELOCITY: u16 = 0x60FF;
/// CiA 402 supported drive modes (bit `mode - 1`).
pub const SUPPORTED_DRIVE_MODES: u16 = 0x6502;

/// CiA 404 AI physical unit (per channel; CiA 303-2 unit in bits 16..23, prefix 24..31).
pub const AI_PHYSICAL_UNIT: u16 = 0x6131;
/// CiA 404 AI decimal digits (per channel).
pub const AI_DECIMAL_DIGITS: u16 = 0x6132;

/// Device profile number (0x1000 bits 0..15) of a CiA 402 drive.
pub const PROFILE_CIA402: u16 = 0x0192;
/// Device profile number (0x1000 bits 0..15) of a CiA 404 measuring device.
pub const PROFILE_CIA404: u16 = 0x0194;
