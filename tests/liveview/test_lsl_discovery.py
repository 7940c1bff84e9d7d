"""``cohaptics run --lsl`` is found by another LSL program on this machine.

The outlets come from the real CLI in one process; a second process
resolves them the way LabRecorder or a default script does: liblsl's
default SessionID and ``resolve_streams()`` / ``StreamInlet`` with no
arguments. Its only setting is ``ResolveScope = machine``, so the test's own
queries stay on loopback (nothing leaves the machine); with the old
per-process SessionID it found nothing. The outlets' multicast responder
must be bound to 127.0.0.1 (what liblsl cannot confine, the data ports,
is stated in cohaptics.lsl and the README)."""

import importlib.util
import json
import os
import signal
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(importlib.util.find_spec("pylsl") is None, reason="needs the lsl extra")

READER = r"""
import json, sys, time
import pylsl
deadline = time.monotonic() + 120.0  # a bound for a loaded machine, not a window the test relies on
found = []
while not found and time.monotonic() < deadline:
    found = [s for s in pylsl.resolve_streams(1.0) if s.name() == "cohaptics.tcp"]
if not found:
    print(json.dumps({"found": []}))
    sys.exit(0)
names = sorted({s.name() for s in pylsl.resolve_streams(1.0) if s.name().startswith("cohaptics.")})
inlet = pylsl.StreamInlet(found[0])
samples = []
while len(samples) < 20 and time.monotonic() < deadline:
    x, ts = inlet.pull_sample(0.5)
    if x is not None:
        samples.append(x)
print(json.dumps({"found": names, "samples": len(samples), "session": found[0].session_id(),
                  "last": samples[-1] if samples else None}))
"""


def _udp_bound(pid, port):
    """Local addresses of the process's UDP sockets on ``port`` (from /proc)."""
    inodes = set()
    for fd in os.listdir("/proc/%d/fd" % pid):
        try:
            link = os.readlink("/proc/%d/fd/%s" % (pid, fd))
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    with open("/proc/net/udp") as f:
        for line in f.readlines()[1:]:
            cols = line.split()
            ip_hex, port_hex = cols[1].split(":")
            if cols[9] in inodes and int(port_hex, 16) == port:
                out.append(".".join(str(int(ip_hex[i:i + 2], 16)) for i in (6, 4, 2, 0)))
    return out


def test_lsl_local_streams_are_found_by_a_default_resolver_in_another_process(tmp_path):
    cfg = tmp_path / "lsl_api.cfg"
    cfg.write_text("[log]\nlevel = -1\n[multicast]\nResolveScope = machine\n")
    env = dict(os.environ, HOME=str(tmp_path), LSLAPICFG=str(cfg))
    run = subprocess.Popen([sys.executable, "-m", "cohaptics", "run", "--mocap", "sim", "--device", "emu:",
                            "--lsl", "--duration", "600"], cwd=str(tmp_path), env=dict(os.environ, HOME=str(tmp_path)),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        reader = subprocess.run([sys.executable, "-c", READER], cwd=str(tmp_path), env=env, capture_output=True,
                                text=True, timeout=300)
        responder = _udp_bound(run.pid, 16571)
    finally:
        run.send_signal(signal.SIGINT)
        out, err = run.communicate(timeout=120)
    got = json.loads(reader.stdout.strip().splitlines()[-1])
    assert got["found"], "no cohaptics stream found by a default resolver: %s" % reader.stderr[-500:]
    assert {"cohaptics.tcp", "cohaptics.d_ro", "cohaptics.cues"} <= set(got["found"])
    assert got["session"] == "default" and got["samples"] == 20 and len(got["last"]) == 3
    assert responder and set(responder) == {"127.0.0.1"}, responder
    assert run.returncode == 130, err[-500:]
