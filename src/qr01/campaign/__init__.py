"""Monte Carlo landing campaigns: many seeded random landings, on local cores or Ray.

>>> from qr01.campaign import CampaignParams, CampaignStore, run_campaign, summarize

Names are imported on first use, so that ``qr01 --help`` does not load MuJoCo and pyarrow.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CampaignError": "qr01.campaign.scenarios",
    "CampaignParams": "qr01.campaign.scenarios",
    "campaign_scenario": "qr01.campaign.scenarios",
    "reproduce_command": "qr01.campaign.scenarios",
    "trial_scenario": "qr01.campaign.scenarios",
    "CampaignStore": "qr01.campaign.store",
    "run_campaign": "qr01.campaign.runner",
    "run_trial": "qr01.campaign.runner",
    "summarize": "qr01.campaign.report",
    "wilson_interval": "qr01.campaign.stats",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'qr01.campaign' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
