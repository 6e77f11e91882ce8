"""The campaign folder: parameters, one Parquet file per finished trial, the merged table.

Layout of ``DIR``::

    campaign.json              the CampaignParams and the code versions that ran it; a resume
                               with other values, or other code, is refused
    campaign.lock              flock'ed by the instance running the campaign, holds its pid
    trials/trial-000042.parquet  one row per finished trial, written atomically
    errors/trial-000017.json   a trial that raised or timed out: no row, run again on resume
    results.parquet            every row, sorted by trial (rewritten at the end of each run)

A trial file appears under its final name only once complete (write to a temporary name, then
``os.replace``), so a campaign killed at any instant (Ctrl-C, SIGTERM, ``kill -9``) leaves
whole rows only. The finished trials are the names present; a resume runs the rest, so no
trial is lost or written twice. A file that does not read back (a power cut before the data
reached the disk) is dropped with a warning and its trial runs again.

One instance at a time: the store holds an exclusive ``flock`` on ``campaign.lock`` from
before it looks at the folder until :meth:`CampaignStore.close`, so a second instance on the
same folder is refused instead of deleting the first one's temporary files as "left over".
The kernel releases the lock when its holder dies, even by ``kill -9``.

An errored trial (its simulation raised, or ran past ``campaign.trial_timeout_s``) is no
landing outcome: it gets a JSON record with the traceback instead of a row, is not counted in
the success rate, and runs again on resume; once it gives a row its record is removed.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import warnings
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

try:
    import fcntl
except ModuleNotFoundError:  # Windows: no flock, and no lock
    fcntl = None  # type: ignore[assignment]

from qr01.campaign.scenarios import CampaignError, CampaignParams
from qr01.campaign.version import CodeVersion, current_code
from qr01.files import json_text, write_atomic

PARAMS_FILE = "campaign.json"
CODE_KEY = "code_versions"  # in campaign.json: every code version that ran it, in order
LOCK_FILE = "campaign.lock"
TRIALS_DIR = "trials"
ERRORS_DIR = "errors"
RESULTS_FILE = "results.parquet"
SUMMARY_FILE = "summary.json"
_TRIAL_RE = re.compile(r"^trial-(\d+)\.parquet$")
_ERROR_RE = re.compile(r"^trial-(\d+)\.json$")

_f, _i, _b, _s = pa.float64(), pa.int64(), pa.bool_(), pa.string()
# (name, type, unit or meaning); a fixed schema so that a row of Nones keeps its types
COLUMNS: list[tuple[str, pa.DataType, str]] = [
    ("trial", _i, "trial index i"),
    ("campaign_seed", _i, "campaign seed S"),
    ("scenario_seed", _i, "seed of the run's random processes (noise, gusts)"),
    ("slope_deg", _f, "true plane slope, deg"),
    ("aspect_deg", _f, "true downhill direction, deg from +x toward +y"),
    ("plane_size_m", _f, "side of the square plane, m"),
    ("plane_height_m", _f, "height of the plane's centre, m"),
    ("plane_x_m", _f, "plane centre x, m"),
    ("plane_y_m", _f, "plane centre y, m"),
    ("wind_mps", _f, "steady wind speed, m/s"),
    ("wind_from_deg", _f, "direction the wind blows from, deg"),
    ("gust_sigma_mps", _f, "gust standard deviation per component, m/s"),
    ("start_yaw_deg", _f, "initial heading, deg"),
    ("tof_noise", _b, "ToF noise model on"),
    ("gear", _s, "gear fidelity"),
    ("localization", _s, "what the autopilot flew on: truth, gps, vision-model, vision-render"),
    ("autopilot", _s, "who flew: in-process (QR01's PX4-like autopilot) or px4 (PX4 SITL)"),
    ("success", _b, "landed if attempted, correctly refused if refused"),
    ("attempted", _b, "landing attempted (not refused)"),
    ("landed", _b, "judged landed from the physics"),
    ("correctly_refused", _b, "refusal was right (None if attempted)"),
    ("failure", _s, "qr01 simulate's failure text"),
    ("failure_reason", _s, "failure kind without numbers (counted in the summary)"),
    ("est_slope_deg", _f, "estimated slope, deg"),
    ("est_aspect_deg", _f, "estimated aspect, deg"),
    ("slope_error_deg", _f, "estimated - true slope, deg"),
    ("aspect_error_deg", _f, "estimated - true aspect wrapped to [-180, 180), deg"),
    ("pad_left_contact", _b, "left pad on the target plane at rest"),
    ("pad_right_contact", _b, "right pad on the target plane at rest"),
    ("tilt_at_rest_deg", _f, "body tilt at rest, deg"),
    ("touchdown_speed_mps", _f, "speed at first pad contact, m/s"),
    ("slide_m", _f, "pad slide during the rest, m"),
    ("descent_time_s", _f, "descent start to touchdown, s"),
    ("onboard_landed", _b, "the vehicle's own verdict (land detector, ToF plane, IMU)"),
    ("onboard_failure", _s, "why the onboard verdict failed the landing"),
    ("est_error_max_m", _f, "largest horizontal estimate-minus-truth distance, m"),
    ("sim_time_s", _f, "simulated time of the run, s"),
    ("mission_start_s", _f, "px4: simulated time the mission started (PX4 ready), s"),
    ("wall_s", _f, "wall time of the trial in its worker, s"),
    ("cpu_s", _f, "CPU time of the trial in its worker process (px4: without PX4), s"),
    ("px4_cpu_s", _f, "px4: CPU time of the PX4 SITL process, s"),
    ("real_time_factor", _f, "px4: simulated s per wall s of the lockstep (None in process)"),
    ("px4_instance", _i, "px4: the PX4 SITL instance number that flew it"),
    ("worker", _s, "host:pid that ran it"),
    ("executor", _s, "local:K or ray:ADDRESS"),
    ("session", _s, "id of the invocation that ran it"),
    ("session_start_unix", _f, "start of that invocation, Unix s"),
    ("finished_unix", _f, "when the trial finished, Unix s"),
]
SCHEMA = pa.schema([pa.field(n, t) for n, t, _ in COLUMNS])
# columns that depend on how and when a trial ran, not on its scenario
VOLATILE = (
    "wall_s",
    "worker",
    "executor",
    "session",
    "session_start_unix",
    "finished_unix",
    "real_time_factor",
    "px4_instance",
    "px4_cpu_s",
    "cpu_s",
)


def deterministic(table: pa.Table) -> pa.Table:
    """The table without :data:`VOLATILE` columns: equal for equal campaigns."""
    return table.drop_columns([c for c in VOLATILE if c in table.column_names])


class StoreWriteError(RuntimeError):
    """A file of the campaign folder could not be written (a full disk, a quota): the file
    is not there, not even in part, and the rows written before it are kept."""


_WHY = {errno.ENOSPC: "no space left on device", errno.EDQUOT: "disk quota exceeded"}


def _tmp_of(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def _atomic_write_bytes(data: bytes, path: Path) -> Path:
    """Write ``data`` to ``path`` whole or not at all (:func:`qr01.files.write_atomic`).

    Raises
    ------
    StoreWriteError
        ``"no space left on device writing PATH"`` (or the OS's reason) on an OSError; the
        temporary file is removed.
    """
    try:
        return write_atomic(path, data, tmp=_tmp_of(path))
    except OSError as err:
        why = _WHY.get(err.errno or 0)
        raise StoreWriteError(
            f"{why} writing {path}" if why else f"cannot write {path}: {err}"
        ) from err


def _atomic_write_table(table: pa.Table, path: Path) -> Path:
    # serialised in memory first, so that every file of the folder is written by the same
    # code (one clean-up, one message); pyarrow's errno is not documented to be set, though
    # on /dev/full it is (ENOSPC, "Error writing bytes to file")
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return _atomic_write_bytes(sink.getvalue().to_pybytes(), path)


def _atomic_write_json(obj: dict[str, Any], path: Path) -> Path:
    return _atomic_write_bytes((json_text(obj) + "\n").encode(), path)


class CampaignStore:
    """Read and append the rows of one campaign folder.

    Parameters
    ----------
    out : Path
        The campaign folder (created if missing).
    params : CampaignParams
        Written to ``campaign.json`` on first use, compared on resume.
    allow_version_change : bool
        Resume a campaign last run by other code (or by code that recorded no version):
        ``campaign.json`` then lists both versions. Refused otherwise.
    code : CodeVersion, optional
        The code running now (default: :func:`~qr01.campaign.version.current_code`).

    The store holds the folder's lock until :meth:`close` (or the end of a ``with`` block).

    Raises
    ------
    CampaignError
        If ``out`` holds a campaign with other parameters, is a non-empty folder that is not
        a campaign, is a file, or is in use by another instance (naming ``--out``, and the pid
        that holds the lock); or, without ``allow_version_change``, was last run by other
        code (naming both versions).
    """

    def __init__(
        self,
        out: Path,
        params: CampaignParams,
        *,
        allow_version_change: bool = False,
        code: CodeVersion | None = None,
    ):
        self.out, self.params = Path(out), params
        self.code = current_code() if code is None else code
        self.allow_version_change = allow_version_change
        #: every code version that ran the campaign, the current one last
        self.code_versions: list[CodeVersion] = [self.code]
        self.trials_dir = self.out / TRIALS_DIR
        self.errors_dir = self.out / ERRORS_DIR
        self._lock_file: Any = None
        self._check_folder()  # before the lock: nothing is created in a folder refused here
        try:
            self._lock()
            self._check_or_init()
            self._done = self._scan()
            self._errors = self._scan_errors()
        except OSError as err:  # e.g. campaign.lock not a file; a full disk is StoreWriteError
            self.close()
            raise CampaignError(f"--out {self.out}: {err}") from None
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Release the folder's lock (the rows are on disk already)."""
        if self._lock_file is not None:
            self._lock_file.close()  # closing the last descriptor releases the flock
            self._lock_file = None

    def __enter__(self) -> CampaignStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ setup
    def _check_folder(self) -> None:
        if self.out.exists() and not self.out.is_dir():
            raise CampaignError(f"--out {self.out} is a file, not a folder")
        if not (self.out / PARAMS_FILE).exists() and self._foreign_files():
            raise CampaignError(
                f"--out {self.out}: folder is not empty and holds no {PARAMS_FILE}; "
                "give a new or empty folder"
            )
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise CampaignError(f"--out {self.out}: cannot create the folder: {err}") from None

    def _foreign_files(self) -> bool:
        """Anything in ``out`` but a lock file (left by a start that died before
        ``campaign.json`` was written)."""
        return self.out.is_dir() and any(p.name != LOCK_FILE for p in self.out.iterdir())

    def _lock(self) -> None:
        """Take ``campaign.lock`` (exclusive, without waiting) and write this pid in it."""
        if fcntl is None:
            return
        # unbuffered: nothing is left to flush at close, where a full disk would raise
        f = open(self.out / LOCK_FILE, "a+b", buffering=0)  # a+: never truncated unlocked
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read(32).decode("ascii", "replace").strip()
            f.close()
            raise CampaignError(
                f"--out {self.out} is in use by another qr01 campaign "
                f"(pid {holder or 'unknown: it has not written it yet'}); "
                "wait for it to end or give another --out"
            ) from None
        self._lock_file = f
        with contextlib.suppress(OSError):  # the pid only names the holder in a refusal
            f.truncate(0)
            f.write(f"{os.getpid()}\n".encode())

    def _check_or_init(self) -> None:
        pfile = self.out / PARAMS_FILE
        if pfile.exists():
            try:
                d = json.loads(pfile.read_text())
                versions = d.pop(CODE_KEY, None)
                stored = CampaignParams.from_json(d)
                # a campaign.json from before versions were recorded: run by unknown code
                history = [CodeVersion.from_json(v) for v in versions or [{}]]
            except (ValueError, TypeError, KeyError, AttributeError) as err:
                raise CampaignError(f"--out {self.out}: unreadable {PARAMS_FILE}: {err}") from None
            if stored != self.params:
                raise CampaignError(self._mismatch(stored))
            self._check_code(history, recorded=versions is not None)
        else:
            if self._foreign_files():  # again, under the lock: another start may have won
                raise CampaignError(
                    f"--out {self.out}: folder is not empty and holds no {PARAMS_FILE}; "
                    "give a new or empty folder"
                )
            self._write_params()
        self.trials_dir.mkdir(exist_ok=True)
        self.errors_dir.mkdir(exist_ok=True)

    def _write_params(self) -> None:
        doc = self.params.to_json() | {CODE_KEY: [c.to_json() for c in self.code_versions]}
        _atomic_write_json(doc, self.out / PARAMS_FILE)

    def _check_code(self, history: list[CodeVersion], recorded: bool) -> None:
        """Refuse to resume with other code than the last that ran, unless allowed; if
        allowed, record the new version after the others."""
        last = history[-1]
        if last == self.code:
            self.code_versions = history
            return
        if not self.allow_version_change:
            was = (
                f"--out {self.out} was last run by {last}"
                if recorded
                else f"--out {self.out}: {PARAMS_FILE} records no qr01 version (written "
                "before versions were recorded)"
            )
            raise CampaignError(
                f"{was}, this is {self.code}: its rows would mix two code versions; pass "
                "--allow-version-change to resume anyway, or give another --out"
            )
        self.code_versions = [*history, self.code]
        self._write_params()

    def _mismatch(self, stored: CampaignParams) -> str:
        flags = {
            "trials": "--trials",
            "seed": "--seed",
            "slope_deg": "--slope-deg",
            "wind_mps": "--wind-mps",
            "noise": "--noise",
            "gear": "--gear",
            "localization": "--localization",
            "autopilot": "--px4",
            "config_sha256": "--config",
        }
        new, old = self.params.to_json(), stored.to_json()
        diffs = [
            f"{flags[k]} {old[k]} (now {new[k]})"
            for k in flags
            if old[k] != new[k] and k != "config_sha256"
        ]
        if old["config_sha256"] != new["config_sha256"]:
            diffs.append(
                f"another vehicle configuration (--config; sha256 {old['config_sha256'][:12]}, "
                f"now {new['config_sha256'][:12]})"
            )
        return (
            f"--out {self.out} holds a campaign with other parameters: it was started with "
            + ", ".join(diffs)
            + ". Resume with the same values, or give another --out."
        )

    def _scan(self) -> set[int]:
        done = set()
        for p in self.trials_dir.iterdir():
            m = _TRIAL_RE.match(p.name)
            if m is None:
                if p.name.endswith(".tmp"):
                    p.unlink(missing_ok=True)  # a write cut short by a kill
                continue
            try:
                pq.read_metadata(p)
            except (OSError, pa.ArrowException) as err:
                warnings.warn(f"dropping unreadable {p} ({err}); trial reruns", stacklevel=2)
                p.unlink()
                continue
            done.add(int(m.group(1)))
        return done

    def _scan_errors(self) -> dict[int, dict[str, Any]]:
        errors: dict[int, dict[str, Any]] = {}
        for p in self.errors_dir.iterdir():
            m = _ERROR_RE.match(p.name)
            if m is None:
                if p.name.endswith(".tmp"):
                    p.unlink(missing_ok=True)
                continue
            i = int(m.group(1))
            if i in self._done:  # the retry's row was written, then a kill came
                p.unlink(missing_ok=True)
                continue
            try:
                errors[i] = json.loads(p.read_text())
            except (OSError, ValueError) as err:
                # only a record: the trial has no row, so it runs again either way
                warnings.warn(f"dropping unreadable {p} ({err})", stacklevel=2)
                p.unlink(missing_ok=True)
        return errors

    # ------------------------------------------------------------------ rows
    @property
    def done(self) -> set[int]:
        """Indices of the finished trials."""
        return set(self._done)

    def todo(self) -> list[int]:
        """Indices still to run, ascending: the errored trials among them."""
        return [i for i in range(self.params.trials) if i not in self._done]

    def errors(self) -> list[dict[str, Any]]:
        """The records of the errored trials (no row yet), sorted by trial."""
        return [self._errors[i] for i in sorted(self._errors)]

    def path_of(self, index: int) -> Path:
        """The file of trial ``index``."""
        return self.trials_dir / f"trial-{index:06d}.parquet"

    def error_path_of(self, index: int) -> Path:
        """The error record of trial ``index``."""
        return self.errors_dir / f"trial-{index:06d}.json"

    def append(self, row: dict[str, Any]) -> Path:
        """Write one finished trial (atomically); a trial is written at most once.

        An error record of the trial, from an earlier attempt, is removed after the row is
        written (a kill in between leaves a stale record, dropped by the next scan).

        Raises
        ------
        StoreWriteError
            If the file cannot be written (a full disk); the trial stays to do.
        """
        i = int(row["trial"])
        if i in self._done:
            raise RuntimeError(f"trial {i} is already in {self.trials_dir}")
        path = _atomic_write_table(pa.Table.from_pylist([row], schema=SCHEMA), self.path_of(i))
        self._done.add(i)
        if self._errors.pop(i, None) is not None:
            self.error_path_of(i).unlink(missing_ok=True)
        return path

    def record_error(self, record: dict[str, Any]) -> Path:
        """Write (atomically) the record of a trial that errored, counting its attempts.

        Parameters
        ----------
        record : dict
            JSON-able, with at least ``trial`` (a
            :meth:`qr01.campaign.runner.TrialError.to_json` and the session).

        Raises
        ------
        StoreWriteError
            If the file cannot be written (a full disk).
        """
        i = int(record["trial"])
        if i in self._done:
            raise RuntimeError(f"trial {i} is already in {self.trials_dir}")
        attempts = int(self._errors.get(i, {}).get("attempts", 0)) + 1
        rec = {**record, "attempts": attempts}
        path = _atomic_write_json(rec, self.error_path_of(i))
        self._errors[i] = rec
        return path

    def table(self) -> pa.Table:
        """Every finished row, sorted by trial."""
        parts = [pq.read_table(self.path_of(i), schema=SCHEMA) for i in sorted(self._done)]
        return pa.concat_tables(parts) if parts else SCHEMA.empty_table()

    def write_results(self) -> Path:
        """``results.parquet``: the merged table, for tools that want one file."""
        return _atomic_write_table(self.table(), self.out / RESULTS_FILE)

    def write_summary(self, summary: dict[str, Any]) -> Path:
        """``summary.json`` (atomically, as every file of the folder)."""
        return _atomic_write_json(summary, self.out / SUMMARY_FILE)
