"""The fast error model: packaged parameters, sampling statistics, dropout."""

from __future__ import annotations

import numpy as np
import pytest

from qr01.localization.error_model import VisionErrorModel
from qr01.localization.render import look_down_pose


@pytest.fixture(scope="module")
def model() -> VisionErrorModel:
    return VisionErrorModel.load()


def test_packaged_model_is_sane(model):
    assert np.all(np.diff(model.heights_m) > 0)
    assert model.heights_m[0] <= 0.3 and model.heights_m[-1] >= 5.0
    assert np.all((model.dropout >= 0) & (model.dropout <= 1))
    assert np.all(model.pos_sd_m > 0) and np.all(model.rot_sd_rad > 0)
    assert np.all(model.pos_tail_sd_m >= model.pos_sd_m)
    assert np.all((model.tail_fraction >= 0) & (model.tail_fraction < 0.5))
    # noise grows with height overall
    assert model.pos_sd_m[-1].sum() > model.pos_sd_m[0].sum()


def test_samples_follow_the_parameters(model):
    rng = np.random.default_rng(0)
    R, t = look_down_pose(2.0, 3.0, 2.0, 30.0)
    draws = [model.sample(rng, (t, R), 2.0, 0.0) for _ in range(6000)]
    ok = [d for d in draws if d is not None]
    p = model.parameters(2.0, 0.0)
    assert 1 - len(ok) / len(draws) == pytest.approx(p["dropout"], abs=0.02)
    dp = np.array([d[0] - t for d in ok])
    w = p["tail_fraction"]
    # mixture sd, computed here from the two parts
    sd = np.sqrt((1 - w) * p["pos_sd_m"] ** 2 + w * p["pos_tail_sd_m"] ** 2)
    np.testing.assert_allclose(dp.std(0), sd, rtol=0.15)
    np.testing.assert_allclose(np.median(dp, 0), p["pos_bias_m"], atol=0.1 * sd.max())
    for _, Rn in ok[:20]:
        assert np.linalg.det(Rn) == pytest.approx(1.0)


def test_tilt_and_fewer_tags_widen_the_noise(model):
    a = model.parameters(1.0, 0.0)
    b = model.parameters(1.0, 15.0)
    c = model.parameters(1.0, 0.0, n_tags=1)
    assert np.all(b["pos_sd_m"] >= a["pos_sd_m"])
    assert np.all(c["pos_sd_m"] > a["pos_sd_m"])
    assert b["dropout"] >= a["dropout"]


def test_round_trip(model):
    again = VisionErrorModel.from_dict(model.to_dict())
    np.testing.assert_array_equal(again.pos_sd_m, model.pos_sd_m)
