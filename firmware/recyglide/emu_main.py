# Emulated RecyGlide for the MicroPython unix port: the firmware's own device
# code behind the emulated hardware layer, on a real-time clock, talking the
# serial envelope over stdin/stdout (a pseudo-terminal in practice).
#
#   micropython -m recyglide.emu_main [config-dir]

import sys

from recyglide import app, auth, config
from recyglide.device import Device
from recyglide.hal_emu import WallClockHal
from recyglide.link_serial import SerialLink


def main(argv):
    root = argv[1] if len(argv) > 1 else ""
    hal = WallClockHal()  # no trace: a long-running emulator keeps the latest outputs
    fs = config.FileSystem(root) if root else None
    device = Device(hal, fs, secret=auth.load_secret(fs) if fs else None)
    link = SerialLink(device)
    link.start()
    try:
        app.loop(device, [link], hal)
    finally:
        link.stop()


main(sys.argv)
