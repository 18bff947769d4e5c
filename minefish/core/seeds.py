"""The held-out protocol: which seeds a change may be chosen on, and which only report.

Every campaign, benchmark and experiment draws its runs (and, where the world is
procedural, its worlds) from a seed. Seeds are split once, here:

* **development** seeds, ``0-4999``: the ones thresholds, gates and heuristics are
  chosen on. Look at them as often as you like.
* **held-out** seeds, ``100000-100999``: run to report, never to choose. A change that
  was tuned by looking at a held-out result makes every figure from that set
  meaningless; the README's headline figures are the held-out ones.

Seeds outside both ranges (for example the old campaign's 100-119, which a release's
fixes were made on) are allowed but counted as neither. :func:`parse_seeds` reads the
``--seeds`` option: ``dev`` or ``held-out`` (optionally with a count, ``held-out:40``
for the first 40), or explicit seeds (``100000-100039``, ``3``, ``1,4,7-9``).
"""

from __future__ import annotations

from typing import Literal

from minefish.core.errors import InvalidInputError

DEVELOPMENT = range(0, 5000)
HELD_OUT = range(100000, 101000)
SeedSet = Literal["development", "held_out", "mixed", "other"]
_NAMED = {"dev": DEVELOPMENT, "development": DEVELOPMENT, "held-out": HELD_OUT}
_SEEDS_FORMAT = "seeds must look like held-out:40, dev:20, 100000-100039, 7 or 1,4,7-9"


def parse_seeds(text: str) -> list[int]:
    """The seeds ``text`` names, sorted and without repeats (module docstring)."""
    head, _, count = text.strip().partition(":")
    if head in _NAMED:
        seeds = _NAMED[head]
        if not count:
            return list(seeds)
        try:
            n = int(count)
        except ValueError:
            raise InvalidInputError(_SEEDS_FORMAT, field="--seeds", value=text) from None
        if not 0 < n <= len(seeds):
            raise InvalidInputError(
                f"a count of {head} seeds must be 1-{len(seeds)}", field="--seeds", value=text
            )
        return list(seeds[:n])
    out: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part:
                a, b = (int(v) for v in part.split("-", 1))
                if b < a:
                    raise ValueError
                out.extend(range(a, b + 1))
            elif part:
                out.append(int(part))
    except ValueError:
        raise InvalidInputError(_SEEDS_FORMAT, field="--seeds", value=text) from None
    if not out or any(s < 0 for s in out):
        raise InvalidInputError("seeds must be non-negative", field="--seeds", value=text)
    return sorted(set(out))


def seed_set(seeds: list[int] | range) -> SeedSet:
    """Which side of the protocol ``seeds`` are on."""
    dev = sum(1 for s in seeds if s in DEVELOPMENT)
    held = sum(1 for s in seeds if s in HELD_OUT)
    n = len(seeds)
    if n and dev == n:
        return "development"
    if n and held == n:
        return "held_out"
    if dev or held:
        return "mixed"
    return "other"
