"""Shared fixtures.

``short_loop_cli_run``: ``minefish run missions/short_loop.yaml`` started once per test
session in a process of its own, so that it runs beside whatever the first test using
it does (the MAVLink equivalence test's lockstep run); the mission tests read the same
run afterwards, and the determinism test compares an in-process run with it.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

SHORT_LOOP = Path(__file__).resolve().parents[1] / "missions" / "short_loop.yaml"


class BackgroundRun:
    """A ``minefish run`` in a subprocess; :meth:`wait` gives its output directory."""

    def __init__(self, mission: Path, out: Path) -> None:
        self.out = out
        self._proc = subprocess.Popen(
            # the ideal profile: the regression baseline the in-process runs compare with
            [
                sys.executable,
                "-m",
                "minefish",
                "-q",
                "run",
                str(mission),
                "--profile",
                "ideal",
                "--out",
                str(out),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        self._err: str | None = None

    def wait(self, timeout_s: float = 900.0) -> Path:
        if self._err is None:
            _, self._err = self._proc.communicate(timeout=timeout_s)
        assert self._proc.returncode == 0, self._err
        assert (self.out / "summary.json").is_file(), self._err
        return self.out

    def stop(self) -> None:
        if self._proc.poll() is None:
            self._proc.kill()
            self._proc.communicate()


@pytest.fixture(scope="session")
def short_loop_cli_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[BackgroundRun]:
    run = BackgroundRun(SHORT_LOOP, tmp_path_factory.mktemp("short_loop_cli") / "run")
    yield run
    run.stop()
