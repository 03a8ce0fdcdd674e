"""An independent emulation of vendor-style CANopen devices, built on python canopen's LocalNode
from the standard objects only (CiA 301 / CiA 402 / CiA 404), not from plant-emulator's code:

- `VendorDrive`: a CiA 402 servo drive with vendor defaults (RPDOs disabled, TPDO1 = statusword +
  position actual, event driven), reset communication restoring the communication area, the
  CiA 301 PDO mapping rules, its own power state machine, cyclic synchronous torque and a simple
  motor model (joint inertia, gear, gravity, viscous friction, a brake that holds while disabled).
- `Cia404Sensor`: a force sensor with 3 x INTEGER16 process values (0x7130) in 0.1 N, scaled by
  0x6131 (physical unit) / 0x6132 (decimal digits), TPDO1 synchronous.

Frames are handled in python canopen's notifier thread (one thread for every device of a
network: no races between SYNC, RPDO and SDO); heartbeats run on python-can's periodic sender, i.e. on the wall clock, as a real
drive's do.
"""

import math
import struct
import threading

import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from canopen.objectdictionary import datatypes as dt
from canopen.sdo import SdoAbortedError

GROUP = "239.74.163.2"

# CiA 402 power states (statusword bits 0..6 with the mask the standard uses).
SWITCH_ON_DISABLED = 0x40
READY_TO_SWITCH_ON = 0x21
SWITCHED_ON = 0x23
OPERATION_ENABLED = 0x27
QUICK_STOP_ACTIVE = 0x07
FAULT = 0x08

SIZES = {dt.INTEGER8: 8, dt.UNSIGNED8: 8, dt.INTEGER16: 16, dt.UNSIGNED16: 16,
         dt.INTEGER32: 32, dt.UNSIGNED32: 32}
FMT = {dt.INTEGER8: "<b", dt.UNSIGNED8: "<B", dt.INTEGER16: "<h", dt.UNSIGNED16: "<H",
       dt.INTEGER32: "<i", dt.UNSIGNED32: "<I"}


def _var(name, index, sub, kind, default=0, access="rw", pdo=False):
    v = ODVariable(name, index, sub)
    v.data_type = kind
    v.access_type = access
    v.default = default
    v.pdo_mappable = pdo
    return v


class Device:
    """The CiA 301 part: object dictionary helpers, NMT with reset communication, PDO rules,
    SYNC and EMCY. Subclasses add the application."""

    def __init__(self, node_id, strict_sync=False):
        self.node_id = node_id
        self.strict_sync = strict_sync
        self.od = canopen.ObjectDictionary()
        self.lock = threading.Lock()
        self.operational = False
        self.sync_count = 0
        self.sync_dropped = 0
        self.latched = None  # RPDO1 data received, applied at the next SYNC
        self.rpdo_errors = 0
        self.tpdo_sent = 0
        n = node_id
        self.add(_var("Device type", 0x1000, 0, dt.UNSIGNED32, self.DEVICE_TYPE, "ro"))
        self.add(_var("Error register", 0x1001, 0, dt.UNSIGNED8, 0, "ro"))
        self.add(_var("COB-ID SYNC", 0x1005, 0, dt.UNSIGNED32, 0x80))
        self.add(_var("Communication cycle period", 0x1006, 0, dt.UNSIGNED32, 0))
        self.record(0x1016, "Consumer heartbeat time", [(1, dt.UNSIGNED32, 0)])
        self.add(_var("Producer heartbeat time", 0x1017, 0, dt.UNSIGNED16, 0))
        self.record(0x1018, "Identity", [(1, dt.UNSIGNED32, 0x0000ABCD, "ro"),
                                         (2, dt.UNSIGNED32, self.PRODUCT, "ro")])
        self.add(_var("Synchronous counter overflow value", 0x1019, 0, dt.UNSIGNED8, 0))
        # RPDO1: disabled, no mapping (vendor default).
        self.record(0x1400, "RPDO1 communication", [(1, dt.UNSIGNED32, 0x80000200 + n),
                                                    (2, dt.UNSIGNED8, 255),
                                                    (5, dt.UNSIGNED16, 0)])
        self.record(0x1600, "RPDO1 mapping", [(k, dt.UNSIGNED32, 0) for k in range(1, 9)],
                    sub0=0)

    # -- object dictionary ----------------------------------------------------------------
    def add(self, var):
        self.od.add_object(var)

    def record(self, index, name, members, sub0=None):
        r = ODRecord(name, index)
        highest = max(m[0] for m in members)
        count = _var("Highest sub-index supported", index, 0, dt.UNSIGNED8,
                     highest if sub0 is None else sub0, "ro" if sub0 is None else "rw")
        r.add_member(count)
        for m in members:
            sub, kind, default = m[:3]
            access = m[3] if len(m) > 3 else "rw"
            r.add_member(_var(f"{name} {sub}", index, sub, kind, default, access,
                              pdo=index >= 0x6000))
        self.od.add_object(r)

    def obj(self, index, sub):
        o = self.od[index]
        return o if isinstance(o, ODVariable) else o[sub]

    def get(self, index, sub=0):
        o = self.obj(index, sub)
        raw = self.node.data_store.get(index, {}).get(sub)
        if raw is None:
            return o.default
        return struct.unpack(FMT[o.data_type], raw)[0]

    def put(self, index, sub, value):
        o = self.obj(index, sub)
        self.node.data_store.setdefault(index, {})[sub] = struct.pack(FMT[o.data_type], value)

    def has(self, index, sub=0):
        try:
            self.obj(index, sub)
            return True
        except KeyError:
            return False

    # -- bus ------------------------------------------------------------------------------
    def connect(self, network):
        """Joins `network` (one python canopen Network for all devices of a test: one socket,
        one receive thread)."""
        self.network = network
        self.node = canopen.LocalNode(self.node_id, self.od)
        self.network.add_node(self.node)
        # NMT is ours: python canopen's slave sends no boot-up after a reset command.
        self.network.unsubscribe(0, self.node.nmt.on_command)
        self.network.subscribe(0, self.on_nmt)
        self.network.subscribe(0x80, self.on_sync)
        self.network.subscribe(0x200 + self.node_id, self.on_rpdo1)
        self.node.add_write_callback(self.on_write)
        self.power_on()

    def close(self):
        self.node.nmt.stop_heartbeat()

    def power_on(self):
        with self.lock:
            self.reset_communication()
            self.reset_application()
        self.boot()

    def boot(self):
        self.node.nmt.send_command(0x82)  # INITIALISING: boot-up message
        self.node.nmt.send_command(0x80)  # PRE-OPERATIONAL: heartbeat per 0x1017

    def reset_communication(self):
        # The communication area returns to its defaults (nothing stored with 0x1010).
        for index in [i for i in self.node.data_store if 0x1000 <= i <= 0x1FFF]:
            del self.node.data_store[index]
        self.operational = False
        self.latched = None
        self.sync_count = 0

    def reset_application(self):
        pass

    def on_nmt(self, can_id, data, timestamp):
        if len(data) != 2 or data[1] not in (0, self.node_id):
            return
        cmd = data[0]
        with self.lock:
            if cmd == 0x01:
                self.operational = True
            elif cmd in (0x02, 0x80):
                self.operational = False
                self.on_left_operational()
            elif cmd in (0x81, 0x82):
                self.on_left_operational()
                self.reset_communication()
                if cmd == 0x81:
                    self.reset_application()
            else:
                return
        if cmd in (0x81, 0x82):
            self.node.nmt.stop_heartbeat()
            self.boot()
        else:
            self.node.nmt.send_command(cmd)

    def on_left_operational(self):
        pass

    # -- CiA 301 write rules ----------------------------------------------------------------
    def pdo_valid(self, comm):
        return self.get(comm, 1) & 0x80000000 == 0

    def map_bits(self, map_index, count):
        bits = 0
        for k in range(1, count + 1):
            bits += self.get(map_index, k) & 0xFF
        return bits

    def on_write(self, index, subindex, od, data):
        value = struct.unpack(FMT[od.data_type], data)[0] if od.data_type in FMT else None
        if 0x1400 <= index <= 0x15FF or 0x1800 <= index <= 0x19FF:
            if subindex == 1:
                old = self.get(index, 1)
                if value & 0x3FFFF800:
                    raise SdoAbortedError(0x06090030)
                if old & 0x80000000 == 0 and value & 0x80000000 == 0 and (old ^ value) & 0x7FF:
                    raise SdoAbortedError(0x06090030)
                if value & 0x80000000 == 0:
                    map_index = index + 0x200
                    if self.get(map_index, 0) == 0:
                        raise SdoAbortedError(0x06090030)
            elif subindex == 2 and 241 <= value <= 251:
                raise SdoAbortedError(0x06090030)
        elif 0x1600 <= index <= 0x17FF or 0x1A00 <= index <= 0x1BFF:
            comm = index - 0x200
            if self.pdo_valid(comm):
                raise SdoAbortedError(0x06010000)
            if subindex == 0:
                if value > 8 or self.map_bits(index, value) > 64:
                    raise SdoAbortedError(0x06040042)
            else:
                if self.get(index, 0) != 0:
                    raise SdoAbortedError(0x06010000)
                mi, ms, bits = value >> 16, (value >> 8) & 0xFF, value & 0xFF
                try:
                    target = self.obj(mi, ms)
                except KeyError:
                    raise SdoAbortedError(0x06020000) from None
                tpdo = index >= 0x1A00
                ro = target.access_type in ("ro", "const")
                if not target.pdo_mappable or (ro and not tpdo) or (
                        not tpdo and target.access_type == "ro"):
                    raise SdoAbortedError(0x06040041)
                if SIZES.get(target.data_type) != bits:
                    raise SdoAbortedError(0x06040043)
        elif index == 0x1019:
            # CiA 301: only while the communication cycle period is 0.
            if self.get(0x1006) != 0:
                raise SdoAbortedError(0x08000022)
            if value == 1 or value > 240:
                raise SdoAbortedError(0x06090030)
        self.on_app_write(index, subindex, value)

    def on_app_write(self, index, subindex, value):
        pass

    # -- PDOs -------------------------------------------------------------------------------
    def pack(self, map_index):
        out = b""
        for k in range(1, self.get(map_index, 0) + 1):
            e = self.get(map_index, k)
            mi, ms = e >> 16, (e >> 8) & 0xFF
            o = self.obj(mi, ms)
            out += struct.pack(FMT[o.data_type], self.get(mi, ms))
        return out

    def unpack(self, map_index, data):
        off = 0
        for k in range(1, self.get(map_index, 0) + 1):
            e = self.get(map_index, k)
            mi, ms, bits = e >> 16, (e >> 8) & 0xFF, e & 0xFF
            o = self.obj(mi, ms)
            n = bits // 8
            self.put(mi, ms, struct.unpack(FMT[o.data_type], data[off:off + n])[0])
            off += n

    def on_rpdo1(self, can_id, data, timestamp):
        with self.lock:
            if not self.operational or not self.pdo_valid(0x1400):
                return
            if len(data) != self.map_bits(0x1600, self.get(0x1600, 0)) // 8:
                self.rpdo_errors += 1
                code = 0x8210 if len(data) < 8 else 0x8220
                self.emcy(code)
                return
            if self.get(0x1400, 2) <= 240:
                self.latched = bytes(data)
            else:
                self.unpack(0x1600, bytes(data))

    def on_sync(self, can_id, data, timestamp):
        with self.lock:
            if self.strict_sync:
                # A strict consumer: the SYNC must carry a counter exactly when 0x1019 > 0.
                if (self.get(0x1019) > 0) != (len(data) == 1):
                    self.sync_dropped += 1
                    return
            self.sync_count += 1
            if not self.operational:
                return
            if self.latched is not None:
                self.unpack(0x1600, self.latched)
                self.latched = None
            period = self.get(0x1006) or 1000
            self.on_sync_app(period * 1e-6)
            frames = []
            for k in range(4):
                comm = 0x1800 + k
                if not self.has(comm, 1) or not self.pdo_valid(comm):
                    continue
                t = self.get(comm, 2)
                if 1 <= t <= 240 and self.sync_count % t == 0:
                    frames.append(((self.get(comm, 1) & 0x7FF), self.pack(0x1A00 + k)))
        for cob, payload in frames:
            self.network.send_message(cob, payload)
            self.tpdo_sent += 1

    def on_sync_app(self, dt_s):
        pass

    def emcy(self, code, register=0x01):
        self.network.send_message(0x80 + self.node_id,
                                  struct.pack("<HB5s", code, register, b"\0" * 5))


class VendorDrive(Device):
    """A CiA 402 servo drive in cyclic synchronous torque. Options: `user_units` (0x6091 /
    0x6092 so that 0x6064 is the joint angle in 0.1 degree), `warning_emcy_after_s` (EMCY 0x3220
    and statusword bit 7 that long after enable, the drive stays enabled), `enable_delay_s` (time
    from the enable command to OPERATION ENABLED: commutation search, brake), `strict_sync`."""

    DEVICE_TYPE = 0x00020192
    PRODUCT = 0x402
    ENCODER = 10_000  # increments per motor revolution
    GEAR = 60.0
    INERTIA = 1.017  # joint side, kg m^2
    GRAVITY = 10.59  # N m amplitude, tau_g = -G sin(theta)
    DAMPING = 0.5  # N m s / rad, joint side
    KT = 0.32  # N m / A
    RATED_TORQUE_MNM = 320
    RATED_CURRENT_MA = 1000

    def __init__(self, node_id, user_units=False, warning_emcy_after_s=None,
                 enable_delay_s=0.0, strict_sync=False, theta0=0.0):
        self.user_units = user_units
        self.warning_after = warning_emcy_after_s
        self.enable_delay = enable_delay_s
        self.theta = theta0
        self.omega = 0.0
        self.t = 0.0
        self.enabled_at = None
        self.enable_requested_at = None
        self.warned = False
        self.max_theta = abs(theta0)
        self.states = []
        super().__init__(node_id, strict_sync)
        n = node_id
        # TPDO1: statusword + position actual, event driven (vendor default); TPDO2 disabled.
        self.record(0x1800, "TPDO1 communication", [(1, dt.UNSIGNED32, 0x40000180 + n),
                                                    (2, dt.UNSIGNED8, 255),
                                                    (3, dt.UNSIGNED16, 0),
                                                    (5, dt.UNSIGNED16, 0)])
        self.record(0x1A00, "TPDO1 mapping",
                    [(1, dt.UNSIGNED32, 0x60410010), (2, dt.UNSIGNED32, 0x60640020)]
                    + [(k, dt.UNSIGNED32, 0) for k in range(3, 9)], sub0=2)
        self.record(0x1801, "TPDO2 communication", [(1, dt.UNSIGNED32, 0xC0000280 + n),
                                                    (2, dt.UNSIGNED8, 255)])
        self.record(0x1A01, "TPDO2 mapping", [(k, dt.UNSIGNED32, 0) for k in range(1, 9)],
                    sub0=0)
        self.add(_var("Abort connection option code", 0x6007, 0, dt.INTEGER16, 1))
        self.add(_var("Error code", 0x603F, 0, dt.UNSIGNED16, 0, "ro"))
        self.add(_var("Controlword", 0x6040, 0, dt.UNSIGNED16, 0, "rw", pdo=True))
        self.add(_var("Statusword", 0x6041, 0, dt.UNSIGNED16, SWITCH_ON_DISABLED, "ro", pdo=True))
        self.add(_var("Modes of operation", 0x6060, 0, dt.INTEGER8, 0, "rw", pdo=True))
        self.add(_var("Modes of operation display", 0x6061, 0, dt.INTEGER8, 0, "ro", pdo=True))
        self.add(_var("Position actual internal value", 0x6063, 0, dt.INTEGER32, 0, "ro", pdo=True))
        self.add(_var("Position actual value", 0x6064, 0, dt.INTEGER32, 0, "ro", pdo=True))
        self.add(_var("Velocity actual value", 0x606C, 0, dt.INTEGER32, 0, "ro", pdo=True))
        self.add(_var("Target torque", 0x6071, 0, dt.INTEGER16, 0, "rw", pdo=True))
        self.add(_var("Max torque", 0x6072, 0, dt.UNSIGNED16, 3000))
        self.add(_var("Max current", 0x6073, 0, dt.UNSIGNED16, 3000))
        self.add(_var("Motor rated current", 0x6075, 0, dt.UNSIGNED32, self.RATED_CURRENT_MA))
        self.add(_var("Motor rated torque", 0x6076, 0, dt.UNSIGNED32, self.RATED_TORQUE_MNM))
        self.add(_var("Torque actual value", 0x6077, 0, dt.INTEGER16, 0, "ro", pdo=True))
        self.add(_var("Current actual value", 0x6078, 0, dt.INTEGER16, 0, "ro", pdo=True))
        self.record(0x608F, "Position encoder resolution",
                    [(1, dt.UNSIGNED32, self.ENCODER), (2, dt.UNSIGNED32, 1)])
        if user_units:
            # 0x6064 in 0.1 degree of the joint: factor = encoder x gear / feed.
            self.record(0x6091, "Gear ratio", [(1, dt.UNSIGNED32, int(self.GEAR)),
                                               (2, dt.UNSIGNED32, 1)])
            self.record(0x6092, "Feed constant", [(1, dt.UNSIGNED32, 3600),
                                                  (2, dt.UNSIGNED32, 1)])
        self.record(0x60C2, "Interpolation time period", [(1, dt.UNSIGNED8, 1),
                                                          (2, dt.INTEGER8, -3)])
        # Cyclic synchronous torque only (bit 9).
        self.add(_var("Supported drive modes", 0x6502, 0, dt.UNSIGNED32, 1 << 9, "ro"))

    def reset_application(self):
        self.put(0x6041, 0, SWITCH_ON_DISABLED)
        self.put(0x6060, 0, 0)
        self.put(0x6061, 0, 0)
        self.put(0x6071, 0, 0)
        self.report()

    def on_app_write(self, index, subindex, value):
        if index == 0x6060:
            if value != 10:
                raise SdoAbortedError(0x06090030)
            self.put(0x6061, 0, value)

    def on_left_operational(self):
        # Loss of the master's PDOs: the drive disables (brake holds).
        if self.state() in (OPERATION_ENABLED, QUICK_STOP_ACTIVE):
            self.set_state(SWITCH_ON_DISABLED)

    def state(self):
        sw = self.get(0x6041)
        for mask, value in ((0x4F, SWITCH_ON_DISABLED), (0x6F, READY_TO_SWITCH_ON),
                            (0x6F, SWITCHED_ON), (0x6F, OPERATION_ENABLED),
                            (0x6F, QUICK_STOP_ACTIVE), (0x4F, FAULT)):
            if sw & mask == value:
                return value
        return SWITCH_ON_DISABLED

    def set_state(self, state):
        warn = 0x80 if self.warned else 0
        self.put(0x6041, 0, state | 0x0210 | warn)  # voltage enabled, remote
        if not self.states or self.states[-1] != state:
            self.states.append(state)

    def step_state_machine(self):
        cw = self.get(0x6040)
        s = self.state()
        if s == FAULT:
            return
        if cw & 0x02 == 0:  # disable voltage
            self.set_state(SWITCH_ON_DISABLED)
        elif cw & 0x04 == 0:  # quick stop
            self.set_state(QUICK_STOP_ACTIVE if s == OPERATION_ENABLED else SWITCH_ON_DISABLED)
        elif cw & 0x8F == 0x06:
            self.set_state(READY_TO_SWITCH_ON)
        elif cw & 0x8F == 0x07 and s in (READY_TO_SWITCH_ON, SWITCHED_ON, OPERATION_ENABLED):
            self.set_state(SWITCHED_ON)
        elif cw & 0x8F == 0x0F and s in (SWITCHED_ON, OPERATION_ENABLED):
            if s == SWITCHED_ON:
                if self.enable_requested_at is None:
                    self.enable_requested_at = self.t
                if self.t - self.enable_requested_at >= self.enable_delay:
                    self.set_state(OPERATION_ENABLED)
                    self.enabled_at = self.t
        if self.state() != OPERATION_ENABLED and not (cw & 0x8F == 0x0F):
            self.enable_requested_at = None
        if self.state() != OPERATION_ENABLED:
            self.enabled_at = None if self.state() != QUICK_STOP_ACTIVE else self.enabled_at

    def on_sync_app(self, dt_s):
        self.t += dt_s
        self.step_state_machine()
        s = self.state()
        tau_m = 0.0
        if s == OPERATION_ENABLED:
            raw = self.get(0x6071)
            limit = self.get(0x6072)
            raw = max(-limit, min(limit, raw))
            tau_m = raw * self.RATED_TORQUE_MNM * 1e-6
        if s in (OPERATION_ENABLED, QUICK_STOP_ACTIVE):
            if s == QUICK_STOP_ACTIVE:
                # Quick stop ramp: brake the joint to rest with the drive's own loop.
                tau_m = max(-1.0, min(1.0, -2.0 * self.omega * self.INERTIA / self.GEAR / dt_s
                                      * 0.05 - self.GRAVITY * math.sin(self.theta) / self.GEAR))
            # Upright rocker as the plant: J acc = tau_m - tau_g, tau_g = -G sin(theta).
            acc = (self.GEAR * tau_m + self.GRAVITY * math.sin(self.theta)
                   - self.DAMPING * self.omega) / self.INERTIA
            self.omega += acc * dt_s
            self.theta += self.omega * dt_s
        else:
            self.omega = 0.0  # the brake holds
        self.max_theta = max(self.max_theta, abs(self.theta))
        self.current = tau_m / self.KT
        if (self.warning_after is not None and self.enabled_at is not None and not self.warned
                and self.t - self.enabled_at >= self.warning_after):
            self.warned = True
            self.set_state(self.state())
            self.emcy(0x3220, 0x05)  # DC link under-voltage: a warning, still enabled
        self.report()

    def report(self):
        inc = self.theta * self.GEAR / (2 * math.pi) * self.ENCODER
        self.put(0x6063, 0, int(round(inc)))
        if self.user_units:
            feed = self.get(0x6092, 1) / self.get(0x6092, 2)
            gear = self.get(0x6091, 1) / self.get(0x6091, 2)
            self.put(0x6064, 0, int(round(inc * feed / (self.ENCODER * gear))))
        else:
            self.put(0x6064, 0, int(round(inc)))
        self.put(0x606C, 0, int(round(self.omega * self.GEAR / (2 * math.pi) * self.ENCODER)))
        cur = getattr(self, "current", 0.0)
        self.put(0x6078, 0, max(-32768, min(32767, int(round(cur * 1e6 / self.RATED_CURRENT_MA)))))
        self.put(0x6077, 0, max(-32768, min(32767, int(round(
            cur * self.KT * 1e6 / self.RATED_TORQUE_MNM)))))


class Cia404Sensor(Device):
    """A CiA 404 force sensor: 0x7130:1..3 (INTEGER16) in 10^-digits N per 0x6131 / 0x6132
    (default 0.1 N), TPDO1 = the three channels, synchronous (type 1)."""

    DEVICE_TYPE = 0x00000194
    PRODUCT = 0x404
    NEWTON = 0x00210000  # CiA 303-2: unit 0x21 (N), prefix 0

    def __init__(self, node_id, forces_n=(12.3, -4.5, 0.7), strict_sync=False, digits=1):
        self.forces = forces_n
        super().__init__(node_id, strict_sync)
        n = node_id
        self.record(0x1800, "TPDO1 communication", [(1, dt.UNSIGNED32, 0x40000180 + n),
                                                    (2, dt.UNSIGNED8, 1),
                                                    (3, dt.UNSIGNED16, 0),
                                                    (5, dt.UNSIGNED16, 0)])
        self.record(0x1A00, "TPDO1 mapping",
                    [(1, dt.UNSIGNED32, 0x71300110), (2, dt.UNSIGNED32, 0x71300210),
                     (3, dt.UNSIGNED32, 0x71300310)] + [(k, dt.UNSIGNED32, 0) for k in range(4, 9)],
                    sub0=3)
        self.record(0x7130, "AI input PV", [(k, dt.INTEGER16, 0, "ro") for k in (1, 2, 3)])
        self.record(0x6131, "AI physical unit PV", [(k, dt.UNSIGNED32, self.NEWTON) for k in (1, 2, 3)])
        self.record(0x6132, "AI decimal digits PV",
                    [(k, dt.UNSIGNED8, digits) for k in (1, 2, 3)])

    def on_sync_app(self, dt_s):
        for k, f in enumerate(self.forces, start=1):
            digits = self.get(0x6132, k)
            self.put(0x7130, k, int(round(f * 10 ** digits)))
