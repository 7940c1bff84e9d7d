# RecyGlide device core: frame handler, state machine and the 100 Hz tick.
#
# Hardware is reached only through `hal` (ticks_ms, ticks_diff, actuate(motor
# duties, servo pulses ns) once per tick, feed(), battery_pct()); the tick
# computes tick differences inline (recyglide.ticks' 2**30 wrap, the same on
# every port) rather than calling hal.ticks_diff. The hot path, handle() of a valid
# SETPOINT plus tick(), allocates nothing: tests run it under heap_lock().
# Its functions are @micropython.native: a bytecode frame above 11 words
# would come from the heap at every call (see cohaptics_protocol_core).

from array import array

import cohaptics_protocol_core as P
from cohaptics_protocol_core import micropython  # the real module, or the CPython stand-in
# The 100 Hz path's protocol names, bound here: P.X in a native function is
# two dict lookups (the name P, then its attribute), a module global one.
from cohaptics_protocol_core import (
    AUTH_SUFFIX,
    ERR_BAD_SLOT,
    ERR_INTERNAL,
    ERR_TOO_LONG,
    ERR_TOO_SHORT,
    FLAG_AUTHENTICATED,
    FLAG_CLAMPED,
    MAX_FRAME,
    OP_AUTH_FIRST,
    OP_AUTH_LAST,
    OP_SETPOINT,
    STATE_ACTIVE,
    STATE_SAFE,
    UNAUTHENTICATED_OPS,
    VIB_KEEP,
    VIB_OFF,
)
from recyglide import config
from recyglide.fivebar import ServoMap

try:  # the viper twin where the port compiles it; the codec's own otherwise
    from recyglide.fast import decode_setpoint_into
except (ImportError, SyntaxError):  # CPython, or a port without a native emitter
    from cohaptics_protocol_core import decode_setpoint_into
from recyglide.patterns import USER_DEFAULT_LOOPS, PatternBank, Player, threshold_map
from recyglide.ticks import TICKS_HALF, TICKS_MASK, ticks_add  # TICKS_MASK: app.loop imports it from here too

FW_VERSION = (0, 2, 0)
MAX_TICK_MS = 100  # slew budget cap after a stall, so a late tick cannot jump
# Token bucket for commands that rebuild the servo table or write flash, so a
# flood of them cannot starve the 100 Hz path.
HEAVY_BURST = 8
HEAVY_REFILL_MS = 100

_GEOMETRY_KEYS = (
    P.CFG_S1_PULSE_MIN, P.CFG_S1_PULSE_MAX, P.CFG_S1_TRIM, P.CFG_S1_DIR, P.CFG_S1_NEUTRAL,
    P.CFG_S2_PULSE_MIN, P.CFG_S2_PULSE_MAX, P.CFG_S2_TRIM, P.CFG_S2_DIR, P.CFG_S2_NEUTRAL,
    P.CFG_AXIS_SEP, P.CFG_PROXIMAL, P.CFG_DISTAL, P.CFG_CONTACT_Y, P.CFG_HOME_POS,
    P.CFG_HOME_LIFT, P.CFG_US_PER_90, P.CFG_SLEW_DEG_S,
)


class Device:
    def __init__(self, hal, fs=None, caps_flags=0, secret=None, rng=None, envelope=None):
        """secret: (device_id, key) from auth.load_secret(); when given, only
        capabilities, status and the handshake work until authenticated.
        envelope: the factory envelope (default: read from fs, see
        config.load_envelope); no config may leave it."""
        self.hal = hal
        self.flags = 0
        if envelope is None:
            envelope, ok = config.load_envelope(fs)
            if not ok:
                self.flags |= P.FLAG_ENVELOPE_FAULT
        self.env = envelope
        self.stroke_cap = envelope["stroke"]
        self.depth_cap = envelope["depth_max"]
        self.store = config.ConfigStore(fs, envelope) if fs is not None else None
        cfg, patterns, ok = self.store.load() if self.store else (config.defaults(envelope), [], True)
        if not ok:
            self.flags |= P.FLAG_CONFIG_DEFAULTED
        self.bank = PatternBank()
        try:
            self.bank.from_list(patterns)
        except Exception:
            self.flags |= P.FLAG_CONFIG_DEFAULTED
        self.player = Player(self.bank)  # ticks_diff inline: the 2**30 wrap of every port
        self.cfg = cfg
        if self._configure(cfg):
            # Stored geometry the linkage cannot use: fall back to defaults
            # (the factory's, kept even if they fail the reach check).
            self.cfg = config.defaults(envelope)
            self._configure(self.cfg, False)
            self.flags |= P.FLAG_CONFIG_DEFAULTED
        self.auth = None
        if secret is not None:
            from recyglide.auth import Auth

            self.auth = Auth(secret[0], secret[1], hal.ticks_diff, rng)
            caps_flags |= P.CAP_AUTH | P.CAP_AUTH_REQUIRED
        self.caps = P.encode_caps_payload(FW_VERSION, caps_flags | (P.CAP_PERSIST if fs is not None else 0),
                                          stroke=self.stroke_cap, depth_max=self.depth_cap)
        self.trusted = True  # the frame being handled may actuate
        self.heavy_tokens = HEAVY_BURST
        self.sp = [0, 0, 0, 0]  # seq, position, depth, vib scratch for the decoder
        self.target = array("i", [0, 0])  # servo targets, ns
        self.pulse = array("i", [0, 0])  # servo outputs after slew, ns
        self.at = array("i", [0, 0])  # contact the targets command (STATUS), after clamping
        self.mix = bytearray(2)  # pattern intensities before thresholds
        self.out = bytearray(2)  # motor duties written
        self.state = P.STATE_IDLE
        self.seq = 0
        self.position = 0
        self.depth = 0
        self.slot = 0
        self.frame_errors = 0
        self.envelope_errors = 0
        self.direct_on = False
        self.direct_until = 0
        self.direct_timed = False
        self.direct = bytearray(2)
        self.status_buf = bytearray(P.STATUS_LEN)
        self.err_buf = bytearray(4)  # ERROR reply when the heap is exhausted
        self.internal_errors = 0  # faults handle() caught (e.g. MemoryError)
        now = hal.ticks_ms()
        # Uptime as seconds + ms, advanced by the tick: ticks_diff from boot
        # would wrap after 6.2 days, and one ms counter would outgrow a small int.
        self.up_s = 0
        self.up_ms = 0
        self.last_rx = now
        self.last_tick = now
        self.last_status = now
        self.last_refill = now
        self._home()
        self.pulse[0] = self.target[0]
        self.pulse[1] = self.target[1]
        self.tick(now)

    # configuration (float work allowed: not the 100 Hz path) -------------------
    def _configure(self, cfg, check=True):
        """Rebuild the servo lookup table (float work, ~10-150 ms here, seconds
        on an ESP32, so the build feeds the watchdog): geometry, calibration
        and slew keys only. With check, refuse (and change nothing) unless
        the linkage reaches the contact line over the stroke."""
        try:
            servos = ServoMap(cfg, self.hal.feed)
            step = servos.max_step_ns(cfg[P.CFG_SLEW_DEG_S], 1)
        except Exception:
            return P.ERR_CONFIG_CONFLICT
        if check and not servos.line_reachable(self.stroke_cap):
            return P.ERR_CONFIG_CONFLICT
        self.servos = servos
        self.step_per_ms = step
        self._settings(cfg)
        return 0

    def _settings(self, cfg):
        # Cheap keys, applied without touching the servo table.
        self.timeout = cfg[P.CFG_LINK_TIMEOUT_MS]
        self.status_period = cfg[P.CFG_STATUS_PERIOD_MS]
        self.thr1 = cfg[P.CFG_M1_THRESHOLD]
        self.thr2 = cfg[P.CFG_M2_THRESHOLD]

    # frames -----------------------------------------------------------------------
    @micropython.native
    def handle(self, buf, n):
        """Handle the command in buf[0:n]. Returns the reply frame, or None
        for an accepted SETPOINT. Never raises."""
        verified = False
        try:
            if self.auth is not None:
                # Error precedence on an authenticated board (PROTOCOL.md,
                # Sealed frames): size, handshake, read-only, session, tag,
                # counter, then the command's own checks (tagged replies).
                if n == 0 or n > MAX_FRAME:
                    return self._error(buf, n, ERR_TOO_SHORT if n == 0 else ERR_TOO_LONG)
                op = buf[0]
                if OP_AUTH_FIRST <= op <= OP_AUTH_LAST:
                    return self._auth_command(buf, n)
                self.trusted = False
                if n == 2 and op in UNAUTHENTICATED_OPS:
                    return self._command(buf, n)
                err = self.auth.verify(buf, n)
                if err:
                    if self.auth.ended:
                        self._session_ended()
                    elif self.auth.cmac is None:
                        self.flags &= ~FLAG_AUTHENTICATED  # its counter ran out
                    return self._error(buf, n, err)
                self.trusted = True
                verified = True
                # Replies confirming a sealed command carry a tag (Sealed events).
                r = self._dispatch(buf, n - AUTH_SUFFIX)
                return None if r is None else self.auth.seal_reply(r)
            return self._dispatch(buf, n)
        except Exception:  # MemoryError too: a full heap must not kill the link
            self.internal_errors += 1
            r = self._error(buf, n, ERR_INTERNAL)
            # A verified command gets its answer tagged like any other reply,
            # from preallocated buffers (the heap may be full).
            return self.auth.seal_error_into(r) if verified else r

    @micropython.native
    def _dispatch(self, buf, n):
        # A plain (or verified and unsealed) command in buf[0:n].
        if n >= 1 and buf[0] == OP_SETPOINT:
            err = decode_setpoint_into(buf, n, self.sp)
            if err == 0:
                err = self._apply_setpoint()
                if err == 0:
                    return None
            return self._error(buf, n, err)
        return self._command(buf, n)

    def _auth_command(self, buf, n):
        op = buf[0]
        now = self.hal.ticks_ms()
        if op == P.OP_AUTH_HELLO and n == P.AUTH_HELLO_LEN:
            err, reply = self.auth.hello(buf[1], bytes(buf[2:n]), now)
        elif op == P.OP_AUTH_PROVE and n == P.AUTH_PROVE_LEN:
            err, reply = self.auth.prove(buf[1], bytes(buf[2:n]), now)
        elif op in (P.OP_AUTH_HELLO, P.OP_AUTH_PROVE):
            err = P.ERR_TOO_SHORT if n < (P.AUTH_HELLO_LEN if op == P.OP_AUTH_HELLO else P.AUTH_PROVE_LEN) else P.ERR_TOO_LONG
        else:
            err = P.ERR_UNKNOWN_OPCODE
        if err:
            return self._error(buf, n, err)
        if self.auth.session:
            self.flags |= P.FLAG_AUTHENTICATED
        else:
            self.flags &= ~P.FLAG_AUTHENTICATED
        return reply

    def link_reset(self):
        """The link layer saw a disconnect or a new central: drop the session."""
        if self.auth is not None:
            self.auth.reset()
            self.flags &= ~P.FLAG_AUTHENTICATED

    def _session_ended(self):
        # MAX_BAD_TAGS bad tags: someone is guessing. The session is gone, so
        # go safe now rather than after the watchdog, and back off hellos.
        self.auth.ended = False
        now = self.hal.ticks_ms()
        self.auth.strike(now)
        self.flags &= ~P.FLAG_AUTHENTICATED
        self._enter_safe(now)

    @micropython.native
    def _refill(self, now):
        # Called every tick: a full bucket keeps last_refill current, so the
        # stamp is never old enough for ticks_diff to wrap (2**29 ms).
        if self.heavy_tokens >= HEAVY_BURST:
            self.last_refill = now
            return
        d = (now - self.last_refill) & TICKS_MASK  # ticks_diff inline
        if d >= TICKS_HALF:  # a stamp older than the wrap: refilled long since
            d = HEAVY_BURST * HEAVY_REFILL_MS
        if d >= HEAVY_REFILL_MS:
            t = self.heavy_tokens + d // HEAVY_REFILL_MS
            self.heavy_tokens = t if t < HEAVY_BURST else HEAVY_BURST
            self.last_refill = now

    def _heavy_allowed(self, now):
        self._refill(now)
        if self.heavy_tokens <= 0:
            return False
        self.heavy_tokens -= 1
        return True

    def _error(self, buf, n, code):
        if self.frame_errors < 0xFFFF:
            self.frame_errors += 1
        seq = buf[1] if n > 1 else 0
        op = buf[0] if n else 0
        try:
            return P.encode_error(seq, code, op)
        except MemoryError:
            # No heap: answer from the preallocated frame (valid until the
            # next error; the links send it before handling another frame).
            e = self.err_buf
            e[0] = P.EV_ERROR
            e[1] = seq
            e[2] = code
            e[3] = op
            return e

    @micropython.native
    def _apply_setpoint(self):
        sp = self.sp
        vib = sp[3]
        if vib != VIB_OFF and vib != VIB_KEEP and self.bank.count(vib) == 0:
            return ERR_BAD_SLOT
        now = self.hal.ticks_ms()
        self.last_rx = now
        self.seq = sp[0]
        # The factory envelope caps stroke and depth before the workspace does.
        pos = sp[1]
        depth = sp[2]
        capped = False
        if pos > self.stroke_cap:
            pos = self.stroke_cap
            capped = True
        if depth > self.depth_cap:
            depth = self.depth_cap
            capped = True
        self.position = pos
        self.depth = depth
        if self.servos.pulses(pos, depth, self.target) or capped:
            self.flags |= FLAG_CLAMPED
        else:
            self.flags &= ~FLAG_CLAMPED
        self.servos.contact(self.at)
        self.state = STATE_ACTIVE
        if vib == VIB_OFF:
            self.player.stop()
            self.direct_on = False
            self.slot = 0
        elif vib != VIB_KEEP:
            self.direct_on = False
            self.player.ensure(vib, now)
            self.slot = vib
        return 0

    def _command(self, buf, n):
        try:
            op, seq, args = P.decode_command(bytes(buf[:n]))
        except P.ProtocolError as e:
            return self._error(buf, n, e.code)
        now = self.hal.ticks_ms()
        err = 0
        reply = None
        heavy = op == P.OP_SAVE_CONFIG or (op == P.OP_SET_CONFIG and args[0] in _GEOMETRY_KEYS)
        if heavy and not self._heavy_allowed(now):
            return self._error(buf, n, P.ERR_RATE_LIMITED)
        if op == P.OP_VIBRATE:
            self.player.stop()
            self.slot = 0
            self.direct[0] = args[0]
            self.direct[1] = args[1]
            self.direct_on = True
            self.direct_timed = args[2] > 0
            self.direct_until = ticks_add(now, args[2])  # stays a small int across the wrap
        elif op == P.OP_PLAY:
            loops = -1 if args[2] == P.LOOPS_DEFAULT else args[2]
            err = self.player.play(args[0], args[1], loops, now)
            if err == 0:
                self.direct_on = False
                self.slot = args[0]
        elif op == P.OP_DEFINE:
            err = self._define(buf, args)
        elif op == P.OP_STOP:
            self._stop_all()
            self.state = P.STATE_IDLE
        elif op == P.OP_GET_CONFIG:
            reply = P.encode_config_value(seq, args[0], self.cfg[args[0]])
        elif op == P.OP_SET_CONFIG:
            err = self._set_config(args[0], args[1])
        elif op == P.OP_SAVE_CONFIG:
            err = self.store.save(self.cfg, self.bank.to_list()) if self.store else P.ERR_STORAGE
        elif op == P.OP_GET_CAPS:
            reply = P.encode_caps(seq, self.caps)
        elif op == P.OP_GET_STATUS:
            # The reply echoes the request's seq; an unauthenticated request
            # must not become the "last accepted" seq of later statuses.
            keep = self.seq
            self.seq = seq
            reply = bytes(self.status_frame(now))
            if not self.trusted:
                self.seq = keep
        # HEARTBEAT needs nothing beyond refreshing the link watchdog below.
        if err:
            return self._error(buf, n, err)
        if self.trusted:
            # Only frames that may actuate keep the link watchdog quiet.
            self.last_rx = now
            self.seq = seq
            if self.state == P.STATE_SAFE:
                self.state = P.STATE_IDLE
        return reply if reply is not None else P.encode_ack(seq, op)

    def _define(self, buf, args):
        # The codec has checked slot, sizes and segment values; here only the
        # upload's order and total can be wrong, and are checked before any
        # segment is staged, so a refused chunk changes nothing.
        slot, total, first, loops, segs = args
        bank = self.bank
        if first == 0:
            err = bank.begin(slot, total, USER_DEFAULT_LOOPS if loops == P.LOOPS_DEFAULT else loops)
            if err:
                return err
        else:
            pslot, remaining = bank.pending()
            if pslot != slot or first + remaining != total:
                return P.ERR_PATTERN_ORDER
        return bank.put_chunk(slot, first, buf, P.DEFINE_HEADER, len(segs))

    def _set_config(self, key, value):
        # Refused, never clamped later: outside the factory envelope, or a
        # config that contradicts itself or cannot reach the contact line.
        err = P.check_envelope(self.env, key, value)
        if err:
            return err
        old = self.cfg[key]
        self.cfg[key] = value
        err = P.check_config_set(self.cfg, self.env)
        if err == 0 and key in _GEOMETRY_KEYS:
            err = self._configure(self.cfg)
        if err:
            self.cfg[key] = old
            return err
        if key not in _GEOMETRY_KEYS:
            self._settings(self.cfg)
            return 0
        # A narrower pulse range must hold from the next tick, not after slew.
        for i in range(2):
            lo, hi = self.servos.pulse_limits_ns(i)
            self.pulse[i] = lo if self.pulse[i] < lo else (hi if self.pulse[i] > hi else self.pulse[i])
        if self.state == P.STATE_ACTIVE:
            self.servos.pulses(self.position, self.depth, self.target)
            self.servos.contact(self.at)
        else:
            self._home()
        return 0

    def _stop_all(self):
        self.player.stop()
        self.direct_on = False
        self.slot = 0
        self._home()

    @micropython.native
    def _home(self):
        self.servos.home(self.target)
        self.servos.home_contact(self.at)

    # 100 Hz path ---------------------------------------------------------------------
    @micropython.native
    def tick(self, now):
        """Advance patterns, apply slew, write actuators, feed the watchdog."""
        hal = self.hal
        # ticks_diff inline (recyglide.ticks: the 2**30 wrap of every port)
        dt = (now - self.last_tick) & TICKS_MASK
        if dt >= TICKS_HALF:
            dt = 0  # the clock went back: no time passes
        self.last_tick = now
        u = self.up_ms + dt
        if u >= 1000:
            self.up_s += u // 1000
            u %= 1000
        self.up_ms = u
        if dt > MAX_TICK_MS:
            dt = MAX_TICK_MS
        if self.state != STATE_SAFE:
            d = (now - self.last_rx) & TICKS_MASK
            if d < TICKS_HALF and d > self.timeout:
                self._enter_safe(now)
        self._refill(now)
        if self.auth is not None:
            self.auth.tick(now)
        mix = self.mix
        if self.direct_on:
            if self.direct_timed and ((now - self.direct_until) & TICKS_MASK) < TICKS_HALF:
                self.direct_on = False
                mix[0] = 0
                mix[1] = 0
            else:
                mix[0] = self.direct[0]
                mix[1] = self.direct[1]
        else:
            self.player.tick(now, mix)
        out = self.out
        out[0] = threshold_map(mix[0], self.thr1)
        out[1] = threshold_map(mix[1], self.thr2)
        step = self.step_per_ms * dt
        pulse = self.pulse
        target = self.target
        for i in range(2):
            p = pulse[i]
            t = target[i]
            if t > p + step:
                p += step
            elif t < p - step:
                p -= step
            else:
                p = t
            pulse[i] = p
        hal.actuate(out, pulse)  # both motors, both servos: one call
        hal.feed()

    def _enter_safe(self, now):
        # Link lost: contact home, a short cue, then motors off (the cue slot
        # plays once and ends with both motors at 0).
        self.state = P.STATE_SAFE
        self.flags |= P.FLAG_LINK_LOST
        self.direct_on = False
        self._home()
        self.player.play(P.SLOT_LINK_LOST, 100, 1, now)
        self.slot = P.SLOT_LINK_LOST

    # status ----------------------------------------------------------------------------
    @micropython.native
    def status_due(self, now):
        # Pushes keep to their own grid (last + period), not to the tick that
        # sent the last one: a tick 1 ms late would otherwise make the next
        # gap period - 1 and skip a push. More than a period behind (a stall,
        # a new period) or a stamp older than the tick wrap: restart the grid.
        period = self.status_period
        if period == 0:
            return False
        d = (now - self.last_status) & TICKS_MASK  # ticks_diff inline
        if d >= TICKS_HALF:
            d = -1
        if d >= period or d < 0:
            self.last_status = now if d >= period + period or d < 0 else ticks_add(self.last_status, period)
            return True
        return False

    def status_frame(self, now):
        a = self.auth
        if a is not None and a.cmac is not None:
            # In a session every STATUS is sealed (no allocation: pushed
            # statuses are on the 100 Hz path).
            return a.seal_status(self.seq, self.state, self.flags, self.at[0], self.at[1], self.mix[0],
                                 self.mix[1], self.slot, self.frame_errors, self.envelope_errors,
                                 self.hal.battery_pct(), self.up_s, self.up_ms)
        P.pack_status_into(
            self.status_buf, self.seq, self.state, self.flags, self.at[0], self.at[1],
            self.mix[0], self.mix[1], self.slot, self.frame_errors, self.envelope_errors,
            self.hal.battery_pct(), self.up_s * 1000 + self.up_ms,
        )
        return self.status_buf
