"""Fixtures shared by the identification tests: the population prior and the simulated truth."""

from fes_model.identification.examples import true_profile
from fes_model.profile import load_profile
import pytest


@pytest.fixture(scope='module')
def prior():
    """Return the population profile the identification starts from (paraplegic_t10)."""
    return load_profile('paraplegic_t10')


@pytest.fixture(scope='module')
def truth(prior):
    """Return the simulated subject: the prior with ``examples.TRUE_OVERRIDES``."""
    return true_profile(prior)
