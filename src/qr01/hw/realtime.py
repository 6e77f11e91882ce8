"""Keeping slow I/O out of the control thread of ``qr01 fly``.

On the Pi a VL53L5CX frame is ~1.4 KB over I2C: ~130 ms at the bus's default 100 kHz, longer
than a mission tick (40 ms at 25 Hz); an MCAP chunk flush costs 30-60 ms every ~11 s. Both
ran in the control loop, so a slow bus or disk delayed the set-points. Here:

- :class:`ToFReader` reads a :class:`~qr01.ports.ToFSource` in its own thread and hands the
  loop the newest frame (a non-blocking ``poll``), stamped on the loop's clock with the time
  its read began (when the sensor had it ready), so that the node knows its age; frames are
  handed over in order, one that a newer one overtook before the loop took it is dropped
  and counted;
- :class:`ObserverThread` runs the run observers (the MCAP log) in a writer thread behind a
  bounded queue: when the disk stalls the queue fills and further messages are dropped and
  counted, the loop never waits;
- :class:`TickStats` keeps the loop's own account (tick intervals, frame ages) for
  ``summary.json``.

The device drivers block in C (ctypes releases the GIL) or in a socket, so the threads run
while the loop sleeps between ticks.
"""

from __future__ import annotations

import dataclasses
import queue
import threading
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from qr01.ports import (
    MissionRecord,
    RunObserver,
    ToFFrame,
    ToFSource,
)

Clock = Callable[[], float]
#: the reader's pause when the sensor has nothing ready (s): far below a frame period (67 ms),
#: and rare enough that polling the sensor's data-ready register costs the bus little
IDLE_S = 0.005
#: the reader's pause after a frame with a reason (a driver error), so a dead bus costs no CPU
ERROR_PAUSE_S = 0.02


class ToFReader:
    """A :class:`~qr01.ports.ToFSource` that reads another one in a thread.

    Parameters
    ----------
    source : ToFSource
        The sensor (``poll()`` may block for the whole bus transfer).
    clock : callable
        The loop's clock (s); frames are stamped with it.
    n_zones : int
        Zone count of the frames an exception in the driver turns into.
    """

    def __init__(self, source: ToFSource, clock: Clock, n_zones: int = 64):
        self.source, self.clock, self.n_zones = source, clock, n_zones
        self.read = 0  # frames the sensor delivered
        self.handed = 0  # frames the loop took
        self.superseded = 0  # frames overtaken by a newer one before the loop took them
        self.errors = 0  # exceptions from the driver (each became a frame with a reason)
        self.read_s: list[float] = []  # duration of each read that gave a frame (s)
        self._newest: ToFFrame | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="qr01-tof-reader", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            t_start = self.clock()
            try:
                frame = self.source.poll()
            except Exception as err:  # a driver's exception is data, never the loop's end
                self.errors += 1
                frame = ToFFrame.invalid(
                    f"ToF read failed: {type(err).__name__}: {err}", t_start, self.n_zones
                )
            if frame is None:
                self._idle()
                continue
            self.read_s.append(self.clock() - t_start)
            frame = dataclasses.replace(frame, timestamp_s=t_start)
            with self._lock:
                self.superseded += self._newest is not None
                self._newest = frame
                self.read += 1
            if not frame.ok:  # a failing bus answers at once: do not spin on it
                self._stop.wait(ERROR_PAUSE_S)

    def _idle(self) -> None:
        """Wait for the sensor: on its socket if it has one (the simulator's devices), else
        :data:`IDLE_S`."""
        wait = getattr(self.source, "wait", None)
        if wait is not None:
            wait(IDLE_S * 10)
        else:
            self._stop.wait(IDLE_S)

    def poll(self) -> ToFFrame | None:
        """The newest frame since the last poll (never blocks), or None."""
        with self._lock:
            frame, self._newest = self._newest, None
        self.handed += frame is not None
        return frame

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the thread (a read in progress finishes first, up to ``timeout_s``)."""
        self._stop.set()
        self.thread.join(timeout_s)

    def report(self) -> dict[str, Any]:
        """Counts and read durations for ``summary.json``."""
        return {
            "frames_read": self.read,
            "frames_handed": self.handed,
            "frames_superseded": self.superseded,
            "driver_errors": self.errors,
            "read_s": _quantiles(self.read_s),
        }


@dataclasses.dataclass(frozen=True)
class _Stop:
    pass


class ObserverThread(RunObserver):
    """Run observers in a writer thread behind a bounded queue.

    ``on_start`` runs in the caller's thread (the file is opened before the loop starts);
    ``on_frame`` and ``on_record`` are queued (the truth mapping copied, since the loop
    changes it right after; the status is immutable);
    ``on_finish`` drains the queue, stops the thread and then runs in the caller's thread.

    Parameters
    ----------
    observers : sequence of RunObserver
    max_queue : int
        Messages waiting at most; beyond it they are dropped and counted.
    """

    def __init__(self, observers: Sequence[RunObserver], max_queue: int):
        self.observers = list(observers)
        self.queue: queue.Queue[Any] = queue.Queue(maxsize=max_queue)
        self.queued = 0
        self.dropped = 0
        self.errors: list[str] = []
        self.max_depth = 0
        self.thread = threading.Thread(target=self._run, name="qr01-log-writer", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while True:
            item = self.queue.get()
            if isinstance(item, _Stop):
                return
            name, args = item
            for ob in self.observers:
                try:
                    getattr(ob, name)(*args)
                except Exception as err:  # a log that fails must not stop the flight
                    if len(self.errors) < 10:
                        self.errors.append(f"{type(ob).__name__}.{name}: {err}")

    def _put(self, name: str, args: tuple[Any, ...]) -> None:
        try:
            self.queue.put_nowait((name, args))
        except queue.Full:
            self.dropped += 1
            return
        self.queued += 1
        self.max_depth = max(self.max_depth, self.queue.qsize())

    def on_start(self, info: Any) -> None:
        for ob in self.observers:
            ob.on_start(info)

    def on_frame(self, t: float, frame: ToFFrame, leg: Any) -> None:
        self._put("on_frame", (t, frame, leg))

    def on_record(self, rec: MissionRecord) -> None:
        self._put("on_record", (rec,))

    def on_finish(self, result: Any, timeout_s: float = 30.0) -> None:
        self.queue.put(_Stop())  # blocking: the loop is over, everything queued is written
        self.thread.join(timeout_s)
        for ob in self.observers:
            ob.on_finish(result)

    def report(self) -> dict[str, Any]:
        """What the writer did, for ``summary.json``."""
        return {
            "queued": self.queued,
            "dropped": self.dropped,
            "max_queue_depth": self.max_depth,
            "queue_limit": self.queue.maxsize,
            "errors": list(self.errors),
        }


class TickStats:
    """The loop's account of its mission ticks and the age of the frames it used."""

    def __init__(self, period_s: float):
        self.period_s = period_s
        self.ticks: list[float] = []
        self.frame_age_s: list[float] = []

    def tick(self, t: float) -> None:
        self.ticks.append(t)

    def frame(self, t: float, frame: ToFFrame) -> None:
        self.frame_age_s.append(t - frame.timestamp_s)

    def intervals_s(self) -> np.ndarray:
        """Time between consecutive mission ticks (s)."""
        return np.diff(np.asarray(self.ticks, dtype=float))

    def report(self) -> dict[str, Any]:
        dt = self.intervals_s()
        late = int(np.sum(dt > 1.5 * self.period_s)) if len(dt) else 0
        return {
            "mission_ticks": len(self.ticks),
            "tick_period_s": self.period_s,
            "tick_interval_s": _quantiles(dt),
            "late_ticks": late,
            "frame_age_s": _quantiles(self.frame_age_s),
        }


def _quantiles(values: Any) -> dict[str, float | None]:
    """Median, 99th percentile and maximum (None when empty)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if not len(v):
        return {"n": 0, "median": None, "p99": None, "max": None}
    return {
        "n": len(v),
        "median": float(np.median(v)),
        "p99": float(np.percentile(v, 99)),
        "max": float(np.max(v)),
    }


__all__ = ["IDLE_S", "ObserverThread", "TickStats", "ToFReader"]
