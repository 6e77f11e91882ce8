"""Config fuzz (hardening issue): any value in any numeric field either is refused with an
error naming that field, or gives a configuration that runs a short stand, in bounded time."""

from __future__ import annotations

import math
import signal
from contextlib import contextmanager

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from qr01.config import ConfigError, load_config, override
from qr01.config.schema import VehicleConfig


def _numeric_fields(model, prefix=()):
    """(section, field, default) of every number or 3-vector in the config, one level deep."""
    out = []
    for name in type(model).model_fields:
        value = getattr(model, name)
        if isinstance(value, BaseModel):
            out += _numeric_fields(value, (*prefix, name))
        elif isinstance(value, float | int) and not isinstance(value, bool) and len(prefix) == 1:
            out.append((prefix[0], name, value))
        elif isinstance(value, tuple) and len(value) == 3 and len(prefix) == 1:
            if all(isinstance(v, float | int) for v in value):
                out.append((prefix[0], name, value))
    return out


CFG = load_config()
FIELDS = _numeric_fields(CFG)

weird = st.sampled_from([math.nan, math.inf, -math.inf, True, False, "1", -1e300, 1e300, 0, -1])


@st.composite
def mutation(draw):
    section, name, default = draw(st.sampled_from(FIELDS))
    if isinstance(default, tuple):
        i = draw(st.integers(0, 2))
        v = list(default)
        v[i] = draw(st.one_of(weird, st.floats(-10, 10)))
        return section, name, v
    scale = draw(st.sampled_from([0.5, 0.9, 1.1, 2.0, -1.0, 0.0]))
    return section, name, draw(st.one_of(weird, st.just(default * scale)))


@contextmanager
def _time_limit(seconds):
    def boom(*_):
        raise TimeoutError(f"took more than {seconds} s")

    old = signal.signal(signal.SIGALRM, boom)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def test_the_fuzz_covers_the_config():
    assert len(FIELDS) > 60  # not vacuous


@settings(
    max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(mutation())
def test_any_value_is_refused_by_name_or_runs(m):
    from qr01.sim.stand import run_stand
    from qr01.world import ScenarioError

    section, name, value = m
    try:
        cfg = override(CFG, **{section: {name: value}})
    except ConfigError as err:
        # the field, or for a rule across fields (the linkage must close) its section
        assert f"{section}.{name}" in str(err) or f"  {section}: " in str(err), str(err)
        return
    assert isinstance(cfg, VehicleConfig)
    with _time_limit(60):
        try:
            run_stand(cfg, 10.0, 0.0, "kinematic", duration_s=0.3)
        except ScenarioError:
            pass  # a refusal that names its field is fine too
        except ValueError as err:  # a geometry the model builder cannot use: must say why
            pytest.fail(f"{section}.{name} = {value!r} passed validation but: {err}")
