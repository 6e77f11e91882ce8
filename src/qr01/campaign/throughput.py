"""How close a campaign runs to the physics limit: what raw ``mj_step`` of the same model
would allow on the same cores, measured in the same run.

The physics limit (trials/min) is ``60 x cores x raw real-time factor / simulated s per
trial``: a campaign whose every wall second went into ``mj_step`` would reach it, so the
fraction of it says what the loop around MuJoCo (autopilot, estimator, sensors, node, judge,
per-trial setup, worker start-up) costs, and depends less on how busy the machine is than
trials/min alone.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from qr01.campaign.scenarios import CampaignParams, campaign_scenario
from qr01.config import VehicleConfig

if TYPE_CHECKING:
    from qr01.sim.simulator import Simulator

__all__ = ["PhysicsLimit", "raw_real_time_factor"]

#: Simulated time of one raw-stepping sample (s) and how many samples (median): long enough
#: that a busy machine's scheduler slices average out (about 0.1 s of wall time each).
RAW_SAMPLE_S = 5.0
RAW_SAMPLES = 3


def raw_real_time_factor(
    cfg: VehicleConfig,
    params: CampaignParams,
    sample_s: float = RAW_SAMPLE_S,
    clock: Callable[[], float] = time.perf_counter,
) -> float:
    """Simulated s per second of ``clock`` (wall by default; ``time.process_time`` for CPU
    seconds, which a shared machine's load does not stretch) of ``mj_step`` alone on the
    model of the campaign's trial 0 (standing on its first plane, no controller): median of
    :data:`RAW_SAMPLES` samples."""
    from qr01.sim.simulator import Simulator

    sim = Simulator(cfg, campaign_scenario(params, 0), params.gear)
    return mj_step_real_time_factor(sim, sample_s, clock)


def mj_step_real_time_factor(
    sim: Simulator, sample_s: float = RAW_SAMPLE_S, clock: Callable[[], float] = time.perf_counter
) -> float:
    """The physics limit of one core: simulated s per second of ``clock`` of bare ``mj_step``
    (:meth:`~qr01.sim.simulator.Simulator.step_raw`) on ``sim`` as it stands, median of
    :data:`RAW_SAMPLES` samples of ``sample_s`` simulated seconds. The one baseline of the
    campaign's physics limit and of ``bench/bench_mission.py``."""
    n = max(1, round(sample_s / sim.timestep_s))
    rtf = []
    for _ in range(RAW_SAMPLES):
        t0 = clock()
        sim.step_raw(n)
        rtf.append(n * sim.timestep_s / max(clock() - t0, 1e-9))
    return statistics.median(rtf)


@dataclass(frozen=True)
class PhysicsLimit:
    """A campaign's throughput against the physics limit.

    Attributes
    ----------
    trials_per_minute : float
    cores : int
        Processes the trials ran in (local workers, or the Ray cluster's CPUs).
    raw_real_time_factor : float
        Of ``mj_step`` alone (simulated s per wall s, one core).
    sim_s_per_trial : float
        Mean simulated time of a trial (s).
    """

    trials_per_minute: float
    cores: int
    raw_real_time_factor: float
    sim_s_per_trial: float

    @property
    def limit_per_minute(self) -> float:
        """Trials/min if every core did nothing but ``mj_step``."""
        return 60.0 * self.cores * self.raw_real_time_factor / self.sim_s_per_trial

    @property
    def fraction(self) -> float:
        """Trials/min over the limit (0..1)."""
        return self.trials_per_minute / self.limit_per_minute

    def line(self) -> str:
        """``n trials/min, x % of the physics limit (...)``, as ``qr01 campaign`` prints."""
        return (
            f"{self.trials_per_minute:.1f} trials/min, {100 * self.fraction:.0f} % of the "
            f"physics limit ({self.limit_per_minute:.0f}/min = {self.cores} cores x raw "
            f"mj_step {self.raw_real_time_factor:.0f}x real time / "
            f"{self.sim_s_per_trial:.1f} s per trial)"
        )

    def to_json(self) -> dict[str, float]:
        return {
            "trials_per_minute": self.trials_per_minute,
            "cores": self.cores,
            "raw_real_time_factor": self.raw_real_time_factor,
            "sim_s_per_trial": self.sim_s_per_trial,
            "limit_per_minute": self.limit_per_minute,
            "fraction": self.fraction,
        }
