"""Shared fixtures. JAX runs in float64 (enabled by importing sfrj)."""

import pytest

import sfrj  # noqa: F401


@pytest.fixture(scope="session")
def cantera_eq():
    from surrogate import CanteraModel

    return CanteraModel()
