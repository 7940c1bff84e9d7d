"""The one bumble central core under both BLE-over-bumble clients: the SDK's
``bumble:`` transport (:mod:`cohaptics.device.bumble_transport`) and the
bleak backend (:mod:`cohaptics.ble.bleak_bumble_backend`).

Connecting (with the MTU exchange the OS stacks do on connect), tearing a
connection down, and watching it drop are written here once; each client
turns :class:`ConnectTimeout` / :class:`ConnectFailed` into its own errors
(the SDK's one-line errors, bleak's exceptions).
"""

from __future__ import annotations

import asyncio
from typing import Any, Callable

from bumble import hci
from bumble.device import Peer

__all__ = ["REQUEST_MTU", "ConnectTimeout", "ConnectFailed", "connect", "disconnect", "on_drop", "reason_name"]

REQUEST_MTU = 247  # asked for at connect; 23 (the minimum) is enough for every RecyGlide frame


class ConnectTimeout(Exception):
    """The controller gave up: nobody answered the connection request in time."""


class ConnectFailed(Exception):
    """The connection request failed for another reason (str: one line)."""


async def connect(device: Any, target: Any, timeout: float) -> Any:
    """Connect ``device`` (our bumble Device) to ``target``; the connection."""
    try:
        return await device.connect(target, timeout=timeout)
    except asyncio.CancelledError:
        raise
    except Exception as e:
        if "timeout" in type(e).__name__.lower() or isinstance(e, asyncio.TimeoutError):
            raise ConnectTimeout() from None
        raise ConnectFailed(one_line(e)) from None


async def open_peer(conn: Any, request_mtu: int = REQUEST_MTU) -> Any:
    """The GATT client of a new connection, after the ATT MTU exchange."""
    peer = Peer(conn)
    await peer.request_mtu(request_mtu)
    return peer


async def disconnect(conn: Any, timeout: float) -> None:
    """Ask the peer to disconnect; a failure or a timeout leaves it to the link."""
    try:
        await asyncio.wait_for(conn.disconnect(), timeout)
    except Exception:
        pass


def on_drop(conn: Any, callback: Callable[[Any, int], None]) -> None:
    """Call ``callback(conn, reason)`` when ``conn`` disconnects."""
    conn.on("disconnection", lambda reason, c=conn: callback(c, reason))


def reason_name(reason: int) -> str:
    return hci.HCI_Constant.error_name(reason)


def one_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__
