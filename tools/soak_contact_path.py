"""Soak the contact's path bound (issue 22 §1): random sequences of allowed
setpoints and every servo-moving transition (STOP, the link watchdog,
config changes of contact_y, trims, pulse ranges, home, speeds, reboot),
the forward kinematics of the commanded pulses checked at every 10 ms tick
(tests/mp/contact_path.py, the suite's own probe, on the real firmware).

    python tools/soak_contact_path.py --moves 100000 [--seed 1000] [--jobs 2] [--micropython]

Prints one line per run of --per-run moves and a summary: the deepest point
past the contact line (bound: the depth cap + 0.3 mm), the largest excursion
outside the stroke, the fastest servo step over its limit, the largest miss
of the final setpoint. Exit status 1 if any bound was broken.
"""

import argparse
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
for sub in ("tests/mp", "firmware", "protocol"):
    sys.path.insert(0, os.path.join(ROOT, sub))

CAP_MM, DEPTH_TOL, STROKE_TOL = 4.0, 0.3, 0.05


def _micropython_run(seed, n):
    sys.path.insert(0, os.path.join(ROOT, "host"))
    from cohaptics.emu.mp_port import emulator_paths, find_micropython

    exe = find_micropython()
    env = dict(os.environ, MICROPYPATH=os.pathsep.join([*emulator_paths(exe), os.path.join(ROOT, "tests", "mp")]))
    code = "import contact_path as C\nprint(C.random_run(%d, %d))" % (seed, n)
    out = subprocess.run([exe, "-X", "heapsize=8M", "-c", code], capture_output=True, text=True, env=env, check=True)
    return tuple(float(v) for v in out.stdout.strip().strip("()").split(","))


def _one(args):
    seed, n, micropython = args
    if micropython:
        return seed, _micropython_run(seed, n)
    import contact_path as C

    return seed, C.random_run(seed, n)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--moves", type=int, default=100000)
    ap.add_argument("--per-run", type=int, default=500, help="moves per board (a fresh boot each run)")
    ap.add_argument("--seed", type=int, default=1000, help="first seed (runs take seed, seed + 1, ...)")
    ap.add_argument("--micropython", action="store_true", help="run the probe under the MicroPython unix port")
    ap.add_argument("--jobs", type=int, default=1, help="boards run in parallel processes")
    a = ap.parse_args(argv)
    import multiprocessing

    worst = [-1e9, 0.0, 0.0, 0.0]
    moves = ticks = runs = 0
    n_runs = -(-a.moves // a.per_run)  # each run does at least per_run moves
    pool = multiprocessing.Pool(a.jobs) if a.jobs > 1 else None
    work = [(a.seed + i, a.per_run, a.micropython) for i in range(n_runs)]
    results = pool.imap(_one, work) if pool else map(_one, work)
    try:
        for seed, row in results:
            worst = [max(w, v) for w, v in zip(worst, row[:4])]
            ticks += int(row[4])
            moves += int(row[5])
            runs += 1
            print("seed %d: deepest %.3f mm, outside %.3f mm, servo %.3f x limit, final miss %.3f mm"
                  % ((seed,) + tuple(row[:4])), flush=True)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
    finally:
        if pool:
            pool.terminate()
    ok = worst[0] <= CAP_MM + DEPTH_TOL and worst[1] <= STROKE_TOL and worst[2] <= 1.0 + 1e-9 and worst[3] <= 0.1
    print("%s: %d moves, %d ticks (%.1f h of board time), %d boards: deepest %.3f mm past the line (bound %.1f), "
          "%.3f mm outside the stroke, fastest servo step %.3f x its limit, final setpoint missed by %.3f mm"
          % ("PASS" if ok else "FAIL", moves, ticks, ticks / 360000.0, runs, worst[0], CAP_MM + DEPTH_TOL,
             worst[1], worst[2], worst[3]))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
