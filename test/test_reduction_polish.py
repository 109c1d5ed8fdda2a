"""The second pass of a reduction (``ReductionSettings.polish``): certified, never worse than without it."""

from __future__ import annotations

import pytest

from lpv_reduction_ros.core import mass_spring_damper
from lpv_reduction_ros.core.analysis import bound_from_certificate
from lpv_reduction_ros.core.errors import ModelValidationError
from lpv_reduction_ros.core.interconnections import difference
from lpv_reduction_ros.core.reduction import FixedStructureReductor, ReductionSettings


def test_polish_by_the_other_method_is_certified_and_never_worse():
    G = mass_spring_damper(n_masses=3)
    reductor = FixedStructureReductor(G)
    settings = ReductionSettings(structure="affine", method="barrier", maxit=8, frozen_points=11, tv_max_steps=0)
    single = reductor.reduce(2, settings=settings)
    polished = reductor.reduce(2, settings=settings, polish="other")
    log = polished.timings["starts"]
    assert log[-1]["start"] == "polish" and log[-1]["kind"] == "polish by riccati from the barrier result"
    assert log[-1]["initial_bound"] == pytest.approx(single.bound.gamma, rel=1e-12)  # the same first pass
    assert polished.bound.gamma <= single.bound.gamma * (1 + 1e-12)
    assert polished.bound.gamma == pytest.approx(min(single.bound.gamma, log[-1]["final_bound"]), rel=1e-12)
    # the reported bound is certified: its certificate passes the numpy check on the closed loop again,
    # and it is above the frozen lower bound of G - G_red
    again = bound_from_certificate(polished.synthesis.closed_loop, polished.bound.certificate, margin=polished.bound.margin)
    assert again.gamma <= polished.bound.gamma * (1 + 1e-7)  # the bisection tolerance
    assert polished.bound.gamma >= polished.frozen_error.max
    assert polished.reduced.equals(single.reduced) == (polished.bound.gamma == single.bound.gamma)
    # the closed loop reported is G - G_red of the model reported
    assert difference(G, polished.reduced).merged().nx == polished.synthesis.closed_loop.nx


def test_polish_is_validated():
    with pytest.raises(ModelValidationError, match="polish"):
        ReductionSettings(polish="twice")
    with pytest.raises(ModelValidationError, match="polish"):
        ReductionSettings(polish=1)
