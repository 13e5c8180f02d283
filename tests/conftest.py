"""Fixtures shared by the test modules."""

import pytest

from docking.dynamics import VehicleParams
from models.vehicle import VehicleSpec, load_vehicle


@pytest.fixture(scope="session")
def spec() -> VehicleSpec:
    """The reference forklift."""
    return load_vehicle("reference-forklift")


@pytest.fixture(scope="session")
def params(spec) -> VehicleParams:
    """The model parameters of the reference forklift."""
    return VehicleParams.from_spec(spec)
