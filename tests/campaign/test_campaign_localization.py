"""``--localization`` in a campaign: part of its identity, in its rows and its re-run command."""

from __future__ import annotations

import json
import re
import shlex

import pytest

from qr01.campaign.runner import run_trial
from qr01.campaign.scenarios import (
    CampaignError,
    CampaignParams,
    config_digest,
    reproduce_command,
)
from qr01.campaign.store import CampaignStore


def _params(cfg, **kw) -> CampaignParams:
    base = dict(
        trials=2,
        seed=3,
        slope_deg=(0.0, 25.0),
        wind_mps=0.0,
        noise=True,
        gear="kinematic",
        config_sha256=config_digest(cfg),
        localization="vision-model",
    )
    return CampaignParams(**(base | kw))


def test_the_mode_is_part_of_the_campaign(cfg, tmp_path):
    p = _params(cfg)
    assert p.to_json()["localization"] == "vision-model"
    assert CampaignParams.from_json(p.to_json()) == p
    CampaignStore(tmp_path, p).close()
    with pytest.raises(CampaignError, match=re.escape("--localization vision-model (now truth)")):
        CampaignStore(tmp_path, _params(cfg, localization="truth"))


def test_a_campaign_from_before_the_estimator_flew_on_the_truth(cfg):
    old = _params(cfg).to_json()
    del old["localization"]
    assert CampaignParams.from_json(json.loads(json.dumps(old))).localization == "truth"


def test_an_unknown_mode_names_the_flag(cfg):
    with pytest.raises(CampaignError, match="--localization must be one of"):
        _params(cfg, localization="sonar")


def test_the_rerun_command_flies_the_same_mode(cfg):
    argv = shlex.split(reproduce_command(_params(cfg), 1))
    assert argv[argv.index("--localization") + 1] == "vision-model"


def test_a_row_says_what_it_flew_on_and_how_far_the_estimate_was(cfg):
    row = run_trial(cfg, _params(cfg), 0)
    assert row["localization"] == "vision-model"
    assert 0.0 < row["est_error_max_m"] < 1.5
    truth = run_trial(cfg, _params(cfg, localization="truth"), 0)
    assert truth["localization"] == "truth" and truth["est_error_max_m"] is None
