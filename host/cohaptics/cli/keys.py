"""``cohaptics keys``: the key store's tracker keys (device keys come from ``flash``).

A tracker key lets a tracker bridge sign the hand poses it sends to
``cohaptics run --mocap udp:...`` (packet format CHP2). ``new`` records a
fresh key in the key store and prints, or writes with ``--out``, the key file
to copy to the bridge; keep that file as secret as the key store.
"""

from __future__ import annotations

import argparse
import os
import sys

from cohaptics.errors import ConfigError

EPILOG = """examples:
  cohaptics keys tracker new hand --out hand.key      # key file for the tracker bridge
  cohaptics keys tracker list
  cohaptics keys tracker remove hand
  python tools/udp_pose_sender.py --host 10.0.0.5 --port 9870 --key-file hand.key   # on the bridge
  cohaptics run --mocap udp:0.0.0.0:9870 --tracker hand ...                          # on this host
"""


def register(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("keys", help="tracker keys for authenticated hand poses", description=__doc__,
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    kinds = p.add_subparsers(dest="kind", metavar="KIND")
    t = kinds.add_parser("tracker", help="keys of tracker bridges", epilog=EPILOG,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    acts = t.add_subparsers(dest="action", metavar="ACTION")
    n = acts.add_parser("new", help="make a tracker key and print its key file")
    n.add_argument("name", help="a name for the tracker (letters, digits, '.', '_', '-')")
    n.add_argument("--out", metavar="FILE", help="write the key file here (mode 0600) instead of printing it")
    acts.add_parser("list", help="list tracker keys (names and ids, not secrets)")
    r = acts.add_parser("remove", help="forget a tracker key")
    r.add_argument("name")
    p.set_defaults(func=run, _parser=p)


def _write_key_file(path: str, text: str) -> None:
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    except FileExistsError:
        raise ConfigError("%s exists already: pick another --out file" % path) from None
    except OSError as e:
        raise ConfigError("cannot write %s: %s" % (path, e.strerror)) from None
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text + "\n")


def run(args: argparse.Namespace) -> int:
    from cohaptics.device import KeyStore
    from cohaptics.mocap.pose_auth import TrackerKey

    if args.kind != "tracker" or not args.action:
        raise ConfigError("say what to do, e.g. 'cohaptics keys tracker new NAME' (see 'cohaptics keys --help')")
    store = KeyStore()
    if args.action == "list":
        for ident, name in store.trackers():
            print("%s  %s" % (ident.hex(), name))
        return 0
    if args.action == "remove":
        store.remove_tracker(args.name)
        print("removed tracker key %r from %s" % (args.name, store.path), file=sys.stderr)
        return 0
    if args.out and os.path.lexists(args.out):
        raise ConfigError("%s exists already: pick another --out file" % args.out)
    key = TrackerKey(*store.new_tracker(args.name))
    if args.out:
        _write_key_file(args.out, key.key_file())
        print("tracker key %r (id %s) recorded in %s and written to %s: copy that file to the tracker "
              "bridge and keep it secret" % (key.name, key.id.hex(), store.path, args.out), file=sys.stderr)
    else:
        print("# tracker key %r (id %s), recorded in %s. Save the next line as the bridge's key file "
              "(e.g. %s.key, mode 0600) and keep it secret:" % (key.name, key.id.hex(), store.path, key.name),
              file=sys.stderr)
        print(key.key_file())
    print("# then run: cohaptics run --mocap udp:0.0.0.0:PORT --tracker %s" % key.name, file=sys.stderr)
    return 0
