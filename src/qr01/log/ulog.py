"""PX4's flight log (ULog, ``.ulg``) as numpy arrays, through ``pyulog``.

PX4's logger writes one ULog per session into its working folder (``log/<date>/*.ulg``).
:func:`load_ulog` reads the topics asked for into plain arrays: one mapping per topic, with
``t`` (PX4's clock, s since boot: in SITL lockstep that is the simulator's time) and every
field under PX4's own name (array fields as ``name[i]``; :meth:`UlogData.vector` stacks them).
Values stay in PX4's frames and units (local NED, m, m/s, rad); converting to world ENU is
the caller's job (the simulation side knows the frames, ``log/`` does not).

The topics QR01 reads (checked in the logs of PX4 main 02e73e3 with the default
``SDLOG_PROFILE``): ``vehicle_local_position`` (EKF2's estimate: ``x, y, z, vx, vy, vz``
NED, ``ref_lat, ref_lon, ref_alt`` of its origin), ``estimator_innovations`` (EKF2's
innovations: ``gps_hpos[2]``, ``gps_vpos``, ``gps_hvel[2]``, ``gps_vvel``, ``baro_vpos``,
``mag_field[3]``, ``heading`` and more), ``vehicle_status``, ``vehicle_land_detected`` and
``trajectory_setpoint`` (the offboard set-points as PX4 took them).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

#: the topics :func:`load_ulog` reads by default
DEFAULT_TOPICS = (
    "vehicle_local_position",
    "estimator_innovations",
    "vehicle_status",
    "vehicle_land_detected",
    "trajectory_setpoint",
)


class UlogError(ValueError):
    """The file is missing or is not a readable ULog; the message says which."""


@dataclass
class UlogData:
    """The topics of one ULog as arrays.

    Attributes
    ----------
    path : Path
    topics : dict of str to dict of str to ndarray
        Topic name -> field name -> values, shape (n,), with ``t`` the sample time (s on PX4's
        clock); instance 0 of each topic (EKF2's primary estimator).
    params : dict of str to float
        PX4's parameters at the start of the log.
    info : dict of str to object
        The log's information messages (``ver_sw``, ``sys_name``, ...).
    messages : list of str
        PX4's logged console messages, as ``"t_s level text"``.
    available : list of str
        The topics read that have samples (every topic the file has when ``topics`` was
        None).
    """

    path: Path
    topics: dict[str, dict[str, NDArray[np.float64]]]
    params: dict[str, float] = field(default_factory=dict)
    info: dict[str, object] = field(default_factory=dict)
    messages: list[str] = field(default_factory=list)
    available: list[str] = field(default_factory=list)

    def has(self, topic: str) -> bool:
        """Whether ``topic`` was read and has samples."""
        return topic in self.topics and len(self.topics[topic]["t"]) > 0

    def vector(self, topic: str, name: str, n: int) -> NDArray[np.float64]:
        """The array field ``name[0..n-1]`` of ``topic`` stacked, shape (samples, n).

        Raises
        ------
        KeyError
            When the topic or a field is missing.
        """
        fields = self.topics[topic]
        return np.column_stack([fields[f"{name}[{i}]"] for i in range(n)])


def load_ulog(path: Path | str, topics: Sequence[str] | None = DEFAULT_TOPICS) -> UlogData:
    """Read ``topics`` of the ULog at ``path`` into numpy arrays.

    Parameters
    ----------
    path : Path or str
        A ``.ulg`` file (a log cut short by a stop is read up to where it ends).
    topics : sequence of str or None
        Topic names; those the log does not have are left out of :attr:`UlogData.topics`.
        None reads every topic (slow on a long log).

    Raises
    ------
    UlogError
        When the file does not exist or cannot be parsed.
    """
    from pyulog import ULog

    path = Path(path)
    if not path.is_file():
        raise UlogError(f"no ULog at {path}")
    try:
        ulog = ULog(str(path), None if topics is None else list(topics))
    except Exception as err:  # pyulog raises several kinds on a damaged file
        raise UlogError(f"{path} is not a readable ULog: {err}") from None
    out: dict[str, dict[str, NDArray[np.float64]]] = {}
    for d in sorted(ulog.data_list, key=lambda d: (d.name, d.multi_id)):
        if d.name in out:
            continue  # instance 0 only
        cols = {k: np.asarray(v, dtype=float) for k, v in d.data.items() if not k.startswith("_")}
        cols["t"] = np.asarray(d.data["timestamp"], dtype=float) * 1e-6
        out[d.name] = cols
    messages = [
        f"{m.timestamp * 1e-6:.3f} {m.log_level_str()} {m.message}" for m in ulog.logged_messages
    ]
    available = sorted(out)
    return UlogData(
        path,
        out,
        {k: float(v) for k, v in ulog.initial_parameters.items()},
        dict(ulog.msg_info_dict),
        messages,
        available,
    )


def list_topics(path: Path | str) -> list[str]:
    """Every topic the ULog at ``path`` has samples of (reads the whole file).

    Raises
    ------
    UlogError
    """
    return load_ulog(path, topics=None).available


def interp_columns(
    t_from: NDArray[np.float64], values: NDArray[np.float64], t_to: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Linear interpolation of each column of ``values`` (shape (n, k), sampled at ``t_from``)
    onto ``t_to``; NaN outside ``t_from``'s span. Shape (len(t_to), k)."""
    values = np.asarray(values, dtype=float).reshape(len(t_from), -1)
    cols = [
        np.interp(t_to, t_from, values[:, j], left=np.nan, right=np.nan)
        for j in range(values.shape[1])
    ]
    return np.column_stack(cols)


__all__ = [
    "DEFAULT_TOPICS",
    "UlogData",
    "UlogError",
    "interp_columns",
    "list_topics",
    "load_ulog",
]
