"""The fake Spot on 127.0.0.1 over TLS, and a driver config that reaches it."""

from __future__ import annotations

import dataclasses

import pytest

from drivers.spot import SpotConfig
from sim.spot_certs import make_certs
from sim.spot_robot import SimulatedSpot, SpotState


@pytest.fixture(scope="session")
def certs(tmp_path_factory):
    return make_certs(tmp_path_factory.mktemp("certs"))


@pytest.fixture
def credentials(monkeypatch):
    monkeypatch.setenv("BOSDYN_CLIENT_USERNAME", "user")
    monkeypatch.setenv("BOSDYN_CLIENT_PASSWORD", "secret")


@pytest.fixture
def fake_state():
    return SpotState()


@pytest.fixture
def fake_spot(certs, fake_state):
    with SimulatedSpot(certs, fake_state) as spot:
        yield spot


def spot_config(spot, certs, **overrides) -> SpotConfig:
    return dataclasses.replace(SpotConfig(hostname="127.0.0.1", port=spot.port, cert=str(certs.ca_cert),
                                          estop_timeout_s=1.0, power_timeout_s=5.0), **overrides)
