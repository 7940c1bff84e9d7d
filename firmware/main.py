# Boots the RecyGlide firmware on the ESP32 (copied to the board's root).
# After an mpremote interrupt the firmware reboots once into maintenance
# mode: no application, no hardware watchdog, just the REPL.
from recyglide import app

if app.maintenance_requested():
    print("RecyGlide: maintenance boot, REPL only")
else:
    app.main()
