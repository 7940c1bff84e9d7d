# Main loop: service the links, run the device tick at 100 Hz, push status.
#
# Between ticks the loop blocks in the serial link's poll (select.poll
# ipoll with the ms left until the next tick), so a frame is handled as it
# arrives instead of after a 1 ms nap: SETPOINT then GET_STATUS (two writes)
# no longer wait out the nap between them. Power and tick budget on the
# ESP32 are those of the old time.sleep_ms(1): the port's poll idles the
# CPU in its event-wait hook (which also runs scheduled callbacks, the BLE
# IRQs) exactly as sleep_ms does, and the timeout never passes the next
# tick. A link that cannot wake the poll (BLE: its IRQ queues the frames)
# caps the nap at 1 ms, so its latency stays what it was.

import time

from recyglide.device import Device
from recyglide.ticks import TICKS_MASK

PERIOD_MS = 10


def _all_closed(links):
    for link in links:
        if not link.closed:
            return False
    return True


def step(device, links, now):
    """One 100 Hz period at tick time `now`: the device tick, then the status
    push to every link when it is due. The board's loop and every emulator
    (cohaptics.emu) call this, so they cannot drift apart. Allocates
    nothing outside a servo table rebuild (Device.tick builds one slice per
    call): the status frame is the device's own buffer."""
    device.tick(now)
    if device.status_due(now):
        frame = device.status_frame(now)
        for link in links:
            link.send(frame)


def _waiter(links, period_ms):
    """(wait, cap_ms): the first link's wait(ms), which blocks until input
    or the timeout, or None; and the longest nap the other links allow."""
    wait = None
    cap = period_ms
    for link in links:
        w = getattr(link, "wait", None)
        if w is not None and wait is None:
            wait = w
        else:
            cap = 1  # it cannot wake the loop: look at it every ms, as before
    return wait, cap


def _nap(ms):
    time.sleep_ms(ms) if hasattr(time, "sleep_ms") else time.sleep(ms / 1000.0)


def loop(device, links, hal, period_ms=PERIOD_MS, until=None):
    """Run until every link has closed or until(now) is true."""
    # Bytecode on purpose (what it calls is native): the VM runs scheduled
    # callbacks and Ctrl-C on its jumps; a native loop would hold them off.
    wait, cap = _waiter(links, period_ms)  # once: the idle path allocates nothing
    nxt = hal.ticks_ms()
    while True:
        for link in links:
            link.service()
        now = hal.ticks_ms()
        late = hal.ticks_diff(now, nxt)
        if late >= 0:
            step(device, links, now)
            # Resynchronise after a stall instead of bursting catch-up ticks.
            nxt = (now if late > period_ms else nxt) + period_ms
            nxt &= TICKS_MASK  # keep it a small int (ticks wrap at 2**30)
            if until is not None and until(now):
                return
            if links and _all_closed(links):
                return
        elif wait is not None:
            wait(-late if -late < cap else cap)  # until input or the next tick
        else:
            _nap(1)


def main():
    from recyglide import auth, config
    from recyglide.hal_esp32 import Esp32Hal

    hal = Esp32Hal()
    fs = config.FileSystem()
    # A provisioned secret.key (cohaptics flash) makes authentication mandatory.
    device = Device(hal, fs, secret=auth.load_secret(fs))
    links = []  # type: list  # BLE and serial links (for the firmware type-check)
    try:
        from recyglide.link_ble import BleLink

        links.append(BleLink(device))
    except ImportError:
        pass
    try:
        import os

        os.stat("serial_link")  # the flag file `cohaptics flash --serial-link` writes
        from recyglide.link_serial import SerialLink

        links.append(SerialLink(device))
    except OSError:
        pass
    for link in links:
        link.start()
    try:
        loop(device, links, hal)
    except KeyboardInterrupt:
        # The host wants the REPL (mpremote). The hardware watchdog cannot be
        # stopped once started, so reboot once into maintenance mode instead.
        hal.safe()
        enter_maintenance()
    except Exception:
        hal.safe()
        raise
    finally:
        for link in links:
            link.stop()


MAINTENANCE_FLAG = "maintenance"


def enter_maintenance():
    import machine

    with open(MAINTENANCE_FLAG, "w") as f:
        f.write("1")
    machine.reset()


def maintenance_requested():
    """True once after enter_maintenance(): boot to the REPL, no watchdog."""
    import os

    try:
        os.remove(MAINTENANCE_FLAG)
        return True
    except OSError:
        return False
