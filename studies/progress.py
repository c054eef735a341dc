"""Progress of a study's long phases on the command line, as ``nocsforge generate`` shows it:
one tqdm bar per phase (its name, done / total, rate and the time left), on stderr.

A study's functions take a :data:`studies.config.Log`; :class:`ProgressLog` is one that also
asks for bars (``log.progress``) and prints its lines above them (``tqdm.write``), so the
functions stay silent of bars under a plain log (tests, the Python API) and nothing else
changes signature. :func:`phase_bar` gives a bar, or a stand-in that does nothing."""
from __future__ import annotations

import sys


class ProgressLog:
    """A study log with progress bars: lines on stderr, printed above any open bar."""

    progress = True

    def __call__(self, msg: str) -> None:
        from tqdm import tqdm

        tqdm.write(msg, file=sys.stderr)


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def set_postfix_str(self, s: str) -> None:
        pass

    def close(self) -> None:
        pass


def phase_bar(log, total: int, desc: str, unit: str = "run"):
    """A tqdm bar for ``total`` steps of the phase ``desc`` when ``log`` asks for progress, else
    a stand-in with the same ``update`` / ``set_postfix_str`` / ``close``."""
    if not getattr(log, "progress", False) or total <= 0:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True)
