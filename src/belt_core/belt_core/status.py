"""A controller's JSON status at its own rate, carrying every step of its window.

A controller node (and ``belt_control`` for the controllers it hosts) publishes one
``std_msgs/String`` status per ``steps`` control steps instead of one per step: a 1 kHz loop
then builds and publishes 50 JSON documents a second instead of 1,000 (the way ros2_control's
trajectory controller publishes its state at ``state_publish_rate``, not at the control rate).
Nothing a reader needs is lost: the document holds the window's steps column by column.

A document (``StatusWindow.doc``)::

    {"stamp_ns": ..., "status": ..., "source": ..., "u": ..., "du": ..., "solve_time_s": ...,
     "iterations": ..., "cost": ..., "slack": ..., "state_age_s": ..., "message": ...,
     "steps": n,
     "window": {"stamp_ns": [n values], "status": [...], ..., "message": [...]}}

The top-level fields are those of the window's last step, so a reader of the one-step
documents of earlier versions (or a person with ``ros2 topic echo``) sees what it saw before.
``expand(doc)`` turns either form back into one dict per step: bag readers and the probe see
per-step rows whatever the publishing rate.

ROS-free: the node shells publish ``json.dumps(window.doc())``.
"""

import math

# The per-step fields, in the order of ``StatusWindow.add``.
FIELDS = ('stamp_ns', 'status', 'source', 'u', 'du', 'solve_time_s', 'iterations', 'cost',
          'slack', 'state_age_s', 'message')
MAX_STEPS = 1000  # a window never holds more steps than this (bounds one document)


def steps_per_status(rate_hz, status_rate_hz):
    """Control steps per status document: round(rate / status_rate), at least 1 (a status
    rate at or above the control rate publishes every step)."""
    rate, status_rate = float(rate_hz), float(status_rate_hz)
    if not (math.isfinite(rate) and rate > 0.0):
        raise ValueError(f'rate_hz={rate_hz!r} must be a positive finite number')
    if not (math.isfinite(status_rate) and status_rate > 0.0):
        raise ValueError(f'status_rate_hz={status_rate_hz!r} must be a positive finite number')
    return int(min(MAX_STEPS, max(1, round(rate / status_rate))))


class StatusWindow:
    """The steps since the last document; ``add`` returns True when a document is due.

    Count-based, so a lockstep run publishes at the same steps every time."""

    def __init__(self, steps=1, first=None):
        self.steps = max(1, min(MAX_STEPS, int(steps)))
        # The first window may be shorter: controllers of one loop that all compute every
        # step then publish their documents at different steps, not all in one cycle.
        self._due = self.steps if first is None else max(1, min(self.steps, int(first)))
        self.rows = []
        self.documents = 0  # documents taken

    def add(self, stamp_ns, status, source, u, du, solve_time_s, iterations, cost, slack,
            state_age_s, message):
        """One step (the FIELDS); True when the window is full."""
        self.rows.append((stamp_ns, status, source, u, du, solve_time_s, iterations, cost,
                          slack, state_age_s, message))
        return len(self.rows) >= self._due

    def __len__(self):
        return len(self.rows)

    def doc(self):
        """The document of the steps so far (None when there are none); a new window."""
        rows, self.rows = self.rows, []
        self._due = self.steps
        if not rows:
            return None
        self.documents += 1
        out = dict(zip(FIELDS, rows[-1]))
        out['steps'] = len(rows)
        out['window'] = {name: list(col) for name, col in zip(FIELDS, zip(*rows))}
        return out


def expand(doc):
    """One dict per step of a status document (a one-step document of any version: [doc]).

    Hostile documents are expected (a status topic anyone can publish on): a window whose
    columns are missing, not lists or of different lengths gives the top-level step only."""
    if not isinstance(doc, dict):
        return []
    window = doc.get('window')
    if window is None and 'steps' not in doc:
        return [doc]
    cols = [window.get(name) for name in FIELDS] if isinstance(window, dict) else [None]
    if not all(isinstance(c, list) for c in cols) or len({len(c) for c in cols}) != 1 \
            or not cols[0]:
        return [{k: v for k, v in doc.items() if k not in ('window', 'steps')}]
    return [dict(zip(FIELDS, row)) for row in zip(*cols)]
