# RecyGlide device core: frame handler, state machine and the 100 Hz tick.
#
# Hardware is reached only through `hal` (ticks_ms, ticks_diff, actuate(motor
# duties, servo pulses ns) once per tick, feed(), battery_pct()); the tick
# computes tick differences inline (recyglide.ticks' 2**30 wrap, the same on
# every port) rather than calling hal.ticks_diff. The hot path, handle() of a valid
# SETPOINT plus tick(), allocates nothing: tests run it under heap_lock().
# Its functions are @micropython.native: a bytecode frame above 11 words
# would come from the heap at every call (see cohaptics_protocol_core).
#
# Motion (PROTOCOL.md, Motion): every tick moves the commanded contact
# point (position, depth; 0.01 mm, depth < 0 above the contact line)
# towards its goal along a straight line in task space, at most
# contact_speed_mm_s (in |dpos| + |ddepth|), and maps that point through
# the servo table; the whole step is scaled so that the faster servo moves
# at most min(slew_deg_s, 60 deg per servo_ms_per_60deg). Home, STOP, the
# watchdog's safe state and boot rise to the home lift before travelling.
# So between two ticks the contact stays on the segment between two points
# of the envelope's box, never on the linkage's own curve. A config change
# that moves the contact (a table key: calibration, geometry, contact_y)
# builds its table in slices, one per main-loop pass (build_slice), while
# the OLD table drives the contact to the new home; only then the new table
# takes over, from the point the old pulses reach under the new config.
# Unbounded: the first pulse after power-up (the servos' position is
# unknown; they go to home on their own path), and a servo that cannot
# follow its own speed (servo_ms_per_60deg set faster than the servo is).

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
from recyglide.fivebar import ServoMap, stroke_to_xy
from recyglide.grid import DEPTH_BOTTOM, DEPTH_TOP, DEPTH_UNIT

try:  # the viper twin where the port compiles it; the codec's own otherwise
    from recyglide.fast import decode_setpoint_into
except (ImportError, SyntaxError):  # CPython, or a port without a native emitter
    from cohaptics_protocol_core import decode_setpoint_into
from recyglide.patterns import USER_DEFAULT_LOOPS, PatternBank, Player, threshold_map
from recyglide.ticks import TICKS_HALF, TICKS_MASK, ticks_add  # TICKS_MASK: app.loop imports it from here too

FW_VERSION = (0, 3, 0)
MAX_TICK_MS = 100  # motion budget cap after a stall, so a late tick cannot jump
BUILD_SLICE = 16  # solves a table rebuild may start per main-loop pass (fivebar.ServoMap.build_step)
_SCALE_TRIES = 6  # rescalings of a task step whose servo motion exceeds the joint limit
# Token bucket for commands that rebuild the servo table or write flash, so a
# flood of them cannot starve the 100 Hz path.
HEAVY_BURST = 8
HEAVY_REFILL_MS = 100

# Keys the servo table depends on: a change rebuilds it (heavy, rate-limited).
_GEOMETRY_KEYS = (
    P.CFG_S1_PULSE_MIN, P.CFG_S1_PULSE_MAX, P.CFG_S1_TRIM, P.CFG_S1_DIR, P.CFG_S1_NEUTRAL,
    P.CFG_S2_PULSE_MIN, P.CFG_S2_PULSE_MAX, P.CFG_S2_TRIM, P.CFG_S2_DIR, P.CFG_S2_NEUTRAL,
    P.CFG_AXIS_SEP, P.CFG_PROXIMAL, P.CFG_DISTAL, P.CFG_CONTACT_Y, P.CFG_US_PER_90,
)


def _grid_point(c, pos_hi, depth_hi):
    # (position, depth) mm -> 0.01 mm, in [0, pos_hi] x [DEPTH_TOP, depth_hi].
    p = int(c[0] * 100.0 + 0.5)
    d = int(c[1] * 100.0 + 0.5)
    return (0 if p < 0 else pos_hi if p > pos_hi else p,
            DEPTH_TOP if d < DEPTH_TOP else depth_hi if d > depth_hi else d)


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
        # Motion (see the header): points in 0.01 mm, pulses in ns.
        self.target = array("i", [0, 0])  # servo pulses of the goal
        self.pulse = array("i", [0, 0])  # servo outputs: the commanded point's pulses
        self.nxt = array("i", [0, 0])  # the next step's pulses (scratch)
        self.at = array("i", [0, 0])  # contact the goal commands (STATUS), after clamping
        self.goal_p = self.goal_d = 0  # where the contact is going
        self.cur_p = self.cur_d = 0  # the commanded contact point
        self.lift_first = True  # rise to the goal's depth before travelling
        self.resync = False  # the pulses are not yet the table's for the commanded point
        self.pending = None  # the table being built (build_slice), or None
        self.transit_p = self.transit_d = 0  # where the old table parks the contact meanwhile
        self.cfg = cfg
        self._boot_table(envelope)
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
        # The first pulse: home, from wherever the servos are (unbounded).
        self.cur_p = self.goal_p
        self.cur_d = self.goal_d
        self.pulse[0] = self.target[0]
        self.pulse[1] = self.target[1]
        self.tick(now)

    # configuration (float work allowed: not the 100 Hz path) -------------------
    def _boot_table(self, envelope):
        # The factory defaults' table now (its build feeds the watchdog);
        # a stored config with other table keys is checked (bounded: the
        # contact line's nodes) and then built in slices after boot, so a
        # bad stored config never holds the board for seconds.
        defaults = config.defaults(envelope)
        self.servos = ServoMap(defaults, self.hal.feed)
        self._settings(self.cfg)
        for k in _GEOMETRY_KEYS:
            if self.cfg[k] != defaults[k]:
                break
        else:
            return
        if self._check_table(self.cfg) is None:
            # Stored geometry the linkage cannot use: fall back to defaults
            # (the factory's, kept even if they fail the reach check).
            self.cfg = defaults
            self._settings(defaults)
            self.flags |= P.FLAG_CONFIG_DEFAULTED

    def _check_table(self, cfg):
        """Start rebuilding the servo table for cfg (build_slice builds it)
        and return it, or None, changing nothing, if the linkage cannot
        reach the contact line over the stroke with it (bounded work: one
        solve per line node). Float work: not the 100 Hz path."""
        try:
            servos = ServoMap(cfg, None, False)
            ok = servos.line_reachable(self.stroke_cap)
        except Exception:
            return None
        if not ok:
            return None
        self._begin_rebuild(servos)
        return servos

    def _begin_rebuild(self, new):
        # The old table drives the contact to where the new home is (its
        # pulses under the old calibration), lifted, and waits there.
        self.pending = new
        q = None
        if new.anchor is not None or new.solve(*stroke_to_xy(new.home_pos / 100.0, 0.0, new.geom)) is not None:
            q = new.solve_point(new.home_pos, new.home_depth)
        c = None if q is None else self.servos.contact_from_pulses(q[0], q[1])
        if c is None:  # no pulses for it yet: the same place on the stroke, as lifted past the new line
            x, y = stroke_to_xy(new.home_pos / 100.0, new.home_depth / 100.0, new.geom)
            c = (new.home_pos / 100.0, y - self.servos.geom.contact_y)
        # In the stroke, never past the old line while waiting.
        self.transit_p, self.transit_d = _grid_point(c, self.stroke_cap, 0)
        self._home()

    def build_slice(self):
        """One slice of a pending table build (the tick calls it after the
        actuator write while one is pending); the swap once it is built and
        the contact waits at the transit point. Float work, bounded by
        BUILD_SLICE solves plus one node."""
        new = self.pending
        if new is None:
            return
        if not new.build_step(BUILD_SLICE) or self.cur_p != self.goal_p or self.cur_d != self.goal_d:
            return
        self.pending = None
        c = new.contact_from_pulses(self.pulse[0], self.pulse[1])
        self.servos = new
        self._settings(self.cfg)
        self.resync = True  # walk the pulses onto the new table's first (see _move)
        # A narrower pulse range holds from this tick on (the transit point
        # put the pulses near the new table's, so this moves them little).
        for i in range(2):
            lo, hi = new.pulse_limits_ns(i)
            self.pulse[i] = lo if self.pulse[i] < lo else (hi if self.pulse[i] > hi else self.pulse[i])
        if c is not None:
            self.cur_p, self.cur_d = _grid_point(c, P.POS_MAX, DEPTH_BOTTOM)
        if self.state == P.STATE_ACTIVE:
            self._aim()
        else:
            self._home()

    def _settings(self, cfg):
        # Cheap keys, applied without touching the servo table.
        for servos in (self.servos, self.pending):
            if servos is not None:
                servos.home_pos = cfg[P.CFG_HOME_POS]
                servos.home_depth = -(cfg[P.CFG_HOME_LIFT] // 10)
        self.speed = cfg[P.CFG_CONTACT_SPEED]  # mm/s = um/ms
        joint = 60000 // cfg[P.CFG_SERVO_MS_PER_60]  # deg/s the servo itself can do
        slew = cfg[P.CFG_SLEW_DEG_S]
        self.joint_ns_ms = self.servos.max_step_ns(slew if slew < joint else joint, 1)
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
        self.state = STATE_ACTIVE
        if self._aim() or capped:
            self.flags |= FLAG_CLAMPED
        else:
            self.flags &= ~FLAG_CLAMPED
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
        if err == 0 and key in _GEOMETRY_KEYS and self._check_table(self.cfg) is None:
            err = P.ERR_CONFIG_CONFLICT
        if err:
            self.cfg[key] = old
            return err
        self._settings(self.cfg)
        if self.pending is not None and key not in _GEOMETRY_KEYS:
            self._begin_rebuild(self.pending)  # the new home may have moved: so does the transit point
        elif self.state != P.STATE_ACTIVE:
            self._home()  # home may have moved (home_pos, home_lift)
        return 0

    def _stop_all(self):
        self.player.stop()
        self.direct_on = False
        self.slot = 0
        self._home()

    @micropython.native
    def _home(self):
        # Goal home, rising first; while a table is built, the transit point.
        if self.pending is None:
            self.goal_p = self.servos.home_pos
            self.goal_d = self.servos.home_depth
        else:
            self.goal_p = self.transit_p
            self.goal_d = self.transit_d
        self.lift_first = True
        self.servos.pulses(self.goal_p, self.goal_d, self.target)
        self.servos.home_contact(self.at)

    @micropython.native
    def _aim(self):
        # Goal the last setpoint (straight there); FLAG_CLAMPED if the
        # workspace clamps it. While a table is built the contact waits at
        # the transit point and goes there after the swap.
        if self.pending is not None:
            return 0
        self.goal_p = self.position
        self.goal_d = self.depth * DEPTH_UNIT
        self.lift_first = False
        flag = self.servos.pulses(self.goal_p, self.goal_d, self.target)
        self.servos.contact(self.at)
        return flag

    @micropython.native
    def _move(self, dt):
        # One tick of motion: towards the goal (straight up first while
        # lift_first), at most speed * dt in |dpos| + |ddepth|, the whole
        # step shrunk until neither servo moves more than joint_ns_ms * dt.
        p = self.cur_p
        d = self.cur_d
        gp = self.goal_p
        gd = self.goal_d
        if self.lift_first:
            if d > gd:
                gp = p
            else:
                self.lift_first = False
        rp = gp - p
        rd = gd - d
        dist = (rp if rp >= 0 else -rp) + (rd if rd >= 0 else -rd)
        s = self.speed * dt // 10  # um/ms * ms -> 0.01 mm
        limit = self.joint_ns_ms * dt  # ns this tick, < 2**22
        if self.resync:
            self._catch_up(limit)
            return
        if dist == 0 or s <= 0:
            return
        nxt = self.nxt
        pulse = self.pulse
        np = gp
        nd = gd
        over = True
        for _ in range(_SCALE_TRIES):
            if s >= dist:
                s = dist
                np = gp
                nd = gd
            else:
                np = p + rp * s // dist
                nd = d + rd * s // dist
            self.servos.pulses(np, nd, nxt)
            a = nxt[0] - pulse[0]
            a = a if a >= 0 else -a
            b = nxt[1] - pulse[1]
            b = b if b >= 0 else -b
            a = a if a > b else b
            if a <= limit:
                over = False
                break
            # Shrink by limit / a, rounded down (in 1/1024: no product
            # reaches 2**30, so no long int on a 32-bit port).
            t = s * (limit // ((a >> 10) + 1)) >> 10
            s = t if t < s else s - 1
            if s <= 0:
                # Not even 0.01 mm fits: the pulses are not the table's for
                # the commanded point (a stall, a new table). Walk them there.
                self.resync = True
                self._catch_up(limit)
                return
        self.cur_p = np
        self.cur_d = nd
        if over:
            # Still too fast after every shrink (a servo at its pulse limit
            # on a clamped cell does not shrink with the step): walk the
            # pulses there within the limit instead.
            self.resync = True
            self._catch_up(limit)
            return
        pulse[0] = nxt[0]
        pulse[1] = nxt[1]

    @micropython.native
    def _catch_up(self, limit):
        # The pulses onto the table's for the commanded point, both servos
        # scaled alike (a straight line in joint space, a short one: the
        # two pulse pairs reach nearly the same point), the faster at most
        # limit ns this tick. Scaled in 1/1024 of us: products < 2**30.
        nxt = self.nxt
        pulse = self.pulse
        self.servos.pulses(self.cur_p, self.cur_d, nxt)
        a = nxt[0] - pulse[0]
        b = nxt[1] - pulse[1]
        m = a if a >= 0 else -a
        mb = b if b >= 0 else -b
        m = m if m > mb else mb
        if m <= limit:
            pulse[0] = nxt[0]
            pulse[1] = nxt[1]
            self.resync = False
            return
        r = limit // ((m >> 10) + 1)  # < 1024 * limit / m
        # Magnitudes, rounded down, then the sign: never more than limit.
        d = ((a if a >= 0 else -a) >> 10) * r >> 10 << 10
        pulse[0] += d if a >= 0 else -d
        d = ((b if b >= 0 else -b) >> 10) * r >> 10 << 10
        pulse[1] += d if b >= 0 else -d

    # 100 Hz path ---------------------------------------------------------------------
    @micropython.native
    def tick(self, now):
        """Advance patterns, move the contact, write actuators, feed the watchdog."""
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
        self._move(dt)
        hal.actuate(out, self.pulse)  # both motors, both servos: one call
        hal.feed()
        if self.pending is not None:
            self.build_slice()  # float work: only while a table is rebuilt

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
