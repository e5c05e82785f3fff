"""What the studies share (belt_sweep and its robustness study): progress line and CSV rows.

Its own module so that neither study imports the other for them (sweep.py and robustness.py
used to import each other).
"""

import csv
import math
import sys
import time


class Progress:
    """A small stderr progress line: 'belt_sweep: 3/12 points (25 %), 4.1 s, ~12 s left'."""

    def __init__(self, total, stream=None, min_interval=0.5):
        self.total = total
        self.done = 0
        self.stream = stream if stream is not None else sys.stderr
        self.t0 = time.monotonic()
        self.last = -math.inf
        self.min_interval = min_interval
        self.tty = bool(getattr(self.stream, 'isatty', lambda: False)())

    def update(self, n=1):
        self.done += n
        now = time.monotonic()
        if self.done < self.total and now - self.last < self.min_interval:
            return
        self.last = now
        el = now - self.t0
        left = el / self.done * (self.total - self.done) if self.done else math.nan
        width = 20
        fill = int(width * self.done / max(self.total, 1))
        line = (f'belt_sweep: [{"#" * fill}{"." * (width - fill)}] {self.done}/{self.total} '
                f'points ({100.0 * self.done / max(self.total, 1):.0f} %), {el:.1f} s'
                + (f', ~{left:.0f} s left' if self.done < self.total else ''))
        if self.tty:
            end = '\n' if self.done >= self.total else ''
            self.stream.write('\r' + line + end)
        else:
            self.stream.write(line + '\n')
        self.stream.flush()


def write_rows(path, rows, cols):
    """One row per dict in ``cols`` order; None -> empty cell; floats as repr (exact round
    trip). Returns ``path``."""
    with open(path, 'w', newline='', encoding='utf-8') as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow(['' if r.get(c) is None else r.get(c) for c in cols])
    return path
