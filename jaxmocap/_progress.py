"""Progress bars on long work (tqdm on stderr), off where nobody watches.

A bar shows only when it is enabled and stderr is a terminal, so test captures, CI logs and
pipes stay clean; ``--no-progress`` turns it off on a terminal too. Without tqdm (it comes with
the ``cli`` extra) a silent stand-in is used. Messages go through :meth:`Progress.write`, which
prints them above the bar (or plainly, without one).
"""

from __future__ import annotations

import sys
from typing import Any

__all__ = ["Progress", "add_progress_option", "progress"]


class Progress:
    """A tqdm bar, or a silent stand-in with the same few methods (``update``, ``stage``,
    ``write``, ``close``; a context manager)."""

    def __init__(self, bar: Any | None):
        self._bar = bar

    @property
    def shown(self) -> bool:
        return self._bar is not None

    def update(self, n: int = 1) -> None:
        if self._bar is not None:
            self._bar.update(n)

    def stage(self, name: str) -> None:
        """Name the work now running (shown after the bar's description)."""
        if self._bar is not None:
            self._bar.set_postfix_str(name, refresh=True)

    def write(self, message: str, *, file=None) -> None:
        """Print ``message`` (stdout by default) without breaking the bar."""
        out = sys.stdout if file is None else file
        if self._bar is not None:
            self._bar.write(message, file=out)
        else:
            print(message, file=out, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _is_tty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # a closed or replaced stream
        return False


def progress(
    total: int | None, desc: str, *, unit: str = "stage", enabled: bool = True
) -> Progress:
    """A progress bar of ``total`` steps on stderr (see the module docstring for when it shows).

    Args:
        total: number of steps (``None``: unknown).
        desc: what is running (e.g. ``"demo"``).
        unit: what one step is (``"stage"``, ``"walk"``, ``"trial"``).
        enabled: ``False`` (``--no-progress``) for no bar even on a terminal.
    """
    if not (enabled and _is_tty(sys.stderr)):
        return Progress(None)
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm comes with the cli extra
        return Progress(None)
    return Progress(
        tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True, leave=False)
    )


def add_progress_option(parser) -> None:
    """``--no-progress`` on an argparse parser (dest ``no_progress``)."""
    parser.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bar (none is shown either when stderr is not a terminal)",
    )
