# ESP32 hardware layer: two 50 Hz servos (PWM duty_ns), two coin vibration
# motors on PWM at another frequency (so the LEDC driver puts them on a
# different timer from the servos), the hardware watchdog, optional battery ADC.

import time

import micropython

from machine import ADC, PWM, WDT, Pin

SERVO_PINS = (25, 26)
MOTOR_PINS = (32, 33)
BATTERY_PIN = None  # e.g. 35 on boards with a divider; None: unknown
SERVO_HZ = 50
MOTOR_HZ = 20000  # above hearing, and a different LEDC timer from the servos
WDT_MS = 2000


class Esp32Hal:
    ticks_ms = staticmethod(time.ticks_ms)
    ticks_diff = staticmethod(time.ticks_diff)

    def __init__(self, wdt_ms=WDT_MS):
        # Servos start at centre; the device moves them home on its first tick.
        self.servos = [PWM(Pin(p), freq=SERVO_HZ, duty_ns=1500000) for p in SERVO_PINS]
        self.motors = [PWM(Pin(p), freq=MOTOR_HZ, duty_u16=0) for p in MOTOR_PINS]
        self.wdt = WDT(timeout=wdt_ms)
        self.adc = ADC(Pin(BATTERY_PIN)) if BATTERY_PIN is not None else None

    @micropython.native
    def servo(self, index, pulse_ns):
        self.servos[index].duty_ns(pulse_ns)

    @micropython.native
    def motor(self, index, pct):
        self.motors[index].duty_u16(pct * 65535 // 100)

    @micropython.native
    def feed(self):
        self.wdt.feed()

    def battery_pct(self):
        if self.adc is None:
            return 255
        # 1S LiPo through a 1:2 divider: 3.3 V .. 4.2 V -> 0 .. 100 %.
        mv = self.adc.read_uv() // 500
        pct = (mv - 3300) * 100 // 900
        return 0 if pct < 0 else (100 if pct > 100 else pct)

    def safe(self):
        # Motors off, servo pulses stopped: used on fatal errors.
        for m in self.motors:
            m.duty_u16(0)
        for s in self.servos:
            s.duty_ns(0)
