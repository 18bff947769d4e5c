"""A simulator server in a thread of this process, for tests and experiments.

``minefish hil sim`` runs :class:`~hil.mavlink.server.SimServer` in its own process; a
test that wants many short sessions can save the start-up by serving from a thread
(lockstep makes the two ends take turns anyway, so the GIL costs nothing).
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator
from typing import Any

from hil.mavlink.server import ServeOptions, SimServer, SimSetup
from hil.mavlink.transport import TcpAddress


@contextlib.contextmanager
def served(
    setup: SimSetup, options: ServeOptions | None = None, join_timeout_s: float = 10.0
) -> Iterator[tuple[str, dict[str, Any]]]:
    """``(url, figures)``: a session on a free loopback port; ``figures`` fills in when
    the session ends (the autonomy disconnected). The thread is joined on exit."""
    server = SimServer(setup, TcpAddress("127.0.0.1", 0), options or ServeOptions())
    figures: dict[str, Any] = {}
    errors: list[BaseException] = []

    def serve() -> None:
        try:
            figures.update(server.serve())
        except BaseException as exc:  # handed to the caller below
            errors.append(exc)

    thread = threading.Thread(target=serve, name="hil-sim", daemon=True)
    thread.start()
    try:
        yield server.address.url, figures
    finally:
        thread.join(join_timeout_s)
        if thread.is_alive():  # the autonomy never connected or disconnected
            server.close()
            thread.join(join_timeout_s)
    if errors:
        raise errors[0]
