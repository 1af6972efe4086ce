"""Progress on stderr for long work (video frames, morph sweeps, batch items): one place, on tqdm.

>>> with progress(total=3, desc="frames", enabled=False) as bar:
...     for _ in range(3):
...         bar.update(1)
"""

from __future__ import annotations

import sys

__all__ = ["progress"]


def progress(total: int | None = None, desc: str = "", *, unit: str = "frame", enabled: bool = True,
             stream=None, initial: int = 0):
    """A tqdm bar on ``stream`` (default stderr); ``enabled=False`` gives a silent one.

    Parameters
    ----------
    total : int or None
        Number of steps (None: unknown, the bar shows a count and a rate).
    desc : str
        Label in front of the bar (e.g. ``"track"``).
    unit : str
        What one step is (``"frame"``, ``"sweep"``, ``"item"``).
    enabled : bool
        False: nothing is written (the object still counts, ``bar.n``).
    stream : file, optional
        Where to write (default ``sys.stderr``).
    initial : int
        Steps already done (a resumed run).

    Returns
    -------
    tqdm.tqdm
        Use as a context manager, or call ``update(n)`` and ``close()``.
    """
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, initial=initial, disable=not enabled,
                file=stream if stream is not None else sys.stderr, dynamic_ncols=True, smoothing=0.1,
                leave=True)
