"""The 100 Hz path is native code and takes nothing from the heap, not even
call frames.

MicroPython gives a *bytecode* function whose locals + value stack +
exception stack exceed 11 machine words its frame from the heap on every call
(freed on return; under heap_lock() it silently falls back to the C stack,
so the heap_lock tests cannot see it). `@micropython.native` functions keep
their frame on the C stack. Checked here under the unix port:

* each hot-path function object is of the native function type;
* ``micropython.mem_total()`` (bytes ever handed out by the heap, transient
  frames included) does not move over thousands of frames on the plain,
  authenticated, serial and BLE paths, from source and from .mpy files;
* mpy-cross emits native code for the ESP32 (the .mpy header's arch field).

On CPython the decorator is the protocol module's no-op stand-in, defined once.
"""

import os
import subprocess
import sys

import pytest

import cohaptics_protocol as P
from conftest import FIRMWARE, PROTOCOL, ROOT, STANDIN_DIR, micropython_exe, run_micropython

from cohaptics.emu.mp_port import emulator_paths, has_native_emitter

# On a port without a native emitter (e.g. arm64) the emulators run a
# bytecode copy of the firmware (cohaptics.emu.mp_port); these tests
# are about the native build and need the emitter.
needs_native = pytest.mark.skipif(not has_native_emitter(micropython_exe()),
                                  reason="this MicroPython port has no native emitter")

if str(STANDIN_DIR) not in sys.path:
    sys.path.insert(0, str(STANDIN_DIR))  # the bluetooth stand-in, for link_ble under CPython

# (module, attribute path) of every function that must be native.
HOT = [
    ("cohaptics_protocol_core", "decode_setpoint_into"),
    ("cohaptics_protocol_core", "crc16"),
    ("cohaptics_protocol_core", "cobs_decode_into"),
    ("cohaptics_protocol_core", "Cmac.tag_into"),
    ("recyglide.device", "Device.handle"),
    ("recyglide.device", "Device._apply_setpoint"),
    ("recyglide.device", "Device.tick"),
    ("recyglide.device", "Device.status_due"),
    ("recyglide.auth", "Auth.verify"),
    ("recyglide.fivebar", "ServoMap.pulses"),
    ("recyglide.fivebar", "ServoMap.home"),
    ("recyglide.fivebar", "ServoMap.home_contact"),
    ("recyglide.fivebar", "ServoMap.contact"),
    ("recyglide.device", "Device._home"),
    ("recyglide.device", "Device._aim"),
    ("recyglide.device", "Device._move"),
    ("recyglide.device", "Device._catch_up"),
    ("recyglide.patterns", "threshold_map"),
    ("recyglide.patterns", "PatternBank.count"),
    ("recyglide.patterns", "Player.ensure"),
    ("recyglide.patterns", "Player.tick"),
    ("recyglide.patterns", "Player.play"),
    ("recyglide.patterns", "Player.stop"),
    ("recyglide.patterns", "Player._seat"),
    ("recyglide.ticks", "ticks_diff"),
    ("recyglide.ticks", "ticks_add"),
    ("recyglide.hal_emu", "ticks_diff"),
    ("recyglide.hal_emu", "EmuHal.ticks_ms"),
    ("recyglide.hal_emu", "EmuHal.ticks_diff"),
    ("recyglide.hal_emu", "EmuHal._record"),
    ("recyglide.hal_emu", "EmuHal.servo"),
    ("recyglide.hal_emu", "EmuHal.motor"),
    ("recyglide.hal_emu", "EmuHal.feed"),
    ("recyglide.hal_emu", "EmuHal.actuate"),
    ("recyglide.hal_esp32", "Esp32Hal.actuate"),
    ("recyglide.hal_esp32", "Esp32Hal.servo"),
    ("recyglide.hal_esp32", "Esp32Hal.motor"),
    ("recyglide.hal_esp32", "Esp32Hal.feed"),
    ("recyglide.link_serial", "SerialLink.service"),
    ("recyglide.link_serial", "SerialLink._byte"),
    ("recyglide.link_ble", "BleLink._irq"),
    ("recyglide.link_ble", "BleLink.service"),
]
# The viper kernels (recyglide.fast): bound in place of their plain twins
# (ServoMap.plain_pulses, the codec's decode_setpoint_into, both in HOT
# above) where the port compiles viper; a viper function is machine code
# too, of its own function type.
VIPER = [
    ("recyglide.fast", "pulses"),
    ("recyglide.fast", "decode_setpoint_into"),
    ("recyglide.fivebar", "ServoMap.pulses"),
    ("recyglide.device", "decode_setpoint_into"),
]
HOT = [h for h in HOT if h != ("recyglide.fivebar", "ServoMap.pulses")] + [
    ("recyglide.fivebar", "ServoMap.plain_pulses")]
NATIVE_MODULES = sorted({m for m, _ in HOT + VIPER})

TYPES = r"""
import sys
import micropython


class _Hw:  # hal_esp32 imports machine's PWM, WDT, ADC, Pin: not on the unix port
    pass


class machine:
    ADC = PWM = WDT = Pin = _Hw


sys.modules["machine"] = machine


@micropython.native
def native_ref():
    pass


def bytecode_ref():
    pass


@micropython.viper
def viper_ref():
    pass


NATIVE = type(native_ref)
VIPER_TYPE = type(viper_ref)
assert NATIVE is not type(bytecode_ref), "native and bytecode functions share a type"
bad = []
for want, names in ((NATIVE, HOT), (VIPER_TYPE, VIPER)):
    for mod, path in names:
        obj = __import__(mod)
        for part in mod.split(".")[1:] + path.split("."):
            obj = getattr(obj, part)
        if type(obj) is not want:
            bad.append(mod + "." + path)
print("bytecode:", bad)
"""


@needs_native
def test_every_hot_path_function_is_native_code_under_micropython():
    out = run_micropython("HOT = %r\nVIPER = %r\n" % (HOT, VIPER) + TYPES)
    assert out.strip() == "bytecode: []"


@needs_native
def test_the_type_check_tells_bytecode_apart():
    # The same check on functions known to stay bytecode (configuration time).
    out = run_micropython("HOT = %r\nVIPER = %r\n" % ([("recyglide.device", "Device._check_table"),
                                                       ("recyglide.fivebar", "ServoMap.solve")],
                                                      [("recyglide.fivebar", "ServoMap.plain_pulses")]) + TYPES)
    # bytecode is neither; a native function is not viper
    assert out.strip() == ("bytecode: ['recyglide.device.Device._check_table', 'recyglide.fivebar.ServoMap.solve', "
                           "'recyglide.fivebar.ServoMap.plain_pulses']")


HEAP = r"""
import micropython
import cohaptics_protocol as P
from recyglide.device import Device
from recyglide.hal_emu import EmuHal, MemFS
from recyglide.link_serial import SerialLink
from recyglide.link_ble import BleLink
from auth_host import Session
import bluetooth

mem = micropython.mem_total


# The counter sees transient frames: a wide bytecode function costs heap per
# call, the same function native costs none.
def wide(a):
    b = c = d = e = f = g = h = i = j = k = l = a
    return a


@micropython.native
def wide_native(a):
    b = c = d = e = f = g = h = i = j = k = l = a
    return a


def per_call(fn):
    m = mem()
    for i in range(100):
        fn(i)
    return (mem() - m) // 100


print("wide", per_call(wide) > 0, per_call(wide_native))

slots = (P.SLOT_NEAR, P.SLOT_CRITICAL, P.VIB_KEEP, P.VIB_OFF, P.SLOT_PULSE, P.SLOT_RAMP)
hal = EmuHal(trace_capacity=64)
dev = Device(hal, MemFS())
frames = [bytearray(P.encode_setpoint(i & 0xFF, (i * 37) % (P.POS_MAX + 1), i % (P.DEPTH_MAX + 1), slots[i % 6]))
          for i in range(256)]


def plain(n):
    # Measured inside, so this function's own frame is not counted.
    bad = 0
    m = mem()
    for i in range(n):
        if dev.handle(frames[i & 0xFF], 6) is not None:
            bad += 1
        hal.now = (hal.now + 10) & 0x3FFFFFFF
        dev.tick(hal.now)
        dev.status_due(hal.now)
        hal.n = 0
    return mem() - m, bad


plain(300)
print("plain", *plain(5000))

hal2 = EmuHal(trace_capacity=64)
adev = Device(hal2, MemFS(), secret=(bytes.fromhex("c0ffee01"), bytes(range(32))))
s = Session(adev, bytes(range(32)))
assert s.login()["event"] == "auth_ok"
sealed = [bytearray(s.seal(P.encode_setpoint(i & 0xFF, (i * 37) % 7501, i % 41, slots[i % 6]))) for i in range(1200)]


def authenticated(a, b):
    bad = 0
    m = mem()
    for i in range(a, b):
        f = sealed[i]
        if adev.handle(f, len(f)) is not None:
            bad += 1
        hal2.now = (hal2.now + 10) & 0x3FFFFFFF
        adev.tick(hal2.now)
        hal2.n = 0
    return mem() - m, bad


authenticated(0, 200)
print("auth", *authenticated(200, 1200))


class Rx:
    # In-memory stdin: the envelopes of all frames, read one byte at a time.
    def __init__(self, data):
        self.data = data
        self.i = 0

    def any(self):
        return len(self.data) - self.i

    def readinto(self, b):
        b[0] = self.data[self.i]
        self.i += 1
        return 1


class Tx:
    def write(self, b):
        pass


hal3 = EmuHal(trace_capacity=64)
sdev = Device(hal3, MemFS())
rx = Rx(b"".join(P.wrap(bytes(f)) for f in frames[:100]))
link = SerialLink(sdev, rx, Tx())


def serial(n):
    m = mem()
    for i in range(n):
        link.service()  # 64 bytes: several envelopes
        hal3.now = (hal3.now + 10) & 0x3FFFFFFF
        sdev.tick(hal3.now)
        hal3.n = 0
    return mem() - m, sdev.frame_errors + sdev.envelope_errors


serial(5)
r = serial(20)
print("serial", r[0], r[1], rx.i == len(rx.data), sdev.seq)

ble = bluetooth.BLE()
hal4 = EmuHal(trace_capacity=64)
bdev = Device(hal4)
blink = BleLink(bdev, ble)
blink.start()
ble.sim_connect(1)


def ble_rounds(n):
    m = mem()
    for i in range(n):
        blink.service()
        hal4.now = (hal4.now + 10) & 0x3FFFFFFF
        bdev.tick(hal4.now)
        hal4.n = 0
    return mem() - m


for k in range(8):
    ble.sim_write(1, blink.cmd, bytes(frames[k]))  # the stand-in's write allocates: queued first
ble_rounds(1)
for k in range(8, 15):
    ble.sim_write(1, blink.cmd, bytes(frames[k]))
print("ble", ble_rounds(10), bdev.seq, bdev.frame_errors)
"""

EXPECTED = ["wide True 0", "plain 0 0", "auth 0 0", "serial 0 0 True 99",
            "ble 0 14 0"]


@needs_native
def test_hot_paths_take_nothing_from_the_heap_not_even_frames():
    assert run_micropython(HEAP).strip().splitlines() == EXPECTED


def _native_arch(exe):
    # sys.implementation._mpy >> 10 is the build's native architecture.
    names = (None, "x86", "x64", "armv6", "armv6m", "armv7m", "armv7em", "armv7emsp", "armv7emdp", "xtensa",
             "xtensawin", "rv32imc", "rv64imc")
    out = subprocess.run([exe, "-c", "import sys; print(sys.implementation._mpy >> 10)"], capture_output=True,
                         text=True, timeout=30, check=True).stdout
    return names[int(out)]


def _mpy_cross(src, dst, march):
    proc = subprocess.run([sys.executable, "-m", "mpy_cross", "-march=" + march, "-o", str(dst), str(src)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, "%s: %s" % (src, proc.stderr)


@needs_native
def test_precompiled_mpy_files_run_the_hot_path_without_heap(tmp_path):
    """What `cohaptics flash --compile` deploys, for this machine's CPU."""
    exe = micropython_exe()
    arch = _native_arch(exe)
    assert arch is not None, "the unix port has no native emitter: the firmware cannot load"
    (tmp_path / "fw" / "recyglide").mkdir(parents=True)
    for f in sorted((FIRMWARE / "recyglide").glob("*.py")):
        _mpy_cross(f, tmp_path / "fw" / "recyglide" / (f.stem + ".mpy"), arch)
    _mpy_cross(PROTOCOL / "cohaptics_protocol_core.py", tmp_path / "fw" / "cohaptics_protocol_core.mpy", arch)
    # the host extras are not deployed; the script's host side (auth_host) needs them
    _mpy_cross(PROTOCOL / "cohaptics_protocol.py", tmp_path / "fw" / "cohaptics_protocol.mpy", arch)
    env = dict(os.environ)
    env["MICROPYPATH"] = os.pathsep.join([str(tmp_path / "fw"), str(ROOT / "tests" / "mp"), str(STANDIN_DIR)])
    script = "HOT = %r\nVIPER = %r\n" % (HOT, VIPER) + TYPES + HEAP + \
             "\nimport recyglide.device\nprint(recyglide.device.__file__.endswith('.mpy'))\n"
    proc = subprocess.run([exe, "-X", "heapsize=8M", "-c", script], capture_output=True, text=True, timeout=120,
                          env=env, cwd=str(tmp_path))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.strip().splitlines() == ["bytecode: []"] + EXPECTED + ["True"]


@pytest.mark.parametrize("module", NATIVE_MODULES)
def test_mpy_cross_emits_esp32_native_code(tmp_path, module):
    # .mpy header: b"M", version, arch << 2 | sub-version, small-int bits;
    # arch 10 = xtensawin, 0 = bytecode only (the decorator was not seen).
    if module == "cohaptics_protocol_core":
        src = PROTOCOL / "cohaptics_protocol_core.py"
    else:
        src = FIRMWARE / "recyglide" / (module.split(".")[1] + ".py")
    out = tmp_path / "x.mpy"
    _mpy_cross(src, out, "xtensawin")
    head = out.read_bytes()[:4]
    assert head[:1] == b"M" and head[2] >> 2 == 10


def test_cpython_stand_in_is_one_no_op_shared_by_every_module():
    import importlib
    import inspect

    stand_in = P.micropython
    assert stand_in.native(len) is len and stand_in.const(7) == 7
    for mod in NATIVE_MODULES:
        if mod in ("recyglide.hal_esp32", "recyglide.fast"):
            continue  # MicroPython only (machine; viper)
        m = importlib.import_module(mod)
        assert m.micropython is stand_in, mod
    # The decorated functions stay plain CPython functions.
    for mod, path in HOT:
        if mod == "recyglide.hal_esp32":
            continue
        obj = importlib.import_module(mod)
        for part in path.split("."):
            obj = getattr(obj, part)
        name = path.split(".")[-1]
        name = "pulses" if name == "plain_pulses" else name  # the twin keeps its own name
        assert inspect.isfunction(obj) and obj.__name__ == name, (mod, path)


STDIN_READY = r"""
import micropython
from recyglide.device import Device
from recyglide.hal_emu import EmuHal
from recyglide.link_serial import SerialLink

link = SerialLink(Device(EmuHal(trace_capacity=16)))  # the real stdin, through select.poll


def ready(n):
    r = 0
    m = micropython.mem_total()
    for i in range(n):
        if link.ready():
            r += 1
    return micropython.mem_total() - m, r


ready(10)
print(link.ready == link._ipoll_ready, *ready(1000))
"""


@pytest.mark.parametrize("eof, expect", [(True, "1000"), (False, "0")])
def test_serial_link_ready_check_allocates_nothing(eof, expect):
    # Polled at every main-loop pass (~1 kHz), frame or not. EOF reads as
    # ready (service() then sees it and closes); an idle pipe as not ready.
    env = dict(os.environ)
    env["MICROPYPATH"] = os.pathsep.join(emulator_paths(micropython_exe()))
    proc = subprocess.Popen([micropython_exe(), "-c", STDIN_READY], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env, cwd=str(ROOT))
    try:
        if eof:
            proc.stdin.close()
        out = proc.stdout.read()  # the script ends by itself; an idle stdin stays open until then
        err = proc.stderr.read()
        proc.wait(timeout=60)
    finally:
        if not proc.stdin.closed:
            proc.stdin.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert out.decode().split() == ["True", "0", expect]
