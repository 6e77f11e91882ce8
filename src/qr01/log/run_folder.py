"""The run folder every loop writes: ``summary.json``, ``timeseries.parquet``, the figures and
``report.html`` (``run.mcap`` is written live by its recorder).

``qr01 simulate``, ``qr01 fly`` and ``qr01 sim px4`` write the same folder from a
:class:`~qr01.log.summary.RunResult`; ``qr01 sim serve`` writes its ``summary.json`` with the
same builder.
"""

from __future__ import annotations

from pathlib import Path

from qr01.log.series import PHASES
from qr01.log.store import write_json, write_series
from qr01.log.summary import RunResult


def write_run(result: RunResult, out: Path, plots: bool = True) -> list[Path]:
    """summary.json, timeseries.parquet, the figures and report.html into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    files = [
        write_series(result.series, out / "timeseries.parquet"),
        write_json(result.summary(), out / "summary.json"),
    ]
    if plots and len(result.series["t"]):
        from qr01.log.plots import plot_run

        files += plot_run(result.series, PHASES, out)
    from qr01.log.report import write_report

    files.append(write_report(out, result))
    return files
